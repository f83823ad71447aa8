//! adis-localize's integration tests: lab files, fusion and tracking.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

mod depth_parsers;
mod footprints;
mod lab_replay;
mod localize_props;
