//! # ADIS host SDK
//!
//! The host side of ADIS: today the navdata tools (`adis navdata decode|capture`), the
//! simulator (`adis sim`), host control (`adis fly`, [`fly`]) and reliable commands
//! (`adis command`, [`command`]), the localization server (`adis localize`, [`localize`]),
//! the remote camera node (`adis camera`, [`camnode`]), the dashboard (`adis viz`, [`viz`]),
//! the simulated lab (`adis demo`, [`demo`]), discovery ([`discover`]) and flight logs
//! ([`flightlog`]).
#![forbid(unsafe_code)]

pub mod camnode;
pub mod command;
pub mod demo;
pub mod discover;
pub mod flightlog;
pub mod fly;
pub mod localize;

/// The first link sequence number of a host sender that keeps no state: from the wall clock,
/// 32 per second since 2023-11-14, so a receiver that outlives a restarted sender does not
/// take its new datagrams for replays (docs/protocol/link.md).
pub fn wall_clock_first_seq() -> u32 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| {
            (d.as_secs().wrapping_sub(1_700_000_000) as u32)
                .wrapping_mul(32)
                .max(1)
        })
}

pub mod navdata_tool;
pub mod sim;
pub mod vision;
pub mod viz;
