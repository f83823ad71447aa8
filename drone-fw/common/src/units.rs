//! Durations, periods, rates and speed factors from the command line and from files, bounded.
//!
//! One parser for every flag and file field that is a duration, a period, a timeout, a rate
//! or a time multiplier: [`Seconds`], [`Millis`], [`Hertz`] and [`Speed`]. Each refuses NaN,
//! infinities, negative values, zero where it means nothing, and values above a cap, so that
//! every conversion after it ([`core::time::Duration`], microseconds, a period) is exact and
//! cannot panic or wrap:
//!
//! | type | unit | accepted | cap |
//! |---|---|---|---|
//! | [`Seconds`] | s (`f64`) | 0 to [`MAX_SECONDS`] | one year (31,536,000 s) |
//! | [`Millis`] | ms (`u64`) | 0 to [`MAX_MILLIS`] | one year (31,536,000,000 ms) |
//! | [`Hertz`] | Hz (`f64`) | [`MIN_HZ`] to [`MAX_HZ`], never 0 | 1 MHz; the period at most one year |
//! | [`Speed`] | times real time (`f64`) | [`MIN_SPEED`] to [`MAX_SPEED`] | 1/1000 to 1000 |
//!
//! Text is a plain decimal number (`1.5`, `30`, `1e3`; what `f64::from_str` reads) with
//! optional surrounding spaces; files give a TOML number (integer or float). With the `serde`
//! feature each type deserializes from a number and refuses out-of-range values with the
//! same message as its [`core::str::FromStr`].

use core::fmt;
use core::time::Duration;

/// The longest duration accepted anywhere: one year of 365 days, in seconds.
pub const MAX_SECONDS: f64 = 31_536_000.0;
/// The longest duration accepted in milliseconds: one year.
pub const MAX_MILLIS: u64 = 31_536_000_000;
/// The highest rate accepted: 1 MHz.
pub const MAX_HZ: f64 = 1e6;
/// The lowest rate accepted: one per year (its period is [`MAX_SECONDS`]).
pub const MIN_HZ: f64 = 1.0 / MAX_SECONDS;
/// The slowest time multiplier accepted (`--speed`, `--replay-speed`).
pub const MIN_SPEED: f64 = 1e-3;
/// The fastest time multiplier accepted.
pub const MAX_SPEED: f64 = 1e3;

/// Why a value was refused. Its `Display` says what was expected.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum UnitError {
    /// The text is not a number.
    NotANumber,
    /// NaN or an infinity.
    NotFinite,
    /// Below zero.
    Negative(f64),
    /// Zero, where zero means nothing (a rate, a speed).
    Zero,
    /// Above the cap (the value, the cap, the unit).
    TooLarge(f64, f64, &'static str),
    /// Above zero but below the lower bound (the value, the bound, the unit).
    TooSmall(f64, f64, &'static str),
    /// A fraction where a whole number is expected ([`Millis`]).
    NotWhole(f64),
}

/// A number as people write it: `1e20` rather than twenty-one digits.
struct Num(f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = if self.0 < 0.0 { -self.0 } else { self.0 };
        if a != 0.0 && !(1e-3..1e9).contains(&a) {
            write!(f, "{:e}", self.0)
        } else {
            write!(f, "{}", self.0)
        }
    }
}

impl fmt::Display for UnitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            UnitError::NotANumber => write!(f, "not a number"),
            UnitError::NotFinite => write!(f, "must be a finite number"),
            UnitError::Negative(v) => write!(f, "must not be negative, got {}", Num(v)),
            UnitError::Zero => write!(f, "must be above 0"),
            UnitError::TooLarge(v, max, unit) => {
                write!(f, "must be at most {} {unit}, got {}", Num(max), Num(v))
            }
            UnitError::TooSmall(v, min, unit) => {
                write!(f, "must be at least {} {unit}, got {}", Num(min), Num(v))
            }
            UnitError::NotWhole(v) => write!(f, "must be a whole number, got {}", Num(v)),
        }
    }
}

impl core::error::Error for UnitError {}

fn number(s: &str) -> Result<f64, UnitError> {
    let s = s.trim();
    // `f64::from_str` reads "inf", "infinity" and "nan": refused below as not finite.
    s.parse::<f64>().map_err(|_| UnitError::NotANumber)
}

fn finite_non_negative(v: f64) -> Result<f64, UnitError> {
    if !v.is_finite() {
        return Err(UnitError::NotFinite);
    }
    if v < 0.0 {
        return Err(UnitError::Negative(v));
    }
    // -0.0 is 0.
    Ok(v + 0.0)
}

/// A duration in seconds: finite, 0 to [`MAX_SECONDS`] (zero is the caller's to refuse or to
/// read as "off", as `--status-every 0` does).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default)]
pub struct Seconds(f64);

impl Seconds {
    /// Zero seconds.
    pub const ZERO: Seconds = Seconds(0.0);
    /// The cap.
    pub const MAX: Seconds = Seconds(MAX_SECONDS);

