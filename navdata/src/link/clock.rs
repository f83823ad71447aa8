//! A camera node's clock mapped onto the localization server's (docs/protocol/link.md,
//! "Clocks"): an NTP-style exchange on the camera link and its estimator, sans-IO.
//!
//! The node sends a `TimeRequest` stamped `t1` (node time); the server answers in the node's
//! session with a `TimeReply` echoing `t1` with `t2` (its receive time) and `t3` (its send
//! time), server time; the node stamps its arrival `t4` (node time). Then, as NTP does
//! (RFC 5905, section 8):
//!
//! * offset = ((t2 − t1) + (t3 − t4)) / 2: server time minus node time, at the exchange's
//!   midpoint on the node's clock;
//! * delay = (t4 − t1) − (t3 − t2): the round trip less the server's time; whatever the two
//!   one-way delays are, the true offset is within delay / 2 of the sample's (plus the drift
//!   over the round trip).
//!
//! [`ClockFilter`] keeps the last [`SAMPLES`] samples and the best of each earlier block of
//! [`SAMPLES`] (the last [`LONG_SAMPLES`] blocks) and, as NTP's clock filter does, takes the
//! best: the one whose error bound is smallest now, its delay / 2 plus a drift allowance
//! growing with its age ([`MAX_DRIFT_PPM`]). A spell of slow exchanges (a loaded machine, a
//! congested link) then does not throw away a good older sample while it is still the better
//! bound: 200 ppm of 10 s is 2 ms. It also estimates the clocks' relative drift (frequency)
//! from the blocks' best samples, with a bound of its own; once that bound is below the
//! allowance, the estimate is moved along the drift and its error grows with the smaller
//! bound.
//!
//! The bounds hold for any asymmetry of the delays and any relative drift up to
//! [`MAX_DRIFT_PPM`] (the property test `navdata/tests/it/clock_props.rs`). No allocation,
//! no panic; absurd samples are refused with a [`ClockError`].
//!
//! It lives here, beside the messages it reads, rather than in the camera node: sans-IO,
//! `no_std` and allocation-free, it can be tested on any clock, and any party of the link
//! can use the same exchange (the drone's firmware, which dates fixes one way today,
//! `drone_fw::fixtime`, without the host crates).

/// The relative drift of two clocks the error bounds allow for, parts per million (two
/// crystal oscillators of ±100 ppm each).
pub const MAX_DRIFT_PPM: u32 = 200;
/// Samples the filter chooses its best from (NTP's clock filter keeps 8).
pub const SAMPLES: usize = 8;
/// Blocks of [`SAMPLES`] whose best samples the drift estimate spans.
pub const LONG_SAMPLES: usize = 16;
/// The longest round trip (and server time) a sample may take, µs: slower ones say little.
pub const MAX_ROUND_TRIP_US: u64 = 1_000_000;
/// Times at or above this (µs, 146 000 years) are refused: the arithmetic stays exact.
pub const MAX_TIME_US: u64 = 1 << 62;
/// Inconsistent samples in a row after which the filter starts again from the newest (a
/// clock that stepped).
pub const RESTART_AFTER: u32 = 3;

/// One exchange: `t1`, `t4` node time, `t2`, `t3` server time, µs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct TimeSample {
    /// The request left the node (node time).
    pub t1_us: u64,
    /// The request reached the server (server time).
    pub t2_us: u64,
    /// The reply left the server (server time).
    pub t3_us: u64,
    /// The reply reached the node (node time).
    pub t4_us: u64,
}

