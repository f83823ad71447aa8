//! Capture times and in-step replay: the `timestamps.txt` parser (properties), `files`
//! cameras of different rates on one shared replay clock through their capture threads, and
//! recording frames then replaying the folder (same capture times, same frames).
use adis_common::rng::Rng;
use adis_vision::live::{
    open_source, replay_turns, spawn_capture_with, CaptureEvent, CaptureOptions, LiveCamera,
    MarkerColour, SourceSpec,
};
use adis_vision::queue::{capture_queue, TryRecv};
use adis_vision::record::FrameRecorder;
use adis_vision::stamp::{
    format_timestamp, parse_timestamps, CaptureStamp, ReplayPacing, TimestampsError,
    TIMESTAMPS_FILE,
};
use adis_vision::synthetic::{webcam_lens, Marker, Renderer, Rig};
use adis_vision::{Camera, Frame, SourceError};
use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("adis-replay-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

proptest! {
    /// Non-decreasing times written with `format_timestamp` read back exactly, with comments
    /// and blank lines anywhere.
    #[test]
    fn timestamps_round_trip(mut ns in prop::collection::vec(0u64..10_000_000_000_000, 0..60), comment in any::<bool>()) {
        ns.sort_unstable();
        let times: Vec<Duration> = ns.iter().map(|&n| Duration::from_nanos(n)).collect();
        let mut text = String::new();
        for (k, t) in times.iter().enumerate() {
            if comment && k % 7 == 0 {
                text.push_str("# a comment\n\n");
            }
            text.push_str(&format_timestamp(*t));
            text.push('\n');
        }
        prop_assert_eq!(parse_timestamps(&text, times.len()), Ok(times.clone()));
        // One image more or less is a count mismatch, never a panic.
        let more = matches!(
            parse_timestamps(&text, times.len() + 1),
            Err(TimestampsError::CountMismatch { .. })
        );
        prop_assert!(more);
    }

    /// No text panics the parser; what it accepts is non-decreasing and as long as asked.
    #[test]
    fn any_text_is_parsed_or_refused(text in "[0-9eE.+\\-#a-z \\n]{0,200}", n in 0usize..20) {
        if let Ok(t) = parse_timestamps(&text, n) {
            prop_assert_eq!(t.len(), n);
            prop_assert!(t.windows(2).all(|w| w[0] <= w[1]));
        }
    }

    /// A time earlier than the one before it is refused with its line number.
    #[test]
    fn backwards_times_are_refused(a in 1u32..100_000, b in 0u32..100_000) {
        prop_assume!(b < a);
        let text = format!("0\n{}\n{}\n", f64::from(a) / 1000.0, f64::from(b) / 1000.0);
        let refused = matches!(parse_timestamps(&text, 3), Err(TimestampsError::Backwards { line: 3, .. }));
        prop_assert!(refused);
    }
}

fn rig() -> Rig {
    Rig::ceiling(webcam_lens(), [0.0, 0.0, 3.0], 0.0, 0.0, 0.0)
}

fn pink() -> Vec<MarkerColour> {
    vec![MarkerColour {
        name: "pink".into(),
        hue_deg: None,
    }]
}

/// `n` rendered frames of a marker moving along x into `d` (f000.png, ...); returns them.
fn frames(d: &Path, n: usize, seed: u64) -> Vec<Frame> {
    std::fs::create_dir_all(d).unwrap();
    let r = Renderer::lab(rig());
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|k| {
            let m = Marker::pink(0, -0.5 + 0.1 * k as f64, 0.2, 0.0, 0.1);
            let f = r.render(&[m], &mut rng).unwrap();
            std::fs::write(d.join(format!("f{k:03}.png")), f.to_png().unwrap()).unwrap();
            f
        })
        .collect()
}

fn files_camera(d: &Path, rate_hz: f64) -> LiveCamera {
    let paths = adis_vision::frame::image_paths(d).unwrap();
    let ts = d.join(TIMESTAMPS_FILE);
    LiveCamera {
        calibration: Camera::new(rig().lens, rig().floor_homography(), None).unwrap(),
        source: SourceSpec::Files {
            paths,
            looped: false,
            rate_hz,
            timestamps: ts.is_file().then_some(ts),
        },
        colours: pink(),
    }
}

fn write_times(d: &Path, secs: &[f64]) {
    let text: String = secs.iter().map(|s| format!("{s}\n")).collect();
    std::fs::write(d.join(TIMESTAMPS_FILE), text).unwrap();
}

