//! Floor-plane geometry: camera footprints as polygons, their overlap zones, and the tests a
//! point needs (inside, distance outside).
//!
//! A footprint traced from a calibrated camera's image border is in general *not* convex (a
//! barrel-distorted view's border bows inwards on the floor), so every operation here takes a
//! simple polygon, convex or not: `contains` counts crossings, `intersect` is Sutherland-Hodgman
//! when both are convex (exact, and robust to shared edges) and Greiner-Hormann otherwise.

/// A simple polygon on the floor (convex or not), counter-clockwise, metres.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Polygon {
    /// Vertices, counter-clockwise, no repeat of the first.
    pub vertices_m: Vec<[f64; 2]>,
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

impl Polygon {
    /// A polygon from its vertices in boundary order (either orientation): non-finite points
    /// and repeats of the previous vertex are dropped, the result made counter-clockwise.
    /// Fewer than three vertices, or no area, give an empty polygon. The ring is taken as
    /// given (not hulled): it must not cross itself.
    pub fn from_ring(points: &[[f64; 2]]) -> Polygon {
        let mut v: Vec<[f64; 2]> = Vec::with_capacity(points.len());
        for &q in points {
            if q[0].is_finite() && q[1].is_finite() && v.last() != Some(&q) {
                v.push(q);
            }
        }
        while v.len() > 1 && v.first() == v.last() {
            v.pop();
        }
        if v.len() < 3 {
            return Polygon::default();
        }
        let mut p = Polygon { vertices_m: v };
        let a = p.area_m2();
        if a < 0.0 {
            p.vertices_m.reverse();
        } else if a == 0.0 {
            return Polygon::default();
        }
        p
    }

    /// Whether it is convex (every turn to the left, counter-clockwise).
    pub fn is_convex(&self) -> bool {
        let v = &self.vertices_m;
        let n = v.len();
        n >= 3 && (0..n).all(|i| cross(v[i], v[(i + 1) % n], v[(i + 2) % n]) >= -1e-12)
    }

