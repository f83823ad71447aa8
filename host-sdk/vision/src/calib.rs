//! Calibration: lens (intrinsics + distortion) by direct nonlinear least squares on a pattern of
//! known floor points, then the floor homography by normalized DLT with SVD (paper eq. 5-6).
//!
//! Why not Zhang's method: a ceiling camera looks straight down at a fixed floor, and Zhang's
//! closed form needs several views of a plane at *different tilts* (a fronto-parallel view gives
//! it no constraint on the focal length). What the pixel-to-floor map needs is the distortion
//! and one homography, and a single view of a pattern that reaches into the image corners
//! determines both: Levenberg-Marquardt minimises the pixel reprojection error of
//! `distort(K [R|t] X)` over fx, fy, the distortion centre, the Brown-Conrady coefficients and
//! the pose, started from a nominal focal length. In an exactly level view the focal length trades
//! against the coefficients' scale and the camera's height (the pixel-to-floor map is the same
//! for any of them); a real mount's slight tilt makes it weakly observable. Which coefficients
//! are fitted follows the pattern's coverage ([`LensModel::for_coverage`]). With several views
//! this is Zhang's bundle adjustment, started from the nominal focal length rather than from his
//! closed form. The floor homography is finally fitted, as in the paper, by normalized DLT on
//! the *undistorted* detections of the floor view.

use super::camera::{CalibrationReport, Camera, CameraFileError, Distortion, Intrinsics, Lens};
use super::detect::Blob;
use super::floor::pixel_to_floor;
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};
use serde::Deserialize;

/// Why calibration failed.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum CalibError {
    /// Fewer points than the model needs.
    #[error("{got} points, at least {needed} needed")]
    TooFewPoints {
        /// Points needed.
        needed: usize,
        /// Points given.
        got: usize,
    },
    /// Floor and pixel lists differ in length.
    #[error("{floor} floor points but {pixels} pixel points")]
    Mismatch {
        /// Floor points.
        floor: usize,
        /// Pixel points.
        pixels: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("a point is not finite")]
    NotFinite,
    /// The points are degenerate (collinear, coincident): no unique homography.
    #[error("the points are degenerate (collinear or coincident)")]
    Degenerate,
    /// The frame shows a different number of markers than the pattern has.
    #[error("found {found} markers, the pattern has {expected}")]
    WrongCount {
        /// Pattern points.
        expected: usize,
        /// Detected markers.
        found: usize,
    },
    /// The result is not a valid camera.
    #[error(transparent)]
    Camera(#[from] CameraFileError),
    /// The pattern's floor coordinates have the other handedness than the image: the file is
    /// mirrored, turned over or transposed.
    #[error("the pattern file is mirrored, turned over or transposed: with it the camera would be {below_m:.2} m below the floor (its right_m/down_m or points_m turn the other way than the image; negate right_m or down_m, or swap rows and cols)")]
    Mirrored {
        /// How far below the floor the fit would put the camera, m.
        below_m: f64,
    },
    /// The grid runs diagonally in the image: its rows cannot be told from its columns.
    #[error("the pattern's rows run at {angle_deg:.0} degrees in the image, halfway between rows and columns: turn the camera or the pattern so that its rows run within 40 degrees of the image's horizontal")]
    OrientationAmbiguous {
        /// The grid's angle in the image, degrees.
        angle_deg: f64,
    },
    /// The frame shows the pattern's grid with rows and columns exchanged.
    #[error("the frame shows {rows_seen} rows of {cols_seen} markers, the pattern file has {rows} rows of {cols}: rows and cols are swapped in the file (or the camera is turned by 90 degrees)")]
    RowsColsSwapped {
        /// Rows seen.
        rows_seen: usize,
        /// Markers per row seen.
        cols_seen: usize,
        /// The pattern's rows.
        rows: usize,
        /// The pattern's columns.
        cols: usize,
    },
    /// The frame shows a grid of another shape than the pattern's.
    #[error("the frame shows a grid of {rows_seen} rows of {cols_seen} markers, the pattern has {rows} rows of {cols}: a whole edge row or column is hidden, outside the view or extra, so the markers cannot be matched to the pattern")]
    GridShape {
        /// Rows seen.
        rows_seen: usize,
        /// Markers per row seen.
        cols_seen: usize,
        /// The pattern's rows.
        rows: usize,
        /// The pattern's columns.
        cols: usize,
    },
    /// The detections do not form a grid.
    #[error("cannot follow the pattern's grid: {0}")]
    Grid(&'static str),
}

/// Normalized DLT (Hartley): the homography H with `pixel ~ H * floor`, from >= 4 pairs,
/// as the right singular vector of the smallest singular value.
pub fn normalized_dlt(
    floor_m: &[[f64; 2]],
    pixel_px: &[[f64; 2]],
) -> Result<Matrix3<f64>, CalibError> {
    if floor_m.len() != pixel_px.len() {
        return Err(CalibError::Mismatch {
            floor: floor_m.len(),
            pixels: pixel_px.len(),
        });
    }
    if floor_m.len() < 4 {
        return Err(CalibError::TooFewPoints {
            needed: 4,
            got: floor_m.len(),
        });
    }
    if !floor_m
        .iter()
        .chain(pixel_px)
        .all(|p| p[0].is_finite() && p[1].is_finite())
    {
        return Err(CalibError::NotFinite);
    }
    let ta = normalizer(floor_m)?;
    let tb = normalizer(pixel_px)?;
    let n = floor_m.len();
    let rows = (2 * n).max(9);
    let mut a = DMatrix::<f64>::zeros(rows, 9);
    for (i, (p, q)) in floor_m.iter().zip(pixel_px).enumerate() {
        let p = ta * Vector3::new(p[0], p[1], 1.0);
        let q = tb * Vector3::new(q[0], q[1], 1.0);
        let (x, y, w) = (p.x, p.y, p.z);
        let (u, v, s) = (q.x, q.y, q.z);
        // [0, -s p, v p] and [s p, 0, -u p]
        let r0 = [0.0, 0.0, 0.0, -s * x, -s * y, -s * w, v * x, v * y, v * w];
        let r1 = [s * x, s * y, s * w, 0.0, 0.0, 0.0, -u * x, -u * y, -u * w];
        for j in 0..9 {
            a[(2 * i, j)] = r0[j];
            a[(2 * i + 1, j)] = r1[j];
        }
    }
    let svd = a.svd(false, true);
    let vt = svd.v_t.ok_or(CalibError::Degenerate)?;
    let sv = &svd.singular_values;
    let (mut k_min, mut s_min) = (0, f64::INFINITY);
    for (k, &s) in sv.iter().enumerate() {
        if s < s_min {
            s_min = s;
            k_min = k;
        }
    }
    // Degenerate: a second (near-)null singular value.
    let mut sorted: Vec<f64> = sv.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    if sorted.len() >= 2 && sorted[1] < 1e-9 * sorted[sorted.len() - 1].max(1e-300) {
        return Err(CalibError::Degenerate);
    }
    let h = vt.row(k_min);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let tb_inv = tb.try_inverse().ok_or(CalibError::Degenerate)?;
    let hm = tb_inv * hn * ta;
    let scale = hm.abs().max();
    if !(scale > 0.0 && scale.is_finite()) || hm.determinant().abs() < 1e-18 * scale.powi(3) {
        return Err(CalibError::Degenerate);
    }
    Ok(hm / scale)
}

/// Hartley's normalizing similarity: centroid to the origin, mean distance sqrt(2).
fn normalizer(pts: &[[f64; 2]]) -> Result<Matrix3<f64>, CalibError> {
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p[0]).sum::<f64>() / n;
    let my = pts.iter().map(|p| p[1]).sum::<f64>() / n;
    let d = pts
        .iter()
        .map(|p| (p[0] - mx).hypot(p[1] - my))
        .sum::<f64>()
        / n;
    if !(d > 1e-12 && d.is_finite()) {
        return Err(CalibError::Degenerate);
    }
    let s = std::f64::consts::SQRT_2 / d;
    Ok(Matrix3::new(
        s,
        0.0,
        -s * mx,
        0.0,
        s,
        -s * my,
        0.0,
        0.0,
        1.0,
    ))
}

