//! The dashboard's boundaries, in process: its HTTP server against malformed and hostile
//! requests (each answered with a status and a reason, the server still serving after), its
//! command path against a fake drone that loses datagrams (retried until acknowledged, an
//! emergency as several copies at once, no ack: 504), and its link inputs (telemetry and fixes
//! shown, forged datagrams refused and counted).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis::viz::{self, DroneEntry, Layout, VizConfig};
use adis_flightlog::{FlightLog, Recorder, Tap};
use navdata::link::{self, AckResult, CommandAck, LinkKey, Message, Telemetry};
use navdata::reliable::RetryPolicy;
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

fn key() -> LinkKey {
    LinkKey::from_bytes([7; 32])
}

/// A fake drone firmware on a UDP socket: acks each command after dropping the first `drop`
/// datagrams of it; records every command datagram.
fn fake_drone(drop: u32, answer: bool) -> (SocketAddr, Arc<Mutex<Vec<link::Command>>>) {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap();
    let seen = Arc::new(Mutex::new(Vec::new()));
    let s2 = seen.clone();
    std::thread::spawn(move || {
        let mut rx = link::Receiver::<8>::new(key());
        let mut tx = link::Sender::new(1, 1);
        let mut buf = [0u8; 2048];
        let mut out = [0u8; link::MAX_DATAGRAM];
        let dropped = AtomicU32::new(0);
        loop {
            let Ok((n, from)) = sock.recv_from(&mut buf) else {
                return;
            };
            let Ok((_, Message::Command(c))) = rx.receive(&buf[..n]) else {
                continue;
            };
            s2.lock().unwrap().push(c.clone());
            if dropped.load(Ordering::Relaxed) < drop {
                dropped.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            if !answer {
                continue;
            }
            let result = match c.action {
                link::Action::Land => AckResult::Rejected(link::RejectReason::NotFlying),
                _ => AckResult::Ok,
            };
            let n = tx
                .seal(
                    &key(),
                    &Message::CommandAck(CommandAck { id: c.id, result }),
                    &mut out,
                )
                .unwrap();
            sock.send_to(&out[..n], from).unwrap();
        }
    });
    (addr, seen)
}

struct Running {
    http: SocketAddr,
    telemetry: SocketAddr,
    fixes: SocketAddr,
    _rt: tokio::runtime::Runtime,
    stop: tokio::sync::watch::Sender<bool>,
}

fn start(drones: Vec<DroneEntry>) -> Running {
    start_tapped(drones, Tap::none())
}

/// A recorder into memory, and the log's topic counts and messages when finished.
fn memory_log() -> Recorder<std::io::Cursor<Vec<u8>>> {
    Recorder::start(FlightLog::new(std::io::Cursor::new(Vec::new()), &[]).unwrap()).unwrap()
}

fn finish(
    rec: Recorder<std::io::Cursor<Vec<u8>>>,
) -> (BTreeMap<String, u64>, Vec<adis_flightlog::Logged>) {
    let (w, r) = rec.finish().unwrap();
    assert_eq!(r.dropped, 0);
    (r.counts, adis_flightlog::read(&w.into_inner()).unwrap())
}

fn start_tapped(drones: Vec<DroneEntry>, tap: Tap) -> Running {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    // Free ports for the link sockets.
    let free = || {
        UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
    };
    let (telemetry, fixes) = (free(), free());
    let cfg = VizConfig {
        http: "127.0.0.1:0".parse().unwrap(),
        fixes_listen: fixes,
        telemetry_listen: telemetry,
        key: key(),
        sender_id: viz::DEFAULT_SENDER_ID,
        layout: Layout {
            cameras: vec![],
            zones: vec![],
            drones,
            title: "test".into(),
            flight_volume: None,
        },
        policy: RetryPolicy {
            deadline_us: 1_500_000,
            ..RetryPolicy::default()
        },
        tap,
    };
    let (stop, rx) = tokio::sync::watch::channel(false);
    let v = rt.block_on(viz::bind(cfg)).unwrap();
    let http = v.http_addr().unwrap();
    rt.spawn(v.run(rx));
    Running {
        http,
        telemetry,
        fixes,
        _rt: rt,
        stop,
    }
}

/// Sends raw bytes, returns (status, body).
fn raw(addr: SocketAddr, bytes: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(15))).unwrap();
    s.write_all(bytes).unwrap();
    let _ = s.shutdown(std::net::Shutdown::Write);
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).to_string();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text.split("\r\n\r\n").nth(1).unwrap_or("").to_string();
    (status, body)
}

