//! The console's login end to end, on 127.0.91.x: the real `adis-fw` flying `adis sim`, a raw
//! TCP client that is refused everything while the drone stays on the ground, and `adis
//! console` (the client that logs in from the lab key, and its `--answer` for plain telnet).

use adis_common::io::retry_interrupted;
use adis_tests::{common, lab};
use common::{Sim, WAIT};
use std::io::{Read, Write};
use std::net::{TcpStream, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// adis-fw, killed at the end of its test; a failed test prints its log (CI keeps no files).
struct Kill(Child, std::path::PathBuf);
impl Drop for Kill {
    fn drop(&mut self) {
        let exited = self.0.try_wait().ok().flatten();
        let _ = self.0.kill();
        let _ = self.0.wait();
        if std::thread::panicking() {
            let log = std::fs::read_to_string(&self.1).unwrap_or_default();
            eprintln!("adis-fw (exited on its own: {exited:?}), its log:\n{log}");
        }
    }
}

/// A directory with the lab key and an adis-fw configuration: drone 1 at `sim`, the firmware's
/// sockets on `fw`; returns it and the started adis-fw.
fn firmware(name: &str, sim: &str, fw: &str) -> (std::path::PathBuf, Kill) {
    let dir = std::env::temp_dir().join(format!("adis-console-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("lab.key"), format!("{}\n", lab::KEY_HEX)).unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(dir.join("lab.key"), std::fs::Permissions::from_mode(0o600))
            .unwrap();
    }
    std::fs::write(
        dir.join("fw.toml"),
        format!("drone_id = 1\nmarker_ids = [1]\ncontroller = \"hover\"\n[drone]\naddress = \"{sim}\"\n[link]\nkey_file = \"lab.key\"\nfixes_listen = \"{fw}:5570\"\ncommands_listen = \"{fw}:5572\"\n[console]\nlisten = \"{fw}:2323\"\n"),
    )
    .unwrap();
    // Its log stays in the directory (a failed run keeps the tests' temporary files).
    let log = std::fs::File::create(dir.join("fw.log")).unwrap();
    let child = Command::new(common::adis_fw_bin())
        .arg("--config")
        .arg(dir.join("fw.toml"))
        .stderr(log)
        .spawn()
        .unwrap();
    let addr = format!("{fw}:2323").parse().unwrap();
    drop(common::wait_for_tcp(addr));
    let log = dir.join("fw.log");
    (dir, Kill(child, log))
}

/// `adis console ARGS` with `stdin`; (exit code, stdout + stderr).
fn adis_console(args: &[&str], stdin: &str) -> (Option<i32>, String) {
    let mut p = Command::new(common::adis_bin())
        .arg("console")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    p.stdin.take().unwrap().write_all(stdin.as_bytes()).unwrap();
    let out = p.wait_with_output().unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(!text.contains("panicked"), "{text}");
    (out.status.code(), text)
}

/// The simulator's ground truth: its control states, as they come.
fn truth(sim_ip: &str) -> Arc<Mutex<Vec<String>>> {
    let states = Arc::new(Mutex::new(Vec::new()));
    let s = states.clone();
    let sub = UdpSocket::bind("127.0.91.39:0").unwrap();
    sub.send_to(b"truth", (sim_ip, 5560)).unwrap();
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = retry_interrupted(|| sub.recv(&mut buf)) {
            let v: serde_json::Value = serde_json::from_slice(&buf[..n]).unwrap();
            s.lock()
                .unwrap()
                .push(v["control_state"].as_str().unwrap_or("").to_string());
        }
    });
    states
}

