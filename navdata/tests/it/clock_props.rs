//! The clock filter against a model: a node clock off the server's by a random offset and
//! drifting by a random rate (±200 ppm), exchanges over random asymmetric delays with random
//! jitter and server hold times. At every exchange and at frame times between them, the
//! estimate's offset is within its error bound of the true offset.

use navdata::link::clock::{ClockFilter, TimeSample, MAX_DRIFT_PPM};
use proptest::prelude::*;

/// The true clocks: server time = node time + offset + drift × node time (µs, f64 exact to
/// well under a µs at these magnitudes).
#[derive(Debug, Clone, Copy)]
struct Truth {
    offset_us: f64,
    drift: f64,
}

impl Truth {
    fn server(&self, node_us: f64) -> f64 {
        node_us + self.offset_us + self.drift * node_us
    }
    fn offset(&self, node_us: f64) -> f64 {
        self.offset_us + self.drift * node_us
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn the_estimate_is_within_its_bound_of_the_truth(
        offset_s in -100_000.0f64..100_000.0,
        drift_ppm in -f64::from(MAX_DRIFT_PPM)..=f64::from(MAX_DRIFT_PPM),
        start_s in 0.0f64..10_000.0,
        // The one-way base delays, µs: any asymmetry.
        out_us in 50.0f64..40_000.0,
        back_us in 50.0f64..40_000.0,
        // Jitter on each way, µs, and the server's hold time.
        jitter in proptest::collection::vec((0.0f64..20_000.0, 0.0f64..20_000.0, 0.0f64..500.0), 4..120),
        period_us in 100_000.0f64..2_000_000.0,
    ) {
        // The server's clock is positive: it started before.
        let truth = Truth { offset_us: offset_s * 1e6 + 1e12, drift: drift_ppm * 1e-6 };
        let mut f = ClockFilter::new();
        let mut t = start_s * 1e6;
        let mut accepted = 0;
        for (k, &(j_out, j_back, held)) in jitter.iter().enumerate() {
            // Node time (µs) as the node reads it (integral µs).
            let t1 = t.floor();
            let arrive = t1 + out_us + j_out; // node-time instant the request reaches the server
            let leave = arrive + held;
            let t4 = (leave + back_us + j_back).ceil();
            let s = TimeSample {
                t1_us: t1 as u64,
                t2_us: truth.server(arrive).floor() as u64,
                t3_us: truth.server(leave).floor() as u64,
                t4_us: t4 as u64,
            };
            if f.add(7, s).is_ok() {
                accepted += 1;
            }
            // At the reply, and at frame times up to the next exchange (and one before).
            for probe in [t4, t4 + period_us * 0.5, t4 + period_us, t1 - 20_000.0] {
                let e = f.estimate(probe as u64);
                prop_assert!(e.is_some() || k == 0 && accepted == 0);
                if let Some(e) = e {
                    let err = (e.offset_us as f64 - truth.offset(probe)).abs();
                    // 2 µs for the integral clocks' readings.
                    prop_assert!(
                        err <= e.error_us as f64 + 2.0,
                        "exchange {k}: off by {err:.1} µs, bound {} µs ({e:?})", e.error_us
                    );
                }
            }
            t = t4 + period_us;
        }
        // Every sample fits the model: none refused.
        prop_assert_eq!(accepted, jitter.len());
        // The bound is about the best delay / 2, not the worst (no stale sample dominates).
        let e = f.estimate(t as u64).unwrap();
        prop_assert!(
            (e.error_us as f64) < (out_us + back_us + 40_000.0) / 2.0
                + f64::from(MAX_DRIFT_PPM) * 1e-6 * 9.0 * period_us + 200.0,
            "{e:?}"
        );
    }
}

/// A refused sample leaves the estimate as it was.
#[test]
fn refused_samples_change_nothing() {
    let mut f = ClockFilter::new();
    let good = TimeSample {
        t1_us: 1_000,
        t2_us: 9_000_500,
        t3_us: 9_000_510,
        t4_us: 2_010,
    };
    f.add(1, good).unwrap();
    let before = f.estimate(3_000);
    let bad = TimeSample {
        t1_us: 5_000,
        t2_us: 0,
        t3_us: 100,
        t4_us: 5_010,
    };
    assert!(f.add(1, bad).is_err());
    assert_eq!(f.estimate(3_000), before);
}
