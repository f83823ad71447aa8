//! Software in the loop, in real time: the real `adis-fw` binary (host build) flies the
//! simulator (`host_sdk::sim`, on its own loopback address with a real drone's ports) with
//! position fixes made from the simulator's ground truth as a ceiling camera sees them
//! (eq. 8 in reverse, 1 cm noise, 33 ms latency, 10 % loss), sealed on the ADIS link. Commands
//! go over the link (acknowledged) or a real telnet client.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

mod lab;

use host_sdk::sim::SimParams;
use lab::{rms, Lab};
use navdata::link::{self, AckResult, Action};
use std::io::{BufRead, BufReader, Write};
use std::process::{Command as Proc, Stdio};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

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
    // The hover PCMD reaches the drone within a tick; the truth stream then reports it.
    lab.wait_for_state("HOVERING", 0.5);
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
    // One tick is 33 ms; the rest is the command's trip and the 100 Hz truth stream. Measured
    // about 20 ms; the bound leaves room for a loaded CI machine.
    assert!(dt < Duration::from_millis(150), "{dt:?}");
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

/// The end-to-end proof of the cross build: the static ARM binary taken out of the USB image
/// (`chroot-image/build.sh`) flies the simulator under qemu-arm, with the kernel version the
/// drone reports (2.6.32), and holds a hover for 20 s within the same 10 cm RMS rule.
#[test]
fn arm_binary_hovers_under_qemu() {
    let img =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../chroot-image/out/adis-usb.img");
    // The binary taken out of the image (debugfs dump), not the copy beside it.
    let bin = std::env::temp_dir().join(format!("adis-fw-from-image-{}", std::process::id()));
    let _ = Proc::new("debugfs")
        .arg("-R")
        .arg(format!("dump -p /bin/adis-fw {}", bin.display()))
        .arg(&img)
        .stderr(Stdio::null())
        .status();
    let qemu = Proc::new("qemu-arm")
        .arg("-version")
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !(bin.is_file() && qemu) {
        assert!(
            std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "qemu-arm, debugfs or chroot-image/out/adis-usb.img missing (run chroot-image/build.sh)"
        );
        eprintln!("SKIPPED: qemu-arm, debugfs or chroot-image/out/adis-usb.img missing");
        return;
    }
    let from_image = std::fs::read(&bin).unwrap();
    let _ = std::fs::remove_file(&bin);
    assert_eq!(
        from_image,
        std::fs::read(img.with_file_name("adis-fw")).unwrap(),
        "the image's /bin/adis-fw is not chroot-image/out/adis-fw"
    );
    // qemu runs it from a file: keep the image's copy in the lab's temp dir.
    let bin = std::env::temp_dir().join(format!("adis-fw-from-image-{}.run", std::process::id()));
    std::fs::write(&bin, &from_image).unwrap();
    std::fs::set_permissions(&bin, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let bin_path = bin.clone();
    let bin = bin.to_str().unwrap().to_string();
    let mut lab = Lab::start_with(
        87,
        SimParams {
            start_position_world_m: [0.3, -0.2],
            ..SimParams::default()
        },
        "",
        &["qemu-arm", "-r", "2.6.32", &bin],
    );
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    std::thread::sleep(Duration::from_secs(6));
    let samples = lab.record(20.0);
    let e = rms(&samples, [0.0, 0.0, 1.0]);
    eprintln!("ARM adis-fw under qemu-arm: hover RMS {e:.3} m over 20 s");
    assert!(e < 0.10, "RMS {e}");
    let last = lab.telemetry.lock().unwrap().last().cloned().unwrap();
    assert_eq!(last.failsafe, link::Failsafe::None);
    assert!(
        (30_000..=37_000).contains(&last.loop_period_us_p50),
        "{}",
        last.loop_period_us_p50
    );
    lab.act_ok(Action::Land);
    lab.wait_for_state("LANDED", 8.0);
    lab.stop();
    let _ = std::fs::remove_file(bin_path);
}

/// The soft-float build (`chroot-image/build.sh --soft-float`, armv7-unknown-linux-musleabi:
/// every float operation of the flight core in libgcc's software routines) flies too.
#[test]
fn soft_float_arm_binary_hovers_under_qemu() {
    let bin = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../chroot-image/out/soft-float/adis-fw");
    let qemu = Proc::new("qemu-arm")
        .arg("-version")
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !(bin.is_file() && qemu) {
        assert!(
            std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "qemu-arm or chroot-image/out/soft-float/adis-fw missing (run chroot-image/build.sh --soft-float)"
        );
        eprintln!("SKIPPED: qemu-arm or the soft-float build missing");
        return;
    }
    let bin = bin.to_str().unwrap().to_string();
    let mut lab = Lab::start_with(
        90,
        SimParams {
            start_position_world_m: [0.2, 0.3],
            ..SimParams::default()
        },
        "",
        &["qemu-arm", "-r", "2.6.32", &bin],
    );
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    std::thread::sleep(Duration::from_secs(6));
    let samples = lab.record(10.0);
    let e = rms(&samples, [0.0, 0.0, 1.0]);
    eprintln!("soft-float ARM adis-fw under qemu-arm: hover RMS {e:.3} m over 10 s");
    assert!(e < 0.10, "RMS {e}");
    lab.act_ok(Action::Land);
    lab.wait_for_state("LANDED", 8.0);
    lab.stop();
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
    if !(debug.is_file() && tools) {
        assert!(
            std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "qemu-arm, python3, binutils-arm-linux-gnueabihf or chroot-image/out/adis-fw.debug missing (run chroot-image/build.sh)"
        );
        eprintln!("SKIPPED: qemu-arm/python3/ARM binutils or adis-fw.debug missing");
        return;
    }
    let dir = std::env::temp_dir().join(format!("adis-enosys-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let patched = dir.join("adis-fw.2632");
    let out = Proc::new("python3")
        .arg(root.join("drone-fw/tests/support/enosys.py"))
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
            c.write_all(b"status\r\n").unwrap();
            let mut reader = BufReader::new(c.try_clone().unwrap());
            // Bytes, not a String: the console starts with telnet negotiation (0xff...).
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
        std::thread::sleep(Duration::from_millis(300));
    };
    if !seen.contains("loop: ") {
        panic!("console answered:\n{seen}\nadis-fw said:\n{}", lab.stop());
    }
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    std::thread::sleep(Duration::from_secs(6));
    let samples = lab.record(10.0);
    let e = rms(&samples, [0.0, 0.0, 1.0]);
    eprintln!("ARM adis-fw with 2.6.32's calls only: hover RMS {e:.3} m over 10 s");
    assert!(e < 0.10, "RMS {e}");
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
    let mut lab = Lab::start(
        88,
        SimParams {
            battery_percent: 80.0,
            battery_life_s: 90.0,
            ..SimParams::default()
        },
        "[failsafe]\nbattery_land_percent = 55",
    );
    lab.takeoff("hover", [0.0, 0.0, 1.0]);
    std::thread::sleep(Duration::from_secs(1));
    lab.navdata_on.store(false, Ordering::Relaxed);
    lab.wait_for_failsafe(link::Failsafe::NavdataStaleRerequest, 1.0);
    lab.navdata_on.store(true, Ordering::Relaxed);
    lab.wait_for_failsafe(link::Failsafe::None, 1.0);
    let state = lab.latest()["control_state"].as_str().unwrap().to_string();
    assert!(
        state == "FLYING" || state == "HOVERING",
        "still in the air under the controller: {state}"
    );
    lab.navdata_on.store(false, Ordering::Relaxed);
    lab.wait_for_state("TRANS_LANDING", 3.5);
    lab.wait_for_state("LANDED", 6.0);
    lab.navdata_on.store(true, Ordering::Relaxed);
    lab.wait_for_failsafe(link::Failsafe::NavdataLostLanding, 1.0);
    // Battery: 80 % drains at about 1.1 %/s in flight; below 55 % the firmware lands.
    lab.act_ok(Action::Takeoff);
    lab.wait_for_state("HOVERING", 8.0);
    lab.wait_for_failsafe(link::Failsafe::BatteryLowLanding, 30.0);
    lab.wait_for_state("LANDED", 8.0);
    let b = lab.latest()["battery_percent"].as_f64().unwrap();
    assert!((40.0..56.0).contains(&b), "{b}");
    lab.stop();
}
