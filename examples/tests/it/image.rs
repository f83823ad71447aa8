//! The USB image that `chroot-image/build.sh` makes: its files, modes and device nodes, and the
//! binary's kind (static ARM EABI5). Read with e2fsprogs' debugfs, no mount, no root.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use std::path::Path;
use std::process::Command;

fn image() -> Option<std::path::PathBuf> {
    let img = Path::new(env!("CARGO_MANIFEST_DIR")).join("../chroot-image/out/adis-usb.img");
    let ok = img.is_file() && Command::new("debugfs").arg("-V").output().is_ok();
    if !ok {
        assert!(
            std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "no image (run chroot-image/build.sh)"
        );
        eprintln!("SKIPPED: chroot-image/out/adis-usb.img or debugfs missing");
        return None;
    }
    Some(img)
}

fn debugfs(img: &Path, cmd: &str) -> String {
    let out = Command::new("debugfs")
        .args(["-R", cmd])
        .arg(img)
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// (mode, size) of a path in the image, from `debugfs stat`.
fn stat(img: &Path, path: &str) -> (String, u64) {
    let s = debugfs(img, &format!("stat {path}"));
    let mode = s
        .split("Mode:")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .unwrap_or_else(|| panic!("{path} not in the image"));
    let size = s
        .split("Size: ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    (mode.to_string(), size)
}

#[test]
fn image_holds_the_chroot_with_the_right_modes() {
    let Some(img) = image() else { return };
    let file = Command::new("file").arg(&img).output().unwrap();
    assert!(
        String::from_utf8_lossy(&file.stdout).contains("ext2 filesystem"),
        "{}",
        String::from_utf8_lossy(&file.stdout)
    );
    assert_eq!(stat(&img, "/bin/adis-fw").0, "0755");
    assert!(stat(&img, "/bin/adis-fw").1 > 100_000);
    assert_eq!(
        stat(&img, "/etc/adis/lab.key").0,
        "0600",
        "the key is not world-readable"
    );
    assert_eq!(stat(&img, "/etc/adis/adis-fw.toml").0, "0644");
    assert_eq!(stat(&img, "/boot/adis-boot.sh").0, "0755");
    for d in ["/dev/null", "/dev/zero", "/dev/urandom"] {
        let s = debugfs(&img, &format!("stat {d}"));
        assert!(s.contains("Type: character special"), "{d}: {s}");
        assert!(
            s.contains("Mode:  0666") || s.contains("Mode: 0666"),
            "{d}: {s}"
        );
    }
    let dev = debugfs(&img, "stat /dev/urandom");
    assert!(dev.contains("Device major/minor number: 01:09"), "{dev}");
    // The configuration inside is valid for the firmware itself.
    let cfg = Command::new("debugfs")
        .args(["-R", "cat /etc/adis/adis-fw.toml"])
        .arg(&img)
        .output()
        .unwrap()
        .stdout;
    let text = String::from_utf8(cfg).unwrap();
    assert!(
        text.contains("drone_id = 1") && text.contains("address = \"127.0.0.1\""),
        "{text}"
    );
    let dir = std::env::temp_dir().join(format!("adis-img-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("adis-fw.toml"), text).unwrap();
    let key = Command::new("debugfs")
        .args(["-R", "cat /etc/adis/lab.key"])
        .arg(&img)
        .output()
        .unwrap()
        .stdout;
    std::fs::write(dir.join("lab.key"), key).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_adis-fw"))
        .arg("--check-config")
        .arg(dir.join("adis-fw.toml"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_firmware_is_a_static_arm_eabi5_executable() {
    let Some(_) = image() else { return };
    let out_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../chroot-image/out");
    // The default build and the soft-float one (build.sh --soft-float), each with its float ABI.
    for (bin, abi) in [
        (out_dir.join("adis-fw"), "hard-float ABI"),
        (out_dir.join("soft-float/adis-fw"), "soft-float ABI"),
    ] {
        if !bin.is_file() && abi == "soft-float ABI" {
            assert!(
                std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
                "no soft-float build (chroot-image/build.sh --soft-float)"
            );
            continue;
        }
        let out =
            String::from_utf8(Command::new("file").arg(&bin).output().unwrap().stdout).unwrap();
        assert!(
            out.contains("ELF 32-bit LSB executable, ARM, EABI5"),
            "{out}"
        );
        assert!(out.contains("statically linked"), "{out}");
        assert!(
            out.contains("stripped") && !out.contains("not stripped"),
            "{out}"
        );
        let header = String::from_utf8(
            Command::new("readelf")
                .arg("-h")
                .arg(&bin)
                .output()
                .unwrap()
                .stdout,
        )
        .unwrap();
        assert!(header.contains(abi), "{}: {header}", bin.display());
        let size = std::fs::metadata(&bin).unwrap().len();
        assert!(
            size <= 1_000_000,
            "{}: goal at most 1 MB stripped, got {size}",
            bin.display()
        );
    }
}

/// The boot hook in a fake drone: BusyBox sh with recording stubs for mount, ifconfig, iwconfig,
/// route, wmiconfig and chroot (no root, no network change); the commands must come in order
/// with the lab file's settings, and a second run must not mount again.
#[test]
fn boot_hook_issues_the_expected_commands_in_order() {
    let Some(img) = image() else { return };
    let Ok(busybox) = which("busybox") else {
        assert!(
            std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
            "busybox missing (scripts/setup.sh installs it)"
        );
        eprintln!("SKIPPED: busybox missing");
        return;
    };
    let dir = std::env::temp_dir().join(format!("adis-boot-{}", std::process::id()));
    let stubs = dir.join("stubs");
    std::fs::create_dir_all(&stubs).unwrap();
    let hook = Command::new("debugfs")
        .args(["-R", "cat /boot/adis-boot.sh"])
        .arg(&img)
        .output()
        .unwrap()
        .stdout;
    std::fs::write(dir.join("adis-boot.sh"), hook).unwrap();
    for stub in [
        "mount",
        "ifconfig",
        "iwconfig",
        "route",
        "wmiconfig",
        "chroot",
    ] {
        let p = stubs.join(stub);
        std::fs::write(
            &p,
            format!("#!{busybox} sh\necho \"{stub} $*\" >> \"$ADIS_CALLS\"\n"),
        )
        .unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    // pidof: adis-fw is not running yet, program.elf (the stock flight software) is.
    let pidof = stubs.join("pidof");
    std::fs::write(
        &pidof,
        format!("#!{busybox} sh\necho \"pidof $*\" >> \"$ADIS_CALLS\"\n[ \"$1\" = program.elf ]\n"),
    )
    .unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&pidof, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    for applet in ["mkdir", "grep", "sleep", "cat", "["] {
        let _ = std::os::unix::fs::symlink(&busybox, stubs.join(applet));
    }
    let run = |mounts: &str| -> Vec<String> {
        std::fs::write(dir.join("mounts"), mounts).unwrap();
        std::fs::write(dir.join("sda1"), "").unwrap();
        let _ = std::fs::remove_file(dir.join("calls"));
        let out = Command::new(&busybox)
            .arg("sh")
            .arg(dir.join("adis-boot.sh"))
            .env_clear()
            .env("PATH", &stubs)
            .env("ADIS_STICK", dir.join("sda1"))
            .env("ADIS_MNT", dir.join("mnt"))
            .env("ADIS_MOUNTS", dir.join("mounts"))
            .env("ADIS_LOG", dir.join("boot.log"))
            .env("ADIS_FW_LOG", dir.join("fw.log"))
            .env("ADIS_CALLS", dir.join("calls"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        // chroot runs in the background: until it has recorded its call (the last one).
        let calls = || std::fs::read_to_string(dir.join("calls")).unwrap_or_default();
        let t0 = std::time::Instant::now();
        while !calls().lines().any(|l| l.starts_with("chroot "))
            && t0.elapsed() < std::time::Duration::from_secs(30)
        {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        calls().lines().map(str::to_string).collect()
    };
    let mnt = dir.join("mnt").display().to_string();
    let stick = dir.join("sda1").display().to_string();
    let calls = run("");
    let expected = [
        format!("mount -t ext2 {stick} {mnt}"),
        format!("mount -t proc proc {mnt}/proc"),
        "pidof adis-fw".to_string(),
        "pidof program.elf".to_string(),
        "ifconfig ath0 down".to_string(),
        "iwconfig ath0 mode managed essid adis-lab".to_string(),
        "ifconfig ath0 192.168.50.101 netmask 255.255.255.0 up".to_string(),
        "route add default gw 192.168.50.1".to_string(),
        "wmiconfig -i ath0 --setkeepalive 1".to_string(),
        format!("chroot {mnt} /bin/adis-fw --config /etc/adis/adis-fw.toml"),
    ];
    assert_eq!(calls, expected);
    let log = std::fs::read_to_string(dir.join("boot.log")).unwrap();
    assert!(log.contains("adis: adis-fw started"), "{log}");
    // Already mounted (run by hand from the stick): no second mount.
    let calls = run(&format!(
        "/dev/sda1 {mnt} ext2 rw 0 0\nproc {mnt}/proc proc rw 0 0\n"
    ));
    assert_eq!(calls, expected[2..].to_vec());
    let _ = std::fs::remove_dir_all(&dir);
}

fn which(name: &str) -> Result<String, ()> {
    let out = Command::new("sh")
        .args(["-c", &format!("command -v {name}")])
        .output()
        .map_err(|_| ())?;
    let p = String::from_utf8_lossy(&out.stdout).trim().to_string();
    if out.status.success() && !p.is_empty() {
        Ok(p)
    } else {
        Err(())
    }
}
