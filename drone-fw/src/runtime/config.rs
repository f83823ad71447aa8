//! The runtime's TOML configuration: `adis-fw --config FILE`, and for each drone of `adis fly`.

use crate::controller::Limits;
use crate::core::{CoreConfig, FlightVolume};
use adis_common::units::Millis;
use navdata::link::KeyFileError;
use serde::Deserialize;
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};

/// What can be wrong with a configuration. Each variant says what it is about in its message
/// and gives the underlying error, if any, as its `source()` (print the chain, as anyhow's
/// `{:#}` does, to see both); [`ConfigError::Toml`] and [`ConfigError::Key`] show their
/// error's own message.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The configuration file cannot be read.
    #[error("cannot read {}", path.display())]
    Read {
        /// The configuration file.
        path: PathBuf,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// The text is not TOML, or its keys and types are not a configuration's (an unknown or
    /// missing key, a wrong type); the parser's message says which, with line and column.
    #[error(transparent)]
    Toml(#[from] toml::de::Error),
    /// A value out of its range, or inconsistent with another.
    #[error("{key} must {rule}, got {got}")]
    Invalid {
        /// The key (`limits.vz_max_m_s`), or the section whose keys disagree.
        key: &'static str,
        /// What it must be (`be a positive number`).
        rule: &'static str,
        /// What the file says.
        got: String,
    },
    /// An address that is not `HOST:PORT`, or whose host name does not resolve.
    #[error("{key}: {value:?} is not HOST:PORT")]
    Address {
        /// The key (`link.commands_listen`).
        key: &'static str,
        /// Its value (`drone.address` with the port appended).
        value: String,
        /// Why it was refused (the resolver's reason).
        #[source]
        source: std::io::Error,
    },
    /// An address whose host name resolves to no address.
    #[error("{key}: {value:?} resolves to nothing")]
    Unresolved {
        /// The key.
        key: &'static str,
        /// Its value.
        value: String,
    },
    /// The lab key file (`link.key_file`) cannot be read or holds no key.
    #[error(transparent)]
    Key(#[from] KeyFileError),
    /// An error in the configuration file `path` ([`load`]); the error is the `source()`.
    #[error("in {}", path.display())]
    File {
        /// The configuration file.
        path: PathBuf,
        /// What is wrong in it (never [`ConfigError::Read`] or another `File`).
        #[source]
        source: Box<ConfigError>,
    },
}

type Result<T, E = ConfigError> = std::result::Result<T, E>;

/// The whole file. Unknown keys are errors (a typo must not be silently ignored).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileConfig {
    /// This drone's id (telemetry sender id).
    pub drone_id: u16,
    /// Marker ids on this drone.
    pub marker_ids: Vec<u16>,
    /// Marker height above the altimeter zero, m.
    #[serde(default)]
    pub marker_height_m: f32,
    /// World yaw minus the drone's yaw, rad.
    #[serde(default)]
    pub yaw_offset_rad: f32,
    /// Controller started when the firmware starts (it acts only in flight).
    #[serde(default)]
    pub controller: Option<String>,
    /// program.elf.
    #[serde(default)]
    pub drone: DroneSection,
    /// The ADIS link.
    pub link: LinkSection,
    /// The console.
    #[serde(default)]
    pub console: ConsoleSection,
    /// Failsafe thresholds.
    #[serde(default)]
    pub failsafe: FailsafeSection,
    /// Command limits (must match the drone's configuration).
    #[serde(default)]
    pub limits: LimitsSection,
    /// The box every set-point must lie in (default: [`FlightVolume::default`]).
    #[serde(default)]
    pub flight_volume: FlightVolumeSection,
}

/// The flight volume, world metres: set-points outside it are refused, and the flight core
/// holds a flying drone at its edge (docs/security.md). Each key defaults to
/// [`FlightVolume::default`]'s.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlightVolumeSection {
    /// Smallest x, m.
    pub x_min_m: f32,
    /// Largest x, m.
    pub x_max_m: f32,
    /// Smallest y, m.
    pub y_min_m: f32,
    /// Largest y, m.
    pub y_max_m: f32,
    /// Lowest set-point, m.
    pub z_min_m: f32,
    /// Highest set-point, m.
    pub z_max_m: f32,
}

