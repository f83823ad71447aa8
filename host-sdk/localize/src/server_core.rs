//! The localization server's cycle, sans-IO: everything `adis localize` decides between
//! reading its sockets and writing them. The IO shell (`adis::server`) reads the clock and
//! the sockets and hands every input here with the [`ServerTime`] it arrived at; the
//! [`ServerCore`] answers with the datagrams to send ([`CycleOutput`]). The virtual-clock lab
//! drives the same core from its own clock, so a simulated lab and a real one run one code.
//!
//! Inputs: local cameras' frames ([`ServerCore::local_frame`]), camera nodes', drones'
//! telemetry and the simulator's ground-truth datagrams (raw bytes: the core opens and checks
//! them). Outputs: at each cycle, the fixes (for the flight log), the sealed PositionFix
//! datagrams with their destinations, and the ground-truth subscriptions that are due.

use crate::config::Lab;
use crate::pipeline::Pipeline;
use crate::schedule::{Action, Cycle, Scheduler, ServerTime};
use crate::serve::{marker_fixes, route, Altitudes};
use crate::synthetic::{SyntheticCameras, TruthTable, SERVER_SEED};
use navdata::link::{self, MarkerFix, Message, PositionFix};
use std::net::SocketAddr;

/// Counters of a run.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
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
    pub record: Option<adis_vision::record::RecordStatus>,
}

/// A datagram to send.
#[derive(Debug, Clone, PartialEq)]
pub struct Datagram {
    /// Where to.
    pub to: SocketAddr,
    /// The sealed bytes.
    pub bytes: Vec<u8>,
    /// The marker fixes in it.
    pub markers: u64,
}

/// What one cycle produced.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleOutput {
    /// The cycle (for [`ServerCore::cycle_sent`]).
    pub cycle: Cycle,
    /// Every marker's fix of the cycle, before it is split per destination (the flight
    /// log's record).
    pub markers: Vec<MarkerFix>,
    /// The PositionFix datagrams, in sending order.
    pub datagrams: Vec<Datagram>,
    /// Simulated drones whose ground truth is to be (re)subscribed now (the datagram `sub`).
    pub truth_subscriptions: Vec<SocketAddr>,
}

/// The server's state between its inputs (module docs).
#[derive(Debug)]
pub struct ServerCore {
    lab: Lab,
    pipeline: Pipeline,
    synthetic: SyntheticCameras,
    sched: Scheduler,
    truth: TruthTable,
    altitudes: Altitudes,
    sender: link::Sender,
    node_rx: link::Receiver<32>,
    telemetry_rx: link::Receiver<32>,
    stats: ServerStats,
}

impl ServerCore {
    /// The core of `lab`'s server started at `now`, sealing its fixes from sequence number
    /// `first_seq` on (a restarted server must not look like a replay: see
    /// `navdata::link::wall_clock_first_seq`).
    pub fn new(lab: Lab, now: ServerTime, first_seq: u32) -> ServerCore {
        let n = lab.cameras.len();
        ServerCore {
            pipeline: Pipeline::for_lab(&lab),
            synthetic: SyntheticCameras::for_lab(&lab, SERVER_SEED),
            sched: Scheduler::for_lab(&lab, now),
            truth: TruthTable::for_lab(&lab),
            altitudes: Altitudes::new(),
            sender: link::Sender::new(lab.sender_id, first_seq),
            node_rx: link::Receiver::new(lab.key.clone()),
            telemetry_rx: link::Receiver::new(lab.key.clone()),
            stats: ServerStats {
                detections: vec![0; n],
                frames: vec![0; n],
                camera_errors: vec![0; n],
                ..ServerStats::default()
            },
            lab,
        }
    }

    /// The lab it serves.
    pub fn lab(&self) -> &Lab {
        &self.lab
    }

    /// The counters.
    pub fn stats(&self) -> &ServerStats {
        &self.stats
    }

    /// The pipeline (fusion and tracker).
    pub fn pipeline(&self) -> &Pipeline {
        &self.pipeline
    }

    /// When the shell must call [`ServerCore::poll`] again at the latest.
    pub fn deadline(&self) -> ServerTime {
        self.sched.deadline()
    }

    /// A local camera's frame (lab index `camera`), captured at `captured`.
    pub fn local_frame(
        &mut self,
        camera: usize,
        captured: ServerTime,
        detections: &[adis_vision::live::FloorDetection],
    ) {
        self.sched.local_frame(camera, captured, detections);
    }

    /// A local camera's frame failed.
    pub fn camera_failed(&mut self, camera: usize, error: &str) {
        if let Some(c) = self.stats.camera_errors.get_mut(camera) {
            *c += 1;
        }
        let id = self.lab.cameras.get(camera).map_or(0, |c| c.id);
        self.stats.last_camera_error = Some(format!("camera {id}: {error}"));
    }

    /// A finite local source ended.
    pub fn camera_ended(&mut self, camera: usize) {
        self.sched.camera_ended(camera);
    }

