//! When the localization server handles what, sans-IO: the reorder buffer that releases the
//! cameras' frames in capture-time order, the output ticks, and the latency bookkeeping. The
//! server (`adis localize`) reads the clock and the sockets and hands every frame here with
//! its capture time, its arrival time (both [`ServerTime`], the server's clock) and its frame
//! index; the [`Scheduler`] answers with what to do next ([`Action`]): a frame to fuse and
//! track on its own, an output tick, the synthetic cameras' turn, or a wait.
//!
//! **The reorder buffer.** Cameras are not synchronized: each delivers its frames at its own
//! rate and phase, some after a network hop. A frame is held until every awaited camera has
//! delivered a frame captured at or after it (the *watermark*: the oldest of the awaited
//! cameras' newest capture times), then released; frames leave in capture-time order (ties:
//! lab order, then frame index). Awaited are the live cameras (a frame arrived less than
//! [`LIVE_FOR`] ago: a silent camera is not awaited) and the finite replay sources (`files`
//! without `loop`) until they end, also before their first frame. A frame that has waited
//! [`REORDER_WINDOW`] since it arrived is released anyway (a stalled live camera), with every
//! frame captured before it, unless a finite source holds it back: a replay is deterministic
//! whatever the machine's load. A frame captured before one already released (it came later
//! than the window) is dropped and counted, as is the oldest frame of a camera that has
//! [`REORDER_CAPACITY`] frames held (the bound).
//!
//! **Output ticks** lie on a grid of `1 / rate_hz` in capture time. A tick fires once every
//! frame captured up to it is released (a frame captured after it is next, or the watermark
//! is past it): the fixes it sends are the tracks' states after the frames up to the tick.
//! Ticks with no frame between them collapse into the first tick after the next frame (a
//! camera gap is not replayed as a burst of repeats); a tick fired more than 1.5 periods
//! after the previous one, or collapsed, is late. Synthetic cameras see on the server's
//! clock at `rate_hz`, on the same grid ([`Action::Synthetic`]); their frames enter the
//! buffer like any camera's, but are never awaited.
//!
//! The latency figures: from the arrival of the newest frame a tick sends (synthetic
//! cameras only: from the tick) to its last datagram, and the age of its oldest frame then
//! ([`Scheduler::cycle_sent`]); and how long frames are held ([`ScheduleStats::held_us`]).

use crate::config::{CameraSource, Lab};
use crate::fuse::Detection;
use crate::pipeline::DepthDetection;
use adis_common::histogram::Histogram;
use navdata::link::CameraDetections;
use std::collections::{HashMap, VecDeque};
use std::time::Duration;

/// A time on the server's clock: nanoseconds since the server's epoch (when it started).
/// Every input of the sans-IO server code carries one; only the server reads the clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct ServerTime {
    ns: u64,
}

impl ServerTime {
    /// The epoch.
    pub const ZERO: ServerTime = ServerTime { ns: 0 };

    /// The time `since_epoch` after the epoch (what the server's clock reads).
    pub fn from_elapsed(since_epoch: Duration) -> ServerTime {
        ServerTime {
            ns: u64::try_from(since_epoch.as_nanos()).unwrap_or(u64::MAX),
        }
    }

    /// `us` microseconds after the epoch.
    pub fn from_us(us: u64) -> ServerTime {
        ServerTime {
            ns: us.saturating_mul(1_000),
        }
    }

    /// `ms` milliseconds after the epoch.
    pub fn from_ms(ms: u64) -> ServerTime {
        ServerTime {
            ns: ms.saturating_mul(1_000_000),
        }
    }

    /// Since the epoch.
    pub fn since_epoch(self) -> Duration {
        Duration::from_nanos(self.ns)
    }

    /// Since the epoch, whole microseconds.
    pub fn as_us(self) -> u64 {
        self.ns / 1_000
    }

    /// `d` before this time (the epoch at the earliest).
    pub fn saturating_sub(self, d: Duration) -> ServerTime {
        ServerTime {
            ns: self
                .ns
                .saturating_sub(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)),
        }
    }

    /// How long after `earlier` (zero if it is not earlier).
    pub fn saturating_since(self, earlier: ServerTime) -> Duration {
        Duration::from_nanos(self.ns.saturating_sub(earlier.ns))
    }
}

impl std::ops::Add<Duration> for ServerTime {
    type Output = ServerTime;

    fn add(self, d: Duration) -> ServerTime {
        ServerTime {
            ns: self
                .ns
                .saturating_add(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)),
        }
    }
}

/// How long a frame camera counts as live after its last frame (a live camera's frames are
/// awaited by the reorder buffer).
pub const LIVE_FOR: Duration = Duration::from_secs(1);

/// How long a frame is held for a camera that has not delivered one captured at or after it
/// (a stalled live camera), from the frame's arrival. Three periods of a 30 fps camera: a
/// 20 fps camera's next frame plus its delivery jitter comes well within it.
pub const REORDER_WINDOW: Duration = Duration::from_millis(100);

/// Frames held per camera at most (the oldest is dropped beyond it): 0.8 s at 10 fps, more
/// than a reorder window of any camera up to 80 fps.
pub const REORDER_CAPACITY: usize = 8;

/// Latency histogram, 1 µs bins up to 100 ms.
pub fn latency_histogram() -> Histogram {
    Histogram::new(1, 100_000)
}

/// A periodic chore (a status line, a resubscription): due at most once per period.
#[derive(Debug, Clone)]
pub struct Every {
    period: Duration,
    last: Option<ServerTime>,
}

impl Every {
    /// Due at once, then a period after each time it was due.
    pub fn new(period: Duration) -> Every {
        Every { period, last: None }
    }

