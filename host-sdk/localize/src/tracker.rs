//! Multi-marker tracking: one constant-velocity Kalman filter per marker, gating by
//! Mahalanobis and Euclidean distance, optimal assignment of detections to tracks, births and
//! deaths in time, and ids that stay with a marker across all the cameras (the tracker works
//! in the world frame, after fusion).
//!
//! Frames come one at a time in capture-time order ([`Tracker::frame`]), from cameras that
//! are not synchronized: every track is predicted to the frame's capture time before
//! association (its filter stays at its last measurement; the prediction is a copy), and a
//! track not found in a frame is missed only when the frame's camera could see it (its
//! footprint holds the prediction): a marker out of one camera's view is not missed by that
//! camera's frames. [`Tracker::step`] is a frame of every camera at once (an in-step set).
//!
//! Births and deaths are in time, not in frames: a track is confirmed after `birth_hits` hits
//! in a row spanning at least `birth_hits - 1` periods (`period_us`, the lab's rate), and a
//! confirmed track is dropped once it has not been measured for `death_misses` periods; a
//! tentative one at its first miss, or when not measured for two periods.
//!
//! Ids: a lab declares its markers (id, colour, optionally where it starts). A confirmed track
//! takes a free declared id of its colour only where that marker could physically be: within
//! (time since it was last seen) x `max_speed_m_s` of where it was last seen, plus the gate
//! (`gate_m`); a declared marker never seen yet: anywhere if it has no start, else within
//! [`START_SLACK_M`] plus (time since the first frame) x `max_speed_m_s` of its start. Among
//! those the nearest by start position; with none it takes a fresh id from 1000 up. A dead
//! track frees its declared id.
//!
//! Hand-over: a marker cannot be in two places. When a new track of a colour is confirmed
//! while a declared track of that colour has not been measured since before the new one's
//! first hit (it coasts on its prediction) and could have reached the new one's position
//! (the same bound), the new track is that marker come back somewhere the prediction did not
//! expect (frames lost while it turned, a stalled camera, a jump beyond the gate): it takes
//! the declared id at once and the coasting track ends.

use super::assign::{assign, FORBIDDEN};
use super::kalman::{Kalman2d, KalmanParams};
use std::collections::HashMap;

/// How far from its declared start a declared marker never seen yet may appear at the first
/// frame, metres (the bound grows at `max_speed_m_s` from there).
pub const START_SLACK_M: f64 = 1.0;

/// The track a measurement updated: its key, velocity (m/s) and id if confirmed.
pub type Assigned = (u64, [f64; 2], Option<u16>);

/// A track predicted to a time: key, id if confirmed, colour, position (m), velocity (m/s).
pub type Prediction = (u64, Option<u16>, u8, [f64; 2], [f64; 2]);

/// A marker the lab declares.
#[derive(Debug, Clone, PartialEq)]
pub struct DeclaredMarker {
    /// Its id (what the drones carry in their config).
    pub id: u16,
    /// Its colour class.
    pub colour: u8,
    /// Where it is expected to appear, metres (to tell markers of one colour apart).
    pub start_m: Option<[f64; 2]>,
}

/// Tracker settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    /// Hits in a row before a track is confirmed (and reported), spanning `birth_hits - 1`
    /// periods at least.
    pub birth_hits: u32,
    /// Periods without a measurement before a confirmed track is dropped.
    pub death_misses: u32,
    /// Gate on the squared Mahalanobis distance (chi-square, 2 dof; 13.8 = 99.9 %).
    pub gate_chi2: f64,
    /// Gate on the plain distance, metres (bounds the gate of an uncertain track).
    pub gate_m: f64,
    /// The filters' noise.
    pub kalman: KalmanParams,
    /// The fastest a marker moves, m/s: where a declared marker could be since it was last
    /// seen (the module docs).
    pub max_speed_m_s: f64,
    /// The period births and deaths are counted in, microseconds (the lab's `1 / rate_hz`).
    pub period_us: u64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        TrackerParams {
            birth_hits: 3,
            death_misses: 10,
            gate_chi2: 13.8,
            gate_m: 0.4,
            kalman: KalmanParams::default(),
            max_speed_m_s: 3.0,
            period_us: 33_333,
        }
    }
}

/// A detection as the tracker sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Floor position, metres.
    pub position_m: [f64; 2],
    /// Colour class.
    pub colour: u8,
}

