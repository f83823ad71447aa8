//! Hostile inputs to the real `adis` binary (issue 17, rows 9 and 10): absurd durations and
//! rates are refused with the flag named (they panicked, or never stopped); `adis plot` of a
//! log with a position of 1e300 finishes; a timed `adis localize` or `adis record` ends
//! cleanly on SIGTERM/SIGINT, its log readable; `adis demo` writes into a private, fresh
//! directory, its key 0600, never through a planted symlink. Every process here is killed
//! after a deadline: a hang fails the test instead of the suite. Addresses: 127.0.93.0/24.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::common;
use std::io::{BufRead, BufReader, Read};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

const KEY: &str = "9393939393939393939393939393939393939393939393939393939393939393";

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-inputs-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o700)).unwrap();
    let key = d.join("lab.key");
    std::fs::write(&key, format!("{KEY}\n")).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    d
}

/// Waits for `child` at most `limit`; kills it after. None: it was still running.
fn wait_for(child: &mut Child, limit: Duration) -> Option<ExitStatus> {
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn read_all(r: Option<impl Read>) -> String {
    let mut s = String::new();
    if let Some(mut r) = r {
        let _ = r.read_to_string(&mut s);
    }
    s
}

/// `adis ARGS` in `cwd`, killed after 60 s: (exit status if it ended, stderr).
fn adis_bounded(args: &[&str], cwd: &Path) -> (Option<ExitStatus>, String) {
    let mut c = Command::new(common::adis_bin())
        .args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Read stderr on a thread: a chatty child cannot block on a full pipe.
    let err = c.stderr.take();
    let reader = std::thread::spawn(move || read_all(err));
    let status = wait_for(&mut c, Duration::from_secs(60));
    (status, reader.join().unwrap())
}

/// A child killed when dropped: a failing assertion leaves nothing running.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {sig}");
}

const LAB: &str = r#"[server]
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
truth = "127.0.93.1:5560"
[[drone]]
id = 1
fixes_to = "127.0.93.1:5570"
markers = [4]
"#;

