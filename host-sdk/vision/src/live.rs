//! Live camera pipelines: the per-frame chain from a frame to floor detections (sans-IO,
//! [`FrameProcessor`]), the frame sources a lab file or a camera node's file names
//! ([`SourceSpec`]: a V4L2 webcam, an image sequence, the synthetic ceiling camera rendering
//! the simulated drones' markers), and the capture thread that runs one camera without
//! blocking anyone's cycle ([`spawn_capture`]).
//!
//! Used by the localization server (`adis localize`, local cameras) and the remote camera node
//! (`adis camera`); docs/camera-node.md.

use super::camera::Camera;
use super::depth::{DepthFiles, DepthFrame, DepthRenderer, DepthSource, KinectModel};
use super::detect::{ColorModel, Detector, DetectorConfig, HsvRange};
use super::floor::pixel_to_floor;
use super::frame::{read_image, Frame, FrameSource, SourceError};
use super::replay::{ReplayClock, ReplayTurn};
use super::stamp::{parse_timestamps, CaptureStamp, ReplayPacing, StampMapper, TIMESTAMPS_FILE};
use super::synthetic::{Marker, Renderer, Rig, PINK_ALBEDO};
use adis_common::rng::Rng;
use std::collections::HashMap;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A marker colour as the detector and the renderer see it.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerColour {
    /// Its name.
    pub name: String,
    /// Hue, degrees (`None`: the paper's pink).
    pub hue_deg: Option<f64>,
}

impl MarkerColour {
    /// The colour test of the detector: the hue ± 24°, saturation >= 90, value >= 70 (the
    /// thresholds of the paper's pink, [`HsvRange::pink`]).
    pub fn color_model(&self) -> ColorModel {
        match self.hue_deg {
            None => ColorModel::Hsv(HsvRange::pink()),
            Some(h) => ColorModel::Hsv(HsvRange::around_hue_deg(h, 24.0, 90, 70)),
        }
    }

    /// Reflectance of a rendered marker of this colour, linear RGB: the pink's saturation and
    /// value at this hue.
    pub fn albedo_rgb(&self) -> [f64; 3] {
        let Some(h) = self.hue_deg else {
            return PINK_ALBEDO;
        };
        let (s, v) = (0.67, 0.9);
        let c = v * s;
        let hp = h.rem_euclid(360.0) / 60.0;
        let x = c * (1.0 - (hp % 2.0 - 1.0).abs());
        let (r, g, b) = match hp as u32 {
            0 => (c, x, 0.0),
            1 => (x, c, 0.0),
            2 => (0.0, c, x),
            3 => (0.0, x, c),
            4 => (x, 0.0, c),
            _ => (c, 0.0, x),
        };
        let m = v - c;
        [r + m, g + m, b + m]
    }
}

/// A marker the synthetic ceiling camera draws: carried by a simulated drone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderMarker {
    /// The simulated drone's ground-truth port (docs/protocol/sim.md).
    pub truth: SocketAddr,
    /// Colour class (index into the camera's colours).
    pub colour: u8,
    /// Diameter, m.
    pub diameter_m: f64,
}

/// Where a live camera's frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceSpec {
    /// A V4L2 webcam (paced by the device).
    Device {
        /// Its path, e.g. `/dev/video0`.
        path: String,
    },
    /// An image sequence (a recording), replayed on the shared replay clock
    /// ([`super::replay`]) by its capture times: those of `timestamps`, or frame index x
    /// 1 / `rate_hz`.
    Files {
        /// The images, in order.
        paths: Vec<PathBuf>,
        /// Start again after the last.
        looped: bool,
        /// Frames per second (the period of a recording without `timestamps.txt`).
        rate_hz: f64,
        /// Its `timestamps.txt` (one capture time in seconds per image, [`parse_timestamps`]),
        /// if it has one.
        timestamps: Option<PathBuf>,
    },
    /// The synthetic ceiling camera (the vision module's renderer, with lens distortion,
    /// uneven light and sensor noise) over the simulated drones' markers, at `rate_hz`. It
    /// hangs where its calibration says ([`Camera::floor_pose`]).
    Render {
        /// The markers to draw.
        markers: Vec<RenderMarker>,
        /// Noise seed.
        seed: u64,
        /// Frames per second.
        rate_hz: f64,
    },
    /// The synthetic Kinect v1 ([`DepthRenderer`]: the `Render` camera's RGB plus registered
    /// depth with the Kinect's quantization, noise and holes) over the simulated drones'
    /// markers, at `rate_hz`.
    RenderDepth {
        /// The markers to draw.
        markers: Vec<RenderMarker>,
        /// Noise seed.
        seed: u64,
        /// Frames per second.
        rate_hz: f64,
    },
    /// Recorded RGB-D pairs (`NAME.png` next to `NAME.depth.png`, 16-bit mm), replayed as
    /// `Files` are: by the `timestamps.txt` of `dir` when it has one, else at `rate_hz`.
    DepthFiles {
        /// The directory.
        dir: PathBuf,
        /// Start again after the last.
        looped: bool,
        /// Frames per second.
        rate_hz: f64,
    },
    /// A Kinect v1 through libfreenect (builds with the feature `kinect`), paced by itself.
    Kinect {
        /// Which one on the USB bus (0: the first).
        index: u32,
    },
}

impl SourceSpec {
    /// Whether the source delivers depth along with the colour image.
    pub fn has_depth(&self) -> bool {
        matches!(
            self,
            SourceSpec::RenderDepth { .. }
                | SourceSpec::DepthFiles { .. }
                | SourceSpec::Kinect { .. }
        )
    }

    /// Whether it replays a recording (`files`, `depth-files`): on the shared replay clock,
    /// with backpressure instead of dropped frames.
    pub fn is_replay(&self) -> bool {
        matches!(
            self,
            SourceSpec::Files { .. } | SourceSpec::DepthFiles { .. }
        )
    }

