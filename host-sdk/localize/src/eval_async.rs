//! Unsynchronized cameras in simulation: the tracking evaluation's three cameras (one wide
//! overlap, one thin; calibration errors, parallax of markers 12 cm up, pixel noise, missed
//! and false detections: [`crate::eval_tracking`]'s detection-level camera model) running
//! free at 30, 25 and 20 fps with random phases, each frame reaching the server 2-5 ms after
//! its capture, and five markers of two colours up to 2 m/s that cross, stop and pass
//! within 15 cm of each other in both overlaps. Scored with CLEAR MOT at every output tick
//! (truth at the tick, each fix moved on to it with its velocity as its receiver does) and
//! by the fused position error of the marker at 1 m/s (each fix against the truth at its own
//! capture time).
//!
//! Runs of one scenario: the server's asynchronous fusion ([`Policy::Async`]), the same with
//! every camera at 30 fps in phase (the in-step reference, [`AsyncScenario::in_step`]), and
//! the cycle policy the server had before ([`Policy::OldCycle`], the named baseline: a cycle
//! once every live camera has an unused frame, each camera's newest frame, everything
//! stamped with the cycle's run time and fused as if simultaneous; it lives only here); each
//! also on a machine that stalls 150 ms every 2 s ([`AsyncScenario::stalling`]: the frames
//! of a stall reach the server together when it ends).

use super::eval_tracking::{predicted_m, DownCamera, FrameRecord, TrackingScenario};
use super::fuse::{Detection, FusionParams};
use super::mot::{MotAccumulator, MotSummary};
use super::pipeline::{Fix, Pipeline};
use super::schedule::{Action, Frame, ScheduledCamera, Scheduler, ServerTime};
use super::tracker::{DeclaredMarker, TrackerParams};
use adis_common::rng::Rng;

/// How frames are turned into fixes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Policy {
    /// The server's: the reorder buffer, each frame tracked at its capture time, ticks on the
    /// capture-time grid.
    Async,
    /// The server's cycle policy before the reorder buffer (the baseline).
    OldCycle,
}

/// A marker's scripted path: (time s, position m) corners, linear between them, still
/// after the last.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    /// Its declared id.
    pub id: u16,
    /// Its colour class.
    pub colour: u8,
    /// The corners, in time order.
    pub corners: Vec<(f64, [f64; 2])>,
}

impl Path {
    /// Where it is at `t_s`.
    pub fn at(&self, t_s: f64) -> [f64; 2] {
        let mut prev = match self.corners.first() {
            Some(c) => *c,
            None => return [0.0, 0.0],
        };
        if t_s <= prev.0 {
            return prev.1;
        }
        for c in self.corners.iter().skip(1) {
            if t_s <= c.0 {
                let u = (t_s - prev.0) / (c.0 - prev.0).max(1e-9);
                return [
                    prev.1[0] + u * (c.1[0] - prev.1[0]),
                    prev.1[1] + u * (c.1[1] - prev.1[1]),
                ];
            }
            prev = *c;
        }
        prev.1
    }

    /// Its speed at `t_s`, m/s.
    pub fn speed_m_s(&self, t_s: f64) -> f64 {
        let (a, b) = (self.at(t_s - 1e-3), self.at(t_s + 1e-3));
        (b[0] - a[0]).hypot(b[1] - a[1]) / 2e-3
    }
}

/// How hard the markers brake and speed up at the ends of their runs, m/s².
pub const TURN_ACCEL_M_S2: f64 = 3.0;

/// A path back and forth between `a` and `b` at `speed_m_s`, starting at `a` at `t0_s`
/// (before: at `a`), until `until_s`: each run speeds up from rest and brakes to rest at
/// [`TURN_ACCEL_M_S2`] (corners every 10 ms).
fn shuttle(
    id: u16,
    colour: u8,
    a: [f64; 2],
    b: [f64; 2],
    speed_m_s: f64,
    t0_s: f64,
    until_s: f64,
) -> Path {
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    let acc = TURN_ACCEL_M_S2;
    // Trapezoidal speed profile (a triangle if the run is short).
    let v = speed_m_s.min((len * acc).sqrt());
    let t_acc = v / acc;
    let d_acc = 0.5 * acc * t_acc * t_acc;
    let leg_s = 2.0 * t_acc + (len - 2.0 * d_acc) / v;
    let along = |tau: f64| -> f64 {
        if tau <= t_acc {
            0.5 * acc * tau * tau
        } else if tau <= leg_s - t_acc {
            d_acc + v * (tau - t_acc)
        } else {
            let r = (leg_s - tau).max(0.0);
            len - 0.5 * acc * r * r
        }
    };
    let mut corners = vec![(t0_s, a)];
    let mut t = t0_s;
    let mut forward = true;
    while t < until_s {
        let (from, to) = if forward { (a, b) } else { (b, a) };
        let steps = (leg_s / 0.01).ceil().max(1.0) as u32;
        for k in 1..=steps {
            let tau = leg_s * f64::from(k) / f64::from(steps);
            let u = along(tau) / len.max(1e-9);
            corners.push((
                t + tau,
                [
                    from[0] + u * (to[0] - from[0]),
                    from[1] + u * (to[1] - from[1]),
                ],
            ));
        }
        t += leg_s;
        forward = !forward;
    }
    Path {
        id,
        colour,
        corners,
    }
}

