//! One localization cycle, sans-IO: the detections of every camera (apparent floor points)
//! are corrected for the declared height of their colour's markers (eq. 8 inverted, with
//! each camera's own H and floor point), fused across overlap zones, and tracked. The output
//! is what the server streams: one [`Fix`] per confirmed marker.
//!
//! Markers at a height the lab does not declare (a drone's, whose altitude changes) are seen
//! by each camera at another apparent floor point (parallax: a marker 1 m up under a camera
//! 3 m high appears 1.5 times as far from the camera's floor point as it is), so two cameras'
//! views of one flying marker can be a metre apart in an overlap, and the track would jump
//! when the marker passes from one camera to the next. When the marker's height is known
//! ([`Pipeline::set_marker_height`]: the server feeds each drone's altimeter from its
//! telemetry), a detection near the predicted position of that marker is corrected for it
//! before fusion, so the cameras agree and the tracker works on the true floor position; the
//! fix then goes out as the apparent floor point of its (virtual) camera
//! ([`Fix::apparent_position_m`]), so that the drone's own eq. 8, with its fresher altimeter,
//! gives the position back.

use super::fuse::{CameraView, Detection, Fusion, FusionParams, LatestView};

use super::tracker::{DeclaredMarker, Link, Measurement, TrackState, Tracker, TrackerParams};
use std::collections::HashMap;

/// How old another camera's latest views may be to be matched with a frame, microseconds
/// (older: that camera stalled, its views say nothing of this instant).
pub const LATEST_VIEW_MAX_AGE_US: u64 = 100_000;

/// One camera's view of a marker in its latest frame.
#[derive(Debug, Clone, Copy, PartialEq)]
struct StoredView {
    position_m: [f64; 2],
    colour: u8,
    track: Option<u64>,
    velocity_m_s: [f64; 2],
    captured_us: u64,
}

/// A localized marker: a confirmed track at its newest measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct Fix {
    /// The track (its position and velocity at its newest measurement).
    pub track: TrackState,
    /// The capture time of its newest measurement, microseconds on the frames' clock (the
    /// server's: [`crate::schedule::ServerTime`]).
    pub timestamp_us: u64,
    /// Whether a camera saw it in this frame (a tick's fixes: since the previous tick; false:
    /// not measured, its newest measurement is older).
    pub seen: bool,
    /// The cameras that saw it (ids), the first the reference.
    pub camera_ids: Vec<u16>,
    /// Height of the (virtual) camera, metres, for eq. 8 onboard.
    pub camera_height_m: f64,
    /// Floor point under the (virtual) camera, metres.
    pub camera_floor_point_m: [f64; 2],
    /// The height the position was corrected for, metres (0: on the floor plane).
    pub assumed_height_m: f64,
    /// The height of a marker known at run time (a drone's altitude) that its detections were
    /// corrected for, metres: the fix is then sent as [`Fix::apparent_position_m`].
    pub live_height_m: Option<f64>,
    /// A depth camera's measurement this cycle: the floor point under the marker and its
    /// height, metres. `None`: no depth camera measured it (an RGB camera, a miss, or no depth
    /// at the marker: its height is unknown and the track carries on with the uncorrected 2D
    /// position, paper section 7.4).
    pub measured_3d_m: Option<[f64; 3]>,
}

impl Fix {
    /// The position to send: the tracked position, or for a marker corrected for its live
    /// height, the floor point its (virtual) camera sees it at (eq. 8 the other way round), for
    /// the drone to correct with its own altimeter.
    pub fn apparent_position_m(&self) -> [f64; 2] {
        match self.live_height_m {
            Some(h) => apparent_floor_point(
                self.track.position_m,
                self.camera_floor_point_m,
                self.camera_height_m,
                h,
            ),
            None => self.track.position_m,
        }
    }
}

/// One camera's view of a marker: the apparent floor point, the camera's floor point and its
/// height, metres.
pub type View = ([f64; 2], [f64; 2], f64);

