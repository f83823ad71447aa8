//! # Depth: 3D localization with Kinect v1 depth cameras (paper section 4.2)
//!
//! ```text
//! DepthSource (Kinect v1 via libfreenect [feature `kinect`] | depth files | synthetic Kinect)
//!   -> RgbdFrame: registered RGB + depth (mm, 0 = no reading), 640 x 480 at 30 Hz
//!   -> plane::fit_ground_plane   RANSAC (eq. 9), then least squares (SVD) on the inliers;
//!                                the floor is static: refit now and then (plane::PlaneTracker)
//!   -> locate::locate_marker     marker depth c, height by eq. 10, projection onto the ground
//!                                plane (eq. 7), back to pixels, the camera's floor homography;
//!                                no depth at the marker: the uncorrected 2D position, height
//!                                unknown (paper section 7.4)
//! eval                          the paper's section 7.2 at marker heights 0, 1, 1.5, 2 m
//! ```
//!
//! Frames are sans-IO values ([`DepthFrame`], [`decode_depth_png`]); only the Kinect source
//! and the file source touch devices and files. See docs/depth.md.

pub mod eval;
pub mod locate;
pub mod plane;
pub mod synthetic;

pub use locate::{locate_marker, DepthCamera, HeightFormula, LocateOptions, Located};
pub use plane::{fit_ground_plane, Plane, PlaneError, PlaneFit, RansacParams};
pub use synthetic::{kinect_rgb_lens, DepthHole, DepthRenderer, KinectModel};

use super::frame::{Frame, SourceError};
use std::path::PathBuf;

/// The largest depth a Kinect v1 reports, mm (libfreenect's `FREENECT_DEPTH_MM_MAX_VALUE`).
pub const DEPTH_MAX_MM: u16 = 10_000;

/// A depth image: millimetres along the optical axis (the distance from the camera plane, as
/// the Kinect measures it), rows top to bottom, 0 where the sensor has no reading.
/// Invariant: `depth_mm.len() == width_px * height_px`, both sides 1..=65536.
#[derive(Clone, PartialEq, Eq)]
pub struct DepthFrame {
    width_px: u32,
    height_px: u32,
    depth_mm: Vec<u16>,
}

impl std::fmt::Debug for DepthFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "DepthFrame({}x{} mm)", self.width_px, self.height_px)
    }
}

/// Why bytes or values are not a depth frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DepthFrameError {
    /// Width or height zero or above 65536.
    #[error("bad depth frame size {width_px}x{height_px}")]
    BadSize {
        /// Width, px.
        width_px: u32,
        /// Height, px.
        height_px: u32,
    },
    /// The buffer does not hold exactly one frame of that size.
    #[error("depth buffer holds {got} values, {width_px}x{height_px} needs {needed}")]
    BadLength {
        /// Width, px.
        width_px: u32,
        /// Height, px.
        height_px: u32,
        /// Values needed.
        needed: usize,
        /// Values given.
        got: usize,
    },
    /// Not a PNG, or not a 16-bit single-channel one.
    #[error("depth image: {0}")]
    Decode(String),
}

impl DepthFrame {
    /// A depth frame from millimetre values.
    pub fn from_mm(
        width_px: u32,
        height_px: u32,
        depth_mm: Vec<u16>,
    ) -> Result<DepthFrame, DepthFrameError> {
        if width_px == 0 || height_px == 0 || width_px > 65_536 || height_px > 65_536 {
            return Err(DepthFrameError::BadSize {
                width_px,
                height_px,
            });
        }
        let needed = width_px as usize * height_px as usize;
        if depth_mm.len() != needed {
            return Err(DepthFrameError::BadLength {
                width_px,
                height_px,
                needed,
                got: depth_mm.len(),
            });
        }
        Ok(DepthFrame {
            width_px,
            height_px,
            depth_mm,
        })
    }

    /// Width, px.
    pub fn width_px(&self) -> u32 {
        self.width_px
    }

    /// Height, px.
    pub fn height_px(&self) -> u32 {
        self.height_px
    }

    /// The values, mm, row-major (0: no reading).
    pub fn depth_mm(&self) -> &[u16] {
        &self.depth_mm
    }

    /// The depth at (x, y), m; `None` outside the image or where there is no reading.
    pub fn depth_m(&self, x: u32, y: u32) -> Option<f64> {
        if x >= self.width_px || y >= self.height_px {
            return None;
        }
        let v = *self
            .depth_mm
            .get(y as usize * self.width_px as usize + x as usize)?;
        (v != 0).then(|| f64::from(v) / 1000.0)
    }

    /// Fraction of pixels with a reading.
    pub fn valid_fraction(&self) -> f64 {
        let n = self.depth_mm.iter().filter(|&&v| v != 0).count();
        n as f64 / self.depth_mm.len().max(1) as f64
    }