/// Applies a homography to a point.
pub fn apply_homography(h: &Matrix3<f64>, p: [f64; 2]) -> Option<[f64; 2]> {
    let q = h * Vector3::new(p[0], p[1], 1.0);
    (q.z.abs() > 1e-15).then(|| [q.x / q.z, q.y / q.z])
}

/// One view of the pattern: floor points and where they were seen (distorted pixels).
#[derive(Debug, Clone, PartialEq)]
pub struct PatternView {
    /// Floor (or pattern-plane) coordinates, m.
    pub floor_m: Vec<[f64; 2]>,
    /// Detected centroids, px, same order.
    pub pixels_px: Vec<[f64; 2]>,
}

/// What to estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibOptions {
    /// Image width, px.
    pub width_px: u32,
    /// Image height, px.
    pub height_px: u32,
    /// Estimate lens distortion (false: the paper's homography-only model).
    pub lens: bool,
    /// Nominal focal length, px (the start value; held fixed unless `fit_focal`).
    pub focal_px: f64,
    /// Fit fx and fy too.
    pub fit_focal: bool,
    /// Fit the tangential coefficients p1, p2.
    pub tangential: bool,
    /// Fit k3.
    pub k3: bool,
    /// Levenberg-Marquardt iterations at most.
    pub max_iterations: u32,
}

impl CalibOptions {
    /// Defaults for an image size: lens corrected, everything fitted (fx, fy, cx, cy, k1, k2,
    /// p1, p2, k3), starting from the focal length of a 62° horizontal field of view (a typical
    /// webcam). A ceiling mount is never exactly level, and the slight perspective lets one view
    /// fix fx and fy; in an exactly level view they are unobservable, the damping keeps them
    /// near the start value, and the pixel-to-floor map is unaffected.
    pub fn new(width_px: u32, height_px: u32) -> Self {
        CalibOptions {
            width_px,
            height_px,
            lens: true,
            focal_px: f64::from(width_px) / 2.0 / (31f64.to_radians()).tan(),
            fit_focal: true,
            tangential: true,
            k3: true,
            max_iterations: 200,
        }
    }
}

/// Error of one pattern point after calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointError {
    /// Floor position, m.
    pub floor_m: [f64; 2],
    /// Detected pixel, px.
    pub detected_px: [f64; 2],
    /// Where the calibrated camera projects the floor point, px.
    pub reprojected_px: [f64; 2],
    /// The detection mapped back to the floor, m.
    pub located_m: [f64; 2],
}

impl PointError {
    /// Pixel distance between detection and reprojection, px.
    pub fn pixel_error_px(&self) -> f64 {
        (self.detected_px[0] - self.reprojected_px[0])
            .hypot(self.detected_px[1] - self.reprojected_px[1])
    }

    /// Floor distance between the truth and the located detection, m.
    pub fn floor_error_m(&self) -> f64 {
        (self.floor_m[0] - self.located_m[0]).hypot(self.floor_m[1] - self.located_m[1])
    }
}

/// Which lens parameters a calibration fits. Chosen from how much of the image the pattern
/// covers: distortion grows with the radius, so a pattern under the image centre cannot tell a
/// sixth-order term, the tangential terms or the distortion centre apart, and fitting them
/// anyway extrapolates wildly into the corners.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LensModel {
    /// fx, fy.
    pub focal: bool,
    /// cx, cy.
    pub centre: bool,
    /// k2.
    pub k2: bool,
    /// p1, p2.
    pub tangential: bool,
    /// k3.
    pub k3: bool,
}

impl LensModel {
    /// The model for a pattern reaching `coverage` (the farthest point's distance from the image
    /// centre over the half-diagonal): everything the options allow from 0.75 on, k1, k2, the
    /// focal lengths and the centre from 0.45, k1 alone below.
    pub fn for_coverage(coverage: f64, opts: &CalibOptions) -> LensModel {
        if coverage >= 0.75 {
            LensModel {
                focal: opts.fit_focal,
                centre: true,
                k2: true,
                tangential: opts.tangential,
                k3: opts.k3,
            }
        } else if coverage >= 0.45 {
            LensModel {
                focal: opts.fit_focal,
                centre: true,
                k2: true,
                tangential: false,
                k3: false,
            }
        } else {
            LensModel {
                focal: false,
                centre: false,
                k2: false,
                tangential: false,
                k3: false,
            }
        }
    }
}