    /// `s` seconds, if in range.
    pub fn new(s: f64) -> Result<Seconds, UnitError> {
        let s = finite_non_negative(s)?;
        if s > MAX_SECONDS {
            return Err(UnitError::TooLarge(s, MAX_SECONDS, "s (one year)"));
        }
        Ok(Seconds(s))
    }

    /// `s` seconds, if in range and above zero (a timeout, a period).
    pub fn positive(s: f64) -> Result<Seconds, UnitError> {
        let v = Seconds::new(s)?;
        if v.is_zero() {
            return Err(UnitError::Zero);
        }
        Ok(v)
    }

    /// `ms` milliseconds, if in range.
    pub fn from_millis_f64(ms: f64) -> Result<Seconds, UnitError> {
        let ms = finite_non_negative(ms)?;
        if ms > MAX_SECONDS * 1e3 {
            return Err(UnitError::TooLarge(ms, MAX_SECONDS * 1e3, "ms (one year)"));
        }
        Ok(Seconds(ms / 1e3))
    }

    /// The value, seconds.
    pub fn get(self) -> f64 {
        self.0
    }

    /// Whether it is zero.
    pub fn is_zero(self) -> bool {
        self.0 == 0.0
    }

    /// `None` for zero (a flag whose 0 means "off"), else the duration.
    pub fn nonzero(self) -> Option<Duration> {
        (!self.is_zero()).then(|| self.duration())
    }

    /// As a [`Duration`] (exact to the nanosecond the `f64` holds; never panics).
    pub fn duration(self) -> Duration {
        // In range by construction; the fallback is never taken.
        Duration::try_from_secs_f64(self.0).unwrap_or(Duration::ZERO)
    }

    /// Whole microseconds (rounded; at most 3.2e13).
    pub fn as_micros(self) -> u64 {
        // Non-negative: adding a half rounds (no `round` without std).
        (self.0 * 1e6 + 0.5) as u64
    }
}

impl core::str::FromStr for Seconds {
    type Err = UnitError;
    fn from_str(s: &str) -> Result<Seconds, UnitError> {
        Seconds::new(number(s)?)
    }
}

impl fmt::Display for Seconds {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} s", self.0)
    }
}

/// A duration in whole milliseconds (the firmware's failsafe thresholds): 0 to
/// [`MAX_MILLIS`]; its microseconds cannot overflow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Millis(u64);

impl Millis {
    /// `ms` milliseconds, if at most [`MAX_MILLIS`].
    pub fn new(ms: u64) -> Result<Millis, UnitError> {
        if ms > MAX_MILLIS {
            return Err(UnitError::TooLarge(
                ms as f64,
                MAX_MILLIS as f64,
                "ms (one year)",
            ));
        }
        Ok(Millis(ms))
    }

    /// The value, ms.
    pub fn get(self) -> u64 {
        self.0
    }

    /// In microseconds (at most 3.2e13: no overflow).
    pub fn as_micros(self) -> u64 {
        self.0 * 1000
    }

    /// As a [`Duration`].
    pub fn duration(self) -> Duration {
        Duration::from_millis(self.0)
    }
}

impl core::str::FromStr for Millis {
    type Err = UnitError;
    fn from_str(s: &str) -> Result<Millis, UnitError> {
        let s = s.trim();
        match s.parse::<u64>() {
            Ok(v) => Millis::new(v),
            // A number too large for u64, or negative, or fractional: say which.
            Err(_) => {
                let v = number(s)?;
                let v = finite_non_negative(v)?;
                if v > MAX_MILLIS as f64 {
                    Err(UnitError::TooLarge(v, MAX_MILLIS as f64, "ms (one year)"))
                } else {
                    Err(UnitError::NotWhole(v))
                }
            }
        }
    }
}

impl fmt::Display for Millis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ms", self.0)
    }
}

/// A rate in Hz: finite, [`MIN_HZ`] to [`MAX_HZ`]; zero is refused (use an `Option` for
/// "off"). Its [`period`](Hertz::period) is at least 1 us and at most one year.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Hertz(f64);

impl Hertz {
    /// `hz`, if in range.
    pub fn new(hz: f64) -> Result<Hertz, UnitError> {
        let hz = finite_non_negative(hz)?;
        if hz == 0.0 {
            return Err(UnitError::Zero);
        }
        if hz > MAX_HZ {
            return Err(UnitError::TooLarge(hz, MAX_HZ, "Hz"));
        }
        if hz < MIN_HZ {
            return Err(UnitError::TooSmall(hz, MIN_HZ, "Hz (one per year)"));
        }
        Ok(Hertz(hz))
    }

    /// `hz`, if in range and at most `max` (a command's own, lower cap).
    pub fn at_most(hz: f64, max: f64) -> Result<Hertz, UnitError> {
        let v = Hertz::new(hz)?;
        if v.0 > max {
            return Err(UnitError::TooLarge(v.0, max, "Hz"));
        }
        Ok(v)
    }

    /// The value, Hz.
    pub fn get(self) -> f64 {
        self.0
    }

