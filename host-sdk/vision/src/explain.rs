//! Seeing why a marker was found or missed: every candidate blob of a frame with the detector's
//! verdict (kept, or rejected for its area, circularity or colour; flagged when it touches the
//! image border), and an annotated image of them.
//!
//! Candidates are the 8-connected components of the detector's own colour mask (each judged by
//! the detector's rules, in its order: area, then circularity) and the components of a loose
//! "coloured thing" mask ([`Saturated`]) that the colour test (nearly) rejects: a blob of the
//! wrong hue, or too pale or too dark. The kept ones are exactly the blobs
//! [`Detector::detect`](super::detect::Detector::detect) returns (`explain_agrees_with_detect`
//! checks it). Specks under a quarter of the least area are not listed.

use super::colour::{components, measure_pixels, MeasuredHsv, Saturated};
use super::detect::{chroma_circularity, CentroidMode, ColorModel, DetectorConfig};
use super::frame::{Frame, FrameError};
use super::plot::{load_font, FONT_FAMILY};
use plotters::prelude::*;

/// The detector's verdict on a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// A marker.
    Kept,
    /// A marker that touches the image border: part of it may be cut off, so its centroid can
    /// be biased.
    KeptTouchesBorder,
    /// Fewer pixels than the least area.
    TooSmall,
    /// More pixels than the largest area.
    TooLarge,
    /// Under the least circularity (elongated, ragged or a ring).
    NotRound,
    /// Saturated, but (nearly) none of its pixels pass the colour test.
    WrongColour,
}

impl Verdict {
    /// Whether the detector returns it.
    pub fn kept(self) -> bool {
        matches!(self, Verdict::Kept | Verdict::KeptTouchesBorder)
    }
}

/// One candidate blob.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Candidate {
    /// Centre (mean of the pixels), px.
    pub u_px: f64,
    /// Centre, px.
    pub v_px: f64,
    /// Bounding box, inclusive: x0, y0, x1, y1, px.
    pub bbox_px: [u32; 4],
    /// Pixels (of the colour mask; of the loose mask for [`Verdict::WrongColour`]).
    pub area_px: u32,
    /// Circularity of those pixels.
    pub circularity: f64,
    /// The verdict.
    pub verdict: Verdict,
    /// The reason in words, with the figures and the threshold.
    pub reason: String,
    /// Its measured colour.
    pub hsv: Option<MeasuredHsv>,
    /// The short label of the picture.
    pub label: String,
    /// For a kept one: its index among the detector's blobs (the order `adis locate` lists
    /// them in).
    pub marker: Option<usize>,
}

/// Most candidates listed (the largest first beyond it).
pub const MAX_CANDIDATES: usize = 1000;

