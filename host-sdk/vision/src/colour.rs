//! Measuring markers' colours: the hue, saturation and value of a marker as the camera sees it
//! (in OpenCV's 8-bit HSV, the detector's units), finding saturated round blobs in a frame
//! without knowing their colour, and the detector thresholds that accept a set of measured
//! markers with a margin (what `adis colour` prints, so a lab tunes for its light).
//!
//! Hue is an angle: its centre is the circular mean and its spread the distances to it, so a
//! red marker whose pixels straddle 0°/360° measures as about 0°, not 180°.

use super::detect::{circularity, rgb_to_hsv_cv, ColorModel, HsvRange};
use super::frame::Frame;

/// A measured colour: hue in degrees (0..360), saturation and value in OpenCV's 0..=255.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MeasuredHsv {
    /// Circular median hue of the pixels, degrees.
    pub hue_deg: f64,
    /// Median saturation, 0..=255.
    pub sat: u8,
    /// Median value (brightness), 0..=255.
    pub val: u8,
    /// Largest distance of a pixel's hue from `hue_deg` among the central 90 % of the pixels,
    /// degrees.
    pub hue_spread_deg: f64,
    /// 5th percentile of the saturation.
    pub sat_p5: u8,
    /// 5th percentile of the value.
    pub val_p5: u8,
    /// Pixels measured.
    pub pixels: u32,
}

/// `deg` in [0, 360).
fn wrap360(deg: f64) -> f64 {
    let d = deg.rem_euclid(360.0);
    if d >= 360.0 {
        0.0
    } else {
        d
    }
}

/// Signed difference `a - b` of two angles in degrees, in (-180, 180].
pub fn hue_diff_deg(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    if d > 180.0 {
        d - 360.0
    } else {
        d
    }
}