    /// The pace of a source that has none of its own (files, renders), Hz.
    pub fn rate_hz(&self) -> Option<f64> {
        match self {
            SourceSpec::Files { rate_hz, .. }
            | SourceSpec::Render { rate_hz, .. }
            | SourceSpec::RenderDepth { rate_hz, .. }
            | SourceSpec::DepthFiles { rate_hz, .. } => Some(*rate_hz),
            SourceSpec::Device { .. } | SourceSpec::Kinect { .. } => None,
        }
    }
}

/// One live camera: calibration, frame source, marker colours.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveCamera {
    /// Its calibration (`adis calibrate`).
    pub calibration: Camera,
    /// Its frames.
    pub source: SourceSpec,
    /// The marker colours to detect; a detection's colour is an index into this list.
    pub colours: Vec<MarkerColour>,
}

/// A marker found in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorDetection {
    /// Colour class (index into the camera's colours).
    pub colour: u8,
    /// Floor point of the centroid (undistorted, eq. 6), world frame, m.
    pub position_floor_m: [f64; 2],
    /// The centroid, distorted pixels (u, v).
    pub pixel_px: [f64; 2],
}

/// Why a frame could not be processed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ProcessError {
    /// The frame's size is not the calibration's.
    #[error("frame is {got_w}x{got_h} px, the calibration is for {want_w}x{want_h} px")]
    SizeMismatch {
        /// Frame width, px.
        got_w: u32,
        /// Frame height, px.
        got_h: u32,
        /// Calibrated width, px.
        want_w: u32,
        /// Calibrated height, px.
        want_h: u32,
    },
}

/// Frame to floor detections, sans-IO: one [`Detector`] per colour, then
/// [`pixel_to_floor`] with the camera's calibration.
#[derive(Debug, Clone)]
pub struct FrameProcessor {
    calibration: Camera,
    detectors: Vec<Detector>,
    models: Vec<ColorModel>,
}

impl FrameProcessor {
    /// A processor for a calibrated camera and its colours.
    pub fn new(calibration: Camera, colours: &[MarkerColour]) -> FrameProcessor {
        let models: Vec<ColorModel> = colours.iter().map(MarkerColour::color_model).collect();
        let detectors = models
            .iter()
            .map(|&color| {
                // The colour table fills lazily, as frames show colours (detect.rs).
                Detector::new(DetectorConfig {
                    color,
                    ..DetectorConfig::default()
                })
            })
            .collect();
        FrameProcessor {
            calibration,
            detectors,
            models,
        }
    }

    /// Classifies every colour of the detectors' tables now, so that no frame pays for the
    /// first sight of a colour (tens of milliseconds in a release build, seconds in a debug
    /// one); the capture thread of a release build does it before its first frame.
    pub fn warm(&mut self) {
        for d in &mut self.detectors {
            d.warm_all();
        }
    }

    /// The calibration.
    pub fn calibration(&self) -> &Camera {
        &self.calibration
    }

    /// The markers of `frame` on the floor.
    pub fn process(&mut self, frame: &Frame) -> Result<Vec<FloorDetection>, ProcessError> {
        let lens = &self.calibration.lens;
        if frame.width_px() != lens.width_px || frame.height_px() != lens.height_px {
            return Err(ProcessError::SizeMismatch {
                got_w: frame.width_px(),
                got_h: frame.height_px(),
                want_w: lens.width_px,
                want_h: lens.height_px,
            });
        }
        let mut out = Vec::new();
        for (k, det) in self.detectors.iter_mut().enumerate() {
            let colour = u8::try_from(k).unwrap_or(u8::MAX);
            for b in det.detect(frame) {
                if let Ok(p) = pixel_to_floor(&self.calibration, b.u_px, b.v_px) {
                    out.push(FloorDetection {
                        colour,
                        position_floor_m: [p.x_m, p.y_m],
                        pixel_px: [b.u_px, b.v_px],
                    });
                }
            }
        }
        Ok(out)
    }

    /// The segmentation of `frame`: white where a pixel passes any colour's test, black
    /// elsewhere (what the camera node's web view shows).
    pub fn segmentation(&self, frame: &Frame) -> Frame {
        let mut out = frame.clone();
        for px in out.rgb_mut().chunks_exact_mut(3) {
            let (r, g, b) = (px[0], px[1], px[2]);
            let hit = self.models.iter().any(|m| m.contains(r, g, b));
            px.fill(if hit { 255 } else { 0 });
        }
        out
    }
}

/// The simulated drones' true positions, kept fresh by a thread that subscribes to their
/// ground-truth ports (docs/protocol/sim.md) every second.
#[derive(Debug, Clone)]
pub struct TruthFeed {
    positions: Arc<Mutex<HashMap<SocketAddr, TruthSample>>>,
    stop: Arc<AtomicBool>,
}

/// One simulated drone's ground truth: where it was, and when in simulated time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// Position, world frame, m.
    pub position_world_m: [f64; 3],
    /// The simulator's time of the sample (`t_s`), if the datagram has a valid one.
    pub sim_time: Option<Duration>,
}

/// The position of a simulator truth datagram (docs/protocol/sim.md).
pub fn parse_truth(bytes: &[u8]) -> Option<[f64; 3]> {
    parse_truth_sample(bytes).map(|s| s.position_world_m)
}

/// The position and simulated time (`t_s`) of a simulator truth datagram.
pub fn parse_truth_sample(bytes: &[u8]) -> Option<TruthSample> {
    let v: serde_json::Value = serde_json::from_slice(bytes).ok()?;
    let p = v.get("position_world_m")?.as_array()?;
    let get = |i: usize| p.get(i).and_then(serde_json::Value::as_f64);
    let out = [get(0)?, get(1)?, get(2)?];
    if !out.iter().all(|x| x.is_finite()) {
        return None;
    }
    let sim_time = v
        .get("t_s")
        .and_then(serde_json::Value::as_f64)
        .and_then(|t| Duration::try_from_secs_f64(t).ok());
    Some(TruthSample {
        position_world_m: out,
        sim_time,
    })
}

