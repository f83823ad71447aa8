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
    /// Where the output ticks' grid starts on the server's clock, µs (a lab of recordings
    /// only: 0, the replay's start, so every run ticks at the same capture times).
    pub grid_start_us: u64,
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
    /// Each remote camera's clock: how its frames were dated (docs/protocol/link.md,
    /// "Clocks"), in lab order of the remote cameras.
    pub remote_clocks: Vec<RemoteClock>,
    /// Camera nodes' `TimeRequest`s answered.
    pub time_replies: u64,
    /// Drones' `TimeRequest`s answered on the fix socket.
    pub fix_time_replies: u64,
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

/// How a remote camera's frames are dated on the server's clock.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RemoteClock {
    /// The camera (lab id).
    pub camera_id: u16,
    /// The error bound of the newest frame's capture time, µs, as the node's clock estimate
    /// gives it (`None`: no frame yet, or the newest came without an estimate).
    pub error_us: Option<u32>,
    /// Frames dated by the node's clock estimate.
    pub mapped_frames: u64,
    /// Frames dated by their arrival less the node's `capture_to_send_us` (no estimate yet).
    pub unmapped_frames: u64,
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
    /// An answer (a `Welcome`, a `Refused`, a `TimeReply`) to send back to where it came from.
    pub answer: Option<Vec<u8>>,
}

/// The server's sockets that are link parties.
#[derive(Debug, Clone, Copy)]
enum Port {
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
    /// A camera node's frame dated by its clock estimate: the capture time's error bound, µs.
    pub clock_error_us: Option<u32>,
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
                grid_start_us: now.as_us(),
                detections: vec![0; n],
                frames: vec![0; n],
                camera_errors: vec![0; n],
                reorder_dropped: vec![0; n],
                remote_clocks: lab
                    .cameras
                    .iter()
                    .filter(|c| matches!(c.source, crate::config::CameraSource::Remote { .. }))
                    .map(|c| RemoteClock {
                        camera_id: c.id,
                        ..RemoteClock::default()
                    })
                    .collect(),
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

