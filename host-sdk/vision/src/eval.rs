//! The paper's accuracy evaluation (section 7.1) and its calibration-placement test (Table 1),
//! run in simulation with the real pipeline: synthetic frames -> detector -> calibration ->
//! undistortion -> eq. 6.
//!
//! Setup (paper 7.1): one camera 4 m above the floor, 5 cm markers, the measuring points at the
//! crossings of a 40 cm grid drawn over the whole field of view, 30 consecutive frames per point,
//! the mode of the 30 measurements taken as the measured value (the peak of their kernel density,
//! per coordinate: the paper does not say how it took the mode of continuous values), mean and
//! standard deviation
//! reported too. In simulation all grid points carry a marker at once (they are ~50 px apart, so
//! they cannot disturb each other's detection), which gives the same 30 samples per point.
//! The calibration pattern is laid and detected first, exactly as a user would: a separate grid
//! of markers, offset from the measuring points so that no measured point was a calibration point.

use super::calib::{calibrate, CalibError, CalibOptions, Pattern, PatternView, Progress};
use super::camera::{CalibrationReport, Camera, Lens};
use super::detect::{Blob, Detector, DetectorConfig};
use super::floor::pixel_to_floor;
use super::synthetic::{webcam_lens, Marker, Renderer, Rig};
use adis_common::rng::Rng;
use nalgebra::Vector3;
use serde::Serialize;

/// Where the calibration pattern is laid (paper Table 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Placement {
    /// A 5 x 5 grid, 20 cm spacing, under the image centre.
    Centred,
    /// A grid of 40 cm spacing over the whole field of view.
    Scattered,
}

/// The simulated experiment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setup {
    /// The true lens of the simulated camera.
    pub lens: Lens,
    /// Camera height, m.
    pub camera_height_m: f64,
    /// Camera yaw and tilts, rad (a ceiling mount is never perfectly level).
    pub yaw_tilt_rad: [f64; 3],
    /// Marker diameter, m.
    pub marker_diameter_m: f64,
    /// Measuring grid spacing, m.
    pub grid_spacing_m: f64,
    /// Spacing of the scattered calibration pattern, m (its points sit half a spacing off the
    /// measuring grid's, so that no measured point is a calibration point).
    pub calibration_spacing_m: f64,
    /// Frames per measuring point.
    pub samples: u32,
    /// Frames averaged per calibration.
    pub calibration_frames: u32,
    /// Calibration pattern placement.
    pub placement: Placement,
    /// Correct lens distortion (false: the paper's homography-only model).
    pub lens_correction: bool,
    /// Noise seed.
    pub seed: u64,
    /// Use the simulated camera's true calibration instead of calibrating (isolates the
    /// detector's share of the error).
    pub true_camera: bool,
    /// Camera vibration: each frame's picture moves by a Gaussian offset of this standard
    /// deviation, px, per axis (0: a rigid mount).
    pub jitter_px: f64,
    /// The simulated camera's exact lens and pose (a user's camera file, [`Setup::for_camera`]),
    /// instead of the ceiling mount of `lens`, `camera_height_m` and `yaw_tilt_rad`.
    pub rig: Option<Rig>,
}

impl Default for Setup {
    fn default() -> Self {
        Setup {
            lens: webcam_lens(),
            camera_height_m: 4.0,
            yaw_tilt_rad: [
                0.8f64.to_radians(),
                0.6f64.to_radians(),
                -0.4f64.to_radians(),
            ],
            marker_diameter_m: 0.05,
            grid_spacing_m: 0.4,
            calibration_spacing_m: 0.4,
            samples: 30,
            calibration_frames: 10,
            placement: Placement::Scattered,
            lens_correction: true,
            seed: 1,
            true_camera: false,
            jitter_px: 0.0,
            rig: None,
        }
    }
}

