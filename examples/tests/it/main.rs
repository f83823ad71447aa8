//! adis-controllers' integration tests: the adis-fw binary, its image and installer, the README's controller.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

mod fake_drone;
mod fw_cli;
mod image;
mod install;
mod readme_controller;
#[rustfmt::skip]
mod toward;
mod wpa;
