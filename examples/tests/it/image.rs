//! The USB image that `chroot-image/build.sh` makes (`chroot-image/out/adis-usb-1.img`, drone 1
//! of the example lab): a disk image with an MBR partition table whose partition 1 is the ext2
//! filesystem, read as a kernel would find it (sfdisk, partx, a loop device and blkid); the
//! filesystem's files, modes and device nodes (debugfs on partition 1, no mount, no root); the
//! binary's kind (static ARM EABI5); the boot script in a fake drone, given the image's real
//! layout; and build.sh's check of the lab file.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn require_external() -> bool {
    std::env::var("ADIS_REQUIRE_EXTERNAL").as_deref() == Ok("1")
}

fn have(tool: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {tool}")])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Partition 1 of the image, from `sfdisk --json`: first sector, sectors, type.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Partition {
    pub start: u64,
    pub size: u64,
    pub kind: String,
}

impl Partition {
    pub fn offset(&self) -> u64 {
        self.start * 512
    }
}

/// The value of `"key": value` in a piece of sfdisk's JSON (numbers and strings).
fn json_value<'a>(obj: &'a str, key: &str) -> Option<&'a str> {
    let rest = obj.split(&format!("\"{key}\":")).nth(1)?.trim_start();
    let end = rest.find([',', '}', '\n']).unwrap_or(rest.len());
    Some(rest[..end].trim().trim_matches('"'))
}

/// The partitions `sfdisk --json` finds in `img` (a file: no root, no kernel), with the table's
/// label ("dos"); None when sfdisk finds no partition table.
pub(crate) fn sfdisk(img: &Path) -> Option<(String, Vec<Partition>)> {
    let out = Command::new("sfdisk")
        .arg("--json")
        .arg(img)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    if !out.status.success() || !text.contains("\"partitiontable\"") {
        return None;
    }
    let label = json_value(&text, "label")?.to_string();
    let parts = text
        .split("\"partitions\":")
        .nth(1)
        .unwrap_or("")
        .split('{')
        .skip(1)
        .filter_map(|obj| {
            Some(Partition {
                start: json_value(obj, "start")?.parse().ok()?,
                size: json_value(obj, "size")?.parse().ok()?,
                kind: json_value(obj, "type")?.to_string(),
            })
        })
        .collect();
    Some((label, parts))
}

/// The image as the tests read it: the disk image file, and its partition 1.
pub(crate) struct Image {
    pub disk: PathBuf,
    pub part: Partition,
}

impl Image {
    /// What debugfs opens for partition 1: `IMG?offset=BYTES` (e2fsprogs' unix I/O option).
    pub fn fs(&self) -> String {
        format!("{}?offset={}", self.disk.display(), self.part.offset())
    }
}

/// The image, with its partition 1 found by sfdisk; None (the test skips, says so) without the
/// image or the tools, unless ADIS_REQUIRE_EXTERNAL=1. An image without a partition table fails.
pub(crate) fn image() -> Option<Image> {
    let img = repo().join("chroot-image/out/adis-usb-1.img");
    let tools = have("debugfs") && have("sfdisk");
    if !(img.is_file() && tools) {
        assert!(
            !require_external(),
            "no image {} (run chroot-image/build.sh) or no debugfs/sfdisk (e2fsprogs, fdisk)",
            img.display()
        );
        eprintln!("SKIPPED: chroot-image/out/adis-usb-1.img, debugfs or sfdisk missing");
        return None;
    }
    let (label, parts) = sfdisk(&img).unwrap_or_else(|| {
        panic!(
            "{}: sfdisk finds no partition table (a bare filesystem? the drone's kernel makes no /dev/sda1 of it)",
            img.display()
        )
    });
    assert_eq!(label, "dos", "{}: partition table", img.display());
    let part = parts
        .first()
        .cloned()
        .unwrap_or_else(|| panic!("{}: no partition", img.display()));
    Some(Image { disk: img, part })
}

