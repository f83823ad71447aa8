//! The localization system's core, sans-IO: overlap zones and multi-camera fusion
//! ([`fuse`]), multi-marker tracking ([`tracker`]), and the MOT metrics that score it
//! ([`mot`]). The server (`adis localize`) feeds it camera detections and streams its output.
#![cfg_attr(not(test), warn(unused_crate_dependencies))]

pub mod assign;
pub mod config;
pub mod eval_async;
pub mod eval_tracking;
pub mod fuse;
pub mod geometry;
pub mod kalman;
pub mod mot;
pub mod pipeline;
pub mod schedule;
pub mod serve;
pub mod server_core;
pub mod synthetic;
pub mod tracker;