/// The five markers (module docs): marker 1 (colour 0) along y = 0 at 1 m/s, the error
/// figure's; marker 2 (colour 0) 13 cm beside it at 2 m/s, passing it in the wide overlap;
/// marker 3 (colour 0) across both their paths at 1.5 m/s through the thin overlap; marker
/// 4 (colour 1) stopping 3 s in the wide overlap and 2 s in the thin one; marker 5 (colour
/// 1) 13 cm beside it at 1.6 m/s, passing it where it stops.
pub fn marker_paths(duration_s: f64) -> Vec<Path> {
    let d = duration_s + 1.0;
    let mut m3 = shuttle(3, 0, [4.2, -0.9], [5.6, 0.9], 1.5, -0.3, d);
    m3.corners.insert(0, (-10.0, [4.2, -0.9]));
    vec![
        shuttle(1, 0, [-1.5, 0.0], [8.0, 0.0], 1.0, 0.0, d),
        shuttle(2, 0, [8.0, 0.13], [-1.5, 0.13], 2.0, 0.0, d),
        m3,
        Path {
            id: 4,
            colour: 1,
            corners: vec![
                (0.0, [-1.2, -0.75]),
                (3.25, [1.4, -0.75]),
                (6.25, [1.4, -0.75]),
                (9.15, [4.87, -0.7]),
                (11.15, [4.87, -0.7]),
                (14.1, [7.8, -0.75]),
            ],
        },
        shuttle(5, 1, [8.0, -0.62], [-1.5, -0.62], 1.6, 0.0, d),
    ]
}

/// The scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct AsyncScenario {
    /// The true cameras (the tracking evaluation's three).
    pub cameras: Vec<DownCamera>,
    /// Each camera's frame rate, Hz.
    pub rates_hz: Vec<f64>,
    /// Whether each camera starts at a random phase of its period (else all at 0).
    pub random_phase: bool,
    /// Capture to arrival at the server, uniform between these, seconds.
    pub delivery_s: (f64, f64),
    /// Calibration error: position (m), height (m), yaw (rad), focal (fraction), one sigma.
    pub calib_sigma: (f64, f64, f64, f64),
    /// Pixel noise, one sigma.
    pub pixel_sigma: f64,
    /// Chance a visible marker is missed in a frame.
    pub miss_prob: f64,
    /// Chance a camera reports a false detection in a frame.
    pub false_prob: f64,
    /// Height of the markers, metres (corrected for: declared per colour).
    pub marker_height_m: f64,
    /// How much smaller than the truth the footprints are believed, metres on every side.
    pub footprint_error_m: f64,
    /// The overlap matching.
    pub fusion: FusionParams,
    /// Output rate, Hz.
    pub rate_hz: f64,
    /// Length, seconds.
    pub duration_s: f64,
    /// Seed of every random draw.
    pub seed: u64,
    /// How frames become fixes.
    pub policy: Policy,
    /// Stalls of the server's machine: every `.0` seconds (from `.0 / 2`) nothing reaches the
    /// server for `.1` seconds; the frames of a stall arrive when it ends, in their order,
    /// 0.1 ms apart (a loaded machine's scheduler).
    pub stalls_s: Option<(f64, f64)>,
}

