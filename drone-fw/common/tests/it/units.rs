//! The bounded units parser: any text, any number.

use adis_common::units::{
    Hertz, Millis, Seconds, Speed, MAX_HZ, MAX_MILLIS, MAX_SECONDS, MAX_SPEED, MIN_HZ, MIN_SPEED,
};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Any text: no panic; what parses is in range and converts without panicking.
    #[test]
    fn any_text(s in ".{0,40}") {
        if let Ok(v) = s.parse::<Seconds>() {
            prop_assert!(v.get().is_finite() && (0.0..=MAX_SECONDS).contains(&v.get()));
            let _ = v.duration();
            prop_assert!(v.as_micros() <= (MAX_SECONDS * 1e6) as u64);
        }
        if let Ok(v) = s.parse::<Hertz>() {
            prop_assert!((MIN_HZ..=MAX_HZ).contains(&v.get()));
            let p = v.period();
            prop_assert!(p.as_secs_f64() <= MAX_SECONDS * 1.000_001);
        }
        if let Ok(v) = s.parse::<Millis>() {
            prop_assert!(v.get() <= MAX_MILLIS);
            let _ = v.duration();
        }
        if let Ok(v) = s.parse::<Speed>() {
            prop_assert!((MIN_SPEED..=MAX_SPEED).contains(&v.get()));
        }
    }

    /// Any f64 bit pattern: accepted exactly when finite and in range; the text of an
    /// accepted value parses back to the same value.
    #[test]
    fn any_number(bits in any::<u64>()) {
        let x = f64::from_bits(bits);
        let ok = x.is_finite() && (0.0..=MAX_SECONDS).contains(&x);
        prop_assert_eq!(Seconds::new(x).is_ok(), ok);
        prop_assert_eq!(Hertz::new(x).is_ok(), x.is_finite() && (MIN_HZ..=MAX_HZ).contains(&x));
        prop_assert_eq!(Speed::new(x).is_ok(), x.is_finite() && (MIN_SPEED..=MAX_SPEED).contains(&x));
        if let Ok(v) = Seconds::new(x) {
            let back: Seconds = format!("{}", v.get()).parse().unwrap();
            prop_assert_eq!(back, v);
            let d = v.duration();
            prop_assert!((d.as_secs_f64() - x).abs() <= 1e-9 * x.max(1.0));
        }
        if let Ok(h) = Hertz::new(x) {
            let back: Hertz = format!("{}", h.get()).parse().unwrap();
            prop_assert_eq!(back, h);
            let _ = h.period();
        }
    }

    /// Integer milliseconds: accepted up to one year, microseconds exact.
    #[test]
    fn any_millis(ms in any::<u64>()) {
        match Millis::new(ms) {
            Ok(m) => {
                prop_assert!(ms <= MAX_MILLIS);
                prop_assert_eq!(Some(m.as_micros()), ms.checked_mul(1000));
                prop_assert_eq!(ms.to_string().parse::<Millis>().unwrap(), m);
            }
            Err(_) => {
                prop_assert!(ms > MAX_MILLIS);
                prop_assert!(ms.to_string().parse::<Millis>().is_err());
            }
        }
    }
}

/// The `Deserialize` impls (feature `serde`): a number in range, else the parser's message.
#[cfg(feature = "serde")]
#[test]
fn deserialize_refuses_what_from_str_refuses() {
    use serde::de::{value::Error, Deserialize, IntoDeserializer};
    let f = |v: f64| Seconds::deserialize(IntoDeserializer::<Error>::into_deserializer(v));
    assert_eq!(f(1.5).unwrap().get(), 1.5);
    let e = f(1e20).unwrap_err().to_string();
    assert_eq!(e, "must be at most 31536000 s (one year), got 1e20");
    let h = |v: f64| Hertz::deserialize(IntoDeserializer::<Error>::into_deserializer(v));
    assert!(h(1e-300)
        .unwrap_err()
        .to_string()
        .starts_with("must be at least"));
    let m = |v: u64| Millis::deserialize(IntoDeserializer::<Error>::into_deserializer(v));
    assert!(m(18_446_744_073_709_552).is_err());
    assert_eq!(m(500).unwrap().as_micros(), 500_000);
    let s = |v: f64| Speed::deserialize(IntoDeserializer::<Error>::into_deserializer(v));
    assert!(s(0.0).is_err());
}