/// Runs the cameras on one replay clock into one bounded queue and returns (camera, stamp,
/// frame index) in the order the consumer received them.
fn replay(cams: Vec<LiveCamera>, pacing: ReplayPacing) -> Vec<(usize, CaptureStamp, u64)> {
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = capture_queue(2, || {});
    let refs: Vec<&LiveCamera> = cams.iter().collect();
    let (_clock, turns) = replay_turns(&refs, pacing);
    for (k, (cam, turn)) in cams.iter().zip(turns).enumerate() {
        let tx = tx.clone();
        spawn_capture_with(
            k,
            cam.clone(),
            CaptureOptions {
                keep_frames: false,
                replay: turn,
            },
            stop.clone(),
            move |ev| tx.send_wait(ev),
        )
        .unwrap();
    }
    drop(tx);
    let mut got = Vec::new();
    let mut ended = 0;
    loop {
        match rx.recv_timeout(Duration::from_secs(30)) {
            TryRecv::Event(CaptureEvent::Frame(f)) => got.push((f.camera, f.stamp, f.frame_index)),
            TryRecv::Event(CaptureEvent::Ended { .. }) => ended += 1,
            TryRecv::Event(CaptureEvent::Failed { error, .. }) => panic!("{error}"),
            TryRecv::Empty => panic!("no event in 30 s"),
            TryRecv::Closed => break,
        }
    }
    assert_eq!(ended, cams.len());
    assert!(rx.dropped().iter().all(|&d| d == 0), "{:?}", rx.dropped());
    got
}

