//! Marker detection by colour segmentation: threshold (HSV exactly as OpenCV's 8-bit
//! `cvtColor(RGB2HSV)` + `inRange`, or a plain RGB box), 8-connected components, area and
//! circularity filters, subpixel centroids.
//!
//! # Why it is fast
//! * **One read of the frame, on a grid.** Pixels are classified on a coarse grid of step
//!   `scan_stride_px` (derived from the smallest accepted marker: every disc of at least
//!   `min_area_px` contains a grid point), and a component is flood-filled at full resolution only
//!   from a grid hit. With stride 1 every pixel is classified, which is what OpenCV does.
//! * **A colour lookup table.** RGB is quantized to 5 bits per channel (32 768 cells, 32 KiB,
//!   L1/L2 resident). A cell is `OUT` when none of its 512 colours passes the threshold, `IN` when
//!   all do, `MIXED` otherwise; only `MIXED` cells run the exact per-pixel test, so the mask is
//!   *exactly* the one the exact test gives (bit-identical to OpenCV's `inRange` on its HSV).
//!   Cells are classified lazily the first time a frame contains them, so a detector costs
//!   nothing to build and a steady scene runs on table hits only.
//! * **No allocation per pixel or per frame** once the scratch buffers (visited bitmap, fill
//!   stack, pixel list) have grown to the scene.
//!
//! # Chroma-subsampled frames
//! Webcams send colour at a lower resolution than brightness: YUYV has one chroma sample per
//! pixel pair (4:2:2), MJPEG usually one per 2x2 block (4:2:0), quantized more coarsely than
//! luma. Decoded to full-resolution RGB, that chroma is interpolated across the marker's edge
//! and carries the 8x8 blocks' quantization error. Two things answer it:
//! * **The coverage centroid weighs chroma, not a threshold's edge**: each pixel of a disc of
//!   the marker's radius plus one pixel is weighted by its BT.601 (Cb, Cr) projected from the
//!   local floor's (a ring outside) to the marker interior's, and the disc is re-centred on the
//!   estimate; a ragged threshold no longer tilts the weighting.
//! * **A 4:2:0 JPEG's coding is modelled**: for a frame decoded from a 4:2:0 JPEG whose chroma
//!   quantization tables are known ([`Frame::jpeg_chroma_quant`]), each coverage centroid is
//!   corrected for the pull the file's own chroma coding gives it (a disc of the marker coded as
//!   the encoder coded it: see `jpeg_model`); the mean floor error drops from 1.05 to 0.92 mm
//!   over 750 markers, and the threshold's lost part of a marker no longer drops it (a
//!   component under the least circularity is measured again on its chroma coverage).
//! * **A 4:2:0 frame's centres are refined on luma**: for a frame decoded from 4:2:0 chroma
//!   ([`Frame::chroma_subsampling`] `(2, 2)`: MJPEG), [`Detector::detect`] blends the coverage
//!   centroid with the centre of the marker's luma edge (full resolution, finely quantized),
//!   weighed by the marker's luma contrast c as `c² / (c² + 15²)` (a marker 15 levels brighter
//!   or darker than the floor gets the mean of both). On the OpenCV-rendered webcam frames the
//!   mean floor error drops from 1.29 to 1.02 mm (docs/vision.md, "Webcam formats"). Other
//!   frames (PNG, YUYV, whose chroma keeps a marker's centroid) are left as they were.
//! * **Segmentation on the chroma grid** ([`Detector::detect_on_chroma_grid`]): a frame that
//!   carries its [`ChromaGrid`](super::frame::ChromaGrid) (what [`super::frame::yuyv_to_frame`]
//!   and [`super::frame::mjpeg_to_frame_with_chroma_grid`] return) can be thresholded and filled per chroma
//!   sample (the colour the camera measured for its block), areas and circularities given back
//!   in pixels, centroids weighed at full resolution. On the OpenCV-rendered webcam frames of
//!   tests/it/vision_webcam.rs it finds no more and locates no better than the full-resolution
//!   threshold (a 6 px marker is 3 samples wide on a 4:2:0 grid, where its circularity is
//!   coarse: one of 150 falls under 0.6), so [`Detector::detect`] keeps thresholding pixels.

use super::frame::Frame;
use super::jpeg_model::JpegChromaModel;

/// Exact HSV thresholds in OpenCV's 8-bit units: hue in 2° steps (0..=179, so 300° is 150),
/// saturation and value 0..=255. `hue_min_cv > hue_max_cv` wraps through red (e.g. 170..=10).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HsvRange {
    /// Lowest hue, 2° units.
    pub hue_min_cv: u8,
    /// Highest hue, 2° units.
    pub hue_max_cv: u8,
    /// Lowest saturation.
    pub sat_min: u8,
    /// Highest saturation.
    pub sat_max: u8,
    /// Lowest value.
    pub val_min: u8,
    /// Highest value.
    pub val_max: u8,
}

impl HsvRange {
    /// Hue `centre_deg` ± `half_width_deg`, saturation >= `sat_min`, value >= `val_min`.
    pub fn around_hue_deg(centre_deg: f64, half_width_deg: f64, sat_min: u8, val_min: u8) -> Self {
        let to_cv = |deg: f64| ((deg.rem_euclid(360.0) / 2.0).round() as i64).rem_euclid(180) as u8;
        HsvRange {
            hue_min_cv: to_cv(centre_deg - half_width_deg),
            hue_max_cv: to_cv(centre_deg + half_width_deg),
            sat_min,
            sat_max: 255,
            val_min,
            val_max: 255,
        }
    }

    /// The paper's markers: pink, hue about 300°.
    pub fn pink() -> Self {
        HsvRange::around_hue_deg(300.0, 24.0, 90, 70)
    }

    /// Whether an OpenCV-HSV triple is inside.
    pub fn contains_hsv(&self, h: u8, s: u8, v: u8) -> bool {
        let hue_ok = if self.hue_min_cv <= self.hue_max_cv {
            (self.hue_min_cv..=self.hue_max_cv).contains(&h)
        } else {
            h >= self.hue_min_cv || h <= self.hue_max_cv
        };
        hue_ok
            && (self.sat_min..=self.sat_max).contains(&s)
            && (self.val_min..=self.val_max).contains(&v)
    }
}

/// The fast RGB rule of the paper's weak-machine mode: each channel in a range, and the
/// chroma (max - min channel) at least `chroma_min`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RgbBox {
    /// Red range.
    pub r: (u8, u8),
    /// Green range.
    pub g: (u8, u8),
    /// Blue range.
    pub b: (u8, u8),
    /// Least max - min channel.
    pub chroma_min: u8,
}

impl RgbBox {
    /// Pink: strong red and blue, weak green.
    pub fn pink() -> Self {
        RgbBox {
            r: (110, 255),
            g: (0, 170),
            b: (90, 255),
            chroma_min: 60,
        }
    }

    fn contains(&self, r: u8, g: u8, b: u8) -> bool {
        let mx = r.max(g).max(b);
        let mn = r.min(g).min(b);
        (self.r.0..=self.r.1).contains(&r)
            && (self.g.0..=self.g.1).contains(&g)
            && (self.b.0..=self.b.1).contains(&b)
            && mx - mn >= self.chroma_min
    }
}

