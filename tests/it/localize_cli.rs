//! `adis localize` from the command line: bad lab files get a clear error and a non-zero exit;
//! a good one, run against `adis sim`, tracks the simulated drones and streams their fixes.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::common;

use navdata::link::{self, LinkKey, Message};
use std::net::UdpSocket;
use std::process::Command;
use std::time::{Duration, Instant};

const KEY: &str = "5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e";

fn lab(dir: &std::path::Path, text: &str) -> std::path::PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("lab.key"), format!("{KEY}\n")).unwrap();
    let p = dir.join("lab.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn good(truth: &str, fixes_to: &str) -> String {
    format!(
        r#"[server]
key_file = "lab.key"
[[colour]]
name = "pink"
[[camera]]
id = 1
source = "synthetic"
floor_point_m = [0.0, 0.0]
height_m = 3.0
[[marker]]
id = 4
colour = "pink"
truth = "{truth}"
[[drone]]
id = 1
fixes_to = "{fixes_to}"
markers = [4]
"#
    )
}

fn localize(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(adis_tests::common::adis_bin())
        .arg("localize")
        .args(args)
        .arg("--no-log")
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn bad_lab_files_get_clear_errors() {
    let dir = std::env::temp_dir().join(format!("adis-localize-cli-{}", std::process::id()));
    let base = good("127.0.0.1:5560", "127.0.0.1:5570");
    let cases: Vec<(String, &str)> = vec![
        ("[server\n".into(), "lab.toml"),
        (
            base.replace("height_m = 3.0", "height_m = 3.0\nzoom = 2"),
            "unknown field `zoom`",
        ),
        (
            base.replace("height_m = 3.0", "height_m = -1.0"),
            "camera 1: height_m must be a positive number",
        ),
        (
            base.replace("127.0.0.1:5570", "drone-one"),
            "drone 1: fixes_to: \"drone-one\" is not an address",
        ),
        (
            base.replace("markers = [4]", "markers = [5]"),
            "drone 1: marker 5 is not declared",
        ),
        (
            base.replace("height_m = 3.0", "height_m = 3.0\n[tracker]\nmax_speed_m_s = -1"),
            "[tracker] max_speed_m_s must be a positive number, got -1",
        ),
        (
            base.replace("colour = \"pink\"\ntruth", "colour = \"blue\"\ntruth"),
            "marker 4: no colour named \"blue\"",
        ),
        (
            base.replace("source = \"synthetic\"", "source = \"webcam\""),
            "source \"webcam\": expected \"synthetic\", \"synthetic-depth\", \"kinect\", \"device\", \"files\", \"render\" or \"remote\"",
        ),
        (
            base.replace("key_file = \"lab.key\"", "key_file = \"nope.key\""),
            "nope.key",
        ),
        (
            base.replace("truth = \"127.0.0.1:5560\"\n", ""),
            "marker 4: synthetic and render cameras need",
        ),
        (
            base.replace("[server]\n", "[server]\nrate_hz = 0\n"),
            "[server] rate_hz must be above 0",
        ),
        (
            // Passed --check once, then panicked converting its period (1e300 s).
            base.replace("[server]\n", "[server]\nrate_hz = 1e-300\n"),
            "[server] rate_hz must be at least",
        ),
        (
            base.replace("[server]\n", "[server]\ntelemetry_listen = \"drones\"\n"),
            "[server] telemetry_listen: \"drones\" is not an address",
        ),
        (
            base.replace("markers = [4]", "markers = [4]\nmarker_height_m = 5.0"),
            "drone 1: marker_height_m must be -1..1 m, got 5",
        ),
    ];
    for (text, expected) in cases {
        let p = lab(&dir, &text);
        let (ok, _, err) = localize(&["--config", p.to_str().unwrap(), "--check"]);
        assert!(!ok, "accepted:\n{text}");
        assert!(err.contains(expected), "{expected:?} not in {err:?}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let (ok, _, err) = localize(&["--config", "/nonexistent/lab.toml"]);
    assert!(
        !ok && err.contains("cannot read /nonexistent/lab.toml"),
        "{err}"
    );
    std::fs::write(dir.join("lab.key"), "xyz\n").unwrap();
    std::fs::write(dir.join("lab.toml"), &base).unwrap();
    let (ok, _, err) = localize(&["--config", dir.join("lab.toml").to_str().unwrap()]);
    assert!(!ok && err.contains("link key"), "{err}");
    let p = lab(&dir, &base);
    let (ok, _, err) = localize(&["--config", p.to_str().unwrap(), "--duration=-3"]);
    assert!(
        !ok && err.contains("'--duration <DURATION>': must not be negative"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `good` with a second camera of `source` at `x_m`, and the first camera's source replaced.
fn two_cameras(first: &str, second: &str, x_m: f64) -> String {
    good("127.0.0.1:5560", "127.0.0.1:5570")
        .replace("source = \"synthetic\"", &format!("source = \"{first}\""))
        .replace(
            "[[marker]]",
            &format!(
                "[[camera]]\nid = 2\nsource = \"{second}\"\nfloor_point_m = [{x_m:.1}, 0.0]\nheight_m = 3.0\n[[marker]]"
            ),
        )
}

/// Cameras `a` and `b` whose geometry is fine: accepted, but for a real Kinect, which the
/// server does not read yet (its camera named).
fn assert_apart_ok(a: &str, b: &str, ok: bool, err: &str) {
    if a == "kinect" || b == "kinect" {
        let id = if a == "kinect" { 1 } else { 2 };
        let want = format!("camera {id}: source \"kinect\": real Kinects are not wired");
        assert!(!ok && err.contains(&want), "{a} + {b}: {err}");
    } else {
        assert!(ok, "{a} + {b} refused: {err}");
    }
}

#[test]
fn overlapping_depth_cameras_are_refused_with_the_reason() {
    let dir = std::env::temp_dir().join(format!("adis-localize-depth-{}", std::process::id()));
    // Footprints 3.84 m wide (3 m up, f 500 px, 640 px): 3 m apart they overlap, 5 m not.
    for (a, b) in [
        ("synthetic-depth", "synthetic-depth"),
        ("kinect", "kinect"),
        ("kinect", "synthetic-depth"),
    ] {
        let p = lab(&dir, &two_cameras(a, b, 3.0));
        let (ok, _, err) = localize(&["--config", p.to_str().unwrap(), "--check"]);
        assert!(!ok, "{a} + {b} accepted");
        for want in [
            "cameras 1 and 2: both are depth cameras",
            "footprints overlap",
            "infrared patterns would blind each other",
        ] {
            assert!(err.contains(want), "{want:?} not in {err:?}");
        }
        let p = lab(&dir, &two_cameras(a, b, 5.0));
        let (ok, _, err) = localize(&["--config", p.to_str().unwrap(), "--check"]);
        assert_apart_ok(a, b, ok, &err);
    }
    // A depth camera may overlap an RGB camera (only depth cameras project a pattern).
    for (a, b) in [("synthetic-depth", "synthetic"), ("synthetic", "kinect")] {
        let p = lab(&dir, &two_cameras(a, b, 3.0));
        let (ok, _, err) = localize(&["--config", p.to_str().unwrap(), "--check"]);
        assert_apart_ok(a, b, ok, &err);
    }
    // The server does not read real Kinects yet: the run and --check say so, naming the camera.
    let p = lab(
        &dir,
        &good("127.0.0.1:5560", "127.0.0.1:5570")
            .replace("source = \"synthetic\"", "source = \"kinect\""),
    );
    let runs: [&[&str]; 2] = [&["--duration", "1"], &["--check"]];
    for args in runs {
        let (ok, _, err) = localize(&[&["--config", p.to_str().unwrap()][..], args].concat());
        assert!(
            !ok && err.contains("camera 1: source \"kinect\": real Kinects are not wired"),
            "{args:?}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tracks_a_simulated_drone_and_streams_its_fixes() {
    let sim = common::Sim::start(&["--ip", "127.0.5.1"]);
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let dir = std::env::temp_dir().join(format!("adis-localize-run-{}", std::process::id()));
    // The drone's telemetry reaches the server too (its altitude; landed here).
    let p = lab(
        &dir,
        &good("127.0.5.1:5560", &rx.local_addr().unwrap().to_string()).replace(
            "[server]\n",
            "[server]\ntelemetry_listen = \"127.0.5.9:5578\"\n",
        ),
    );
    let mut child = Command::new(adis_tests::common::adis_bin())
        .args([
            "localize",
            "--config",
            p.to_str().unwrap(),
            "--duration",
            "3",
            "--json",
            "--status-every",
            "0",
            "--no-log",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let key = LinkKey::from_hex(KEY).unwrap();
    // The drone's fix socket: its link party has the drone's id.
    let mut receiver = adis::link_io::endpoint(&key, 1).unwrap();
    let mut fixes = Vec::new();
    let t0 = Instant::now();
    let tele = UdpSocket::bind("127.0.5.10:0").unwrap();
    let mut tele_tx = adis::link_io::LinkSocket::new(tele, &key, 1).unwrap();
    let mut sent_telemetry = 0;
    let telemetry_listen = "127.0.5.9:5578".parse().unwrap();
    let mut listening = false;
    // Until the server's run (3 s) ends, then what is still queued.
    loop {
        let running = child.try_wait().unwrap().is_none();
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "adis localize --duration 3 still running"
        );
        // The telemetry goes out once the server listens for it.
        listening = listening || common::udp_bound(telemetry_listen);
        if listening && sent_telemetry < 20 {
            let t = link::Telemetry {
                drone_id: 1,
                altitude_m: 0.0,
                ..link::Telemetry::default()
            };
            let mut out = [0u8; link::MAX_DATAGRAM];
            tele_tx
                .send_when_joined(
                    telemetry_listen,
                    link::ANY_RECEIVER,
                    &Message::Telemetry(t.clone()),
                    Duration::from_secs(5),
                )
                .unwrap();
            if sent_telemetry < 3 {
                // A forgery: another key.
                let h = link::Header::new(link::Kind::Telemetry, 1, 1, 1, 1, 900 + sent_telemetry);
                let n = link::seal(
                    &LinkKey::from_bytes([1; 32]),
                    &h,
                    &Message::Telemetry(t),
                    &mut out,
                )
                .unwrap();
                tele_tx.socket.send_to(&out[..n], telemetry_listen).unwrap();
            }
            sent_telemetry += 1;
        }
        match adis::link_io::receive_on(&rx, &mut receiver) {
            Some((_, Message::PositionFix(f), _)) => fixes.push((Instant::now(), f)),
            Some(_) => {}
            None if !running => break,
            None => {}
        }
    }
    let out = child.wait_with_output().unwrap();
    sim.stop();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stats: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // 90 cycles in 3 s on an idle machine (exactly: vclock_localize::virtual_localize_runs_
    // 30_cycles_a_second_with_a_fix_in_each); a loaded one runs fewer.
    assert!(stats["cycles"].as_u64().unwrap() >= 10, "{stats}");
    assert_eq!(stats["births"].as_u64(), Some(1), "{stats}");
    assert_eq!(
        (
            stats["telemetry"].as_u64(),
            stats["telemetry_rejected"].as_u64()
        ),
        (Some(20), Some(3)),
        "{stats}"
    );
    // Fixes once the track is confirmed (30 a second: vclock_localize), for marker 4, where
    // the drone is (landed at the origin, under the camera).
    assert!(fixes.len() >= 10, "{} fixes", fixes.len());
    for (_, f) in &fixes {
        assert_eq!(f.markers.len(), 1);
        let m = &f.markers[0];
        assert_eq!((m.marker_id, m.camera_id), (4, 1));
        assert!(
            m.position_world_m[0].abs() < 0.01 && m.position_world_m[1].abs() < 0.01,
            "{m:?}"
        );
        assert_eq!(
            (m.camera_height_m, m.camera_floor_point_m),
            (3.0, [0.0, 0.0])
        );
    }
    let span = fixes.last().unwrap().0 - fixes.first().unwrap().0;
    let rate = (fixes.len() - 1) as f64 / span.as_secs_f64();
    // Never faster than the 30 Hz cycle; the exact rate is the virtual clock's.
    assert!((5.0..=31.5).contains(&rate), "{rate} fixes/s");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--check` reports each overlap on the floor and at the drones' flight height, where a
/// flying marker can pass from one camera to the next (or, with none, where it cannot).
#[test]
fn check_reports_the_overlaps_at_flight_height() {
    let dir = std::env::temp_dir().join(format!("adis-localize-aloft-{}", std::process::id()));
    let two = |dx: f64| {
        format!(
            "[server]\nkey_file = \"lab.key\"\n[[colour]]\nname = \"pink\"\n\
             [[camera]]\nid = 1\nsource = \"synthetic\"\nfloor_point_m = [0.0, 0.0]\nheight_m = 3.0\nfocal_px = 500.0\nsize_px = [640, 480]\n\
             [[camera]]\nid = 2\nsource = \"synthetic\"\nfloor_point_m = [{dx}, 0.0]\nheight_m = 3.0\nfocal_px = 500.0\nsize_px = [640, 480]\n\
             [[marker]]\nid = 1\ncolour = \"pink\"\ntruth = \"127.0.0.1:5560\"\n"
        )
    };
    // 2.4 m apart: 1.44 m of overlap on the floor, 0.16 m at 1 m (footprints 3.84 m wide on
    // the floor, 2.56 m at 1 m).
    let p = lab(&dir, &two(2.4));
    let (ok, _, err) = localize(&["--config", p.to_str().unwrap(), "--check"]);
    assert!(ok, "{err}");
    let line = err
        .lines()
        .find(|l| l.contains("overlap cameras 1 and 2"))
        .unwrap();
    assert!(
        line.contains("1.44 m at its narrowest on the floor"),
        "{line}"
    );
    assert!(line.contains("0.16 m at its narrowest at 1.00 m"), "{line}");
    // 3 m apart: nothing in common at 1 m; at 0.5 m they meet again.
    let p = lab(&dir, &two(3.0));
    let (ok, _, err) = localize(&["--config", p.to_str().unwrap(), "--check"]);
    assert!(ok, "{err}");
    assert!(err.contains("none at 1.00 m: a drone crossing"), "{err}");
    let (_, _, err) = localize(&[
        "--config",
        p.to_str().unwrap(),
        "--check",
        "--flight-height-m",
        "0.5",
    ]);
    assert!(err.contains("at its narrowest at 0.50 m"), "{err}");
    let (ok, _, err) = localize(&[
        "--config",
        p.to_str().unwrap(),
        "--check",
        "--flight-height-m",
        "-1",
    ]);
    assert!(!ok && err.contains("--flight-height-m"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