impl TruthFeed {
    /// Starts subscribing to `addrs`.
    pub fn start(addrs: Vec<SocketAddr>) -> std::io::Result<TruthFeed> {
        let sock = UdpSocket::bind("0.0.0.0:0")?;
        sock.set_read_timeout(Some(Duration::from_millis(100)))?;
        let feed = TruthFeed {
            positions: Arc::new(Mutex::new(HashMap::new())),
            stop: Arc::new(AtomicBool::new(false)),
        };
        let (positions, stop) = (feed.positions.clone(), feed.stop.clone());
        std::thread::Builder::new()
            .name("truth-feed".into())
            .spawn(move || {
                let mut last_sub = None::<Instant>;
                let mut buf = [0u8; 2048];
                while !stop.load(Ordering::Relaxed) {
                    if last_sub.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
                        for a in &addrs {
                            let _ = sock.send_to(b"sub", a);
                        }
                        last_sub = Some(Instant::now());
                    }
                    if let Ok((n, from)) = sock.recv_from(&mut buf) {
                        if let Some(p) = parse_truth_sample(buf.get(..n).unwrap_or(&[])) {
                            if let Ok(mut m) = positions.lock() {
                                m.insert(from, p);
                            }
                        }
                    }
                }
            })?;
        Ok(feed)
    }

    /// The newest position of the drone at `addr`, if it has sent one.
    pub fn get(&self, addr: &SocketAddr) -> Option<[f64; 3]> {
        self.sample(addr).map(|s| s.position_world_m)
    }

    /// The newest truth sample of the drone at `addr`, if it has sent one.
    pub fn sample(&self, addr: &SocketAddr) -> Option<TruthSample> {
        self.positions.lock().ok()?.get(addr).copied()
    }
}

impl Drop for TruthFeed {
    fn drop(&mut self) {
        // The last handle stops the thread.
        if Arc::strong_count(&self.stop) <= 2 {
            self.stop.store(true, Ordering::Relaxed);
        }
    }
}

/// The synthetic ceiling camera over simulated drones.
#[derive(Debug)]
pub struct RenderSource {
    renderer: Renderer,
    /// The synthetic Kinect of the same camera, for a `RenderDepth` source.
    depth: Option<DepthRenderer>,
    last_depth: Option<DepthFrame>,
    truth: TruthFeed,
    markers: Vec<RenderMarker>,
    albedo: Vec<[f64; 3]>,
    rng: Rng,
    /// The markers of the last frame (ground truth), world frame, m.
    pub last_truth: Vec<Marker>,
    frames: u64,
    last: Option<(u64, CaptureStamp)>,
}

impl RenderSource {
    /// A renderer hanging where `calibration` says, drawing `markers` in `colours`.
    pub fn new(
        calibration: &Camera,
        markers: Vec<RenderMarker>,
        colours: &[MarkerColour],
        truth: TruthFeed,
        seed: u64,
    ) -> Result<RenderSource, SourceError> {
        let pose = calibration
            .floor_pose()
            .ok_or_else(|| SourceError::Device {
                device: "render".into(),
                reason: "the calibration's homography gives no camera pose above the floor".into(),
            })?;
        let rig = Rig {
            lens: calibration.lens,
            position_world_m: pose.position_world_m,
            world_to_camera: pose.world_to_camera,
        };
        Ok(RenderSource {
            renderer: Renderer::lab(rig),
            depth: None,
            last_depth: None,
            truth,
            markers,
            albedo: colours.iter().map(MarkerColour::albedo_rgb).collect(),
            rng: Rng::new(seed),
            last_truth: Vec::new(),
            frames: 0,
            last: None,
        })
    }
}

impl RenderSource {
    /// Renders the registered depth of a Kinect v1 too ([`FrameSource::take_depth`]).
    pub fn with_depth(mut self) -> RenderSource {
        self.depth = Some(DepthRenderer::new(self.renderer, KinectModel::default()));
        self
    }
}

impl FrameSource for RenderSource {
    fn take_depth(&mut self) -> Option<DepthFrame> {
        self.last_depth.take()
    }

    fn last_capture(&self) -> Option<(u64, CaptureStamp)> {
        self.last
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        // The frame's capture time is the simulated time of the newest truth it draws (no
        // truth yet: no capture time, the arrival stands for it).
        let mut newest: Option<Duration> = None;
        self.last_truth = self
            .markers
            .iter()
            .enumerate()
            .filter_map(|(k, m)| {
                let sample = self.truth.sample(&m.truth)?;
                if let Some(t) = sample.sim_time {
                    newest = Some(newest.map_or(t, |n| n.max(t)));
                }
                let p = sample.position_world_m;
                Some(Marker {
                    id: k as u32,
                    x_m: p[0],
                    y_m: p[1],
                    height_m: p[2].max(0.0),
                    diameter_m: m.diameter_m,
                    albedo_rgb: self
                        .albedo
                        .get(usize::from(m.colour))
                        .copied()
                        .unwrap_or(PINK_ALBEDO),
                })
            })
            .collect();
        self.last = Some((
            self.frames,
            newest.map_or(CaptureStamp::Arrival, CaptureStamp::Simulated),
        ));
        self.frames += 1;
        let err = |source| SourceError::Frame {
            what: "render".into(),
            source,
        };
        if let Some(d) = &self.depth {
            let f = d
                .render(&self.last_truth, &[], &mut self.rng)
                .map_err(err)?;
            self.last_depth = Some(f.depth);
            return Ok(Some(f.rgb));
        }
        self.renderer
            .render(&self.last_truth, &mut self.rng)
            .map(Some)
            .map_err(err)
    }

    fn describe(&self) -> String {
        let l = &self.renderer.rig.lens;
        let p = self.renderer.rig.position_world_m;
        format!(
            "synthetic {} {}x{} at ({:.2}, {:.2}, {:.2}) m over {} simulated markers",
            if self.depth.is_some() {
                "Kinect v1 (RGB-D)"
            } else {
                "ceiling camera"
            },
            l.width_px,
            l.height_px,
            p.x,
            p.y,
            p.z,
            self.markers.len()
        )
    }
}

/// The capture times of a recording of n frames, looped or not: frame k (from 0; a loop's
/// pass p adds p x n) was captured at `times[k % n] + (k / n) x span`, where the span is the
/// recording's length plus one period (so a looped recording's times go on increasing).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingTimes {
    times: Vec<Duration>,
    span: Duration,
    looped: bool,
}

