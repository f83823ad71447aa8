//! The localization server's IO shell (`adis localize`): camera sources in, the sans-IO
//! [`ServerCore`] in the middle (the reorder buffer, the pipeline, the output ticks, the
//! routing and sealing), PositionFix datagrams out on the authenticated ADIS link, at the
//! lab's `rate_hz`. Each drone gets the fixes of the markers it carries at its fix port; each
//! subscriber gets every marker's fixes.
//!
//! Sources: detection-level synthetic cameras over simulated drones (the ground truth of
//! `adis sim`, see docs/protocol/sim.md), each projecting the markers through its pinhole with
//! pixel noise and back to the floor, as [`adis_localize::eval_tracking`] does; local cameras
//! (`device`, `files`, `render`: frames captured and detected on a thread per camera,
//! [`adis_vision::live`]); remote camera nodes (`adis camera`) sending `CameraDetections`.
//!
//! Every decision is sans-IO, in [`adis_localize`] ([`ServerCore`] holds them all, and the
//! virtual-clock lab drives the same core): in which order frames are handled and when
//! fixes go out ([`adis_localize::schedule`]: the reorder buffer, the output ticks and the
//! latency figures), what the synthetic cameras see ([`adis_localize::synthetic`]), the
//! drones' altitudes and who gets which fixes ([`adis_localize::serve`]). This shell reads the clock (the server's
//! [`ServerTime`]: since `run` started), moves the bytes and calls them.

use adis_localize::config::{CameraSource, Lab};
use adis_localize::schedule::{Every, ServerTime};
use adis_localize::server_core::ServerCore;
use adis_vision::live::{spawn_capture, CaptureEvent};
use anyhow::{Context, Result};
use navdata::link::MarkerFix;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;
use tokio::sync::watch;

pub use adis_localize::serve::{marker_fixes, ALTITUDE_FRESH};

pub use adis_localize::server_core::{FixSource, ServerStats};

/// Runs the server until `stop` turns true; `status` gets a line every `status_every`.
pub async fn run(
    lab: Lab,
    stop: watch::Receiver<bool>,
    status_every: Option<Duration>,
    status: &(dyn Fn(&ServerStats) + Send + Sync),
) -> Result<ServerStats> {
    run_logged(lab, stop, status_every, status, &mut |_, _, _| Ok(())).await
}

/// The flight log's hook of [`run_logged`]: each output's wall-clock time (ns since the UNIX
/// epoch), its fixes and where each came from.
pub type FixesHook<'a> = dyn FnMut(u64, &[MarkerFix], &[FixSource]) -> Result<()> + Send + 'a;

/// The server's clock: [`ServerTime`] since its epoch.
#[derive(Debug, Clone, Copy)]
struct Clock {
    epoch: Instant,
}

impl Clock {
    fn now(&self) -> ServerTime {
        self.at(Instant::now())
    }

    fn at(&self, t: Instant) -> ServerTime {
        ServerTime::from_elapsed(t.saturating_duration_since(self.epoch))
    }

    fn instant(&self, t: ServerTime) -> tokio::time::Instant {
        tokio::time::Instant::from_std(self.epoch + t.since_epoch())
    }
}

