//! The pure parts of a V4L2 webcam's set-up, testable without a device: which pixel format to
//! ask for ([`choose_format`]), which controls the camera file's `[capture]` section sets
//! ([`CaptureSettings::control_writes`], checked against what the camera offers by
//! [`check_controls`]), and when a frame was exposed ([`mid_exposure`], from the buffer's
//! timestamp flags). [`super::v4l`] does the ioctls.

use serde::{Deserialize, Serialize};
use std::time::Duration;

/// A pixel format the camera sends and ADIS decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WebcamFormat {
    /// Packed YUYV 4:2:2: uncompressed, chroma on pixel pairs.
    Yuyv,
    /// Motion JPEG (usually 4:2:0 chroma).
    Mjpeg,
}

/// One size the camera offers in one format, at its best rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FormatOffer {
    /// The format.
    pub format: WebcamFormat,
    /// Width, px.
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
    /// The highest frame rate offered at this size, Hz.
    pub max_rate_hz: f64,
}

/// The format [`choose_format`] picked, and why (shown to the user).
#[derive(Debug, Clone, PartialEq)]
pub struct FormatChoice {
    /// The format to ask for.
    pub format: WebcamFormat,
    /// The sentence that says why.
    pub reason: String,
}

/// YUYV where the camera offers `width_px` x `height_px` in it at `rate_hz` or faster (1 %
/// tolerance: 29.97 Hz is 30), MJPEG otherwise (USB 2 cannot carry uncompressed 1080p at
/// 30 Hz); with neither at that rate, whichever is faster at that size; with the size in
/// neither list, YUYV if offered at all, and the driver picks its nearest size. `None`: the
/// camera offers neither format.
pub fn choose_format(
    offers: &[FormatOffer],
    width_px: u32,
    height_px: u32,
    rate_hz: f64,
) -> Option<FormatChoice> {
    let best = |f: WebcamFormat| {
        offers
            .iter()
            .filter(|o| o.format == f && o.width_px == width_px && o.height_px == height_px)
            .map(|o| o.max_rate_hz)
            .fold(None, |a: Option<f64>, r| Some(a.map_or(r, |a| a.max(r))))
    };
    let fast_enough = |r: f64| r >= rate_hz * 0.99;
    let size = format!("{width_px}x{height_px}");
    let choice = |format, reason: String| Some(FormatChoice { format, reason });
    match (best(WebcamFormat::Yuyv), best(WebcamFormat::Mjpeg)) {
        (Some(y), _) if fast_enough(y) => choice(
            WebcamFormat::Yuyv,
            format!("YUYV {size} (uncompressed; offered up to {y:.0} Hz, {rate_hz:.0} Hz asked)"),
        ),
        (y, Some(m)) if fast_enough(m) => choice(
            WebcamFormat::Mjpeg,
            match y {
                Some(y) => format!(
                    "MJPEG {size} (YUYV only up to {y:.0} Hz at this size, {rate_hz:.0} Hz asked)"
                ),
                None => format!("MJPEG {size} (no YUYV at this size)"),
            },
        ),
        (Some(y), Some(m)) => {
            let (f, r, name) = if y >= m {
                (WebcamFormat::Yuyv, y, "YUYV")
            } else {
                (WebcamFormat::Mjpeg, m, "MJPEG")
            };
            choice(
                f,
                format!("{name} {size} at {r:.0} Hz: the fastest offered, below the {rate_hz:.0} Hz asked"),
            )
        }
        (Some(y), None) => choice(
            WebcamFormat::Yuyv,
            format!(
                "YUYV {size} at {y:.0} Hz: the fastest offered, below the {rate_hz:.0} Hz asked"
            ),
        ),
        (None, Some(m)) => choice(
            WebcamFormat::Mjpeg,
            format!(
                "MJPEG {size} at {m:.0} Hz: the fastest offered, below the {rate_hz:.0} Hz asked"
            ),
        ),
        (None, None) => {
            let has = |f| offers.iter().any(|o| o.format == f);
            if has(WebcamFormat::Yuyv) {
                choice(
                    WebcamFormat::Yuyv,
                    format!("YUYV (no format offers {size}: the driver picks its nearest size)"),
                )
            } else if has(WebcamFormat::Mjpeg) {
                choice(
                    WebcamFormat::Mjpeg,
                    format!("MJPEG (no format offers {size}: the driver picks its nearest size)"),
                )
            } else {
                None
            }
        }
    }
}