/// `debugfs -R CMD` on partition 1.
fn debugfs(img: &Image, cmd: &str) -> String {
    let out = Command::new("debugfs")
        .args(["-R", cmd])
        .arg(img.fs())
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A file of the image's filesystem, as bytes (`debugfs -R 'cat PATH'`).
pub(crate) fn cat(img: &Image, path: &str) -> Vec<u8> {
    Command::new("debugfs")
        .args(["-R", &format!("cat {path}")])
        .arg(img.fs())
        .output()
        .unwrap()
        .stdout
}

/// (mode, size) of a path in the image, from `debugfs stat`.
fn stat(img: &Image, path: &str) -> (String, u64) {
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

/// The label of the ext2 filesystem starting at byte `offset` of `path` (magic 0xEF53 at 1080,
/// the volume name at 1144), or None when there is no ext2 superblock there.
fn ext2_label(path: &Path, offset: u64) -> Option<String> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = std::fs::File::open(path).ok()?;
    f.seek(SeekFrom::Start(offset + 1024)).ok()?;
    let mut sb = [0u8; 1024];
    f.read_exact(&mut sb).ok()?;
    if sb[56..58] != [0x53, 0xEF] {
        return None;
    }
    let name = &sb[120..136];
    let len = name.iter().position(|&b| b == 0).unwrap_or(16);
    Some(String::from_utf8_lossy(&name[..len]).into_owned())
}

/// Copies bytes `offset..offset + len` of `from` into a new file `to` (sparse: runs of zeros
/// are not written), as `dd skip= count=` would.
fn extract(from: &Path, offset: u64, len: u64, to: &Path) {
    use std::io::{Read, Seek, SeekFrom, Write};
    let mut src = std::fs::File::open(from).unwrap();
    let mut dst = std::fs::File::create(to).unwrap();
    dst.set_len(len).unwrap();
    src.seek(SeekFrom::Start(offset)).unwrap();
    let mut buf = vec![0u8; 1 << 16];
    let mut at = 0;
    while at < len {
        let n = buf.len().min(usize::try_from(len - at).unwrap());
        src.read_exact(&mut buf[..n]).unwrap();
        if buf[..n].iter().any(|&b| b != 0) {
            dst.seek(SeekFrom::Start(at)).unwrap();
            dst.write_all(&buf[..n]).unwrap();
        }
        at += n as u64;
    }
}

fn run(cmd: &mut Command) -> (bool, String) {
    let out = cmd.output().unwrap();
    (
        out.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

/// A loop device on the image, read-only with partition scanning; detached on drop, also when
/// the test fails.
struct Loop(String);

impl Loop {
    fn attach(img: &Path) -> Result<Loop, String> {
        let (ok, out) = run(Command::new("losetup")
            .args(["--read-only", "--partscan", "--find", "--show"])
            .arg(img));
        let dev = out.trim().to_string();
        if ok && dev.starts_with("/dev/") {
            Ok(Loop(dev))
        } else {
            Err(out.trim().to_string())
        }
    }

    fn p1(&self) -> PathBuf {
        PathBuf::from(format!("{}p1", self.0))
    }
}

impl Drop for Loop {
    fn drop(&mut self) {
        let _ = Command::new("partx").args(["-d", &self.0]).output();
        let (ok, out) = run(Command::new("losetup").args(["-d", &self.0]));
        if !ok {
            eprintln!("losetup -d {}: {out}", self.0);
        }
    }
}

/// The image as a kernel finds it on a stick: an MBR (55 AA at bytes 510-511) with one Linux
/// partition (type 83) from sector 2048 (1 MiB) holding ext2 labelled ADIS. Read by sfdisk and
/// partx from the file; then, where loop devices may be made (root), attached with
/// `losetup --partscan` and the filesystem found by blkid on the partition's own device
/// (`/dev/loopNp1`: the kernel's partition scan, or partx -a where the kernel's has no msdos
/// support); else `blkid -p -O OFFSET` on the file, and the output says so.
#[test]
fn image_is_a_disk_with_one_ext2_partition_as_a_kernel_sees_it() {
    let img = repo().join("chroot-image/out/adis-usb-1.img");
    let tools = ["sfdisk", "partx", "blkid"].iter().all(|t| have(t));
    if !(img.is_file() && tools) {
        assert!(
            !require_external(),
            "no {} (run chroot-image/build.sh) or no sfdisk/partx/blkid (fdisk, util-linux)",
            img.display()
        );
        eprintln!("SKIPPED: chroot-image/out/adis-usb-1.img, sfdisk, partx or blkid missing");
        return;
    }
    let bytes = std::fs::read(&img).unwrap();
    assert_eq!(
        bytes[510..512],
        [0x55, 0xAA],
        "no MBR signature at bytes 510-511"
    );
    // The MBR's own first entry: type 83 from LBA 2048; entries 2 to 4 empty.
    assert_eq!(bytes[446 + 4], 0x83, "partition 1's type");
    assert_eq!(
        u32::from_le_bytes(bytes[454..458].try_into().unwrap()),
        2048
    );
    assert!(
        bytes[462..510].iter().all(|&b| b == 0),
        "one partition only"
    );
    // sfdisk, from the file.
    let (label, parts) = sfdisk(&img).expect("sfdisk finds no partition table");
    assert_eq!(label, "dos");
    let want = Partition {
        start: 2048,
        size: 65536,
        kind: "83".into(),
    };
    assert_eq!(
        parts,
        std::slice::from_ref(&want),
        "sfdisk --json {}",
        img.display()
    );
    assert!(bytes.len() as u64 >= (want.start + want.size) * 512);
    // partx, from the file.
    let (ok, out) = run(Command::new("partx")
        .args(["--show", "--noheadings", "-o", "NR,START,SECTORS,TYPE"])
        .arg(&img));
    assert!(ok, "partx --show: {out}");
    assert_eq!(
        out.split_whitespace().collect::<Vec<_>>(),
        ["1", "2048", "65536", "0x83"],
        "partx --show"
    );
    // The filesystem at partition 1's offset, and none at the start of the disk.
    let (ok, out) = run(Command::new("blkid")
        .args(["-p", "-O", &want.offset().to_string(), "-o", "export"])
        .arg(&img));
    assert!(ok, "blkid -p -O {}: {out}", want.offset());
    assert!(
        out.contains("TYPE=ext2") && out.contains("LABEL=ADIS"),
        "blkid -p -O {}: {out}",
        want.offset()
    );
    let (_, out) = run(Command::new("blkid").args(["-p", "-o", "export"]).arg(&img));
    assert!(
        out.contains("PTTYPE=dos") && !out.contains("TYPE=ext2"),
        "blkid -p on the whole image: {out}"
    );
    assert_eq!(ext2_label(&img, 0), None);
    assert_eq!(ext2_label(&img, want.offset()).as_deref(), Some("ADIS"));
    // A loop device: what the kernel gives a partitioned disk.
    match Loop::attach(&img) {
        Err(why) => eprintln!(
            "losetup not permitted here ({why}): the partition checked with partx, sfdisk and blkid -p -O {} on the file only",
            want.offset()
        ),
        Ok(dev) => {
            let t0 = std::time::Instant::now();
            while !dev.p1().exists() && t0.elapsed() < std::time::Duration::from_secs(2) {
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            let how = if dev.p1().exists() {
                "the kernel's partition scan".to_string()
            } else {
                // This kernel reads no MBR (CONFIG_MSDOS_PARTITION unset, as in some VMs):
                // partx reads it and tells the kernel the partition (BLKPG).
                let (_, said) = run(Command::new("partx").args(["-a", &dev.0]));
                let t0 = std::time::Instant::now();
                while !dev.p1().exists() && t0.elapsed() < std::time::Duration::from_secs(2) {
                    std::thread::sleep(std::time::Duration::from_millis(50));
                }
                format!(
                    "partx -a (this kernel did not scan the MBR itself){}",
                    if said.trim().is_empty() {
                        String::new()
                    } else {
                        format!(": {}", said.trim())
                    }
                )
            };
            if !dev.p1().exists() {
                eprintln!(
                    "no {} after losetup --partscan and {how} (no devtmpfs?): the partition checked with partx, sfdisk and blkid -p -O {} on the file only",
                    dev.p1().display(),
                    want.offset()
                );
                return;
            }
            let (ok, out) = run(Command::new("blkid")
                .args(["-p", "-o", "export"])
                .arg(dev.p1()));
            assert!(ok, "blkid -p {}: {out}", dev.p1().display());
            for want in [
                "TYPE=ext2",
                "LABEL=ADIS",
                "PART_ENTRY_SCHEME=dos",
                "PART_ENTRY_TYPE=0x83",
                "PART_ENTRY_NUMBER=1",
                "PART_ENTRY_OFFSET=2048",
                "PART_ENTRY_SIZE=65536",
            ] {
                assert!(
                    out.lines().any(|l| l == want),
                    "blkid -p {}: no {want}: {out}",
                    dev.p1().display()
                );
            }
            eprintln!(
                "{} from {} ({how}): ext2, label ADIS",
                dev.p1().display(),
                dev.0
            );
        }
    }
}

#[test]
fn image_holds_the_chroot_with_the_right_modes() {
    let Some(img) = image() else { return };
    let (_, blk) = run(Command::new("blkid")
        .args(["-p", "-O", &img.part.offset().to_string(), "-o", "export"])
        .arg(&img.disk));
    assert!(blk.contains("TYPE=ext2"), "{blk}");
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
    let text = String::from_utf8(cat(&img, "/etc/adis/adis-fw.toml")).unwrap();
    assert!(
        text.contains("drone_id = 1") && text.contains("address = \"127.0.0.1\""),
        "{text}"
    );
    let dir = std::env::temp_dir().join(format!("adis-img-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("adis-fw.toml"), text).unwrap();
    let key = cat(&img, "/etc/adis/lab.key");
    assert_eq!(key.len(), 65, "64 hex digits and a newline");
    std::fs::write(dir.join("lab.key"), key).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_adis-fw"))
        .arg("--check-config")
        .arg(dir.join("adis-fw.toml"))
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// /tmp in the chroot is for everyone, sticky (1777), as on any Linux.
#[test]
fn image_tmp_is_world_writable_and_sticky() {
    let Some(img) = image() else { return };
    let s = debugfs(&img, "stat /tmp");
    assert!(s.contains("Type: directory"), "{s}");
    assert_eq!(stat(&img, "/tmp").0, "01777", "{s}");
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

/// The boot script in a fake drone: BusyBox sh with recording stubs for mount, ifconfig,
/// iwconfig, route, wmiconfig and chroot (no root, no network change), given the stick as the
/// drone's kernel shows it, made from the real image: the whole disk (`sda`: the image file,
/// its MBR first) and its partition 1 (`sda1`: the bytes at partition 1's offset per sfdisk).
/// With both, it must mount `sda1`; with only a whole-device filesystem (a stick written with
/// the filesystem alone: `sda` holds ext2 directly, no `sda1`), `sda`. The commands must come in
/// order with the lab file's settings, the device mounted must hold the ext2 "ADIS", and a
/// second run must not mount again.
#[test]
fn boot_hook_issues_the_expected_commands_in_order() {
    let Some(img) = image() else { return };
    let Ok(busybox) = which("busybox") else {
        assert!(
            !require_external(),
            "busybox missing (scripts/setup.sh installs it)"
        );
        eprintln!("SKIPPED: busybox missing");
        return;
    };
    let dir = std::env::temp_dir().join(format!("adis-boot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("adis-boot.sh"), cat(&img, "/boot/adis-boot.sh")).unwrap();
    // The fake drone: program.elf (the stock flight software) runs, adis-fw not yet.
    let stubs = crate::fake_drone::stubs(&dir, &busybox);
    // The stick's two device nodes, from the real image: the disk and its partition 1.
    let part1 = dir.join("sda1");
    extract(&img.disk, img.part.offset(), img.part.size * 512, &part1);
    assert_eq!(ext2_label(&part1, 0).as_deref(), Some("ADIS"));
    assert_eq!(
        ext2_label(&img.disk, 0),
        None,
        "the disk itself holds no filesystem at its start"
    );
    let run = |disk: &Path, part: &Path, mounts: &str| -> (Vec<String>, String) {
        std::fs::write(dir.join("mounts"), mounts).unwrap();
        let _ = std::fs::remove_file(dir.join("calls"));
        let _ = std::fs::remove_file(dir.join("boot.log"));
        let out = crate::fake_drone::boot(&busybox, &dir.join("adis-boot.sh"), &dir, &stubs)
            .env("ADIS_DISK", disk)
            .env("ADIS_PART", part)
            .env("ADIS_MNT", dir.join("mnt"))
            .output()
            .unwrap();
        let log = std::fs::read_to_string(dir.join("boot.log")).unwrap_or_default();
        assert!(
            out.status.success(),
            "{}{log}",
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
        (calls().lines().map(str::to_string).collect(), log)
    };
    let mnt = dir.join("mnt").display().to_string();
    let expected = |stick: &Path| {
        vec![
            format!("mount -t ext2 {} {mnt}", stick.display()),
            format!("mount -t proc proc {mnt}/proc"),
            "pidof adis-fw".to_string(),
            "pidof program.elf".to_string(),
            "killall udhcpd".to_string(),
            "ifconfig ath0 down".to_string(),
            "iwconfig ath0 mode managed essid adis-lab".to_string(),
            "ifconfig ath0 192.168.50.101 netmask 255.255.255.0 up".to_string(),
            "route add default gw 192.168.50.1".to_string(),
            "wmiconfig -i ath0 --setkeepalive 1".to_string(),
            format!("chroot {mnt} /bin/adis-fw --config /etc/adis/adis-fw.toml"),
        ]
    };
    // The stick as build.sh makes it: sda (the image) and sda1: partition 1 is mounted.
    let (calls, log) = run(&img.disk, &part1, "");
    assert_eq!(calls, expected(&part1));
    assert!(
        log.contains(&format!("adis: stick {} (partition 1)", part1.display())),
        "{log}"
    );
    assert!(log.contains("adis: adis-fw started"), "{log}");
    let mounted = Path::new(calls[0].split_whitespace().nth(3).unwrap());
    assert_eq!(ext2_label(mounted, 0).as_deref(), Some("ADIS"));
    // A stick with the filesystem on the whole device: sda holds ext2, there is no sda1.
    let whole = dir.join("sda");
    std::fs::rename(&part1, &whole).unwrap();
    let (calls, log) = run(&whole, &part1, "");
    assert_eq!(calls, expected(&whole));
    assert!(
        log.contains(&format!(
            "adis: stick {} (filesystem on the whole device)",
            whole.display()
        )),
        "{log}"
    );
    let mounted = Path::new(calls[0].split_whitespace().nth(3).unwrap());
    assert_eq!(ext2_label(mounted, 0).as_deref(), Some("ADIS"));
    // Already mounted (run by hand from the stick, or by the drone's hook): no second mount.
    let (calls, _) = run(
        &img.disk,
        &whole,
        &format!("/dev/sda1 {mnt} ext2 rw 0 0\nproc {mnt}/proc proc rw 0 0\n"),
    );
    assert_eq!(calls, expected(&whole)[2..].to_vec());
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

/// The example lab file with each `(from, to)` replaced (each `from` must be in it).
fn lab_text(edits: &[(&str, &str)]) -> String {
    let mut text = std::fs::read_to_string(repo().join("chroot-image/lab.example.toml")).unwrap();
    for (from, to) in edits {
        assert!(text.contains(from), "{from:?} not in the example lab");
        text = text.replacen(from, to, 1);
    }
    text
}

/// A directory with a lab key file `my-lab.key` (the example's key_file), mode 0600.
fn lab_dir(tag: &str) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::env::temp_dir().join(format!("adis-lab-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let key = dir.join("my-lab.key");
    std::fs::write(&key, format!("{}\n", "5e".repeat(32))).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    dir
}

fn build_sh(args: &[&std::ffi::OsStr]) -> (Option<i32>, String) {
    let out = Command::new("bash")
        .arg(repo().join("chroot-image/build.sh"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

/// A broken lab file: its name, the edits of the example that break it, what build.sh must say.
type Case<'a> = (&'a str, &'a [(&'a str, &'a str)], &'a [&'a str]);

/// build.sh checks the whole lab file first, before any build: a typo, a bad address, a
/// duplicate marker id, a missing key... each is refused with exit code 2 and a message naming
/// the file, the key and what is expected, within seconds (no cargo run). A valid one passes
/// `--check`, which names the per-drone image.
#[test]
fn build_sh_refuses_broken_lab_files_before_building() {
    if !have("python3") {
        assert!(!require_external(), "python3 missing");
        eprintln!("SKIPPED: python3 missing");
        return;
    }
    let dir = lab_dir("broken");
    let cases: &[Case] = &[
        (
            "typo",
            &[("address = ", "adress = ")],
            &[
                "[drone] adress: unknown key (did you mean address?); expected one of: id, address, marker_ids, marker_height_m, controller",
                "[drone] address: missing",
            ],
        ),
        (
            "bad-address",
            &[("192.168.50.101", "192.168.50.300")],
            &["[drone] address: expected a dotted IPv4 address like \"192.168.50.10\", got \"192.168.50.300\""],
        ),
        (
            "host-address",
            &[("192.168.50.101", "192.168.50.10")],
            &["[drone] address: is the host's address ([network] host = \"192.168.50.10\")"],
        ),
        (
            "duplicate-marker",
            &[("marker_ids = [1]", "marker_ids = [3, 7, 3]")],
            &["[drone] marker_ids: expected each id once, got 3 more than once"],
        ),
        (
            "marker-range",
            &[("marker_ids = [1]", "marker_ids = [1, 70000]")],
            &["[drone] marker_ids: expected integers 0..=65535, got 70000"],
        ),
        (
            "no-markers",
            &[("marker_ids = [1]", "marker_ids = []")],
            &["[drone] marker_ids: expected a list of 1 to 8 marker ids, got []"],
        ),
        (
            "id-zero",
            &[("id = 1 ", "id = 0 ")],
            &["[drone] id: expected an integer 1..=65534, got 0"],
        ),
        (
            "id-high",
            &[("id = 1 ", "id = 65535 ")],
            &["[drone] id: expected an integer 1..=65534, got 65535"],
        ),
        (
            "id-string",
            &[("id = 1 ", "id = \"1\" ")],
            &["[drone] id: expected an integer 1..=65534, got \"1\""],
        ),
        (
            "height",
            &[("marker_height_m = 0.05", "marker_height_m = 2.0")],
            &["[drone] marker_height_m: expected a number of metres 0 to 1, got 2.0"],
        ),
        (
            "height-nan",
            &[("marker_height_m = 0.05", "marker_height_m = nan")],
            &["[drone] marker_height_m: expected a number of metres 0 to 1, got nan"],
        ),
        (
            "controller",
            &[("controller = \"hover\"", "controller = 5")],
            &["[drone] controller: expected a string, got 5"],
        ),
        (
            "section-typo",
            &[("[network]", "[netwrok]")],
            &[
                "[netwrok]: unknown section (did you mean [network]?)",
                "[network]: missing section",
            ],
        ),
        (
            "ssid",
            &[("ssid = \"adis-lab\"", "ssid = \"\"")],
            &["[network] ssid: expected a non-empty string"],
        ),
        (
            "netmask",
            &[("255.255.255.0", "255.255.255")],
            &["[network] netmask: expected a dotted IPv4 address"],
        ),
        ("not-toml", &[("[drone]", "[drone")], &["not a valid TOML file"]),
        (
            "empty-key",
            &[("key_file = \"my-lab.key\"", "key_hex = \"\"")],
            &["[link]: no lab key: set key_file = \"FILE\"", "or give --new-key"],
        ),
        (
            "missing-key-file",
            &[("key_file = \"my-lab.key\"", "key_file = \"other.key\"")],
            &["[link] key_file: ",
                "other.key does not exist", "--new-key"],
        ),
        (
            "short-key",
            &[("key_file = \"my-lab.key\"", "key_hex = \"5e5e\"")],
            &["[link] key_hex: expected 64 hex digits, got 4 characters"],
        ),
        (
            "two-keys",
            &[("# key_hex = \"...\"", &format!("key_hex = \"{}\"", "ab".repeat(32)))],
            &["[link]: expected key_hex or key_file, not both"],
        ),
        (
            "key-typo",
            &[("key_file = ", "keyfile = ")],
            &["[link] keyfile: unknown key (did you mean key_file?)"],
        ),
    ];
    for (name, edits, want) in cases {
        let lab = dir.join(format!("{name}.toml"));
        std::fs::write(&lab, lab_text(edits)).unwrap();
        let t0 = std::time::Instant::now();
        let (code, out) = build_sh(&["--lab".as_ref(), lab.as_os_str()]);
        let took = t0.elapsed();
        assert_eq!(code, Some(2), "{name}: exit code; build.sh said:\n{out}");
        // Each message starts with the file's name and the key ("[drone] id: ...").
        for w in *want {
            let w = if w.starts_with('[') || w.starts_with("not a valid") {
                format!("{}: {w}", lab.display())
            } else {
                w.to_string()
            };
            assert!(out.contains(&w), "{name}: no {w:?} in:\n{out}");
        }
        assert!(
            !out.contains("Compiling") && !out.contains("adis-fw ") && took.as_secs() < 20,
            "{name}: build.sh built something before refusing the lab file ({took:?}):\n{out}"
        );
    }
    // A valid lab file passes, and names its per-drone image.
    let lab = dir.join("ok.toml");
    std::fs::write(&lab, lab_text(&[("id = 1 ", "id = 7 ")])).unwrap();
    let (code, out) = build_sh(&["--check".as_ref(), "--lab".as_ref(), lab.as_os_str()]);
    assert_eq!(code, Some(0), "{out}");
    assert!(
        out.contains("is valid (drone 7; image chroot-image/out/adis-usb-7.img)")
            && out.contains("lab key from"),
        "{out}"
    );
    let (code, out) = build_sh(&[
        "--check".as_ref(),
        "--soft-float".as_ref(),
        "--out".as_ref(),
        dir.join("x.img").as_os_str(),
        "--lab".as_ref(),
        lab.as_os_str(),
    ]);
    assert_eq!(code, Some(0), "{out}");
    assert!(
        out.contains(&format!("image {})", dir.join("x.img").display())),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// mkroot.py's lab key: from key_file (relative to the lab file) or key_hex into the chroot's
/// /etc/adis/lab.key (0600), the first 8 digits printed; none is refused unless --new-key, which
/// writes a new random key beside the lab file (LAB.key, 0600, 64 hex digits and a newline) and
/// never over an existing one.
#[test]
fn lab_key_from_key_file_key_hex_or_new_key_never_a_silent_one() {
    use std::os::unix::fs::PermissionsExt;
    if !have("python3") {
        assert!(!require_external(), "python3 missing");
        eprintln!("SKIPPED: python3 missing");
        return;
    }
    let dir = lab_dir("key");
    let mkroot = |args: &[&std::ffi::OsStr]| -> (Option<i32>, String) {
        let out = Command::new("python3")
            .arg(repo().join("chroot-image/mkroot.py"))
            .args(args)
            .output()
            .unwrap();
        (
            out.status.code(),
            format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ),
        )
    };
    let root_key = |root: &Path| std::fs::read_to_string(root.join("etc/adis/lab.key")).unwrap();
    let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o7777;
    // key_file.
    let lab = dir.join("site.toml");
    std::fs::write(&lab, lab_text(&[])).unwrap();
    let root = dir.join("root1");
    let (code, out) = mkroot(&[lab.as_os_str(), root.as_os_str()]);
    assert_eq!(code, Some(0), "{out}");
    assert_eq!(root_key(&root), format!("{}\n", "5e".repeat(32)));
    assert_eq!(mode(&root.join("etc/adis/lab.key")), 0o600);
    assert_eq!(mode(&root.join("tmp")), 0o1777);
    assert!(out.contains("(starts 5e5e5e5e)"), "{out}");
    assert!(
        !out.contains(&"5e".repeat(5)),
        "more than 8 digits shown: {out}"
    );
    // key_hex.
    let hex = "0123456789abcdef".repeat(4);
    std::fs::write(
        &lab,
        lab_text(&[("key_file = \"my-lab.key\"", &format!("key_hex = \"{hex}\""))]),
    )
    .unwrap();
    let root = dir.join("root2");
    let (code, out) = mkroot(&[lab.as_os_str(), root.as_os_str()]);
    assert_eq!(code, Some(0), "{out}");
    assert_eq!(root_key(&root), format!("{hex}\n"));
    assert!(
        out.contains("lab key from [link] key_hex") && out.contains("(starts 01234567)"),
        "{out}"
    );
    // No key: refused, nothing written.
    std::fs::write(
        &lab,
        lab_text(&[("key_file = \"my-lab.key\"", "key_hex = \"\"")]),
    )
    .unwrap();
    let root = dir.join("root3");
    let (code, out) = mkroot(&[lab.as_os_str(), root.as_os_str()]);
    assert_eq!(code, Some(2), "{out}");
    assert!(out.contains("no lab key"), "{out}");
    assert!(!root.exists() && !dir.join("site.key").exists());
    // --new-key: site.key beside site.toml, used, and shown by its first 8 digits only.
    let (code, out) = mkroot(&["--new-key".as_ref(), lab.as_os_str(), root.as_os_str()]);
    assert_eq!(code, Some(0), "{out}");
    let key = std::fs::read_to_string(dir.join("site.key")).unwrap();
    assert_eq!(key.len(), 65, "{key:?}");
    assert!(key.ends_with('\n') && key[..64].bytes().all(|b| b.is_ascii_hexdigit()));
    assert_ne!(key, format!("{}\n", "5e".repeat(32)));
    assert_eq!(mode(&dir.join("site.key")), 0o600);
    assert_eq!(root_key(&root), key);
    assert!(out.contains(&format!("(starts {})", &key[..8])), "{out}");
    assert!(!out.contains(&key[..16]), "the key printed: {out}");
    assert!(out.contains("set key_file = \"site.key\""), "{out}");
    // Never over an existing key; and not used silently either.
    let (code, out) = mkroot(&[
        "--new-key".as_ref(),
        lab.as_os_str(),
        dir.join("root4").as_os_str(),
    ]);
    assert_eq!(code, Some(2), "{out}");
    assert!(out.contains("refusing to overwrite"), "{out}");
    assert_eq!(std::fs::read_to_string(dir.join("site.key")).unwrap(), key);
    let (code, out) = mkroot(&[lab.as_os_str(), dir.join("root5").as_os_str()]);
    assert_eq!(code, Some(2), "{out}");
    assert!(out.contains("site.key exists"), "{out}");
    // --new-key with a key_file that does not exist yet: the new key goes there.
    std::fs::write(
        &lab,
        lab_text(&[("key_file = \"my-lab.key\"", "key_file = \"keys/new.key\"")]),
    )
    .unwrap();
    std::fs::create_dir_all(dir.join("keys")).unwrap();
    let root = dir.join("root6");
    let (code, out) = mkroot(&["--new-key".as_ref(), lab.as_os_str(), root.as_os_str()]);
    assert_eq!(code, Some(0), "{out}");
    assert_eq!(
        root_key(&root),
        std::fs::read_to_string(dir.join("keys/new.key")).unwrap()
    );
    // --new-key for a lab that has its key: refused.
    std::fs::write(&lab, lab_text(&[])).unwrap();
    let (code, out) = mkroot(&[
        "--new-key".as_ref(),
        lab.as_os_str(),
        dir.join("root7").as_os_str(),
    ]);
    assert_eq!(code, Some(2), "{out}");
    assert!(
        out.contains("my-lab.key exists; refusing to overwrite"),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
