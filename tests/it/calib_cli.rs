//! `adis calibrate` tells a lab's mistakes, end to end, on frames OpenCV's camera model renders
//! (tests/clients/calib_render.py: `cv2.projectPoints` with lens distortion): a hidden marker
//! named and calibrated around, a mirrored pattern file refused with the reason, a pattern point
//! measured 10 cm off named with its error.
use adis_tests::common;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn adis(args: &[&str]) -> Output {
    Command::new(common::adis_bin())
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn calibrate_names_hidden_markers_mirrored_files_and_wrong_points() {
    let py = root().join("target/pyclients/bin/python");
    let ok = Command::new(&py)
        .args(["-c", "import cv2, numpy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !common::require_external(
        ok,
        "python venv target/pyclients with opencv-python-headless",
    ) {
        return;
    }
    let dir = std::env::temp_dir().join(format!("adis-calib-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // A 7 x 9 grid at 0.5 m under a webcam 4 m up (fx 530 px, k1 -0.17), turned 3 degrees.
    let points: Vec<[f64; 2]> = (0..7)
        .flat_map(|i| (0..9).map(move |j| [-2.0 + 0.5 * f64::from(j), 1.5 - 0.5 * f64::from(i)]))
        .collect();
    let frame = dir.join("hidden.png");
    let spec = json!([{
        "out": frame, "width": 640, "height": 480, "K": [530.0, 530.0, 319.5, 239.5],
        "dist": [-0.17, 0.03, 0.001, -0.0005, 0.0],
        "rvec": [3.1287282683280213, 0.08184409793205626, -0.014570939638451177],
        "tvec": [-0.0023740345197576437, 0.01595103187104724, 4.000279981269104],
        "points_m": points, "diameter_m": 0.05, "hide": [30], "seed": 7,
    }]);
    std::fs::write(dir.join("spec.json"), spec.to_string()).unwrap();
    let out = Command::new(&py)
        .arg(root().join("tests/clients/calib_render.py"))
        .arg("render")
        .arg(dir.join("spec.json"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let grid = "rows = 7\ncols = 9\nfirst_m = [-2.0, 1.5]\nright_m = [0.5, 0.0]\n";
    let files = [
        ("good.toml", format!("{grid}down_m = [0.0, -0.5]\n")),
        (
            "mirrored.toml",
            "rows = 7\ncols = 9\nfirst_m = [-2.0, -1.5]\nright_m = [0.5, 0.0]\ndown_m = [0.0, 0.5]\n"
                .to_string(),
        ),
        ("wrong_point.toml", {
            let mut p = points.clone();
            p[31][0] += 0.10;
            format!("rows = 7\ncols = 9\npoints_m = {p:?}\n")
        }),
    ];
    for (name, text) in &files {
        std::fs::write(dir.join(name), text).unwrap();
    }
    let run = |pattern: &str| {
        let o = adis(&[
            "calibrate",
            "--pattern",
            dir.join(pattern).to_str().unwrap(),
            "--out",
            dir.join("cam.toml").to_str().unwrap(),
            frame.to_str().unwrap(),
        ]);
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (ok, err) = run("good.toml");
    assert!(ok, "{err}");
    assert!(
        err.contains("62 markers, 62 of the pattern's 63 matched, used; missing row 4 col 4 (x -0.50 m, y 0.00 m)"),
        "{err}"
    );
    let (ok, err) = run("mirrored.toml");
    assert!(!ok, "{err}");
    assert!(
        err.contains(
            "the pattern file is mirrored, turned over or transposed: with it the camera would be"
        ),
        "{err}"
    );
    assert!(err.contains("m below the floor"), "{err}");
    let (ok, err) = run("wrong_point.toml");
    assert!(ok, "{err}");
    assert!(
        err.contains("warning: pattern point row 4 col 5 (x 0.10 m, y 0.00 m) left out of the fit"),
        "{err}"
    );
    assert!(err.contains("(0.100 m on the floor)"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