    /// A datagram on the camera-node port, arrived at `arrived`; refused ones are counted. A
    /// node's `TimeRequest` is answered with a `TimeReply` in its session (t2 = t3 =
    /// `arrived`: the shell sends the answer at once), from the answer budget.
    pub fn node_datagram(&mut self, arrived: ServerTime, bytes: &[u8]) -> LinkIn {
        let mut out = vec![0u8; link::MAX_DATAGRAM];
        let got = self.node_link.receive(bytes, arrived.as_us(), &mut out);
        let mut r = LinkIn {
            accepted: false,
            answer: got.answer.map(|n| out.get(..n).unwrap_or(&[]).to_vec()),
        };
        r.accepted = match got.outcome {
            Ok(link::session::Delivery::Data(_, Message::CameraDetections(d))) => {
                match self.sched.remote_frame(arrived, &d) {
                    Ok(ci) => {
                        let id = self.lab.cameras.get(ci).map_or(0, |c| c.id);
                        if let Some(c) = self
                            .stats
                            .remote_clocks
                            .iter_mut()
                            .find(|c| c.camera_id == id)
                        {
                            c.error_us = d.server_capture.map(|m| m.error_us);
                            if c.error_us.is_some() {
                                c.mapped_frames += 1;
                            } else {
                                c.unmapped_frames += 1;
                            }
                        }
                        true
                    }
                    Err(_) => false,
                }
            }
            Ok(link::session::Delivery::Data(h, Message::TimeRequest(q))) => {
                let reply = Message::TimeReply(link::TimeReply {
                    t1_us: q.t1_us,
                    t2_us: arrived.as_us(),
                    t3_us: arrived.as_us(),
                });
                if let Ok(Some(n)) =
                    self.node_link
                        .answer_limited(&h, &reply, arrived.as_us(), &mut out)
                {
                    r.answer = Some(out.get(..n).unwrap_or(&[]).to_vec());
                    self.stats.time_replies += 1;
                }
                true
            }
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

    /// A datagram back on the socket the fixes leave from, arrived at `now`: the drones' and
    /// subscribers' `Welcome`s and `Refused`s, and the drones' time exchange (their `Hello`s
    /// are answered with a `Welcome`, their `TimeRequest`s with a `TimeReply` in their session,
    /// t2 = t3 = `now`, from the answer budget, as the camera port does). The answer goes
    /// back to where the datagram came from.
    pub fn fix_answer(&mut self, now: ServerTime, bytes: &[u8]) -> LinkIn {
        let mut out = vec![0u8; link::MAX_DATAGRAM];
        let got = self.link.receive(bytes, now.as_us(), &mut out);
        let mut r = LinkIn {
            accepted: false,
            answer: got.answer.map(|n| out.get(..n).unwrap_or(&[]).to_vec()),
        };
        match got.outcome {
            Ok(link::session::Delivery::Data(h, Message::TimeRequest(q))) => {
                let reply = Message::TimeReply(link::TimeReply {
                    t1_us: q.t1_us,
                    t2_us: now.as_us(),
                    t3_us: now.as_us(),
                });
                if let Ok(Some(n)) = self.link.answer_limited(&h, &reply, now.as_us(), &mut out) {
                    r.answer = Some(out.get(..n).unwrap_or(&[]).to_vec());
                    self.stats.fix_time_replies += 1;
                }
                r.accepted = true;
            }
            Ok(link::session::Delivery::Control(_)) => r.accepted = true,
            _ => {}
        }
        r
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
            clock_error_us: None,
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
                    clock_error_us: f.clock_error_us,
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
                        clock_error_us: None,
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
            server_capture: None,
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

    /// One event of the virtual-clock lab below, at a true time (= server time), µs.
    #[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
    enum Ev {
        /// The node captures frame k.
        Capture(u32),
        /// The node sends a `TimeRequest`.
        Ask,
        /// A datagram reaches the server.
        AtServer(Vec<u8>),
        /// A datagram reaches the node.
        AtNode(Vec<u8>),
    }

    /// What [`clock_lab`] measured: the largest error of a mapped capture time, the smallest
    /// of the old way (arrival less capture-to-send) for the same frames, the fixes checked,
    /// the camera's clock counters.
    #[derive(Debug)]
    struct ClockLab {
        max_err_us: u64,
        /// The same for frames captured after the first 2 s (6 exchanges).
        max_err_settled_us: u64,
        min_old_err_us: u64,
        checked: usize,
        clock: RemoteClock,
        time_replies: u64,
    }

    /// A camera node whose clock is 7 s ahead of the server's and runs 150 ppm fast, with
    /// `out` = (base, jitter) µs of delay to the server and `back` from it, sending 30 frames a
    /// second for 10 s and `TimeRequest`s (4 in the first second, then one a second) that the
    /// core answers; its clock filter maps each frame's capture time. Every fix of a mapped
    /// frame is within its stated bound of the truth (asserted here).
    fn clock_lab(out: (u64, u64), back: (u64, u64)) -> ClockLab {
        use navdata::link::clock::{ClockFilter, TimeSample};
        use std::cmp::Reverse;
        use std::collections::BinaryHeap;
        let lab = lab();
        let key = lab.key.clone();
        let mut core = ServerCore::new(lab, ServerTime::ZERO, [1; 32]);
        let mut node = Node::new(key, 11, [11; 32]);
        join(&mut core, &mut node, ServerTime::ZERO);
        let node_us = |t: u64| 7_000_000 + t + t * 150 / 1_000_000;
        let mut rng = adis_common::rng::Rng::new(5);
        let mut events: BinaryHeap<Reverse<(u64, u64, Ev)>> = BinaryHeap::new();
        let mut n_ev = 0u64;
        let mut push = |events: &mut BinaryHeap<_>, t: u64, e: Ev| {
            n_ev += 1;
            events.push(Reverse((t, n_ev, e)));
        };
        for k in 0..300u32 {
            push(&mut events, 1_000 + u64::from(k) * 33_333, Ev::Capture(k));
        }
        for t in [0, 250_000, 500_000, 750_000] {
            push(&mut events, 10 + t, Ev::Ask);
        }
        for s in 1..10u64 {
            push(&mut events, 10 + s * 1_000_000, Ev::Ask);
        }
        let mut filter = ClockFilter::new();
        let mut truth: HashMap<u64, u64> = HashMap::new();
        let mut old_way: HashMap<u64, u64> = HashMap::new();
        let mut mapped_checked = 0;
        let mut max_err = 0u64;
        let mut min_old = u64::MAX;
        let mut max_settled = 0u64;
        let mut buf = vec![0u8; link::MAX_DATAGRAM];
        while let Some(Reverse((t, _, e))) = events.pop() {
            match e {
                Ev::Capture(k) => {
                    // Detected and sent 3 ms later.
                    let stamp = node_us(t);
                    let sent_at = t + 3_000;
                    let c2s = (node_us(sent_at) - stamp) as u32;
                    let mut detections = heapless::Vec::new();
                    let _ = detections.push(FloorDetection {
                        colour: 0,
                        position_floor_m: [-1.0, 0.0],
                        pixel_px: [0.0, 0.0],
                    });
                    let server_capture =
                        filter
                            .to_server(stamp)
                            .map(|(capture_us, err)| link::ServerCapture {
                                capture_us,
                                error_us: err as u32,
                            });
                    let msg = Message::CameraDetections(CameraDetections {
                        camera_id: 1,
                        frame_seq: k,
                        timestamp_us: stamp,
                        capture_to_send_us: c2s,
                        server_capture,
                        detections,
                    });
                    let sent = node
                        .send(server_addr(), 1, &msg, sent_at, &mut buf)
                        .unwrap();
                    let bytes = buf[..sent.bytes().unwrap()].to_vec();
                    let arrive = sent_at + out.0 + rng.next_u64() % out.1;
                    truth.insert(u64::from(k), t);
                    old_way.insert(u64::from(k), arrive - u64::from(c2s));
                    push(&mut events, arrive, Ev::AtServer(bytes));
                }
                Ev::Ask => {
                    let msg = Message::TimeRequest(link::TimeRequest { t1_us: node_us(t) });
                    let sent = node.send(server_addr(), 1, &msg, t, &mut buf).unwrap();
                    let bytes = buf[..sent.bytes().unwrap()].to_vec();
                    push(
                        &mut events,
                        t + out.0 + rng.next_u64() % out.1,
                        Ev::AtServer(bytes),
                    );
                }
                Ev::AtServer(bytes) => {
                    let now = ServerTime::from_us(t);
                    let r = core.node_datagram(now, &bytes);
                    assert!(r.accepted);
                    if let Some(a) = r.answer {
                        push(
                            &mut events,
                            t + back.0 + rng.next_u64() % back.1,
                            Ev::AtNode(a),
                        );
                    }
                    while let Some(out) = core.poll(now) {
                        core.cycle_sent(&out, &vec![true; out.datagrams.len()], now);
                        for s in &out.sources {
                            let Some(err) = s.clock_error_us else {
                                continue;
                            };
                            let real = truth[&s.frame_index];
                            let off = s.capture_time_us.abs_diff(real);
                            assert!(
                                off <= u64::from(err),
                                "frame {}: {off} > {err}",
                                s.frame_index
                            );
                            // The old way, for the same frame.
                            let old = old_way[&s.frame_index].abs_diff(real);
                            min_old = min_old.min(old);
                            max_err = max_err.max(off);
                            if real > 2_000_000 {
                                max_settled = max_settled.max(off);
                            }
                            mapped_checked += 1;
                        }
                        if core.deadline() > now {
                            break;
                        }
                    }
                }
                Ev::AtNode(bytes) => {
                    let mut out = vec![0u8; link::MAX_DATAGRAM];
                    let r = node.receive(&bytes, t, &mut out);
                    let Ok(link::session::Delivery::Reply(h, Message::TimeReply(rep))) = r.outcome
                    else {
                        panic!("{:?}", r.outcome)
                    };
                    let sample = TimeSample {
                        t1_us: rep.t1_us,
                        t2_us: rep.t2_us,
                        t3_us: rep.t3_us,
                        t4_us: node_us(t),
                    };
                    filter.add(h.epoch, sample).unwrap();
                }
            }
        }
        let stats = core.finish();
        let r = ClockLab {
            max_err_us: max_err,
            max_err_settled_us: max_settled,
            min_old_err_us: min_old,
            checked: mapped_checked,
            clock: stats.remote_clocks[0],
            time_replies: stats.time_replies,
        };
        eprintln!("out {out:?} back {back:?}: {r:?}");
        r
    }

    /// Delays of 10 ms each way, with 0-10 ms of jitter to the server and 0-2 ms back: the
    /// least delayed exchanges see through the jitter, and the frames are dated within 2 ms
    /// once it has 6 exchanges (within 4 ms before, always within the stated bound);
    /// the arrival less capture-to-send (the fallback, and the only way before) is off by the
    /// 10-20 ms delay.
    #[test]
    fn a_node_clock_mapped_by_time_requests_dates_its_frames_within_the_bound() {
        let r = clock_lab((10_000, 10_000), (10_000, 2_000));
        assert_eq!(r.time_replies, 13);
        assert_eq!(r.clock.camera_id, 1);
        // The first frames went before the first reply came back.
        assert!(
            r.clock.unmapped_frames >= 1 && r.clock.unmapped_frames < 5,
            "{r:?}"
        );
        assert_eq!(r.clock.mapped_frames + r.clock.unmapped_frames, 300);
        assert!(r.checked > 200, "{r:?}");
        assert!(r.max_err_settled_us < 2_000, "{r:?}");
        assert!(r.max_err_us < 4_000, "{r:?}");
        assert!(r.min_old_err_us >= 10_000, "{r:?}");
        assert!(r.clock.error_us.is_some_and(|e| e < 12_000), "{r:?}");
    }

    /// 20 ms (+0-8 ms) to the server, 2 ms (+0-1 ms) back: no exchange can see a fixed
    /// asymmetry, so the dates are off by half of it (9 ms), within the stated bound (half
    /// the round trip), where the old way is off by the whole 20-28 ms.
    #[test]
    fn an_asymmetric_path_stays_within_the_bound() {
        let r = clock_lab((20_000, 8_000), (2_000, 1_000));
        assert!(r.checked > 200, "{r:?}");
        assert!(r.max_err_us < 10_500, "{r:?}");
        assert!(r.min_old_err_us >= 20_000, "{r:?}");
    }
}
