//! The lab file of the localization server (`adis localize --config LAB.toml`): the cameras,
//! the marker colours and markers, the drones and where their fixes go. Parsing is strict
//! (unknown keys are errors) and every value is checked, with an error that names the place.
//!
//! ```toml
//! [server]
//! key_file = "lab.key"          # the lab key (64 hex digits), relative to this file
//! rate_hz = 30                  # output rate (fixes), and synthetic cameras' frame rate
//! subscribers = ["127.0.0.1:5575"]  # get every marker's fixes (controllers, dashboard)
//! telemetry_listen = "0.0.0.0:5578" # optional: the drones' telemetry (their altitudes)
//!
//! [replay]                      # optional: how `files` cameras replay, all on one clock
//! speed = 1.0                   # times real time; or as_fast_as_possible = true
//!
//! [flight_volume]               # optional: the box set-points must lie in, world m (as the
//! x_min_m = -2.0                # drones' own [flight_volume]); the host refuses others
//! x_max_m = 4.0                 # early. Without it: the box around the cameras' footprints,
//! y_min_m = -1.5                # up to 0.5 m below the lowest camera (docs/security.md)
//! y_max_m = 1.5
//! z_min_m = 0.0
//! z_max_m = 2.0
//!
//! [[colour]]
//! name = "pink"
//! marker_height_m = 0.0         # markers of this colour are this high (0: drones, unknown)
//!
//! [[camera]]
//! id = 1
//! source = "synthetic"          # detection-level simulation; or "device", "files", "render",
//!                               # "remote" (docs/localization.md, docs/camera-node.md)
//! floor_point_m = [0.0, 0.0]    # the floor point under the camera
//! height_m = 3.0
//! yaw_deg = 0.0
//! focal_px = 500.0
//! size_px = [640, 480]
//! pixel_noise_px = 0.3
//! rate_hz = 30                  # optional: its frame rate (default [server] rate_hz); a
//!                               # `files` camera without timestamps.txt plays at it
//!
//! [[marker]]
//! id = 1
//! colour = "pink"
//! start_m = [0.0, 0.0]          # optional: where it appears first (tells markers apart)
//! truth = "127.0.0.1:5560"      # synthetic cameras: the simulated drone that carries it
//!
//! [[drone]]
//! id = 1
//! fixes_to = "127.0.1.1:5570"   # its firmware's fix port (or a host controller's)
//! markers = [1]
//! marker_height_m = 0.0         # optional: its markers above its altimeter's zero
//! ```

use super::eval_tracking::DownCamera;
use super::fuse::FusionParams;
use super::geometry::Polygon;
use super::tracker::TrackerParams;
pub use adis_common::volume::FlightVolume;
use adis_vision::live::{LiveCamera, MarkerColour, RenderMarker, SourceSpec};
use adis_vision::stamp::{ReplayPacing, TIMESTAMPS_FILE};
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// How finely a calibrated camera's footprint is traced: the image edge every pixel, the
/// outline then thinned where that moves it by under this many metres.
pub const FOOTPRINT_TOLERANCE_M: f64 = 0.0005;

/// A calibrated camera's floor footprint: its image edge traced every pixel through the lens
/// model and eq. 6 (`adis_vision::camera::Camera::floor_outline_m`), kept as traced (not a
/// convex hull: a distorted view's footprint is not convex in general).
pub fn traced_footprint(calibration: &adis_vision::camera::Camera) -> Polygon {
    Polygon::from_ring(&calibration.floor_outline_m(1.0, FOOTPRINT_TOLERANCE_M))
}

