//! Several cameras into one set of points: overlap zones from the cameras' floor footprints,
//! and, inside a zone, the duplicates of one marker seen by two cameras matched by the shape
//! the points draw (Procrustes analysis, paper section 4.5) and merged into their mean.
//!
//! Two cameras never see a marker at quite the same floor point: each camera's calibration
//! has its own small error, and a marker above the floor appears displaced away from each
//! camera's centre (the parallax of eq. 8), in different directions for different cameras.
//! Within one zone that displacement is nearly the same for all the markers there, so the two
//! cameras' points draw the same shape, shifted: matching the shapes (a rigid transform fitted
//! by Procrustes, then the optimal assignment) pairs them where nearest-point matching would
//! cross pairs of markers closer together than the shift. The zone is tested with a margin, so
//! an imprecise boundary (the paper's thin-overlap failure) does not leave a duplicate unmerged.

use super::assign::{assign, FORBIDDEN};
use super::geometry::Polygon;

/// What the fusion needs to know of a camera.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraView {
    /// The camera's id (as in the lab config and the fixes).
    pub camera_id: u16,
    /// What the camera sees of the floor.
    pub footprint: Polygon,
    /// Height of the camera above the floor, metres (H of eq. 8).
    pub height_m: f64,
    /// The floor point under the camera, metres ((x3, y3) of eq. 8).
    pub floor_point_m: [f64; 2],
}

/// One detection of one camera, on the floor plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Index of the camera in the [`Fusion`]'s camera list.
    pub camera: usize,
    /// Apparent floor position, metres.
    pub position_m: [f64; 2],
    /// Marker colour class (index into the lab's colours).
    pub colour: u8,
}

/// A point after fusion: one marker, seen by one or more cameras.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedPoint {
    /// Mean of the cameras' positions, metres.
    pub position_m: [f64; 2],
    /// Colour class.
    pub colour: u8,
    /// Indices of the cameras that saw it (sorted; the first is the reference).
    pub cameras: Vec<usize>,
    /// Mean camera height, metres: with the mean floor point, the "virtual camera" for which
    /// eq. 8 holds for the mean point (exactly when the cameras hang at the same height).
    pub camera_height_m: f64,
    /// Mean floor point under the cameras, metres.
    pub camera_floor_point_m: [f64; 2],
    /// The detections it was made of (indices into the fused slice).
    pub detections: Vec<usize>,
}

/// Another camera's latest view of a marker, predicted to the capture time of the frame it
/// is matched with ([`Fusion::match_latest`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatestView {
    /// The camera (index).
    pub camera: usize,
    /// Where it saw the marker, predicted with the velocity of the track the view updated,
    /// metres (height-corrected, not moved by any zone offset).
    pub position_m: [f64; 2],
    /// Colour class.
    pub colour: u8,
    /// The track the view updated (its key), if any.
    pub track: Option<u64>,
    /// Whether that track is confirmed.
    pub confirmed: bool,
}

/// Settings of the overlap matching.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionParams {
    /// A detection this close outside a zone still counts as in it, metres.
    pub zone_margin_m: f64,
    /// Largest distance between two cameras' views of one marker, metres (calibration error
    /// plus parallax).
    pub max_offset_m: f64,
    /// Largest residual after the shapes are aligned, metres.
    pub max_residual_m: f64,
}

impl Default for FusionParams {
    fn default() -> Self {
        FusionParams {
            zone_margin_m: 0.15,
            max_offset_m: 0.35,
            max_residual_m: 0.06,
        }
    }
}

/// An overlap zone between two cameras.
#[derive(Debug, Clone, PartialEq)]
pub struct Zone {
    /// The two cameras (indices), a < b.
    pub cameras: (usize, usize),
    /// The intersection of their footprints.
    pub polygon: Polygon,
    /// The last fitted shift from b's points to a's, metres (the start of the next fit).
    offset_m: [f64; 2],
}

impl Zone {
    /// The zone's offset estimate: the shift from camera b's views to camera a's, metres.
    pub fn offset_m(&self) -> [f64; 2] {
        self.offset_m
    }
}

/// The multi-camera fusion state.
#[derive(Debug, Clone)]
pub struct Fusion {
    cameras: Vec<CameraView>,
    zones: Vec<Zone>,
    params: FusionParams,
}

