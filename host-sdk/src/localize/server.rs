//! The localization server's IO shell (`adis localize`): camera sources in, the sans-IO
//! [`Pipeline`] in the middle, PositionFix datagrams out on the authenticated ADIS link, at
//! the camera rate. Each drone gets the fixes of the markers it carries at its fix port; each
//! subscriber gets every marker's fixes.
//!
//! Sources today: synthetic ceiling cameras over simulated drones (the ground truth of
//! `adis sim`, see docs/protocol/sim.md), each projecting the markers through its pinhole with
//! pixel noise and back to the floor, as [`super::eval_tracking`] does.

use super::config::{CameraSource, Lab};
use super::fuse::{CameraView, Detection};
use super::pipeline::{DepthDetection, Fix, Pipeline};
use super::tracker::DeclaredMarker;
use crate::sim::rng::Rng;
use anyhow::{Context, Result};
use navdata::link::{self, MarkerFix, Message, PositionFix, MAX_MARKERS};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;
use tokio::sync::watch;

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
    /// Tracks dropped so far.
    pub deaths: u64,
    /// Frame to last datagram of the cycle, microseconds: p50, p99, max (of the whole run).
    pub latency_us: [u64; 3],
    /// Cycle rate over the run, Hz.
    pub rate_hz: f64,
}

/// Latency histogram, 1 µs bins up to 100 ms.
#[derive(Debug, Clone)]
struct Histogram {
    bins: Vec<u64>,
    n: u64,
    max: u64,
}

impl Histogram {
    fn new() -> Self {
        Histogram {
            bins: vec![0; 100_000],
            n: 0,
            max: 0,
        }
    }
    fn add(&mut self, us: u64) {
        let i = (us as usize).min(self.bins.len() - 1);
        if let Some(b) = self.bins.get_mut(i) {
            *b += 1;
        }
        self.n += 1;
        self.max = self.max.max(us);
    }
    fn quantile(&self, q: f64) -> u64 {
        let target = ((self.n as f64) * q).ceil() as u64;
        let mut acc = 0;
        for (i, b) in self.bins.iter().enumerate() {
            acc += b;
            if acc >= target.max(1) {
                return i as u64;
            }
        }
        self.max
    }
}

/// The fixes of one cycle as link markers.
pub fn marker_fixes(fixes: &[Fix], timestamp_us: u64) -> Vec<MarkerFix> {
    fixes
        .iter()
        .map(|f| MarkerFix {
            marker_id: f.track.id,
            timestamp_us,
            // The track's position, corrected for the assumed height only: the firmware applies
            // eq. 8 with its own altitude to every fix. A depth camera's 3D result
            // (`Fix::measured_3d_m`) is not on the link yet (docs/depth.md).
            position_world_m: [
                f.track.position_m[0] as f32,
                f.track.position_m[1] as f32,
                f.assumed_height_m as f32,
            ],
            velocity_world_m_s: [
                f.track.velocity_m_s[0] as f32,
                f.track.velocity_m_s[1] as f32,
                f32::NAN,
            ],
            quality: if f.seen {
                1.0
            } else {
                (0.8 - 0.1 * f.track.misses as f32).max(0.1)
            },
            camera_id: f.camera_ids.first().copied().unwrap_or(0),
            camera_height_m: f.camera_height_m as f32,
            camera_floor_point_m: [
                f.camera_floor_point_m[0] as f32,
                f.camera_floor_point_m[1] as f32,
            ],
        })
        .collect()
}