/// The camera file's optional `[capture]` section: the frame rate asked of a V4L2 webcam, and
/// fixed exposure, gain and white balance (unset: the camera's automatic control stays on).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureSettings {
    /// Fixed exposure time, ms (V4L2 `exposure_time_absolute`, in 100 µs units, with
    /// `auto_exposure` set to manual). Short exposures stop motion blur: see docs/vision.md.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exposure_ms: Option<f64>,
    /// Fixed analogue gain, the camera's own units (V4L2 `gain`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain: Option<i32>,
    /// Fixed white balance, kelvin (V4L2 `white_balance_temperature`, with
    /// `white_balance_automatic` off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub white_balance_k: Option<i32>,
    /// Frames per second asked of the webcam ([`DEFAULT_RATE_HZ`] if unset): the format is
    /// chosen for it ([`choose_format`]: YUYV where the camera offers the size at this rate,
    /// MJPEG otherwise) and the frame interval set to it (V4L2 `VIDIOC_S_PARM`; the driver's
    /// answer is in the source's description).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_hz: Option<f64>,
}

/// The frame rate asked of a webcam whose camera file does not say, frames per second.
pub const DEFAULT_RATE_HZ: f64 = 30.0;
/// The highest `capture.rate_hz` accepted, frames per second.
pub const MAX_RATE_HZ: f64 = 1000.0;

/// A V4L2 control ADIS sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    /// `V4L2_CID_EXPOSURE_AUTO` (menu: 1 = manual).
    AutoExposure,
    /// `V4L2_CID_EXPOSURE_ABSOLUTE`, 100 µs units.
    ExposureTimeAbsolute,
    /// `V4L2_CID_GAIN`.
    Gain,
    /// `V4L2_CID_AUTO_WHITE_BALANCE` (boolean).
    AutoWhiteBalance,
    /// `V4L2_CID_WHITE_BALANCE_TEMPERATURE`, K.
    WhiteBalanceTemperature,
}

/// `V4L2_EXPOSURE_MANUAL`.
pub const EXPOSURE_MANUAL: i32 = 1;

impl Control {
    /// The V4L2 control id (linux/v4l2-controls.h).
    pub fn cid(self) -> u32 {
        const USER: u32 = 0x0098_0900;
        const CAMERA: u32 = 0x009a_0900;
        match self {
            Control::AutoExposure => CAMERA + 1,
            Control::ExposureTimeAbsolute => CAMERA + 2,
            Control::Gain => USER + 19,
            Control::AutoWhiteBalance => USER + 12,
            Control::WhiteBalanceTemperature => USER + 26,
        }
    }

    /// The name `v4l2-ctl --list-ctrls` shows.
    pub fn v4l2_name(self) -> &'static str {
        match self {
            Control::AutoExposure => "auto_exposure",
            Control::ExposureTimeAbsolute => "exposure_time_absolute",
            Control::Gain => "gain",
            Control::AutoWhiteBalance => "white_balance_automatic",
            Control::WhiteBalanceTemperature => "white_balance_temperature",
        }
    }

    /// The camera file key that asks for it.
    pub fn key(self) -> &'static str {
        match self {
            Control::AutoExposure | Control::ExposureTimeAbsolute => "capture.exposure_ms",
            Control::Gain => "capture.gain",
            Control::AutoWhiteBalance | Control::WhiteBalanceTemperature => {
                "capture.white_balance_k"
            }
        }
    }
}

