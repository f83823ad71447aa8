//! Frame to datagram latency of the localization server with a real camera pipeline
//! (issue 7 point 5: p99 at most 2 ms at 640x480 with 5 markers, detection included).
//!
//! 30 frames of the synthetic ceiling camera (640x480, webcam lens, lab lighting, sensor
//! noise) with 5 markers are rendered to PNG files, and `server::run` plays them as a
//! `source = "files"` camera, looped at 30 Hz, for `ADIS_BENCH_SECS` seconds (default 20),
//! streaming every fix to a subscriber. The server measures, per cycle, the time from the
//! frame's arrival from its source (before detection) to the last datagram sent for it.
//!
//! `cargo bench -p adis --bench frame_latency`
use adis::server;
use adis_common::rng::Rng;
use adis_localize::config::{Camera, CameraSource, Colour, Lab, Marker};
use adis_localize::fuse::FusionParams;
use adis_localize::tracker::TrackerParams;
use adis_vision::live::{FrameProcessor, LiveCamera, MarkerColour, SourceSpec};
use adis_vision::synthetic::{webcam_lens, Marker as Disc, Renderer, Rig};
use navdata::link::{LinkKey, Message};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const MARKERS: [[f64; 2]; 5] = [
    [0.0, 0.0],
    [0.8, 0.5],
    [-0.9, 0.4],
    [0.5, -0.7],
    [-0.6, -0.6],
];

