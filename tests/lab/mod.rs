//! A simulated lab for the software-in-the-loop tests and the soak benchmark: the simulator
//! (`adis_sim`, in this process, on its own loopback address with a real drone's ports),
//! the real `adis-fw` binary, and a ceiling camera that turns the simulator's ground truth into
//! position fixes the way a real one sees them (eq. 8 in reverse, 1 cm noise, 33 ms latency,
//! 10 % loss), sealed on the ADIS link. Between the firmware and the drone sits a relay that can
//! cut the navdata or act as a Wi-Fi link ([`Wifi`]: delay, jitter, loss), for `adis fly` on a
//! host computer. Shared by path with host-sdk's tests and benchmarks.
#![allow(
    dead_code,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

pub mod scenarios;
pub mod vclock;

use crate::common::{poll_until, Lines, WAIT};
use adis_common::io::retry_interrupted;
use adis_common::rng::Rng;
use adis_sim::{net, SimDrone, SimParams};
use navdata::link::{self, AckResult, Action, LinkKey, MarkerFix, Message, PositionFix};
use serde_json::Value;
use std::collections::VecDeque;
use std::io::Read;
use std::net::{IpAddr, SocketAddr, UdpSocket};
use std::process::{Child, Command as Proc, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub const KEY_HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

/// On a console connection: reads the greeting, logs in with `key` (the answer to its
/// challenge), sends `lines` and `quit`, and returns everything the console said (its
/// telnet negotiation included) once it closes.
pub fn console_session(mut s: std::net::TcpStream, key: &LinkKey, lines: &str) -> String {
    use drone_fw::console;
    use std::io::Write;
    s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    let challenge = loop {
        let text = String::from_utf8_lossy(&out).into_owned();
        if text.contains(console::LOGIN_PROMPT) {
            if let Some(c) = console::parse_challenge(&text) {
                break c;
            }
        }
        match retry_interrupted(|| s.read(&mut buf)) {
            Ok(n) if n > 0 => out.extend_from_slice(&buf[..n]),
            _ => panic!("no login challenge from the console: {text:?}"),
        }
    };
    let answer = console::ConsoleKey::new(key).answer(challenge.0, &challenge.1);
    s.write_all(format!("auth {}\r\n{lines}\r\nquit\r\n", console::to_hex(&answer)).as_bytes())
        .unwrap();
    let _ = s.read_to_end(&mut out);
    String::from_utf8_lossy(&out).into_owned()
}
const CAM_H: f32 = 3.0;
/// Lines of the simulator's log a lab keeps.
const SIM_LOG_LINES: usize = 200;
const CAM_XY: [f32; 2] = [0.5, -0.5];

/// A link between the firmware and the drone: every datagram, each way, is lost with
/// probability `loss`, else delivered `delay_ms` plus a uniform `0..jitter_ms` later, in order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wifi {
    pub delay_ms: f64,
    pub jitter_ms: f64,
    pub loss: f64,
}

impl Wifi {
    /// The loopback inside the drone: nothing added.
    pub const NONE: Wifi = Wifi {
        delay_ms: 0.0,
        jitter_ms: 0.0,
        loss: 0.0,
    };
    /// A busy lab Wi-Fi (the paper's section 7 reports dropped UDP datagrams in dense networks):
    /// 10-20 ms one way, 5 % loss each way.
    pub const LAB: Wifi = Wifi {
        delay_ms: 10.0,
        jitter_ms: 10.0,
        loss: 0.05,
    };
}

/// The `adis-fw` binary.
pub fn adis_fw() -> &'static str {
    crate::common::adis_fw_bin()
}

/// A fix-to-command latency probe: the camera offsets the next `armed` fixes by
/// [`PROBE_OFFSET_M`] (as if the drone had jumped), noting when the first leaves the
/// localization side; the relay notes when the first AT*PCMD answering it (a tilt of at least
/// [`PROBE_TILT`]) reaches the drone.
#[derive(Debug, Default)]
pub struct Probe {
    pub armed: u8,
    pub sent_at: Option<Instant>,
    pub answered_at: Option<Instant>,
}

/// How far a probe fix is off, m (x, world frame): enough to saturate the hover controller's tilt.
pub const PROBE_OFFSET_M: f32 = 2.0;
/// The normalised tilt that answers a probe (a hover holds below 0.15).
pub const PROBE_TILT: f32 = 0.5;