/// What the fusion knows of a measurement beyond its position ([`Tracker::frame`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Link {
    /// Another camera's view of the same instant that it was matched with updated this
    /// track (its key): the measurement goes to that track if it is in its gate.
    pub same_as: Option<u64>,
    /// It is a second view of this confirmed track (its key), seen at the same instant by
    /// another camera and not matched by shape: it never updates that track nor starts one.
    pub duplicate_of: Option<u64>,
    /// Another measurement of this frame set (its index), from another camera, within the
    /// overlap offset: if that one updated a confirmed track, this one starts no track.
    pub second_view_of: Option<usize>,
}

/// A track as reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackState {
    /// The marker's id.
    pub id: u16,
    /// The track's key (unique over the tracker's life, also for tentative tracks).
    pub key: u64,
    /// Colour class.
    pub colour: u8,
    /// Filtered position at its newest measurement, metres.
    pub position_m: [f64; 2],
    /// Filtered velocity, m/s.
    pub velocity_m_s: [f64; 2],
    /// The capture time of its newest measurement, microseconds.
    pub updated_us: u64,
    /// Index of the measurement that updated it in this frame (None: not measured).
    pub measurement: Option<usize>,
    /// Misses in a row (frames of cameras that could see it).
    pub misses: u32,
}

#[derive(Debug, Clone)]
struct Track {
    key: u64,
    id: Option<u16>,
    colour: u8,
    /// The filter at its newest measurement.
    kf: Kalman2d,
    hits: u32,
    misses: u32,
    first_us: u64,
    updated_us: u64,
}

/// The tracker.
#[derive(Debug, Clone)]
pub struct Tracker {
    params: TrackerParams,
    declared: Vec<DeclaredMarker>,
    tracks: Vec<Track>,
    next_key: u64,
    next_dynamic_id: u16,
    /// Where and when each declared id was last measured (declared ids only: bounded by the
    /// lab's list).
    last_seen: HashMap<u16, ([f64; 2], u64)>,
    first_frame_us: Option<u64>,
    births: u64,
    deaths: u64,
    handovers: u64,
    /// Per measurement of the last frame: the track it updated (key, velocity, id).
    assigned: Vec<Option<Assigned>>,
    /// Second views that started no track, in the last frame.
    second_views: u64,
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

impl Tracker {
    /// A tracker for a lab's declared markers.
    pub fn new(params: TrackerParams, declared: Vec<DeclaredMarker>) -> Tracker {
        Tracker {
            params,
            declared,
            tracks: Vec::new(),
            next_key: 1,
            next_dynamic_id: 1000,
            last_seen: HashMap::new(),
            first_frame_us: None,
            births: 0,
            deaths: 0,
            handovers: 0,
            assigned: Vec::new(),
            second_views: 0,
        }
    }

    /// Measurements of the last frame that started no track as second views of a marker
    /// (the [`Link`]s say which).
    pub fn second_views_dropped(&self) -> u64 {
        self.second_views
    }

    /// The settings.
    pub fn params(&self) -> &TrackerParams {
        &self.params
    }

    /// Where each confirmed track is expected at `t_us` (constant velocity from its newest
    /// measurement): (id, colour, position m). Does not change the tracker.
    pub fn predictions(&self, t_us: u64) -> Vec<(u16, u8, [f64; 2])> {
        self.tracks
            .iter()
            .filter_map(|t| Some((t.id?, t.colour, predict(t, t_us))))
            .collect()
    }

    /// Every track, tentative ones too, predicted to `t_us`: (key, id, colour, position m,
    /// velocity m/s). Does not change the tracker.
    pub fn all_predictions(&self, t_us: u64) -> Vec<Prediction> {
        self.tracks
            .iter()
            .map(|t| (t.key, t.id, t.colour, predict(t, t_us), t.kf.velocity_m_s()))
            .collect()
    }

    /// For each measurement of the last frame, the track it updated: (key, velocity m/s,
    /// id if confirmed).
    pub fn assigned(&self) -> &[Option<Assigned>] {
        &self.assigned
    }

