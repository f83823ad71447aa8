//! ADIS onboard firmware.
//!
//! The flight core, the `Controller` trait and the `adis-fw` binary arrive with
//! issue 4; this crate exists now so the workspace has its final shape.
#![no_std]
#![forbid(unsafe_code)]

pub use navdata;