/// Every candidate blob of `frame` under `config`, in raster order.
pub fn explain(frame: &Frame, config: &DetectorConfig) -> Vec<Candidate> {
    let w = frame.width_px();
    let h = frame.height_px();
    let rgb = frame.rgb();
    let in_mask: Vec<bool> = rgb
        .chunks_exact(3)
        .map(|p| config.color.contains(p[0], p[1], p[2]))
        .collect();
    let loose = match config.color {
        ColorModel::Hsv(r) => Saturated {
            sat_min: r.sat_min.min(50),
            val_min: r.val_min.min(40),
        },
        ColorModel::Rgb(_) => Saturated::default(),
    };
    let sat_mask = loose.mask(frame);
    let loose_mask: Vec<bool> = in_mask
        .iter()
        .zip(&sat_mask)
        .map(|(a, b)| *a || *b)
        .collect();
    let list_min = (config.min_area_px / 4).max(3);
    let inside = components(&in_mask, w, 1);
    let outer = components(&loose_mask, w, list_min);
    // Which colour component each pixel belongs to.
    let mut label = vec![u32::MAX; in_mask.len()];
    for (k, c) in inside.iter().enumerate() {
        for &p in &c.pixels {
            label[p as usize] = k as u32;
        }
    }
    let mut absorbed = vec![false; inside.len()];
    let mut out = Vec::new();
    for o in &outer {
        let passing = o.pixels.iter().filter(|&&p| in_mask[p as usize]).count();
        if passing * 5 >= o.pixels.len() {
            continue;
        }
        for &p in &o.pixels {
            if let Some(a) = absorbed.get_mut(label[p as usize] as usize) {
                *a = true;
            }
        }
        let hsv = measure_pixels(frame, &o.pixels);
        let (reason, label) = match (&hsv, config.color) {
            (Some(m), ColorModel::Hsv(r)) => {
                let lo = f64::from(r.hue_min_cv) * 2.0;
                let hi = f64::from(r.hue_max_cv) * 2.0;
                let hue_cv = ((m.hue_deg / 2.0).round() as i64).rem_euclid(180) as u8;
                let hue_ok = r.contains_hsv(hue_cv, r.sat_min.max(m.sat), r.val_min.max(m.val));
                let label = if !hue_ok {
                    format!("hue {:.0}°", m.hue_deg)
                } else if m.sat < r.sat_min {
                    format!("sat {} < {}", m.sat, r.sat_min)
                } else if m.val < r.val_min {
                    format!("val {} < {}", m.val, r.val_min)
                } else {
                    format!("colour {:.0}° s{} v{}", m.hue_deg, m.sat, m.val)
                };
                (
                    format!(
                        "colour: hue {:.0}° sat {} val {} (wants hue {lo:.0}-{hi:.0}°, sat >= {}, val >= {})",
                        m.hue_deg, m.sat, m.val, r.sat_min, r.val_min
                    ),
                    label,
                )
            }
            (Some(m), ColorModel::Rgb(_)) => (
                format!(
                    "colour: hue {:.0}° sat {} val {} (fails the RGB rule)",
                    m.hue_deg, m.sat, m.val
                ),
                format!("colour {:.0}° s{} v{}", m.hue_deg, m.sat, m.val),
            ),
            (None, _) => ("colour".to_string(), "colour".to_string()),
        };
        out.push(Candidate {
            u_px: o.centre_px[0],
            v_px: o.centre_px[1],
            bbox_px: o.bbox_px,
            area_px: o.area_px(),
            circularity: o.circularity,
            verdict: Verdict::WrongColour,
            reason,
            label,
            hsv,
            marker: None,
        });
    }
    for (k, c) in inside.iter().enumerate() {
        if absorbed[k] || c.area_px() < list_min.min(config.min_area_px) {
            continue;
        }
        let area = c.area_px();
        // The detector's rule: a component under the least circularity is measured again on
        // its chroma coverage (coverage centroids only).
        let mut circ = c.circularity;
        if circ < config.min_circularity
            && config.centroid == CentroidMode::Coverage
            && (config.min_area_px..=config.max_area_px).contains(&area)
        {
            let b = c.bbox_px.map(|v| v as usize);
            let centre = (c.centre_px[0], c.centre_px[1]);
            let (wu, hu) = (w as usize, h as usize);
            if let Some(k) = chroma_circularity(rgb, wu, hu, f64::from(area), centre, b) {
                circ = circ.max(k);
            }
        }
        let (verdict, reason) = if area < config.min_area_px {
            (
                Verdict::TooSmall,
                format!("area {area} px < {} px", config.min_area_px),
            )
        } else if area > config.max_area_px {
            (
                Verdict::TooLarge,
                format!("area {area} px > {} px", config.max_area_px),
            )
        } else if circ < config.min_circularity {
            (
                Verdict::NotRound,
                format!("circularity {:.2} < {:.2}", circ, config.min_circularity),
            )
        } else if c.touches_border(w, h) {
            (
                Verdict::KeptTouchesBorder,
                "kept, touches the image border".to_string(),
            )
        } else {
            (Verdict::Kept, "kept".to_string())
        };
        out.push(Candidate {
            u_px: c.centre_px[0],
            v_px: c.centre_px[1],
            bbox_px: c.bbox_px,
            area_px: area,
            circularity: circ,
            label: match verdict {
                Verdict::TooSmall => format!("small {area} px"),
                Verdict::TooLarge => format!("large {area} px"),
                Verdict::NotRound => format!("circ {circ:.2}"),
                _ => String::new(),
            },
            verdict,
            reason,
            hsv: measure_pixels(frame, &c.pixels),
            marker: None,
        });
    }
    // The detector's own blobs give the kept ones their index.
    let mut detector = super::detect::Detector::new(*config);
    for (k, b) in detector.detect(frame).iter().enumerate() {
        if let Some(c) = out
            .iter_mut()
            .find(|c| c.verdict.kept() && c.bbox_px == b.bbox_px && c.area_px == b.area_px)
        {
            c.marker = Some(k);
        }
    }
    if out.len() > MAX_CANDIDATES {
        out.sort_by_key(|c| std::cmp::Reverse(c.area_px));
        out.truncate(MAX_CANDIDATES);
    }
    out.sort_by(|a, b| {
        (a.bbox_px[1], a.bbox_px[0])
            .cmp(&(b.bbox_px[1], b.bbox_px[0]))
            .then(a.area_px.cmp(&b.area_px))
    });
    out
}

