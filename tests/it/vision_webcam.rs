//! Webcam streams from an independent renderer (tests/clients/cv_webcam_render.py: OpenCV's
//! projectPoints with lens distortion, 5 cm pink discs on a textured floor under uneven light,
//! sensor noise), encoded as a webcam sends them: JPEG q85 4:2:0 (OpenCV's imwrite, libjpeg) and
//! YUYV 4:2:2. ADIS decodes and detects them and maps the centroids to the floor with the true
//! camera: every marker found, floor error max <= 3 mm and mean <= 1 mm on YUYV and on JPEG
//! (seeds 1 and 2; with the model of the file's chroma coding and the luma edge blend of 4:2:0
//! frames); the blurred frames (a marker moving 1 m/s through a 15 ms exposure, the mean of 32
//! OpenCV renders) put the centroid within 5 mm of the marker's mid-exposure position.
use adis_tests::common;

use adis_vision::frame::{
    decode_image, jpeg_chroma_quant_tables, mjpeg_to_frame_with_chroma_grid, yuyv_to_frame,
};
use adis_vision::{pixel_to_floor, Camera, Detector, DetectorConfig, Frame};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Renders into a fresh temporary directory; `extra` are the renderer's options.
fn render(py: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("adis-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(py)
        .arg(root().join("tests/clients/cv_webcam_render.py"))
        .arg("--out")
        .arg(&dir)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir
}

/// Floor errors of the markers found, mm, per true marker (`None`: not found within 3 cm);
/// `full_res`: [`Detector::detect`], else [`Detector::detect_on_chroma_grid`].
fn floor_errors_mm(
    camera: &Camera,
    frame: &Frame,
    truth: &Value,
    full_res: bool,
) -> Vec<Option<f64>> {
    let mut det = Detector::new(DetectorConfig::default());
    let blobs = if full_res {
        det.detect(frame).to_vec()
    } else {
        det.detect_on_chroma_grid(frame).to_vec()
    };
    let found: Vec<(f64, f64)> = blobs
        .iter()
        .filter_map(|b| pixel_to_floor(camera, b.u_px, b.v_px).ok())
        .map(|p| (p.x_m, p.y_m))
        .collect();
    truth["markers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            let (x, y) = (m["x_m"].as_f64().unwrap(), m["y_m"].as_f64().unwrap());
            let d = found
                .iter()
                .map(|f| (f.0 - x).hypot(f.1 - y))
                .fold(f64::INFINITY, f64::min);
            (d < 0.03).then_some(d * 1000.0)
        })
        .collect()
}

struct Score {
    markers: usize,
    found: usize,
    max_mm: f64,
    mean_mm: f64,
}

fn score(errs: &[Option<f64>]) -> Score {
    let got: Vec<f64> = errs.iter().flatten().copied().collect();
    Score {
        markers: errs.len(),
        found: got.len(),
        max_mm: got.iter().copied().fold(0.0, f64::max),
        mean_mm: got.iter().sum::<f64>() / got.len().max(1) as f64,
    }
}

fn load(dir: &Path) -> (Camera, Value) {
    let camera =
        Camera::from_toml(&std::fs::read_to_string(dir.join("camera.toml")).unwrap()).unwrap();
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    (camera, truth)
}

fn frame_of(dir: &Path, name: &str, format: &str, w: u32, h: u32) -> Frame {
    let read = |suffix: &str| std::fs::read(dir.join(format!("{name}{suffix}"))).unwrap();
    match format {
        "png" => decode_image(&read(".png")).unwrap(),
        "jpeg_q85_420" => mjpeg_to_frame_with_chroma_grid(&read("_q85.jpg")).unwrap(),
        "yuyv" => yuyv_to_frame(w, h, &read(".yuyv")).unwrap(),
        _ => unreachable!(),
    }
}

#[test]
fn webcam_formats_meet_the_floor_goals() {
    let Some(py) = common::opencv_python() else {
        return;
    };
    // Seed 2 has a marker whose threshold the JPEG's chroma cut to circularity 0.59.
    for seed in ["1", "2"] {
        formats_meet_the_floor_goals(&py, seed);
    }
}