/// Why a sample was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ClockError {
    /// A time is at or beyond [`MAX_TIME_US`].
    #[error("time {time_us} µs is out of range")]
    OutOfRange {
        /// The time.
        time_us: u64,
    },
    /// The reply came back before the request left (t4 < t1).
    #[error("reply at {t4_us} µs before its request at {t1_us} µs (node time)")]
    ReplyBeforeRequest {
        /// t1.
        t1_us: u64,
        /// t4.
        t4_us: u64,
    },
    /// The server sent its reply before it got the request (t3 < t2).
    #[error("server sent at {t3_us} µs before it received at {t2_us} µs (server time)")]
    ServerBackwards {
        /// t2.
        t2_us: u64,
        /// t3.
        t3_us: u64,
    },
    /// The server's time exceeds the round trip: the delay is negative.
    #[error("negative delay {delay_us} µs")]
    NegativeDelay {
        /// (t4 − t1) − (t3 − t2).
        delay_us: i64,
    },
    /// The round trip or the server's time is longer than [`MAX_ROUND_TRIP_US`].
    #[error("round trip of {round_trip_us} µs is longer than {max_us} µs")]
    TooSlow {
        /// The longer of the round trip and the server's time.
        round_trip_us: u64,
        /// [`MAX_ROUND_TRIP_US`].
        max_us: u64,
    },
    /// The sample's offset is outside the current estimate's bounds (theirs and its own):
    /// one of the clocks stepped, or drifts faster than allowed. After [`RESTART_AFTER`] in a
    /// row the filter starts again from the newest.
    #[error("offset {offset_us} µs is {off_by_us} µs beyond the estimate's bound")]
    Inconsistent {
        /// The sample's offset.
        offset_us: i64,
        /// By how much it is outside the bound.
        off_by_us: u64,
    },
}

/// A checked sample: its offset at its midpoint and its own error bound.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Point {
    /// (t1 + t4) / 2, node time, µs.
    mid_us: f64,
    /// Server minus node time at `mid_us`, µs.
    offset_us: f64,
    /// delay / 2 + the drift allowance over the round trip, µs.
    error_us: f64,
    /// The delay, µs.
    delay_us: u64,
}

impl TimeSample {
    /// The sample's offset (server minus node time, µs, halves rounded towards zero) and delay
    /// (µs), if it is sane.
    pub fn offset_and_delay(&self) -> Result<(i64, i64), ClockError> {
        let p = self.point()?;
        Ok((p.offset_us as i64, p.delay_us as i64))
    }

    fn point(&self) -> Result<Point, ClockError> {
        for t in [self.t1_us, self.t2_us, self.t3_us, self.t4_us] {
            if t >= MAX_TIME_US {
                return Err(ClockError::OutOfRange { time_us: t });
            }
        }
        let (t1, t2, t3, t4) = (
            self.t1_us as i64,
            self.t2_us as i64,
            self.t3_us as i64,
            self.t4_us as i64,
        );
        if t4 < t1 {
            return Err(ClockError::ReplyBeforeRequest {
                t1_us: self.t1_us,
                t4_us: self.t4_us,
            });
        }
        if t3 < t2 {
            return Err(ClockError::ServerBackwards {
                t2_us: self.t2_us,
                t3_us: self.t3_us,
            });
        }
        let (rtt, held) = (t4 - t1, t3 - t2);
        let slowest = rtt.max(held) as u64;
        if slowest > MAX_ROUND_TRIP_US {
            return Err(ClockError::TooSlow {
                round_trip_us: slowest,
                max_us: MAX_ROUND_TRIP_US,
            });
        }
        let delay = rtt - held;
        if delay < 0 {
            return Err(ClockError::NegativeDelay { delay_us: delay });
        }
        // Both terms are below 2^62 in magnitude: no overflow.
        let twice = (t2 - t1) + (t3 - t4);
        Ok(Point {
            mid_us: (t1 as f64 + t4 as f64) / 2.0,
            offset_us: twice as f64 / 2.0,
            error_us: delay as f64 / 2.0 + drift_allowance() * rtt as f64,
            delay_us: delay as u64,
        })
    }
}

/// |x| (`f64::abs` needs `std` before Rust 1.85's `core`; this is plain).
fn abs(x: f64) -> f64 {
    if x < 0.0 {
        -x
    } else {
        x
    }
}

