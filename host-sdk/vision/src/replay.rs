//! In-step replay of recorded cameras: every replayed camera of one lab (or one camera node)
//! releases its frames on ONE shared clock, in capture-time order.
//!
//! A frame with recording time t is released at `start + t / speed`, the same `start` for
//! every camera: the moment every camera has its first frame ready (opened, warmed, decoded
//! and detected), so no camera's warm-up shifts it against the others. As fast as possible
//! ([`ReplayPacing::AsFastAsPossible`]) drops the waiting but keeps the order. Releases are
//! serialized: a camera may release only when no other camera's next frame is earlier (ties:
//! the lower camera index first), and the next release waits until the camera holding the
//! turn has delivered its frame (into a bounded queue with backpressure, [`crate::queue`]), so
//! the consumer receives the frames of all cameras in capture-time order, on every run.
//!
//! [`ReplaySequencer`] is the decision, sans-IO (time is an argument: a `Duration` since the
//! caller's epoch); [`ReplayClock`] is the same for capture threads, with a mutex, a condition
//! variable and the monotonic clock.

use super::stamp::ReplayPacing;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq)]
enum Slot {
    /// Not heard from yet (opening).
    Unknown,
    /// Its next frame's recording time; `ready`: the frame is prepared and its thread waits.
    Next { t: Duration, ready: bool },
    /// No more frames.
    Ended,
}

/// What the shared replay clock says now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// `camera` may release its frame now (it was due at `due`, caller time).
    Release {
        /// Which camera.
        camera: usize,
        /// When it was due (caller time; `start` as fast as possible).
        due: Duration,
    },
    /// The next frame is due at this caller time.
    WaitUntil(Duration),
    /// Waiting for a camera: one has not said when its next frame is, or has not prepared
    /// it, or is delivering the last one.
    Blocked,
    /// Every camera has ended.
    Finished,
}

/// The shared replay clock's decisions, sans-IO.
#[derive(Debug, Clone)]
pub struct ReplaySequencer {
    pacing: ReplayPacing,
    slots: Vec<Slot>,
    start: Option<Duration>,
    holder: Option<usize>,
    released: u64,
}

impl ReplaySequencer {
    /// A clock for `cameras` replayed cameras (indices 0..cameras).
    pub fn new(cameras: usize, pacing: ReplayPacing) -> ReplaySequencer {
        ReplaySequencer {
            pacing,
            slots: vec![Slot::Unknown; cameras],
            start: None,
            holder: None,
            released: 0,
        }
    }

    /// The pacing.
    pub fn pacing(&self) -> ReplayPacing {
        self.pacing
    }

    /// The replay's start (caller time), once every camera was ready.
    pub fn start(&self) -> Option<Duration> {
        self.start
    }

    /// Frames released so far.
    pub fn released(&self) -> u64 {
        self.released
    }

    /// `camera`'s next frame has recording time `t` (`None`: it has no more). Said at open,
    /// and by [`ReplaySequencer::delivered`] after each frame.
    pub fn announce(&mut self, camera: usize, t: Option<Duration>) {
        if let Some(s) = self.slots.get_mut(camera) {
            *s = match t {
                Some(t) => Slot::Next { t, ready: false },
                None => Slot::Ended,
            };
        }
    }

    /// `camera`'s announced frame is prepared; its thread waits for its turn.
    pub fn ready(&mut self, camera: usize) {
        if let Some(Slot::Next { ready, .. }) = self.slots.get_mut(camera) {
            *ready = true;
        }
    }

    /// `camera` stops (its thread ends, or its source failed for good).
    pub fn end(&mut self, camera: usize) {
        if let Some(s) = self.slots.get_mut(camera) {
            *s = Slot::Ended;
        }
        if self.holder == Some(camera) {
            self.holder = None;
        }
    }

    /// The release time of recording time `t`, once started.
    pub fn due(&self, t: Duration) -> Option<Duration> {
        let start = self.start?;
        Some(match self.pacing {
            ReplayPacing::Speed(v) if adis_common::units::Speed::new(v).is_ok() => {
                start + Duration::from_secs_f64(t.as_secs_f64() / v)
            }
            _ => start,
        })
    }