/// Which colour test segments the frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ColorModel {
    /// HSV thresholds (OpenCV semantics).
    Hsv(HsvRange),
    /// RGB box (the paper's fast mode).
    Rgb(RgbBox),
}

impl ColorModel {
    /// The exact per-pixel test.
    #[inline]
    pub fn contains(&self, r: u8, g: u8, b: u8) -> bool {
        match self {
            ColorModel::Hsv(range) => {
                let (h, s, v) = rgb_to_hsv_cv(r, g, b);
                range.contains_hsv(h, s, v)
            }
            ColorModel::Rgb(rule) => rule.contains(r, g, b),
        }
    }
}

const HSV_SHIFT: u32 = 12;

const fn div_tables() -> ([i32; 256], [i32; 256]) {
    // OpenCV's sdiv_table and hdiv_table180: saturate_cast<int>((255 << 12) / i) and
    // ((180 << 12) / (6 i)), rounded to nearest (no entry is exactly half-way).
    let mut s = [0i32; 256];
    let mut h = [0i32; 256];
    let mut i = 1;
    while i < 256 {
        let num_s = 255i64 << HSV_SHIFT;
        s[i] = ((2 * num_s + i as i64) / (2 * i as i64)) as i32;
        let num_h = 180i64 << HSV_SHIFT;
        let den_h = 6 * i as i64;
        h[i] = ((2 * num_h + den_h) / (2 * den_h)) as i32;
        i += 1;
    }
    (s, h)
}

const DIV_TABLES: ([i32; 256], [i32; 256]) = div_tables();

/// RGB to HSV exactly as OpenCV's 8-bit `cvtColor(..., COLOR_RGB2HSV)` computes it
/// (H in 0..180, S and V in 0..=255).
#[inline]
pub fn rgb_to_hsv_cv(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let (r, g, b) = (i32::from(r), i32::from(g), i32::from(b));
    let v = r.max(g).max(b);
    let vmin = r.min(g).min(b);
    let diff = v - vmin;
    let round = 1 << (HSV_SHIFT - 1);
    let s = (diff * DIV_TABLES.0[v as usize] + round) >> HSV_SHIFT;
    let h0 = if v == r {
        g - b
    } else if v == g {
        b - r + 2 * diff
    } else {
        r - g + 4 * diff
    };
    let mut h = (h0 * DIV_TABLES.1[diff as usize] + round) >> HSV_SHIFT;
    if h < 0 {
        h += 180;
    }
    (h as u8, s as u8, v as u8)
}

/// How a marker's centre is estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CentroidMode {
    /// Mean of the thresholded pixels' centres (what OpenCV's moments of the mask give).
    Binary,
    /// Coverage-weighted: each pixel of the component and of the ring around it is weighted by
    /// how much of it the marker covers, estimated from its chroma between the background's and
    /// the marker interior's. Removes the threshold's quantization of the edge.
    Coverage,
    /// Centroid of the polygon through the centres of the component's outer boundary pixels,
    /// traced as OpenCV's `findContours` (Suzuki-Abe border following, 8-connected,
    /// `RETR_EXTERNAL`, `CHAIN_APPROX_NONE`) and integrated as its `moments` of a contour
    /// (Green's theorem): the centroid the classic OpenCV pipeline reports. A 1-pixel-wide
    /// component has a polygon of zero area and falls back to [`CentroidMode::Binary`].
    Contour,
}

/// Detector settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorConfig {
    /// Colour test.
    pub color: ColorModel,
    /// Smallest accepted component, px.
    pub min_area_px: u32,
    /// Largest accepted component, px.
    pub max_area_px: u32,
    /// Least circularity (1 for a filled disc; see [`Blob::circularity`]).
    pub min_circularity: f64,
    /// Centroid estimator.
    pub centroid: CentroidMode,
    /// Grid step of the first scan, px; 0 derives it from `min_area_px`.
    pub scan_stride_px: u32,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        DetectorConfig {
            color: ColorModel::Hsv(HsvRange::pink()),
            min_area_px: 12,
            max_area_px: 200_000,
            min_circularity: 0.6,
            centroid: CentroidMode::Coverage,
            scan_stride_px: 0,
        }
    }
}

impl DetectorConfig {
    /// The scan stride in use: the largest step such that a disc of `min_area_px` always
    /// contains a grid point (side s fits in the disc when s * sqrt(2) <= diameter), with a 10 %
    /// margin for ragged edges.
    pub fn effective_stride_px(&self) -> u32 {
        if self.scan_stride_px > 0 {
            return self.scan_stride_px;
        }
        let d = (4.0 * f64::from(self.min_area_px) / std::f64::consts::PI).sqrt();
        ((0.9 * d / std::f64::consts::SQRT_2).floor() as u32).clamp(1, 64)
    }
}

/// One detected marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Centroid, u, px (origin at the centre of the top-left pixel).
    pub u_px: f64,
    /// Centroid, v, px.
    pub v_px: f64,
    /// Thresholded pixels.
    pub area_px: u32,
    /// `sqrt(λmin/λmax) * min(c, 1/c)` with `c = area / (4π sqrt(det Σ))`, Σ the pixels'
    /// covariance: 1 for a filled disc, lower for ellipses, rings and ragged shapes.
    pub circularity: f64,
    /// Bounding box, inclusive: x0, y0, x1, y1, px.
    pub bbox_px: [u32; 4],
}

const OUT: u8 = 0;
const IN: u8 = 1;
const MIXED: u8 = 2;
const UNKNOWN: u8 = 3;

/// A reusable detector (holds the colour table and scratch buffers).
#[derive(Debug, Clone)]
pub struct Detector {
    config: DetectorConfig,
    lut: Box<[u8; 1 << 15]>,
    visited: Vec<u64>,
    candidates: Vec<u32>,
    stack: Vec<u32>,
    blobs: Vec<Blob>,
    /// Pixels per sample across and down of the image being segmented (2 on a chroma grid).
    scale: (usize, usize),
    /// The full-resolution frame's size, px.
    full_size: (usize, usize),
    /// Whether coverage centroids are refined on luma (frames decoded from 4:2:0).
    luma_refine: bool,
    /// The coding model of the JPEG being segmented (4:2:0 frames whose chroma tables are
    /// known), which corrects coverage centroids for what its chroma quantization moved.
    jpeg_chroma: Option<Box<JpegChromaModel>>,
}

#[inline]
fn cell_index(r: u8, g: u8, b: u8) -> usize {
    ((usize::from(r >> 3) << 10) | (usize::from(g >> 3) << 5) | usize::from(b >> 3)) & 0x7FFF
}

impl Detector {
    /// A detector for `config`.
    pub fn new(config: DetectorConfig) -> Detector {
        Detector {
            config,
            lut: Box::new([UNKNOWN; 1 << 15]),
            visited: Vec::new(),
            candidates: Vec::new(),
            stack: Vec::new(),
            blobs: Vec::new(),
            scale: (1, 1),
            full_size: (0, 0),
            luma_refine: false,
            jpeg_chroma: None,
        }
    }