/// Builds the pipeline a lab file describes.
pub fn pipeline_for(lab: &Lab) -> Pipeline {
    let views = lab
        .cameras
        .iter()
        .map(|c| CameraView {
            camera_id: c.id,
            footprint: c.model.footprint(),
            height_m: c.model.height_m,
            floor_point_m: c.model.floor_point_m,
        })
        .collect();
    let declared = lab
        .markers
        .iter()
        .map(|m| DeclaredMarker {
            id: m.id,
            colour: m.colour,
            start_m: m.start_m,
        })
        .collect();
    Pipeline::new(
        views,
        lab.fusion,
        lab.tracker,
        declared,
        lab.colours.iter().map(|c| c.marker_height_m).collect(),
    )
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

/// [`run`], handing every cycle's fixes (all markers, before they are split per drone) to
/// `on_fixes` with the cycle's wall-clock time in ns since the UNIX epoch: the flight log's
/// hook. An error from it stops the server.
pub async fn run_logged(
    lab: Lab,
    mut stop: watch::Receiver<bool>,
    status_every: Option<Duration>,
    status: &(dyn Fn(&ServerStats) + Send + Sync),
    on_fixes: &mut (dyn FnMut(u64, &[MarkerFix]) -> Result<()> + Send),
) -> Result<ServerStats> {
    if let Some(c) = lab
        .cameras
        .iter()
        .find(|c| c.source == CameraSource::Kinect)
    {
        anyhow::bail!(
            "camera {}: source \"kinect\": real Kinects are not wired to the server yet (the `kinect` feature gives host_sdk::vision::kinect as a DepthSource; docs/depth.md)",
            c.id
        );
    }
    let sock = UdpSocket::bind("0.0.0.0:0")
        .await
        .context("cannot open the server's UDP socket")?;
    let truth_sock = UdpSocket::bind("0.0.0.0:0")
        .await
        .context("cannot open the ground-truth socket")?;
    let truth_addrs: Vec<SocketAddr> = {
        let mut v: Vec<SocketAddr> = lab.markers.iter().filter_map(|m| m.truth).collect();
        v.sort();
        v.dedup();
        v
    };
    let mut truth: HashMap<SocketAddr, [f64; 3]> = HashMap::new();
    let mut pipeline = pipeline_for(&lab);
    let mut rng = Rng::new(0x10ca_11ce);
    // A restarted sender must not look like a replay: start from the wall clock.
    let first = crate::wall_clock_first_seq();
    let mut sender = link::Sender::new(lab.sender_id, first);
    let period = Duration::from_secs_f64(1.0 / lab.rate_hz);
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let start = Instant::now();
    let mut last_status = Instant::now();
    let mut last_subscribe = None::<Instant>;
    let mut stats = ServerStats {
        detections: vec![0; lab.cameras.len()],
        ..ServerStats::default()
    };
    let mut hist = Histogram::new();
    let mut buf = vec![0u8; link::MAX_DATAGRAM];
    let mut rx = [0u8; 2048];
    let mut last_cycle: Option<Instant> = None;
    loop {
        tokio::select! {
            _ = stop.changed() => if *stop.borrow() { break; },
            r = truth_sock.recv_from(&mut rx) => {
                if let Ok((n, from)) = r {
                    if let Some(p) = parse_truth(rx.get(..n).unwrap_or(&[])) {
                        truth.insert(from, p);
                    }
                }
                continue;
            }
            _ = tick.tick() => {}
        }
        // (Re)subscribe to the simulated drones' truth every second: a simulator started
        // after the server, or restarted, is picked up.
        if last_subscribe.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            for a in &truth_addrs {
                let _ = truth_sock.send_to(b"sub", a).await;
            }
            last_subscribe = Some(Instant::now());
        }
        let frame = Instant::now();
        if let Some(prev) = last_cycle {
            if frame.duration_since(prev) > period.mul_f64(1.5) {
                stats.late_cycles += 1;
            }
        }
        last_cycle = Some(frame);
        let t_us = frame.duration_since(start).as_micros() as u64;
        // The synthetic cameras' detections.
        let mut dets = Vec::new();
        let mut depth_dets = Vec::new();
        for (ci, cam) in lab.cameras.iter().enumerate() {
            let (pixel_noise_px, depth) = match cam.source {
                CameraSource::Synthetic { pixel_noise_px } => (pixel_noise_px, false),
                CameraSource::SyntheticDepth { pixel_noise_px } => (pixel_noise_px, true),
                // Refused before the loop starts.
                _ => continue,
            };
            for m in &lab.markers {
                let Some(p) = m.truth.and_then(|a| truth.get(&a)) else {
                    continue;
                };
                let Some(px) = cam.model.project(*p) else {
                    continue;
                };
                let [w, h] = [
                    f64::from(cam.model.size_px[0]),
                    f64::from(cam.model.size_px[1]),
                ];
                if !(px[0] >= 2.0 && px[1] >= 2.0 && px[0] <= w - 2.0 && px[1] <= h - 2.0) {
                    continue;
                }
                let noisy = [
                    px[0] + pixel_noise_px * rng.normal(),
                    px[1] + pixel_noise_px * rng.normal(),
                ];
                let det = Detection {
                    camera: ci,
                    position_m: cam.model.to_floor(noisy),
                    colour: m.colour,
                };
                if depth {
                    // The simulated Kinect's 3D result: the truth with the error `adis eval
                    // depth` measures for our method (about 5 mm, one sigma per axis).
                    depth_dets.push(DepthDetection {
                        detection: det,
                        measured_3d_m: Some([
                            p[0] + 0.005 * rng.normal(),
                            p[1] + 0.005 * rng.normal(),
                            p[2].max(0.0) + 0.005 * rng.normal(),
                        ]),
                    });
                } else {
                    dets.push(det);
                }
                if let Some(c) = stats.detections.get_mut(ci) {
                    *c += 1;
                }
            }
        }
        let fixes = pipeline.step_depth(t_us, &dets, &depth_dets);
        let markers = marker_fixes(&fixes, t_us);
        if !markers.is_empty() {
            on_fixes(crate::flightlog::now_ns(), &markers)?;
        }
        // Each drone: its own markers.
        for d in &lab.drones {
            let mine: Vec<MarkerFix> = markers
                .iter()
                .filter(|m| d.markers.contains(&m.marker_id))
                .cloned()
                .collect();
            if mine.is_empty() {
                continue;
            }
            send_chunks(
                &sock,
                &lab,
                &mut sender,
                &mine,
                d.fixes_to,
                &mut buf,
                &mut stats,
            )
            .await;
        }
        for s in &lab.subscribers {
            send_chunks(&sock, &lab, &mut sender, &markers, *s, &mut buf, &mut stats).await;
        }
        hist.add(frame.elapsed().as_micros() as u64);
        stats.cycles += 1;
        stats.tracks = fixes.len();
        let (b, d) = pipeline.tracker().births_deaths();
        stats.births = b;
        stats.deaths = d;
        stats.latency_us = [hist.quantile(0.5), hist.quantile(0.99), hist.max];
        stats.rate_hz = stats.cycles as f64 / start.elapsed().as_secs_f64().max(1e-9);
        if let Some(every) = status_every {
            if last_status.elapsed() >= every {
                last_status = Instant::now();
                status(&stats);
            }
        }
    }
    Ok(stats)
}