/// x to the nearest integer, halves away from zero (saturating, as `as` does).
fn round(x: f64) -> i64 {
    if x < 0.0 {
        -((-x + 0.5) as i64)
    } else {
        (x + 0.5) as i64
    }
}

/// [`MAX_DRIFT_PPM`] as a fraction.
fn drift_allowance() -> f64 {
    f64::from(MAX_DRIFT_PPM) * 1e-6
}

/// The estimate at one node time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockEstimate {
    /// Server time minus node time, µs.
    pub offset_us: i64,
    /// The bound of its error, µs (rounded up): the true offset is within
    /// `offset_us ± error_us`.
    pub error_us: u64,
    /// The delay of the sample it comes from, µs.
    pub delay_us: u64,
    /// The relative drift estimate (server minus node rate, ppm) once it is bounded better
    /// than [`MAX_DRIFT_PPM`], and that bound, ppm.
    pub drift_ppm: Option<(f64, f64)>,
}

/// The clock filter of one server (module docs).
#[derive(Debug, Clone)]
pub struct ClockFilter {
    /// The server run the samples come from (its link epoch).
    source: Option<u64>,
    recent: [Option<Point>; SAMPLES],
    next: usize,
    /// Samples taken into the current block.
    in_block: usize,
    /// The best (smallest own error) of the current block.
    block_best: Option<Point>,
    long: [Option<Point>; LONG_SAMPLES],
    long_next: usize,
    /// Drift (fraction) and its bound (fraction), when known.
    drift: Option<(f64, f64)>,
    inconsistent: u32,
    accepted: u64,
    refused: u64,
    restarts: u64,
}

impl Default for ClockFilter {
    fn default() -> Self {
        Self::new()
    }
}

impl ClockFilter {
    /// An empty filter: no estimate until the first sample.
    pub const fn new() -> Self {
        Self {
            source: None,
            recent: [None; SAMPLES],
            next: 0,
            in_block: 0,
            block_best: None,
            long: [None; LONG_SAMPLES],
            long_next: 0,
            drift: None,
            inconsistent: 0,
            accepted: 0,
            refused: 0,
            restarts: 0,
        }
    }

    /// Forgets every sample (the server restarted: its clock is another).
    pub fn reset(&mut self) {
        let (accepted, refused, restarts) = (self.accepted, self.refused, self.restarts);
        *self = Self::new();
        self.accepted = accepted;
        self.refused = refused;
        self.restarts = restarts.saturating_add(1);
    }

    /// The samples held now (at most [`SAMPLES`]).
    pub fn samples(&self) -> usize {
        self.recent.iter().flatten().count()
    }

    /// Samples taken, samples refused, restarts (a new server run, a stepped clock).
    pub const fn counts(&self) -> (u64, u64, u64) {
        (self.accepted, self.refused, self.restarts)
    }

    /// Takes one exchange with the server run `source` (its link epoch: another run's clock
    /// is another clock, and starts the filter again).
    pub fn add(&mut self, source: u64, s: TimeSample) -> Result<(), ClockError> {
        let r = self.add_inner(source, s);
        match r {
            Ok(()) => self.accepted = self.accepted.saturating_add(1),
            Err(_) => self.refused = self.refused.saturating_add(1),
        }
        r
    }