pub struct Lab {
    /// Fix-to-command latency probe (see [`Lab::probe_latency`]).
    pub probe: Arc<Mutex<Probe>>,
    /// What flies the drone (`adis-fw`, `adis fly`, ...), for the reports.
    pub label: String,
    pub fw: Child,
    pub fw_ip: String,
    stop: Arc<AtomicBool>,
    pub fixes_on: Arc<AtomicBool>,
    /// Clear to cut the navdata on its way from the drone to the firmware (AT commands still go).
    pub navdata_on: Arc<AtomicBool>,
    pub truth: Arc<Mutex<Vec<Value>>>,
    sim_stop: tokio::sync::watch::Sender<bool>,
    key: LinkKey,
    cmd: adis::link_io::LinkSocket,
    next_id: u32,
    pub telemetry: Arc<Mutex<Vec<link::Telemetry>>>,
    dir: std::path::PathBuf,
    /// What the firmware writes on stderr.
    fw_log: Option<Lines>,
    /// The simulator's log (its events: a com watchdog landing, a malformed command), the last
    /// [`SIM_LOG_LINES`].
    sim_log: Arc<Mutex<VecDeque<String>>>,
}

impl Lab {
    /// A simulator on 127.0.0.`n`, adis-fw on 127.0.1.`n`, a camera feeding fixes.
    pub fn start(n: u8, sim_params: SimParams, extra_config: &str) -> Lab {
        Self::start_with(n, sim_params, extra_config, &[adis_fw()])
    }

    /// Like [`Lab::start`], running the firmware as `command` (e.g. `qemu-arm -r 2.6.32 adis-fw`).
    pub fn start_with(n: u8, sim_params: SimParams, extra_config: &str, command: &[&str]) -> Lab {
        Self::start_wifi(n, sim_params, extra_config, command, Wifi::NONE)
    }

    /// Like [`Lab::start_with`], with `wifi` between the firmware and the drone: `command` is
    /// then `adis fly` on a host computer (it gets `--config FILE`, an adis-fw configuration).
    pub fn start_wifi(
        n: u8,
        sim_params: SimParams,
        extra_config: &str,
        command: &[&str],
        wifi: Wifi,
    ) -> Lab {
        Self::start_full(n, sim_params, extra_config, command, wifi, Wifi::NONE, &[])
    }

    /// Like [`Lab::start_with`], the fixes going from the camera to the firmware through
    /// `fix_link` (the lab's Wi-Fi between the localization server and an onboard firmware:
    /// its delay, jitter and loss, order kept).
    pub fn start_fix_link(
        n: u8,
        sim_params: SimParams,
        extra_config: &str,
        command: &[&str],
        fix_link: Wifi,
    ) -> Lab {
        Self::start_full(
            n,
            sim_params,
            extra_config,
            command,
            Wifi::NONE,
            fix_link,
            &[],
        )
    }

    /// Like [`Lab::start`], the firmware also sending its telemetry to `telemetry_to` (a
    /// localization server's `telemetry_listen`).
    pub fn start_telemetry_to(
        n: u8,
        sim_params: SimParams,
        extra_config: &str,
        telemetry_to: &[String],
    ) -> Lab {
        Self::start_full(
            n,
            sim_params,
            extra_config,
            &[adis_fw()],
            Wifi::NONE,
            Wifi::NONE,
            telemetry_to,
        )
    }

    fn start_full(
        n: u8,
        sim_params: SimParams,
        extra_config: &str,
        command: &[&str],
        wifi: Wifi,
        fix_link: Wifi,
        telemetry_to: &[String],
    ) -> Lab {
        let ips = [
            format!("127.0.0.{n}"),
            format!("127.0.1.{n}"),
            format!("127.0.2.{n}"),
        ];
        Self::start_ips(
            n,
            &ips,
            sim_params,
            extra_config,
            command,
            (wifi, fix_link),
            telemetry_to,
        )
    }

    /// Like [`Lab::start_with`], the simulator, the firmware and the relay on the addresses
    /// `ips` (in that order) instead of 127.0.0-2.`n` (`n` still seeds the camera and relay).
    pub fn start_on(
        n: u8,
        ips: [&str; 3],
        sim_params: SimParams,
        extra_config: &str,
        command: &[&str],
    ) -> Lab {
        let ips = ips.map(str::to_string);
        Self::start_ips(
            n,
            &ips,
            sim_params,
            extra_config,
            command,
            (Wifi::NONE, Wifi::NONE),
            &[],
        )
    }