fn post(addr: SocketAddr, body: &str) -> (u16, serde_json::Value) {
    let req = format!(
        "POST /api/command HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    let (s, b) = raw(addr, req.as_bytes());
    (
        s,
        serde_json::from_str(&b).unwrap_or_else(|_| panic!("not JSON: {b:?}")),
    )
}

fn get(addr: SocketAddr, path: &str) -> (u16, String) {
    raw(
        addr,
        format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes(),
    )
}

#[test]
fn bad_requests_get_a_status_and_a_reason() {
    let (cmd, seen) = fake_drone(0, true);
    let r = start(vec![DroneEntry {
        id: 1,
        markers: vec![1],
        commands_to: cmd,
    }]);
    let big = format!("GET /{} HTTP/1.1\r\n\r\n", "a".repeat(40_000));
    let cases: Vec<(Vec<u8>, u16)> = vec![
        (b"GET /nope HTTP/1.1\r\n\r\n".to_vec(), 404),
        (b"DELETE /api/state HTTP/1.1\r\n\r\n".to_vec(), 405),
        (b"GET /api/command HTTP/1.1\r\n\r\n".to_vec(), 405),
        (b"BLAH\r\n\r\n".to_vec(), 400),
        (b"GET / HTTP/3.0\r\n\r\n".to_vec(), 505),
        (b"\xff\xff\xff\r\n\r\n".to_vec(), 400),
        (big.into_bytes(), 431),
        (
            b"POST /api/command HTTP/1.1\r\nContent-Length: 100000\r\n\r\n".to_vec(),
            413,
        ),
        (
            b"POST /api/command HTTP/1.1\r\nTransfer-Encoding: chunked\r\n\r\n".to_vec(),
            411,
        ),
        // The body ends before its declared length.
        (
            b"POST /api/command HTTP/1.1\r\nContent-Length: 50\r\n\r\n{}".to_vec(),
            400,
        ),
        // Not declared as JSON (a form or a text/plain fetch from any page needs no CORS
        // preflight), or from another site's page: refused.
        (
            b"POST /api/command HTTP/1.1\r\nContent-Type: text/plain\r\nContent-Length: 34\r\n\r\n{\"drone\": 1, \"command\": \"takeoff\"}".to_vec(),
            415,
        ),
        (
            b"POST /api/command HTTP/1.1\r\nHost: 127.0.0.1:1\r\nOrigin: http://evil.example\r\nContent-Type: application/json\r\nContent-Length: 34\r\n\r\n{\"drone\": 1, \"command\": \"takeoff\"}".to_vec(),
            403,
        ),
        // No blank line: the connection closes mid-head.
        (b"GET / HTTP/1.1\r\nHost: x".to_vec(), 400),
    ];
    for (req, want) in cases {
        let (status, body) = raw(r.http, &req);
        assert_eq!(
            status,
            want,
            "{:?}: {body}",
            String::from_utf8_lossy(&req[..req.len().min(60)])
        );
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        assert!(!v["error"].as_str().unwrap().is_empty());
    }
    assert!(
        seen.lock().unwrap().is_empty(),
        "a refused request reached the drone"
    );
    for (body, want, says) in [
        ("not json", 400, "expected"),
        ("{\"drone\": 1}", 400, "command"),
        (
            "{\"drone\": 1, \"command\": \"fly away\"}",
            400,
            "unknown command",
        ),
        (
            "{\"drone\": 1, \"command\": \"setpoint 1 2 nan\"}",
            400,
            "finite",
        ),
        ("{\"drone\": 1, \"command\": \"\"}", 400, "no command"),
        ("{\"drone\": 9, \"command\": \"land\"}", 404, "no drone 9"),
        ("{\"drone\": -1, \"command\": \"land\"}", 400, "expected"),
        (
            "{\"drone\": 1, \"command\": \"land\", \"x\": 1}",
            400,
            "unknown field",
        ),
    ] {
        let (status, v) = post(r.http, body);
        assert_eq!(status, want, "{body}: {v}");
        assert!(v["error"].as_str().unwrap().contains(says), "{body}: {v}");
    }
    // Still serving: the page, the layout and the state.
    let (s, page) = get(r.http, "/");
    assert_eq!(s, 200);
    assert!(page.contains("<canvas id=\"map\""));
    let (s, layout) = get(r.http, "/api/layout?x=1");
    assert_eq!(s, 200);
    let layout: serde_json::Value = serde_json::from_str(&layout).unwrap();
    assert_eq!(layout["drones"][0]["id"], 1);
    let _ = r.stop.send(true);
}

#[test]
fn commands_are_retried_until_acked_and_emergencies_are_redundant() {
    // Drone 1 loses the first two datagrams; drone 2 never answers.
    let (a1, seen1) = fake_drone(2, true);
    let (a2, seen2) = fake_drone(0, false);
    let rec = memory_log();
    let r = start_tapped(
        vec![
            DroneEntry {
                id: 1,
                markers: vec![1],
                commands_to: a1,
            },
            DroneEntry {
                id: 2,
                markers: vec![2],
                commands_to: a2,
            },
        ],
        rec.tap(),
    );
    let (s, v) = post(r.http, r#"{"drone": 1, "command": "takeoff"}"#);
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["result"], "ok");
    assert_eq!(v["attempts"], 3, "{v}");
    {
        let seen = seen1.lock().unwrap();
        assert_eq!(seen.len(), 3);
        assert!(
            seen.iter().all(|c| c.id == seen[0].id),
            "a retry keeps its id"
        );
    }
    // Refused by the drone: the reason comes back.
    let (s, v) = post(r.http, r#"{"drone": 1, "command": "land"}"#);
    assert_eq!(
        (s, v["result"].as_str().unwrap()),
        (200, "refused: NotFlying")
    );
    // A set-point with its numbers.
    let (s, v) = post(
        r.http,
        r#"{"drone": 1, "command": "setpoint 0.5 -0.25 1.2 0.1"}"#,
    );
    assert_eq!((s, v["result"].as_str().unwrap()), (200, "ok"));
    assert_eq!(
        seen1.lock().unwrap().last().unwrap().action,
        link::Action::SetSetpoint {
            position_world_m: [0.5, -0.25, 1.2],
            yaw_rad: 0.1
        }
    );
    // No answer: 504 after the deadline; an emergency goes out as 3 copies at once.
    let t = std::time::Instant::now();
    let (s, v) = post(r.http, r#"{"drone": 2, "command": "takeoff"}"#);
    assert_eq!((s, v["result"].as_str().unwrap()), (504, "no ack"));
    assert!(
        t.elapsed() >= Duration::from_millis(1400),
        "{:?}",
        t.elapsed()
    );
    let before = seen2.lock().unwrap().len();
    assert!(before >= 4, "retries: {before}");
    let (s, v) = post(r.http, r#"{"drone": 2, "command": "emergency"}"#);
    assert_eq!((s, v["result"].as_str().unwrap()), (504, "no ack"));
    let seen = seen2.lock().unwrap();
    let em: Vec<_> = seen[before..].iter().collect();
    assert!(em.len() >= 3, "{}", em.len());
    assert!(em
        .iter()
        .all(|c| c.action == link::Action::Emergency && c.id == em[0].id));
    drop(seen);
    // The log in the state.
    let (_, state) = get(r.http, "/api/state");
    let state: serde_json::Value = serde_json::from_str(&state).unwrap();
    let log = state["commands"].as_array().unwrap();
    assert_eq!(log.len(), 5);
    assert_eq!(log[0]["command"], "takeoff");
    assert_eq!(log[4]["result"], "no ack");
    let _ = r.stop.send(true);
    // The flight log: every command datagram sent (retries and the emergency's copies each
    // with its own sequence number), every answer received.
    let (sent1, sent2) = (seen1.lock().unwrap().len(), seen2.lock().unwrap().len());
    let (counts, msgs) = finish(rec);
    assert_eq!(
        counts.get("/commands").copied(),
        Some((sent1 + sent2) as u64),
        "{counts:?}"
    );
    // Drone 1 answers every datagram but the first two.
    assert_eq!(
        counts.get("/command_acks").copied(),
        Some(sent1 as u64 - 2),
        "{counts:?}"
    );
    let seqs: Vec<u64> = msgs
        .iter()
        .filter(|m| m.topic == "/commands")
        .map(|m| m.value["seq"].as_u64().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{seqs:?}");
    assert!(msgs
        .iter()
        .filter(|m| m.topic == "/commands")
        .all(|m| m.value["sender"] == viz::DEFAULT_SENDER_ID));
}

#[test]
fn telemetry_and_fixes_show_forgeries_do_not() {
    let (a1, _) = fake_drone(0, true);
    let rec = memory_log();
    let r = start_tapped(
        vec![DroneEntry {
            id: 1,
            markers: vec![1],
            commands_to: a1,
        }],
        rec.tap(),
    );
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut tx = link::Sender::new(1, 100);
    let mut out = [0u8; link::MAX_DATAGRAM];
    let t = Telemetry {
        drone_id: 1,
        altitude_m: 0.8,
        battery_percent: 77.0,
        phase: link::FlightPhase::Flying,
        ..Telemetry::default()
    };
    let n = tx
        .seal(&key(), &Message::Telemetry(t.clone()), &mut out)
        .unwrap();
    sock.send_to(&out[..n], r.telemetry).unwrap();
    // The same datagram again is a replay; one under another key is a forgery.
    sock.send_to(&out[..n], r.telemetry).unwrap();
    let mut forged_tx = link::Sender::new(1, 500);
    let forged = Telemetry {
        altitude_m: 9.0,
        ..t
    };
    let m = forged_tx
        .seal(
            &LinkKey::from_bytes([8; 32]),
            &Message::Telemetry(forged),
            &mut out,
        )
        .unwrap();
    sock.send_to(&out[..m], r.telemetry).unwrap();
    sock.send_to(b"garbage", r.fixes).unwrap();
    let mut markers = heapless::Vec::new();
    markers
        .push(link::MarkerFix {
            marker_id: 1,
            timestamp_us: 1,
            position_world_m: [0.25, -0.5, 0.0],
            velocity_world_m_s: [0.0; 3],
            quality: 1.0,
            camera_id: 3,
            camera_height_m: 3.0,
            camera_floor_point_m: [0.0, 0.0],
        })
        .unwrap();
    let mut ftx = link::Sender::new(1, 900);
    let n = ftx
        .seal(
            &key(),
            &Message::PositionFix(link::PositionFix { markers }),
            &mut out,
        )
        .unwrap();
    sock.send_to(&out[..n], r.fixes).unwrap();
    // Until the dashboard has taken in the five datagrams (their counts are checked below).
    let mut s = serde_json::Value::Null;
    adis_tests::common::poll_until(adis_tests::common::WAIT, || {
        let (_, state) = get(r.http, "/api/state");
        s = serde_json::from_str(&state).unwrap();
        let seen = |k: &str| s["counters"][k].as_u64().unwrap_or(0);
        seen("telemetry_datagrams") + seen("fix_datagrams") + seen("refused") >= 5
    });
    let d = &s["drones"][0];
    assert_eq!(d["telemetry"]["altitude_m"], 0.8f32 as f64);
    assert_eq!(d["telemetry"]["phase"], "Flying");
    assert_eq!(d["telemetry_count"], 1);
    assert_eq!(s["markers"][0]["id"], 1);
    assert_eq!(s["markers"][0]["camera_id"], 3);
    assert_eq!(s["counters"]["telemetry_datagrams"], 1);
    assert_eq!(s["counters"]["fix_datagrams"], 1);
    assert_eq!(s["counters"]["refused"], 3);
    // The event stream carries the same snapshot.
    let mut es = TcpStream::connect(r.http).unwrap();
    es.write_all(b"GET /events HTTP/1.1\r\nHost: x\r\n\r\n")
        .unwrap();
    es.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    while !String::from_utf8_lossy(&got).contains("\n\ndata: ") {
        let n = es.read(&mut buf).unwrap();
        assert!(n > 0);
        got.extend_from_slice(&buf[..n]);
    }
    let text = String::from_utf8_lossy(&got);
    assert!(text.starts_with("HTTP/1.1 200 OK\r\nContent-Type: text/event-stream"));
    let first = text
        .split("data: ")
        .nth(1)
        .unwrap()
        .split("\n\n")
        .next()
        .unwrap();
    let ev: serde_json::Value = serde_json::from_str(first).unwrap();
    assert_eq!(ev["drones"][0]["telemetry"]["battery_percent"], 77.0);
    let _ = r.stop.send(true);
    // The flight log has what was shown, and neither the replay nor the forgeries.
    let (counts, msgs) = finish(rec);
    assert_eq!(counts.get("/telemetry/drone-1"), Some(&1), "{counts:?}");
    assert_eq!(counts.get("/fixes"), Some(&1), "{counts:?}");
    assert_eq!(counts.len(), 2, "{counts:?}");
    let tel = msgs
        .iter()
        .find(|m| m.topic == "/telemetry/drone-1")
        .unwrap();
    assert_eq!(tel.value["altitude_m"], 0.8f32 as f64);
    assert_eq!(
        (tel.value["sender"].as_u64(), tel.value["seq"].as_u64()),
        (Some(1), Some(100))
    );
}

/// The dashboard lists each drone's controllers as the drone's own telemetry names them (not
/// the host's build): a list arrives in some telemetry messages and stays until a new one, and
/// a forged list is ignored.
#[test]
fn the_controller_list_comes_from_each_drones_telemetry() {
    let (a1, _) = fake_drone(0, true);
    let (a2, _) = fake_drone(0, true);
    let r = start(vec![
        DroneEntry {
            id: 1,
            markers: vec![1],
            commands_to: a1,
        },
        DroneEntry {
            id: 2,
            markers: vec![2],
            commands_to: a2,
        },
    ]);
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut out = [0u8; link::MAX_DATAGRAM];
    let names = |ns: &[&str]| ns.iter().map(|n| (*n).try_into().unwrap()).collect();
    let send = |tx: &mut link::Sender, k: &LinkKey, t: Telemetry, out: &mut [u8]| {
        let n = tx.seal(k, &Message::Telemetry(t), out).unwrap();
        sock.send_to(&out[..n], r.telemetry).unwrap();
    };
    let mut tx1 = link::Sender::new(1, 100);
    let mut tx2 = link::Sender::new(2, 100);
    send(
        &mut tx1,
        &key(),
        Telemetry {
            drone_id: 1,
            controllers: names(&["hover", "mine"]),
            ..Telemetry::default()
        },
        &mut out,
    );
    send(
        &mut tx2,
        &key(),
        Telemetry {
            drone_id: 2,
            controllers: names(&["pid"]),
            ..Telemetry::default()
        },
        &mut out,
    );
    // Later messages without a list keep it; a forgery does not replace it.
    send(
        &mut tx1,
        &key(),
        Telemetry {
            drone_id: 1,
            ..Telemetry::default()
        },
        &mut out,
    );
    send(
        &mut link::Sender::new(1, 900),
        &LinkKey::from_bytes([8; 32]),
        Telemetry {
            drone_id: 1,
            controllers: names(&["evil"]),
            ..Telemetry::default()
        },
        &mut out,
    );
    let t0 = std::time::Instant::now();
    loop {
        let (_, state) = get(r.http, "/api/state");
        let s: serde_json::Value = serde_json::from_str(&state).unwrap();
        if s["counters"]["telemetry_datagrams"] == 3 && s["counters"]["refused"] == 1 {
            assert_eq!(
                s["drones"][0]["controllers"],
                serde_json::json!(["hover", "mine"])
            );
            assert_eq!(s["drones"][1]["controllers"], serde_json::json!(["pid"]));
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(5), "{s}");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (_, layout) = get(r.http, "/api/layout");
    assert!(!layout.contains("controllers"), "{layout}");
    let _ = r.stop.send(true);
}