/// A rigid transform on the plane: rotate by `theta_rad`, then translate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid2 {
    /// Rotation, radians.
    pub theta_rad: f64,
    /// Translation, metres.
    pub t_m: [f64; 2],
}

impl Rigid2 {
    fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.theta_rad.sin_cos();
        [
            c * p[0] - s * p[1] + self.t_m[0],
            s * p[0] + c * p[1] + self.t_m[1],
        ]
    }
}

/// The rotation and translation that best map `from` onto `to` (least squares; orthogonal
/// Procrustes without scale or reflection: a floor seen by calibrated cameras has neither).
/// `None` for fewer than one pair.
pub fn procrustes(from: &[[f64; 2]], to: &[[f64; 2]]) -> Option<Rigid2> {
    let n = from.len().min(to.len());
    if n == 0 {
        return None;
    }
    let mean = |v: &[[f64; 2]]| {
        let s = v
            .iter()
            .take(n)
            .fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
        [s[0] / n as f64, s[1] / n as f64]
    };
    let (cf, ct) = (mean(from), mean(to));
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (f, t) in from.iter().zip(to).take(n) {
        let (fx, fy) = (f[0] - cf[0], f[1] - cf[1]);
        let (tx, ty) = (t[0] - ct[0], t[1] - ct[1]);
        sxx += fx * tx + fy * ty;
        sxy += fx * ty - fy * tx;
    }
    let theta = if n >= 2 { sxy.atan2(sxx) } else { 0.0 };
    let r = Rigid2 {
        theta_rad: theta,
        t_m: [0.0, 0.0],
    }
    .apply(cf);
    Some(Rigid2 {
        theta_rad: theta,
        t_m: [ct[0] - r[0], ct[1] - r[1]],
    })
}

