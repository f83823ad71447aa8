//! `adis eval`: the paper's section 7 in simulation: tracking (7.4), depth (7.2), accuracy (7.1) and Table 1.

use super::calibrate::PlacementArg;
use adis_localize::eval_tracking;
use adis_vision::depth::eval::{run_depth, DepthResult, DepthSetup, Method};
use adis_vision::eval::{self, EvalProgress, Placement, Setup};
use adis_vision::plot;
use adis_vision::synthetic::{webcam_lens, wide_lens};
use anyhow::{bail, Context, Result};
use clap::Subcommand;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Subcommand, Debug)]
pub enum EvalCmd {
    /// Paper section 7.4 in simulation: 3 cameras, thin and wide overlaps, a car with 3 markers.
    Tracking(TrackingArgs),
    /// Unsynchronized cameras (30, 25, 20 fps, random phases), 5 markers up to 2 m/s: the
    /// server's asynchronous fusion, the in-step reference and the old cycle policy, also on
    /// a machine that stalls.
    Unsynchronized(UnsynchronizedArgs),
    /// Paper section 7.2 in simulation: a Kinect v1, markers at 0, 1, 1.5 and 2 m; ours and the
    /// paper's method.
    Depth(DepthArgs),
    /// Section 7.1 (accuracy) and Table 1 (calibration pattern placement).
    #[command(flatten)]
    Vision(VisionEvalCmd),
}

/// Options of `adis eval tracking`.
#[derive(clap::Args, Debug)]
pub struct TrackingArgs {
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write the plot (SVG) and the figures (JSON) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Laps of the track.
    #[arg(long, default_value_t = 2)]
    pub laps: u32,
}

