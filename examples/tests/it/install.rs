//! `chroot-image/install.sh` against a fake AR.Drone in a network namespace of its own: BusyBox
//! telnetd (a root shell, as on the drone) and an FTP server serving the fake drone's
//! /data/video (pyftpdlib, as the drone's BusyBox ftpd), over a veth pair, with the fake drone's
//! filesystem a chroot holding Debian's BusyBox (with its libc) and recording stubs for mount, ifconfig,
//! iwconfig, route, wmiconfig, chroot and pidof. Install (twice), boot (rcS -> the hook -> the
//! stick's boot script), status, uninstall (rcS back byte for byte), and the errors when the
//! drone's telnet or FTP cannot be reached. Needs root (network namespaces, chroot).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use std::net::TcpStream;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const STOCK_RCS: &str = "#!/bin/sh\n# /etc/init.d/rcS of the fake drone (shortened from fw 2.4)\necho 5 > /proc/cpu/alignment\n/bin/wifi_setup.sh &\n/bin/check_update.sh\n";

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn skip(why: &str) {
    assert!(
        std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() != Ok("1"),
        "{why} (scripts/setup.sh installs it; the test needs root)"
    );
    eprintln!("SKIPPED: {why}");
}

fn sh(cmd: &str) -> Output {
    Command::new("sh").arg("-c").arg(cmd).output().unwrap()
}

/// The fake drone: its namespace, servers and filesystem, all gone on drop.
struct FakeDrone {
    ns: String,
    addr: String,
    root: PathBuf,
    telnetd: Option<Child>,
    ftpd: Option<Child>,
}

