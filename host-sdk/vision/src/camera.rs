//! The camera model: pinhole intrinsics, Brown-Conrady lens distortion, the floor homography,
//! and the camera file (TOML) that stores them.
//!
//! Conventions: pixel coordinates `(u_px, v_px)` have their origin at the *centre* of the top-left
//! pixel (as OpenCV's moments do), u to the right, v down. Normalized coordinates `(x, y)` are
//! `((u - cx) / fx, (v - cy) / fy)` before distortion is applied. Distortion follows OpenCV's
//! order and formula (k1, k2, p1, p2, k3), so coefficients are interchangeable with
//! `cv2.calibrateCamera`'s.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Focal length along u, px.
    pub fx_px: f64,
    /// Focal length along v, px.
    pub fy_px: f64,
    /// Principal point, u, px.
    pub cx_px: f64,
    /// Principal point, v, px.
    pub cy_px: f64,
}

impl Intrinsics {
    /// The camera matrix K.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx_px, 0.0, self.cx_px, 0.0, self.fy_px, self.cy_px, 0.0, 0.0, 1.0,
        )
    }
}

/// Brown-Conrady radial-tangential distortion (OpenCV's 5-coefficient model), dimensionless.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Distortion {
    /// Radial, r^2.
    pub k1: f64,
    /// Radial, r^4.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
    /// Radial, r^6.
    pub k3: f64,
}

impl Distortion {
    /// No distortion (the paper's model).
    pub const NONE: Distortion = Distortion {
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
    };

    /// Whether every coefficient is zero.
    pub fn is_none(&self) -> bool {
        *self == Self::NONE
    }

    /// Distorts normalized coordinates.
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }

    /// Inverts [`Distortion::apply`]: OpenCV's fixed-point iteration, then Newton steps until
    /// the residual is below 1e-12. `None` when it does not converge (far outside the lens's
    /// field, where the model folds over).
    pub fn remove(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        if self.is_none() {
            return Some((xd, yd));
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..8 {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            if radial.abs() < 1e-9 {
                return None;
            }
            let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
            let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
            x = (xd - dx) / radial;
            y = (yd - dy) / radial;
        }
        for _ in 0..20 {
            let (fx, fy) = self.apply(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex * ex + ey * ey < 1e-24 {
                return Some((x, y));
            }
            // Jacobian of apply at (x, y).
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            let dradial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3); // d radial / d r2
            let j11 = radial + x * dradial * 2.0 * x + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
            let j12 = x * dradial * 2.0 * y + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j21 = y * dradial * 2.0 * x + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
            let j22 = radial + y * dradial * 2.0 * y + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
            let det = j11 * j22 - j12 * j21;
            if !det.is_finite() || det.abs() < 1e-12 {
                return None;
            }
            x -= (j22 * ex - j12 * ey) / det;
            y -= (-j21 * ex + j11 * ey) / det;
            if !(x.is_finite() && y.is_finite()) {
                return None;
            }
        }
        let (fx, fy) = self.apply(x, y);
        ((fx - xd).hypot(fy - yd) < 1e-9).then_some((x, y))
    }
}

/// Intrinsics plus distortion for an image of a given size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lens {
    /// Image width, px.
    pub width_px: u32,
    /// Image height, px.
    pub height_px: u32,
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
    /// Lens distortion.
    pub distortion: Distortion,
}

impl Lens {
    /// Camera-frame direction (z forward) to distorted pixel; `None` behind the camera.
    pub fn project(&self, p_camera: Vector3<f64>) -> Option<(f64, f64)> {
        if p_camera.z <= 1e-9 {
            return None;
        }
        let (xd, yd) = self
            .distortion
            .apply(p_camera.x / p_camera.z, p_camera.y / p_camera.z);
        let k = &self.intrinsics;
        Some((k.fx_px * xd + k.cx_px, k.fy_px * yd + k.cy_px))
    }

    /// Whether a camera-frame point is inside the lens model's field: in front of the camera and
    /// within the radius where the radial distortion is still monotonic (beyond it the polynomial
    /// folds back and far-away points would wrongly land inside the image).
    pub fn in_field(&self, p_camera: Vector3<f64>) -> bool {
        if p_camera.z <= 1e-9 {
            return false;
        }
        let r = (p_camera.x / p_camera.z).hypot(p_camera.y / p_camera.z);
        let d = &self.distortion;
        let slope = |r: f64| {
            let r2 = r * r;
            1.0 + r2 * (3.0 * d.k1 + r2 * (5.0 * d.k2 + r2 * 7.0 * d.k3))
        };
        let steps = 200;
        (0..=steps).all(|i| slope(r * f64::from(i) / f64::from(steps)) > 0.0)
    }

