//! `adis navdata decode|capture`: the drone's navdata stream, decoded from files or captured live.

use adis::navdata_tool::{capture, decode};
use anyhow::{Context, Result};
use clap::Subcommand;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Subcommand, Debug)]
pub enum NavdataCmd {
    /// Decode navdata packets: raw packet files or ADIS captures.
    Decode {
        /// Files to decode.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// One JSON object per packet instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Connect to a drone (the real handshake) and record its navdata.
    Capture {
        /// The drone's address: HOST or HOST:NAVDATA_PORT (default port 5554).
        #[arg(long)]
        drone: String,
        /// The drone's AT command port.
        #[arg(long, default_value_t = navdata::AT_PORT)]
        at_port: u16,
        /// Ask for full navdata (200 Hz, every option) instead of demo (15 Hz).
        #[arg(long)]
        full: bool,
        /// Capture file to write.
        #[arg(long)]
        out: PathBuf,
        /// Stop after N packets (default: until interrupted).
        #[arg(long)]
        count: Option<u64>,
        /// Give up after this many seconds without navdata (above 0, at most a year).
        #[arg(long, default_value = "5", allow_negative_numbers = true, value_parser = crate::cli::positive_seconds)]
        timeout: adis_common::units::Seconds,
    },
}

pub fn decode_cmd(files: &[PathBuf], json: bool) -> Result<ExitCode> {
    let mut failed = false;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    for path in files {
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) => {
                eprintln!("error: {}: {e}", path.display());
                failed = true;
                continue;
            }
        };
        for d in decode::decode_file(&bytes) {
            match d.result {
                Ok(mut v) => {
                    if let serde_json::Value::Object(m) = &mut v {
                        m.insert("file".into(), path.display().to_string().into());
                        m.insert("index".into(), d.index.into());
                        if let Some(t) = d.t_us {
                            m.insert("t_us".into(), t.into());
                        }
                    }
                    if json {
                        writeln!(out, "{v}")?;
                    } else {
                        writeln!(
                            out,
                            "{} packet {}{}",
                            path.display(),
                            d.index,
                            d.t_us
                                .map(|t| format!(" received at {t} us"))
                                .unwrap_or_default()
                        )?;
                        write!(out, "{}", decode::table(&v))?;
                    }
                }
                Err(e) => {
                    eprintln!("error: {}: packet {}: {e}", path.display(), d.index);
                    failed = true;
                }
            }
        }
    }
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

/// `adis navdata capture`.
pub fn capture_cmd(cmd: NavdataCmd) -> Result<ExitCode> {
    let NavdataCmd::Capture {
        drone,
        at_port,
        full,
        out,
        count,
        timeout,
    } = cmd
    else {
        anyhow::bail!("not a capture command");
    };
    let navdata_addr = capture::resolve(&drone, navdata::NAVDATA_PORT)?;
    let mut at_addr = navdata_addr;
    at_addr.set_port(at_port);
    let cfg = capture::CaptureConfig {
        navdata_addr,
        at_addr,
        full,
        count,
        silence_timeout: timeout.duration(),
    };
    let file =
        std::fs::File::create(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    eprintln!(
        "capturing {} navdata from {navdata_addr} (AT to {at_addr}) into {}",
        if full { "full" } else { "demo" },
        out.display()
    );
    let stats = capture::run(&cfg, &mut w, |s, phase| {
        eprintln!("  {phase}: {} packets ({} invalid)", s.packets, s.invalid);
    })?;
    w.flush()?;
    eprintln!(
        "done: {} packets ({} invalid), navdata {}",
        stats.packets,
        stats.invalid,
        if stats.configured {
            "configured"
        } else {
            "NOT configured (no ack)"
        }
    );
    Ok(ExitCode::SUCCESS)
}
