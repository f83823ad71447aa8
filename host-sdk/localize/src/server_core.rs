//! The localization server's cycle, sans-IO: everything `adis localize` decides between
//! reading its sockets and writing them. The IO shell (`adis::server`) reads the clock and
//! the sockets and hands every input here with the [`ServerTime`] it arrived at; the
//! [`ServerCore`] answers with the datagrams to send ([`CycleOutput`]). The virtual-clock lab
//! drives the same core from its own clock, so a simulated lab and a real one run one code.
//!
//! Inputs: local cameras' frames with their capture and arrival times
//! ([`ServerCore::local_frame`]), camera nodes', drones' telemetry and the simulator's
//! ground-truth datagrams (raw bytes: the core opens and checks them). Frames pass the
//! reorder buffer ([`crate::schedule`]) and are fused and tracked one by one in capture-time
//! order ([`Pipeline::frame`]); the synthetic cameras' frames of one instant as one in-step
//! set. Outputs: at each output tick, the fixes (each stamped with the capture time of its
//! newest measurement, with the frame it came from, for the flight log), the sealed
//! PositionFix datagrams with their destinations, and the ground-truth subscriptions that
//! are due. After an output, poll again at once while [`ServerCore::deadline`] is not later
//! than now (frames or ticks still ready).

use crate::config::Lab;
use crate::fuse::Detection;
use crate::pipeline::DepthDetection;
use crate::pipeline::Pipeline;
use crate::schedule::{Action, Cycle, Frame, Scheduler, ServerTime};
use crate::serve::{marker_fixes, route, Altitudes};
use crate::synthetic::{SyntheticCameras, TruthTable, SERVER_SEED};
use navdata::link::{self, MarkerFix, Message, PositionFix};
use std::collections::HashMap;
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
    /// Frames dropped per camera by the reorder buffer: beyond its bound, or captured before
    /// a frame already handled (they came later than the reorder window).
    pub reorder_dropped: Vec<u64>,
    /// How long frames were held in the reorder buffer, microseconds: p50, p99, max.
    pub reorder_us: [u64; 3],
    /// Detections that started no track as a second view of a marker another camera saw at
    /// the same instant.
    pub second_views: u64,
    /// Marker fixes handed to the flight log (the `run_logged` hook).
    pub logged_fixes: u64,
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
    /// A `Hello` asking the destination for a link session (its fixes were not sent).
    pub hello: bool,
}

/// What the server's link made of a datagram that arrived.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct LinkIn {
    /// It was what the port takes (detections, telemetry) and was used.
    pub accepted: bool,
    /// An answer (a `Welcome`, a `Refused`) to send back to where it came from.
    pub answer: Option<Vec<u8>>,
}

/// The server's sockets that are link parties.
#[derive(Debug, Clone, Copy)]
enum Port {
    Fixes,
    Nodes,
    Telemetry,
}

/// The seed of the server's `k`-th link party, from the run's seed.
fn derive_seed(seed: &[u8; 32], k: u8) -> [u8; 32] {
    let mut s = *seed;
    s[31] ^= k.wrapping_mul(0x5b).wrapping_add(k);
    // Distinct seeds: the endpoints hash them (BLAKE3 keyed by the seed), so one flipped byte
    // gives unrelated epochs and nonces.
    s
}

/// Senders the server's link endpoint holds sessions for (camera nodes, drones' telemetry).
pub const LINK_SENDERS: usize = 64;
/// Destinations the server's link endpoint holds sessions with (drones, subscribers).
pub const LINK_DESTINATIONS: usize = 128;

/// Where a fix came from: its newest measurement's frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct FixSource {
    /// The marker.
    pub marker_id: u16,
    /// The capture time of the frame, microseconds on the server's clock (the fix's
    /// `timestamp_us`).
    pub capture_time_us: u64,
    /// The frame's camera (lab id; a synthetic in-step set: the reference camera).
    pub camera_id: u16,
    /// The frame's index in its camera (a camera node's `frame_seq`; synthetic cameras:
    /// their frame count).
    pub frame_index: u64,
}