    /// Moves the confirmed track `id` to `position_m`, keeping its velocity and uncertainty
    /// (the pipeline's switch of a track to height-corrected positions); false if no such track.
    pub fn relocate(&mut self, id: u16, position_m: [f64; 2]) -> bool {
        match self.tracks.iter_mut().find(|t| t.id == Some(id)) {
            Some(t) if position_m.iter().all(|v| v.is_finite()) => {
                t.kf.set_position_m(position_m);
                true
            }
            _ => false,
        }
    }

    /// Declared ids handed from a coasting track to a new one (see the module docs).
    pub fn handovers(&self) -> u64 {
        self.handovers
    }

    /// Tracks confirmed so far (births) and dropped (deaths).
    pub fn births_deaths(&self) -> (u64, u64) {
        (self.births, self.deaths)
    }

    /// A frame of every camera at once at `t_us` (every track could be seen); returns the
    /// confirmed tracks.
    pub fn step(&mut self, t_us: u64, measurements: &[Measurement]) -> Vec<TrackState> {
        self.frame(t_us, measurements, &[], &|_| true)
    }

    /// One frame captured at `t_us` (not before the previous frame's) with its measurements,
    /// what fusion knows of them (`links`, by index; missing ones: nothing) and which floor
    /// points its camera sees (`sees`: a track predicted there and not found is missed).
    /// Returns the confirmed tracks.
    pub fn frame(
        &mut self,
        t_us: u64,
        measurements: &[Measurement],
        links: &[Link],
        sees: &dyn Fn([f64; 2]) -> bool,
    ) -> Vec<TrackState> {
        self.first_frame_us.get_or_insert(t_us);
        self.second_views = 0;
        let period = self.params.period_us.max(1);
        // Every track predicted to the frame's capture time (a copy: the filter stays at its
        // newest measurement).
        let predicted: Vec<Kalman2d> = self
            .tracks
            .iter()
            .map(|tr| {
                let mut k = tr.kf;
                k.predict(t_us.saturating_sub(tr.updated_us) as f64 * 1e-6);
                k
            })
            .collect();
        let link = |j: usize| links.get(j).copied().unwrap_or_default();
        let (nt, nm) = (self.tracks.len(), measurements.len());
        let mut cost = vec![FORBIDDEN; nt * nm];
        for (i, (tr, kf)) in self.tracks.iter().zip(&predicted).enumerate() {
            let p = kf.position_m();
            for (j, m) in measurements.iter().enumerate() {
                if m.colour != tr.colour || !m.position_m.iter().all(|v| v.is_finite()) {
                    continue;
                }
                let l = link(j);
                if l.duplicate_of == Some(tr.key) {
                    continue;
                }
                let d2 = kf.mahalanobis2(m.position_m);
                let e = dist(m.position_m, p);
                if d2 <= self.params.gate_chi2 && e <= self.params.gate_m {
                    // Confirmed tracks first: a tentative track never steals a measurement;
                    // a view matched with another camera's goes to that view's track.
                    let bias = if l.same_as == Some(tr.key) {
                        -1e6
                    } else if tr.id.is_some() {
                        0.0
                    } else {
                        1e3
                    };
                    if let Some(c) = cost.get_mut(i * nm + j) {
                        *c = d2 + bias + 1e6;
                    }
                }
            }
        }
        let matched = assign(&cost, nt, nm);
        let mut used = vec![false; nm];
        let mut measurement_of = vec![None; nt];
        self.assigned = vec![None; nm];
        for (i, j) in matched.iter().enumerate() {
            let Some(tr) = self.tracks.get_mut(i) else {
                continue;
            };
            let kf = predicted.get(i).copied().unwrap_or(tr.kf);
            match j.and_then(|j| measurements.get(j).map(|m| (j, m))) {
                Some((j, m)) => {
                    tr.kf = kf;
                    tr.kf.update(m.position_m);
                    tr.updated_us = tr.updated_us.max(t_us);
                    tr.hits = tr.hits.saturating_add(1);
                    tr.misses = 0;
                    // Declared ids only: the map stays as small as the lab's list.
                    if let Some(id) = tr.id.filter(|id| self.declared.iter().any(|d| d.id == *id)) {
                        self.last_seen.insert(id, (tr.kf.position_m(), t_us));
                    }
                    if let Some(u) = used.get_mut(j) {
                        *u = true;
                    }
                    if let Some(slot) = measurement_of.get_mut(i) {
                        *slot = Some(j);
                    }
                    if let Some(a) = self.assigned.get_mut(j) {
                        *a = Some((tr.key, tr.kf.velocity_m_s(), tr.id));
                    }
                }
                None if sees(kf.position_m()) => {
                    tr.misses = tr.misses.saturating_add(1);
                    if tr.id.is_none() {
                        tr.hits = 0; // births need hits in a row
                    }
                }
                None => {}
            }
        }
        // Deaths, in time: confirmed after `death_misses` periods unmeasured; tentative at
        // the first miss or after two periods unmeasured.
        let death_us = period.saturating_mul(u64::from(self.params.death_misses));
        let mut keep_measurement: Vec<Option<usize>> = Vec::with_capacity(nt);
        let mut kept = Vec::with_capacity(nt);
        for (tr, m) in std::mem::take(&mut self.tracks)
            .into_iter()
            .zip(measurement_of)
        {
            let unmeasured = t_us.saturating_sub(tr.updated_us);
            let dead = match tr.id {
                Some(_) => unmeasured >= death_us,
                None => tr.misses > 0 || unmeasured > 2 * period,
            };
            if dead {
                if tr.id.is_some() {
                    self.deaths += 1;
                }
            } else {
                kept.push(tr);
                keep_measurement.push(m);
            }
        }
        self.tracks = kept;
        // New tentative tracks from the measurements nobody took (not from second views).
        for (j, m) in measurements.iter().enumerate() {
            let l = link(j);
            let second_view = l.duplicate_of.is_some()
                || l.second_view_of.is_some_and(|r| {
                    self.assigned
                        .get(r)
                        .copied()
                        .flatten()
                        .is_some_and(|a| a.2.is_some())
                });
            let unused = !used.get(j).copied().unwrap_or(true);
            if unused && (second_view || l.same_as.is_some()) {
                self.second_views += 1;
            }
            let free = unused && l.same_as.is_none() && !second_view;
            if free && m.position_m.iter().all(|v| v.is_finite()) {
                let key = self.next_key;
                self.next_key += 1;
                self.tracks.push(Track {
                    key,
                    id: None,
                    colour: m.colour,
                    kf: Kalman2d::new(m.position_m, self.params.kalman),
                    hits: 1,
                    misses: 0,
                    first_us: t_us,
                    updated_us: t_us,
                });
                keep_measurement.push(Some(j));
                if let Some(a) = self.assigned.get_mut(j) {
                    *a = Some((key, [0.0, 0.0], None));
                }
            }
        }
        // Births: enough hits over enough time.
        let birth_span_us = (period.saturating_mul(u64::from(self.params.birth_hits.max(1) - 1)))
            .saturating_sub(period / 2);
        let mut handed_over = vec![false; self.tracks.len()];
        for i in 0..self.tracks.len() {
            let ready = self.tracks.get(i).is_some_and(|t| {
                t.id.is_none()
                    && t.hits >= self.params.birth_hits
                    && t_us.saturating_sub(t.first_us) >= birth_span_us
            });
            if ready {
                let id = match self.coasting_declared(i, &handed_over, t_us) {
                    Some(k) => {
                        if let Some(h) = handed_over.get_mut(k) {
                            *h = true;
                        }
                        self.handovers += 1;
                        self.tracks.get(k).and_then(|t| t.id)
                    }
                    None => None,
                };
                let id = match id {
                    Some(id) => id,
                    None => self.free_id(i, t_us),
                };
                if let Some(t) = self.tracks.get_mut(i) {
                    t.id = Some(id);
                    self.births += 1;
                    if t.updated_us == t_us && self.declared.iter().any(|d| d.id == id) {
                        self.last_seen.insert(id, (t.kf.position_m(), t_us));
                    }
                }
            }
        }
        if handed_over.iter().any(|h| *h) {
            let (mut tracks, mut keep) = (Vec::new(), Vec::new());
            for ((t, m), gone) in std::mem::take(&mut self.tracks)
                .into_iter()
                .zip(keep_measurement)
                .zip(handed_over)
            {
                if gone {
                    self.deaths += 1;
                } else {
                    tracks.push(t);
                    keep.push(m);
                }
            }
            self.tracks = tracks;
            keep_measurement = keep;
        }
        for a in self.assigned.iter_mut().flatten() {
            a.2 = self.tracks.iter().find(|t| t.key == a.0).and_then(|t| t.id);
        }
        self.tracks
            .iter()
            .zip(keep_measurement)
            .filter_map(|(t, m)| {
                t.id.map(|id| TrackState {
                    id,
                    key: t.key,
                    colour: t.colour,
                    position_m: t.kf.position_m(),
                    velocity_m_s: t.kf.velocity_m_s(),
                    updated_us: t.updated_us,
                    measurement: m,
                    misses: t.misses,
                })
            })
            .collect()
    }