impl Default for AsyncScenario {
    fn default() -> Self {
        let t = TrackingScenario::default();
        AsyncScenario {
            cameras: t.cameras,
            rates_hz: vec![30.0, 25.0, 20.0],
            random_phase: true,
            delivery_s: (0.002, 0.005),
            calib_sigma: t.calib_sigma,
            pixel_sigma: t.pixel_sigma,
            miss_prob: t.miss_prob,
            false_prob: t.false_prob,
            marker_height_m: t.marker_height_m,
            footprint_error_m: t.footprint_error_m,
            fusion: t.fusion,
            rate_hz: 30.0,
            duration_s: 20.0,
            seed: 1,
            policy: Policy::Async,
            stalls_s: None,
        }
    }
}

impl AsyncScenario {
    /// The same with every camera at 30 fps in phase: the in-step reference.
    pub fn in_step(&self) -> AsyncScenario {
        AsyncScenario {
            rates_hz: vec![30.0; self.cameras.len()],
            random_phase: false,
            ..self.clone()
        }
    }

    /// The same on a machine that stalls 150 ms every 2 s.
    pub fn stalling(&self) -> AsyncScenario {
        AsyncScenario {
            stalls_s: Some((2.0, 0.15)),
            ..self.clone()
        }
    }

    /// The same through the old cycle policy.
    pub fn old_policy(&self) -> AsyncScenario {
        AsyncScenario {
            policy: Policy::OldCycle,
            ..self.clone()
        }
    }
}

/// The position error of fixes, millimetres.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ErrorFigure {
    /// Fixes scored.
    pub fixes: u64,
    /// Root mean square, mm.
    pub rms_mm: f64,
    /// 95th percentile, mm.
    pub p95_mm: f64,
    /// Largest, mm.
    pub max_mm: f64,
}

fn error_figure(mut e_m: Vec<f64>) -> ErrorFigure {
    if e_m.is_empty() {
        return ErrorFigure::default();
    }
    e_m.sort_by(f64::total_cmp);
    let n = e_m.len();
    let rms = (e_m.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt();
    let p95 = e_m
        .get(((n as f64 * 0.95) as usize).min(n - 1))
        .copied()
        .unwrap_or(0.0);
    ErrorFigure {
        fixes: n as u64,
        rms_mm: rms * 1e3,
        p95_mm: p95 * 1e3,
        max_mm: e_m.last().copied().unwrap_or(0.0) * 1e3,
    }
}

/// The result of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct AsyncReport {
    /// The policy.
    pub policy: Policy,
    /// Each camera's frame rate, Hz.
    pub rates_hz: Vec<f64>,
    /// CLEAR MOT at the output ticks (match threshold 0.2 m).
    pub mot: MotSummary,
    /// Distinct ids reported over the run (5 markers).
    pub ids: usize,
    /// Tracks confirmed.
    pub births: u64,
    /// Outputs (ticks, or the old policy's cycles) and their rate over the run, Hz.
    pub outputs: u64,
    /// The output rate, Hz.
    pub output_rate_hz: f64,
    /// Frames per camera.
    pub frames: Vec<u64>,
    /// Frames the reorder buffer dropped (bound or late), per camera.
    pub frames_dropped: Vec<u64>,
    /// Marker 1 (1 m/s) fused position error: each fix against the truth at its capture
    /// time (the old policy: at the cycle's stamp), away from its turns.
    pub error_1m_s: ErrorFigure,
    /// Every marker's fused position error, the same way.
    pub error_all: ErrorFigure,
    /// Detections that started no track as a second view of a marker.
    pub second_views: u64,
    /// The ticks, for the py-motmetrics cross-check.
    #[serde(skip)]
    pub frames_scored: Vec<FrameRecord>,
}

/// One camera frame of the simulation.
#[derive(Debug, Clone)]
struct SimFrame {
    camera: usize,
    captured_s: f64,
    arrived_s: f64,
    index: u64,
    detections: Vec<Detection>,
}

fn us(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e6).round() as u64
}