    /// Distorted pixel to normalized undistorted coordinates.
    pub fn normalize(&self, u_px: f64, v_px: f64) -> Option<(f64, f64)> {
        let k = &self.intrinsics;
        self.distortion
            .remove((u_px - k.cx_px) / k.fx_px, (v_px - k.cy_px) / k.fy_px)
    }

    /// Distorted pixel to the pixel an ideal pinhole camera with the same K would see.
    pub fn undistort_px(&self, u_px: f64, v_px: f64) -> Option<(f64, f64)> {
        let (x, y) = self.normalize(u_px, v_px)?;
        let k = &self.intrinsics;
        Some((k.fx_px * x + k.cx_px, k.fy_px * y + k.cy_px))
    }

    /// Ideal pinhole pixel to distorted pixel (inverse of [`Lens::undistort_px`]).
    pub fn distort_px(&self, u_px: f64, v_px: f64) -> (f64, f64) {
        let k = &self.intrinsics;
        let (xd, yd) = self
            .distortion
            .apply((u_px - k.cx_px) / k.fx_px, (v_px - k.cy_px) / k.fy_px);
        (k.fx_px * xd + k.cx_px, k.fy_px * yd + k.cy_px)
    }
}

/// Why a camera file was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum CameraFileError {
    /// Not TOML, or a field is missing, misspelt or of the wrong type (toml's message names it).
    #[error("camera file: {0}")]
    Syntax(String),
    /// The file's format version is not one this build reads.
    #[error("camera file: format {found} is not supported (this build reads format {supported})")]
    Format {
        /// Version in the file.
        found: u32,
        /// Version this build reads.
        supported: u32,
    },
    /// A value is out of range (non-finite, non-positive focal length, singular homography...).
    #[error("camera file: {field}: {reason}")]
    Invalid {
        /// The offending field.
        field: &'static str,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The `[capture]` section asks for a value that is no setting.
    #[error("camera file: {0}")]
    Capture(String),
}

/// Statistics of the calibration that produced a camera file (informative; not needed to use it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct CalibrationReport {
    /// Pattern points used.
    pub points: u32,
    /// RMS distance between detected and reprojected pattern points, px.
    pub reprojection_rms_px: f64,
    /// Largest such distance, px.
    pub reprojection_max_px: f64,
    /// RMS floor distance between the pattern and its detected points mapped to the floor, m.
    pub floor_rms_m: f64,
    /// Largest such distance, m.
    pub floor_max_m: f64,
    /// Whether lens distortion was estimated (false: the paper's homography-only model).
    pub lens_corrected: bool,
}

/// Image size section of the camera file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageSize {
    /// Width, px.
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
}

/// Floor section of the camera file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FloorSection {
    /// Row-major H mapping floor `(x_m, y_m, 1)` to undistorted pixels `(u_px, v_px, 1)`, up to
    /// scale (paper eq. 5 with W = 0); eq. 6 applies its inverse.
    pub homography: [[f64; 3]; 3],
}

/// The camera file as stored (`format = 1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraFileRepr {
    format: u32,
    image: ImageSize,
    intrinsics: Intrinsics,
    distortion: Distortion,
    floor: FloorSection,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    calibration: Option<CalibrationReport>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    capture: Option<super::webcam::CaptureSettings>,
}

/// A calibrated camera: lens model and floor homography. Invariant: every number finite, focal
/// lengths positive, the homography invertible.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Lens model.
    pub lens: Lens,
    /// Floor to undistorted pixel.
    pub floor_to_px: Matrix3<f64>,
    /// Undistorted pixel to floor (the inverse, eq. 6).
    pub px_to_floor: Matrix3<f64>,
    /// How it was calibrated, if known.
    pub report: Option<CalibrationReport>,
    /// The optional `[capture]` section: fixed exposure, gain and white balance a V4L2 webcam
    /// is set to when it opens (see [`super::webcam`]).
    pub capture: Option<super::webcam::CaptureSettings>,
}

