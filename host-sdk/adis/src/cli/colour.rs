//! `adis colour`: measures a lab's markers in a frame (hue, saturation, value as the camera
//! sees them in the lab's light) and prints the detector thresholds that accept them all.

use super::locate::{source_name, InputArgs};
use adis_vision::colour::{
    hue_diff_deg, saturated_blobs, suggest_thresholds, ColourBlob, Saturated,
};
use adis_vision::detect::{rgb_to_hsv_cv, ColorModel, DetectorConfig};
use adis_vision::{Detector, Frame};
use anyhow::{bail, Context, Result};
use std::process::ExitCode;

/// `adis colour` arguments.
#[derive(clap::Args, Debug)]
pub struct ColourArgs {
    #[command(flatten)]
    input: InputArgs,
    /// Approximate pixel position of a marker, `U,V` (repeat for several): the markers are the
    /// saturated blobs nearest to them. Default: the round saturated blobs of the most common
    /// hue (or of --hue-deg).
    #[arg(long = "at", value_name = "U,V")]
    at: Vec<String>,
    /// Take the blobs within 30° of this hue as the markers, degrees.
    #[arg(long, allow_negative_numbers = true)]
    hue_deg: Option<f64>,
    /// Least saturation of a "coloured" pixel while searching, 0-255.
    #[arg(long, default_value_t = 50)]
    search_sat_min: u8,
    /// Least value of a "coloured" pixel while searching, 0-255.
    #[arg(long, default_value_t = 40)]
    search_val_min: u8,
    /// Smallest marker, px (as the detector's --min-area-px).
    #[arg(long, default_value_t = 12)]
    min_area_px: u32,
    /// Least circularity of a blob taken as a marker without --at.
    #[arg(long, default_value_t = 0.5)]
    min_circularity: f64,
    /// One JSON object per frame.
    #[arg(long)]
    json: bool,
}

fn parse_at(s: &str) -> Result<[f64; 2]> {
    let (u, v) = s
        .split_once(',')
        .with_context(|| format!("--at {s:?}: expected U,V in pixels"))?;
    let p = [u.trim().parse::<f64>(), v.trim().parse::<f64>()];
    match p {
        [Ok(u), Ok(v)] if u.is_finite() && v.is_finite() => Ok([u, v]),
        _ => bail!("--at {s:?}: expected U,V in pixels"),
    }
}

/// Which of `blobs` are the markers.
fn choose(blobs: &[ColourBlob], at: &[[f64; 2]], hue: Option<f64>, min_circ: f64) -> Vec<usize> {
    if !at.is_empty() {
        let mut out: Vec<usize> = at
            .iter()
            .filter_map(|p| {
                (0..blobs.len()).min_by(|&a, &b| {
                    let da = (blobs[a].u_px - p[0]).hypot(blobs[a].v_px - p[1]);
                    let db = (blobs[b].u_px - p[0]).hypot(blobs[b].v_px - p[1]);
                    da.total_cmp(&db)
                })
            })
            .collect();
        out.sort_unstable();
        out.dedup();
        return out;
    }
    let round: Vec<usize> = (0..blobs.len())
        .filter(|&k| blobs[k].circularity >= min_circ && !blobs[k].touches_border)
        .collect();
    let centre = match hue {
        Some(h) => h,
        None => {
            // The hue shared by the most round blobs.
            let Some(&best) = round.iter().max_by_key(|&&k| {
                round
                    .iter()
                    .filter(|&&j| {
                        hue_diff_deg(blobs[j].hsv.hue_deg, blobs[k].hsv.hue_deg).abs() <= 20.0
                    })
                    .count()
            }) else {
                return Vec::new();
            };
            blobs[best].hsv.hue_deg
        }
    };
    round
        .into_iter()
        .filter(|&k| hue_diff_deg(blobs[k].hsv.hue_deg, centre).abs() <= 30.0)
        .collect()
}

/// The highest saturation (99.5th percentile) of the pixels outside the markers whose hue is
/// within `width` of `hue`: what the thresholds must keep out.
fn background_sat(frame: &Frame, markers: &[&ColourBlob], hue: f64, width: f64) -> u8 {
    let w = frame.width_px() as usize;
    let mut sats = Vec::new();
    for (p, px) in frame.rgb().chunks_exact(3).enumerate() {
        let (x, y) = ((p % w) as f64, (p / w) as f64);
        let r_near = |b: &&ColourBlob| {
            let r = (f64::from(b.area_px) / std::f64::consts::PI).sqrt() + 3.0;
            (x - b.u_px).hypot(y - b.v_px) <= r
        };
        if markers.iter().any(r_near) {
            continue;
        }
        let (h, s, _) = rgb_to_hsv_cv(px[0], px[1], px[2]);
        if hue_diff_deg(f64::from(h) * 2.0, hue).abs() <= width {
            sats.push(s);
        }
    }
    if sats.is_empty() {
        return 0;
    }
    sats.sort_unstable();
    sats[((sats.len() - 1) as f64 * 0.995).round() as usize]
}