impl RecordingTimes {
    /// The times of one pass (non-decreasing), the period after the last frame, and whether
    /// it loops.
    pub fn new(times: Vec<Duration>, period: Duration, looped: bool) -> RecordingTimes {
        let span = match (times.first(), times.last()) {
            (Some(a), Some(b)) => b.saturating_sub(*a) + period,
            _ => period,
        };
        RecordingTimes {
            times,
            span,
            looped,
        }
    }

    /// Frames in one pass.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// Whether it has none.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// The capture time of frame `k` (`None` past the end of a recording that does not loop).
    pub fn time(&self, k: u64) -> Option<Duration> {
        let n = self.times.len() as u64;
        if n == 0 || (!self.looped && k >= n) {
            return None;
        }
        let pass = u32::try_from(k / n).ok()?;
        let t = *self.times.get(usize::try_from(k % n).ok()?)?;
        t.checked_add(self.span.checked_mul(pass)?)
    }
}

/// The period of a source at `rate_hz` (at least 0.01 Hz).
fn period_of(rate_hz: f64) -> Duration {
    Duration::from_secs_f64(1.0 / rate_hz.max(0.01))
}

/// The capture times of a `files` or `depth-files` recording: its `timestamps.txt`, or frame
/// index x period.
fn load_times(
    timestamps: Option<&std::path::Path>,
    images: usize,
    rate_hz: f64,
    looped: bool,
) -> Result<RecordingTimes, SourceError> {
    let period = period_of(rate_hz);
    let times = match timestamps {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|source| SourceError::Io {
                path: path.to_path_buf(),
                source,
            })?;
            parse_timestamps(&text, images).map_err(|source| SourceError::Timestamps {
                path: path.to_path_buf(),
                source,
            })?
        }
        None => super::stamp::periodic_times(images, period),
    };
    // A looped recording's next pass starts one period after its last frame: the period of
    // its timestamps (their mean spacing) when it has them.
    let period = match (times.first(), times.last()) {
        (Some(a), Some(b)) if times.len() > 1 && b > a => {
            (*b - *a) / u32::try_from(times.len() - 1).unwrap_or(u32::MAX)
        }
        _ => period,
    };
    Ok(RecordingTimes::new(times, period, looped))
}

/// An image sequence replayed by its capture times, looping or not.
#[derive(Debug)]
struct FileLoop {
    paths: Vec<PathBuf>,
    times: RecordingTimes,
    next: u64,
    last: Option<(u64, CaptureStamp)>,
}

impl FrameSource for FileLoop {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let k = self.next;
        let Some(t) = self.times.time(k) else {
            return Ok(None);
        };
        let n = self.paths.len().max(1) as u64;
        let Some(path) = usize::try_from(k % n).ok().and_then(|i| self.paths.get(i)) else {
            return Ok(None);
        };
        self.next += 1;
        self.last = Some((k, CaptureStamp::Recording(t)));
        read_image(path).map(Some)
    }
    fn next_name(&self) -> Option<String> {
        let n = self.paths.len().max(1) as u64;
        self.times.time(self.next)?;
        let i = usize::try_from(self.next % n).ok()?;
        self.paths.get(i).map(|p| p.display().to_string())
    }
    fn last_capture(&self) -> Option<(u64, CaptureStamp)> {
        self.last
    }
    fn is_recording(&self) -> bool {
        true
    }
    fn next_recording_time(&self) -> Option<Duration> {
        self.times.time(self.next)
    }
    fn describe(&self) -> String {
        let first = self.times.time(0).unwrap_or_default();
        let last = self
            .times
            .time(self.times.len().saturating_sub(1) as u64)
            .unwrap_or_default();
        format!(
            "{} image files, {:.3} s to {:.3} s of recording{}",
            self.paths.len(),
            first.as_secs_f64(),
            last.as_secs_f64(),
            if self.times.looped { ", looped" } else { "" }
        )
    }
}

/// An RGB-D source as a frame source: the colour image is the frame, the depth waits for
/// [`FrameSource::take_depth`]. Recorded pairs replay by their capture times and can loop.
struct RgbdFrames {
    inner: Box<dyn DepthSource + Send>,
    /// Recorded pairs: the directory (to start again) and the capture times.
    recording: Option<(PathBuf, RecordingTimes)>,
    depth: Option<DepthFrame>,
    next: u64,
    last: Option<(u64, CaptureStamp)>,
}

impl std::fmt::Debug for RgbdFrames {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RgbdFrames").finish_non_exhaustive()
    }
}

impl FrameSource for RgbdFrames {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let k = self.next;
        let stamp = match &self.recording {
            Some((dir, times)) => {
                let Some(t) = times.time(k) else {
                    return Ok(None);
                };
                if k > 0 && k % (times.len().max(1) as u64) == 0 {
                    self.inner = Box::new(DepthFiles::sequence(dir)?);
                }
                CaptureStamp::Recording(t)
            }
            None => CaptureStamp::Arrival,
        };
        let f = self.inner.next_rgbd()?;
        if f.is_some() {
            self.next += 1;
            self.last = Some((k, stamp));
        }
        Ok(f.map(|f| {
            self.depth = Some(f.depth);
            f.rgb
        }))
    }
    fn describe(&self) -> String {
        format!(
            "{}{}",
            self.inner.describe(),
            if self.recording.as_ref().is_some_and(|r| r.1.looped) {
                ", looped"
            } else {
                ""
            }
        )
    }
    fn take_depth(&mut self) -> Option<DepthFrame> {
        self.depth.take()
    }
    fn last_capture(&self) -> Option<(u64, CaptureStamp)> {
        self.last
    }
    fn is_recording(&self) -> bool {
        self.recording.is_some()
    }
    fn next_recording_time(&self) -> Option<Duration> {
        self.recording.as_ref()?.1.time(self.next)
    }
}

#[cfg(feature = "kinect")]
fn open_kinect(index: u32) -> Result<Box<dyn FrameSource>, SourceError> {
    Ok(Box::new(RgbdFrames {
        inner: Box::new(super::kinect::Kinect::open(index)?),
        recording: None,
        depth: None,
        next: 0,
        last: None,
    }))
}