/// Runs the scenario.
pub fn run(sc: &AsyncScenario) -> AsyncReport {
    let mut rng = Rng::new(sc.seed);
    let (st, sh, sy, sf) = sc.calib_sigma;
    let calibrated: Vec<DownCamera> = sc
        .cameras
        .iter()
        .map(|c| DownCamera {
            floor_point_m: [
                c.floor_point_m[0] + st * rng.normal(),
                c.floor_point_m[1] + st * rng.normal(),
            ],
            height_m: c.height_m + sh * rng.normal(),
            yaw_rad: c.yaw_rad + sy * rng.normal(),
            focal_px: c.focal_px * (1.0 + sf * rng.normal()),
            size_px: c.size_px,
        })
        .collect();
    let views = calibrated
        .iter()
        .enumerate()
        .map(|(i, c)| super::fuse::CameraView {
            camera_id: u16::try_from(i + 1).unwrap_or(u16::MAX),
            footprint: c.footprint().inset(sc.footprint_error_m),
            height_m: c.height_m,
            floor_point_m: c.floor_point_m,
        })
        .collect();
    let paths = marker_paths(sc.duration_s);
    let declared = paths
        .iter()
        .map(|p| DeclaredMarker {
            id: p.id,
            colour: p.colour,
            start_m: Some(p.at(0.0)),
        })
        .collect();
    let tracker = TrackerParams {
        period_us: us(1.0 / sc.rate_hz),
        ..TrackerParams::default()
    };
    let mut pipeline = Pipeline::new(
        views,
        sc.fusion,
        tracker,
        declared,
        vec![sc.marker_height_m; 2],
    );
    // Every camera's frames, in arrival order.
    let mut frames: Vec<SimFrame> = Vec::new();
    let mut frames_per_camera = vec![0u64; sc.cameras.len()];
    for (ci, (cam, cal)) in sc.cameras.iter().zip(&calibrated).enumerate() {
        let rate = sc.rates_hz.get(ci).copied().unwrap_or(30.0);
        let phase = if sc.random_phase {
            rng.uniform() / rate
        } else {
            0.0
        };
        let mut k = 0u64;
        loop {
            let t = phase + k as f64 / rate;
            if t >= sc.duration_s {
                break;
            }
            let mut dets = Vec::new();
            for p in &paths {
                let q = p.at(t);
                let Some(px) = cam.project([q[0], q[1], sc.marker_height_m]) else {
                    continue;
                };
                if !cam.in_image(px, 3.0) || rng.uniform() < sc.miss_prob {
                    continue;
                }
                let noisy = [
                    px[0] + sc.pixel_sigma * rng.normal(),
                    px[1] + sc.pixel_sigma * rng.normal(),
                ];
                dets.push(Detection {
                    camera: ci,
                    position_m: cal.to_floor(noisy),
                    colour: p.colour,
                });
            }
            if rng.uniform() < sc.false_prob {
                let px = [
                    rng.uniform() * f64::from(cam.size_px[0]),
                    rng.uniform() * f64::from(cam.size_px[1]),
                ];
                dets.push(Detection {
                    camera: ci,
                    position_m: cal.to_floor(px),
                    colour: u8::from(rng.uniform() < 0.5),
                });
            }
            let (lo, hi) = sc.delivery_s;
            frames.push(SimFrame {
                camera: ci,
                captured_s: t,
                arrived_s: t + lo + (hi - lo) * rng.uniform(),
                index: k,
                detections: dets,
            });
            k += 1;
        }
        if let Some(c) = frames_per_camera.get_mut(ci) {
            *c = k;
        }
    }
    frames.sort_by(|a, b| a.arrived_s.total_cmp(&b.arrived_s));
    if let Some((every, length)) = sc.stalls_s.filter(|s| s.0 > 0.0 && s.1 > 0.0) {
        // A frame due during a stall arrives when it ends, after those queued before it.
        let mut queued = 0u32;
        let mut current = f64::NEG_INFINITY;
        for f in &mut frames {
            let since = f.arrived_s - every / 2.0;
            let k = (since / every).floor();
            let start = every / 2.0 + k * every;
            if since >= 0.0 && f.arrived_s < start + length {
                if start != current {
                    current = start;
                    queued = 0;
                }
                f.arrived_s = start + length + 1e-4 * f64::from(queued);
                queued += 1;
            }
        }
        frames.sort_by(|a, b| a.arrived_s.total_cmp(&b.arrived_s));
    }
    let mut score = Scoring::new(&paths);
    let mut dropped = vec![0u64; sc.cameras.len()];
    match sc.policy {
        Policy::Async => run_async(sc, &mut pipeline, &frames, &mut score, &mut dropped),
        Policy::OldCycle => run_old_cycle(sc, &mut pipeline, &frames, &mut score),
    }
    let (births, _) = pipeline.tracker().births_deaths();
    AsyncReport {
        policy: sc.policy,
        rates_hz: sc.rates_hz.clone(),
        mot: score.acc.summary(),
        ids: score.ids.len(),
        births,
        outputs: score.outputs,
        output_rate_hz: score.outputs as f64 / sc.duration_s,
        frames: frames_per_camera,
        frames_dropped: dropped,
        error_1m_s: error_figure(score.err_ref),
        error_all: error_figure(score.err_all),
        second_views: pipeline.second_views(),
        frames_scored: score.records,
    }
}

