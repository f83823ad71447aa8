//! `adis-fw`: the ADIS onboard firmware.
//!
//! Runs on the drone (a static ARM binary in the USB chroot) or on any host for tests. A thin
//! main: the runtime (threads, sockets, console, link) is [`drone_fw::runtime`], which
//! `adis fly` runs on a host computer with the very same code; the controllers are this
//! crate's (`controllers.rs`), so a controller edit rebuilds this small crate and relinks.
//!
//! The command line is parsed by hand (no clap: the binary stays small on the drone).

use drone_fw::registry::Registry;
use drone_fw::runtime::{self, config, RuntimeError};

/// Exit status: the configuration or the command line is refused (nothing ran).
const EXIT_REFUSED: i32 = 2;
/// Exit status: the run started and failed (a socket that cannot be bound, ...).
const EXIT_FAILED: i32 = 1;

/// `e` with its causes, as `adis` (anyhow's `{:#}`) prints them.
fn chain(e: &dyn std::error::Error) -> String {
    let mut msg = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        msg.push_str(": ");
        msg.push_str(&c.to_string());
        cause = c.source();
    }
    msg
}

fn fail(msg: &str, code: i32) -> ! {
    eprintln!("adis-fw: error: {msg}");
    std::process::exit(code)
}

fn usage_error(msg: &str) -> ! {
    eprintln!("adis-fw: {msg}\nusage: adis-fw --config FILE | --check-config FILE | --version | --help\nTry 'adis-fw --help' for more information.");
    std::process::exit(EXIT_REFUSED)
}

/// The controllers this binary can start: the run's registry, built the same way for
/// `--check-config` and `--help`.
fn registry(announce: bool) -> Registry {
    let mut registry = adis_controllers::registry();
    // The controllers that exist to test the firmware (`test-panic`), only on request.
    if std::env::var_os("ADIS_FW_TEST_CONTROLLERS").is_some_and(|v| v == "1") {
        adis_controllers::register_testing(&mut registry);
        if announce {
            eprintln!("adis-fw: ADIS_FW_TEST_CONTROLLERS=1: the test controllers are compiled in and startable");
        }
    }
    registry
}

fn names(r: &Registry) -> String {
    r.list().map(|(n, _)| n).collect::<Vec<_>>().join(", ")
}

/// Levenshtein distance (for "did you mean").
fn distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = (prev + usize::from(ca != *cb)).min(row[j] + 1).min(cur + 1);
            prev = cur;
        }
    }
    row[b.len()]
}

/// What `--check-config` and the run say when the configuration is refused.
fn refusal(e: &RuntimeError, r: &Registry) -> String {
    match e {
        RuntimeError::UnknownController { name, .. } => {
            let mut msg = format!(
                "unknown controller {name:?} (key `controller`); this adis-fw has: {}",
                names(r)
            );
            let best = r
                .list()
                .map(|(n, _)| (distance(name, n), n))
                .min_by_key(|(d, _)| *d);
            if let Some((d, n)) = best {
                if d <= 2.max(name.len() / 3) {
                    msg.push_str(&format!("; did you mean {n:?}?"));
                }
            }
            msg
        }
        e => chain(e),
    }
}

