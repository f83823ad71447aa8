//! V4L2 webcams through the `linuxvideo` crate (memory-mapped streaming; the ioctls in pure
//! Rust, no libv4l, no bindgen). YUYV where the camera offers the size at the rate (no
//! compression), MJPEG otherwise ([`super::webcam::choose_format`]; the choice and its reason
//! are in [`FrameSource::describe`]); frames are decoded with [`super::frame::mjpeg_to_frame`] /
//! [`super::frame::yuyv_to_frame`] (which also keeps the chroma grid). The
//! camera file's `[capture]` controls are checked against the camera's and written before
//! streaming starts.
//!
//! Capture times: each frame is dequeued by [`super::v4l_buf`] (linuxvideo 0.3.5 sets the
//! stream up but does not hand out a dequeued buffer's timestamp or flags), and
//! [`FrameSource::last_capture`] gives the driver's sequence number and its timestamp in
//! `CLOCK_MONOTONIC` ([`super::stamp::CaptureStamp::Monotonic`]), moved to mid-exposure when
//! the camera file fixes the exposure ([`super::webcam::buffer_capture`]). A driver that stamps
//! no monotonic time leaves the frame stamped on arrival.

use super::frame::{mjpeg_to_frame, yuyv_to_frame, Frame, FrameSource, SourceError};
use super::stamp::CaptureStamp;
use super::v4l_buf::BufferQueue;
use super::webcam::{
    buffer_capture, check_controls, choose_format, CaptureSettings, Control, ControlRange,
    FormatOffer, WebcamFormat,
};
use linuxvideo::controls::Cid;
use linuxvideo::format::FrameSizes;
use linuxvideo::format::{PixFormat, PixelFormat as FourCC};
use linuxvideo::stream::ReadStream;
use linuxvideo::{BufType, Device, Fract};
use rustix::event::{poll, PollFd, PollFlags, Timespec};
use rustix::io::Errno;
use std::time::Duration;

/// How long [`FrameSource::next_frame`] waits for a frame before it fails (so that a stalled
/// camera does not block its capture thread for ever).
const FRAME_TIMEOUT: Timespec = Timespec {
    tv_sec: 2,
    tv_nsec: 0,
};

/// Pixel formats this source decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    /// Motion JPEG.
    Mjpeg,
    /// YUYV 4:2:2.
    Yuyv,
}

/// A V4L2 capture device.
pub struct V4lSource {
    device_path: String,
    stream: ReadStream,
    width_px: u32,
    height_px: u32,
    format: PixelFormat,
    why: String,
    /// The stream's buffers, dequeued with their timestamps (`None`: they could not be mapped
    /// here, so linuxvideo dequeues them and frames are stamped on arrival).
    buffers: Option<BufferQueue>,
    /// The exposure the camera file fixes (for mid-exposure stamps).
    exposure: Option<Duration>,
    /// The last frame's sequence number and capture time.
    last: Option<(u64, CaptureStamp)>,
}

impl std::fmt::Debug for V4lSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe())
    }
}

impl V4lSource {
    /// Opens `device_path` (e.g. `/dev/video0`) for `width_px` x `height_px` with the default
    /// capture settings ([`V4lSource::open_with`] at [`super::webcam::DEFAULT_RATE_HZ`], the
    /// camera's automatic controls). The driver may pick another size; [`FrameSource::describe`]
    /// tells.
    pub fn open(
        device_path: &str,
        width_px: u32,
        height_px: u32,
    ) -> Result<V4lSource, SourceError> {
        V4lSource::open_with(
            device_path,
            width_px,
            height_px,
            super::webcam::DEFAULT_RATE_HZ,
            &CaptureSettings::default(),
        )
    }

