//! How old a position fix is, sans-IO: the fix's capture time (`MarkerFix::timestamp_us`, on
//! the localization server's clock) mapped onto the flight core's clock, and the altitudes
//! of the recent past (eq. 8 needs the drone's height when the camera saw the marker, not
//! when the fix arrived).
//!
//! Clock domains: **server time** (`timestamp_us`: µs on the server's monotonic clock, the
//! capture time of the newest data behind the fix) and **core time** ([`Micros`]: the
//! caller's monotonic clock, the firmware's). The drone and the server share no clock, so
//! [`FixClock`] estimates the offset between them from the fixes themselves: for each fix,
//! `arrival - timestamp` is the offset plus that fix's delay (capture to arrival); its
//! smallest value over the last [`FixClock::WINDOW_US`] (two buckets of half that, so the
//! estimate follows clock drift and forgets a restarted server) is the offset plus the
//! smallest delay seen. A fix's **excess delay** is how much later than that fastest fix it
//! came: a fix held up on the network, or replayed from a queue, shows its hold-up there.
//! The smallest delay itself (capture, detection, one network hop: a few ms to tens of ms)
//! cannot be seen one way; the capture time on the core's clock is taken as
//! `arrival - excess`, so ages are underestimated by that smallest delay.
//!
//! A `timestamp_us` of 0 means the sender does not know the capture time: such fixes are
//! taken as captured on arrival. A server restart (its clock jumps back by more than a
//! second) restarts the estimate; so does a run of [`FixClock::REBASE_AFTER`] fixes in a
//! row that all look too late (a sender whose clock runs slow, or a path that became slower
//! for good): the alternative would be a drone that refuses every fix and lands.

use crate::core::Micros;
use navdata::link::clock::{ClockError, ClockEstimate, ClockFilter, TimeSample};
use navdata::link::TimeReply;

/// The estimate of the server-to-core clock offset (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FixClock {
    /// Smallest `arrival - timestamp` of the current and the previous bucket, µs.
    min_now: Option<i64>,
    min_prev: Option<i64>,
    bucket_start_us: Micros,
    last_timestamp_us: u64,
    too_late_in_a_row: u32,
    rebases: u64,
    restarts: u64,
}

/// What [`FixClock::observe`] makes of a fix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FixTiming {
    /// The capture time on the core's clock (at most the arrival).
    pub captured_us: Micros,
    /// How much later than the fastest recent fix it came, µs (0: no timing known).
    pub excess_delay_us: Micros,
}

impl FixClock {
    /// The window of the smallest-delay estimate, µs.
    pub const WINDOW_US: Micros = 10_000_000;
    /// Fixes in a row beyond the bound after which the estimate starts again.
    pub const REBASE_AFTER: u32 = 30;
    /// A backward jump of the server's clock this large is a restarted server, µs.
    pub const RESTART_JUMP_US: u64 = 1_000_000;

    /// No fix seen yet.
    pub const fn new() -> FixClock {
        FixClock {
            min_now: None,
            min_prev: None,
            bucket_start_us: 0,
            last_timestamp_us: 0,
            too_late_in_a_row: 0,
            rebases: 0,
            restarts: 0,
        }
    }

    /// Times the estimate started again (restarted server, or fixes too late for good).
    pub fn rebases(&self) -> u64 {
        self.rebases
    }

    /// Times the server's clock jumped back (a restarted server; counted in
    /// [`FixClock::rebases`] too).
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    fn reset(&mut self, now: Micros) {
        self.min_now = None;
        self.min_prev = None;
        self.bucket_start_us = now;
        self.too_late_in_a_row = 0;
    }