impl Default for FlightVolumeSection {
    fn default() -> Self {
        let v = FlightVolume::default();
        FlightVolumeSection {
            x_min_m: v.x_min_m,
            x_max_m: v.x_max_m,
            y_min_m: v.y_min_m,
            y_max_m: v.y_max_m,
            z_min_m: v.z_min_m,
            z_max_m: v.z_max_m,
        }
    }
}

/// Where program.elf is.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DroneSection {
    /// program.elf's address (127.0.0.1 onboard).
    pub address: String,
    /// Its navdata port.
    pub navdata_port: u16,
    /// Its AT port.
    pub at_port: u16,
    /// Full 200 Hz navdata (else 15 Hz demo).
    pub full_navdata: bool,
}

impl Default for DroneSection {
    fn default() -> Self {
        DroneSection {
            address: "127.0.0.1".into(),
            navdata_port: 5554,
            at_port: 5556,
            full_navdata: true,
        }
    }
}

/// The ADIS link.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkSection {
    /// File with the 32-byte lab key as 64 hex digits.
    pub key_file: PathBuf,
    /// Where position fixes arrive.
    #[serde(default = "default_fixes")]
    pub fixes_listen: String,
    /// Where commands arrive (acks go back to their sender).
    #[serde(default = "default_commands")]
    pub commands_listen: String,
    /// Where telemetry goes (none: no telemetry).
    #[serde(default)]
    pub telemetry_to: Vec<String>,
}

fn default_fixes() -> String {
    "0.0.0.0:5570".into()
}
fn default_commands() -> String {
    "0.0.0.0:5572".into()
}

/// The console (docs/security.md, `## Console`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConsoleSection {
    /// Listen address. The default, `0.0.0.0:2323`, is every interface: on the drone, its
    /// Wi-Fi (the console is reached over the lab network, after a login from the lab key).
    pub listen: String,
    /// Connections at once (1-64); when all are logged in, the next is told `busy` (one that
    /// has not logged in is replaced by a newcomer: [`crate::console::Admission`]).
    pub max_clients: usize,
    /// Time from connecting to the login, ms.
    pub auth_timeout_ms: u64,
    /// Time without a line before a logged-in client is closed, ms.
    pub idle_timeout_ms: u64,
    /// Time a command waits for the flight core's answer, ms (then: not done, and never run).
    pub answer_timeout_ms: u64,
}

/// The default console address: every interface, port 2323.
pub const DEFAULT_CONSOLE_LISTEN: &str = "0.0.0.0:2323";

impl Default for ConsoleSection {
    fn default() -> Self {
        let l = crate::console::ConsoleLimits::default();
        ConsoleSection {
            listen: DEFAULT_CONSOLE_LISTEN.into(),
            max_clients: l.max_clients,
            auth_timeout_ms: l.auth_timeout_us / 1000,
            idle_timeout_ms: l.idle_timeout_us / 1000,
            answer_timeout_ms: l.answer_timeout_us / 1000,
        }
    }
}

