//! adis-sim's integration tests: the simulated drone on a manual clock.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

mod dynamics;
mod services;
mod sim_core;
mod video_bounds;
