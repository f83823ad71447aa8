//! Footprints traced from a strongly distorted, tilted camera's image edge against an
//! independent oracle: floor points pushed through the renderer's forward model (rig pose,
//! pinhole, Brown-Conrady distortion), kept where they land inside the image.

use adis_localize::config::traced_footprint;
use adis_localize::geometry::Polygon;
use adis_vision::camera::{Camera, Distortion, Intrinsics, Lens};
use adis_vision::synthetic::Rig;

fn strong_lens() -> Lens {
    Lens {
        width_px: 640,
        height_px: 480,
        intrinsics: Intrinsics {
            fx_px: 530.0,
            fy_px: 531.5,
            cx_px: 324.3,
            cy_px: 236.8,
        },
        distortion: Distortion {
            k1: -0.3,
            k2: 0.08,
            p1: 0.0012,
            p2: -0.0008,
            k3: -0.01,
        },
    }
}

/// Two ceiling cameras side by side along x, tilted and turned a little.
fn rigs() -> [Rig; 2] {
    [
        Rig::ceiling(strong_lens(), [0.0, 0.0, 3.0], 0.0, 0.06, -0.03),
        Rig::ceiling(
            strong_lens(),
            [3.55, 0.08, 3.1],
            f64::to_radians(2.0),
            -0.04,
            0.02,
        ),
    ]
}

/// Whether the rig sees floor point (x, y): it projects inside the image's edge.
fn sees(rig: &Rig, x: f64, y: f64) -> bool {
    let (w, h) = (
        f64::from(rig.lens.width_px) - 0.5,
        f64::from(rig.lens.height_px) - 0.5,
    );
    rig.world_to_pixel(nalgebra::Vector3::new(x, y, 0.0))
        .is_some_and(|(u, v)| (-0.5..=w).contains(&u) && (-0.5..=h).contains(&v))
}

/// Brute-force area seen by the rig: a 1 cm grid over [-4, 8] x [-4, 4] m.
fn truth_area_m2(rig: &Rig) -> f64 {
    let step = 0.01;
    let mut n = 0u64;
    for i in -400..800 {
        for j in -400..400 {
            let (x, y) = ((f64::from(i) + 0.5) * step, (f64::from(j) + 0.5) * step);
            if sees(rig, x, y) {
                n += 1;
            }
        }
    }
    n as f64 * step * step
}

/// Brute-force overlap width: across the strip (along x) at 200 rows over the middle 80 % of
/// the rows where both see the floor, each row scanned every 0.5 mm; the narrowest.
fn truth_overlap_width_m(a: &Rig, b: &Rig) -> (f64, f64) {
    let both = |x: f64, y: f64| sees(a, x, y) && sees(b, x, y);
    let xs = || (0..2400).map(|i| 1.2 + f64::from(i) * 0.0005); // 1.2 .. 2.4 m
    let rows: Vec<f64> = (0..800)
        .map(|j| -2.0 + f64::from(j) * 0.005)
        .filter(|&y| xs().step_by(10).any(|x| both(x, y)))
        .collect();
    let (y0, y1) = (rows[0], rows[rows.len() - 1]);
    let (mut narrowest, mut widest) = (f64::INFINITY, 0.0f64);
    for k in 0..200 {
        let y = y0 + (y1 - y0) * (0.1 + 0.8 * (f64::from(k) + 0.5) / 200.0);
        let n = xs().filter(|&x| both(x, y)).count();
        let w = n as f64 * 0.0005;
        narrowest = narrowest.min(w);
        widest = widest.max(w);
    }
    (narrowest, widest)
}

fn calibrated(rig: &Rig) -> Camera {
    Camera::new(rig.lens, rig.floor_homography(), None).unwrap()
}

/// The footprint the lab loader made before: the convex hull of 16 border points a side.
fn old_hull(cam: &Camera) -> Polygon {
    Polygon::convex_hull(&cam.floor_border_m(16))
}

