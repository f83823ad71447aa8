//! `adis fly`: the onboard runtime ([`drone_fw::runtime`]) on a host computer, for one or several
//! drones over Wi-Fi: the paper's figures 1 and 2, where the control algorithm runs on the main
//! computer or on external ones. The same flight core, controllers, height correction,
//! failsafes and console as `adis-fw`; what differs is in docs/host-control.md.
//!
//! This module turns the command line and an optional configuration file into one
//! [`drone_fw::runtime::Config`] per drone. The file is an `adis-fw` configuration (every key
//! means the same), which may list several drones:
//!
//! ```toml
//! controller = "hover"
//! [link]
//! key_file = "lab.key"
//! telemetry_to = ["127.0.0.1:5571"]
//! [[drones]]
//! address = "192.168.1.11"    # drone 1: id 1, marker 1, console on 127.0.0.1:2323, commands on :5572
//! [[drones]]
//! address = "192.168.1.12"    # drone 2: id 2, marker 2, console on 127.0.0.1:2324, commands on :5573
//! marker_ids = [7]
//! ```
//!
//! Drone `k` (from 0) of a list gets, unless its entry says otherwise, id `k + 1`, markers
//! `[id]` (what `adis sim --mocap-to` sends: its drone `k` carries marker `k + 1`), the console
//! and command ports of the file (or the defaults 127.0.0.1:2323, this computer only, and
//! 0.0.0.0:5572) plus `k`.
//! `[console] listen = "0.0.0.0:2323"` opens the consoles to other computers (they log in
//! from the lab key, as on the drone: docs/security.md).

use anyhow::{bail, Context, Result};
use drone_fw::runtime::Config;
use std::collections::HashSet;
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::PathBuf;
use toml::{Table, Value};

/// What the command line says.
#[derive(Debug, Clone, Default)]
pub struct FlyOptions {
    /// `--drone ADDR` (repeatable): each is one drone, at its standard ports.
    pub drones: Vec<String>,
    /// `--controller NAME`: started for every drone (overrides the file).
    pub controller: Option<String>,
    /// `--config FILE`.
    pub config: Option<PathBuf>,
    /// `--key FILE`: the lab key (overrides `link.key_file`).
    pub key: Option<PathBuf>,
    /// `--fixes-listen ADDR`: where position fixes arrive (overrides `link.fixes_listen`).
    pub fixes_listen: Option<String>,
    /// `--telemetry-to ADDR` (repeatable): added to `link.telemetry_to`.
    pub telemetry_to: Vec<String>,
}

/// Keys of a `[[drones]]` entry.
const ENTRY_KEYS: &[&str] = &[
    "address",
    "navdata_port",
    "at_port",
    "full_navdata",
    "drone_id",
    "marker_ids",
    "marker_height_m",
    "yaw_offset_rad",
    "controller",
    "console_listen",
    "commands_listen",
];

fn table<'a>(t: &'a mut Table, key: &str) -> Result<&'a mut Table> {
    match t
        .entry(key.to_string())
        .or_insert_with(|| Value::Table(Table::new()))
    {
        Value::Table(s) => Ok(s),
        _ => bail!("`{key}` must be a table ([{key}])"),
    }
}

fn get<'a>(t: &'a Table, section: &str, key: &str) -> Option<&'a Value> {
    t.get(section)
        .and_then(Value::as_table)
        .and_then(|s| s.get(key))
}

/// `addr` with its port plus `k`.
fn shifted(addr: &str, k: usize, what: &str) -> Result<String> {
    let a: SocketAddr = addr
        .to_socket_addrs()
        .with_context(|| format!("{what}: {addr:?} is not HOST:PORT"))?
        .next()
        .with_context(|| format!("{what}: {addr:?} resolves to nothing"))?;
    let port = u16::try_from(usize::from(a.port()) + k)
        .ok()
        .with_context(|| format!("{what}: port {} + {k} is beyond 65535", a.port()))?;
    Ok(SocketAddr::new(a.ip(), port).to_string())
}

fn str_of(v: &Value, what: &str) -> Result<String> {
    v.as_str()
        .map(str::to_string)
        .with_context(|| format!("{what} must be a string"))
}

