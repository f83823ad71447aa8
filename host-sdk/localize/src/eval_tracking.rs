//! The paper's tracking test (section 7.4) in simulation: three ceiling cameras in a row over
//! a large area, one overlap wide and one thin, and a car with three markers driving laps
//! across both overlaps. Scored with CLEAR MOT against the ground truth.
//!
//! The cameras are simulated at the level of detections: each true marker (3D) is projected
//! through the true camera (pinhole looking down, with yaw) to a pixel with sensor noise, lost
//! now and then, and turned back into a floor point through the camera *as calibrated*, whose
//! pose, height and focal length carry small errors. So each camera's floor points carry its
//! own calibration error and the parallax of markers above the floor, as real ones do (the
//! cause of the paper's overlap failures). A false detection appears now and then.

use super::fuse::{CameraView, Detection, FusionParams};
use super::geometry::Polygon;
use super::mot::{MotAccumulator, MotSummary};
use super::pipeline::Pipeline;
use super::tracker::{DeclaredMarker, TrackerParams};
use adis_common::rng::Rng;

/// A pinhole camera looking straight down.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DownCamera {
    /// Floor point under the camera, metres.
    pub floor_point_m: [f64; 2],
    /// Height above the floor, metres.
    pub height_m: f64,
    /// Rotation about the vertical, radians.
    pub yaw_rad: f64,
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Image size, pixels.
    pub size_px: [u32; 2],
}

impl DownCamera {
    /// Pixel of a world point (metres, z up); None behind or outside the image.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let depth = self.height_m - p[2];
        if depth <= 0.0 {
            return None;
        }
        let (s, c) = self.yaw_rad.sin_cos();
        let (dx, dy) = (p[0] - self.floor_point_m[0], p[1] - self.floor_point_m[1]);
        let (xc, yc) = (c * dx + s * dy, -s * dx + c * dy);
        let u = f64::from(self.size_px[0]) / 2.0 + self.focal_px * xc / depth;
        let v = f64::from(self.size_px[1]) / 2.0 + self.focal_px * yc / depth;
        Some([u, v])
    }

    /// Floor point (z = 0) seen at a pixel.
    pub fn to_floor(&self, px: [f64; 2]) -> [f64; 2] {
        let xc = (px[0] - f64::from(self.size_px[0]) / 2.0) / self.focal_px * self.height_m;
        let yc = (px[1] - f64::from(self.size_px[1]) / 2.0) / self.focal_px * self.height_m;
        let (s, c) = self.yaw_rad.sin_cos();
        [
            self.floor_point_m[0] + c * xc - s * yc,
            self.floor_point_m[1] + s * xc + c * yc,
        ]
    }

    /// What the camera sees of the floor.
    pub fn footprint(&self) -> Polygon {
        let [w, h] = [f64::from(self.size_px[0]), f64::from(self.size_px[1])];
        Polygon::convex_hull(&[
            self.to_floor([0.0, 0.0]),
            self.to_floor([w, 0.0]),
            self.to_floor([w, h]),
            self.to_floor([0.0, h]),
        ])
    }

    pub(crate) fn in_image(&self, px: [f64; 2], border_px: f64) -> bool {
        px[0] >= border_px
            && px[1] >= border_px
            && px[0] <= f64::from(self.size_px[0]) - border_px
            && px[1] <= f64::from(self.size_px[1]) - border_px
    }
}

/// Settings of the scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingScenario {
    /// The true cameras.
    pub cameras: Vec<DownCamera>,
    /// Calibration error: position (m), height (m), yaw (rad), focal (fraction), one sigma.
    pub calib_sigma: (f64, f64, f64, f64),
    /// Pixel noise, one sigma.
    pub pixel_sigma: f64,
    /// Chance a visible marker is missed in a frame.
    pub miss_prob: f64,
    /// Chance a camera reports a false detection in a frame.
    pub false_prob: f64,
    /// The car's markers in its body frame (x forward), metres, and their height.
    pub car_markers_m: Vec<[f64; 2]>,
    /// Height of the car's markers, metres.
    pub marker_height_m: f64,
    /// Car speed, m/s.
    pub speed_m_s: f64,
    /// Laps of the track.
    pub laps: u32,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Seed of every random draw.
    pub seed: u64,
    /// The overlap matching.
    pub fusion: FusionParams,
    /// Whether detections are corrected for the markers' height before fusion.
    pub correct_height: bool,
    /// How much smaller than the truth the footprints are believed to be, metres on every
    /// side (the paper's imprecise overlap limits).
    pub footprint_error_m: f64,
}