/// How far the pattern reaches: the largest distance of a point from the image centre over the
/// half-diagonal (1 = a corner).
pub fn coverage(views: &[PatternView], width_px: u32, height_px: u32) -> f64 {
    let (cx, cy) = (f64::from(width_px) / 2.0, f64::from(height_px) / 2.0);
    let half_diag = cx.hypot(cy).max(1.0);
    views
        .iter()
        .flat_map(|v| v.pixels_px.iter())
        .map(|p| (p[0] - cx).hypot(p[1] - cy) / half_diag)
        .filter(|r| r.is_finite())
        .fold(0.0, f64::max)
}

/// Calibration progress, for a command line to show.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Progress {
    /// The lens parameters that will be fitted, chosen from the pattern's coverage.
    Model {
        /// The parameters.
        model: LensModel,
        /// The farthest point's distance from the image centre over the half-diagonal.
        coverage: f64,
    },
    /// Initial homography and pose.
    Initialized {
        /// RMS pixel error before the lens fit, px.
        rms_px: f64,
    },
    /// One accepted Levenberg-Marquardt step.
    Iteration {
        /// Iteration number.
        iteration: u32,
        /// RMS pixel error, px.
        rms_px: f64,
    },
}

/// A calibration: the camera and the per-point errors of the floor view.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The calibrated camera.
    pub camera: Camera,
    /// Errors of the first (floor) view's points.
    pub points: Vec<PointError>,
}

const N_INTR: usize = 9; // fx fy cx cy k1 k2 p1 p2 k3

fn lens_from(theta: &[f64], w: u32, h: u32) -> Lens {
    Lens {
        width_px: w,
        height_px: h,
        intrinsics: Intrinsics {
            fx_px: theta[0],
            fy_px: theta[1],
            cx_px: theta[2],
            cy_px: theta[3],
        },
        distortion: Distortion {
            k1: theta[4],
            k2: theta[5],
            p1: theta[6],
            p2: theta[7],
            k3: theta[8],
        },
    }
}

fn residuals(theta: &[f64], views: &[PatternView], w: u32, h: u32, out: &mut Vec<f64>) {
    out.clear();
    let lens = lens_from(theta, w, h);
    for (k, view) in views.iter().enumerate() {
        let o = N_INTR + 6 * k;
        let rot = Rotation3::new(Vector3::new(theta[o], theta[o + 1], theta[o + 2]));
        let t = Vector3::new(theta[o + 3], theta[o + 4], theta[o + 5]);
        for (p, q) in view.floor_m.iter().zip(&view.pixels_px) {
            let pc = rot * Vector3::new(p[0], p[1], 0.0) + t;
            match lens.project(pc) {
                Some((u, v)) => {
                    out.push(u - q[0]);
                    out.push(v - q[1]);
                }
                None => {
                    out.push(1e6);
                    out.push(1e6);
                }
            }
        }
    }
}

/// Initial pose from a homography and K (Zhang's decomposition, orthonormalized by SVD).
fn pose_from_homography(
    hm: &Matrix3<f64>,
    k: &Matrix3<f64>,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let m = k.try_inverse()? * hm;
    let (m1, m2, m3) = (
        m.column(0).into_owned(),
        m.column(1).into_owned(),
        m.column(2).into_owned(),
    );
    let mut lambda = 2.0 / (m1.norm() + m2.norm());
    if (m3 * lambda).z < 0.0 {
        lambda = -lambda;
    }
    let r1 = m1 * lambda;
    let r2 = m2 * lambda;
    let r3 = r1.cross(&r2);
    let t = m3 * lambda;
    let approx = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = approx.svd(true, true);
    let mut r = svd.u? * svd.v_t?;
    if r.determinant() < 0.0 {
        r = -r;
    }
    let rot = Rotation3::from_matrix_unchecked(r);
    Some((rot.scaled_axis(), t))
}

/// The camera's height above the floor implied by a homography (floor to pixel) and a nominal
/// K, m: negative when the floor points' handedness disagrees with the image's (the camera would
/// look at the floor from below). The sign does not depend on K's exact values.
fn camera_height_m(hm: &Matrix3<f64>, k: &Matrix3<f64>) -> Option<f64> {
    let m = k.try_inverse()? * hm;
    let (m1, m2, m3) = (
        m.column(0).into_owned(),
        m.column(1).into_owned(),
        m.column(2).into_owned(),
    );
    let mut lambda = 2.0 / (m1.norm() + m2.norm());
    if (m3 * lambda).z < 0.0 {
        lambda = -lambda;
    }
    let r3 = (m1 * lambda).cross(&(m2 * lambda));
    let n = r3.norm();
    let z = -(r3 / n).dot(&(m3 * lambda));
    (n > 0.0 && z.is_finite()).then_some(z)
}

fn rms(r: &[f64]) -> f64 {
    if r.is_empty() {
        return 0.0;
    }
    (r.iter().map(|v| v * v).sum::<f64>() / (r.len() / 2).max(1) as f64).sqrt()
}