impl Drop for FakeDrone {
    fn drop(&mut self) {
        for c in [self.telnetd.as_mut(), self.ftpd.as_mut()]
            .into_iter()
            .flatten()
        {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = sh(&format!("ip netns del {}", self.ns));
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

fn write_exec(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).unwrap();
}

impl FakeDrone {
    fn start(busybox: &str, telnetd: &Path, python: &Path) -> FakeDrone {
        let pid = std::process::id();
        let n = pid % 200 + 20;
        // ADIS_NETNS_PREFIX: keeps parallel runs on one machine apart.
        let prefix =
            std::env::var("ADIS_NETNS_PREFIX").unwrap_or_else(|_| "adis-fake-drone".into());
        let ns = format!("{prefix}-{pid}");
        let root = std::env::temp_dir().join(format!("adis-fake-drone-{pid}"));
        let mut d = FakeDrone {
            ns: ns.clone(),
            addr: format!("10.233.{n}.2"),
            root: root.clone(),
            telnetd: None,
            ftpd: None,
        };
        // The filesystem.
        for dir in ["bin", "etc/init.d", "data/video", "tmp", "dev", "proc"] {
            std::fs::create_dir_all(root.join(dir)).unwrap();
        }
        std::fs::copy(busybox, root.join("bin/busybox")).unwrap();
        // Its shared libraries, at the same paths (ldd: "libc.so.6 => /lib/... (0x...)").
        let ldd = String::from_utf8_lossy(&sh(&format!("ldd {busybox}")).stdout).to_string();
        for lib in ldd.split_whitespace().filter(|w| w.starts_with('/')) {
            let to = root.join(lib.trim_start_matches('/'));
            std::fs::create_dir_all(to.parent().unwrap()).unwrap();
            std::fs::copy(lib, &to).unwrap();
        }
        for applet in [
            "sh", "mkdir", "mv", "chmod", "grep", "cat", "rm", "echo", "sed", "sync", "test", "[",
            "touch", "cp", "wc", "sleep", "ls", "true", "env",
        ] {
            std::os::unix::fs::symlink("busybox", root.join("bin").join(applet)).unwrap();
        }
        for stub in [
            "mount",
            "ifconfig",
            "iwconfig",
            "route",
            "wmiconfig",
            "chroot",
            "killall",
        ] {
            write_exec(
                &root.join("bin").join(stub),
                &format!("#!/bin/sh\necho \"{stub} $*\" >> /calls.log\n"),
            );
        }
        // A mount that is seen in /proc/mounts, so nothing mounts twice.
        write_exec(
            &root.join("bin/mount"),
            "#!/bin/sh\necho \"mount $*\" >> /calls.log\n[ \"$1\" = -t ] && echo \"$3 $4 $2 rw 0 0\" >> /proc/mounts\nexit 0\n",
        );
        write_exec(
            &root.join("bin/pidof"),
            "#!/bin/sh\necho \"pidof $*\" >> /calls.log\n[ \"$1\" = program.elf ]\n",
        );
        std::fs::write(root.join("etc/init.d/rcS"), STOCK_RCS).unwrap();
        std::fs::write(root.join("proc/mounts"), "rootfs / rootfs rw 0 0\n").unwrap();
        std::fs::create_dir_all(root.join("proc/cpu")).unwrap();
        for stock in ["wifi_setup.sh", "check_update.sh"] {
            write_exec(&root.join("bin").join(stock), "#!/bin/sh\nexit 0\n");
        }
        let null = root.join("dev/null");
        assert!(sh(&format!("mknod -m 666 {} c 1 3", null.display()))
            .status
            .success());
        // A partitioned stick as the kernel shows it: the disk and its partition 1.
        for (node, minor) in [("sda", 0), ("sda1", 1)] {
            let p = root.join("dev").join(node);
            assert!(sh(&format!("mknod {} b 8 {minor}", p.display()))
                .status
                .success());
        }
        let login = root.join("login");
        write_exec(
            &login,
            &format!(
                "#!/bin/sh\nexec /usr/sbin/chroot {} /bin/env -i PATH=/bin HOME=/ /bin/sh\n",
                root.display()
            ),
        );
        // The network: a veth pair into the namespace.
        let (h, p) = (format!("afd{n}h"), format!("afd{n}d"));
        let setup = format!(
            "set -e; ip netns add {ns}; ip link add {h} type veth peer name {p}; \
             ip link set {p} netns {ns}; ip addr add 10.233.{n}.1/24 dev {h}; ip link set {h} up; \
             ip netns exec {ns} ip addr add {addr}/24 dev {p}; ip netns exec {ns} ip link set {p} up; \
             ip netns exec {ns} ip link set lo up",
            addr = d.addr
        );
        let out = sh(&setup);
        assert!(
            out.status.success(),
            "network namespace: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        d.telnetd = Some(
            Command::new("ip")
                .args(["netns", "exec", &ns])
                .arg(telnetd)
                .args(["telnetd", "-F", "-p", "23", "-b"])
                .arg(&d.addr)
                .arg("-l")
                .arg(&login)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        );
        d.ftpd = Some(
            Command::new("ip")
                .args(["netns", "exec", &ns])
                .arg(python)
                .args(["-m", "pyftpdlib", "-p", "21", "-w", "-i"])
                .arg(&d.addr)
                .arg("-d")
                .arg(root.join("data/video"))
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        );
        let deadline = Instant::now() + Duration::from_secs(10);
        for port in [23, 21] {
            while TcpStream::connect_timeout(
                &format!("{}:{port}", d.addr).parse().unwrap(),
                Duration::from_millis(300),
            )
            .is_err()
            {
                assert!(
                    Instant::now() < deadline,
                    "fake drone's port {port} never opened"
                );
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        d
    }

    fn file(&self, p: &str) -> String {
        std::fs::read_to_string(self.root.join(p.trim_start_matches('/'))).unwrap_or_default()
    }
}

fn install(args: &[&str]) -> (bool, String) {
    let out = Command::new(repo().join("chroot-image/install.sh"))
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn installer_against_a_fake_drone_in_a_network_namespace() {
    let is_root = sh("id -u").stdout == b"0\n";
    let busybox = String::from_utf8_lossy(&sh("command -v busybox").stdout)
        .trim()
        .to_string();
    // busybox-static's telnetd (scripts/setup.sh unpacks it into target/).
    let telnetd = repo().join("target/busybox-static/bin/busybox");
    let applets = Command::new(&telnetd)
        .arg("--list")
        .output()
        .map(|o| o.stdout)
        .unwrap_or_default();
    let has_telnetd = !busybox.is_empty()
        && String::from_utf8_lossy(&applets)
            .lines()
            .any(|l| l == "telnetd");
    let python = repo().join("target/pyclients/bin/python");
    let has_ftpd = Command::new(&python)
        .args(["-c", "import pyftpdlib"])
        .status()
        .is_ok_and(|s| s.success());
    let has_ip = sh("command -v ip").status.success();
    if !(is_root && has_telnetd && has_ftpd && has_ip) {
        return skip(&format!(
            "root {is_root}, busybox and target/busybox-static's telnetd {has_telnetd}, pyftpdlib {has_ftpd}, iproute2 {has_ip}"
        ));
    }
    let started = Instant::now();
    let drone = FakeDrone::start(&busybox, &telnetd, &python);
    let addr = drone.addr.clone();

    // Install.
    let (ok, out) = install(&[&addr]);
    assert!(ok, "install failed:\n{out}");
    assert!(out.contains("hook added"), "{out}");
    let hook = std::fs::read(drone.root.join("data/adis/hook.sh")).unwrap();
    assert_eq!(
        hook,
        std::fs::read(repo().join("chroot-image/drone/hook.sh")).unwrap()
    );
    let mode = std::fs::metadata(drone.root.join("data/adis/hook.sh"))
        .unwrap()
        .permissions()
        .mode();
    assert_eq!(mode & 0o777, 0o755);
    assert_eq!(drone.file("/data/adis/rcS.orig"), STOCK_RCS);
    let rcs = drone.file("/etc/init.d/rcS");
    assert!(rcs.starts_with(STOCK_RCS), "{rcs}");
    assert_eq!(rcs.matches("ADIS hook").count(), 1, "{rcs}");
    assert!(!drone.root.join("data/video/adis-hook.sh").exists());

    // Again: idempotent.
    let (ok, out) = install(&[&addr]);
    assert!(ok && out.contains("already runs the hook"), "{out}");
    assert_eq!(drone.file("/etc/init.d/rcS"), rcs);
    let (ok, out) = install(&["--status", &addr]);
    assert!(ok && out.contains("hook in /etc/init.d/rcS: yes"), "{out}");

    // Boot: rcS runs the hook, which mounts the stick and hands over to the stick's boot script
    // (the image's, put where the stick would be mounted).
    let boot = crate::image::image()
        .map(|img| crate::image::cat(&img, "/boot/adis-boot.sh"))
        .unwrap_or_default();
    assert!(
        String::from_utf8_lossy(&boot).contains("adis-fw"),
        "no boot script in the image (run chroot-image/build.sh)"
    );
    std::fs::create_dir_all(drone.root.join("data/video/usb/boot")).unwrap();
    write_exec(
        &drone.root.join("data/video/usb/boot/adis-boot.sh"),
        &String::from_utf8_lossy(&boot),
    );
    std::fs::write(drone.root.join("calls.log"), "").unwrap();
    let out = Command::new("chroot")
        .arg(&drone.root)
        .args(["/bin/env", "-i", "PATH=/bin", "/bin/sh", "/etc/init.d/rcS"])
        .output()
        .unwrap();
    let rcs_said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let deadline = Instant::now() + Duration::from_secs(10);
    while !drone.file("/calls.log").contains("chroot ") {
        assert!(
            Instant::now() < deadline,
            "boot did not reach adis-fw; rcS said:\n{rcs_said}\ncalls:\n{}\nhook log:\n{}\nboot log:\n{}",
            drone.file("/calls.log"),
            drone.file("/tmp/adis-hook.log"),
            drone.file("/tmp/adis-boot.log")
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let calls: Vec<String> = drone.file("/calls.log").lines().map(String::from).collect();
    let hook_log = drone.file("/tmp/adis-hook.log");
    assert!(
        hook_log.contains("adis hook: stick /dev/sda1 (partition 1)"),
        "hook log:\n{hook_log}"
    );
    let expected = |stick: &str| -> Vec<String> {
        std::iter::once(format!("mount -t ext2 {stick} /data/video/usb"))
            .chain(
                [
                    "mount -t proc proc /data/video/usb/proc",
                    "pidof adis-fw",
                    "pidof program.elf",
                    "killall udhcpd",
                    "ifconfig ath0 down",
                    "iwconfig ath0 mode managed essid adis-lab",
                    "ifconfig ath0 192.168.50.101 netmask 255.255.255.0 up",
                    "route add default gw 192.168.50.1",
                    "wmiconfig -i ath0 --setkeepalive 1",
                    "chroot /data/video/usb /bin/adis-fw --config /etc/adis/adis-fw.toml",
                ]
                .map(String::from),
            )
            .collect()
    };
    assert_eq!(calls, expected("/dev/sda1"));

    // Boot with a stick that has its filesystem on the whole device (no partition table): only
    // /dev/sda; the hook mounts it after a short wait for a partition.
    std::fs::remove_file(drone.root.join("dev/sda1")).unwrap();
    std::fs::write(drone.root.join("proc/mounts"), "rootfs / rootfs rw 0 0\n").unwrap();
    std::fs::write(drone.root.join("calls.log"), "").unwrap();
    let out = Command::new("chroot")
        .arg(&drone.root)
        .args(["/bin/env", "-i", "PATH=/bin", "/bin/sh", "/etc/init.d/rcS"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let deadline = Instant::now() + Duration::from_secs(15);
    while !drone.file("/calls.log").contains("chroot ") {
        assert!(
            Instant::now() < deadline,
            "boot from /dev/sda did not reach adis-fw; calls:\n{}\nhook log:\n{}",
            drone.file("/calls.log"),
            drone.file("/tmp/adis-hook.log")
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let calls: Vec<String> = drone.file("/calls.log").lines().map(String::from).collect();
    assert_eq!(calls, expected("/dev/sda"));
    let hook_log = drone.file("/tmp/adis-hook.log");
    assert!(
        hook_log.contains("adis hook: stick /dev/sda (filesystem on the whole device)"),
        "hook log:\n{hook_log}"
    );

    // Uninstall: rcS as it was, nothing of ADIS left.
    let (ok, out) = install(&["--uninstall", &addr]);
    assert!(ok, "uninstall failed:\n{out}");
    assert_eq!(drone.file("/etc/init.d/rcS"), STOCK_RCS);
    assert!(!drone.root.join("data/adis").exists());
    let (ok, out) = install(&["--status", &addr]);
    assert!(ok && out.contains("hook in /etc/init.d/rcS: no"), "{out}");
    let (ok, out) = install(&["--uninstall", &addr]);
    assert!(ok && out.contains("0 hook line(s) removed"), "{out}");

    // Errors: nothing on the telnet port; FTP down.
    let (ok, out) = install(&["--telnet-port", "2", "--timeout", "3", &addr]);
    assert!(
        !ok && out.contains("cannot reach the drone's telnet"),
        "{out}"
    );
    assert!(!out.contains("Traceback"), "{out}");
    let (ok, out) = install(&["--ftp-port", "2", "--timeout", "3", &addr]);
    assert!(!ok && out.contains("cannot upload"), "{out}");
    assert_eq!(
        drone.file("/etc/init.d/rcS"),
        STOCK_RCS,
        "a failed install left rcS changed"
    );
    let (ok, out) = install(&["--telnet-port", "70000", &addr]);
    assert!(!ok && out.contains("must be 1..65535"), "{out}");
    eprintln!("installer test: {:.1} s", started.elapsed().as_secs_f64());
}
