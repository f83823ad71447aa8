//! `adis fly`: the onboard runtime on a host computer (the paper's figures 1 and 2), in real
//! time against the simulator. The software-in-the-loop flights of drone-fw/tests/sil.rs, with
//! the very same pass rules (drone-fw/tests/lab/scenarios.rs), run here with `adis fly` instead
//! of `adis-fw` and a Wi-Fi-like link between the host and the drone (10-20 ms each way, 5 %
//! loss each way, `lab::Wifi::LAB`). Then a fleet of two drones from one `adis fly` process,
//! with fixes from `adis sim --mocap-to` and commands from `adis command`, one of them through
//! 30 % loss.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_common::io::retry_interrupted;
use adis_tests::common;
use adis_tests::lab;

use adis_sim::SimParams;
use common::{Sim, WAIT};
use lab::{scenarios, Lab, Wifi};
use navdata::link::{self, LinkKey, Message};
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn adis() -> &'static str {
    adis_tests::common::adis_bin()
}

fn host(n: u8) -> impl Fn(SimParams, &str) -> Lab {
    move |p, e| Lab::start_wifi(n, p, e, &[adis(), "fly", "--no-log"], Wifi::LAB)
}

fn log_counts(
    path: &std::path::Path,
) -> (
    std::collections::BTreeMap<String, usize>,
    Vec<adis_flightlog::Logged>,
) {
    let msgs = adis_flightlog::read(&std::fs::read(path).unwrap()).unwrap();
    let mut counts = std::collections::BTreeMap::new();
    for m in &msgs {
        *counts.entry(m.topic.clone()).or_insert(0) += 1;
    }
    (counts, msgs)
}

#[test]
fn fly_hover_flies_and_lands() {
    scenarios::hover(&host(121));
}

#[test]
fn fly_pid_position_hold() {
    scenarios::pid(&host(122));
}

#[test]
fn fly_figure8_flies_the_figure() {
    scenarios::figure8(&host(123));
}

#[test]
fn fly_waypoint_mission_lands_at_the_end() {
    scenarios::waypoints(&host(124));
}

#[test]
fn fly_failsafes_and_emergency() {
    scenarios::failsafes_and_emergency(&host(125));
}

#[test]
fn fly_navdata_and_battery_failsafes() {
    scenarios::navdata_and_battery_failsafes(&host(126));
}

/// The console on the host is the onboard one: the same commands and answers, its own banner.
#[test]
fn fly_console_is_the_onboard_console() {
    let lab = host(127)(SimParams::default(), "");
    // Its status below reports the navdata handshake done: wait for it.
    lab.wait_for_link(30.0);
    let out =
        lab.console("help\r\ncontrollers\r\nstart nosuch\r\nstart pid\r\nset kp 1.3\r\nstatus");
    for needle in [
        "ADIS console on the host for drone 7 (127.0.2.127)",
        "goto X Y Z [YAW]",
        "figure8",
        "refused: UnknownController",
        "started pid",
        "link Streaming",
        "controller pid",
        "bye",
    ] {
        assert!(out.contains(needle), "{needle:?} not in:\n{out}");
    }
    lab.stop();
}

/// Control states and positions from a simulated drone's ground truth.
type Track = Arc<Mutex<Vec<(String, [f64; 3])>>>;

