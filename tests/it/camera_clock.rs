//! A camera node's clock mapped onto the server's, as processes over real sockets: `adis
//! camera` with a clock 5 s ahead and 100 ppm fast (the hidden `--clock-offset-us`,
//! `--clock-drift-ppm`) talks to `adis localize` through a relay on 127.0.96.x that delays
//! every datagram (each way its own base delay and jitter). The relay reads the datagrams (the
//! link authenticates, it does not encrypt) and, from when it forwarded each `TimeRequest`
//! and when the node stamped it, knows both clocks against its own (one machine, one
//! monotonic clock): so it knows each frame's true capture time on the server's clock. The
//! capture time the node sends (`server_capture`) is within its stated bound of the truth,
//! and the server's fixes carry those times; the arrival less `capture_to_send_us` (the
//! server's fallback, and its only way before) is off by the network delay.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_common::io::retry_interrupted;
use adis_tests::common;

use adis_common::rng::Rng;
use adis_vision::synthetic::{webcam_lens, Marker, Renderer, Rig};
use adis_vision::Camera;
use navdata::link::{self, LinkKey, Message};
use std::collections::HashMap;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const KEY: &str = "5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c5c";
/// The node's clock: 5 s ahead of its start, 100 ppm fast.
const OFFSET_US: i64 = 5_000_000;
const DRIFT_PPM: f64 = 100.0;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-camclock-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("lab.key"), format!("{KEY}\n")).unwrap();
    d
}

