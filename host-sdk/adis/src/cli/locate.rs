//! `adis locate`: markers in images or webcam frames, and their floor positions; the detection options other commands share.

use adis_vision::colour::blob_hsv;
use adis_vision::detect::{CentroidMode, ColorModel, DetectorConfig, HsvRange, RgbBox};
use adis_vision::frame::{FrameSource, ImageFiles};
use adis_vision::{pixel_to_floor, Camera, Detector};
use anyhow::{bail, Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Marker colour and shape settings shared by the commands that detect.
#[derive(clap::Args, Debug, Clone)]
pub struct DetectArgs {
    /// Marker hue, degrees (pink is about 300); repeat for markers of several colours
    /// (`adis locate` reports which one each marker matched, and its measured hue).
    #[arg(long, default_values_t = [300.0], allow_negative_numbers = true)]
    hue_deg: Vec<f64>,
    /// Accepted hue either side of --hue-deg, degrees.
    #[arg(long, default_value_t = 24.0)]
    hue_width_deg: f64,
    /// Least saturation, 0-255.
    #[arg(long, default_value_t = 90)]
    sat_min: u8,
    /// Least value (brightness), 0-255.
    #[arg(long, default_value_t = 70)]
    val_min: u8,
    /// Use the fast RGB rule (pink only) instead of HSV thresholds.
    #[arg(long)]
    rgb: bool,
    /// Smallest marker, px.
    #[arg(long, default_value_t = 12)]
    min_area_px: u32,
    /// Least circularity (1 = a perfect disc).
    #[arg(long, default_value_t = 0.6)]
    min_circularity: f64,
    /// Centroid estimator: `coverage` (edge pixels weighted by how much of them the marker
    /// covers; the most accurate), `binary` (mean of the thresholded pixels, as OpenCV's
    /// connected-component statistics) or `contour` (moments of the outer border polygon, as
    /// OpenCV's findContours + moments).
    #[arg(long, value_enum, default_value_t = CentroidArg::Coverage)]
    centroid: CentroidArg,
}

/// `--centroid` values.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum CentroidArg {
    Coverage,
    Binary,
    Contour,
}

impl DetectArgs {
    /// One detector configuration per marker colour (one for the RGB rule).
    fn configs(&self) -> Result<Vec<(Option<f64>, DetectorConfig)>> {
        anyhow::ensure!(
            self.hue_deg.iter().all(|h| h.is_finite())
                && self.hue_width_deg.is_finite()
                && (0.0..180.0).contains(&self.hue_width_deg),
            "--hue-deg must be a number and --hue-width-deg in [0, 180)"
        );
        anyhow::ensure!(
            self.min_circularity.is_finite() && (0.0..=1.0).contains(&self.min_circularity),
            "--min-circularity must be in [0, 1]"
        );
        let base = DetectorConfig {
            min_area_px: self.min_area_px.max(1),
            min_circularity: self.min_circularity,
            centroid: match self.centroid {
                CentroidArg::Coverage => CentroidMode::Coverage,
                CentroidArg::Binary => CentroidMode::Binary,
                CentroidArg::Contour => CentroidMode::Contour,
            },
            ..DetectorConfig::default()
        };
        if self.rgb {
            return Ok(vec![(
                None,
                DetectorConfig {
                    color: ColorModel::Rgb(RgbBox::pink()),
                    ..base
                },
            )]);
        }
        Ok(self
            .hue_deg
            .iter()
            .map(|&h| {
                let range =
                    HsvRange::around_hue_deg(h, self.hue_width_deg, self.sat_min, self.val_min);
                (
                    Some(h),
                    DetectorConfig {
                        color: ColorModel::Hsv(range),
                        ..base
                    },
                )
            })
            .collect())
    }

    /// The one configuration of a command that detects one colour.
    pub fn config(&self) -> Result<DetectorConfig> {
        let mut c = self.configs()?;
        anyhow::ensure!(
            c.len() == 1,
            "give one --hue-deg here (the pattern is one colour)"
        );
        Ok(c.remove(0).1)
    }
}

/// Where frames come from.
#[derive(clap::Args, Debug, Clone)]
pub struct InputArgs {
    /// Image files (PNG, JPEG) or directories of them (an image sequence, sorted by name).
    images: Vec<PathBuf>,
    /// A V4L2 webcam instead of files, e.g. /dev/video0.
    #[arg(long, conflicts_with = "images")]
    device: Option<String>,
    /// Frames to take from --device.
    #[arg(long, default_value_t = 10)]
    frames: u32,
    /// Capture width asked of --device, px [default: the camera file's, else 640].
    #[arg(long)]
    width: Option<u32>,
    /// Capture height asked of --device, px [default: the camera file's, else 480].
    #[arg(long)]
    height: Option<u32>,
}