/// The height at which the views of one marker by several cameras agree: each view is an
/// apparent floor point p with its camera's floor point c and height H; corrected for a height
/// h it is p - h (p - c)/H, and the views agree where their spread is least (a least-squares
/// line search, closed form). `None` with fewer than two cameras' views, without baseline
/// (the cameras see it from the same side alike), when the views do not agree at any height
/// within 5 cm, or when the height is not between the floor and the lowest camera.
pub fn stereo_height_m(views: &[View]) -> Option<f64> {
    let n = views.len();
    if n < 2 || views.iter().any(|v| !(v.2.is_finite() && v.2 > 0.0)) {
        return None;
    }
    let u: Vec<[f64; 2]> = views
        .iter()
        .map(|(p, c, h)| [(p[0] - c[0]) / h, (p[1] - c[1]) / h])
        .collect();
    let mean = |f: &dyn Fn(usize) -> [f64; 2]| {
        let mut m = [0.0, 0.0];
        for i in 0..n {
            let v = f(i);
            m[0] += v[0] / n as f64;
            m[1] += v[1] / n as f64;
        }
        m
    };
    let pm = mean(&|i| views[i].0);
    let um = mean(&|i| u[i]);
    let (mut ab, mut bb) = (0.0, 0.0);
    for i in 0..n {
        let a = [views[i].0[0] - pm[0], views[i].0[1] - pm[1]];
        let b = [u[i][0] - um[0], u[i][1] - um[1]];
        ab += a[0] * b[0] + a[1] * b[1];
        bb += b[0] * b[0] + b[1] * b[1];
    }
    if bb < 1e-6 {
        return None;
    }
    let h = ab / bb;
    let lowest = views.iter().map(|v| v.2).fold(f64::INFINITY, f64::min);
    if !(h.is_finite() && h > -0.05 && h < lowest - 0.1) {
        return None;
    }
    let mut ss = 0.0;
    for i in 0..n {
        let a = [views[i].0[0] - pm[0], views[i].0[1] - pm[1]];
        let b = [u[i][0] - um[0], u[i][1] - um[1]];
        ss += (a[0] - h * b[0]).powi(2) + (a[1] - h * b[1]).powi(2);
    }
    ((ss / n as f64).sqrt() <= 0.05).then_some(h.max(0.0))
}

/// Where a camera `camera_h_m` high over `camera_floor_m` sees a marker `height_m` above the
/// floor point `true_m`: the inverse of [`correct_height`].
pub fn apparent_floor_point(
    true_m: [f64; 2],
    camera_floor_m: [f64; 2],
    camera_h_m: f64,
    height_m: f64,
) -> [f64; 2] {
    adis_common::height::apparent(true_m, height_m, camera_h_m, camera_floor_m).unwrap_or(true_m)
}

/// A depth camera's detection: the uncorrected floor position the tracker gets, and the
/// depth result where the camera had depth at the marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthDetection {
    /// Camera, colour and the uncorrected (apparent) floor position, as eq. 6 gives it.
    pub detection: Detection,
    /// The floor point under the marker and its height (eqs. 10 and 7), metres; `None`:
    /// no depth at the marker.
    pub measured_3d_m: Option<[f64; 3]>,
}

/// The localization core.
#[derive(Debug, Clone)]
pub struct Pipeline {
    fusion: Fusion,
    tracker: Tracker,
    /// Declared marker height per colour class, metres.
    colour_height_m: Vec<f64>,
    /// Heights known at run time, per marker id, metres.
    live_height_m: std::collections::HashMap<u16, f64>,
    /// Live-height markers whose track already follows corrected positions (the others are
    /// moved there at their next detection).
    corrected_tracks: std::collections::HashSet<u16>,
    /// Each camera's views in its latest frame.
    latest: Vec<Vec<StoredView>>,
    /// Each confirmed track's fix at its newest measurement, by track key.
    last_fix: HashMap<u64, Fix>,
    /// Detections dropped as a second view of a confirmed marker (identity safety).
    second_views: u64,
}

/// How far from a marker's predicted position a detection corrected for that marker's live
/// height may be to count as that marker's, metres.
pub const LIVE_HEIGHT_GATE_M: f64 = 0.5;

/// Undoes the parallax of a marker `height_m` above the floor seen by a camera `camera_h_m`
/// high over `camera_floor_m`: eq. 8, x = x3 + (x' - x3)(H - h)/H.
pub fn correct_height(
    apparent_m: [f64; 2],
    camera_floor_m: [f64; 2],
    camera_h_m: f64,
    height_m: f64,
) -> [f64; 2] {
    adis_common::height::correct(apparent_m, height_m, camera_h_m, camera_floor_m)
        .unwrap_or(apparent_m)
}

