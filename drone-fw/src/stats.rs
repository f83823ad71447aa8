//! Loop timing: tick periods and lateness against the deadline, in 10 us buckets.

/// Histogram bucket width, us.
pub const BUCKET_US: u64 = 10;
const BUCKETS: usize = 10_000; // 0 .. 100 ms

/// Periods between ticks and how late each tick ran.
#[derive(Clone)]
pub struct LoopStats {
    periods: Box<[u32; BUCKETS]>,
    lateness: Box<[u32; BUCKETS]>,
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
            periods: Box::new([0; BUCKETS]),
            lateness: Box::new([0; BUCKETS]),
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

fn bucket(us: u64) -> usize {
    usize::try_from(us / BUCKET_US)
        .unwrap_or(BUCKETS - 1)
        .min(BUCKETS - 1)
}

fn percentile(h: &[u32; BUCKETS], q: f64) -> u32 {
    let total: u64 = h.iter().map(|&c| u64::from(c)).sum();
    if total == 0 {
        return 0;
    }
    let target = ((total as f64) * q).ceil().max(1.0) as u64;
    let mut acc = 0u64;
    for (i, &c) in h.iter().enumerate() {
        acc += u64::from(c);
        if acc >= target {
            return u32::try_from(i as u64 * BUCKET_US + BUCKET_US / 2).unwrap_or(u32::MAX);
        }
    }
    u32::MAX
}

impl LoopStats {
    /// Records a tick that ran at `now` for the deadline `deadline`.
    pub fn record(&mut self, now: u64, deadline: u64) {
        if let Some(last) = self.last_us {
            let p = now.saturating_sub(last);
            if let Some(c) = self.periods.get_mut(bucket(p)) {
                *c = c.saturating_add(1);
            }
        }
        let late = now.saturating_sub(deadline);
        if let Some(c) = self.lateness.get_mut(bucket(late)) {
            *c = c.saturating_add(1);
        }
        self.max_lateness_us = self.max_lateness_us.max(late);
        self.last_us = Some(now);
        self.ticks += 1;
    }

    /// A percentile (0-1) of the tick period, us (bucket centre).
    pub fn period_percentile_us(&self, q: f64) -> u32 {
        percentile(&self.periods, q)
    }

    /// A percentile (0-1) of the lateness against the deadline, us (bucket centre).
    pub fn lateness_percentile_us(&self, q: f64) -> u32 {
        percentile(&self.lateness, q)
    }
}
