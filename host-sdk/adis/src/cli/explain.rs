//! `--explain OUT.png` of `adis locate` and `adis calibrate`: every candidate blob of a frame
//! with the detector's verdict, drawn (OUT.png) and listed (OUT.json, and the rejected ones
//! on stderr).

use adis_vision::detect::DetectorConfig;
use adis_vision::explain::{explain, explain_png, Candidate, Verdict};
use adis_vision::Frame;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// The files of frame `frame_no` (1-based): OUT.png for the first, OUT-N.png for the others.
pub fn explain_paths(out: &Path, frame_no: u32) -> (PathBuf, PathBuf) {
    let png = if frame_no <= 1 {
        out.to_path_buf()
    } else {
        let stem = out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "explain".into());
        out.with_file_name(format!("{stem}-{frame_no}.png"))
    };
    let json = png.with_extension("json");
    (png, json)
}

/// Explains `frame` under each of `configs` (one per marker colour; a blob of the wrong colour
/// for one that another keeps is left out), writes the image and the list, prints a summary
/// and each rejected candidate on stderr.
pub fn write_explain(
    out: &Path,
    frame_no: u32,
    name: &str,
    frame: &Frame,
    configs: &[DetectorConfig],
) -> Result<Vec<Candidate>> {
    let mut all: Vec<Candidate> = Vec::new();
    let per: Vec<Vec<Candidate>> = configs.iter().map(|c| explain(frame, c)).collect();
    let mut offset = 0usize;
    for (k, cands) in per.iter().enumerate() {
        let kept_here = cands.iter().filter(|c| c.marker.is_some()).count();
        for c in cands {
            let mut c = c.clone();
            c.marker = c.marker.map(|m| m + offset);
            let kept_by_other = c.verdict == Verdict::WrongColour
                && per.iter().enumerate().any(|(j, o)| {
                    j != k
                        && o.iter().any(|d| {
                            d.verdict != Verdict::WrongColour && overlaps(d.bbox_px, c.bbox_px)
                        })
                });
            let duplicate = all
                .iter()
                .any(|d| d.bbox_px == c.bbox_px && d.verdict == c.verdict);
            if !kept_by_other && !duplicate {
                all.push(c);
            }
        }
        offset += kept_here;
    }
    let (png_path, json_path) = explain_paths(out, frame_no);
    let kept = all.iter().filter(|c| c.verdict.kept()).count();
    let title = format!(
        "{name}: {kept} kept, {} rejected; {} candidate(s)",
        all.len() - kept,
        all.len()
    );
    let png = explain_png(frame, &all, &title)?;
    std::fs::write(&png_path, png)
        .with_context(|| format!("cannot write {}", png_path.display()))?;
    let json = serde_json::json!({"image": name, "candidates": all});
    std::fs::write(&json_path, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    eprintln!(
        "explain {name}: {kept} kept, {} rejected -> {} (list: {})",
        all.len() - kept,
        png_path.display(),
        json_path.display()
    );
    for c in &all {
        if !c.verdict.kept() || c.verdict == Verdict::KeptTouchesBorder {
            eprintln!(
                "  at ({:.1}, {:.1}) px, {} px: {}",
                c.u_px, c.v_px, c.area_px, c.reason
            );
        }
    }
    Ok(all)
}

fn overlaps(a: [u32; 4], b: [u32; 4]) -> bool {
    a[0] <= b[2] && b[0] <= a[2] && a[1] <= b[3] && b[1] <= a[3]
}