    /// The confirmed tracks as they stand (each at its newest measurement).
    pub fn confirmed(&self) -> Vec<TrackState> {
        self.tracks
            .iter()
            .filter_map(|t| {
                t.id.map(|id| TrackState {
                    id,
                    key: t.key,
                    colour: t.colour,
                    position_m: t.kf.position_m(),
                    velocity_m_s: t.kf.velocity_m_s(),
                    updated_us: t.updated_us,
                    measurement: None,
                    misses: t.misses,
                })
            })
            .collect()
    }

    /// Whether a marker last at `from_m` at `since_us` could be at `to_m` at `t_us`.
    fn reachable(&self, from_m: [f64; 2], since_us: u64, to_m: [f64; 2], t_us: u64) -> bool {
        let dt_s = t_us.saturating_sub(since_us) as f64 * 1e-6;
        dist(from_m, to_m) <= self.params.max_speed_m_s * dt_s + self.params.gate_m
    }

    /// The coasting declared track that the new track `track` takes over, if any: same colour,
    /// a declared id, not measured since before the new track's first hit, and able to have
    /// reached it; the nearest by its last position.
    fn coasting_declared(&self, track: usize, handed_over: &[bool], t_us: u64) -> Option<usize> {
        let t = self.tracks.get(track)?;
        let pos = t.kf.position_m();
        self.tracks
            .iter()
            .enumerate()
            .filter(|(k, o)| {
                *k != track
                    && !handed_over.get(*k).copied().unwrap_or(true)
                    && o.colour == t.colour
                    && o.updated_us < t.first_us
                    && o.id
                        .is_some_and(|id| self.declared.iter().any(|d| d.id == id))
                    && self.reachable(o.kf.position_m(), o.updated_us, pos, t_us)
            })
            .min_by(|(_, a), (_, b)| {
                dist(a.kf.position_m(), pos).total_cmp(&dist(b.kf.position_m(), pos))
            })
            .map(|(k, _)| k)
    }

