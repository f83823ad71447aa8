//! `adis calibrate`: a ceiling camera's lens and floor homography from a marker pattern.

use super::locate::{source_name, DetectArgs, InputArgs};
use adis_common::rng::Rng;
use adis_vision::calib::{calibrate_pattern, CalibOptions, Pattern, Progress};
use adis_vision::eval::{self, EvalProgress, Placement, Setup};
use adis_vision::{plot, Detector};
use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use std::process::ExitCode;

/// `adis calibrate` arguments.
#[derive(clap::Args, Debug)]
pub struct CalibrateArgs {
    /// The pattern: a TOML file (rows, cols, and first_m/right_m/down_m or points_m; see docs/vision.md).
    #[arg(long, required_unless_present = "synthetic")]
    pattern: Option<PathBuf>,
    /// Camera file to write.
    #[arg(long)]
    out: PathBuf,
    /// Per-point error plot to write (SVG; default: next to --out, named *-errors.svg).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Do not model lens distortion (the paper's homography-only calibration).
    #[arg(long)]
    no_lens: bool,
    /// Nominal focal length, px (default: from --hfov-deg).
    #[arg(long)]
    focal_px: Option<f64>,
    /// Nominal horizontal field of view, degrees, for the focal length.
    #[arg(long, default_value_t = 62.0)]
    hfov_deg: f64,
    /// Calibrate the simulated ceiling camera instead (renders the pattern itself; no input).
    #[arg(long, conflicts_with_all = ["images", "device", "pattern"])]
    synthetic: bool,
    /// Pattern placement for --synthetic.
    #[arg(long, value_enum, default_value_t = PlacementArg::Scattered)]
    placement: PlacementArg,
    /// Write an image of every candidate blob of each frame and why it was kept or rejected
    /// (area, circularity, colour, border) here, PNG (OUT-2.png... for the next frames), with
    /// the list beside it (OUT.json).
    #[arg(long, value_name = "OUT.png", conflicts_with = "synthetic")]
    explain: Option<PathBuf>,
    #[command(flatten)]
    input: InputArgs,
    #[command(flatten)]
    detect: DetectArgs,
}

/// Calibration pattern placement.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlacementArg {
    /// A small pattern under the image centre.
    Centred,
    /// A pattern over the whole field of view.
    Scattered,
}

impl From<PlacementArg> for Placement {
    fn from(p: PlacementArg) -> Placement {
        match p {
            PlacementArg::Centred => Placement::Centred,
            PlacementArg::Scattered => Placement::Scattered,
        }
    }
}

/// The fit's progress on stderr, at most one iteration line a second (the first iteration
/// always; the last one seen when the fit ends, [`FitProgress::finish`]), so that an error
/// after the fit is not buried under the iterations before it.
pub struct FitProgress<W: std::io::Write> {
    out: W,
    every: std::time::Duration,
    last_print: Option<std::time::Instant>,
    /// The last iteration seen and whether it was printed.
    last: Option<(u32, f64, bool)>,
}

impl<W: std::io::Write> std::fmt::Debug for FitProgress<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FitProgress")
            .field("last", &self.last)
            .finish()
    }
}

impl<W: std::io::Write> FitProgress<W> {
    /// Printing to `out`, iteration lines at most every `every`.
    pub fn new(out: W, every: std::time::Duration) -> Self {
        FitProgress {
            out,
            every,
            last_print: None,
            last: None,
        }
    }

    /// One report of the fit, at time `now`.
    pub fn report(&mut self, p: Progress, now: std::time::Instant) {
        // Progress lines are best effort: a closed stderr does not stop the fit.
        let _ = match p {
            Progress::Initialized { rms_px } => {
                writeln!(self.out, "fit: start, rms {rms_px:.3} px")
            }
            Progress::Model { model: m, coverage } => writeln!(
                self.out,
                "fit: pattern coverage {coverage:.2}, lens model k1{}{}{}{}{}",
                if m.k2 { " k2" } else { "" },
                if m.tangential { " p1 p2" } else { "" },
                if m.k3 { " k3" } else { "" },
                if m.centre { " cx cy" } else { "" },
                if m.focal { " fx fy" } else { "" }
            ),
            Progress::Iteration { iteration, rms_px } => {
                let due = self
                    .last_print
                    .is_none_or(|t| now.saturating_duration_since(t) >= self.every);
                self.last = Some((iteration, rms_px, due));
                if due {
                    self.last_print = Some(now);
                    writeln!(self.out, "fit: iteration {iteration}, rms {rms_px:.4} px")
                } else {
                    Ok(())
                }
            }
        };
    }