#[cfg(not(feature = "kinect"))]
fn open_kinect(index: u32) -> Result<Box<dyn FrameSource>, SourceError> {
    Err(SourceError::Device {
        device: format!("kinect {index}"),
        reason: "this build has no Kinect support (feature \"kinect\", needs libfreenect)".into(),
    })
}

/// Checks what [`open_source`] would refuse of `cam` without opening a device or a socket
/// (`adis localize --check`, `adis camera --check`): a source kind this build lacks (`device`
/// without the `v4l` feature, `kinect` without `kinect`), a recording without frames or with a
/// bad `timestamps.txt`, a device path that is not a character device, a render whose
/// calibration gives no pose. Returns the warnings: a `device` that does not exist on this
/// computer is one (it may be plugged in later, or the file checked on another computer; the
/// run then fails to open it).
pub fn check_source(cam: &LiveCamera) -> Result<Vec<String>, SourceError> {
    let mut warnings = Vec::new();
    match &cam.source {
        SourceSpec::Device { path } => {
            check_device(path)?;
            match std::fs::metadata(path) {
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => warnings.push(format!(
                    "{path} does not exist on this computer: the run cannot open it unless it is plugged in"
                )),
                Err(e) => {
                    return Err(SourceError::Device {
                        device: path.clone(),
                        reason: e.to_string(),
                    })
                }
                Ok(m) => {
                    use std::os::unix::fs::FileTypeExt;
                    if !m.file_type().is_char_device() {
                        return Err(SourceError::Device {
                            device: path.clone(),
                            reason: "not a character device (a V4L2 camera is /dev/videoN)".into(),
                        });
                    }
                }
            }
        }
        SourceSpec::Files { paths, .. } => {
            if paths.is_empty() {
                return Err(SourceError::Device {
                    device: "files".into(),
                    reason: "no image files".into(),
                });
            }
            if let Some(p) = paths.iter().find(|p| !p.is_file()) {
                return Err(SourceError::Device {
                    device: p.display().to_string(),
                    reason: "no such image file".into(),
                });
            }
            recording_times(&cam.source)?;
        }
        SourceSpec::DepthFiles { dir, .. } => {
            if DepthFiles::sequence(dir)?.is_empty() {
                return Err(SourceError::Device {
                    device: dir.display().to_string(),
                    reason: "no RGB-D pairs (NAME.png next to NAME.depth.png)".into(),
                });
            }
            recording_times(&cam.source)?;
        }
        SourceSpec::Render { .. } | SourceSpec::RenderDepth { .. } => {
            if cam.calibration.floor_pose().is_none() {
                return Err(SourceError::Device {
                    device: "render".into(),
                    reason: "the calibration's homography gives no camera pose above the floor"
                        .into(),
                });
            }
        }
        SourceSpec::Kinect { index } => check_kinect(*index)?,
    }
    Ok(warnings)
}

#[cfg(feature = "kinect")]
fn check_kinect(_index: u32) -> Result<(), SourceError> {
    Ok(())
}

#[cfg(not(feature = "kinect"))]
fn check_kinect(index: u32) -> Result<(), SourceError> {
    open_kinect(index).map(|_| ())
}

#[cfg(feature = "v4l")]
fn check_device(_path: &str) -> Result<(), SourceError> {
    Ok(())
}

#[cfg(not(feature = "v4l"))]
fn check_device(path: &str) -> Result<(), SourceError> {
    Err(SourceError::Device {
        device: path.to_string(),
        reason: NO_V4L.into(),
    })
}

/// Why a build without the `v4l` feature opens no device.
#[cfg(not(feature = "v4l"))]
const NO_V4L: &str = "this build has no V4L2 support (feature \"v4l\")";

/// Opens a camera's frame source (blocking: a device takes a moment).
pub fn open_source(cam: &LiveCamera) -> Result<Box<dyn FrameSource>, SourceError> {
    match &cam.source {
        SourceSpec::Device { path } => open_device(path, &cam.calibration),
        SourceSpec::Files {
            paths,
            looped,
            rate_hz,
            timestamps,
        } => {
            if paths.is_empty() {
                return Err(SourceError::Device {
                    device: "files".into(),
                    reason: "no image files".into(),
                });
            }
            let times = load_times(timestamps.as_deref(), paths.len(), *rate_hz, *looped)?;
            Ok(Box::new(FileLoop {
                paths: paths.clone(),
                times,
                next: 0,
                last: None,
            }))
        }
        SourceSpec::Render { markers, seed, .. }
        | SourceSpec::RenderDepth { markers, seed, .. } => {
            let mut addrs: Vec<SocketAddr> = markers.iter().map(|m| m.truth).collect();
            addrs.sort();
            addrs.dedup();
            let truth = TruthFeed::start(addrs).map_err(|e| SourceError::Device {
                device: "render".into(),
                reason: format!("cannot open the ground-truth socket: {e}"),
            })?;
            let r = RenderSource::new(
                &cam.calibration,
                markers.clone(),
                &cam.colours,
                truth,
                *seed,
            )?;
            Ok(if cam.source.has_depth() {
                Box::new(r.with_depth())
            } else {
                Box::new(r)
            })
        }
        SourceSpec::DepthFiles {
            dir,
            looped,
            rate_hz,
        } => {
            let files = DepthFiles::sequence(dir)?;
            if files.is_empty() {
                return Err(SourceError::Device {
                    device: dir.display().to_string(),
                    reason: "no RGB-D pairs (NAME.png next to NAME.depth.png)".into(),
                });
            }
            let ts = dir.join(TIMESTAMPS_FILE);
            let times = load_times(
                ts.is_file().then_some(ts.as_path()),
                files.len(),
                *rate_hz,
                *looped,
            )?;
            Ok(Box::new(RgbdFrames {
                inner: Box::new(files),
                recording: Some((dir.clone(), times)),
                depth: None,
                next: 0,
                last: None,
            }))
        }
        SourceSpec::Kinect { index } => open_kinect(*index),
    }
}