    /// The period, seconds.
    pub fn period_secs(self) -> f64 {
        1.0 / self.0
    }

    /// The period (1 us to one year; never panics).
    pub fn period(self) -> Duration {
        Duration::try_from_secs_f64(1.0 / self.0).unwrap_or(Duration::from_secs(1))
    }
}

impl core::str::FromStr for Hertz {
    type Err = UnitError;
    fn from_str(s: &str) -> Result<Hertz, UnitError> {
        Hertz::new(number(s)?)
    }
}

impl fmt::Display for Hertz {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} Hz", self.0)
    }
}

/// A time multiplier (times real time): finite, [`MIN_SPEED`] to [`MAX_SPEED`].
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Speed(f64);

impl Speed {
    /// Real time.
    pub const REAL_TIME: Speed = Speed(1.0);

    /// `v`, if in range.
    pub fn new(v: f64) -> Result<Speed, UnitError> {
        let v = finite_non_negative(v)?;
        if v == 0.0 {
            return Err(UnitError::Zero);
        }
        if v > MAX_SPEED {
            return Err(UnitError::TooLarge(v, MAX_SPEED, "times real time"));
        }
        if v < MIN_SPEED {
            return Err(UnitError::TooSmall(v, MIN_SPEED, "times real time"));
        }
        Ok(Speed(v))
    }

    /// The value.
    pub fn get(self) -> f64 {
        self.0
    }
}

impl Default for Speed {
    fn default() -> Self {
        Speed::REAL_TIME
    }
}

impl core::str::FromStr for Speed {
    type Err = UnitError;
    fn from_str(s: &str) -> Result<Speed, UnitError> {
        Speed::new(number(s)?)
    }
}

impl fmt::Display for Speed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x", self.0)
    }
}

#[cfg(feature = "serde")]
mod de {
    use super::*;
    use serde::de::{Deserialize, Deserializer, Error};

    macro_rules! float_de {
        ($t:ty) => {
            impl<'de> Deserialize<'de> for $t {
                fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                    let v = f64::deserialize(d)?;
                    <$t>::new(v).map_err(D::Error::custom)
                }
            }
        };
    }
    float_de!(Seconds);
    float_de!(Hertz);
    float_de!(Speed);

    impl<'de> Deserialize<'de> for Millis {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let v = u64::deserialize(d)?;
            Millis::new(v).map_err(D::Error::custom)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_bounds() {
        assert_eq!("1.5".parse::<Seconds>().unwrap().get(), 1.5);
        assert_eq!(" 0 ".parse::<Seconds>().unwrap(), Seconds::ZERO);
        assert_eq!("-0".parse::<Seconds>().unwrap().get().to_bits(), 0);
        assert_eq!("31536000".parse::<Seconds>().unwrap(), Seconds::MAX);
        for bad in [
            "1e20",
            "1e300",
            "inf",
            "-inf",
            "NaN",
            "-1",
            "x",
            "",
            "31536000.1",
        ] {
            assert!(bad.parse::<Seconds>().is_err(), "{bad}");
        }
        assert_eq!(
            "1e20".parse::<Seconds>().unwrap_err(),
            UnitError::TooLarge(1e20, MAX_SECONDS, "s (one year)")
        );
        assert_eq!(Seconds::positive(0.0), Err(UnitError::Zero));
        assert_eq!(Seconds::MAX.duration(), Duration::from_secs(31_536_000));
        assert_eq!(Seconds::ZERO.nonzero(), None);
    }

    #[test]
    fn hertz_bounds() {
        assert_eq!("30".parse::<Hertz>().unwrap().period_secs(), 1.0 / 30.0);
        for bad in ["0", "1e-300", "1e-8", "2e6", "inf", "nan", "-30"] {
            assert!(bad.parse::<Hertz>().is_err(), "{bad}");
        }
        assert_eq!(Hertz::new(MIN_HZ).unwrap().period().as_secs(), 31_536_000);
        assert_eq!(
            Hertz::new(MAX_HZ).unwrap().period(),
            Duration::from_micros(1)
        );
        assert!(Hertz::at_most(241.0, 240.0).is_err());
    }

    #[test]
    fn millis_and_speed_bounds() {
        assert_eq!("500".parse::<Millis>().unwrap().as_micros(), 500_000);
        assert!("18446744073709552".parse::<Millis>().is_err());
        assert!("184467440737095520000".parse::<Millis>().is_err());
        assert!(Millis::new(u64::MAX).is_err());
        assert_eq!(
            Millis::new(MAX_MILLIS).unwrap().as_micros(),
            MAX_MILLIS * 1000
        );
        for bad in ["0", "1e-300", "1e300", "nan", "-1"] {
            assert!(bad.parse::<Speed>().is_err(), "{bad}");
        }
        assert_eq!("2".parse::<Speed>().unwrap().get(), 2.0);
        assert_eq!("1.5".parse::<Millis>(), Err(UnitError::NotWhole(1.5)));
        assert_eq!("-3".parse::<Millis>(), Err(UnitError::Negative(-3.0)));
    }
}
