//! # navdata: every wire format the AR.Drone 2.0 speaks
//!
//! A `no_std`, allocation-free, panic-free, sans-IO implementation of
//!
//! - the **navdata** stream the drone's flight software (`program.elf`) sends on UDP 5554
//!   ([`packet`], [`options`], [`state`]), with an audited conversion to SI units ([`si`]);
//! - the **AT commands** it accepts on UDP 5556 ([`at`]);
//! - reliable commands over the ADIS link: retries, deduplication, redundant emergency
//!   ([`reliable`]);
//! - the **PaVE** encapsulation of the video stream on TCP 5555 ([`pave`]);
//! - the **capture format** the `adis navdata capture` tool records ([`capture`]).
//!
//! Bytes in, typed values out: nothing here opens a socket or reads a clock, so the same code
//! runs on the drone, in the host tools and inside the simulator.
//!
//! ## Two levels
//! Following smoltcp's `wire` modules, [`packet::NavdataView`] is a checked zero-copy view whose
//! constructor validates the header, every option's size and the checksum; after that its
//! accessors cannot fail. [`packet::Navdata`] is the validated, typed representation with
//! [`packet::Navdata::parse`] and [`packet::Navdata::emit`]; `emit(parse(bytes)) == bytes` for
//! every packet `parse` accepts.
//!
//! ## Units
//! Vendor units stay in the wire structs' field names (`altitude_mm`, `theta_mdeg`, `vx_mm_s`).
//! The only place they become SI is [`si`].
//!
//! ## Alignment
//! The drone's kernel raises SIGBUS on unaligned multi-word loads (`/proc/cpu/alignment = 5`) and
//! navdata options start at odd offsets, so every field is decoded byte-wise with
//! `from_le_bytes` on copied arrays. No pointer casts exist in this crate (`unsafe` is forbidden).
//!
//! Sources: Parrot ARDrone SDK 2.0.1 (`Soft/Common/navdata_common.h`, `navdata_keys.h`,
//! `config.h`, `ardrone_api.h`), the AR.Drone Developer Guide (SDK 2.0); see
//! `docs/protocol/navdata.md` for the byte-by-byte description.
#![cfg_attr(not(test), warn(unused_crate_dependencies))]
#![no_std]
#![forbid(unsafe_code)]
#![cfg_attr(
    not(test),
    deny(
        clippy::indexing_slicing,
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic
    )
)]
#![warn(missing_docs)]

#[cfg(feature = "std")]
extern crate std;

pub mod at;
pub(crate) mod bytes;
pub mod capture;
pub mod config;
mod error;
pub mod link;
pub mod options;
pub mod packet;
pub mod pave;
pub mod reliable;
pub mod si;
pub mod state;

pub use error::Error;
pub use options::NavOption;
pub use packet::{Navdata, NavdataBuilder, NavdataView};
pub use state::DroneState;

/// UDP port on which the drone sends navdata.
pub const NAVDATA_PORT: u16 = 5554;
/// UDP port on which the drone receives AT commands.
pub const AT_PORT: u16 = 5556;
/// TCP port on which the drone sends its configuration after `AT*CTRL=seq,4,0`.
pub const CONTROL_PORT: u16 = 5559;
/// TCP port on which the AR.Drone 2.0 streams PaVE-framed H.264 video.
pub const VIDEO_PORT: u16 = 5555;
