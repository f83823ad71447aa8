//! `adis record`: the lab's link traffic into an MCAP flight log.

use super::{close_log, log_path, open_log};
use adis_common::units::Seconds;
use adis_flightlog::{self as flightlog};
use anyhow::{Context, Result};
use navdata::link::session::Delivery;
use navdata::link::{self, LinkKey};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Options of `adis record`.
#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    /// Where to receive link datagrams (repeatable): e.g. 0.0.0.0:5571 for telemetry (the
    /// drones' `telemetry_to`), 127.0.0.1:5575 for fixes (a localization subscriber).
    #[arg(long, required = true)]
    listen: Vec<SocketAddr>,
    /// The lab key file (64 hex digits): only authenticated datagrams are recorded.
    #[arg(long)]
    key: PathBuf,
    /// The log file (default: logs/record-DATE-TIME.mcap).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Stop after this many seconds, at most a year (default: until Ctrl-C; Ctrl-C or SIGTERM
    /// also ends a timed run, the log finished).
    #[arg(long, value_parser = super::positive_seconds)]
    duration: Option<Seconds>,
    /// Seconds between status lines (0: none; at most a year).
    #[arg(long, default_value = "5")]
    status_every: Seconds,
    /// This recorder's link party id (the senders address their sessions to it).
    #[arg(long, default_value_t = 0x8200)]
    sender_id: u16,
}

/// `adis record`.
pub fn record_cmd(a: &RecordArgs) -> Result<ExitCode> {
    let key = LinkKey::from_file(&a.key)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the runtime")?;
    let path = log_path("record", a.out.as_deref(), false).unwrap_or_default();
    rt.block_on(async {
        let mut signals = super::Shutdown::listen();
        let mut socks = Vec::new();
        for l in &a.listen {
            socks.push(std::sync::Arc::new(
                tokio::net::UdpSocket::bind(l)
                    .await
                    .with_context(|| format!("cannot listen on {l}"))?,
            ));
        }
        let mut log = open_log(&path, "record")?;
        eprintln!(
            "record: listening on {}, recording to {}",
            a.listen
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            path.display()
        );
        let (tx, mut rx) = tokio::sync::mpsc::channel::<(usize, SocketAddr, Vec<u8>)>(1024);
        for (i, s) in socks.iter().enumerate() {
            let (tx, s) = (tx.clone(), s.clone());
            tokio::spawn(async move {
                let mut buf = vec![0u8; 2048];
                while let Ok((n, from)) = s.recv_from(&mut buf).await {
                    if tx
                        .send((i, from, buf.get(..n).unwrap_or(&[]).to_vec()))
                        .await
                        .is_err()
                    {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let deadline = a.duration.map(|d| Instant::now() + d.duration());
        let sleep_until = async move {
            match deadline {
                Some(d) => tokio::select! {
                    _ = tokio::time::sleep_until(d.into()) => {}
                    _ = signals.recv() => {}
                },
                None => signals.recv().await,
            }
        };
        tokio::pin!(sleep_until);
        // Each socket is a link party: the senders ask it for sessions.
        let mut parties = Vec::new();
        for _ in &socks {
            parties.push(
                adis::link_io::endpoint(&key, a.sender_id)
                    .context("reading /dev/urandom for the link")?,
            );
        }
        let start = Instant::now();
        let mut answer = vec![0u8; link::MAX_DATAGRAM];
        let mut rejected = 0u64;
        let mut last_status = Instant::now();
        loop {
            tokio::select! {
                _ = &mut sleep_until => break,
                d = rx.recv() => {
                    let Some((i, from, d)) = d else { break };
                    let Some(receiver) = parties.get_mut(i) else { continue };
                    let got = receiver.receive(&d, start.elapsed().as_micros() as u64, &mut answer);
                    if let (Some(n), Some(s)) = (got.answer, socks.get(i)) {
                        let _ = s.send_to(answer.get(..n).unwrap_or(&[]), from).await;
                    }
                    match got.outcome {
                        Ok(Delivery::Data(h, m)) | Ok(Delivery::Reply(h, m)) => {
                            log.record_link(flightlog::now_ns(), &h, &m)?
                        }
                        Ok(Delivery::Control(_)) => {}
                        Err(_) => rejected += 1,
                    }
                }
            }
            if a.status_every
                .nonzero()
                .is_some_and(|e| last_status.elapsed() >= e)
            {
                last_status = Instant::now();
                eprintln!(
                    "record: {:?}, {rejected} datagrams rejected (bad key, damaged or replayed)",
                    log.counts()
                );
            }
        }
        if rejected > 0 {
            eprintln!("record: {rejected} datagrams rejected (bad key, damaged or replayed)");
        }
        close_log(log, &path)
    })?;
    Ok(ExitCode::SUCCESS)
}