fn percentile_u8(sorted: &[u8], p: f64) -> u8 {
    if sorted.is_empty() {
        return 0;
    }
    let k = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

/// Measures OpenCV-HSV triples (hue in 2° units). `None` without pixels.
pub fn measure_hsv(hsv: &[(u8, u8, u8)]) -> Option<MeasuredHsv> {
    if hsv.is_empty() {
        return None;
    }
    // Circular mean, then the median of the wrapped offsets from it.
    let (mut sx, mut sy) = (0.0f64, 0.0f64);
    for &(h, _, _) in hsv {
        let a = (f64::from(h) * 2.0).to_radians();
        sx += a.cos();
        sy += a.sin();
    }
    let mean = wrap360(sy.atan2(sx).to_degrees());
    let mut offs: Vec<f64> = hsv
        .iter()
        .map(|&(h, _, _)| hue_diff_deg(f64::from(h) * 2.0, mean))
        .collect();
    offs.sort_by(f64::total_cmp);
    let med = offs[offs.len() / 2];
    let centre = wrap360(mean + med);
    let mut dist: Vec<f64> = hsv
        .iter()
        .map(|&(h, _, _)| hue_diff_deg(f64::from(h) * 2.0, centre).abs())
        .collect();
    dist.sort_by(f64::total_cmp);
    let spread = dist[((dist.len() - 1) as f64 * 0.9).round() as usize];
    let mut s: Vec<u8> = hsv.iter().map(|p| p.1).collect();
    let mut v: Vec<u8> = hsv.iter().map(|p| p.2).collect();
    s.sort_unstable();
    v.sort_unstable();
    Some(MeasuredHsv {
        hue_deg: centre,
        sat: percentile_u8(&s, 0.5),
        val: percentile_u8(&v, 0.5),
        hue_spread_deg: spread,
        sat_p5: percentile_u8(&s, 0.05),
        val_p5: percentile_u8(&v, 0.05),
        pixels: hsv.len().min(u32::MAX as usize) as u32,
    })
}

/// The HSV of the pixels `pixels` (indices into the frame, row-major), measured on their interior
/// (pixels whose 8 neighbours are all in the set: the edge mixes marker and floor), or on all of
/// them when the set has no interior.
pub fn measure_pixels(frame: &Frame, pixels: &[u32]) -> Option<MeasuredHsv> {
    let w = frame.width_px() as usize;
    let h = frame.height_px() as usize;
    if pixels.is_empty() || w == 0 || h == 0 {
        return None;
    }
    let mut set: Vec<u32> = pixels.to_vec();
    set.sort_unstable();
    let has = |x: i64, y: i64| {
        x >= 0
            && y >= 0
            && (x as usize) < w
            && (y as usize) < h
            && set
                .binary_search(&((y as usize * w + x as usize) as u32))
                .is_ok()
    };
    let rgb = frame.rgb();
    let hsv_of = |p: u32| {
        let i = 3 * p as usize;
        rgb_to_hsv_cv(rgb[i], rgb[i + 1], rgb[i + 2])
    };
    let interior: Vec<(u8, u8, u8)> = set
        .iter()
        .filter(|&&p| {
            let (x, y) = ((p as usize % w) as i64, (p as usize / w) as i64);
            (-1..=1).all(|dy| (-1..=1).all(|dx| has(x + dx, y + dy)))
        })
        .map(|&p| hsv_of(p))
        .collect();
    if interior.is_empty() {
        measure_hsv(&set.iter().map(|&p| hsv_of(p)).collect::<Vec<_>>())
    } else {
        measure_hsv(&interior)
    }
}

/// The measured colour of a detected marker: the pixels of its bounding box that pass
/// `color`, measured on their interior (see [`measure_pixels`]).
pub fn blob_hsv(frame: &Frame, bbox_px: [u32; 4], color: &ColorModel) -> Option<MeasuredHsv> {
    let w = frame.width_px();
    let h = frame.height_px();
    let [x0, y0, x1, y1] = bbox_px;
    if x0 > x1 || y0 > y1 || x1 >= w || y1 >= h {
        return None;
    }
    let rgb = frame.rgb();
    let mut pixels = Vec::new();
    for y in y0..=y1 {
        for x in x0..=x1 {
            let p = y * w + x;
            let i = 3 * p as usize;
            if color.contains(rgb[i], rgb[i + 1], rgb[i + 2]) {
                pixels.push(p);
            }
        }
    }
    measure_pixels(frame, &pixels)
}

/// An 8-connected component of a mask.
#[derive(Debug, Clone, PartialEq)]
pub struct Component {
    /// Its pixels (row-major indices), in fill order.
    pub pixels: Vec<u32>,
    /// Bounding box, inclusive: x0, y0, x1, y1, px.
    pub bbox_px: [u32; 4],
    /// Mean of the pixels' centres, px.
    pub centre_px: [f64; 2],
    /// The detector's circularity of the pixel set (1 for a filled disc).
    pub circularity: f64,
}

impl Component {
    /// Pixels.
    pub fn area_px(&self) -> u32 {
        self.pixels.len().min(u32::MAX as usize) as u32
    }

    /// Whether it touches the image border.
    pub fn touches_border(&self, width_px: u32, height_px: u32) -> bool {
        let [x0, y0, x1, y1] = self.bbox_px;
        x0 == 0 || y0 == 0 || x1 + 1 >= width_px || y1 + 1 >= height_px
    }
}

/// Most components [`components`] returns (a bound on the work and the output for a frame full
/// of noise).
pub const MAX_COMPONENTS: usize = 4096;

/// The 8-connected components of `mask` (row-major, `width_px` wide) of at least `min_area_px`
/// pixels, in raster order of their first pixel, at most [`MAX_COMPONENTS`].
pub fn components(mask: &[bool], width_px: u32, min_area_px: u32) -> Vec<Component> {
    let w = width_px as usize;
    if w == 0 {
        return Vec::new();
    }
    let h = mask.len() / w;
    let mut seen = vec![false; w * h];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for seed in 0..w * h {
        if !mask[seed] || seen[seed] {
            continue;
        }
        seen[seed] = true;
        stack.clear();
        stack.push(seed);
        let mut pixels = Vec::new();
        let (mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0);
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        while let Some(p) = stack.pop() {
            let (x, y) = (p % w, p / w);
            pixels.push(p as u32);
            let (xf, yf) = (x as f64, y as f64);
            sx += xf;
            sy += yf;
            sxx += xf * xf;
            syy += yf * yf;
            sxy += xf * yf;
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
            for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    let q = ny * w + nx;
                    if mask[q] && !seen[q] {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
        }
        if (pixels.len() as u64) < u64::from(min_area_px) {
            continue;
        }
        let n = pixels.len() as f64;
        let (mx, my) = (sx / n, sy / n);
        let circ = circularity(n, sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my);
        out.push(Component {
            pixels,
            bbox_px: [x0 as u32, y0 as u32, x1 as u32, y1 as u32],
            centre_px: [mx, my],
            circularity: circ,
        });
        if out.len() >= MAX_COMPONENTS {
            break;
        }
    }
    out
}

/// The loose test of "a coloured thing" that [`saturated_blobs`] and the detector's explanation
/// use to find candidates whatever their hue: saturation and value at least these (0..=255).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Saturated {
    /// Least saturation.
    pub sat_min: u8,
    /// Least value.
    pub val_min: u8,
}

impl Default for Saturated {
    fn default() -> Self {
        Saturated {
            sat_min: 50,
            val_min: 40,
        }
    }
}

impl Saturated {
    /// The mask of a frame.
    pub fn mask(&self, frame: &Frame) -> Vec<bool> {
        frame
            .rgb()
            .chunks_exact(3)
            .map(|p| {
                let (_, s, v) = rgb_to_hsv_cv(p[0], p[1], p[2]);
                s >= self.sat_min && v >= self.val_min
            })
            .collect()
    }
}

/// A saturated blob found in a frame, with its colour.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ColourBlob {
    /// Centre (mean of the pixels), px.
    pub u_px: f64,
    /// Centre, px.
    pub v_px: f64,
    /// Pixels of the saturated component.
    pub area_px: u32,
    /// Circularity of the component.
    pub circularity: f64,
    /// Its measured colour.
    pub hsv: MeasuredHsv,
    /// Whether it touches the image border.
    pub touches_border: bool,
}