impl TrackingScenario {
    /// The same scenario handled as the paper describes: overlap zones used as computed (no
    /// margin) and no correction for the markers' height before matching.
    pub fn paper_method(&self) -> TrackingScenario {
        TrackingScenario {
            fusion: FusionParams {
                zone_margin_m: 0.0,
                ..self.fusion
            },
            correct_height: false,
            ..self.clone()
        }
    }
}

impl Default for TrackingScenario {
    fn default() -> Self {
        let cam = |x: f64, h: f64, yaw_deg: f64| DownCamera {
            floor_point_m: [x, 0.0],
            height_m: h,
            yaw_rad: yaw_deg.to_radians(),
            focal_px: 500.0,
            size_px: [640, 480],
        };
        TrackingScenario {
            // Footprints 3.84, 4.10 and 3.71 m wide: a 1.07 m overlap, then a 0.16 m one.
            cameras: vec![cam(0.0, 3.0, 0.0), cam(2.9, 3.2, 4.0), cam(6.65, 2.9, -2.0)],
            calib_sigma: (0.01, 0.01, 0.2f64.to_radians(), 0.002),
            pixel_sigma: 0.3,
            miss_prob: 0.02,
            false_prob: 0.01,
            car_markers_m: vec![[0.15, 0.0], [-0.1, 0.1], [-0.1, -0.1]],
            marker_height_m: 0.12,
            speed_m_s: 0.7,
            laps: 2,
            rate_hz: 30.0,
            seed: 1,
            fusion: FusionParams::default(),
            correct_height: true,
            footprint_error_m: 0.12,
        }
    }
}

/// The stadium-shaped track: straights along y = +-0.5 from x = -1 to 7.5, half circles of
/// 0.5 m radius at the ends. Position and heading at distance `s` along it.
fn track_pose(s_m: f64) -> ([f64; 2], f64) {
    let (x0, x1, r) = (-1.0, 7.5, 0.5);
    let straight = x1 - x0;
    let lap = 2.0 * straight + 2.0 * std::f64::consts::PI * r;
    let s = s_m.rem_euclid(lap);
    let half = std::f64::consts::PI * r;
    if s < straight {
        ([x0 + s, -r], 0.0)
    } else if s < straight + half {
        let a = (s - straight) / r - std::f64::consts::FRAC_PI_2;
        (
            [x1 + r * a.cos(), r * a.sin()],
            a + std::f64::consts::FRAC_PI_2,
        )
    } else if s < 2.0 * straight + half {
        ([x1 - (s - straight - half), r], std::f64::consts::PI)
    } else {
        let a = (s - 2.0 * straight - half) / r + std::f64::consts::FRAC_PI_2;
        (
            [x0 + r * a.cos(), r * a.sin()],
            a + std::f64::consts::FRAC_PI_2,
        )
    }
}

/// One frame of the run, for plots and for the py-motmetrics cross-check.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FrameRecord {
    /// Time, seconds.
    pub t_s: f64,
    /// Ground truth: (marker index, position).
    pub truth: Vec<(u32, [f64; 2])>,
    /// Tracker output: (id, position).
    pub tracks: Vec<(u32, [f64; 2])>,
}

/// The result of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrackingReport {
    /// CLEAR MOT against the truth (match threshold 0.2 m).
    pub mot: MotSummary,
    /// Overlap zones as the system computes them from its calibration (footprints believed
    /// `footprint_error_m` smaller than true): (camera a, camera b, area m², narrowest width m).
    pub zones: Vec<(u16, u16, f64, f64)>,
    /// The true overlap zones, same layout.
    pub true_zones: Vec<(u16, u16, f64, f64)>,
    /// Tracks confirmed and dropped.
    pub births: u64,
    /// Tracks dropped.
    pub deaths: u64,
    /// Frames where a marker was seen by two cameras and merged.
    pub merged_detections: u64,
    /// The frames.
    #[serde(skip)]
    pub frames: Vec<FrameRecord>,
}

/// The MOT match threshold, metres.
pub const MOT_THRESHOLD_M: f64 = 0.2;

/// Where fix `f` puts its marker at `t_us`: its position at its newest measurement, moved on
/// with its velocity (what a receiver of the fix does).
pub fn predicted_m(f: &super::pipeline::Fix, t_us: u64) -> [f64; 2] {
    let dt = (t_us as f64 - f.timestamp_us as f64) * 1e-6;
    let (p, v) = (f.track.position_m, f.track.velocity_m_s);
    [p[0] + v[0] * dt, p[1] + v[1] * dt]
}