    /// First due a period after `now`.
    pub fn starting(period: Duration, now: ServerTime) -> Every {
        Every {
            period,
            last: Some(now),
        }
    }

    /// Whether it is due at `now` (if so, the next time is a period later).
    pub fn due(&mut self, now: ServerTime) -> bool {
        let due = self
            .last
            .is_none_or(|t| now.saturating_since(t) >= self.period);
        if due {
            self.last = Some(now);
        }
        due
    }
}

/// One camera's frame, as the reorder buffer holds and releases it.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The camera (lab index).
    pub camera: usize,
    /// When it was captured, on the server's clock (module docs; docs/localization.md names
    /// each source's capture time).
    pub captured: ServerTime,
    /// When it reached the server (a local frame: when its source returned it; a remote one:
    /// when its datagram arrived).
    pub arrived: ServerTime,
    /// The camera's frame index (a camera node's `frame_seq`; a local source's counter).
    pub frame_index: u64,
    /// What the camera found in it (apparent floor points).
    pub detections: Vec<Detection>,
    /// A depth camera's detections (synthetic depth cameras).
    pub depth: Vec<DepthDetection>,
    /// A camera node's frame dated by its clock estimate: the estimate's error bound, µs
    /// (`None`: a local frame, or a node's frame dated by its arrival).
    pub clock_error_us: Option<u32>,
}

/// A camera node's datagram that fills no slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum RemoteRejected {
    /// No remote camera of the lab has this id.
    #[error("no remote camera {0} in the lab")]
    UnknownCamera(u16),
}

/// What the server does next.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Nothing until `until` (or until a frame arrives).
    Wait {
        /// The deadline (also [`Scheduler::deadline`]).
        until: ServerTime,
    },
    /// The synthetic cameras see now: their frames, captured at `at`, go to
    /// [`Scheduler::frame`]; then poll again.
    Synthetic {
        /// The capture time (the server's clock now).
        at: ServerTime,
    },
    /// The next frame in capture-time order: fuse and track it, then poll again.
    Frame(Frame),
    /// An output tick: send the fixes now, then [`Scheduler::cycle_sent`].
    Cycle(Cycle),
}

/// An output tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Cycle {
    /// When it fired (the server's clock).
    pub time: ServerTime,
    /// Its place on the capture-time grid: microseconds on the server's clock. The fixes it
    /// sends carry their own capture times.
    pub timestamp_us: u64,
    /// The cameras whose frames were released since the previous tick, in lab order.
    pub cameras: Vec<usize>,
    /// The arrival of the newest frame released since the previous tick (None: none).
    pub newest_frame: Option<ServerTime>,
    /// The arrival of the oldest frame released since the previous tick (None: none).
    pub oldest_frame: Option<ServerTime>,
    /// Whether it fired more than 1.5 periods after the previous tick.
    pub late: bool,
}

/// The scheduler's counters.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScheduleStats {
    /// Ticks sent (counted when their datagrams are out: [`Scheduler::cycle_sent`]).
    pub cycles: u64,
    /// Ticks fired more than 1.5 periods after the previous one (or collapsed into a later
    /// one: each skipped tick counts).
    pub late_cycles: u64,
    /// Frames received per camera, in lab order (synthetic cameras: 0).
    pub frames: Vec<u64>,
    /// Detections in those frames per camera, in lab order.
    pub frame_detections: Vec<u64>,
    /// Frames dropped per camera because the camera had [`REORDER_CAPACITY`] held.
    pub dropped: Vec<u64>,
    /// Frames dropped per camera because they were captured before a frame already
    /// released (they arrived later than the reorder window).
    pub late_frames: Vec<u64>,
    /// Newest frame to last datagram of the tick, microseconds: p50, p99, max.
    pub latency_us: [u64; 3],
    /// Age of the tick's oldest frame when its last datagram left, microseconds: p50,
    /// p99, max.
    pub oldest_frame_us: [u64; 3],
    /// How long frames were held in the reorder buffer (arrival to release),
    /// microseconds: p50, p99, max.
    pub held_us: [u64; 3],
    /// Tick rate since the scheduler started, Hz.
    pub rate_hz: f64,
}

/// What the scheduler needs to know of a lab camera.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ScheduledCamera {
    /// A detection-level simulated camera: it sees on the server's clock at `rate_hz`.
    Synthetic,
    /// A camera captured in the server's process: its frames come with
    /// [`Scheduler::local_frame`]; awaited while live.
    Local,
    /// A finite local source (`files` without `loop`): awaited until it ends.
    Replay,
    /// A camera node: its frames come with [`Scheduler::remote_frame`]; awaited while live.
    Remote {
        /// Its id (the datagrams' `camera_id`).
        id: u16,
        /// The lab colour of each of its colour classes (by the node's order).
        colours: Vec<u8>,
    },
}

impl ScheduledCamera {
    /// What the scheduler makes of `source`.
    pub fn of(id: u16, source: &CameraSource) -> ScheduledCamera {
        use adis_vision::live::SourceSpec;
        match source {
            CameraSource::Synthetic { .. } | CameraSource::SyntheticDepth { .. } => {
                ScheduledCamera::Synthetic
            }
            CameraSource::Remote { colours } => ScheduledCamera::Remote {
                id,
                colours: colours.clone(),
            },
            CameraSource::Local(live) => match live.source {
                SourceSpec::Files { looped: false, .. }
                | SourceSpec::DepthFiles { looped: false, .. } => ScheduledCamera::Replay,
                _ => ScheduledCamera::Local,
            },
            CameraSource::Kinect { .. } => ScheduledCamera::Local,
        }
    }
}