    /// Its settings.
    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// Classifies every colour cell now (otherwise done lazily, as frames show them).
    pub fn warm_all(&mut self) {
        for cell in 0..self.lut.len() {
            if self.lut[cell] == UNKNOWN {
                self.lut[cell] = classify_cell(&self.config.color, cell);
            }
        }
    }

    #[inline]
    fn is_in(&mut self, r: u8, g: u8, b: u8) -> bool {
        let cell = cell_index(r, g, b);
        match self.lut[cell] {
            OUT => false,
            IN => true,
            MIXED => self.config.color.contains(r, g, b),
            _ => {
                let c = classify_cell(&self.config.color, cell);
                self.lut[cell] = c;
                c == IN || (c == MIXED && self.config.color.contains(r, g, b))
            }
        }
    }

    /// Detects the markers in `frame`, thresholding every pixel's colour (for a chroma-subsampled
    /// frame, its decoder's interpolated chroma; see the module's "Chroma-subsampled frames"
    /// for why this stays the default); a 4:2:0 frame's coverage centroids are refined on luma.
    pub fn detect(&mut self, frame: &Frame) -> &[Blob] {
        self.full_size = (frame.width_px() as usize, frame.height_px() as usize);
        self.luma_refine = self.config.centroid == CentroidMode::Coverage
            && frame.chroma_subsampling() == Some((2, 2));
        let tables = frame.jpeg_chroma_quant().filter(|_| self.luma_refine);
        match (tables, &mut self.jpeg_chroma) {
            (None, _) => self.jpeg_chroma = None,
            (Some(t), Some(m)) if m.tables() == t => {}
            (Some(t), _) => self.jpeg_chroma = Some(Box::new(JpegChromaModel::new_420(t))),
        }
        self.detect_scaled(frame, (1, 1), None)
    }

    /// Detects the markers on `frame`'s chroma grid when it has one (thresholded and filled
    /// per chroma sample, centroids weighed at full resolution), as [`Detector::detect`]
    /// otherwise.
    pub fn detect_on_chroma_grid(&mut self, frame: &Frame) -> &[Blob] {
        self.full_size = (frame.width_px() as usize, frame.height_px() as usize);
        self.luma_refine = false;
        self.jpeg_chroma = None;
        match frame.chroma_grid() {
            Some(g) => {
                let scale = (usize::from(g.sub_x_px()), usize::from(g.sub_y_px()));
                self.detect_scaled(g.samples(), scale, Some(frame))
            }
            None => self.detect_scaled(frame, (1, 1), None),
        }
    }

    /// Segments `frame` (a chroma grid of `scale` pixels a sample, or the full frame); `full`:
    /// the full-resolution frame a grid's coverage centroids are refined on.
    fn detect_scaled(
        &mut self,
        frame: &Frame,
        scale: (usize, usize),
        full: Option<&Frame>,
    ) -> &[Blob] {
        self.scale = scale;
        self.blobs.clear();
        let w = frame.width_px() as usize;
        let h = frame.height_px() as usize;
        let words = (w * h).div_ceil(64);
        self.visited.clear();
        self.visited.resize(words, 0);
        let rgb = frame.rgb();
        let s = (self.config.effective_stride_px() as usize / scale.0.max(scale.1)).max(1);
        let mut y = 0;
        while y < h {
            let row = &rgb[3 * y * w..3 * (y + 1) * w];
            // Hot loop: one table load per grid pixel, no bounds checks (the cell index is
            // 15 bits), nearly always OUT. Hits are handled after the row.
            self.candidates.clear();
            let lut: &[u8; 1 << 15] = &self.lut;
            let step = 3 * s;
            let mut chunks = row.chunks_exact(step);
            for (k, px) in chunks.by_ref().enumerate() {
                if lut[cell_index(px[0], px[1], px[2])] != OUT {
                    self.candidates.push((k * s) as u32);
                }
            }
            let rest = chunks.remainder();
            if rest.len() >= 3 && lut[cell_index(rest[0], rest[1], rest[2])] != OUT {
                self.candidates.push(((row.len() - rest.len()) / 3) as u32);
            }
            for c in 0..self.candidates.len() {
                let x = self.candidates[c] as usize;
                let p = y * w + x;
                let i = 3 * x;
                if self.visited[p >> 6] & (1 << (p & 63)) == 0
                    && self.is_in(row[i], row[i + 1], row[i + 2])
                {
                    self.fill(rgb, w, h, p, full);
                }
            }
            y += s;
        }
        &self.blobs
    }