/// Runs the scenario.
pub fn run(sc: &TrackingScenario) -> TrackingReport {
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
    let views: Vec<CameraView> = calibrated
        .iter()
        .enumerate()
        .map(|(i, c)| CameraView {
            camera_id: u16::try_from(i + 1).unwrap_or(u16::MAX),
            footprint: c.footprint().inset(sc.footprint_error_m),
            height_m: c.height_m,
            floor_point_m: c.floor_point_m,
        })
        .collect();
    let mut pipeline = Pipeline::new(
        views,
        sc.fusion,
        TrackerParams::default(),
        Vec::<DeclaredMarker>::new(),
        vec![if sc.correct_height {
            sc.marker_height_m
        } else {
            0.0
        }],
    );
    let zones = pipeline
        .fusion()
        .zones()
        .iter()
        .map(|z| {
            let id = |i: usize| {
                pipeline
                    .fusion()
                    .cameras()
                    .get(i)
                    .map_or(0, |c| c.camera_id)
            };
            (
                id(z.cameras.0),
                id(z.cameras.1),
                z.polygon.area_m2(),
                z.polygon.min_width_m(),
            )
        })
        .collect();
    let mut true_zones = Vec::new();
    for a in 0..sc.cameras.len() {
        for b in a + 1..sc.cameras.len() {
            if let (Some(ca), Some(cb)) = (sc.cameras.get(a), sc.cameras.get(b)) {
                let z = ca.footprint().intersect(&cb.footprint());
                if !z.is_empty() {
                    let id = |i: usize| u16::try_from(i + 1).unwrap_or(u16::MAX);
                    true_zones.push((id(a), id(b), z.area_m2(), z.min_width_m()));
                }
            }
        }
    }
    let lap_m = 2.0 * 8.5 + 2.0 * std::f64::consts::PI * 0.5;
    let duration_s = f64::from(sc.laps) * lap_m / sc.speed_m_s;
    let n_frames = (duration_s * sc.rate_hz) as u64;
    let mut acc = MotAccumulator::new(MOT_THRESHOLD_M);
    let mut frames = Vec::with_capacity(n_frames as usize);
    let mut merged = 0u64;
    for k in 0..n_frames {
        let t_s = k as f64 / sc.rate_hz;
        let (centre, heading) = track_pose(t_s * sc.speed_m_s);
        let (s, c) = heading.sin_cos();
        let truth: Vec<(u32, [f64; 2])> = sc
            .car_markers_m
            .iter()
            .enumerate()
            .map(|(i, b)| {
                (
                    u32::try_from(i).unwrap_or(u32::MAX),
                    [
                        centre[0] + c * b[0] - s * b[1],
                        centre[1] + s * b[0] + c * b[1],
                    ],
                )
            })
            .collect();
        let mut dets = Vec::new();
        for (ci, (cam, cal)) in sc.cameras.iter().zip(&calibrated).enumerate() {
            for (_, p) in &truth {
                let Some(px) = cam.project([p[0], p[1], sc.marker_height_m]) else {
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
                    colour: 0,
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
                    colour: 0,
                });
            }
        }
        let t_us = (t_s * 1e6) as u64;
        let fixes = pipeline.step(t_us, &dets);
        merged += fixes.iter().filter(|f| f.camera_ids.len() > 1).count() as u64;
        // Each fix at the frame's time (a fix not measured in this frame is at its newest
        // measurement: predicted on, as its receiver does).
        let tracks: Vec<(u32, [f64; 2])> = fixes
            .iter()
            .map(|f| (u32::from(f.track.id), predicted_m(f, t_us)))
            .collect();
        acc.update(&truth, &tracks);
        frames.push(FrameRecord { t_s, truth, tracks });
    }
    let (births, deaths) = pipeline.tracker().births_deaths();
    TrackingReport {
        mot: acc.summary(),
        zones,
        true_zones,
        births,
        deaths,
        merged_detections: merged,
        frames,
    }
}