/// Ctrl-C on `adis fly` lands the flying drone, then the process exits cleanly.
#[test]
fn fly_ctrl_c_lands_then_quits() {
    let log_path =
        std::env::temp_dir().join(format!("adis-fly-ctrl-c-{}.mcap", std::process::id()));
    let log_arg = log_path.to_str().unwrap();
    let mut lab = Lab::start_wifi(
        128,
        SimParams::default(),
        "",
        &[adis(), "fly", "--log", log_arg],
        Wifi::LAB,
    );
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    // The scenario: a drone flying for 2 s when Ctrl-C comes.
    std::thread::sleep(Duration::from_secs(2));
    let pid = lab.fw.id().to_string();
    // The shell's builtin kill: no procps needed, no unsafe signal call here.
    let sent = Command::new("sh")
        .args(["-c", &format!("kill -INT {pid}")])
        .status()
        .unwrap();
    assert!(sent.success());
    lab.wait_for_state("TRANS_LANDING", 1.0);
    lab.wait_for_state("LANDED", 8.0);
    let t = Instant::now();
    let status = loop {
        if let Some(s) = lab.fw.try_wait().unwrap() {
            break s;
        }
        assert!(
            t.elapsed() < Duration::from_secs(3),
            "adis fly still running after landing"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status:?}");
    let log = lab.stop();
    assert!(log.contains("landing every drone"), "{log}");
    // The flight log was finished on the way out: the fixes the drone took, its telemetry,
    // the commands it got (set-point, controller, take-off) and its answers.
    assert!(log.contains(&format!("flight log: {log_arg}")), "{log}");
    let (counts, msgs) = log_counts(&log_path);
    assert!(
        counts.get("/fixes").copied().unwrap_or(0) > 60,
        "{counts:?}"
    );
    assert!(
        counts.get("/telemetry/drone-7").copied().unwrap_or(0) > 20,
        "{counts:?}"
    );
    assert!(
        counts.get("/commands").copied().unwrap_or(0) >= 3,
        "{counts:?}"
    );
    assert_eq!(
        counts.get("/commands"),
        counts.get("/command_acks"),
        "{counts:?}"
    );
    // The telemetry is the drone's own, with its sequence numbers in order.
    let seqs: Vec<u64> = msgs
        .iter()
        .filter(|m| m.topic == "/telemetry/drone-7")
        .map(|m| {
            assert_eq!(m.value["sender"], 7);
            m.value["seq"].as_u64().unwrap()
        })
        .collect();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]));
    assert!(msgs
        .iter()
        .any(|m| m.topic.starts_with("/telemetry") && m.value["phase"] == "Flying"));
    let _ = std::fs::remove_file(&log_path);
}

/// The paper's figure 1: the localization server (`adis::server`, synthetic
/// ceiling camera over the simulated drone, tracking, PositionFix streaming) and `adis fly` on
/// one host, the drone across the Wi-Fi-like link: the hover holds on the server's fixes.
#[test]
fn fly_hovers_on_the_localization_servers_fixes() {
    let n = 129u8;
    let mut lab = host(n)(
        SimParams {
            start_position_world_m: [0.4, -0.3],
            ..SimParams::default()
        },
        "",
    );
    lab.fixes_on.store(false, Ordering::Relaxed); // the lab's own camera off: the server's instead
    let (server, stop_tx) =
        lab::localization_server(n, format!("{}:5570", lab.fw_ip).parse().unwrap(), vec![]);
    // The server's fixes reach the firmware before the hover controller starts.
    lab.wait_for_fixes(30.0);
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    // It hovers on the server's fixes: 2 s to settle, 5 s watched (the server's fixes over
    // Wi-Fi, 60 s within 10 cm: vclock_sil::virtual_host_hover_within_10_cm_rms_for_60_s).
    std::thread::sleep(Duration::from_secs(2));
    let samples = lab.record(5.0);
    let e = lab::rms(&samples, [0.0, 0.0, 1.0]);
    let tel = lab.telemetry.lock().unwrap().clone();
    lab.act_ok(link::Action::Land);
    lab.wait_for_state("LANDED", 8.0);
    let _ = stop_tx.send(true);
    let stats = server.join().unwrap();
    lab.stop();
    eprintln!(
        "adis fly on the localization server's fixes (server {:.1} Hz), over Wi-Fi: hover RMS {e:.3} m over 5 s",
        stats.rate_hz
    );
    assert!(e < 0.30, "hover RMS {e}");
    // A loaded machine may hold a fix back past 500 ms (a stale-fix hover); never a landing.
    assert!(
        tel.iter().all(|t| !matches!(
            t.failsafe,
            link::Failsafe::FixLostLanding | link::Failsafe::NavdataLostLanding
        )),
        "a landing failsafe fired"
    );
}