/// Why the `[capture]` section cannot be applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ControlError {
    /// A value that is not a setting (negative, not finite, too long).
    #[error("{key} = {value}: {reason}")]
    BadValue {
        /// The camera file key.
        key: &'static str,
        /// The value as written.
        value: String,
        /// What is wrong.
        reason: &'static str,
    },
    /// The camera has no such control.
    #[error("{key}: this camera has no V4L2 control {name} (0x{cid:08x}); remove the key or use a camera that has it (v4l2-ctl --list-ctrls)")]
    Unsupported {
        /// The camera file key.
        key: &'static str,
        /// The control's V4L2 name.
        name: &'static str,
        /// Its id.
        cid: u32,
    },
    /// The camera has the control but not that value.
    #[error("{key}: {name} = {value} is outside the camera's range {min}..={max}")]
    OutOfRange {
        /// The camera file key.
        key: &'static str,
        /// The control's V4L2 name.
        name: &'static str,
        /// The value asked for, in the control's units.
        value: i32,
        /// The camera's minimum.
        min: i32,
        /// The camera's maximum.
        max: i32,
    },
}

/// A control the camera offers and its range (from `VIDIOC_QUERYCTRL`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlRange {
    /// The control id.
    pub cid: u32,
    /// Minimum.
    pub min: i32,
    /// Maximum.
    pub max: i32,
}

impl CaptureSettings {
    /// The controls to write, in order (automatic modes off before their manual value), in the
    /// controls' own units.
    pub fn control_writes(&self) -> Result<Vec<(Control, i32)>, ControlError> {
        // Checked here too: a camera file with a rate that is none is refused as it is read.
        self.rate()?;
        let mut w = Vec::new();
        if let Some(ms) = self.exposure_ms {
            if !(ms.is_finite() && ms > 0.0 && ms <= 10_000.0) {
                return Err(ControlError::BadValue {
                    key: "capture.exposure_ms",
                    value: ms.to_string(),
                    reason: "must be above 0 and at most 10000 ms",
                });
            }
            // 100 µs units; at least one.
            let units = ((ms * 10.0).round() as i32).max(1);
            w.push((Control::AutoExposure, EXPOSURE_MANUAL));
            w.push((Control::ExposureTimeAbsolute, units));
        }
        if let Some(g) = self.gain {
            if g < 0 {
                return Err(ControlError::BadValue {
                    key: "capture.gain",
                    value: g.to_string(),
                    reason: "must not be negative",
                });
            }
            w.push((Control::Gain, g));
        }
        if let Some(k) = self.white_balance_k {
            if !(1000..=15_000).contains(&k) {
                return Err(ControlError::BadValue {
                    key: "capture.white_balance_k",
                    value: k.to_string(),
                    reason: "must be 1000..=15000 K",
                });
            }
            w.push((Control::AutoWhiteBalance, 0));
            w.push((Control::WhiteBalanceTemperature, k));
        }
        Ok(w)
    }

    /// The frame rate to ask of the webcam, frames per second: `rate_hz`, else
    /// [`DEFAULT_RATE_HZ`]; an error for a rate that is not above 0 and at most
    /// [`MAX_RATE_HZ`].
    pub fn rate(&self) -> Result<f64, ControlError> {
        match self.rate_hz {
            None => Ok(DEFAULT_RATE_HZ),
            Some(r) if r.is_finite() && r > 0.0 && r <= MAX_RATE_HZ => Ok(r),
            Some(r) => Err(ControlError::BadValue {
                key: "capture.rate_hz",
                value: r.to_string(),
                reason: "must be above 0 and at most 1000 frames per second",
            }),
        }
    }

    /// The exposure time these settings fix, if any (what [`mid_exposure`] needs).
    pub fn exposure(&self) -> Option<Duration> {
        self.exposure_ms
            .filter(|ms| ms.is_finite() && *ms > 0.0 && *ms <= 10_000.0)
            .map(|ms| Duration::from_secs_f64(ms / 1000.0))
    }
}