/// The scoring of the outputs.
struct Scoring<'a> {
    paths: &'a [Path],
    acc: MotAccumulator,
    ids: std::collections::BTreeSet<u16>,
    outputs: u64,
    err_ref: Vec<f64>,
    err_all: Vec<f64>,
    records: Vec<FrameRecord>,
}

impl<'a> Scoring<'a> {
    fn new(paths: &'a [Path]) -> Scoring<'a> {
        Scoring {
            paths,
            acc: MotAccumulator::new(super::eval_tracking::MOT_THRESHOLD_M),
            ids: Default::default(),
            outputs: 0,
            err_ref: Vec::new(),
            err_all: Vec::new(),
            records: Vec::new(),
        }
    }

    /// An output at `t_s` (a tick's grid time, or the old policy's cycle stamp) with its
    /// fixes.
    fn output(&mut self, t_s: f64, fixes: &[Fix]) {
        self.outputs += 1;
        let truth: Vec<(u32, [f64; 2])> = self
            .paths
            .iter()
            .map(|p| (u32::from(p.id), p.at(t_s)))
            .collect();
        let tracks: Vec<(u32, [f64; 2])> = fixes
            .iter()
            .map(|f| (u32::from(f.track.id), predicted_m(f, us(t_s))))
            .collect();
        self.acc.update(&truth, &tracks);
        self.ids.extend(fixes.iter().map(|f| f.track.id));
        // Each fix against the truth at its own capture time: the marker it is nearest to.
        for f in fixes {
            let at_s = f.timestamp_us as f64 * 1e-6;
            let best = self
                .paths
                .iter()
                .map(|p| {
                    let q = p.at(at_s);
                    let e = (q[0] - f.track.position_m[0]).hypot(q[1] - f.track.position_m[1]);
                    (e, p)
                })
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((e, p)) = best.filter(|(e, _)| *e <= super::eval_tracking::MOT_THRESHOLD_M)
            {
                // Away from the turns (a reversal is no constant speed).
                let steady = (p.speed_m_s(at_s - 0.3) - p.speed_m_s(at_s + 0.3)).abs() < 1e-6;
                if steady {
                    self.err_all.push(e);
                    if p.id == 1 && (p.speed_m_s(at_s) - 1.0).abs() < 1e-6 {
                        self.err_ref.push(e);
                    }
                }
            }
        }
        self.records.push(FrameRecord { t_s, truth, tracks });
    }
}

/// The server's way: the reorder buffer on a simulated server clock, each frame tracked on
/// its own, fixes at the ticks.
fn run_async(
    sc: &AsyncScenario,
    pipeline: &mut Pipeline,
    frames: &[SimFrame],
    score: &mut Scoring<'_>,
    dropped: &mut [u64],
) {
    let n = sc.cameras.len();
    let mut sched = Scheduler::new(
        sc.rate_hz,
        vec![ScheduledCamera::Local; n],
        ServerTime::ZERO,
    );
    let mut last_tick: Option<u64> = None;
    let mut handle = |sched: &mut Scheduler, now: ServerTime, pipeline: &mut Pipeline| {
        for _ in 0..10_000 {
            match sched.poll(now) {
                Action::Wait { .. } | Action::Synthetic { .. } => return,
                Action::Frame(f) => {
                    pipeline.frame(f.captured.as_us(), f.camera, &f.detections);
                }
                Action::Cycle(c) => {
                    let fixes = pipeline.current_fixes(last_tick);
                    last_tick = Some(c.timestamp_us);
                    score.output(c.timestamp_us as f64 * 1e-6, &fixes);
                }
            }
        }
    };
    for f in frames {
        let arrived = ServerTime::from_us(us(f.arrived_s));
        // The deadlines before this arrival (a stalled camera's window).
        while sched.deadline() < arrived {
            let d = sched.deadline();
            handle(&mut sched, d, pipeline);
            if sched.deadline() <= d {
                break;
            }
        }
        sched.frame(Frame {
            camera: f.camera,
            captured: ServerTime::from_us(us(f.captured_s)),
            arrived,
            frame_index: f.index,
            detections: f.detections.clone(),
            depth: Vec::new(),
            clock_error_us: None,
        });
        handle(&mut sched, arrived, pipeline);
    }
    let end = ServerTime::from_us(us(sc.duration_s + 1.0));
    handle(&mut sched, end, pipeline);
    for (i, d) in dropped.iter_mut().enumerate() {
        let s = sched.stats();
        *d = s.dropped.get(i).copied().unwrap_or(0) + s.late_frames.get(i).copied().unwrap_or(0);
    }
}

/// The cycle policy the server had before its reorder buffer, kept as the evaluation's
/// baseline: each camera's newest unused frame in a slot (a newer one replaces it); a cycle
/// when every live camera (a frame in the last second) has one, or 1.5 periods after the
/// last cycle; all the slots' detections fused as simultaneous and tracked once, stamped with
/// the cycle's run time.
fn run_old_cycle(
    sc: &AsyncScenario,
    pipeline: &mut Pipeline,
    frames: &[SimFrame],
    score: &mut Scoring<'_>,
) {
    let n = sc.cameras.len();
    let period_s = 1.0 / sc.rate_hz;
    let mut slots: Vec<Option<Vec<Detection>>> = vec![None; n];
    let mut last_frame: Vec<Option<f64>> = vec![None; n];
    let mut deadline = period_s;
    let mut cycle = |now: f64, slots: &mut Vec<Option<Vec<Detection>>>, pipeline: &mut Pipeline| {
        let dets: Vec<Detection> = slots
            .iter_mut()
            .filter_map(Option::take)
            .flatten()
            .collect();
        let t_us = us(now);
        let fixes = pipeline.step(t_us, &dets);
        score.output(t_us as f64 * 1e-6, &fixes);
    };
    for f in frames {
        let now = f.arrived_s;
        // The deadline before this frame: a cycle of what is there (nothing: no cycle).
        if now >= deadline {
            if slots.iter().any(Option::is_some) {
                cycle(deadline, &mut slots, pipeline);
            }
            deadline = deadline.max(now - period_s) + 1.5 * period_s;
        }
        if let Some(s) = slots.get_mut(f.camera) {
            *s = Some(f.detections.clone());
        }
        if let Some(l) = last_frame.get_mut(f.camera) {
            *l = Some(now);
        }
        let complete = (0..n).all(|i| {
            let live = last_frame
                .get(i)
                .copied()
                .flatten()
                .is_some_and(|t| now - t < 1.0);
            !live || slots.get(i).is_some_and(Option::is_some)
        });
        if complete {
            cycle(now, &mut slots, pipeline);
            deadline = now + 1.5 * period_s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paths_are_what_the_docs_say() {
        let p = marker_paths(20.0);
        assert_eq!(p.len(), 5);
        // Marker 1 at 1 m/s along y = 0; marker 2 at 2 m/s, 13 cm beside it.
        assert!((p[0].speed_m_s(2.0) - 1.0).abs() < 1e-9);
        assert!((p[1].speed_m_s(2.0) - 2.0).abs() < 1e-9);
        // Whether two markers come within 15 cm of each other with the first in `x`.
        let passes = |a: &Path, b: &Path, x: std::ops::Range<f64>| {
            (0..2000).any(|k| {
                let t = f64::from(k) * 0.01;
                let (p, q) = (a.at(t), b.at(t));
                (p[0] - q[0]).hypot(p[1] - q[1]) <= 0.15 && x.contains(&p[0])
            })
        };
        // 1 and 2 pass 13 cm apart in the wide overlap (x 0.85-1.92).
        assert!(passes(&p[0], &p[1], 0.85..1.92));
        // 3 crosses the paths of 1 and 2 in the thin overlap (x 4.79-4.95).
        let crossing = (0..200)
            .map(|k| p[2].at(f64::from(k) * 0.01))
            .min_by(|a, b| a[1].abs().total_cmp(&b[1].abs()))
            .unwrap();
        assert!(
            crossing[1].abs() < 0.02 && (4.79..4.95).contains(&crossing[0]),
            "{crossing:?}"
        );
        // Marker 4 stops in the wide overlap, marker 5 passes it there within 15 cm.
        assert_eq!(p[3].at(4.0), p[3].at(6.0));
        assert!(passes(&p[3], &p[4], 0.85..1.92));
        // and in the thin one, where 4 stops again.
        assert!(passes(&p[3], &p[4], 4.79..4.95));
        let fastest = (0..2000)
            .map(|k| {
                p.iter()
                    .map(|m| m.speed_m_s(f64::from(k) * 0.01 + 0.005))
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        assert!(fastest <= 2.0 + 1e-6, "{fastest}");
    }
}