    /// Flood-fills the 8-connected component containing pixel `seed` and records it if it
    /// passes the filters.
    fn fill(&mut self, rgb: &[u8], w: usize, h: usize, seed: usize, full: Option<&Frame>) {
        self.stack.clear();
        self.visited[seed >> 6] |= 1 << (seed & 63);
        self.stack.push(seed as u32);
        let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) =
            (0u64, 0u64, 0u64, 0u64, 0u64, 0u64);
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0usize, 0usize);
        // The component's first pixel in raster order: the start of its outer border.
        let mut first = usize::MAX;
        while let Some(p) = self.stack.pop() {
            let p = p as usize;
            let (x, y) = (p % w, p / w);
            n += 1;
            first = first.min(p);
            let (xu, yu) = (x as u64, y as u64);
            sx += xu;
            sy += yu;
            sxx += xu * xu;
            syy += yu * yu;
            sxy += xu * yu;
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
            let ya = y.saturating_sub(1);
            let yb = (y + 1).min(h - 1);
            let xa = x.saturating_sub(1);
            let xb = (x + 1).min(w - 1);
            for ny in ya..=yb {
                for nx in xa..=xb {
                    let q = ny * w + nx;
                    if self.visited[q >> 6] & (1 << (q & 63)) != 0 {
                        continue;
                    }
                    let i = 3 * q;
                    if self.is_in(rgb[i], rgb[i + 1], rgb[i + 2]) {
                        self.visited[q >> 6] |= 1 << (q & 63);
                        self.stack.push(q as u32);
                    }
                }
            }
        }
        let c = &self.config;
        // On a chroma grid each sample stands for a block of kx x ky pixels.
        let (kx, ky) = self.scale;
        let (kxf, kyf) = (kx as f64, ky as f64);
        let area_px = n * (kx * ky) as u64;
        if area_px < u64::from(c.min_area_px) || area_px > u64::from(c.max_area_px) {
            return;
        }
        let nf = n as f64;
        let mx = sx as f64 / nf;
        let my = sy as f64 / nf;
        // The blocks' covariance in pixels: the sample centres' scaled, plus each block's own
        // spread ((k^2 - 1) / 12 beyond a pixel's).
        let cxx = (sxx as f64 / nf - mx * mx) * kxf * kxf + (kxf * kxf - 1.0) / 12.0;
        let cyy = (syy as f64 / nf - my * my) * kyf * kyf + (kyf * kyf - 1.0) / 12.0;
        let cxy = (sxy as f64 / nf - mx * my) * kxf * kyf;
        let mut circularity = circularity(area_px as f64, cxx, cyy, cxy);
        if circularity < c.min_circularity
            && (kx, ky) == (1, 1)
            && c.centroid == CentroidMode::Coverage
        {
            // A compressed frame's chroma can lose part of a small marker to the threshold
            // (its colour is averaged with the floor's over 2x2 pixels, then quantized): the
            // shape is measured again on the chroma coverage the centroid weighs.
            let bbox = [x0, y0, x1, y1];
            if let Some(chroma) = chroma_circularity(rgb, w, h, area_px as f64, (mx, my), bbox) {
                circularity = circularity.max(chroma);
            }
        }
        if circularity < c.min_circularity {
            return;
        }
        // Sample (i, j) is the block of pixels kx i .. kx i + kx - 1: its centre is at
        // kx i + (kx - 1) / 2.
        let grid_to_px =
            |(u, v): (f64, f64)| (u * kxf + (kxf - 1.0) / 2.0, v * kyf + (kyf - 1.0) / 2.0);
        let (u_px, v_px) = match (c.centroid, full) {
            // Thresholded on the grid (or the frame), weighed at full resolution.
            (CentroidMode::Coverage, Some(full)) => {
                let start = grid_to_px((mx, my));
                let (fw, fh) = (full.width_px() as usize, full.height_px() as usize);
                coverage_centroid_rgb(full.rgb(), fw, fh, area_px as f64, start)
                    .map_or(start, |c| c.centre)
            }
            (CentroidMode::Coverage, None) => {
                match coverage_centroid_rgb(rgb, w, h, area_px as f64, (mx, my)) {
                    None => (mx, my),
                    Some(cov) => {
                        let centre = match &mut self.jpeg_chroma {
                            Some(model) => model.corrected(area_px as f64, &cov),
                            None => cov.centre,
                        };
                        if self.luma_refine {
                            luma_edge_blend(rgb, w, h, area_px as f64, centre)
                        } else {
                            centre
                        }
                    }
                }
            }
            (CentroidMode::Binary, _) => grid_to_px((mx, my)),
            (CentroidMode::Contour, _) => {
                grid_to_px(self.contour_centroid(rgb, w, h, first).unwrap_or((mx, my)))
            }
        };
        let (fw, fh) = (
            self.full_size.0.max(1) as u32 - 1,
            self.full_size.1.max(1) as u32 - 1,
        );
        let to_px = |i: usize, k: usize, last: u32| ((i * k) as u32).min(last);
        // A coverage centroid of a shape far from a disc (a line, an L) can leave its blob: it
        // is kept inside the blob's pixels' box.
        let (bx0, bx1) = (to_px(x0, kx, fw), to_px(x1 * kx + kx - 1, 1, fw));
        let (by0, by1) = (to_px(y0, ky, fh), to_px(y1 * ky + ky - 1, 1, fh));
        let u_px = u_px.clamp(f64::from(bx0), f64::from(bx1));
        let v_px = v_px.clamp(f64::from(by0), f64::from(by1));
        self.blobs.push(Blob {
            u_px,
            v_px,
            area_px: area_px.min(u64::from(u32::MAX)) as u32,
            circularity,
            bbox_px: [
                to_px(x0, kx, fw),
                to_px(y0, ky, fh),
                to_px(x1 * kx + kx - 1, 1, fw),
                to_px(y1 * ky + ky - 1, 1, fh),
            ],
        });
    }

    /// Whether pixel (x, y) passes the colour test; outside the image is background (as
    /// OpenCV's findContours, which pads the mask with a zero border).
    #[inline]
    fn is_in_at(&mut self, rgb: &[u8], w: usize, h: usize, x: i64, y: i64) -> bool {
        if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
            return false;
        }
        let i = 3 * (y as usize * w + x as usize);
        self.is_in(rgb[i], rgb[i + 1], rgb[i + 2])
    }

    /// Centroid of the outer border polygon of the component whose first pixel in raster
    /// order is `start` (see [`CentroidMode::Contour`]). The border is followed exactly as
    /// OpenCV's `icvFetchContour` does: directions 0..8 are E, NE, N, NW, W, SW, S, SE (image
    /// rows grow downwards); the first neighbour is searched clockwise from W, every next one
    /// counter-clockwise from the direction after the one back to the previous point; the
    /// border is closed when it returns to the start heading for the first neighbour again.
    fn contour_centroid(
        &mut self,
        rgb: &[u8],
        w: usize,
        h: usize,
        start: usize,
    ) -> Option<(f64, f64)> {
        const DIRS: [(i64, i64); 8] = [
            (1, 0),
            (1, -1),
            (0, -1),
            (-1, -1),
            (-1, 0),
            (-1, 1),
            (0, 1),
            (1, 1),
        ];
        if start == usize::MAX {
            return None;
        }
        let p0 = ((start % w) as i64, (start / w) as i64);
        let step = |p: (i64, i64), s: usize| (p.0 + DIRS[s & 7].0, p.1 + DIRS[s & 7].1);
        // First neighbour, clockwise from W (exclusive) back to W.
        let mut s = 4usize;
        let p1 = loop {
            s = (s + 7) & 7;
            let q = step(p0, s);
            if self.is_in_at(rgb, w, h, q.0, q.1) {
                break Some(q);
            }
            if s == 4 {
                break None;
            }
        }?;
        // Green's theorem over the closed polygon p0, p3..., accumulated edge by edge.
        let (mut a00, mut a10, mut a01) = (0.0f64, 0.0f64, 0.0f64);
        let mut edge = |a: (i64, i64), b: (i64, i64)| {
            let (xa, ya, xb, yb) = (a.0 as f64, a.1 as f64, b.0 as f64, b.1 as f64);
            let d = xa * yb - xb * ya;
            a00 += d;
            a10 += d * (xa + xb);
            a01 += d * (ya + yb);
        };
        let mut p3 = p0;
        // A border visits each pixel at most 4 times (once per side): a bound against a
        // tracing bug turning into an endless loop.
        let mut budget = 4 * (w * h) + 8;
        loop {
            let mut found = None;
            for k in 1..=8 {
                let q = step(p3, s + k);
                if self.is_in_at(rgb, w, h, q.0, q.1) {
                    found = Some(((s + k) & 7, q));
                    break;
                }
            }
            let (s4, p4) = found?;
            edge(p3, p4);
            if p4 == p0 && p3 == p1 {
                break;
            }
            budget = budget.checked_sub(1)?;
            p3 = p4;
            s = (s4 + 4) & 7;
        }
        if a00.abs() <= f64::from(f32::EPSILON) {
            return None;
        }
        Some((a10 / (3.0 * a00), a01 / (3.0 * a00)))
    }
}