/// Checks `writes` against the controls the camera offers: every control present, every value
/// inside its range.
pub fn check_controls(
    writes: &[(Control, i32)],
    offered: &[ControlRange],
) -> Result<(), ControlError> {
    for &(c, v) in writes {
        let Some(r) = offered.iter().find(|r| r.cid == c.cid()) else {
            return Err(ControlError::Unsupported {
                key: c.key(),
                name: c.v4l2_name(),
                cid: c.cid(),
            });
        };
        if v < r.min || v > r.max {
            return Err(ControlError::OutOfRange {
                key: c.key(),
                name: c.v4l2_name(),
                value: v,
                min: r.min,
                max: r.max,
            });
        }
    }
    Ok(())
}

/// What a V4L2 buffer's timestamp marks (`V4L2_BUF_FLAG_TSTAMP_SRC_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampSource {
    /// End of frame: the last pixel's arrival (`TSTAMP_SRC_EOF`, the default; UVC's own).
    EndOfFrame,
    /// Start of exposure (`TSTAMP_SRC_SOE`).
    StartOfExposure,
}

/// `V4L2_BUF_FLAG_TIMESTAMP_MASK`, `_MONOTONIC`, `_TSTAMP_SRC_MASK`, `_TSTAMP_SRC_SOE`.
const TIMESTAMP_MASK: u32 = 0x0000_e000;
const TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
const TSTAMP_SRC_MASK: u32 = 0x0007_0000;
const TSTAMP_SRC_SOE: u32 = 0x0001_0000;

impl StampSource {
    /// From a buffer's flags: `None` unless the timestamp is the monotonic clock's (an unknown
    /// or copied timestamp says nothing about the exposure).
    pub fn from_buffer_flags(flags: u32) -> Option<StampSource> {
        if flags & TIMESTAMP_MASK != TIMESTAMP_MONOTONIC {
            return None;
        }
        Some(if flags & TSTAMP_SRC_MASK == TSTAMP_SRC_SOE {
            StampSource::StartOfExposure
        } else {
            StampSource::EndOfFrame
        })
    }
}

/// The middle of the exposure, where a moving marker's blurred centroid is: half the exposure
/// after a start-of-exposure stamp, half the exposure before an end-of-frame one (the sensor's
/// readout after the exposure is not known and is not subtracted). `None` when the stamp is too
/// early to subtract from.
pub fn mid_exposure(stamp: Duration, source: StampSource, exposure: Duration) -> Option<Duration> {
    match source {
        StampSource::StartOfExposure => stamp.checked_add(exposure / 2),
        StampSource::EndOfFrame => stamp.checked_sub(exposure / 2),
    }
}

/// What `VIDIOC_DQBUF` says of a filled capture buffer, besides its bytes (the fields of the
/// kernel's `struct v4l2_buffer` that ADIS reads).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DequeuedBuffer {
    /// The buffer's index in the stream.
    pub index: u32,
    /// Bytes of the frame in the buffer.
    pub bytesused: u32,
    /// `V4L2_BUF_FLAG_*`: the timestamp's clock and what it marks.
    pub flags: u32,
    /// The driver's frame counter (gaps: frames it dropped).
    pub sequence: u32,
    /// The timestamp's seconds.
    pub tv_sec: i64,
    /// The timestamp's microseconds.
    pub tv_usec: i64,
}