/// Calibrates a camera from one or more views of a pattern; the first view's points are floor
/// coordinates and define the floor homography.
pub fn calibrate(
    views: &[PatternView],
    opts: &CalibOptions,
    progress: &mut dyn FnMut(Progress),
) -> Result<Calibration, CalibError> {
    let first = views
        .first()
        .ok_or(CalibError::TooFewPoints { needed: 4, got: 0 })?;
    for v in views {
        if v.floor_m.len() != v.pixels_px.len() {
            return Err(CalibError::Mismatch {
                floor: v.floor_m.len(),
                pixels: v.pixels_px.len(),
            });
        }
    }
    let (w, h) = (opts.width_px, opts.height_px);
    let f0 = if opts.focal_px.is_finite() && opts.focal_px > 0.0 {
        opts.focal_px
    } else {
        f64::from(w)
    };
    let mut theta = vec![
        f0,
        f0,
        f64::from(w) / 2.0 - 0.5,
        f64::from(h) / 2.0 - 0.5,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    // Handedness: a mirrored or transposed pattern file fits the image as well as the right one
    // (a homography does not care), but puts the camera below the floor.
    let k_nominal = lens_from(&theta, w, h).intrinsics.matrix();
    let h_first = normalized_dlt(&first.floor_m, &first.pixels_px)?;
    if let Some(z) = camera_height_m(&h_first, &k_nominal) {
        if z < 0.0 {
            return Err(CalibError::Mirrored { below_m: -z });
        }
    }
    let lens = if opts.lens {
        // Lens fit needs enough points for 7-9 lens parameters plus 6 per view.
        let needed = 12;
        if first.floor_m.len() < needed {
            return Err(CalibError::TooFewPoints {
                needed,
                got: first.floor_m.len(),
            });
        }
        let k0 = lens_from(&theta, w, h).intrinsics.matrix();
        for v in views {
            let hm = normalized_dlt(&v.floor_m, &v.pixels_px)?;
            let (rv, t) = pose_from_homography(&hm, &k0).ok_or(CalibError::Degenerate)?;
            theta.extend_from_slice(&[rv.x, rv.y, rv.z, t.x, t.y, t.z]);
        }
        let reach = coverage(views, w, h);
        let model = LensModel::for_coverage(reach, opts);
        progress(Progress::Model {
            model,
            coverage: reach,
        });
        let mut free: Vec<usize> = Vec::new();
        if model.focal {
            free.extend([0, 1]);
        }
        if model.centre {
            free.extend([2, 3]);
        }
        free.push(4);
        if model.k2 {
            free.push(5);
        }
        if model.tangential {
            free.extend([6, 7]);
        }
        if model.k3 {
            free.push(8);
        }
        free.extend(N_INTR..theta.len());
        levenberg_marquardt(
            &mut theta,
            &free,
            views,
            w,
            h,
            opts.max_iterations,
            progress,
        );
        lens_from(&theta, w, h)
    } else {
        lens_from(&theta, w, h)
    };
    // Floor homography: normalized DLT on the undistorted detections of the floor view.
    let undistorted: Vec<[f64; 2]> = first
        .pixels_px
        .iter()
        .map(|p| {
            lens.undistort_px(p[0], p[1])
                .map(|(u, v)| [u, v])
                .ok_or(CalibError::Degenerate)
        })
        .collect::<Result<_, _>>()?;
    let hm = normalized_dlt(&first.floor_m, &undistorted)?;
    let mut camera = Camera::new(lens, hm, None)?;
    let points: Vec<PointError> = first
        .floor_m
        .iter()
        .zip(&first.pixels_px)
        .map(|(f, p)| {
            let reprojected_px = camera
                .floor_to_pixel(f[0], f[1])
                .map_or([f64::NAN; 2], |(u, v)| [u, v]);
            let located_m =
                pixel_to_floor(&camera, p[0], p[1]).map_or([f64::NAN; 2], |q| [q.x_m, q.y_m]);
            PointError {
                floor_m: *f,
                detected_px: *p,
                reprojected_px,
                located_m,
            }
        })
        .collect();
    let px: Vec<f64> = points.iter().map(PointError::pixel_error_px).collect();
    let fl: Vec<f64> = points.iter().map(PointError::floor_error_m).collect();
    let rms_of = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
    camera.report = Some(CalibrationReport {
        points: points.len() as u32,
        reprojection_rms_px: rms_of(&px),
        reprojection_max_px: px.iter().copied().fold(0.0, f64::max),
        floor_rms_m: rms_of(&fl),
        floor_max_m: fl.iter().copied().fold(0.0, f64::max),
        lens_corrected: opts.lens,
    });
    Ok(Calibration { camera, points })
}

fn levenberg_marquardt(
    theta: &mut [f64],
    free: &[usize],
    views: &[PatternView],
    w: u32,
    h: u32,
    max_iterations: u32,
    progress: &mut dyn FnMut(Progress),
) {
    let mut r = Vec::new();
    residuals(theta, views, w, h, &mut r);
    let mut cost: f64 = r.iter().map(|v| v * v).sum();
    progress(Progress::Initialized { rms_px: rms(&r) });
    let m = r.len();
    let n = free.len();
    let mut lambda = 1e-3;
    let mut rp = Vec::new();
    let mut rm = Vec::new();
    for iteration in 1..=max_iterations {
        // Central-difference Jacobian over the free parameters.
        let mut jac = DMatrix::<f64>::zeros(m, n);
        for (col, &idx) in free.iter().enumerate() {
            let step = 1e-6 * theta[idx].abs().max(1e-2);
            let keep = theta[idx];
            theta[idx] = keep + step;
            residuals(theta, views, w, h, &mut rp);
            theta[idx] = keep - step;
            residuals(theta, views, w, h, &mut rm);
            theta[idx] = keep;
            for row in 0..m {
                jac[(row, col)] = (rp[row] - rm[row]) / (2.0 * step);
            }
        }
        let rv = DVector::from_column_slice(&r);
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * rv;
        let mut improved = false;
        for _ in 0..12 {
            let mut a = jtj.clone();
            for d in 0..n {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(chol) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let delta = chol.solve(&(-&jtr));
            let mut trial = theta.to_vec();
            for (k, &idx) in free.iter().enumerate() {
                trial[idx] += delta[k];
            }
            residuals(&trial, views, w, h, &mut rp);
            let c: f64 = rp.iter().map(|v| v * v).sum();
            if c.is_finite() && c < cost {
                let rel = (cost - c) / cost.max(1e-300);
                theta.copy_from_slice(&trial);
                std::mem::swap(&mut r, &mut rp);
                cost = c;
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                progress(Progress::Iteration {
                    iteration,
                    rms_px: rms(&r),
                });
                if rel < 1e-12 {
                    return;
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            return;
        }
    }
}

/// Whether a detected marker touches the image border (its bounding box reaches the first or
/// last row or column): it is cut, its centroid pulled inwards, and calibration leaves it out.
pub fn touches_border(blob: &Blob, width_px: u32, height_px: u32) -> bool {
    let [x0, y0, x1, y1] = blob.bbox_px;
    x0 == 0 || y0 == 0 || x1.saturating_add(1) >= width_px || y1.saturating_add(1) >= height_px
}

/// One frame's detections matched to the pattern ([`Pattern::assign`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Assignment {
    /// Per pattern point (image order), its detection, px; `None`: not seen.
    pub pixels_px: Vec<Option<[f64; 2]>>,
    /// Detections left out because they touch the image border, px.
    pub border_px: Vec<[f64; 2]>,
    /// Detections that belong to no pattern point (stray blobs), px.
    pub unmatched_px: Vec<[f64; 2]>,
}

impl Assignment {
    /// Indices of the pattern points not seen.
    pub fn missing(&self) -> Vec<usize> {
        self.pixels_px
            .iter()
            .enumerate()
            .filter(|(_, p)| p.is_none())
            .map(|(k, _)| k)
            .collect()
    }
}

/// A pattern point the robust fit left out ([`calibrate_pattern`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RejectedPoint {
    /// Index in the pattern (image order).
    pub index: usize,
    /// Distance between its detection and where the fit of the other points projects it, px.
    pub error_px: f64,
    /// Its detection located on the floor by that fit, against its pattern position, m.
    pub floor_error_m: f64,
}

/// A calibration from a pattern whose points may be missing, misassigned or wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct PatternCalibration {
    /// The fit of the points kept.
    pub calibration: Calibration,
    /// The pattern indices of [`Calibration::points`], in that order.
    pub used: Vec<usize>,
    /// Pattern points left out as outliers, worst first.
    pub rejected: Vec<RejectedPoint>,
    /// Points whose detection the fitted model assigned differently than the first assignment.
    pub reassigned: usize,
}

/// Calibrates from a pattern and one (averaged) set of detections per pattern point, catching
/// mistakes: points not seen are left out; the model fitted to the assignment reprojects every
/// pattern point and the detections (`pixels_px` and the `extra_px` that matched no point) are
/// reassigned to the nearest reprojection and refitted until the assignment is stable (rows
/// that bow under a wide lens are followed this way); a point whose detection stays more than
/// 1 px and 8 times the median from its reprojection is left out and the rest refitted, the
/// worst first, at most a tenth of the points (a point measured wrong in the pattern file).
/// The mirrored-pattern check of [`calibrate`] applies.
pub fn calibrate_pattern(
    pattern: &Pattern,
    pixels_px: &[Option<[f64; 2]>],
    extra_px: &[[f64; 2]],
    opts: &CalibOptions,
    progress: &mut dyn FnMut(Progress),
) -> Result<PatternCalibration, CalibError> {
    let n = pattern.points_m.len();
    if pixels_px.len() != n {
        return Err(CalibError::Mismatch {
            floor: n,
            pixels: pixels_px.len(),
        });
    }
    let mut assigned: Vec<Option<[f64; 2]>> = pixels_px.to_vec();
    let mut rejected: Vec<usize> = Vec::new();
    let mut reassigned = 0usize;
    let max_rejected = n / 10;
    // Each round is a full fit; bounded.
    for _round in 0..(max_rejected + 6) {
        let used: Vec<usize> = (0..n)
            .filter(|k| assigned[*k].is_some() && !rejected.contains(k))
            .collect();
        let view = PatternView {
            floor_m: used.iter().map(|&k| pattern.points_m[k]).collect(),
            pixels_px: used.iter().filter_map(|&k| assigned[k]).collect(),
        };
        let cal = calibrate(std::slice::from_ref(&view), opts, progress)?;
        let errs: Vec<f64> = cal.points.iter().map(PointError::pixel_error_px).collect();
        let mut sorted = errs.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
        let threshold_px = (8.0 * median).max(1.0);
        let worst = errs
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, e)| (i, *e));
        if let Some((i, e)) = worst {
            if (e > threshold_px || e.is_nan()) && rejected.len() < max_rejected {
                rejected.push(used[i]);
                continue;
            }
        }
        // Reassign every detection to the nearest reprojected pattern point.
        let proj: Vec<Option<[f64; 2]>> = pattern
            .points_m
            .iter()
            .map(|f| {
                cal.camera
                    .floor_to_pixel(f[0], f[1])
                    .filter(|(u, v)| u.is_finite() && v.is_finite())
                    .map(|(u, v)| [u, v])
            })
            .collect();
        let fresh = reassign(&proj, &rejected, &assigned, extra_px);
        let changes = (0..n)
            .filter(|&k| !rejected.contains(&k) && fresh[k] != assigned[k])
            .count();
        if changes > 0 && fresh.iter().filter(|p| p.is_some()).count() >= used.len() {
            reassigned += changes;
            assigned = fresh;
            continue;
        }
        let rejected = rejected
            .iter()
            .map(|&k| {
                let f = pattern.points_m[k];
                let d = assigned[k].unwrap_or([f64::NAN; 2]);
                let error_px = proj[k].map_or(f64::NAN, |p| (p[0] - d[0]).hypot(p[1] - d[1]));
                let floor_error_m = pixel_to_floor(&cal.camera, d[0], d[1])
                    .map_or(f64::NAN, |q| (q.x_m - f[0]).hypot(q.y_m - f[1]));
                RejectedPoint {
                    index: k,
                    error_px,
                    floor_error_m,
                }
            })
            .collect();
        return Ok(PatternCalibration {
            calibration: cal,
            used,
            rejected,
            reassigned,
        });
    }
    Err(CalibError::Grid(
        "the assignment of the detections did not settle",
    ))
}