fn mean_shift(from: &[[f64; 2]], to: &[[f64; 2]]) -> [f64; 2] {
    let n = from.len().min(to.len()).max(1) as f64;
    let s = from.iter().zip(to).fold([0.0, 0.0], |s, (f, t)| {
        [s[0] + t[0] - f[0], s[1] + t[1] - f[1]]
    });
    [s[0] / n, s[1] / n]
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Pairs the points of two cameras that are the same markers: returns (index in `a`, index in
/// `b`) pairs. `offset_m` is the expected shift from b to a (the last fit), updated in place.
pub fn match_shapes(
    a: &[[f64; 2]],
    b: &[[f64; 2]],
    offset_m: &mut [f64; 2],
    params: &FusionParams,
) -> Vec<(usize, usize)> {
    if a.is_empty() || b.is_empty() {
        return Vec::new();
    }
    let mut transform = Rigid2 {
        theta_rad: 0.0,
        t_m: *offset_m,
    };
    let mut pairs: Vec<(usize, usize)> = Vec::new();
    for _ in 0..6 {
        let mut cost = vec![FORBIDDEN; a.len() * b.len()];
        for (i, pa) in a.iter().enumerate() {
            for (j, pb) in b.iter().enumerate() {
                let moved = transform.apply(*pb);
                // A wide gate while the shapes are being aligned; the raw offset always bounds.
                if dist(*pa, *pb) <= params.max_offset_m {
                    if let Some(c) = cost.get_mut(i * b.len() + j) {
                        *c = dist(*pa, moved).powi(2);
                    }
                }
            }
        }
        let next: Vec<(usize, usize)> = assign(&cost, a.len(), b.len())
            .into_iter()
            .enumerate()
            .filter_map(|(i, j)| j.map(|j| (i, j)))
            .collect();
        if next.is_empty() {
            return Vec::new();
        }
        let from: Vec<[f64; 2]> = next
            .iter()
            .filter_map(|&(_, j)| b.get(j).copied())
            .collect();
        let to: Vec<[f64; 2]> = next
            .iter()
            .filter_map(|&(i, _)| a.get(i).copied())
            .collect();
        if let Some(fit) = procrustes(&from, &to) {
            // Cameras on one floor are not rotated against each other by more than a few
            // degrees after calibration; a larger fitted angle means a wrong pairing: fall
            // back to the mean shift.
            transform = if fit.theta_rad.abs() <= 0.1 {
                fit
            } else {
                Rigid2 {
                    theta_rad: 0.0,
                    t_m: mean_shift(&from, &to),
                }
            };
        }
        let done = next == pairs;
        pairs = next;
        if done {
            break;
        }
    }
    // With two pairs or more the shapes check each other: keep the pairs that fit the
    // transform. A single pair has no shape: its shift must agree with the zone's last
    // (learned from shapes; zero at first), or two markers of one car, one seen by each
    // camera, would merge.
    let prior = Rigid2 {
        theta_rad: 0.0,
        t_m: *offset_m,
    };
    let check = if pairs.len() >= 2 { transform } else { prior };
    let kept: Vec<(usize, usize)> = pairs
        .into_iter()
        .filter(|&(i, j)| match (a.get(i), b.get(j)) {
            (Some(pa), Some(pb)) => dist(*pa, check.apply(*pb)) <= params.max_residual_m,
            _ => false,
        })
        .collect();
    if !kept.is_empty() {
        // The shift at the centroid of the pairs, smoothed: the start of the next cycle's fit.
        let n = kept.len() as f64;
        let s = kept
            .iter()
            .fold([0.0, 0.0], |s, &(i, j)| match (a.get(i), b.get(j)) {
                (Some(pa), Some(pb)) => [s[0] + pa[0] - pb[0], s[1] + pa[1] - pb[1]],
                _ => s,
            });
        let shift = [s[0] / n, s[1] / n];
        *offset_m = [
            0.5 * offset_m[0] + 0.5 * shift[0],
            0.5 * offset_m[1] + 0.5 * shift[1],
        ];
    }
    kept
}

impl Fusion {
    /// Fusion over these cameras: the overlap zone of every pair whose footprints meet.
    pub fn new(cameras: Vec<CameraView>, params: FusionParams) -> Fusion {
        let mut zones = Vec::new();
        for a in 0..cameras.len() {
            for b in a + 1..cameras.len() {
                if let (Some(ca), Some(cb)) = (cameras.get(a), cameras.get(b)) {
                    let polygon = ca.footprint.intersect(&cb.footprint);
                    if !polygon.is_empty() {
                        zones.push(Zone {
                            cameras: (a, b),
                            polygon,
                            offset_m: [0.0, 0.0],
                        });
                    }
                }
            }
        }
        Fusion {
            cameras,
            zones,
            params,
        }
    }

    /// The settings.
    pub fn params(&self) -> &FusionParams {
        &self.params
    }

    /// The overlap zones.
    pub fn zones(&self) -> &[Zone] {
        &self.zones
    }

    /// The cameras.
    pub fn cameras(&self) -> &[CameraView] {
        &self.cameras
    }

    /// Matches the points of one frame set (fused among its own `frame_cameras`) with the
    /// other cameras' latest views predicted to the frame's capture time, zone by zone, by
    /// shape as [`Fusion::fuse`] does (the zone's offset estimate carries over, whichever
    /// camera's frame comes). A matched point moves by half the zone's offset towards the
    /// other camera's view (the mean of the two views, as an in-step merge gives it, so the
    /// cameras' calibration offsets do not make the track zig-zag) and takes the other camera
    /// into its virtual camera. Returns, per point, the view it was matched with.
    pub fn match_latest(
        &mut self,
        points: &mut [FusedPoint],
        frame_cameras: &[usize],
        latest: &[LatestView],
    ) -> Vec<Option<LatestView>> {
        let mut out: Vec<Option<LatestView>> = vec![None; points.len()];
        let params = self.params;
        for zi in 0..self.zones.len() {
            let Some(zone) = self.zones.get(zi) else {
                continue;
            };
            let (ca, cb) = zone.cameras;
            let (mine, other, mine_is_a) =
                match (frame_cameras.contains(&ca), frame_cameras.contains(&cb)) {
                    (true, false) => (ca, cb, true),
                    (false, true) => (cb, ca, false),
                    _ => continue,
                };
            let polygon = zone.polygon.clone();
            let in_zone = |p: [f64; 2]| polygon.contains_with_margin(p, params.zone_margin_m);
            let mut colours: Vec<u8> = points.iter().map(|p| p.colour).collect();
            colours.sort_unstable();
            colours.dedup();
            for colour in colours {
                let ip: Vec<usize> = points
                    .iter()
                    .enumerate()
                    .filter(|(i, p)| {
                        p.colour == colour
                            && p.cameras == [mine]
                            && out.get(*i).is_some_and(Option::is_none)
                            && in_zone(p.position_m)
                    })
                    .map(|(i, _)| i)
                    .collect();
                let iv: Vec<&LatestView> = latest
                    .iter()
                    .filter(|v| v.camera == other && v.colour == colour && in_zone(v.position_m))
                    .collect();
                if ip.is_empty() || iv.is_empty() {
                    continue;
                }
                let pp: Vec<[f64; 2]> = ip
                    .iter()
                    .filter_map(|&i| points.get(i).map(|p| p.position_m))
                    .collect();
                let pv: Vec<[f64; 2]> = iv.iter().map(|v| v.position_m).collect();
                let Some(zone) = self.zones.get_mut(zi) else {
                    continue;
                };
                // The offset is the shift from b's views to a's.
                let pairs: Vec<(usize, usize)> = if mine_is_a {
                    match_shapes(&pp, &pv, &mut zone.offset_m, &params)
                } else {
                    match_shapes(&pv, &pp, &mut zone.offset_m, &params)
                        .into_iter()
                        .map(|(v, p)| (p, v))
                        .collect()
                };
                let off = zone.offset_m;
                let sign = if mine_is_a { -0.5 } else { 0.5 };
                for (p, v) in pairs {
                    let (Some(&pi), Some(view)) = (ip.get(p), iv.get(v)) else {
                        continue;
                    };
                    let Some(point) = points.get_mut(pi) else {
                        continue;
                    };
                    point.position_m = [
                        point.position_m[0] + sign * off[0],
                        point.position_m[1] + sign * off[1],
                    ];
                    let mut cams = vec![mine, other];
                    cams.sort_unstable();
                    let views: Vec<&CameraView> =
                        cams.iter().filter_map(|&c| self.cameras.get(c)).collect();
                    let k = views.len().max(1) as f64;
                    point.camera_height_m = views.iter().map(|v| v.height_m).sum::<f64>() / k;
                    point.camera_floor_point_m = views.iter().fold([0.0, 0.0], |s, v| {
                        [s[0] + v.floor_point_m[0] / k, s[1] + v.floor_point_m[1] / k]
                    });
                    point.cameras = cams;
                    if let Some(o) = out.get_mut(pi) {
                        *o = Some(**view);
                    }
                }
            }
        }
        out
    }

    /// One cycle: the detections of all cameras in, one point per marker out.
    pub fn fuse(&mut self, detections: &[Detection]) -> Vec<FusedPoint> {
        let n = detections.len();
        let mut parent: Vec<usize> = (0..n).collect();
        fn find(parent: &mut [usize], mut i: usize) -> usize {
            while let Some(&p) = parent.get(i) {
                if p == i {
                    break;
                }
                let gp = parent.get(p).copied().unwrap_or(p);
                if let Some(slot) = parent.get_mut(i) {
                    *slot = gp;
                }
                i = p;
            }
            i
        }
        let params = self.params;
        for zone in &mut self.zones {
            let (ca, cb) = zone.cameras;
            let colours: Vec<u8> = {
                let mut c: Vec<u8> = detections.iter().map(|d| d.colour).collect();
                c.sort_unstable();
                c.dedup();
                c
            };
            for colour in colours {
                let pick = |cam: usize| -> Vec<usize> {
                    detections
                        .iter()
                        .enumerate()
                        .filter(|(_, d)| {
                            d.camera == cam
                                && d.colour == colour
                                && zone
                                    .polygon
                                    .contains_with_margin(d.position_m, params.zone_margin_m)
                        })
                        .map(|(i, _)| i)
                        .collect()
                };
                let (ia, ib) = (pick(ca), pick(cb));
                if ia.is_empty() || ib.is_empty() {
                    continue;
                }
                let pa: Vec<[f64; 2]> = ia
                    .iter()
                    .filter_map(|&i| detections.get(i).map(|d| d.position_m))
                    .collect();
                let pb: Vec<[f64; 2]> = ib
                    .iter()
                    .filter_map(|&i| detections.get(i).map(|d| d.position_m))
                    .collect();
                for (i, j) in match_shapes(&pa, &pb, &mut zone.offset_m, &params) {
                    if let (Some(&x), Some(&y)) = (ia.get(i), ib.get(j)) {
                        let (rx, ry) = (find(&mut parent, x), find(&mut parent, y));
                        if rx != ry {
                            if let Some(slot) = parent.get_mut(ry) {
                                *slot = rx;
                            }
                        }
                    }
                }
            }
        }
        let mut groups: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
        for i in 0..n {
            let r = find(&mut parent, i);
            groups.entry(r).or_default().push(i);
        }
        let mut out = Vec::with_capacity(groups.len());
        for members in groups.values() {
            let ds: Vec<&Detection> = members.iter().filter_map(|&i| detections.get(i)).collect();
            let Some(first) = ds.first() else { continue };
            // One point per camera in a group: a camera never sees one marker twice.
            let mut cameras: Vec<usize> = ds.iter().map(|d| d.camera).collect();
            cameras.sort_unstable();
            cameras.dedup();
            let k = ds.len() as f64;
            let pos = ds.iter().fold([0.0, 0.0], |s, d| {
                [s[0] + d.position_m[0] / k, s[1] + d.position_m[1] / k]
            });
            let views: Vec<&CameraView> = cameras
                .iter()
                .filter_map(|&c| self.cameras.get(c))
                .collect();
            let kc = views.len().max(1) as f64;
            let h = views.iter().map(|v| v.height_m).sum::<f64>() / kc;
            let fp = views.iter().fold([0.0, 0.0], |s, v| {
                [
                    s[0] + v.floor_point_m[0] / kc,
                    s[1] + v.floor_point_m[1] / kc,
                ]
            });
            out.push(FusedPoint {
                position_m: pos,
                colour: first.colour,
                cameras,
                camera_height_m: h,
                camera_floor_point_m: fp,
                detections: members.clone(),
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(id: u16, x0: f64, x1: f64) -> CameraView {
        CameraView {
            camera_id: id,
            footprint: Polygon::convex_hull(&[[x0, -1.5], [x1, -1.5], [x1, 1.5], [x0, 1.5]]),
            height_m: 3.0,
            floor_point_m: [(x0 + x1) / 2.0, 0.0],
        }
    }

    #[test]
    fn procrustes_recovers_a_rigid_motion() {
        let from = [[0.0, 0.0], [0.2, 0.0], [0.1, 0.15]];
        let t = Rigid2 {
            theta_rad: 0.05,
            t_m: [0.07, -0.03],
        };
        let to: Vec<[f64; 2]> = from.iter().map(|p| t.apply(*p)).collect();
        let fit = procrustes(&from, &to).unwrap();
        assert!((fit.theta_rad - 0.05).abs() < 1e-12 && (fit.t_m[0] - 0.07).abs() < 1e-12);
        assert!(procrustes(&[], &[]).is_none());
    }

    #[test]
    fn shifted_shapes_pair_where_nearest_points_would_cross() {
        // Two markers 10 cm apart; camera b sees both shifted 8 cm along x.
        let a = [[1.0, 0.0], [1.1, 0.0]];
        let b = [[0.92, 0.0], [1.02, 0.0]];
        // Nearest neighbour would pair a[0] with b[1] (2 cm) and a[1] with nothing near.
        let mut off = [0.0, 0.0];
        let mut pairs = match_shapes(&a, &b, &mut off, &FusionParams::default());
        pairs.sort_unstable();
        assert_eq!(pairs, vec![(0, 0), (1, 1)]);
        assert!((off[0] - 0.04).abs() < 1e-9, "{off:?}"); // smoothed towards 0.08
    }

    #[test]
    fn duplicates_in_an_overlap_become_one_point() {
        let mut f = Fusion::new(
            vec![cam(1, 0.0, 3.0), cam(2, 2.6, 5.6)],
            FusionParams::default(),
        );
        assert_eq!(f.zones().len(), 1);
        let d = |camera, x: f64, y: f64| Detection {
            camera,
            position_m: [x, y],
            colour: 0,
        };
        let out = f.fuse(&[
            d(0, 2.8, 0.0),
            d(1, 2.83, 0.01),
            d(0, 1.0, 0.0),
            d(1, 4.0, 0.5),
        ]);
        assert_eq!(out.len(), 3, "{out:?}");
        let merged = out.iter().find(|p| p.cameras.len() == 2).unwrap();
        assert!((merged.position_m[0] - 2.815).abs() < 1e-9);
        assert!((merged.camera_floor_point_m[0] - 2.8).abs() < 1e-9); // (1.5 + 4.1) / 2
                                                                      // Different colours never merge.
        let out = f.fuse(&[
            d(0, 2.8, 0.0),
            Detection {
                colour: 1,
                ..d(1, 2.8, 0.0)
            },
        ]);
        assert_eq!(out.len(), 2);
    }
}
