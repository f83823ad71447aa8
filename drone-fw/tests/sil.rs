//! Software in the loop, in real time: the real `adis-fw` binary (host build) flies the
//! simulator (`host_sdk::sim`, on its own loopback address with a real drone's ports) with
//! position fixes made from the simulator's ground truth as a ceiling camera sees them
//! (eq. 8 in reverse, 1 cm noise, 33 ms latency, 10 % loss), sealed on the ADIS link. Commands
//! go over the link (acknowledged) or a real telnet client.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use host_sdk::sim::{net, rng::Rng, SimDrone, SimParams};
use navdata::link::{self, AckResult, Action, LinkKey, MarkerFix, Message, PositionFix};
use serde_json::Value;
use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{IpAddr, UdpSocket};
use std::process::{Child, Command as Proc, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const KEY_HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";
const CAM_H: f32 = 3.0;
const CAM_XY: [f32; 2] = [0.5, -0.5];

struct Lab {
    fw: Child,
    fw_ip: String,
    stop: Arc<AtomicBool>,
    fixes_on: Arc<AtomicBool>,
    truth: Arc<Mutex<Vec<Value>>>,
    sim_stop: tokio::sync::watch::Sender<bool>,
    key: LinkKey,
    cmd: UdpSocket,
    sender: link::Sender,
    next_id: u32,
    telemetry: Arc<Mutex<Vec<link::Telemetry>>>,
    dir: std::path::PathBuf,
}

impl Lab {
    /// A simulator on 127.0.0.`n`, adis-fw on 127.0.1.`n`, a camera feeding fixes.
    fn start(n: u8, sim_params: SimParams, extra_config: &str) -> Lab {
        let sim_ip: IpAddr = format!("127.0.0.{n}").parse().unwrap();
        let fw_ip = format!("127.0.1.{n}");
        // The simulator, in this process.
        let (sim_stop, stop_rx) = tokio::sync::watch::channel(false);
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async move {
                let bound = net::bind(net::Endpoint::standard(sim_ip, 0)).await.unwrap();
                ready_tx.send(()).unwrap();
                let log: Arc<dyn Fn(String) + Send + Sync> = Arc::new(|_| {});
                let _ = net::run(
                    SimDrone::new(sim_params),
                    bound,
                    net::Clock::new(1.0),
                    stop_rx,
                    log,
                )
                .await;
            });
        });
        ready_rx.recv_timeout(Duration::from_secs(5)).unwrap();

        // The firmware.
        let dir = std::env::temp_dir().join(format!("adis-sil-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("lab.key"), format!("{KEY_HEX}\n")).unwrap();
        let tele = UdpSocket::bind("127.0.0.1:0").unwrap();
        let tele_port = tele.local_addr().unwrap().port();
        let cfg = format!(
            "drone_id = 7\nmarker_ids = [3]\n{extra_config}\n[drone]\naddress = \"{sim_ip}\"\n[link]\nkey_file = \"lab.key\"\nfixes_listen = \"{fw_ip}:5570\"\ncommands_listen = \"{fw_ip}:5572\"\ntelemetry_to = [\"127.0.0.1:{tele_port}\"]\n[console]\nlisten = \"{fw_ip}:2323\"\n"
        );
        std::fs::write(dir.join("adis-fw.toml"), cfg).unwrap();
        let fw = Proc::new(env!("CARGO_BIN_EXE_adis-fw"))
            .arg("--config")
            .arg(dir.join("adis-fw.toml"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let key = LinkKey::from_hex(KEY_HEX).unwrap();

        // Telemetry.
        let telemetry = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        {
            let (telemetry, stop, key) = (telemetry.clone(), stop.clone(), key.clone());
            tele.set_read_timeout(Some(Duration::from_millis(200)))
                .unwrap();
            std::thread::spawn(move || {
                let mut rx = link::Receiver::<4>::new(key);
                let mut buf = [0u8; 2048];
                while !stop.load(Ordering::Relaxed) {
                    if let Ok(n) = tele.recv(&mut buf) {
                        if let Ok((_, Message::Telemetry(t))) = rx.receive(&buf[..n]) {
                            telemetry.lock().unwrap().push(t);
                        }
                    }
                }
            });
        }

        // The camera: truth -> apparent floor position -> noise -> 33 ms -> 10 % loss -> link.
        let truth = Arc::new(Mutex::new(Vec::new()));
        let fixes_on = Arc::new(AtomicBool::new(true));
        {
            let (truth, stop, fixes_on, key) =
                (truth.clone(), stop.clone(), fixes_on.clone(), key.clone());
            let fw_fixes = format!("{fw_ip}:5570");
            std::thread::spawn(move || {
                let sub = UdpSocket::bind("127.0.0.1:0").unwrap();
                sub.set_read_timeout(Some(Duration::from_millis(100)))
                    .unwrap();
                sub.send_to(b"truth", (sim_ip, 5560)).unwrap();
                let out = UdpSocket::bind("127.0.0.1:0").unwrap();
                let mut sender = link::Sender::new(1, 1);
                let mut rng = Rng::new(u64::from(n));
                let mut queue: VecDeque<(Instant, Vec<u8>)> = VecDeque::new();
                let mut last_frame = Instant::now();
                let mut latest: Option<Value> = None;
                let mut buf = [0u8; 2048];
                while !stop.load(Ordering::Relaxed) {
                    if let Ok(k) = sub.recv(&mut buf) {
                        let v: Value = serde_json::from_slice(&buf[..k]).unwrap();
                        truth.lock().unwrap().push(v.clone());
                        latest = Some(v);
                    }
                    if last_frame.elapsed() >= Duration::from_millis(33) {
                        last_frame = Instant::now();
                        if let Some(v) = &latest {
                            if fixes_on.load(Ordering::Relaxed) && rng.uniform() >= 0.10 {
                                let p = &v["position_world_m"];
                                let (x, y, z) = (
                                    p[0].as_f64().unwrap() as f32,
                                    p[1].as_f64().unwrap() as f32,
                                    p[2].as_f64().unwrap() as f32,
                                );
                                let k = CAM_H / (CAM_H - z);
                                let vel = &v["velocity_world_m_s"];
                                let mut markers = heapless::Vec::new();
                                let _ = markers.push(MarkerFix {
                                    marker_id: 3,
                                    timestamp_us: 0,
                                    position_world_m: [
                                        CAM_XY[0] + (x - CAM_XY[0]) * k + rng.gauss(0.01) as f32,
                                        CAM_XY[1] + (y - CAM_XY[1]) * k + rng.gauss(0.01) as f32,
                                        0.0,
                                    ],
                                    velocity_world_m_s: [
                                        vel[0].as_f64().unwrap() as f32 + rng.gauss(0.02) as f32,
                                        vel[1].as_f64().unwrap() as f32 + rng.gauss(0.02) as f32,
                                        f32::NAN,
                                    ],
                                    quality: 1.0,
                                    camera_id: 0,
                                    camera_height_m: CAM_H,
                                    camera_floor_point_m: CAM_XY,
                                });
                                let mut d = vec![0u8; link::MAX_DATAGRAM];
                                let len = sender
                                    .seal(
                                        &key,
                                        &Message::PositionFix(PositionFix { markers }),
                                        &mut d,
                                    )
                                    .unwrap();
                                d.truncate(len);
                                queue.push_back((Instant::now() + Duration::from_millis(33), d));
                            }
                        }
                    }
                    while queue.front().is_some_and(|(due, _)| *due <= Instant::now()) {
                        let (_, d) = queue.pop_front().unwrap();
                        let _ = out.send_to(&d, &fw_fixes);
                    }
                }
            });
        }
        let cmd = UdpSocket::bind("127.0.0.1:0").unwrap();
        cmd.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let lab = Lab {
            fw,
            fw_ip,
            stop,
            fixes_on,
            truth,
            sim_stop,
            key,
            cmd,
            sender: link::Sender::new(0x8000, 1),
            next_id: 1,
            telemetry,
            dir,
        };
        std::thread::sleep(Duration::from_millis(300));
        lab
    }

    /// Sends a command over the link until it is acknowledged; returns the result.
    fn act(&mut self, action: Action) -> AckResult {
        let id = self.next_id;
        self.next_id += 1;
        let mut d = vec![0u8; link::MAX_DATAGRAM];
        let mut rx = link::Receiver::<2>::new(self.key.clone());
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            let n = self
                .sender
                .seal(
                    &self.key,
                    &Message::Command(link::Command {
                        id,
                        action: action.clone(),
                    }),
                    &mut d,
                )
                .unwrap();
            self.cmd
                .send_to(&d[..n], format!("{}:5572", self.fw_ip))
                .unwrap();
            let mut buf = [0u8; 2048];
            while let Ok(k) = self.cmd.recv(&mut buf) {
                if let Ok((_, Message::CommandAck(a))) = rx.receive(&buf[..k]) {
                    if a.id == id {
                        return a.result;
                    }
                }
            }
        }
        panic!("no ack for {action:?}");
    }

    /// Retries an action until it is accepted (take-off waits for the navdata handshake).
    fn act_ok(&mut self, action: Action) {
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let r = self.act(action.clone());
            if r == AckResult::Ok {
                return;
            }
            assert!(Instant::now() < deadline, "{action:?}: {r:?}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn latest(&self) -> Value {
        self.truth
            .lock()
            .unwrap()
            .last()
            .cloned()
            .unwrap_or(Value::Null)
    }

    fn wait_for_state(&self, state: &str, secs: f64) {
        let t = Instant::now();
        while t.elapsed().as_secs_f64() < secs {
            if self.latest()["control_state"] == state {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("not {state} after {secs} s: {}", self.latest());
    }

    fn wait_for_failsafe(&self, f: link::Failsafe, secs: f64) {
        let t = Instant::now();
        while t.elapsed().as_secs_f64() < secs {
            if self
                .telemetry
                .lock()
                .unwrap()
                .last()
                .is_some_and(|t| t.failsafe == f)
            {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        panic!(
            "telemetry never reported {f:?}: last {:?}",
            self.telemetry.lock().unwrap().last().map(|t| t.failsafe)
        );
    }

    fn takeoff(&mut self, controller: &str, setpoint: [f32; 3]) {
        self.act_ok(Action::SetSetpoint {
            position_world_m: setpoint,
            yaw_rad: 0.0,
        });
        self.act_ok(Action::StartController {
            name: controller.try_into().unwrap(),
        });
        self.act_ok(Action::Takeoff);
        self.wait_for_state("HOVERING", 8.0);
    }

    fn record(&self, secs: f64) -> Vec<[f64; 3]> {
        let start = self.truth.lock().unwrap().len();
        std::thread::sleep(Duration::from_secs_f64(secs));
        self.truth.lock().unwrap()[start..]
            .iter()
            .map(|v| {
                let p = &v["position_world_m"];
                [
                    p[0].as_f64().unwrap(),
                    p[1].as_f64().unwrap(),
                    p[2].as_f64().unwrap(),
                ]
            })
            .collect()
    }

    fn stop(mut self) -> String {
        self.shutdown();
        let mut log = String::new();
        if let Some(mut e) = self.fw.stderr.take() {
            let _ = e.read_to_string(&mut log);
        }
        log
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.sim_stop.send(true);
        let _ = self.fw.kill();
        let _ = self.fw.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A failing test must not leave its firmware running (it would hold the test's output open).
impl Drop for Lab {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn rms(samples: &[[f64; 3]], sp: [f64; 3]) -> f64 {
    (samples
        .iter()
        .map(|p| (0..3).map(|i| (p[i] - sp[i]).powi(2)).sum::<f64>())
        .sum::<f64>()
        / samples.len() as f64)
        .sqrt()
}

#[test]
fn hover_within_10_cm_rms_for_60_s() {
    let mut lab = Lab::start(
        81,
        SimParams {
            start_position_world_m: [0.4, 0.3],
            ..SimParams::default()
        },
        "",
    );
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    std::thread::sleep(Duration::from_secs(6));
    let samples = lab.record(60.0);
    let e = rms(&samples, [0.0, 0.0, 1.0]);
    eprintln!(
        "adis-fw hover: RMS {e:.3} m over {} samples (60 s)",
        samples.len()
    );
    assert!(samples.len() > 5000, "truth at 100 Hz: {}", samples.len());
    assert!(e < 0.10, "RMS {e}");
    let tel = lab.telemetry.lock().unwrap().clone();
    assert!(tel.len() > 500, "telemetry at 10 Hz: {}", tel.len());
    let last = tel.last().unwrap();
    assert_eq!(last.drone_id, 7);
    assert_eq!(last.controller.as_str(), "hover");
    assert_eq!(last.failsafe, link::Failsafe::None);
    assert!(
        last.debug.iter().any(|d| d.name == "err_x"),
        "controller debug values reach the host"
    );
    assert!(
        (30_000..=37_000).contains(&last.loop_period_us_p50),
        "{}",
        last.loop_period_us_p50
    );
    lab.act_ok(Action::Land);
    lab.wait_for_state("LANDED", 8.0);
    let log = lab.stop();
    assert!(log.contains("adis-fw"), "{log}");
}

#[test]
fn pid_position_hold() {
    let mut lab = Lab::start(
        82,
        SimParams {
            start_position_world_m: [-0.5, 0.5],
            ..SimParams::default()
        },
        "controller = \"pid\"",
    );
    lab.act_ok(Action::SetSetpoint {
        position_world_m: [0.5, -0.2, 1.2],
        yaw_rad: 0.5,
    });
    lab.act_ok(Action::Takeoff);
    lab.wait_for_state("HOVERING", 8.0);
    std::thread::sleep(Duration::from_secs(10));
    let samples = lab.record(20.0);
    let e = rms(&samples, [0.5, -0.2, 1.2]);
    eprintln!("adis-fw pid: RMS {e:.3} m");
    assert!(e < 0.10, "RMS {e}");
    let yaw = lab.latest()["yaw_rad"].as_f64().unwrap();
    assert!((yaw - 0.5).abs() < 0.1, "yaw set-point: {yaw}");
    lab.stop();
}

#[test]
fn figure8_within_15_cm_for_95_percent() {
    let mut lab = Lab::start(83, SimParams::default(), "");
    lab.takeoff("figure8", [0.0, 0.0, 1.0]);
    std::thread::sleep(Duration::from_secs(3));
    let samples = lab.record(24.0);
    let path: Vec<[f32; 2]> = (0..2000)
        .map(|i| drone_fw::examples::Figure8::reference([0.0, 0.0], 12.0, i as f32 * 0.006).0)
        .collect();
    let far = samples
        .iter()
        .filter(|p| {
            path.iter()
                .map(|q| ((p[0] as f32 - q[0]).powi(2) + (p[1] as f32 - q[1]).powi(2)).sqrt())
                .fold(f32::INFINITY, f32::min)
                > 0.15
        })
        .count();
    let frac = far as f64 / samples.len() as f64;
    eprintln!(
        "adis-fw figure-8: {:.1} % of {} samples beyond 0.15 m",
        100.0 * frac,
        samples.len()
    );
    assert!(frac <= 0.05, "{frac}");
    lab.stop();
}

#[test]
fn waypoint_mission_lands_at_the_end() {
    let mut lab = Lab::start(84, SimParams::default(), "");
    lab.takeoff("waypoints", [0.0, 0.0, 1.0]);
    lab.wait_for_state("LANDED", 50.0);
    let truth = lab.truth.lock().unwrap().clone();
    for off in &drone_fw::examples::Waypoints::OFFSETS[..4] {
        let near = truth.iter().any(|v| {
            let p = &v["position_world_m"];
            ((p[0].as_f64().unwrap() as f32 - off[0]).powi(2)
                + (p[1].as_f64().unwrap() as f32 - off[1]).powi(2))
            .sqrt()
                < 0.15
        });
        assert!(near, "never near {off:?}");
    }
    lab.stop();
}

#[test]
fn failsafes_and_emergency_with_the_binary() {
    let mut lab = Lab::start(85, SimParams::default(), "");
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    std::thread::sleep(Duration::from_secs(2));
    // Fixes stop: hover after 500 ms, land after 2 s.
    lab.fixes_on.store(false, Ordering::Relaxed);
    lab.wait_for_failsafe(link::Failsafe::FixStaleHover, 1.5);
    assert_eq!(lab.latest()["control_state"], "HOVERING");
    lab.wait_for_state("TRANS_LANDING", 3.0);
    // Telemetry comes at 10 Hz: it may trail the drone's state by up to 100 ms.
    lab.wait_for_failsafe(link::Failsafe::FixLostLanding, 0.5);
    lab.wait_for_state("LANDED", 6.0);
    // Fixes back, take off again, then an emergency: motors cut within a tick.
    lab.fixes_on.store(true, Ordering::Relaxed);
    lab.act_ok(Action::Takeoff);
    lab.wait_for_state("HOVERING", 8.0);
    let t = Instant::now();
    assert_eq!(lab.act(Action::Emergency), AckResult::Ok);
    lab.wait_for_state("DEFAULT", 1.0);
    let dt = t.elapsed();
    eprintln!(
        "emergency: command to motors cut in {:.1} ms (truth stream at 100 Hz)",
        dt.as_secs_f64() * 1000.0
    );
    assert!(dt < Duration::from_millis(100), "{dt:?}");
    lab.stop();
}

/// Drives the console with Debian's telnet client, as a user would.
#[test]
fn console_with_a_real_telnet_client() {
    if Proc::new("telnet")
        .arg("-?")
        .stderr(Stdio::null())
        .stdout(Stdio::null())
        .status()
        .is_err()
    {
        assert!(
            std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "telnet missing (scripts/setup.sh installs it)"
        );
        eprintln!("SKIPPED: telnet missing");
        return;
    }
    let lab = Lab::start(86, SimParams::default(), "");
    let mut telnet = Proc::new("telnet")
        .args([lab.fw_ip.as_str(), "2323"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut input = telnet.stdin.take().unwrap();
    let out = telnet.stdout.take().unwrap();
    let lines = Arc::new(Mutex::new(Vec::<String>::new()));
    {
        let lines = lines.clone();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                lines.lock().unwrap().push(l);
            }
        });
    }
    let mut say = |cmd: &str, wait_ms: u64| {
        writeln!(input, "{cmd}").unwrap();
        input.flush().unwrap();
        std::thread::sleep(Duration::from_millis(wait_ms));
    };
    say("help", 300);
    say("controllers", 300);
    say("start nosuch", 300);
    say("start hover", 300);
    say("goto 0.5 0 1.0", 300);
    say("set kp 1.3", 300);
    say("frobnicate", 300);
    say("takeoff", 7000);
    say("status", 500);
    say("log", 1500);
    say("log", 300);
    say("land", 5000);
    say("status", 500);
    say("quit", 500);
    let _ = telnet.wait();
    let text = lines.lock().unwrap().join("\n");
    let log = lab.stop();
    eprintln!("{text}");
    for needle in [
        "ADIS onboard console",
        "goto X Y Z [YAW]",
        "figure8",
        "refused: UnknownController",
        "started hover",
        "unknown command \"frobnicate\"",
        "Flying at (",
        "controller hover",
        "[log] ",
        "log off",
        "Landed",
        "bye",
    ] {
        assert!(
            text.contains(needle),
            "{needle:?} not in the console output:\n{text}\n--- adis-fw log:\n{log}"
        );
    }
}