    /// What happens at `now` (caller time). Starts the clock when every camera that has not
    /// ended has its first frame ready.
    pub fn decide(&mut self, now: Duration) -> Decision {
        if self.holder.is_some() {
            return Decision::Blocked;
        }
        let mut best: Option<(Duration, usize)> = None;
        let mut all_ready = true;
        for (k, s) in self.slots.iter().enumerate() {
            match *s {
                Slot::Unknown => return Decision::Blocked,
                Slot::Ended => {}
                Slot::Next { t, ready } => {
                    all_ready &= ready;
                    if best.is_none_or(|(bt, _)| t < bt) {
                        best = Some((t, k));
                    }
                }
            }
        }
        let Some((t, camera)) = best else {
            return Decision::Finished;
        };
        if self.start.is_none() {
            if !all_ready {
                return Decision::Blocked;
            }
            self.start = Some(now);
        }
        if !matches!(self.slots.get(camera), Some(Slot::Next { ready: true, .. })) {
            // The earliest frame is not prepared yet: nobody may overtake it.
            return Decision::Blocked;
        }
        let due = self.due(t).unwrap_or(now);
        if now >= due {
            Decision::Release { camera, due }
        } else {
            Decision::WaitUntil(due)
        }
    }

    /// Takes the turn for `camera` if [`ReplaySequencer::decide`] releases it at `now`.
    pub fn take(&mut self, camera: usize, now: Duration) -> bool {
        match self.decide(now) {
            Decision::Release { camera: c, .. } if c == camera => {
                self.holder = Some(camera);
                self.released += 1;
                true
            }
            _ => false,
        }
    }

    /// `camera` has delivered the frame it took the turn for; `next` is its next frame's
    /// recording time (`None`: no more).
    pub fn delivered(&mut self, camera: usize, next: Option<Duration>) {
        if self.holder == Some(camera) {
            self.holder = None;
        }
        self.announce(camera, next);
    }
}

/// The shared replay clock of capture threads: a [`ReplaySequencer`] behind a mutex, on the
/// monotonic clock from its creation.
#[derive(Debug)]
pub struct ReplayClock {
    epoch: Instant,
    seq: Mutex<ReplaySequencer>,
    changed: Condvar,
}

impl ReplayClock {
    /// A clock for `cameras` replayed cameras.
    pub fn new(cameras: usize, pacing: ReplayPacing) -> Arc<ReplayClock> {
        Arc::new(ReplayClock {
            epoch: Instant::now(),
            seq: Mutex::new(ReplaySequencer::new(cameras, pacing)),
            changed: Condvar::new(),
        })
    }

    /// Camera `index`'s handle (give each replayed camera its own index, from 0). Dropping
    /// it ends the camera, so a thread that quits never holds the others up.
    pub fn participant(self: &Arc<ReplayClock>, index: usize) -> ReplayTurn {
        ReplayTurn {
            clock: self.clone(),
            index,
        }
    }

    /// The replay's start, once every camera was ready.
    pub fn start(&self) -> Option<Instant> {
        let s = self.seq.lock().ok()?.start()?;
        Some(self.epoch + s)
    }

    /// The pacing.
    pub fn pacing(&self) -> ReplayPacing {
        self.seq
            .lock()
            .map(|s| s.pacing())
            .unwrap_or(ReplayPacing::AsFastAsPossible)
    }

    fn with<T>(&self, f: impl FnOnce(&mut ReplaySequencer) -> T) -> Option<T> {
        let mut s = self.seq.lock().ok()?;
        let out = f(&mut s);
        drop(s);
        self.changed.notify_all();
        Some(out)
    }
}

/// One replayed camera's handle on the [`ReplayClock`].
#[derive(Debug)]
pub struct ReplayTurn {
    clock: Arc<ReplayClock>,
    index: usize,
}

impl ReplayTurn {
    /// Its index.
    pub fn index(&self) -> usize {
        self.index
    }

    /// The clock.
    pub fn clock(&self) -> &Arc<ReplayClock> {
        &self.clock
    }

    /// Says when this camera's next frame is (`None`: it has none).
    pub fn announce(&self, t: Option<Duration>) {
        self.clock.with(|s| s.announce(self.index, t));
    }

