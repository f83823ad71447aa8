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
use adis_vision::live::{
    replay_turns, spawn_capture_with, CaptureEvent, CaptureOptions, CapturedFrame,
};
use adis_vision::queue::{capture_queue, CaptureReceiver, TryRecv};
use adis_vision::record::FrameRecorder;
use adis_vision::stamp::StampMapper;
use anyhow::{Context, Result};
use navdata::link::MarkerFix;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;
use tokio::sync::watch;

pub use adis_localize::serve::{marker_fixes, ALTITUDE_FRESH};

pub use adis_localize::server_core::{FixSource, RemoteClock, ServerStats};

/// Frames waiting for the disk while recording (beyond: dropped and counted).
pub const RECORD_QUEUE_FRAMES: usize = 64;

/// How long a lab of recordings waits for its cameras' first frames (beyond: the server's
/// clock starts at the server's start, as with live cameras).
pub const REPLAY_START_WAIT: Duration = Duration::from_secs(60);

/// Events waiting between the local cameras' capture threads and the server, per camera.
pub const CAPTURE_QUEUE_PER_CAMERA: usize = 4;

/// The capture time of a local camera's frame on the server's clock whose epoch is `epoch`:
/// its capture stamp mapped by `mapper` (the arrival is `f.captured`). What the
/// capture-time scheduler takes as a frame's `captured` time.
pub fn capture_time(epoch: Instant, mapper: &mut StampMapper, f: &CapturedFrame) -> ServerTime {
    ServerTime::from_elapsed(f.capture_instant(mapper).saturating_duration_since(epoch))
}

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
    stop: watch::Receiver<bool>,
    status_every: Option<Duration>,
    status: &(dyn Fn(&ServerStats) + Send + Sync),
    on_fixes: &mut FixesHook<'_>,
) -> Result<ServerStats> {
    run_recorded(lab, stop, status_every, status, on_fixes, None).await
}

/// What the server refuses of `lab`'s cameras when it starts, checked without opening a device
/// or a socket (`adis localize --check` runs it, and the server before it opens anything):
/// a real Kinect (not read by the server yet), a source kind this build lacks, a recording
/// without frames or with a bad `timestamps.txt`, a device path that is no device
/// ([`adis_vision::live::check_source`]). The error names the camera. Returns the warnings,
/// each naming its camera: a `device` that does not exist on this computer (the run fails to
/// open it unless it is plugged in by then).
pub fn check_lab(lab: &Lab) -> Result<Vec<String>> {
    let mut warnings = Vec::new();
    for c in &lab.cameras {
        match &c.source {
            CameraSource::Kinect { .. } => anyhow::bail!(
                "camera {}: source \"kinect\": real Kinects are not wired to the server yet (the `kinect` feature gives adis_vision::kinect as a DepthSource; docs/depth.md)",
                c.id
            ),
            CameraSource::Local(live) => {
                let w = adis_vision::live::check_source(live).map_err(|e| {
                    let cause =
                        std::error::Error::source(&e).map_or(String::new(), |s| format!(": {s}"));
                    anyhow::anyhow!(
                        "camera {} (source \"{}\"): cannot open its source: {e}{cause}",
                        c.id,
                        c.source_name()
                    )
                })?;
                warnings.extend(w.into_iter().map(|w| {
                    format!("camera {} (source \"{}\"): {w}", c.id, c.source_name())
                }));
            }
            CameraSource::Synthetic { .. }
            | CameraSource::SyntheticDepth { .. }
            | CameraSource::Remote { .. } => {}
        }
    }
    Ok(warnings)
}