    /// A fix stamped `timestamp_us` (server time) arrived at `now` (core time); `bound_us`
    /// is the largest excess delay the caller accepts (a run of fixes beyond it restarts the
    /// estimate, module docs).
    pub fn observe(&mut self, now: Micros, timestamp_us: u64, bound_us: Micros) -> FixTiming {
        if timestamp_us == 0 {
            return FixTiming {
                captured_us: now,
                excess_delay_us: 0,
            };
        }
        if timestamp_us.saturating_add(Self::RESTART_JUMP_US) < self.last_timestamp_us {
            self.reset(now);
            self.rebases += 1;
            self.restarts += 1;
        }
        self.last_timestamp_us = timestamp_us;
        // Both clocks count µs from their own start: the difference fits an i64 for
        // 290 000 years of either.
        let offset = (now as i64).wrapping_sub(timestamp_us as i64);
        if now.saturating_sub(self.bucket_start_us) >= Self::WINDOW_US / 2 {
            self.min_prev = self.min_now;
            self.min_now = None;
            self.bucket_start_us = now;
        }
        self.min_now = Some(self.min_now.map_or(offset, |m| m.min(offset)));
        let min = match self.min_prev {
            Some(p) => p.min(self.min_now.unwrap_or(p)),
            None => self.min_now.unwrap_or(offset),
        };
        let excess = u64::try_from(offset.saturating_sub(min)).unwrap_or(0);
        if excess > bound_us {
            self.too_late_in_a_row += 1;
            if self.too_late_in_a_row >= Self::REBASE_AFTER {
                // This fix becomes the new fastest: accepted, and the next ones measured
                // against it.
                self.reset(now);
                self.rebases += 1;
                self.last_timestamp_us = timestamp_us;
                self.min_now = Some(offset);
                return FixTiming {
                    captured_us: now,
                    excess_delay_us: 0,
                };
            }
        } else {
            self.too_late_in_a_row = 0;
        }
        FixTiming {
            captured_us: now.saturating_sub(excess),
            excess_delay_us: excess,
        }
    }
}

/// How a fix's age is judged (`status`: "fix age: absolute" or "fix age: relative").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgeMode {
    /// No estimate of the server's clock yet: against the fastest recent fix ([`FixClock`]).
    Relative,
    /// By the time exchange's estimate ([`ServerClock`]): now − the capture time mapped.
    Absolute,
}

/// The server's clock mapped onto the core's by the link's time exchange (docs/protocol/link.md,
/// "Clocks"): the firmware sends `TimeRequest`s to the server's fix socket (the party that
/// sends it fixes) and feeds the `TimeReply`s to a [`ClockFilter`]. Clock domains: **core
/// time** (the filter's "node" time: the firmware's monotonic clock, [`Micros`]) and
/// **server time** (the fixes' `timestamp_us`).
///
/// Requests go [`ServerClock::BURST_HZ`] a second until the filter holds
/// [`ServerClock::BURST`] samples, then one per [`ServerClock::PERIOD_US`]. The estimate is
/// used while its newest sample is at most [`ServerClock::VALID_US`] old (a server that stopped
/// answering leaves the drone on the relative judgement), and forgotten when the server
/// restarts (another link epoch in its replies, or its fixes' clock jumping back).
#[derive(Debug, Clone, Default)]
pub struct ServerClock {
    filter: ClockFilter,
    next_request_us: Micros,
    last_sample_us: Option<Micros>,
    requests: u64,
}

impl ServerClock {
    /// Samples asked for quickly at the start (the filter's window).
    pub const BURST: usize = navdata::link::clock::SAMPLES;
    /// Requests per second until then.
    pub const BURST_HZ: u64 = 4;
    /// Then one request per this many µs.
    pub const PERIOD_US: Micros = 1_000_000;
    /// The core asks for the time only while fixes come: for this long after the last, µs
    /// (a server gone is not asked on and on; its address may be someone else's by then).
    pub const ASK_WHILE_US: Micros = 2_000_000;
    /// An estimate whose newest sample is older than this is not used, µs.
    pub const VALID_US: Micros = 30_000_000;

