//! No file makes the flight-log reader or the plot extraction panic: random bytes, bytes after
//! the MCAP magic, and real logs with damaged bytes or cut short.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_flightlog::{self as flightlog, plot::Series, FlightLog};
use navdata::link::{Header, Kind, MarkerFix, Message, PositionFix, Telemetry};
use proptest::prelude::*;

fn a_log(n: u64) -> Vec<u8> {
    let mut log = FlightLog::new(
        std::io::Cursor::new(Vec::new()),
        &[("program", "props".into())],
    )
    .unwrap();
    for k in 0..n {
        let h = Header::new(Kind::Telemetry, 1, 0x8000, 1, 1, k);
        let t = Telemetry {
            drone_id: 2,
            time_us: k,
            ..Telemetry::default()
        };
        log.record_link(k * 1000, &h, &Message::Telemetry(t))
            .unwrap();
        let mut f = PositionFix::default();
        f.markers
            .push(MarkerFix {
                marker_id: 1,
                ..MarkerFix::default()
            })
            .unwrap();
        log.record_link(k * 1000 + 1, &h, &Message::PositionFix(f))
            .unwrap();
    }
    log.finish().unwrap().into_inner()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn random_bytes_do_not_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = flightlog::read(&bytes);
        let mut with_magic = mcap::MAGIC.to_vec();
        with_magic.extend_from_slice(&bytes);
        if let Ok(m) = flightlog::read(&with_magic) {
            let _ = Series::from_log(&m);
        }
    }

    #[test]
    fn damaged_logs_do_not_panic(
        n in 1u64..40,
        hits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        let good = a_log(n);
        let mut bad = good.clone();
        for (i, b) in &hits {
            let i = i.index(bad.len());
            bad[i] = *b;
        }
        if let Ok(m) = flightlog::read(&bad) {
            let _ = Series::from_log(&m);
        }
        let cut = cut.index(good.len());
        if let Ok(m) = flightlog::read(&good[..cut]) {
            prop_assert!(m.len() as u64 <= 2 * n);
        }
        prop_assert_eq!(flightlog::read(&good).unwrap().len() as u64, 2 * n);
    }
}