/// Subscribes to a simulated drone's ground truth (JSON, 100 Hz) and keeps its positions.
fn truth(sim: &str, stop: Arc<AtomicBool>) -> Track {
    let out = Arc::new(Mutex::new(Vec::new()));
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    sock.send_to(b"truth", (sim, 5560)).unwrap();
    let o = out.clone();
    std::thread::spawn(move || {
        let mut b = [0u8; 4096];
        while !stop.load(Ordering::Relaxed) {
            if let Ok(n) = retry_interrupted(|| sock.recv(&mut b)) {
                let v: serde_json::Value = serde_json::from_slice(&b[..n]).unwrap();
                let p = &v["position_world_m"];
                let p = [0, 1, 2].map(|i| p[i].as_f64().unwrap());
                o.lock()
                    .unwrap()
                    .push((v["control_state"].as_str().unwrap().to_string(), p));
            }
        }
    });
    out
}

fn adis_command(dir: &std::path::Path, to: &str, words: &[&str]) -> (bool, String) {
    let out = Command::new(adis())
        .args(["command", "--drone", to, "--key"])
        .arg(dir.join("lab.key"))
        .args(words)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(!text.contains("panicked"), "{text}");
    (out.status.success(), text)
}

/// Waits until the console on `addr` answers and its `status` says `link Streaming` (the flight
/// core runs, its navdata handshake is done); panics after [`WAIT`].
fn wait_for_streaming(addr: &str) {
    let addr: std::net::SocketAddr = addr.parse().unwrap();
    let key = navdata::link::LinkKey::from_hex(lab::KEY_HEX).unwrap();
    let mut said = String::new();
    let ok = common::poll_until(WAIT, || {
        let Ok(s) = std::net::TcpStream::connect(addr) else {
            return false;
        };
        said = lab::console_session(s, &key, "status");
        said.contains("link Streaming")
    });
    assert!(
        ok,
        "no navdata handshake on {addr} after {WAIT:?}; its console said:\n{said}"
    );
}

