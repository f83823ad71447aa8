//! The tracking evaluation (paper section 7.4 in simulation: three cameras, one wide and one
//! thin overlap, a car with three markers driving two laps across both): ADIS's method keeps
//! every marker's id with no track lost; the paper's handling of the same run (zones as
//! computed, no height correction before matching) does not. Unsynchronized cameras (30, 25
//! and 20 fps, random phases, 2-5 ms delivery; five markers up to 2 m/s crossing, stopping
//! and passing within 15 cm in both overlaps): the server's asynchronous fusion keeps every
//! id and the in-step accuracy; the old cycle policy does not. The MOT scoring is checked
//! against py-motmetrics on the runs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use adis_tests::common;

use adis_localize::eval_async::{self, AsyncScenario};
use adis_localize::eval_tracking::{
    run, FrameRecord, TrackingReport, TrackingScenario, MOT_THRESHOLD_M,
};

#[test]
fn car_across_thin_and_wide_overlaps_keeps_its_ids() {
    for seed in 1..=3 {
        let sc = TrackingScenario {
            seed,
            ..TrackingScenario::default()
        };
        let r = run(&sc);
        let m = &r.mot;
        eprintln!(
            "seed {seed}: {m:?}, births {}, merged {}",
            r.births, r.merged_detections
        );
        assert_eq!((r.zones.len(), r.true_zones.len()), (2, 2));
        assert!(
            r.true_zones[0].3 > 1.0,
            "a wide overlap: {:?}",
            r.true_zones
        );
        assert!(
            r.true_zones[1].3 < 0.4,
            "a thin overlap: {:?}",
            r.true_zones
        );
        // The system believes the thin one thinner still (calibrated footprints err inwards).
        assert!(r.zones[1].3 < r.true_zones[1].3 - 0.15, "{:?}", r.zones);
        assert!(
            r.merged_detections > 300,
            "the car crossed the overlaps: {}",
            r.merged_detections
        );
        assert_eq!(m.num_switches, 0, "seed {seed}");
        assert_eq!(m.num_lost, 0, "seed {seed}");
        assert_eq!(
            r.births, 3,
            "one id per marker for the whole run (seed {seed})"
        );
        assert!(m.mota >= 0.995 && m.motp_m < 0.02, "{m:?}");
        // The paper's handling of the same frames loses identities.
        let p = run(&sc.paper_method());
        eprintln!(
            "seed {seed}, paper's method: {:?}, births {}",
            p.mot, p.births
        );
        assert!(p.mot.num_switches >= 5 && p.births > 10, "{:?}", p.mot);
    }
}

#[test]
fn unsynchronized_cameras_keep_ids_and_the_in_step_accuracy_the_old_cycle_policy_does_not() {
    for seed in 1..=3 {
        let sc = AsyncScenario {
            seed,
            ..AsyncScenario::default()
        };
        let ours = eval_async::run(&sc);
        let in_step = eval_async::run(&sc.in_step());
        let old = eval_async::run(&sc.old_policy());
        for (name, r) in [("async", &ours), ("in step", &in_step), ("old cycle", &old)] {
            eprintln!(
                "seed {seed} {name}: {:?}, {} ids, {} births, outputs {:.1} Hz, 1 m/s error {:?}, all {:?}, second views {}, frames {:?} dropped {:?}",
                r.mot, r.ids, r.births, r.output_rate_hz, r.error_1m_s, r.error_all, r.second_views, r.frames, r.frames_dropped
            );
        }
        // The cameras ran at their own rates.
        assert_eq!(ours.frames, [600, 500, 400], "seed {seed}");
        assert_eq!(ours.frames_dropped, [0, 0, 0], "seed {seed}");
        // Every id kept, MOTA 0.98 at least, the output at the lab's rate.
        for r in [&ours, &in_step] {
            assert_eq!(r.mot.num_switches, 0, "seed {seed}: {:?}", r.mot);
            assert!(r.mot.mota >= 0.98, "seed {seed}: {:?}", r.mot);
            assert_eq!(r.ids, 5, "seed {seed}");
            assert!(r.output_rate_hz > 29.5, "seed {seed}: {}", r.output_rate_hz);
        }
        // The marker at 1 m/s: within 5 mm of the in-step figure.
        let (a, s) = (ours.error_1m_s, in_step.error_1m_s);
        assert!(a.fixes > 400 && s.fixes > 400, "{a:?} {s:?}");
        assert!(
            (a.rms_mm - s.rms_mm).abs() <= 5.0,
            "seed {seed}: {a:?} vs {s:?}"
        );
        assert!(
            (a.p95_mm - s.p95_mm).abs() <= 5.0,
            "seed {seed}: {a:?} vs {s:?}"
        );
        // The old cycle policy on the same frames: views up to a frame apart fused as one
        // instant and stamped with the cycle's run time, at the slowest cameras' pace.
        let o = old.error_1m_s;
        assert!(o.p95_mm > s.p95_mm + 5.0, "seed {seed}: {o:?} vs {s:?}");
        assert!(
            old.output_rate_hz < 27.0,
            "seed {seed}: {}",
            old.output_rate_hz
        );

        // A machine that stalls 150 ms every 2 s: the frames of a stall come together. The
        // asynchronous fusion handles them by capture time: the same fixes as without the
        // stalls. The old cycle policy works them off as cycles a fraction of a millisecond
        // apart, stamped with their run time: tracks break and are born again.
        let stalled = eval_async::run(&sc.stalling());
        let old_stalled = eval_async::run(&sc.stalling().old_policy());
        for (name, r) in [
            ("async, stalls", &stalled),
            ("old cycle, stalls", &old_stalled),
        ] {
            eprintln!(
                "seed {seed} {name}: {:?}, {} ids, {} births, 1 m/s error {:?}",
                r.mot, r.ids, r.births, r.error_1m_s
            );
        }
        assert_eq!(stalled.mot, ours.mot, "seed {seed}");
        assert_eq!(stalled.error_1m_s, ours.error_1m_s, "seed {seed}");
        assert!(
            old_stalled.mot.mota < 0.98,
            "seed {seed}: {:?}",
            old_stalled.mot
        );
        assert!(
            old_stalled.births > 20,
            "seed {seed}: {}",
            old_stalled.births
        );
    }
}

