//! # ADIS host SDK
//!
//! The host side of ADIS: today the navdata tools (`adis navdata decode|capture`), the
//! simulator (`adis sim`), host control (`adis fly`, [`fly`]) and reliable commands
//! (`adis command`, [`command`]), the localization server (`adis localize`, [`localize`]);
//! discovery and the dashboard grow here (see the issues and docs/).
#![forbid(unsafe_code)]

pub mod command;
pub mod fly;
pub mod localize;
pub mod navdata_tool;
pub mod sim;
