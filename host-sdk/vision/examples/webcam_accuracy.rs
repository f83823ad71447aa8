//! Floor accuracy of ADIS's detector on frames of tests/clients/cv_webcam_render.py (an
//! independent renderer: OpenCV's projection, encoded by OpenCV as JPEG q85 4:2:0 and by numpy
//! as YUYV), mapped to the floor with the true camera, per format:
//!
//!   cargo run --release -p adis-vision --example webcam_accuracy -- DIR [DIR...]
//!
//! (DIR: `cv_webcam_render.py --out DIR --seed N`). Prints one line per directory and format
//! and one for all directories together: markers found (within 3 cm), floor error max and mean
//! in mm. `--csv FILE` writes every marker's error too (dir, frame, format, u, v, error mm).
use adis_vision::frame::{decode_image, mjpeg_to_frame, yuyv_to_frame};
use adis_vision::{pixel_to_floor, Camera, Detector, DetectorConfig};
use std::io::Write;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut csv = None;
    if let Some(i) = args.iter().position(|a| a == "--csv") {
        let path = args.get(i + 1).ok_or("--csv needs a file")?.clone();
        csv = Some(std::io::BufWriter::new(std::fs::File::create(&path)?));
        args.drain(i..i + 2);
    }
    if args.is_empty() {
        return Err("usage: webcam_accuracy [--csv FILE] DIR [DIR...]".into());
    }
    let formats = ["png", "jpeg_q85_420", "yuyv"];
    let mut all: Vec<Vec<Option<f64>>> = vec![Vec::new(); formats.len()];
    for dir in &args {
        let dir = std::path::Path::new(dir);
        let camera = Camera::from_toml(&std::fs::read_to_string(dir.join("camera.toml"))?)?;
        let truth: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json"))?)?;
        let (w, h) = (
            truth["width"].as_u64().unwrap_or(640) as u32,
            truth["height"].as_u64().unwrap_or(480) as u32,
        );
        for (fi, format) in formats.iter().enumerate() {
            let mut errs = Vec::new();
            for t in truth["frames"].as_array().ok_or("truth.json: no frames")? {
                let name = t["frame"]
                    .as_str()
                    .ok_or("truth.json: a frame without a name")?;
                let read = |suffix: &str| std::fs::read(dir.join(format!("{name}{suffix}")));
                let frame = match *format {
                    "png" => decode_image(&read(".png")?)?,
                    "jpeg_q85_420" => mjpeg_to_frame(&read("_q85.jpg")?)?,
                    _ => yuyv_to_frame(w, h, &read(".yuyv")?)?,
                };
                let mut det = Detector::new(DetectorConfig::default());
                let found: Vec<(f64, f64)> = det
                    .detect(&frame)
                    .iter()
                    .filter_map(|b| pixel_to_floor(&camera, b.u_px, b.v_px).ok())
                    .map(|p| (p.x_m, p.y_m))
                    .collect();
                for m in t["markers"].as_array().ok_or("truth.json: no markers")? {
                    let x = m["x_m"].as_f64().ok_or("x_m")?;
                    let y = m["y_m"].as_f64().ok_or("y_m")?;
                    let d = found
                        .iter()
                        .map(|f| (f.0 - x).hypot(f.1 - y))
                        .fold(f64::INFINITY, f64::min);
                    let e = (d < 0.03).then_some(d * 1000.0);
                    if let Some(out) = csv.as_mut() {
                        writeln!(
                            out,
                            "{},{name},{format},{:.3},{:.3},{}",
                            dir.display(),
                            m["u_px"].as_f64().unwrap_or(f64::NAN),
                            m["v_px"].as_f64().unwrap_or(f64::NAN),
                            e.map_or("missed".to_string(), |e| format!("{e:.4}"))
                        )?;
                    }
                    errs.push(e);
                }
            }
            println!("{:<24} {}", dir.display(), line(format, &errs));
            all[fi].extend(errs);
        }
    }
    if args.len() > 1 {
        for (fi, format) in formats.iter().enumerate() {
            println!("{:<24} {}", "all", line(format, &all[fi]));
        }
    }
    Ok(())
}

fn line(format: &str, errs: &[Option<f64>]) -> String {
    let got: Vec<f64> = errs.iter().flatten().copied().collect();
    let max = got.iter().copied().fold(0.0, f64::max);
    let mean = got.iter().sum::<f64>() / got.len().max(1) as f64;
    format!(
        "{format:>13}: {}/{} found, floor error max {max:.2} mm, mean {mean:.3} mm",
        got.len(),
        errs.len()
    )
}