/// Coverage-weighted centroid of the marker near `start` in packed RGB `rgb` of `w` x `h`
/// ([`coverage_centroid_of`] on the pixels' BT.601 chroma).
fn coverage_centroid_rgb(
    rgb: &[u8],
    w: usize,
    h: usize,
    area_px: f64,
    start: (f64, f64),
) -> Option<Coverage> {
    coverage_centroid_of(
        |x, y| cbcr_at(rgb, w, x, y),
        w,
        h,
        area_px,
        start,
        COVERAGE_PASSES,
    )
}

/// Pixel (x, y)'s chroma in packed RGB `rgb` `w` wide (BT.601 Cb, Cr without offset): linear in
/// RGB, free of brightness, so a pixel that is part marker and part floor lies between their
/// chromas in proportion.
#[inline]
fn cbcr_at(rgb: &[u8], w: usize, x: usize, y: usize) -> (f64, f64) {
    let i = 3 * (y * w + x);
    let (r, g, b) = (
        f64::from(rgb[i]),
        f64::from(rgb[i + 1]),
        f64::from(rgb[i + 2]),
    );
    (
        -0.168_736 * r - 0.331_264 * g + 0.5 * b,
        0.5 * r - 0.418_688 * g - 0.081_312 * b,
    )
}

/// The circularity of the chroma coverage of a component's box (inclusive, x0, y0, x1,
/// y1) grown by two pixels: each pixel weighted by its chroma projected from the floor's
/// to the marker interior's as the coverage centroid `cov` found them, clamped to 0..1, and
/// [`circularity`] of the weights' moments (their sum as the area); 0 unless that sum is within
/// half to twice the component's `area_px` (a ring, whose coverage centroid weighs the floor
/// inside and around it). A marker the threshold lost part of is round here; an elongated or
/// ragged shape of the marker's colour is as elongated or ragged.
fn coverage_circularity(
    rgb: &[u8],
    w: usize,
    h: usize,
    area_px: f64,
    bbox: [usize; 4],
    cov: &Coverage,
) -> f64 {
    let [x0, y0, x1, y1] = bbox;
    let dir = (cov.fg.0 - cov.bg.0, cov.fg.1 - cov.bg.1);
    let span2 = dir.0 * dir.0 + dir.1 * dir.1;
    if span2.is_nan() || span2 <= 1.0 || w == 0 || h == 0 {
        return 0.0;
    }
    let (mut k, mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0);
    for y in y0.saturating_sub(2)..=(y1 + 2).min(h - 1) {
        for x in x0.saturating_sub(2)..=(x1 + 2).min(w - 1) {
            let c = cbcr_at(rgb, w, x, y);
            let wt =
                (((c.0 - cov.bg.0) * dir.0 + (c.1 - cov.bg.1) * dir.1) / span2).clamp(0.0, 1.0);
            let (fx, fy) = (x as f64, y as f64);
            k += wt;
            sx += wt * fx;
            sy += wt * fy;
            sxx += wt * fx * fx;
            syy += wt * fy * fy;
            sxy += wt * fx * fy;
        }
    }
    // The coverage must be the component's: about its area (a ring's centroid weighs the floor
    // inside and around it instead, many times the ring's area).
    if !(k >= 0.5 * area_px && k <= 2.0 * area_px) {
        return 0.0;
    }
    let (mx, my) = (sx / k, sy / k);
    circularity(k, sxx / k - mx * mx, syy / k - my * my, sxy / k - mx * my)
}

/// The circularity of a thresholded component (of `area_px`, centroid `start`, inclusive box
/// `bbox`) measured on its chroma coverage instead ([`coverage_circularity`] around its
/// [`coverage_centroid_of`]); `None` where the coverage centroid cannot be taken. What the
/// detector (and its explanation) use for a component under the least circularity.
pub(crate) fn chroma_circularity(
    rgb: &[u8],
    w: usize,
    h: usize,
    area_px: f64,
    start: (f64, f64),
    bbox: [usize; 4],
) -> Option<f64> {
    let cov = coverage_centroid_rgb(rgb, w, h, area_px, start)?;
    Some(coverage_circularity(rgb, w, h, area_px, bbox, &cov))
}

/// A coverage centroid: the centre, and the chromas it weighed between.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Coverage {
    /// The centre, px.
    pub centre: (f64, f64),
    /// The marker interior's mean (Cb, Cr): the pixels within 0.75-1.5 px of the centre.
    pub fg: (f64, f64),
    /// The floor's mean (Cb, Cr): a ring from the radius + 1.5 px to the radius + 5 px.
    pub bg: (f64, f64),
    /// The sum of the weights of the last pass: the marker's area (px²) as its chroma
    /// coverage says, within the window.
    pub sum_w: f64,
}

/// Re-centring passes of the coverage centroid, at most; it stops once a pass moves the centre
/// by less than [`COVERAGE_SETTLED_PX`]. Each pass keeps about a third of the last one's offset
/// from the marker's centre, so three passes from a threshold centroid 0.9 px off left 0.05 px
/// of it, a bias towards where the threshold put the marker.
pub(crate) const COVERAGE_PASSES: usize = 8;
/// A pass that moves the centre by less than this ends the coverage centroid's passes, px.
const COVERAGE_SETTLED_PX: f64 = 1e-3;