fn main() -> anyhow::Result<()> {
    let secs: f64 = std::env::var("ADIS_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let dir = std::env::temp_dir().join(format!("adis-frame-latency-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let rig = Rig::ceiling(webcam_lens(), [0.0, 0.0, 3.0], 0.0, 0.0, 0.0);
    let cal = adis_vision::Camera::new(rig.lens, rig.floor_homography(), None)?;
    let renderer = Renderer::lab(rig);
    let mut rng = Rng::new(7);
    let mut paths = Vec::new();
    let mut frames = Vec::new();
    for k in 0..30 {
        // The markers drift 1 mm a frame (the tracker follows a slow motion).
        let discs: Vec<Disc> = MARKERS
            .iter()
            .enumerate()
            .map(|(i, p)| Disc::pink(i as u32, p[0] + 0.001 * k as f64, p[1], 0.0, 0.1))
            .collect();
        let f = renderer.render(&discs, &mut rng)?;
        let path = dir.join(format!("frame_{k:04}.png"));
        std::fs::write(&path, f.to_png()?)?;
        paths.push(path);
        frames.push(f);
    }
    let colours = vec![MarkerColour {
        name: "pink".into(),
        hue_deg: None,
    }];
    // Detection alone, for the breakdown.
    let mut proc = FrameProcessor::new(cal.clone(), &colours);
    let t = Instant::now();
    proc.warm();
    let warm_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut det_us = Vec::new();
    for i in 0..3000 {
        let t = Instant::now();
        let d = proc.process(&frames[i % frames.len()])?;
        det_us.push(t.elapsed().as_micros() as u64);
        assert_eq!(d.len(), 5, "every marker detected");
    }
    det_us.sort_unstable();
    let q = |v: &[u64], p: f64| v[((v.len() as f64 * p).ceil() as usize).saturating_sub(1)];

    let sub = std::net::UdpSocket::bind("127.0.0.1:0")?;
    sub.set_read_timeout(Some(Duration::from_millis(200)))?;
    let sub_addr = sub.local_addr()?;
    let key = LinkKey::from_hex(&"ab".repeat(32)).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let received = Arc::new(AtomicU64::new(0));
    let worst_err_mm = Arc::new(AtomicU64::new(0));
    {
        let (received, worst, key) = (received.clone(), worst_err_mm.clone(), key.clone());
        std::thread::spawn(move || {
            let Ok(mut rx) = adis::link_io::endpoint(&key, 0x8300) else {
                return;
            };
            loop {
                {
                    if let Some((_, Message::PositionFix(f), _)) =
                        adis::link_io::receive_on(&sub, &mut rx)
                    {
                        received.fetch_add(1, Ordering::Relaxed);
                        for m in &f.markers {
                            let p = [
                                f64::from(m.position_world_m[0]),
                                f64::from(m.position_world_m[1]),
                            ];
                            // Distance to the nearest marker's path (x drifts 0 to 29 mm).
                            let e = MARKERS
                                .iter()
                                .map(|q| {
                                    let dx = (p[0] - q[0]).clamp(0.0, 0.029);
                                    (p[0] - q[0] - dx).hypot(p[1] - q[1])
                                })
                                .fold(f64::MAX, f64::min);
                            worst.fetch_max((e * 1000.0) as u64, Ordering::Relaxed);
                        }
                    }
                }
            }
        });
    }
    let lab = Lab {
        key,
        rate_hz: 30.0,
        sender_id: 1,
        subscribers: vec![sub_addr],
        camera_listen: None,
        telemetry_listen: None,
        tracker: TrackerParams::default(),
        fusion: FusionParams::default(),
        colours: vec![Colour {
            name: "pink".into(),
            marker_height_m: 0.0,
            hue_deg: None,
        }],
        cameras: vec![Camera {
            id: 1,
            footprint: adis_localize::config::traced_footprint(&cal),
            height_m: 3.0,
            floor_point_m: [0.0, 0.0],
            rate_hz: None,
            source: CameraSource::Local(Box::new(LiveCamera {
                calibration: cal,
                source: SourceSpec::Files {
                    paths,
                    looped: true,
                    rate_hz: 30.0,
                    timestamps: None,
                },
                colours,
            })),
        }],
        markers: (1..=5)
            .map(|id| Marker {
                id,
                colour: 0,
                start_m: None,
                truth: None,
            })
            .collect(),
        drones: vec![],
        replay: adis_vision::stamp::ReplayPacing::default(),
        flight_volume: None,
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let stats = rt.block_on(async move {
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            tokio::time::sleep(Duration::from_secs_f64(secs)).await;
            let _ = tx.send(true);
        });
        server::run(lab, rx, None, &|_| {}).await
    })?;
    std::thread::sleep(Duration::from_millis(300));
    let _ = std::fs::remove_dir_all(&dir);
    println!("frame to datagram, 640x480, 5 markers, files source at 30 Hz, {secs} s:");
    println!("  colour tables classified in {warm_ms:.0} ms, before the first frame");
    println!(
        "  detection alone: p90 {} us, p95 {} us, {} of {} over 2 ms, slowest five {:?} us",
        q(&det_us, 0.9),
        q(&det_us, 0.95),
        det_us.iter().filter(|&&v| v > 2000).count(),
        det_us.len(),
        &det_us[det_us.len() - 5..]
    );
    println!(
        "  detection alone (detect + pixel to floor): p50 {} us, p99 {} us, max {} us",
        q(&det_us, 0.5),
        q(&det_us, 0.99),
        det_us[det_us.len() - 1]
    );
    println!(
        "  server: frame arrival to last datagram: p50 {} us, p99 {} us, max {} us ({} cycles, {:.1} Hz, {} late)",
        stats.latency_us[0], stats.latency_us[1], stats.latency_us[2], stats.cycles, stats.rate_hz, stats.late_cycles
    );
    println!(
        "  {} tracks, {} datagrams sent, {} received, worst fix error {} mm",
        stats.tracks,
        stats.datagrams,
        received.load(Ordering::Relaxed),
        worst_err_mm.load(Ordering::Relaxed)
    );
    anyhow::ensure!(stats.tracks == 5, "expected 5 tracks, got {}", stats.tracks);
    anyhow::ensure!(
        worst_err_mm.load(Ordering::Relaxed) < 10,
        "a fix is off by more than 1 cm"
    );
    Ok(())
}
