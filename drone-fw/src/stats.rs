//! Loop timing: tick periods, lateness against the deadline, and how long a fix waits for the
//! tick that uses it, in 10 us buckets.

use adis_common::histogram::Histogram;

/// Histogram bucket width, us.
pub const BUCKET_US: u64 = 10;
const BUCKETS: usize = 10_000; // 0 .. 100 ms

/// Periods between ticks and how late each tick ran.
#[derive(Clone)]
pub struct LoopStats {
    periods: Histogram,
    lateness: Histogram,
    fix_waits: Histogram,
    last_us: Option<u64>,
    /// Ticks skipped because the loop ran more than a period late.
    pub overruns: u64,
    /// Ticks recorded.
    pub ticks: u64,
    /// Largest lateness seen, us.
    pub max_lateness_us: u64,
}

impl Default for LoopStats {
    fn default() -> Self {
        LoopStats {
            periods: Histogram::new(BUCKET_US, BUCKETS),
            lateness: Histogram::new(BUCKET_US, BUCKETS),
            fix_waits: Histogram::new(BUCKET_US, BUCKETS),
            last_us: None,
            overruns: 0,
            ticks: 0,
            max_lateness_us: 0,
        }
    }
}

impl core::fmt::Debug for LoopStats {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("LoopStats")
            .field("ticks", &self.ticks)
            .field("p50_us", &self.period_percentile_us(0.5))
            .field("p99_us", &self.period_percentile_us(0.99))
            .field("overruns", &self.overruns)
            .finish()
    }
}

impl LoopStats {
    /// Records a tick that ran at `now` for the deadline `deadline`.
    pub fn record(&mut self, now: u64, deadline: u64) {
        if let Some(last) = self.last_us {
            self.periods.record(now.saturating_sub(last));
        }
        let late = now.saturating_sub(deadline);
        self.lateness.record(late);
        self.max_lateness_us = self.max_lateness_us.max(late);
        self.last_us = Some(now);
        self.ticks += 1;
    }

    /// A percentile (0-1) of the tick period, us (bucket centre).
    pub fn period_percentile_us(&self, q: f64) -> u32 {
        u32::try_from(self.periods.quantile_mid(q)).unwrap_or(u32::MAX)
    }

    /// When the last recorded tick ran, us.
    pub fn last_tick_us(&self) -> Option<u64> {
        self.last_us
    }

    /// Records that a fix which arrived `wait_us` ago reached the controller in this tick.
    pub fn record_fix_wait(&mut self, wait_us: u64) {
        self.fix_waits.record(wait_us);
    }

    /// Fixes whose wait was recorded ([`LoopStats::record_fix_wait`]).
    pub fn fix_waits(&self) -> u64 {
        self.fix_waits.count()
    }

    /// A percentile (0-1) of the time from a fix's arrival to the tick that used it, us
    /// (bucket centre): the onboard fix-to-command latency.
    pub fn fix_wait_percentile_us(&self, q: f64) -> u32 {
        u32::try_from(self.fix_waits.quantile_mid(q)).unwrap_or(u32::MAX)
    }

    /// A percentile (0-1) of the lateness against the deadline, us (bucket centre).
    pub fn lateness_percentile_us(&self, q: f64) -> u32 {
        u32::try_from(self.lateness.quantile_mid(q)).unwrap_or(u32::MAX)
    }
}