/// The saturated (see [`Saturated`]) components of `frame` of at least `min_area_px`, with
/// their measured colours.
pub fn saturated_blobs(frame: &Frame, loose: Saturated, min_area_px: u32) -> Vec<ColourBlob> {
    let mask = loose.mask(frame);
    components(&mask, frame.width_px(), min_area_px.max(1))
        .into_iter()
        .filter_map(|c| {
            let hsv = measure_pixels(frame, &c.pixels)?;
            Some(ColourBlob {
                u_px: c.centre_px[0],
                v_px: c.centre_px[1],
                area_px: c.area_px(),
                circularity: c.circularity,
                touches_border: c.touches_border(frame.width_px(), frame.height_px()),
                hsv,
            })
        })
        .collect()
}

/// Detector thresholds that accept every measured marker.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Thresholds {
    /// Hue centre, degrees.
    pub hue_deg: f64,
    /// Accepted hue either side, degrees.
    pub hue_width_deg: f64,
    /// Least saturation.
    pub sat_min: u8,
    /// Least value.
    pub val_min: u8,
}

impl Thresholds {
    /// The detector's colour test.
    pub fn hsv_range(&self) -> HsvRange {
        HsvRange::around_hue_deg(self.hue_deg, self.hue_width_deg, self.sat_min, self.val_min)
    }
}

