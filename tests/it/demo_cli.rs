//! `adis demo --headless --duration 15`: the whole simulated lab unattended (2 drones, 4
//! cameras, the localization server, one firmware per drone, the dashboard), in real time. It
//! must start, take off both drones through the dashboard's command path, fly them on the
//! server's fixes, land them, print its summary and write a flight log that `adis plot`
//! reads; with bounds a loaded machine cannot break. The flight goals and the figures of a
//! working lab (30 Hz fixes, centimetre errors, the goals met) are asserted on the virtual
//! clock, where they are exact: vlab_demo.rs. And bad options are refused with a message.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use std::process::Command;

/// The number after `key` in `line` (`key 12.5 cm` gives 12.5).
fn figure(line: &str, key: &str) -> f64 {
    let rest = &line[line
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} in {line:?}"))
        + key.len()..];
    rest.trim_start()
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .next()
        .unwrap()
        .parse()
        .unwrap_or_else(|_| panic!("a number after {key:?} in {line:?}"))
}

#[test]
fn headless_demo_starts_flies_lands_and_logs() {
    demo_checks();
}

fn demo_checks() {
    let dir = std::env::temp_dir().join(format!("adis-demo-log-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("demo.mcap");
    let out = Command::new(adis_tests::common::adis_bin())
        .args([
            "demo",
            "--headless",
            "--duration",
            "15",
            "--http",
            "127.0.0.1:0",
            "--net",
            "79",
            "--log",
        ])
        .arg(&log)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    // On a failure the log stays, for `adis plot` (its path is in the summary). Exit 0: every
    // goal met; 1: one missed (judged on this machine's clock: not this test's business, see
    // vlab_demo.rs); anything else is a crash.
    assert!(
        matches!(out.status.code(), Some(0 | 1)),
        "adis demo failed: {:?} (flight log kept: {})",
        out.status,
        log.display()
    );
    assert!(stdout.contains("take-off: both drones, through the dashboard's command path"));
    assert!(stdout.contains("dashboard: http://127.0.0.1:"));
    // A status line came while flying.
    assert!(stdout
        .lines()
        .any(|l| l.contains("drone 1 hover Flying") && l.contains("drone 2 figure8 Flying")));
    let line = |prefix: &str| {
        stdout
            .lines()
            .find(|l| l.starts_with(prefix))
            .unwrap_or_else(|| panic!("no line {prefix:?}"))
            .to_string()
    };
    let d1 = line("drone 1 (hover):");
    let d2 = line("drone 2 (figure8):");
    for d in [&d1, &d2] {
        // Fixes reached the monitor and the drone's estimate followed its truth (30 Hz, 3 and
        // 5 cm: vlab_demo.rs).
        assert!(figure(d, "fix rate") > 5.0, "{d}");
        assert!(figure(d, "fix error RMS") < 20.0, "{d}");
        assert!(figure(d, "onboard position error RMS") < 30.0, "{d}");
        assert!(d.contains(" over "), "{d}");
    }
    let loc = line("localization:");
    assert!(figure(&loc, "localization:") > 5.0, "{loc}");
    assert!(stdout.contains("result: "));
    check_log(&log, &stdout);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The demo's flight log: every kind of message, at the rates of the run, and `adis plot`
/// finds the same flights in it as the summary.
fn check_log(log: &std::path::Path, stdout: &str) {
    let bytes = std::fs::read(log).unwrap();
    let msgs = adis_flightlog::read(&bytes).unwrap();
    let count = |topic: &str| msgs.iter().filter(|m| m.topic == topic).count();
    let summary = stdout
        .lines()
        .find(|l| l.starts_with("flight log: "))
        .unwrap_or_else(|| panic!("no flight log line in the summary"));
    assert!(summary.contains(&log.display().to_string()), "{summary}");
    let n = |t: &str| figure(summary, t);
    assert_eq!(
        n(&format!("{} (", log.display())) as usize,
        msgs.len(),
        "{summary}"
    );
    // Fixes, telemetry of both drones, the ground truth (15 s at 30, 10 and 50 Hz on an idle
    // machine, take-off and landing around them: about 600, 200 and 1000; the counts at
    // their rates are the virtual clock's, vlab_demo.rs).
    let fixes = count("/fixes");
    assert!(fixes >= 100, "{fixes} fixes");
    for id in [1, 2] {
        let tel = count(&format!("/telemetry/drone-{id}"));
        assert!(tel >= 30, "drone {id}: {tel} telemetry messages");
        let truth = count(&format!("/truth/drone-{id}"));
        assert!(truth >= 150, "drone {id}: {truth} truth samples");
    }
    // Each drone got a set-point, a controller and a take-off, then a landing: at least 8
    // command datagrams, each answered.
    let (cmds, acks) = (count("/commands"), count("/command_acks"));
    assert!(cmds >= 8 && acks >= 8, "{cmds} commands, {acks} acks");
    let takeoffs = msgs
        .iter()
        .filter(|m| m.topic == "/commands" && m.value["action"] == "Takeoff")
        .count();
    assert!(takeoffs >= 2, "{takeoffs} take-offs");
    // Log times never go backwards by more than the queue's jitter between threads.
    let t: Vec<u64> = msgs.iter().map(|m| m.log_time_ns).collect();
    let span_s = (t.iter().max().unwrap() - t.iter().min().unwrap()) as f64 * 1e-9;
    assert!((15.0..90.0).contains(&span_s), "log spans {span_s} s");
    // adis plot reads it and finds both drones flying close to their targets.
    let plots = log.with_file_name("plots");
    let out = Command::new(adis_tests::common::adis_bin())
        .args(["plot", "--json", "--out"])
        .arg(&plots)
        .arg(log)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for id in ["1", "2"] {
        let e = v["rms_tracking_error_m"][id].as_f64().unwrap();
        assert!(e < 0.50, "drone {id}: RMS {e} m in the log");
    }
    assert!(plots.join("trajectories.png").is_file());
    // The drones' markers are drawn where the drones were: eq. 8 with their altitudes.
    assert_eq!(
        v["corrected_markers"],
        serde_json::json!({"1": 1, "2": 2}),
        "{v}"
    );
}

#[test]
fn bad_options_are_refused() {
    for (args, want) in [
        (&["--duration", "-3"][..], "--duration"),
        (&["--duration", "nan"][..], "--duration"),
        (&["--net", "0"][..], "--net"),
        (&["--net", "300"][..], "300"),
        (&["--http", "nowhere"][..], "--http"),
        (&["--status-every", "0"][..], "--status-every"),
        (
            &["--log", "/proc/adis-demo.mcap"][..],
            "cannot create the flight log",
        ),
        (&["--log", "x.mcap", "--no-log"][..], "--no-log"),
        // The virtual clock: no dashboard, no flight log, no idle lab; its network's options
        // only with it, and in range.
        (&["--virtual-clock", "--idle"][..], "--idle"),
        (&["--virtual-clock", "--log", "x.mcap"][..], "--log"),
        (&["--virtual-clock", "--http", "127.0.0.1:0"][..], "--http"),
        (&["--net-loss", "0.1"][..], "--virtual-clock"),
        (&["--virtual-clock", "--net-loss", "1.5"][..], "--net-loss"),
        (
            &["--virtual-clock", "--net-delay-ms", "-1"][..],
            "--net-delay-ms",
        ),
        (
            &["--virtual-clock", "--net-jitter-ms", "nan"][..],
            "--net-jitter-ms",
        ),
        (&["--virtual-clock", "--duration", "0"][..], "--duration"),
    ] {
        let out = Command::new(adis_tests::common::adis_bin())
            .arg("demo")
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} accepted");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn viz_refuses_what_it_cannot_serve() {
    let lab = concat!(env!("CARGO_MANIFEST_DIR"), "/../labs/sim-lab.toml");
    for (args, want) in [
        // labs/sim-lab.toml has no subscribers: no fixes would come.
        (vec!["--lab", lab], "subscribers"),
        (
            vec![
                "--lab",
                lab,
                "--fixes-listen",
                "127.0.0.1:0",
                "--commands",
                "9=127.0.0.1:5572",
            ],
            "no drone 9",
        ),
        (
            vec![
                "--lab",
                lab,
                "--fixes-listen",
                "127.0.0.1:0",
                "--commands",
                "1=nowhere",
            ],
            "HOST:PORT",
        ),
        (
            vec![
                "--lab",
                lab,
                "--fixes-listen",
                "127.0.0.1:0",
                "--sender-id",
                "5",
            ],
            "0x8000",
        ),
        (vec!["--lab", "/nonexistent/lab.toml"], "lab.toml"),
    ] {
        let out = Command::new(adis_tests::common::adis_bin())
            .arg("viz")
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} accepted");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn a_taken_firmware_port_is_reported_at_once() {
    let _taken = std::net::UdpSocket::bind("127.85.1.1:5572").unwrap();
    let t = std::time::Instant::now();
    let out = Command::new(adis_tests::common::adis_bin())
        .args([
            "demo",
            "--headless",
            "--duration",
            "20",
            "--http",
            "127.0.0.1:0",
            "--net",
            "85",
            "--no-log",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("cannot bind commands on 127.85.1.1:5572") && err.contains("--net"),
        "{err}"
    );
    assert!(
        t.elapsed() < std::time::Duration::from_secs(10),
        "{:?}",
        t.elapsed()
    );
}