#[cfg(feature = "v4l")]
fn open_device(path: &str, calibration: &Camera) -> Result<Box<dyn FrameSource>, SourceError> {
    let capture = calibration.capture.unwrap_or_default();
    let rate_hz = capture.rate().map_err(|e| SourceError::Device {
        device: path.to_string(),
        reason: format!("camera file: {e}"),
    })?;
    let src = super::v4l::V4lSource::open_with(
        path,
        calibration.lens.width_px,
        calibration.lens.height_px,
        rate_hz,
        &capture,
    )?;
    Ok(Box::new(src))
}

#[cfg(not(feature = "v4l"))]
fn open_device(path: &str, _calibration: &Camera) -> Result<Box<dyn FrameSource>, SourceError> {
    Err(SourceError::Device {
        device: path.to_string(),
        reason: NO_V4L.into(),
    })
}

/// One processed frame of a live camera.
#[derive(Debug, Clone)]
pub struct CapturedFrame {
    /// Which camera (the caller's index).
    pub camera: usize,
    /// Frames this capture thread delivered before this one (from 0).
    pub frame_seq: u64,
    /// The source's own number of the frame: file index in file-name order (plus the
    /// recording's length per completed loop), the render's frame count; sources that number
    /// nothing (a Kinect, a V4L2 driver without monotonic stamps): `frame_seq` plus the failed
    /// frames; a V4L2 webcam: the driver's sequence number.
    pub frame_index: u64,
    /// When the camera took the frame, in its source's clock domain
    /// ([`CaptureStamp`]: map it onto an `Instant` with [`CapturedFrame::capture_instant`]).
    pub stamp: CaptureStamp,
    /// When the frame arrived from its source (before detection): the arrival. For a replayed
    /// recording, when the shared replay clock released it (its detection was done before).
    pub captured: Instant,
    /// Detection time (detect and pixel to floor), µs.
    pub detect_us: u32,
    /// What was found.
    pub detections: Vec<FloorDetection>,
    /// The frame itself, if asked for.
    pub frame: Option<Arc<Frame>>,
    /// Its registered depth, if asked for and the source has it.
    pub depth: Option<Arc<DepthFrame>>,
}

impl CapturedFrame {
    /// The capture time on the caller's `Instant` clock ([`StampMapper`]).
    pub fn capture_instant(&self, mapper: &mut StampMapper) -> Instant {
        mapper.capture_instant(self.stamp, self.captured)
    }
}

/// What a capture thread reports.
#[derive(Debug, Clone)]
pub enum CaptureEvent {
    /// A processed frame.
    Frame(CapturedFrame),
    /// A frame failed (the thread carries on).
    Failed {
        /// Which camera.
        camera: usize,
        /// Why.
        error: String,
    },
    /// A finite source ended.
    Ended {
        /// Which camera.
        camera: usize,
    },
}

/// How a capture thread runs ([`spawn_capture_with`]).
#[derive(Debug, Default)]
pub struct CaptureOptions {
    /// Hand each frame (and its depth) on with its detections.
    pub keep_frames: bool,
    /// The replayed recording's place on the shared replay clock (`files`, `depth-files`);
    /// `None`: a clock of its own at real speed (a lone camera).
    pub replay: Option<ReplayTurn>,
}

/// Starts a thread that captures and processes `cam`'s frames and hands them to `out` (until
/// `out` returns false or `stop` is set); recordings on a replay clock of their own at real
/// speed, renders at their rate, devices by themselves ([`spawn_capture_with`]).
pub fn spawn_capture(
    camera: usize,
    cam: LiveCamera,
    keep_frames: bool,
    stop: Arc<AtomicBool>,
    out: impl Fn(CaptureEvent) -> bool + Send + 'static,
) -> Result<String, SourceError> {
    spawn_capture_with(
        camera,
        cam,
        CaptureOptions {
            keep_frames,
            replay: None,
        },
        stop,
        out,
    )
}

/// The shared replay clock of the replayed cameras among `cams` (`files`, `depth-files`),
/// with each one's turn by position in `cams` (`None` for the other sources).
pub fn replay_turns(
    cams: &[&LiveCamera],
    pacing: ReplayPacing,
) -> (Arc<ReplayClock>, Vec<Option<ReplayTurn>>) {
    let n = cams.iter().filter(|c| c.source.is_replay()).count();
    let clock = ReplayClock::new(n, pacing);
    let mut k = 0;
    let turns = cams
        .iter()
        .map(|c| {
            c.source.is_replay().then(|| {
                k += 1;
                clock.participant(k - 1)
            })
        })
        .collect();
    (clock, turns)
}