/// What a webcam is asked for: its size and `[capture]` settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceRequest {
    /// Width, px.
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
    /// Frame rate, exposure, gain, white balance.
    pub capture: adis_vision::webcam::CaptureSettings,
}

impl InputArgs {
    /// The frames of a command without a camera file (`adis calibrate`, `adis colour`): a
    /// webcam at --width x --height (640x480) and its automatic controls, or the files.
    pub fn open(&self) -> Result<(Box<dyn FrameSource>, Option<u32>)> {
        self.open_for(None)
    }

    /// The frames, a webcam opened as `camera`'s file says when there is one: at its
    /// calibrated size (unless --width/--height say otherwise) with its `[capture]` settings
    /// (frame rate, fixed exposure, gain, white balance), as `adis localize` opens it.
    pub fn open_for(&self, camera: Option<&Camera>) -> Result<(Box<dyn FrameSource>, Option<u32>)> {
        if let Some(dev) = &self.device {
            return open_device(dev, &self.device_request(camera)).map(|s| (s, Some(self.frames)));
        }
        if self.images.is_empty() {
            bail!("give image files (or a directory of them), or --device /dev/videoN");
        }
        let mut paths = Vec::new();
        for p in &self.images {
            if p.is_dir() {
                let seq = ImageFiles::sequence(p)?;
                if seq.paths().is_empty() {
                    bail!("{}: no PNG or JPEG files", p.display());
                }
                paths.extend_from_slice(seq.paths());
            } else {
                paths.push(p.clone());
            }
        }
        Ok((Box::new(ImageFiles::new(paths)), None))
    }
}

impl InputArgs {
    /// What --device is asked for, from the options and `camera`'s file.
    pub fn device_request(&self, camera: Option<&Camera>) -> DeviceRequest {
        DeviceRequest {
            width_px: self
                .width
                .or(camera.map(|c| c.lens.width_px))
                .unwrap_or(640),
            height_px: self
                .height
                .or(camera.map(|c| c.lens.height_px))
                .unwrap_or(480),
            capture: camera.and_then(|c| c.capture).unwrap_or_default(),
        }
    }
}

#[cfg(feature = "v4l")]
pub fn open_device(dev: &str, req: &DeviceRequest) -> Result<Box<dyn FrameSource>> {
    let rate_hz = req.capture.rate().context("camera file")?;
    let s = adis_vision::v4l::V4lSource::open_with(
        dev,
        req.width_px,
        req.height_px,
        rate_hz,
        &req.capture,
    )?;
    eprintln!("capturing from {}", s.describe());
    Ok(Box::new(s))
}

#[cfg(not(feature = "v4l"))]
pub fn open_device(dev: &str, _req: &DeviceRequest) -> Result<Box<dyn FrameSource>> {
    bail!("{dev}: this build has no V4L2 support (build with --features v4l)")
}

pub fn read_camera(path: &Path) -> Result<Camera> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Camera::from_toml(&text).with_context(|| format!("{}", path.display()))
}