/// Coverage-weighted centroid: each pixel within the marker's radius plus one pixel of the
/// centre is weighted by how much of it the marker covers, its chroma (`chroma(x, y)`, for x <
/// `w` and y < `h`) projected from the local floor's (a ring outside) to the marker interior's;
/// the disc is re-centred on the estimate until it settles (`max_passes` at most:
/// [`COVERAGE_PASSES`] from a threshold's centroid). A disc rather
/// than the thresholded component and its ring, so that a ragged threshold (compressed chroma)
/// does not tilt the weighting.
pub(crate) fn coverage_centroid_of(
    chroma: impl Fn(usize, usize) -> (f64, f64),
    w: usize,
    h: usize,
    area_px: f64,
    start: (f64, f64),
    max_passes: usize,
) -> Option<Coverage> {
    if w == 0 || h == 0 || !area_px.is_finite() {
        return None;
    }
    let r0 = (area_px / std::f64::consts::PI).sqrt();
    let r_in = (r0 - 1.5).clamp(0.75, 1.5);
    let r_w = r0 + 1.0;
    let (r_bg0, r_bg1) = (r_w + 0.5, r_w + 4.0);
    // Squared distances between which a pixel counts for neither the interior nor the ring,
    // and beyond which for nothing.
    let fg_gap2 = (r_in + 0.5) * (r_in + 0.5);
    let bg_near2 = (r_bg0 - 0.5) * (r_bg0 - 0.5);
    let bg_far2 = (r_bg1 + 0.5) * (r_bg1 + 0.5);
    let mut centre = start;
    let mut out = None;
    for _ in 0..max_passes {
        if !(centre.0.is_finite() && centre.1.is_finite()) {
            return None;
        }
        let win = |c: f64, n: usize| {
            let a = (c - r_bg1 - 0.5).floor().max(0.0) as usize;
            let b = ((c + r_bg1 + 0.5).ceil().max(0.0) as usize).min(n - 1);
            (a, b)
        };
        let ((xa, xb), (ya, yb)) = (win(centre.0, w), win(centre.1, h));
        // The interior and the ring have one-pixel ramps at their edges too.
        let (mut fg, mut fg_n, mut bg, mut bg_n) = ((0.0, 0.0), 0.0, (0.0, 0.0), 0.0);
        for y in ya..=yb {
            for x in xa..=xb {
                let (dx, dy) = (x as f64 - centre.0, y as f64 - centre.1);
                let d2 = dx * dx + dy * dy;
                if (fg_gap2..=bg_near2).contains(&d2) || d2 >= bg_far2 {
                    continue;
                }
                let d = d2.sqrt();
                let in_fg = (r_in + 0.5 - d).clamp(0.0, 1.0);
                let in_bg = (d - r_bg0 + 0.5).clamp(0.0, 1.0) * (r_bg1 + 0.5 - d).clamp(0.0, 1.0);
                if in_fg > 0.0 {
                    let c = chroma(x, y);
                    fg = (fg.0 + in_fg * c.0, fg.1 + in_fg * c.1);
                    fg_n += in_fg;
                } else if in_bg > 0.0 {
                    let c = chroma(x, y);
                    bg = (bg.0 + in_bg * c.0, bg.1 + in_bg * c.1);
                    bg_n += in_bg;
                }
            }
        }
        if fg_n == 0.0 || bg_n == 0.0 {
            return None;
        }
        let (fg, bg) = ((fg.0 / fg_n, fg.1 / fg_n), (bg.0 / bg_n, bg.1 / bg_n));
        let dir = (fg.0 - bg.0, fg.1 - bg.1);
        let span2 = dir.0 * dir.0 + dir.1 * dir.1;
        if span2.is_nan() || span2 <= 1.0 {
            return None;
        }
        let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
        // The weighted disc reaches r_w + 0.5, inside the ring's box.
        let inner = |c: f64, n: usize, (a, b): (usize, usize)| {
            let lo = (c - r_w - 0.5).floor().max(a as f64) as usize;
            let hi = ((c + r_w + 0.5).ceil().max(0.0) as usize).min(b).min(n - 1);
            (lo, hi)
        };
        let ((xa, xb), (ya, yb)) = (inner(centre.0, w, (xa, xb)), inner(centre.1, h, (ya, yb)));
        for y in ya..=yb {
            for x in xa..=xb {
                let (fx, fy) = (x as f64, y as f64);
                // The window's edge is a one-pixel ramp, so that the centroid moves smoothly
                // with the centre instead of jumping as pixels enter and leave it.
                let (dx, dy) = (fx - centre.0, fy - centre.1);
                let inside = (r_w + 0.5 - (dx * dx + dy * dy).sqrt()).min(1.0);
                if inside <= 0.0 {
                    continue;
                }
                let c = chroma(x, y);
                let wgt = inside
                    * (((c.0 - bg.0) * dir.0 + (c.1 - bg.1) * dir.1) / span2).clamp(0.0, 1.0);
                sw += wgt;
                su += wgt * fx;
                sv += wgt * fy;
            }
        }
        if sw <= 0.0 {
            return None;
        }
        let next = (su / sw, sv / sw);
        let moved = (next.0 - centre.0).hypot(next.1 - centre.1);
        centre = next;
        out = Some(Coverage {
            centre,
            fg,
            bg,
            sum_w: sw,
        });
        if moved < COVERAGE_SETTLED_PX {
            break;
        }
    }
    out
}

/// Rays of the luma edge fit.
const EDGE_RAYS: usize = 32;
/// Samples along a ray, from the radius - 2 px to the radius + 2 px in 1/8 px.
const EDGE_SAMPLES: usize = 33;
/// The luma contrast (levels) at which the luma edge centre gets half the weight.
const EDGE_HALF_WEIGHT_LEVELS: f64 = 15.0;
/// The distance between the luma edge centre and the chroma centroid (px) at which the luma
/// edge's weight is halved again: about twice the two estimates' typical disagreement on
/// JPEG q85 4:2:0 frames (each is within 0.1-0.2 px of the truth on most markers).
const EDGE_AGREEMENT_PX: f64 = 0.5;

/// A 4:2:0 frame's coverage centroid `chroma` blended with the centre of the marker's luma edge
/// ([`luma_edge_centre`]), weighed by the luma contrast c and the distance d (px) between the
/// two: `c² / (c² + 15²) / (1 + (d / 0.5)²)` to the luma centre. Chroma that a JPEG keeps at a quarter of the samples, coarsely quantized, moves a
/// small marker's chroma centroid by up to 0.4 px; its luma edge is at full resolution but
/// disturbed by the floor's texture and weak where the marker's brightness is close to the
/// floor's: the two errors are independent, and the blend is better than either on the
/// OpenCV-rendered frames of tests/it/vision_webcam.rs (docs/vision.md, "Webcam formats").
fn luma_edge_blend(rgb: &[u8], w: usize, h: usize, area_px: f64, chroma: (f64, f64)) -> (f64, f64) {
    let Some((edge, contrast)) = luma_edge_centre(rgb, w, h, area_px, chroma) else {
        return chroma;
    };
    let c2 = contrast * contrast;
    let by_contrast = c2 / (c2 + EDGE_HALF_WEIGHT_LEVELS * EDGE_HALF_WEIGHT_LEVELS);
    // Two estimates further apart than their errors explain: one of them is disturbed (the
    // luma edge by the floor's texture, more often), and the blend keeps closer to the chroma.
    let apart = (edge.0 - chroma.0).hypot(edge.1 - chroma.1) / EDGE_AGREEMENT_PX;
    let k = by_contrast / (1.0 + apart * apart);
    (
        chroma.0 + k * (edge.0 - chroma.0),
        chroma.1 + k * (edge.1 - chroma.1),
    )
}