    /// Encodes as a 16-bit grayscale PNG of millimetres (what [`decode_depth_png`] reads).
    pub fn to_png16(&self) -> Result<Vec<u8>, DepthFrameError> {
        let mut bytes = Vec::with_capacity(2 * self.depth_mm.len());
        for v in &self.depth_mm {
            // image's L16 buffers are native-endian u16 as bytes.
            bytes.extend_from_slice(&v.to_ne_bytes());
        }
        let mut out = std::io::Cursor::new(Vec::new());
        image::write_buffer_with_format(
            &mut out,
            &bytes,
            self.width_px,
            self.height_px,
            image::ExtendedColorType::L16,
            image::ImageFormat::Png,
        )
        .map_err(|e| DepthFrameError::Decode(e.to_string()))?;
        Ok(out.into_inner())
    }
}

/// Decodes a depth image file: a PNG with one 16-bit channel holding millimetres (0: no
/// reading), the usual way Kinect recordings are stored. Anything else (8-bit, colour, not a
/// PNG, truncated) is refused. Never panics.
pub fn decode_depth_png(bytes: &[u8]) -> Result<DepthFrame, DepthFrameError> {
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
        .map_err(|e| DepthFrameError::Decode(e.to_string()))?;
    match img {
        image::DynamicImage::ImageLuma16(buf) => {
            let (w, h) = buf.dimensions();
            DepthFrame::from_mm(w, h, buf.into_raw())
        }
        other => Err(DepthFrameError::Decode(format!(
            "expected a 16-bit single-channel PNG (millimetres), got {:?}",
            other.color()
        ))),
    }
}

/// Registered RGB and depth of one instant: pixel (x, y) of both shows the same scene point.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    /// The colour image.
    pub rgb: Frame,
    /// The depth image, registered to `rgb` (same size).
    pub depth: DepthFrame,
}

/// Anything that yields registered RGB + depth: a Kinect, recorded files, the synthetic Kinect.
pub trait DepthSource {
    /// The next frame pair; `Ok(None)` at the end of a finite source.
    fn next_rgbd(&mut self) -> Result<Option<RgbdFrame>, SourceError>;
    /// What this source is, for messages.
    fn describe(&self) -> String;
}

/// Recorded frame pairs: `NAME.png` (RGB) next to `NAME.depth.png` (16-bit mm), in name order.
#[derive(Debug, Clone)]
pub struct DepthFiles {
    pairs: Vec<(PathBuf, PathBuf)>,
    next: usize,
}

impl DepthFiles {
    /// Every `*.depth.png` in `dir` with its RGB partner, sorted by name.
    pub fn sequence(dir: &std::path::Path) -> Result<DepthFiles, SourceError> {
        let io = |source| SourceError::Io {
            path: dir.to_path_buf(),
            source,
        };
        let mut pairs = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(io)? {
            let p = entry.map_err(io)?.path();
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if let Some(stem) = name.strip_suffix(".depth.png") {
                pairs.push((p.with_file_name(format!("{stem}.png")), p.clone()));
            }
        }
        pairs.sort();
        Ok(DepthFiles { pairs, next: 0 })
    }
}

impl DepthSource for DepthFiles {
    fn next_rgbd(&mut self) -> Result<Option<RgbdFrame>, SourceError> {
        let Some((rgb_path, depth_path)) = self.pairs.get(self.next).cloned() else {
            return Ok(None);
        };
        self.next += 1;
        let read = |p: &PathBuf| {
            std::fs::read(p).map_err(|source| SourceError::Io {
                path: p.clone(),
                source,
            })
        };
        let rgb =
            super::frame::decode_image(&read(&rgb_path)?).map_err(|source| SourceError::Frame {
                what: rgb_path.display().to_string(),
                source,
            })?;
        let depth = decode_depth_png(&read(&depth_path)?).map_err(|e| SourceError::Device {
            device: depth_path.display().to_string(),
            reason: e.to_string(),
        })?;
        if (rgb.width_px(), rgb.height_px()) != (depth.width_px(), depth.height_px()) {
            return Err(SourceError::Device {
                device: depth_path.display().to_string(),
                reason: format!(
                    "depth {}x{} is not registered to RGB {}x{}",
                    depth.width_px(),
                    depth.height_px(),
                    rgb.width_px(),
                    rgb.height_px()
                ),
            });
        }
        Ok(Some(RgbdFrame { rgb, depth }))
    }

    fn describe(&self) -> String {
        format!("{} recorded RGB-D frames", self.pairs.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_png_round_trips_and_refuses_other_images() {
        let d = DepthFrame::from_mm(3, 2, vec![0, 1, 800, 4000, 9999, 65535]).unwrap();
        let png = d.to_png16().unwrap();
        assert_eq!(decode_depth_png(&png).unwrap(), d);
        assert_eq!(d.depth_m(2, 0), Some(0.8));
        assert_eq!(d.depth_m(0, 0), None);
        assert_eq!(d.depth_m(3, 0), None);
        let rgb = Frame::filled(3, 2, [1, 2, 3]).unwrap().to_png().unwrap();
        assert!(matches!(
            decode_depth_png(&rgb),
            Err(DepthFrameError::Decode(_))
        ));
        assert!(decode_depth_png(&png[..png.len() / 2]).is_err());
        assert!(matches!(
            DepthFrame::from_mm(2, 2, vec![0; 3]),
            Err(DepthFrameError::BadLength {
                needed: 4,
                got: 3,
                ..
            })
        ));
    }
}