fn motmetrics(r: &TrackingReport) -> serde_json::Value {
    motmetrics_frames(&r.frames, r.mot.num_switches)
}

fn motmetrics_frames(frames: &[FrameRecord], tag: u64) -> serde_json::Value {
    let py = common::repo_root().join("target/pyclients/bin/python");
    let dir = std::env::temp_dir().join(format!("adis-mot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("frames-{tag}.json"));
    let frames = serde_json::json!({ "threshold_m": MOT_THRESHOLD_M, "frames": frames });
    std::fs::write(&path, frames.to_string()).unwrap();
    let out = std::process::Command::new(py)
        .arg(common::repo_root().join("tests/clients/motmetrics_check.py"))
        .arg(&path)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&path);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn mot_scoring_agrees_with_py_motmetrics() {
    let py = common::repo_root().join("target/pyclients/bin/python");
    let have = std::process::Command::new(&py)
        .args(["-c", "import motmetrics"])
        .status()
        .is_ok_and(|s| s.success());
    if !common::require_external(
        have,
        "py-motmetrics (scripts/setup.sh installs it in target/pyclients)",
    ) {
        return;
    }
    let sc = TrackingScenario::default();
    for r in [run(&sc), run(&sc.paper_method())] {
        let theirs = motmetrics(&r);
        let m = &r.mot;
        eprintln!("ours {m:?}\npy-motmetrics {theirs}");
        for (name, ours) in [
            ("num_switches", m.num_switches as f64),
            ("num_misses", m.num_misses as f64),
            ("num_false_positives", m.num_false_positives as f64),
            ("num_objects", m.num_objects as f64),
        ] {
            assert_eq!(theirs[name].as_f64().unwrap(), ours, "{name}");
        }
        assert!((theirs["mota"].as_f64().unwrap() - m.mota).abs() < 1e-9);
        assert!((theirs["motp_m"].as_f64().unwrap() - m.motp_m).abs() < 1e-9);
    }
    // The unsynchronized cameras' runs: the server's asynchronous fusion and the old cycle
    // policy, scored at their outputs.
    let sc = AsyncScenario::default();
    for (tag, r) in [
        (1001, eval_async::run(&sc)),
        (1002, eval_async::run(&sc.old_policy())),
    ] {
        let theirs = motmetrics_frames(&r.frames_scored, tag);
        let m = &r.mot;
        eprintln!("{:?} ours {m:?}\npy-motmetrics {theirs}", r.policy);
        for (name, ours) in [
            ("num_switches", m.num_switches as f64),
            ("num_misses", m.num_misses as f64),
            ("num_false_positives", m.num_false_positives as f64),
            ("num_objects", m.num_objects as f64),
        ] {
            assert_eq!(theirs[name].as_f64().unwrap(), ours, "{name}");
        }
        assert!((theirs["mota"].as_f64().unwrap() - m.mota).abs() < 1e-9);
        assert!((theirs["motp_m"].as_f64().unwrap() - m.motp_m).abs() < 1e-9);
    }
}