/// An SVG of the run: camera footprints, overlap zones, the true paths, and each track's
/// path in its own colour (an ID switch shows as a change of colour along a path).
pub fn svg(sc: &TrackingScenario, report: &TrackingReport) -> String {
    let (x0, x1, y0, y1) = (-2.2, 8.9, -1.9, 1.9);
    let scale = 100.0;
    let w = (x1 - x0) * scale;
    let h = (y1 - y0) * scale + 60.0;
    let tx = |x: f64| (x - x0) * scale;
    let ty = |y: f64| (y1 - y) * scale;
    let mut out = format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{w:.0}' height='{h:.0}' font-family='sans-serif' font-size='14'>\n<rect width='100%' height='100%' fill='white'/>\n"
    );
    let poly = |p: &Polygon, style: &str| {
        let pts: Vec<String> = p
            .vertices_m
            .iter()
            .map(|v| format!("{:.1},{:.1}", tx(v[0]), ty(v[1])))
            .collect();
        format!("<polygon points='{}' {style}/>\n", pts.join(" "))
    };
    for c in &sc.cameras {
        out += &poly(
            &c.footprint(),
            "fill='none' stroke='#888' stroke-dasharray='6 4'",
        );
    }
    for a in 0..sc.cameras.len() {
        for b in a + 1..sc.cameras.len() {
            if let (Some(ca), Some(cb)) = (sc.cameras.get(a), sc.cameras.get(b)) {
                let z = ca.footprint().intersect(&cb.footprint());
                if !z.is_empty() {
                    out += &poly(&z, "fill='#ffd54f' fill-opacity='0.5' stroke='none'");
                }
            }
        }
    }
    let palette = [
        "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf",
    ];
    let mut by_id: std::collections::BTreeMap<u32, Vec<[f64; 2]>> = Default::default();
    for f in &report.frames {
        for (id, p) in &f.tracks {
            by_id.entry(*id).or_default().push(*p);
        }
    }
    if let Some(first) = report.frames.first() {
        for (m, _) in &first.truth {
            let pts: Vec<String> = report
                .frames
                .iter()
                .filter_map(|f| f.truth.iter().find(|(i, _)| i == m))
                .step_by(3)
                .map(|(_, p)| format!("{:.1},{:.1}", tx(p[0]), ty(p[1])))
                .collect();
            out += &format!(
                "<polyline points='{}' fill='none' stroke='#ccc' stroke-width='6'/>\n",
                pts.join(" ")
            );
        }
    }
    for (k, (id, pts)) in by_id.iter().enumerate() {
        let colour = palette.get(k % palette.len()).copied().unwrap_or("#000");
        let p: Vec<String> = pts
            .iter()
            .step_by(3)
            .map(|p| format!("{:.1},{:.1}", tx(p[0]), ty(p[1])))
            .collect();
        out += &format!(
            "<polyline points='{}' fill='none' stroke='{colour}' stroke-width='1.5'/>\n",
            p.join(" ")
        );
        if let Some(last) = pts.last() {
            out += &format!(
                "<text x='{:.1}' y='{:.1}' fill='{colour}'>id {id}</text>\n",
                tx(last[0]) + 6.0,
                ty(last[1])
            );
        }
    }
    let m = &report.mot;
    out += &format!(
        "<text x='10' y='{:.0}'>3 cameras (dashed), overlaps (yellow, narrowest {}), true paths (grey), tracks by id: {} ids, {} switches, {} lost, MOTA {:.4}, MOTP {:.1} mm</text>\n</svg>\n",
        h - 20.0,
        report
            .true_zones
            .iter()
            .map(|z| format!("{:.2} m", z.3))
            .collect::<Vec<_>>()
            .join(", "),
        by_id.len(),
        m.num_switches,
        m.num_lost,
        m.mota,
        m.motp_m * 1000.0
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_round_trip_and_track_shape() {
        let c = DownCamera {
            floor_point_m: [1.0, 2.0],
            height_m: 3.0,
            yaw_rad: 0.3,
            focal_px: 500.0,
            size_px: [640, 480],
        };
        let px = c.project([1.5, 1.8, 0.0]).unwrap();
        let back = c.to_floor(px);
        assert!((back[0] - 1.5).abs() < 1e-12 && (back[1] - 1.8).abs() < 1e-12);
        // A raised marker appears farther from the camera's floor point (parallax).
        let raised = c.to_floor(c.project([1.5, 1.8, 1.0]).unwrap());
        assert!((raised[0] - 1.75).abs() < 1e-9, "{raised:?}");
        assert!((c.footprint().area_m2() - 3.84 * 2.88).abs() < 1e-9);
        let (p, _) = track_pose(0.0);
        let lap = 2.0 * 8.5 + 2.0 * std::f64::consts::PI * 0.5;
        let (q, _) = track_pose(lap);
        assert!((p[0] - q[0]).abs() < 1e-9 && (p[1] - q[1]).abs() < 1e-9);
    }
}