/// `adis locate`.
pub fn locate(
    camera: &Path,
    input: &InputArgs,
    detect: &DetectArgs,
    json: bool,
    explain: Option<&Path>,
) -> Result<ExitCode> {
    let cam = read_camera(camera)?;
    let mut detectors: Vec<(Option<f64>, Detector)> = detect
        .configs()?
        .into_iter()
        .map(|(h, c)| (h, Detector::new(c)))
        .collect();
    let (mut source, limit) = input.open_for(Some(&cam))?;
    let mut failed = false;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut index = 0u32;
    loop {
        if limit.is_some_and(|n| index >= n) {
            break;
        }
        let name = source_name(&*source, input, index);
        let frame = match source.next_frame() {
            Ok(Some(f)) => f,
            Ok(None) => break,
            Err(e) => {
                eprintln!("error: {:#}", anyhow::Error::from(e));
                failed = true;
                index += 1;
                if input.device.is_some() {
                    break;
                }
                continue;
            }
        };
        index += 1;
        if frame.width_px() != cam.lens.width_px || frame.height_px() != cam.lens.height_px {
            eprintln!(
                "error: {name}: image is {}x{}, the camera was calibrated at {}x{}",
                frame.width_px(),
                frame.height_px(),
                cam.lens.width_px,
                cam.lens.height_px
            );
            failed = true;
            continue;
        }
        if let Some(out) = explain {
            let configs: Vec<DetectorConfig> = detectors.iter().map(|(_, d)| *d.config()).collect();
            super::explain::write_explain(out, index, &name, &frame, &configs)?;
        }
        let mut blobs = Vec::new();
        for (hue, d) in &mut detectors {
            let color = d.config().color;
            blobs.extend(
                d.detect(&frame)
                    .iter()
                    .map(|b| (*hue, *b, blob_hsv(&frame, b.bbox_px, &color))),
            );
        }
        if !json {
            writeln!(out, "{name}: {} marker(s)", blobs.len())?;
        } else if blobs.is_empty() {
            // Every frame read is represented: one line for a frame without markers.
            writeln!(out, "{}", serde_json::json!({"image": name, "markers": 0}))?;
        }
        let several = detectors.len() > 1;
        for (k, (hue, b, hsv)) in blobs.iter().enumerate() {
            let floor = pixel_to_floor(&cam, b.u_px, b.v_px);
            let mut colour = match hsv {
                Some(m) => format!("  hsv ({:.0}°, {}, {})", m.hue_deg, m.sat, m.val),
                None => String::new(),
            };
            if let (Some(h), true) = (hue, several) {
                colour.push_str(&format!(" of colour {h}°"));
            }
            if json {
                let mut v = serde_json::json!({
                    "image": name, "marker": k, "u_px": b.u_px, "v_px": b.v_px, "area_px": b.area_px,
                    "circularity": b.circularity,
                    "hue_deg": hsv.map(|m| m.hue_deg), "sat": hsv.map(|m| m.sat), "val": hsv.map(|m| m.val),
                    "colour_hue_deg": hue,
                });
                match floor {
                    Ok(q) => {
                        v["x_m"] = q.x_m.into();
                        v["y_m"] = q.y_m.into();
                    }
                    Err(e) => v["error"] = e.to_string().into(),
                }
                writeln!(out, "{v}")?;
            } else {
                match floor {
                    Ok(q) => writeln!(
                        out,
                        "  marker {k}: pixel ({:8.3}, {:8.3}) px  floor ({:8.4}, {:8.4}) m  area {} px{colour}",
                        b.u_px, b.v_px, q.x_m, q.y_m, b.area_px
                    )?,
                    Err(e) => writeln!(
                        out,
                        "  marker {k}: pixel ({:8.3}, {:8.3}) px  {e}{colour}",
                        b.u_px, b.v_px
                    )?,
                }
            }
        }
    }
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

pub fn source_name(source: &dyn FrameSource, input: &InputArgs, index: u32) -> String {
    match &input.device {
        Some(d) => format!("{d} frame {index}"),
        None => source
            .next_name()
            .unwrap_or_else(|| format!("frame {index}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(width: Option<u32>, height: Option<u32>) -> InputArgs {
        InputArgs {
            images: Vec::new(),
            device: Some("/dev/video0".into()),
            frames: 10,
            width,
            height,
        }
    }

    /// A webcam opened for `adis locate` is asked for what its camera file says: the size it
    /// was calibrated at and its `[capture]` settings, as `adis localize` opens it.
    #[test]
    fn a_device_is_opened_as_its_camera_file_says() {
        let text = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../labs/sim-cam1.toml"),
        )
        .unwrap()
        .replace(
            "[image]\nwidth_px = 640\nheight_px = 480",
            "[image]\nwidth_px = 1280\nheight_px = 720",
        ) + "\n[capture]\nrate_hz = 15.0\nexposure_ms = 4.0\ngain = 20\n";
        let cam = Camera::from_toml(&text).unwrap();
        let req = input(None, None).device_request(Some(&cam));
        assert_eq!((req.width_px, req.height_px), (1280, 720));
        assert_eq!(req.capture.rate().unwrap(), 15.0);
        assert_eq!(req.capture.exposure_ms, Some(4.0));
        assert_eq!(req.capture.gain, Some(20));
        // The options win over the file's size; without a camera file, 640x480 and the
        // camera's automatic controls at 30 fps.
        let req = input(Some(800), Some(600)).device_request(Some(&cam));
        assert_eq!((req.width_px, req.height_px), (800, 600));
        let req = input(None, None).device_request(None);
        assert_eq!((req.width_px, req.height_px), (640, 480));
        assert_eq!(req.capture, adis_vision::webcam::CaptureSettings::default());
        assert_eq!(req.capture.rate().unwrap(), 30.0);
        // A camera file with a rate that is none is refused as it is read.
        let bad = text.replace("rate_hz = 15.0", "rate_hz = 0.0");
        let e = Camera::from_toml(&bad).unwrap_err().to_string();
        assert!(e.contains("capture.rate_hz = 0"), "{e}");
    }
}
