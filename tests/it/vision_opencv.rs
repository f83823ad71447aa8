//! ADIS's detector against OpenCV's cvtColor + inRange + findContours + moments on the same
//! frames (bench/vision/opencv_detect.py, opencv-python-headless from scripts/setup.sh's venv):
//! the same markers, and our HSV equals OpenCV's on all 2^24 colours.
//!
//! Centroids: OpenCV has two. The moments of the contour *polygon* (findContours' border through
//! the centres of the boundary pixels, then `moments`), the classic pipeline's, are what our
//! `Contour` centroid computes; the moments of the thresholded pixels
//! (`connectedComponentsWithStats`) are our `Binary` one. Each agrees with its OpenCV twin to
//! 1e-9 px; the two estimators differ from each other by up to ~0.06 px on 6 px markers.
use adis_tests::common;
use adis_vision::scenes as vision_common;

use adis_common::rng::Rng;
use adis_vision::detect::rgb_to_hsv_cv;
use adis_vision::{CentroidMode, Detector, DetectorConfig, Frame};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use vision_common::{pinhole, scene};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn centroids_agree_with_opencv() {
    let Some(py) = common::opencv_python() else {
        return;
    };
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
    let mut worst_binary_vs_contour = 0.0f64;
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
        for (key, mode, worst) in [
            ("pixels", CentroidMode::Binary, &mut worst_pixels),
            ("contour", CentroidMode::Contour, &mut worst_contour),
            (
                "contour",
                CentroidMode::Binary,
                &mut worst_binary_vs_contour,
            ),
        ] {
            let mut d = Detector::new(DetectorConfig {
                centroid: mode,
                ..DetectorConfig::default()
            });
            let ours: Vec<(f64, f64)> = d.detect(frame).iter().map(|b| (b.u_px, b.v_px)).collect();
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
        "compared {compared}: binary vs OpenCV pixel moments {worst_pixels:.2e} px, contour vs OpenCV contour moments {worst_contour:.2e} px; binary vs contour moments {worst_binary_vs_contour:.4} px (OpenCV's contour vs its pixel moments {worst_cv_internal:.4} px)"
    );
    assert!(compared > 150);
    // Issue 6's criterion (within 0.05 px of OpenCV's findContours + moments), with the
    // estimator OpenCV uses: the same border, the same polygon, the same sums.
    assert!(
        worst_contour <= 0.05,
        "contour centroids differ from OpenCV's by {worst_contour} px"
    );
    assert!(
        worst_contour < 1e-9,
        "contour centroids differ from OpenCV's by {worst_contour} px (same border, same sums)"
    );
    assert!(
        worst_pixels < 1e-9,
        "pixel centroids differ from OpenCV's by {worst_pixels} px (same pixels, same sums)"
    );
    // The two estimators really differ on these frames (so the contour comparison is not the
    // pixel one in disguise), by exactly OpenCV's own gap between them.
    assert!(
        worst_binary_vs_contour > 0.01,
        "binary and contour centroids should differ on 6 px markers ({worst_binary_vs_contour} px)"
    );
    assert!(
        (worst_binary_vs_contour - worst_cv_internal).abs() < 1e-6,
        "our binary centroids' gap to contour moments ({worst_binary_vs_contour}) is OpenCV's own ({worst_cv_internal})"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A frame of ragged blobs: each a few overlapping discs plus 1-pixel-wide random walks
/// (necks, spurs, loops with holes), one per 64 px cell, some cut by the image border. Exact
/// colours (no noise), so both detectors see the same mask.
fn ragged_frame(seed: u64) -> Frame {
    let (w, h) = (640usize, 480usize);
    let mut rng = Rng::new(seed);
    let mut rgb = vec![90u8; w * h * 3];
    let mut set = |x: i64, y: i64| {
        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
            let i = 3 * (y as usize * w + x as usize);
            rgb[i..i + 3].copy_from_slice(&[255, 0, 255]);
        }
    };
    for cy in (0..h as i64).step_by(64) {
        for cx in (0..w as i64).step_by(64) {
            // Centre within the cell; the first column and row hang over the image border.
            let (ox, oy) = (
                cx + 8 + (rng.uniform() * 48.0) as i64,
                cy + 8 + (rng.uniform() * 48.0) as i64,
            );
            let (ox, oy) = if cx == 0 { (ox - 16, oy) } else { (ox, oy) };
            let (ox, oy) = if cy == 0 { (ox, oy - 16) } else { (ox, oy) };
            for _ in 0..1 + (rng.uniform() * 3.0) as usize {
                let (dx, dy) = (rng.uniform() * 10.0 - 5.0, rng.uniform() * 10.0 - 5.0);
                let r = 2.0 + rng.uniform() * 5.0;
                let ri = r.ceil() as i64 + 1;
                for y in -ri..=ri {
                    for x in -ri..=ri {
                        let (fx, fy) = (x as f64 - dx, y as f64 - dy);
                        if fx * fx + fy * fy <= r * r {
                            set(ox + x, oy + y);
                        }
                    }
                }
            }
            for _ in 0..(rng.uniform() * 3.0) as usize {
                let (mut x, mut y) = (ox, oy);
                for _ in 0..(rng.uniform() * 25.0) as usize {
                    x = (x + (rng.uniform() * 3.0) as i64 - 1).clamp(ox - 20, ox + 20);
                    y = (y + (rng.uniform() * 3.0) as i64 - 1).clamp(oy - 20, oy + 20);
                    set(x, y);
                }
            }
        }
    }
    Frame::from_rgb(w as u32, h as u32, rgb).unwrap()
}

/// The contour centroid on shapes far from discs (non-convex, thin necks, spurs, holes, cut by
/// the border), where a border-following slip would move the polygon: still OpenCV's to 1e-9 px.
#[test]
fn contour_centroids_equal_opencv_on_ragged_blobs() {
    let Some(py) = common::opencv_python() else {
        return;
    };
    let dir = tmp_dir("opencv-ragged");
    let frames: Vec<(PathBuf, Frame)> = (1..=4)
        .map(|seed| (dir.join(format!("ragged_{seed}.png")), ragged_frame(seed)))
        .collect();
    for (p, f) in &frames {
        std::fs::write(p, f.to_png().unwrap()).unwrap();
    }
    let out = Command::new(&py)
        .arg(root().join("bench/vision/opencv_detect.py"))
        .args(["--json", "--min-area", "1"])
        .args(frames.iter().map(|(p, _)| p.as_os_str()))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let recs: Vec<Value> = common::json_lines(out.stdout);
    let (mut compared, mut worst, mut on_border, mut differ) = (0, 0.0f64, 0, 0.0f64);
    for ((_, frame), rec) in frames.iter().zip(&recs) {
        let theirs: Vec<(f64, f64)> = rec["contour"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| (m["u_px"].as_f64().unwrap(), m["v_px"].as_f64().unwrap()))
            .collect();
        let detect = |mode| {
            let mut d = Detector::new(DetectorConfig {
                centroid: mode,
                min_circularity: 0.0,
                min_area_px: 12,
                ..DetectorConfig::default()
            });
            d.detect(frame).to_vec()
        };
        let binary = detect(CentroidMode::Binary);
        for (b, c) in binary.iter().zip(detect(CentroidMode::Contour)) {
            let dist = theirs
                .iter()
                .map(|t| (t.0 - c.u_px).hypot(t.1 - c.v_px))
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(dist);
            differ = differ.max((b.u_px - c.u_px).hypot(b.v_px - c.v_px));
            compared += 1;
            if c.bbox_px[0] == 0 || c.bbox_px[1] == 0 || c.bbox_px[2] == 639 || c.bbox_px[3] == 479
            {
                on_border += 1;
            }
        }
    }
    eprintln!(
        "ragged blobs: {compared} compared ({on_border} on the image border), worst {worst:.2e} px from OpenCV's contour moments; binary vs contour up to {differ:.2} px"
    );
    assert!(compared >= 200, "{compared} blobs");
    assert!(on_border >= 15, "{on_border} blobs on the border");
    assert!(
        differ > 0.3,
        "shapes too regular to test the tracing ({differ} px)"
    );
    assert!(
        worst < 1e-9,
        "a contour centroid is {worst} px from OpenCV's"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn hsv_equals_opencv_on_every_colour() {
    let Some(py) = common::opencv_python() else {
        return;
    };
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
