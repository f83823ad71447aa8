//! A faithful AR.Drone 2.0 simulator (`adis sim`).
//!
//! [`drone::SimDrone`] is the sans-IO core: the stock firmware's network behaviour and a
//! rigid-body quadrotor ([`physics`]) driven by time and datagrams; tests drive it with a
//! manual clock. [`net`] binds it to real sockets (UDP 5554/5556, TCP 5559 and 5555, and a
//! ground-truth stream) in real time or faster; [`services`] adds the drone's telnet
//! ([`telnet`], [`shell`]) and FTP ([`ftp`]) on its in-memory filesystem ([`vfs`]).
#![cfg_attr(not(test), warn(unused_crate_dependencies))]

pub mod config;
pub mod drone;
pub mod ftp;
pub mod net;
pub mod physics;
pub mod services;
pub mod shell;
pub mod telnet;
pub mod vfs;
pub mod video;
pub mod video_shell;

pub use drone::{Phase, SimDrone, SimEvent, SimParams, Truth, Wind};