/// How a camera is awaited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Awaited {
    /// Never (synthetic: its frames are made on demand).
    Never,
    /// While a frame arrived less than [`LIVE_FOR`] ago.
    WhileLive,
    /// Until it ends (a finite replay source).
    UntilEnd,
}

/// The reorder buffer and the output ticks of one lab (module docs).
#[derive(Debug, Clone)]
pub struct Scheduler {
    period: Duration,
    rate_hz: f64,
    window: Duration,
    awaited: Vec<Awaited>,
    has_synthetic: bool,
    has_frame_cameras: bool,
    /// Remote camera id: its index and the lab colour of each of its colour classes.
    remote: HashMap<u16, (usize, Vec<u8>)>,
    /// Held frames per camera, in capture-time order.
    held: Vec<VecDeque<Frame>>,
    /// Each camera's newest capture time delivered.
    newest: Vec<Option<ServerTime>>,
    /// Each camera's last arrival (None: never, or its source ended).
    last_arrival: Vec<Option<ServerTime>>,
    ended: Vec<bool>,
    /// The capture time of the last frame released.
    released_until: Option<ServerTime>,
    /// The next tick's index on the grid (`start + k * period`).
    next_tick: u64,
    /// The next time the synthetic cameras see.
    next_synthetic: ServerTime,
    /// The tick of the synthetic cameras' next turn.
    synthetic_k: u64,
    /// Frames released since the last tick: cameras, newest and oldest arrival.
    since_tick: (Vec<usize>, Option<ServerTime>, Option<ServerTime>),
    /// Whether a frame was released since the last tick.
    new_data: bool,
    start: ServerTime,
    last_cycle: Option<ServerTime>,
    last_poll: ServerTime,
    stats: ScheduleStats,
    latency: Histogram,
    oldest: Histogram,
    held_hist: Histogram,
}

impl Scheduler {
    /// The scheduler of `lab`, started at `now` (the first synthetic frames a period later).
    pub fn for_lab(lab: &Lab, now: ServerTime) -> Scheduler {
        let cameras = lab
            .cameras
            .iter()
            .map(|c| ScheduledCamera::of(c.id, &c.source))
            .collect();
        Scheduler::new(lab.rate_hz, cameras, now)
    }

    /// A scheduler ticking at `rate_hz` for `cameras` (lab order), started at `now`, with
    /// the [`REORDER_WINDOW`].
    pub fn new(rate_hz: f64, cameras: Vec<ScheduledCamera>, now: ServerTime) -> Scheduler {
        let n = cameras.len();
        // A rate out of `adis_common::units::Hertz`'s range (the lab file refuses it) ticks
        // at 30 Hz: the period converts without panicking.
        let rate = adis_common::units::Hertz::new(rate_hz)
            .or_else(|_| adis_common::units::Hertz::new(30.0))
            .ok();
        let period = rate.map_or(Duration::from_millis(33), |r| r.period());
        let remote = cameras
            .iter()
            .enumerate()
            .filter_map(|(i, c)| match c {
                ScheduledCamera::Remote { id, colours } => Some((*id, (i, colours.clone()))),
                _ => None,
            })
            .collect();
        let awaited: Vec<Awaited> = cameras
            .iter()
            .map(|c| match c {
                ScheduledCamera::Synthetic => Awaited::Never,
                ScheduledCamera::Replay => Awaited::UntilEnd,
                ScheduledCamera::Local | ScheduledCamera::Remote { .. } => Awaited::WhileLive,
            })
            .collect();
        Scheduler {
            period,
            rate_hz,
            window: REORDER_WINDOW,
            has_synthetic: awaited.contains(&Awaited::Never),
            has_frame_cameras: awaited.iter().any(|a| *a != Awaited::Never),
            awaited,
            remote,
            held: vec![VecDeque::new(); n],
            newest: vec![None; n],
            last_arrival: vec![None; n],
            ended: vec![false; n],
            released_until: None,
            next_tick: 1,
            next_synthetic: now + Duration::from_micros((1e6 / rate_hz).round() as u64),
            synthetic_k: 1,
            since_tick: (Vec::new(), None, None),
            new_data: false,
            start: now,
            last_cycle: None,
            last_poll: now,
            stats: ScheduleStats {
                frames: vec![0; n],
                frame_detections: vec![0; n],
                dropped: vec![0; n],
                late_frames: vec![0; n],
                ..ScheduleStats::default()
            },
            latency: latency_histogram(),
            oldest: latency_histogram(),
            held_hist: latency_histogram(),
        }
    }

    /// The same with another reorder window (tests, evaluations).
    pub fn with_reorder_window(mut self, window: Duration) -> Scheduler {
        self.window = window;
        self
    }

    /// Whether it ticks on the server's clock alone (no frame cameras).
    pub fn clocked(&self) -> bool {
        !self.has_frame_cameras
    }

    /// The tick period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// When the server must poll again at the latest: at once (the last poll's time) while
    /// frames or a tick are ready.
    pub fn deadline(&self) -> ServerTime {
        let now = self.last_poll;
        if self.ready(now) {
            return now;
        }
        let mut d = if self.has_synthetic {
            self.next_synthetic
        } else {
            now + self.period.mul_f64(1.5)
        };
        for f in self.held.iter().flatten() {
            let timeout = f.arrived + self.window;
            if timeout > now {
                d = d.min(timeout);
            }
        }
        // A live camera that falls silent stops being awaited.
        for (i, a) in self.awaited.iter().enumerate() {
            if *a == Awaited::WhileLive && self.held.iter().any(|q| !q.is_empty()) {
                if let Some(t) = self.last_arrival.get(i).copied().flatten() {
                    let expiry = t + LIVE_FOR;
                    if expiry > now {
                        d = d.min(expiry);
                    }
                }
            }
        }
        d.max(now)
    }

