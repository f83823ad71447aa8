//! WPA2 on the lab network: the static ARM wpa_supplicant that `chroot-image/wpa_supplicant.sh`
//! builds from Debian's source package (its kind, its place in the image, that it runs under
//! `qemu-arm -r 2.6.32` and parses the configuration mkroot.py writes), the PSK mkroot.py derives
//! (against the real wpa_passphrase and IEEE 802.11i's test vectors), the validation of the lab
//! file's `[network]` keys, and the boot script's WPA2 path in a fake drone (BusyBox sh with
//! recording stubs): wpa_supplicant started from the chroot, a bounded wait for the handshake;
//! and its WEP path: the key read from its own 0600 file.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use crate::fake_drone;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn out_dir() -> PathBuf {
    repo().join("chroot-image/out")
}

/// Fails under ADIS_REQUIRE_EXTERNAL=1 (the suite), skips otherwise.
fn skip(why: &str) {
    assert!(
        std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
        "{why} (run chroot-image/build.sh; scripts/setup.sh installs the tools)"
    );
    eprintln!("SKIPPED: {why}");
}

fn which(name: &str) -> Option<String> {
    let out = Command::new("sh")
        .args(["-c", &format!("command -v {name}")])
        .output()
        .ok()?;
    let p = String::from_utf8_lossy(&out.stdout).trim().to_string();
    (out.status.success() && !p.is_empty()).then_some(p)
}

/// The tools every test here needs, or None (skipped).
fn tools(names: &[&str]) -> bool {
    for n in names {
        if which(n).is_none() {
            skip(&format!("{n} missing"));
            return false;
        }
    }
    true
}