/// Each pattern point's nearest detection among all (`assigned` and `extra_px`), mutually
/// nearest and within 0.4 of the reprojected pattern's local spacing; rejected points keep
/// their detection.
fn reassign(
    proj: &[Option<[f64; 2]>],
    rejected: &[usize],
    assigned: &[Option<[f64; 2]>],
    extra_px: &[[f64; 2]],
) -> Vec<Option<[f64; 2]>> {
    let dets: Vec<[f64; 2]> = assigned
        .iter()
        .enumerate()
        .filter(|(k, _)| !rejected.contains(k))
        .filter_map(|(_, p)| *p)
        .chain(extra_px.iter().copied())
        .collect();
    let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let live: Vec<usize> = (0..proj.len())
        .filter(|k| !rejected.contains(k) && proj[*k].is_some())
        .collect();
    // Nearest pattern point of each detection.
    let owner: Vec<Option<usize>> = dets
        .iter()
        .map(|d| {
            live.iter()
                .filter_map(|&k| proj[k].map(|p| (k, dist(p, *d))))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(k, _)| k)
        })
        .collect();
    let mut out: Vec<Option<[f64; 2]>> = vec![None; proj.len()];
    for &k in rejected {
        if let Some(slot) = out.get_mut(k) {
            *slot = assigned.get(k).copied().flatten();
        }
    }
    for &k in &live {
        let Some(p) = proj[k] else { continue };
        let spacing = live
            .iter()
            .filter(|&&j| j != k)
            .filter_map(|&j| proj[j].map(|q| dist(p, q)))
            .fold(f64::INFINITY, f64::min);
        let best = dets
            .iter()
            .enumerate()
            .filter(|(i, _)| owner[*i] == Some(k))
            .map(|(i, d)| (i, dist(p, *d)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((i, d)) = best {
            if d < 0.4 * spacing {
                out[k] = Some(dets[i]);
            }
        }
    }
    out
}

/// The grid's direction in the image, radians in (-45°, 45°]: the mean of the nearest-neighbour
/// directions, folded modulo 90° (angle times four).
fn grid_angle(pts: &[[f64; 2]]) -> f64 {
    let (mut c4, mut s4) = (0.0, 0.0);
    for (i, p) in pts.iter().enumerate() {
        let nearest = pts
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, q)| [q[0] - p[0], q[1] - p[1]])
            .min_by(|a, b| a[0].hypot(a[1]).total_cmp(&b[0].hypot(b[1])));
        if let Some(d) = nearest {
            let a = d[1].atan2(d[0]);
            c4 += (4.0 * a).cos();
            s4 += (4.0 * a).sin();
        }
    }
    if c4.hypot(s4) > 1e-9 {
        s4.atan2(c4) / 4.0
    } else {
        0.0
    }
}