    /// The counters.
    pub fn stats(&self) -> &ScheduleStats {
        &self.stats
    }

    /// Frames held now, per camera.
    pub fn held(&self, camera: usize) -> usize {
        self.held.get(camera).map_or(0, VecDeque::len)
    }

    /// A frame of camera `frame.camera` for the buffer. A frame captured before one already
    /// released is dropped (counted in [`ScheduleStats::late_frames`]); a camera's oldest
    /// held frame is dropped when it has [`REORDER_CAPACITY`] (counted in
    /// [`ScheduleStats::dropped`]).
    pub fn frame(&mut self, frame: Frame) {
        let ci = frame.camera;
        if ci >= self.held.len() {
            return;
        }
        let count = |v: &mut Vec<u64>, by: u64| {
            if let Some(c) = v.get_mut(ci) {
                *c += by;
            }
        };
        if self.awaited.get(ci) != Some(&Awaited::Never) {
            count(&mut self.stats.frames, 1);
            count(
                &mut self.stats.frame_detections,
                frame.detections.len() as u64,
            );
        }
        if let Some(t) = self.last_arrival.get_mut(ci) {
            *t = Some(t.map_or(frame.arrived, |t| t.max(frame.arrived)));
        }
        if let Some(n) = self.newest.get_mut(ci) {
            *n = Some(n.map_or(frame.captured, |n| n.max(frame.captured)));
        }
        if self.released_until.is_some_and(|r| frame.captured < r) {
            count(&mut self.stats.late_frames, 1);
            return;
        }
        let Some(q) = self.held.get_mut(ci) else {
            return;
        };
        if q.len() >= REORDER_CAPACITY {
            q.pop_front();
            count(&mut self.stats.dropped, 1);
        }
        // In capture-time order (a camera's frames normally come in order).
        let at = q
            .iter()
            .rposition(|f| (f.captured, f.frame_index) <= (frame.captured, frame.frame_index))
            .map_or(0, |i| i + 1);
        q.insert(at, frame);
    }

    /// A local camera's frame (its colours are the lab's), captured at `captured`, arrived
    /// at `arrived`, the source's frame `frame_index`.
    pub fn local_frame(
        &mut self,
        camera: usize,
        captured: ServerTime,
        arrived: ServerTime,
        frame_index: u64,
        detections: &[adis_vision::live::FloorDetection],
    ) {
        let dets = detections
            .iter()
            .map(|x| Detection {
                camera,
                position_m: x.position_floor_m,
                colour: x.colour,
            })
            .collect();
        self.frame(Frame {
            camera,
            captured,
            arrived,
            frame_index,
            detections: dets,
            depth: Vec::new(),
            clock_error_us: None,
        });
    }

    /// A camera node's frame, arrived at `arrived`: its colour classes become the lab's
    /// (detections of a class the lab does not map are dropped). Its capture time is the
    /// node's `server_capture` (its capture time mapped onto the server's clock by the node's
    /// clock estimate; never after the arrival), or while the node has no estimate the
    /// arrival less the node's `capture_to_send_us` (the network delay then counts as capture
    /// latency). Returns the camera's index.
    pub fn remote_frame(
        &mut self,
        arrived: ServerTime,
        d: &CameraDetections,
    ) -> Result<usize, RemoteRejected> {
        let (ci, colours) = self
            .remote
            .get(&d.camera_id)
            .ok_or(RemoteRejected::UnknownCamera(d.camera_id))?;
        let ci = *ci;
        let dets = d
            .detections
            .iter()
            .filter_map(|x| {
                let colour = *colours.get(usize::from(x.colour))?;
                Some(Detection {
                    camera: ci,
                    position_m: [
                        f64::from(x.position_floor_m[0]),
                        f64::from(x.position_floor_m[1]),
                    ],
                    colour,
                })
            })
            .collect();
        let captured = match d.server_capture {
            Some(c) => ServerTime::from_us(c.capture_us.min(arrived.as_us())),
            None => arrived.saturating_sub(Duration::from_micros(u64::from(d.capture_to_send_us))),
        };
        self.frame(Frame {
            camera: ci,
            captured,
            arrived,
            frame_index: u64::from(d.frame_seq),
            detections: dets,
            depth: Vec::new(),
            clock_error_us: d.server_capture.map(|c| c.error_us),
        });
        Ok(ci)
    }

    /// A finite local source ended: its camera is no longer awaited.
    pub fn camera_ended(&mut self, camera: usize) {
        if let Some(e) = self.ended.get_mut(camera) {
            *e = true;
        }
        if let Some(t) = self.last_arrival.get_mut(camera) {
            *t = None;
        }
    }

    /// Whether camera `camera` delivered a frame less than [`LIVE_FOR`] before `now`.
    pub fn live(&self, camera: usize, now: ServerTime) -> bool {
        self.last_arrival
            .get(camera)
            .copied()
            .flatten()
            .is_some_and(|t| now.saturating_since(t) < LIVE_FOR)
    }

    /// Whether the buffer waits for camera `i` at `now`.
    fn is_awaited(&self, i: usize, now: ServerTime) -> bool {
        match self.awaited.get(i) {
            Some(Awaited::WhileLive) => self.live(i, now),
            Some(Awaited::UntilEnd) => !self.ended.get(i).copied().unwrap_or(true),
            _ => false,
        }
    }