    /// Waits until this camera's announced (and prepared) frame may be released: returns
    /// true with the turn held (call [`ReplayTurn::delivered`] after handing the frame on),
    /// false if `stop` was set or the clock is gone.
    pub fn wait_turn(&self, stop: &AtomicBool) -> bool {
        let c = &self.clock;
        let Ok(mut s) = c.seq.lock() else {
            return false;
        };
        s.ready(self.index);
        c.changed.notify_all();
        loop {
            if stop.load(Ordering::Relaxed) {
                return false;
            }
            let now = c.epoch.elapsed();
            if s.take(self.index, now) {
                return true;
            }
            let wait = match s.decide(now) {
                Decision::WaitUntil(due) => {
                    (due.saturating_sub(now)).min(Duration::from_millis(100))
                }
                Decision::Release { .. } => {
                    // Another camera's turn: wake it.
                    c.changed.notify_all();
                    Duration::from_millis(100)
                }
                Decision::Blocked => Duration::from_millis(100),
                Decision::Finished => return false,
            };
            s = match c.changed.wait_timeout(s, wait) {
                Ok((g, _)) => g,
                Err(_) => return false,
            };
        }
    }

    /// The frame of the turn was handed on; `next` is this camera's next frame's recording
    /// time (`None`: no more).
    pub fn delivered(&self, next: Option<Duration>) {
        self.clock.with(|s| s.delivered(self.index, next));
    }
}