/// `adis eval tracking`.
pub fn tracking_cmd(a: &TrackingArgs) -> Result<ExitCode> {
    anyhow::ensure!((1..=100).contains(&a.laps), "--laps must be 1..100");
    let sc = eval_tracking::TrackingScenario {
        seed: a.seed,
        laps: a.laps,
        ..eval_tracking::TrackingScenario::default()
    };
    eprintln!(
        "eval tracking: 3 cameras, a car with {} markers, {} laps at {} m/s ({} frames at {} Hz)...",
        sc.car_markers_m.len(),
        sc.laps,
        sc.speed_m_s,
        (f64::from(sc.laps) * (17.0 + std::f64::consts::PI) / sc.speed_m_s * sc.rate_hz) as u64,
        sc.rate_hz
    );
    let ours = eval_tracking::run(&sc);
    eprintln!("  ADIS: done; now the paper's handling of the same frames...");
    let paper = eval_tracking::run(&sc.paper_method());
    let figures = serde_json::json!({
        "adis": ours,
        "paper_method": paper,
        "threshold_m": eval_tracking::MOT_THRESHOLD_M,
    });
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let svg = dir.join("tracking.svg");
        std::fs::write(&svg, eval_tracking::svg(&sc, &ours))
            .with_context(|| format!("cannot write {}", svg.display()))?;
        let svg2 = dir.join("tracking-paper-method.svg");
        std::fs::write(&svg2, eval_tracking::svg(&sc, &paper))
            .with_context(|| format!("cannot write {}", svg2.display()))?;
        std::fs::write(
            dir.join("tracking.json"),
            serde_json::to_string_pretty(&figures)?,
        )?;
        eprintln!(
            "  wrote {}, {} and tracking.json",
            svg.display(),
            svg2.display()
        );
    }
    if a.json {
        println!("{figures}");
    } else {
        for (name, r) in [("ADIS", &ours), ("paper's method", &paper)] {
            let m = &r.mot;
            println!(
                "{name}: {} ID switches, {} lost tracks, {} ids for 3 markers, MOTA {:.4}, MOTP {:.1} mm, max error {:.1} mm, misses {}, false positives {}",
                m.num_switches, m.num_lost, r.births, m.mota, m.motp_m * 1e3, m.max_error_m * 1e3, m.num_misses, m.num_false_positives
            );
        }
        for z in &ours.true_zones {
            println!(
                "overlap cameras {} and {}: {:.2} m at its narrowest",
                z.0, z.1, z.3
            );
        }
    }
    Ok(if ours.mot.num_switches == 0 && ours.mot.num_lost == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// Options of `adis eval unsynchronized`.
#[derive(clap::Args, Debug)]
pub struct UnsynchronizedArgs {
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
    /// Noise and phase seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// `adis eval unsynchronized`: exit 0 when the asynchronous fusion keeps every id, MOTA
/// 0.98 and the in-step accuracy within 5 mm, with and without the stalls.
pub fn unsynchronized_cmd(a: &UnsynchronizedArgs) -> Result<ExitCode> {
    use adis_localize::eval_async::{run, AsyncScenario};
    let sc = AsyncScenario {
        seed: a.seed,
        ..AsyncScenario::default()
    };
    eprintln!(
        "eval unsynchronized: 3 cameras at {:?} fps (random phases, {}-{} ms delivery), 5 markers up to 2 m/s, {} s...",
        sc.rates_hz,
        sc.delivery_s.0 * 1e3,
        sc.delivery_s.1 * 1e3,
        sc.duration_s
    );
    let runs = [
        ("asynchronous fusion", run(&sc)),
        ("in step (30 fps in phase)", run(&sc.in_step())),
        ("old cycle policy", run(&sc.old_policy())),
        ("asynchronous fusion, 150 ms stalls", run(&sc.stalling())),
        (
            "old cycle policy, 150 ms stalls",
            run(&sc.stalling().old_policy()),
        ),
    ];
    if a.json {
        let v: serde_json::Map<String, serde_json::Value> = runs
            .iter()
            .map(|(n, r)| Ok(((*n).to_string(), serde_json::to_value(r)?)))
            .collect::<Result<_>>()?;
        println!("{}", serde_json::Value::Object(v));
    } else {
        println!("| run | ID switches | ids for 5 markers | tracks born | MOTA | MOTP | output rate | error at 1 m/s RMS | p95 | max |");
        println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
        for (name, r) in &runs {
            let (m, e) = (&r.mot, &r.error_1m_s);
            println!(
                "| {name} | {} | {} | {} | {:.4} | {:.1} mm | {:.1} Hz | {:.1} mm | {:.1} mm | {:.1} mm |",
                m.num_switches, r.ids, r.births, m.mota, m.motp_m * 1e3, r.output_rate_hz, e.rms_mm, e.p95_mm, e.max_mm
            );
        }
    }
    let in_step = &runs[1].1;
    let ok = [&runs[0].1, &runs[3].1].iter().all(|r| {
        r.mot.num_switches == 0
            && r.mot.mota >= 0.98
            && (r.error_1m_s.rms_mm - in_step.error_1m_s.rms_mm).abs() <= 5.0
    });
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// Options of `adis eval depth`.
#[derive(clap::Args, Debug)]
pub struct DepthArgs {
    /// Print the figures as JSON (metres).
    #[arg(long)]
    json: bool,
    /// Write heat maps (PNG) and the JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Frames per measuring point.
    #[arg(long, default_value_t = 30)]
    samples: u32,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Camera height, m (the Kinect's depth is rated to 4 m).
    #[arg(long, default_value_t = 3.8)]
    camera_height: f64,
    /// Only this method (default: both, ours and the paper's).
    #[arg(long, value_enum)]
    method: Option<MethodArg>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum MethodArg {
    Ours,
    Paper,
}

pub fn progress(label: &'static str) -> impl FnMut(EvalProgress) {
    move |p| match p {
        EvalProgress::Calibrating { frame, of } if frame == of => {
            eprintln!("{label}: calibrated on {of} frames")
        }
        _ => {}
    }
}

pub fn label(m: Method) -> &'static str {
    match m {
        Method::Ours => "ours",
        Method::Paper => "paper",
    }
}

/// Runs `adis eval depth`.
pub fn eval_depth(a: &DepthArgs) -> Result<ExitCode> {
    anyhow::ensure!(
        (1..=1000).contains(&a.samples),
        "--samples must be 1..=1000"
    );
    anyhow::ensure!(
        a.camera_height.is_finite() && (2.5..=4.0).contains(&a.camera_height),
        "--camera-height must be 2.5..=4 m (markers go up to 2 m; the Kinect reads to 4 m)"
    );
    let methods: Vec<Method> = match a.method {
        Some(MethodArg::Ours) => vec![Method::Ours],
        Some(MethodArg::Paper) => vec![Method::Paper],
        None => vec![Method::Ours, Method::Paper],
    };
    let mut results = Vec::new();
    for m in methods {
        let setup = DepthSetup {
            samples: a.samples,
            seed: a.seed,
            camera_height_m: a.camera_height,
            method: m,
            ..DepthSetup::default()
        };
        let r = run_depth(&setup, &mut progress(label(m)))?;
        results.push(r);
    }
    let json = serde_json::to_value(&results)?;
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        for r in &results {
            write_maps(dir, r)?;
        }
        std::fs::write(dir.join("depth.json"), serde_json::to_string_pretty(&json)?)?;
    }
    if a.json {
        println!("{json}");
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "paper 7.2 in simulation: Kinect v1 {} m up, 5 cm markers, 40 cm grid, {} samples/point; 3D error of the mode, cm",
        a.camera_height, a.samples
    );
    println!(
        "{:<6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>7} {:>7} {:>8} {:>7} {:>9}",
        "method",
        "h m",
        "points",
        "mean",
        "max",
        "min",
        "std",
        "xy mean",
        "|z| mean",
        "samp std",
        "missed",
        "plane deg"
    );
    for r in &results {
        for h in &r.heights {
            let s = &h.summary;
            println!(
                "{:<6} {:>6.1} {:>6} {:>6.2} {:>6.2} {:>6.2} {:>6.2} {:>7.2} {:>8.2} {:>8.2} {:>7} {:>9.3}",
                label(r.method),
                s.height_m,
                s.points,
                s.mean_m * 100.0,
                s.max_m * 100.0,
                s.min_m * 100.0,
                s.std_m * 100.0,
                s.mean_xy_m * 100.0,
                s.mean_abs_z_m * 100.0,
                s.sample_std_m * 100.0,
                s.missed,
                s.plane_angle_rad.to_degrees()
            );
        }
    }
    println!("paper: mean ~5 cm, max ~10 cm, min 0.7 -> 3.2 cm; goal: mean <= 1.5 cm, max <= 3 cm");
    Ok(ExitCode::SUCCESS)
}

pub fn write_maps(dir: &Path, r: &DepthResult) -> Result<()> {
    let spacing = 0.4;
    for h in &r.heights {
        let s = &h.summary;
        let tag = format!("{}_{:.1}m", label(r.method), s.height_m);
        let err: Vec<_> = h
            .points
            .iter()
            .map(|p| (p.truth_m[0], p.truth_m[1], p.error_m))
            .collect();
        let title = format!(
            "3D error, mm ({}, {:.1} m): max {:.1}, mean {:.1}",
            label(r.method),
            s.height_m,
            s.max_m * 1000.0,
            s.mean_m * 1000.0
        );
        let png = plot::heat_map_png(&err, spacing, s.max_m, &title)?;
        std::fs::write(dir.join(format!("depth_error_{tag}.png")), png)?;
        let sd: Vec<_> = h
            .points
            .iter()
            .map(|p| {
                (
                    p.truth_m[0],
                    p.truth_m[1],
                    (p.std_m[0] + p.std_m[1] + p.std_m[2]) / 3.0,
                )
            })
            .collect();
        let max_sd = sd.iter().map(|e| e.2).fold(0.0, f64::max);
        let title = format!(
            "std of the samples (mean of x, y, z), mm ({}, {:.1} m)",
            label(r.method),
            s.height_m
        );
        let png = plot::heat_map_png(&sd, spacing, max_sd, &title)?;
        std::fs::write(dir.join(format!("depth_std_{tag}.png")), png)?;
    }
    Ok(())
}

/// `adis eval` subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum VisionEvalCmd {
    /// Paper section 7.1 in simulation: 4 m camera, 5 cm markers, 40 cm grid, 30 samples per
    /// point; with lens correction (ours) and without (the paper's method).
    Accuracy(AccuracyArgs),
    /// Paper Table 1 in simulation: calibration pattern centred vs scattered.
    Table1(AccuracyArgs),
}

/// Options of the evaluations.
#[derive(clap::Args, Debug)]
pub struct AccuracyArgs {
    /// Print the figures as JSON (metres).
    #[arg(long)]
    json: bool,
    /// Write heat maps (PNG), measured-point plots (SVG) and the JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Frames per measuring point.
    #[arg(long, default_value_t = 30)]
    samples: u32,
    /// Frames averaged for the calibration.
    #[arg(long, default_value_t = 10)]
    calibration_frames: u32,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Camera vibration, px (standard deviation of each frame's image offset per axis; about 0.7
    /// px gives the paper's 5 mm sample standard deviation at 4 m).
    #[arg(long, default_value_t = 0.0)]
    jitter_px: f64,
    /// Simulate the cheap wide lens (about 1.5 times the webcam's distortion).
    #[arg(long)]
    wide_lens: bool,
    /// Use the simulated camera's true calibration (isolates the detector's error).
    #[arg(long)]
    true_camera: bool,
    /// Evaluate a simulated camera of this camera file's lens, image size and pose (as
    /// calibrated) instead of the built-in 4 m webcam (accuracy only).
    #[arg(long, conflicts_with = "wide_lens")]
    camera: Option<PathBuf>,
    /// Calibration pattern placement (accuracy only).
    #[arg(long, value_enum, default_value_t = PlacementArg::Scattered)]
    placement: PlacementArg,
}

pub fn eval_progress(label: &str) -> impl FnMut(EvalProgress) + '_ {
    move |p| match p {
        EvalProgress::Calibrating { frame, of } if frame == of => {
            eprintln!("{label}: calibrated on {of} frames")
        }
        EvalProgress::Measuring { frame, of } if frame % 10 == 0 || frame == of => {
            eprintln!("{label}: measuring, frame {frame}/{of}")
        }
        _ => {}
    }
}

pub fn summary_json(r: &eval::AccuracyResult) -> serde_json::Value {
    serde_json::json!({
        "placement": r.placement,
        "lens_correction": r.lens_correction,
        "max_m": r.summary.max_m,
        "mean_m": r.summary.mean_m,
        "std_m": r.summary.std_m,
        "sample_std_m": r.summary.sample_std_m,
        "max_of_means_m": r.summary.max_of_means_m,
        "mean_of_means_m": r.summary.mean_of_means_m,
        "min_m": r.summary.min_m,
        "points": r.points.len(),
        "missed": r.missed,
        "calibration_rms_px": r.calibration.as_ref().map(|c| c.reprojection_rms_px),
    })
}

/// `adis eval`.
pub fn eval_cmd(cmd: &VisionEvalCmd) -> Result<ExitCode> {
    match cmd {
        VisionEvalCmd::Accuracy(a) | VisionEvalCmd::Table1(a)
            if !(a.jitter_px.is_finite() && (0.0..=20.0).contains(&a.jitter_px)) =>
        {
            bail!("--jitter-px must be in [0, 20]")
        }
        VisionEvalCmd::Accuracy(a) => {
            anyhow::ensure!(
                a.samples >= 1 && a.calibration_frames >= 1,
                "--samples and --calibration-frames must be at least 1"
            );
            let base = match &a.camera {
                Some(path) => {
                    let cam = super::locate::read_camera(path)?;
                    let s = Setup::for_camera(&cam).with_context(|| {
                        format!(
                            "{}: its floor homography gives no camera pose above the floor",
                            path.display()
                        )
                    })?;
                    eprintln!(
                        "{}: {}x{} camera {:.2} m above ({:.2}, {:.2}) m, marker {:.1} px wide",
                        path.display(),
                        s.lens.width_px,
                        s.lens.height_px,
                        s.camera_height_m,
                        s.rig.map_or(0.0, |r| r.position_world_m.x),
                        s.rig.map_or(0.0, |r| r.position_world_m.y),
                        s.marker_px()
                    );
                    s
                }
                None => Setup::default(),
            };
            let mut results = Vec::new();
            for (label, lens) in [("corrected", true), ("uncorrected", false)] {
                let setup = Setup {
                    samples: a.samples,
                    calibration_frames: a.calibration_frames,
                    seed: a.seed,
                    placement: a.placement.into(),
                    lens_correction: lens,
                    true_camera: a.true_camera && lens,
                    jitter_px: a.jitter_px,
                    lens: if a.wide_lens {
                        wide_lens()
                    } else if a.camera.is_some() {
                        base.lens
                    } else {
                        webcam_lens()
                    },
                    ..base
                };
                let r = eval::run_accuracy(&setup, &mut eval_progress(label))?;
                results.push((label, r));
            }
            if let Some(dir) = &a.out {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
                for (label, r) in &results {
                    write_plots(dir, label, r)?;
                }
                let all: Vec<_> = results.iter().map(|(l, r)| serde_json::json!({"mode": l, "summary": summary_json(r), "per_point": r.points})).collect();
                std::fs::write(
                    dir.join("accuracy.json"),
                    serde_json::to_string_pretty(&all)?,
                )?;
            }
            if a.json {
                let all: Vec<_> = results
                    .iter()
                    .map(|(l, r)| serde_json::json!({"mode": l, "overall": summary_json(r), "per_point": r.points}))
                    .collect();
                println!("{}", serde_json::Value::Array(all));
            } else {
                if let Some(p) = &a.camera {
                    println!(
                        "camera: a simulated {} (lens and pose as calibrated)",
                        p.display()
                    );
                }
                println!(
                    "paper 7.1 in simulation: camera {:.1} m, 5 cm markers, 40 cm grid, {} samples/point, pattern {:?}, vibration {} px; errors of the mode",
                    base.camera_height_m,
                    a.samples,
                    Placement::from(a.placement),
                    a.jitter_px
                );
                println!(
                    "{:<12} {:>7} {:>9} {:>9} {:>9} {:>14} {:>7}   of the means: {:>7} {:>8}",
                    "lens",
                    "points",
                    "max mm",
                    "mean mm",
                    "std mm",
                    "sample std mm",
                    "missed",
                    "max mm",
                    "mean mm"
                );
                for (label, r) in &results {
                    let s = r.summary;
                    println!(
                        "{:<12} {:>7} {:>9.2} {:>9.2} {:>9.2} {:>14.3} {:>7}                 {:>7.2} {:>8.2}",
                        label,
                        r.points.len(),
                        s.max_m * 1000.0,
                        s.mean_m * 1000.0,
                        s.std_m * 1000.0,
                        s.sample_std_m * 1000.0,
                        r.missed,
                        s.max_of_means_m * 1000.0,
                        s.mean_of_means_m * 1000.0
                    );
                }
                println!("paper (uncorrected, real camera): max 87 mm, mean 39 mm, std 5 mm; goal with correction: max <= 10 mm, mean <= 3 mm");
                for (label, r) in &results {
                    println!("{label} per point (x, y -> error of the mode, mm):");
                    for p in &r.points {
                        print!(
                            "  ({:+.1},{:+.1}) {:.1}",
                            p.truth_m[0],
                            p.truth_m[1],
                            p.error_m * 1000.0
                        );
                    }
                    println!();
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        VisionEvalCmd::Table1(a) => {
            anyhow::ensure!(a.camera.is_none(), "--camera is for `adis eval accuracy`");
            anyhow::ensure!(
                a.samples >= 1 && a.calibration_frames >= 1,
                "--samples and --calibration-frames must be at least 1"
            );
            let mut rows = Vec::new();
            for placement in [Placement::Centred, Placement::Scattered] {
                for lens in [false, true] {
                    let setup = Setup {
                        samples: a.samples,
                        calibration_frames: a.calibration_frames,
                        seed: a.seed,
                        placement,
                        lens_correction: lens,
                        jitter_px: a.jitter_px,
                        lens: if a.wide_lens {
                            wide_lens()
                        } else {
                            webcam_lens()
                        },
                        ..Setup::default()
                    };
                    let label = format!(
                        "{placement:?}/{}",
                        if lens { "corrected" } else { "uncorrected" }
                    );
                    let r = eval::run_accuracy(&setup, &mut eval_progress(&label))?;
                    rows.push(r);
                }
            }
            if let Some(dir) = &a.out {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
                for r in &rows {
                    let label = format!(
                        "table1_{:?}_{}",
                        r.placement,
                        if r.lens_correction {
                            "corrected"
                        } else {
                            "uncorrected"
                        }
                    )
                    .to_lowercase();
                    write_plots(dir, &label, r)?;
                }
            }
            if a.json {
                let v: Vec<_> = rows.iter().map(summary_json).collect();
                println!("{}", serde_json::Value::Array(v));
            } else {
                println!("paper Table 1 in simulation (error over the whole 40 cm grid, {} samples/point)", a.samples);
                println!(
                    "{:<10} {:<12} {:>9} {:>9} {:>9}   paper mean / std",
                    "pattern", "lens", "mean mm", "std mm", "max mm"
                );
                for r in &rows {
                    let paper = match (r.placement, r.lens_correction) {
                        (Placement::Centred, false) => "41 / 47 mm",
                        (Placement::Scattered, false) => "59 / 75 mm",
                        _ => "-",
                    };
                    println!(
                        "{:<10} {:<12} {:>9.2} {:>9.2} {:>9.2}   {paper}",
                        format!("{:?}", r.placement).to_lowercase(),
                        if r.lens_correction {
                            "corrected"
                        } else {
                            "uncorrected"
                        },
                        r.summary.mean_m * 1000.0,
                        r.summary.std_m * 1000.0,
                        r.summary.max_m * 1000.0
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

pub fn write_plots(dir: &Path, label: &str, r: &eval::AccuracyResult) -> Result<()> {
    let spacing = 0.4;
    let err: Vec<_> = r
        .points
        .iter()
        .map(|p| (p.truth_m[0], p.truth_m[1], p.error_m))
        .collect();
    let max_err = err.iter().map(|e| e.2).fold(0.0, f64::max);
    let title = format!(
        "error of the mode, mm ({label}): max {:.2}, mean {:.2}",
        r.summary.max_m * 1000.0,
        r.summary.mean_m * 1000.0
    );
    let png = plot::heat_map_png(&err, spacing, max_err, &title)?;
    std::fs::write(dir.join(format!("error_{label}.png")), png)?;
    for (axis, k) in [("x", 0usize), ("y", 1usize)] {
        let sd: Vec<_> = r
            .points
            .iter()
            .map(|p| (p.truth_m[0], p.truth_m[1], p.std_m[k]))
            .collect();
        let max_sd = sd.iter().map(|e| e.2).fold(0.0, f64::max);
        let title = format!("std of the {axis} samples, mm ({label})");
        let png = plot::heat_map_png(&sd, spacing, max_sd, &title)?;
        std::fs::write(dir.join(format!("std_{axis}_{label}.png")), png)?;
    }
    let pts: Vec<_> = r.points.iter().map(|p| (p.truth_m, p.mode_m)).collect();
    let svg =
        plot::measured_points_svg(&pts, 10.0, &format!("measured vs nominal points ({label})"));
    std::fs::write(dir.join(format!("points_{label}.svg")), svg)?;
    Ok(())
}
