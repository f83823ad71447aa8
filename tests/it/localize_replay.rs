//! Recorded cameras end to end: frames rendered with `adis render` (which writes their
//! timestamps.txt) replayed by `adis localize` as fast as possible, every frame used, the run
//! ending with the recordings, and recording them again (`--record-frames`) with one origin;
//! and `adis camera --record` writing a folder that holds the same frames and capture times
//! as the recording it replayed.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::common;
use adis_vision::frame::{image_paths, read_image};
use adis_vision::stamp::{parse_timestamps, TIMESTAMPS_FILE};
use navdata::link::{LinkKey, Message};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const KEY: &str = "5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e";

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-it-replay-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("lab.key"), format!("{KEY}\n")).unwrap();
    let labs = common::repo_root().join("labs");
    for f in ["sim-cam1.toml", "sim-cam2.toml", "replay-scenario.toml"] {
        std::fs::copy(labs.join(f), d.join(f)).unwrap();
    }
    d
}

/// Runs `adis ARGS` to its end (killed after `limit`: a run that does not end fails).
fn run(args: &[&str], limit: Duration) -> Output {
    let mut child = Command::new(common::adis_bin())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "adis {args:?} did not end in {limit:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn render(d: &Path, cam: &str, out: &str, frames: u32, rate_hz: f64, start_s: f64) {
    let o = run(
        &[
            "render",
            "--camera",
            d.join(cam).to_str().unwrap(),
            "--scenario",
            d.join("replay-scenario.toml").to_str().unwrap(),
            "--frames",
            &frames.to_string(),
            "--rate-hz",
            &rate_hz.to_string(),
            "--start-s",
            &start_s.to_string(),
            "--out",
            d.join(out).to_str().unwrap(),
        ],
        Duration::from_secs(120),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn times(folder: &Path) -> Vec<Duration> {
    let n = image_paths(folder).unwrap().len();
    parse_timestamps(
        &std::fs::read_to_string(folder.join(TIMESTAMPS_FILE)).unwrap(),
        n,
    )
    .unwrap()
}

/// The lab of the two recordings `rec/cam1` (30 fps) and `rec/cam2` (25 fps), with `server`
/// lines added to its `[server]` table.
fn replay_lab_toml(server: &str) -> String {
    format!(
        r#"[server]
{server}
key_file = "lab.key"
[[colour]]
name = "pink"
[[camera]]
id = 1
source = "files"
camera = "sim-cam1.toml"
files = "rec/cam1"
rate_hz = 30
[[camera]]
id = 2
source = "files"
camera = "sim-cam2.toml"
files = "rec/cam2"
rate_hz = 25
[[marker]]
id = 1
colour = "pink"
start_m = [-2.0, 0.3]
[[marker]]
id = 2
colour = "pink"
start_m = [2.2, -0.4]
"#
    )
}

#[test]
fn a_recorded_lab_replays_every_frame_as_fast_as_possible_and_ends_with_it() {
    let d = dir("lab");
    render(&d, "sim-cam1.toml", "rec/cam1", 12, 30.0, 0.0);
    render(&d, "sim-cam2.toml", "rec/cam2", 10, 25.0, 0.013);
    // adis render wrote each frame's simulated time.
    assert_eq!(times(&d.join("rec/cam2"))[1], Duration::from_millis(53));
    let sub = UdpSocket::bind("127.0.72.1:0").unwrap();
    let sub_addr = sub.local_addr().unwrap();
    let sub = adis_tests::lab::LinkListener::spawn(sub, &LinkKey::from_hex(KEY).unwrap(), 0x8005);
    std::fs::write(
        d.join("lab.toml"),
        replay_lab_toml(&format!("subscribers = [\"{sub_addr}\"]")),
    )
    .unwrap();
    let lab = d.join("lab.toml");
    let recorded = d.join("again");
    let out = run(
        &[
            "localize",
            "--config",
            lab.to_str().unwrap(),
            "--replay-speed",
            "max",
            "--json",
            "--status-every",
            "0",
            "--no-log",
            "--record-frames",
            recorded.to_str().unwrap(),
        ],
        Duration::from_secs(120),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let stats: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // Every frame of both recordings reached the server; none was dropped (a replay waits).
    assert_eq!(stats["frames"], serde_json::json!([12, 10]), "{stats}");
    // The ticks' grid starts with the replay, not when the server's loop noticed it (a few ms
    // later, more on a loaded machine: the ticks then moved against the capture times).
    assert_eq!(stats["grid_start_us"], 0, "{stats}");
    assert_eq!(
        stats["frames_dropped"],
        serde_json::json!([0, 0]),
        "{stats}"
    );
    // The markers were tracked where the recording had them.
    let mut seen = [0usize; 2];
    for (_, m) in sub.stop() {
        if let Message::PositionFix(f) = m {
            for m in &f.markers {
                let p = m.position_world_m;
                match m.marker_id {
                    1 => {
                        assert!(
                            (-2.05..-1.75).contains(&p[0]) && (p[1] - 0.3).abs() < 0.05,
                            "{m:?}"
                        );
                        seen[0] += 1;
                    }
                    2 => {
                        assert!(
                            (2.0..2.25).contains(&p[0]) && (p[1] + 0.4).abs() < 0.05,
                            "{m:?}"
                        );
                        seen[1] += 1;
                    }
                    other => panic!("marker {other}: {m:?}"),
                }
            }
        }
    }
    assert!(
        seen[0] > 0 && seen[1] > 0,
        "fixes per marker {seen:?}; {err}"
    );
    // What the server recorded (--record-frames): every frame of both cameras, at the same
    // times from one origin (camera 1's first frame, 0 s), so camera 2 stays 13 ms out of
    // phase.
    assert_eq!(
        stats["record"]["written"],
        serde_json::json!([12, 10]),
        "{stats}"
    );
    assert_eq!(
        stats["record"]["dropped"],
        serde_json::json!([0, 0]),
        "{stats}"
    );
    for (id, src) in [(1, "rec/cam1"), (2, "rec/cam2")] {
        let got = recorded.join(format!("cam{id}"));
        assert_eq!(times(&got), times(&d.join(src)), "camera {id}");
        let (a, b) = (
            image_paths(&d.join(src)).unwrap(),
            image_paths(&got).unwrap(),
        );
        assert_eq!(a.len(), b.len());
        for (a, b) in a.iter().zip(&b) {
            assert_eq!(
                read_image(a).unwrap(),
                read_image(b).unwrap(),
                "{}",
                b.display()
            );
        }
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// `adis camera` replaying `d/src` as fast as it can and recording it into `d/rec`: its
/// configuration file, the recording's folder and its output.
fn node_records(d: &Path) -> (PathBuf, PathBuf, Output) {
    let node = d.join("node.toml");
    // Nothing listens at the server's address: the node counts its send errors and goes on.
    let port = UdpSocket::bind("127.0.72.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    std::fs::write(
        &node,
        format!(
            "[node]\ncamera_id = 1\nkey_file = \"lab.key\"\nserver = \"127.0.72.1:{port}\"\n[camera]\nsource = \"files\"\ncamera = \"sim-cam1.toml\"\nfiles = \"src\"\n[[colour]]\nname = \"pink\"\n"
        ),
    )
    .unwrap();
    let rec = d.join("rec");
    let out = run(
        &[
            "camera",
            "--config",
            node.to_str().unwrap(),
            "--record",
            rec.to_str().unwrap(),
            "--replay-speed",
            "max",
            "--json",
            "--status-every",
            "0",
        ],
        Duration::from_secs(120),
    );
    (node, rec, out)
}

#[test]
fn a_camera_node_records_the_frames_and_capture_times_it_replays() {
    let d = dir("record");
    render(&d, "sim-cam1.toml", "src", 8, 20.0, 0.5);
    let (node, rec, out) = node_records(&d);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let stats: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(stats["frames"], 8, "{stats}");
    assert_eq!(
        stats["record"]["written"],
        serde_json::json!([8]),
        "{stats}"
    );
    assert_eq!(
        stats["record"]["dropped"],
        serde_json::json!([0]),
        "{stats}"
    );
    // The same frames, at the same capture times from the recording's first frame.
    let src = image_paths(&d.join("src")).unwrap();
    let got = image_paths(&rec).unwrap();
    assert_eq!(got.len(), 8);
    for (a, b) in src.iter().zip(&got) {
        assert_eq!(
            read_image(a).unwrap(),
            read_image(b).unwrap(),
            "{}",
            b.display()
        );
    }
    let t_src = times(&d.join("src"));
    let want: Vec<Duration> = t_src.iter().map(|t| *t - t_src[0]).collect();
    assert_eq!(times(&rec), want);
    assert_eq!(want[1], Duration::from_millis(50));
    // Recording into it again is refused: it holds a recording.
    let again = run(
        &[
            "camera",
            "--config",
            node.to_str().unwrap(),
            "--record",
            rec.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert!(!again.status.success());
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("already holds a recording"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// A camera whose frames come as JPEGs (a webcam's MJPEG; here JPEG files written by the image
/// crate's encoder at quality 85) is recorded as those JPEGs, byte for byte: the replay decodes
/// the same pixels and chroma coding as the live camera did, where a PNG of the decoded pixels
/// would lose the subsampling and quantization tables the detector models.
#[test]
fn a_camera_node_records_jpeg_frames_as_they_came() {
    let d = dir("record-jpeg");
    render(&d, "sim-cam1.toml", "png", 4, 20.0, 0.5);
    let src = d.join("src");
    std::fs::create_dir_all(&src).unwrap();
    let mut jpegs = Vec::new();
    for (k, p) in image_paths(&d.join("png")).unwrap().iter().enumerate() {
        let img = image::open(p).unwrap().to_rgb8();
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 85)
            .encode_image(&img)
            .unwrap();
        std::fs::write(src.join(format!("frame_{k:08}.jpg")), &jpeg).unwrap();
        jpegs.push(jpeg);
    }
    std::fs::copy(
        d.join("png").join(TIMESTAMPS_FILE),
        src.join(TIMESTAMPS_FILE),
    )
    .unwrap();
    let (_, rec, out) = node_records(&d);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let got = image_paths(&rec).unwrap();
    let names: Vec<String> = got
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.len() == 4 && names.iter().all(|n| n.ends_with(".jpg")),
        "{names:?}"
    );
    for (p, jpeg) in got.iter().zip(&jpegs) {
        assert!(std::fs::read(p).unwrap() == *jpeg, "{}", p.display());
    }
    let t_src = times(&src);
    let want: Vec<Duration> = t_src.iter().map(|t| *t - t_src[0]).collect();
    assert_eq!(times(&rec), want);
    let _ = std::fs::remove_dir_all(&d);
}

/// The `/fixes` of a flight log, as JSON text, one per message (the log times, which are the
/// wall clock's, left out).
fn logged_fixes(path: &Path) -> Vec<String> {
    let bytes = std::fs::read(path).unwrap();
    adis_flightlog::read(&bytes)
        .unwrap()
        .into_iter()
        .filter(|m| m.topic == adis_flightlog::topic::FIXES)
        .map(|m| m.value.to_string())
        .collect()
}

#[test]
fn a_replay_gives_the_same_fixes_at_any_speed_and_under_load() {
    let d = dir("same");
    // Two cameras out of step: 30 fps, and 25 fps 13 ms later.
    render(&d, "sim-cam1.toml", "rec/cam1", 45, 30.0, 0.0);
    render(&d, "sim-cam2.toml", "rec/cam2", 38, 25.0, 0.013);
    std::fs::write(d.join("lab.toml"), replay_lab_toml("")).unwrap();
    let lab = d.join("lab.toml");
    let replay = |speed: &str, log: &str| {
        let log = d.join(log);
        let out = run(
            &[
                "localize",
                "--config",
                lab.to_str().unwrap(),
                "--replay-speed",
                speed,
                "--json",
                "--status-every",
                "0",
                "--log",
                log.to_str().unwrap(),
            ],
            Duration::from_secs(120),
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        logged_fixes(&log)
    };
    let first = replay("max", "a.mcap");
    assert!(first.len() >= 30, "{} fix messages", first.len());
    // Each logged fix names the frame it came from.
    assert!(first[10].contains("\"frame\""), "{}", first[10]);
    // As fast as possible again while two threads keep both cores busy, then at real speed.
    let busy = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let spinners: Vec<_> = (0..2)
        .map(|_| {
            let b = busy.clone();
            std::thread::spawn(move || {
                let t = Instant::now();
                let mut x = 0u64;
                while b.load(std::sync::atomic::Ordering::Relaxed)
                    && t.elapsed() < Duration::from_secs(120)
                {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                }
                x
            })
        })
        .collect();
    let loaded = replay("max", "b.mcap");
    busy.store(false, std::sync::atomic::Ordering::Relaxed);
    for s in spinners {
        s.join().unwrap();
    }
    let real_time = replay("1", "c.mcap");
    assert_eq!(first.len(), loaded.len());
    for (i, (a, b)) in first.iter().zip(&loaded).enumerate() {
        assert_eq!(a, b, "fix message {i} differs under load");
    }
    assert_eq!(first, real_time, "at real speed");
}