/// Thresholds for markers of the colours `markers`: the hue centre is their circular mean, the
/// width reaches the farthest marker's spread plus 10° (at least 14°, at most 60°), saturation
/// and value go down to 70 % of the lowest 5th percentile (a margin for the edge pixels, which
/// mix with the floor, and for light that varies over the room), but saturation not below
/// `floor_sat_max + 15`: the floor's own saturation (`0` when unknown) must stay out.
/// `None` without markers.
pub fn suggest_thresholds(markers: &[MeasuredHsv], floor_sat_max: u8) -> Option<Thresholds> {
    if markers.is_empty() {
        return None;
    }
    let (mut sx, mut sy) = (0.0f64, 0.0f64);
    for m in markers {
        let a = m.hue_deg.to_radians();
        sx += a.cos();
        sy += a.sin();
    }
    let centre = wrap360(sy.atan2(sx).to_degrees());
    let width = markers
        .iter()
        .map(|m| hue_diff_deg(m.hue_deg, centre).abs() + m.hue_spread_deg)
        .fold(0.0, f64::max)
        + 10.0;
    let sat_low = markers.iter().map(|m| m.sat_p5).min().unwrap_or(0);
    let val_low = markers.iter().map(|m| m.val_p5).min().unwrap_or(0);
    let sat_min = ((f64::from(sat_low) * 0.7).round() as u8).max(floor_sat_max.saturating_add(15));
    let val_min = (f64::from(val_low) * 0.7).round() as u8;
    Some(Thresholds {
        hue_deg: wrap360((centre * 10.0).round() / 10.0),
        hue_width_deg: width.clamp(14.0, 60.0).round(),
        sat_min: sat_min.min(sat_low),
        val_min,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn red_straddling_zero_measures_near_zero() {
        let px = [
            (178u8, 200u8, 200u8),
            (1, 200, 200),
            (179, 210, 190),
            (2, 190, 210),
        ];
        let m = measure_hsv(&px).unwrap();
        assert!(hue_diff_deg(m.hue_deg, 0.0).abs() < 3.0, "{m:?}");
        assert!(m.hue_spread_deg <= 6.0, "{m:?}");
    }

    #[test]
    fn thresholds_accept_the_markers_they_came_from() {
        let a = measure_hsv(&[(150, 120, 200); 9]).unwrap();
        let b = measure_hsv(&[(155, 80, 90); 9]).unwrap();
        let t = suggest_thresholds(&[a, b], 30).unwrap();
        let r = t.hsv_range();
        assert!(
            r.contains_hsv(150, 120, 200) && r.contains_hsv(155, 80, 90),
            "{t:?}"
        );
        assert!(
            !r.contains_hsv(150, 30, 200),
            "the floor's saturation is out: {t:?}"
        );
        assert!(!r.contains_hsv(60, 200, 200), "green is out: {t:?}");
    }

    proptest! {
        #[test]
        fn measuring_never_panics_and_stays_in_range(px in proptest::collection::vec((0u8..180, any::<u8>(), any::<u8>()), 0..200)) {
            if let Some(m) = measure_hsv(&px) {
                prop_assert!((0.0..360.0).contains(&m.hue_deg));
                prop_assert!((0.0..=180.0).contains(&m.hue_spread_deg));
                prop_assert!(m.sat_p5 <= m.sat && m.val_p5 <= m.val);
                let t = suggest_thresholds(&[m], 0).unwrap();
                prop_assert!(t.hue_width_deg >= 14.0 && t.hue_width_deg <= 60.0);
            } else {
                prop_assert!(px.is_empty());
            }
        }

        #[test]
        fn components_partition_the_mask(bits in proptest::collection::vec(any::<bool>(), 0..400), w in 1u32..30) {
            let comps = components(&bits, w, 1);
            let total: usize = comps.iter().map(|c| c.pixels.len()).sum();
            let h = bits.len() / w as usize;
            let set = bits[..h * w as usize].iter().filter(|b| **b).count();
            prop_assert_eq!(total, set);
        }
    }
}