/// A dequeued buffer's frame number and capture time: `CLOCK_MONOTONIC` when the driver stamps
/// the monotonic clock ([`super::stamp::v4l2_buffer_stamp`]), moved to the middle of the
/// exposure when the exposure time is known ([`mid_exposure`] from the flags' start-of-exposure
/// or end-of-frame source; a stamp too early to subtract from stays as it is); `None` when the
/// stamp is not a capture time (unknown or copied clock, a timeval that is not one), so the
/// frame is stamped on arrival.
pub fn buffer_capture(
    buf: &DequeuedBuffer,
    exposure: Option<Duration>,
) -> Option<(u64, super::stamp::CaptureStamp)> {
    use super::stamp::{v4l2_buffer_stamp, CaptureStamp};
    let CaptureStamp::Monotonic(t) = v4l2_buffer_stamp(buf.flags, buf.tv_sec, buf.tv_usec) else {
        return None;
    };
    let mid = match (exposure, StampSource::from_buffer_flags(buf.flags)) {
        (Some(e), Some(source)) => mid_exposure(t, source, e).unwrap_or(t),
        _ => t,
    };
    Some((u64::from(buf.sequence), CaptureStamp::Monotonic(mid)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn offer(format: WebcamFormat, w: u32, h: u32, r: f64) -> FormatOffer {
        FormatOffer {
            format,
            width_px: w,
            height_px: h,
            max_rate_hz: r,
        }
    }

    /// A typical UVC webcam (a Logitech C920's lists): YUYV 640x480 at 30, 1920x1080 at 5;
    /// MJPEG at 30 for both.
    fn c920() -> Vec<FormatOffer> {
        use WebcamFormat::*;
        vec![
            offer(Yuyv, 640, 480, 30.0),
            offer(Yuyv, 1280, 720, 10.0),
            offer(Yuyv, 1920, 1080, 5.0),
            offer(Mjpeg, 640, 480, 30.0),
            offer(Mjpeg, 1280, 720, 30.0),
            offer(Mjpeg, 1920, 1080, 30.0),
        ]
    }

    #[test]
    fn yuyv_where_offered_at_the_rate_mjpeg_otherwise() {
        let o = c920();
        let c = choose_format(&o, 640, 480, 30.0).unwrap();
        assert_eq!(c.format, WebcamFormat::Yuyv, "{}", c.reason);
        let c = choose_format(&o, 640, 480, 29.97).unwrap();
        assert_eq!(c.format, WebcamFormat::Yuyv, "{}", c.reason);
        // A driver that lists 30 Hz as 1001/30000 s.
        let ntsc = [
            offer(WebcamFormat::Yuyv, 640, 480, 29.97),
            offer(WebcamFormat::Mjpeg, 640, 480, 30.0),
        ];
        let c = choose_format(&ntsc, 640, 480, 30.0).unwrap();
        assert_eq!(c.format, WebcamFormat::Yuyv, "{}", c.reason);
        let c = choose_format(&o, 1920, 1080, 30.0).unwrap();
        assert_eq!(c.format, WebcamFormat::Mjpeg);
        assert!(c.reason.contains("YUYV only up to 5 Hz"), "{}", c.reason);
        // Slow enough for YUYV.
        let c = choose_format(&o, 1920, 1080, 5.0).unwrap();
        assert_eq!(c.format, WebcamFormat::Yuyv);
        // Neither fast enough: the faster.
        let slow = [
            offer(WebcamFormat::Yuyv, 800, 600, 10.0),
            offer(WebcamFormat::Mjpeg, 800, 600, 20.0),
        ];
        let c = choose_format(&slow, 800, 600, 30.0).unwrap();
        assert_eq!(c.format, WebcamFormat::Mjpeg);
        assert!(c.reason.contains("below the 30 Hz"), "{}", c.reason);
        // A size not offered: the driver's nearest, YUYV first.
        let c = choose_format(&o, 1000, 1000, 30.0).unwrap();
        assert_eq!(c.format, WebcamFormat::Yuyv);
        assert!(c.reason.contains("nearest"), "{}", c.reason);
        let mjpeg_only = [offer(WebcamFormat::Mjpeg, 640, 480, 30.0)];
        let c = choose_format(&mjpeg_only, 640, 480, 30.0).unwrap();
        assert_eq!(c.format, WebcamFormat::Mjpeg);
        assert!(c.reason.contains("no YUYV"), "{}", c.reason);
        assert_eq!(choose_format(&[], 640, 480, 30.0), None);
    }

    #[test]
    fn capture_settings_map_to_v4l2_controls() {
        let s = CaptureSettings {
            exposure_ms: Some(2.5),
            gain: Some(40),
            white_balance_k: Some(4000),
            rate_hz: None,
        };
        let w = s.control_writes().unwrap();
        assert_eq!(
            w,
            vec![
                (Control::AutoExposure, 1),
                (Control::ExposureTimeAbsolute, 25),
                (Control::Gain, 40),
                (Control::AutoWhiteBalance, 0),
                (Control::WhiteBalanceTemperature, 4000),
            ]
        );
        // linux/v4l2-controls.h ids.
        assert_eq!(Control::AutoExposure.cid(), 0x009a_0901);
        assert_eq!(Control::ExposureTimeAbsolute.cid(), 0x009a_0902);
        assert_eq!(Control::Gain.cid(), 0x0098_0913);
        assert_eq!(Control::AutoWhiteBalance.cid(), 0x0098_090c);
        assert_eq!(Control::WhiteBalanceTemperature.cid(), 0x0098_091a);
        assert_eq!(CaptureSettings::default().control_writes().unwrap(), vec![]);
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 20_000.0] {
            let s = CaptureSettings {
                exposure_ms: Some(bad),
                ..CaptureSettings::default()
            };
            assert!(
                matches!(s.control_writes(), Err(ControlError::BadValue { .. })),
                "{bad}"
            );
        }
        // A camera without white balance control, exposure limited to 3..2047.
        let offered = [
            ControlRange {
                cid: Control::AutoExposure.cid(),
                min: 0,
                max: 3,
            },
            ControlRange {
                cid: Control::ExposureTimeAbsolute.cid(),
                min: 3,
                max: 2047,
            },
            ControlRange {
                cid: Control::Gain.cid(),
                min: 0,
                max: 255,
            },
        ];
        let e = check_controls(&w, &offered).unwrap_err();
        assert!(matches!(e, ControlError::Unsupported { .. }));
        assert!(
            e.to_string().contains("capture.white_balance_k")
                && e.to_string().contains("white_balance_automatic"),
            "{e}"
        );
        let short = CaptureSettings {
            exposure_ms: Some(0.1),
            ..CaptureSettings::default()
        };
        let e = check_controls(&short.control_writes().unwrap(), &offered).unwrap_err();
        assert!(
            e.to_string()
                .contains("outside the camera's range 3..=2047"),
            "{e}"
        );
        let ok = CaptureSettings {
            exposure_ms: Some(5.0),
            gain: Some(0),
            white_balance_k: None,
            rate_hz: None,
        };
        check_controls(&ok.control_writes().unwrap(), &offered).unwrap();
    }

    #[test]
    fn the_capture_rate_defaults_to_30_and_refuses_what_is_no_rate() {
        assert_eq!(CaptureSettings::default().rate().unwrap(), DEFAULT_RATE_HZ);
        let at = |r: f64| CaptureSettings {
            rate_hz: Some(r),
            ..CaptureSettings::default()
        };
        assert_eq!(at(15.0).rate().unwrap(), 15.0);
        assert_eq!(at(7.5).rate().unwrap(), 7.5);
        for bad in [0.0, -30.0, f64::NAN, f64::INFINITY, 1001.0] {
            let e = at(bad).rate().unwrap_err();
            assert!(e.to_string().starts_with("capture.rate_hz = "), "{e}");
            // Refused with the other settings as the camera file is read.
            assert!(at(bad).control_writes().is_err(), "{bad}");
        }
    }

    #[test]
    fn mid_exposure_from_the_stamp_source() {
        let ms = Duration::from_millis;
        // Monotonic, end of frame (UVC): flags 0x2000.
        assert_eq!(
            StampSource::from_buffer_flags(0x2000),
            Some(StampSource::EndOfFrame)
        );
        assert_eq!(
            StampSource::from_buffer_flags(0x0001_2000),
            Some(StampSource::StartOfExposure)
        );
        // Unknown or copied timestamps.
        assert_eq!(StampSource::from_buffer_flags(0), None);
        assert_eq!(StampSource::from_buffer_flags(0x4000), None);
        let e = ms(15);
        assert_eq!(
            mid_exposure(ms(1000), StampSource::EndOfFrame, e),
            Some(Duration::from_micros(992_500))
        );
        assert_eq!(
            mid_exposure(ms(1000), StampSource::StartOfExposure, e),
            Some(Duration::from_micros(1_007_500))
        );
        assert_eq!(mid_exposure(ms(5), StampSource::EndOfFrame, e), None);
    }

    /// A buffer as a UVC driver dequeues it: frame 41, end-of-frame monotonic stamp 12.3456 s.
    fn uvc_buffer() -> DequeuedBuffer {
        DequeuedBuffer {
            index: 1,
            bytesused: 614_400,
            // V4L2_BUF_FLAG_MAPPED | _DONE | _TIMESTAMP_MONOTONIC | _TSTAMP_SRC_EOF (0).
            flags: 0x1 | 0x4 | 0x2000,
            sequence: 41,
            tv_sec: 12,
            tv_usec: 345_600,
        }
    }

    #[test]
    fn a_dequeued_buffer_is_stamped_at_mid_exposure_on_the_monotonic_clock() {
        use crate::stamp::CaptureStamp::Monotonic;
        let us = Duration::from_micros;
        let b = uvc_buffer();
        // Exposure unknown: the driver's stamp as it is.
        assert_eq!(
            buffer_capture(&b, None),
            Some((41, Monotonic(us(12_345_600))))
        );
        // 10 ms exposure, stamp at the end of the frame: 5 ms earlier.
        let e = Some(Duration::from_millis(10));
        assert_eq!(buffer_capture(&b, e), Some((41, Monotonic(us(12_340_600)))));
        // Start of exposure (V4L2_BUF_FLAG_TSTAMP_SRC_SOE): 5 ms later.
        let soe = DequeuedBuffer {
            flags: b.flags | 0x1_0000,
            ..b
        };
        assert_eq!(
            buffer_capture(&soe, e),
            Some((41, Monotonic(us(12_350_600))))
        );
        // A stamp earlier than half the exposure stays as it is.
        let early = DequeuedBuffer {
            tv_sec: 0,
            tv_usec: 1_000,
            ..b
        };
        assert_eq!(buffer_capture(&early, e), Some((41, Monotonic(us(1_000)))));
        // Unknown (0) or copied (0x4000) clocks, and timevals that are none: no capture time.
        for flags in [0x1 | 0x4, 0x1 | 0x4 | 0x4000] {
            assert_eq!(buffer_capture(&DequeuedBuffer { flags, ..b }, e), None);
        }
        for (tv_sec, tv_usec) in [(-1, 0), (1, 1_000_000), (1, -1)] {
            let bad = DequeuedBuffer {
                tv_sec,
                tv_usec,
                ..b
            };
            assert_eq!(buffer_capture(&bad, e), None);
        }
    }

    proptest::proptest! {
        /// Any buffer the kernel (or a bug) hands over gives a stamp or none, never a panic;
        /// a stamp is monotonic, carries the sequence, and is within half the exposure of the
        /// driver's.
        #[test]
        fn any_dequeued_buffer_is_stamped_without_panicking(
            other_flags in proptest::prelude::any::<u32>(),
            clock in 0usize..4,
            sequence in proptest::prelude::any::<u32>(),
            tv_sec in proptest::prop_oneof![proptest::prelude::any::<i64>(), -2i64..100_000],
            tv_usec in proptest::prop_oneof![proptest::prelude::any::<i64>(), -2i64..1_000_002],
            exposure_us in proptest::option::of(0u64..10_000_000),
        ) {
            // The timestamp clock's field (unknown, monotonic, copied, an undefined value) in
            // otherwise random flags.
            let flags = (other_flags & !0xe000) | [0, 0x2000, 0x4000, 0xe000][clock];
            let b = DequeuedBuffer { index: 0, bytesused: 0, flags, sequence, tv_sec, tv_usec };
            let e = exposure_us.map(Duration::from_micros);
            if let Some((n, stamp)) = buffer_capture(&b, e) {
                proptest::prop_assert_eq!(n, u64::from(sequence));
                let crate::stamp::CaptureStamp::Monotonic(t) = stamp else {
                    return Err(proptest::test_runner::TestCaseError::fail("not monotonic"));
                };
                let raw = Duration::new(tv_sec as u64, (tv_usec as u32) * 1000);
                let half = e.unwrap_or_default() / 2;
                proptest::prop_assert!(t + half >= raw && t <= raw + half);
                proptest::prop_assert_eq!(flags & 0xe000, 0x2000);
            }
        }
    }
}
