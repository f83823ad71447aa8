//! The lab file's recorded cameras: `[replay]`, a camera's `rate_hz`, `loop`, and the
//! `timestamps.txt` of a `files` camera checked when the lab is read.
use adis_localize::config::{self, CameraSource, ConfigError};
use adis_vision::live::SourceSpec;
use adis_vision::stamp::ReplayPacing;
use std::path::{Path, PathBuf};

fn lab_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-lab-replay-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("frames")).unwrap();
    std::fs::write(d.join("lab.key"), "ab".repeat(32)).unwrap();
    let cam = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../labs/sim-cam1.toml");
    std::fs::copy(cam, d.join("cam.toml")).unwrap();
    // The lab file only lists the images: their contents are read when the camera opens.
    for k in 0..3 {
        std::fs::write(d.join("frames").join(format!("f{k}.png")), b"").unwrap();
    }
    d
}

fn lab(d: &Path, replay: &str, camera_extra: &str) -> Result<config::Lab, ConfigError> {
    let text = format!(
        "[server]\nkey_file = \"lab.key\"\nrate_hz = 30\n{replay}\n[[colour]]\nname = \"pink\"\n[[camera]]\nid = 1\nsource = \"files\"\ncamera = \"cam.toml\"\nfiles = \"frames\"\n{camera_extra}\n[[marker]]\nid = 1\ncolour = \"pink\"\n"
    );
    config::parse(&text, &d.join("lab.toml"))
}

fn files_spec(l: &config::Lab) -> (f64, bool, Option<PathBuf>) {
    match &l.cameras[0].source {
        CameraSource::Local(c) => match &c.source {
            SourceSpec::Files {
                rate_hz,
                looped,
                timestamps,
                ..
            } => (*rate_hz, *looped, timestamps.clone()),
            other => panic!("{other:?}"),
        },
        other => panic!("{other:?}"),
    }
}

fn invalid(r: Result<config::Lab, ConfigError>) -> String {
    match r {
        Err(e @ ConfigError::Invalid { .. }) => e.to_string(),
        Err(e) => panic!("not an Invalid error: {e}"),
        Ok(_) => panic!("accepted"),
    }
}

#[test]
fn replay_pacing_and_camera_rates_come_from_the_lab_file() {
    let d = lab_dir("pacing");
    let l = lab(&d, "", "").unwrap();
    assert_eq!(l.replay, ReplayPacing::Speed(1.0));
    // No rate of its own: the server's; no loop unless asked.
    assert_eq!(files_spec(&l), (30.0, false, None));
    assert_eq!(l.cameras[0].rate_hz, None);
    let l = lab(&d, "[replay]\nspeed = 2.5", "rate_hz = 25\nloop = true").unwrap();
    assert_eq!(l.replay, ReplayPacing::Speed(2.5));
    assert_eq!(files_spec(&l), (25.0, true, None));
    assert_eq!(l.cameras[0].rate_hz, Some(25.0));
    let l = lab(&d, "[replay]\nas_fast_as_possible = true", "").unwrap();
    assert_eq!(l.replay, ReplayPacing::AsFastAsPossible);
    for (replay, extra, want) in [
        ("[replay]\nspeed = 0", "", "[replay] speed must be above 0"),
        (
            "[replay]\nspeed = nan",
            "",
            "[replay] speed must be a finite number",
        ),
        (
            "[replay]\nspeed = 1e-300",
            "",
            "[replay] speed must be at least 0.001",
        ),
        (
            "[replay]\nspeed = 2\nas_fast_as_possible = true",
            "",
            "not both",
        ),
        ("", "rate_hz = -1", "camera 1: rate_hz must not be negative"),
        (
            "",
            "rate_hz = 1000",
            "camera 1: rate_hz must be at most 240 Hz",
        ),
        ("", "rate_hz = 1e-300", "camera 1: rate_hz must be at least"),
    ] {
        let e = invalid(lab(&d, replay, extra));
        assert!(e.contains(want), "{replay:?} {extra:?}: {e}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_files_cameras_timestamps_are_checked_when_the_lab_is_read() {
    let d = lab_dir("timestamps");
    let ts = d.join("frames").join("timestamps.txt");
    std::fs::write(&ts, "0\n0.04\n0.07\n").unwrap();
    let l = lab(&d, "", "").unwrap();
    assert_eq!(files_spec(&l).2, Some(ts.clone()));
    for (text, want) in [
        ("0\n0.04\n", "2 capture times for 3 images"),
        (
            "0\n0.05\n0.04\n",
            "line 3: 0.04 s is earlier than the line before",
        ),
        (
            "0\nsoon\n0.07\n",
            "line 2: \"soon\" is not a time in seconds",
        ),
    ] {
        std::fs::write(&ts, text).unwrap();
        let e = invalid(lab(&d, "", ""));
        assert!(
            e.contains("camera 1: files:") && e.contains(want),
            "{text:?}: {e}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}