/// Why a pattern file was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum PatternError {
    /// Not TOML, or a field missing or of the wrong type.
    #[error("pattern file: {0}")]
    Syntax(String),
    /// Values out of range or inconsistent.
    #[error("pattern file: {0}")]
    Invalid(&'static str),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PatternRepr {
    #[serde(default)]
    rows: Option<u32>,
    #[serde(default)]
    cols: Option<u32>,
    #[serde(default)]
    row_lengths: Option<Vec<u32>>,
    #[serde(default)]
    first_m: Option<[f64; 2]>,
    #[serde(default)]
    right_m: Option<[f64; 2]>,
    #[serde(default)]
    down_m: Option<[f64; 2]>,
    #[serde(default)]
    points_m: Option<Vec<[f64; 2]>>,
    #[serde(default = "default_marker_diameter")]
    marker_diameter_m: f64,
}

fn default_marker_diameter() -> f64 {
    0.05
}

/// A calibration pattern: markers on the floor in rows as the camera sees them, listed in image
/// order (top row first, each row left to right). Rows may differ in length, so a pattern can
/// follow a wide lens's barrel-shaped field into the image corners.
#[derive(Debug, Clone, PartialEq)]
pub struct Pattern {
    /// Markers per row, top row first.
    pub row_lengths: Vec<u32>,
    /// Floor positions, m, in image order.
    pub points_m: Vec<[f64; 2]>,
    /// Marker diameter, m.
    pub marker_diameter_m: f64,
}

impl Pattern {
    /// A grid: `first_m` is the marker the camera sees top-left, `right_m` the floor step to
    /// its right-hand neighbour in the image, `down_m` to the one below it.
    pub fn grid(
        rows: u32,
        cols: u32,
        first_m: [f64; 2],
        right_m: [f64; 2],
        down_m: [f64; 2],
    ) -> Pattern {
        let mut points_m = Vec::with_capacity((rows * cols) as usize);
        for i in 0..rows {
            for j in 0..cols {
                let (fi, fj) = (f64::from(i), f64::from(j));
                points_m.push([
                    first_m[0] + fj * right_m[0] + fi * down_m[0],
                    first_m[1] + fj * right_m[1] + fi * down_m[1],
                ]);
            }
        }
        Pattern {
            row_lengths: vec![cols; rows as usize],
            points_m,
            marker_diameter_m: 0.05,
        }
    }

    /// Parses a pattern file. Either a grid (`rows`, `cols`, `first_m`, `right_m`, `down_m`) or
    /// explicit points (`points_m` in image order, with `rows` and `cols` or `row_lengths`);
    /// `marker_diameter_m` optional (0.05). Never panics.
    pub fn from_toml(text: &str) -> Result<Pattern, PatternError> {
        let r: PatternRepr =
            toml::from_str(text).map_err(|e| PatternError::Syntax(e.to_string()))?;
        if !(r.marker_diameter_m.is_finite() && r.marker_diameter_m > 0.0) {
            return Err(PatternError::Invalid("marker_diameter_m must be positive"));
        }
        let row_lengths = match (r.rows, r.cols, r.row_lengths) {
            (Some(rows), Some(cols), None) => {
                if !(2..=1000).contains(&rows) || !(2..=1000).contains(&cols) {
                    return Err(PatternError::Invalid("rows and cols must be 2..=1000"));
                }
                vec![cols; rows as usize]
            }
            (None, None, Some(lengths)) => {
                if !(2..=1000).contains(&lengths.len())
                    || lengths.iter().any(|&n| !(1..=1000).contains(&n))
                {
                    return Err(PatternError::Invalid(
                        "row_lengths must list 2..=1000 rows of 1..=1000 markers",
                    ));
                }
                lengths
            }
            _ => return Err(PatternError::Invalid("give rows and cols, or row_lengths")),
        };
        let total: u32 = row_lengths.iter().sum();
        let mut p = match (r.points_m, r.first_m, r.right_m, r.down_m) {
            (Some(points_m), None, None, None) => {
                if points_m.len() != total as usize {
                    return Err(PatternError::Invalid(
                        "points_m must hold one point per marker of the rows",
                    ));
                }
                Pattern {
                    row_lengths,
                    points_m,
                    marker_diameter_m: 0.05,
                }
            }
            (None, Some(f), Some(a), Some(b)) => {
                let cols = row_lengths[0];
                if row_lengths.iter().any(|&n| n != cols) {
                    return Err(PatternError::Invalid(
                        "a grid (first_m, right_m, down_m) needs rows and cols",
                    ));
                }
                Pattern::grid(row_lengths.len() as u32, cols, f, a, b)
            }
            _ => {
                return Err(PatternError::Invalid(
                    "give either points_m or all of first_m, right_m, down_m",
                ))
            }
        };
        if total < 4 {
            return Err(PatternError::Invalid("a pattern needs at least 4 markers"));
        }
        if !p
            .points_m
            .iter()
            .all(|q| q[0].is_finite() && q[1].is_finite() && q[0].abs() < 1e6 && q[1].abs() < 1e6)
        {
            return Err(PatternError::Invalid(
                "coordinates must be finite numbers below 1e6",
            ));
        }
        p.marker_diameter_m = r.marker_diameter_m;
        Ok(p)
    }