/// [`run_logged`], also recording every local camera's frames into `record_frames`: a folder
/// `cam<ID>` per camera with its PNG frames and `timestamps.txt`, one time origin for all
/// (the earliest frame), so the folders replay in step as `files` cameras.
pub async fn run_recorded(
    lab: Lab,
    mut stop: watch::Receiver<bool>,
    status_every: Option<Duration>,
    status: &(dyn Fn(&ServerStats) + Send + Sync),
    on_fixes: &mut FixesHook<'_>,
    record_frames: Option<&std::path::Path>,
) -> Result<ServerStats> {
    // The epoch comes before the capture threads start: their first frames are not older.
    let mut clock = Clock {
        epoch: Instant::now(),
    };
    for w in check_lab(&lab)? {
        eprintln!("localize: warning: {w}");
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
    // Bounded: replayed recordings wait for room, live cameras drop their oldest frame.
    let cap_notify = Arc::new(tokio::sync::Notify::new());
    let (cap_tx, cap_rx) = capture_queue(CAPTURE_QUEUE_PER_CAMERA * lab.cameras.len().max(1), {
        let n = cap_notify.clone();
        move || n.notify_one()
    });
    // Every replayed recording on one replay clock, in step by capture time.
    let locals: Vec<&adis_vision::live::LiveCamera> = lab
        .cameras
        .iter()
        .filter_map(|c| match &c.source {
            CameraSource::Local(l) => Some(&**l),
            _ => None,
        })
        .collect();
    // The frames' capture stamps onto the server's clock (replayed recordings: by the shared
    // replay clock).
    let (replay_clock, turns) = replay_turns(&locals, lab.replay);
    let mut stamps = StampMapper::for_replay(replay_clock.clone());
    let mut turns = turns.into_iter();
    let recorder = match record_frames {
        Some(dir) => {
            let dirs = lab
                .cameras
                .iter()
                .filter(|c| matches!(c.source, CameraSource::Local(_)))
                .map(|c| dir.join(format!("cam{}", c.id)))
                .collect();
            let r = FrameRecorder::start_live(dirs, RECORD_QUEUE_FRAMES)
                .with_context(|| format!("cannot record the frames into {}", dir.display()))?;
            Some(Arc::new(std::sync::Mutex::new(r)))
        }
        None => None,
    };
    let mut local_index = 0;
    for (ci, cam) in lab.cameras.iter().enumerate() {
        if let CameraSource::Local(live) = &cam.source {
            let tx = cap_tx.clone();
            let replay = live.source.is_replay();
            let (rec, rk) = (recorder.clone(), local_index);
            local_index += 1;
            let what = spawn_capture_with(
                ci,
                (**live).clone(),
                CaptureOptions {
                    keep_frames: recorder.is_some(),
                    replay: turns.next().flatten(),
                },
                capture_stop.clone(),
                move |ev| {
                    if let (Some(r), CaptureEvent::Frame(f)) = (&rec, &ev) {
                        if let (Some(frame), Ok(mut r)) = (&f.frame, r.lock()) {
                            r.offer(rk, f.frame_index, f.stamp, f.captured, frame.clone());
                        }
                    }
                    if replay {
                        tx.send_wait(ev)
                    } else {
                        tx.send_latest(ev)
                    }
                },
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
    // A lab of recordings only ends its run when they have all ended (two periods later, so
    // the last frames still make their cycle).
    let all_replays = lab
        .cameras
        .iter()
        .all(|c| matches!(&c.source, CameraSource::Local(l) if l.source.is_replay()));
    let mut replays_ended: Option<ServerTime> = None;
    let rate_hz = lab.rate_hz;
    let n_cameras = lab.cameras.len();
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
    // A new run of the server's link party: nothing of an earlier run is taken by anyone.
    let link_seed = navdata::link::os_seed().context("reading /dev/urandom for the link")?;
    // A lab of recordings only: the server's clock starts with the replay (when every camera
    // has its first frame), so that the capture times, the ticks and hence the fixes are
    // the same on every run, at any replay speed and under any load.
    // The output ticks' grid starts there too, at 0: not when this loop noticed the start,
    // a few ms later on a loaded machine, which moved the ticks against the capture times
    // and put a frame 6.3 ms after a tick into that tick on one run and not on another.
    let mut grid_start = None;
    if all_replays && captures_open {
        let waited = Instant::now();
        while replay_clock.start().is_none() && waited.elapsed() < REPLAY_START_WAIT {
            if *stop.borrow() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        if let Some(start) = replay_clock.start() {
            clock = Clock { epoch: start };
            grid_start = Some(ServerTime::from_us(0));
        }
    }
    let mut core = ServerCore::new(lab, grid_start.unwrap_or_else(|| clock.now()), link_seed);
    let mut status_due = status_every.map(|every| Every::starting(every, clock.now()));
    let mut rx = [0u8; 2048];
    let mut rx_node = [0u8; 2048];
    let mut rx_fix = [0u8; 2048];
    loop {
        if replays_ended.is_some_and(|t| {
            clock.now().saturating_since(t) > Duration::from_secs_f64(2.0 / rate_hz)
        }) {
            break;
        }
        tokio::select! {
            _ = stop.changed() => if *stop.borrow() { break; },
            r = truth_sock.recv_from(&mut rx) => {
                if let Ok((n, from)) = r {
                    core.truth_datagram(from, rx.get(..n).unwrap_or(&[]));
                }
                continue;
            }
            ev = next_capture(&cap_rx, &cap_notify), if captures_open => match ev {
                Some(CaptureEvent::Frame(f)) => {
                    // The frame's capture time (its source's stamp on the server's clock),
                    // and its arrival here.
                    core.local_frame(
                        f.camera,
                        capture_time(clock.epoch, &mut stamps, &f),
                        clock.now(),
                        f.frame_index,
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
                    if all_replays {
                        replays_ended = Some(clock.now());
                    }
                    continue;
                }
            },
            r = sock.recv_from(&mut rx_fix) => {
                // The drones' and subscribers' answers to the fixes' Hellos, and the drones'
                // time exchange (a Welcome or a TimeReply goes back at once).
                if let Ok((n, from)) = r {
                    let got = core.fix_answer(clock.now(), rx_fix.get(..n).unwrap_or(&[]));
                    if let Some(a) = got.answer {
                        let _ = sock.send_to(&a, from).await;
                    }
                }
                continue;
            }
            r = recv_opt(telemetry_sock.as_ref(), &mut rx_tel) => {
                if let Ok((n, from)) = r {
                    let got = core.telemetry_datagram(clock.now(), rx_tel.get(..n).unwrap_or(&[]));
                    if let (Some(a), Some(t)) = (got.answer, telemetry_sock.as_ref()) {
                        let _ = t.send_to(&a, from).await;
                    }
                }
                continue;
            }
            r = recv_opt(remote_sock.as_ref(), &mut rx_node) => {
                let arrived = clock.now();
                let Ok((n, from)) = r else { continue };
                let got = core.node_datagram(arrived, rx_node.get(..n).unwrap_or(&[]));
                if let (Some(a), Some(s)) = (&got.answer, remote_sock.as_ref()) {
                    let _ = s.send_to(a, from).await;
                }
                if !got.accepted {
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
        core.shell_counts(
            dropped_per_camera(&cap_rx, n_cameras),
            recorder
                .as_ref()
                .and_then(|r| r.lock().ok().map(|r| r.status())),
        );
        if status_due.as_mut().is_some_and(|e| e.due(at)) {
            status(core.stats());
        }
    }
    core.shell_counts(dropped_per_camera(&cap_rx, n_cameras), None);
    let mut stats = core.finish();
    if let Some(r) = &recorder {
        // The cameras stop first: the recording ends with the run.
        capture_stop.store(true, Ordering::Relaxed);
        let mut r = r
            .lock()
            .map_err(|_| anyhow::anyhow!("the frame recorder's lock is poisoned"))?;
        stats.record = Some(r.finish_in_place().context("cannot finish the recording")?);
    } else {
        stats.record = None;
    }
    Ok(stats)
}

/// The next event of the local cameras (`None`: every capture thread has ended).
async fn next_capture(rx: &CaptureReceiver, notify: &tokio::sync::Notify) -> Option<CaptureEvent> {
    loop {
        match rx.try_recv() {
            TryRecv::Event(e) => return Some(e),
            TryRecv::Closed => return None,
            TryRecv::Empty => notify.notified().await,
        }
    }
}

/// Frames dropped per camera, in lab order.
fn dropped_per_camera(rx: &CaptureReceiver, cameras: usize) -> Vec<u64> {
    let mut d = rx.dropped();
    d.resize(cameras, 0);
    d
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