/// Results at one measuring point. Positions in m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PointResult {
    /// True position.
    pub truth_m: [f64; 2],
    /// Mode of the samples, per coordinate (peak of the kernel density estimate).
    pub mode_m: [f64; 2],
    /// Mean of the samples.
    pub mean_m: [f64; 2],
    /// Standard deviation of the samples, per coordinate.
    pub std_m: [f64; 2],
    /// Distance from the mode to the truth (the paper's accuracy error).
    pub error_m: f64,
    /// Distance from the mean to the truth.
    pub error_mean_m: f64,
    /// Frames in which the marker was found.
    pub found: u32,
}

/// Overall figures of an accuracy run (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    /// Largest per-point error.
    pub max_m: f64,
    /// Mean per-point error.
    pub mean_m: f64,
    /// Standard deviation of the per-point errors.
    pub std_m: f64,
    /// Mean of the per-point sample standard deviations (x and y): the paper's "std".
    pub sample_std_m: f64,
    /// Largest distance from a point's mean (instead of its mode) to the truth.
    pub max_of_means_m: f64,
    /// Mean distance from the points' means to the truth.
    pub mean_of_means_m: f64,
    /// Smallest per-point error.
    pub min_m: f64,
}

/// A complete accuracy run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AccuracyResult {
    /// Pattern placement used for calibration.
    pub placement: Placement,
    /// Whether lens distortion was corrected.
    pub lens_correction: bool,
    /// Measuring points.
    pub points: Vec<PointResult>,
    /// Overall figures.
    pub summary: Summary,
    /// Marker-frames with no detection.
    pub missed: u32,
    /// The calibration's own report.
    #[serde(skip)]
    pub calibration: Option<CalibrationReport>,
    /// The camera calibrated in the run.
    #[serde(skip)]
    pub camera: Option<Camera>,
}

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// Calibration failed.
    #[error("calibration: {0}")]
    Calib(#[from] CalibError),
    /// No calibration frame showed the whole pattern.
    #[error("no calibration frame showed all {expected} pattern markers")]
    PatternNotSeen {
        /// Pattern markers.
        expected: usize,
    },
    /// A frame could not be made.
    #[error("rendering: {0}")]
    Frame(#[from] super::frame::FrameError),
    /// No measuring point is in view.
    #[error("no measuring point in view")]
    NoPoints,
}

/// What an evaluation reports while it runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EvalProgress {
    /// Calibration frames detected.
    Calibrating {
        /// Frames done.
        frame: u32,
        /// Frames in all.
        of: u32,
    },
    /// A calibration fit step.
    Fit(Progress),
    /// Measuring frames.
    Measuring {
        /// Frames done.
        frame: u32,
        /// Frames in all.
        of: u32,
    },
}

impl Setup {
    /// The experiment with a simulated camera of the lens, image size and floor pose of
    /// `camera` (a calibrated camera file: its lens model and the pose its floor homography
    /// gives). `None` when the homography gives no pose above the floor.
    pub fn for_camera(camera: &Camera) -> Option<Setup> {
        let pose = camera.floor_pose()?;
        let rig = Rig {
            lens: camera.lens,
            position_world_m: pose.position_world_m,
            world_to_camera: pose.world_to_camera,
        };
        Some(Setup {
            lens: camera.lens,
            camera_height_m: pose.position_world_m.z,
            rig: Some(rig),
            ..Setup::default()
        })
    }

    /// The simulated camera's pose and renderer.
    pub fn renderer(&self) -> Renderer {
        if let Some(rig) = self.rig {
            return Renderer::lab(rig);
        }
        let [yaw, tu, tv] = self.yaw_tilt_rad;
        Renderer::lab(Rig::ceiling(
            self.lens,
            [0.0, 0.0, self.camera_height_m],
            yaw,
            tu,
            tv,
        ))
    }

    /// Detector settings for this image scale: markers down to a third of the expected area.
    pub fn detector_config(&self) -> DetectorConfig {
        let d_px = self.marker_diameter_m / self.camera_height_m * self.lens.intrinsics.fx_px;
        let area = std::f64::consts::PI * d_px * d_px / 4.0;
        DetectorConfig {
            min_area_px: ((area / 3.0).floor() as u32).max(4),
            ..DetectorConfig::default()
        }
    }

