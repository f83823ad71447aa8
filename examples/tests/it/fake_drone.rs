//! A fake drone for the stick's boot script: BusyBox sh with recording stubs for the drone's
//! commands (tests of wpa.rs and image.rs).
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A fake drone's commands in dir/stubs, for the boot script under BusyBox sh: stubs that record
/// each call (`NAME ARGS` in $ADIS_CALLS) for mount, ifconfig, iwconfig, route, wmiconfig,
/// killall, pidof (program.elf runs, nothing else) and chroot (wpa_supplicant exits
/// $ADIS_TEST_WPA_RC; wpa_cli's `status` is COMPLETED from the $ADIS_TEST_ASSOC_AFTER-th call),
/// and BusyBox's own applets for the rest.
pub fn stubs(dir: &Path, busybox: &str) -> PathBuf {
    let stubs = dir.join("stubs");
    std::fs::create_dir_all(&stubs).unwrap();
    let stub = |name: &str, body: &str| {
        let p = stubs.join(name);
        std::fs::write(
            &p,
            format!("#!{busybox} sh\necho \"{name} $*\" >> \"$ADIS_CALLS\"\n{body}"),
        )
        .unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    };
    for s in [
        "mount",
        "ifconfig",
        "iwconfig",
        "route",
        "wmiconfig",
        "killall",
    ] {
        stub(s, "");
    }
    stub("pidof", "[ \"$1\" = program.elf ]\n");
    stub(
        "chroot",
        r#"case "$2" in
/bin/wpa_supplicant) exit ${ADIS_TEST_WPA_RC:-0} ;;
/bin/wpa_cli)
  n=$(cat "$ADIS_CALLS.n" 2>/dev/null || echo 0); n=$((n+1)); echo $n > "$ADIS_CALLS.n"
  if [ $n -ge $ADIS_TEST_ASSOC_AFTER ]; then echo wpa_state=COMPLETED; else echo wpa_state=SCANNING; fi ;;
esac
"#,
    );
    for applet in ["mkdir", "grep", "sleep", "cat", "[", "mv"] {
        let _ = std::os::unix::fs::symlink(busybox, stubs.join(applet));
    }
    stubs
}

/// `busybox sh SCRIPT` with only the stubs on its PATH and the variables every run sets: the
/// mount table (dir/mounts), the boot log (dir/boot.log), adis-fw's log (dir/fw.log) and the
/// stubs' record of calls (dir/calls). The caller adds the stick's.
pub fn boot(busybox: &str, script: &Path, dir: &Path, stubs: &Path) -> Command {
    let mut c = Command::new(busybox);
    c.arg("sh")
        .arg(script)
        .env_clear()
        .env("PATH", stubs)
        .env("ADIS_MOUNTS", dir.join("mounts"))
        .env("ADIS_LOG", dir.join("boot.log"))
        .env("ADIS_FW_LOG", dir.join("fw.log"))
        .env("ADIS_CALLS", dir.join("calls"));
    c
}