/// Where a calibrated camera hangs over the floor, recovered from its floor homography.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorPose {
    /// Optical centre, world frame (floor x, y; z up), m. Its z is the camera height H of the
    /// paper's eq. 8 and its (x, y) the floor point (x3, y3) under the camera.
    pub position_world_m: Vector3<f64>,
    /// World to camera rotation (camera: x right, y down in the image, z along the view).
    pub world_to_camera: Rotation3<f64>,
}

/// The camera file format version this build reads and writes.
pub const CAMERA_FILE_FORMAT: u32 = 1;

impl Camera {
    /// A camera from its parts; checks the invariant.
    pub fn new(
        lens: Lens,
        floor_to_px: Matrix3<f64>,
        report: Option<CalibrationReport>,
    ) -> Result<Camera, CameraFileError> {
        let inv = |field, reason| CameraFileError::Invalid { field, reason };
        if lens.width_px == 0
            || lens.height_px == 0
            || lens.width_px > 65_536
            || lens.height_px > 65_536
        {
            return Err(inv("image", "width_px and height_px must be 1..=65536"));
        }
        let k = &lens.intrinsics;
        if ![k.fx_px, k.fy_px, k.cx_px, k.cy_px]
            .iter()
            .all(|v| v.is_finite())
        {
            return Err(inv("intrinsics", "values must be finite"));
        }
        if k.fx_px <= 0.0 || k.fy_px <= 0.0 {
            return Err(inv("intrinsics", "fx_px and fy_px must be positive"));
        }
        let d = &lens.distortion;
        if ![d.k1, d.k2, d.p1, d.p2, d.k3]
            .iter()
            .all(|v| v.is_finite() && v.abs() < 1e6)
        {
            return Err(inv(
                "distortion",
                "coefficients must be finite (and below 1e6)",
            ));
        }
        if !floor_to_px.iter().all(|v| v.is_finite()) {
            return Err(inv("floor.homography", "values must be finite"));
        }
        let scale = floor_to_px.abs().max();
        if scale <= 0.0 || !scale.is_finite() {
            return Err(inv("floor.homography", "must not be zero"));
        }
        let h = floor_to_px / scale;
        let px_to_floor = h
            .try_inverse()
            .filter(|m| m.iter().all(|v| v.is_finite()) && h.determinant().abs() > 1e-15)
            .ok_or(inv("floor.homography", "must be invertible"))?;
        Ok(Camera {
            lens,
            floor_to_px: h,
            px_to_floor,
            report,
            capture: None,
        })
    }

    /// Parses a camera file (TOML). Never panics.
    pub fn from_toml(text: &str) -> Result<Camera, CameraFileError> {
        let r: CameraFileRepr =
            toml::from_str(text).map_err(|e| CameraFileError::Syntax(e.to_string()))?;
        if r.format != CAMERA_FILE_FORMAT {
            return Err(CameraFileError::Format {
                found: r.format,
                supported: CAMERA_FILE_FORMAT,
            });
        }
        let h = r.floor.homography;
        if let Some(c) = &r.capture {
            c.control_writes()
                .map_err(|e| CameraFileError::Capture(e.to_string()))?;
        }
        let capture = r.capture;
        Camera::new(
            Lens {
                width_px: r.image.width_px,
                height_px: r.image.height_px,
                intrinsics: r.intrinsics,
                distortion: r.distortion,
            },
            Matrix3::from_fn(|i, j| h[i][j]),
            r.calibration,
        )
        .map(|c| Camera { capture, ..c })
    }

    /// The camera file (TOML), with a header comment.
    pub fn to_toml(&self) -> String {
        let r = CameraFileRepr {
            format: CAMERA_FILE_FORMAT,
            image: ImageSize {
                width_px: self.lens.width_px,
                height_px: self.lens.height_px,
            },
            intrinsics: self.lens.intrinsics,
            distortion: self.lens.distortion,
            floor: FloorSection {
                homography: std::array::from_fn(|i| {
                    std::array::from_fn(|j| self.floor_to_px[(i, j)])
                }),
            },
            calibration: self.report.clone(),
            capture: self.capture,
        };
        let body = toml::to_string(&r).unwrap_or_default();
        format!(
            "# ADIS camera calibration (docs/vision.md). Distortion: OpenCV order k1 k2 p1 p2 k3.\n\
             # floor.homography maps floor (x_m, y_m, 1) to undistorted pixels (paper eq. 5).\n{body}"
        )
    }