impl Drop for ReplayTurn {
    fn drop(&mut self) {
        self.clock.with(|s| s.end(self.index));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs cameras of the given frame times on a manual clock: each prepares its next frame
    /// at once, releases when the clock says, and delivers at once. Returns (camera,
    /// recording time, release time) in release order.
    fn run(times: &[Vec<Duration>], pacing: ReplayPacing) -> Vec<(usize, Duration, Duration)> {
        let mut seq = ReplaySequencer::new(times.len(), pacing);
        let mut next = vec![0usize; times.len()];
        // Cameras open at different moments: the clock waits for all of them.
        let mut now = Duration::from_millis(5);
        for (k, t) in times.iter().enumerate() {
            assert!(!matches!(seq.decide(now), Decision::Release { .. }));
            seq.announce(k, t.first().copied());
            seq.ready(k);
            now += Duration::from_millis(7);
        }
        let mut out = Vec::new();
        for _ in 0..10_000 {
            match seq.decide(now) {
                Decision::Release { camera, .. } => {
                    assert!(seq.take(camera, now));
                    // Nobody else while the holder delivers.
                    assert_eq!(seq.decide(now), Decision::Blocked);
                    out.push((camera, times[camera][next[camera]], now));
                    next[camera] += 1;
                    seq.delivered(camera, times[camera].get(next[camera]).copied());
                    seq.ready(camera);
                }
                Decision::WaitUntil(t) => {
                    assert!(t > now);
                    now = t;
                }
                Decision::Blocked => panic!("blocked with every camera ready"),
                Decision::Finished => break,
            }
        }
        out
    }

    fn periodic(n: u32, rate_hz: f64, phase_s: f64) -> Vec<Duration> {
        (0..n)
            .map(|k| Duration::from_secs_f64(phase_s + f64::from(k) / rate_hz))
            .collect()
    }

    #[test]
    fn cameras_of_different_rates_release_in_capture_time_order_on_one_clock() {
        let times = vec![
            periodic(30, 30.0, 0.0),
            periodic(25, 25.0, 0.004),
            periodic(20, 20.0, 0.011),
        ];
        let out = run(&times, ReplayPacing::Speed(1.0));
        assert_eq!(out.len(), 75);
        // Capture-time order across cameras.
        for w in out.windows(2) {
            assert!(w[0].1 <= w[1].1, "{:?} before {:?}", w[0], w[1]);
        }
        // One start for all: the moment the last camera was ready (5 + 3 x 7 ms).
        let start = Duration::from_millis(26);
        for &(_, t, at) in &out {
            assert_eq!(at, start + t);
        }
        // Every camera's frames, each once.
        for (k, t) in times.iter().enumerate() {
            let mine: Vec<Duration> = out.iter().filter(|o| o.0 == k).map(|o| o.1).collect();
            assert_eq!(&mine, t);
        }
    }

    #[test]
    fn speed_scales_the_release_times_and_max_keeps_the_order() {
        let times = vec![periodic(10, 30.0, 0.0), periodic(8, 20.0, 0.01)];
        let twice = run(&times, ReplayPacing::Speed(2.0));
        let start = Duration::from_millis(19);
        for &(_, t, at) in &twice {
            assert_eq!(at, start + Duration::from_secs_f64(t.as_secs_f64() / 2.0));
        }
        let max = run(&times, ReplayPacing::AsFastAsPossible);
        assert_eq!(max.len(), 18);
        // No waiting at all, the same order as at real speed.
        assert!(max.iter().all(|o| o.2 == start));
        let order =
            |v: &[(usize, Duration, Duration)]| v.iter().map(|o| (o.0, o.1)).collect::<Vec<_>>();
        assert_eq!(order(&max), order(&twice));
    }

    #[test]
    fn a_camera_that_is_not_ready_holds_back_the_later_frames_only() {
        let mut seq = ReplaySequencer::new(2, ReplayPacing::Speed(1.0));
        seq.announce(0, Some(Duration::from_millis(0)));
        seq.announce(1, Some(Duration::from_millis(10)));
        seq.ready(1);
        // Camera 0 has not prepared its first frame: no start, nobody goes.
        assert_eq!(seq.decide(Duration::ZERO), Decision::Blocked);
        seq.ready(0);
        assert_eq!(
            seq.decide(Duration::from_millis(3)),
            Decision::Release {
                camera: 0,
                due: Duration::from_millis(3)
            }
        );
        assert!(
            !seq.take(1, Duration::from_millis(3)),
            "camera 1 overtook camera 0"
        );
        assert!(seq.take(0, Duration::from_millis(3)));
        seq.delivered(0, Some(Duration::from_millis(33)));
        // Camera 0 prepares its next frame (33 ms) slowly; camera 1's (10 ms) is earlier and goes.
        assert_eq!(
            seq.decide(Duration::from_millis(13)),
            Decision::Release {
                camera: 1,
                due: Duration::from_millis(13)
            }
        );
        assert!(seq.take(1, Duration::from_millis(13)));
        seq.delivered(1, Some(Duration::from_millis(40)));
        seq.ready(1);
        // Now camera 0's unprepared 33 ms frame is the earliest: camera 1 waits for it.
        assert_eq!(seq.decide(Duration::from_millis(50)), Decision::Blocked);
        seq.end(0);
        assert!(seq.take(1, Duration::from_millis(50)));
        seq.delivered(1, None);
        assert_eq!(seq.decide(Duration::from_millis(60)), Decision::Finished);
        assert_eq!(seq.released(), 3);
    }

    #[test]
    fn threads_on_the_shared_clock_deliver_in_capture_time_order() {
        let clock = ReplayClock::new(3, ReplayPacing::AsFastAsPossible);
        let stop = Arc::new(AtomicBool::new(false));
        let log = Arc::new(Mutex::new(Vec::new()));
        let mut handles = Vec::new();
        for (k, rate) in [(0usize, 30.0), (1, 25.0), (2, 20.0)] {
            let turn = clock.participant(k);
            let (stop, log) = (stop.clone(), log.clone());
            handles.push(std::thread::spawn(move || {
                let times = periodic(40, rate, 0.001 * k as f64);
                turn.announce(times.first().copied());
                for (i, t) in times.iter().enumerate() {
                    // Prepare the frame (as a decode would), then wait for the turn.
                    std::thread::yield_now();
                    if !turn.wait_turn(&stop) {
                        return;
                    }
                    if let Ok(mut l) = log.lock() {
                        l.push((*t, k));
                    }
                    turn.delivered(times.get(i + 1).copied());
                }
            }));
        }
        for h in handles {
            h.join().unwrap();
        }
        let log = log.lock().unwrap().clone();
        assert_eq!(log.len(), 120);
        let mut sorted = log.clone();
        sorted.sort();
        assert_eq!(log, sorted);
        assert!(clock.start().is_some());
    }
}
