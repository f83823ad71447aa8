//! `adis render`: frames of the simulated ceiling camera.

use adis_vision::calib::Pattern;
use adis_vision::eval::Setup;
use adis_vision::frame::{Frame, FrameSource};
use adis_vision::synthetic::{Marker, Scenario};
use adis_vision::Camera;
use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use std::process::ExitCode;

/// `adis render` arguments.
#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    /// Markers to draw: a scenario file (`[[marker]] id, x_m, y_m, height_m, diameter_m, velocity_m_s`).
    #[arg(long, conflicts_with = "pattern")]
    scenario: Option<PathBuf>,
    /// Or a calibration pattern file (markers at its points).
    #[arg(long)]
    pattern: Option<PathBuf>,
    /// Directory to write frame_0000.png, ... into.
    #[arg(long)]
    out: PathBuf,
    /// Frames.
    #[arg(long, default_value_t = 1)]
    frames: u32,
    /// Frame rate, Hz (for moving markers; one per year to 1 MHz).
    #[arg(long, default_value = "30")]
    rate_hz: adis_common::units::Hertz,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also write the simulated camera's true calibration (a camera file) here.
    #[arg(long)]
    true_camera: Option<PathBuf>,
    /// Render through this camera file's lens, hanging where its floor homography says
    /// (default: the evaluation's camera, 4 m over the origin).
    #[arg(long, value_name = "CAM.toml")]
    camera: Option<PathBuf>,
    /// Simulated time of the first frame, seconds (frame k is at START + k / rate): cameras
    /// rendered with different starts are out of phase, as real ones are.
    #[arg(long, default_value_t = 0.0)]
    start_s: f64,
}

/// `adis render`: frames of the synthetic ceiling camera, for trying calibrate/locate without
/// hardware.
pub fn render_cmd(a: &RenderArgs) -> Result<ExitCode> {
    use adis_vision::synthetic::{MarkerFeed, SyntheticSource};
    let renderer = match &a.camera {
        None => Setup::default().renderer(),
        Some(p) => {
            let cal = adis_localize::config::load_calibration(p).map_err(anyhow::Error::msg)?;
            let pose = cal.floor_pose().with_context(|| {
                format!(
                    "{}: its homography gives no camera pose above the floor",
                    p.display()
                )
            })?;
            adis_vision::synthetic::Renderer::lab(adis_vision::synthetic::Rig {
                lens: cal.lens,
                position_world_m: pose.position_world_m,
                world_to_camera: pose.world_to_camera,
            })
        }
    };
    let feed: Box<dyn FnMut(f64) -> Vec<Marker>> = match (&a.scenario, &a.pattern) {
        (Some(p), None) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            let mut sc = Scenario::from_toml(&text).with_context(|| p.display().to_string())?;
            let start = a.start_s;
            Box::new(move |t| sc.markers_at(start + t))
        }
        (None, Some(p)) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            let pat = Pattern::from_toml(&text).with_context(|| p.display().to_string())?;
            let ms: Vec<Marker> = pat
                .points_m
                .iter()
                .enumerate()
                .map(|(k, q)| Marker::pink(k as u32, q[0], q[1], 0.0, pat.marker_diameter_m))
                .collect();
            Box::new(move |_| ms.clone())
        }
        _ => bail!("give --scenario FILE or --pattern FILE"),
    };
    anyhow::ensure!(
        a.start_s.is_finite()
            && (0.0..=adis_vision::stamp::MAX_CAPTURE_TIME_S).contains(&a.start_s),
        "--start-s must be a time in seconds, 0 or more"
    );
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut src = SyntheticSource::new(
        renderer,
        feed,
        a.seed,
        a.rate_hz.get(),
        Some(u64::from(a.frames)),
    );
    let mut k = 0;
    // Each frame's simulated capture time: the folder replays as a `files` camera.
    let mut times = String::new();
    while let Some(frame) = src.next_frame()? {
        let path = a.out.join(format!("frame_{k:04}.png"));
        std::fs::write(&path, frame_png(&frame)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let t = adis_common::units::Seconds::new(a.start_s + f64::from(k) / a.rate_hz.get())
            .map_err(|e| anyhow::anyhow!("frame {k}'s time (--start-s + k / --rate-hz) {e}"))?
            .duration();
        times.push_str(&adis_vision::stamp::format_timestamp(t));
        times.push('\n');
        k += 1;
    }
    let ts = a.out.join(adis_vision::stamp::TIMESTAMPS_FILE);
    std::fs::write(&ts, times).with_context(|| format!("cannot write {}", ts.display()))?;
    if let Some(p) = &a.true_camera {
        let cam = Camera::new(renderer.rig.lens, renderer.rig.floor_homography(), None)?;
        std::fs::write(p, cam.to_toml())
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    eprintln!(
        "wrote {k} frame(s) and their capture times ({}) to {}",
        adis_vision::stamp::TIMESTAMPS_FILE,
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

pub fn frame_png(f: &Frame) -> Result<Vec<u8>> {
    Ok(f.to_png()?)
}
