//! Software in the loop, in real time: the real `adis-fw` binary (host build) flies the
//! simulator (`adis_sim`, on its own loopback address with a real drone's ports) with
//! position fixes made from the simulator's ground truth as a ceiling camera sees them
//! (eq. 8 in reverse, 1 cm noise, 33 ms latency, 10 % loss), sealed on the ADIS link. Commands
//! go over the link (acknowledged) or a real telnet client.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::{common, lab};

use adis::command::Outcome;
use adis_sim::SimParams;
use lab::{rms, scenarios, Lab, Wifi};
use navdata::link::{self, AckResult, Action, LinkKey};
use navdata::reliable::RetryPolicy;
use std::io::{BufRead, BufReader, Write};
use std::process::{Command as Proc, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[test]
fn hover_flies_and_lands() {
    scenarios::hover(&|p, e| Lab::start(81, p, e));
}

#[test]
fn pid_position_hold() {
    scenarios::pid(&|p, e| Lab::start(82, p, e));
}

#[test]
fn figure8_flies_the_figure() {
    scenarios::figure8(&|p, e| Lab::start(83, p, e));
}

#[test]
fn waypoint_mission_lands_at_the_end() {
    scenarios::waypoints(&|p, e| Lab::start(84, p, e));
}

#[test]
fn failsafes_and_emergency_with_the_binary() {
    scenarios::failsafes_and_emergency(&|p, e| Lab::start(85, p, e));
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
    let text = || lines.lock().unwrap().join("\n");
    // Types a command, then waits until the console's output shows `answer` (the console
    // answers in order: a later answer implies the earlier ones; "" waits for nothing).
    // Not there in time, the checks below say what is missing.
    let mut say = |cmd: &str, answer: &str| {
        writeln!(input, "{cmd}").unwrap();
        input.flush().unwrap();
        common::poll_until(common::WAIT, || text().contains(answer));
    };
    // The login, as a user on plain telnet does it: the greeting's challenge, its answer from
    // `adis console --answer`, typed as `auth ANSWER`. Nothing runs before it.
    common::wait_until("the console's challenge", common::WAIT, || {
        text().contains("challenge: drone 7 nonce ")
    });
    let (drone, nonce) = drone_fw::console::parse_challenge(&text()).unwrap();
    let nonce = drone_fw::console::to_hex(&nonce);
    say("goto 0.5 0 1.0", "error: not logged in");
    let answer = Proc::new(common::adis_bin())
        .args([
            "console",
            "--answer",
            &nonce,
            "--drone",
            &drone.to_string(),
            "--key",
        ])
        .arg(lab.key_file())
        .output()
        .unwrap();
    assert!(answer.status.success(), "{answer:?}");
    let answer = String::from_utf8(answer.stdout).unwrap();
    say(&format!("auth {}", answer.trim()), "logged in to drone 7");
    say("help", "goto X Y Z [YAW]");
    say("controllers", "figure8");
    say("start nosuch", "refused: UnknownController");
    say("start hover", "started hover");
    say("goto 0.5 0 1.0", "");
    say("set kp 1.3", "");
    say("frobnicate", "unknown command \"frobnicate\"");
    // The firmware's phase, from its telemetry: what its console's status reports.
    let wait_phase = |p: link::FlightPhase| {
        common::wait_until(&format!("the firmware's phase {p:?}"), common::WAIT, || {
            lab.telemetry
                .lock()
                .unwrap()
                .last()
                .is_some_and(|t| t.phase == p)
        });
    };
    // A take-off before the firmware's navdata handshake is refused (Busy): wait for it.
    lab.wait_for_link(30.0);
    say("takeoff", "");
    wait_phase(link::FlightPhase::Flying);
    say("status", "Flying at (");
    say("log", "[log] ");
    say("log", "log off");
    say("land", "");
    wait_phase(link::FlightPhase::Landed);
    say("status", "Landed");
    say("quit", "bye");
    let _ = telnet.wait();
    let text = lines.lock().unwrap().join("\n");
    let log = lab.stop();
    eprintln!("{text}");
    for needle in [
        "ADIS onboard console",
        "challenge: drone 7 nonce ",
        "error: not logged in: nothing was done",
        "logged in to drone 7",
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

/// Hovers the simulator with an ARM binary under `qemu-arm -r 2.6.32` (the kernel version the
/// drone reports) for `secs`, with the loop near its 30 Hz grid and no failsafe, then lands.
/// `n` is the lab number. The bounds are a loaded machine's (the 10 cm rule and the exact
/// period are the flight core's, checked on the virtual clock: it/vclock_sil.rs).
fn qemu_hover(n: u8, bin: &std::path::Path, start: [f64; 2], secs: f64, what: &str) {
    let bin = bin.to_str().unwrap().to_string();
    let mut lab = Lab::start_with(
        n,
        SimParams {
            start_position_world_m: start,
            ..SimParams::default()
        },
        "",
        &["qemu-arm", "-r", "2.6.32", &bin],
    );
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    // The pass rule: the hover settles for 6 s, then `secs` are measured.
    std::thread::sleep(Duration::from_secs(6));
    let samples = lab.record(secs);
    let e = rms(&samples, [0.0, 0.0, 1.0]);
    eprintln!("{what} under qemu-arm: hover RMS {e:.3} m over {secs} s");
    assert!(e < 0.30, "{what}: RMS {e}");
    let last = lab.telemetry.lock().unwrap().last().cloned().unwrap();
    assert_eq!(last.failsafe, link::Failsafe::None);
    assert!(
        (20_000..=100_000).contains(&last.loop_period_us_p50),
        "{what}: loop period p50 {}",
        last.loop_period_us_p50
    );
    lab.act_ok(Action::Land);
    lab.wait_for_state("LANDED", 8.0);
    lab.stop();
}

fn have_qemu_arm() -> bool {
    Proc::new("qemu-arm")
        .arg("-version")
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn skip_unless(ok: bool, what: &str) -> bool {
    if !ok {
        assert!(
            std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "{what} missing (run chroot-image/build.sh)"
        );
        eprintln!("SKIPPED: {what} missing");
    }
    ok
}

/// The end-to-end proof of the cross build: the static ARM binary taken out of the USB image
/// (`chroot-image/build.sh`) flies the simulator under qemu-arm for 20 s.
#[test]
fn arm_binary_hovers_under_qemu() {
    let img = common::usb_image();
    // The binary taken out of the image (debugfs dump), not the copy beside it.
    let bin = std::env::temp_dir().join(format!("adis-fw-from-image-{}", std::process::id()));
    let _ = Proc::new("debugfs")
        .arg("-R")
        .arg(format!("dump -p /bin/adis-fw {}", bin.display()))
        .arg(common::usb_image_fs(&img))
        .stderr(Stdio::null())
        .status();
    if !skip_unless(
        bin.is_file() && have_qemu_arm(),
        "qemu-arm, debugfs or chroot-image/out/adis-usb-1.img",
    ) {
        return;
    }
    std::fs::set_permissions(&bin, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    assert_eq!(
        std::fs::read(&bin).unwrap(),
        std::fs::read(img.with_file_name("adis-fw")).unwrap(),
        "the image's /bin/adis-fw is not chroot-image/out/adis-fw"
    );
    qemu_hover(87, &bin, [0.3, -0.2], 20.0, "ARM adis-fw from the image");
    let _ = std::fs::remove_file(&bin);
}

/// The soft-float build (`chroot-image/build.sh --soft-float`, armv7-unknown-linux-musleabi:
/// every float operation of the flight core in libgcc's software routines) flies too.
#[test]
fn soft_float_arm_binary_hovers_under_qemu() {
    let bin = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../chroot-image/out/soft-float/adis-fw");
    if skip_unless(
        bin.is_file() && have_qemu_arm(),
        "qemu-arm or chroot-image/out/soft-float/adis-fw (build.sh --soft-float)",
    ) {
        qemu_hover(90, &bin, [0.2, 0.3], 10.0, "soft-float ARM adis-fw");
    }
}

/// The ARM binary as it behaves on the drone's Linux 2.6.32, where clock_gettime64, statx,
/// getrandom and accept4 do not exist. qemu-user implements them all, so a copy of the binary
/// is made in which each of those calls is renumbered to one no kernel has
/// (tests/support/enosys.py): every one fails with ENOSYS, as on the drone, and the fallbacks in
/// musl and std run. The copy must fly a hover (10 s, same rule), answer on the console (accept4
/// falls back to accept), and, in qemu's -strace log of the whole run, make none of the four
/// calls and no call outside the list of those Linux 2.6.32 has (docs/arm-syscalls.md).
#[test]
fn arm_binary_flies_with_only_the_drones_2_6_32_system_calls() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let debug = root.join("chroot-image/out/adis-fw.debug");
    let tools = ["qemu-arm", "python3", "arm-linux-gnueabihf-objdump"]
        .iter()
        .all(|t| {
            Proc::new("sh")
                .arg("-c")
                .arg(format!("command -v {t}"))
                .stdout(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        });
    if !skip_unless(
        debug.is_file() && tools,
        "qemu-arm, python3, binutils-arm-linux-gnueabihf or chroot-image/out/adis-fw.debug",
    ) {
        return;
    }
    let dir = std::env::temp_dir().join(format!("adis-enosys-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let patched = dir.join("adis-fw.2632");
    let out = Proc::new("python3")
        .arg(root.join("tests/support/enosys.py"))
        .arg(&debug)
        .arg(&patched)
        .output()
        .unwrap();
    let sites = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "enosys.py: {}{sites}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("renumbered:\n{sites}");
    let strace = dir.join("strace.log");
    let (patched_s, strace_s) = (patched.to_str().unwrap(), strace.to_str().unwrap());
    let mut lab = Lab::start_with(
        89,
        SimParams {
            start_position_world_m: [-0.3, 0.2],
            ..SimParams::default()
        },
        "",
        &[
            "qemu-arm", "-r", "2.6.32", "-D", strace_s, "-strace", patched_s,
        ],
    );
    // The console: accept4 -> ENOSYS -> accept + fcntl. (qemu takes a moment to start.)
    let deadline = Instant::now() + Duration::from_secs(15);
    let (mut console, seen) = loop {
        let mut seen = String::new();
        if let Ok(mut c) = std::net::TcpStream::connect((lab.fw_ip.as_str(), 2323)) {
            c.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            let mut reader = BufReader::new(c.try_clone().unwrap());
            // Bytes, not a String: the console starts with telnet negotiation (0xff...).
            while !seen.contains("login> ") {
                let mut line = Vec::new();
                if reader.read_until(b' ', &mut line).unwrap_or(0) == 0 {
                    break;
                }
                seen.push_str(&String::from_utf8_lossy(&line));
            }
            if let Some((drone, nonce)) = drone_fw::console::parse_challenge(&seen) {
                let key =
                    drone_fw::console::ConsoleKey::new(&LinkKey::from_hex(lab::KEY_HEX).unwrap());
                let auth = drone_fw::console::to_hex(&key.answer(drone, &nonce));
                c.write_all(format!("auth {auth}\r\nstatus\r\n").as_bytes())
                    .unwrap();
            }
            while !seen.contains("loop: ") {
                let mut line = Vec::new();
                if reader.read_until(b'\n', &mut line).unwrap_or(0) == 0 {
                    break;
                }
                seen.push_str(&String::from_utf8_lossy(&line));
            }
            if seen.contains("loop: ") || Instant::now() > deadline {
                break (c, seen);
            }
        }
        if Instant::now() > deadline {
            let ip = lab.fw_ip.clone();
            panic!("no console on {ip}:2323; adis-fw said:\n{}", lab.stop());
        }
        std::thread::sleep(Duration::from_millis(300)); // the retry interval
    };
    if !seen.contains("loop: ") {
        panic!("console answered:\n{seen}\nadis-fw said:\n{}", lab.stop());
    }
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    // It hovers (10 cm over 60 s: it/vclock_sil.rs): 3 s to settle, 5 s watched.
    std::thread::sleep(Duration::from_secs(3));
    let samples = lab.record(5.0);
    let e = rms(&samples, [0.0, 0.0, 1.0]);
    eprintln!("ARM adis-fw with 2.6.32's calls only: hover RMS {e:.3} m over 5 s");
    assert!(e < 0.30, "RMS {e}");
    lab.act_ok(Action::Land);
    lab.wait_for_state("LANDED", 8.0);
    console.write_all(b"quit\r\n").unwrap();
    lab.stop();

    let log = std::fs::read_to_string(&strace).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let mut calls = std::collections::BTreeMap::<String, usize>::new();
    let mut unknown = 0;
    for line in log.lines() {
        let mut words = line.splitn(2, ' ');
        let (Some(pid), Some(rest)) = (words.next(), words.next()) else {
            continue;
        };
        if pid.parse::<u32>().is_err() {
            continue;
        }
        if rest.starts_with("Unknown syscall 65280") {
            unknown += 1;
        } else if let Some((name, _)) = rest.split_once('(') {
            if name
                .chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
            {
                *calls.entry(name.to_string()).or_default() += 1;
            }
        }
    }
    eprintln!("system calls of the flight: {calls:?}, ENOSYS (renumbered) {unknown}");
    for missing in ["clock_gettime64", "statx", "getrandom", "accept4"] {
        assert!(
            !calls.contains_key(missing),
            "{missing} was called: {calls:?}"
        );
    }
    // Each fallback ran: the renumbered calls failed and their replacements were made.
    assert!(unknown > 100, "renumbered calls seen by qemu: {unknown}");
    for fallback in ["clock_gettime", "fstat64", "accept"] {
        assert!(calls.contains_key(fallback), "no {fallback}: {calls:?}");
    }
    assert!(
        log.contains("open(\"/dev/urandom\""),
        "getrandom's fallback did not read /dev/urandom"
    );
    // Calls in Linux 2.6.32 on ARM (arch/arm/kernel/calls.S of 2.6.32), as far as std, musl and
    // the firmware can use them.
    const IN_2_6_32: &[&str] = &[
        "accept",
        "bind",
        "brk",
        "clock_gettime",
        "clock_nanosleep",
        "clone",
        "close",
        "connect",
        "dup",
        "exit",
        "exit_group",
        "fcntl64",
        "fstat64",
        "fsync",
        "futex",
        "getcwd",
        "getpeername",
        "getpid",
        "getsockname",
        "getsockopt",
        "gettid",
        "ioctl",
        "listen",
        "lseek",
        "_llseek",
        "lstat64",
        "madvise",
        "mmap2",
        "mprotect",
        "mremap",
        "munmap",
        "nanosleep",
        "open",
        "openat",
        "pipe2",
        "poll",
        "prctl",
        "read",
        "readlink",
        "recvfrom",
        "rename",
        "rt_sigaction",
        "rt_sigprocmask",
        "sched_getaffinity",
        "sched_yield",
        "sendto",
        "set_robust_list",
        "set_tid_address",
        "setsockopt",
        "shutdown",
        "sigaltstack",
        "socket",
        "stat64",
        "sysinfo",
        "tgkill",
        "ugetrlimit",
        "uname",
        "unlink",
        "write",
        "writev",
    ];
    let outside: Vec<_> = calls
        .keys()
        .filter(|c| !IN_2_6_32.contains(&c.as_str()))
        .collect();
    assert!(
        outside.is_empty(),
        "calls not in the 2.6.32 list: {outside:?}"
    );
}

/// The navdata and battery failsafes with the real binary: navdata cut for 0.7 s is
/// re-requested and the flight goes on; cut for good, the drone lands. Then a short battery
/// drains below the firmware's threshold and it lands.
#[test]
fn navdata_and_battery_failsafes_with_the_binary() {
    scenarios::navdata_and_battery_failsafes(&|p, e| Lab::start(88, p, e));
}

/// Reads "N applied, D retries answered" from a console `status`.
fn applied_and_duplicates(status: &str) -> (u64, u64) {
    let num_before = |marker: &str| -> u64 {
        let i = status
            .find(marker)
            .unwrap_or_else(|| panic!("{marker:?} not in {status}"));
        status[..i]
            .rsplit(' ')
            .find(|w| !w.is_empty())
            .unwrap()
            .parse()
            .unwrap()
    };
    (num_before(" applied"), num_before(" retries answered"))
}

/// Reliable commands (paper section 6: reliability where it matters): through a relay that
/// loses 30 % of the datagrams each way, every command sent with `adis::command` (what
/// `adis command` runs) is acknowledged and applied exactly once, and an emergency reaches the
/// drone at once. Emergency on the ground toggles the drone's emergency state, so a copy
/// applied twice would show as the drone toggling back.
#[test]
fn commands_survive_30_percent_loss_and_apply_exactly_once() {
    let lab = Lab::start(101, SimParams::default(), "");
    let lossy = Wifi {
        delay_ms: 0.0,
        jitter_ms: 0.0,
        loss: 0.3,
    };
    let relay = lab::lossy_relay("127.0.3.101:5572", lab.commands_addr(), lossy, 101);
    let key = LinkKey::from_hex(lab::KEY_HEX).unwrap();
    lab.wait_for_link(30.0);
    let send = |action: Action| {
        let r = adis::command::send(
            relay,
            link::ANY_RECEIVER,
            &key,
            0x8002,
            action,
            RetryPolicy::default(),
        )
        .unwrap();
        match r {
            Outcome::Acked(a) => {
                assert_eq!(a.result, AckResult::Ok);
                a
            }
            Outcome::TimedOut { attempts } => panic!("timed out after {attempts} datagrams"),
        }
    };
    let mut retried = 0;
    let mut last = [0.0f32; 3];
    for i in 0..20 {
        last = [0.1 * i as f32, -0.05 * i as f32, 1.0 + 0.01 * i as f32];
        let a = send(Action::SetSetpoint {
            position_world_m: last,
            yaw_rad: 0.0,
        });
        retried += usize::from(a.attempts > 1);
    }
    let (applied, dups) = applied_and_duplicates(&lab.console("status"));
    eprintln!("20 set-points over 30 % loss: {retried} needed retries, {dups} retries answered from the window, {applied} applied");
    assert_eq!(applied, 20, "each command applied exactly once");
    assert!(
        retried > 0 && dups > 0,
        "the loss exercised retries ({retried}) and the window ({dups})"
    );
    // Until the telemetry (10 Hz) shows the last set-point.
    let newest = || lab.telemetry.lock().unwrap().last().cloned().unwrap();
    common::poll_until(common::WAIT, || newest().setpoint_world_m == last);
    let tel = newest();
    assert_eq!(tel.setpoint_world_m, last);

    let mut worst = Duration::ZERO;
    for k in 0..6 {
        let want = if k % 2 == 0 { "DEFAULT" } else { "LANDED" };
        let t = Instant::now();
        send(Action::Emergency);
        lab.wait_for_state(want, 1.0);
        worst = worst.max(t.elapsed());
        // No late copy toggles it back: 300 ms in which nothing must happen (not a wait for
        // something to come).
        std::thread::sleep(Duration::from_millis(300));
        assert_eq!(lab.latest()["control_state"], want, "emergency {k}");
    }
    eprintln!(
        "emergency over 30 % loss: at the drone within {:.1} ms (worst of 6)",
        worst.as_secs_f64() * 1e3
    );
    // The command trip, one urgent poll, the AT datagram and the 100 Hz truth stream: within
    // 150 ms on the virtual clock (vclock_sil::virtual_commands_survive_30_percent_loss_and_
    // apply_exactly_once); here, promptly on whatever machine.
    assert!(worst < Duration::from_secs(1), "{worst:?}");
    let (applied, _) = applied_and_duplicates(&lab.console("status"));
    assert_eq!(applied, 26);
    lab.stop();
}