    /// Opens `device_path` for `width_px` x `height_px` at `rate_hz`: the format from
    /// [`choose_format`] over what the camera lists (the other one if the driver refuses it),
    /// then `capture`'s controls, each checked against the camera's first (a control the camera
    /// lacks or a value outside its range is an error naming the camera file key).
    pub fn open_with(
        device_path: &str,
        width_px: u32,
        height_px: u32,
        rate_hz: f64,
        capture: &CaptureSettings,
    ) -> Result<V4lSource, SourceError> {
        let err = |reason: String| SourceError::Device {
            device: device_path.to_string(),
            reason,
        };
        let exposure = capture.exposure();
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= super::webcam::MAX_RATE_HZ) {
            return Err(err(format!("{rate_hz} frames per second is no frame rate")));
        }
        if !std::path::Path::new(device_path).exists() {
            return Err(err("no such device".into()));
        }
        // `Device::open` opens the file and asks for its V4L2 capabilities: ENOTTY there is a
        // file that is no V4L2 device (/dev/null).
        let open = || {
            Device::open(device_path).map_err(|e| {
                if Errno::from_io_error(&e) == Some(Errno::NOTTY) {
                    err(format!("not a video capture device: {e}"))
                } else {
                    err(format!("cannot open: {e}"))
                }
            })
        };
        let mut dev = open()?;
        dev.format(BufType::VIDEO_CAPTURE)
            .map_err(|e| err(format!("not a video capture device: {e}")))?;
        let writes = capture
            .control_writes()
            .map_err(|e| err(format!("camera file: {e}")))?;
        if !writes.is_empty() {
            let offered: Vec<ControlRange> = dev
                .controls()
                .filter_map(Result::ok)
                .filter_map(|d| {
                    ALL_CONTROLS
                        .iter()
                        .find(|c| cid(**c) == d.id())
                        .map(|c| ControlRange {
                            cid: c.cid(),
                            min: d.minimum(),
                            max: d.maximum(),
                        })
                })
                .collect();
            check_controls(&writes, &offered).map_err(|e| err(format!("camera file: {e}")))?;
            for (c, v) in &writes {
                dev.write_control_raw(cid(*c), *v).map_err(|e| {
                    err(format!(
                        "cannot set {} = {v} ({}): {e}",
                        c.v4l2_name(),
                        c.key()
                    ))
                })?;
            }
        }
        let offers = format_offers(&dev);
        let choice = choose_format(&offers, width_px, height_px, rate_hz);
        let (first, why) = match &choice {
            Some(c) => (c.format, c.reason.clone()),
            None => (
                WebcamFormat::Yuyv,
                "the camera lists no YUYV or MJPEG size: asking for YUYV, then MJPEG".into(),
            ),
        };
        let order = match first {
            WebcamFormat::Yuyv => [
                (FourCC::YUYV, PixelFormat::Yuyv),
                (FourCC::MJPG, PixelFormat::Mjpeg),
            ],
            WebcamFormat::Mjpeg => [
                (FourCC::MJPG, PixelFormat::Mjpeg),
                (FourCC::YUYV, PixelFormat::Yuyv),
            ],
        };
        // Setting a format takes the device; a refused or substituted one is retried on the
        // device opened anew.
        let mut dev = Some(dev);
        let mut chosen = None;
        for (code, pf) in order {
            let d = match dev.take() {
                Some(d) => d,
                None => open()?,
            };
            if let Ok(capture) = d.video_capture(PixFormat::new(width_px, height_px, code)) {
                if capture.format().pixel_format() == code {
                    chosen = Some((capture, pf));
                    break;
                }
            }
        }
        let (capture, format) =
            chosen.ok_or_else(|| err("offers neither MJPEG nor YUYV capture".into()))?;
        let why = if (format == PixelFormat::Yuyv) == (first == WebcamFormat::Yuyv) {
            why
        } else {
            format!("{why}; the driver refused it, so {format:?}")
        };
        let (width_px, height_px) = (capture.format().width(), capture.format().height());
        // The frame rate: the driver takes the nearest interval it has for this format and
        // size, or keeps its own where it cannot set one; its answer goes in the description.
        let asked = Fract::new(1_000, (rate_hz * 1000.0).round().max(1.0) as u32);
        let why = match capture.set_frame_interval(asked) {
            Ok(got) if got.numerator() > 0 => format!(
                "{why}; {rate_hz} fps asked, the driver runs {:.2} fps",
                f64::from(got.denominator()) / f64::from(got.numerator())
            ),
            Ok(_) => why,
            Err(e) => format!("{why}; {rate_hz} fps asked, the driver sets no frame rate ({e})"),
        };
        let stream = capture
            .into_stream()
            .map_err(|e| err(format!("cannot start streaming: {e}")))?;
        // The driver's timestamps need the buffers mapped here; without them the camera still
        // works, its frames stamped on arrival (said once, and in the source's description).
        let (buffers, why) = match BufferQueue::map(&stream) {
            Ok(b) => (Some(b), why),
            Err(e) => {
                eprintln!(
                    "{device_path}: cannot map the stream's buffers for their timestamps ({e}): frames are stamped on arrival"
                );
                (None, format!("{why}; frames stamped on arrival"))
            }
        };
        Ok(V4lSource {
            device_path: device_path.to_string(),
            stream,
            width_px,
            height_px,
            format,
            why,
            buffers,
            exposure,
            last: None,
        })
    }

    /// Why this format (the sentence of [`choose_format`]).
    pub fn format_reason(&self) -> &str {
        &self.why
    }
}