/// The hard-float build, and the soft-float one when it is there (required in the suite).
fn builds(name: &str) -> Vec<(PathBuf, &'static str)> {
    let mut v = Vec::new();
    for (bin, abi) in [
        (out_dir().join(name), "hard-float ABI"),
        (out_dir().join("soft-float").join(name), "soft-float ABI"),
    ] {
        if bin.is_file() {
            v.push((bin, abi));
        } else {
            skip(&format!("no {}", bin.display()));
        }
    }
    v
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-wpa-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A TOML basic string.
fn toml_str(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// lab.example.toml with its `ssid = ...` line replaced by `network` (TOML lines).
fn lab_file(dir: &Path, network: &str) -> PathBuf {
    let example = std::fs::read_to_string(repo().join("chroot-image/lab.example.toml")).unwrap();
    let text: Vec<String> = example
        .lines()
        .map(|l| {
            if l.starts_with("ssid =") {
                network.to_string()
            } else {
                l.to_string()
            }
        })
        .collect();
    let p = dir.join("wpa-lab.toml");
    std::fs::write(&p, text.join("\n") + "\n").unwrap();
    // The example's [link] key_file = "my-lab.key", beside the lab file.
    let key = dir.join("my-lab.key");
    std::fs::write(&key, format!("{}\n", "5a".repeat(32))).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    p
}

/// `python3 chroot-image/mkroot.py LAB ROOT` (ROOT = dir/root, fresh).
fn mkroot(dir: &Path, network: &str) -> (Output, PathBuf) {
    let lab = lab_file(dir, network);
    let root = dir.join("root");
    let _ = std::fs::remove_dir_all(&root);
    let out = Command::new("python3")
        .arg(repo().join("chroot-image/mkroot.py"))
        .arg(&lab)
        .arg(&root)
        .output()
        .unwrap();
    (out, root)
}

fn mkroot_ok(dir: &Path, network: &str) -> PathBuf {
    let (out, root) = mkroot(dir, network);
    assert!(
        out.status.success(),
        "mkroot.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    root
}

/// The psk= line of a generated wpa_supplicant.conf.
fn conf_psk(root: &Path) -> String {
    let conf = std::fs::read_to_string(root.join("etc/adis/wpa_supplicant.conf")).unwrap();
    conf.lines()
        .find_map(|l| l.trim().strip_prefix("psk="))
        .unwrap_or_else(|| panic!("no psk= in {conf}"))
        .to_string()
}

fn qemu(bin: &Path, args: &[&str]) -> Output {
    Command::new("qemu-arm")
        .args(["-r", "2.6.32"])
        .arg(bin)
        .args(args)
        .output()
        .unwrap()
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn wpa_supplicant_is_a_static_arm_eabi5_executable_in_the_image() {
    if !tools(&["file", "readelf", "debugfs", "sfdisk"]) {
        return;
    }
    for name in ["wpa_supplicant", "wpa_cli"] {
        for (bin, abi) in builds(name) {
            let f =
                String::from_utf8(Command::new("file").arg(&bin).output().unwrap().stdout).unwrap();
            assert!(f.contains("ELF 32-bit LSB executable, ARM, EABI5"), "{f}");
            assert!(f.contains("statically linked"), "{f}");
            assert!(f.contains("stripped") && !f.contains("not stripped"), "{f}");
            let header = text(
                &Command::new("readelf")
                    .arg("-h")
                    .arg(&bin)
                    .output()
                    .unwrap(),
            );
            assert!(header.contains(abi), "{}: {header}", bin.display());
            let dynamic = text(
                &Command::new("readelf")
                    .arg("-d")
                    .arg(&bin)
                    .output()
                    .unwrap(),
            );
            assert!(!dynamic.contains("NEEDED"), "{}: {dynamic}", bin.display());
            let size = std::fs::metadata(&bin).unwrap().len();
            assert!(
                size < 600_000,
                "{}: {size} bytes, expected a small build",
                bin.display()
            );
        }
    }
    // In the image (hard- and soft-float; partition 1 of adis-usb-1.img, drone 1 of the
    // example lab): /bin/wpa_supplicant and /bin/wpa_cli, 0755, the same bytes as out/.
    for dir in [out_dir(), out_dir().join("soft-float")] {
        let disk = dir.join("adis-usb-1.img");
        if !disk.is_file() {
            skip(&format!("no {}", disk.display()));
            continue;
        }
        let (_, parts) = crate::image::sfdisk(&disk)
            .unwrap_or_else(|| panic!("{}: no partition table", disk.display()));
        let fs = format!("{}?offset={}", disk.display(), parts[0].offset());
        let scratch = tmp("img");
        for name in ["wpa_supplicant", "wpa_cli"] {
            let st = text(
                &Command::new("debugfs")
                    .args(["-R", &format!("stat /bin/{name}")])
                    .arg(&fs)
                    .output()
                    .unwrap(),
            );
            assert!(
                st.contains("Mode:  0755") || st.contains("Mode: 0755"),
                "{}: /bin/{name}: {st}",
                disk.display()
            );
            let copy = scratch.join(name);
            let out = Command::new("debugfs")
                .args(["-R", &format!("dump /bin/{name} {}", copy.display())])
                .arg(&fs)
                .output()
                .unwrap();
            assert!(out.status.success(), "{}", text(&out));
            assert_eq!(
                std::fs::read(&copy).ok(),
                std::fs::read(dir.join(name)).ok(),
                "{}: /bin/{name} is not out/{name}",
                disk.display()
            );
        }
        let _ = std::fs::remove_dir_all(&scratch);
    }
}

/// Runs the real binary (each float ABI) under `qemu-arm -r 2.6.32` on the configuration
/// mkroot.py generates: `-dd -K` dumps what it parsed (ssid, key_mgmt, the PSK), then it fails
/// on the missing interface. A truncated file and a bad cipher must be reported as parse errors.
#[test]
fn wpa_supplicant_runs_on_2_6_32_and_parses_the_generated_configuration() {
    if !tools(&["qemu-arm", "python3"]) {
        return;
    }
    let dir = tmp("parse");
    let ssid = "ADIS lab \"5\" 'x'";
    let root = mkroot_ok(
        &dir,
        &format!("ssid = {}\npassphrase = \"correct horse\"", toml_str(ssid)),
    );
    let conf = root.join("etc/adis/wpa_supplicant.conf");
    let mode = std::fs::metadata(&conf).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600, "wpa_supplicant.conf holds the PSK");
    let conf_text = std::fs::read_to_string(&conf).unwrap();
    assert!(
        !conf_text.contains("correct horse"),
        "the plaintext passphrase is on the stick: {conf_text}"
    );
    let psk = conf_psk(&root);
    // wpa_supplicant's hexdump of the PSK: "f4 2c 6f ..."
    let psk_dump: Vec<String> = (0..32).map(|i| psk[2 * i..2 * i + 2].to_string()).collect();
    let psk_dump = psk_dump.join(" ");
    for (bin, _) in builds("wpa_supplicant") {
        let v = text(&qemu(&bin, &["-v"]));
        assert!(v.contains("wpa_supplicant v2.10"), "{v}");
        let conf_s = conf.display().to_string();
        let run = |c: &str| {
            text(&qemu(
                &bin,
                &["-c", c, "-i", "nonexistent0", "-D", "wext", "-dd", "-K"],
            ))
        };
        let out = run(&conf_s);
        assert!(
            !out.contains("Failed to read or parse configuration"),
            "{out}"
        );
        assert!(
            out.contains(&format!("ssid - hexdump_ascii(len={})", ssid.len())),
            "{out}"
        );
        assert!(
            out.contains(&format!("id=0 ssid='{}'", ssid.replace('"', "\\\""))),
            "{out}"
        );
        assert!(out.contains("key_mgmt: 0x2"), "WPA-PSK: {out}");
        assert!(
            out.contains(&format!("PSK - hexdump(len=32): {psk_dump}")),
            "{out}"
        );
        assert!(
            out.contains("Could not read interface nonexistent0 flags"),
            "{out}"
        );
        // Broken copies: truncated in the network block, an unknown cipher.
        let cut = conf_text.find("key_mgmt").unwrap();
        let broken = dir.join("truncated.conf");
        std::fs::write(&broken, &conf_text[..cut]).unwrap();
        let out = run(&broken.display().to_string());
        assert!(
            out.contains("Failed to read or parse configuration"),
            "truncated: {out}"
        );
        let broken = dir.join("cipher.conf");
        std::fs::write(
            &broken,
            conf_text.replace("pairwise=CCMP TKIP", "pairwise=CCMP TKIPX"),
        )
        .unwrap();
        let out = run(&broken.display().to_string());
        assert!(
            out.contains("Failed to read or parse configuration"),
            "bad cipher: {out}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// mkroot.py's PSK (Python's PBKDF2-HMAC-SHA1) against the built wpa_passphrase (under qemu-arm)
/// and IEEE 802.11i-2004's test vectors (H.4.1); psk_hex is taken as given (lowercased).
#[test]
fn psk_from_the_passphrase_matches_wpa_passphrase() {
    if !tools(&["qemu-arm", "python3"]) {
        return;
    }
    let Some((wpa_passphrase, _)) = builds("wpa_passphrase").into_iter().next() else {
        return;
    };
    let dir = tmp("psk");
    for (ssid, pass, known) in [
        (
            "IEEE",
            "password",
            Some("f42c6fc52df0ebef9ebb4b90b38a5f902e83fe1b135a70e23aed762e9710a12e"),
        ),
        (
            "ThisIsASSID",
            "ThisIsAPassword",
            Some("0dc0d6eb90555ed6419756b9a15ec3e3209b63df707dd508d14581f8982721af"),
        ),
        ("adis lab \"2\"", "a passphrase with spaces & $ymbols", None),
        ("x", &"~".repeat(63), None),
    ] {
        let root = mkroot_ok(
            &dir,
            &format!("ssid = {}\npassphrase = {}", toml_str(ssid), toml_str(pass)),
        );
        let ours = conf_psk(&root);
        let out = qemu(&wpa_passphrase, &[ssid, pass]);
        assert!(out.status.success(), "{}", text(&out));
        let theirs = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .find_map(|l| l.trim().strip_prefix("psk=").map(str::to_string))
            .unwrap();
        assert_eq!(ours, theirs, "ssid {ssid:?}");
        if let Some(k) = known {
            assert_eq!(ours, k, "IEEE 802.11i test vector, ssid {ssid:?}");
        }
    }
    let hex = "F42C6FC52DF0EBEF9EBB4B90B38A5F902E83FE1B135A70E23AED762E9710A12E";
    let root = mkroot_ok(&dir, &format!("ssid = \"IEEE\"\npsk_hex = \"{hex}\""));
    assert_eq!(conf_psk(&root), hex.to_lowercase());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Bad `[network]` keys: exit 2, the message names the file, the key and what is expected, and
/// never shows the secret. Good ones pass; open and WEP networks get no wpa_supplicant.conf.
#[test]
fn lab_file_network_keys_are_validated() {
    if !tools(&["python3"]) {
        return;
    }
    let dir = tmp("validate");
    let s7 = "abcdefg";
    let s64 = "b".repeat(64);
    let h63 = "a".repeat(63);
    let h64x = format!("{}g", "a".repeat(63));
    let h64 = "a".repeat(64);
    let bad: Vec<(String, &str, &str)> = vec![
        (
            format!("ssid = \"lab\"\npassphrase = \"{s7}\""),
            "passphrase",
            s7,
        ),
        (
            format!("ssid = \"lab\"\npassphrase = \"{s64}\""),
            "passphrase",
            &s64,
        ),
        (
            "ssid = \"lab\"\npassphrase = \"pässphrase\"".to_string(),
            "passphrase",
            "pässphrase",
        ),
        (
            format!("ssid = \"lab\"\npsk_hex = \"{h63}\""),
            "psk_hex",
            &h63,
        ),
        (
            format!("ssid = \"lab\"\npsk_hex = \"{h64x}\""),
            "psk_hex",
            &h64x,
        ),
        (
            format!("ssid = \"lab\"\npassphrase = \"password\"\npsk_hex = \"{h64}\""),
            "passphrase and psk_hex",
            "password",
        ),
        (
            "ssid = \"lab\"\npassphrase = \"password\"\nwep_key = \"abcde\"".to_string(),
            "passphrase and wep_key",
            "password",
        ),
        (
            "ssid = \"lab\"\nwep_key = \"abcdef\"".to_string(),
            "wep_key",
            "abcdef",
        ),
        (
            "ssid = \"lab\"\npsk_hex = 12".to_string(),
            "psk_hex",
            "never",
        ),
        ("passphrase = \"password\"".to_string(), "ssid", "password"),
        (format!("ssid = \"{}\"", "s".repeat(33)), "ssid", "never"),
        ("ssid = \"a\\tb\"".to_string(), "ssid", "never"),
    ];
    for (network, key, secret) in &bad {
        let (out, root) = mkroot(&dir, network);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{network}: {err}");
        assert!(
            err.contains("wpa-lab.toml")
                && err.contains(&format!("[network] {key}:"))
                && (err.contains("expected") || err.contains("missing")),
            "{network}: {err}"
        );
        assert!(
            !err.contains(secret) || *secret == "never",
            "{network}: the secret is in the message: {err}"
        );
        assert!(!root.join("boot/adis-boot.sh").exists(), "{network}");
    }
    // WEP: the boot script reads the key from its own 0600 file; the key is not in the script.
    let wep_line = "iwconfig ath0 mode managed key \"$(cat $MNT/etc/adis/wep.key)\" essid lab";
    let good: Vec<(String, Option<&str>, Option<&str>)> = vec![
        (
            "ssid = \"lab\"\npassphrase = \"12345678\"".into(),
            None,
            None,
        ),
        (
            format!("ssid = \"lab\"\npassphrase = \"{}\"", "c".repeat(63)),
            None,
            None,
        ),
        (format!("ssid = \"lab\"\npsk_hex = \"{h64}\""), None, None),
        (
            "ssid = \"lab\"\nwep_key = \"abcde\"".into(),
            Some(wep_line),
            Some("s:abcde"),
        ),
        (
            "ssid = \"lab\"\nwep_key = \"0123456789abc\"".into(),
            Some(wep_line),
            Some("s:0123456789abc"),
        ),
        (
            "ssid = \"lab\"\nwep_key = \"0123456789\"".into(),
            Some(wep_line),
            Some("0123456789"),
        ),
        (
            format!("ssid = \"lab\"\nwep_key = \"{}\"", "d".repeat(26)),
            Some(wep_line),
            Some("dddddddddddddddddddddddddd"),
        ),
        (
            "ssid = \"my lab\"\npassphrase = \"\"".into(),
            Some("iwconfig ath0 mode managed essid 'my lab'"),
            None,
        ),
    ];
    for (network, iwconfig, wep_key) in &good {
        let root = mkroot_ok(&dir, network);
        let conf = root.join("etc/adis/wpa_supplicant.conf");
        let boot = std::fs::read_to_string(root.join("boot/adis-boot.sh")).unwrap();
        let wep_file = root.join("etc/adis/wep.key");
        match wep_key {
            None => assert!(!wep_file.exists(), "{network}: no WEP, no wep.key"),
            Some(key) => {
                assert_eq!(
                    std::fs::read_to_string(&wep_file).unwrap(),
                    format!("{key}\n"),
                    "{network}"
                );
                let mode = std::fs::metadata(&wep_file).unwrap().permissions().mode() & 0o777;
                assert_eq!(mode, 0o600, "{network}: wep.key mode {mode:o}");
                let bare = key.trim_start_matches("s:");
                assert!(
                    !boot.contains(bare),
                    "{network}: the key is in the boot script"
                );
            }
        }
        match iwconfig {
            None => {
                assert!(conf.is_file(), "{network}");
                assert!(boot.contains("/bin/wpa_supplicant -B"), "{network}: {boot}");
            }
            Some(line) => {
                assert!(!conf.exists(), "{network}: no WPA, no wpa_supplicant.conf");
                assert!(boot.contains(line), "{network}: {boot}");
                assert!(!boot.contains("/bin/wpa_supplicant"), "{network}: {boot}");
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The boot script of a WPA2 lab file in a fake drone: BusyBox sh, stubs recording mount,
/// ifconfig, iwconfig, route, wmiconfig, pidof and chroot. The chroot stub answers wpa_cli's
/// `status` with wpa_state=COMPLETED from the ADIS_TEST_ASSOC_AFTER-th call on (SCANNING before).
#[test]
fn boot_script_starts_wpa_supplicant_and_waits_a_bounded_time() {
    if !tools(&["python3"]) {
        return;
    }
    let Some(busybox) = which("busybox") else {
        skip("busybox missing");
        return;
    };
    let dir = tmp("boot");
    let root = mkroot_ok(&dir, "ssid = \"adis lab\"\npassphrase = \"password\"");
    let stubs = fake_drone::stubs(&dir, &busybox);
    let mnt = dir.join("mnt").display().to_string();
    std::fs::create_dir_all(dir.join("mnt/tmp")).unwrap();
    let run = |assoc_after: u32, wpa_rc: u32| -> (Vec<String>, String, Duration) {
        std::fs::write(
            dir.join("mounts"),
            format!("/dev/sda1 {mnt} ext2 rw 0 0\nproc {mnt}/proc proc rw 0 0\n"),
        )
        .unwrap();
        std::fs::write(dir.join("sda1"), "").unwrap();
        for f in ["calls", "calls.n", "boot.log", "mnt/tmp/adis-boot.log"] {
            let _ = std::fs::remove_file(dir.join(f));
        }
        let t0 = Instant::now();
        let out = fake_drone::boot(&busybox, &root.join("boot/adis-boot.sh"), &dir, &stubs)
            .env("ADIS_STICK", dir.join("sda1"))
            .env("ADIS_MNT", &mnt)
            .env("ADIS_WPA_TRIES", "5")
            .env("ADIS_WPA_POLL", "0.02")
            .env("ADIS_TEST_ASSOC_AFTER", assoc_after.to_string())
            .env("ADIS_TEST_WPA_RC", wpa_rc.to_string())
            .output()
            .unwrap();
        let took = t0.elapsed();
        assert!(out.status.success(), "{}", text(&out));
        // adis-fw's chroot runs in the background: until it has recorded its call.
        let calls = || std::fs::read_to_string(dir.join("calls")).unwrap_or_default();
        while !calls().contains("/bin/adis-fw") && t0.elapsed() < Duration::from_secs(30) {
            std::thread::sleep(Duration::from_millis(10));
        }
        let log = std::fs::read_to_string(dir.join("boot.log")).unwrap();
        (calls().lines().map(str::to_string).collect(), log, took)
    };
    let expected = |polls: usize| -> Vec<String> {
        let mut v: Vec<String> = [
            "pidof adis-fw",
            "pidof program.elf",
            "killall udhcpd",
            "ifconfig ath0 down",
            "iwconfig ath0 mode managed",
            "pidof wpa_supplicant",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.push(format!(
            "chroot {mnt} /bin/wpa_supplicant -B -D wext -i ath0 -c /etc/adis/wpa_supplicant.conf -P /tmp/wpa_supplicant.pid -f /tmp/wpa_supplicant.log -t"
        ));
        for _ in 0..polls {
            v.push(format!(
                "chroot {mnt} /bin/wpa_cli -p /tmp/wpa_supplicant -i ath0 status"
            ));
        }
        v.extend(
            [
                "ifconfig ath0 192.168.50.101 netmask 255.255.255.0 up",
                "route add default gw 192.168.50.1",
                "wmiconfig -i ath0 --setkeepalive 1",
            ]
            .iter()
            .map(|s| s.to_string()),
        );
        v.push(format!(
            "chroot {mnt} /bin/adis-fw --config /etc/adis/adis-fw.toml"
        ));
        v
    };
    // Associated at the third status: the address comes after it.
    let (calls, log, _) = run(3, 0);
    assert_eq!(calls, expected(3));
    assert!(
        log.contains("adis: wpa_supplicant started for SSID \"adis lab\""),
        "{log}"
    );
    assert!(log.contains("adis: associated with \"adis lab\""), "{log}");
    assert!(!log.contains("NOT associated"), "{log}");
    // Never associated: gives up after its 5 tries, says so, still sets the address.
    let (calls, log, took) = run(1000, 0);
    assert_eq!(calls, expected(5));
    assert!(
        log.contains("adis: NOT associated with \"adis lab\" (WPA) after 5 x 0.02 s"),
        "{log}"
    );
    assert!(log.contains("remove the stick and power-cycle"), "{log}");
    // ... and leaves a copy of the boot log on the stick (the drone's /tmp is gone after the
    // power cycle).
    let copy = std::fs::read_to_string(dir.join("mnt/tmp/adis-boot.log")).unwrap();
    assert!(copy.contains("NOT associated"), "{copy}");
    assert!(took < Duration::from_secs(2), "{took:?}");
    // wpa_supplicant fails to start: logged, the wait still bounded.
    let (calls, log, _) = run(1000, 1);
    assert_eq!(calls, expected(5));
    assert!(log.contains("adis: wpa_supplicant did not start"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The boot script of a WEP lab file in a fake drone (the stubs above, the image's root as the
/// mounted stick): iwconfig gets the key read from /etc/adis/wep.key.
#[test]
fn boot_script_joins_a_wep_network_with_the_key_from_its_file() {
    if !tools(&["python3"]) {
        return;
    }
    let Some(busybox) = which("busybox") else {
        skip("busybox missing");
        return;
    };
    let dir = tmp("boot-wep");
    let root = mkroot_ok(&dir, "ssid = \"lab\"\nwep_key = \"a'b c\"");
    let stubs = fake_drone::stubs(&dir, &busybox);
    let mnt = root.display().to_string();
    std::fs::write(
        dir.join("mounts"),
        format!("/dev/sda1 {mnt} ext2 rw 0 0\nproc {mnt}/proc proc rw 0 0\n"),
    )
    .unwrap();
    std::fs::write(dir.join("sda1"), "").unwrap();
    let t0 = Instant::now();
    let out = fake_drone::boot(&busybox, &root.join("boot/adis-boot.sh"), &dir, &stubs)
        .env("ADIS_STICK", dir.join("sda1"))
        .env("ADIS_MNT", &mnt)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let calls = || std::fs::read_to_string(dir.join("calls")).unwrap_or_default();
    while !calls().contains("/bin/adis-fw") && t0.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let calls = calls();
    // The key's quote and space reach iwconfig as they are, in one argument.
    assert!(
        calls
            .lines()
            .any(|l| l == "iwconfig ath0 mode managed key s:a'b c essid lab"),
        "{calls}"
    );
    assert!(
        calls.contains(&format!("chroot {mnt} /bin/adis-fw")),
        "{calls}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