    /// The fit has ended: its last iteration, if not yet printed.
    pub fn finish(&mut self) {
        if let Some((iteration, rms_px, false)) = self.last {
            let _ = writeln!(
                self.out,
                "fit: iteration {iteration} (last), rms {rms_px:.4} px"
            );
            self.last = Some((iteration, rms_px, true));
        }
    }
}

/// `adis calibrate`.
pub fn calibrate_cmd(a: &CalibrateArgs) -> Result<ExitCode> {
    let calibration = if a.synthetic {
        let setup = Setup {
            placement: a.placement.into(),
            lens_correction: !a.no_lens,
            ..Setup::default()
        };
        eprintln!(
            "synthetic ceiling camera {}x{} at {} m, pattern {:?}",
            setup.lens.width_px, setup.lens.height_px, setup.camera_height_m, setup.placement
        );
        let mut rng = Rng::new(1);
        let mut fit = FitProgress::new(std::io::stderr(), std::time::Duration::from_secs(1));
        let r = eval::calibrate_in_simulation(&setup, &mut rng, &mut |p| match p {
            EvalProgress::Calibrating { frame, of } => eprintln!("frame {frame}/{of}"),
            EvalProgress::Fit(p) => fit.report(p, std::time::Instant::now()),
            EvalProgress::Measuring { .. } => {}
        });
        fit.finish();
        r.context("calibration failed")?
    } else {
        let path = a.pattern.as_ref().context("--pattern is required")?;
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let pattern = Pattern::from_toml(&text).with_context(|| path.display().to_string())?;
        let mut detector = Detector::new(a.detect.config()?);
        let (mut source, limit) = a.input.open()?;
        let n = pattern.points_m.len();
        let mut sum = vec![[0.0f64; 2]; n];
        let mut seen = vec![0u32; n];
        let (mut used, mut index) = (0u32, 0u32);
        let mut size: Option<(u32, u32)> = None;
        let mut last_error: Option<String> = None;
        loop {
            if limit.is_some_and(|l| index >= l) {
                break;
            }
            let name = source_name(&*source, &a.input, index);
            let frame = match source.next_frame()? {
                Some(f) => f,
                None => break,
            };
            index += 1;
            if let Some(s) = size {
                anyhow::ensure!(
                    s == (frame.width_px(), frame.height_px()),
                    "{name}: frame size {}x{} differs from the first frame's {}x{}",
                    frame.width_px(),
                    frame.height_px(),
                    s.0,
                    s.1
                );
            }
            size = Some((frame.width_px(), frame.height_px()));
            if let Some(out) = &a.explain {
                super::explain::write_explain(out, index, &name, &frame, &[*detector.config()])?;
            }
            let blobs = detector.detect(&frame);
            match pattern.assign(blobs, frame.width_px(), frame.height_px()) {
                Ok(assigned) => {
                    for ((s, c), p) in sum.iter_mut().zip(&mut seen).zip(&assigned.pixels_px) {
                        if let Some(p) = p {
                            s[0] += p[0];
                            s[1] += p[1];
                            *c += 1;
                        }
                    }
                    used += 1;
                    let missing = assigned.missing();
                    let mut line = format!(
                        "frame {index} {name}: {} markers, {} of the pattern's {n} matched, used",
                        blobs.len(),
                        n - missing.len()
                    );
                    if !assigned.border_px.is_empty() {
                        line.push_str(&format!(
                            "; {} touching the image border left out",
                            assigned.border_px.len()
                        ));
                    }
                    if !assigned.unmatched_px.is_empty() {
                        line.push_str(&format!(
                            "; {} not on the grid ignored",
                            assigned.unmatched_px.len()
                        ));
                    }
                    if !missing.is_empty() {
                        let named: Vec<String> = missing
                            .iter()
                            .take(5)
                            .map(|&k| pattern.describe_point(k))
                            .collect();
                        line.push_str(&format!(
                            "; missing {}{}",
                            named.join(", "),
                            if missing.len() > 5 {
                                format!(" and {} more", missing.len() - 5)
                            } else {
                                String::new()
                            }
                        ));
                    }
                    eprintln!("{line}");
                }
                Err(e) => {
                    eprintln!("frame {index} {name}: skipped ({e})");
                    last_error = Some(e.to_string());
                }
            }
        }
        let (w, h) = size.context("no frames")?;
        if used == 0 {
            bail!(
                "no frame could be matched to the pattern ({}; check the pattern file, the lighting and the colour settings)",
                last_error.unwrap_or_else(|| "no markers".into())
            );
        }
        let never: Vec<usize> = (0..n).filter(|&k| seen[k] == 0).collect();
        if !never.is_empty() {
            let named: Vec<String> = never.iter().map(|&k| pattern.describe_point(k)).collect();
            eprintln!(
                "warning: {} pattern point(s) seen in no frame, left out: {}",
                never.len(),
                named.join(", ")
            );
        }
        let pixels_px: Vec<Option<[f64; 2]>> = sum
            .iter()
            .zip(&seen)
            .map(|(s, &c)| (c > 0).then(|| [s[0] / f64::from(c), s[1] / f64::from(c)]))
            .collect();
        let mut opts = CalibOptions::new(w, h);
        opts.lens = !a.no_lens;
        if let Some(f) = a.focal_px {
            anyhow::ensure!(f.is_finite() && f > 0.0, "--focal-px must be positive");
            opts.focal_px = f;
        } else {
            anyhow::ensure!(
                a.hfov_deg > 1.0 && a.hfov_deg < 179.0,
                "--hfov-deg must be in (1, 179)"
            );
            opts.focal_px = f64::from(w) / 2.0 / (a.hfov_deg.to_radians() / 2.0).tan();
        }
        eprintln!(
            "fitting {} points from {used} frame(s), lens {}",
            n - never.len(),
            if opts.lens {
                "corrected"
            } else {
                "not modelled"
            }
        );
        let mut fit = FitProgress::new(std::io::stderr(), std::time::Duration::from_secs(1));
        let r = calibrate_pattern(&pattern, &pixels_px, &[], &opts, &mut |p| {
            fit.report(p, std::time::Instant::now())
        });
        fit.finish();
        let r = r.context("calibration failed")?;
        for rej in &r.rejected {
            eprintln!(
                "warning: pattern point {} left out of the fit: its marker is {:.1} px ({:.3} m on the floor) from where the other points put it; is its position in the pattern file right?",
                pattern.describe_point(rej.index),
                rej.error_px,
                rej.floor_error_m
            );
        }
        if r.reassigned > 0 {
            eprintln!(
                "{} marker(s) matched to other pattern points by the fitted lens and refitted",
                r.reassigned
            );
        }
        r.calibration
    };
    let cam = &calibration.camera;
    std::fs::write(&a.out, cam.to_toml())
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    let plot_path = a.plot.clone().unwrap_or_else(|| {
        let stem = a
            .out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "camera".into());
        a.out.with_file_name(format!("{stem}-errors.svg"))
    });
    let svg = plot::point_error_svg(
        cam.lens.width_px,
        cam.lens.height_px,
        &calibration.points,
        50.0,
        &format!("calibration errors, {} points", calibration.points.len()),
    );
    std::fs::write(&plot_path, svg)
        .with_context(|| format!("cannot write {}", plot_path.display()))?;
    if let Some(r) = &cam.report {
        println!(
            "reprojection error: rms {:.3} px, max {:.3} px over {} points",
            r.reprojection_rms_px, r.reprojection_max_px, r.points
        );
        println!(
            "floor error: rms {:.2} mm, max {:.2} mm",
            r.floor_rms_m * 1000.0,
            r.floor_max_m * 1000.0
        );
        if r.reprojection_max_px > 5.0 {
            eprintln!("warning: large errors: is the pattern file's order (first_m, right_m, down_m) what the camera sees?");
        }
    }
    let d = cam.lens.distortion;
    println!(
        "lens: fx {:.1} fy {:.1} cx {:.2} cy {:.2} px; k1 {:.5} k2 {:.5} p1 {:.5} p2 {:.5} k3 {:.5}",
        cam.lens.intrinsics.fx_px, cam.lens.intrinsics.fy_px, cam.lens.intrinsics.cx_px, cam.lens.intrinsics.cy_px, d.k1, d.k2, d.p1, d.p2, d.k3
    );
    println!("wrote {} and {}", a.out.display(), plot_path.display());
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    #[test]
    fn two_hundred_iterations_print_a_line_a_second_and_the_last() {
        let mut buf = Vec::new();
        let t0 = Instant::now();
        {
            let mut fit = FitProgress::new(&mut buf, Duration::from_secs(1));
            fit.report(Progress::Initialized { rms_px: 3.0 }, t0);
            // 200 iterations 12 ms apart: 2.4 s.
            for i in 1..=200u32 {
                let rms_px = 1.0 / f64::from(i);
                fit.report(
                    Progress::Iteration {
                        iteration: i,
                        rms_px,
                    },
                    t0 + Duration::from_millis(12 * u64::from(i)),
                );
            }
            fit.finish();
        }
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [
                "fit: start, rms 3.000 px",
                "fit: iteration 1, rms 1.0000 px",
                "fit: iteration 85, rms 0.0118 px",
                "fit: iteration 169, rms 0.0059 px",
                "fit: iteration 200 (last), rms 0.0050 px",
            ],
            "{text}"
        );
    }
}