/// Failsafe thresholds.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeSection {
    /// Fix age before hovering, ms.
    pub fix_hover_ms: u64,
    /// Fix age before landing, ms.
    pub fix_land_ms: u64,
    /// Navdata silence before re-requesting, ms.
    pub navdata_rerequest_ms: u64,
    /// Navdata silence before landing, ms.
    pub navdata_land_ms: u64,
    /// Battery charge before landing, percent.
    pub battery_land_percent: f32,
    /// A fix this much later than the fastest recent one is refused, ms.
    pub fix_max_delay_ms: u64,
    /// With an estimate of the server's clock (the link's time exchange with the server's fix
    /// socket), a fix older than this (now − its capture time mapped) is refused, ms.
    pub fix_max_age_ms: u64,
    /// Lock the 30 Hz tick's phase to the fix stream (a fix reaches the controller about
    /// 1 ms after it arrives instead of waiting up to a period).
    pub fix_phase_lock: bool,
    /// With the lock, a fix that comes within 1/8 period before its tick's slot runs that
    /// tick at once (the slot is the fallback for a fix that is lost or late).
    pub fix_early_tick: bool,
}

impl Default for FailsafeSection {
    fn default() -> Self {
        FailsafeSection {
            fix_hover_ms: 500,
            fix_land_ms: 2000,
            navdata_rerequest_ms: 500,
            navdata_land_ms: 2000,
            battery_land_percent: 10.0,
            fix_max_delay_ms: 150,
            fix_max_age_ms: 150,
            fix_phase_lock: true,
            fix_early_tick: true,
        }
    }
}

/// Command limits.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsSection {
    /// control:euler_angle_max, rad.
    pub euler_angle_max_rad: f32,
    /// control:control_vz_max, m/s.
    pub vz_max_m_s: f32,
    /// control:control_yaw, rad/s.
    pub yaw_rate_max_rad_s: f32,
}

impl Default for LimitsSection {
    fn default() -> Self {
        let l = Limits::default();
        LimitsSection {
            euler_angle_max_rad: l.euler_angle_max_rad,
            vz_max_m_s: l.vz_max_m_s,
            yaw_rate_max_rad_s: l.yaw_rate_max_rad_s,
        }
    }
}

/// A validated configuration, addresses resolved.
#[derive(Debug, Clone)]
pub struct Config {
    /// The core's part.
    pub core: CoreConfig,
    /// program.elf's navdata address.
    pub navdata_addr: SocketAddr,
    /// program.elf's AT address.
    pub at_addr: SocketAddr,
    /// Fix socket.
    pub fixes_listen: SocketAddr,
    /// Command socket.
    pub commands_listen: SocketAddr,
    /// Telemetry destinations.
    pub telemetry_to: Vec<SocketAddr>,
    /// Console listen address.
    pub console_listen: SocketAddr,
    /// Console connection cap and deadlines.
    pub console_limits: crate::console::ConsoleLimits,
    /// The lab key.
    pub key: navdata::link::LinkKey,
    /// Controller to start at boot.
    pub controller: Option<String>,
    /// Who runs this drone, for the log lines (`adis-fw`, `adis fly`).
    pub label: String,
    /// The console's first line.
    pub console_banner: String,
}

/// The console's first line onboard.
pub const ONBOARD_BANNER: &str = "ADIS onboard console: type help";

fn addr(s: &str, key: &'static str) -> Result<SocketAddr> {
    s.to_socket_addrs()
        .map_err(|source| ConfigError::Address {
            key,
            value: s.into(),
            source,
        })?
        .next()
        .ok_or_else(|| ConfigError::Unresolved {
            key,
            value: s.into(),
        })
}

fn positive(v: f32, key: &'static str) -> Result<f32> {
    if !(v.is_finite() && v > 0.0) {
        return Err(ConfigError::Invalid {
            key,
            rule: "be a positive number",
            got: v.to_string(),
        });
    }
    Ok(v)
}

fn finite(v: f32, key: &'static str) -> Result<f32> {
    if !v.is_finite() {
        return Err(ConfigError::Invalid {
            key,
            rule: "be a finite number",
            got: v.to_string(),
        });
    }
    Ok(v)
}

/// Reads and validates `path`; relative key paths are relative to the config file. Errors other
/// than [`ConfigError::Read`] come as [`ConfigError::File`], which names the file.
pub fn load(path: &Path) -> Result<Config> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path.parent().unwrap_or(Path::new("."))).map_err(|e| ConfigError::File {
        path: path.to_path_buf(),
        source: Box::new(e),
    })
}