/// Before: `Duration::from_secs_f64` panicked (exit 101) on --duration 1e20 (record),
/// --duration/--status-every 1e300 (camera, localize), --timeout 1e20 (navdata capture);
/// sim --speed 1e-300 had a task panic; localize --duration 1e300 never stopped. Now each is
/// a usage error (exit 2) naming the flag and the bound, at once.
#[test]
fn absurd_durations_rates_and_speeds_are_refused_with_the_flag_named() {
    let d = tmp("flags");
    std::fs::write(d.join("lab.toml"), LAB).unwrap();
    let cases: &[(&[&str], &str)] = &[
        (
            &[
                "record",
                "--listen",
                "127.0.93.1:0",
                "--key",
                "lab.key",
                "--duration",
                "1e20",
            ],
            "--duration",
        ),
        (
            &[
                "record",
                "--listen",
                "127.0.93.1:0",
                "--key",
                "lab.key",
                "--status-every",
                "inf",
            ],
            "--status-every",
        ),
        (
            &["camera", "--config", "none.toml", "--duration", "1e300"],
            "--duration",
        ),
        (
            &["camera", "--config", "none.toml", "--status-every", "1e300"],
            "--status-every",
        ),
        (
            &[
                "localize",
                "--config",
                "lab.toml",
                "--no-log",
                "--status-every",
                "1e300",
            ],
            "--status-every",
        ),
        (
            &[
                "localize",
                "--config",
                "lab.toml",
                "--no-log",
                "--duration",
                "1e300",
            ],
            "--duration",
        ),
        (
            &[
                "localize",
                "--config",
                "lab.toml",
                "--no-log",
                "--duration",
                "NaN",
            ],
            "--duration",
        ),
        (
            &[
                "navdata",
                "capture",
                "--drone",
                "127.0.93.1",
                "--out",
                "c.bin",
                "--timeout",
                "1e20",
            ],
            "--timeout",
        ),
        (
            &[
                "navdata",
                "capture",
                "--drone",
                "127.0.93.1",
                "--out",
                "c.bin",
                "--timeout",
                "-1",
            ],
            "--timeout",
        ),
        (
            &["sim", "--ip", "127.0.93.1", "--speed", "1e-300"],
            "--speed",
        ),
        (
            &["sim", "--ip", "127.0.93.1", "--speed", "1e300"],
            "--speed",
        ),
        (
            &["sim", "--ip", "127.0.93.1", "--duration", "1e300"],
            "--duration",
        ),
        (
            &["render", "--out", "frames", "--rate-hz", "1e-300"],
            "--rate-hz",
        ),
        (
            &[
                "command",
                "--drone",
                "127.0.93.1",
                "--key",
                "lab.key",
                "--timeout",
                "1e300",
                "land",
            ],
            "--timeout",
        ),
        (&["discover", "--timeout", "1e20"], "--timeout"),
        (
            &["demo", "--virtual-clock", "--status-every", "1e300"],
            "--status-every",
        ),
    ];
    for (args, flag) in cases {
        let (status, err) = adis_bounded(args, &d);
        let status = status.unwrap_or_else(|| panic!("{args:?}: still running after 60 s"));
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert_eq!(status.code(), Some(2), "{args:?}: {status:?} {err}");
        assert!(
            err.contains(flag) && err.contains("must "),
            "{args:?}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// `adis localize --duration N` (and `adis record --duration N`): SIGTERM or SIGINT ends
/// the run as at the end of N: exit 0, the summary printed, the MCAP log finished and
/// readable by the repo's reader and by the PyPI `mcap` one. Before: a signal after the log
/// was created and before the timer task ran killed localize (exit 143, log cut); record
/// with --duration did not listen to signals at all.
#[test]
fn timed_runs_end_cleanly_on_sigterm_and_sigint() {
    let d = tmp("signals");
    std::fs::write(d.join("lab.toml"), LAB).unwrap();
    for (sig, program) in [
        ("-TERM", "localize"),
        ("-INT", "localize"),
        ("-TERM", "record"),
        ("-INT", "record"),
    ] {
        let log = d.join(format!("{program}{sig}.mcap"));
        let _ = std::fs::remove_file(&log);
        let mut cmd = Command::new(common::adis_bin());
        cmd.current_dir(&d);
        if program == "localize" {
            cmd.args([
                "localize",
                "--config",
                "lab.toml",
                "--duration",
                "600",
                "--log",
            ]);
        } else {
            cmd.args([
                "record",
                "--listen",
                "127.0.93.1:0",
                "--key",
                "lab.key",
                "--duration",
                "600",
                "--out",
            ]);
        }
        let mut guard = Killed(
            cmd.arg(&log)
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
        );
        let child = &mut guard.0;
        let out = child.stdout.take();
        let out = std::thread::spawn(move || read_all(out));
        // The signal as soon as the log exists (the line that says where it records).
        let mut err = BufReader::new(child.stderr.take().unwrap());
        let mut seen = String::new();
        let t0 = Instant::now();
        loop {
            let mut line = String::new();
            if err.read_line(&mut line).unwrap() == 0 || t0.elapsed() > Duration::from_secs(20) {
                break;
            }
            seen.push_str(&line);
            if line.contains("recording") {
                break;
            }
        }
        assert!(seen.contains("recording"), "{program}: {seen}");
        signal(child, sig);
        let err = std::thread::spawn(move || {
            let mut rest = String::new();
            let _ = err.read_to_string(&mut rest);
            rest
        });
        let status = wait_for(child, Duration::from_secs(20));
        let (out, err) = (out.join().unwrap(), err.join().unwrap());
        let status = status
            .unwrap_or_else(|| panic!("{program} {sig}: still running 20 s after the signal"));
        assert!(status.success(), "{program} {sig}: {status:?}\n{seen}{err}");
        assert!(err.contains("flight log: "), "{program} {sig}: {err}");
        if program == "localize" {
            assert!(out.starts_with("localize: "), "{sig}: no summary: {out:?}");
        }
        // Readable: the repo's reader, the mcap crate, and PyPI mcap if installed.
        let bytes = std::fs::read(&log).unwrap();
        let msgs = adis_flightlog::read(&bytes).unwrap_or_else(|e| panic!("{program} {sig}: {e}"));
        if program == "localize" {
            assert!(
                msgs.iter()
                    .any(|m| m.topic == adis_flightlog::topic::CARRIERS),
                "{sig}: no /carriers"
            );
        }
        let mut n = 0;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            m.unwrap();
            n += 1;
        }
        assert_eq!(n, msgs.len());
        let python = common::repo_root().join("target/pyclients/bin/python");
        let has = Command::new(&python)
            .args(["-c", "import mcap.reader"])
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if common::require_external(has, "the PyPI mcap reader in target/pyclients") {
            let o = Command::new(&python)
                .arg(common::repo_root().join("tests/clients/mcap_counts.py"))
                .arg(&log)
                .output()
                .unwrap();
            assert!(
                o.status.success(),
                "{program} {sig}: PyPI mcap: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// A log whose fixes and telemetry hold positions of 1e300 m: `adis plot` looped for ever.
/// Now those samples are skipped with a warning and the others drawn, in bounded time.
#[test]
fn plot_of_absurd_positions_finishes() {
    let d = tmp("plot");
    let log = d.join("huge.mcap");
    let mut w = adis_flightlog::FlightLog::new(
        std::io::BufWriter::new(std::fs::File::create(&log).unwrap()),
        &[],
    )
    .unwrap();
    let fix = |x: f64| serde_json::json!({"markers": [{"marker_id": 4, "position_world_m": [x, 0.5, 0.0]}]});
    let schema = &adis_flightlog::schema::POSITION_FIX;
    for (k, x) in [0.0, 1e300, 0.5, -1e300, 1.0].into_iter().enumerate() {
        w.record(
            1_000_000 * k as u64,
            adis_flightlog::topic::FIXES,
            schema,
            &fix(x),
        )
        .unwrap();
    }
    w.finish().unwrap();
    let (status, err) = adis_bounded(
        &[
            "plot",
            log.to_str().unwrap(),
            "--out",
            d.join("plots").to_str().unwrap(),
        ],
        &d,
    );
    let status = status.expect("adis plot still running after 60 s");
    assert!(status.success(), "{status:?}: {err}");
    assert!(err.contains("2 samples skipped"), "{err}");
    assert!(d.join("plots/trajectories.png").is_file());
    let _ = std::fs::remove_dir_all(&d);
}

fn mode(p: &Path) -> u32 {
    std::fs::symlink_metadata(p).unwrap().permissions().mode() & 0o777
}

/// `adis demo` wrote into the predictable $TMPDIR/adis-demo-NET-PID, reused it, followed a
/// symlink planted there, and wrote lab.key mode 644. Now: a fresh directory with a random
/// name, mode 0700, the key 0600; a symlink planted at the old name is left alone; with
/// --workdir, a symlink planted at lab.key is replaced, never written through.
#[test]
fn demo_writes_into_a_private_fresh_directory() {
    let t = tmp("demo");
    let victim = t.join("victim");
    std::fs::create_dir_all(&victim).unwrap();
    let mut child = Killed(
        Command::new(common::adis_bin())
            .args(["demo", "--virtual-clock", "--duration", "30", "--net", "93"])
            .env("TMPDIR", &t)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let child = &mut child.0;
    // The old name, planted as soon as the PID is known (before the demo's first write, as
    // a rule: if the demo made it first, the name check below tells).
    let planted = t.join(format!("adis-demo-93-{}", child.id()));
    let _ = std::os::unix::fs::symlink(&victim, &planted);
    // Watch for the demo's directory while it runs.
    let mut seen: Option<(PathBuf, u32, Option<u32>)> = None;
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() && t0.elapsed() < Duration::from_secs(120) {
        for e in std::fs::read_dir(&t).unwrap().flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().to_string();
            if p != planted && name.starts_with("adis-demo-93-") {
                let key = p.join("lab.key");
                let key_mode = std::fs::symlink_metadata(&key).ok().map(|_| mode(&key));
                if let Ok(m) = std::fs::symlink_metadata(&p) {
                    let dir_mode = m.permissions().mode() & 0o777;
                    if seen.as_ref().is_none_or(|s| s.2.is_none()) {
                        seen = Some((p.clone(), dir_mode, key_mode));
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let status = wait_for(child, Duration::from_secs(1)).expect("demo still running");
    assert!(matches!(status.code(), Some(0 | 1)), "{status:?}");
    assert_eq!(
        std::fs::read_dir(&victim).unwrap().count(),
        0,
        "the demo wrote through the planted symlink"
    );
    let (dir, dir_mode, key_mode) = seen.expect("no adis-demo-93-* directory seen");
    let suffix = dir.file_name().unwrap().to_string_lossy()["adis-demo-93-".len()..].to_string();
    assert_eq!(suffix.len(), 16, "{}", dir.display());
    assert_eq!(dir_mode, 0o700, "{}", dir.display());
    if let Some(k) = key_mode {
        assert_eq!(k, 0o600);
    }
    assert!(
        !dir.exists(),
        "the temporary directory is removed at the end"
    );

    // --workdir with a symlink planted at lab.key: replaced by a 0600 file.
    let wd = t.join("wd");
    std::fs::create_dir_all(&wd).unwrap();
    let precious = t.join("precious.txt");
    std::fs::write(&precious, "not a key\n").unwrap();
    std::os::unix::fs::symlink(&precious, wd.join("lab.key")).unwrap();
    let (status, err) = adis_bounded(
        &[
            "demo",
            "--virtual-clock",
            "--duration",
            "3",
            "--net",
            "93",
            "--workdir",
            wd.to_str().unwrap(),
        ],
        &t,
    );
    let status = status.expect("demo still running after 60 s");
    assert!(matches!(status.code(), Some(0 | 1)), "{status:?}: {err}");
    assert_eq!(std::fs::read_to_string(&precious).unwrap(), "not a key\n");
    let key = wd.join("lab.key");
    assert!(std::fs::symlink_metadata(&key)
        .unwrap()
        .file_type()
        .is_file());
    assert_eq!(mode(&key), 0o600);
    let _ = std::fs::remove_dir_all(&t);
}