/// Starts a thread that captures and processes `cam`'s frames and hands them to `out` (until
/// `out` returns false or `stop` is set). Returns once the source is open, with its
/// description, or the reason it cannot be opened.
///
/// Renders are paced at their rate and devices by themselves: each frame goes to `out` as
/// soon as it is detected. A recording (`files`, `depth-files`) prepares its next frame (read,
/// detect), waits for its turn on the shared replay clock (`options.replay`), and only then
/// hands it on: give such a camera an `out` that waits for room (backpressure) and every
/// camera of the clock gets its frames to the consumer in capture-time order.
pub fn spawn_capture_with(
    camera: usize,
    cam: LiveCamera,
    options: CaptureOptions,
    stop: Arc<AtomicBool>,
    out: impl Fn(CaptureEvent) -> bool + Send + 'static,
) -> Result<String, SourceError> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<Result<String, SourceError>>(1);
    let CaptureOptions {
        keep_frames,
        replay,
    } = options;
    let spawned = std::thread::Builder::new()
        .name(format!("camera-{camera}"))
        .spawn(move || {
            let mut src = match open_source(&cam) {
                Ok(s) => {
                    let _ = tx.send(Ok(s.describe()));
                    s
                }
                Err(e) => {
                    let _ = tx.send(Err(e));
                    return;
                }
            };
            // A recording waits for its turn on the shared replay clock (its own at real
            // speed when it was given none); other sources pace themselves.
            let replay = src.is_recording().then(|| {
                replay
                    .unwrap_or_else(|| ReplayClock::new(1, ReplayPacing::Speed(1.0)).participant(0))
            });
            if let Some(r) = &replay {
                r.announce(src.next_recording_time());
            }
            let period = cam
                .source
                .rate_hz()
                .filter(|_| replay.is_none())
                .map(period_of);
            let mut proc = FrameProcessor::new(cam.calibration.clone(), &cam.colours);
            // Debug builds (the tests) take seconds to classify every colour: there the
            // tables fill as frames show colours, and only the first frames are slower.
            if !cfg!(debug_assertions) {
                proc.warm();
            }
            let mut next = Instant::now();
            let mut seq = 0u64;
            let mut attempts = 0u64;
            while !stop.load(Ordering::Relaxed) {
                if let Some(p) = period {
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    }
                    next += p;
                    if next + p < Instant::now() {
                        // Fell behind (a slow render): do not try to catch up.
                        next = Instant::now() + p;
                    }
                }
                let result = src.next_frame();
                let arrived = Instant::now();
                attempts += 1;
                let mut event = match result {
                    Ok(Some(frame)) => {
                        let (frame_index, stamp) = src
                            .last_capture()
                            .unwrap_or((attempts - 1, CaptureStamp::Arrival));
                        let depth = src.take_depth().filter(|_| keep_frames).map(Arc::new);
                        match proc.process(&frame) {
                            Ok(detections) => {
                                let detect_us = arrived.elapsed().as_micros() as u32;
                                CaptureEvent::Frame(CapturedFrame {
                                    camera,
                                    frame_seq: seq,
                                    frame_index,
                                    stamp,
                                    captured: arrived,
                                    detect_us,
                                    detections,
                                    frame: keep_frames.then(|| Arc::new(frame)),
                                    depth,
                                })
                            }
                            Err(e) => CaptureEvent::Failed {
                                camera,
                                error: e.to_string(),
                            },
                        }
                    }
                    Ok(None) => {
                        if let Some(r) = &replay {
                            r.announce(None);
                        }
                        let _ = out(CaptureEvent::Ended { camera });
                        return;
                    }
                    Err(e) => {
                        let error = format!(
                            "{e}: {}",
                            std::error::Error::source(&e).map_or(String::new(), |s| s.to_string())
                        );
                        if period.is_none() && replay.is_none() {
                            // A device error: do not spin.
                            std::thread::sleep(Duration::from_millis(200));
                        }
                        CaptureEvent::Failed { camera, error }
                    }
                };
                if let Some(r) = &replay {
                    // Prepared: wait for the frame's time and for every earlier frame of the
                    // other cameras; it arrives when it is released.
                    if !r.wait_turn(&stop) {
                        return;
                    }
                    if let CaptureEvent::Frame(f) = &mut event {
                        f.captured = Instant::now();
                    }
                }
                if matches!(event, CaptureEvent::Frame(_)) {
                    seq += 1;
                }
                let delivered = out(event);
                if let Some(r) = &replay {
                    r.delivered(src.next_recording_time());
                }
                if !delivered {
                    return;
                }
            }
        });
    if let Err(e) = spawned {
        return Err(SourceError::Device {
            device: format!("camera {camera}"),
            reason: format!("cannot start its thread: {e}"),
        });
    }
    rx.recv().unwrap_or_else(|_| {
        Err(SourceError::Device {
            device: format!("camera {camera}"),
            reason: "its capture thread ended before opening".into(),
        })
    })
}

