//! Flight logs end to end: the real `adis localize` against `adis sim` records its fixes into
//! the default log file, `adis record` records what a (stand-in) drone and the server send it,
//! and every log is read back three ways: the `mcap` crate directly, the reference Python
//! reader (PyPI `mcap`), and `adis plot`, whose PNGs are decoded and checked for drawing.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::common;

use navdata::link::{
    self, AckResult, Action, Command as LinkCommand, CommandAck, FlightPhase, LinkKey, MarkerFix,
    Message, PositionFix, Telemetry,
};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

const KEY: &str = "6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b6b";

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-flightlog-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("lab.key"), format!("{KEY}\n")).unwrap();
    d
}

fn adis(args: &[&str], cwd: &Path) -> Output {
    Command::new(adis_tests::common::adis_bin())
        .args(args)
        .current_dir(cwd)
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).to_string()
}

/// Every message of an MCAP file, read with the mcap crate alone: (topic, log time, JSON).
fn mcap_messages(path: &Path) -> Vec<(String, u64, serde_json::Value)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            assert_eq!(m.channel.message_encoding, "json");
            let schema = m
                .channel
                .schema
                .as_ref()
                .expect("every channel has a schema");
            assert_eq!(schema.encoding, "jsonschema");
            assert!(schema.name.starts_with("adis."), "{}", schema.name);
            serde_json::from_slice::<serde_json::Value>(&schema.data).unwrap();
            (
                m.channel.topic.clone(),
                m.log_time,
                serde_json::from_slice(&m.data).unwrap(),
            )
        })
        .collect()
}