fn help(r: &Registry) -> String {
    let mut controllers = String::new();
    for (n, about) in r.list() {
        controllers.push_str(&format!("    {n:<12} {about}\n"));
    }
    format!(
        "adis-fw {version}: the ADIS onboard firmware

Runs the ADIS flight core next to the drone's own program.elf (on the drone, in the USB
stick's chroot; or on any computer for tests): it talks navdata and AT commands to
program.elf, takes position fixes and commands from the lab over the ADIS link (sealed with
the lab key), runs the selected controller at 30 Hz with the failsafes, and serves the telnet
console (login from the lab key).

USAGE:
    adis-fw --config FILE          run with the configuration FILE (until killed)
    adis-fw --check-config FILE    check FILE as the run would, print a summary, exit
    adis-fw --version              print the version
    adis-fw --help                 print this help (-h also works)

OPTIONS:
    --config FILE        The TOML configuration to run with.
    --check-config FILE  Everything the run checks before it binds a socket: the TOML and its
                         keys, every value's range, the addresses (HOST:PORT, resolved), the
                         lab key file (readable, 64 hex digits) and the boot controller
                         (compiled in, starts). OK here means the run does not refuse the
                         file; it may still fail to bind an address that is taken or not this
                         computer's.
    -V, --version        Print `adis-fw VERSION`.
    -h, --help           Print this help.

LOGGING:
    Everything goes to standard error: the start line (drone, markers, addresses), link and
    console events, failsafes, errors. The stick's boot script appends it to
    /tmp/adis-fw.log on the drone (ADIS_FW_LOG sets another file).

CONFIGURATION (TOML; unknown keys are errors):
    drone_id = 1                 this drone's id (telemetry, the link's receiver id)
    marker_ids = [1]             the markers it carries (1 to 8)
    marker_height_m, yaw_offset_rad     marker above the altimeter; world yaw offset
    controller = \"hover\"         optional: started at boot (acts only in flight)
    [drone]          address, navdata_port, at_port, full_navdata     (program.elf)
    [link]           key_file (required; relative to FILE), fixes_listen,
                     commands_listen, telemetry_to
    [console]        listen, max_clients, auth_timeout_ms, idle_timeout_ms
    [failsafe]       fix_hover_ms, fix_land_ms, navdata_rerequest_ms, navdata_land_ms,
                     battery_land_percent, fix_max_delay_ms, fix_max_age_ms,
                     fix_phase_lock
    [limits]         euler_angle_max_rad, vz_max_m_s, yaw_rate_max_rad_s
    [flight_volume]  x_min_m, x_max_m, y_min_m, y_max_m, z_min_m, z_max_m
    Every key, its default and range: README.md (\"The onboard firmware and its console\") and
    drone-fw/src/runtime/config.rs (`cargo doc -p drone-fw`).

CONTROLLERS compiled in (`start NAME` on the console, or `controller = \"NAME\"`):
{controllers}
ENVIRONMENT:
    ADIS_FW_TEST_CONTROLLERS=1   also register the firmware's test controllers (test-*), for
                                 the image tests: listed above, startable

EXIT STATUS:
    0  --check-config: the configuration is OK; --version, --help
    1  the run failed (a socket that cannot be bound, a loop that failed)
    2  the command line or the configuration is refused (nothing ran)
",
        version = env!("CARGO_PKG_VERSION"),
    )
}

enum Mode {
    Run(String),
    Check(String),
}

fn parse(args: &[String]) -> Mode {
    let mut mode = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let (flag, inline) = match a.split_once('=') {
            Some((f, v)) if f.starts_with("--") => (f, Some(v.to_string())),
            _ => (a.as_str(), None),
        };
        match flag {
            "-h" | "--help" => {
                print!("{}", help(&registry(false)));
                std::process::exit(0)
            }
            "-V" | "--version" => {
                println!("adis-fw {}", env!("CARGO_PKG_VERSION"));
                std::process::exit(0)
            }
            "--config" | "--check-config" => {
                let Some(file) = inline.or_else(|| it.next().cloned()) else {
                    usage_error(&format!("{flag} needs a FILE"))
                };
                if mode.is_some() {
                    usage_error("give one of --config and --check-config, once");
                }
                mode = Some(if flag == "--config" {
                    Mode::Run(file)
                } else {
                    Mode::Check(file)
                });
            }
            _ if a.starts_with('-') => usage_error(&format!("unknown option {a:?}")),
            _ => usage_error(&format!("unexpected argument {a:?}")),
        }
    }
    mode.unwrap_or_else(|| usage_error("no --config FILE"))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mode = parse(&args);
    let (path, check) = match &mode {
        Mode::Run(p) => (p, false),
        Mode::Check(p) => (p, true),
    };
    let cfg = match config::load(std::path::Path::new(path)) {
        Ok(c) => c,
        Err(e) => fail(&chain(&e), EXIT_REFUSED),
    };
    let registry = registry(!check);
    // What the run refuses before it binds anything (the boot controller), checked the same way.
    if let Err(e) = runtime::check(&cfg, &registry) {
        fail(&refusal(&e, &registry), EXIT_REFUSED);
    }
    if check {
        println!(
            "configuration OK: drone {} markers {:?}, controller {}; program.elf at {}, fixes on {}, commands on {}, console on {}",
            cfg.core.drone_id,
            cfg.core.marker_ids,
            cfg.controller.as_deref().unwrap_or("(none at boot)"),
            cfg.navdata_addr.ip(),
            cfg.fixes_listen,
            cfg.commands_listen,
            cfg.console_listen,
        );
        return;
    }
    if let Err(e) = runtime::run(vec![cfg], &registry, runtime::Stop::never()) {
        fail(&chain(&e), EXIT_FAILED);
    }
}
