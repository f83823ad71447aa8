//! Calibration catches a lab's mistakes, on frames rendered by an independent camera model:
//! OpenCV's `cv2.projectPoints` with lens distortion draws every disc of the pattern
//! (tests/clients/calib_render.py, the venv target/pyclients of scripts/setup.sh), our detector
//! finds them, [`Pattern::assign`] matches them and [`calibrate_pattern`] fits. One test per
//! mistake: a mirrored, turned-over or transposed pattern file; a hidden marker; rows and cols
//! swapped and a diagonal view; a wide lens whose rows bow more than their spacing; markers
//! cut by the image border; a pattern point measured 10 cm off. Where meaningful the fit is
//! compared with `cv2.calibrateCamera` on the same points.
use adis_vision::calib::{
    calibrate_pattern, CalibError, CalibOptions, Pattern, PatternCalibration,
};
use adis_vision::frame::read_image;
use adis_vision::{pixel_to_floor, Detector, DetectorConfig, Frame};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn python() -> Option<PathBuf> {
    let p = root().join("target/pyclients/bin/python");
    let ok = Command::new(&p)
        .args(["-c", "import cv2, numpy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        assert!(
            std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "python venv target/pyclients with opencv-python-headless missing (run scripts/setup.sh)"
        );
        eprintln!("SKIPPED: python venv target/pyclients with opencv-python-headless missing (run scripts/setup.sh)");
    }
    ok.then_some(p)
}

/// A scene: OpenCV's camera (K, distortion, pose) over a pattern.
struct Scene {
    name: &'static str,
    k: [f64; 4],
    dist: [f64; 5],
    /// Camera yaw about the vertical, degrees (0: image up is floor +y).
    yaw_deg: f64,
    pattern: Pattern,
    hide: Vec<usize>,
    crop_left_px: u32,
}

/// OpenCV's rvec/tvec for a ceiling camera at `pos` looking down, turned by `yaw_deg`, with
/// small tilts.
fn pose(yaw_deg: f64, pos: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    use nalgebra::{Rotation3, Vector3};
    // Camera axes in the floor frame: x right, y down the image, z down to the floor.
    let down = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let yaw = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
    let tilt = Rotation3::from_euler_angles(0.012, -0.009, 0.0);
    // R maps floor to camera: R = (yaw * down * tilt)^T.
    let r = (yaw * down * tilt).inverse();
    let t = -(r * Vector3::new(pos[0], pos[1], pos[2]));
    let rv = r.scaled_axis();
    ([rv.x, rv.y, rv.z], [t.x, t.y, t.z])
}

struct Rendered {
    frame: Frame,
    truth_px: Vec<Option<[f64; 2]>>,
}

fn scenes() -> Vec<Scene> {
    let webcam = [530.0, 530.0, 319.5, 239.5];
    let lens = [-0.17, 0.03, 0.001, -0.0005, 0.0];
    let grid = Pattern::grid(7, 9, [-2.0, 1.5], [0.5, 0.0], [0.0, -0.5]);
    // 17 rows of 21 at 0.3 m under a wide lens, into the image corners: the top row bows by
    // more than the row spacing, so sorting by v cannot cut the rows.
    // (8 cm discs: 5 cm ones shrink below the detector's minimum area in the corners.)
    let wide = Pattern {
        marker_diameter_m: 0.08,
        ..Pattern::grid(17, 21, [-3.0, 2.4], [0.3, 0.0], [0.0, -0.3])
    };
    vec![
        Scene {
            name: "webcam",
            k: webcam,
            dist: lens,
            yaw_deg: 3.0,
            pattern: grid.clone(),
            hide: vec![],
            crop_left_px: 0,
        },
        Scene {
            name: "hidden",
            k: webcam,
            dist: lens,
            yaw_deg: 3.0,
            pattern: grid.clone(),
            hide: vec![30],
            crop_left_px: 0,
        },
        Scene {
            name: "turned135",
            k: webcam,
            dist: lens,
            yaw_deg: 135.0,
            pattern: Pattern::grid(7, 7, [-1.5, 1.5], [0.5, 0.0], [0.0, -0.5]),
            hide: vec![],
            crop_left_px: 0,
        },
        Scene {
            name: "wide",
            k: [380.0, 380.0, 319.5, 239.5],
            dist: [-0.28, 0.07, 0.0, 0.0, -0.008],
            yaw_deg: 0.0,
            pattern: wide,
            hide: vec![],
            crop_left_px: 0,
        },
        Scene {
            name: "cut",
            k: webcam,
            dist: lens,
            yaw_deg: 0.0,
            pattern: grid,
            hide: vec![],
            // The left column's middle markers (barrel distortion pulls the corners inwards).
            crop_left_px: 64,
        },
    ]
}