const ALL_CONTROLS: [Control; 5] = [
    Control::AutoExposure,
    Control::ExposureTimeAbsolute,
    Control::Gain,
    Control::AutoWhiteBalance,
    Control::WhiteBalanceTemperature,
];

fn cid(c: Control) -> Cid {
    match c {
        Control::AutoExposure => Cid::EXPOSURE_AUTO,
        Control::ExposureTimeAbsolute => Cid::EXPOSURE_ABSOLUTE,
        Control::Gain => Cid::GAIN,
        Control::AutoWhiteBalance => Cid::AUTO_WHITE_BALANCE,
        Control::WhiteBalanceTemperature => Cid::WHITE_BALANCE_TEMPERATURE,
    }
}

/// The discrete sizes the camera lists in YUYV and MJPEG, each at its fastest rate (a stepwise
/// or continuous list is left to the driver's choice).
fn format_offers(dev: &Device) -> Vec<FormatOffer> {
    let mut out = Vec::new();
    for (code, format) in [
        (FourCC::YUYV, WebcamFormat::Yuyv),
        (FourCC::MJPG, WebcamFormat::Mjpeg),
    ] {
        let Ok(FrameSizes::Discrete(sizes)) = dev.frame_sizes(code) else {
            continue;
        };
        for s in sizes.iter().take(64) {
            let Ok(iv) = dev.frame_intervals(code, s.width(), s.height()) else {
                continue;
            };
            let f = iv.min();
            if f.numerator() == 0 {
                continue;
            }
            out.push(FormatOffer {
                format,
                width_px: s.width(),
                height_px: s.height(),
                max_rate_hz: f64::from(f.denominator()) / f64::from(f.numerator()),
            });
        }
    }
    out
}

impl FrameSource for V4lSource {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let failed = |reason: String| SourceError::Device {
            device: self.device_path.clone(),
            reason: format!("capture failed: {reason}"),
        };
        let mut fds = [PollFd::new(&self.stream, PollFlags::IN)];
        loop {
            match poll(&mut fds, Some(&FRAME_TIMEOUT)) {
                Ok(0) => return Err(failed("no frame within 2 s".into())),
                Ok(_) => break,
                // A signal (a stop and continue, Ctrl-Z then `fg`): poll again.
                Err(Errno::INTR) => continue,
                Err(e) => return Err(failed(std::io::Error::from(e).to_string())),
            }
        }
        let revents = fds[0].revents();
        if !revents.contains(PollFlags::IN) {
            // Not streaming any more, or unplugged: a dequeue could wait for ever.
            return Err(failed(format!("device error ({revents:?})")));
        }
        let (width_px, height_px, format) = (self.width_px, self.height_px, self.format);
        let exposure = self.exposure;
        let decode = |bytes: &[u8]| match format {
            PixelFormat::Mjpeg => mjpeg_to_frame(bytes),
            PixelFormat::Yuyv => yuyv_to_frame(width_px, height_px, bytes),
        };
        let (frame, capture) = match self.buffers.as_mut() {
            Some(b) => b
                .dequeue(&self.stream, |info, bytes| {
                    (decode(bytes), buffer_capture(info, exposure))
                })
                .map_err(|e| failed(e.to_string()))?,
            None => (
                self.stream
                    .dequeue(|buf| Ok(decode(&buf)))
                    .map_err(|e| failed(e.to_string()))?,
                None,
            ),
        };
        self.last = capture;
        frame.map(Some).map_err(|source| SourceError::Frame {
            what: self.device_path.clone(),
            source,
        })
    }

    fn last_capture(&self) -> Option<(u64, CaptureStamp)> {
        self.last
    }

    fn describe(&self) -> String {
        format!(
            "{} {}x{} {:?} ({})",
            self.device_path, self.width_px, self.height_px, self.format, self.why
        )
    }
}