    fn add_inner(&mut self, source: u64, s: TimeSample) -> Result<(), ClockError> {
        let p = s.point()?;
        if self.source.is_some_and(|x| x != source) {
            self.reset();
        }
        self.source = Some(source);
        if let Some((off, err)) = self.predict(p.mid_us) {
            let off_by = abs(p.offset_us - off) - (err + p.error_us);
            if off_by > 1.0 {
                self.inconsistent = self.inconsistent.saturating_add(1);
                if self.inconsistent < RESTART_AFTER {
                    return Err(ClockError::Inconsistent {
                        offset_us: p.offset_us as i64,
                        off_by_us: off_by as u64,
                    });
                }
                self.reset();
                self.source = Some(source);
            }
        }
        self.inconsistent = 0;
        if let Some(slot) = self.recent.get_mut(self.next) {
            *slot = Some(p);
        }
        self.next = (self.next + 1) % SAMPLES;
        if self.block_best.is_none_or(|b| p.error_us < b.error_us) {
            self.block_best = Some(p);
        }
        self.in_block += 1;
        if self.in_block >= SAMPLES {
            if let (Some(b), Some(slot)) = (self.block_best, self.long.get_mut(self.long_next)) {
                *slot = Some(b);
            }
            self.long_next = (self.long_next + 1) % LONG_SAMPLES;
            self.in_block = 0;
            self.block_best = None;
        }
        self.drift = self.estimate_drift();
        Ok(())
    }

    /// The drift from the best pair (an old block's best, a recent sample): the one with the
    /// smallest bound.
    fn estimate_drift(&self) -> Option<(f64, f64)> {
        let mut best: Option<(f64, f64)> = None;
        for b in self.recent.iter().flatten() {
            for a in self.long.iter().flatten() {
                let span = b.mid_us - a.mid_us;
                if span < 1.0 {
                    continue;
                }
                let drift = (b.offset_us - a.offset_us) / span;
                let bound = (a.error_us + b.error_us) / span;
                if best.is_none_or(|(_, x)| bound < x) {
                    best = Some((drift, bound));
                }
            }
        }
        best.filter(|&(d, bound)| bound < drift_allowance() && abs(d) <= drift_allowance())
    }

    /// Every sample the estimate may come from: the recent ones, the best of the current
    /// block and of the earlier blocks.
    fn candidates(&self) -> impl Iterator<Item = &Point> {
        self.recent
            .iter()
            .chain(self.long.iter())
            .chain(core::iter::once(&self.block_best))
            .flatten()
    }

    /// The offset (µs) and its error bound (µs) at node time `t_us`, unrounded.
    fn predict(&self, t_us: f64) -> Option<(f64, f64)> {
        let mut best: Option<(f64, f64)> = None;
        let mut consider = |off: f64, err: f64| {
            if best.is_none_or(|(_, e)| err < e) {
                best = Some((off, err));
            }
        };
        for p in self.candidates() {
            let age = abs(t_us - p.mid_us);
            consider(p.offset_us, p.error_us + drift_allowance() * age);
            if let Some((d, bound)) = self.drift {
                consider(
                    p.offset_us + d * (t_us - p.mid_us),
                    p.error_us + bound * age,
                );
            }
        }
        best
    }

    fn best_point(&self, t_us: f64) -> Option<Point> {
        self.candidates().copied().min_by(|a, b| {
            let ea = a.error_us + drift_allowance() * abs(t_us - a.mid_us);
            let eb = b.error_us + drift_allowance() * abs(t_us - b.mid_us);
            ea.total_cmp(&eb)
        })
    }

    /// The estimate at node time `node_us` (a frame's capture time, or now), if any sample
    /// was taken.
    pub fn estimate(&self, node_us: u64) -> Option<ClockEstimate> {
        let t = node_us.min(MAX_TIME_US) as f64;
        let (off, err) = self.predict(t)?;
        let delay_us = self.best_point(t).map_or(0, |p| p.delay_us);
        Some(ClockEstimate {
            offset_us: round(off),
            // Rounding the offset moves it by half a µs at most; the cast rounds down.
            error_us: (err + 1.5) as u64,
            delay_us,
            drift_ppm: self.drift.map(|(d, b)| (d * 1e6, b * 1e6)),
        })
    }