/// Every scene rendered once by OpenCV (one Python start for all tests).
fn rendered() -> Option<&'static Vec<(Scene, Rendered)>> {
    static R: OnceLock<Option<Vec<(Scene, Rendered)>>> = OnceLock::new();
    R.get_or_init(|| {
        let py = python()?;
        let dir = std::env::temp_dir().join(format!("adis-calib-mistakes-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let scenes = scenes();
        let specs: Vec<Value> = scenes
            .iter()
            .map(|s| {
                let (rvec, tvec) = pose(s.yaw_deg, [0.04, -0.03, 4.0]);
                json!({
                    "out": dir.join(format!("{}.png", s.name)),
                    "width": 640, "height": 480, "K": s.k, "dist": s.dist,
                    "rvec": rvec, "tvec": tvec, "points_m": s.pattern.points_m,
                    "diameter_m": s.pattern.marker_diameter_m, "hide": s.hide, "seed": 7,
                    "crop_left_px": s.crop_left_px,
                })
            })
            .collect();
        let spec_path = dir.join("specs.json");
        std::fs::write(&spec_path, serde_json::to_vec(&specs).unwrap()).unwrap();
        let out = Command::new(&py)
            .arg(root().join("tests/clients/calib_render.py"))
            .arg("render")
            .arg(&spec_path)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let lines: Vec<Value> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), scenes.len());
        let r = scenes
            .into_iter()
            .zip(lines)
            .map(|(s, l)| {
                let frame = read_image(&dir.join(format!("{}.png", s.name))).unwrap();
                let truth_px = l["pixels_px"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|p| {
                        p.as_array()
                            .map(|a| [a[0].as_f64().unwrap(), a[1].as_f64().unwrap()])
                    })
                    .collect();
                (s, Rendered { frame, truth_px })
            })
            .collect();
        let _ = std::fs::remove_dir_all(&dir);
        Some(r)
    })
    .as_ref()
}

fn scene(name: &str) -> Option<&'static (Scene, Rendered)> {
    rendered()?.iter().find(|(s, _)| s.name == name)
}

fn detect(frame: &Frame) -> Vec<adis_vision::detect::Blob> {
    Detector::new(DetectorConfig::default())
        .detect(frame)
        .to_vec()
}

/// Assigns and calibrates one frame.
fn fit(pattern: &Pattern, frame: &Frame) -> Result<PatternCalibration, CalibError> {
    let blobs = detect(frame);
    let a = pattern.assign(&blobs, frame.width_px(), frame.height_px())?;
    let opts = CalibOptions::new(frame.width_px(), frame.height_px());
    calibrate_pattern(pattern, &a.pixels_px, &a.unmatched_px, &opts, &mut |_| {})
}

/// The worst floor error of the fitted camera at the true (OpenCV) pixels of the pattern, m.
fn worst_floor_error_m(
    pc: &PatternCalibration,
    pattern: &Pattern,
    truth: &[Option<[f64; 2]>],
) -> f64 {
    pattern
        .points_m
        .iter()
        .zip(truth)
        .filter_map(|(f, t)| {
            let t = (*t)?;
            let q = pixel_to_floor(&pc.calibration.camera, t[0], t[1]).ok()?;
            Some((q.x_m - f[0]).hypot(q.y_m - f[1]))
        })
        .fold(0.0, f64::max)
}

fn with_points(pattern: &Pattern, points_m: Vec<[f64; 2]>) -> Pattern {
    Pattern {
        points_m,
        ..pattern.clone()
    }
}