    /// The marker's nominal diameter in the image, px.
    pub fn marker_px(&self) -> f64 {
        self.marker_diameter_m / self.camera_height_m * self.lens.intrinsics.fx_px
    }

    /// Whether a floor point's marker is in view with `margin_px` to the image border.
    fn visible(&self, rig: &Rig, x: f64, y: f64, margin_px: f64) -> bool {
        let margin = margin_px;
        rig.world_to_pixel(Vector3::new(x, y, 0.0))
            .is_some_and(|(u, v)| {
                u >= margin
                    && v >= margin
                    && u <= f64::from(self.lens.width_px) - 1.0 - margin
                    && v <= f64::from(self.lens.height_px) - 1.0 - margin
            })
    }

    /// The measuring points: the 40 cm grid's crossings (one at the camera's foot) in view.
    pub fn measuring_points(&self) -> Vec<[f64; 2]> {
        let rig = self.renderer().rig;
        let s = self.grid_spacing_m;
        let mut pts = Vec::new();
        for j in -40i32..=40 {
            for i in -40i32..=40 {
                let (x, y) = (f64::from(i) * s, f64::from(j) * s);
                if self.visible(&rig, x, y, self.marker_px() + 4.0) {
                    pts.push([x, y]);
                }
            }
        }
        pts
    }

    /// The calibration pattern for the placement.
    pub fn pattern(&self) -> Pattern {
        let rig = self.renderer().rig;
        match self.placement {
            Placement::Centred => {
                let s = 0.2;
                let mut p =
                    Pattern::grid(5, 5, [-2.0 * s + 0.1, 2.0 * s + 0.1], [s, 0.0], [0.0, -s]);
                p.marker_diameter_m = self.marker_diameter_m;
                p
            }
            Placement::Scattered => {
                // Every point of the offset grid (x, y = s/2 + s k) in view, row by row as the
                // camera sees them (+y is up in the image).
                let s = self.calibration_spacing_m;
                let mut row_lengths = Vec::new();
                let mut points_m = Vec::new();
                for j in (-80i32..80).rev() {
                    let y = (f64::from(j) + 0.5) * s;
                    let row: Vec<[f64; 2]> = (-80i32..80)
                        .map(|i| [(f64::from(i) + 0.5) * s, y])
                        // A calibration marker may sit right at the border (fully visible): the
                        // pattern must reach into the corners where the distortion is largest.
                        .filter(|p| self.visible(&rig, p[0], p[1], self.marker_px() / 2.0 + 3.0))
                        .collect();
                    if !row.is_empty() {
                        row_lengths.push(row.len() as u32);
                        points_m.extend(row);
                    }
                }
                Pattern {
                    row_lengths,
                    points_m,
                    marker_diameter_m: self.marker_diameter_m,
                }
            }
        }
    }
}

/// Mode of continuous samples as the peak of their kernel density estimate (Gaussian kernel,
/// Silverman's bandwidth, at least 0.1 mm), searched on a grid of a tenth of the bandwidth.
/// Unlike a histogram's fullest bin it does not depend on where the bin edges fall.
pub fn mode_kde(samples: &[f64]) -> f64 {
    let n = samples.len();
    if n == 0 {
        return f64::NAN;
    }
    let (mean, sd) = mean_std(samples);
    let h = (1.06 * sd * (n as f64).powf(-0.2)).max(1e-4);
    let lo = samples.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = samples.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let steps = (((hi - lo) / (h / 10.0)).ceil() as usize).min(10_000);
    let (mut best, mut best_d) = (mean, f64::NEG_INFINITY);
    for k in 0..=steps {
        let x = lo + (hi - lo) * k as f64 / steps.max(1) as f64;
        let d: f64 = samples
            .iter()
            .map(|v| (-0.5 * ((x - v) / h).powi(2)).exp())
            .sum();
        if d > best_d {
            best_d = d;
            best = x;
        }
    }
    best
}

