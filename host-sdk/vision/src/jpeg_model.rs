//! How a 4:2:0 JPEG's chroma coding moves a small marker's coverage centroid, and the centre
//! corrected for it.
//!
//! A webcam's MJPEG keeps one chroma sample per 2x2 pixels and codes each 8x8 block of samples
//! (16x16 pixels) as DCT coefficients rounded to the steps of the file's quantization table. For
//! a marker 6 px wide the rounding removes most of a block's high frequencies: a low-pass filter
//! within the block, with the block's edges as mirrors, which pulls the chroma centroid towards
//! the centre of its block (+0.04 to +0.08 px in a block's first half, -0.03 to -0.05 px in its
//! second, on the OpenCV-rendered frames of tests/it/vision_webcam.rs).
//!
//! That pull is a property of the coding, not of the scene, and the file says how it coded:
//! [`JpegChromaModel::corrected`] renders a disc of the marker's size and measured chroma at the
//! estimated centre, codes it as the encoder did (2x2 mean, DCT, the file's own steps, inverse
//! DCT, libjpeg's "fancy" triangle upsampling), measures the same coverage centroid on it, and
//! moves the estimate by the difference, three times (a fixed point: the centre whose coded image has
//! the centroid that was measured). The rounding makes that difference jump with the marker's
//! exact contrast, which the frame gives only to about 10 %, so the shift is the mean over five
//! contrasts from 0.8 to 1.2 times the measured one (an expectation rather than one draw of
//! the rounding). The floor's texture and the marker's neighbours are not modelled: their
//! effect stays as noise.

use super::detect::{coverage_centroid_of, Coverage, COVERAGE_PASSES};
use super::frame::JpegChromaQuant;

/// Contrasts the shift is averaged over, as fractions of the measured one.
const CONTRAST_SCALES: [f64; 5] = [0.8, 0.9, 1.0, 1.1, 1.2];
/// A shift larger than this is not the coding's (a marker cut by another, a wrong size): the
/// measured centre is kept, px.
const MAX_SHIFT_PX: f64 = 1.0;
/// Markers wider than this are left alone: the coding's pull shrinks with the marker's size,
/// and the window would grow, px of radius.
const MAX_RADIUS_PX: f64 = 16.0;
/// Passes of the coverage centroid on a coded disc that starts where the last pass's ended
/// (within a few hundredths of a pixel of where it settles).
const SETTLED_PASSES: usize = 3;
/// Passes of the fixed point `centre = measured - shift(centre)`. The shift changes with the
/// centre's phase on the 2x2 sample grid by up to half as fast as the centre, so each pass keeps
/// at most half of the last one's error: three leave 1/8 of a shift of at most 0.1 px.
const FIXED_POINT_PASSES: usize = 3;
/// Passes that set the model disc's contrast and radius to the measured coverage's, before the
/// fixed point.
const SIZE_PASSES: usize = 3;
/// The model disc's radius stays within these times the threshold area's.
const MIN_RADIUS_SCALE: f64 = 0.7;
const MAX_RADIUS_SCALE: f64 = 1.3;

/// The coding of one JPEG's chroma (its two quantization tables) and the scratch to model it.
#[derive(Debug, Clone)]
pub(crate) struct JpegChromaModel {
    tables: JpegChromaQuant,
    steps: [[f64; 64]; 2],
    /// `basis[x * 8 + u]`: the orthonormal 8-point DCT-II's basis (JPEG's definition).
    basis: [f64; 64],
    cover: Vec<f64>,
    samples: Vec<f64>,
    /// Each block's DCT, `None` for a block the disc does not touch (its coding is its DC).
    dct: Vec<Option<[f64; 64]>>,
    coded: Vec<f64>,
    vert: Vec<f64>,
    planes: [Vec<f64>; 2],
}

/// The size of the window the model renders, px: `w` x `h` from a corner on the 16x16 block
/// grid of a 4:2:0 JPEG (whose origin is the image's), so its blocks are the file's.
#[derive(Debug, Clone, Copy)]
struct Window {
    w: usize,
    h: usize,
}