    /// No estimate yet.
    pub fn new() -> ServerClock {
        ServerClock::default()
    }

    /// The filter (samples, counts).
    pub fn filter(&self) -> &ClockFilter {
        &self.filter
    }

    /// `TimeRequest`s asked for so far.
    pub fn requests(&self) -> u64 {
        self.requests
    }

    /// A `TimeRequest`'s `t1` if one is due at `now` (core time).
    pub fn request_due(&mut self, now: Micros) -> Option<u64> {
        if now < self.next_request_us {
            return None;
        }
        let gap = if self.filter.samples() < Self::BURST {
            1_000_000 / Self::BURST_HZ
        } else {
            Self::PERIOD_US
        };
        self.next_request_us = now.saturating_add(gap);
        self.requests = self.requests.saturating_add(1);
        Some(now)
    }

    /// A `TimeReply` of the server run `epoch` (its link epoch) arrived at `now` (core time).
    pub fn reply(&mut self, now: Micros, epoch: u64, r: &TimeReply) -> Result<(), ClockError> {
        let s = TimeSample {
            t1_us: r.t1_us,
            t2_us: r.t2_us,
            t3_us: r.t3_us,
            t4_us: now,
        };
        self.filter.add(epoch, s)?;
        self.last_sample_us = Some(now);
        Ok(())
    }

    /// Forgets the estimate (the server restarted).
    pub fn reset(&mut self) {
        self.filter.reset();
        self.last_sample_us = None;
    }

    /// The estimate at `now`, if one is valid: server minus core time and its error bound, µs.
    pub fn estimate(&self, now: Micros) -> Option<ClockEstimate> {
        let last = self.last_sample_us?;
        if now.saturating_sub(last) > Self::VALID_US {
            return None;
        }
        self.filter.estimate(now)
    }

    /// The capture time `timestamp_us` (server time) on the core's clock at `now`, if there is
    /// a valid estimate and the time is known (not 0).
    pub fn to_core(&self, now: Micros, timestamp_us: u64) -> Option<Micros> {
        if timestamp_us == 0 {
            return None;
        }
        let e = self.estimate(now)?;
        let core = i128::from(timestamp_us) - i128::from(e.offset_us);
        Some(core.clamp(0, i128::from(u64::MAX)) as u64)
    }
}

/// The drone's recent altitudes (from navdata), to look one up at a fix's capture time.
#[derive(Debug, Clone, Default)]
pub struct AltitudeHistory {
    /// (core time, altitude m), oldest first; one sample per [`AltitudeHistory::SPACING_US`].
    samples: heapless::Deque<(Micros, f32), { AltitudeHistory::LEN }>,
}

impl AltitudeHistory {
    /// Samples kept.
    pub const LEN: usize = 64;
    /// At most one sample per this many µs (64 x 5 ms: the last 320 ms).
    pub const SPACING_US: Micros = 5_000;

    /// No altitude yet.
    pub fn new() -> AltitudeHistory {
        AltitudeHistory::default()
    }

    /// The altitude at `now`.
    pub fn record(&mut self, now: Micros, altitude_m: f32) {
        if let Some(back) = self.samples.back_mut() {
            if now.saturating_sub(back.0) < Self::SPACING_US {
                // Keep the sample's time, take the newer value.
                back.1 = altitude_m;
                return;
            }
        }
        if self.samples.is_full() {
            let _ = self.samples.pop_front();
        }
        let _ = self.samples.push_back((now, altitude_m));
    }