/// One frame of a static scene: the clean image, moved by the camera's vibration if any, plus
/// sensor noise.
fn frame_of(
    setup: &Setup,
    renderer: &Renderer,
    clean: &super::synthetic::CleanImage,
    rng: &mut Rng,
) -> Result<super::frame::Frame, EvalError> {
    if setup.jitter_px > 0.0 {
        let (dx, dy) = (rng.gauss(setup.jitter_px), rng.gauss(setup.jitter_px));
        Ok(renderer.expose(&clean.shifted(dx, dy), rng)?)
    } else {
        Ok(renderer.expose(clean, rng)?)
    }
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

/// Calibrates the simulated camera as a user would: lays the pattern, averages the detected
/// centroids over the calibration frames, fits.
pub fn calibrate_in_simulation(
    setup: &Setup,
    rng: &mut Rng,
    progress: &mut dyn FnMut(EvalProgress),
) -> Result<super::calib::Calibration, EvalError> {
    let renderer = setup.renderer();
    let pattern = setup.pattern();
    let markers: Vec<Marker> = pattern
        .points_m
        .iter()
        .enumerate()
        .map(|(k, p)| Marker::pink(k as u32, p[0], p[1], 0.0, setup.marker_diameter_m))
        .collect();
    let clean = renderer.render_clean(&markers);
    let mut detector = Detector::new(setup.detector_config());
    let n = pattern.points_m.len();
    let mut sum = vec![[0.0f64; 2]; n];
    let mut frames_ok = 0u32;
    for f in 0..setup.calibration_frames.max(1) {
        let frame = frame_of(setup, &renderer, &clean, rng)?;
        let blobs = detector.detect(&frame);
        if let Ok(ordered) = pattern.order(blobs) {
            for (s, p) in sum.iter_mut().zip(&ordered) {
                s[0] += p[0];
                s[1] += p[1];
            }
            frames_ok += 1;
        }
        progress(EvalProgress::Calibrating {
            frame: f + 1,
            of: setup.calibration_frames.max(1),
        });
    }
    if frames_ok == 0 {
        return Err(EvalError::PatternNotSeen { expected: n });
    }
    let pixels_px: Vec<[f64; 2]> = sum
        .iter()
        .map(|s| [s[0] / f64::from(frames_ok), s[1] / f64::from(frames_ok)])
        .collect();
    let mut opts = CalibOptions::new(setup.lens.width_px, setup.lens.height_px);
    opts.lens = setup.lens_correction;
    let view = PatternView {
        floor_m: pattern.points_m.clone(),
        pixels_px,
    };
    Ok(calibrate(&[view], &opts, &mut |p| {
        progress(EvalProgress::Fit(p))
    })?)
}

/// Runs the section 7.1 experiment.
pub fn run_accuracy(
    setup: &Setup,
    progress: &mut dyn FnMut(EvalProgress),
) -> Result<AccuracyResult, EvalError> {
    let mut rng = Rng::new(setup.seed);
    let renderer = setup.renderer();
    let camera = if setup.true_camera {
        Camera::new(renderer.rig.lens, renderer.rig.floor_homography(), None)
            .map_err(CalibError::from)?
    } else {
        calibrate_in_simulation(setup, &mut rng, progress)?.camera
    };
    let truth = setup.measuring_points();
    if truth.is_empty() {
        return Err(EvalError::NoPoints);
    }
    let markers: Vec<Marker> = truth
        .iter()
        .enumerate()
        .map(|(k, p)| Marker::pink(k as u32, p[0], p[1], 0.0, setup.marker_diameter_m))
        .collect();
    // Where each marker should appear (true camera), to match detections to points.
    let expected_px: Vec<(f64, f64)> = truth
        .iter()
        .map(|p| {
            renderer
                .rig
                .world_to_pixel(Vector3::new(p[0], p[1], 0.0))
                .unwrap_or((f64::NAN, f64::NAN))
        })
        .collect();
    let clean = renderer.render_clean(&markers);
    let mut detector = Detector::new(setup.detector_config());
    let mut samples: Vec<(Vec<f64>, Vec<f64>)> = vec![(Vec::new(), Vec::new()); truth.len()];
    let gate_px = 0.5 * setup.grid_spacing_m / setup.camera_height_m * setup.lens.intrinsics.fx_px;
    let mut missed = 0u32;
    let frames = setup.samples.max(1);
    for f in 0..frames {
        let frame = frame_of(setup, &renderer, &clean, &mut rng)?;
        let blobs: Vec<Blob> = detector.detect(&frame).to_vec();
        for (k, e) in expected_px.iter().enumerate() {
            let nearest = blobs
                .iter()
                .map(|b| ((b.u_px - e.0).hypot(b.v_px - e.1), b))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            match nearest {
                Some((d, b)) if d < gate_px => match pixel_to_floor(&camera, b.u_px, b.v_px) {
                    Ok(q) => {
                        samples[k].0.push(q.x_m);
                        samples[k].1.push(q.y_m);
                    }
                    Err(_) => missed += 1,
                },
                _ => missed += 1,
            }
        }
        progress(EvalProgress::Measuring {
            frame: f + 1,
            of: frames,
        });
    }
    let mut points = Vec::new();
    for (t, (xs, ys)) in truth.iter().zip(&samples) {
        if xs.is_empty() {
            continue;
        }
        let mode_m = [mode_kde(xs), mode_kde(ys)];
        let (mx, sx) = mean_std(xs);
        let (my, sy) = mean_std(ys);
        points.push(PointResult {
            truth_m: *t,
            mode_m,
            mean_m: [mx, my],
            std_m: [sx, sy],
            error_m: (mode_m[0] - t[0]).hypot(mode_m[1] - t[1]),
            error_mean_m: (mx - t[0]).hypot(my - t[1]),
            found: xs.len() as u32,
        });
    }
    if points.is_empty() {
        return Err(EvalError::NoPoints);
    }
    let errs: Vec<f64> = points.iter().map(|p| p.error_m).collect();
    let (mean_m, std_m) = mean_std(&errs);
    let sample_std_m = points
        .iter()
        .map(|p| (p.std_m[0] + p.std_m[1]) / 2.0)
        .sum::<f64>()
        / points.len() as f64;
    let errs_of_means: Vec<f64> = points.iter().map(|p| p.error_mean_m).collect();
    let summary = Summary {
        max_of_means_m: errs_of_means.iter().copied().fold(0.0, f64::max),
        mean_of_means_m: mean_std(&errs_of_means).0,
        max_m: errs.iter().copied().fold(0.0, f64::max),
        min_m: errs.iter().copied().fold(f64::INFINITY, f64::min),
        mean_m,
        std_m,
        sample_std_m,
    };
    Ok(AccuracyResult {
        placement: setup.placement,
        lens_correction: setup.lens_correction,
        points,
        summary,
        missed,
        calibration: camera.report.clone(),
        camera: Some(camera),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_is_the_peak_of_the_density() {
        // Symmetric samples: the mode is the centre.
        let m = mode_kde(&[0.098, 0.099, 0.100, 0.100, 0.101, 0.102]);
        assert!((m - 0.100).abs() < 2e-4, "{m}");
        // Most samples near 0.2, a few outliers far away: the mode ignores them, the mean not.
        let v = [0.2001, 0.1999, 0.2002, 0.1998, 0.2000, 0.25, 0.26];
        let m = mode_kde(&v);
        assert!((m - 0.2).abs() < 1e-3, "{m}");
        assert!((mean_std(&v).0 - 0.2).abs() > 0.01);
        assert!(mode_kde(&[]).is_nan());
        assert_eq!(mode_kde(&[0.3]), 0.3);
    }
}
