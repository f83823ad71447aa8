//! `adis localize --check` refuses what the server refuses when it starts, naming the camera:
//! a real Kinect (`source = "kinect"` passed --check and failed at start), a device path that
//! is no device, `--record-frames` without a local camera; a `device` missing on this computer
//! is a warning of --check and an error of the run, both naming the camera.

use adis_common::rng::Rng;
use adis_vision::synthetic::{webcam_lens, Marker, Renderer, Rig};
use adis_vision::Camera;
use std::path::{Path, PathBuf};
use std::process::Command;

const KEY: &str = "5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e5e";

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-lcheck-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("lab.key"), format!("{KEY}\n")).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(d.join("lab.key"), std::fs::Permissions::from_mode(0o600)).unwrap();
    // A calibrated camera 3 m up and two frames of it.
    let rig = Rig::ceiling(webcam_lens(), [0.0, 0.0, 3.0], 0.0, 0.0, 0.0);
    let cam = Camera::new(rig.lens, rig.floor_homography(), None).unwrap();
    std::fs::write(d.join("cam.toml"), cam.to_toml()).unwrap();
    let frames = d.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    let r = Renderer::lab(rig);
    let mut rng = Rng::new(3);
    for k in 0..2 {
        let f = r
            .render(&[Marker::pink(0, 0.0, 0.0, 0.0, 0.1)], &mut rng)
            .unwrap();
        std::fs::write(frames.join(format!("f{k}.png")), f.to_png().unwrap()).unwrap();
    }
    d
}

/// A lab of a synthetic camera 1 and a camera 2 of `second` (its source lines).
fn lab(d: &Path, second: &str) -> String {
    let text = format!(
        r#"[server]
key_file = "lab.key"
[[colour]]
name = "pink"
[[camera]]
id = 1
source = "synthetic"
floor_point_m = [0.0, 0.0]
height_m = 3.0
[[camera]]
id = 2
{second}
[[marker]]
id = 4
colour = "pink"
truth = "127.0.93.1:5560"
[[drone]]
id = 1
fixes_to = "127.0.93.1:5570"
markers = [4]
"#
    );
    let p = d.join("lab.toml");
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_string()
}

fn adis(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_adis"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const FILES: &str = "source = \"files\"\ncamera = \"cam.toml\"\nfiles = \"frames\"";

#[test]
fn check_refuses_what_the_run_refuses_at_start_with_the_camera() {
    let d = dir("refuse");
    let (ok, err) = adis(&["localize", "--check", "--config", &lab(&d, FILES)]);
    assert!(ok, "the good lab: {err}");
    assert!(!err.contains("warning"), "{err}");

    // A real Kinect: the server does not read one (in any build); --check said OK.
    let kinect = "source = \"kinect\"\nfloor_point_m = [6.0, 0.0]\nheight_m = 3.0";
    let (ok, err) = adis(&["localize", "--check", "--config", &lab(&d, kinect)]);
    assert!(!ok, "kinect passed --check: {err}");
    assert!(
        err.contains("camera 2: source \"kinect\": real Kinects are not wired"),
        "{err}"
    );

    // A device path that is a regular file: no camera on any computer.
    let not_a_device = format!(
        "source = \"device\"\ncamera = \"cam.toml\"\ndevice = {:?}",
        d.join("cam.toml").to_str().unwrap()
    );
    let (ok, err) = adis(&["localize", "--check", "--config", &lab(&d, &not_a_device)]);
    assert!(!ok, "a regular file as a device passed --check: {err}");
    assert!(
        err.contains("camera 2 (source \"device\"): cannot open its source")
            && err.contains("not a character device"),
        "{err}"
    );

    // A recording folder without images, and one whose timestamps.txt does not match.
    std::fs::create_dir_all(d.join("empty")).unwrap();
    let (ok, err) = adis(&[
        "localize",
        "--check",
        "--config",
        &lab(&d, &FILES.replace("\"frames\"", "\"empty\"")),
    ]);
    assert!(
        !ok && err.contains("camera 2") && err.contains("no .png or .jpg images"),
        "{err}"
    );
    std::fs::write(d.join("frames/timestamps.txt"), "0.0\n").unwrap();
    let (ok, err) = adis(&["localize", "--check", "--config", &lab(&d, FILES)]);
    assert!(
        !ok && err.contains("camera 2") && err.contains("timestamps.txt"),
        "{err}"
    );
    std::fs::remove_file(d.join("frames/timestamps.txt")).unwrap();

    // --record-frames of a lab without a local camera: refused by --check as by the run.
    let synthetic = "source = \"synthetic\"\nfloor_point_m = [6.0, 0.0]\nheight_m = 3.0";
    let rec = d.join("rec");
    let (ok, err) = adis(&[
        "localize",
        "--check",
        "--config",
        &lab(&d, synthetic),
        "--record-frames",
        rec.to_str().unwrap(),
    ]);
    assert!(
        !ok && err.contains("--record-frames: the lab has no camera"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// A `device` that is not on this computer: --check warns (it may be plugged in later, or the
/// lab file checked on another computer) and passes; the run refuses it at start. Both name
/// the camera.
#[test]
fn a_missing_device_is_a_warning_of_check_and_an_error_of_the_run() {
    let d = dir("device");
    let device = "source = \"device\"\ncamera = \"cam.toml\"\ndevice = \"/dev/video-adis-none\"";
    let p = lab(&d, device);
    let (ok, err) = adis(&["localize", "--check", "--config", &p]);
    assert!(ok, "{err}");
    assert!(
        err.contains("warning: camera 2 (source \"device\"): /dev/video-adis-none does not exist on this computer"),
        "{err}"
    );
    let (ok, err) = adis(&["localize", "--config", &p, "--duration", "1", "--no-log"]);
    assert!(!ok, "the run opened a missing device: {err}");
    assert!(
        err.contains("camera 2") && err.contains("/dev/video-adis-none"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// `adis camera --check` checks its source the same way: a Kinect in a build without
/// libfreenect (the default) is refused by --check as by the run; a missing device is a warning.
#[test]
fn camera_node_check_checks_its_source() {
    let d = dir("node");
    let node = |source: &str| {
        let p = d.join("node.toml");
        std::fs::write(
            &p,
            format!("[node]\ncamera_id = 3\nkey_file = \"lab.key\"\nserver = \"127.0.93.1:5576\"\n[camera]\n{source}\ncamera = \"cam.toml\"\n[[colour]]\nname = \"pink\"\n"),
        )
        .unwrap();
        p.to_str().unwrap().to_string()
    };
    let (ok, err) = adis(&[
        "camera",
        "--check",
        "--config",
        &node("source = \"files\"\nfiles = \"frames\""),
    ]);
    assert!(ok, "{err}");
    let kinect = node("source = \"kinect\"");
    let (ok, err) = adis(&["camera", "--check", "--config", &kinect]);
    if cfg!(feature = "kinect") {
        assert!(ok, "{err}");
    } else {
        assert!(!ok, "a Kinect without libfreenect passed --check: {err}");
        assert!(
            err.contains("camera 3: cannot open its source: kinect 0"),
            "{err}"
        );
        assert!(err.contains("no Kinect support"), "{err}");
    }
    let (ok, err) = adis(&[
        "camera",
        "--check",
        "--config",
        &node("source = \"device\"\ndevice = \"/dev/video-adis-none\""),
    ]);
    assert!(ok, "{err}");
    assert!(
        err.contains("camera 3: warning: /dev/video-adis-none does not exist"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