impl JpegChromaModel {
    /// The model of a 4:2:0 JPEG coded with `tables` (Cb, Cr).
    pub(crate) fn new_420(tables: &JpegChromaQuant) -> JpegChromaModel {
        let mut basis = [0.0; 64];
        for x in 0..8 {
            for u in 0..8 {
                let a = if u == 0 { (1.0f64 / 8.0).sqrt() } else { 0.5 };
                basis[x * 8 + u] =
                    a * ((2 * x + 1) as f64 * u as f64 * std::f64::consts::PI / 16.0).cos();
            }
        }
        let steps = tables.map(|t| t.map(f64::from));
        JpegChromaModel {
            tables: *tables,
            steps,
            basis,
            cover: Vec::new(),
            samples: Vec::new(),
            dct: Vec::new(),
            coded: Vec::new(),
            vert: Vec::new(),
            planes: [Vec::new(), Vec::new()],
        }
    }

    /// The tables it models.
    pub(crate) fn tables(&self) -> &JpegChromaQuant {
        &self.tables
    }

    /// The centre of the marker whose coverage centroid was `measured` (of a marker of
    /// `area_px`), corrected for the pull of the chroma coding; `measured.centre` when the
    /// model cannot say (a marker too large, a degenerate contrast, a shift over 1 px).
    pub(crate) fn corrected(&mut self, area_px: f64, measured: &Coverage) -> (f64, f64) {
        self.try_corrected(area_px, measured)
            .unwrap_or(measured.centre)
    }

    fn try_corrected(&mut self, area_px: f64, measured: &Coverage) -> Option<(f64, f64)> {
        let r0 = (area_px / std::f64::consts::PI).sqrt();
        let c = measured.centre;
        if !(r0.is_finite()
            && r0 > 0.0
            && r0 <= MAX_RADIUS_PX
            && c.0.is_finite()
            && c.1.is_finite())
        {
            return None;
        }
        // The coverage centroid reads up to the radius + 5.5 px; 0.5 px more for its moves
        // (the fixed point's are at most 1 px, and the upsampling's edge is a sample away).
        let reach = r0 + 6.0;
        let span = |c: f64| {
            let a = ((c - reach) / 16.0).floor() * 16.0;
            let b = ((c + reach) / 16.0).ceil() * 16.0;
            (a, (b - a) as usize)
        };
        let ((x0, w), (y0, h)) = (span(c.0), span(c.1));
        let win = Window { w, h };
        let bg = measured.bg;
        let mut amp = (measured.fg.0 - bg.0, measured.fg.1 - bg.1);
        let m2 = amp.0 * amp.0 + amp.1 * amp.1;
        if !(m2.is_finite() && m2 > 1.0) {
            return None;
        }
        let local = |p: (f64, f64)| (p.0 - x0, p.1 - y0);
        // The disc's contrast before coding: the one whose coded interior has the measured
        // contrast (the coding flattens a small disc's peak), to first order.
        let measured_amp = amp;
        // The disc's radius: the one whose coded coverage has the measured coverage's sum (the
        // threshold's area, which the window keeps, is up to a fifth off on a JPEG's chroma).
        let mut r_disc = r0;
        let mut sim = None;
        for _ in 0..SIZE_PASSES {
            self.render_cover(win, local(c), r_disc);
            let s = self.code_and_measure(win, bg, amp, area_px, local(c), COVERAGE_PASSES)?;
            let got = (s.fg.0 - s.bg.0, s.fg.1 - s.bg.1);
            let along = got.0 * measured_amp.0 + got.1 * measured_amp.1;
            if !(along.is_finite() && along > 0.0) {
                return None;
            }
            let k = (m2 / along).clamp(0.5, 2.0);
            amp = (amp.0 * k, amp.1 * k);
            let ratio = measured.sum_w / s.sum_w;
            if ratio.is_finite() && ratio > 0.0 {
                r_disc =
                    (r_disc * ratio.sqrt()).clamp(MIN_RADIUS_SCALE * r0, MAX_RADIUS_SCALE * r0);
            }
            sim = Some(s);
        }
        let sim = sim?;
        // The shift of the last pass: where each pass's coded centroids start, so that they
        // settle in a pass or two.
        let mut shift = (sim.centre.0 - local(c).0, sim.centre.1 - local(c).1);
        let mut est = c;
        for pass in 0..FIXED_POINT_PASSES {
            let pos = local(est);
            self.render_cover(win, pos, r_disc);
            let start = (pos.0 + shift.0, pos.1 + shift.1);
            let mut sum = (0.0, 0.0);
            // The passes before the last find the neighbourhood at the measured contrast; the
            // last averages over the contrasts.
            let scales: &[f64] = if pass + 1 == FIXED_POINT_PASSES {
                &CONTRAST_SCALES
            } else {
                &[1.0]
            };
            for &s in scales {
                let sim = self.code_and_measure(
                    win,
                    bg,
                    (s * amp.0, s * amp.1),
                    area_px,
                    start,
                    SETTLED_PASSES,
                )?;
                sum.0 += sim.centre.0 - pos.0;
                sum.1 += sim.centre.1 - pos.1;
            }
            let n = scales.len() as f64;
            shift = (sum.0 / n, sum.1 / n);
            let moved = shift.0.hypot(shift.1);
            if moved.is_nan() || moved > MAX_SHIFT_PX {
                return None;
            }
            est = (c.0 - shift.0, c.1 - shift.1);
        }
        Some(est)
    }