#[test]
fn console_a_raw_client_cannot_fly_the_drone() {
    let (sim_ip, fw_ip) = ("127.0.91.30", "127.0.91.31");
    let (dir, _fw) = firmware("sil", sim_ip, fw_ip);
    let key = dir.join("lab.key").display().to_string();
    let _sim = Sim::start(&[
        "--ip",
        sim_ip,
        "--mocap-to",
        "127.0.91.31:5570",
        "--mocap-key",
        &key,
    ]);
    let states = truth(sim_ip);
    let console = format!("{fw_ip}:2323");
    // The firmware's navdata handshake done: a take-off would be flown now.
    let lkey = navdata::link::LinkKey::from_hex(lab::KEY_HEX).unwrap();
    let mut said = String::new();
    let up = common::poll_until(WAIT, || {
        said = lab::console_session(TcpStream::connect(&console).unwrap(), &lkey, "status");
        said.contains("link Streaming")
    });
    assert!(up, "no navdata handshake: {said}");
    // A raw TCP client, no login: what the old console ran for anyone.
    let mut raw = TcpStream::connect(&console).unwrap();
    raw.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    raw.write_all(b"goto 0 0 1\r\ntakeoff\r\nstart hover\r\nset kp 9\r\nquit\r\n")
        .unwrap();
    let mut out = Vec::new();
    let _ = raw.read_to_end(&mut out);
    let out = String::from_utf8_lossy(&out);
    assert_eq!(
        out.matches("error: not logged in: nothing was done")
            .count(),
        4,
        "{out}"
    );
    // Two seconds on: still on the ground.
    let from = states.lock().unwrap().len();
    std::thread::sleep(Duration::from_secs(2));
    {
        let s = states.lock().unwrap();
        assert!(s.len() > from + 10, "no ground truth");
        assert!(
            s[from..].iter().all(|st| st == "LANDED"),
            "{:?}",
            &s[from..]
        );
    }
    // Logged in with the lab key (`adis console`), the same take-off flies.
    let (code, text) = adis_console(&[&console, "--key", &key], "goto 0 0 1\ntakeoff\n");
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("logged in to drone 1") && text.contains("bye"),
        "{text}"
    );
    let t0 = Instant::now();
    while !states
        .lock()
        .unwrap()
        .iter()
        .any(|s| s == "HOVERING" || s == "FLYING")
    {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "it did not take off"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let (code, text) = adis_console(&[&console, "--key", &key], "land\n");
    assert_eq!(code, Some(0), "{text}");
}

#[test]
fn console_adis_console_logs_in_and_answers_for_telnet() {
    let fw_ip = "127.0.91.33";
    let (dir, _fw) = firmware("cli", "127.0.91.32", fw_ip);
    let key = dir.join("lab.key").display().to_string();
    // The interactive client: its stdin's lines, then quit.
    let (code, text) = adis_console(
        &[fw_ip, "--key", &key],
        "goto 0.5 0.5 1.5\ntakeoff now\nstatus\n",
    );
    assert_eq!(code, Some(0), "{text}");
    for needle in [
        "ADIS onboard console",
        "logged in to drone 1",
        "error: usage: takeoff (no argument, got 1)",
        "set-point [0.5, 0.5, 1.5]",
        "bye",
    ] {
        assert!(text.contains(needle), "{needle:?} not in {text}");
    }
    // The answer is never printed; the key's is wrong.
    let other = dir.join("other.key");
    std::fs::write(&other, "ab".repeat(32)).unwrap();
    let (code, text) = adis_console(
        &[&format!("{fw_ip}:2323"), "--key", other.to_str().unwrap()],
        "",
    );
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("refused the login") && text.contains("wrong answer (1 of 3)"),
        "{text}"
    );
    // --answer: what a telnet user types after `auth`.
    let nonce = "00112233445566778899aabbccddeeff";
    let (code, text) = adis_console(&["--answer", nonce, "--drone", "1", "--key", &key], "");
    assert_eq!(code, Some(0), "{text}");
    let k = drone_fw::console::ConsoleKey::new(
        &navdata::link::LinkKey::from_hex(lab::KEY_HEX).unwrap(),
    );
    let want =
        drone_fw::console::to_hex(&k.answer(1, &drone_fw::console::from_hex(nonce).unwrap()));
    assert_eq!(text.trim(), want);
    let (code, text) = adis_console(&["--answer", "0011", "--key", &key], "");
    assert_eq!(code, Some(1));
    assert!(text.contains("is not a nonce"), "{text}");
    // Nothing listening: a clear error.
    let (code, text) = adis_console(&["127.0.91.34", "--key", &key], "");
    assert_eq!(code, Some(1));
    assert!(
        text.contains("cannot reach the console at 127.0.91.34:2323"),
        "{text}"
    );
}

