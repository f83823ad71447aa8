//! `adis-fw`: the ADIS onboard firmware.
//!
//! Runs on the drone (a static ARM binary in the USB chroot) or on any host for tests. A thin
//! main: the runtime (threads, sockets, console, link) is [`drone_fw::runtime`], which
//! `adis fly` runs on a host computer with the very same code; the controllers are this
//! crate's (`controllers.rs`), so a controller edit rebuilds this small crate and relinks.

use drone_fw::runtime::{self, config};

/// Prints `e` with its causes, as `adis` (anyhow's `{:#}`) does, and exits with 1.
fn fail(e: &dyn std::error::Error) -> ! {
    let mut msg = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        msg.push_str(": ");
        msg.push_str(&c.to_string());
        cause = c.source();
    }
    eprintln!("adis-fw: error: {msg}");
    std::process::exit(1)
}

fn usage() -> ! {
    eprintln!("usage: adis-fw --config FILE\n       adis-fw --check-config FILE   (validate and exit)\n       adis-fw --version");
    std::process::exit(2)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (path, check) = match args.as_slice() {
        [f, p] if f == "--config" => (p.clone(), false),
        [f, p] if f == "--check-config" => (p.clone(), true),
        [f] if f == "--version" => {
            println!("adis-fw {}", env!("CARGO_PKG_VERSION"));
            return;
        }
        _ => usage(),
    };
    let cfg = match config::load(std::path::Path::new(&path)) {
        Ok(c) => c,
        Err(e) => fail(&e),
    };
    if check {
        println!(
            "configuration OK: drone {} markers {:?}",
            cfg.core.drone_id, cfg.core.marker_ids
        );
        return;
    }
    let mut registry = adis_controllers::registry();
    // The controllers that exist to test the firmware (`test-panic`), only on request.
    if std::env::var_os("ADIS_FW_TEST_CONTROLLERS").is_some_and(|v| v == "1") {
        adis_controllers::register_testing(&mut registry);
        eprintln!("adis-fw: ADIS_FW_TEST_CONTROLLERS=1: the test controllers are compiled in and startable");
    }
    if let Err(e) = runtime::run(vec![cfg], &registry, runtime::Stop::never()) {
        fail(&e);
    }
}