    /// The coverage of a disc of radius `r` centred at `centre` (window coordinates; pixel x
    /// covers x - 0.5 .. x + 0.5) over the window, its 2x2 means (the encoder's chroma samples)
    /// and their blocks' DCT.
    fn render_cover(&mut self, win: Window, centre: (f64, f64), r: f64) {
        let (w, h) = (win.w, win.h);
        self.cover.clear();
        self.cover.resize(w * h, 0.0);
        let x_a = (centre.0 - r - 1.0).floor().max(0.0) as usize;
        let x_b = ((centre.0 + r + 1.0).ceil().max(0.0) as usize).min(w - 1);
        let y_a = (centre.1 - r - 1.0).floor().max(0.0) as usize;
        let y_b = ((centre.1 + r + 1.0).ceil().max(0.0) as usize).min(h - 1);
        for y in y_a..=y_b {
            for x in x_a..=x_b {
                let d = (x as f64 - centre.0).hypot(y as f64 - centre.1);
                // The share of the pixel inside the disc, to first order in its edge's
                // curvature: smooth in the centre, so the model's shift is too.
                self.cover[y * w + x] = (r + 0.5 - d).clamp(0.0, 1.0);
            }
        }
        let (sw, sh) = (w / 2, h / 2);
        self.samples.clear();
        self.samples.resize(sw * sh, 0.0);
        for sy in 0..sh {
            for sx in 0..sw {
                let i = 2 * sy * w + 2 * sx;
                self.samples[sy * sw + sx] = 0.25
                    * (self.cover[i]
                        + self.cover[i + 1]
                        + self.cover[i + w]
                        + self.cover[i + w + 1]);
            }
        }
        let (bw, bh) = (sw / 8, sh / 8);
        self.dct.clear();
        for by in 0..bh {
            for bx in 0..bw {
                let mut block = [0.0; 64];
                for (k, b) in block.iter_mut().enumerate() {
                    *b = self.samples[(8 * by + k / 8) * sw + 8 * bx + k % 8];
                }
                let touched = block.iter().any(|&v| v != 0.0);
                self.dct.push(touched.then(|| self.fdct(&block)));
            }
        }
    }