#[test]
fn files_cameras_of_different_rates_are_delivered_in_capture_time_order() {
    let d = dir("order");
    // Camera 0: 30 Hz from its timestamps.txt; camera 1: 20 Hz by its period (no file);
    // camera 2: irregular times (a real camera's jitter).
    let (a, b, c) = (d.join("a"), d.join("b"), d.join("c"));
    frames(&a, 9, 1);
    frames(&b, 6, 2);
    frames(&c, 7, 3);
    write_times(&a, &(0..9).map(|k| f64::from(k) / 30.0).collect::<Vec<_>>());
    write_times(&c, &[0.004, 0.03, 0.071, 0.1, 0.166, 0.2, 0.239]);
    let cams = vec![
        files_camera(&a, 30.0),
        files_camera(&b, 20.0),
        files_camera(&c, 30.0),
    ];
    for pacing in [ReplayPacing::AsFastAsPossible, ReplayPacing::Speed(4.0)] {
        let got = replay(cams.clone(), pacing);
        assert_eq!(got.len(), 22, "{pacing:?}");
        let t = |s: &CaptureStamp| match s {
            CaptureStamp::Recording(t) => *t,
            other => panic!("{other:?} is not a recording stamp"),
        };
        for w in got.windows(2) {
            assert!(
                (t(&w[0].1), w[0].0) <= (t(&w[1].1), w[1].0),
                "{pacing:?}: {:?} delivered before {:?}",
                w[0],
                w[1]
            );
        }
        // Camera 1 has no timestamps.txt: frame index x 50 ms.
        let b_times: Vec<Duration> = got.iter().filter(|g| g.0 == 1).map(|g| t(&g.1)).collect();
        assert_eq!(
            b_times,
            (0..6)
                .map(|k| Duration::from_millis(50 * k))
                .collect::<Vec<_>>()
        );
        let c_idx: Vec<u64> = got.iter().filter(|g| g.0 == 2).map(|g| g.2).collect();
        assert_eq!(c_idx, (0..7).collect::<Vec<_>>());
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_bad_timestamps_file_refuses_to_open_with_its_reason() {
    let d = dir("bad");
    let a = d.join("a");
    frames(&a, 3, 1);
    for (text, want) in [
        ("0\n0.1\n", "2 capture times for 3 images"),
        ("0\n0.2\n0.1\n", "earlier than the line before"),
        ("0\nzero\n0.2\n", "is not a time in seconds"),
        ("0\n-0.1\n0.2\n", "is not a capture time"),
    ] {
        std::fs::write(a.join(TIMESTAMPS_FILE), text).unwrap();
        let Err(err) = open_source(&files_camera(&a, 30.0)) else {
            panic!("{text:?} opened")
        };
        assert!(matches!(err, SourceError::Timestamps { .. }), "{err:?}");
        assert!(err.to_string().contains(want), "{text:?}: {err}");
        let err = adis_vision::live::recording_times(&files_camera(&a, 30.0).source).unwrap_err();
        assert!(err.to_string().contains(want), "{err}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn recording_then_replaying_gives_the_same_capture_times_and_frames() {
    let d = dir("record");
    let (a, b) = (d.join("a"), d.join("b"));
    let fa = frames(&a, 5, 4);
    let fb = frames(&b, 4, 5);
    // Two cameras in the simulator's time: camera 1 starts 12 ms before camera 0.
    let sa = [1.012, 1.045, 1.079, 1.112, 1.145];
    let sb = [1.000, 1.040, 1.080, 1.120];
    let out = d.join("out");
    let dirs = vec![out.join("cam0"), out.join("cam1")];
    let mut rec = FrameRecorder::start_live(dirs.clone(), 16).unwrap();
    let now = Instant::now();
    for k in 0..5 {
        for (cam, (fs, ss)) in [(&fa, &sa[..]), (&fb, &sb[..])].iter().enumerate() {
            if let (Some(f), Some(s)) = (fs.get(k), ss.get(k)) {
                let stamp = CaptureStamp::Simulated(Duration::from_secs_f64(*s));
                assert!(rec.offer(cam, k as u64, stamp, now, Arc::new(f.clone())));
            }
        }
    }
    let status = rec.finish().unwrap();
    assert_eq!(status.written, vec![5, 4]);
    assert_eq!(status.dropped, vec![0, 0]);
    // A folder that holds a recording is not recorded over; one whose recording got no
    // frame (a camera that did not open) stays free.
    assert!(FrameRecorder::start_live(vec![dirs[0].clone()], 4).is_err());
    let unused = d.join("unused");
    drop(FrameRecorder::start_live(vec![unused.clone()], 4).unwrap());
    assert!(!unused.join(TIMESTAMPS_FILE).exists());
    drop(FrameRecorder::start_live(vec![unused], 4).unwrap());

    // Replayed as files sources: the same frames, at the recording's times (origin: camera
    // 1's first frame).
    let cams = vec![files_camera(&dirs[0], 30.0), files_camera(&dirs[1], 30.0)];
    for (cam, (want_frames, want_s)) in [(&fa, &sa[..]), (&fb, &sb[..])].iter().enumerate() {
        let mut src = open_source(&cams[cam]).unwrap();
        let mut k = 0;
        while let Some(f) = src.next_frame().unwrap() {
            assert_eq!(&f, &want_frames[k], "camera {cam} frame {k}");
            let (idx, stamp) = src.last_capture().unwrap();
            assert_eq!(idx, k as u64);
            let want = Duration::from_secs_f64(want_s[k]) - Duration::from_secs_f64(1.0);
            let CaptureStamp::Recording(t) = stamp else {
                panic!("{stamp:?}")
            };
            let err = t.abs_diff(want);
            assert!(
                err < Duration::from_micros(1),
                "camera {cam} frame {k}: {t:?} vs {want:?}"
            );
            k += 1;
        }
        assert_eq!(k, want_frames.len());
    }
    // And on the shared clock the two cameras interleave by those times.
    let got = replay(cams, ReplayPacing::AsFastAsPossible);
    let order: Vec<usize> = got.iter().map(|g| g.0).collect();
    assert_eq!(order, vec![1, 0, 1, 0, 0, 1, 0, 1, 0]);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_full_recording_queue_drops_frames_and_counts_them() {
    let d = dir("slow");
    let f = Arc::new(Frame::filled(640, 480, [10, 20, 30]).unwrap());
    let mut rec = FrameRecorder::start_live(vec![d.join("cam")], 1).unwrap();
    let now = Instant::now();
    let mut queued = 0;
    for k in 0..50 {
        // Offered faster than a PNG encodes: the queue of one fills.
        if rec.offer(
            0,
            k,
            CaptureStamp::Arrival,
            now + Duration::from_millis(k),
            f.clone(),
        ) {
            queued += 1;
        }
    }
    let s = rec.finish().unwrap();
    assert!(s.dropped[0] > 0, "{s:?}");
    assert_eq!(s.written[0], queued);
    assert_eq!(s.written[0] + s.dropped[0], 50);
    // What was written replays: one time per image.
    let text = std::fs::read_to_string(d.join("cam").join(TIMESTAMPS_FILE)).unwrap();
    assert_eq!(
        parse_timestamps(&text, queued as usize).unwrap().len(),
        queued as usize
    );
    let _ = std::fs::remove_dir_all(&d);
}