    /// Node time `node_us` on the server's clock, with the error bound (µs), if there is an
    /// estimate (a time that would fall before the server's zero maps to 0).
    pub fn to_server(&self, node_us: u64) -> Option<(u64, u64)> {
        let e = self.estimate(node_us)?;
        let server = i128::from(node_us) + i128::from(e.offset_us);
        Some((server.clamp(0, i128::from(u64::MAX)) as u64, e.error_us))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t1: u64, out: u64, held: u64, back: u64, offset: i64) -> TimeSample {
        let at = |t: u64| (t as i64 + offset) as u64;
        TimeSample {
            t1_us: t1,
            t2_us: at(t1 + out),
            t3_us: at(t1 + out + held),
            t4_us: t1 + out + held + back,
        }
    }

    #[test]
    fn symmetric_delays_give_the_offset_exactly() {
        let s = sample(1_000, 500, 10, 500, 7_000_000);
        assert_eq!(s.offset_and_delay(), Ok((7_000_000, 1_000)));
        let mut f = ClockFilter::new();
        f.add(1, s).unwrap();
        let e = f.estimate(2_010).unwrap();
        assert_eq!(e.offset_us, 7_000_000);
        assert!(e.error_us >= 500 && e.error_us < 503, "{e:?}");
        assert_eq!(f.to_server(2_010).map(|x| x.0), Some(7_002_010));
    }

    #[test]
    fn asymmetric_delays_stay_within_half_the_delay() {
        // 20 ms out, 2 ms back: the offset is off by 9 ms, the bound 11 ms.
        let s = sample(5_000_000, 20_000, 0, 2_000, -3_000_000);
        let (off, delay) = s.offset_and_delay().unwrap();
        assert_eq!(delay, 22_000);
        assert_eq!(off, -3_000_000 + 9_000);
        let mut f = ClockFilter::new();
        f.add(1, s).unwrap();
        let e = f.estimate(5_012_000).unwrap();
        assert!((e.offset_us + 3_000_000).unsigned_abs() <= e.error_us);
    }

    #[test]
    fn the_least_delayed_sample_wins_and_ages() {
        let mut f = ClockFilter::new();
        let mut t = 0;
        for (i, d) in [30_000u64, 400, 25_000, 18_000].into_iter().enumerate() {
            t = 1_000_000 * (i as u64 + 1);
            f.add(1, sample(t, d / 2, 5, d / 2, 50)).unwrap();
        }
        let e = f.estimate(t).unwrap();
        assert_eq!(e.delay_us, 400);
        // 200 µs of delay / 2 plus 200 ppm of 2 s of age.
        assert!(e.error_us > 200 + 395 && e.error_us < 200 + 420, "{e:?}");
    }

    /// A spell of slow exchanges (100 ms round trips for 12 s, as a loaded machine gave once)
    /// after good ones (25 ms): the estimate keeps the good sample's bound, aged, instead of
    /// taking the slow ones' 50 ms once the good ones left the last 8.
    #[test]
    fn a_spell_of_slow_exchanges_keeps_the_good_bound() {
        let mut f = ClockFilter::new();
        let mut t = 0;
        for k in 0..8u64 {
            t = 250_000 * (k + 1);
            f.add(1, sample(t, 20_000, 10, 5_000, 4_800_000)).unwrap();
        }
        for k in 0..12u64 {
            t = 2_000_000 + 1_000_000 * (k + 1);
            f.add(1, sample(t, 50_000, 10, 50_000, 4_800_000)).unwrap();
        }
        let e = f.estimate(t).unwrap();
        // 12.5 ms of delay / 2 plus 200 ppm of 12 s: about 15 ms, not 50.
        assert!(e.error_us < 16_000, "{e:?}");
        assert_eq!(e.delay_us, 25_000);
        assert!(
            (e.offset_us - 4_800_000).unsigned_abs() <= e.error_us,
            "{e:?}"
        );
        // Aged past a fresh slow one's bound (250 s later: 12.5 ms + 50 ms of allowance), it
        // gives way.
        let t = t + 250_000_000;
        f.add(1, sample(t, 50_000, 10, 50_000, 4_800_000)).unwrap();
        assert_eq!(f.estimate(t).unwrap().delay_us, 100_000);
    }