fn adis(args: &[&str]) -> std::process::Child {
    Command::new(common::adis_bin())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// One direction of the relay: base delay and jitter (uniform), µs.
#[derive(Debug, Clone, Copy)]
struct Path {
    base_us: u64,
    jitter_us: u64,
}

/// What the relay saw, on its own clock (`Instant`).
#[derive(Debug, Default)]
struct Seen {
    /// Each `TimeRequest`: its t1 (node time) and when it came from the node.
    requests_in: Vec<(u64, Instant)>,
    /// Each `TimeRequest` forwarded to the server: t1 and when.
    requests_out: HashMap<u64, Instant>,
    /// Each `TimeReply`: t1 and t2 (server time).
    replies: Vec<(u64, u64)>,
    /// Each `CameraDetections` forwarded: the message and when.
    frames: Vec<(link::CameraDetections, Instant)>,
}

/// A relay between the node (it listens at `front`) and the server's camera port, delaying
/// node-to-server datagrams by `out` and the answers by `back`, until `stop`.
fn relay(
    front: UdpSocket,
    server: SocketAddr,
    out: Path,
    back: Path,
    seen: Arc<Mutex<Seen>>,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    let key = LinkKey::from_hex(KEY).unwrap();
    let rear = UdpSocket::bind("127.0.96.9:0").unwrap();
    front.set_nonblocking(true).unwrap();
    rear.set_nonblocking(true).unwrap();
    std::thread::spawn(move || {
        let mut rng = Rng::new(94);
        let mut node: Option<SocketAddr> = None;
        // (due, to the server?, bytes)
        let mut queue: Vec<(Instant, bool, Vec<u8>)> = Vec::new();
        let mut buf = [0u8; 2048];
        let delay = |p: Path, rng: &mut Rng| {
            Duration::from_micros(p.base_us + rng.next_u64() % p.jitter_us.max(1))
        };
        while !stop.load(Ordering::Relaxed) {
            let mut idle = true;
            while let Ok((n, from)) = retry_interrupted(|| front.recv_from(&mut buf)) {
                let at = Instant::now();
                idle = false;
                node = Some(from);
                let bytes = buf[..n].to_vec();
                if let Ok((_, Message::TimeRequest(q))) = link::open(&key, &bytes) {
                    seen.lock().unwrap().requests_in.push((q.t1_us, at));
                }
                queue.push((at + delay(out, &mut rng), true, bytes));
            }
            while let Ok((n, _)) = retry_interrupted(|| rear.recv_from(&mut buf)) {
                idle = false;
                let bytes = buf[..n].to_vec();
                if let Ok((_, Message::TimeReply(r))) = link::open(&key, &bytes) {
                    seen.lock().unwrap().replies.push((r.t1_us, r.t2_us));
                }
                queue.push((Instant::now() + delay(back, &mut rng), false, bytes));
            }
            let now = Instant::now();
            let mut i = 0;
            while i < queue.len() {
                if queue[i].0 > now {
                    i += 1;
                    continue;
                }
                let (_, to_server, bytes) = queue.swap_remove(i);
                if to_server {
                    let _ = rear.send_to(&bytes, server);
                    let sent = Instant::now();
                    match link::open(&key, &bytes) {
                        Ok((_, Message::TimeRequest(q))) => {
                            seen.lock().unwrap().requests_out.insert(q.t1_us, sent);
                        }
                        Ok((_, Message::CameraDetections(d))) => {
                            seen.lock().unwrap().frames.push((d, sent));
                        }
                        _ => {}
                    }
                } else if let Some(n) = node {
                    let _ = front.send_to(&bytes, n);
                }
            }
            if idle {
                std::thread::sleep(Duration::from_micros(100));
            }
        }
    })
}

/// What one run measured, µs.
#[derive(Debug)]
struct Run {
    /// Frames with a mapped capture time, and of them those sent after the first 5 s.
    mapped: usize,
    settled: usize,
    /// The largest error of a mapped capture time (after the first 5 s), and of all.
    max_err_settled_us: f64,
    max_err_us: f64,
    /// Every error of a mapped capture time after the first 5 s, us.
    settled_errs_us: Vec<f64>,
    /// The largest excess of an error over its stated bound (negative: all within).
    worst_excess_us: f64,
    /// The stated bounds (after the first 5 s): smallest, largest.
    bounds_us: (u32, u32),
    /// The error of the arrival less capture-to-send for the same frames: smallest, largest.
    old_err_us: (f64, f64),
    /// Fixes the subscriber got, and how many carry a mapped capture time.
    fixes: usize,
    fixes_mapped: usize,
    /// The server's summary (JSON), or its status lines and summary as text.
    server: serde_json::Value,
}

impl Run {
    /// The 90th percentile of the settled errors, us: a stall of the loaded machine delays a
    /// few exchanges, and the frames dated by them are within their (then larger) stated bound
    /// (`worst_excess_us`) but not within the idle machine's few ms.
    /// The median error of the settled dates, us.
    fn median_err_settled_us(&self) -> f64 {
        let mut e = self.settled_errs_us.clone();
        e.sort_by(f64::total_cmp);
        e.get(e.len().saturating_sub(1) / 2)
            .copied()
            .unwrap_or(f64::INFINITY)
    }
}

/// Frames a run's node sends 5 s or more after its first before it is stopped.
const SETTLED_FRAMES: usize = 20;

/// Runs a node for `secs` (or until it sent [`SETTLED_FRAMES`] settled frames) through a relay with `out` and `back` on 127.0.96.`host`; the
/// server's summary as JSON, or (`json` false) its status lines (one a second) as text.
fn run(name: &str, host: u8, out: Path, back: Path, secs: u32, json: bool) -> Run {
    let d = dir(name);
    // A camera over (2.0, 0.5), 3 m up: one pink marker at (1.6, 0.2).
    let rig = Rig::ceiling(webcam_lens(), [2.0, 0.5, 3.0], 0.0, 0.0, 0.0);
    let cam = Camera::new(rig.lens, rig.floor_homography(), None).unwrap();
    std::fs::write(d.join("cam5.toml"), cam.to_toml()).unwrap();
    let fdir = d.join("frames");
    std::fs::create_dir_all(&fdir).unwrap();
    let r = Renderer::lab(rig);
    let mut rng = Rng::new(3);
    for k in 0..4 {
        let f = r
            .render(&[Marker::pink(0, 1.6, 0.2, 0.0, 0.1)], &mut rng)
            .unwrap();
        std::fs::write(fdir.join(format!("f{k:03}.png")), f.to_png().unwrap()).unwrap();
    }
    let ip = format!("127.0.96.{host}");
    let server_addr: SocketAddr = format!("{ip}:{}", 5576).parse().unwrap();
    let front = UdpSocket::bind(format!("{ip}:0")).unwrap();
    let front_addr = front.local_addr().unwrap();
    let sub = UdpSocket::bind(format!("{ip}:0")).unwrap();
    sub.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    std::fs::write(
        d.join("lab.toml"),
        format!(
            r#"[server]
key_file = "lab.key"
subscribers = ["{}"]
camera_listen = "{server_addr}"
[[colour]]
name = "pink"
[[camera]]
id = 5
source = "remote"
camera = "cam5.toml"
[[marker]]
id = 1
colour = "pink"
start_m = [1.6, 0.2]
"#,
            sub.local_addr().unwrap()
        ),
    )
    .unwrap();
    std::fs::write(
        d.join("node.toml"),
        format!(
            r#"[node]
camera_id = 5
key_file = "lab.key"
server = "{front_addr}"
rate_hz = 30
[camera]
source = "files"
camera = "cam5.toml"
files = "frames"
loop = true
[[colour]]
name = "pink"
"#
        ),
    )
    .unwrap();
    let seen = Arc::new(Mutex::new(Seen::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let relay = relay(front, server_addr, out, back, seen.clone(), stop.clone());
    let lab = d.join("lab.toml");
    let mut args = vec![
        "localize",
        "--config",
        lab.to_str().unwrap(),
        "--duration",
        "120",
        "--no-log",
        "--status-every",
        if json { "0" } else { "1" },
    ];
    if json {
        args.push("--json");
    }
    let server = adis(&args);
    common::wait_for_udp_bound(server_addr);
    let node = d.join("node.toml");
    let offset = OFFSET_US.to_string();
    let drift = DRIFT_PPM.to_string();
    let cam = adis(&[
        "camera",
        "--config",
        node.to_str().unwrap(),
        "--duration",
        "95",
        "--json",
        "--status-every",
        "0",
        "--clock-offset-us",
        &offset,
        "--clock-drift-ppm",
        &drift,
    ]);
    // The fixes until the node ends: it is stopped (Ctrl-C) once it ran `secs` and sent
    // SETTLED_FRAMES frames 5 s or more after its first (counts, not its rate: a debug build on
    // a loaded machine plays the frames at 3 fps or so); bounded by its --duration of 95 s.
    let mut rx = adis::link_io::endpoint(&LinkKey::from_hex(KEY).unwrap(), 0x8006).unwrap();
    let mut fix_times: Vec<u64> = Vec::new();
    let mut cam = cam;
    let t0 = Instant::now();
    let mut asked_to_stop = false;
    let cam_status = loop {
        if let Some((_, Message::PositionFix(f), _)) = adis::link_io::receive_on(&sub, &mut rx) {
            fix_times.extend(f.markers.iter().map(|m| m.timestamp_us));
        }
        if !asked_to_stop && t0.elapsed() >= Duration::from_secs(secs.into()) {
            let settled = {
                let s = seen.lock().unwrap();
                let first = s.frames.first().map(|f| f.1);
                first.map_or(0, |f0| {
                    s.frames
                        .iter()
                        .filter(|f| f.1.duration_since(f0) > Duration::from_secs(5))
                        .count()
                })
            };
            if settled >= SETTLED_FRAMES {
                assert!(Command::new("kill")
                    .args(["-INT", &cam.id().to_string()])
                    .status()
                    .unwrap()
                    .success());
                asked_to_stop = true;
            }
        }
        if let Some(s) = cam.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(100),
            "the node did not end"
        );
    };
    let cam_out = cam.wait_with_output().unwrap();
    assert!(Command::new("kill")
        .args(["-INT", &server.id().to_string()])
        .status()
        .unwrap()
        .success());
    let srv_out = server.wait_with_output().unwrap();
    stop.store(true, Ordering::Relaxed);
    relay.join().unwrap();
    assert!(
        cam_status.success(),
        "{}",
        String::from_utf8_lossy(&cam_out.stderr)
    );
    assert!(
        srv_out.status.success(),
        "{}",
        String::from_utf8_lossy(&srv_out.stderr)
    );
    let node_stats: serde_json::Value = serde_json::from_slice(&cam_out.stdout).unwrap();
    let server_stats: serde_json::Value = if json {
        serde_json::from_slice(&srv_out.stdout).unwrap()
    } else {
        format!(
            "{}{}",
            String::from_utf8_lossy(&srv_out.stderr),
            String::from_utf8_lossy(&srv_out.stdout)
        )
        .into()
    };
    let seen = seen.lock().unwrap();
    assert!(
        seen.replies.len() >= 6,
        "{} replies; node {node_stats}",
        seen.replies.len()
    );

    // The clocks against the relay's. Server: t2 is stamped when the request reaches it,
    // just after the relay forwarded it: the smallest t2 - forwarded is the server's offset
    // (its zero: an Instant). Node: t1 is stamped just before the request leaves, just
    // before the relay receives it; node time = (relay time - zero) x (1 + drift) + offset,
    // so the largest of t1 / (1 + drift) - received gives the node's zero.
    let rate = 1.0 + DRIFT_PPM * 1e-6;
    let base = seen.requests_in[0].1;
    let rel = |t: Instant| -> f64 {
        if t >= base {
            t.duration_since(base).as_secs_f64() * 1e6
        } else {
            -(base.duration_since(t).as_secs_f64() * 1e6)
        }
    };
    // server time = relay µs + server_zero; node time = (relay µs) x rate + node_zero.
    let server_zero = seen
        .replies
        .iter()
        .filter_map(|(t1, t2)| Some(*t2 as f64 - rel(*seen.requests_out.get(t1)?)))
        .fold(f64::INFINITY, f64::min);
    let node_zero = seen
        .requests_in
        .iter()
        .map(|(t1, at)| *t1 as f64 - rel(*at) * rate)
        .fold(f64::NEG_INFINITY, f64::max);
    assert!(server_zero.is_finite() && node_zero.is_finite());
    let truth = |node_us: u64| (node_us as f64 - node_zero) / rate + server_zero;
    // Settled: frames sent 5 s after the first (8 exchanges or more by then). Not by their
    // stamps: a replayed recording's stamps follow the recording, slower than real time when
    // the machine is.
    let first_sent = seen.frames.first().map_or(0.0, |f| rel(f.1));
    let mut r = Run {
        mapped: 0,
        settled: 0,
        max_err_settled_us: 0.0,
        settled_errs_us: Vec::new(),
        max_err_us: 0.0,
        worst_excess_us: f64::NEG_INFINITY,
        bounds_us: (u32::MAX, 0),
        old_err_us: (f64::INFINITY, 0.0),
        fixes: fix_times.len(),
        fixes_mapped: 0,
        server: server_stats,
    };
    let mut mapped_times = std::collections::HashSet::new();
    for (f, sent) in &seen.frames {
        let real = truth(f.timestamp_us);
        // The old way: the server's arrival (just after the relay sent it) less the node's
        // capture-to-send.
        let old = rel(*sent) + server_zero - f64::from(f.capture_to_send_us);
        let old_err = (old - real).abs();
        let Some(m) = f.server_capture else { continue };
        mapped_times.insert(m.capture_us);
        let err = (m.capture_us as f64 - real).abs();
        r.mapped += 1;
        r.max_err_us = r.max_err_us.max(err);
        r.worst_excess_us = r.worst_excess_us.max(err - f64::from(m.error_us));
        r.old_err_us = (r.old_err_us.0.min(old_err), r.old_err_us.1.max(old_err));
        if rel(*sent) > first_sent + 5e6 {
            r.settled += 1;
            r.max_err_settled_us = r.max_err_settled_us.max(err);
            r.settled_errs_us.push(err);
            r.bounds_us = (r.bounds_us.0.min(m.error_us), r.bounds_us.1.max(m.error_us));
        }
    }
    r.fixes_mapped = fix_times
        .iter()
        .filter(|t| mapped_times.contains(t))
        .count();
    eprintln!(
        "{name}: out {out:?} back {back:?}: {} frames mapped ({} after 5 s): error max {:.0} us ({:.0} us after 5 s), worst excess over the bound {:.0} us, bounds {:?} us; arrival less capture-to-send off by {:.0}-{:.0} us; {} of {} fixes carry a mapped time; node clock {}",
        r.mapped,
        r.settled,
        r.max_err_us,
        r.max_err_settled_us,
        r.worst_excess_us,
        r.bounds_us,
        r.old_err_us.0,
        r.old_err_us.1,
        r.fixes_mapped,
        r.fixes,
        node_stats["clock"]
    );
    let _ = std::fs::remove_dir_all(&d);
    r
}

/// 10 ms each way, with 0-6 ms of jitter to the server and 0-2 ms back: the least delayed
/// exchanges see through the jitter, and the frames are dated within a few ms once the node
/// has a few exchanges (8 after 5 s; about 1 ms on an idle machine), where the arrival less
/// capture-to-send is off by 10-16 ms. Real processes on a shared machine: the scheduler's
/// delays in the relay, node and server add to what is measured, so the bounds here leave
/// room for them; the exact 2 ms is asserted on the virtual clock (adis-localize's
/// server_core tests).
#[test]
fn a_node_clock_5_s_off_and_drifting_dates_frames_through_jitter() {
    let r = run(
        "jitter",
        31,
        Path {
            base_us: 10_000,
            jitter_us: 6_000,
        },
        Path {
            base_us: 10_000,
            jitter_us: 2_000,
        },
        14,
        true,
    );
    // 3 ms of slack for the relay's own reading of the clocks (a loaded machine).
    assert!(r.worst_excess_us < 3_000.0, "{r:?}");
    // Counts, not rates: a debug build on a loaded machine plays the frames at 10 fps or so.
    assert!(r.settled >= 15, "{r:?}");
    // Most settled dates (the median) beat the best arrival-based one (every one on an idle
    // machine, by a few ms; 7 ms once with two test executables beside it against their 10.1
    // ms: the relay's and the processes' scheduling delays add to both, so this is relative;
    // the exact 2 ms is asserted on the virtual clock). A stall may delay the exchanges of a
    // few frames: those are held to their stated bound above.
    assert!(r.median_err_settled_us() < r.old_err_us.0, "{r:?}");
    assert!(r.old_err_us.0 >= 9_000.0, "{r:?}");
    // The server used them: its fixes carry the mapped times, and it says so.
    assert!(r.fixes_mapped >= 15, "{r:?}");
    let c = &r.server["remote_clocks"][0];
    assert_eq!(c["camera_id"], 5, "{}", r.server);
    assert!(c["mapped_frames"].as_u64().unwrap() >= 15, "{}", r.server);
    assert!(c["error_us"].as_u64().is_some(), "{}", r.server);
    assert!(
        r.server["time_replies"].as_u64().unwrap() >= 6,
        "{}",
        r.server
    );
}

/// 20 ms (+0-5 ms) to the server, 2 ms (+0-1 ms) back: no exchange can see a fixed asymmetry,
/// so the mapped times are off by half of it (9 ms), within their stated bound (half the
/// round trip); the arrival less capture-to-send is off by the whole 20-25 ms.
#[test]
fn an_asymmetric_path_keeps_the_dates_within_the_stated_bound() {
    let r = run(
        "asym",
        32,
        Path {
            base_us: 20_000,
            jitter_us: 5_000,
        },
        Path {
            base_us: 2_000,
            jitter_us: 1_000,
        },
        10,
        false,
    );
    assert!(r.worst_excess_us < 3_000.0, "{r:?}");
    assert!(r.settled >= 15, "{r:?}");
    // Half the 18 ms asymmetry, give or take the best exchanges' jitter and the scheduler's,
    // for most settled dates (the median). With two busy loops a stall can hold the node's
    // exchanges for a while: once it took the bound from ±12 to ±30 ms and the last dates 22 ms
    // off, once 4 of 27 settled dates to 25 ms under a ±35 ms bound; each within its bound,
    // as asserted above.
    assert!(r.median_err_settled_us() < 15_000.0, "{r:?}");
    assert!(r.old_err_us.0 >= 19_000.0, "{r:?}");
    // Once settled, most mapped dates beat the best arrival-based one (all of them, 9.3 ms
    // against 20.4 ms, on a loaded machine; 17.7 against 20.1 once with two test executables
    // beside it: the scheduler's delays add to both); every date, the first exchanges' too
    // (16.1 ms against the arrivals' 20.4 ms once), at least the worst arrival-based one.
    assert!(r.median_err_settled_us() < r.old_err_us.0, "{r:?}");
    assert!(r.max_err_us < r.old_err_us.1, "{r:?}");
    assert!(r.fixes_mapped >= 15, "{r:?}");
    // The server's status line shows the node's clock bound: `cam 5 clock ±12.3 ms`.
    let text = r.server.as_str().unwrap();
    let shown = text
        .lines()
        .filter_map(|l| l.split(", cam 5 clock ±").nth(1))
        .filter_map(|rest| rest.split(' ').next()?.parse::<f64>().ok())
        .collect::<Vec<f64>>();
    assert!(!shown.is_empty(), "{text}");
    // The last (the summary): the bound of the newest frame, at least half the ~24 ms round
    // trip, and no more than the largest bound the frames were stated with (a loaded machine's
    // scheduling delays lengthen the round trips: ±22.4 ms once with two busy loops).
    let last = shown.last().copied().unwrap();
    assert!(
        last >= 9.0 && last <= f64::from(r.bounds_us.1) / 1e3 + 1.0,
        "{last} ms against the stated bounds {:?} us\n{text}",
        r.bounds_us
    );
}
