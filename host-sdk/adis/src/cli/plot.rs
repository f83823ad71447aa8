//! `adis plot`: a flight log's figures ([`adis_flightlog::plot`]).

use adis_flightlog::{self as flightlog, plot};
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::process::ExitCode;

/// Options of `adis plot`.
#[derive(clap::Args, Debug)]
pub struct PlotArgs {
    /// The flight log (MCAP) to plot.
    log: PathBuf,
    /// Where to write the PNG figures (default: next to the log, in LOG_NAME-plots/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the figures' numbers as JSON.
    #[arg(long)]
    json: bool,
}

/// `adis plot`.
pub fn plot_cmd(a: &PlotArgs) -> Result<ExitCode> {
    let bytes =
        std::fs::read(&a.log).with_context(|| format!("cannot read {}", a.log.display()))?;
    let msgs = flightlog::read(&bytes).with_context(|| format!("{}", a.log.display()))?;
    let series = plot::Series::from_log(&msgs);
    let out = a.out.clone().unwrap_or_else(|| {
        let stem = a
            .log
            .file_stem()
            .map_or("log".into(), |s| s.to_string_lossy().to_string());
        a.log.with_file_name(format!("{stem}-plots"))
    });
    if series.skipped > 0 {
        eprintln!(
            "plot: {} samples skipped: a position beyond {} m (a damaged log?)",
            series.skipped,
            plot::MAX_PLOT_POSITION_M
        );
    }
    let files = plot::draw(&series, &out).with_context(|| format!("{}", a.log.display()))?;
    let summary = serde_json::json!({
        "log": a.log.display().to_string(),
        "messages": msgs.len(),
        "duration_s": series.duration_s,
        "skipped": series.skipped,
        "markers": series.markers.iter().map(|(id, v)| (id.to_string(), serde_json::json!(v.len()))).collect::<serde_json::Map<_, _>>(),
        "mean_fix_rate_hz": series.mean_fix_rate_hz().iter().map(|(id, r)| (id.to_string(), serde_json::json!(r))).collect::<serde_json::Map<_, _>>(),
        "drones": series.drones.iter().map(|(id, v)| (id.to_string(), serde_json::json!(v.len()))).collect::<serde_json::Map<_, _>>(),
        "rms_tracking_error_m": series.rms_error_m().iter().map(|(id, r)| (id.to_string(), serde_json::json!(r))).collect::<serde_json::Map<_, _>>(),
        "corrected_markers": series.corrected.iter().map(|(m, d)| (m.to_string(), serde_json::json!(d))).collect::<serde_json::Map<_, _>>(),
        "tracking_target": series.reference.iter().map(|(id, r)| (id.to_string(), serde_json::json!(if *r { "reference" } else { "setpoint" }))).collect::<serde_json::Map<_, _>>(),
        "files": files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
    });
    if a.json {
        println!("{summary}");
    } else {
        println!(
            "{}: {} messages over {:.1} s",
            a.log.display(),
            msgs.len(),
            series.duration_s
        );
        for (id, r) in series.mean_fix_rate_hz() {
            println!("  marker {id}: {r:.1} fixes/s");
        }
        for (id, r) in series.rms_error_m() {
            let target = if series.reference.get(&id).copied().unwrap_or(false) {
                "its controller's reference"
            } else {
                "the set-point"
            };
            println!("  drone {id}: RMS distance to {target} {r:.3} m");
        }
        for f in &files {
            println!("wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