#[test]
fn traced_footprints_and_their_overlap_match_the_brute_force_truth() {
    let [ra, rb] = rigs();
    let (ca, cb) = (calibrated(&ra), calibrated(&rb));
    let (ta, tb) = (traced_footprint(&ca), traced_footprint(&cb));
    let (ha, hb) = (old_hull(&ca), old_hull(&cb));
    assert!(
        !ta.is_convex() && !tb.is_convex(),
        "barrel views bow inwards"
    );

    let (area_a, area_b) = (truth_area_m2(&ra), truth_area_m2(&rb));
    let (narrowest, widest) = truth_overlap_width_m(&ra, &rb);
    let new_zone = ta.intersect(&tb);
    let old_zone = ha.intersect(&hb);
    eprintln!(
        "footprint a: truth {area_a:.3} m2, traced {:.3} m2 ({} vertices), old hull {:.3} m2",
        ta.area_m2(),
        ta.vertices_m.len(),
        ha.area_m2()
    );
    eprintln!(
        "footprint b: truth {area_b:.3} m2, traced {:.3} m2 ({} vertices), old hull {:.3} m2",
        tb.area_m2(),
        tb.vertices_m.len(),
        hb.area_m2()
    );
    eprintln!(
        "overlap: truth {narrowest:.4}..{widest:.4} m wide, traced {:.4} m at its narrowest ({:.3} m2), old hull {:.4} m ({:.3} m2)",
        new_zone.min_width_m(),
        new_zone.area_m2(),
        old_zone.min_width_m(),
        old_zone.area_m2()
    );
    let rel = |x: f64, t: f64| (x - t).abs() / t;
    assert!(rel(ta.area_m2(), area_a) < 0.01, "traced a");
    assert!(rel(tb.area_m2(), area_b) < 0.01, "traced b");
    assert!(
        (new_zone.min_width_m() - narrowest).abs() < 0.01,
        "traced width"
    );
    // The old hull fails the same test.
    assert!(rel(ha.area_m2(), area_a) > 0.01 && rel(hb.area_m2(), area_b) > 0.01);
    assert!((old_zone.min_width_m() - narrowest).abs() > 0.01);
}

#[test]
fn every_traced_vertex_is_on_the_image_edge() {
    for rig in rigs() {
        let cam = calibrated(&rig);
        let fp = traced_footprint(&cam);
        for v in &fp.vertices_m {
            let (u, w) = cam.floor_to_pixel(v[0], v[1]).unwrap();
            let edge = (u + 0.5)
                .abs()
                .min((u - 639.5).abs())
                .min((w + 0.5).abs())
                .min((w - 479.5).abs());
            assert!(edge < 1e-6, "{v:?} maps to ({u}, {w})");
        }
    }
}

#[test]
fn tracing_finer_moves_the_outline_by_under_a_millimetre() {
    for rig in rigs() {
        let cam = calibrated(&rig);
        let coarse = Polygon::from_ring(&cam.floor_outline_m(1.0, 0.0005));
        let fine = Polygon::from_ring(&cam.floor_outline_m(0.25, 0.0));
        let perimeter: f64 = (0..fine.vertices_m.len())
            .map(|i| {
                let (a, b) = (
                    fine.vertices_m[i],
                    fine.vertices_m[(i + 1) % fine.vertices_m.len()],
                );
                (b[0] - a[0]).hypot(b[1] - a[1])
            })
            .sum();
        // The area between the two outlines, spread along the perimeter: their mean distance.
        let mean_gap_m = (coarse.area_m2() - fine.area_m2()).abs() / perimeter;
        assert!(mean_gap_m < 0.001, "{mean_gap_m} m");
        // Every fine vertex within 1 mm of the coarse outline.
        for &p in &fine.vertices_m {
            let d = coarse.distance_outside_m(p);
            assert!(d < 0.001, "{p:?} is {d} m outside");
        }
    }
}
