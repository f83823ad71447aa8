//! # adis: the ADIS application
//!
//! The command line `adis` and the IO shells around the sans-IO crates below it: the
//! localization server (`adis localize`, [`server`]), host control (`adis fly`, [`fly`]) and
//! reliable commands (`adis command`, [`command`]), the remote camera node (`adis camera`,
//! [`camnode`]), the dashboard (`adis viz`, [`viz`]), the simulated lab (`adis demo`, [`demo`])
//! the navdata tools (`adis navdata decode|capture`, [`navdata_tool`]) and the ROS 2 bridge
//! (`adis ros2`, [`ros2`]). The crates it
//! drives: `adis-sim`, `adis-vision`, `adis-localize`, `adis-flightlog`, `adis-discover`,
//! `drone-fw` and `adis-controllers` (docs/architecture.md).
#![cfg_attr(not(test), warn(unused_crate_dependencies))]
#![forbid(unsafe_code)]

// Used by the binary only (src/main.rs is not linted for unused dependencies: it sees all of
// the library's too).
use adis_discover as _;
use clap as _;

pub mod camnode;
pub mod command;
pub mod demo;
pub mod fly;
pub mod http;
pub mod link_io;
pub mod navdata_tool;
pub mod ros2;
pub mod server;
pub mod viz;
pub mod vlab;
