//! The `adis` subcommands, one module each (`adis fly` in [`fly`], ...), and what several of them share: their flight-log files, Ctrl-C, the tokio runtime.

pub mod calibrate;
pub mod camera;
pub mod colour;
pub mod command;
pub mod console;
pub mod demo;
pub mod discover;
pub mod eval;
pub mod explain;
pub mod fly;
pub mod localize;
pub mod locate;
pub mod navdata;
pub mod plot;
pub mod record;
pub mod render;
pub mod ros2;
pub mod sim;
pub mod sim_camera;
pub mod viz;

use adis_flightlog::{self as flightlog, FlightLog};
use anyhow::{Context, Result};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// A flight log on a file.
pub type FileLog = FlightLog<BufWriter<File>>;

pub use adis_flightlog::recorder::log_path;

/// Creates the log file (and its directory) with the run's command line as metadata.
pub fn open_log(path: &Path, program: &str) -> Result<FileLog> {
    Ok(adis_flightlog::recorder::open_file(path, program, &[])?)
}

/// Finishes a log and says where it is.
pub fn close_log(log: FileLog, path: &Path) -> Result<()> {
    let counts = log.counts().clone();
    log.finish()
        .with_context(|| format!("cannot finish the flight log {}", path.display()))?;
    eprintln!(
        "{}",
        flightlog::recorder::describe(path, &flightlog::recorder::Recorded { counts, dropped: 0 })
    );
    Ok(())
}

/// Resolves on Ctrl-C (SIGINT) or SIGTERM: the end of a run that has no --duration, after
/// which the flight log is finished properly.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}

/// `--duration`, `--timeout` and every flag in seconds that must be above zero: the bounded
/// parser of `adis_common::units` (finite, above 0, at most one year).
pub fn positive_seconds(s: &str) -> std::result::Result<adis_common::units::Seconds, String> {
    let v: adis_common::units::Seconds = s.parse().map_err(|e| format!("{e}"))?;
    if v.is_zero() {
        return Err(adis_common::units::UnitError::Zero.to_string());
    }
    Ok(v)
}

/// Ctrl-C (SIGINT) and SIGTERM, listened to from the moment this is made (call it before
/// creating a flight log: a signal before it kills the process, a signal after it ends the
/// run and the log is finished). Needs a tokio runtime's context.
#[derive(Debug)]
pub struct Shutdown {
    #[cfg(unix)]
    signals: Option<(tokio::signal::unix::Signal, tokio::signal::unix::Signal)>,
}

impl Shutdown {
    /// Installs the handlers now (inside `rt.enter()` or a runtime).
    pub fn listen() -> Shutdown {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{signal, SignalKind};
            let signals = match (
                signal(SignalKind::interrupt()),
                signal(SignalKind::terminate()),
            ) {
                (Ok(i), Ok(t)) => Some((i, t)),
                _ => None,
            };
            Shutdown { signals }
        }
        #[cfg(not(unix))]
        Shutdown {}
    }

    /// Resolves on the first signal.
    pub async fn recv(&mut self) {
        #[cfg(unix)]
        if let Some((i, t)) = &mut self.signals {
            tokio::select! {
                _ = i.recv() => {}
                _ = t.recv() => {}
            }
            return;
        }
        shutdown_signal().await
    }
}

pub fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}
