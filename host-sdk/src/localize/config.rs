//! The lab file of the localization server (`adis localize --config LAB.toml`): the cameras,
//! the marker colours and markers, the drones and where their fixes go. Parsing is strict
//! (unknown keys are errors) and every value is checked, with an error that names the place.
//!
//! ```toml
//! [server]
//! key_file = "lab.key"          # the lab key (64 hex digits), relative to this file
//! rate_hz = 30                  # cycle rate: synthetic cameras' frame rate
//! subscribers = ["127.0.0.1:5575"]  # get every marker's fixes (controllers, dashboard)
//!
//! [[colour]]
//! name = "pink"
//! marker_height_m = 0.0         # markers of this colour are this high (0: drones, unknown)
//!
//! [[camera]]
//! id = 1
//! source = "synthetic"          # a simulated ceiling camera (below)
//! floor_point_m = [0.0, 0.0]    # the floor point under the camera
//! height_m = 3.0
//! yaw_deg = 0.0
//! focal_px = 500.0
//! size_px = [640, 480]
//! pixel_noise_px = 0.3
//! # source = "synthetic-depth": a simulated Kinect v1 (depth camera, docs/depth.md);
//! # source = "kinect": a real one. Two depth cameras' footprints must not overlap.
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
//! ```

use super::eval_tracking::DownCamera;
use super::fuse::FusionParams;
use super::tracker::TrackerParams;
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// What can be wrong with a lab file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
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
    floor_point_m: [f64; 2],
    height_m: f64,
    #[serde(default)]
    yaw_deg: f64,
    #[serde(default = "default_focal")]
    focal_px: f64,
    #[serde(default = "default_size")]
    size_px: [u32; 2],
    #[serde(default = "default_noise")]
    pixel_noise_px: f64,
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
}

/// Where a camera's frames come from.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum CameraSource {
    /// A simulated ceiling camera over simulated drones.
    Synthetic {
        /// Pixel noise, one sigma.
        pixel_noise_px: f64,
    },
    /// A simulated Kinect v1 (RGB and depth) over simulated drones: it measures the markers'
    /// heights (`source = "synthetic-depth"`).
    SyntheticDepth {
        /// Pixel noise, one sigma.
        pixel_noise_px: f64,
    },
    /// A real Kinect v1 through libfreenect (`source = "kinect"`, cargo feature `kinect`).
    Kinect,
}

impl CameraSource {
    /// Whether it is a depth camera (projects an infrared pattern).
    pub fn is_depth(&self) -> bool {
        matches!(
            self,
            CameraSource::SyntheticDepth { .. } | CameraSource::Kinect
        )
    }
}

/// One camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Id (in fixes and logs).
    pub id: u16,
    /// Where its frames come from.
    pub source: CameraSource,
    /// Its geometry (calibrated).
    pub model: DownCamera,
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
}

/// A checked lab file.
#[derive(Debug, Clone)]
pub struct Lab {
    /// The lab key.
    pub key: navdata::link::LinkKey,
    /// Cycle rate, Hz.
    pub rate_hz: f64,
    /// Link sender id of the server.
    pub sender_id: u16,
    /// Addresses that receive every fix.
    pub subscribers: Vec<SocketAddr>,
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
    let rate_hz = finite_pos(raw.server.rate_hz, "[server] rate_hz").map_err(invalid)?;
    if rate_hz > 240.0 {
        return Err(invalid(format!("[server] rate_hz {rate_hz} is above 240")));
    }
    let subscribers = raw
        .server
        .subscribers
        .iter()
        .map(|s| addr(s, "[server] subscribers"))
        .collect::<Result<Vec<_>, _>>()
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
        let height_m = finite_pos(c.height_m, &format!("{w}: height_m")).map_err(invalid)?;
        if height_m > 20.0 {
            return Err(invalid(format!("{w}: height_m {height_m} is above 20 m")));
        }
        let focal_px = finite_pos(c.focal_px, &format!("{w}: focal_px")).map_err(invalid)?;
        if c.size_px[0] < 16 || c.size_px[1] < 16 || c.size_px[0] > 8192 || c.size_px[1] > 8192 {
            return Err(invalid(format!(
                "{w}: size_px {:?} out of 16..8192",
                c.size_px
            )));
        }
        if !c.floor_point_m.iter().all(|v| v.is_finite()) || !c.yaw_deg.is_finite() {
            return Err(invalid(format!(
                "{w}: floor_point_m and yaw_deg must be numbers"
            )));
        }
        if !(c.pixel_noise_px.is_finite() && c.pixel_noise_px >= 0.0) {
            return Err(invalid(format!("{w}: pixel_noise_px must be >= 0")));
        }
        let source = match c.source.as_str() {
            "synthetic" => CameraSource::Synthetic {
                pixel_noise_px: c.pixel_noise_px,
            },
            "synthetic-depth" => CameraSource::SyntheticDepth {
                pixel_noise_px: c.pixel_noise_px,
            },
            "kinect" => CameraSource::Kinect,
            other => {
                return Err(invalid(format!(
                    "{w}: source {other:?}: expected \"synthetic\", \"synthetic-depth\" or \"kinect\" (webcams, files and remote camera nodes are not wired to the server yet)"
                )))
            }
        };
        cameras.push(Camera {
            id: c.id,
            source,
            model: DownCamera {
                floor_point_m: c.floor_point_m,
                height_m,
                yaw_rad: c.yaw_deg.to_radians(),
                focal_px,
                size_px: c.size_px,
            },
        });
    }

    // Two Kinects looking at the same floor blind each other: each one's depth comes from
    // finding its own infrared speckle pattern, and the other's pattern over it leaves no
    // depth where both fall (paper section 7.4).
    for (i, a) in cameras.iter().enumerate() {
        for b in cameras.iter().skip(i + 1) {
            if !(a.source.is_depth() && b.source.is_depth()) {
                continue;
            }
            let overlap = a.model.footprint().intersect(&b.model.footprint());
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
        )
    });
    if markers.is_empty() {
        return Err(invalid(
            "no [[marker]]: declare the markers to track".into(),
        ));
    }
    if synthetic {
        if let Some(m) = markers.iter().find(|m| m.truth.is_none()) {
            return Err(invalid(format!(
                "marker {}: synthetic cameras need the simulated drone that carries it (truth = \"ADDR:5560\")",
                m.id
            )));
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
        drones.push(Drone {
            id: d.id,
            fixes_to,
            markers: d.markers.clone(),
        });
    }
    // The key last: everything in the file itself is checked first.
    let dir = path.parent().unwrap_or(Path::new("."));
    let key_path = dir.join(&raw.server.key_file);
    let key_text = std::fs::read_to_string(&key_path).map_err(|e| ConfigError::Key {
        path: key_path.clone(),
        message: e.to_string(),
    })?;
    let key = navdata::link::LinkKey::from_hex(key_text.trim()).map_err(|e| ConfigError::Key {
        path: key_path.clone(),
        message: format!("{e:?} (64 hex digits expected)"),
    })?;
    Ok(Lab {
        key,
        rate_hz,
        sender_id: raw.server.sender_id,
        subscribers,
        tracker,
        fusion,
        colours,
        cameras,
        markers,
        drones,
    })
}

/// Reads and parses a lab file.
pub fn load(path: &Path) -> Result<Lab, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path)
}