    fn start_ips(
        n: u8,
        ips: &[String; 3],
        sim_params: SimParams,
        extra_config: &str,
        command: &[&str],
        (wifi, fix_link): (Wifi, Wifi),
        telemetry_to: &[String],
    ) -> Lab {
        let sim_ip: IpAddr = ips[0].parse().unwrap();
        let fw_ip = ips[1].clone();
        // The simulator, in this process.
        let (sim_stop, stop_rx) = tokio::sync::watch::channel(false);
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let sim_log = Arc::new(Mutex::new(VecDeque::new()));
        let sim_log_w = sim_log.clone();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async move {
                let bound = net::bind(net::Endpoint::standard(sim_ip, 0)).await.unwrap();
                ready_tx.send(()).unwrap();
                let log: Arc<dyn Fn(String) + Send + Sync> = Arc::new(move |line| {
                    let mut l = sim_log_w.lock().unwrap();
                    if l.len() == SIM_LOG_LINES {
                        l.pop_front();
                    }
                    l.push_back(line);
                });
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
        let more_telemetry: String = telemetry_to.iter().map(|a| format!(", \"{a}\"")).collect();
        let cfg = format!(
            "drone_id = 7\nmarker_ids = [3]\n{extra_config}\n[drone]\naddress = \"{sim_ip}\"\n[link]\nkey_file = \"lab.key\"\nfixes_listen = \"{fw_ip}:5570\"\ncommands_listen = \"{fw_ip}:5572\"\ntelemetry_to = [\"127.0.0.1:{tele_port}\"{more_telemetry}]\n[console]\nlisten = \"{fw_ip}:2323\"\n"
        );
        // The firmware talks to the drone through a relay on 127.0.2.n, where a test can cut the
        // navdata as a failing Wi-Fi link would.
        let relay_ip = ips[2].clone();
        let cfg = cfg.replace(
            &format!("address = \"{sim_ip}\""),
            &format!("address = \"{relay_ip}\""),
        );
        let navdata_on = Arc::new(AtomicBool::new(true));
        let probe = Arc::new(Mutex::new(Probe::default()));
        relay(
            &relay_ip,
            sim_ip,
            navdata_on.clone(),
            wifi,
            u64::from(n),
            probe.clone(),
        );
        std::fs::write(dir.join("adis-fw.toml"), cfg).unwrap();
        let mut fw = Proc::new(command[0])
            .args(&command[1..])
            .arg("--config")
            .arg(dir.join("adis-fw.toml"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let fw_log = Lines::spawn(fw.stderr.take().unwrap());
        let key = LinkKey::from_hex(KEY_HEX).unwrap();

        // Telemetry.
        let telemetry = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        {
            let (telemetry, stop, key) = (telemetry.clone(), stop.clone(), key.clone());
            tele.set_read_timeout(Some(Duration::from_millis(200)))
                .unwrap();
            std::thread::spawn(move || {
                // A telemetry destination is a link party: the firmware asks it for a session.
                let mut rx = adis::link_io::LinkSocket::new(tele, &key, 0x8001).unwrap();
                while !stop.load(Ordering::Relaxed) {
                    if let Ok(Some((_, Message::Telemetry(t), _))) =
                        rx.recv(Duration::from_millis(200))
                    {
                        telemetry.lock().unwrap().push(t);
                    }
                }
            });
        }

        // The camera: truth -> apparent floor position -> noise -> 33 ms -> 10 % loss -> link.
        let truth = Arc::new(Mutex::new(Vec::new()));
        let fixes_on = Arc::new(AtomicBool::new(true));
        {
            let (truth, stop, fixes_on, key, probe) = (
                truth.clone(),
                stop.clone(),
                fixes_on.clone(),
                key.clone(),
                probe.clone(),
            );
            let fw_fixes = format!("{fw_ip}:5570");
            std::thread::spawn(move || {
                let sub = UdpSocket::bind("127.0.0.1:0").unwrap();
                sub.set_read_timeout(Some(Duration::from_millis(200)))
                    .unwrap();
                sub.send_to(b"truth", (sim_ip, 5560)).unwrap();
                // The simulator's truth is read on a thread of its own, and this loop sleeps
                // until its next frame or send: a socket's read timeout counts in jiffies (1 ms
                // waits 8 ms at HZ=250), which spread the fixes' send times over 0-16 ms, where
                // a localization server sends within a fraction of a millisecond of its cycle.
                let latest: Arc<Mutex<Option<Value>>> = Arc::new(Mutex::new(None));
                {
                    let (latest, truth, stop) = (latest.clone(), truth.clone(), stop.clone());
                    std::thread::spawn(move || {
                        let mut buf = [0u8; 2048];
                        while !stop.load(Ordering::Relaxed) {
                            if let Ok(k) = retry_interrupted(|| sub.recv(&mut buf)) {
                                // A stray datagram (another test's firmware asking an address
                                // this ephemeral port had before) is not the truth: ignored.
                                if let Ok(v) = serde_json::from_slice::<Value>(&buf[..k]) {
                                    truth.lock().unwrap().push(v.clone());
                                    *latest.lock().unwrap() = Some(v);
                                }
                            }
                        }
                    });
                }
                let out = UdpSocket::bind("127.0.0.1:0").unwrap();
                out.set_nonblocking(true).unwrap();
                let fw_fixes_addr: std::net::SocketAddr = fw_fixes.parse().unwrap();
                // The camera is the localization server's link party (id 1).
                let mut sender = adis::link_io::endpoint(&key, 1).unwrap();
                let mut answers = [0u8; link::MAX_DATAGRAM];
                let mut rng = Rng::new(u64::from(n));
                // The fix link's fate of each datagram (its own generator: the camera's noise
                // stays the same with or without it).
                let mut link_rng = Rng::new(u64::from(n) * 4 + 3);
                let mut queue: VecDeque<(Instant, Vec<u8>, bool)> = VecDeque::new();
                // Frames on a 30 Hz grid, stamped with their capture time on the camera's
                // clock (µs since it started), as the localization server stamps its fixes.
                let epoch = Instant::now();
                let period = Duration::from_nanos(33_333_333);
                let mut next_frame = epoch + period;
                let mut buf = [0u8; 2048];
                while !stop.load(Ordering::Relaxed) {
                    // The firmware's answers to the camera's Hellos.
                    while let Ok(k) = retry_interrupted(|| out.recv(&mut buf)) {
                        let now_us = epoch.elapsed().as_micros() as u64;
                        let _ = sender.receive(&buf[..k], now_us, &mut answers);
                    }
                    let now = Instant::now();
                    if now >= next_frame {
                        let latest = latest.lock().unwrap().clone();
                        let captured_us = now.duration_since(epoch).as_micros() as u64;
                        next_frame += period;
                        if next_frame <= now {
                            // Stalled: frames missed are skipped, the grid stays.
                            let behind =
                                now.duration_since(next_frame).as_nanos() / period.as_nanos() + 1;
                            next_frame += period * behind as u32;
                        }
                        if let Some(v) = &latest {
                            if fixes_on.load(Ordering::Relaxed) && rng.uniform() >= 0.10 {
                                let p = &v["position_world_m"];
                                let (x, y, z) = (
                                    p[0].as_f64().unwrap() as f32,
                                    p[1].as_f64().unwrap() as f32,
                                    p[2].as_f64().unwrap() as f32,
                                );
                                let k = CAM_H / (CAM_H - z);
                                let (offset, first_probe) = {
                                    let mut p = probe.lock().unwrap();
                                    let first = p.armed == 2;
                                    if p.armed > 0 {
                                        p.armed -= 1;
                                        (PROBE_OFFSET_M, first)
                                    } else {
                                        (0.0, false)
                                    }
                                };
                                let vel = &v["velocity_world_m_s"];
                                let mut markers = heapless::Vec::new();
                                let _ = markers.push(MarkerFix {
                                    marker_id: 3,
                                    timestamp_us: captured_us.max(1),
                                    position_world_m: [
                                        CAM_XY[0]
                                            + (x - CAM_XY[0]) * k
                                            + rng.gauss(0.01) as f32
                                            + offset,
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
                                let sent = sender
                                    .send(
                                        fw_fixes_addr,
                                        link::ANY_RECEIVER,
                                        &Message::PositionFix(PositionFix { markers }),
                                        captured_us,
                                        &mut d,
                                    )
                                    .unwrap();
                                let lost =
                                    fix_link != Wifi::NONE && link_rng.uniform() < fix_link.loss;
                                if let (Some(len), false) = (sent.bytes(), lost) {
                                    d.truncate(len);
                                    let mut due = Instant::now() + Duration::from_millis(33);
                                    if fix_link != Wifi::NONE {
                                        let ms = fix_link.delay_ms
                                            + link_rng.uniform() * fix_link.jitter_ms;
                                        due += Duration::from_secs_f64(ms * 1e-3);
                                        // In order, as the link keeps it.
                                        if let Some((last, ..)) = queue.back() {
                                            due = due.max(*last);
                                        }
                                    }
                                    queue.push_back((due, d, first_probe));
                                }
                            }
                        }
                    }
                    while queue
                        .front()
                        .is_some_and(|(due, ..)| *due <= Instant::now())
                    {
                        let (_, d, first_probe) = queue.pop_front().unwrap();
                        let _ = out.send_to(&d, &fw_fixes);
                        if first_probe {
                            probe.lock().unwrap().sent_at = Some(Instant::now());
                        }
                    }
                    // Until the next frame or send (at most 20 ms: the Hello answers, the stop).
                    let next = queue
                        .front()
                        .map_or(next_frame, |(due, ..)| (*due).min(next_frame))
                        .min(Instant::now() + Duration::from_millis(20));
                    if let Some(d) = next.checked_duration_since(Instant::now()) {
                        std::thread::sleep(d);
                    }
                }
            });
        }
        let cmd = UdpSocket::bind("127.0.0.1:0").unwrap();
        cmd.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let prog = std::path::Path::new(command[0])
            .file_name()
            .map_or(String::new(), |f| f.to_string_lossy().into_owned());
        let label = std::iter::once(prog.as_str())
            .chain(command[1..].iter().copied().filter(|a| !a.contains('/')))
            .collect::<Vec<_>>()
            .join(" ");
        let label = if wifi == Wifi::NONE {
            label
        } else {
            format!(
                "{label} over Wi-Fi ({}-{} ms, {:.0} % loss)",
                wifi.delay_ms,
                wifi.delay_ms + wifi.jitter_ms,
                wifi.loss * 100.0
            )
        };
        let lab = Lab {
            probe,
            label,
            fw,
            fw_ip,
            stop,
            fixes_on,
            navdata_on,
            truth,
            sim_stop,
            key,
            cmd: adis::link_io::LinkSocket::new(cmd, &LinkKey::from_hex(KEY_HEX).unwrap(), 0x8000)
                .unwrap(),
            next_id: 1,
            telemetry,
            dir,
            fw_log: Some(fw_log),
            sim_log,
        };
        // The firmware's banner comes once it has bound its fix, command and console sockets
        // (and a qemu-arm one takes a while to get there).
        let banner = format!("console on {}:2323", lab.fw_ip);
        lab.fw_log.as_ref().unwrap().wait_for(
            &format!("{} to start (its banner with {banner:?})", lab.label),
            WAIT,
            |t| t.contains(&banner),
        );
        lab
    }

    /// Sends a command over the link until it is acknowledged; returns the result.
    pub fn act(&mut self, action: Action) -> AckResult {
        let id = self.next_id;
        self.next_id += 1;
        let deadline = Instant::now() + Duration::from_secs(5);
        let to: std::net::SocketAddr = format!("{}:5572", self.fw_ip).parse().unwrap();
        let msg = Message::Command(link::Command {
            id,
            action: action.clone(),
        });
        while Instant::now() < deadline {
            // In the firmware's session (a Hello first, answered within the wait below).
            let _ = self.cmd.send(to, link::ANY_RECEIVER, &msg).unwrap();
            while let Ok(Some((_, m, _))) = self.cmd.recv(Duration::from_millis(100)) {
                if let Message::CommandAck(a) = m {
                    if a.id == id {
                        return a.result;
                    }
                }
            }
        }
        panic!("no ack for {action:?}");
    }

    /// Retries an action until it is accepted (take-off waits for the navdata handshake).
    pub fn act_ok(&mut self, action: Action) {
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let r = self.act(action.clone());
            if r == AckResult::Ok {
                return;
            }
            assert!(Instant::now() < deadline, "{action:?}: {r:?}");
            // The retry interval: the firmware answers at once, refusing (e.g. Busy) until ready.
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// One fix-to-command latency probe: from the offset fix leaving the camera to the answering
    /// AT*PCMD reaching the drone; `None` if no answer came within 0.5 s (a lost fix or command
    /// is retried by the next probe fix, 33 ms later, which then counts in the latency).
    pub fn probe_latency(&self) -> Option<Duration> {
        *self.probe.lock().unwrap() = Probe {
            armed: 2,
            ..Probe::default()
        };
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(1) {
            {
                let p = self.probe.lock().unwrap();
                if let (Some(s), Some(a)) = (p.sent_at, p.answered_at) {
                    return Some(a.saturating_duration_since(s));
                }
                if p.sent_at
                    .is_some_and(|s| s.elapsed() > Duration::from_millis(500))
                {
                    return None;
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }

    /// The firmware's command address (link commands, acks back to the source).
    pub fn commands_addr(&self) -> SocketAddr {
        format!("{}:5572", self.fw_ip).parse().unwrap()
    }

    /// Sends `lines` to the console (a plain TCP client, logged in from the lab key) and
    /// returns everything it answered.
    pub fn console(&self, lines: &str) -> String {
        // `adis fly` names its console address before it binds it: connect once it listens.
        let addr = format!("{}:2323", self.fw_ip);
        let mut conn = None;
        crate::common::wait_until(
            &format!("the console on {addr}"),
            crate::common::WAIT,
            || {
                conn = std::net::TcpStream::connect(&addr).ok();
                conn.is_some()
            },
        );
        console_session(conn.unwrap(), &self.key, lines)
    }

    /// The lab key file.
    pub fn key_file(&self) -> std::path::PathBuf {
        self.dir.join("lab.key")
    }

    pub fn latest(&self) -> Value {
        self.truth
            .lock()
            .unwrap()
            .last()
            .cloned()
            .unwrap_or(Value::Null)
    }

    /// Waits until the drone is in `state` (in any ground-truth sample from now on: a state
    /// that lasts one tick, as HOVERING between take-off and the controller's first command,
    /// is not missed by a slow poll).
    pub fn wait_for_state(&self, state: &str, secs: f64) {
        self.wait_for_states(&[state], secs);
    }

    /// Waits until the drone is in one of `states` (see [`Lab::wait_for_state`]).
    pub fn wait_for_states(&self, states: &[&str], secs: f64) {
        let state = states.join(" or ");
        let t = Instant::now();
        let mut seen = self.truth.lock().unwrap().len().saturating_sub(1);
        while t.elapsed().as_secs_f64() < secs {
            {
                let truth = self.truth.lock().unwrap();
                if truth[seen.min(truth.len())..]
                    .iter()
                    .any(|v| states.iter().any(|s| v["control_state"] == *s))
                {
                    return;
                }
                seen = truth.len();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!(
            "{}: not {state} after {secs} s: {}\n{}",
            self.label,
            self.latest(),
            self.diagnostics()
        );
    }

    /// What the firmware and the simulator thought, for a failed assertion: the firmware's
    /// last telemetry, its console's status and the end of its log, and the simulator's log.
    pub fn diagnostics(&self) -> String {
        let tele = {
            let all = self.telemetry.lock().unwrap();
            all.last().map(|t| {
                format!(
                    "phase {:?}, failsafe {:?}, controller {:?}, fix age {} ms, {} telemetry messages",
                    t.phase,
                    t.failsafe,
                    t.controller,
                    t.fix_age_ms,
                    all.len()
                )
            })
        };
        let status =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.console("status")))
                .unwrap_or_else(|_| "(the console did not answer)".into());
        let log = self.fw_log.as_ref().map(Lines::text).unwrap_or_default();
        let log_tail: String = log
            .chars()
            .rev()
            .take(3000)
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        let sim: Vec<String> = self.sim_log.lock().unwrap().iter().cloned().collect();
        format!(
            "firmware telemetry: {tele:?}\nconsole status:\n{status}\nfirmware log (end):\n{log_tail}\nsimulator log (end):\n{}",
            sim.join("\n")
        )
    }

    pub fn wait_for_failsafe(&self, f: link::Failsafe, secs: f64) {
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

    pub fn takeoff(&mut self, controller: &str, setpoint: [f32; 3]) {
        self.act_ok(Action::SetSetpoint {
            position_world_m: setpoint,
            yaw_rad: 0.0,
        });
        self.act_ok(Action::StartController {
            name: controller.try_into().unwrap(),
        });
        self.act_ok(Action::Takeoff);
        // Up: HOVERING lasts from the take-off height to the controller's first command, a
        // few ms when the tick follows the fixes (the 100 Hz truth can miss it), then FLYING.
        self.wait_for_states(&["HOVERING", "FLYING"], 8.0);
    }

    /// The ground truth's positions over the next `secs` (the measuring window of a flight).
    pub fn record(&self, secs: f64) -> Vec<[f64; 3]> {
        let start = self.truth.lock().unwrap().len();
        std::thread::sleep(Duration::from_secs_f64(secs)); // the window itself, not a wait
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

    /// Waits until the firmware's navdata handshake with the drone is done (its console's
    /// `status` says `link Streaming`); panics after `secs`.
    pub fn wait_for_link(&self, secs: f64) {
        let mut status = String::new();
        let ok = poll_until(Duration::from_secs_f64(secs), || {
            status = self.console("status");
            status.contains("link Streaming")
        });
        assert!(
            ok,
            "no navdata handshake after {secs} s; the console said:\n{status}"
        );
    }

    /// Waits until the firmware's telemetry reports a fresh position fix (under 100 ms old:
    /// the fixes reach it); panics after `secs`.
    pub fn wait_for_fixes(&self, secs: f64) {
        let last_age = || self.telemetry.lock().unwrap().last().map(|t| t.fix_age_ms);
        let ok = poll_until(Duration::from_secs_f64(secs), || {
            last_age().is_some_and(|a| a < 100)
        });
        assert!(
            ok,
            "no fresh fix after {secs} s: last fix age {:?} ms",
            last_age()
        );
    }

    pub fn stop(mut self) -> String {
        self.shutdown();
        self.fw_log.take().map(Lines::finish).unwrap_or_default()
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

pub fn rms(samples: &[[f64; 3]], sp: [f64; 3]) -> f64 {
    (samples
        .iter()
        .map(|p| (0..3).map(|i| (p[i] - sp[i]).powi(2)).sum::<f64>())
        .sum::<f64>()
        / samples.len() as f64)
        .sqrt()
}

/// Relays program.elf's two UDP ports between the firmware and the simulated drone, through
/// `wifi`: navdata (5554, both ways, cut while `navdata_on` is false) and AT commands (5556).
fn relay(
    relay_ip: &str,
    sim_ip: IpAddr,
    navdata_on: Arc<AtomicBool>,
    wifi: Wifi,
    seed: u64,
    probe: Arc<Mutex<Probe>>,
) {
    let nav = UdpSocket::bind((relay_ip, 5554)).unwrap();
    two_way(
        nav,
        (sim_ip, 5554).into(),
        wifi,
        seed * 4,
        Some(navdata_on),
        None,
    );
    let at = UdpSocket::bind((relay_ip, 5556)).unwrap();
    let watch: Watch = Arc::new(move |d: &[u8]| {
        let mut p = probe.lock().unwrap();
        if p.sent_at.is_none() || p.answered_at.is_some() {
            return;
        }
        for c in navdata::at::parse(d).flatten() {
            if let navdata::at::Command::Pcmd(m) = c.command {
                if m.roll.abs() >= PROBE_TILT || m.pitch.abs() >= PROBE_TILT {
                    p.answered_at = Some(Instant::now());
                }
            }
        }
    });
    two_way(
        at,
        (sim_ip, 5556).into(),
        wifi,
        seed * 4 + 2,
        None,
        Some(watch),
    );
}

/// Looks at each datagram as it is delivered.
type Watch = Arc<dyn Fn(&[u8]) + Send + Sync>;

/// A relay on `listen` (HOST:PORT) to `target` through `wifi`, both ways (replies go to the
/// last client); returns its address. Seeded: the same datagrams meet the same fate.
pub fn lossy_relay(listen: &str, target: SocketAddr, wifi: Wifi, seed: u64) -> SocketAddr {
    let sock = UdpSocket::bind(listen).unwrap();
    let addr = sock.local_addr().unwrap();
    two_way(sock, target, wifi, seed, None, None);
    addr
}

/// Datagrams from `front`'s clients go to `target` from a socket of the relay's own; the
/// answers go back to the latest client (gated by `down_on`).
fn two_way(
    front: UdpSocket,
    target: SocketAddr,
    wifi: Wifi,
    seed: u64,
    down_on: Option<Arc<AtomicBool>>,
    up_watch: Option<Watch>,
) {
    let back = UdpSocket::bind("127.0.0.1:0").unwrap();
    let client: Arc<Mutex<Option<SocketAddr>>> = Arc::new(Mutex::new(None));
    {
        let (front, back, client) = (
            front.try_clone().unwrap(),
            back.try_clone().unwrap(),
            client.clone(),
        );
        let up = wifi_pipe(back, wifi, seed, up_watch);
        std::thread::spawn(move || {
            let mut b = [0u8; 4096];
            while let Ok((n, from)) = retry_interrupted(|| front.recv_from(&mut b)) {
                *client.lock().unwrap() = Some(from);
                up(&b[..n], target);
            }
        });
    }
    let down = wifi_pipe(front, wifi, seed + 1, None);
    std::thread::spawn(move || {
        let mut b = [0u8; 4096];
        while let Ok((n, _)) = retry_interrupted(|| back.recv_from(&mut b)) {
            let to = *client.lock().unwrap();
            let on = down_on.as_ref().is_none_or(|f| f.load(Ordering::Relaxed));
            if let (Some(to), true) = (to, on) {
                down(&b[..n], to);
            }
        }
    });
}

/// A sender through `wifi` on `sock`: loss, then delay and jitter, order kept.
fn wifi_pipe(
    sock: UdpSocket,
    wifi: Wifi,
    seed: u64,
    watch: Option<Watch>,
) -> impl Fn(&[u8], SocketAddr) {
    let rng = Mutex::new(Rng::new(seed));
    let (tx, rx) = std::sync::mpsc::channel::<(Instant, Vec<u8>, SocketAddr)>();
    let delayed = wifi.delay_ms > 0.0 || wifi.jitter_ms > 0.0;
    let out = sock.try_clone().unwrap();
    let w = watch.clone();
    if delayed {
        std::thread::spawn(move || {
            for (due, d, to) in rx {
                let now = Instant::now();
                if due > now {
                    // The link's simulated delay.
                    std::thread::sleep(due - now);
                }
                let _ = out.send_to(&d, to);
                if let Some(w) = &w {
                    w(&d);
                }
            }
        });
    }
    let last_due = Mutex::new(Instant::now());
    move |d: &[u8], to: SocketAddr| {
        let (lost, jitter) = {
            let mut r = rng.lock().unwrap();
            (r.uniform() < wifi.loss, r.uniform() * wifi.jitter_ms)
        };
        if lost {
            return;
        }
        if !delayed {
            let _ = sock.send_to(d, to);
            if let Some(w) = &watch {
                w(d);
            }
            return;
        }
        let mut last = last_due.lock().unwrap();
        let due =
            (Instant::now() + Duration::from_secs_f64((wifi.delay_ms + jitter) * 1e-3)).max(*last);
        *last = due;
        let _ = tx.send((due, d.to_vec(), to));
    }
}

/// A localization server (`adis::server`) for lab `n`: one synthetic ceiling
/// camera where the lab's own camera hangs (3 m over (0.5, -0.5)), tracking the simulated
/// drone's marker 3 from its ground truth, its fixes to `fixes_to` (the firmware's fix port,
/// or a relay) and every fix to `subscribers`. Returns the thread running it and its stop
/// switch; the thread returns the server's counters.
pub fn localization_server(
    n: u8,
    fixes_to: std::net::SocketAddr,
    subscribers: Vec<std::net::SocketAddr>,
) -> (
    std::thread::JoinHandle<adis::server::ServerStats>,
    tokio::sync::watch::Sender<bool>,
) {
    let cams = [(
        [f64::from(CAM_XY[0]), f64::from(CAM_XY[1])],
        f64::from(CAM_H),
    )];
    localization_server_with(n, fixes_to, subscribers, &cams, None)
}

/// [`localization_server`] with these synthetic cameras (floor point, height; looking
/// straight down, 500 px focal length, 640x480) and, with `telemetry_listen`, the drone's
/// altitude from its telemetry.
pub fn localization_server_with(
    n: u8,
    fixes_to: std::net::SocketAddr,
    subscribers: Vec<std::net::SocketAddr>,
    cameras: &[([f64; 2], f64)],
    telemetry_listen: Option<std::net::SocketAddr>,
) -> (
    std::thread::JoinHandle<adis::server::ServerStats>,
    tokio::sync::watch::Sender<bool>,
) {
    use adis_localize::config::{Camera, Colour, Drone, Lab as Localize, Marker};
    use adis_localize::eval_tracking::DownCamera;
    let cfg = Localize {
        key: LinkKey::from_hex(KEY_HEX).unwrap(),
        rate_hz: 30.0,
        sender_id: 1,
        subscribers,
        camera_listen: None,
        telemetry_listen,
        tracker: Default::default(),
        fusion: Default::default(),
        colours: vec![Colour {
            name: "pink".into(),
            marker_height_m: 0.0,
            hue_deg: None,
        }],
        cameras: cameras
            .iter()
            .enumerate()
            .map(|(i, (floor_point_m, height_m))| {
                Camera::synthetic(
                    i as u16 + 1,
                    DownCamera {
                        floor_point_m: *floor_point_m,
                        height_m: *height_m,
                        yaw_rad: 0.0,
                        focal_px: 500.0,
                        size_px: [640, 480],
                    },
                    0.3,
                )
            })
            .collect(),
        markers: vec![Marker {
            id: 3,
            colour: 0,
            start_m: None,
            truth: Some(format!("127.0.0.{n}:5560").parse().unwrap()),
        }],
        drones: vec![Drone {
            id: 7,
            fixes_to,
            markers: vec![3],
            marker_height_m: 0.0,
        }],
        replay: Default::default(),
        flight_volume: None,
    };
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let server = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(adis::server::run(cfg, stop_rx, None, &|_| {}))
            .unwrap()
    });
    (server, stop_tx)
}

/// A link party on `sock` in a thread of its own (a subscriber of the server's fixes, a
/// telemetry destination): it answers the handshakes as they come and keeps every message.
pub struct LinkListener {
    messages: Arc<Mutex<Vec<(link::Header, Message)>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl LinkListener {
    /// Listens on `sock` as party `id` of the lab `key`.
    pub fn spawn(sock: UdpSocket, key: &LinkKey, id: u16) -> LinkListener {
        let messages = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        sock.set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let mut ep = adis::link_io::endpoint(key, id).unwrap();
        let (m, s) = (messages.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                if let Some((h, msg, _)) = adis::link_io::receive_on(&sock, &mut ep) {
                    m.lock().unwrap().push((h, msg));
                }
            }
        });
        LinkListener {
            messages,
            stop,
            thread: Some(thread),
        }
    }

    /// The messages so far.
    pub fn messages(&self) -> Vec<(link::Header, Message)> {
        self.messages.lock().unwrap().clone()
    }

    /// The position fixes so far.
    pub fn fixes(&self) -> Vec<PositionFix> {
        self.messages()
            .into_iter()
            .filter_map(|(_, m)| match m {
                Message::PositionFix(f) => Some(f),
                _ => None,
            })
            .collect()
    }

    /// Stops listening; the messages.
    pub fn stop(mut self) -> Vec<(link::Header, Message)> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.messages()
    }
}

impl Drop for LinkListener {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}
