//! Seeing why: `adis locate --explain` (and `adis calibrate --explain`) on frames OpenCV drew,
//! the measured colour of markers of known colours against OpenCV's own HSV, `adis colour`'s
//! thresholds in a light where the defaults miss markers, and `adis eval accuracy --camera`
//! on a user's camera file.
use adis_tests::common;

use adis_vision::eval::Setup;
use adis_vision::Camera;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

fn adis(args: &[&str]) -> Output {
    Command::new(common::adis_bin())
        .args(args)
        .output()
        .unwrap()
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-explain-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The frames of tests/clients/marker_frames.py (drawn by OpenCV) in `dir`, and what they
/// hold; None when the venv is missing (and allowed to be).
fn opencv_frames(dir: &Path) -> Option<Value> {
    let python = common::repo_root().join("target/pyclients/bin/python");
    let has = Command::new(&python)
        .args(["-c", "import cv2, numpy"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !common::require_external(has, "OpenCV (opencv-python-headless) in target/pyclients") {
        return None;
    }
    let out = Command::new(&python)
        .arg(common::repo_root().join("tests/clients/marker_frames.py"))
        .arg(dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

/// A camera file of the frames' size (640x480): the simulated ceiling camera's.
fn camera_file(dir: &Path) -> PathBuf {
    let rig = Setup::default().renderer().rig;
    let p = dir.join("cam.toml");
    std::fs::write(
        &p,
        Camera::new(rig.lens, rig.floor_homography(), None)
            .unwrap()
            .to_toml(),
    )
    .unwrap();
    p
}

fn nearest(list: &[Value], u: f64, v: f64) -> (&Value, f64) {
    list.iter()
        .map(|c| {
            let d = (c["u_px"].as_f64().unwrap() - u).hypot(c["v_px"].as_f64().unwrap() - v);
            (c, d)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("a candidate")
}

#[test]
fn explain_lists_each_rejected_blob_with_its_reason() {
    let dir = tmp_dir("reasons");
    let Some(truth) = opencv_frames(&dir) else {
        return;
    };
    let cam = camera_file(&dir);
    let png = dir.join("why.png");
    let out = adis(&[
        "locate",
        "--camera",
        s(&cam),
        "--json",
        "--explain",
        s(&png),
        s(&dir.join("explain.png")),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let listed: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("why.json")).unwrap()).unwrap();
    let cands = listed["candidates"].as_array().unwrap();
    let expected = truth["explain"].as_array().unwrap();
    assert_eq!(cands.len(), expected.len(), "{cands:#?}");
    for e in expected {
        let (c, d) = nearest(
            cands,
            e["u_px"].as_f64().unwrap(),
            e["v_px"].as_f64().unwrap(),
        );
        assert!(d < 4.0, "{e} vs {c}");
        assert_eq!(c["verdict"], e["verdict"], "{c}");
    }
    // The rejected ones are listed on stderr with their reason.
    let err = stderr(&out);
    for reason in [
        "area 5 px < 12 px",
        "circularity 0.1",
        "colour: hue 13",
        "touches the image border",
    ] {
        assert!(err.contains(reason), "{reason:?} in {err}");
    }
    // The kept ones are the markers locate prints, numbered as it lists them.
    let markers = common::json_lines(out.stdout);
    assert_eq!(markers.len(), 3);
    for m in &markers {
        let (c, d) = nearest(
            cands,
            m["u_px"].as_f64().unwrap(),
            m["v_px"].as_f64().unwrap(),
        );
        assert!(d < 1.0 && c["marker"] == m["marker"], "{c} vs {m}");
    }
    let img = image::open(&png).unwrap();
    assert!(
        img.width() >= 1000,
        "enlarged to be readable: {}",
        img.width()
    );
    // calibrate --explain writes the same picture even when the frame cannot be used.
    let pattern = dir.join("pattern.toml");
    std::fs::write(
        &pattern,
        "rows = 2\ncols = 2\nfirst_m = [0.0, 0.0]\nright_m = [0.4, 0.0]\ndown_m = [0.0, -0.4]\n",
    )
    .unwrap();
    let png2 = dir.join("calib-why.png");
    let out = adis(&[
        "calibrate",
        "--pattern",
        s(&pattern),
        "--out",
        s(&dir.join("c.toml")),
        "--explain",
        s(&png2),
        s(&dir.join("explain.png")),
    ]);
    assert!(!out.status.success());
    assert!(
        png2.exists() && dir.join("calib-why.json").exists(),
        "{}",
        stderr(&out)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn measured_hsv_of_markers_matches_opencvs() {
    let dir = tmp_dir("hsv");
    let Some(truth) = opencv_frames(&dir) else {
        return;
    };
    let out = adis(&["colour", "--json", s(&dir.join("hsv.png"))]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rec = &common::json_lines(out.stdout)[0];
    let blobs = rec["blobs"].as_array().unwrap();
    let known = truth["hsv"].as_array().unwrap();
    assert_eq!(blobs.len(), known.len());
    let check = |hsv: &Value, k: &Value| {
        let dh = (hsv["hue_deg"].as_f64().unwrap() - k["hue_deg"].as_f64().unwrap() + 540.0)
            .rem_euclid(360.0)
            - 180.0;
        let ds = hsv["sat"].as_i64().unwrap() - k["sat"].as_i64().unwrap();
        let dv = hsv["val"].as_i64().unwrap() - k["val"].as_i64().unwrap();
        assert!(
            dh.abs() <= 2.0 && ds.abs() <= 4 && dv.abs() <= 4,
            "{hsv} vs OpenCV {k}"
        );
    };
    for k in known {
        let (b, d) = nearest(
            blobs,
            k["u_px"].as_f64().unwrap(),
            k["v_px"].as_f64().unwrap(),
        );
        assert!(d < 1.0);
        check(&b["hsv"], k);
    }
    // locate reports the measured colour too, and the configured one beside it.
    let cam = camera_file(&dir);
    let out = adis(&[
        "locate",
        "--camera",
        s(&cam),
        "--json",
        s(&dir.join("hsv.png")),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let m = &common::json_lines(out.stdout)[0];
    assert_eq!(m["colour_hue_deg"].as_f64(), Some(300.0));
    check(m, &known[0]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn colour_thresholds_find_every_marker_where_the_defaults_miss_some() {
    let dir = tmp_dir("dim");
    let Some(truth) = opencv_frames(&dir) else {
        return;
    };
    let frame = dir.join("dim.png");
    let drawn = truth["dim"].as_array().unwrap();
    let out = adis(&["colour", "--json", s(&frame)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let rec = &common::json_lines(out.stdout)[0];
    let t = &rec["thresholds"];
    let cam = camera_file(&dir);
    let locate = |extra: &[String]| {
        let mut args = vec![
            "locate".to_string(),
            "--camera".into(),
            s(&cam).into(),
            "--json".into(),
            s(&frame).into(),
        ];
        args.extend_from_slice(extra);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = adis(&args);
        assert!(out.status.success(), "{}", stderr(&out));
        common::json_lines(out.stdout)
            .into_iter()
            .filter(|m| m.get("u_px").is_some())
            .collect::<Vec<_>>()
    };
    let defaults = locate(&[]);
    assert!(
        defaults.len() < drawn.len(),
        "the defaults find {} of {}",
        defaults.len(),
        drawn.len()
    );
    let tuned = locate(&[
        "--hue-deg".into(),
        t["hue_deg"].to_string(),
        "--hue-width-deg".into(),
        t["hue_width_deg"].to_string(),
        "--sat-min".into(),
        t["sat_min"].to_string(),
        "--val-min".into(),
        t["val_min"].to_string(),
    ]);
    assert_eq!(tuned.len(), drawn.len(), "thresholds {t}");
    for d in drawn {
        let (_, e) = nearest(
            &tuned,
            d["u_px"].as_f64().unwrap(),
            d["v_px"].as_f64().unwrap(),
        );
        assert!(e < 0.5, "{d}: {e} px");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_accuracy_evaluates_a_users_camera_file() {
    let dir = tmp_dir("evalcam");
    let cam = dir.join("user.toml");
    // A user's camera: the wide lens, 3 m up, turned 30°, off the origin.
    let out = adis(&[
        "sim-camera",
        "--floor-point-m",
        "1,0.5",
        "--height-m",
        "3",
        "--yaw-deg",
        "30",
        "--wide",
        "--out",
        s(&cam),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = adis(&[
        "eval",
        "accuracy",
        "--camera",
        s(&cam),
        "--samples",
        "1",
        "--calibration-frames",
        "1",
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("3.00 m above (1.00, 0.50) m"),
        "{}",
        stderr(&out)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let camera = Camera::from_toml(&std::fs::read_to_string(&cam).unwrap()).unwrap();
    let points = Setup::for_camera(&camera).unwrap().measuring_points().len();
    assert_ne!(points, Setup::default().measuring_points().len());
    for m in v.as_array().unwrap() {
        // The points measured are those under that camera: around the floor point it hangs
        // over (the file's, not the built-in camera's at the origin).
        let pts = m["per_point"].as_array().unwrap();
        let mean = |k: usize| {
            pts.iter()
                .map(|p| p["truth_m"][k].as_f64().unwrap())
                .sum::<f64>()
                / pts.len() as f64
        };
        assert!(
            (mean(0) - 1.0).hypot(mean(1) - 0.5) < 0.25,
            "points centred on ({}, {})",
            mean(0),
            mean(1)
        );
        let o = &m["overall"];
        assert_eq!(o["points"].as_u64(), Some(points as u64), "{o}");
        assert_eq!(o["missed"].as_u64(), Some(0), "{o}");
        let max = o["max_m"].as_f64().unwrap();
        match m["mode"].as_str().unwrap() {
            "corrected" => assert!(max < 0.002, "{o}"),
            _ => assert!(max > 0.05, "the wide lens uncorrected: {o}"),
        }
    }
    // A camera file that is not one.
    std::fs::write(dir.join("bad.toml"), "format = 1\n").unwrap();
    let out = adis(&["eval", "accuracy", "--camera", s(&dir.join("bad.toml"))]);
    assert!(!out.status.success() && stderr(&out).contains("bad.toml"));
    let _ = std::fs::remove_dir_all(&dir);
}