/// `adis colour`.
pub fn colour_cmd(a: &ColourArgs) -> Result<ExitCode> {
    anyhow::ensure!(
        a.min_circularity.is_finite() && (0.0..=1.0).contains(&a.min_circularity),
        "--min-circularity must be in [0, 1]"
    );
    anyhow::ensure!(
        a.hue_deg.is_none_or(|h| h.is_finite()),
        "--hue-deg must be a number"
    );
    let at: Vec<[f64; 2]> = a.at.iter().map(|s| parse_at(s)).collect::<Result<_>>()?;
    let (mut source, limit) = a.input.open()?;
    let loose = Saturated {
        sat_min: a.search_sat_min,
        val_min: a.search_val_min,
    };
    let mut index = 0u32;
    let mut failed = false;
    loop {
        if limit.is_some_and(|n| index >= n) {
            break;
        }
        let name = source_name(&*source, &a.input, index);
        let Some(frame) = source.next_frame()? else {
            break;
        };
        index += 1;
        let blobs = saturated_blobs(&frame, loose, a.min_area_px);
        let chosen = choose(&blobs, &at, a.hue_deg, a.min_circularity);
        let markers: Vec<&ColourBlob> = chosen.iter().map(|&k| &blobs[k]).collect();
        let hsv: Vec<_> = markers.iter().map(|b| b.hsv).collect();
        let first = suggest_thresholds(&hsv, 0);
        let thresholds = first.and_then(|t| {
            let floor = background_sat(&frame, &markers, t.hue_deg, t.hue_width_deg);
            suggest_thresholds(&hsv, floor)
        });
        // What the detector finds with the thresholds, and with the defaults.
        let count = |cfg: DetectorConfig| {
            Detector::new(DetectorConfig {
                min_area_px: a.min_area_px.max(1),
                ..cfg
            })
            .detect(&frame)
            .len()
        };
        let found_default = count(DetectorConfig::default());
        let found_tuned = thresholds.map(|t| {
            count(DetectorConfig {
                color: ColorModel::Hsv(t.hsv_range()),
                ..DetectorConfig::default()
            })
        });
        if a.json {
            let list: Vec<_> = blobs
                .iter()
                .enumerate()
                .map(|(k, b)| {
                    let mut v = serde_json::to_value(b).unwrap_or_default();
                    v["marker"] = chosen.contains(&k).into();
                    v
                })
                .collect();
            println!(
                "{}",
                serde_json::json!({
                    "image": name, "blobs": list, "markers": markers.len(),
                    "thresholds": thresholds,
                    "detected_with_thresholds": found_tuned,
                    "detected_with_defaults": found_default,
                })
            );
        } else {
            println!(
                "{name}: {} saturated blob(s), {} taken as markers",
                blobs.len(),
                markers.len()
            );
            println!(
                "  {:>8} {:>8} {:>6} {:>5} {:>6} {:>4} {:>4}  (sat/val 5th pct)",
                "u px", "v px", "area", "circ", "hue °", "sat", "val"
            );
            for (k, b) in blobs.iter().enumerate() {
                println!(
                    "  {:8.1} {:8.1} {:6} {:5.2} {:6.1} {:4} {:4}  ({:3}/{:3}){}{}",
                    b.u_px,
                    b.v_px,
                    b.area_px,
                    b.circularity,
                    b.hsv.hue_deg,
                    b.hsv.sat,
                    b.hsv.val,
                    b.hsv.sat_p5,
                    b.hsv.val_p5,
                    if chosen.contains(&k) { "  marker" } else { "" },
                    if b.touches_border {
                        "  (touches the border)"
                    } else {
                        ""
                    }
                );
            }
            match thresholds {
                Some(t) => {
                    println!(
                        "thresholds for this light: --hue-deg {} --hue-width-deg {} --sat-min {} --val-min {}",
                        t.hue_deg, t.hue_width_deg, t.sat_min, t.val_min
                    );
                    println!(
                        "the detector finds {} marker(s) with them, {found_default} with the defaults (--hue-deg 300 --hue-width-deg 24 --sat-min 90 --val-min 70)",
                        found_tuned.unwrap_or(0)
                    );
                }
                None => {
                    println!("no marker found: give --at U,V of one, or lower --search-sat-min");
                    failed = true;
                }
            }
        }
        if thresholds.is_none() {
            failed = true;
        }
    }
    if index == 0 {
        bail!("no frames");
    }
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}