/// Logs in on `s` (reads the challenge, answers it) and leaves the connection open; what the
/// console said so far.
fn log_in(s: &mut TcpStream) -> String {
    use drone_fw::console;
    s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let key = navdata::link::LinkKey::from_hex(lab::KEY_HEX).unwrap();
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    let challenge = loop {
        let text = String::from_utf8_lossy(&out).into_owned();
        if let Some(c) = console::parse_challenge(&text) {
            break c;
        }
        match retry_interrupted(|| s.read(&mut buf)) {
            Ok(n) if n > 0 => out.extend_from_slice(&buf[..n]),
            _ => panic!("no challenge: {text:?}"),
        }
    };
    let answer = console::ConsoleKey::new(&key).answer(challenge.0, &challenge.1);
    s.write_all(format!("auth {}\r\n", console::to_hex(&answer)).as_bytes())
        .unwrap();
    let t0 = Instant::now();
    while !String::from_utf8_lossy(&out).contains("logged in to drone") {
        assert!(t0.elapsed() < WAIT, "{}", String::from_utf8_lossy(&out));
        match retry_interrupted(|| s.read(&mut buf)) {
            Ok(n) if n > 0 => out.extend_from_slice(&buf[..n]),
            _ => panic!("no login: {}", String::from_utf8_lossy(&out)),
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// A connection from `from` that reads the greeting and never answers.
fn squatter(from: &str, to: &str) -> TcpStream {
    let sock = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    sock.bind(
        &format!("{from}:0")
            .parse::<std::net::SocketAddr>()
            .unwrap()
            .into(),
    )
    .unwrap();
    sock.connect(&to.parse::<std::net::SocketAddr>().unwrap().into())
        .unwrap();
    let mut s: TcpStream = sock.into();
    s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let mut buf = [0u8; 1024];
    let mut got = Vec::new();
    while !String::from_utf8_lossy(&got).contains("challenge") {
        match retry_interrupted(|| s.read(&mut buf)) {
            Ok(n) if n > 0 => got.extend_from_slice(&buf[..n]),
            _ => panic!("no greeting for {from}"),
        }
    }
    s
}

/// Whether the console has closed `s` (EOF or reset within `wait`).
fn closed(s: &mut TcpStream, wait: Duration) -> bool {
    s.set_read_timeout(Some(wait)).unwrap();
    let mut buf = [0u8; 256];
    loop {
        match retry_interrupted(|| s.read(&mut buf)) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return false
            }
            Err(_) => return true,
        }
    }
}

/// Someone on the lab network without the key holds the console's 4 slots by connecting and
/// never answering the challenge: from one address, or from four. Before, the lab's own
/// `adis console` was told `busy` until the squatters timed out (10 s, and again, for as long
/// as they kept at it). Now, when the console is full, a newcomer replaces a connection that
/// has not logged in (a squatter's own, once it holds 2), and a logged-in connection is never
/// replaced.
#[test]
fn console_squatters_without_the_key_cannot_lock_the_lab_out() {
    let fw_ip = "127.0.91.36";
    let (dir, _fw) = firmware("squat", "127.0.91.35", fw_ip);
    let key = dir.join("lab.key").display().to_string();
    let console = format!("{fw_ip}:2323");
    // One address fills the four slots; a fifth connection from it replaces its own oldest.
    let mut one: Vec<TcpStream> = (0..5).map(|_| squatter("127.0.91.40", &console)).collect();
    assert!(
        closed(&mut one[0], Duration::from_secs(2)),
        "the oldest was kept"
    );
    for s in &mut one[1..] {
        assert!(
            !closed(s, Duration::from_millis(100)),
            "a newer squatter was closed"
        );
    }
    // The lab's tool, from another address, gets in beside them.
    let (code, text) = adis_console(&[&console, "--key", &key], "status\n");
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("logged in to drone 1") && !text.contains("busy"),
        "{text}"
    );
    drop(one);
    // Four addresses fill every slot: the lab's tool still gets in (replacing the oldest).
    let _many: Vec<TcpStream> = (41..45)
        .map(|k| squatter(&format!("127.0.91.{k}"), &console))
        .collect();
    let (code, text) = adis_console(&[&console, "--key", &key], "status\n");
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("logged in to drone 1") && !text.contains("busy"),
        "{text}"
    );
    // Logged-in connections keep their slots: four of them, then the squatters are refused.
    let mut lab: Vec<TcpStream> = (0..4)
        .map(|_| {
            let mut s = TcpStream::connect(&console).unwrap();
            log_in(&mut s);
            s
        })
        .collect();
    let mut late = TcpStream::connect(&console).unwrap();
    late.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let mut out = String::new();
    let _ = late.read_to_string(&mut out);
    assert!(out.contains("busy"), "{out:?}");
    for s in &mut lab {
        assert!(
            !closed(s, Duration::from_millis(200)),
            "a logged-in connection was closed"
        );
    }
}