    /// Whether declared marker `d` could be at `pos` at `t_us` (module docs).
    fn could_be(&self, d: &DeclaredMarker, pos: [f64; 2], t_us: u64) -> bool {
        match (self.last_seen.get(&d.id), d.start_m) {
            (Some((p, at)), _) => self.reachable(*p, *at, pos, t_us),
            (None, None) => true,
            (None, Some(s)) => {
                let since = self.first_frame_us.unwrap_or(t_us);
                let dt_s = t_us.saturating_sub(since) as f64 * 1e-6;
                dist(s, pos) <= START_SLACK_M + self.params.max_speed_m_s * dt_s
            }
        }
    }

    fn free_id(&mut self, track: usize, t_us: u64) -> u16 {
        let Some(t) = self.tracks.get(track) else {
            return self.dynamic_id();
        };
        let (colour, pos) = (t.colour, t.kf.position_m());
        let taken: Vec<u16> = self.tracks.iter().filter_map(|t| t.id).collect();
        let best = self
            .declared
            .iter()
            .filter(|d| d.colour == colour && !taken.contains(&d.id))
            .filter(|d| self.could_be(d, pos, t_us))
            .min_by(|a, b| {
                let da = a.start_m.map_or(f64::INFINITY, |s| dist(s, pos));
                let db = b.start_m.map_or(f64::INFINITY, |s| dist(s, pos));
                da.total_cmp(&db).then(a.id.cmp(&b.id))
            })
            .map(|d| d.id);
        match best {
            Some(id) => id,
            None => self.dynamic_id(),
        }
    }