/// [`run`], handing every output tick's fixes (all markers, before they are split per drone)
/// to `on_fixes` with the tick's wall-clock time in ns since the UNIX epoch and where each fix
/// came from (its newest measurement's capture time, camera and frame index, in the same
/// order): the flight log's hook. An error from it stops the server.
pub async fn run_logged(
    lab: Lab,
    mut stop: watch::Receiver<bool>,
    status_every: Option<Duration>,
    status: &(dyn Fn(&ServerStats) + Send + Sync),
    on_fixes: &mut FixesHook<'_>,
) -> Result<ServerStats> {
    // The epoch comes before the capture threads start: their first frames are not older.
    let clock = Clock {
        epoch: Instant::now(),
    };
    if let Some(c) = lab
        .cameras
        .iter()
        .find(|c| matches!(c.source, CameraSource::Kinect { .. }))
    {
        anyhow::bail!(
            "camera {}: source \"kinect\": real Kinects are not wired to the server yet (the `kinect` feature gives adis_vision::kinect as a DepthSource; docs/depth.md)",
            c.id
        );
    }
    let sock = UdpSocket::bind("0.0.0.0:0")
        .await
        .context("cannot open the server's UDP socket")?;
    let truth_sock = UdpSocket::bind("0.0.0.0:0")
        .await
        .context("cannot open the ground-truth socket")?;
    // Local cameras: a capture thread each.
    let capture_stop = Arc::new(AtomicBool::new(false));
    let _stop_captures = StopOnDrop(capture_stop.clone());
    let (cap_tx, mut cap_rx) = tokio::sync::mpsc::unbounded_channel::<CaptureEvent>();
    for (ci, cam) in lab.cameras.iter().enumerate() {
        if let CameraSource::Local(live) = &cam.source {
            let tx = cap_tx.clone();
            let what = spawn_capture(
                ci,
                (**live).clone(),
                false,
                capture_stop.clone(),
                move |ev| tx.send(ev).is_ok(),
            )
            .map_err(|e| {
                let cause =
                    std::error::Error::source(&e).map_or(String::new(), |s| format!(": {s}"));
                anyhow::anyhow!("camera {}: cannot open its source: {e}{cause}", cam.id)
            })?;
            eprintln!("localize: camera {}: {what}", cam.id);
        }
    }
    drop(cap_tx);
    let mut captures_open = lab
        .cameras
        .iter()
        .any(|c| matches!(c.source, CameraSource::Local(_)));
    // Remote camera nodes.
    let has_remote = lab
        .cameras
        .iter()
        .any(|c| matches!(c.source, CameraSource::Remote { .. }));
    let remote_sock = match (has_remote, lab.camera_listen) {
        (true, Some(a)) => Some(
            UdpSocket::bind(a)
                .await
                .with_context(|| format!("cannot listen for camera nodes on {a}"))?,
        ),
        _ => None,
    };
    // The drones' telemetry: their altitudes.
    let telemetry_sock = match lab.telemetry_listen {
        Some(a) => Some(
            UdpSocket::bind(a)
                .await
                .with_context(|| format!("cannot listen for telemetry on {a}"))?,
        ),
        None => None,
    };
    let mut rx_tel = [0u8; 2048];
    // A restarted sender must not look like a replay: start from the wall clock.
    let first = navdata::link::wall_clock_first_seq();
    let mut core = ServerCore::new(lab, clock.now(), first);
    let mut status_due = status_every.map(|every| Every::starting(every, clock.now()));
    let mut rx = [0u8; 2048];
    let mut rx_node = [0u8; 2048];
    loop {
        tokio::select! {
            _ = stop.changed() => if *stop.borrow() { break; },
            r = truth_sock.recv_from(&mut rx) => {
                if let Ok((n, from)) = r {
                    core.truth_datagram(from, rx.get(..n).unwrap_or(&[]));
                }
                continue;
            }
            ev = cap_rx.recv(), if captures_open => match ev {
                Some(CaptureEvent::Frame(f)) => {
                    // The source's time of the frame (its arrival from the source until the
                    // sources stamp capture times), and its arrival here.
                    core.local_frame(
                        f.camera,
                        clock.at(f.captured),
                        clock.now(),
                        f.frame_seq,
                        &f.detections,
                    );
                }
                Some(CaptureEvent::Failed { camera, error }) => {
                    core.camera_failed(camera, &error);
                    continue;
                }
                Some(CaptureEvent::Ended { camera }) => {
                    core.camera_ended(camera);
                    continue;
                }
                None => {
                    captures_open = false;
                    continue;
                }
            },
            r = recv_opt(telemetry_sock.as_ref(), &mut rx_tel) => {
                if let Ok((n, _)) = r {
                    core.telemetry_datagram(clock.now(), rx_tel.get(..n).unwrap_or(&[]));
                }
                continue;
            }
            r = recv_opt(remote_sock.as_ref(), &mut rx_node) => {
                let arrived = clock.now();
                let Ok((n, _from)) = r else { continue };
                if !core.node_datagram(arrived, rx_node.get(..n).unwrap_or(&[])) {
                    continue;
                }
            }
            _ = tokio::time::sleep_until(clock.instant(core.deadline())) => {}
        }
        let now = clock.now();
        let Some(out) = core.poll(now) else { continue };
        for a in &out.truth_subscriptions {
            let _ = truth_sock.send_to(b"sub", a).await;
        }
        if !out.markers.is_empty() {
            on_fixes(adis_flightlog::now_ns(), &out.markers, &out.sources)?;
            core.logged(out.markers.len() as u64);
        }
        let mut sent = Vec::with_capacity(out.datagrams.len());
        for d in &out.datagrams {
            sent.push(sock.send_to(&d.bytes, d.to).await.is_ok());
        }
        let at = clock.now();
        core.cycle_sent(&out, &sent, at);
        if status_due.as_mut().is_some_and(|e| e.due(at)) {
            status(core.stats());
        }
    }
    Ok(core.finish())
}

/// Sets the flag when dropped (stops the capture threads however `run` ends).
#[derive(Debug)]
struct StopOnDrop(Arc<AtomicBool>);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

async fn recv_opt(
    sock: Option<&UdpSocket>,
    buf: &mut [u8],
) -> std::io::Result<(usize, SocketAddr)> {
    match sock {
        Some(s) => s.recv_from(buf).await,
        None => std::future::pending().await,
    }
}
