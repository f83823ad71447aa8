//! The localization server's IO shell (`adis localize`): camera sources in, the sans-IO
//! [`Pipeline`] in the middle, PositionFix datagrams out on the authenticated ADIS link, at
//! the camera rate. Each drone gets the fixes of the markers it carries at its fix port; each
//! subscriber gets every marker's fixes.
//!
//! Sources: detection-level synthetic cameras over simulated drones (the ground truth of
//! `adis sim`, see docs/protocol/sim.md), each projecting the markers through its pinhole with
//! pixel noise and back to the floor, as [`adis_localize::eval_tracking`] does; local cameras
//! (`device`, `files`, `render`: frames captured and detected on a thread per camera,
//! [`adis_vision::live`]); remote camera nodes (`adis camera`) sending `CameraDetections`.
//!
//! Every decision is sans-IO, in [`adis_localize`]: when a cycle runs and which frames it
//! uses ([`adis_localize::schedule`], with the cycle policy and the latency figures), what
//! the synthetic cameras see ([`adis_localize::synthetic`]), the drones' altitudes and who
//! gets which fixes ([`adis_localize::serve`]). This shell reads the clock (the server's
//! [`ServerTime`]: since `run` started), moves the bytes and calls them.

use adis_localize::config::{CameraSource, Lab};
use adis_localize::pipeline::Pipeline;
use adis_localize::schedule::{Action, Every, Scheduler, ServerTime};
use adis_localize::serve::{route, Altitudes};
use adis_localize::synthetic::{SyntheticCameras, TruthTable, SERVER_SEED};
use adis_vision::live::{
    replay_turns, spawn_capture_with, CaptureEvent, CaptureOptions, CapturedFrame,
};
use adis_vision::queue::{capture_queue, CaptureReceiver, TryRecv};
use adis_vision::record::{FrameRecorder, RecordStatus};
use adis_vision::stamp::StampMapper;
use anyhow::{Context, Result};
use navdata::link::{self, MarkerFix, Message, PositionFix};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;
use tokio::sync::watch;

pub use adis_localize::serve::{marker_fixes, ALTITUDE_FRESH};

/// Counters of a run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ServerStats {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles late by more than one period (skipped ticks).
    pub late_cycles: u64,
    /// Datagrams sent.
    pub datagrams: u64,
    /// Marker fixes sent (a marker in one datagram counts once).
    pub fixes: u64,
    /// Detections per camera, in lab order.
    pub detections: Vec<u64>,
    /// Confirmed tracks now.
    pub tracks: usize,
    /// Tracks confirmed so far.
    pub births: u64,
    /// Tracks dropped so far (a hand-over counts one).
    pub deaths: u64,
    /// Declared ids handed from a coasting track to a new one so far (a marker back where
    /// its prediction did not expect it: docs/localization.md).
    pub handovers: u64,
    /// Frame to last datagram of the cycle, microseconds: p50, p99, max (of the whole run).
    /// With frame cameras: from the arrival of the cycle's newest frame (detection included
    /// for local cameras); synthetic cameras only: from the start of the cycle.
    pub latency_us: [u64; 3],
    /// Age of the cycle's oldest frame when its last datagram left, microseconds: p50, p99,
    /// max (cameras are not synchronized: up to a frame period more than `latency_us`).
    pub oldest_frame_us: [u64; 3],
    /// Frames received per camera, in lab order (synthetic cameras: 0).
    pub frames: Vec<u64>,
    /// Frames that failed per camera (capture or decode errors, wrong size).
    pub camera_errors: Vec<u64>,
    /// The last camera error, with the camera id.
    pub last_camera_error: Option<String>,
    /// Camera node datagrams refused (bad MAC, replays, unknown camera id, malformed).
    pub remote_rejected: u64,
    /// Cycle rate over the run, Hz.
    pub rate_hz: f64,
    /// Telemetry datagrams accepted (their altitudes correct the drones' markers).
    pub telemetry: u64,
    /// Telemetry datagrams refused (bad MAC, replays, malformed, not telemetry).
    pub telemetry_rejected: u64,
    /// Frames of live local cameras dropped before the server took them (it was behind),
    /// per camera in lab order; replayed recordings wait instead.
    pub frames_dropped: Vec<u64>,
    /// Recording the local cameras' frames (`adis localize --record-frames`): frames written
    /// and dropped (a slow disk) per local camera, write errors.
    pub record: Option<RecordStatus>,
}