    /// The pattern file text of this pattern (explicit points).
    pub fn to_toml(&self) -> String {
        let mut s = String::from("# ADIS calibration pattern: floor positions in image order (top row first, left to right).\n");
        s.push_str(&format!(
            "marker_diameter_m = {:?}\n",
            self.marker_diameter_m
        ));
        s.push_str(&format!("row_lengths = {:?}\n", self.row_lengths));
        s.push_str("points_m = [\n");
        for p in &self.points_m {
            s.push_str(&format!("  [{:?}, {:?}],\n", p[0], p[1]));
        }
        s.push_str("]\n");
        s
    }

    /// Puts one frame's detections in the pattern's order: turned so that the grid's rows run
    /// along u (its direction from the nearest-neighbour vectors, so a camera turned by up to
    /// ±45° about the vertical is fine), sorted by v and cut into the rows, each row sorted by u.
    /// Needs exactly as many detections as markers, and rows bowed by the lens by less than half
    /// their spacing. O(n²) in the markers (a few hundred at most).
    pub fn order(&self, blobs: &[Blob]) -> Result<Vec<[f64; 2]>, CalibError> {
        let expected = self.points_m.len();
        if blobs.len() != expected {
            return Err(CalibError::WrongCount {
                expected,
                found: blobs.len(),
            });
        }
        let pts: Vec<[f64; 2]> = blobs.iter().map(|b| [b.u_px, b.v_px]).collect();
        if !pts.iter().all(|p| p[0].is_finite() && p[1].is_finite()) {
            return Err(CalibError::NotFinite);
        }
        // Undo the grid's rotation in the image (camera yaw, up to ±45°).
        let phi = grid_angle(&pts);
        let (c, s) = (phi.cos(), phi.sin());
        // Sort in the grid-aligned frame; keep the original pixels.
        let mut keyed: Vec<([f64; 2], [f64; 2])> = pts
            .iter()
            .map(|p| ([c * p[0] + s * p[1], -s * p[0] + c * p[1]], *p))
            .collect();
        keyed.sort_by(|a, b| a.0[1].total_cmp(&b.0[1]));
        let mut start = 0usize;
        for &n in &self.row_lengths {
            let end = (start + n as usize).min(keyed.len());
            keyed[start..end].sort_by(|a, b| a.0[0].total_cmp(&b.0[0]));
            start = end;
        }
        Ok(keyed.into_iter().map(|k| k.1).collect())
    }

    /// Rows and columns, if every row has the same length (a grid).
    pub fn grid_dims(&self) -> Option<(usize, usize)> {
        let cols = *self.row_lengths.first()? as usize;
        self.row_lengths
            .iter()
            .all(|&n| n as usize == cols)
            .then_some((self.row_lengths.len(), cols))
    }

    /// Row and column (from 0) of pattern point `index`, if there is one.
    pub fn row_col(&self, index: usize) -> Option<(usize, usize)> {
        let mut start = 0usize;
        for (r, &n) in self.row_lengths.iter().enumerate() {
            let n = n as usize;
            if index < start + n {
                return Some((r, index - start));
            }
            start += n;
        }
        None
    }

    /// A pattern point as people count: `row 3 col 5 (x 0.40 m, y -0.80 m)` (from 1, top row
    /// first, left to right in the image).
    pub fn describe_point(&self, index: usize) -> String {
        match (self.row_col(index), self.points_m.get(index)) {
            (Some((r, c)), Some(p)) => {
                format!(
                    "row {} col {} (x {:.2} m, y {:.2} m)",
                    r + 1,
                    c + 1,
                    p[0],
                    p[1]
                )
            }
            _ => format!("point {index}"),
        }
    }