    /// Codes the rendered disc as chroma `bg + amp * coverage` (each of Cb, Cr with its own
    /// table), decodes and upsamples it, and measures its coverage centroid from `start`.
    fn code_and_measure(
        &mut self,
        win: Window,
        bg: (f64, f64),
        amp: (f64, f64),
        area_px: f64,
        start: (f64, f64),
        max_passes: usize,
    ) -> Option<Coverage> {
        let (sw, sh) = (win.w / 2, win.h / 2);
        let bw = sw / 8;
        for (plane, (bg_k, amp_k)) in [(bg.0, amp.0), (bg.1, amp.1)].into_iter().enumerate() {
            let a = amp_k;
            self.coded.clear();
            self.coded.resize(sw * sh, 0.0);
            for (b, d) in self.dct.iter().enumerate() {
                let (bx, by) = (b % bw, b / bw);
                let q = &self.steps[plane];
                let block = match d {
                    // The floor alone: its DC, coded.
                    None => [(8.0 * bg_k / q[0]).round() * q[0] / 8.0; 64],
                    Some(d) => {
                        let mut coef = [0.0; 64];
                        for (k, c) in coef.iter_mut().enumerate() {
                            let f = a * d[k] + if k == 0 { 8.0 * bg_k } else { 0.0 };
                            *c = (f / q[k]).round() * q[k];
                        }
                        self.idct(&coef)
                    }
                };
                for (k, v) in block.iter().enumerate() {
                    self.coded[(8 * by + k / 8) * sw + 8 * bx + k % 8] = *v;
                }
            }
            fancy_upsample_h2v2(&self.coded, sw, sh, &mut self.vert, &mut self.planes[plane]);
        }
        let (cb, cr, w) = (&self.planes[0], &self.planes[1], win.w);
        coverage_centroid_of(
            |x, y| (cb[y * w + x], cr[y * w + x]),
            win.w,
            win.h,
            area_px,
            start,
            max_passes,
        )
    }

    /// JPEG's 8x8 forward DCT (orthonormal DCT-II, row-major block).
    fn fdct(&self, block: &[f64; 64]) -> [f64; 64] {
        let mut rows = [0.0; 64];
        for y in 0..8 {
            for u in 0..8 {
                rows[y * 8 + u] = (0..8)
                    .map(|x| block[y * 8 + x] * self.basis[x * 8 + u])
                    .sum();
            }
        }
        let mut out = [0.0; 64];
        for v in 0..8 {
            for u in 0..8 {
                out[v * 8 + u] = (0..8)
                    .map(|y| rows[y * 8 + u] * self.basis[y * 8 + v])
                    .sum();
            }
        }
        out
    }

    /// Its inverse.
    fn idct(&self, coef: &[f64; 64]) -> [f64; 64] {
        let mut cols = [0.0; 64];
        for y in 0..8 {
            for u in 0..8 {
                cols[y * 8 + u] = (0..8)
                    .map(|v| coef[v * 8 + u] * self.basis[y * 8 + v])
                    .sum();
            }
        }
        let mut out = [0.0; 64];
        for y in 0..8 {
            for x in 0..8 {
                out[y * 8 + x] = (0..8)
                    .map(|u| cols[y * 8 + u] * self.basis[x * 8 + u])
                    .sum();
            }
        }
        out
    }
}