#[test]
fn a_mirrored_turned_over_or_transposed_pattern_is_refused() {
    let Some((s, r)) = scene("webcam") else {
        return;
    };
    let good = fit(&s.pattern, &r.frame).expect("the right file calibrates");
    assert!(worst_floor_error_m(&good, &s.pattern, &r.truth_px) < 0.003);
    let p = &s.pattern.points_m;
    let wrong = [
        (
            "mirrored (down_m negated)",
            p.iter().map(|q| [q[0], -q[1]]).collect::<Vec<_>>(),
        ),
        (
            "turned over (right_m negated)",
            p.iter().map(|q| [-q[0], q[1]]).collect(),
        ),
        (
            "transposed (right_m and down_m swapped)",
            p.iter().map(|q| [-q[1], -q[0]]).collect(),
        ),
    ];
    for (what, pts) in wrong {
        match fit(&with_points(&s.pattern, pts), &r.frame) {
            Err(e @ CalibError::Mirrored { below_m }) => {
                eprintln!("{what}: {e}");
                assert!((3.5..4.5).contains(&below_m), "{what}: {below_m} m below");
                assert!(e.to_string().contains("below the floor"));
            }
            other => panic!("{what}: expected the mirrored-pattern error, got {other:?}"),
        }
    }
}

#[test]
fn a_hidden_marker_is_named_and_the_rest_calibrates() {
    let Some((s, r)) = scene("hidden") else {
        return;
    };
    let blobs = detect(&r.frame);
    assert_eq!(blobs.len(), 62, "one of 63 hidden");
    let a = s.pattern.assign(&blobs, 640, 480).expect("assigned");
    assert_eq!(a.missing(), [30]);
    assert_eq!(
        s.pattern.describe_point(30),
        "row 4 col 4 (x -0.50 m, y 0.00 m)"
    );
    for (k, (got, want)) in a.pixels_px.iter().zip(&r.truth_px).enumerate() {
        if let (Some(g), Some(w)) = (got, want) {
            assert!(
                (g[0] - w[0]).hypot(g[1] - w[1]) < 0.5,
                "point {k}: {g:?} vs {w:?}"
            );
        }
    }
    let pc = fit(&s.pattern, &r.frame).expect("calibrates without the hidden marker");
    assert_eq!(pc.used.len(), 62);
    let worst = worst_floor_error_m(&pc, &s.pattern, &r.truth_px);
    eprintln!("hidden marker: floor error max {:.2} mm", worst * 1e3);
    assert!(worst < 0.003, "{worst} m");
}

#[test]
fn swapped_rows_and_cols_and_a_diagonal_view_say_so() {
    let Some((s, r)) = scene("webcam") else {
        return;
    };
    let swapped = Pattern::grid(9, 7, [-2.0, 1.5], [0.0, -0.5], [0.5, 0.0]);
    let e = fit(&swapped, &r.frame).unwrap_err();
    eprintln!("{e}");
    assert_eq!(
        e,
        CalibError::RowsColsSwapped {
            rows_seen: 7,
            cols_seen: 9,
            rows: 9,
            cols: 7
        }
    );
    assert!(e.to_string().contains("rows and cols are swapped"));
    let _ = s;
    let Some((s, r)) = scene("turned135") else {
        return;
    };
    let e = fit(&s.pattern, &r.frame).unwrap_err();
    eprintln!("{e}");
    assert!(
        matches!(e, CalibError::OrientationAmbiguous { .. }),
        "{e:?}"
    );
}