    fn dynamic_id(&mut self) -> u16 {
        loop {
            let id = self.next_dynamic_id;
            self.next_dynamic_id = self.next_dynamic_id.checked_add(1).unwrap_or(1000);
            let clash = self.declared.iter().any(|d| d.id == id)
                || self.tracks.iter().any(|t| t.id == Some(id));
            if !clash {
                return id;
            }
        }
    }
}

/// Where track `t` is expected at `t_us` (constant velocity from its newest measurement).
fn predict(t: &Track, t_us: u64) -> [f64; 2] {
    let dt = t_us.saturating_sub(t.updated_us) as f64 * 1e-6;
    let (p, v) = (t.kf.position_m(), t.kf.velocity_m_s());
    [p[0] + v[0] * dt, p[1] + v[1] * dt]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(x: f64, y: f64) -> Measurement {
        Measurement {
            position_m: [x, y],
            colour: 0,
        }
    }

    #[test]
    fn birth_after_n_hits_death_after_m_misses() {
        let mut t = Tracker::new(
            TrackerParams::default(),
            vec![DeclaredMarker {
                id: 7,
                colour: 0,
                start_m: None,
            }],
        );
        let dt = 33_333u64;
        assert!(t.step(0, &[m(0.0, 0.0)]).is_empty());
        assert!(t.step(dt, &[m(0.0, 0.0)]).is_empty());
        let out = t.step(2 * dt, &[m(0.0, 0.0)]);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].id, 7);
        for k in 0..9 {
            assert_eq!(t.step((3 + k) * dt, &[]).len(), 1, "miss {k}");
        }
        assert!(t.step(12 * dt, &[]).is_empty());
        assert_eq!(t.births_deaths(), (1, 1));
    }

    /// Regression (the demo's figure-8 drone, once under load): the marker's detections
    /// stalled, then came back beyond the gate; the new track got id 1000, the drone's track
    /// died, and the drone landed on FixLost. The new track now takes the declared id.
    #[test]
    fn a_marker_back_beyond_the_gate_keeps_its_declared_id() {
        let declared = vec![
            DeclaredMarker {
                id: 2,
                colour: 0,
                start_m: Some([0.0, 0.0]),
            },
            DeclaredMarker {
                id: 5,
                colour: 0,
                start_m: Some([3.0, 0.0]),
            },
        ];
        let mut t = Tracker::new(TrackerParams::default(), declared);
        let dt = 33_333u64;
        let mut k = 0u64;
        let mut step = |t: &mut Tracker, ms: &[Measurement]| {
            k += 1;
            t.step(k * dt, ms)
        };
        // Both markers tracked; marker 2 moves at 1 m/s along x.
        let mut x = 0.0;
        for _ in 0..20 {
            x += 1.0 / 30.0;
            step(&mut t, &[m(x, 0.0), m(3.0, 0.0)]);
        }
        // Its detections stop for 5 frames (the other marker's go on) ...
        for _ in 0..5 {
            step(&mut t, &[m(3.0, 0.0)]);
        }
        // ... and come back 0.6 m off the prediction (it turned while unseen).
        let mut last = Vec::new();
        for i in 0..6 {
            last = step(
                &mut t,
                &[m(x - 0.2, 0.5 + 0.01 * f64::from(i)), m(3.0, 0.0)],
            );
        }
        let mut ids: Vec<u16> = last.iter().map(|s| s.id).collect();
        ids.sort_unstable();
        assert_eq!(ids, [2, 5], "{last:?}");
        let two = last.iter().find(|s| s.id == 2).unwrap();
        assert!((two.position_m[1] - 0.55).abs() < 0.05, "{two:?}");
        assert_eq!(t.handovers(), 1);
        // A second marker of the colour appearing while both are seen gets a fresh id.
        let out = (0..4)
            .map(|_| step(&mut t, &[m(x - 0.2, 0.56), m(3.0, 0.0), m(1.5, -1.0)]))
            .last()
            .unwrap();
        let mut ids: Vec<u16> = out.iter().map(|s| s.id).collect();
        ids.sort_unstable();
        assert_eq!(ids, [2, 5, 1000], "{out:?}");
        assert_eq!(t.handovers(), 1);
    }

    /// A declared id goes only where its marker could be: marker 5 was last seen at
    /// (4, 0); half a second later a new marker of its colour at (0.5, 0) is 3.5 m away,
    /// beyond 3 m/s x 0.5 s (plus the gate): it gets an undeclared id. Two seconds later
    /// marker 5 could be anywhere within 6 m: a new one there takes the id.
    #[test]
    fn a_new_track_takes_a_declared_id_only_where_that_marker_could_be() {
        let declared = vec![
            DeclaredMarker {
                id: 2,
                colour: 0,
                start_m: Some([-1.0, 0.0]),
            },
            DeclaredMarker {
                id: 5,
                colour: 0,
                start_m: Some([4.0, 0.0]),
            },
        ];
        let mut t = Tracker::new(TrackerParams::default(), declared);
        let dt = 33_333u64;
        let ids = |out: &[TrackState]| {
            let mut v: Vec<u16> = out.iter().map(|s| s.id).collect();
            v.sort_unstable();
            v
        };
        // Markers 2 and 5 for 1 s; then 5 leaves (its track dies after 10 periods).
        for k in 0..30 {
            t.step(k * dt, &[m(-1.0, 0.0), m(4.0, 0.0)]);
        }
        for k in 30..45 {
            t.step(k * dt, &[m(-1.0, 0.0)]);
        }
        let mut out = Vec::new();
        for k in 45..50 {
            out = t.step(k * dt, &[m(-1.0, 0.0), m(0.5, 0.0)]);
        }
        assert_eq!(ids(&out), [2, 1000], "{out:?}");
        // 2 s after marker 5 was last seen: within reach.
        for k in 50..90 {
            out = t.step(k * dt, &[m(-1.0, 0.0), m(0.5, 0.0)]);
        }
        for k in 90..95 {
            out = t.step(k * dt, &[m(-1.0, 0.0), m(0.5, 0.0), m(2.0, 1.0)]);
        }
        assert_eq!(ids(&out), [2, 5, 1000], "{out:?}");
    }

    /// A track out of a camera's view is not missed by that camera's frames: a tentative
    /// track seen by camera A survives camera B's frames (which cannot see it) and is born
    /// after three hits over two periods; the same frames from a camera that sees it kill it.
    #[test]
    fn only_a_camera_that_could_see_a_track_misses_it() {
        let run = |b_sees: bool| {
            let mut t = Tracker::new(TrackerParams::default(), vec![]);
            let mut out = Vec::new();
            for k in 0..4u64 {
                t.frame(k * 33_333, &[m(1.0, 0.0)], &[], &|_| true);
                out = t.frame(k * 33_333 + 10_000, &[], &[], &|_| b_sees);
            }
            out
        };
        assert_eq!(run(false).len(), 1);
        assert!(run(true).is_empty());
    }

    /// Births are in time: three hits from three cameras within 10 ms are not three frames
    /// of evidence; the track is born two periods after its first hit.
    #[test]
    fn births_take_time_not_frames() {
        let mut t = Tracker::new(TrackerParams::default(), vec![]);
        let mut born_at = None;
        for k in 0..12u64 {
            let at = k * 11_111;
            let out = t.frame(at, &[m(1.0, 0.0)], &[], &|_| true);
            if !out.is_empty() && born_at.is_none() {
                born_at = Some(at);
            }
        }
        let at = born_at.expect("born");
        assert!((50_000..=66_666).contains(&at), "{at}");
        // Deaths too: unseen for 10 periods of 33 ms, however many frames came meanwhile.
        let mut alive_until = 0;
        for k in 12..200u64 {
            let at = k * 11_111;
            if !t.frame(at, &[], &[], &|_| true).is_empty() {
                alive_until = at;
            }
        }
        let last_hit = 11 * 11_111;
        assert!(
            alive_until - last_hit < 333_330 && alive_until - last_hit >= 322_000,
            "{alive_until}"
        );
    }

    #[test]
    fn two_crossing_markers_keep_their_ids() {
        let mut t = Tracker::new(TrackerParams::default(), vec![]);
        let dt = 1.0 / 30.0;
        let mut ids = None;
        for k in 0..120u32 {
            let s = f64::from(k) * dt;
            // Cross at s = 2 s, 10 cm apart in y at the crossing.
            let a = m(-1.0 + 0.5 * s, 0.05);
            let b = m(1.0 - 0.5 * s, -0.05);
            let out = t.step((s * 1e6) as u64, &[a, b]);
            if out.len() == 2 {
                let mut by_y: Vec<_> = out.iter().map(|o| (o.id, o.position_m[1] > 0.0)).collect();
                by_y.sort();
                match &ids {
                    None => ids = Some(by_y),
                    Some(prev) => assert_eq!(prev, &by_y, "step {k}"),
                }
            }
        }
        assert!(ids.is_some());
    }
}
