//! ADIS's detector against OpenCV's cvtColor + inRange + findContours + moments on the same
//! frames (bench/vision/opencv_detect.py, opencv-python-headless from scripts/setup.sh's venv):
//! the same markers, and our HSV equals OpenCV's on all 2^24 colours.
//!
//! Centroids: OpenCV has two. The moments of the thresholded pixels
//! (`connectedComponentsWithStats`, or `moments` of the filled region) are what our binary
//! centroid computes, and agree to 1e-9 px. The moments of the contour *polygon* (through the
//! centres of the boundary pixels) are a different estimator: they differ from OpenCV's own pixel
//! moments by up to ~0.06 px on 6 px markers, and from ours by exactly as much.
mod common;
#[path = "common/vision.rs"]
mod vision_common;

use host_sdk::vision::detect::rgb_to_hsv_cv;
use host_sdk::vision::{CentroidMode, Detector, DetectorConfig, Frame};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use vision_common::{pinhole, scene};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python() -> Option<PathBuf> {
    let p = root().join("target/pyclients/bin/python");
    let ok = Command::new(&p)
        .args(["-c", "import cv2, numpy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    common::require_external(
        ok,
        "python venv target/pyclients with opencv-python-headless",
    )
    .then_some(p)
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn centroids_agree_with_opencv() {
    let Some(py) = python() else { return };
    let dir = tmp_dir("opencv");
    let mut frames: Vec<(PathBuf, Frame)> = Vec::new();
    for seed in 1..=3 {
        let (f, _) = scene(pinhole(640, 480), 30, 0.05, seed, true);
        frames.push((dir.join(format!("vga_{seed}.png")), f));
    }
    let (f, _) = scene(pinhole(1920, 1080), 40, 0.05, 11, true);
    frames.push((dir.join("hd.png"), f));
    for (p, f) in &frames {
        std::fs::write(p, f.to_png().unwrap()).unwrap();
    }
    let cfg = DetectorConfig {
        centroid: CentroidMode::Binary,
        ..DetectorConfig::default()
    };
    let out = Command::new(&py)
        .arg(root().join("bench/vision/opencv_detect.py"))
        .arg("--json")
        .args(frames.iter().map(|(p, _)| p.as_os_str()))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let recs: Vec<Value> = common::json_lines(out.stdout);
    assert_eq!(recs.len(), frames.len());
    let (mut worst_pixels, mut worst_contour, mut compared) = (0.0f64, 0.0f64, 0);
    // OpenCV's contour centroids against OpenCV's own pixel centroids.
    let mut worst_cv_internal = 0.0f64;
    for rec in &recs {
        let get = |key: &str| -> Vec<(f64, f64)> {
            rec[key]
                .as_array()
                .unwrap()
                .iter()
                .map(|m| (m["u_px"].as_f64().unwrap(), m["v_px"].as_f64().unwrap()))
                .collect()
        };
        let (px, ct) = (get("pixels"), get("contour"));
        for c in &ct {
            let d = px
                .iter()
                .map(|p| (p.0 - c.0).hypot(p.1 - c.1))
                .fold(f64::INFINITY, f64::min);
            worst_cv_internal = worst_cv_internal.max(d);
        }
    }
    for ((_, frame), rec) in frames.iter().zip(&recs) {
        let mut d = Detector::new(cfg);
        let ours: Vec<(f64, f64, u32)> = d
            .detect(frame)
            .iter()
            .map(|b| (b.u_px, b.v_px, b.area_px))
            .collect();
        for (key, worst) in [
            ("pixels", &mut worst_pixels),
            ("contour", &mut worst_contour),
        ] {
            let theirs: Vec<(f64, f64)> = rec[key]
                .as_array()
                .unwrap()
                .iter()
                .map(|m| (m["u_px"].as_f64().unwrap(), m["v_px"].as_f64().unwrap()))
                .collect();
            assert_eq!(
                theirs.len(),
                ours.len(),
                "{key}: OpenCV found {} markers, we {}",
                theirs.len(),
                ours.len()
            );
            for o in &ours {
                let dist = theirs
                    .iter()
                    .map(|t| (t.0 - o.0).hypot(t.1 - o.1))
                    .fold(f64::INFINITY, f64::min);
                *worst = worst.max(dist);
                compared += 1;
            }
        }
    }
    eprintln!(
        "compared {compared}: worst vs OpenCV pixel moments {worst_pixels:.2e} px, vs contour moments {worst_contour:.4} px (OpenCV contour vs OpenCV pixels {worst_cv_internal:.4} px)"
    );
    assert!(compared > 100);
    assert!(
        worst_pixels <= 0.05,
        "pixel centroids differ by {worst_pixels} px"
    );
    assert!(
        worst_pixels < 1e-9,
        "pixel centroids differ by {worst_pixels} px (same pixels, same sums)"
    );
    assert!(
        worst_contour <= 0.1,
        "contour centroids differ by {worst_contour} px"
    );
    assert!(
        (worst_contour - worst_cv_internal).abs() < 1e-6,
        "our gap to contour moments ({worst_contour}) is OpenCV's own ({worst_cv_internal})"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn hsv_equals_opencv_on_every_colour() {
    let Some(py) = python() else { return };
    let dir = tmp_dir("hsv");
    let table = dir.join("hsv.bin");
    let out = Command::new(&py)
        .arg(root().join("bench/vision/opencv_detect.py"))
        .arg("--hsv-table")
        .arg(&table)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&table).unwrap();
    assert_eq!(bytes.len(), 3 << 24);
    let mut bad = 0u64;
    let mut first = None;
    for (i, hsv) in bytes.chunks_exact(3).enumerate() {
        let (r, g, b) = ((i >> 16) as u8, (i >> 8) as u8, i as u8);
        let ours = rgb_to_hsv_cv(r, g, b);
        if ours != (hsv[0], hsv[1], hsv[2]) {
            bad += 1;
            first.get_or_insert((r, g, b, ours, [hsv[0], hsv[1], hsv[2]]));
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(bad, 0, "{bad} colours differ, first {first:?}");
}
