//! `adis locate`, `adis calibrate`, `adis render` and `adis eval` end to end, and their answers
//! to bad input (clear message, non-zero exit, no panic).
use adis_tests::common;

use adis_common::rng::Rng;
use adis_vision::eval::Setup;
use adis_vision::synthetic::{Marker, Renderer, Rig};
use adis_vision::Camera;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn adis(args: &[&str]) -> Output {
    Command::new(adis_tests::common::adis_bin())
        .args(args)
        .output()
        .unwrap()
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-cli-{name}-{}", std::process::id()));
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

/// The simulated ceiling camera of `adis render` / `adis eval`.
fn rig() -> Rig {
    Setup::default().renderer().rig
}

#[test]
fn locate_prints_floor_positions_of_markers_in_png_files() {
    let dir = tmp_dir("locate");
    let rig = rig();
    let renderer = Renderer::lab(rig);
    let cam = Camera::new(rig.lens, rig.floor_homography(), None).unwrap();
    let cam_path = dir.join("cam.toml");
    std::fs::write(&cam_path, cam.to_toml()).unwrap();
    let mut rng = Rng::new(3);
    let scenes = [
        vec![
            Marker::pink(0, 0.3, -0.2, 0.0, 0.05),
            Marker::pink(1, -1.7, 1.1, 0.0, 0.05),
        ],
        vec![
            Marker::pink(0, 1.9, 1.2, 0.0, 0.05),
            Marker::pink(1, -0.8, -1.3, 0.0, 0.05),
            Marker::pink(2, 0.0, 0.0, 0.0, 0.05),
        ],
        vec![],
    ];
    let mut files = Vec::new();
    for (k, markers) in scenes.iter().enumerate() {
        let p = dir.join(format!("img{k}.png"));
        std::fs::write(
            &p,
            renderer
                .render(markers, &mut rng)
                .unwrap()
                .to_png()
                .unwrap(),
        )
        .unwrap();
        files.push(p);
    }
    let out = adis(&[
        "locate",
        "--camera",
        s(&cam_path),
        s(&files[0]),
        s(&files[1]),
        s(&files[2]),
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let all = common::json_lines(out.stdout);
    // One line per marker, and one for the frame without any.
    assert_eq!(all.len(), 6, "{all:?}");
    let empty: Vec<&Value> = all.iter().filter(|r| r["image"] == s(&files[2])).collect();
    assert_eq!(
        empty,
        [&serde_json::json!({"image": s(&files[2]), "markers": 0})],
        "{all:?}"
    );
    let recs: Vec<Value> = all
        .into_iter()
        .filter(|r| r.get("markers").is_none())
        .collect();
    for (k, markers) in scenes.iter().enumerate() {
        let mine: Vec<&Value> = recs.iter().filter(|r| r["image"] == s(&files[k])).collect();
        assert_eq!(mine.len(), markers.len());
        for m in markers {
            let best = mine
                .iter()
                .map(|r| {
                    (r["x_m"].as_f64().unwrap() - m.x_m).hypot(r["y_m"].as_f64().unwrap() - m.y_m)
                })
                .fold(f64::INFINITY, f64::min);
            assert!(
                best < 0.003,
                "marker at ({}, {}): nearest fix {best} m away",
                m.x_m,
                m.y_m
            );
        }
        for r in &mine {
            assert!(
                r["u_px"].as_f64().is_some()
                    && r["v_px"].as_f64().is_some()
                    && r["area_px"].as_u64().is_some()
            );
        }
    }
    // Text mode names each image and marker.
    let out = adis(&["locate", "--camera", s(&cam_path), s(&files[1])]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("3 marker(s)") && text.contains("floor ("),
        "{text}"
    );
    // The other centroid estimators find the same markers, within a few mm of the default's.
    for mode in ["binary", "contour"] {
        let out = adis(&[
            "locate",
            "--camera",
            s(&cam_path),
            s(&files[1]),
            "--json",
            "--centroid",
            mode,
        ]);
        assert!(out.status.success(), "{mode}: {}", stderr(&out));
        let other = common::json_lines(out.stdout);
        assert_eq!(other.len(), 3, "{mode}: {other:?}");
        for o in &other {
            let best = recs
                .iter()
                .filter(|r| r["image"] == s(&files[1]))
                .map(|r| {
                    (r["x_m"].as_f64().unwrap() - o["x_m"].as_f64().unwrap())
                        .hypot(r["y_m"].as_f64().unwrap() - o["y_m"].as_f64().unwrap())
                })
                .fold(f64::INFINITY, f64::min);
            assert!(best < 0.005, "{mode}: {best} m from the coverage centroid");
        }
    }
    let out = adis(&[
        "locate",
        "--camera",
        s(&cam_path),
        s(&files[1]),
        "--centroid",
        "median",
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("contour"), "{}", stderr(&out));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn calibrate_from_rendered_pattern_images_then_locate() {
    let dir = tmp_dir("calibrate");
    let pattern = dir.join("pattern.toml");
    std::fs::write(
        &pattern,
        "rows = 9\ncols = 11\nfirst_m = [-2.0, 1.6]\nright_m = [0.4, 0.0]\ndown_m = [0.0, -0.4]\nmarker_diameter_m = 0.05\n",
    )
    .unwrap();
    let frames = dir.join("frames");
    let out = adis(&[
        "render",
        "--pattern",
        s(&pattern),
        "--out",
        s(&frames),
        "--frames",
        "3",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let cam = dir.join("cam.toml");
    let started = std::time::Instant::now();
    let out = adis(&[
        "calibrate",
        "--pattern",
        s(&pattern),
        "--out",
        s(&cam),
        s(&frames),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8(out.stdout.clone()).unwrap();
    assert!(text.contains("reprojection error: rms"), "{text}");
    let log = stderr(&out);
    assert!(
        log.contains("frame 3") && log.contains("fit: iteration"),
        "progress shown: {log}"
    );
    // At most one iteration line a second, plus the first and the last.
    let iteration_lines = log
        .lines()
        .filter(|l| l.starts_with("fit: iteration"))
        .count();
    let elapsed_s = started.elapsed().as_secs() as usize;
    assert!(
        iteration_lines <= elapsed_s + 2,
        "{iteration_lines} iteration lines in {elapsed_s} s: {log}"
    );
    let svg = std::fs::read_to_string(dir.join("cam-errors.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.matches("<circle").count() == 99);
    let camera = Camera::from_toml(&std::fs::read_to_string(&cam).unwrap()).unwrap();
    let rep = camera.report.clone().unwrap();
    assert!(
        rep.reprojection_rms_px < 0.1 && rep.lens_corrected,
        "{rep:?}"
    );
    // Locate markers between the pattern points with the new camera.
    let scenario = dir.join("scenario.toml");
    std::fs::write(
        &scenario,
        "[[marker]]\nid = 1\nx_m = 0.2\ny_m = 0.2\n[[marker]]\nid = 2\nx_m = -1.8\ny_m = -1.4\n[[marker]]\nid = 3\nx_m = 2.2\ny_m = 1.0\n",
    )
    .unwrap();
    let shots = dir.join("shots");
    let out = adis(&["render", "--scenario", s(&scenario), "--out", s(&shots)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = adis(&["locate", "--camera", s(&cam), s(&shots), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let recs = common::json_lines(out.stdout);
    assert_eq!(recs.len(), 3);
    for (x, y) in [(0.2, 0.2), (-1.8, -1.4), (2.2, 1.0)] {
        let best = recs
            .iter()
            .map(|r| (r["x_m"].as_f64().unwrap() - x).hypot(r["y_m"].as_f64().unwrap() - y))
            .fold(f64::INFINITY, f64::min);
        assert!(best < 0.01, "({x}, {y}): {best} m");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_accuracy_meets_the_goal_and_reproduces_the_paper_without_correction() {
    let dir = tmp_dir("eval");
    let out = adis(&[
        "eval",
        "accuracy",
        "--samples",
        "3",
        "--calibration-frames",
        "3",
        "--json",
        "--out",
        s(&dir),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let modes = v.as_array().unwrap();
    let get = |mode: &str| modes.iter().find(|m| m["mode"] == mode).unwrap().clone();
    let (c, u) = (get("corrected"), get("uncorrected"));
    let (cmax, cmean) = (
        c["overall"]["max_m"].as_f64().unwrap(),
        c["overall"]["mean_m"].as_f64().unwrap(),
    );
    let (umax, umean) = (
        u["overall"]["max_m"].as_f64().unwrap(),
        u["overall"]["mean_m"].as_f64().unwrap(),
    );
    eprintln!("corrected max {cmax} mean {cmean}; uncorrected max {umax} mean {umean}");
    assert!(
        cmax <= 0.01 && cmean <= 0.003,
        "goal: max {cmax} m, mean {cmean} m"
    );
    // The paper's uncorrected camera: max 8.7 cm, mean 3.9 cm.
    assert!(
        (0.05..0.2).contains(&umax) && (0.015..0.06).contains(&umean),
        "uncorrected max {umax} mean {umean}"
    );
    let points = c["per_point"].as_array().unwrap();
    assert!(
        points.len() > 80,
        "the 40 cm grid over the whole view: {} points",
        points.len()
    );
    for p in points {
        assert_eq!(p["found"], 3);
        assert!(p["std_m"][0].as_f64().is_some() && p["mode_m"][1].as_f64().is_some());
    }
    for f in [
        "error_corrected.png",
        "error_uncorrected.png",
        "std_x_corrected.png",
        "std_y_uncorrected.png",
        "points_corrected.svg",
        "accuracy.json",
    ] {
        let bytes = std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(bytes.len() > 100, "{f}");
    }
    let png = std::fs::read(dir.join("error_corrected.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_gets_a_clear_error_and_a_non_zero_exit() {
    let dir = tmp_dir("bad");
    let rig = rig();
    let good_cam = dir.join("cam.toml");
    std::fs::write(
        &good_cam,
        Camera::new(rig.lens, rig.floor_homography(), None)
            .unwrap()
            .to_toml(),
    )
    .unwrap();
    let pattern = dir.join("pattern.toml");
    std::fs::write(
        &pattern,
        "rows = 3\ncols = 3\nfirst_m = [0.0, 0.0]\nright_m = [0.4, 0.0]\ndown_m = [0.0, -0.4]\n",
    )
    .unwrap();
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let garbage = dir.join("garbage.png");
    std::fs::write(&garbage, b"\x89PNG\r\n\x1a\nnot really a png").unwrap();
    let missing_fields = dir.join("missing.toml");
    let full = std::fs::read_to_string(&good_cam).unwrap();
    let without_fx: String = full
        .lines()
        .filter(|l| !l.starts_with("fx_px"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&missing_fields, without_fx).unwrap();
    let singular = dir.join("singular.toml");
    let h_line = full.lines().find(|l| l.starts_with("homography")).unwrap();
    std::fs::write(
        &singular,
        full.replace(
            h_line,
            "homography = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]",
        ),
    )
    .unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![
                "locate".into(),
                "--camera".into(),
                s(&good_cam).into(),
                s(&garbage).into(),
            ],
            "cannot decode image",
        ),
        (
            vec![
                "locate".into(),
                "--camera".into(),
                s(&good_cam).into(),
                s(&dir.join("nope.png")).into(),
            ],
            "nope.png",
        ),
        (
            vec![
                "locate".into(),
                "--camera".into(),
                s(&missing_fields).into(),
                s(&garbage).into(),
            ],
            "missing field `fx_px`",
        ),
        (
            vec![
                "locate".into(),
                "--camera".into(),
                s(&singular).into(),
                s(&garbage).into(),
            ],
            "must be invertible",
        ),
        (
            vec![
                "locate".into(),
                "--camera".into(),
                s(&dir.join("none.toml")).into(),
                s(&garbage).into(),
            ],
            "cannot read",
        ),
        (
            vec![
                "locate".into(),
                "--camera".into(),
                s(&good_cam).into(),
                "--device".into(),
                "/dev/video-adis-none".into(),
            ],
            "no such device",
        ),
        (
            vec![
                "calibrate".into(),
                "--pattern".into(),
                s(&good_cam).into(),
                "--out".into(),
                s(&dir.join("o.toml")).into(),
                s(&garbage).into(),
            ],
            "pattern file",
        ),
        (
            vec![
                "calibrate".into(),
                "--pattern".into(),
                s(&pattern).into(),
                "--out".into(),
                s(&dir.join("o.toml")).into(),
                "--device".into(),
                "/dev/video-adis-none".into(),
            ],
            "no such device",
        ),
        (
            vec![
                "calibrate".into(),
                "--pattern".into(),
                s(&pattern).into(),
                "--out".into(),
                s(&dir.join("o.toml")).into(),
                s(&empty).into(),
            ],
            "no PNG or JPEG files",
        ),
        (
            vec![
                "eval".into(),
                "accuracy".into(),
                "--samples".into(),
                "0".into(),
            ],
            "at least 1",
        ),
    ];
    for (args, expect) in cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = adis(&args);
        let err = stderr(&out);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
        assert!(
            err.contains(expect),
            "{args:?}: expected {expect:?} in {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn locate_tells_markers_of_several_colours_apart() {
    let dir = tmp_dir("colours");
    let rig = rig();
    let cam_path = dir.join("cam.toml");
    std::fs::write(
        &cam_path,
        Camera::new(rig.lens, rig.floor_homography(), None)
            .unwrap()
            .to_toml(),
    )
    .unwrap();
    let green = Marker {
        albedo_rgb: [0.15, 0.75, 0.25],
        ..Marker::pink(1, -0.9, 0.6, 0.0, 0.05)
    };
    let markers = [Marker::pink(0, 0.5, -0.3, 0.0, 0.05), green];
    let img = dir.join("two.png");
    std::fs::write(
        &img,
        Renderer::lab(rig)
            .render(&markers, &mut Rng::new(4))
            .unwrap()
            .to_png()
            .unwrap(),
    )
    .unwrap();
    // Pink only: one marker.
    let out = adis(&["locate", "--camera", s(&cam_path), s(&img), "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(common::json_lines(out.stdout).len(), 1);
    // Pink and green.
    let out = adis(&[
        "locate",
        "--camera",
        s(&cam_path),
        s(&img),
        "--json",
        "--hue-deg",
        "300",
        "--hue-deg",
        "130",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let recs = common::json_lines(out.stdout);
    assert_eq!(recs.len(), 2, "{recs:?}");
    for (m, hue) in markers.iter().zip([300.0, 130.0]) {
        let r = recs
            .iter()
            .find(|r| r["colour_hue_deg"].as_f64() == Some(hue))
            .expect("one marker per colour");
        let e = (r["x_m"].as_f64().unwrap() - m.x_m).hypot(r["y_m"].as_f64().unwrap() - m.y_m);
        assert!(e < 0.003, "hue {hue}: {e} m");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_accuracy_meets_the_goal_with_the_papers_noise_level() {
    // 0.7 px of camera vibration gives about the paper's 5 mm sample standard deviation.
    let out = adis(&[
        "eval",
        "accuracy",
        "--samples",
        "10",
        "--calibration-frames",
        "3",
        "--jitter-px",
        "0.7",
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let c = v
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["mode"] == "corrected")
        .unwrap()["overall"]
        .clone();
    let (max, mean, sd) = (
        c["max_m"].as_f64().unwrap(),
        c["mean_m"].as_f64().unwrap(),
        c["sample_std_m"].as_f64().unwrap(),
    );
    eprintln!("vibrating camera: max {max} m, mean {mean} m, sample std {sd} m");
    assert!(
        (0.002..0.01).contains(&sd),
        "sample std {sd} m: the noise is there"
    );
    assert!(
        max <= 0.01 && mean <= 0.003,
        "goal: max {max} m, mean {mean} m"
    );
}