/// Parses and validates a configuration text; relative paths are relative to `base`.
pub fn parse(text: &str, base: &Path) -> Result<Config> {
    let f: FileConfig = toml::from_str(text)?;
    validate(f, base)
}

/// Validates a configuration given as a TOML table (what `adis fly` builds per drone from its
/// file and command line); relative paths are relative to `base`.
pub fn parse_table(table: toml::Table, base: &Path) -> Result<Config> {
    let f: FileConfig = toml::Value::Table(table).try_into()?;
    validate(f, base)
}

fn validate(f: FileConfig, base: &Path) -> Result<Config> {
    let marker_count = || ConfigError::Invalid {
        key: "marker_ids",
        rule: "list 1 to 8 marker ids",
        got: f.marker_ids.len().to_string(),
    };
    if f.marker_ids.is_empty() {
        return Err(marker_count());
    }
    let marker_ids = heapless::Vec::from_slice(&f.marker_ids).map_err(|_| marker_count())?;
    finite(f.marker_height_m, "marker_height_m")?;
    finite(f.yaw_offset_rad, "yaw_offset_rad")?;
    let fs = &f.failsafe;
    // Each time at most a year (`adis_common::units::Millis`): microseconds cannot wrap.
    let ms = |v: u64, key: &'static str| {
        Millis::new(v).map_err(|_| ConfigError::Invalid {
            key,
            rule: "be at most 31536000000 ms (one year)",
            got: v.to_string(),
        })
    };
    let fix_hover = ms(fs.fix_hover_ms, "failsafe.fix_hover_ms")?;
    let fix_land = ms(fs.fix_land_ms, "failsafe.fix_land_ms")?;
    let navdata_rerequest = ms(fs.navdata_rerequest_ms, "failsafe.navdata_rerequest_ms")?;
    let navdata_land = ms(fs.navdata_land_ms, "failsafe.navdata_land_ms")?;
    let fix_max_delay = ms(fs.fix_max_delay_ms, "failsafe.fix_max_delay_ms")?;
    let fix_max_age = ms(fs.fix_max_age_ms, "failsafe.fix_max_age_ms")?;
    if !(fs.fix_hover_ms > 0 && fs.fix_hover_ms < fs.fix_land_ms) {
        return Err(ConfigError::Invalid {
            key: "failsafe",
            rule: "have 0 < fix_hover_ms < fix_land_ms",
            got: format!(
                "fix_hover_ms = {}, fix_land_ms = {}",
                fs.fix_hover_ms, fs.fix_land_ms
            ),
        });
    }
    if !(fs.fix_max_delay_ms > 0 && fs.fix_max_delay_ms < fs.fix_hover_ms) {
        return Err(ConfigError::Invalid {
            key: "failsafe",
            rule: "have 0 < fix_max_delay_ms < fix_hover_ms",
            got: format!(
                "fix_max_delay_ms = {}, fix_hover_ms = {}",
                fs.fix_max_delay_ms, fs.fix_hover_ms
            ),
        });
    }
    if !(fs.fix_max_age_ms > 0 && fs.fix_max_age_ms < fs.fix_hover_ms) {
        return Err(ConfigError::Invalid {
            key: "failsafe",
            rule: "have 0 < fix_max_age_ms < fix_hover_ms",
            got: format!(
                "fix_max_age_ms = {}, fix_hover_ms = {}",
                fs.fix_max_age_ms, fs.fix_hover_ms
            ),
        });
    }
    if !(fs.navdata_rerequest_ms > 0 && fs.navdata_rerequest_ms < fs.navdata_land_ms) {
        return Err(ConfigError::Invalid {
            key: "failsafe",
            rule: "have 0 < navdata_rerequest_ms < navdata_land_ms",
            got: format!(
                "navdata_rerequest_ms = {}, navdata_land_ms = {}",
                fs.navdata_rerequest_ms, fs.navdata_land_ms
            ),
        });
    }
    if !(0.0..=100.0).contains(&fs.battery_land_percent) {
        return Err(ConfigError::Invalid {
            key: "failsafe.battery_land_percent",
            rule: "be 0-100",
            got: fs.battery_land_percent.to_string(),
        });
    }
    let c = &f.console;
    if !(1..=64).contains(&c.max_clients) {
        return Err(ConfigError::Invalid {
            key: "console.max_clients",
            rule: "be 1-64",
            got: c.max_clients.to_string(),
        });
    }
    // A day at most: longer is a typo, and the µs stay far from overflowing.
    let ms = |v: u64, key: &'static str| {
        if (1..=86_400_000).contains(&v) {
            Ok(v * 1000)
        } else {
            Err(ConfigError::Invalid {
                key,
                rule: "be 1 to 86400000 ms",
                got: v.to_string(),
            })
        }
    };
    let console_limits = crate::console::ConsoleLimits {
        max_clients: c.max_clients,
        auth_timeout_us: ms(c.auth_timeout_ms, "console.auth_timeout_ms")?,
        idle_timeout_us: ms(c.idle_timeout_ms, "console.idle_timeout_ms")?,
        answer_timeout_us: ms(c.answer_timeout_ms, "console.answer_timeout_ms")?,
    };
    let limits = Limits {
        euler_angle_max_rad: positive(f.limits.euler_angle_max_rad, "limits.euler_angle_max_rad")?,
        vz_max_m_s: positive(f.limits.vz_max_m_s, "limits.vz_max_m_s")?,
        yaw_rate_max_rad_s: positive(f.limits.yaw_rate_max_rad_s, "limits.yaw_rate_max_rad_s")?,
    };
    let fv = &f.flight_volume;
    let flight_volume = FlightVolume {
        x_min_m: fv.x_min_m,
        x_max_m: fv.x_max_m,
        y_min_m: fv.y_min_m,
        y_max_m: fv.y_max_m,
        z_min_m: fv.z_min_m,
        z_max_m: fv.z_max_m,
    };
    if let Err(e) = flight_volume.validate() {
        return Err(ConfigError::Invalid {
            key: "flight_volume",
            rule: match e {
                adis_common::volume::VolumeError::NotFinite => "have finite bounds",
                adis_common::volume::VolumeError::Empty(_) => "have each minimum below its maximum",
                adis_common::volume::VolumeError::NoHeight => "have z_max_m above 0",
            },
            got: format!("{flight_volume:?}"),
        });
    }
    let key_path = if f.link.key_file.is_absolute() {
        f.link.key_file.clone()
    } else {
        base.join(&f.link.key_file)
    };
    let key = navdata::link::LinkKey::from_file(&key_path)?;
    let core = CoreConfig {
        drone_id: f.drone_id,
        marker_ids,
        marker_height_m: f.marker_height_m,
        yaw_offset_rad: f.yaw_offset_rad,
        limits,
        full_navdata: f.drone.full_navdata,
        fix_hover_after_us: fix_hover.as_micros(),
        fix_land_after_us: fix_land.as_micros(),
        navdata_rerequest_after_us: navdata_rerequest.as_micros(),
        navdata_land_after_us: navdata_land.as_micros(),
        battery_land_percent: fs.battery_land_percent,
        fix_max_delay_us: fix_max_delay.as_micros(),
        fix_max_age_us: fix_max_age.as_micros(),
        fix_phase_lock: fs.fix_phase_lock,
        fix_early_tick: fs.fix_early_tick,
        flight_volume,
        ..CoreConfig::default()
    };
    let navdata_addr = addr(
        &format!("{}:{}", f.drone.address, f.drone.navdata_port),
        "drone.address",
    )?;
    let at_addr = addr(
        &format!("{}:{}", f.drone.address, f.drone.at_port),
        "drone.address",
    )?;
    Ok(Config {
        core,
        navdata_addr,
        at_addr,
        fixes_listen: addr(&f.link.fixes_listen, "link.fixes_listen")?,
        commands_listen: addr(&f.link.commands_listen, "link.commands_listen")?,
        telemetry_to: f
            .link
            .telemetry_to
            .iter()
            .map(|t| addr(t, "link.telemetry_to"))
            .collect::<Result<_>>()?,
        console_listen: addr(&f.console.listen, "console.listen")?,
        console_limits,
        key,
        controller: f.controller,
        label: "adis-fw".into(),
        console_banner: ONBOARD_BANNER.into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEY: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

    /// What `adis` prints (anyhow's `{:#}`): the message and its causes.
    fn chain(e: &dyn std::error::Error) -> String {
        let mut s = e.to_string();
        let mut c = e.source();
        while let Some(e) = c {
            s = format!("{s}: {e}");
            c = e.source();
        }
        s
    }

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("drone-fw-cfg-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("lab.key"), KEY).unwrap();
        d
    }

    fn cfg(extra_top: &str, link_extra: &str) -> String {
        format!("drone_id = 1\nmarker_ids = [1]\n{extra_top}\n[link]\nkey_file = \"lab.key\"\n{link_extra}\n")
    }

    #[test]
    fn a_good_file_loads() {
        let d = dir("good");
        std::fs::write(d.join("c.toml"), cfg("", "")).unwrap();
        let c = load(&d.join("c.toml")).unwrap();
        assert_eq!(c.core.drone_id, 1);
        // The console: every interface (the drone's Wi-Fi), the default limits.
        assert_eq!(c.console_listen, "0.0.0.0:2323".parse().unwrap());
        assert_eq!(c.console_limits, crate::console::ConsoleLimits::default());
        let text = cfg("", "").replace(
            "[link]",
            "[console]\nlisten = \"127.0.0.1:2400\"\nmax_clients = 2\nauth_timeout_ms = 300\nidle_timeout_ms = 600\nanswer_timeout_ms = 900\n[link]",
        );
        let c = parse(&text, &d).unwrap();
        assert_eq!(c.console_listen, "127.0.0.1:2400".parse().unwrap());
        assert_eq!(
            c.console_limits,
            crate::console::ConsoleLimits {
                max_clients: 2,
                auth_timeout_us: 300_000,
                idle_timeout_us: 600_000,
                answer_timeout_us: 900_000,
            }
        );
        assert_eq!(c.core.flight_volume, FlightVolume::default());
        let text = cfg("", "").replace(
            "[link]",
            "[flight_volume]\nx_min_m = -1.5\nx_max_m = 2.5\nz_max_m = 2.0\n[link]",
        );
        let v = parse(&text, &d).unwrap().core.flight_volume;
        assert_eq!(
            (v.x_min_m, v.x_max_m, v.y_min_m, v.z_max_m),
            (-1.5, 2.5, -4.0, 2.0)
        );
    }

    #[test]
    fn errors_say_which_file_key_and_value_once() {
        let d = dir("bad");
        let e = load(&d.join("missing.toml")).unwrap_err();
        assert!(matches!(&e, ConfigError::Read { path, .. } if path.ends_with("missing.toml")));
        let text = chain(&e);
        assert!(
            text.starts_with("cannot read ") && text.contains("missing.toml: "),
            "{text}"
        );

        std::fs::write(d.join("c.toml"), "this is = not [toml").unwrap();
        let e = load(&d.join("c.toml")).unwrap_err();
        let ConfigError::File { path, source } = &e else {
            panic!("{e:?}")
        };
        assert_eq!(path, &d.join("c.toml"));
        assert!(matches!(**source, ConfigError::Toml(_)));
        let text = chain(&e);
        assert!(
            text.starts_with("in ") && text.contains("TOML parse error"),
            "{text}"
        );
        assert_eq!(text.matches("TOML parse error").count(), 1, "{text}");

        let e = parse(&cfg("", "").replace("lab.key", "nope.key"), &d).unwrap_err();
        assert!(
            matches!(e, ConfigError::Key(KeyFileError::Read { .. })),
            "{e:?}"
        );
        let text = chain(&e);
        assert_eq!(text.matches("No such file").count(), 1, "{text}");
        assert!(text.starts_with("cannot read the lab key "), "{text}");

        let e = parse(&cfg("", "commands_listen = \"nowhere\""), &d).unwrap_err();
        assert!(
            matches!(&e, ConfigError::Address { key: "link.commands_listen", value, .. } if value == "nowhere"),
            "{e:?}"
        );
        assert!(chain(&e).starts_with("link.commands_listen: \"nowhere\" is not HOST:PORT: "));

        for (top, want) in [
            ("[console]\nmax_clients = 0", "console.max_clients must be 1-64, got 0"),
            ("[console]\nidle_timeout_ms = 0", "console.idle_timeout_ms must be 1 to 86400000 ms, got 0"),
            ("[console]\nauth_timeout_ms = 18446744073709552", "console.auth_timeout_ms must be 1 to 86400000 ms"),
            ("[console]\nanswer_timeout_ms = 0", "console.answer_timeout_ms must be 1 to 86400000 ms"),
            ("[limits]\nvz_max_m_s = -1", "limits.vz_max_m_s must be a positive number, got -1"),
            ("marker_height_m = nan", "marker_height_m must be a finite number, got NaN"),
            ("[failsafe]\nfix_hover_ms = 3000", "failsafe must have 0 < fix_hover_ms < fix_land_ms, got fix_hover_ms = 3000, fix_land_ms = 2000"),
            ("[failsafe]\nnavdata_rerequest_ms = 0", "failsafe must have 0 < navdata_rerequest_ms < navdata_land_ms"),
            // Was accepted, and fix_land_ms * 1000 wrapped to 384 us: the drone landed 2.3 s
            // after take-off.
            ("[failsafe]\nfix_land_ms = 18446744073709552", "failsafe.fix_land_ms must be at most 31536000000 ms (one year), got 18446744073709552"),
            ("[failsafe]\nnavdata_land_ms = 31536000001", "failsafe.navdata_land_ms must be at most"),
            ("[failsafe]\nbattery_land_percent = 101", "failsafe.battery_land_percent must be 0-100, got 101"),
            ("[flight_volume]\nx_min_m = 2.0\nx_max_m = 1.0", "flight_volume must have each minimum below its maximum"),
            ("[flight_volume]\nz_max_m = inf", "flight_volume must have finite bounds"),
            ("[flight_volume]\nz_min_m = -1.0\nz_max_m = 0.0", "flight_volume must have z_max_m above 0"),
        ] {
            let e = parse(&cfg("", "").replace("[link]", &format!("{top}\n[link]")), &d).unwrap_err();
            assert!(matches!(e, ConfigError::Invalid { .. }), "{e:?}");
            assert!(chain(&e).starts_with(want), "{top}: {}", chain(&e));
        }
        for ids in ["[]", "[1, 2, 3, 4, 5, 6, 7, 8, 9]"] {
            let text = cfg("", "").replace("marker_ids = [1]", &format!("marker_ids = {ids}"));
            let e = parse(&text, &d).unwrap_err();
            assert!(
                matches!(
                    e,
                    ConfigError::Invalid {
                        key: "marker_ids",
                        ..
                    }
                ),
                "{e:?}"
            );
            assert!(e
                .to_string()
                .starts_with("marker_ids must list 1 to 8 marker ids, got"));
        }
    }
}