    /// The camera's pose from its floor homography. The homography of a pinhole camera is
    /// `K [r1 r2 t]` up to scale (paper eq. 5 with W = 0), so `K^-1 H` gives the first two
    /// columns of the rotation and the translation, scaled; the scale is fixed by making `r1`
    /// and `r2` unit vectors, its sign by putting the camera above the floor, and the camera
    /// centre is `-R^T t`. `None` for a degenerate homography. Exact for a noise-free
    /// homography; with a calibrated one the rotation is re-orthonormalized.
    pub fn floor_pose(&self) -> Option<FloorPose> {
        let m = self.lens.intrinsics.matrix().try_inverse()? * self.floor_to_px;
        let (m1, m2, m3) = (
            m.column(0).into_owned(),
            m.column(1).into_owned(),
            m.column(2).into_owned(),
        );
        let norm = (m1.norm() + m2.norm()) / 2.0;
        if !(norm.is_finite() && norm > 1e-12) {
            return None;
        }
        let mut lambda = 1.0 / norm;
        let r3 = (m1 * lambda).cross(&(m2 * lambda));
        // The camera centre's height is -r3 . t, and flips sign with lambda (r3 does not).
        if -r3.dot(&(m3 * lambda)) < 0.0 {
            lambda = -lambda;
        }
        let (r1, r2, t) = (m1 * lambda, m2 * lambda, m3 * lambda);
        let r3 = r1.cross(&r2);
        let raw = Matrix3::from_columns(&[r1, r2, r3]);
        let r = Rotation3::from_matrix_eps(&raw, 1e-12, 100, Rotation3::identity());
        let c = -(r.inverse() * t);
        let ok = c.iter().all(|v| v.is_finite()) && c.z > 0.0;
        ok.then_some(FloorPose {
            position_world_m: c,
            world_to_camera: r,
        })
    }

    /// What the camera sees of the floor: the image border (`per_side` points on each side,
    /// corners included) mapped to the floor through the lens model and eq. 6. Border pixels
    /// with no floor position (beyond the horizon, outside the lens model) are left out.
    pub fn floor_border_m(&self, per_side: u32) -> Vec<[f64; 2]> {
        let n = per_side.max(2);
        let (w, h) = (
            f64::from(self.lens.width_px) - 1.0,
            f64::from(self.lens.height_px) - 1.0,
        );
        let mut out = Vec::new();
        for k in 0..n {
            let f = f64::from(k) / f64::from(n - 1);
            for (u, v) in [
                (f * w, 0.0),
                (w, f * h),
                ((1.0 - f) * w, h),
                (0.0, (1.0 - f) * h),
            ] {
                if let Ok(p) = super::floor::pixel_to_floor(self, u, v) {
                    out.push([p.x_m, p.y_m]);
                }
            }
        }
        out
    }

    /// What the camera sees of the floor, as traced: the image's edge (the outer edges of
    /// the border pixels, -0.5 and width - 0.5 in pixel-centre coordinates) walked every
    /// `step_px` pixels (at most; 1 px if not finite or below 0.05 px) clockwise in the image
    /// from the top-left corner, each point undistorted with the lens model and taken to the
    /// floor by eq. 6 (the chain detections go through), then thinned (Douglas-Peucker)
    /// where that moves the outline by less than `tolerance_m`. The ring is in boundary
    /// order and is *not* convex in general (a barrel-distorted view's edges bow inwards on
    /// the floor). Points with no floor position (beyond the horizon, outside the lens
    /// model) are left out.
    pub fn floor_outline_m(&self, step_px: f64, tolerance_m: f64) -> Vec<[f64; 2]> {
        let step = if step_px.is_finite() && step_px >= 0.05 {
            step_px
        } else {
            1.0
        };
        let (u0, v0) = (-0.5, -0.5);
        let (u1, v1) = (
            f64::from(self.lens.width_px) - 0.5,
            f64::from(self.lens.height_px) - 0.5,
        );
        let corners = [(u0, v0), (u1, v0), (u1, v1), (u0, v1)];
        let mut ring = Vec::new();
        for s in 0..4 {
            let (a, b) = (corners[s], corners[(s + 1) % 4]);
            let len = (b.0 - a.0).abs() + (b.1 - a.1).abs();
            // At most 2^20 points a side whatever the step.
            let n = ((len / step).ceil().clamp(1.0, 1_048_576.0)) as u32;
            for k in 0..n {
                let f = f64::from(k) / f64::from(n);
                let (u, v) = (a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f);
                if let Ok(p) = super::floor::pixel_to_floor(self, u, v) {
                    ring.push([p.x_m, p.y_m]);
                }
            }
        }
        let tol = if tolerance_m.is_finite() && tolerance_m > 0.0 {
            tolerance_m
        } else {
            0.0
        };
        thin_ring(&ring, tol)
    }