    /// Matches one frame's detections to the pattern without needing every marker: markers
    /// touching the image border are left out; the grid is followed from the marker nearest the
    /// detections' centre to its neighbours (each within 1.5 times its nearest-neighbour
    /// distance, classed left/right/up/down in the grid's direction), so missing markers leave
    /// holes and rows may bow; the grid's extent then fixes each marker's row and column. Rows
    /// and columns swapped, a grid running diagonally or a whole edge row missing are errors
    /// saying so. A pattern of unequal rows needs every marker ([`Pattern::order`]).
    /// O(n²) in the detections, at most four times the pattern's markers.
    pub fn assign(
        &self,
        blobs: &[Blob],
        width_px: u32,
        height_px: u32,
    ) -> Result<Assignment, CalibError> {
        let n_pat = self.points_m.len();
        let mut border_px = Vec::new();
        let mut pts: Vec<[f64; 2]> = Vec::new();
        for b in blobs {
            if !(b.u_px.is_finite() && b.v_px.is_finite()) {
                return Err(CalibError::NotFinite);
            }
            if touches_border(b, width_px, height_px) {
                border_px.push([b.u_px, b.v_px]);
            } else {
                pts.push([b.u_px, b.v_px]);
            }
        }
        if pts.len() > 4 * n_pat + 16 {
            return Err(CalibError::Grid(
                "more than four times as many blobs as the pattern has markers",
            ));
        }
        if pts.len() < 4 {
            return Err(CalibError::TooFewPoints {
                needed: 4,
                got: pts.len(),
            });
        }
        let phi = grid_angle(&pts);
        if phi.abs() > 40f64.to_radians() {
            return Err(CalibError::OrientationAmbiguous {
                angle_deg: phi.to_degrees(),
            });
        }
        let Some((rows, cols)) = self.grid_dims() else {
            let blobs_in: Vec<Blob> = blobs
                .iter()
                .filter(|b| !touches_border(b, width_px, height_px))
                .copied()
                .collect();
            let ordered = self.order(&blobs_in)?;
            return Ok(Assignment {
                pixels_px: ordered.into_iter().map(Some).collect(),
                border_px,
                unmatched_px: Vec::new(),
            });
        };
        let (c, s) = (phi.cos(), phi.sin());
        let q: Vec<[f64; 2]> = pts
            .iter()
            .map(|p| [c * p[0] + s * p[1], -s * p[0] + c * p[1]])
            .collect();
        let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        let nearest: Vec<f64> = (0..q.len())
            .map(|i| {
                (0..q.len())
                    .filter(|&j| j != i)
                    .map(|j| dist(q[i], q[j]))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let (mx, my) = (
            q.iter().map(|p| p[0]).sum::<f64>() / q.len() as f64,
            q.iter().map(|p| p[1]).sum::<f64>() / q.len() as f64,
        );
        let mut starts: Vec<usize> = (0..q.len()).collect();
        starts.sort_by(|&a, &b| dist(q[a], [mx, my]).total_cmp(&dist(q[b], [mx, my])));
        let mut best: Option<Vec<Option<(i64, i64)>>> = None;
        for &start in starts.iter().take(5) {
            let coords = follow_grid(&q, &nearest, start);
            let placed = coords.iter().filter(|c| c.is_some()).count();
            let better = best
                .as_ref()
                .is_none_or(|b| placed > b.iter().filter(|c| c.is_some()).count());
            if better {
                best = Some(coords);
            }
            if 2 * placed > q.len() {
                break;
            }
        }
        let coords = best.unwrap_or_default();
        let placed: Vec<(usize, (i64, i64))> = coords
            .iter()
            .enumerate()
            .filter_map(|(k, c)| c.map(|c| (k, c)))
            .collect();
        if placed.len() < 4 {
            return Err(CalibError::Grid("fewer than 4 markers form a grid"));
        }
        let i0 = placed.iter().map(|p| p.1 .0).min().unwrap_or(0);
        let i1 = placed.iter().map(|p| p.1 .0).max().unwrap_or(0);
        let j0 = placed.iter().map(|p| p.1 .1).min().unwrap_or(0);
        let j1 = placed.iter().map(|p| p.1 .1).max().unwrap_or(0);
        let (rows_seen, cols_seen) = ((i1 - i0 + 1) as usize, (j1 - j0 + 1) as usize);
        if (rows_seen, cols_seen) != (rows, cols) {
            if (rows_seen, cols_seen) == (cols, rows) {
                return Err(CalibError::RowsColsSwapped {
                    rows_seen,
                    cols_seen,
                    rows,
                    cols,
                });
            }
            return Err(CalibError::GridShape {
                rows_seen,
                cols_seen,
                rows,
                cols,
            });
        }
        let mut pixels_px = vec![None; n_pat];
        for &(k, (i, j)) in &placed {
            let idx = (i - i0) as usize * cols + (j - j0) as usize;
            if let Some(slot) = pixels_px.get_mut(idx) {
                *slot = Some(pts[k]);
            }
        }
        let unmatched_px = coords
            .iter()
            .zip(&pts)
            .filter(|(c, _)| c.is_none())
            .map(|(_, p)| *p)
            .collect();
        Ok(Assignment {
            pixels_px,
            border_px,
            unmatched_px,
        })
    }
}

/// Grid coordinates (row, column) of the points reachable from `start` by steps to a neighbour
/// in one of the four grid directions (in the grid-aligned frame `q`; within 30 degrees of the
/// direction and 1.5 times the point's nearest-neighbour distance), breadth first; the first
/// point to claim a coordinate keeps it.
fn follow_grid(q: &[[f64; 2]], nearest: &[f64], start: usize) -> Vec<Option<(i64, i64)>> {
    let mut coords: Vec<Option<(i64, i64)>> = vec![None; q.len()];
    let mut taken = std::collections::HashSet::new();
    let mut queue = std::collections::VecDeque::with_capacity(q.len());
    coords[start] = Some((0, 0));
    taken.insert((0i64, 0i64));
    queue.push_back(start);
    while let Some(p) = queue.pop_front() {
        let Some((i, j)) = coords[p] else { continue };
        // The nearest candidate in each direction: +col, -col, +row, -row.
        let mut dir_best: [Option<(usize, f64)>; 4] = [None; 4];
        for (k, qk) in q.iter().enumerate() {
            if k == p {
                continue;
            }
            let (dx, dy) = (qk[0] - q[p][0], qk[1] - q[p][1]);
            let d = dx.hypot(dy);
            if d.is_nan() || d >= 1.5 * nearest[p] {
                continue;
            }
            // Within 30 degrees of a grid direction (a diagonal neighbour is not a step).
            let (major, minor) = (dx.abs().max(dy.abs()), dx.abs().min(dy.abs()));
            if minor > 0.58 * major {
                continue;
            }
            let dir = if dx.abs() >= dy.abs() {
                usize::from(dx < 0.0)
            } else {
                2 + usize::from(dy < 0.0)
            };
            if dir_best[dir].is_none_or(|b| d < b.1) {
                dir_best[dir] = Some((k, d));
            }
        }
        for (dir, cand) in dir_best.iter().enumerate() {
            let Some((k, _)) = *cand else { continue };
            if coords[k].is_some() {
                continue;
            }
            let c = match dir {
                0 => (i, j + 1),
                1 => (i, j - 1),
                2 => (i + 1, j),
                _ => (i - 1, j),
            };
            if taken.insert(c) {
                coords[k] = Some(c);
                queue.push_back(k);
            }
        }
    }
    coords
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dlt_recovers_an_exact_homography() {
        let h = Matrix3::new(500.0, 12.0, 320.0, -8.0, -498.0, 240.0, 0.01, -0.02, 1.0);
        let floor: Vec<[f64; 2]> = (0..5)
            .flat_map(|i| (0..4).map(move |j| [f64::from(i) * 0.4, f64::from(j) * 0.3]))
            .collect();
        let px: Vec<[f64; 2]> = floor
            .iter()
            .map(|p| apply_homography(&h, *p).unwrap_or([0.0; 2]))
            .collect();
        let est = normalized_dlt(&floor, &px).expect("dlt");
        for (f, q) in floor.iter().zip(&px) {
            let r = apply_homography(&est, *f).expect("finite");
            assert!((r[0] - q[0]).abs() < 1e-8 && (r[1] - q[1]).abs() < 1e-8);
        }
    }

    #[test]
    fn dlt_refuses_collinear_points() {
        let floor: Vec<[f64; 2]> = (0..6).map(|i| [f64::from(i), 2.0 * f64::from(i)]).collect();
        let px = floor.clone();
        assert_eq!(normalized_dlt(&floor, &px), Err(CalibError::Degenerate));
        assert!(matches!(
            normalized_dlt(&floor[..3], &px[..3]),
            Err(CalibError::TooFewPoints { .. })
        ));
        let mut bad = floor.clone();
        bad[0][0] = f64::NAN;
        assert_eq!(normalized_dlt(&bad, &px), Err(CalibError::NotFinite));
    }
}