    /// The altitude at `t`: the newest sample at or before it (the oldest kept if `t` is
    /// older than all; `None` without samples).
    pub fn at(&self, t: Micros) -> Option<f32> {
        let mut found = self.samples.front().map(|s| s.1);
        for (ts, a) in self.samples.iter() {
            if *ts <= t {
                found = Some(*a);
            } else {
                break;
            }
        }
        found
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BOUND: Micros = 150_000;

    #[test]
    fn a_fix_held_up_shows_its_delay_over_the_fastest() {
        let mut c = FixClock::new();
        // The server's clock is 5 s behind the core's; fixes take 20 ms.
        for k in 0..30u64 {
            let ts = 1_000_000 + k * 33_333;
            let t = c.observe(ts + 5_000_000 + 20_000, ts, BOUND);
            assert_eq!(t.excess_delay_us, 0, "fix {k}");
        }
        // One held up 300 ms.
        let ts = 1_000_000 + 30 * 33_333;
        let t = c.observe(ts + 5_000_000 + 320_000, ts, BOUND);
        assert_eq!(t.excess_delay_us, 300_000);
        assert_eq!(t.captured_us, ts + 5_000_000 + 20_000);
        // One 4 ms faster than all before: the new fastest.
        let ts = ts + 33_333;
        assert_eq!(c.observe(ts + 5_016_000, ts, BOUND).excess_delay_us, 0);
        assert_eq!(c.observe(ts + 5_020_000, ts, BOUND).excess_delay_us, 4_000);
    }

    #[test]
    fn unknown_capture_times_are_taken_as_arrival() {
        let mut c = FixClock::new();
        for now in [10, 1_000_000, 9_000_000] {
            assert_eq!(
                c.observe(now, 0, BOUND),
                FixTiming {
                    captured_us: now,
                    excess_delay_us: 0
                }
            );
        }
    }

    #[test]
    fn a_restarted_server_starts_the_estimate_again() {
        let mut c = FixClock::new();
        for k in 0..100u64 {
            c.observe(50_000_000 + k * 33_333, 40_000_000 + k * 33_333, BOUND);
        }
        // The server restarts: its clock starts near 0, the core's goes on.
        let t = c.observe(53_400_000, 100_000, BOUND);
        assert_eq!((t.excess_delay_us, c.rebases()), (0, 1));
        assert_eq!(c.observe(53_433_333, 133_333, BOUND).excess_delay_us, 0);
    }

    #[test]
    fn fixes_late_for_good_are_taken_after_a_run() {
        let mut c = FixClock::new();
        for k in 0..30u64 {
            c.observe(1_000_000 + k * 33_333, 1 + k * 33_333, BOUND);
        }
        // The path becomes 400 ms slower and stays so.
        let mut late = 0;
        for k in 30..100u64 {
            let t = c.observe(1_400_000 + k * 33_333, 1 + k * 33_333, BOUND);
            if t.excess_delay_us > BOUND {
                late += 1;
            }
        }
        assert_eq!((late, c.rebases()), (FixClock::REBASE_AFTER - 1, 1));
    }

    #[test]
    fn the_estimate_forgets_after_its_window() {
        let mut c = FixClock::new();
        // A very fast fix once, then the usual 30 ms for longer than the window: the old
        // minimum ages out and the usual fixes show no excess.
        c.observe(1_000_000, 1_000_000, BOUND);
        let mut last = 0;
        for k in 1..=400u64 {
            let ts = 1_000_000 + k * 33_333;
            last = c.observe(ts + 30_000, ts, BOUND).excess_delay_us;
        }
        assert_eq!(last, 0);
    }

    #[test]
    fn altitude_at_a_past_time() {
        let mut h = AltitudeHistory::new();
        assert_eq!(h.at(0), None);
        for k in 0..200u64 {
            h.record(k * 5_000, k as f32 * 0.01);
        }
        // Kept: the last 64 samples (k 136..199).
        assert_eq!(h.at(199 * 5_000), Some(1.99));
        assert_eq!(h.at(150 * 5_000 + 4_999), Some(1.5));
        assert_eq!(h.at(0), Some(1.36));
        // Samples closer than the spacing update the last one.
        h.record(199 * 5_000 + 1_000, 2.5);
        assert_eq!(h.at(199 * 5_000), Some(2.5));
    }
}