    /// Floor point (height 0) to the distorted pixel where this camera sees it.
    pub fn floor_to_pixel(&self, x_m: f64, y_m: f64) -> Option<(f64, f64)> {
        let p = self.floor_to_px * Vector3::new(x_m, y_m, 1.0);
        if p.z.abs() < 1e-12 {
            return None;
        }
        Some(self.lens.distort_px(p.x / p.z, p.y / p.z))
    }
}

/// Douglas-Peucker on a closed ring: the vertices kept are those without which the outline
/// would move by more than `tol`. Anchored on the first vertex and the one farthest from it.
fn thin_ring(ring: &[[f64; 2]], tol: f64) -> Vec<[f64; 2]> {
    if ring.len() < 4 || tol <= 0.0 {
        return ring.to_vec();
    }
    let d2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let far = (1..ring.len())
        .max_by(|&i, &j| d2(ring[0], ring[i]).total_cmp(&d2(ring[0], ring[j])))
        .unwrap_or(1);
    let mut keep = vec![false; ring.len()];
    keep[0] = true;
    keep[far] = true;
    let seg_dist = |p: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l2 = dx * dx + dy * dy;
        let t = if l2 > 0.0 {
            (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
    };
    // Spans (i, j) of indices along the ring (j may wrap: index modulo len).
    let n = ring.len();
    let mut stack = vec![(0usize, far), (far, n)];
    while let Some((i, j)) = stack.pop() {
        if j <= i + 1 {
            continue;
        }
        let (a, b) = (ring[i], ring[j % n]);
        let (mut worst, mut at) = (0.0, i);
        for (k, &p) in ring.iter().enumerate().take(j).skip(i + 1) {
            let d = seg_dist(p, a, b);
            if d > worst {
                worst = d;
                at = k;
            }
        }
        if worst > tol {
            keep[at] = true;
            stack.push((i, at));
            stack.push((at, j));
        }
    }
    ring.iter()
        .zip(keep)
        .filter_map(|(p, k)| k.then_some(*p))
        .collect()
}

#[cfg(test)]
mod pose_tests {
    use super::*;
    use crate::synthetic::{webcam_lens, Rig};

    #[test]
    fn pose_from_the_homography_of_a_known_rig() {
        for (pos, yaw_deg, tilt) in [
            ([1.0, 2.0, 3.0], 0.0, 0.0),
            ([-0.5, 4.0, 2.6], 37.0, 0.02),
            ([3.0, -1.0, 4.2], -120.0, -0.03),
        ] {
            let rig = Rig::ceiling(webcam_lens(), pos, f64::to_radians(yaw_deg), tilt, 0.01);
            // Any scale and sign of the stored homography gives the same pose.
            for scale in [1.0, -0.003] {
                let cam = Camera::new(rig.lens, rig.floor_homography() * scale, None).unwrap();
                let pose = cam.floor_pose().unwrap();
                let e = (pose.position_world_m - Vector3::from(pos)).norm();
                assert!(e < 1e-9, "{pos:?}: {:?}", pose.position_world_m);
                let de = (pose.world_to_camera.matrix() - rig.world_to_camera.matrix()).norm();
                assert!(de < 1e-9, "{pos:?} rotation off by {de}");
            }
            let cam = Camera::new(rig.lens, rig.floor_homography(), None).unwrap();
            let border = cam.floor_border_m(8);
            assert_eq!(border.len(), 32);
            // Each border point is where the rig's ray through that border pixel meets the floor.
            let corner = rig.pixel_to_plane(0.0, 0.0, 0.0).unwrap();
            assert!(border
                .iter()
                .any(|p| (p[0] - corner.0).hypot(p[1] - corner.1) < 1e-6));
        }
    }
}