/// What the reference Python reader sees, or None when the venv is missing (and allowed to be).
fn python_counts(path: &Path) -> Option<serde_json::Value> {
    let python = common::repo_root().join("target/pyclients/bin/python");
    let has = Command::new(&python)
        .args(["-c", "import mcap.reader"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !common::require_external(has, "the PyPI mcap reader in target/pyclients") {
        return None;
    }
    let out = Command::new(&python)
        .arg(common::repo_root().join("tests/clients/mcap_counts.py"))
        .arg(path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

/// Decodes a PNG and returns (width, height, pixels that are not white, pixels close to `rgb`).
fn png_stats(path: &Path, rgb: [u8; 3]) -> (u32, u32, usize, usize) {
    let img = image::open(path).unwrap().to_rgb8();
    let (mut drawn, mut near) = (0, 0);
    for p in img.pixels() {
        if p.0 != [255, 255, 255] {
            drawn += 1;
        }
        if p.0.iter().zip(rgb).all(|(a, b)| a.abs_diff(b) < 12) {
            near += 1;
        }
    }
    (img.width(), img.height(), drawn, near)
}

/// plotters' Palette99: the first two series colours.
const FIRST: [u8; 3] = [230, 25, 75];
const SECOND: [u8; 3] = [60, 180, 75];

fn plot(log: &Path, out: &Path) -> serde_json::Value {
    let o = adis(
        &[
            "plot",
            log.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--json",
        ],
        Path::new("/"),
    );
    assert!(o.status.success(), "{}", text(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn localize_records_its_fixes_by_default_and_three_readers_agree() {
    let sim = common::Sim::start(&["--ip", "127.0.7.1"]);
    let dir = tmp("localize");
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let lab = format!(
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
truth = "127.0.7.1:5560"
[[drone]]
id = 1
fixes_to = "{}"
markers = [4]
"#,
        rx.local_addr().unwrap()
    );
    std::fs::write(dir.join("lab.toml"), lab).unwrap();
    // No --log: the default, a dated file under ./logs/.
    let out = adis(
        &[
            "localize",
            "--config",
            "lab.toml",
            "--duration",
            "3",
            "--json",
            "--status-every",
            "0",
        ],
        &dir,
    );
    sim.stop();
    let err = text(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("recording the fixes to logs/localize-"),
        "{err}"
    );
    let logs: Vec<PathBuf> = std::fs::read_dir(dir.join("logs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(logs.len(), 1, "{logs:?}");
    let log = &logs[0];
    let name = log.file_name().unwrap().to_str().unwrap();
    assert!(
        name.starts_with("localize-20") && name.ends_with(".mcap") && name.len() == 29,
        "{name}"
    );
    let stats: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();

    // 1. The mcap crate.
    let all = mcap_messages(log);
    // First which drone carries which marker (for `adis plot`'s eq. 8), then the fixes.
    assert_eq!(all[0].0, "/carriers", "{:?}", all[0]);
    assert_eq!(
        all[0].2,
        serde_json::json!({"drones": [{"drone_id": 1, "marker_ids": [4]}]})
    );
    let msgs: Vec<_> = all.into_iter().skip(1).collect();
    let n = msgs.len();
    assert!(
        err.contains(&format!("({} messages: /carriers 1, /fixes {n})", n + 1)),
        "{err}"
    );
    // 3 s of 30 Hz cycles (90, a fix in each once the track is confirmed, exactly:
    // vclock_localize); a loaded machine runs fewer.
    assert!(n >= 10, "{n} fixes");
    assert!(n as u64 <= stats["cycles"].as_u64().unwrap(), "{n} {stats}");
    assert!(msgs.iter().all(|m| m.0 == "/fixes"));
    assert!(
        msgs.windows(2).all(|w| w[1].1 > w[0].1),
        "log times increase"
    );
    let span_s = (msgs[n - 1].1 - msgs[0].1) as f64 * 1e-9;
    assert!((0.5..3.1).contains(&span_s), "{span_s} s");
    let now_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    assert!(
        now_ns - msgs[0].1 < 60_000_000_000,
        "log times are wall-clock ns"
    );
    for (_, _, v) in &msgs {
        let m = &v["markers"][0];
        assert_eq!(m["marker_id"], 4);
        assert!(
            m["position_world_m"][0].as_f64().unwrap().abs() < 0.01,
            "{v}"
        );
        assert_eq!(v["sender"], 1, "the lab file's default sender id");
        // Where the fix came from: the frame of its newest measurement.
        let f = &m["frame"];
        assert_eq!(f["camera_id"], 1, "{v}");
        assert_eq!(f["capture_time_us"], m["timestamp_us"], "{v}");
    }
    let frames: Vec<u64> = msgs
        .iter()
        .map(|(_, _, v)| v["markers"][0]["frame"]["index"].as_u64().unwrap())
        .collect();
    assert!(frames.windows(2).all(|w| w[1] > w[0]), "{frames:?}");
    // The status line counts what went to the log.
    assert_eq!(stats["logged_fixes"].as_u64().unwrap(), n as u64, "{stats}");

    // 2. The reference Python reader.
    if let Some(py) = python_counts(log) {
        let f = &py["topics"]["/fixes"];
        assert_eq!(f["count"], n, "{py}");
        assert_eq!(f["schema"], "adis.PositionFix");
        assert_eq!(f["schema_encoding"], "jsonschema");
        assert_eq!(f["message_encoding"], "json");
        assert_eq!(f["all_json"], true);
        assert_eq!(f["time_increasing"], true);
        assert_eq!(py["statistics_message_count"], n + 1);
        assert_eq!(py["metadata"]["adis"]["program"], "localize");
        assert_eq!(py["topics"].as_object().unwrap().len(), 2);
        assert_eq!(py["topics"]["/carriers"]["schema"], "adis.Carriers");
    }

    // 3. adis plot.
    let plots = dir.join("plots");
    let s = plot(log, &plots);
    assert_eq!(s["messages"], n + 1);
    assert_eq!(s["markers"]["4"], n);
    let rate = s["mean_fix_rate_hz"]["4"].as_f64().unwrap();
    assert!((5.0..31.5).contains(&rate), "{rate} Hz");
    assert_eq!(
        s["files"],
        serde_json::json!([
            plots.join("trajectories.png").display().to_string(),
            plots.join("fix_rate.png").display().to_string()
        ])
    );
    for f in ["trajectories.png", "fix_rate.png"] {
        let (w, h, drawn, near) = png_stats(&plots.join(f), FIRST);
        assert_eq!((w, h), (1000, 800), "{f}");
        assert!(drawn > 10_000, "{f}: {drawn} pixels drawn");
        assert!(near > 50, "{f}: {near} pixels of the marker's colour");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn record_logs_telemetry_fixes_and_commands_and_plot_measures_the_error() {
    let dir = tmp("record");
    let (tele_port, fix_port) = (free_port(), free_port());
    let log = dir.join("run.mcap");
    let mut child = Command::new(adis_tests::common::adis_bin())
        .args([
            "record",
            "--listen",
            &format!("127.0.0.1:{tele_port}"),
            "--listen",
            &format!("127.0.0.1:{fix_port}"),
            "--key",
            dir.join("lab.key").to_str().unwrap(),
            "--out",
            log.to_str().unwrap(),
            // A status line after each datagram taken in (its counts, to wait for).
            "--status-every",
            "1e-9",
        ])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let said = common::Lines::spawn(child.stderr.take().unwrap());
    // It says so once both sockets are bound.
    said.wait_for("adis record to listen", common::WAIT, |t| {
        t.contains("record: listening on")
    });
    let key = LinkKey::from_hex(KEY).unwrap();
    // Each sender is a link party asking the recorder for a session (its first message waits
    // for the Welcome).
    let party = |id: u16| {
        adis::link_io::LinkSocket::new(UdpSocket::bind("127.0.0.1:0").unwrap(), &key, id).unwrap()
    };
    let (mut drone, mut server) = (party(3), party(1));
    let send = |s: &mut adis::link_io::LinkSocket, m: &Message, port: u16, _: &LinkKey| {
        let to = std::net::SocketAddr::from(([127, 0, 0, 1], port));
        s.send_when_joined(to, link::ANY_RECEIVER, m, Duration::from_secs(5))
            .unwrap();
        s.last_sent().to_vec()
    };
    // 60 telemetry messages of drone 3 flying a circle 0.1 m off its set-point, then 5 landed.
    for k in 0..60 {
        let a = k as f32 * 0.1;
        let sp = [a.cos(), a.sin(), 1.0];
        let t = Telemetry {
            drone_id: 3,
            time_us: k * 33_333,
            setpoint_world_m: sp,
            position_world_m: [sp[0] + 0.06, sp[1] + 0.08, 1.0],
            phase: FlightPhase::Flying,
            ..Telemetry::default()
        };
        send(&mut drone, &Message::Telemetry(t), tele_port, &key);
        if k % 12 == 0 {
            let mut f = PositionFix::default();
            f.markers
                .push(MarkerFix {
                    marker_id: 1,
                    position_world_m: [sp[0] + 0.06, sp[1] + 0.08, 1.0],
                    ..MarkerFix::default()
                })
                .unwrap();
            send(&mut server, &Message::PositionFix(f), fix_port, &key);
        }
        // The stand-in drone's pace (the log's receive times are the flight's time axis).
        std::thread::sleep(Duration::from_millis(10));
    }
    // Landed after the flight, 1 m under the set-point: not part of the flight's error.
    for k in 0..5 {
        let t = Telemetry {
            drone_id: 3,
            time_us: 2_000_000 + k * 33_333,
            setpoint_world_m: [0.0, 0.0, 1.0],
            position_world_m: [0.0, 0.0, 0.0],
            phase: FlightPhase::Landed,
            ..Telemetry::default()
        };
        send(&mut drone, &Message::Telemetry(t), tele_port, &key);
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut host = party(50);
    let cmd = send(
        &mut host,
        &Message::Command(LinkCommand {
            id: 7,
            action: Action::Takeoff,
        }),
        tele_port,
        &key,
    );
    // Rejected: a wrong key (3 times), a replay, and an ack the recorder asked nothing for.
    let wrong = LinkKey::from_hex(&KEY.replace('6', "7")).unwrap();
    let mut out = [0u8; link::MAX_DATAGRAM];
    for k in 0..3 {
        let h = link::Header::new(link::Kind::Command, 9, 0x8200, 1, 1, k + 1);
        let msg = Message::Command(LinkCommand {
            id: 1,
            action: Action::Emergency,
        });
        let n = link::seal(&wrong, &h, &msg, &mut out).unwrap();
        host.socket
            .send_to(&out[..n], ("127.0.0.1", tele_port))
            .unwrap();
    }
    host.socket.send_to(&cmd, ("127.0.0.1", tele_port)).unwrap();
    let ack = Message::CommandAck(CommandAck {
        id: 7,
        result: AckResult::Ok,
    });
    let h = link::Header::new(link::Kind::CommandAck, 3, 0x8200, 1, 1, 1);
    let n = link::seal(&key, &h, &ack, &mut out).unwrap();
    drone
        .socket
        .send_to(&out[..n], ("127.0.0.1", tele_port))
        .unwrap();
    // Until the recorder has taken in all 76 datagrams: a status line with every count.
    said.wait_for(
        "adis record to take in the 76 datagrams (and the handshakes)",
        common::WAIT,
        |t| {
            t.lines().any(|l| {
                [
                    "\"/telemetry/drone-3\": 65",
                    "\"/fixes\": 5",
                    "\"/commands\": 1",
                    "}, 5 datagrams rejected",
                ]
                .iter()
                .all(|w| l.contains(w))
            })
        },
    );
    // No --duration: SIGTERM ends the recording, and the log is finished (the Python reader
    // checks its summary below).
    assert!(Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap()
        .success());

    let status = child.wait().unwrap();
    let err = said.finish();
    assert!(status.success(), "{err}");
    // The summary at the end (the status lines say it too, after the counts).
    assert!(
        err.lines()
            .any(|l| l.starts_with("record: 5 datagrams rejected")),
        "{err}"
    );
    assert!(
        err.contains(&format!("flight log: {}", log.display())),
        "{err}"
    );
    let msgs = mcap_messages(&log);
    let count = |t: &str| msgs.iter().filter(|m| m.0 == t).count();
    assert_eq!(count("/telemetry/drone-3"), 65, "{err}");
    assert_eq!(count("/fixes"), 5);
    assert_eq!(count("/commands"), 1);
    assert_eq!(count("/command_acks"), 0);
    assert_eq!(msgs.len(), 71);
    assert!(msgs.windows(2).all(|w| w[1].1 >= w[0].1));
    let cmd = msgs.iter().find(|m| m.0 == "/commands").unwrap();
    assert_eq!(cmd.2["action"], "Takeoff");
    assert_eq!(cmd.2["sender"], 50);
    assert_eq!(
        cmd.2["receiver"], 0x8200,
        "the recorder's id, bound under the MAC"
    );

    if let Some(py) = python_counts(&log) {
        for (t, n) in [("/telemetry/drone-3", 65), ("/fixes", 5), ("/commands", 1)] {
            assert_eq!(py["topics"][t]["count"], n, "{t}: {py}");
            assert_eq!(py["topics"][t]["all_json"], true);
            assert_eq!(py["topics"][t]["time_increasing"], true);
        }
        assert_eq!(
            py["topics"]["/telemetry/drone-3"]["schema"],
            "adis.Telemetry"
        );
        assert_eq!(py["metadata"]["adis"]["program"], "record");
        assert_eq!(py["statistics_message_count"], 71, "the summary is written");
    }

    let plots = dir.join("plots");
    let s = plot(&log, &plots);
    let rms = s["rms_tracking_error_m"]["3"].as_f64().unwrap();
    assert_eq!(s["tracking_target"]["3"], "setpoint");
    assert!(
        (rms - 0.1).abs() < 1e-4,
        "RMS {rms} m, flown 0.1 m off (landed samples excluded)"
    );
    assert_eq!(s["drones"]["3"], 65);
    let files = s["files"].as_array().unwrap();
    assert_eq!(files.len(), 3, "{s}");
    let (w, h, drawn, near) = png_stats(&plots.join("tracking_error.png"), SECOND);
    assert_eq!((w, h), (1000, 800));
    assert!(
        drawn > 10_000 && near > 100,
        "{drawn} drawn, {near} of the drone's colour"
    );
    let (_, _, with_text, near) = png_stats(&plots.join("trajectories.png"), SECOND);
    assert!(near > 200, "{near} pixels of the drone's track");
    // Without a font: the same figures, without their labels, and a warning.
    let bare = dir.join("bare");
    let o = Command::new(adis_tests::common::adis_bin())
        .args([
            "plot",
            log.to_str().unwrap(),
            "--out",
            bare.to_str().unwrap(),
        ])
        .env("ADIS_FONT", "/nonexistent.ttf")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains("no font"), "{}", text(&o.stderr));
    let (w, h, without_text, near) = png_stats(&bare.join("trajectories.png"), SECOND);
    assert!((w, h) == (1000, 800) && near > 200, "{near}");
    assert!(
        with_text > without_text + 2_000,
        "labels: {with_text} pixels drawn with text, {without_text} without"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_gets_clear_errors() {
    let dir = tmp("bad");
    let root = Path::new("/");
    let check = |args: &[&str], expected: &str| {
        let o = adis(args, root);
        let e = text(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(e.contains(expected), "{expected:?} not in {e:?}");
        assert!(!e.contains("panicked"), "{e}");
    };
    check(
        &["plot", "/nonexistent/run.mcap"],
        "cannot read /nonexistent/run.mcap",
    );
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, "this is not a flight log").unwrap();
    check(&["plot", junk.to_str().unwrap()], "not an MCAP file");
    // An empty log: recorded, but nothing arrived.
    let empty = dir.join("empty.mcap");
    let port = free_port().to_string();
    let o = adis(
        &[
            "record",
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--key",
            dir.join("lab.key").to_str().unwrap(),
            "--out",
            empty.to_str().unwrap(),
            "--duration",
            "0.3",
        ],
        root,
    );
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        text(&o.stderr).contains("(0 messages"),
        "{}",
        text(&o.stderr)
    );
    check(&["plot", empty.to_str().unwrap()], "nothing to plot");
    // A damaged log: the reader reports it, or keeps what came before the damage.
    let bytes = std::fs::read(&empty).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 20]).unwrap();
    let o = adis(&["plot", cut.to_str().unwrap()], root);
    assert!(
        !o.status.success() && !text(&o.stderr).contains("panicked"),
        "{}",
        text(&o.stderr)
    );
    // Found by the fuzz target flightlog_read: a Metadata record whose string length says
    // 2.8 GB made mcap's record parser reserve it and abort. Under a 1 GiB address-space limit
    // the old reader died with "memory allocation of 2835349511 bytes failed".
    let fixture = common::repo_root().join("host-sdk/tests/fixtures/fuzz-oom-metadata.mcap");
    let has_prlimit = Command::new("prlimit").arg("--version").output().is_ok();
    if common::require_external(has_prlimit, "prlimit (util-linux)") {
        let o = Command::new("prlimit")
            .args(["--as=1073741824", adis_tests::common::adis_bin(), "plot"])
            .arg(&fixture)
            .args(["--out", dir.join("oom").to_str().unwrap()])
            .output()
            .unwrap();
        let e = text(&o.stderr);
        assert!(
            !o.status.success() && o.status.code() == Some(1),
            "{:?}: {e}",
            o.status
        );
        assert!(
            !e.contains("memory allocation") && e.starts_with("error: "),
            "{e}"
        );
    }
    std::fs::write(dir.join("bad.key"), "not hex\n").unwrap();
    check(
        &[
            "record",
            "--listen",
            "127.0.0.1:0",
            "--key",
            dir.join("bad.key").to_str().unwrap(),
        ],
        "64 hex digits expected",
    );
    check(
        &[
            "record",
            "--listen",
            "127.0.0.1:0",
            "--key",
            "/nonexistent.key",
        ],
        "cannot read the lab key /nonexistent.key",
    );
    check(
        &[
            "record",
            "--listen",
            "127.0.0.1:0",
            "--key",
            dir.join("lab.key").to_str().unwrap(),
            "--out",
            "/proc/adis/x.mcap",
            "--duration",
            "1",
        ],
        "cannot create the log directory /proc/adis",
    );
    let _ = std::fs::remove_dir_all(&dir);
}
