//! # Vision: from camera frames to floor positions
//!
//! The localization system's 2D pipeline (paper section 4.1), sans-IO except at the edges:
//!
//! ```text
//! FrameSource (v4l webcam | image files | synthetic ceiling camera)
//!   -> detect::Detector   colour segmentation, components, filters, subpixel centroid
//!   -> floor::pixel_to_floor   undistort the centroid (camera::Lens), then paper eq. 6
//! calib::calibrate        lens by nonlinear least squares, floor homography by normalized DLT
//! eval                    the paper's section 7.1 and Table 1, in simulation
//! ```
//!
//! See docs/vision.md for the method choices and the camera file format.
#![cfg_attr(not(test), warn(unused_crate_dependencies))]

pub mod calib;
pub mod camera;
pub mod colour;
pub mod depth;
pub mod detect;
pub mod eval;
pub mod explain;
pub mod floor;
pub mod frame;
mod jpeg_model;
#[cfg(feature = "kinect")]
pub mod kinect;
pub mod live;
pub mod plot;
pub mod queue;
pub mod record;
pub mod replay;
pub mod scenes;
pub mod stamp;
pub mod synthetic;
#[cfg(feature = "v4l")]
pub mod v4l;
#[cfg(feature = "v4l")]
mod v4l_buf;
pub mod webcam;

pub use camera::{Camera, CameraFileError, Distortion, FloorPose, Intrinsics, Lens};
pub use detect::{Blob, CentroidMode, ColorModel, Detector, DetectorConfig, HsvRange, RgbBox};
pub use floor::{pixel_to_floor, FloorError, FloorPoint};
pub use frame::{ChromaGrid, Frame, FrameError, FrameSource, ImageFiles, SourceError};