/// The centre of a marker's edge in luma (BT.601 Y of the pixels, bilinear between them): along
/// 32 rays from `start`, the edge's distance is the area under the profile normalized between
/// the ray's inner level (1 to 2 px inside the radius of `area_px`) and outer level (1 to 2 px
/// outside); a weighted least-squares fit of `r + a cos θ + b sin θ` to the distances moves the
/// centre by (a, b), twice. Each ray is weighted by its contrast squared (rays on which the
/// marker is not brighter, or darker, than the floor as the median says count for nothing).
/// Returns the centre and the median contrast in levels; `None` near the frame's border, for a
/// marker of no contrast, or a fit that does not hold (a singular system, a move of over 2 px).
fn luma_edge_centre(
    rgb: &[u8],
    w: usize,
    h: usize,
    area_px: f64,
    start: (f64, f64),
) -> Option<((f64, f64), f64)> {
    let r0 = (area_px / std::f64::consts::PI).sqrt();
    if w < 2 || h < 2 || !r0.is_finite() {
        return None;
    }
    let reach = r0 + 2.0 + 2.0;
    // The luma of the pixels around the centre, once per iteration (each ray sample reads 4).
    let mut patch: Vec<f32> = Vec::new();
    let step = 0.125;
    let mut centre = start;
    let mut median_contrast = 0.0;
    for _ in 0..2 {
        if centre.0 - reach < 0.0
            || centre.1 - reach < 0.0
            || centre.0 + reach > (w - 2) as f64
            || centre.1 + reach > (h - 2) as f64
        {
            return None;
        }
        let (px0, py0) = (
            (centre.0 - reach).floor() as usize,
            (centre.1 - reach).floor() as usize,
        );
        let (px1, py1) = (
            ((centre.0 + reach).ceil() as usize + 1).min(w - 1),
            ((centre.1 + reach).ceil() as usize + 1).min(h - 1),
        );
        let pw = px1 - px0 + 1;
        patch.clear();
        for y in py0..=py1 {
            for px in rgb[3 * (y * w + px0)..3 * (y * w + px1 + 1)].chunks_exact(3) {
                patch.push(
                    0.299 * f32::from(px[0]) + 0.587 * f32::from(px[1]) + 0.114 * f32::from(px[2]),
                );
            }
        }
        let bilinear = |x: f64, y: f64| {
            let (xf, yf) = (x.floor(), y.floor());
            let (fx, fy) = (x - xf, y - yf);
            let i = (yf as usize - py0) * pw + (xf as usize - px0);
            let l = |k: usize| f64::from(patch[k]);
            l(i) * (1.0 - fx) * (1.0 - fy)
                + l(i + 1) * fx * (1.0 - fy)
                + l(i + pw) * (1.0 - fx) * fy
                + l(i + pw + 1) * fx * fy
        };
        let mut dist = [0.0f64; EDGE_RAYS];
        let mut contrast = [0.0f64; EDGE_RAYS];
        for k in 0..EDGE_RAYS {
            let th = 2.0 * std::f64::consts::PI * k as f64 / EDGE_RAYS as f64;
            let (cs, sn) = (th.cos(), th.sin());
            let mut prof = [0.0f64; EDGE_SAMPLES];
            for (j, p) in prof.iter_mut().enumerate() {
                let t = r0 - 2.0 + step * j as f64;
                *p = bilinear(centre.0 + cs * t, centre.1 + sn * t);
            }
            // Samples 0..=8: 2 to 1 px inside; 24..=32: 1 to 2 px outside; between: the edge.
            let inner = prof[..=8].iter().sum::<f64>() / 9.0;
            let outer = prof[24..].iter().sum::<f64>() / 9.0;
            let con = inner - outer;
            let den = if con.abs() < 1e-6 { 1e-6 } else { con };
            let covered: f64 = prof[9..24]
                .iter()
                .map(|p| ((p - outer) / den).clamp(-0.5, 1.5))
                .sum();
            dist[k] = r0 - 1.0 + covered * step;
            contrast[k] = con;
        }
        let mut sorted = contrast;
        sorted.sort_by(f64::total_cmp);
        median_contrast = 0.5 * (sorted[EDGE_RAYS / 2 - 1] + sorted[EDGE_RAYS / 2]);
        let sign = median_contrast.signum();
        // Normal equations of the weighted fit of dist = r + a cos + b sin.
        let mut m = [[0.0f64; 3]; 3];
        let mut rhs = [0.0f64; 3];
        for k in 0..EDGE_RAYS {
            let wt = (sign * contrast[k]).max(0.0).powi(2);
            let th = 2.0 * std::f64::consts::PI * k as f64 / EDGE_RAYS as f64;
            let row = [1.0, th.cos(), th.sin()];
            for a in 0..3 {
                rhs[a] += wt * row[a] * dist[k];
                for b in 0..3 {
                    m[a][b] += wt * row[a] * row[b];
                }
            }
        }
        let (da, db) = solve3(m, rhs).map(|x| (x[1], x[2]))?;
        if !(da.is_finite() && db.is_finite()) || da.hypot(db) > 2.0 {
            return None;
        }
        centre = (centre.0 + da, centre.1 + db);
    }
    if median_contrast.abs() < 1e-6 {
        return None;
    }
    Some((centre, median_contrast.abs()))
}

/// Solves the 3x3 system `m x = rhs` (Gaussian elimination with partial pivoting); `None` if it
/// is singular.
fn solve3(mut m: [[f64; 3]; 3], mut rhs: [f64; 3]) -> Option<[f64; 3]> {
    let scale = m.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    if scale.is_nan() || scale == 0.0 {
        return None;
    }
    for col in 0..3 {
        let piv = (col..3).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))?;
        if m[piv][col].abs() <= 1e-12 * scale {
            return None;
        }
        m.swap(col, piv);
        rhs.swap(col, piv);
        for r in col + 1..3 {
            let f = m[r][col] / m[col][col];
            let pivot_row = m[col];
            for (a, p) in m[r].iter_mut().zip(pivot_row).skip(col) {
                *a -= f * p;
            }
            rhs[r] -= f * rhs[col];
        }
    }
    let mut x = [0.0f64; 3];
    for r in (0..3).rev() {
        let s: f64 = (r + 1..3).map(|c| m[r][c] * x[c]).sum();
        x[r] = (rhs[r] - s) / m[r][r];
    }
    Some(x)
}

pub(crate) fn circularity(n: f64, cxx: f64, cyy: f64, cxy: f64) -> f64 {
    let tr = cxx + cyy;
    let det = cxx * cyy - cxy * cxy;
    if n < 3.0 || det <= 0.0 || tr <= 0.0 {
        // One pixel, or a line: a disc of area <= 2 is indistinguishable from a speck.
        return if n <= 2.0 { 1.0 } else { 0.0 };
    }
    let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
    let l1 = tr / 2.0 + disc;
    let l2 = tr / 2.0 - disc;
    let roundness = (l2.max(0.0) / l1).sqrt();
    let compact = n / (4.0 * std::f64::consts::PI * det.sqrt());
    roundness * compact.min(1.0 / compact)
}

