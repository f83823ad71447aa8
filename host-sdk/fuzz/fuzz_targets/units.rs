//! No text panics the bounded units parser (`adis_common::units`: every duration, period,
//! rate and speed flag of `adis` and field of the lab and firmware files); what it accepts is
//! in range, converts to a `Duration`, microseconds or a period without panicking, and its
//! number written back parses to the same value.
#![no_main]
use adis_common::units::{Hertz, Millis, Seconds, Speed, MAX_MILLIS, MAX_SECONDS};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(s) = text.parse::<Seconds>() {
        assert!((0.0..=MAX_SECONDS).contains(&s.get()));
        assert!(s.duration().as_secs_f64() <= MAX_SECONDS);
        let _ = s.as_micros();
        assert_eq!(s.get().to_string().parse::<Seconds>().ok(), Some(s));
    }
    if let Ok(h) = text.parse::<Hertz>() {
        let p = h.period();
        assert!(p.as_nanos() >= 1_000 && p.as_secs_f64() <= MAX_SECONDS * 1.000_001);
        assert_eq!(h.get().to_string().parse::<Hertz>().ok(), Some(h));
    }
    if let Ok(m) = text.parse::<Millis>() {
        assert!(m.get() <= MAX_MILLIS);
        assert_eq!(Some(m.as_micros()), m.get().checked_mul(1000));
    }
    if let Ok(v) = text.parse::<Speed>() {
        assert_eq!(v.get().to_string().parse::<Speed>().ok(), Some(v));
    }
    // The error messages format without panicking (they end up on the command line).
    for e in [
        text.parse::<Seconds>().err(),
        text.parse::<Hertz>().err(),
        text.parse::<Speed>().err(),
        text.parse::<Millis>().err(),
    ]
    .into_iter()
    .flatten()
    {
        let _ = e.to_string();
    }
});