impl Pipeline {
    /// A pipeline over these cameras and declared markers.
    pub fn new(
        cameras: Vec<CameraView>,
        fusion: FusionParams,
        tracker: TrackerParams,
        declared: Vec<DeclaredMarker>,
        colour_height_m: Vec<f64>,
    ) -> Pipeline {
        Pipeline {
            fusion: Fusion::new(cameras, fusion),
            tracker: Tracker::new(tracker, declared),
            colour_height_m,
            live_height_m: std::collections::HashMap::new(),
            corrected_tracks: std::collections::HashSet::new(),
            latest: Vec::new(),
            last_fix: HashMap::new(),
            second_views: 0,
        }
    }

    /// Sets the height of marker `id` known at run time (a drone's altitude from its
    /// telemetry), metres; `None` forgets it (stale telemetry: the detections are taken at
    /// their colour's declared height again).
    pub fn set_marker_height(&mut self, id: u16, height_m: Option<f64>) {
        match height_m.filter(|h| h.is_finite() && *h >= 0.0) {
            Some(h) => {
                self.live_height_m.insert(id, h);
            }
            None => {
                self.live_height_m.remove(&id);
                self.corrected_tracks.remove(&id);
            }
        }
    }

    /// The fusion (cameras and overlap zones).
    pub fn fusion(&self) -> &Fusion {
        &self.fusion
    }

    /// The tracker.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// A frame of every camera at once at `t_us` (an in-step set: cameras synchronized, or
    /// a simulation). Returns the confirmed tracks' fixes.
    pub fn step(&mut self, t_us: u64, detections: &[Detection]) -> Vec<Fix> {
        self.step_depth(t_us, detections, &[])
    }

    /// [`Pipeline::step`] with depth cameras' detections too. RGB detections are corrected
    /// for their colour's declared height; depth detections reach the tracker with their
    /// uncorrected position whether or not they have depth (so a depth dropout is no jump for
    /// the tracker: paper section 7.4), and their 3D result rides along to the fix.
    pub fn step_depth(
        &mut self,
        t_us: u64,
        detections: &[Detection],
        depth: &[DepthDetection],
    ) -> Vec<Fix> {
        let all: Vec<usize> = (0..self.fusion.cameras().len()).collect();
        self.frame_set(t_us, &all, detections, depth)
    }

    /// One camera's frame captured at `t_us` (frames come in capture-time order: the
    /// server's reorder buffer, [`crate::schedule`]). Returns the confirmed tracks' fixes.
    pub fn frame(&mut self, t_us: u64, camera: usize, detections: &[Detection]) -> Vec<Fix> {
        self.frame_set(t_us, &[camera], detections, &[])
    }

    /// Detections dropped so far as a second view of a confirmed marker (seen at the same
    /// instant by another camera, not matched by shape: not a new marker).
    pub fn second_views(&self) -> u64 {
        self.second_views
    }

    /// The confirmed tracks' fixes as they stand, each at its newest measurement; `seen`
    /// when measured after `since_us`.
    pub fn current_fixes(&self, since_us: Option<u64>) -> Vec<Fix> {
        let cams = self.fusion.cameras();
        self.tracker
            .confirmed()
            .into_iter()
            .map(|track| {
                let seen = since_us.is_none_or(|s| track.updated_us > s);
                match self.last_fix.get(&track.key) {
                    Some(f) => Fix {
                        track,
                        timestamp_us: track.updated_us,
                        seen,
                        ..f.clone()
                    },
                    None => {
                        let c = nearest_camera(cams, track.position_m);
                        Fix {
                            track,
                            timestamp_us: track.updated_us,
                            seen,
                            camera_ids: c.map(|c| vec![c.camera_id]).unwrap_or_default(),
                            camera_height_m: c.map_or(0.0, |c| c.height_m),
                            camera_floor_point_m: c.map_or([0.0, 0.0], |c| c.floor_point_m),
                            assumed_height_m: self
                                .colour_height_m
                                .get(usize::from(track.colour))
                                .copied()
                                .unwrap_or(0.0),
                            live_height_m: None,
                            measured_3d_m: None,
                        }
                    }
                }
            })
            .collect()
    }