    /// The watermark: the oldest newest-capture-time of the awaited cameras (None: one of
    /// them has delivered nothing; `Some(MAX)`: none is awaited).
    fn watermark(&self, now: ServerTime) -> Option<ServerTime> {
        let mut w = ServerTime { ns: u64::MAX };
        for i in 0..self.awaited.len() {
            if self.is_awaited(i, now) {
                w = w.min(self.newest.get(i).copied().flatten()?);
            }
        }
        Some(w)
    }

    /// The held frame first in capture-time order: its camera.
    fn head(&self) -> Option<usize> {
        self.held
            .iter()
            .enumerate()
            .filter_map(|(i, q)| q.front().map(|f| (f.captured, i, f.frame_index)))
            .min()
            .map(|(_, i, _)| i)
    }

    /// Up to which capture time frames may be released at `now`: the watermark, or the
    /// newest held frame that waited the window (unless a finite source holds it back).
    fn release_limit(&self, now: ServerTime) -> Option<ServerTime> {
        let w = self.watermark(now);
        // The finite sources' own watermark: they are waited for however long it takes.
        let mut finite = ServerTime { ns: u64::MAX };
        for i in 0..self.awaited.len() {
            if self.awaited.get(i) == Some(&Awaited::UntilEnd) && self.is_awaited(i, now) {
                match self.newest.get(i).copied().flatten() {
                    Some(t) => finite = finite.min(t),
                    None => return w,
                }
            }
        }
        let forced = self
            .held
            .iter()
            .flatten()
            .filter(|f| now.saturating_since(f.arrived) >= self.window && f.captured <= finite)
            .map(|f| f.captured)
            .max();
        match (w, forced) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        }
    }

    /// Whether a frame or a tick is ready at `now`.
    fn ready(&self, now: ServerTime) -> bool {
        let limit = self.release_limit(now);
        if let Some(h) = self.head().and_then(|i| self.held.get(i)?.front()) {
            if limit.is_some_and(|l| h.captured <= l) {
                return true;
            }
        }
        self.tick_due(now).is_some()
    }

    /// The grid time of tick `k`.
    fn tick_time(&self, k: u64) -> ServerTime {
        let us = (k as f64 * 1e6 / self.rate_hz).round() as u64;
        self.start + Duration::from_micros(us)
    }

    /// The last tick at or before `t` (`strict`: before), if any.
    fn last_tick(&self, t: ServerTime, strict: bool) -> Option<u64> {
        let since_s = t.saturating_since(self.start).as_secs_f64();
        let mut k = (since_s * self.rate_hz).floor() as u64 + 1;
        let after = |k: u64| {
            let tk = self.tick_time(k);
            if strict {
                tk >= t
            } else {
                tk > t
            }
        };
        while k > 0 && after(k) {
            k -= 1;
        }
        (!after(k)).then_some(k)
    }

    /// The tick due at `now`, if any: the last grid tick before the next releasable frame,
    /// or, with nothing to release, at or before everything released and the watermark.
    fn tick_due(&self, now: ServerTime) -> Option<u64> {
        let released = self.released_until?;
        let limit = self.release_limit(now);
        let head = self
            .head()
            .and_then(|i| self.held.get(i)?.front())
            .map(|f| f.captured)
            .filter(|c| limit.is_some_and(|l| *c <= l));
        match head {
            // Ticks strictly before the next frame: the first of them when frames came since
            // the last tick; then, with no new frame, the one left, or none when several are
            // left (they collapse into the first tick after the frame: a stall is not
            // replayed as a burst).
            Some(c) => {
                let k = self.last_tick(c, true)?;
                if k < self.next_tick {
                    None
                } else if self.new_data {
                    Some(self.next_tick)
                } else {
                    (k == self.next_tick).then_some(k)
                }
            }
            // Ticks up to what is released.
            None => {
                let k = self.last_tick(released, false)?;
                (k >= self.next_tick).then_some(k)
            }
        }
    }

    /// What to do at `now`: the server asks after each input and when the deadline passed,
    /// and again at once after an action other than a wait.
    pub fn poll(&mut self, now: ServerTime) -> Action {
        self.last_poll = self.last_poll.max(now);
        if self.has_synthetic && now >= self.next_synthetic {
            // On time: the frames are stamped on the tick grid; late by a period or more:
            // now, and their turns go on from the next tick after now.
            let on_grid = self.next_synthetic;
            let next = self.tick_time(self.synthetic_k + 1);
            let at = if next <= now {
                self.synthetic_k = self.last_tick(now, false).unwrap_or(0) + 1;
                now
            } else {
                self.synthetic_k += 1;
                on_grid
            };
            self.next_synthetic = self.tick_time(self.synthetic_k);
            return Action::Synthetic { at };
        }
        if let Some(k) = self.tick_due(now) {
            return Action::Cycle(self.fire(k, now));
        }
        let limit = self.release_limit(now);
        if let Some(i) = self.head() {
            let ok = self
                .held
                .get(i)
                .and_then(VecDeque::front)
                .is_some_and(|f| limit.is_some_and(|l| f.captured <= l));
            if ok {
                if let Some(f) = self.held.get_mut(i).and_then(VecDeque::pop_front) {
                    self.released_until = Some(f.captured);
                    self.new_data = true;
                    self.held_hist
                        .record(now.saturating_since(f.arrived).as_micros() as u64);
                    if self.awaited.get(i) != Some(&Awaited::Never) {
                        let (cams, newest, oldest) = &mut self.since_tick;
                        if !cams.contains(&i) {
                            cams.push(i);
                        }
                        *newest = Some(newest.map_or(f.arrived, |t| t.max(f.arrived)));
                        *oldest = Some(oldest.map_or(f.arrived, |t| t.min(f.arrived)));
                    }
                    return Action::Frame(f);
                }
            }
        }
        Action::Wait {
            until: self.deadline(),
        }
    }

    /// Fires tick `k` at `now` (collapsing the ticks before it not yet fired).
    fn fire(&mut self, k: u64, now: ServerTime) -> Cycle {
        // The first tick is no late one, however far the first frame is from the epoch.
        let skipped = if self.last_cycle.is_some() {
            k.saturating_sub(self.next_tick)
        } else {
            0
        };
        self.next_tick = k + 1;
        let late = skipped > 0
            || self
                .last_cycle
                .is_some_and(|prev| now.saturating_since(prev) > self.period.mul_f64(1.5));
        if late {
            self.stats.late_cycles += skipped.max(1);
        }
        self.last_cycle = Some(now);
        self.new_data = false;
        let (mut cameras, newest_frame, oldest_frame) = std::mem::take(&mut self.since_tick);
        cameras.sort_unstable();
        Cycle {
            time: now,
            timestamp_us: self.tick_time(k).as_us(),
            cameras,
            newest_frame,
            oldest_frame,
            late,
        }
    }

    /// `cycle`'s last datagram left at `now`: the tick counts, with its latencies.
    pub fn cycle_sent(&mut self, cycle: &Cycle, now: ServerTime) {
        let age = |t: Option<ServerTime>| {
            now.saturating_since(t.unwrap_or(cycle.time)).as_micros() as u64
        };
        self.latency.record(age(cycle.newest_frame));
        self.oldest.record(age(cycle.oldest_frame));
        self.stats.cycles += 1;
        let q = |h: &Histogram| [h.quantile_low(0.5), h.quantile_low(0.99), h.max()];
        self.stats.latency_us = q(&self.latency);
        self.stats.oldest_frame_us = q(&self.oldest);
        self.stats.held_us = q(&self.held_hist);
        self.stats.rate_hz =
            self.stats.cycles as f64 / now.saturating_since(self.start).as_secs_f64().max(1e-9);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use navdata::link::FloorDetection as NodeDetection;

    // The manual clock: milliseconds since the epoch. At 10 Hz a tick is 100 ms.
    fn t(ms: u64) -> ServerTime {
        ServerTime::from_ms(ms)
    }

    fn det(camera: usize, x: f64) -> Detection {
        Detection {
            camera,
            position_m: [x, 0.0],
            colour: 0,
        }
    }

    fn frame(camera: usize, captured: u64, arrived: u64, index: u64) -> Frame {
        Frame {
            camera,
            captured: t(captured),
            arrived: t(arrived),
            frame_index: index,
            detections: vec![det(camera, captured as f64)],
            depth: Vec::new(),
            clock_error_us: None,
        }
    }

    /// Everything the scheduler does at `now` until it waits: frames as (camera, captured
    /// ms), ticks as (usize::MAX, grid ms); and the wait's deadline.
    fn drain(s: &mut Scheduler, now: u64) -> (Vec<(usize, u64)>, ServerTime) {
        let mut out = Vec::new();
        for _ in 0..100 {
            match s.poll(t(now)) {
                Action::Frame(f) => out.push((f.camera, f.captured.as_us() / 1000)),
                Action::Cycle(c) => out.push((usize::MAX, c.timestamp_us / 1000)),
                Action::Synthetic { at } => out.push((usize::MAX - 1, at.as_us() / 1000)),
                Action::Wait { until } => return (out, until),
            }
        }
        panic!("no wait at {now} ms: {out:?}");
    }

    const TICK: usize = usize::MAX;

    #[test]
    fn frames_leave_in_capture_time_order_whatever_order_they_arrive_in() {
        let mut s = Scheduler::new(10.0, vec![ScheduledCamera::Local; 2], t(0));
        // Both cameras live: camera 1's frame of 5 waits for camera 0 to pass 5.
        s.frame(frame(0, 0, 3, 0));
        s.frame(frame(1, 5, 9, 0));
        assert_eq!(drain(&mut s, 9).0, vec![(0, 0)]);
        // Camera 0's frame captured at 40 arrives; camera 1's of 30 comes after it.
        s.frame(frame(0, 40, 44, 1));
        assert_eq!(
            drain(&mut s, 44).0,
            vec![(1, 5)],
            "40 waits: camera 1 is at 5"
        );
        s.frame(frame(1, 30, 47, 1));
        assert_eq!(
            drain(&mut s, 47).0,
            vec![(1, 30)],
            "40 still waits for camera 1"
        );
        s.frame(frame(1, 60, 62, 2));
        assert_eq!(drain(&mut s, 62).0, vec![(0, 40)]);
        s.frame(frame(0, 110, 113, 2));
        // 60 goes; 110 and the tick of 100 wait (camera 1 may still send a frame before 100).
        assert_eq!(drain(&mut s, 113).0, vec![(1, 60)]);
        s.frame(frame(1, 90, 115, 3));
        assert_eq!(drain(&mut s, 115).0, vec![(1, 90)]);
        s.frame(frame(1, 120, 122, 4));
        assert_eq!(drain(&mut s, 122).0, vec![(TICK, 100), (0, 110)]);
        // A frame captured before one already released is dropped and counted.
        s.frame(frame(1, 50, 125, 5));
        assert_eq!(drain(&mut s, 125).0, vec![]);
        assert_eq!(s.stats().late_frames, vec![0, 1]);
        assert_eq!(s.stats().frames, vec![3, 6]);
        assert_eq!((s.held(0), s.held(1)), (0, 1));
    }

    #[test]
    fn a_stalled_camera_holds_frames_for_the_reorder_window_then_is_not_awaited() {
        let mut s = Scheduler::new(10.0, vec![ScheduledCamera::Local; 2], t(0));
        s.frame(frame(0, 0, 2, 0));
        s.frame(frame(1, 0, 2, 0));
        assert_eq!(drain(&mut s, 2).0, vec![(0, 0), (1, 0)]);
        // Camera 1 stalls; camera 0's frames are held until 100 ms after they arrived.
        s.frame(frame(0, 30, 33, 1));
        s.frame(frame(0, 60, 63, 2));
        let (out, until) = drain(&mut s, 63);
        assert_eq!((out, until), (vec![], t(133)));
        assert_eq!(drain(&mut s, 132).0, vec![]);
        // At the window: the frame of 30 goes (and any before it); 60 waits its own window.
        assert_eq!(drain(&mut s, 133), (vec![(0, 30)], t(163)));
        s.frame(frame(0, 90, 93, 3));
        s.frame(frame(0, 120, 123, 4));
        // At 163 the frame of 60 goes; the tick of 100 fires only when 120 is next to go.
        assert_eq!(drain(&mut s, 163).0, vec![(0, 60)]);
        // At 223 both have waited the window: 90, the tick of 100, then 120.
        assert_eq!(drain(&mut s, 223).0, vec![(0, 90), (TICK, 100), (0, 120)]);
        // A second after its last frame (2 ms) camera 1 is no longer awaited: camera 0's
        // frames go as soon as they come (120 at the tick of 200, the ticks missed collapse
        // into the one after 1010).
        s.frame(frame(0, 1_010, 1_013, 5));
        assert_eq!(
            drain(&mut s, 1_013).0,
            vec![(TICK, 200), (0, 1_010), (TICK, 1_000)]
        );
        // It comes back: awaited again from its first frame.
        s.frame(frame(1, 1_020, 1_030, 9));
        s.frame(frame(0, 1_040, 1_043, 6));
        assert_eq!(drain(&mut s, 1_043).0, vec![(1, 1_020)]);
        assert_eq!(s.stats().late_frames, vec![0, 0]);
    }

    #[test]
    fn a_replay_is_awaited_until_it_ends_however_long_it_stalls() {
        let mut s = Scheduler::new(
            10.0,
            vec![ScheduledCamera::Replay, ScheduledCamera::Local],
            t(0),
        );
        // The replay has delivered nothing yet: the live camera's frames wait for it, past
        // the reorder window.
        s.frame(frame(1, 0, 1, 0));
        s.frame(frame(1, 50, 51, 1));
        assert_eq!(drain(&mut s, 500).0, vec![]);
        s.frame(frame(0, 0, 600, 0));
        assert_eq!(drain(&mut s, 600).0, vec![(0, 0), (1, 0)]);
        // Stalled for seconds: still awaited (the live camera's frame of 50 goes by the
        // window only once the replay is past it).
        assert_eq!(drain(&mut s, 3_000).0, vec![]);
        s.frame(frame(0, 40, 3_001, 1));
        assert_eq!(drain(&mut s, 3_001).0, vec![(0, 40)]);
        // It ends: no longer awaited, the rest goes.
        s.camera_ended(0);
        assert_eq!(drain(&mut s, 3_002).0, vec![(1, 50)]);
        s.frame(frame(1, 150, 3_010, 2));
        assert_eq!(drain(&mut s, 3_010).0, vec![(TICK, 100), (1, 150)]);
    }

    #[test]
    fn each_camera_holds_at_most_the_bound_and_drops_its_oldest() {
        let mut s = Scheduler::new(
            10.0,
            vec![ScheduledCamera::Replay, ScheduledCamera::Local],
            t(0),
        );
        let n = REORDER_CAPACITY as u64 + 3;
        for k in 0..n {
            s.frame(frame(1, 10 * k, 10 * k + 1, k));
        }
        assert_eq!(s.held(1), REORDER_CAPACITY);
        assert_eq!(s.stats().dropped, vec![0, 3]);
        s.camera_ended(0);
        let (out, _) = drain(&mut s, 200);
        let frames: Vec<u64> = out.iter().filter(|f| f.0 == 1).map(|f| f.1).collect();
        assert_eq!(frames, (3..n).map(|k| 10 * k).collect::<Vec<_>>());
    }

    #[test]
    fn ticks_lie_on_the_capture_time_grid_and_a_stall_is_one_late_tick() {
        let mut s = Scheduler::new(10.0, vec![ScheduledCamera::Local], t(0));
        // A 25 fps camera: the 10 Hz ticks fire between its frames.
        let mut out = Vec::new();
        for k in 0..10u64 {
            s.frame(frame(0, 40 * k, 40 * k + 3, k));
            out.extend(drain(&mut s, 40 * k + 3).0);
        }
        let ticks: Vec<u64> = out.iter().filter(|f| f.0 == TICK).map(|f| f.1).collect();
        assert_eq!(ticks, vec![100, 200, 300]);
        // The tick of 200 fires after the frame of 200, before the frame of 240.
        let i = out.iter().position(|f| *f == (TICK, 200)).unwrap();
        assert_eq!((out[i - 1], out[i + 1]), ((0, 200), (0, 240)));
        // Nothing from 360 to 900: the frames of 320 and 360 go out at the tick of 400, the
        // four after it collapse into the tick after the frame of 900.
        s.frame(frame(0, 900, 903, 10));
        let (out, _) = drain(&mut s, 903);
        assert_eq!(out, vec![(TICK, 400), (0, 900), (TICK, 900)]);
        // Late: the tick of 400 (fired 580 ms after the one before) and the four collapsed.
        assert_eq!(s.stats().late_cycles, 5);
    }

    #[test]
    fn synthetic_cameras_see_on_the_clock_and_skip_late_ticks() {
        let mut s = Scheduler::new(10.0, vec![ScheduledCamera::Synthetic; 2], t(0));
        assert!(s.clocked());
        assert_eq!(drain(&mut s, 50), (vec![], t(100)));
        // Their turn at 100 (a little late: stamped on the grid), the tick after their frame.
        assert_eq!(drain(&mut s, 103).0, vec![(TICK - 1, 100)]);
        s.frame(frame(0, 100, 103, 0));
        s.frame(frame(1, 100, 103, 0));
        assert_eq!(
            drain(&mut s, 103),
            (vec![(0, 100), (1, 100), (TICK, 100)], t(200))
        );
        // Stalled: the turn comes late, stamped now, one tick for the ticks missed; the next
        // turn is back on the grid.
        assert_eq!(drain(&mut s, 470).0, vec![(TICK - 1, 470)]);
        s.frame(frame(0, 470, 470, 1));
        let (out, until) = drain(&mut s, 470);
        assert_eq!((out, until), (vec![(0, 470), (TICK, 400)], t(500)));
        assert_eq!(s.stats().late_cycles, 2);
        assert_eq!(
            s.stats().frames,
            vec![0, 0],
            "synthetic frames are not counted"
        );
    }

    fn node(camera_id: u16, colours: &[u8], capture_to_send_us: u32) -> CameraDetections {
        let mut detections = heapless::Vec::new();
        for (i, c) in colours.iter().enumerate() {
            let _ = detections.push(NodeDetection {
                colour: *c,
                position_floor_m: [i as f32, 0.5],
                pixel_px: [0.0, 0.0],
            });
        }
        CameraDetections {
            camera_id,
            frame_seq: 17,
            timestamp_us: 0,
            capture_to_send_us,
            server_capture: None,
            detections,
        }
    }

    #[test]
    fn a_remote_frame_is_captured_its_capture_to_send_before_it_arrived() {
        let remote = ScheduledCamera::Remote {
            id: 7,
            colours: vec![2, 0],
        };
        let mut s = Scheduler::new(10.0, vec![remote], t(0));
        assert_eq!(
            s.remote_frame(t(10), &node(9, &[0], 0)),
            Err(RemoteRejected::UnknownCamera(9))
        );
        // Node classes 0 and 1 are the lab's 2 and 0; class 5 is not mapped.
        assert_eq!(s.remote_frame(t(50), &node(7, &[0, 1, 5], 12_000)), Ok(0));
        let f = match s.poll(t(50)) {
            Action::Frame(f) => f,
            a => panic!("{a:?}"),
        };
        let d = |colour, x| Detection {
            camera: 0,
            position_m: [x, 0.5],
            colour,
        };
        assert_eq!(f.detections, vec![d(2, 0.0), d(0, 1.0)]);
        assert_eq!((f.captured, f.arrived, f.frame_index), (t(38), t(50), 17));
        assert_eq!(s.stats().frame_detections, vec![2]);
        // With the node's clock estimate: its mapped capture time, whatever the delay.
        let mut mapped = node(7, &[0], 12_000);
        mapped.server_capture = Some(navdata::link::ServerCapture {
            capture_us: 60_500,
            error_us: 300,
        });
        assert_eq!(s.remote_frame(t(80), &mapped), Ok(0));
        let f = loop {
            match s.poll(t(80)) {
                Action::Frame(f) => break f,
                Action::Cycle(_) => {}
                a => panic!("{a:?}"),
            }
        };
        assert_eq!((f.captured.as_us(), f.clock_error_us), (60_500, Some(300)));
    }

    #[test]
    fn latencies_count_from_the_newest_and_oldest_frame_of_a_tick() {
        let mut s = Scheduler::new(10.0, vec![ScheduledCamera::Local; 2], t(0));
        s.frame(frame(0, 90, 92, 0));
        s.frame(frame(1, 95, 99, 0));
        drain(&mut s, 99);
        s.frame(frame(0, 110, 112, 1));
        s.frame(frame(1, 120, 125, 1));
        // At 125 camera 1's frame of 95 goes, then the tick of 100 (with 90 and 95).
        let c = match (s.poll(t(125)), s.poll(t(125))) {
            (Action::Frame(_), Action::Cycle(c)) => c,
            a => panic!("{a:?}"),
        };
        assert_eq!(c.cameras, vec![0, 1]);
        assert_eq!((c.newest_frame, c.oldest_frame), (Some(t(99)), Some(t(92))));
        s.cycle_sent(&c, t(126));
        assert_eq!(s.stats().latency_us, [27_000; 3]);
        assert_eq!(s.stats().oldest_frame_us, [34_000; 3]);
        assert_eq!(s.stats().cycles, 1);
    }

    #[test]
    fn every_is_due_once_a_period() {
        let mut e = Every::new(Duration::from_secs(1));
        assert!(e.due(t(0)));
        assert!(!e.due(t(999)));
        assert!(e.due(t(1_000)));
        let mut e = Every::starting(Duration::from_millis(500), t(100));
        assert!(!e.due(t(599)));
        assert!(e.due(t(600)));
        assert!(!e.due(t(700)));
    }

    #[test]
    fn histogram_quantiles() {
        let mut h = latency_histogram();
        for us in 1..=100 {
            h.record(us);
        }
        assert_eq!(
            (h.quantile_low(0.5), h.quantile_low(0.99), h.max()),
            (50, 99, 100)
        );
        h.record(10_000_000);
        assert_eq!(h.max(), 10_000_000);
    }
}