    /// The convex hull of a set of points (Andrew's monotone chain); non-finite points are
    /// ignored. Fewer than three distinct points give an empty polygon.
    pub fn convex_hull(points: &[[f64; 2]]) -> Polygon {
        let mut p: Vec<[f64; 2]> = points
            .iter()
            .copied()
            .filter(|q| q[0].is_finite() && q[1].is_finite())
            .collect();
        p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        p.dedup();
        if p.len() < 3 {
            return Polygon::default();
        }
        let mut hull: Vec<[f64; 2]> = Vec::with_capacity(p.len() * 2);
        for pass in 0..2 {
            let start = hull.len();
            let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
                Box::new(p.iter())
            } else {
                Box::new(p.iter().rev())
            };
            for &q in iter {
                while hull.len() >= start + 2 {
                    let n = hull.len();
                    let (a, b) = (hull[n - 2], hull[n - 1]);
                    if cross(a, b, q) <= 0.0 {
                        hull.pop();
                    } else {
                        break;
                    }
                }
                hull.push(q);
            }
            hull.pop();
        }
        if hull.len() < 3 {
            return Polygon::default();
        }
        Polygon { vertices_m: hull }
    }

    /// The polygon scaled by `k` about `centre` (vertices c + (v - c) k): a camera's floor
    /// footprint seen at a height h above the floor is its footprint scaled by (H - h)/H about
    /// the camera's floor point.
    pub fn scaled_about(&self, centre: [f64; 2], k: f64) -> Polygon {
        if !(k.is_finite() && k > 0.0) {
            return Polygon::default();
        }
        Polygon {
            vertices_m: self
                .vertices_m
                .iter()
                .map(|v| {
                    [
                        centre[0] + (v[0] - centre[0]) * k,
                        centre[1] + (v[1] - centre[1]) * k,
                    ]
                })
                .collect(),
        }
    }

    /// True for a polygon with no area.
    pub fn is_empty(&self) -> bool {
        self.vertices_m.len() < 3 || self.area_m2() <= 0.0
    }

    /// Area, m².
    pub fn area_m2(&self) -> f64 {
        let v = &self.vertices_m;
        let n = v.len();
        if n < 3 {
            return 0.0;
        }
        let mut s = 0.0;
        for i in 0..n {
            let (a, b) = (v[i], v[(i + 1) % n]);
            s += a[0] * b[1] - b[0] * a[1];
        }
        s / 2.0
    }

    fn edges(&self) -> impl Iterator<Item = ([f64; 2], [f64; 2])> + '_ {
        let n = self.vertices_m.len();
        (0..n).map(move |i| (self.vertices_m[i], self.vertices_m[(i + 1) % n]))
    }

    /// Whether `p` is inside or on the boundary.
    pub fn contains(&self, p: [f64; 2]) -> bool {
        if self.is_empty() || !(p[0].is_finite() && p[1].is_finite()) {
            return false;
        }
        // Crossing number (any simple polygon), with the boundary counted in.
        let mut inside = false;
        for (a, b) in self.edges() {
            if segment_distance(p, a, b) <= 1e-12 {
                return true;
            }
            if (a[1] > p[1]) != (b[1] > p[1]) {
                let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
                if x > p[0] {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// 0 inside; otherwise the distance from `p` to the polygon, metres.
    pub fn distance_outside_m(&self, p: [f64; 2]) -> f64 {
        if self.is_empty() {
            return f64::INFINITY;
        }
        if self.contains(p) {
            return 0.0;
        }
        self.edges()
            .map(|(a, b)| segment_distance(p, a, b))
            .fold(f64::INFINITY, f64::min)
    }

    /// Whether `p` is inside, or outside by at most `margin_m`.
    pub fn contains_with_margin(&self, p: [f64; 2], margin_m: f64) -> bool {
        self.distance_outside_m(p) <= margin_m
    }

    /// The intersection with another polygon; empty if none. Both convex: Sutherland-Hodgman.
    /// Otherwise Greiner-Hormann on the two simple polygons; when the intersection falls in
    /// several pieces, the largest (an overlap zone is one region).
    pub fn intersect(&self, other: &Polygon) -> Polygon {
        if self.is_empty() || other.is_empty() {
            return Polygon::default();
        }
        if !(self.is_convex() && other.is_convex()) {
            return general_intersection(self, other);
        }
        let mut out = self.vertices_m.clone();
        for (a, b) in other.edges() {
            let input = std::mem::take(&mut out);
            let n = input.len();
            for i in 0..n {
                let cur = input[i];
                let prev = input[(i + n - 1) % n];
                let cur_in = cross(a, b, cur) >= 0.0;
                let prev_in = cross(a, b, prev) >= 0.0;
                if cur_in {
                    if !prev_in {
                        if let Some(x) = line_intersection(prev, cur, a, b) {
                            out.push(x);
                        }
                    }
                    out.push(cur);
                } else if prev_in {
                    if let Some(x) = line_intersection(prev, cur, a, b) {
                        out.push(x);
                    }
                }
            }
            if out.is_empty() {
                return Polygon::default();
            }
        }
        Polygon::convex_hull(&out)
    }

    /// The polygon shrunk by `d_m` on every side (grown for negative `d_m`: the edges move
    /// out and the corners stay sharp). Empty if it shrinks away.
    pub fn inset(&self, d_m: f64) -> Polygon {
        if self.is_empty() || !d_m.is_finite() {
            return Polygon::default();
        }
        // Each edge's line moved along its inward normal; the new corners are where
        // neighbouring lines meet.
        let n = self.vertices_m.len();
        let lines: Vec<([f64; 2], [f64; 2])> = self
            .edges()
            .map(|(a, b)| {
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                let len = (dx * dx + dy * dy).sqrt().max(1e-300);
                let (nx, ny) = (-dy / len * d_m, dx / len * d_m); // inward for CCW
                ([a[0] + nx, a[1] + ny], [b[0] + nx, b[1] + ny])
            })
            .collect();
        let mut pts = Vec::with_capacity(n);
        for i in 0..n {
            let (p1, p2) = lines[(i + n - 1) % n];
            let (q1, q2) = lines[i];
            if let Some(x) = line_intersection(p1, p2, q1, q2) {
                pts.push(x);
            }
        }
        let out = if self.is_convex() {
            Polygon::convex_hull(&pts)
        } else {
            Polygon::from_ring(&pts)
        };
        // A shrink past the middle turns the polygon inside out: its area must shrink.
        if d_m > 0.0 && out.area_m2() >= self.area_m2() {
            return Polygon::default();
        }
        out
    }

    /// Width of the polygon across its narrowest direction, metres: how "thin" an overlap zone
    /// is. Convex: rotating calipers over the edge normals. Not convex (the zone between two
    /// distorted views, narrower in its middle than at its ends): the shortest chord along the
    /// narrowest direction of its hull, over the middle 80 % of its length (its ends, where
    /// the footprints' far edges cut it, left out), 400 chords.
    pub fn min_width_m(&self) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        if !self.is_convex() {
            return self.narrowest_chord_m();
        }
        self.calipers_width_m()
    }

    fn narrowest_chord_m(&self) -> f64 {
        let hull = Polygon::convex_hull(&self.vertices_m);
        let Some((a, b)) = hull.edges().min_by(|x, y| {
            hull.edge_depth(x.0, x.1)
                .total_cmp(&hull.edge_depth(y.0, y.1))
        }) else {
            return 0.0;
        };
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if len <= 0.0 {
            return 0.0;
        }
        let e = [(b[0] - a[0]) / len, (b[1] - a[1]) / len]; // along the zone
        let along = |p: [f64; 2]| p[0] * e[0] + p[1] * e[1];
        let across = |p: [f64; 2]| -p[0] * e[1] + p[1] * e[0];
        let (s0, s1) = self
            .vertices_m
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &p| {
                (lo.min(along(p)), hi.max(along(p)))
            });
        let n = 400;
        let mut best = f64::INFINITY;
        for k in 0..n {
            let s = s0 + (s1 - s0) * (0.1 + 0.8 * (f64::from(k) + 0.5) / f64::from(n));
            let mut xs: Vec<f64> = Vec::new();
            for (p, q) in self.edges() {
                let (sp, sq) = (along(p), along(q));
                if (sp > s) != (sq > s) {
                    let t = (s - sp) / (sq - sp);
                    xs.push(across(p) + t * (across(q) - across(p)));
                }
            }
            xs.sort_by(f64::total_cmp);
            let chord: f64 = xs.chunks_exact(2).map(|c| c[1] - c[0]).sum();
            if chord > 0.0 {
                best = best.min(chord);
            }
        }
        if best.is_finite() {
            best
        } else {
            0.0
        }
    }

    fn edge_depth(&self, a: [f64; 2], b: [f64; 2]) -> f64 {
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        if len == 0.0 {
            return f64::INFINITY;
        }
        self.vertices_m
            .iter()
            .map(|&p| cross(a, b, p) / len)
            .fold(0.0, f64::max)
    }

    fn calipers_width_m(&self) -> f64 {
        self.edges()
            .map(|(a, b)| {
                let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
                if len == 0.0 {
                    return f64::INFINITY;
                }
                self.vertices_m
                    .iter()
                    .map(|&p| cross(a, b, p) / len)
                    .fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min)
    }
}

/// One vertex of a Greiner-Hormann list: a polygon vertex, or a crossing (`Some(k)`: the k-th
/// crossing, entering the other polygon or leaving it).
#[derive(Clone, Copy)]
struct GhNode {
    p: [f64; 2],
    crossing: Option<usize>,
    entry: bool,
}

/// The crossings of two polygons' boundaries: (edge of a, t along it, edge of b, t along it,
/// point). `None` for a degenerate meeting (a vertex on the other's boundary, collinear
/// edges), which the caller removes by nudging.
#[allow(clippy::type_complexity)]
fn crossings(a: &Polygon, b: &Polygon) -> Option<Vec<(usize, f64, usize, f64, [f64; 2])>> {
    const EPS: f64 = 1e-10;
    let mut out = Vec::new();
    for (i, (p1, p2)) in a.edges().enumerate() {
        for (j, (q1, q2)) in b.edges().enumerate() {
            let d1 = [p2[0] - p1[0], p2[1] - p1[1]];
            let d2 = [q2[0] - q1[0], q2[1] - q1[1]];
            let den = d1[0] * d2[1] - d1[1] * d2[0];
            let w = [q1[0] - p1[0], q1[1] - p1[1]];
            let scale = (d1[0].hypot(d1[1]) * d2[0].hypot(d2[1])).max(1e-300);
            if den.abs() <= 1e-12 * scale {
                // Parallel: degenerate only if collinear and overlapping.
                let off = (w[0] * d1[1] - w[1] * d1[0]).abs() / d1[0].hypot(d1[1]).max(1e-300);
                if off < 1e-9
                    && segment_distance(q1, p1, p2).min(segment_distance(q2, p1, p2)) < 1e-9
                {
                    return None;
                }
                continue;
            }
            let t = (w[0] * d2[1] - w[1] * d2[0]) / den;
            let u = (w[0] * d1[1] - w[1] * d1[0]) / den;
            let ta = (-EPS..=1.0 + EPS).contains(&t);
            let tb = (-EPS..=1.0 + EPS).contains(&u);
            if ta && tb {
                if !(EPS..=1.0 - EPS).contains(&t) || !(EPS..=1.0 - EPS).contains(&u) {
                    return None;
                }
                out.push((i, t, j, u, [p1[0] + t * d1[0], p1[1] + t * d1[1]]));
            }
        }
    }
    Some(out)
}

/// The intersection of two simple polygons (Greiner-Hormann), the largest piece. A degenerate
/// meeting is removed by moving `a` by a few nanometres (well below any footprint's precision).
fn general_intersection(a: &Polygon, b: &Polygon) -> Polygon {
    for attempt in 0..8u32 {
        let shift = if attempt == 0 {
            [0.0, 0.0]
        } else {
            let k = 1e-8 * f64::from(attempt);
            [k * 0.754_877_666, k * 0.569_840_291]
        };
        let moved = Polygon {
            vertices_m: a
                .vertices_m
                .iter()
                .map(|v| [v[0] + shift[0], v[1] + shift[1]])
                .collect(),
        };
        if let Some(x) = crossings(&moved, b) {
            return greiner_hormann(&moved, b, &x);
        }
    }
    Polygon::default()
}

#[allow(clippy::type_complexity)]
fn greiner_hormann(a: &Polygon, b: &Polygon, x: &[(usize, f64, usize, f64, [f64; 2])]) -> Polygon {
    if x.is_empty() {
        if b.contains(a.vertices_m[0]) {
            return a.clone();
        }
        if a.contains(b.vertices_m[0]) {
            return b.clone();
        }
        return Polygon::default();
    }
    // Each polygon's vertices with the crossings inserted in order along its edges.
    let build = |poly: &Polygon, other: &Polygon, edge_of: &dyn Fn(usize) -> (usize, f64)| {
        let mut per_edge: Vec<Vec<(f64, usize)>> = vec![Vec::new(); poly.vertices_m.len()];
        for k in 0..x.len() {
            let (e, t) = edge_of(k);
            per_edge[e].push((t, k));
        }
        let mut list = Vec::new();
        for (i, &v) in poly.vertices_m.iter().enumerate() {
            list.push(GhNode {
                p: v,
                crossing: None,
                entry: false,
            });
            per_edge[i].sort_by(|p, q| p.0.total_cmp(&q.0));
            for &(_, k) in &per_edge[i] {
                list.push(GhNode {
                    p: x[k].4,
                    crossing: Some(k),
                    entry: false,
                });
            }
        }
        // Entry or exit: alternate, starting from whether the first vertex is inside.
        let mut inside = other.contains(poly.vertices_m[0]);
        for n in list.iter_mut() {
            if n.crossing.is_some() {
                n.entry = !inside;
                inside = !inside;
            }
        }
        list
    };
    let la = build(a, b, &|k| (x[k].0, x[k].1));
    let lb = build(b, a, &|k| (x[k].2, x[k].3));
    let lists = [la, lb];
    // Where crossing k sits in each list.
    let mut at = vec![[0usize; 2]; x.len()];
    for (l, list) in lists.iter().enumerate() {
        for (i, n) in list.iter().enumerate() {
            if let Some(k) = n.crossing {
                at[k][l] = i;
            }
        }
    }
    let mut visited = vec![false; x.len()];
    let mut best = Polygon::default();
    while let Some(start) = visited.iter().position(|v| !v) {
        let mut ring = Vec::new();
        let (mut l, mut i) = (0usize, at[start][0]);
        let mut guard = 0usize;
        let limit = 4 * (lists[0].len() + lists[1].len()) + 8;
        while let Some(k) = lists[l][i].crossing {
            visited[k] = true;
            ring.push(lists[l][i].p);
            let forward = lists[l][i].entry;
            let n = lists[l].len();
            loop {
                i = if forward {
                    (i + 1) % n
                } else {
                    (i + n - 1) % n
                };
                guard += 1;
                if lists[l][i].crossing.is_some() || guard > limit {
                    break;
                }
                ring.push(lists[l][i].p);
            }
            let Some(k2) = lists[l][i].crossing else {
                break;
            };
            if k2 == start || guard > limit {
                break;
            }
            l = 1 - l;
            i = at[k2][l];
        }
        let piece = Polygon::from_ring(&ring);
        if piece.area_m2() > best.area_m2() {
            best = piece;
        }
    }
    best
}

fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (cx, cy) = (a[0] + t * dx, a[1] + t * dy);
    ((p[0] - cx).powi(2) + (p[1] - cy).powi(2)).sqrt()
}

fn line_intersection(p1: [f64; 2], p2: [f64; 2], a: [f64; 2], b: [f64; 2]) -> Option<[f64; 2]> {
    let d1 = [p2[0] - p1[0], p2[1] - p1[1]];
    let d2 = [b[0] - a[0], b[1] - a[1]];
    let den = d1[0] * d2[1] - d1[1] * d2[0];
    if den.abs() < 1e-15 {
        return None;
    }
    let t = ((a[0] - p1[0]) * d2[1] - (a[1] - p1[1]) * d2[0]) / den;
    Some([p1[0] + t * d1[0], p1[1] + t * d1[1]])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Polygon {
        Polygon::convex_hull(&[[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    }

    #[test]
    fn hull_area_contains_distance() {
        let p = Polygon::convex_hull(&[[0.0, 0.0], [2.0, 0.0], [1.0, 0.5], [2.0, 1.0], [0.0, 1.0]]);
        assert_eq!(p.vertices_m.len(), 4);
        assert!((p.area_m2() - 2.0).abs() < 1e-12);
        assert!(p.contains([1.0, 0.5]) && !p.contains([2.1, 0.5]));
        assert!((p.distance_outside_m([3.0, 0.5]) - 1.0).abs() < 1e-12);
        assert!(p.contains_with_margin([2.05, 0.5], 0.1));
        assert!(Polygon::convex_hull(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).is_empty());
        assert!(Polygon::convex_hull(&[[f64::NAN, 0.0]]).is_empty());
    }

    #[test]
    fn intersection_of_overlapping_rectangles() {
        let a = rect(0.0, 0.0, 3.0, 2.0);
        let b = rect(2.5, -1.0, 6.0, 3.0);
        let z = a.intersect(&b);
        assert!((z.area_m2() - 1.0).abs() < 1e-9, "{z:?}");
        assert!((z.min_width_m() - 0.5).abs() < 1e-9);
        assert!(a.intersect(&rect(4.0, 0.0, 5.0, 1.0)).is_empty());
        let small = a.inset(0.5);
        assert!((small.area_m2() - 2.0 * 1.0).abs() < 1e-9, "{small:?}");
        assert!((a.inset(-0.5).area_m2() - 4.0 * 3.0).abs() < 1e-9);
        assert!(a.inset(1.5).is_empty());
    }

    /// A star-shaped (not convex) polygon: radius r0 (1 + a cos(k phi)) about c.
    fn star(c: [f64; 2], r0: f64, a: f64, k: f64, phase: f64) -> Polygon {
        let pts: Vec<[f64; 2]> = (0..240)
            .map(|i| {
                let phi = f64::from(i) / 240.0 * std::f64::consts::TAU;
                let r = r0 * (1.0 + a * (k * phi + phase).cos());
                [c[0] + r * phi.cos(), c[1] + r * phi.sin()]
            })
            .collect();
        Polygon::from_ring(&pts)
    }

    #[test]
    fn non_convex_intersection_matches_a_grid_count() {
        let a = star([0.0, 0.0], 1.0, 0.3, 5.0, 0.0);
        let b = star([0.9, 0.3], 0.9, 0.25, 4.0, 0.7);
        assert!(!a.is_convex() && !b.is_convex());
        let z = a.intersect(&b);
        // Brute force: the grid points inside both.
        let step = 0.008;
        let mut n = 0u64;
        for i in -250..=300 {
            for j in -250..=300 {
                let p = [f64::from(i) * step, f64::from(j) * step];
                if a.contains(p) && b.contains(p) {
                    n += 1;
                }
            }
        }
        let truth = n as f64 * step * step;
        assert!(
            (z.area_m2() - truth).abs() < 0.01 * truth,
            "{} vs {truth}",
            z.area_m2()
        );
        // Crossing-number containment against the convex test on a convex polygon.
        let r = rect(0.0, 0.0, 3.0, 2.0);
        assert!(r.contains([3.0, 1.0]) && r.contains([1.0, 1.0]) && !r.contains([3.01, 1.0]));
        // One inside the other, and disjoint.
        let small = star([0.0, 0.0], 0.2, 0.2, 5.0, 0.0);
        assert!((a.intersect(&small).area_m2() - small.area_m2()).abs() < 1e-12);
        assert!((small.intersect(&a).area_m2() - small.area_m2()).abs() < 1e-12);
        assert!(a
            .intersect(&star([5.0, 0.0], 0.5, 0.2, 3.0, 0.0))
            .is_empty());
    }

    #[test]
    fn an_hourglass_is_measured_at_its_neck() {
        // A strip 3 m long, 0.2 m wide at its ends and 0.1 m in its middle.
        let mut left = Vec::new();
        let mut right = Vec::new();
        for i in 0..=60 {
            let y = -1.5 + f64::from(i) * 0.05;
            let half = 0.05 + 0.05 * (y / 1.5).powi(2);
            left.push([-half, y]);
            right.push([half, y]);
        }
        right.reverse();
        left.extend(right);
        let h = Polygon::from_ring(&left);
        assert!(!h.is_convex());
        assert!((h.min_width_m() - 0.1).abs() < 1e-3, "{}", h.min_width_m());
        // Its hull is 0.2 m wide: what the convex measure says.
        let hull = Polygon::convex_hull(&h.vertices_m);
        assert!((hull.min_width_m() - 0.2).abs() < 1e-9);
    }

    #[test]
    fn non_convex_intersections_with_shared_edges_and_vertices() {
        let l = Polygon::from_ring(&[
            [0.0, 0.0],
            [2.0, 0.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 2.0],
            [0.0, 2.0],
        ]);
        assert!(!l.is_convex() && (l.area_m2() - 3.0).abs() < 1e-12);
        // Clockwise input comes out counter-clockwise.
        let mut cw = l.vertices_m.clone();
        cw.reverse();
        assert!((Polygon::from_ring(&cw).area_m2() - 3.0).abs() < 1e-12);
        assert!(l.contains([0.5, 1.5]) && !l.contains([1.5, 1.5]) && l.contains([1.0, 1.5]));
        // Crossing edges: two pieces of the L inside the square.
        let z = l.intersect(&rect(0.5, 0.5, 1.5, 1.5));
        assert!((z.area_m2() - 0.75).abs() < 1e-9, "{z:?}");
        // A shared vertex and collinear edges (removed by a nanometre nudge).
        for (r, want) in [
            (rect(1.0, 0.0, 3.0, 1.0), 1.0),
            (rect(0.0, 0.0, 2.0, 2.0), 3.0),
            (rect(0.0, 0.0, 1.0, 2.0), 2.0),
        ] {
            let z = l.intersect(&r);
            assert!((z.area_m2() - want).abs() < 1e-6, "{r:?}: {z:?}");
            let z = r.intersect(&l);
            assert!((z.area_m2() - want).abs() < 1e-6, "{r:?} (swapped): {z:?}");
        }
        assert!(l.intersect(&rect(1.5, 1.5, 3.0, 3.0)).is_empty());
    }
}