/// The capture times a recording source will replay (`files`, `depth-files`): checks its
/// `timestamps.txt` as opening it does (for `--check`); `None` for other sources.
pub fn recording_times(spec: &SourceSpec) -> Result<Option<RecordingTimes>, SourceError> {
    match spec {
        SourceSpec::Files {
            paths,
            looped,
            rate_hz,
            timestamps,
        } => load_times(timestamps.as_deref(), paths.len(), *rate_hz, *looped).map(Some),
        SourceSpec::DepthFiles {
            dir,
            looped,
            rate_hz,
        } => {
            let n = DepthFiles::sequence(dir)?.len();
            let ts = dir.join(TIMESTAMPS_FILE);
            load_times(ts.is_file().then_some(ts.as_path()), n, *rate_hz, *looped).map(Some)
        }
        _ => Ok(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::webcam_lens;

    #[test]
    fn truth_parse() {
        assert_eq!(
            parse_truth(br#"{"t_s":1,"position_world_m":[1.0,2.0,0.5]}"#),
            Some([1.0, 2.0, 0.5])
        );
        assert_eq!(parse_truth(b"{}"), None);
        assert_eq!(parse_truth(b"\xff"), None);
    }

    #[test]
    fn truth_samples_carry_the_simulated_time() {
        let s = parse_truth_sample(br#"{"t_s":2.54,"position_world_m":[1.0,2.0,0.5]}"#).unwrap();
        assert_eq!(s.position_world_m, [1.0, 2.0, 0.5]);
        assert_eq!(s.sim_time, Some(Duration::from_secs_f64(2.54)));
        // No time, or one that is none: the position still counts, without a time.
        for bad in [
            br#"{"position_world_m":[1.0,2.0,0.5]}"#.as_slice(),
            br#"{"t_s":-1,"position_world_m":[1.0,2.0,0.5]}"#,
            br#"{"t_s":"x","position_world_m":[1.0,2.0,0.5]}"#,
        ] {
            assert_eq!(parse_truth_sample(bad).unwrap().sim_time, None);
        }
    }

    #[test]
    fn a_render_is_stamped_with_the_newest_truth_it_drew() {
        let rig = Rig::ceiling(webcam_lens(), [0.0, 0.0, 3.0], 0.0, 0.0, 0.0);
        let cal = Camera::new(rig.lens, rig.floor_homography(), None).unwrap();
        let a: SocketAddr = "127.0.72.1:5560".parse().unwrap();
        let b: SocketAddr = "127.0.72.2:5560".parse().unwrap();
        let feed = TruthFeed {
            positions: Arc::new(Mutex::new(HashMap::new())),
            stop: Arc::new(AtomicBool::new(true)),
        };
        let colours = [MarkerColour {
            name: "pink".into(),
            hue_deg: None,
        }];
        let m = |truth| RenderMarker {
            truth,
            colour: 0,
            diameter_m: 0.1,
        };
        let mut r = RenderSource::new(&cal, vec![m(a), m(b)], &colours, feed.clone(), 1).unwrap();
        // No truth yet: no capture time.
        r.next_frame().unwrap();
        assert_eq!(r.last_capture(), Some((0, CaptureStamp::Arrival)));
        let put = |addr, t_s: f64| {
            feed.positions.lock().unwrap().insert(
                addr,
                TruthSample {
                    position_world_m: [0.0, 0.0, 0.0],
                    sim_time: Some(Duration::from_secs_f64(t_s)),
                },
            );
        };
        put(a, 4.20);
        put(b, 4.21);
        r.next_frame().unwrap();
        assert_eq!(
            r.last_capture(),
            Some((1, CaptureStamp::Simulated(Duration::from_secs_f64(4.21))))
        );
    }

    #[test]
    fn a_looped_recording_goes_on_in_time() {
        let t = RecordingTimes::new(
            vec![
                Duration::from_millis(10),
                Duration::from_millis(40),
                Duration::from_millis(70),
            ],
            Duration::from_millis(30),
            true,
        );
        // The second pass starts one period after the last frame.
        let got: Vec<Option<Duration>> = (0..7).map(|k| t.time(k)).collect();
        let ms = |v: u64| Some(Duration::from_millis(v));
        assert_eq!(
            got,
            vec![ms(10), ms(40), ms(70), ms(100), ms(130), ms(160), ms(190)]
        );
        let once = RecordingTimes::new(vec![Duration::ZERO], Duration::from_millis(30), false);
        assert_eq!((once.time(0), once.time(1)), (Some(Duration::ZERO), None));
    }

    #[test]
    fn recorded_depth_pairs_replay_by_their_timestamps() {
        let d = std::env::temp_dir().join(format!("adis-depth-stamps-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for k in 0..3 {
            let rgb = Frame::filled(8, 6, [k * 40, 0, 0]).unwrap();
            let depth = DepthFrame::from_mm(8, 6, vec![1000 + u16::from(k); 48]).unwrap();
            std::fs::write(d.join(format!("p{k}.png")), rgb.to_png().unwrap()).unwrap();
            std::fs::write(d.join(format!("p{k}.depth.png")), depth.to_png16().unwrap()).unwrap();
        }
        std::fs::write(d.join(TIMESTAMPS_FILE), "0.5\n0.55\n0.61\n").unwrap();
        let rig = Rig::ceiling(webcam_lens(), [0.0, 0.0, 3.0], 0.0, 0.0, 0.0);
        let cam = LiveCamera {
            calibration: Camera::new(rig.lens, rig.floor_homography(), None).unwrap(),
            source: SourceSpec::DepthFiles {
                dir: d.clone(),
                looped: true,
                rate_hz: 30.0,
            },
            colours: Vec::new(),
        };
        let mut src = open_source(&cam).unwrap();
        assert!(src.is_recording());
        let mut stamps = Vec::new();
        for _ in 0..4 {
            src.next_frame().unwrap().unwrap();
            assert!(src.take_depth().is_some());
            stamps.push(src.last_capture().unwrap());
        }
        let r = |ms: u64| CaptureStamp::Recording(Duration::from_millis(ms));
        // The loop's next pass: one mean spacing (55 ms) after the last frame.
        assert_eq!(
            stamps,
            vec![(0, r(500)), (1, r(550)), (2, r(610)), (3, r(665))]
        );
        std::fs::write(d.join(TIMESTAMPS_FILE), "0.5\n").unwrap();
        assert!(matches!(
            open_source(&cam),
            Err(SourceError::Timestamps { .. })
        ));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn hue_albedo_keeps_the_hue() {
        for h in [0.0, 45.0, 120.0, 200.0, 300.0, 359.0] {
            let c = MarkerColour {
                name: "x".into(),
                hue_deg: Some(h),
            };
            let a = c.albedo_rgb();
            let rgb = a.map(|v| (v * 235.0) as u8);
            assert!(
                c.color_model().contains(rgb[0], rgb[1], rgb[2]),
                "{h}: {a:?}"
            );
        }
    }

    #[test]
    fn rendered_markers_are_found_where_they_are() {
        let rig = Rig::ceiling(webcam_lens(), [0.5, -0.3, 3.0], 0.2, 0.0, 0.0);
        let cal = Camera::new(rig.lens, rig.floor_homography(), None).unwrap();
        let colours = [
            MarkerColour {
                name: "pink".into(),
                hue_deg: None,
            },
            MarkerColour {
                name: "green".into(),
                hue_deg: Some(120.0),
            },
        ];
        let truth = [(0.0, 0.0, 0u8), (1.0, 0.5, 1), (-0.6, -0.9, 0)];
        let markers: Vec<Marker> = truth
            .iter()
            .enumerate()
            .map(|(k, &(x, y, c))| Marker {
                id: k as u32,
                x_m: x,
                y_m: y,
                height_m: 0.0,
                diameter_m: 0.1,
                albedo_rgb: colours[usize::from(c)].albedo_rgb(),
            })
            .collect();
        let frame = Renderer::lab(rig)
            .render(&markers, &mut Rng::new(3))
            .unwrap();
        let mut p = FrameProcessor::new(cal, &colours);
        let dets = p.process(&frame).unwrap();
        assert_eq!(dets.len(), 3, "{dets:?}");
        for &(x, y, c) in &truth {
            let d = dets
                .iter()
                .find(|d| (d.position_floor_m[0] - x).hypot(d.position_floor_m[1] - y) < 0.01)
                .unwrap_or_else(|| panic!("({x}, {y}) not found in {dets:?}"));
            assert_eq!(d.colour, c);
        }
        let seg = p.segmentation(&frame);
        let white = seg.rgb().iter().filter(|&&v| v == 255).count() / 3;
        assert!(white > 100 && white < 5000, "{white} white pixels");
        let small = Frame::filled(320, 240, [0, 0, 0]).unwrap();
        assert!(matches!(
            p.process(&small),
            Err(ProcessError::SizeMismatch { got_w: 320, .. })
        ));
    }
}