    /// A set of frames captured at the same instant `t_us` by `frame_cameras` (one camera,
    /// or several in step): height correction, fusion among the set's cameras and with the
    /// other cameras' latest views predicted to `t_us`, tracking.
    pub fn frame_set(
        &mut self,
        t_us: u64,
        frame_cameras: &[usize],
        detections: &[Detection],
        depth: &[DepthDetection],
    ) -> Vec<Fix> {
        // Markers of known live height, where the tracker expects them.
        let live: Vec<(u16, u8, [f64; 2], f64)> = if self.live_height_m.is_empty() {
            Vec::new()
        } else {
            self.tracker
                .predictions(t_us)
                .into_iter()
                .filter_map(|(id, colour, p)| {
                    self.live_height_m.get(&id).map(|h| (id, colour, p, *h))
                })
                .collect()
        };
        // A live track that still follows apparent positions is matched on the detection as
        // it is, then moved to the corrected position.
        self.corrected_tracks
            .retain(|id| live.iter().any(|l| l.0 == *id));
        let corrected_tracks = &self.corrected_tracks;
        let cams = self.fusion.cameras();
        // Each detection, with the live marker it is (kept raw, corrected below) or corrected
        // for its colour's declared height.
        let staged: Vec<(Detection, Option<u16>)> = detections
            .iter()
            .filter(|d| d.position_m.iter().all(|v| v.is_finite()))
            .filter_map(|d| {
                let cam = cams.get(d.camera)?;
                // The live marker this detection is: corrected for that marker's height (or
                // as it is, for a track not yet switched), it lands near its prediction.
                let nearest = live
                    .iter()
                    .filter(|l| l.1 == d.colour)
                    .map(|l| {
                        let q = correct_height(d.position_m, cam.floor_point_m, cam.height_m, l.3);
                        let cmp = if corrected_tracks.contains(&l.0) {
                            q
                        } else {
                            d.position_m
                        };
                        ((cmp[0] - l.2[0]).hypot(cmp[1] - l.2[1]), l.0)
                    })
                    .filter(|(e, _)| *e <= LIVE_HEIGHT_GATE_M)
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                if let Some((_, id)) = nearest {
                    return Some((*d, Some(id)));
                }
                let h = self
                    .colour_height_m
                    .get(usize::from(d.colour))
                    .copied()
                    .unwrap_or(0.0);
                Some((
                    Detection {
                        position_m: correct_height(
                            d.position_m,
                            cam.floor_point_m,
                            cam.height_m,
                            h,
                        ),
                        ..*d
                    },
                    None,
                ))
            })
            .collect();
        // A live marker seen by two cameras or more: its height from their views (they agree
        // at one height only), better than the altimeter where that is off (an AR.Drone's
        // ultrasound reads 0.24 m until it is that high).
        let mut cycle_height: std::collections::HashMap<u16, f64> =
            std::collections::HashMap::new();
        for (_, id) in &staged {
            let Some(id) = id else { continue };
            if cycle_height.contains_key(id) {
                continue;
            }
            let mine: Vec<(usize, View)> = staged
                .iter()
                .filter(|(_, j)| *j == Some(*id))
                .filter_map(|(e, _)| {
                    let c = cams.get(e.camera)?;
                    Some((e.camera, (e.position_m, c.floor_point_m, c.height_m)))
                })
                .collect();
            let two_cameras = mine.iter().any(|m| m.0 != mine[0].0);
            let views: Vec<View> = mine.iter().map(|m| m.1).collect();
            let h = two_cameras
                .then(|| stereo_height_m(&views))
                .flatten()
                .or_else(|| self.live_height_m.get(id).copied())
                .unwrap_or(0.0);
            cycle_height.insert(*id, h);
        }
        let mut relocate: Vec<(u16, [f64; 2])> = Vec::new();
        let mut corrected: Vec<Detection> = Vec::with_capacity(staged.len());
        for (d, id) in &staged {
            match (id, cams.get(d.camera)) {
                (Some(id), Some(c)) => {
                    let h = cycle_height.get(id).copied().unwrap_or(0.0);
                    let q = correct_height(d.position_m, c.floor_point_m, c.height_m, h);
                    if !corrected_tracks.contains(id) && !relocate.iter().any(|r| r.0 == *id) {
                        relocate.push((*id, q));
                    }
                    corrected.push(Detection {
                        position_m: q,
                        ..*d
                    });
                }
                _ => corrected.push(*d),
            }
        }
        for (id, q) in relocate {
            if self.tracker.relocate(id, q) {
                self.corrected_tracks.insert(id);
            }
        }
        let depth: Vec<&DepthDetection> = depth
            .iter()
            .filter(|d| d.detection.position_m.iter().all(|v| v.is_finite()))
            .filter(|d| self.fusion.cameras().get(d.detection.camera).is_some())
            .collect();
        corrected.extend(depth.iter().map(|d| d.detection));
        let depth_cams: Vec<usize> = depth.iter().map(|d| d.detection.camera).collect();
        let mut fused = self.fusion.fuse(&corrected);
        // The other cameras' latest views, predicted to this instant with the velocities of
        // the tracks they updated.
        let tracks_now: HashMap<u64, (Option<u16>, [f64; 2])> = self
            .tracker
            .all_predictions(t_us)
            .into_iter()
            .map(|(key, id, _, _, v)| (key, (id, v)))
            .collect();
        let mut latest: Vec<LatestView> = Vec::new();
        for (c, views) in self.latest.iter().enumerate() {
            if frame_cameras.contains(&c) {
                continue;
            }
            for v in views {
                if v.captured_us > t_us || t_us - v.captured_us > LATEST_VIEW_MAX_AGE_US {
                    continue;
                }
                let now = v.track.and_then(|k| tracks_now.get(&k));
                let vel = now.map_or(v.velocity_m_s, |n| n.1);
                let dt = (t_us - v.captured_us) as f64 * 1e-6;
                latest.push(LatestView {
                    camera: c,
                    position_m: [v.position_m[0] + vel[0] * dt, v.position_m[1] + vel[1] * dt],
                    colour: v.colour,
                    track: v.track.filter(|_| now.is_some()),
                    confirmed: now.is_some_and(|n| n.0.is_some()),
                });
            }
        }
        let matched = self.fusion.match_latest(&mut fused, frame_cameras, &latest);
        // Identity safety: a point not matched by shape that lies within the overlap offset
        // of another camera's view of a confirmed marker at this instant is that marker's
        // second view; so is one next to another camera's point of this set (which of the two
        // updates the marker, the tracker decides).
        let max_offset_m = self.fusion.params().max_offset_m;
        let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        let links: Vec<Link> = fused
            .iter()
            .enumerate()
            .map(|(j, p)| {
                let same_as = matched.get(j).copied().flatten().and_then(|v| v.track);
                if same_as.is_some() || p.cameras.len() != 1 {
                    return Link {
                        same_as,
                        ..Link::default()
                    };
                }
                let duplicate_of = latest
                    .iter()
                    .filter(|v| {
                        v.confirmed
                            && v.colour == p.colour
                            && !p.cameras.contains(&v.camera)
                            && d(v.position_m, p.position_m) <= max_offset_m
                    })
                    .min_by(|a, b| {
                        d(a.position_m, p.position_m).total_cmp(&d(b.position_m, p.position_m))
                    })
                    .and_then(|v| v.track);
                let second_view_of = fused
                    .iter()
                    .enumerate()
                    .filter(|(k, q)| {
                        *k != j
                            && q.colour == p.colour
                            && !q.cameras.iter().any(|c| p.cameras.contains(c))
                            && d(q.position_m, p.position_m) <= max_offset_m
                    })
                    .min_by(|a, b| {
                        d(a.1.position_m, p.position_m).total_cmp(&d(b.1.position_m, p.position_m))
                    })
                    .map(|(k, _)| k);
                Link {
                    same_as: None,
                    duplicate_of,
                    second_view_of,
                }
            })
            .collect();
        // The depth result of a fused point: its depth camera's detection nearest to it.
        let measured_of = |p: &super::fuse::FusedPoint| -> Option<[f64; 3]> {
            depth
                .iter()
                .filter(|d| {
                    d.detection.colour == p.colour && p.cameras.contains(&d.detection.camera)
                })
                .map(|d| {
                    let q = d.detection.position_m;
                    ((q[0] - p.position_m[0]).hypot(q[1] - p.position_m[1]), d)
                })
                .filter(|(e, _)| *e < 1e-6 || p.cameras.len() > 1)
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .and_then(|(_, d)| d.measured_3d_m)
        };
        let measurements: Vec<Measurement> = fused
            .iter()
            .map(|p| Measurement {
                position_m: p.position_m,
                colour: p.colour,
            })
            .collect();
        let cams = self.fusion.cameras();
        let sees = |p: [f64; 2]| {
            frame_cameras
                .iter()
                .filter_map(|&c| cams.get(c))
                .any(|c| c.footprint.contains(p))
        };
        let tracks = self.tracker.frame(t_us, &measurements, &links, &sees);
        self.second_views += self.tracker.second_views_dropped();
        // This frame's views, for the next frames of the other cameras.
        if self.latest.len() < cams.len() {
            self.latest.resize(cams.len(), Vec::new());
        }
        let assigned = self.tracker.assigned();
        for &c in frame_cameras {
            let views: Vec<StoredView> = fused
                .iter()
                .enumerate()
                .flat_map(|(j, p)| {
                    let a = assigned.get(j).copied().flatten();
                    p.detections
                        .iter()
                        .filter_map(|&i| corrected.get(i))
                        .filter(|e| e.camera == c)
                        .map(move |e| StoredView {
                            position_m: e.position_m,
                            colour: e.colour,
                            track: a.map(|a| a.0),
                            velocity_m_s: a.map_or([0.0, 0.0], |a| a.1),
                            captured_us: t_us,
                        })
                        .collect::<Vec<_>>()
                })
                .collect();
            if let Some(l) = self.latest.get_mut(c) {
                *l = views;
            }
        }
        let fixes: Vec<Fix> = tracks
            .into_iter()
            .map(|track| {
                let point = track.measurement.and_then(|j| fused.get(j));
                let (ids, h, fp) = match point {
                    Some(p) => (
                        p.cameras
                            .iter()
                            .filter_map(|&c| cams.get(c).map(|v| v.camera_id))
                            .collect(),
                        p.camera_height_m,
                        p.camera_floor_point_m,
                    ),
                    None => {
                        // Not measured: the camera whose footprint holds it.
                        match nearest_camera(cams, track.position_m) {
                            Some(c) => (vec![c.camera_id], c.height_m, c.floor_point_m),
                            None => (Vec::new(), 0.0, [0.0, 0.0]),
                        }
                    }
                };
                // Corrected for its live height: this cycle's detection was (or, predicted
                // only, it is flying on).
                let this_cycle = cycle_height.get(&track.id);
                let live_height_m = if point.is_some() {
                    this_cycle
                } else {
                    this_cycle.or_else(|| self.live_height_m.get(&track.id))
                }
                .copied()
                .filter(|_| self.corrected_tracks.contains(&track.id));
                Fix {
                    timestamp_us: track.updated_us,
                    live_height_m,
                    measured_3d_m: point.and_then(measured_of),
                    seen: point.is_some(),
                    camera_ids: ids,
                    camera_height_m: h,
                    camera_floor_point_m: fp,
                    // Depth cameras' positions reach the tracker uncorrected.
                    assumed_height_m: if point
                        .is_some_and(|p| p.cameras.iter().any(|c| depth_cams.contains(c)))
                    {
                        0.0
                    } else {
                        self.colour_height_m
                            .get(usize::from(track.colour))
                            .copied()
                            .unwrap_or(0.0)
                    },
                    track,
                }
            })
            .collect();
        // Each measured track's fix, for the ticks; forget the dead ones.
        for f in &fixes {
            if f.seen {
                self.last_fix.insert(f.track.key, f.clone());
            }
        }
        if self.last_fix.len() > fixes.len() {
            let alive: std::collections::HashSet<u64> = fixes.iter().map(|f| f.track.key).collect();
            self.last_fix.retain(|k, _| alive.contains(k));
        }
        fixes
    }
}

