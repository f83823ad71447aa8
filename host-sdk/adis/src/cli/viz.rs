//! `adis viz`: the dashboard ([`adis::viz`]).

use super::runtime;
use adis::viz;
use adis_localize::config;
use anyhow::{Context, Result};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

/// Options of `adis viz`.
#[derive(clap::Args, Debug)]
pub struct VizArgs {
    /// The lab file (cameras, zones, drones; docs/localization.md).
    #[arg(long)]
    lab: PathBuf,
    /// The web server's address.
    #[arg(long, default_value = "127.0.0.1:8750")]
    http: SocketAddr,
    /// Where the localization server's fixes arrive (default: the lab's first subscriber).
    #[arg(long)]
    fixes_listen: Option<SocketAddr>,
    /// Where the drones' telemetry arrives (their `telemetry_to`).
    #[arg(long, default_value = "0.0.0.0:5571")]
    telemetry_listen: SocketAddr,
    /// A drone's command address, ID=HOST:PORT (default: its fixes_to address, port 5572).
    #[arg(long = "commands", value_parser = parse_commands)]
    commands: Vec<(u16, SocketAddr)>,
    /// This dashboard's link sender id (0x8000 and up are host tools).
    #[arg(long, default_value_t = viz::DEFAULT_SENDER_ID)]
    sender_id: u16,
    /// A host name the page is opened by (repeatable), besides the server's addresses and
    /// localhost: any other `Host` is refused (421; docs/security.md, DNS rebinding).
    #[arg(long = "allow-host", value_name = "NAME")]
    allow_hosts: Vec<String>,
    #[command(flatten)]
    log: LogArgs,
}

/// The flight log options of `adis viz` and `adis demo`.
#[derive(clap::Args, Debug)]
pub struct LogArgs {
    /// The flight log: fixes and telemetry received, commands sent and answered (MCAP;
    /// default logs/PROGRAM-DATE-TIME.mcap).
    #[arg(long, conflicts_with = "no_log")]
    log: Option<PathBuf>,
    /// Record no flight log.
    #[arg(long)]
    no_log: bool,
}

impl LogArgs {
    pub fn path(&self, program: &str) -> Option<PathBuf> {
        adis_flightlog::recorder::log_path(program, self.log.as_deref(), self.no_log)
    }
}

pub fn parse_commands(s: &str) -> Result<(u16, SocketAddr), String> {
    let (id, addr) = s
        .split_once('=')
        .ok_or_else(|| format!("expected ID=HOST:PORT, got {s:?}"))?;
    let id = id
        .trim()
        .parse::<u16>()
        .map_err(|_| format!("{id:?} is not a drone id"))?;
    let addr = addr
        .trim()
        .parse::<SocketAddr>()
        .map_err(|_| format!("{addr:?} is not HOST:PORT"))?;
    Ok((id, addr))
}

/// `adis viz`.
pub fn viz_cmd(a: &VizArgs) -> Result<ExitCode> {
    let lab = config::load(&a.lab)?;
    anyhow::ensure!(
        a.sender_id >= 0x8000,
        "--sender-id must be 0x8000 (32768) or above: lower ids are the server and the drones"
    );
    let fixes_listen = match (a.fixes_listen, lab.subscribers.first()) {
        (Some(f), _) => f,
        (None, Some(s)) => *s,
        (None, None) => anyhow::bail!(
            "{}: no [server] subscribers, so the server sends the dashboard no fixes: add one (e.g. \"127.0.0.1:5575\") or give --fixes-listen",
            a.lab.display()
        ),
    };
    let commands: HashMap<u16, SocketAddr> = a.commands.iter().copied().collect();
    for id in commands.keys() {
        anyhow::ensure!(
            lab.drones.iter().any(|d| d.id == *id),
            "--commands {id}=...: the lab has no drone {id}"
        );
    }
    let title = format!("ADIS dashboard: {}", a.lab.display());
    let log_path = a.log.path("viz");
    let recorder = match &log_path {
        Some(p) => Some(adis_flightlog::recorder::record_to_file(
            p,
            "viz",
            &[(
                "lab_toml",
                std::fs::read_to_string(&a.lab).unwrap_or_default(),
            )],
        )?),
        None => None,
    };
    let tap = recorder
        .as_ref()
        .map_or_else(adis_flightlog::Tap::none, |r| r.tap());
    tap.value(
        adis_flightlog::topic::CARRIERS,
        &adis_flightlog::schema::CARRIERS,
        adis_flightlog::carriers_value(lab.drones.iter().map(|d| (d.id, d.markers.as_slice()))),
    );
    let cfg = viz::VizConfig {
        http: a.http,
        fixes_listen,
        telemetry_listen: a.telemetry_listen,
        key: lab.key.clone(),
        sender_id: a.sender_id,
        layout: viz::layout_of(&lab, &commands, &title),
        policy: navdata::reliable::RetryPolicy::default(),
        allowed_hosts: a.allow_hosts.clone(),
        tap,
    };
    let result = runtime()?.block_on(async {
        let v = viz::bind(cfg).await?;
        println!("dashboard: {}", v.url()?);
        println!(
            "fixes on {fixes_listen}, telemetry on {}; Ctrl-C stops{}",
            a.telemetry_listen,
            log_path
                .as_ref()
                .map_or(String::new(), |p| format!("; recording to {}", p.display()))
        );
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            crate::cli::shutdown_signal().await;
            let _ = tx.send(true);
        });
        v.run(rx).await
    });
    // The log is finished also when the dashboard failed: what it recorded stays readable.
    if let (Some(r), Some(p)) = (recorder, &log_path) {
        let (_, done) = r
            .finish()
            .with_context(|| format!("cannot finish the flight log {}", p.display()))?;
        eprintln!("{}", adis_flightlog::recorder::describe(p, &done));
    }
    result?;
    Ok(ExitCode::SUCCESS)
}