struct Kill(std::process::Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The paper's figure 2: one host process flies two drones. `adis sim` simulates them and their
/// ceiling camera (`--mocap-to`, one fix stream with both markers), `adis fly --drone A --drone
/// B` runs two flight cores, each with its own console and command port, and `adis command`
/// steers each, drone 2's commands crossing a relay that loses 30 % of the datagrams.
#[test]
fn two_drones_from_one_adis_fly_process() {
    let dir = std::env::temp_dir().join(format!("adis-fleet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("lab.key"), format!("{}\n", lab::KEY_HEX)).unwrap();
    std::fs::write(
        dir.join("fleet.toml"),
        "[link]\ncommands_listen = \"127.0.6.100:5572\"\n[console]\nlisten = \"127.0.6.100:2323\"\n",
    )
    .unwrap();
    let key = dir.join("lab.key");
    let key = key.to_str().unwrap();
    let sim = Sim::start(&[
        "--drones",
        "2",
        "--ip",
        "127.0.6.1",
        "--seed",
        "5",
        "--mocap-to",
        "127.0.6.100:5570",
        "--mocap-key",
        key,
    ]);
    let tele = UdpSocket::bind("127.0.0.1:0").unwrap();
    let tele_to = tele.local_addr().unwrap().to_string();
    // The telemetry destination, a link party from the start: the drones get its session at
    // once.
    let tele = lab::LinkListener::spawn(tele, &LinkKey::from_hex(lab::KEY_HEX).unwrap(), 0x8008);
    let fly = Kill(
        Command::new(adis())
            .args([
                "fly",
                "--drone",
                "127.0.6.1",
                "--drone",
                "127.0.6.2",
                "--controller",
                "hover",
                "--key",
                key,
                "--fixes-listen",
                "127.0.6.100:5570",
                "--telemetry-to",
                &tele_to,
                "--log",
            ])
            .arg(dir.join("fleet.mcap"))
            .arg("--config")
            .arg(dir.join("fleet.toml"))
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let stop = Arc::new(AtomicBool::new(false));
    let truths = [
        truth("127.0.6.1", stop.clone()),
        truth("127.0.6.2", stop.clone()),
    ];
    let lossy = Wifi {
        delay_ms: 0.0,
        jitter_ms: 0.0,
        loss: 0.3,
    };
    let relay2 = lab::lossy_relay(
        "127.0.6.101:5573",
        "127.0.6.100:5573".parse().unwrap(),
        lossy,
        7,
    )
    .to_string();
    // Each flight core up, its navdata handshake done.
    wait_for_streaming("127.0.6.100:2323");
    wait_for_streaming("127.0.6.100:2324");
    let setpoints = [[0.3, 0.2, 1.0], [1.2, -0.2, 1.3]];
    let to = ["127.0.6.100:5572", relay2.as_str()];
    for k in 0..2 {
        let sp = setpoints[k].map(|v: f64| v.to_string());
        let (ok, text) = adis_command(&dir, to[k], &["setpoint", &sp[0], &sp[1], &sp[2]]);
        assert!(ok, "{text}");
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let (ok, text) = adis_command(&dir, to[k], &["takeoff"]);
            if ok {
                break;
            }
            assert!(text.contains("Busy") && Instant::now() < deadline, "{text}");
            std::thread::sleep(Duration::from_millis(300));
        }
    }
    // Both fly to their set-points: 8 s, then 4 s watched (two drones within 10 cm on the
    // server's fixes: vlab_demo, and each flight's rules: vclock_sil).
    std::thread::sleep(Duration::from_secs(8));
    let start = truths.each_ref().map(|t| t.lock().unwrap().len());
    std::thread::sleep(Duration::from_secs(4));
    for k in 0..2 {
        let s: Vec<[f64; 3]> = truths[k].lock().unwrap()[start[k]..]
            .iter()
            .map(|x| x.1)
            .collect();
        let e = lab::rms(&s, setpoints[k]);
        eprintln!(
            "two drones from one adis fly: drone {} RMS {e:.3} m over {} samples",
            k + 1,
            s.len()
        );
        // 400 at 100 Hz on an idle machine, 80 seen at load 12.
        assert!(s.len() > 10, "{}", s.len());
        assert!(e < 0.30, "drone {}: RMS {e}", k + 1);
    }
    // Both drones' telemetry, each with its own id, from the one process.
    let keyv = LinkKey::from_hex(lab::KEY_HEX).unwrap();
    let mut ids = std::collections::BTreeSet::new();
    for (h, m) in tele.messages() {
        if let Message::Telemetry(tm) = m {
            assert_eq!(h.sender, tm.drone_id);
            if tm.controller.as_str() == "hover" {
                ids.insert(tm.drone_id);
            }
        }
    }
    assert_eq!(ids.into_iter().collect::<Vec<_>>(), [1, 2]);
    // Each drone has its own console.
    let console = |port: u16| {
        let s = std::net::TcpStream::connect(("127.0.6.100", port)).unwrap();
        lab::console_session(s, &keyv, "status")
    };
    let c2 = console(2324);
    assert!(
        c2.contains("for drone 2 (127.0.6.2)") && c2.contains("Flying at ("),
        "{c2}"
    );
    // Emergency on drone 1 only; drone 2 goes on flying; then drone 2 lands.
    let (ok, text) = adis_command(&dir, to[0], &["emergency"]);
    assert!(ok && text.contains("3 sent at once"), "{text}");
    let last = |k: usize| truths[k].lock().unwrap().last().unwrap().0.clone();
    common::poll_until(WAIT, || last(0) == "DEFAULT");
    assert_eq!(last(0), "DEFAULT");
    assert!(
        matches!(last(1).as_str(), "HOVERING" | "FLYING"),
        "{}",
        last(1)
    );
    let (ok, text) = adis_command(&dir, to[1], &["land"]);
    assert!(ok, "{text}");
    common::poll_until(WAIT, || last(1) == "LANDED");
    assert_eq!(last(1), "LANDED");
    stop.store(true, Ordering::Relaxed);
    // Ctrl-C: the process finishes its flight log, then exits.
    let mut fly = fly;
    let sent = Command::new("sh")
        .args(["-c", &format!("kill -INT {}", fly.0.id())])
        .status()
        .unwrap();
    assert!(sent.success());
    let t = Instant::now();
    while fly.0.try_wait().unwrap().is_none() {
        assert!(
            t.elapsed() < Duration::from_secs(15),
            "adis fly did not quit"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    sim.stop();
    // One log for the fleet: both drones' telemetry, the commands of both command ports,
    // and each fix datagram once although both drones took it.
    let (counts, msgs) = log_counts(&dir.join("fleet.mcap"));
    eprintln!("two drones from one adis fly: flight log {counts:?}");
    for id in [1, 2] {
        assert!(
            counts
                .get(&format!("/telemetry/drone-{id}"))
                .copied()
                .unwrap_or(0)
                // 10 Hz over the run's 20 s or so (159 seen for one drone at load 6).
                > 40,
            "{counts:?}"
        );
    }
    // Each datagram is one drone's (its receiver id), numbered in that drone's session.
    let fixes: Vec<(u64, u64, u64)> = msgs
        .iter()
        .filter(|m| m.topic == "/fixes")
        .map(|m| {
            (
                m.value["sender"].as_u64().unwrap(),
                m.value["receiver"].as_u64().unwrap(),
                m.value["seq"].as_u64().unwrap(),
            )
        })
        .collect();
    let distinct: std::collections::BTreeSet<_> = fixes.iter().collect();
    // 30 Hz fixes over the whole run on an idle machine (above 600).
    assert!(fixes.len() > 150, "{} fixes", fixes.len());
    assert_eq!(distinct.len(), fixes.len(), "a fix datagram logged twice");
    let actions: Vec<String> = msgs
        .iter()
        .filter(|m| m.topic == "/commands")
        .map(|m| m.value["action"].to_string())
        .collect();
    for want in ["Takeoff", "Emergency", "Land", "SetSetpoint"] {
        assert!(
            actions.iter().any(|a| a.contains(want)),
            "{want} not in {actions:?}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The paper's figure 2b: two `adis fly` processes (as on two external computers), one drone
/// each, from one fix stream (`adis sim --mocap-to` to both). Each keeps its own drone's marker.
#[test]
fn two_adis_fly_processes_one_drone_each() {
    let dir = std::env::temp_dir().join(format!("adis-two-procs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("lab.key"), format!("{}\n", lab::KEY_HEX)).unwrap();
    let key = dir.join("lab.key").display().to_string();
    let _sim = Sim::start(&[
        "--drones",
        "2",
        "--ip",
        "127.0.7.1",
        "--seed",
        "9",
        "--mocap-to",
        "127.0.7.100:5570",
        "--mocap-to",
        "127.0.7.101:5570",
        "--mocap-key",
        &key,
    ]);
    let mut procs = Vec::new();
    for k in 0..2u8 {
        let host = format!("127.0.7.{}", 100 + k);
        let cfg = dir.join(format!("p{k}.toml"));
        std::fs::write(
            &cfg,
            format!(
                "drone_id = {id}\nmarker_ids = [{id}]\ncontroller = \"hover\"\n[drone]\naddress = \"127.0.7.{d}\"\n[link]\nkey_file = \"lab.key\"\nfixes_listen = \"{host}:5570\"\ncommands_listen = \"{host}:5572\"\n[console]\nlisten = \"{host}:2323\"\n",
                id = k + 1,
                d = k + 1
            ),
        )
        .unwrap();
        procs.push(Kill(
            Command::new(adis())
                .args(["fly", "--no-log", "--config"])
                .arg(&cfg)
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        ));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let truths = [
        truth("127.0.7.1", stop.clone()),
        truth("127.0.7.2", stop.clone()),
    ];
    // Each process up, its navdata handshake done.
    wait_for_streaming("127.0.7.100:2323");
    wait_for_streaming("127.0.7.101:2323");
    let setpoints: [[f64; 3]; 2] = [[-0.2, 0.3, 1.1], [1.7, 0.2, 0.9]];
    for (k, sp) in setpoints.iter().enumerate() {
        let to = format!("127.0.7.{}:5572", 100 + k);
        let sp = sp.map(|v| v.to_string());
        let (ok, text) = adis_command(&dir, &to, &["setpoint", &sp[0], &sp[1], &sp[2]]);
        assert!(ok, "{text}");
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let (ok, text) = adis_command(&dir, &to, &["takeoff"]);
            if ok {
                break;
            }
            assert!(text.contains("Busy") && Instant::now() < deadline, "{text}");
            std::thread::sleep(Duration::from_millis(300));
        }
    }
    // The pass rule: 12 s to reach the set-points and settle, then 8 s measured.
    std::thread::sleep(Duration::from_secs(12));
    let start = truths.each_ref().map(|t| t.lock().unwrap().len());
    std::thread::sleep(Duration::from_secs(8));
    for k in 0..2 {
        let s: Vec<[f64; 3]> = truths[k].lock().unwrap()[start[k]..]
            .iter()
            .map(|x| x.1)
            .collect();
        let e = lab::rms(&s, setpoints[k]);
        eprintln!("two adis fly processes: drone {} RMS {e:.3} m", k + 1);
        // A count of ground-truth samples enough for an RMS over the 8 s, not a rate: the
        // simulator sends one per 10 ms of simulated time and skips those a stall made it miss
        // (471 of 800 reached this thread once, with two busy loops and a load average of 14).
        assert!(
            s.len() >= 200 && e < 0.10,
            "drone {}: RMS {e} over {}",
            k + 1,
            s.len()
        );
    }
    stop.store(true, Ordering::Relaxed);
    drop(procs);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Bad input at the command line or in the configuration gets a clear error, never a panic.
#[test]
fn fly_and_command_refuse_bad_input_clearly() {
    let dir = std::env::temp_dir().join(format!("adis-flycli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("lab.key"), lab::KEY_HEX).unwrap();
    let key = dir.join("lab.key").display().to_string();
    let run = |args: &[&str]| {
        let out = Command::new(adis())
            .args(args)
            .current_dir(&dir)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stderr).into_owned()
            + &String::from_utf8_lossy(&out.stdout);
        assert!(!text.contains("panicked"), "{text}");
        (out.status.code(), text)
    };
    let cfg = |name: &str, text: &str| {
        std::fs::write(dir.join(name), text).unwrap();
        dir.join(name).display().to_string()
    };
    let ok = run(&[
        "fly",
        "--drone",
        "127.0.0.1",
        "--drone",
        "127.0.0.2",
        "--key",
        &key,
        "--check-config",
    ]);
    assert_eq!(ok.0, Some(0), "{}", ok.1);
    assert!(
        ok.1.contains("drone 2 markers [2]") && ok.1.contains("console on 127.0.0.1:2324"),
        "{}",
        ok.1
    );
    let two = cfg(
        "two.toml",
        "controller = \"pid\"\n[link]\nkey_file = \"lab.key\"\n[[drones]]\naddress = \"127.0.0.1\"\n[[drones]]\naddress = \"127.0.0.2\"\nmarker_ids = [5]\nconsole_listen = \"127.0.0.1:2400\"\n",
    );
    let ok = run(&["fly", "--config", &two, "--check-config"]);
    assert_eq!(ok.0, Some(0), "{}", ok.1);
    assert!(
        ok.1.contains("drone 2 markers [5]") && ok.1.contains("127.0.0.1:2400"),
        "{}",
        ok.1
    );
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["fly".into(), "--check-config".into()], "no drone"),
        (vec!["fly".into(), "--drone".into(), "127.0.0.1:5556".into(), "--key".into(), key.clone(), "--check-config".into()], "without a port"),
        (vec!["fly".into(), "--drone".into(), "127.0.0.1".into(), "--check-config".into()], "lab key is missing"),
        (vec!["fly".into(), "--drone".into(), "127.0.0.1".into(), "--key".into(), key.clone(), "--controller".into(), "nope".into(), "--check-config".into()], "not compiled in"),
        (vec!["fly".into(), "--drone".into(), "no such host".into(), "--key".into(), key.clone(), "--check-config".into()], "drone.address"),
        (vec!["fly".into(), "--drone".into(), "127.0.0.1".into(), "--key".into(), "/nonexistent.key".into(), "--check-config".into()], "cannot read the lab key"),
        (vec!["fly".into(), "--config".into(), two.clone(), "--drone".into(), "127.0.0.3".into(), "--check-config".into()], "give them in one place"),
        (vec!["fly".into(), "--config".into(), cfg("dup.toml", "[link]\nkey_file = \"lab.key\"\n[[drones]]\naddress = \"127.0.0.1\"\n[[drones]]\naddress = \"127.0.0.2\"\ndrone_id = 1\n"), "--check-config".into()], "two drones have the id 1"),
        (vec!["fly".into(), "--config".into(), cfg("port.toml", "[link]\nkey_file = \"lab.key\"\n[[drones]]\naddress = \"127.0.0.1\"\n[[drones]]\naddress = \"127.0.0.2\"\nconsole_listen = \"127.0.0.1:2323\"\n"), "--check-config".into()], "taken by another drone"),
        (vec!["fly".into(), "--config".into(), cfg("key.toml", "[link]\nkey_file = \"lab.key\"\n[[drones]]\naddres = \"127.0.0.1\"\n"), "--check-config".into()], "unknown key `addres`"),
        (vec!["fly".into(), "--config".into(), cfg("bad.toml", "[link]\nkey_file = \"lab.key\"\n[[drones]]\naddress = \"127.0.0.1\"\ndrone_id = -4\n"), "--check-config".into()], "drone_id"),
        (vec!["fly".into(), "--config".into(), cfg("fs.toml", "[link]\nkey_file = \"lab.key\"\n[failsafe]\nfix_hover_ms = 5000\n"), "--check-config".into()], "fix_hover_ms < fix_land_ms"),
        (vec!["fly".into(), "--config".into(), cfg("toml.toml", "this is = not [toml"), "--check-config".into()], "TOML parse error"),
        (vec!["command".into(), "--drone".into(), "127.0.0.1".into(), "--key".into(), key.clone(), "fly".into()], "unknown command \"fly\""),
        (vec!["command".into(), "--drone".into(), "127.0.0.1".into(), "--key".into(), key.clone(), "setpoint".into(), "1".into(), "x".into(), "1".into()], "not a finite number"),
        (vec!["command".into(), "--drone".into(), "127.0.0.1".into(), "--key".into(), key.clone(), "--timeout".into(), "-1".into(), "land".into()], "--timeout"),
        (vec!["command".into(), "--drone".into(), "127.0.0.1".into(), "--key".into(), "/nonexistent.key".into(), "land".into()], "cannot read the lab key"),
    ];
    for (args, want) in cases {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, text) = run(&a);
        // A bad value of a flag is a usage error (2), the rest a refusal (1).
        let usage = args.iter().any(|a| a == "--timeout");
        assert_eq!(code, Some(if usage { 2 } else { 1 }), "{args:?}: {text}");
        assert!(text.contains(want), "{args:?}: expected {want:?} in {text}");
    }
    // No drone there: the command times out (exit 3) and says it may not have been applied.
    let (code, text) = run(&[
        "command",
        "--drone",
        "127.0.6.250",
        "--key",
        &key,
        "--timeout",
        "0.3",
        "land",
    ]);
    assert_eq!(code, Some(3), "{text}");
    assert!(text.contains("may or may not have been applied"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
