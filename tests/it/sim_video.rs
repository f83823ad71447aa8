//! The simulated drone's video on TCP 5555, read by decoders we did not write: PyAV (FFmpeg's
//! H.264 decoder) behind a PaVE reader of its own (tests/clients/pave_video_check.py), and the
//! npm `ar-drone` client's video path (its TcpVideoStream and PaVEParser,
//! tests/clients/node-ar-drone-video.js).
//!
//! Without target/pyclients (PyAV) or node and bench/node_modules the tests say SKIPPED and
//! pass, unless ADIS_REQUIRE_EXTERNAL=1.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::common::{self, require_external, Sim};
use serde_json::Value;
use std::process::Command;

fn u64s(v: &Value) -> Vec<u64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect()
}

/// Frames of the configured size, decoded, in order, with the rate the configuration asks:
/// 640 x 360 at 30 fps by default, then 1280 x 720 at 15 fps after `AT*CONFIG`.
#[test]
fn pyav_decodes_the_simulated_camera() {
    let py = common::repo_root().join("target/pyclients/bin/python");
    let ok = py.is_file()
        && Command::new(&py)
            .args(["-c", "import av, numpy"])
            .output()
            .is_ok_and(|o| o.status.success());
    if !require_external(ok, "PyAV (av) in the venv target/pyclients") {
        return;
    }
    let ip = "127.0.104.1";
    let sim = Sim::start(&["--ip", ip]);
    let out = Command::new(&py)
        .arg(common::repo_root().join("tests/clients/pave_video_check.py"))
        .args([ip, "5555", "5556", "30"])
        .output()
        .unwrap();
    let log = sim.stop();
    assert!(
        out.status.success(),
        "{}\n{log}",
        String::from_utf8_lossy(&out.stderr)
    );
    let phases = common::json_lines(out.stdout);
    for (p, (w, h), fps, n) in [
        (&phases[0], (640, 360), 30.0, 30),
        (&phases[1], (1280, 720), 15.0, 8),
    ] {
        let name = &p["phase"];
        assert!(p["errors"].as_array().unwrap().is_empty(), "{name}: {p}");
        assert_eq!(p["frames"], n, "{name}");
        assert!(
            p["sizes"]
                .as_array()
                .unwrap()
                .iter()
                .all(|s| *s == serde_json::json!([w, h])),
            "{name}: decoded sizes {}",
            p["sizes"]
        );
        // The picture is the frame the header names, in order (the counter drawn in it).
        let numbers = u64s(&p["pave_numbers"]);
        assert_eq!(u64s(&p["counters"]), numbers, "{name}");
        assert!(
            numbers.windows(2).all(|w| w[1] > w[0]),
            "{name}: {numbers:?}"
        );
        // The rate on the simulation's clock (frame numbers per timestamp, drops excluded).
        let ts = u64s(&p["timestamps_ms"]);
        let rate = (numbers[n - 1] - numbers[0]) as f64 / ((ts[n - 1] - ts[0]) as f64 * 1e-3);
        assert!(
            (rate - fps).abs() < 0.02 * fps,
            "{name}: {rate:.2} fps, configured {fps}"
        );
        // Frames a slow reader could not take were dropped, not queued (not asserted: the
        // machine's load decides).
        eprintln!(
            "{name}: {n} frames decoded of {} produced meanwhile",
            numbers[n - 1] - numbers[0] + 1
        );
        assert!(u64s(&p["codecs"]).iter().all(|c| *c == 4), "{name}: H.264");
        assert!(
            u64s(&p["frame_types"]).iter().all(|t| *t == 1),
            "{name}: IDR"
        );
        let first = &p["first_nal_types"][0];
        assert_eq!(
            *first,
            serde_json::json!([7, 8, 5]),
            "{name}: SPS, PPS, IDR slice"
        );
        let hd: Vec<u64> = (0..4).map(|i| p["headers"][i].as_u64().unwrap()).collect();
        assert!(hd[0] > 0 && hd[1] > 0, "{name}: SPS and PPS sizes {hd:?}");
        assert_eq!(hd[2..], [64, 2], "{name}: header size, version");
    }
    assert_eq!(phases[0]["headers"][4], serde_json::json!([640, 368]));
    assert!(log.contains("video connection from"), "{log}");
}

/// The npm `ar-drone` client's own PaVE parser takes the stream: signature, codec, sizes, frame
/// numbers, SPS first.
#[test]
fn node_ar_drone_parses_the_video_stream() {
    let module = common::repo_root().join("bench/node_modules/ar-drone");
    let node = Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !require_external(node && module.is_dir(), "node and the npm ar-drone package") {
        return;
    }
    // node-ar-drone connects to the drone's standard ports.
    let ip = "127.0.104.2";
    let sim = Sim::start(&["--ip", ip]);
    let out = Command::new("node")
        .arg(common::repo_root().join("tests/clients/node-ar-drone-video.js"))
        .args([ip, "20"])
        .output()
        .unwrap();
    let log = sim.stop();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    eprintln!("node ar-drone's PaVEParser saw: {seen}");
    assert!(
        seen["errors"].as_array().unwrap().is_empty(),
        "{seen}\n{log}"
    );
    assert_eq!(seen["frames"], 20);
    assert_eq!(seen["signatures"], serde_json::json!(["PaVE"]));
    assert_eq!(seen["codecs"], serde_json::json!([4]));
    assert_eq!(seen["sizes"], serde_json::json!(["640x360/640x368"]));
    assert_eq!(seen["frameTypes"], serde_json::json!([1]));
    assert_eq!(seen["headerSizes"], serde_json::json!([64]));
    assert_eq!(seen["startsWithSps"], 20);
    let n = u64s(&seen["numbers"]);
    assert!(n.windows(2).all(|w| w[1] > w[0]), "{n:?}");
}
