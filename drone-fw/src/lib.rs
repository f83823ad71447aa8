//! # drone-fw: the ADIS onboard firmware
//!
//! The flight core ([`core::FlightCore`]), the [`controller::Controller`] SDK, the height
//! correction of paper eq. 8 ([`height`]) and the compiled-in controllers ([`registry`],
//! the crate `adis-controllers`); the [`runtime`] wires them to sockets, a clock and the telnet console: the
//! `adis-fw` binary runs it on the drone and `adis fly` on a host computer, with the very same
//! core and controllers, which also fly the simulator in the tests.
//!
//! ## Writing a controller
//! ```no_run
//! use drone_fw::controller::*;
//!
//! struct Still;
//! impl Controller for Still {
//!     fn name(&self) -> &'static str { "still" }
//!     fn update(&mut self, _t: Tick, _s: &State, _sp: &Setpoint, _p: &Params, d: &mut Debug) -> Command {
//!         d.publish("answer", 42.0);
//!         Command::Hover
//!     }
//! }
//! ```
//! then add one line to `examples/controllers.rs`'s `register_all`. Axes and units: see
//! [`controller`]. To test it in a few lines on a virtual clock, with the real flight core and a
//! small drone model: [`testing::Harness`].
#![cfg_attr(not(test), warn(unused_crate_dependencies))]
#![forbid(unsafe_code)]

pub mod console;
pub mod controller;
pub mod core;
pub mod fixtime;
pub mod registry;
pub mod runtime;
pub mod stats;
pub mod testing;

pub use adis_common::height;
pub use navdata;