    #[test]
    fn the_drift_is_estimated_and_keeps_the_bound_small() {
        // 150 ppm fast server clock, 1 ms round trips, one exchange a second for 200 s.
        let mut f = ClockFilter::new();
        let truth = |t: u64| 3_000_000 + t as i64 + (t as i64) * 150 / 1_000_000;
        for k in 0..200u64 {
            let t1 = 1_000_000 * k;
            let s = TimeSample {
                t1_us: t1,
                t2_us: truth(t1 + 500) as u64,
                t3_us: truth(t1 + 500) as u64,
                t4_us: t1 + 1_000,
            };
            f.add(1, s).unwrap();
        }
        let now = 200_000_000;
        let e = f.estimate(now).unwrap();
        let (d, bound) = e.drift_ppm.unwrap();
        assert!((d - 150.0).abs() <= bound && bound < 20.0, "{e:?}");
        assert!((e.offset_us - (truth(now) - now as i64)).abs() <= e.error_us as i64);
        // Without the drift, 200 ppm of the second since the last exchange would be 200 µs more.
        assert!(e.error_us < 500 + 200, "{e:?}");
        // Ten seconds on: 200 ppm would have added 2 ms; the drift bound adds a fraction.
        let later = now + 10_000_000;
        let e = f.estimate(later).unwrap();
        assert!((e.offset_us - (truth(later) - later as i64)).abs() <= e.error_us as i64);
        assert!(e.error_us < 500 + 500, "{e:?}");
    }

    #[test]
    fn absurd_samples_are_refused() {
        let mut f = ClockFilter::new();
        let bad = [
            (
                TimeSample {
                    t1_us: 10,
                    t2_us: 0,
                    t3_us: 0,
                    t4_us: 5,
                },
                ClockError::ReplyBeforeRequest {
                    t1_us: 10,
                    t4_us: 5,
                },
            ),
            (
                TimeSample {
                    t1_us: 0,
                    t2_us: 10,
                    t3_us: 5,
                    t4_us: 20,
                },
                ClockError::ServerBackwards {
                    t2_us: 10,
                    t3_us: 5,
                },
            ),
            (
                TimeSample {
                    t1_us: 0,
                    t2_us: 0,
                    t3_us: 30,
                    t4_us: 20,
                },
                ClockError::NegativeDelay { delay_us: -10 },
            ),
            (
                TimeSample {
                    t1_us: 0,
                    t2_us: 0,
                    t3_us: 0,
                    t4_us: 2_000_000,
                },
                ClockError::TooSlow {
                    round_trip_us: 2_000_000,
                    max_us: MAX_ROUND_TRIP_US,
                },
            ),
            (
                TimeSample {
                    t1_us: u64::MAX,
                    t2_us: 0,
                    t3_us: 0,
                    t4_us: u64::MAX,
                },
                ClockError::OutOfRange { time_us: u64::MAX },
            ),
        ];
        for (s, e) in bad {
            assert_eq!(f.add(1, s), Err(e));
        }
        assert!(f.estimate(0).is_none());
        assert_eq!(f.counts(), (0, 5, 0));
    }

    #[test]
    fn a_new_server_run_or_a_stepped_clock_starts_again() {
        let mut f = ClockFilter::new();
        f.add(1, sample(1_000, 100, 0, 100, 5_000)).unwrap();
        // Another server run: its offset is taken at once.
        f.add(2, sample(2_000, 100, 0, 100, 900_000)).unwrap();
        assert_eq!(f.estimate(2_000).unwrap().offset_us, 900_000);
        // The same run, a step of 1 s: refused twice, taken the third time.
        for i in 0..RESTART_AFTER {
            let r = f.add(2, sample(3_000 + u64::from(i), 100, 0, 100, 1_900_000));
            assert_eq!(r.is_ok(), i + 1 == RESTART_AFTER, "{r:?}");
        }
        assert_eq!(f.estimate(4_000).unwrap().offset_us, 1_900_000);
        assert_eq!(f.counts().2, 2);
    }
}
