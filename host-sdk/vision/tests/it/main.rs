//! adis-vision's integration tests: detection, calibration, image and camera-file parsers,
//! capture times and in-step replay.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

mod calib_mistakes;
mod vision_calib;
mod vision_detect;
mod vision_parsers;
mod vision_replay;