/// What can be wrong with a lab file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("cannot read {path}: {error}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why (in the message, not as a `source()`: printed once in an error chain).
        error: std::io::Error,
    },
    /// Not TOML, or keys/types wrong.
    #[error("{path}: {message}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A value out of range or inconsistent.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What and where.
        message: String,
    },
    /// The key file.
    #[error("{path}: link key: {message}")]
    Key {
        /// The key file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

impl ConfigError {
    /// A key file's error, naming the file once.
    pub fn key(e: navdata::link::KeyFileError) -> ConfigError {
        ConfigError::Key {
            path: e.path().to_path_buf(),
            message: e.reason(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLab {
    server: RawServer,
    #[serde(default)]
    tracker: RawTracker,
    #[serde(default)]
    fusion: RawFusion,
    #[serde(default, rename = "colour")]
    colours: Vec<RawColour>,
    #[serde(default, rename = "camera")]
    cameras: Vec<RawCamera>,
    #[serde(default, rename = "marker")]
    markers: Vec<RawMarker>,
    #[serde(default, rename = "drone")]
    drones: Vec<RawDrone>,
    #[serde(default)]
    replay: RawReplay,
    #[serde(default)]
    flight_volume: Option<RawVolume>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVolume {
    x_min_m: f32,
    x_max_m: f32,
    y_min_m: f32,
    y_max_m: f32,
    #[serde(default)]
    z_min_m: f32,
    z_max_m: f32,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawReplay {
    speed: Option<f64>,
    as_fast_as_possible: Option<bool>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawServer {
    key_file: String,
    #[serde(default = "default_rate")]
    rate_hz: f64,
    #[serde(default = "default_sender")]
    sender_id: u16,
    #[serde(default)]
    subscribers: Vec<String>,
    #[serde(default)]
    camera_listen: Option<String>,
    #[serde(default)]
    telemetry_listen: Option<String>,
}

fn default_rate() -> f64 {
    30.0
}
fn default_sender() -> u16 {
    1
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTracker {
    birth_hits: Option<u32>,
    death_misses: Option<u32>,
    gate_m: Option<f64>,
    meas_sigma_m: Option<f64>,
    accel_sigma_m_s2: Option<f64>,
    max_speed_m_s: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFusion {
    zone_margin_m: Option<f64>,
    max_offset_m: Option<f64>,
    max_residual_m: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawColour {
    name: String,
    #[serde(default)]
    marker_height_m: f64,
    #[serde(default)]
    hue_deg: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCamera {
    id: u16,
    source: String,
    #[serde(default)]
    floor_point_m: Option<[f64; 2]>,
    #[serde(default)]
    height_m: Option<f64>,
    #[serde(default)]
    camera: Option<String>,
    #[serde(default)]
    device: Option<String>,
    #[serde(default)]
    files: Option<String>,
    #[serde(default, rename = "loop")]
    looped: bool,
    #[serde(default)]
    rate_hz: Option<f64>,
    #[serde(default)]
    seed: u64,
    #[serde(default = "default_diameter")]
    marker_diameter_m: f64,
    #[serde(default)]
    footprint_m: Option<Vec<[f64; 2]>>,
    #[serde(default)]
    colours: Option<Vec<String>>,
    #[serde(default)]
    yaw_deg: f64,
    #[serde(default = "default_focal")]
    focal_px: f64,
    #[serde(default = "default_size")]
    size_px: [u32; 2],
    #[serde(default = "default_noise")]
    pixel_noise_px: f64,
}

fn default_diameter() -> f64 {
    0.1
}
fn default_focal() -> f64 {
    500.0
}
fn default_size() -> [u32; 2] {
    [640, 480]
}
fn default_noise() -> f64 {
    0.3
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMarker {
    id: u16,
    colour: String,
    #[serde(default)]
    start_m: Option<[f64; 2]>,
    #[serde(default)]
    truth: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDrone {
    id: u16,
    fixes_to: String,
    markers: Vec<u16>,
    #[serde(default)]
    marker_height_m: f64,
}

/// Where a camera's detections come from.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraSource {
    /// Detection-level simulation: the simulated drones projected through a pinhole with
    /// pixel noise (no images), at the server's cycle.
    Synthetic {
        /// The camera's geometry.
        model: DownCamera,
        /// Pixel noise, one sigma.
        pixel_noise_px: f64,
    },
    /// A camera captured and detected in this process (`device`, `files`, `render`), on its
    /// own thread.
    Local(Box<LiveCamera>),
    /// A remote camera node (`adis camera`) sending `CameraDetections`.
    Remote {
        /// The lab colour of each of the node's colour classes (by the node's order).
        colours: Vec<u8>,
    },
    /// A simulated Kinect v1 (RGB and depth) over simulated drones, at the detection level:
    /// it measures the markers' heights (`source = "synthetic-depth"`, docs/depth.md).
    SyntheticDepth {
        /// The camera's geometry.
        model: DownCamera,
        /// Pixel noise, one sigma.
        pixel_noise_px: f64,
    },
    /// A real Kinect v1 through libfreenect (`source = "kinect"`, cargo feature `kinect`):
    /// accepted by `--check`, not read by the server yet.
    Kinect {
        /// The camera's geometry.
        model: DownCamera,
    },
}

impl CameraSource {
    /// Whether it is a depth camera (projects an infrared pattern).
    pub fn is_depth(&self) -> bool {
        matches!(
            self,
            CameraSource::SyntheticDepth { .. } | CameraSource::Kinect { .. }
        )
    }
}

/// One camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Id (in fixes and logs; a remote node's `camera_id`).
    pub id: u16,
    /// Where its detections come from.
    pub source: CameraSource,
    /// What it sees of the floor.
    pub footprint: Polygon,
    /// Its height above the floor, metres (H of eq. 8).
    pub height_m: f64,
    /// The floor point under it, metres ((x3, y3) of eq. 8).
    pub floor_point_m: [f64; 2],
    /// Its frame rate, Hz, if the lab file gives one (`rate_hz`): a `files` camera without a
    /// `timestamps.txt` plays at it, a `render` camera renders at it.
    pub rate_hz: Option<f64>,
}

impl Camera {
    /// A detection-level simulated camera.
    pub fn synthetic(id: u16, model: DownCamera, pixel_noise_px: f64) -> Camera {
        Camera {
            id,
            footprint: model.footprint(),
            height_m: model.height_m,
            floor_point_m: model.floor_point_m,
            rate_hz: None,
            source: CameraSource::Synthetic {
                model,
                pixel_noise_px,
            },
        }
    }

    /// Its source's name as the lab file spells it.
    pub fn source_name(&self) -> &'static str {
        match &self.source {
            CameraSource::Synthetic { .. } => "synthetic",
            CameraSource::Local(l) => match l.source {
                SourceSpec::Device { .. } => "device",
                SourceSpec::Files { .. } => "files",
                SourceSpec::Render { .. } => "render",
                SourceSpec::RenderDepth { .. } => "render-depth",
                SourceSpec::DepthFiles { .. } => "depth-files",
                SourceSpec::Kinect { .. } => "kinect",
            },
            CameraSource::Remote { .. } => "remote",
            CameraSource::SyntheticDepth { .. } => "synthetic-depth",
            CameraSource::Kinect { .. } => "kinect",
        }
    }
}

/// A marker colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Colour {
    /// Its name.
    pub name: String,
    /// Height of the markers of this colour, metres (0: unknown or on the floor).
    pub marker_height_m: f64,
    /// Hue for the detector, degrees.
    pub hue_deg: Option<f64>,
}

/// A declared marker.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Id.
    pub id: u16,
    /// Index into [`Lab::colours`].
    pub colour: u8,
    /// Where it appears first.
    pub start_m: Option<[f64; 2]>,
    /// The simulated drone carrying it (its truth port), for synthetic cameras.
    pub truth: Option<SocketAddr>,
}

/// A drone and where its fixes go.
#[derive(Debug, Clone, PartialEq)]
pub struct Drone {
    /// Its id.
    pub id: u16,
    /// Its fix port.
    pub fixes_to: SocketAddr,
    /// The markers it carries.
    pub markers: Vec<u16>,
    /// How far its markers sit above its altimeter's zero, metres (as its firmware's
    /// `marker_height_m`): with its telemetry, its markers are at altitude + this.
    pub marker_height_m: f64,
}

/// A checked lab file.
#[derive(Debug, Clone)]
pub struct Lab {
    /// The lab key.
    pub key: navdata::link::LinkKey,
    /// Output rate, Hz (and the synthetic cameras' frame rate).
    pub rate_hz: f64,
    /// Link sender id of the server.
    pub sender_id: u16,
    /// Addresses that receive every fix.
    pub subscribers: Vec<SocketAddr>,
    /// Where remote camera nodes send their detections (needed with remote cameras).
    pub camera_listen: Option<SocketAddr>,
    /// Where the drones' telemetry arrives (add it to each drone's `telemetry_to`): their
    /// altitudes let the server merge a flying drone's views in overlaps and carry its track
    /// from camera to camera (docs/localization.md).
    pub telemetry_listen: Option<SocketAddr>,
    /// Tracker settings.
    pub tracker: TrackerParams,
    /// Fusion settings.
    pub fusion: FusionParams,
    /// Colours.
    pub colours: Vec<Colour>,
    /// Cameras.
    pub cameras: Vec<Camera>,
    /// Markers.
    pub markers: Vec<Marker>,
    /// Drones.
    pub drones: Vec<Drone>,
    /// How `files` cameras replay their recordings, all on one clock (`[replay]`; the
    /// command line can override it: `adis localize --replay-speed`).
    pub replay: ReplayPacing,
    /// The file's `[flight_volume]`, if it has one (see [`Lab::volume`]).
    pub flight_volume: Option<FlightVolume>,
}

/// How far below the lowest camera the derived flight volume ends, m.
pub const CAMERA_CLEARANCE_M: f32 = 0.5;

impl Lab {
    /// The lab's flight volume, which the host's command paths (`adis command --lab`, the
    /// dashboard) check set-points against before sending: the file's `[flight_volume]`; else
    /// the box around the cameras' footprints from the floor to [`CAMERA_CLEARANCE_M`] below
    /// the lowest camera (a drone outside every camera gets no fixes); else the drones'
    /// default ([`FlightVolume::default`]). The drones apply their own (`adis-fw.toml`).
    pub fn volume(&self) -> FlightVolume {
        if let Some(v) = self.flight_volume {
            return v;
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        let mut top = f64::INFINITY;
        for c in &self.cameras {
            for p in &c.footprint.vertices_m {
                for i in 0..2 {
                    lo[i] = lo[i].min(p[i]);
                    hi[i] = hi[i].max(p[i]);
                }
            }
            top = top.min(c.height_m);
        }
        let v = FlightVolume {
            x_min_m: lo[0] as f32,
            x_max_m: hi[0] as f32,
            y_min_m: lo[1] as f32,
            y_max_m: hi[1] as f32,
            z_min_m: 0.0,
            z_max_m: (top as f32 - CAMERA_CLEARANCE_M).min(FlightVolume::default().z_max_m),
        };
        if v.validate().is_ok() {
            v
        } else {
            FlightVolume::default()
        }
    }
}

fn addr(s: &str, what: &str) -> Result<SocketAddr, String> {
    s.parse()
        .map_err(|_| format!("{what}: {s:?} is not an address:port like 192.168.50.101:5570"))
}

fn finite_pos(v: f64, what: &str) -> Result<f64, String> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{what} must be a positive number, got {v}"))
    }
}

/// The highest rate of a lab (its output rate, a camera's frame rate), Hz.
pub const MAX_LAB_RATE_HZ: f64 = 240.0;

/// A rate of the lab file: the bounded parser of `adis_common::units` (finite, at least one
/// per year, so the period converts without overflow) and at most [`MAX_LAB_RATE_HZ`].
fn lab_rate(v: f64, what: &str) -> Result<f64, String> {
    adis_common::units::Hertz::at_most(v, MAX_LAB_RATE_HZ)
        .map(|h| h.get())
        .map_err(|e| format!("{what} {e}"))
}

/// Parses a lab file's text; `dir` resolves the key file (tests pass the text directly).
pub fn parse(text: &str, path: &Path) -> Result<Lab, ConfigError> {
    let raw: RawLab = toml::from_str(text).map_err(|e| ConfigError::Syntax {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let invalid = |message: String| ConfigError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let rate_hz = lab_rate(raw.server.rate_hz, "[server] rate_hz").map_err(invalid)?;
    let subscribers = raw
        .server
        .subscribers
        .iter()
        .map(|s| addr(s, "[server] subscribers"))
        .collect::<Result<Vec<_>, _>>()
        .map_err(invalid)?;
    let camera_listen = raw
        .server
        .camera_listen
        .as_deref()
        .map(|s| addr(s, "[server] camera_listen"))
        .transpose()
        .map_err(invalid)?;
    let telemetry_listen = raw
        .server
        .telemetry_listen
        .as_deref()
        .map(|s| addr(s, "[server] telemetry_listen"))
        .transpose()
        .map_err(invalid)?;

    let mut tracker = TrackerParams::default();
    let t = &raw.tracker;
    if let Some(v) = t.birth_hits {
        if v == 0 || v > 100 {
            return Err(invalid(format!(
                "[tracker] birth_hits must be 1..100, got {v}"
            )));
        }
        tracker.birth_hits = v;
    }
    if let Some(v) = t.death_misses {
        if v == 0 || v > 1000 {
            return Err(invalid(format!(
                "[tracker] death_misses must be 1..1000, got {v}"
            )));
        }
        tracker.death_misses = v;
    }
    if let Some(v) = t.gate_m {
        tracker.gate_m = finite_pos(v, "[tracker] gate_m").map_err(invalid)?;
    }
    if let Some(v) = t.meas_sigma_m {
        tracker.kalman.meas_sigma_m = finite_pos(v, "[tracker] meas_sigma_m").map_err(invalid)?;
    }
    if let Some(v) = t.accel_sigma_m_s2 {
        tracker.kalman.accel_sigma_m_s2 =
            finite_pos(v, "[tracker] accel_sigma_m_s2").map_err(invalid)?;
    }
    if let Some(v) = t.max_speed_m_s {
        tracker.max_speed_m_s = finite_pos(v, "[tracker] max_speed_m_s").map_err(invalid)?;
    }
    // Births and deaths are counted in the lab's periods.
    tracker.period_us = (1e6 / rate_hz).round() as u64;
    let mut fusion = FusionParams::default();
    let f = &raw.fusion;
    if let Some(v) = f.zone_margin_m {
        if !(v.is_finite() && (0.0..=2.0).contains(&v)) {
            return Err(invalid(format!(
                "[fusion] zone_margin_m must be 0..2 m, got {v}"
            )));
        }
        fusion.zone_margin_m = v;
    }
    if let Some(v) = f.max_offset_m {
        fusion.max_offset_m = finite_pos(v, "[fusion] max_offset_m").map_err(invalid)?;
    }
    if let Some(v) = f.max_residual_m {
        fusion.max_residual_m = finite_pos(v, "[fusion] max_residual_m").map_err(invalid)?;
    }

    let replay = match (raw.replay.speed, raw.replay.as_fast_as_possible) {
        (Some(_), Some(true)) => {
            return Err(invalid(
                "[replay]: give speed or as_fast_as_possible = true, not both".into(),
            ))
        }
        (_, Some(true)) => ReplayPacing::AsFastAsPossible,
        (Some(v), _) => {
            let v = adis_common::units::Speed::new(v)
                .map_err(|e| invalid(format!("[replay] speed {e}")))?;
            ReplayPacing::Speed(v.get())
        }
        (None, _) => ReplayPacing::Speed(1.0),
    };

    if raw.colours.is_empty() {
        return Err(invalid(
            "no [[colour]]: name at least one marker colour".into(),
        ));
    }
    if raw.colours.len() > 255 {
        return Err(invalid("more than 255 colours".into()));
    }
    let mut colours = Vec::new();
    for (i, c) in raw.colours.iter().enumerate() {
        if c.name.is_empty() || colours.iter().any(|k: &Colour| k.name == c.name) {
            return Err(invalid(format!(
                "colour {}: empty or repeated name {:?}",
                i + 1,
                c.name
            )));
        }
        if !(c.marker_height_m.is_finite() && (0.0..3.0).contains(&c.marker_height_m)) {
            return Err(invalid(format!(
                "colour {:?}: marker_height_m must be 0..3 m, got {}",
                c.name, c.marker_height_m
            )));
        }
        if let Some(h) = c.hue_deg {
            if !(h.is_finite() && (0.0..360.0).contains(&h)) {
                return Err(invalid(format!(
                    "colour {:?}: hue_deg must be 0..360, got {h}",
                    c.name
                )));
            }
        }
        colours.push(Colour {
            name: c.name.clone(),
            marker_height_m: c.marker_height_m,
            hue_deg: c.hue_deg,
        });
    }

    if raw.cameras.is_empty() {
        return Err(invalid("no [[camera]]".into()));
    }
    let mut cameras = Vec::new();
    for c in &raw.cameras {
        let w = format!("camera {}", c.id);
        if cameras.iter().any(|k: &Camera| k.id == c.id) {
            return Err(invalid(format!("{w}: id used twice")));
        }
        if let Some(h) = c.height_m {
            let h = finite_pos(h, &format!("{w}: height_m")).map_err(invalid)?;
            if h > 20.0 {
                return Err(invalid(format!("{w}: height_m {h} is above 20 m")));
            }
        }
        if !c
            .floor_point_m
            .is_none_or(|p| p.iter().all(|v| v.is_finite()))
            || !c.yaw_deg.is_finite()
        {
            return Err(invalid(format!(
                "{w}: floor_point_m and yaw_deg must be numbers"
            )));
        }
        let only = |present: bool, key: &str, sources: &str| {
            if present {
                Err(invalid(format!(
                    "{w}: {key} is only for source = {sources}"
                )))
            } else {
                Ok(())
            }
        };
        let src = c.source.as_str();
        if let Some(r) = c.rate_hz {
            lab_rate(r, &format!("{w}: rate_hz")).map_err(invalid)?;
        }
        let cam_rate_hz = c.rate_hz.unwrap_or(rate_hz);
        only(
            c.device.is_some() && src != "device",
            "device",
            "\"device\"",
        )?;
        only(c.files.is_some() && src != "files", "files", "\"files\"")?;
        only(
            c.footprint_m.is_some() && src != "remote",
            "footprint_m",
            "\"remote\"",
        )?;
        only(
            c.colours.is_some() && src != "remote",
            "colours",
            "\"remote\"",
        )?;
        only(
            c.camera.is_some() && matches!(src, "synthetic" | "synthetic-depth" | "kinect"),
            "camera (a calibration file)",
            "\"device\", \"files\", \"render\" or \"remote\"",
        )?;
        let camera = if matches!(src, "synthetic" | "synthetic-depth" | "kinect") {
            let (Some(floor_point_m), Some(height_m)) = (c.floor_point_m, c.height_m) else {
                return Err(invalid(format!(
                    "{w}: {src} cameras need floor_point_m and height_m"
                )));
            };
            let focal_px = finite_pos(c.focal_px, &format!("{w}: focal_px")).map_err(invalid)?;
            if c.size_px[0] < 16 || c.size_px[1] < 16 || c.size_px[0] > 8192 || c.size_px[1] > 8192
            {
                return Err(invalid(format!(
                    "{w}: size_px {:?} out of 16..8192",
                    c.size_px
                )));
            }
            if !(c.pixel_noise_px.is_finite() && c.pixel_noise_px >= 0.0) {
                return Err(invalid(format!("{w}: pixel_noise_px must be >= 0")));
            }
            let model = DownCamera {
                floor_point_m,
                height_m,
                yaw_rad: c.yaw_deg.to_radians(),
                focal_px,
                size_px: c.size_px,
            };
            let mut cam = Camera::synthetic(c.id, model, c.pixel_noise_px);
            cam.rate_hz = c.rate_hz;
            cam.source = match src {
                "synthetic-depth" => CameraSource::SyntheticDepth {
                    model,
                    pixel_noise_px: c.pixel_noise_px,
                },
                "kinect" => CameraSource::Kinect { model },
                _ => cam.source,
            };
            cam
        } else {
            if !matches!(src, "device" | "files" | "render" | "remote") {
                return Err(invalid(format!(
                    "{w}: source {src:?}: expected \"synthetic\", \"synthetic-depth\", \"kinect\", \"device\", \"files\", \"render\" or \"remote\""
                )));
            }
            // The calibration: the file `adis calibrate` writes.
            let calibration = match &c.camera {
                Some(f) => Some(load_calibration(&dir.join(f)).map_err(|m| invalid(format!("{w}: {m}")))?),
                None if src == "remote" => None,
                None => {
                    return Err(invalid(format!(
                        "{w}: source {src:?} needs its calibration: camera = \"cam{}.toml\" (written by adis calibrate)",
                        c.id
                    )))
                }
            };
            // H and (x3, y3): given, or from the calibration's pose.
            let pose = calibration.as_ref().and_then(|k| k.floor_pose());
            let height_m = match (c.height_m, pose) {
                (Some(h), _) => h,
                (None, Some(p)) => p.position_world_m.z,
                (None, None) => {
                    return Err(invalid(format!(
                        "{w}: give height_m (the calibration {} no camera pose)",
                        if calibration.is_some() {
                            "gives"
                        } else {
                            "is missing: it gives"
                        }
                    )))
                }
            };
            let floor_point_m = match (c.floor_point_m, pose) {
                (Some(p), _) => p,
                (None, Some(p)) => [p.position_world_m.x, p.position_world_m.y],
                (None, None) => {
                    return Err(invalid(format!("{w}: give floor_point_m")));
                }
            };
            if !(height_m.is_finite() && height_m > 0.0 && height_m <= 20.0) {
                return Err(invalid(format!(
                    "{w}: camera height {height_m} m is not in 0..20 m"
                )));
            }
            let footprint = match (&c.footprint_m, &calibration) {
                (Some(v), _) => Polygon::convex_hull(v),
                (None, Some(k)) => traced_footprint(k),
                (None, None) => {
                    return Err(invalid(format!(
                        "{w}: a remote camera needs camera = \"CAM.toml\" (its calibration) or footprint_m = [[x, y], ...]"
                    )))
                }
            };
            if footprint.is_empty() {
                return Err(invalid(format!("{w}: its floor footprint has no area")));
            }
            let lab_colours = || -> Vec<MarkerColour> {
                colours
                    .iter()
                    .map(|k| MarkerColour {
                        name: k.name.clone(),
                        hue_deg: k.hue_deg,
                    })
                    .collect()
            };
            let source = match (src, calibration) {
                ("remote", _) => {
                    let names: Vec<String> = c
                        .colours
                        .clone()
                        .unwrap_or_else(|| colours.iter().map(|k| k.name.clone()).collect());
                    let map = names
                        .iter()
                        .map(|n| {
                            colours
                                .iter()
                                .position(|k| &k.name == n)
                                .map(|i| u8::try_from(i).unwrap_or(u8::MAX))
                                .ok_or_else(|| {
                                    invalid(format!("{w}: colours: no colour named {n:?}"))
                                })
                        })
                        .collect::<Result<Vec<u8>, _>>()?;
                    CameraSource::Remote { colours: map }
                }
                (_, Some(calibration)) => {
                    let spec = match src {
                        "device" => SourceSpec::Device {
                            path: c.device.clone().ok_or_else(|| {
                                invalid(format!(
                                    "{w}: source \"device\" needs device = \"/dev/video0\""
                                ))
                            })?,
                        },
                        "files" => {
                            let f = c.files.as_deref().ok_or_else(|| {
                                invalid(format!("{w}: source \"files\" needs files = \"DIR\" (an image sequence)"))
                            })?;
                            let p = dir.join(f);
                            let paths = adis_vision::frame::image_paths(&p)
                                .map_err(|m| invalid(format!("{w}: {m}")))?;
                            let ts = p.join(TIMESTAMPS_FILE);
                            let spec = SourceSpec::Files {
                                paths,
                                looped: c.looped,
                                rate_hz: cam_rate_hz,
                                timestamps: (p.is_dir() && ts.is_file()).then_some(ts),
                            };
                            // A bad timestamps.txt is an error of the lab file (`--check`).
                            adis_vision::live::recording_times(&spec)
                                .map_err(|e| invalid(format!("{w}: files: {e}")))?;
                            spec
                        }
                        _ => {
                            if !(c.marker_diameter_m.is_finite()
                                && c.marker_diameter_m > 0.0
                                && c.marker_diameter_m < 2.0)
                            {
                                return Err(invalid(format!(
                                    "{w}: marker_diameter_m must be 0..2 m"
                                )));
                            }
                            // The markers are filled in below, once they are read.
                            SourceSpec::Render {
                                markers: Vec::new(),
                                seed: c.seed,
                                rate_hz: cam_rate_hz,
                            }
                        }
                    };
                    CameraSource::Local(Box::new(LiveCamera {
                        calibration,
                        source: spec,
                        colours: lab_colours(),
                    }))
                }
                _ => unreachable_calibration(&w).map_err(invalid)?,
            };
            Camera {
                id: c.id,
                source,
                footprint,
                height_m,
                floor_point_m,
                rate_hz: c.rate_hz,
            }
        };
        cameras.push(camera);
    }
    if camera_listen.is_none() {
        if let Some(c) = cameras
            .iter()
            .find(|c| matches!(c.source, CameraSource::Remote { .. }))
        {
            return Err(invalid(format!(
                "camera {}: remote cameras need [server] camera_listen = \"0.0.0.0:{}\"",
                c.id,
                navdata::link::CAMERA_PORT
            )));
        }
    }

    // Two Kinects looking at the same floor blind each other: each one's depth comes from
    // finding its own infrared speckle pattern, and the other's pattern over it leaves no
    // depth where both fall (paper section 7.4).
    for (i, a) in cameras.iter().enumerate() {
        for b in cameras.iter().skip(i + 1) {
            if !(a.source.is_depth() && b.source.is_depth()) {
                continue;
            }
            let overlap = a.footprint.intersect(&b.footprint);
            let area = overlap.area_m2();
            if !overlap.is_empty() && area > 1e-6 {
                return Err(invalid(format!(
                    "cameras {} and {}: both are depth cameras and their floor footprints overlap ({area:.2} m2): their infrared patterns would blind each other (no depth where both fall, paper section 7.4); move them apart, or make one an RGB camera",
                    a.id, b.id
                )));
            }
        }
    }

    let mut markers = Vec::new();
    for m in &raw.markers {
        let w = format!("marker {}", m.id);
        if markers.iter().any(|k: &Marker| k.id == m.id) {
            return Err(invalid(format!("{w}: id used twice")));
        }
        let colour = colours
            .iter()
            .position(|c| c.name == m.colour)
            .ok_or_else(|| invalid(format!("{w}: no colour named {:?}", m.colour)))?;
        if let Some(s) = m.start_m {
            if !s.iter().all(|v| v.is_finite()) {
                return Err(invalid(format!("{w}: start_m must be numbers")));
            }
        }
        let truth = m
            .truth
            .as_deref()
            .map(|t| addr(t, &format!("{w}: truth")))
            .transpose()
            .map_err(invalid)?;
        markers.push(Marker {
            id: m.id,
            colour: u8::try_from(colour).unwrap_or(u8::MAX),
            start_m: m.start_m,
            truth,
        });
    }
    let synthetic = cameras.iter().any(|c| {
        matches!(
            c.source,
            CameraSource::Synthetic { .. } | CameraSource::SyntheticDepth { .. }
        ) || matches!(&c.source, CameraSource::Local(l) if matches!(l.source, SourceSpec::Render { .. }))
    });
    if markers.is_empty() {
        return Err(invalid(
            "no [[marker]]: declare the markers to track".into(),
        ));
    }
    if synthetic {
        if let Some(m) = markers.iter().find(|m| m.truth.is_none()) {
            return Err(invalid(format!(
                "marker {}: synthetic and render cameras need the simulated drone that carries it (truth = \"ADDR:5560\")",
                m.id
            )));
        }
    }
    // Render cameras draw every marker, carried by its simulated drone.
    for (cam, raw_cam) in cameras.iter_mut().zip(&raw.cameras) {
        if let CameraSource::Local(l) = &mut cam.source {
            if let SourceSpec::Render { markers: list, .. } = &mut l.source {
                *list = markers
                    .iter()
                    .filter_map(|m| {
                        Some(RenderMarker {
                            truth: m.truth?,
                            colour: m.colour,
                            diameter_m: raw_cam.marker_diameter_m,
                        })
                    })
                    .collect();
            }
        }
    }
    let mut drones = Vec::new();
    for d in &raw.drones {
        let w = format!("drone {}", d.id);
        if drones.iter().any(|k: &Drone| k.id == d.id) {
            return Err(invalid(format!("{w}: id used twice")));
        }
        let fixes_to = addr(&d.fixes_to, &format!("{w}: fixes_to")).map_err(invalid)?;
        for id in &d.markers {
            if !markers.iter().any(|m| m.id == *id) {
                return Err(invalid(format!(
                    "{w}: marker {id} is not declared ([[marker]])"
                )));
            }
            if drones.iter().any(|k: &Drone| k.markers.contains(id)) {
                return Err(invalid(format!(
                    "{w}: marker {id} is carried by another drone"
                )));
            }
        }
        if !(d.marker_height_m.is_finite() && (-1.0..=1.0).contains(&d.marker_height_m)) {
            return Err(invalid(format!(
                "{w}: marker_height_m must be -1..1 m, got {}",
                d.marker_height_m
            )));
        }
        drones.push(Drone {
            id: d.id,
            fixes_to,
            markers: d.markers.clone(),
            marker_height_m: d.marker_height_m,
        });
    }
    let flight_volume = match &raw.flight_volume {
        Some(v) => {
            let v = FlightVolume {
                x_min_m: v.x_min_m,
                x_max_m: v.x_max_m,
                y_min_m: v.y_min_m,
                y_max_m: v.y_max_m,
                z_min_m: v.z_min_m,
                z_max_m: v.z_max_m,
            };
            v.validate()
                .map_err(|e| invalid(format!("[flight_volume]: {e}")))?;
            Some(v)
        }
        None => None,
    };
    // The key last: everything in the file itself is checked first.
    let key_path = dir.join(&raw.server.key_file);
    let key = navdata::link::LinkKey::from_file(&key_path).map_err(ConfigError::key)?;
    Ok(Lab {
        key,
        rate_hz,
        sender_id: raw.server.sender_id,
        subscribers,
        camera_listen,
        telemetry_listen,
        tracker,
        fusion,
        colours,
        cameras,
        markers,
        drones,
        replay,
        flight_volume,
    })
}

fn unreachable_calibration(w: &str) -> Result<CameraSource, String> {
    Err(format!("{w}: no calibration"))
}

/// Reads a camera file (`adis calibrate`), with the reason it cannot be used.
pub fn load_calibration(path: &Path) -> Result<adis_vision::Camera, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read the camera file {}: {e}", path.display()))?;
    adis_vision::Camera::from_toml(&text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Reads and parses a lab file.
pub fn load(path: &Path) -> Result<Lab, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Read {
        path: path.to_path_buf(),
        error,
    })?;
    parse(&text, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAB: &str = r#"
[server]
key_file = "demo.key"
camera_listen = "127.0.94.1:5576"

[[colour]]
name = "pink"

[[camera]]
id = 1
source = "remote"
footprint_m = [[-2.0, -1.5], [1.0, -1.5], [1.0, 1.5], [-2.0, 1.5]]
floor_point_m = [-0.5, 0.0]
height_m = 3.0

[[camera]]
id = 2
source = "remote"
footprint_m = [[0.0, -1.0], [3.0, -1.0], [3.0, 1.8], [0.0, 1.8]]
floor_point_m = [1.5, 0.0]
height_m = 2.8

[[marker]]
id = 4
colour = "pink"
"#;

    fn parse_lab(text: &str) -> Result<Lab, ConfigError> {
        let here = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../labs/x.toml");
        parse(text, &here)
    }

    #[test]
    fn the_flight_volume_is_the_file_s_or_the_cameras_coverage() {
        // No [flight_volume]: the box around the footprints, 0.5 m under the lowest camera.
        let lab = parse_lab(LAB).unwrap();
        assert_eq!(lab.flight_volume, None);
        let v = lab.volume();
        assert_eq!(
            (v.x_min_m, v.x_max_m, v.y_min_m, v.y_max_m, v.z_min_m),
            (-2.0, 3.0, -1.5, 1.8, 0.0)
        );
        assert!((v.z_max_m - 2.3).abs() < 1e-6, "{v:?}");
        // The file's own.
        let text = format!(
            "{LAB}\n[flight_volume]\nx_min_m = -1.0\nx_max_m = 2.0\ny_min_m = -1.0\ny_max_m = 1.0\nz_max_m = 2.0\n"
        );
        let v = parse_lab(&text).unwrap().volume();
        assert_eq!(
            (v.x_min_m, v.x_max_m, v.z_min_m, v.z_max_m),
            (-1.0, 2.0, 0.0, 2.0)
        );
        // A box that is none, a missing or unknown key: errors naming the table.
        for (table, want) in [
            (
                "x_min_m = 2.0\nx_max_m = 1.0\ny_min_m = -1.0\ny_max_m = 1.0\nz_max_m = 2.0",
                "[flight_volume]: x_min_m must be below x_max_m",
            ),
            (
                "x_min_m = -1.0\nx_max_m = 1.0\ny_min_m = -1.0\ny_max_m = nan\nz_max_m = 2.0",
                "[flight_volume]: every bound must be a finite number",
            ),
            (
                "x_min_m = -1.0\nx_max_m = 1.0\ny_min_m = -1.0\ny_max_m = 1.0",
                "missing field `z_max_m`",
            ),
            (
                "x_min_m = -1.0\nx_max_m = 1.0\ny_min_m = -1.0\ny_max_m = 1.0\nz_max_m = 2\nzz = 1",
                "unknown field `zz`",
            ),
        ] {
            let e = parse_lab(&format!("{LAB}\n[flight_volume]\n{table}\n")).unwrap_err();
            assert!(e.to_string().contains(want), "{table}: {e}");
        }
    }
}