/// libjpeg's h2v2 "fancy" upsampling of `sw` x `sh` samples to `2 sw` x `2 sh` pixels: each
/// output is 3/4 its sample and 1/4 the next one away on each axis (the edges repeat their
/// sample), in floating point.
fn fancy_upsample_h2v2(s: &[f64], sw: usize, sh: usize, vert: &mut Vec<f64>, out: &mut Vec<f64>) {
    let w = 2 * sw;
    vert.clear();
    vert.resize(sw * 2 * sh, 0.0);
    for y in 0..sh {
        let (up, down) = (y.saturating_sub(1), (y + 1).min(sh - 1));
        for x in 0..sw {
            let c = s[y * sw + x];
            vert[2 * y * sw + x] = 0.75 * c + 0.25 * s[up * sw + x];
            vert[(2 * y + 1) * sw + x] = 0.75 * c + 0.25 * s[down * sw + x];
        }
    }
    out.clear();
    out.resize(w * 2 * sh, 0.0);
    for y in 0..2 * sh {
        let row = &vert[y * sw..(y + 1) * sw];
        for x in 0..sw {
            let (l, r) = (row[x.saturating_sub(1)], row[(x + 1).min(sw - 1)]);
            out[y * w + 2 * x] = 0.75 * row[x] + 0.25 * l;
            out[y * w + 2 * x + 1] = 0.75 * row[x] + 0.25 * r;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat_tables(step: u16) -> JpegChromaQuant {
        [[step; 64]; 2]
    }

    /// The chroma table of the JPEG standard (Annex K) scaled to quality 85 as libjpeg does
    /// (`jpeg_quality_scaling`: 30 %), for both components.
    fn q85_tables() -> JpegChromaQuant {
        let mut t = [99u16; 64];
        let corner = [
            [17, 18, 24, 47],
            [18, 21, 26, 66],
            [24, 26, 56, 99],
            [47, 66, 99, 99],
        ];
        for (y, row) in corner.iter().enumerate() {
            for (x, &q) in row.iter().enumerate() {
                t[y * 8 + x] = q;
            }
        }
        let t = t.map(|q| ((u32::from(q) * 30 + 50) / 100).clamp(1, 255) as u16);
        [t, t]
    }

    #[test]
    fn the_dct_is_orthonormal_and_inverts() {
        let m = JpegChromaModel::new_420(&flat_tables(1));
        let mut block = [0.0; 64];
        for (k, b) in block.iter_mut().enumerate() {
            *b = ((k * 37) % 11) as f64 - 5.0;
        }
        let f = m.fdct(&block);
        let back = m.idct(&f);
        for k in 0..64 {
            assert!((back[k] - block[k]).abs() < 1e-9);
        }
        // A constant block of v has DC 8 v (JPEG's definition).
        let f = m.fdct(&[3.0; 64]);
        assert!((f[0] - 24.0).abs() < 1e-9);
        assert!(f[1..].iter().all(|c| c.abs() < 1e-9));
    }

    /// The model's coded centroid of a disc at `truth`, as the detector would measure it.
    fn coded(model: &mut JpegChromaModel, truth: (f64, f64), area: f64) -> Coverage {
        coded_as(model, truth, area, area)
    }

    /// Same, for a disc of `area` that the detector measures as one of `measured_area` (its
    /// window's).
    fn coded_as(
        model: &mut JpegChromaModel,
        truth: (f64, f64),
        area: f64,
        measured_area: f64,
    ) -> Coverage {
        let r = (area / std::f64::consts::PI).sqrt();
        let win = |c: f64| ((c - r - 8.0) / 16.0).floor() * 16.0;
        let (x0, y0) = (win(truth.0), win(truth.1));
        let w = Window { w: 48, h: 48 };
        let local = (truth.0 - x0, truth.1 - y0);
        model.render_cover(w, local, r);
        let c = model
            .code_and_measure(
                w,
                (-10.0, 5.0),
                (40.0, 60.0),
                measured_area,
                local,
                COVERAGE_PASSES,
            )
            .unwrap();
        Coverage {
            centre: (c.centre.0 + x0, c.centre.1 + y0),
            ..c
        }
    }

    #[test]
    fn the_model_disc_takes_the_coverage_size_not_the_thresholds() {
        // A JPEG's chroma makes a marker's threshold area up to a fifth larger than the disc:
        // here the disc is 33 px² and the detector measures it (and corrects it) as if it were
        // 40 px². The model's disc takes the measured coverage's size, and the correction is
        // as good as with the true area (to the 0.01 px the rounding of the steps makes the
        // fixed point jump by). Measured on 16 positions with libjpeg's q85 tables: mean
        // 0.063 px with a disc of the threshold's area (0.045 px with the true area) before;
        // now 0.047 px sized by the coverage (0.055 px with the true area).
        let mut model = JpegChromaModel::new_420(&q85_tables());
        let (true_area, threshold_area) = (33.0, 40.0);
        let (mut sized, mut exact, mut n) = (0.0, 0.0, 0.0);
        for i in 0..16 {
            let truth = (96.0 + 1.13 * f64::from(i), 48.0 + 0.77 * f64::from(i));
            let err = |p: (f64, f64)| (p.0 - truth.0).hypot(p.1 - truth.1);
            let measured = coded_as(&mut model, truth, true_area, threshold_area);
            sized += err(model.corrected(threshold_area, &measured));
            let at_true = coded(&mut model, truth, true_area);
            exact += err(model.corrected(true_area, &at_true));
            n += 1.0;
        }
        let (sized, exact) = (sized / n, exact / n);
        eprintln!("sized by the coverage {sized:.4} px, true area {exact:.4} px");
        assert!(sized < exact + 0.01, "{sized} px against {exact} px");
    }

    #[test]
    fn the_coding_moves_a_centroid_and_the_correction_brings_it_back() {
        // Even fine steps move the centroid by up to 0.06 px (the 2x2 sampling's phase); coarse
        // ones (libjpeg's q85 table: 5 to 30; all 20, coarser than a webcam's) by more, with
        // the block's position. The corrected centre of a coded disc is where it was drawn: to
        // 0.02 px with fine steps (their rounding alone moves the centroid by 0.01 px), closer
        // than the coded centroid with coarse ones (the correction averages over contrasts).
        let area = 33.0;
        // Measured: step 1 0.050 -> 0.005 px, q85 0.113 -> 0.055 px, 20 0.177 -> 0.118 px.
        for (step, tables, tol, ratio) in [
            ("1", flat_tables(1), 0.02, 0.5),
            ("q85", q85_tables(), f64::INFINITY, 0.5),
            ("20", flat_tables(20), f64::INFINITY, 0.75),
        ] {
            let mut model = JpegChromaModel::new_420(&tables);
            let (mut before, mut after, mut worst_moved) = (0.0, 0.0, 0.0f64);
            let mut n = 0.0;
            for i in 0..16 {
                let truth = (96.0 + 1.13 * f64::from(i), 48.0 + 0.77 * f64::from(i));
                let measured = coded(&mut model, truth, area);
                let off = (measured.centre.0 - truth.0).hypot(measured.centre.1 - truth.1);
                let fixed = model.corrected(area, &measured);
                let off_fixed = (fixed.0 - truth.0).hypot(fixed.1 - truth.1);
                assert!(off_fixed < tol, "step {step} at {truth:?}: {off_fixed} px");
                worst_moved = worst_moved.max(off);
                before += off;
                after += off_fixed;
                n += 1.0;
            }
            assert!(worst_moved > 0.03, "step {step}: the coding moved nothing");
            eprintln!("step {step}: mean {:.4} -> {:.4} px", before / n, after / n);
            assert!(
                after < ratio * before,
                "step {step}: mean {} -> {}",
                before / n,
                after / n
            );
        }
    }

    #[test]
    fn it_keeps_the_measured_centre_when_it_cannot_say() {
        let mut m = JpegChromaModel::new_420(&flat_tables(10));
        let flat = Coverage {
            centre: (50.0, 50.0),
            fg: (1.0, 1.0),
            bg: (1.0, 1.0),
            sum_w: 33.0,
        };
        assert_eq!(m.corrected(33.0, &flat), (50.0, 50.0));
        let nan = Coverage {
            centre: (f64::NAN, 50.0),
            fg: (50.0, 1.0),
            bg: (1.0, 1.0),
            sum_w: 33.0,
        };
        assert!(m.corrected(33.0, &nan).0.is_nan());
        let huge = Coverage {
            centre: (50.0, 50.0),
            fg: (50.0, 1.0),
            bg: (1.0, 1.0),
            sum_w: 33.0,
        };
        assert_eq!(m.corrected(5000.0, &huge), (50.0, 50.0));
        assert_eq!(m.corrected(f64::NAN, &huge), (50.0, 50.0));
    }
}