/// The camera whose footprint holds `p` (or is nearest to it).
fn nearest_camera(cams: &[CameraView], p: [f64; 2]) -> Option<&CameraView> {
    cams.iter().min_by(|a, b| {
        a.footprint
            .distance_outside_m(p)
            .total_cmp(&b.footprint.distance_outside_m(p))
    })
}

impl Pipeline {
    /// Builds the pipeline a lab file describes.
    pub fn for_lab(lab: &crate::config::Lab) -> Pipeline {
        let views = lab
            .cameras
            .iter()
            .map(|c| CameraView {
                camera_id: c.id,
                footprint: c.footprint.clone(),
                height_m: c.height_m,
                floor_point_m: c.floor_point_m,
            })
            .collect();
        let declared = lab
            .markers
            .iter()
            .map(|m| DeclaredMarker {
                id: m.id,
                colour: m.colour,
                start_m: m.start_m,
            })
            .collect();
        Pipeline::new(
            views,
            lab.fusion,
            lab.tracker,
            declared,
            lab.colours.iter().map(|c| c.marker_height_m).collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stereo_height_is_where_the_views_agree() {
        // A marker at (1.2, 0.3) 0.8 m up under cameras over (0, 0) at 3 m and (2.4, 0) at 3.2 m.
        let (x, h) = ([1.2, 0.3], 0.8);
        let views: Vec<View> = [([0.0, 0.0], 3.0), ([2.4, 0.0], 3.2)]
            .iter()
            .map(|(c, hc)| (apparent_floor_point(x, *c, *hc, h), *c, *hc))
            .collect();
        let got = stereo_height_m(&views).unwrap();
        assert!((got - h).abs() < 1e-9, "{got}");
        // On the floor: 0.
        let floor: Vec<_> = views.iter().map(|v| (x, v.1, v.2)).collect();
        assert!(stereo_height_m(&floor).unwrap().abs() < 1e-9);
        // One view, no baseline, or views that agree at no height: none.
        assert_eq!(stereo_height_m(&views[..1]), None);
        assert_eq!(stereo_height_m(&[views[0], views[0]]), None);
        let apart = [
            views[0],
            ([views[1].0[0], views[1].0[1] + 0.5], views[1].1, views[1].2),
        ];
        assert_eq!(stereo_height_m(&apart), None);
    }

    use crate::geometry::Polygon;

    /// Camera A over x -1..3, camera B over x 1..6 (a 2 m wide overlap), both y -1.5..1.5;
    /// declared markers 1 (starts at (1.8, 0)) and 2 (starts at (5.8, 0.5), in B's view only),
    /// both of colour 0.
    fn two_cameras() -> Pipeline {
        let cam = |id: u16, x0: f64, x1: f64| CameraView {
            camera_id: id,
            footprint: Polygon::convex_hull(&[[x0, -1.5], [x1, -1.5], [x1, 1.5], [x0, 1.5]]),
            height_m: 3.0,
            floor_point_m: [(x0 + x1) / 2.0, 0.0],
        };
        let declared = |id, start_m| DeclaredMarker {
            id,
            colour: 0,
            start_m: Some(start_m),
        };
        Pipeline::new(
            vec![cam(1, -1.0, 3.0), cam(2, 1.0, 6.0)],
            FusionParams::default(),
            TrackerParams::default(),
            vec![declared(1, [1.8, 0.0]), declared(2, [5.8, 0.5])],
            vec![0.0],
        )
    }

    fn det(camera: usize, x: f64, y: f64) -> Detection {
        Detection {
            camera,
            position_m: [x, y],
            colour: 0,
        }
    }

    /// Regression (a run of `files` cameras on a loaded machine): the unmerged second view
    /// of a marker in a wide overlap became a new track and took the free declared id of a
    /// marker 4 m away, out of view; a drone carrying that marker would have been sent
    /// another marker's position. Here marker 2 leaves camera B's view, then B's view of
    /// marker 1 is 25 cm off (beyond what the zone's offset accepts for a single pair).
    #[test]
    fn a_ghost_view_in_an_overlap_never_takes_a_far_markers_declared_id() {
        let mut p = two_cameras();
        let dt = 33_333u64;
        let mut ids_seen = std::collections::BTreeSet::new();
        for k in 0..60u64 {
            let mut dets = vec![det(0, 1.8, 0.0)];
            dets.push(if k < 45 {
                det(1, 1.82, 0.0)
            } else {
                det(1, 2.05, 0.0) // the ghost: B's view 25 cm off
            });
            if k < 30 {
                dets.push(det(1, 5.8, 0.5));
            }
            let fixes = p.step(k * dt, &dets);
            if k == 29 {
                let mut ids: Vec<u16> = fixes.iter().map(|f| f.track.id).collect();
                ids.sort_unstable();
                assert_eq!(ids, [1, 2], "both markers tracked first");
            }
            if k >= 45 {
                for f in &fixes {
                    ids_seen.insert(f.track.id);
                    // Marker 1's fix stays marker 1's.
                    assert!(f.track.id == 1, "frame {k}: {f:?}");
                }
            }
        }
        assert_eq!(ids_seen.into_iter().collect::<Vec<_>>(), [1]);
        assert!(p.second_views() > 0);
    }

    /// The same with the cameras' frames 12 ms apart, one at a time: the ghost is matched
    /// against camera A's latest view predicted to its instant, is not that view by shape,
    /// and is that marker's second view: no track, no id, and marker 1's track does not
    /// zig-zag between the two views.
    #[test]
    fn a_ghost_view_between_unsynchronized_frames_is_a_second_view() {
        let mut p = two_cameras();
        let dt = 33_333u64;
        for k in 0..60u64 {
            let a = p.frame(k * dt, 0, &[det(0, 1.8, 0.0)]);
            let mut b = vec![if k < 45 {
                det(1, 1.82, 0.0)
            } else {
                det(1, 2.05, 0.0)
            }];
            if k < 30 {
                b.push(det(1, 5.8, 0.5));
            }
            let fixes = p.frame(k * dt + 12_000, 1, &b);
            for f in a.iter().chain(&fixes).filter(|_| k >= 45) {
                assert_eq!(f.track.id, 1, "frame {k}: {f:?}");
                assert!(
                    (f.track.position_m[0] - 1.81).abs() < 0.02,
                    "frame {k}: {f:?}"
                );
            }
        }
        assert!(p.second_views() >= 14, "{}", p.second_views());
    }

    /// A marker in the overlap seen by both cameras at their own instants: B's view is
    /// matched with A's latest one and moved by half the zone's offset, so the track runs
    /// between the two views instead of jumping from one to the other at every frame.
    #[test]
    fn unsynchronized_views_of_one_marker_do_not_zig_zag() {
        let mut p = two_cameras();
        let (dt, v) = (33_333u64, 0.5);
        let mut xs = Vec::new();
        for k in 0..90u64 {
            let x = |t_us: u64| 1.3 + v * t_us as f64 * 1e-6;
            // B sees everything 4 cm further along x than A (calibration).
            let a = p.frame(k * dt, 0, &[det(0, x(k * dt), 0.0)]);
            let b = p.frame(
                k * dt + 15_000,
                1,
                &[det(1, x(k * dt + 15_000) + 0.04, 0.0)],
            );
            if k >= 30 {
                for fixes in [a, b] {
                    let Some(f) = fixes.iter().find(|f| f.track.id == 1) else {
                        panic!("{k}: {fixes:?}")
                    };
                    xs.push(f.track.position_m[0] - x(f.timestamp_us));
                    assert_eq!(f.camera_ids, [1, 2], "the merged view's virtual camera");
                }
            }
        }
        // Within a few mm of the mean of the views (2 cm past A's), both cameras' frames alike.
        let worst = xs.iter().map(|e| (e - 0.02).abs()).fold(0.0, f64::max);
        assert!(worst < 0.004, "{worst} {xs:?}");
        assert_eq!(p.tracker().births_deaths(), (1, 0));
    }

    #[test]
    fn height_correction_is_eq_8() {
        // Camera 3 m over (1, 0); a marker 1 m up at (2, 0) appears at 1 + 1 * 3/2 = 2.5.
        let q = correct_height([2.5, 0.0], [1.0, 0.0], 3.0, 1.0);
        assert!((q[0] - 2.0).abs() < 1e-12 && q[1] == 0.0);
        assert_eq!(correct_height([2.5, 0.0], [1.0, 0.0], 0.0, 1.0), [2.5, 0.0]);
    }
}
