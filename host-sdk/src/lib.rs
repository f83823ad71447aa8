//! # ADIS host SDK
//!
//! The host side of ADIS: today the navdata tools (`adis navdata decode|capture`); the
//! localization system, the drone simulator, discovery and the dashboard grow here (see the
//! issues and docs/).
#![forbid(unsafe_code)]

pub mod navdata_tool;
pub mod sim;
pub mod vision;