/// Classifies a colour cell by testing its 512 colours.
fn classify_cell(color: &ColorModel, cell: usize) -> u8 {
    let r0 = ((cell >> 10) & 31) as u8 * 8;
    let g0 = ((cell >> 5) & 31) as u8 * 8;
    let b0 = (cell & 31) as u8 * 8;
    let mut any_in = false;
    let mut any_out = false;
    for dr in 0..8u8 {
        for dg in 0..8u8 {
            for db in 0..8u8 {
                if color.contains(r0 + dr, g0 + dg, b0 + db) {
                    any_in = true;
                } else {
                    any_out = true;
                }
                if any_in && any_out {
                    return MIXED;
                }
            }
        }
    }
    if any_in {
        IN
    } else {
        OUT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_matches_known_opencv_values() {
        // Values from cv2.cvtColor(np.uint8([[[r, g, b]]]), cv2.COLOR_RGB2HSV).
        assert_eq!(rgb_to_hsv_cv(255, 0, 0), (0, 255, 255));
        assert_eq!(rgb_to_hsv_cv(0, 255, 0), (60, 255, 255));
        assert_eq!(rgb_to_hsv_cv(0, 0, 255), (120, 255, 255));
        assert_eq!(rgb_to_hsv_cv(255, 0, 255), (150, 255, 255));
        assert_eq!(rgb_to_hsv_cv(0, 0, 0), (0, 0, 0));
        assert_eq!(rgb_to_hsv_cv(128, 128, 128), (0, 0, 128));
    }

    #[test]
    fn lut_mask_equals_exact_mask() {
        let mut d = Detector::new(DetectorConfig::default());
        for r in (0..=255u8).step_by(3) {
            for g in (0..=255u8).step_by(5) {
                for b in (0..=255u8).step_by(3) {
                    assert_eq!(
                        d.is_in(r, g, b),
                        d.config.color.contains(r, g, b),
                        "{r} {g} {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn circularity_of_shapes() {
        // A filled disc of radius 10 px.
        let mut pts = Vec::new();
        for y in -10i32..=10 {
            for x in -10i32..=10 {
                if x * x + y * y <= 100 {
                    pts.push((f64::from(x), f64::from(y)));
                }
            }
        }
        let stats = |p: &[(f64, f64)]| {
            let n = p.len() as f64;
            let mx = p.iter().map(|q| q.0).sum::<f64>() / n;
            let my = p.iter().map(|q| q.1).sum::<f64>() / n;
            let cxx = p.iter().map(|q| (q.0 - mx).powi(2)).sum::<f64>() / n;
            let cyy = p.iter().map(|q| (q.1 - my).powi(2)).sum::<f64>() / n;
            let cxy = p.iter().map(|q| (q.0 - mx) * (q.1 - my)).sum::<f64>() / n;
            circularity(n, cxx, cyy, cxy)
        };
        assert!(stats(&pts) > 0.95, "{}", stats(&pts));
        let line: Vec<_> = (0..40).map(|i| (f64::from(i), 0.0)).collect();
        assert!(stats(&line) < 0.1);
        let ring: Vec<_> = pts
            .iter()
            .copied()
            .filter(|q| q.0 * q.0 + q.1 * q.1 >= 49.0)
            .collect();
        assert!(stats(&ring) < 0.6, "{}", stats(&ring));
    }

    /// A disc of radius `r` px centred at `c` on a flat floor, each pixel's coverage from a 16x16
    /// supersampling, in RGB of the given luma (grey) for marker and floor.
    fn grey_disc(w: usize, h: usize, c: (f64, f64), r: f64, marker: f64, floor: f64) -> Vec<u8> {
        let mut rgb = vec![0u8; 3 * w * h];
        for y in 0..h {
            for x in 0..w {
                let mut cov = 0.0;
                for sy in 0..16 {
                    for sx in 0..16 {
                        let px = x as f64 + (sx as f64 + 0.5) / 16.0 - 0.5;
                        let py = y as f64 + (sy as f64 + 0.5) / 16.0 - 0.5;
                        if (px - c.0).hypot(py - c.1) <= r {
                            cov += 1.0 / 256.0;
                        }
                    }
                }
                let v = (floor + (marker - floor) * cov).round() as u8;
                rgb[3 * (y * w + x)..3 * (y * w + x) + 3].fill(v);
            }
        }
        rgb
    }

    #[test]
    fn the_luma_edge_finds_a_discs_centre() {
        let (w, h) = (40, 30);
        let r = 3.25;
        let area = std::f64::consts::PI * r * r;
        for (c, marker, floor) in [((20.3, 14.6), 140.0, 118.0), ((17.8, 15.35), 100.0, 130.0)] {
            let rgb = grey_disc(w, h, c, r, marker, floor);
            // Started 0.4 px off, as a chroma centroid of a 4:2:0 frame may be.
            let (got, contrast) =
                luma_edge_centre(&rgb, w, h, area, (c.0 + 0.3, c.1 - 0.25)).unwrap();
            let err = (got.0 - c.0).hypot(got.1 - c.1);
            assert!(err < 0.03, "{c:?}: {got:?}, {err} px");
            assert!(
                (contrast - (marker - floor).abs()).abs() < 1.0,
                "{contrast}"
            );
            // The blend's weight: the contrast's, halved again at 0.5 px between the two.
            let b = luma_edge_blend(&rgb, w, h, area, (c.0 + 0.3, c.1 - 0.25));
            let apart = (got.0 - c.0 - 0.3).hypot(got.1 - c.1 + 0.25) / 0.5;
            let k = contrast * contrast / (contrast * contrast + 225.0) / (1.0 + apart * apart);
            assert!((b.0 - (c.0 + 0.3 + k * (got.0 - c.0 - 0.3))).abs() < 1e-9);
        }
        // No contrast, or too close to the border: no luma centre, the chroma one stands.
        let flat = vec![120u8; 3 * w * h];
        assert_eq!(luma_edge_centre(&flat, w, h, area, (20.0, 15.0)), None);
        assert_eq!(
            luma_edge_blend(&flat, w, h, area, (20.0, 15.0)),
            (20.0, 15.0)
        );
        let rgb = grey_disc(w, h, (5.0, 15.0), r, 140.0, 118.0);
        assert_eq!(luma_edge_centre(&rgb, w, h, area, (5.0, 15.0)), None);
    }

    #[test]
    fn a_luma_edge_far_from_the_chroma_centroid_moves_it_little() {
        // A luma edge that agrees with the chroma centroid (0.1 px) moves it most of the way
        // at a strong contrast; one a pixel away (a floor's texture under the edge, as on the
        // worst markers of the JPEG frames) moves it by under a fifth of the way.
        let (w, h) = (40, 30);
        let r = 3.25;
        let area = std::f64::consts::PI * r * r;
        let c = (20.3, 14.6);
        let rgb = grey_disc(w, h, c, r, 158.0, 118.0);
        for (off, least, most) in [(0.1, 0.7, 1.0), (1.0, 0.0, 0.2)] {
            let chroma = (c.0 + off, c.1);
            let b = luma_edge_blend(&rgb, w, h, area, chroma);
            let share = (chroma.0 - b.0) / off;
            assert!(
                (least..=most).contains(&share),
                "{off} px apart: moved {share} of the way"
            );
        }
    }

    proptest::proptest! {
        /// Any pixels, area and start: a centre inside the frame or none, never a panic.
        #[test]
        fn the_luma_edge_never_panics(
            seed in proptest::prelude::any::<u64>(),
            w in 1usize..24,
            h in 1usize..24,
            area in proptest::prop_oneof![0.0f64..400.0, proptest::prelude::any::<f64>()],
            u in -5.0f64..30.0,
            v in -5.0f64..30.0,
        ) {
            let mut rng = adis_common::rng::Rng::new(seed);
            let rgb: Vec<u8> = (0..3 * w * h).map(|_| (rng.next_u64() & 255) as u8).collect();
            if let Some((c, _)) = luma_edge_centre(&rgb, w, h, area, (u, v)) {
                proptest::prop_assert!(c.0 >= 0.0 && c.1 >= 0.0 && c.0 <= w as f64 && c.1 <= h as f64);
            }
            let b = luma_edge_blend(&rgb, w, h, area, (u, v));
            proptest::prop_assert!(b.0.is_finite() && b.1.is_finite());
        }
    }
}