async fn send_chunks(
    sock: &UdpSocket,
    lab: &Lab,
    sender: &mut link::Sender,
    markers: &[MarkerFix],
    to: SocketAddr,
    buf: &mut [u8],
    stats: &mut ServerStats,
) {
    for chunk in markers.chunks(MAX_MARKERS) {
        let mut v = heapless::Vec::new();
        for m in chunk {
            let _ = v.push(*m);
        }
        if let Ok(n) = sender.seal(
            &lab.key,
            &Message::PositionFix(PositionFix { markers: v }),
            buf,
        ) {
            if sock.send_to(buf.get(..n).unwrap_or(&[]), to).await.is_ok() {
                stats.datagrams += 1;
                stats.fixes += chunk.len() as u64;
            }
        }
    }
}

/// The position of a simulator truth datagram (docs/protocol/sim.md).
fn parse_truth(bytes: &[u8]) -> Option<[f64; 3]> {
    let v: serde_json::Value = serde_json::from_slice(bytes).ok()?;
    let p = v.get("position_world_m")?.as_array()?;
    let get = |i: usize| p.get(i).and_then(serde_json::Value::as_f64);
    let out = [get(0)?, get(1)?, get(2)?];
    out.iter().all(|x| x.is_finite()).then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_parse_and_histogram() {
        assert_eq!(
            parse_truth(br#"{"t_s":1,"position_world_m":[1.0,2.0,0.5]}"#),
            Some([1.0, 2.0, 0.5])
        );
        assert_eq!(parse_truth(b"{}"), None);
        assert_eq!(parse_truth(b"\xff"), None);
        let mut h = Histogram::new();
        for us in 1..=100 {
            h.add(us);
        }
        assert_eq!((h.quantile(0.5), h.quantile(0.99), h.max), (50, 99, 100));
        h.add(10_000_000);
        assert_eq!(h.max, 10_000_000);
    }
}