#[test]
fn a_wide_lens_whose_rows_bow_more_than_their_spacing_calibrates() {
    let Some((s, r)) = scene("wide") else { return };
    // The precondition, on OpenCV's pixels: the top row bows by more than the row spacing.
    let cols = 21;
    let top: Vec<[f64; 2]> = r.truth_px[..cols].iter().map(|p| p.unwrap()).collect();
    let second: Vec<[f64; 2]> = r.truth_px[cols..2 * cols]
        .iter()
        .map(|p| p.unwrap())
        .collect();
    let bow = top[0][1].max(top[cols - 1][1]) - top[cols / 2][1];
    let spacing = second[cols / 2][1] - top[cols / 2][1];
    eprintln!("wide lens: top row bows {bow:.1} px, row spacing {spacing:.1} px");
    assert!(bow > spacing, "bow {bow} spacing {spacing}");
    // Sorting by v and cutting into rows (Pattern::order, the assignment before the grid was
    // followed) misassigns even OpenCV's exact points of this frame.
    let exact: Vec<adis_vision::detect::Blob> = r
        .truth_px
        .iter()
        .map(|p| {
            let p = p.unwrap();
            adis_vision::detect::Blob {
                u_px: p[0],
                v_px: p[1],
                area_px: 30,
                circularity: 1.0,
                bbox_px: [1, 1, 2, 2],
            }
        })
        .collect();
    let sorted = s.pattern.order(&exact).expect("every point");
    let wrong = sorted
        .iter()
        .zip(&r.truth_px)
        .filter(|(g, w)| {
            let w = w.unwrap();
            (g[0] - w[0]).hypot(g[1] - w[1]) > 1.0
        })
        .count();
    eprintln!(
        "wide lens: sorting by v misassigns {wrong} of {} points",
        exact.len()
    );
    assert!(wrong > 0);
    let blobs = detect(&r.frame);
    let a = s.pattern.assign(&blobs, 640, 480).expect("assigned");
    eprintln!(
        "wide: {} blobs, border {:?}, missing {:?}, unmatched {:?}",
        blobs.len(),
        a.border_px,
        a.missing(),
        a.unmatched_px
    );
    let mut lm_rms_px = f64::NAN;
    let pc = calibrate_pattern(
        &s.pattern,
        &a.pixels_px,
        &a.unmatched_px,
        &CalibOptions::new(640, 480),
        &mut |p| {
            if let adis_vision::calib::Progress::Iteration { rms_px, .. } = p {
                lm_rms_px = rms_px;
            }
        },
    )
    .expect("the wide lens calibrates");
    eprintln!("wide lens: the lens fit's own rms {lm_rms_px:.4} px");
    eprintln!("rejected {:?} reassigned {}", pc.rejected, pc.reassigned);
    let worst = worst_floor_error_m(&pc, &s.pattern, &r.truth_px);
    let d = pc.calibration.camera.lens.distortion;
    eprintln!(
        "wide lens: {} points, floor error max {:.2} mm, k1 {:.4}",
        pc.used.len(),
        worst * 1e3,
        d.k1
    );
    // Every detected marker matched to its own pattern point (a few corner markers shrink below
    // the detector's minimum area).
    for (k, (got, want)) in a.pixels_px.iter().zip(&r.truth_px).enumerate() {
        if let (Some(g), Some(w)) = (got, want) {
            assert!(
                (g[0] - w[0]).hypot(g[1] - w[1]) < 1.0,
                "point {k}: {g:?} vs {w:?}"
            );
        }
    }
    assert!(a.missing().len() <= 5, "{:?}", a.missing());
    assert_eq!(pc.used.len(), 17 * 21 - a.missing().len());
    assert!(worst < 0.005, "{worst} m");
    // OpenCV's calibrateCamera on the same points: a reprojection error of the same order
    // (measured: ours 0.027 px, the lens fit's own as well, OpenCV's 0.020 px: our
    // Levenberg-Marquardt stops short of OpenCV's minimum in this nearly level view).
    let Some(py) = python() else { return };
    let pts = &pc.calibration.points;
    let spec = json!({
        "width": 640, "height": 480, "K": [512.0, 512.0, 319.5, 239.5],
        "points_m": pts.iter().map(|p| p.floor_m).collect::<Vec<_>>(),
        "pixels_px": pts.iter().map(|p| p.detected_px).collect::<Vec<_>>(),
    });
    let path = std::env::temp_dir().join(format!("adis-calib-cv-{}.json", std::process::id()));
    std::fs::write(&path, spec.to_string()).unwrap();
    let out = Command::new(&py)
        .arg(root().join("tests/clients/calib_render.py"))
        .arg("calibrate")
        .arg(&path)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&path);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cv: Value = serde_json::from_slice(&out.stdout).unwrap();
    let cv_rms = cv["rms_px"].as_f64().unwrap();
    let report = pc.calibration.camera.report.unwrap();
    let i = pc.calibration.camera.lens.intrinsics;
    eprintln!(
        "wide lens: ours fx {:.1} k1 {:.4} rms {:.4} px; cv2.calibrateCamera fx {:.1} k1 {:.4} rms {:.4} px (true fx 380, k1 -0.28)",
        i.fx_px, d.k1, report.reprojection_rms_px, cv["K"][0], cv["dist"][0], cv_rms
    );
    assert!(
        report.reprojection_rms_px <= 1.5 * cv_rms + 0.005,
        "ours {} px, OpenCV {cv_rms} px",
        report.reprojection_rms_px
    );
}