/// Frames waiting for the disk while recording (beyond: dropped and counted).
pub const RECORD_QUEUE_FRAMES: usize = 64;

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
    run_logged(lab, stop, status_every, status, &mut |_, _| Ok(())).await
}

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

/// [`run`], handing every cycle's fixes (all markers, before they are split per drone) to
/// `on_fixes` with the cycle's wall-clock time in ns since the UNIX epoch: the flight log's
/// hook. An error from it stops the server.
pub async fn run_logged(
    lab: Lab,
    stop: watch::Receiver<bool>,
    status_every: Option<Duration>,
    status: &(dyn Fn(&ServerStats) + Send + Sync),
    on_fixes: &mut (dyn FnMut(u64, &[MarkerFix]) -> Result<()> + Send),
) -> Result<ServerStats> {
    run_recorded(lab, stop, status_every, status, on_fixes, None).await
}

/// [`run_logged`], also recording every local camera's frames into `record_frames`: a folder
/// `cam<ID>` per camera with its PNG frames and `timestamps.txt`, one time origin for all
/// (the earliest frame), so the folders replay in step as `files` cameras.
pub async fn run_recorded(
    lab: Lab,
    mut stop: watch::Receiver<bool>,
    status_every: Option<Duration>,
    status: &(dyn Fn(&ServerStats) + Send + Sync),
    on_fixes: &mut (dyn FnMut(u64, &[MarkerFix]) -> Result<()> + Send),
    record_frames: Option<&std::path::Path>,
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
    let mut truth = TruthTable::for_lab(&lab);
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
    // (A capture-time scheduler maps the frames' stamps onto the server's clock with
    // `capture_time(epoch, &mut StampMapper::for_replay(replay_clock), &frame)`.)
    let (_replay_clock, turns) = replay_turns(&locals, lab.replay);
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
    let mut node_rx = link::Receiver::<32>::new(lab.key.clone());
    // The drones' telemetry: their altitudes.
    let telemetry_sock = match lab.telemetry_listen {
        Some(a) => Some(
            UdpSocket::bind(a)
                .await
                .with_context(|| format!("cannot listen for telemetry on {a}"))?,
        ),
        None => None,
    };
    let mut telemetry_rx = link::Receiver::<32>::new(lab.key.clone());
    let mut altitudes = Altitudes::new();
    let mut rx_tel = [0u8; 2048];

    let mut pipeline = Pipeline::for_lab(&lab);
    let mut synthetic = SyntheticCameras::for_lab(&lab, SERVER_SEED);
    // A restarted sender must not look like a replay: start from the wall clock.
    let first = navdata::link::wall_clock_first_seq();
    let mut sender = link::Sender::new(lab.sender_id, first);
    let mut sched = Scheduler::for_lab(&lab, clock.now());
    let mut status_due = status_every.map(|every| Every::starting(every, clock.now()));
    let mut stats = ServerStats {
        detections: vec![0; lab.cameras.len()],
        frames: vec![0; lab.cameras.len()],
        camera_errors: vec![0; lab.cameras.len()],
        ..ServerStats::default()
    };
    let mut buf = vec![0u8; link::MAX_DATAGRAM];
    let mut rx = [0u8; 2048];
    let mut rx_node = [0u8; 2048];
    loop {
        if replays_ended.is_some_and(|t| {
            clock.now().saturating_since(t) > Duration::from_secs_f64(2.0 / lab.rate_hz)
        }) {
            break;
        }
        tokio::select! {
            _ = stop.changed() => if *stop.borrow() { break; },
            r = truth_sock.recv_from(&mut rx) => {
                if let Ok((n, from)) = r {
                    truth.datagram(from, rx.get(..n).unwrap_or(&[]));
                }
                continue;
            }
            ev = next_capture(&cap_rx, &cap_notify), if captures_open => match ev {
                Some(CaptureEvent::Frame(f)) => {
                    sched.local_frame(f.camera, clock.at(f.captured), &f.detections);
                }
                Some(CaptureEvent::Failed { camera, error }) => {
                    if let Some(c) = stats.camera_errors.get_mut(camera) {
                        *c += 1;
                    }
                    let id = lab.cameras.get(camera).map_or(0, |c| c.id);
                    stats.last_camera_error = Some(format!("camera {id}: {error}"));
                    continue;
                }
                Some(CaptureEvent::Ended { camera }) => {
                    sched.camera_ended(camera);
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
            r = recv_opt(telemetry_sock.as_ref(), &mut rx_tel) => {
                let Ok((n, _)) = r else { continue };
                let accepted = match telemetry_rx.receive(rx_tel.get(..n).unwrap_or(&[])) {
                    Ok((_, Message::Telemetry(t))) => altitudes.telemetry(clock.now(), &t),
                    _ => false,
                };
                if accepted {
                    stats.telemetry += 1;
                } else {
                    stats.telemetry_rejected += 1;
                }
                continue;
            }
            r = recv_opt(remote_sock.as_ref(), &mut rx_node) => {
                let arrived = clock.now();
                let Ok((n, _from)) = r else { continue };
                match node_rx.receive(rx_node.get(..n).unwrap_or(&[])) {
                    Ok((_, Message::CameraDetections(d))) => {
                        if sched.remote_frame(arrived, &d).is_err() {
                            stats.remote_rejected += 1;
                            continue;
                        }
                    }
                    _ => {
                        stats.remote_rejected += 1;
                        continue;
                    }
                }
            }
            _ = tokio::time::sleep_until(clock.instant(sched.deadline())) => {}
        }
        let now = clock.now();
        let mut cycle = match sched.poll(now) {
            Action::Wait { .. } => continue,
            Action::Cycle(c) => c,
        };
        for a in truth.subscribe_due(now) {
            let _ = truth_sock.send_to(b"sub", a).await;
        }
        let t_us = cycle.timestamp_us;
        // The synthetic cameras' detections, then the frame cameras'.
        let seen = synthetic.capture(cycle.time, &truth.positions());
        let mut dets = seen.detections;
        dets.append(&mut cycle.detections);
        // Each drone's markers at its altitude, while its telemetry is fresh.
        if telemetry_sock.is_some() {
            for (m, h) in altitudes.marker_heights(now, &lab.drones) {
                pipeline.set_marker_height(m, h);
            }
        }
        let fixes = pipeline.step_depth(t_us, &dets, &seen.depth_detections);
        let markers = marker_fixes(&fixes, t_us);
        if !markers.is_empty() {
            on_fixes(adis_flightlog::now_ns(), &markers)?;
        }
        for out in route(&lab, &markers) {
            let n_markers = out.markers.len() as u64;
            if let Ok(n) = sender.seal(
                &lab.key,
                &Message::PositionFix(PositionFix {
                    markers: out.markers,
                }),
                &mut buf,
            ) {
                if sock
                    .send_to(buf.get(..n).unwrap_or(&[]), out.to)
                    .await
                    .is_ok()
                {
                    stats.datagrams += 1;
                    stats.fixes += n_markers;
                }
            }
        }
        let sent = clock.now();
        sched.cycle_sent(&cycle, sent);
        stats.tracks = fixes.len();
        let (b, d) = pipeline.tracker().births_deaths();
        stats.births = b;
        stats.deaths = d;
        stats.handovers = pipeline.tracker().handovers();
        copy_counts(&mut stats, &sched, &synthetic);
        stats.frames_dropped = dropped_per_camera(&cap_rx, lab.cameras.len());
        stats.record = recorder
            .as_ref()
            .and_then(|r| r.lock().ok().map(|r| r.status()));
        if status_due.as_mut().is_some_and(|e| e.due(sent)) {
            status(&stats);
        }
    }
    copy_counts(&mut stats, &sched, &synthetic);
    stats.frames_dropped = dropped_per_camera(&cap_rx, lab.cameras.len());
    if let Some(r) = &recorder {
        // The cameras stop first: the recording ends with the run.
        capture_stop.store(true, Ordering::Relaxed);
        let mut r = r
            .lock()
            .map_err(|_| anyhow::anyhow!("the frame recorder's lock is poisoned"))?;
        stats.record = Some(r.finish_in_place().context("cannot finish the recording")?);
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

/// The scheduler's and the synthetic cameras' counters into `stats`.
fn copy_counts(stats: &mut ServerStats, sched: &Scheduler, synthetic: &SyntheticCameras) {
    let s = sched.stats();
    stats.cycles = s.cycles;
    stats.late_cycles = s.late_cycles;
    stats.latency_us = s.latency_us;
    stats.oldest_frame_us = s.oldest_frame_us;
    stats.rate_hz = s.rate_hz;
    stats.frames.clone_from(&s.frames);
    for (i, d) in stats.detections.iter_mut().enumerate() {
        *d = s.frame_detections.get(i).copied().unwrap_or(0)
            + synthetic.detections().get(i).copied().unwrap_or(0);
    }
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