    /// A datagram on the camera-node port, arrived at `arrived`: false if refused (counted).
    pub fn node_datagram(&mut self, arrived: ServerTime, bytes: &[u8]) -> bool {
        let ok = match self.node_rx.receive(bytes) {
            Ok((_, Message::CameraDetections(d))) => self.sched.remote_frame(arrived, &d).is_ok(),
            _ => false,
        };
        if !ok {
            self.stats.remote_rejected += 1;
        }
        ok
    }

    /// A datagram on the telemetry port, arrived at `now`: false if refused (counted).
    pub fn telemetry_datagram(&mut self, now: ServerTime, bytes: &[u8]) -> bool {
        let ok = match self.telemetry_rx.receive(bytes) {
            Ok((_, Message::Telemetry(t))) => self.altitudes.telemetry(now, &t),
            _ => false,
        };
        if ok {
            self.stats.telemetry += 1;
        } else {
            self.stats.telemetry_rejected += 1;
        }
        ok
    }

    /// A datagram on the ground-truth socket from a simulated drone.
    pub fn truth_datagram(&mut self, from: SocketAddr, bytes: &[u8]) {
        self.truth.datagram(from, bytes);
    }

    /// Runs a cycle if one is due at `now` (after an input, or when the deadline passed).
    pub fn poll(&mut self, now: ServerTime) -> Option<CycleOutput> {
        let mut cycle = match self.sched.poll(now) {
            Action::Wait { .. } => return None,
            Action::Cycle(c) => c,
        };
        let truth_subscriptions = self.truth.subscribe_due(now).to_vec();
        let t_us = cycle.timestamp_us;
        // The synthetic cameras' detections, then the frame cameras'.
        let seen = self.synthetic.capture(cycle.time, &self.truth.positions());
        let mut dets = seen.detections;
        dets.append(&mut cycle.detections);
        // Each drone's markers at its altitude, while its telemetry is fresh.
        if self.lab.telemetry_listen.is_some() {
            for (m, h) in self.altitudes.marker_heights(now, &self.lab.drones) {
                self.pipeline.set_marker_height(m, h);
            }
        }
        let fixes = self
            .pipeline
            .step_depth(t_us, &dets, &seen.depth_detections);
        let markers = marker_fixes(&fixes, t_us);
        let mut datagrams = Vec::new();
        let mut buf = vec![0u8; link::MAX_DATAGRAM];
        for out in route(&self.lab, &markers) {
            let n_markers = out.markers.len() as u64;
            let msg = Message::PositionFix(PositionFix {
                markers: out.markers,
            });
            if let Ok(n) = self.sender.seal(&self.lab.key, &msg, &mut buf) {
                datagrams.push(Datagram {
                    to: out.to,
                    bytes: buf.get(..n).unwrap_or(&[]).to_vec(),
                    markers: n_markers,
                });
            }
        }
        self.stats.tracks = fixes.len();
        Some(CycleOutput {
            cycle,
            markers,
            datagrams,
            truth_subscriptions,
        })
    }

    /// `out`'s datagrams left at `now`; `sent` of them were sent (the others failed).
    pub fn cycle_sent(&mut self, out: &CycleOutput, sent: &[bool], now: ServerTime) {
        for (d, ok) in out.datagrams.iter().zip(sent) {
            if *ok {
                self.stats.datagrams += 1;
                self.stats.fixes += d.markers;
            }
        }
        self.sched.cycle_sent(&out.cycle, now);
        let (b, d) = self.pipeline.tracker().births_deaths();
        self.stats.births = b;
        self.stats.deaths = d;
        self.stats.handovers = self.pipeline.tracker().handovers();
        self.copy_counts();
    }

    /// The IO shell's own counters: frames its capture queue dropped (per camera, lab order)
    /// and the state of its frame recorder.
    pub fn shell_counts(
        &mut self,
        frames_dropped: Vec<u64>,
        record: Option<adis_vision::record::RecordStatus>,
    ) {
        self.stats.frames_dropped = frames_dropped;
        self.stats.record = record;
    }

    /// The scheduler's and the synthetic cameras' counters into the stats.
    fn copy_counts(&mut self) {
        let s = self.sched.stats();
        let stats = &mut self.stats;
        stats.cycles = s.cycles;
        stats.late_cycles = s.late_cycles;
        stats.latency_us = s.latency_us;
        stats.oldest_frame_us = s.oldest_frame_us;
        stats.rate_hz = s.rate_hz;
        stats.frames.clone_from(&s.frames);
        for (i, d) in stats.detections.iter_mut().enumerate() {
            *d = s.frame_detections.get(i).copied().unwrap_or(0)
                + self.synthetic.detections().get(i).copied().unwrap_or(0);
        }
    }

    /// The final counters (after the last input).
    pub fn finish(mut self) -> ServerStats {
        self.copy_counts();
        self.stats
    }
}