#[test]
fn markers_cut_by_the_border_are_flagged_and_left_out() {
    let Some((s, r)) = scene("cut") else { return };
    let blobs = detect(&r.frame);
    eprintln!(
        "left column, OpenCV: {:?}",
        (0..7).map(|i| r.truth_px[i * 9]).collect::<Vec<_>>()
    );
    let a = s
        .pattern
        .assign(&blobs, r.frame.width_px(), r.frame.height_px())
        .expect("assigned");
    eprintln!(
        "cut frame: {} blobs, {} touching the border, missing {:?}",
        blobs.len(),
        a.border_px.len(),
        a.missing()
    );
    assert!(!a.border_px.is_empty(), "some markers are cut");
    // Each cut marker's pattern point is missing, not matched to a biased centroid.
    assert_eq!(
        a.missing().len(),
        a.border_px.len() + r.truth_px.iter().filter(|t| t.is_none()).count()
    );
    for k in a.missing() {
        assert_eq!(
            s.pattern.row_col(k).map(|rc| rc.1),
            Some(0),
            "point {k} is in the left column"
        );
    }
    let pc = fit(&s.pattern, &r.frame).expect("calibrates");
    let worst = worst_floor_error_m(&pc, &s.pattern, &r.truth_px);
    eprintln!("cut frame: floor error max {:.2} mm", worst * 1e3);
    assert!(pc.rejected.is_empty(), "{:?}", pc.rejected);
    assert!(worst < 0.003, "{worst} m");
}

#[test]
fn a_pattern_point_measured_10_cm_off_is_named_with_its_error() {
    let Some((s, r)) = scene("webcam") else {
        return;
    };
    let mut pts = s.pattern.points_m.clone();
    pts[31][0] += 0.10;
    let wrong = with_points(&s.pattern, pts);
    let pc = fit(&wrong, &r.frame).expect("calibrates without the wrong point");
    assert_eq!(pc.rejected.len(), 1, "{:?}", pc.rejected);
    let rej = pc.rejected[0];
    eprintln!(
        "rejected {}: {:.1} px, {:.3} m",
        wrong.describe_point(rej.index),
        rej.error_px,
        rej.floor_error_m
    );
    assert_eq!(rej.index, 31);
    assert!((0.09..0.11).contains(&rej.floor_error_m), "{rej:?}");
    let worst = worst_floor_error_m(&pc, &s.pattern, &r.truth_px);
    assert!(worst < 0.003, "{worst} m");
    // The lens is the one the right file gives, not a drifted one.
    let good = fit(&s.pattern, &r.frame).expect("right file");
    let (a, b) = (pc.calibration.camera.lens, good.calibration.camera.lens);
    // (In a nearly level single view the focal length is weakly observable: docs/vision.md.)
    assert!(
        (a.intrinsics.fx_px - b.intrinsics.fx_px).abs() < 0.15 * b.intrinsics.fx_px,
        "{a:?} vs {b:?}"
    );
}

mod assign_never_panics {
    use adis_vision::calib::Pattern;
    use adis_vision::detect::Blob;
    use proptest::prelude::*;

    fn coord() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => 0.0f64..640.0,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => -1e300f64..1e300,
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Any detections, grid-like or not: an assignment or an error, never a panic, and an
        /// assignment uses each detection at most once.
        #[test]
        fn any_detections(
            pts in prop::collection::vec((coord(), coord(), 0u32..700, 0u32..700), 0..120),
            jitter in 0.0f64..30.0,
            grid in any::<bool>(),
        ) {
            let pattern = Pattern::grid(5, 6, [0.0, 0.0], [0.4, 0.0], [0.0, -0.4]);
            let mut blobs: Vec<Blob> = pts
                .iter()
                .map(|&(u, v, x, y)| Blob { u_px: u, v_px: v, area_px: 30, circularity: 0.9, bbox_px: [x, y, x + 5, y + 5] })
                .collect();
            if grid {
                // A jittered grid with holes.
                for (k, b) in blobs.iter_mut().enumerate() {
                    b.u_px = 100.0 + 50.0 * (k % 6) as f64 + jitter * ((k * 7) % 5) as f64 / 5.0;
                    b.v_px = 100.0 + 50.0 * (k / 6) as f64;
                    b.bbox_px = [200, 200, 205, 205];
                }
            }
            if let Ok(a) = pattern.assign(&blobs, 640, 480) {
                let mut used: Vec<[u64; 2]> = a
                    .pixels_px
                    .iter()
                    .flatten()
                    .map(|p| [p[0].to_bits(), p[1].to_bits()])
                    .collect();
                let n = used.len();
                used.sort_unstable();
                used.dedup();
                prop_assert_eq!(used.len(), n);
                prop_assert_eq!(a.pixels_px.len(), 30);
            }
        }
    }
}