fn formats_meet_the_floor_goals(py: &Path, seed: &str) {
    let dir = render(
        py,
        &format!("webcam-formats-s{seed}"),
        &["--frames", "3", "--markers", "50", "--seed", seed],
    );
    let (camera, truth) = load(&dir);
    let (w, h) = (640, 480);
    // ADIS's JPEG decoding (zune-jpeg) against OpenCV's (libjpeg) of the same files.
    let mut worst_diff = 0u8;
    let mut sum_diff = 0u64;
    let mut n = 0u64;
    for t in truth["frames"].as_array().unwrap() {
        let name = t["frame"].as_str().unwrap();
        let ours = frame_of(&dir, name, "jpeg_q85_420", w, h);
        let theirs =
            decode_image(&std::fs::read(dir.join(format!("{name}_q85_decoded.png"))).unwrap())
                .unwrap();
        for (a, b) in ours.rgb().iter().zip(theirs.rgb()) {
            worst_diff = worst_diff.max(a.abs_diff(*b));
            sum_diff += u64::from(a.abs_diff(*b));
            n += 1;
        }
    }
    // The chroma tables ADIS reads from OpenCV's (libjpeg's) files, in natural order: the
    // standard's (ITU T.81 Annex K, table K.2) scaled to quality 85 as libjpeg scales it.
    const K2: [u16; 64] = [
        17, 18, 24, 47, 99, 99, 99, 99, 18, 21, 26, 66, 99, 99, 99, 99, 24, 26, 56, 99, 99, 99, 99,
        99, 47, 66, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
        99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
    ];
    let q85 = K2.map(|q| ((q * 30 + 50) / 100).clamp(1, 255));
    let name = truth["frames"][0]["frame"].as_str().unwrap();
    let file = std::fs::read(dir.join(format!("{name}_q85.jpg"))).unwrap();
    assert_eq!(jpeg_chroma_quant_tables(&file), Some([q85, q85]));
    let mean_diff = sum_diff as f64 / n as f64;
    eprintln!("zune-jpeg vs OpenCV's decoding: mean {mean_diff:.3}, max {worst_diff} levels");
    assert!(
        mean_diff < 1.0 && worst_diff <= 24,
        "decoders disagree: mean {mean_diff}, max {worst_diff}"
    );
    let mut failed = Vec::new();
    for format in ["png", "jpeg_q85_420", "yuyv"] {
        for full_res in [true, false] {
            let mut errs = Vec::new();
            for t in truth["frames"].as_array().unwrap() {
                let frame = frame_of(&dir, t["frame"].as_str().unwrap(), format, w, h);
                assert_eq!(
                    frame.chroma_grid().is_some(),
                    format != "png",
                    "{format}: chroma grid"
                );
                errs.extend(floor_errors_mm(&camera, &frame, t, full_res));
            }
            let s = score(&errs);
            let how = if full_res {
                "every pixel (default)"
            } else {
                "chroma grid"
            };
            eprintln!(
                "seed {seed} {format:>12} on {how:>20}: {}/{} found, floor error max {:.2} mm, mean {:.2} mm",
                s.found, s.markers, s.max_mm, s.mean_mm
            );
            // The goals: every marker found, max 3 mm, mean 1 mm. JPEG q85 4:2:0 meets them
            // with the model of its chroma coding (its disc sized by the measured coverage) and
            // the luma edge blend (weighed down where it disagrees with the chroma): seed 1
            // 2.98 mm, seed 2 2.46 mm (3.01 and 2.76 mm before the sizing and the agreement
            // weight; 3.69 and 2.86 mm before the model, which found 149 of seed 2's 150).
            let goal_mm = match format {
                "png" => (1.5, 0.5),
                _ => (3.0, 1.0),
            };
            if full_res && (s.found != s.markers || s.max_mm > goal_mm.0 || s.mean_mm > goal_mm.1) {
                failed.push(format!(
                    "{format}: {}/{} found, max {:.2} mm (goal {}), mean {:.2} mm (goal {})",
                    s.found, s.markers, s.max_mm, goal_mm.0, s.mean_mm, goal_mm.1
                ));
            }
        }
    }
    assert!(failed.is_empty(), "{failed:#?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A marker moving at 1 m/s through a 15 ms exposure smears 15 mm: the frame is the mean of 32
/// OpenCV renders across the exposure. Its centroid is the mid-exposure position, within 5 mm,
/// in the lossless frame and in the MJPEG one.
#[test]
fn a_blurred_marker_is_found_at_its_mid_exposure_position() {
    let Some(py) = common::opencv_python() else {
        return;
    };
    let dir = render(
        &py,
        "webcam-blur",
        &[
            "--frames",
            "1",
            "--markers",
            "30",
            "--seed",
            "7",
            "--speed-m-s",
            "1.0",
            "--exposure-ms",
            "15",
            "--subframes",
            "32",
        ],
    );
    let (camera, truth) = load(&dir);
    let t = &truth["frames"][0];
    for format in ["png", "jpeg_q85_420"] {
        let frame = frame_of(&dir, t["frame"].as_str().unwrap(), format, 640, 480);
        let s = score(&floor_errors_mm(&camera, &frame, t, true));
        eprintln!(
            "blurred 15 mm ({format}): {}/{} found, error to the mid-exposure position max {:.2} mm, mean {:.2} mm",
            s.found, s.markers, s.max_mm, s.mean_mm
        );
        assert_eq!(s.found, s.markers, "{format}");
        assert!(s.max_mm <= 5.0, "{format}: max {:.2} mm", s.max_mm);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