/// What one output tick produced.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleOutput {
    /// The tick (for [`ServerCore::cycle_sent`]).
    pub cycle: Cycle,
    /// Every marker's fix of the tick, before it is split per destination (the flight
    /// log's record).
    pub markers: Vec<MarkerFix>,
    /// Where each of `markers` came from, in the same order.
    pub sources: Vec<FixSource>,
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
    /// The link parties of the server's sockets: the one its fixes leave from (and their
    /// answers come back to), its camera-node port's and its telemetry port's.
    link: link::session::Endpoint<LINK_SENDERS, LINK_DESTINATIONS>,
    node_link: link::session::Endpoint<LINK_SENDERS, 1>,
    telemetry_link: link::session::Endpoint<LINK_SENDERS, 1>,
    stats: ServerStats,
    /// Lab indices of the synthetic cameras (one in-step set).
    synthetic_cameras: Vec<usize>,
    synthetic_frames: u64,
    /// Each track's newest measurement's frame, by track key.
    sources: HashMap<u64, FixSource>,
    /// The previous tick's grid time, microseconds.
    last_tick_us: Option<u64>,
}

impl ServerCore {
    /// The core of `lab`'s server started at `now`; `link_seed` seeds its link endpoint (a
    /// new run each time: `navdata::link::os_seed`, so nothing of an earlier run is taken).
    pub fn new(lab: Lab, now: ServerTime, link_seed: [u8; 32]) -> ServerCore {
        let n = lab.cameras.len();
        let synthetic_cameras = lab
            .cameras
            .iter()
            .enumerate()
            .filter(|(_, c)| {
                matches!(
                    c.source,
                    crate::config::CameraSource::Synthetic { .. }
                        | crate::config::CameraSource::SyntheticDepth { .. }
                )
            })
            .map(|(i, _)| i)
            .collect();
        ServerCore {
            synthetic_cameras,
            synthetic_frames: 0,
            sources: HashMap::new(),
            last_tick_us: None,
            pipeline: Pipeline::for_lab(&lab),
            synthetic: SyntheticCameras::for_lab(&lab, SERVER_SEED),
            sched: Scheduler::for_lab(&lab, now),
            truth: TruthTable::for_lab(&lab),
            altitudes: Altitudes::new(),
            link: link::session::Endpoint::new(
                lab.key.clone(),
                lab.sender_id,
                derive_seed(&link_seed, 0),
            ),
            node_link: link::session::Endpoint::new(
                lab.key.clone(),
                lab.sender_id,
                derive_seed(&link_seed, 1),
            ),
            telemetry_link: link::session::Endpoint::new(
                lab.key.clone(),
                lab.sender_id,
                derive_seed(&link_seed, 2),
            ),
            stats: ServerStats {
                detections: vec![0; n],
                frames: vec![0; n],
                camera_errors: vec![0; n],
                reorder_dropped: vec![0; n],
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

    /// When the shell must call [`ServerCore::poll`] again at the latest (not later than
    /// the last poll: at once).
    pub fn deadline(&self) -> ServerTime {
        self.sched.deadline()
    }

    /// A local camera's frame (lab index `camera`, the source's frame `frame_index`),
    /// captured at `captured` and handed to the server at `arrived` (both on the server's
    /// clock).
    pub fn local_frame(
        &mut self,
        camera: usize,
        captured: ServerTime,
        arrived: ServerTime,
        frame_index: u64,
        detections: &[adis_vision::live::FloorDetection],
    ) {
        self.sched
            .local_frame(camera, captured, arrived, frame_index, detections);
    }

    /// Notes to the flight log: `n` marker fixes of an output went to it.
    pub fn logged(&mut self, n: u64) {
        self.stats.logged_fixes += n;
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

    /// One datagram through the link party of `port`: the message if it is data, and the
    /// answer.
    fn link_in(&mut self, port: Port, now: ServerTime, bytes: &[u8]) -> (Option<Message>, LinkIn) {
        let mut out = vec![0u8; link::MAX_DATAGRAM];
        let r = match port {
            Port::Fixes => self.link.receive(bytes, now.as_us(), &mut out),
            Port::Nodes => self.node_link.receive(bytes, now.as_us(), &mut out),
            Port::Telemetry => self.telemetry_link.receive(bytes, now.as_us(), &mut out),
        };
        let answer = r.answer.map(|n| out.get(..n).unwrap_or(&[]).to_vec());
        let msg = match r.outcome {
            Ok(link::session::Delivery::Data(_, m)) => Some(m),
            _ => None,
        };
        (
            msg,
            LinkIn {
                accepted: false,
                answer,
            },
        )
    }

    /// Whether `bytes` is one of the link's handshakes (a Hello, Welcome or Refused), by its
    /// unauthenticated kind byte: those are not counted as refused data.
    fn handshake(bytes: &[u8]) -> bool {
        matches!(bytes.get(5), Some(6..=8))
    }

    /// A datagram on the camera-node port, arrived at `arrived`; refused ones are counted.
    pub fn node_datagram(&mut self, arrived: ServerTime, bytes: &[u8]) -> LinkIn {
        let (msg, mut r) = self.link_in(Port::Nodes, arrived, bytes);
        r.accepted = match msg {
            Some(Message::CameraDetections(d)) => self.sched.remote_frame(arrived, &d).is_ok(),
            _ => false,
        };
        if !r.accepted && !Self::handshake(bytes) {
            self.stats.remote_rejected += 1;
        }
        r
    }

    /// A datagram on the telemetry port, arrived at `now`; refused ones are counted.
    pub fn telemetry_datagram(&mut self, now: ServerTime, bytes: &[u8]) -> LinkIn {
        let (msg, mut r) = self.link_in(Port::Telemetry, now, bytes);
        r.accepted = match msg {
            Some(Message::Telemetry(t)) => self.altitudes.telemetry(now, &t),
            _ => false,
        };
        if r.accepted {
            self.stats.telemetry += 1;
        } else if !Self::handshake(bytes) {
            self.stats.telemetry_rejected += 1;
        }
        r
    }

    /// A datagram back on the socket the fixes leave from (the drones' and subscribers'
    /// `Welcome`s and `Refused`s), arrived at `now`.
    pub fn fix_answer(&mut self, now: ServerTime, bytes: &[u8]) {
        let _ = self.link_in(Port::Fixes, now, bytes);
    }

    /// The link counters of the fix socket's, the node port's and the telemetry port's parties.
    pub fn link_counters(&self) -> [&link::session::Counters; 3] {
        [
            self.link.counters(),
            self.node_link.counters(),
            self.telemetry_link.counters(),
        ]
    }

    /// A datagram on the ground-truth socket from a simulated drone.
    pub fn truth_datagram(&mut self, from: SocketAddr, bytes: &[u8]) {
        self.truth.datagram(from, bytes);
    }

    /// Handles what is due at `now` (after an input, or when the deadline passed): the
    /// synthetic cameras' turn, the frames the reorder buffer releases, and the output tick
    /// if one is due (then it returns; poll again while the deadline is not later than now).
    pub fn poll(&mut self, now: ServerTime) -> Option<CycleOutput> {
        // Bounded: the buffer holds at most REORDER_CAPACITY frames per camera.
        let bound = 4 + self.lab.cameras.len() * (crate::schedule::REORDER_CAPACITY + 2);
        for _ in 0..bound {
            match self.sched.poll(now) {
                Action::Wait { .. } => return None,
                Action::Synthetic { at } => self.synthetic_turn(at, now),
                Action::Frame(f) => self.frame(f, now),
                Action::Cycle(c) => return Some(self.output(c, now)),
            }
        }
        None
    }

    /// The synthetic cameras see at `at`: one in-step frame set into the buffer.
    fn synthetic_turn(&mut self, at: ServerTime, now: ServerTime) {
        let Some(&first) = self.synthetic_cameras.first() else {
            return;
        };
        let seen = self.synthetic.capture(at, &self.truth.positions());
        self.synthetic_frames += 1;
        self.sched.frame(Frame {
            camera: first,
            captured: at,
            arrived: now,
            frame_index: self.synthetic_frames,
            detections: seen.detections,
            depth: seen.depth_detections,
        });
    }

    /// A released frame: fused and tracked at its capture time.
    fn frame(&mut self, f: Frame, now: ServerTime) {
        // Each drone's markers at its altitude, while its telemetry is fresh.
        if self.lab.telemetry_listen.is_some() {
            for (m, h) in self.altitudes.marker_heights(now, &self.lab.drones) {
                self.pipeline.set_marker_height(m, h);
            }
        }
        let t_us = f.captured.as_us();
        let synthetic = self.synthetic_cameras.contains(&f.camera);
        let cameras: Vec<usize> = if synthetic {
            self.synthetic_cameras.clone()
        } else {
            vec![f.camera]
        };
        let dets: Vec<Detection> = f.detections;
        let depth: Vec<DepthDetection> = f.depth;
        let fixes = self.pipeline.frame_set(t_us, &cameras, &dets, &depth);
        self.stats.second_views += self.pipeline.tracker().second_views_dropped();
        let frame_camera_id = self.lab.cameras.get(f.camera).map_or(0, |c| c.id);
        for fix in fixes.iter().filter(|x| x.seen) {
            let camera_id = if synthetic {
                fix.camera_ids.first().copied().unwrap_or(frame_camera_id)
            } else {
                frame_camera_id
            };
            self.sources.insert(
                fix.track.key,
                FixSource {
                    marker_id: fix.track.id,
                    capture_time_us: t_us,
                    camera_id,
                    frame_index: f.frame_index,
                },
            );
        }
        if self.sources.len() > 2 * fixes.len() + 16 {
            let alive: std::collections::HashSet<u64> = fixes.iter().map(|x| x.track.key).collect();
            self.sources.retain(|k, _| alive.contains(k));
        }
    }

    /// The output of tick `cycle`: every confirmed marker's fix, sealed for its receivers.
    fn output(&mut self, cycle: Cycle, now: ServerTime) -> CycleOutput {
        let truth_subscriptions = self.truth.subscribe_due(now).to_vec();
        let fixes = self.pipeline.current_fixes(self.last_tick_us);
        self.last_tick_us = Some(cycle.timestamp_us);
        let markers = marker_fixes(&fixes);
        let sources = fixes
            .iter()
            .map(|x| {
                self.sources
                    .get(&x.track.key)
                    .copied()
                    .map(|s| FixSource {
                        marker_id: x.track.id,
                        ..s
                    })
                    .unwrap_or(FixSource {
                        marker_id: x.track.id,
                        capture_time_us: x.timestamp_us,
                        camera_id: x.camera_ids.first().copied().unwrap_or(0),
                        frame_index: 0,
                    })
            })
            .collect();
        let mut datagrams = Vec::new();
        let mut buf = vec![0u8; link::MAX_DATAGRAM];
        for out in route(&self.lab, &markers) {
            let n_markers = out.markers.len() as u64;
            let msg = Message::PositionFix(PositionFix {
                markers: out.markers,
            });
            if let Ok(sent) = self
                .link
                .send(out.to, out.receiver, &msg, now.as_us(), &mut buf)
            {
                if let Some(n) = sent.bytes() {
                    let hello = !matches!(sent, link::session::Sent::Data(_));
                    datagrams.push(Datagram {
                        to: out.to,
                        bytes: buf.get(..n).unwrap_or(&[]).to_vec(),
                        markers: if hello { 0 } else { n_markers },
                        hello,
                    });
                }
            }
        }
        self.stats.tracks = fixes.len();
        CycleOutput {
            cycle,
            markers,
            sources,
            datagrams,
            truth_subscriptions,
        }
    }

    /// `out`'s datagrams left at `now`; `sent` of them were sent (the others failed).
    pub fn cycle_sent(&mut self, out: &CycleOutput, sent: &[bool], now: ServerTime) {
        for (d, ok) in out.datagrams.iter().zip(sent) {
            if *ok && !d.hello {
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
        stats.reorder_us = s.held_us;
        for (i, d) in stats.reorder_dropped.iter_mut().enumerate() {
            *d =
                s.dropped.get(i).copied().unwrap_or(0) + s.late_frames.get(i).copied().unwrap_or(0);
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use navdata::link::{CameraDetections, FloorDetection};

    /// Two camera nodes over one floor, side by side with a 1 m overlap, at 30 and 20 fps
    /// with their own phases; one marker of lab colour 0 (declared id 4) going along x at
    /// 0.5 m/s from -0.5 m, into the overlap.
    fn lab() -> Lab {
        let text = r#"
[server]
key_file = "demo.key"
rate_hz = 30
subscribers = ["127.0.71.9:5599"]
camera_listen = "127.0.71.1:5576"

[[colour]]
name = "pink"
hue_deg = 300
marker_height_m = 0.0

[[camera]]
id = 1
source = "remote"
footprint_m = [[-2.0, -1.5], [1.0, -1.5], [1.0, 1.5], [-2.0, 1.5]]
floor_point_m = [-0.5, 0.0]
height_m = 3.0

[[camera]]
id = 2
source = "remote"
footprint_m = [[0.0, -1.5], [3.0, -1.5], [3.0, 1.5], [0.0, 1.5]]
floor_point_m = [1.5, 0.0]
height_m = 3.0

[[marker]]
id = 4
colour = "pink"
start_m = [-1.0, 0.0]
"#;
        let here = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../labs/x.toml");
        crate::config::parse(text, &here).expect("the test lab")
    }

    type Node = link::session::Endpoint<2, 2>;

    fn server_addr() -> SocketAddr {
        "127.0.71.1:5576".parse().unwrap()
    }

    /// `node` gets a link session from `core` (its Hello, the core's Welcome).
    fn join(core: &mut ServerCore, node: &mut Node, now: ServerTime) {
        let mut buf = vec![0u8; link::MAX_DATAGRAM];
        let msg = Message::CameraDetections(CameraDetections::default());
        let sent = node
            .send(server_addr(), 1, &msg, now.as_us(), &mut buf)
            .unwrap();
        assert!(matches!(sent, link::session::Sent::Hello(_)));
        let n = sent.bytes().unwrap();
        let r = core.node_datagram(now, &buf[..n]);
        assert!(!r.accepted);
        let welcome = r.answer.expect("a Welcome");
        let mut out = vec![0u8; link::MAX_DATAGRAM];
        assert!(node
            .receive(&welcome, now.as_us(), &mut out)
            .outcome
            .is_ok());
    }

    fn datagram(
        sender: &mut Node,
        camera_id: u16,
        frame_seq: u32,
        x: Option<f64>,
        capture_to_send_us: u32,
    ) -> Vec<u8> {
        let mut detections = heapless::Vec::new();
        if let Some(x) = x {
            let _ = detections.push(FloorDetection {
                colour: 0,
                position_floor_m: [x as f32, 0.0],
                pixel_px: [0.0, 0.0],
            });
        }
        let msg = Message::CameraDetections(CameraDetections {
            camera_id,
            frame_seq,
            timestamp_us: 0,
            capture_to_send_us,
            detections,
        });
        let mut buf = vec![0u8; link::MAX_DATAGRAM];
        let sent = sender
            .send(server_addr(), 1, &msg, 0, &mut buf)
            .expect("sealed");
        assert!(matches!(sent, link::session::Sent::Data(_)), "{sent:?}");
        buf.truncate(sent.bytes().unwrap());
        buf
    }

    /// Cameras at 30 and 20 fps: the fixes go out at 30 Hz on the capture-time grid, each
    /// stamped with its newest frame's capture time (arrival less the node's
    /// capture-to-send) and naming that frame.
    #[test]
    fn unsynchronized_nodes_give_fixes_at_the_lab_rate_stamped_with_their_frames() {
        let lab = lab();
        let key = lab.key.clone();
        let mut core = ServerCore::new(lab, ServerTime::ZERO, [1; 32]);
        let mut nodes = [
            Node::new(key.clone(), 11, [11; 32]),
            Node::new(key.clone(), 12, [12; 32]),
        ];
        for n in &mut nodes {
            join(&mut core, n, ServerTime::ZERO);
        }
        // (arrival µs, camera, frame): camera 1 every 33 333 µs from 5 ms, camera 2 every
        // 50 000 µs from 21 ms; each arrives 3 ms after its capture.
        let mut events: Vec<(u64, usize, u32)> = Vec::new();
        for k in 0..60u32 {
            events.push((5_000 + u64::from(k) * 33_333 + 3_000, 0, k));
        }
        for k in 0..40u32 {
            events.push((21_000 + u64::from(k) * 50_000 + 3_000, 1, k));
        }
        events.sort_unstable();
        let mut outs: Vec<CycleOutput> = Vec::new();
        for (arrived_us, cam, k) in events {
            let captured_us = arrived_us - 3_000;
            let x = -0.5 + 0.5 * captured_us as f64 * 1e-6;
            // Each camera sees it within its footprint only.
            let seen = if cam == 0 { x <= 1.0 } else { x >= 0.0 };
            let x = seen.then_some(x);
            let id = u16::try_from(cam + 1).unwrap();
            let bytes = datagram(&mut nodes[cam], id, k, x, 3_000);
            let now = ServerTime::from_us(arrived_us);
            assert!(core.node_datagram(now, &bytes).accepted);
            while let Some(out) = core.poll(now) {
                core.cycle_sent(&out, &vec![true; out.datagrams.len()], now);
                outs.push(out);
                if core.deadline() > now {
                    break;
                }
            }
        }
        let ticks: Vec<u64> = outs.iter().map(|o| o.cycle.timestamp_us).collect();
        // Every tick of the grid from the first, none twice.
        assert!(ticks.windows(2).all(|w| w[1] > w[0]), "{ticks:?}");
        let first = ticks.first().copied().unwrap();
        let last = ticks.last().copied().unwrap();
        assert_eq!(ticks.len() as u64, (last - first) / 33_333 + 1, "{ticks:?}");
        assert!(ticks.len() >= 55, "{}", ticks.len());
        let stats = core.finish();
        assert_eq!(stats.frames, vec![60, 40]);
        assert_eq!(stats.late_cycles, 0);
        // Each fix: the marker's declared id, stamped with a frame's capture time, at the
        // position of that time, and its source names that frame.
        let mut cameras_seen = std::collections::BTreeSet::new();
        for o in outs.iter().filter(|o| !o.markers.is_empty()) {
            let (m, s) = (o.markers[0], o.sources[0]);
            assert_eq!((m.marker_id, s.marker_id), (4, 4));
            assert!(m.timestamp_us <= o.cycle.timestamp_us);
            assert_eq!(s.capture_time_us, m.timestamp_us);
            let (cam0, period) = if s.camera_id == 1 {
                (5_000, 33_333)
            } else {
                (21_000, 50_000)
            };
            assert_eq!(m.timestamp_us, cam0 + s.frame_index * period, "{s:?}");
            let x = -0.5 + 0.5 * m.timestamp_us as f64 * 1e-6;
            assert!((f64::from(m.position_world_m[0]) - x).abs() < 0.01, "{m:?}");
            cameras_seen.insert(s.camera_id);
        }
        assert_eq!(cameras_seen.into_iter().collect::<Vec<_>>(), [1, 2]);
    }
}