const GREEN: RGBColor = RGBColor(0, 200, 60);
const ORANGE: RGBColor = RGBColor(255, 150, 0);
const RED: RGBColor = RGBColor(230, 20, 20);
const MAGENTA: RGBColor = RGBColor(60, 120, 255);

fn verdict_colour(v: Verdict) -> RGBColor {
    match v {
        Verdict::Kept => GREEN,
        Verdict::KeptTouchesBorder => ORANGE,
        Verdict::WrongColour => MAGENTA,
        _ => RED,
    }
}

/// The label of the picture: kept ones by their index (and "border"), the others by why.
fn short_label(c: &Candidate) -> String {
    let index = c.marker.map(|k| k.to_string()).unwrap_or_default();
    match c.verdict {
        Verdict::Kept => index,
        Verdict::KeptTouchesBorder => format!("{index} border"),
        _ => c.label.clone(),
    }
}

/// The frame (enlarged to at least 1000 px wide, so labels fit between markers) with every
/// candidate boxed in its verdict's colour and labelled: kept markers by their index among
/// the kept (the order `adis locate` lists them in), rejected ones by the reason; a key and
/// `title` below. PNG bytes.
pub fn explain_png(
    frame: &Frame,
    candidates: &[Candidate],
    title: &str,
) -> Result<Vec<u8>, FrameError> {
    let (fw, fh) = (frame.width_px() as usize, frame.height_px() as usize);
    let scale = if fw == 0 {
        1
    } else {
        1000usize.div_ceil(fw).clamp(1, 4)
    };
    let (w, img_h) = (fw * scale, fh * scale);
    let key_h = 84usize;
    let h = img_h + key_h;
    let mut rgb = vec![255u8; 3 * w * h];
    let src = frame.rgb();
    for y in 0..img_h {
        for x in 0..w {
            let s = 3 * ((y / scale) * fw + x / scale);
            let d = 3 * (y * w + x);
            rgb[d..d + 3].copy_from_slice(&src[s..s + 3]);
        }
    }
    let text = load_font().is_some();
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w as u32, h as u32)).into_drawing_area();
        let sc = scale as f64;
        let px = |u: f64| (u * sc + sc / 2.0).round() as i32;
        let font = (FONT_FAMILY, 17).into_font();
        let mut counts = [0usize; 3];
        for c in candidates {
            let col = verdict_colour(c.verdict);
            let [x0, y0, x1, y1] = c.bbox_px;
            let pad = 2i32;
            let r = Rectangle::new(
                [
                    (
                        x0 as i32 * scale as i32 - pad,
                        y0 as i32 * scale as i32 - pad,
                    ),
                    (
                        (x1 as i32 + 1) * scale as i32 + pad,
                        (y1 as i32 + 1) * scale as i32 + pad,
                    ),
                ],
                col.stroke_width(2),
            );
            let _ = root.draw(&r);
            let label = short_label(c);
            if c.verdict.kept() {
                counts[0] += 1;
            } else if c.verdict == Verdict::WrongColour {
                counts[2] += 1;
            } else {
                counts[1] += 1;
            }
            if text {
                let (tw, th) = root
                    .estimate_text_size(&label, &TextStyle::from(font.clone()))
                    .unwrap_or((0, 0));
                let tx = px(c.u_px) - tw as i32 / 2;
                let ty = (y1 as i32 + 1) * scale as i32 + pad + 2;
                let ty = if ty + th as i32 > img_h as i32 {
                    y0 as i32 * scale as i32 - pad - th as i32 - 3
                } else {
                    ty
                };
                let tx = tx.clamp(0, (w as i32 - tw as i32).max(0));
                let _ = root.draw(&Rectangle::new(
                    [(tx - 2, ty - 1), (tx + tw as i32 + 2, ty + th as i32 + 1)],
                    WHITE.mix(0.8).filled(),
                ));
                let _ = root.draw(&Text::new(label, (tx, ty), font.color(&col.mix(1.0))));
            }
        }
        if text {
            let key = (FONT_FAMILY, 16).into_font();
            let mut y = img_h as i32 + 8;
            let mut x = 10i32;
            for (col, s) in [
                (GREEN, format!("kept ({}), numbered as listed", counts[0])),
                (ORANGE, "kept, touches the border".to_string()),
                (
                    RED,
                    format!("rejected: area or circularity ({})", counts[1]),
                ),
                (MAGENTA, format!("rejected: colour ({})", counts[2])),
            ] {
                let (tw, _) = root
                    .estimate_text_size(&s, &TextStyle::from(key.clone()))
                    .unwrap_or((200, 0));
                if x > 10 && x + 20 + tw as i32 > w as i32 {
                    x = 10;
                    y += 24;
                }
                let _ = root.draw(&Rectangle::new(
                    [(x, y + 2), (x + 14, y + 16)],
                    col.filled(),
                ));
                let _ = root.draw(&Text::new(s.clone(), (x + 20, y), key.color(&BLACK)));
                x += 20 + tw as i32 + 24;
            }
            let _ = root.draw(&Text::new(
                title.to_string(),
                (10, y + 26),
                key.color(&RGBColor(60, 60, 60)),
            ));
        }
        // Drawing into a buffer: presenting it cannot fail.
        let _ = root.present();
    }
    Frame::from_rgb(w as u32, h as u32, rgb)?.to_png()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::Detector;

    fn disc(rgb: &mut [u8], w: usize, cx: f64, cy: f64, r: f64, c: [u8; 3]) {
        let h = rgb.len() / 3 / w;
        for y in 0..h {
            for x in 0..w {
                if (x as f64 - cx).hypot(y as f64 - cy) <= r {
                    rgb[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&c);
                }
            }
        }
    }

    /// How much of the marker's colour the cut quadrant keeps.
    const PALE: f64 = 0.2;

    #[test]
    fn explain_agrees_with_detect() {
        let (w, h) = (160usize, 120usize);
        let mut rgb = vec![90u8; 3 * w * h];
        let pink = [230, 60, 220];
        disc(&mut rgb, w, 30.0, 30.0, 6.0, pink);
        disc(&mut rgb, w, 80.0, 60.0, 1.2, pink);
        disc(&mut rgb, w, 120.0, 30.0, 6.0, [40, 200, 60]);
        disc(&mut rgb, w, 2.0, 90.0, 5.0, pink);
        for x in 40..90 {
            for y in 95..99 {
                rgb[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&pink);
            }
        }
        // A marker whose left half the threshold lost (a pale blend of its colour
        // and the floor's, as a compressed frame's chroma leaves it): not round as
        // thresholded, round on its chroma coverage, so kept by both.
        let (cx, cy) = (60.0, 30.0);
        disc(&mut rgb, w, cx, cy, 3.6, pink);
        for y in 26..35usize {
            for x in 56..65usize {
                let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                if dx.hypot(dy) <= 3.6 && dx < -0.5 {
                    let blend = |p: u8| (90.0 + PALE * (f64::from(p) - 90.0)).round() as u8;
                    let c = [blend(pink[0]), blend(pink[1]), blend(pink[2])];
                    rgb[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&c);
                }
            }
        }
        let frame = Frame::from_rgb(w as u32, h as u32, rgb).unwrap();
        let cfg = DetectorConfig::default();
        let cands = explain(&frame, &cfg);
        let cut = cands
            .iter()
            .find(|c| (c.u_px - cx).abs() < 3.0 && (c.v_px - cy).abs() < 3.0)
            .expect("the cut marker is a candidate");
        assert!(cut.verdict.kept(), "{cut:?}");
        // As thresholded (what a binary centroid's detector judges), it is not round.
        let binary = DetectorConfig {
            centroid: CentroidMode::Binary,
            ..cfg
        };
        let as_thresholded = explain(&frame, &binary);
        let raw = as_thresholded
            .iter()
            .find(|c| c.bbox_px == cut.bbox_px)
            .unwrap();
        assert_eq!(raw.verdict, Verdict::NotRound, "{raw:?}");
        let mut d = Detector::new(binary);
        assert!(d.detect(&frame).iter().all(|b| b.bbox_px != cut.bbox_px));
        let mut d = Detector::new(cfg);
        let blobs = d.detect(&frame).to_vec();
        let kept: Vec<_> = cands.iter().filter(|c| c.verdict.kept()).collect();
        assert_eq!(kept.len(), blobs.len(), "{cands:#?}");
        for (k, b) in blobs.iter().enumerate() {
            assert!(kept
                .iter()
                .any(|c| c.bbox_px == b.bbox_px && c.area_px == b.area_px && c.marker == Some(k)));
        }
        let verdicts: Vec<_> = cands.iter().map(|c| c.verdict).collect();
        for v in [
            Verdict::Kept,
            Verdict::TooSmall,
            Verdict::WrongColour,
            Verdict::KeptTouchesBorder,
            Verdict::NotRound,
        ] {
            assert!(verdicts.contains(&v), "{v:?} in {cands:#?}");
        }
        let png = explain_png(&frame, &cands, "test").unwrap();
        assert!(png.len() > 100);
    }
}