/// One configuration per drone, validated as `adis-fw` validates its own, plus the checks a
/// fleet needs (distinct ids, markers, ports).
pub fn configs(o: &FlyOptions) -> Result<Vec<Config>> {
    let cwd = std::env::current_dir().context("current directory")?;
    let (mut base, dir) = match &o.config {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            let t: Table = toml::from_str(&text).with_context(|| format!("in {}", p.display()))?;
            let dir = p.parent().map_or(cwd.clone(), |d| cwd.join(d));
            (t, dir)
        }
        None => (Table::new(), cwd.clone()),
    };
    let listed = base.remove("drones");
    let entries: Vec<Table> = match (listed, o.drones.is_empty()) {
        (Some(_), false) => bail!(
            "drones given both with --drone and in the configuration's [[drones]]: give them in one place"
        ),
        (Some(Value::Array(a)), true) => a
            .into_iter()
            .enumerate()
            .map(|(k, v)| match v {
                Value::Table(t) => Ok(t),
                _ => bail!("drones[{k}] must be a table ([[drones]])"),
            })
            .collect::<Result<_>>()?,
        (Some(_), true) => bail!("`drones` must be a list of tables ([[drones]])"),
        (None, false) => o
            .drones
            .iter()
            .map(|a| {
                if a.parse::<SocketAddr>().is_ok() {
                    bail!(
                        "--drone {a}: give the drone's address without a port (its ports are 5554 and 5556; others go in --config as navdata_port and at_port)"
                    );
                }
                let mut t = Table::new();
                t.insert("address".into(), Value::String(a.clone()));
                Ok(t)
            })
            .collect::<Result<_>>()?,
        (None, true) if o.config.is_some() => vec![Table::new()],
        (None, true) => bail!("no drone: give --drone ADDR (repeatable) or --config FILE"),
    };
    if entries.is_empty() {
        bail!("the configuration's drone list is empty");
    }
    let n = entries.len();
    let single = n == 1;
    let mut out = Vec::new();
    for (k, e) in entries.into_iter().enumerate() {
        let ctx = || {
            if single {
                "drone".to_string()
            } else {
                format!("drones[{k}]")
            }
        };
        if let Some(bad) = e.keys().find(|key| !ENTRY_KEYS.contains(&key.as_str())) {
            bail!(
                "{}: unknown key `{bad}` (a drone entry has: {})",
                ctx(),
                ENTRY_KEYS.join(", ")
            );
        }
        let mut t = base.clone();
        let id = match e
            .get("drone_id")
            .or(if single { base.get("drone_id") } else { None })
        {
            Some(v) => v.clone(),
            None => Value::Integer(k as i64 + 1),
        };
        t.insert("drone_id".into(), id.clone());
        let markers =
            match e
                .get("marker_ids")
                .or(if single { base.get("marker_ids") } else { None })
            {
                Some(v) => v.clone(),
                None => Value::Array(vec![id.clone()]),
            };
        t.insert("marker_ids".into(), markers);
        for key in ["marker_height_m", "yaw_offset_rad", "controller"] {
            if let Some(v) = e.get(key) {
                t.insert(key.into(), v.clone());
            }
        }
        if let Some(c) = &o.controller {
            t.insert("controller".into(), Value::String(c.clone()));
        }
        {
            let d = table(&mut t, "drone")?;
            for key in ["address", "navdata_port", "at_port", "full_navdata"] {
                if let Some(v) = e.get(key) {
                    d.insert(key.into(), v.clone());
                }
            }
        }
        let console = match e.get("console_listen") {
            Some(v) => str_of(v, &format!("{}.console_listen", ctx()))?,
            None => {
                let b = match get(&base, "console", "listen") {
                    Some(v) => str_of(v, "console.listen")?,
                    // On a host computer the console stays on it unless configured.
                    None => "127.0.0.1:2323".into(),
                };
                shifted(&b, k, "console.listen")?
            }
        };
        table(&mut t, "console")?.insert("listen".into(), Value::String(console));
        let commands = match e.get("commands_listen") {
            Some(v) => str_of(v, &format!("{}.commands_listen", ctx()))?,
            None => {
                let b = match get(&base, "link", "commands_listen") {
                    Some(v) => str_of(v, "link.commands_listen")?,
                    None => format!("0.0.0.0:{}", navdata::link::COMMAND_PORT),
                };
                shifted(&b, k, "link.commands_listen")?
            }
        };
        let link = table(&mut t, "link")?;
        link.insert("commands_listen".into(), Value::String(commands));
        if let Some(key) = &o.key {
            link.insert(
                "key_file".into(),
                Value::String(cwd.join(key).display().to_string()),
            );
        }
        if !link.contains_key("key_file") {
            bail!("the lab key is missing: give --key FILE or link.key_file in --config");
        }
        if let Some(f) = &o.fixes_listen {
            link.insert("fixes_listen".into(), Value::String(f.clone()));
        }
        if !o.telemetry_to.is_empty() {
            let mut to = match link.get("telemetry_to") {
                Some(Value::Array(a)) => a.clone(),
                Some(_) => bail!("link.telemetry_to must be a list of addresses"),
                None => Vec::new(),
            };
            to.extend(o.telemetry_to.iter().map(|s| Value::String(s.clone())));
            link.insert("telemetry_to".into(), Value::Array(to));
        }
        let mut cfg = drone_fw::runtime::config::parse_table(t, &dir).with_context(ctx)?;
        cfg.label = "adis fly".into();
        cfg.console_banner = format!(
            "ADIS console on the host for drone {} ({}): type help",
            cfg.core.drone_id,
            cfg.at_addr.ip()
        );
        out.push(cfg);
    }
    check_fleet(&out)?;
    Ok(out)
}

fn check_fleet(cfgs: &[Config]) -> Result<()> {
    // The registry the run uses, and the run's own check of the boot controller (a name not
    // compiled in, one that panics when it starts), as `adis-fw --check-config` does.
    let registry = adis_controllers::registry();
    let (mut ids, mut markers, mut ports) = (HashSet::new(), HashSet::new(), HashSet::new());
    for c in cfgs {
        let id = c.core.drone_id;
        drone_fw::runtime::check(c, &registry)?;
        if !ids.insert(id) {
            bail!("two drones have the id {id}");
        }
        for m in &c.core.marker_ids {
            if !markers.insert(*m) {
                bail!("marker {m} is on two drones (drone {id} and another)");
            }
        }
        for (what, a) in [
            ("console", c.console_listen),
            ("commands", c.commands_listen),
        ] {
            if !ports.insert(a) {
                bail!("drone {id}: its {what} address {a} is taken by another drone");
            }
        }
    }
    Ok(())
}

/// One line per drone, for `adis fly --check-config` and the start-up log.
pub fn describe(c: &Config) -> String {
    format!(
        "drone {} markers {:?} at {} (navdata {}, AT {}), controller {}, fixes on {}, commands on {}, console on {}",
        c.core.drone_id,
        c.core.marker_ids,
        c.at_addr.ip(),
        c.navdata_addr,
        c.at_addr,
        c.controller.as_deref().unwrap_or("none"),
        c.fixes_listen,
        c.commands_listen,
        c.console_listen,
    )
}
