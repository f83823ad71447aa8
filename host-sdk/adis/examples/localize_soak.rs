//! Soak of the localization server: the real `server::run` at 30 Hz with 4 overlapping
//! synthetic cameras and N markers (default 50), each marker's ground truth published over UDP
//! at 100 Hz like `adis sim`'s drones, fixes streamed to a subscriber that counts them. Every
//! 10 s it prints the rate, the frame-to-datagram latency and the resident memory, and at the
//! end writes a CSV and an SVG plot of both over time.
//!
//!     cargo run --release -p adis --example localize_soak -- [SECS] [MARKERS] [OUT_DIR]
use adis::server::{self, ServerStats};
use adis_localize::config::{Camera, Colour, Lab, Marker};
use adis_localize::eval_tracking::DownCamera;
use adis_localize::fuse::FusionParams;
use adis_localize::tracker::TrackerParams;
use navdata::link::LinkKey;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// (time s, rate Hz, latency p99 us, RSS KiB, tracks, late cycles)
type Sample = (f64, f64, u64, u64, usize, u64);

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let secs: f64 = args.get(1).map_or(Ok(600.0), |s| s.parse())?;
    let n: usize = args.get(2).map_or(Ok(50), |s| s.parse())?;
    let out =
        std::path::PathBuf::from(args.get(3).cloned().unwrap_or_else(|| "target/soak".into()));
    std::fs::create_dir_all(&out)?;
    let stop = Arc::new(AtomicBool::new(false));

    // Ground truth of N markers, one UDP port each (as N simulated drones), 100 Hz.
    let mut truth_addrs = Vec::new();
    let mut socks = Vec::new();
    for _ in 0..n {
        let s = UdpSocket::bind("127.0.0.1:0")?;
        s.set_nonblocking(true)?;
        truth_addrs.push(s.local_addr()?);
        socks.push(s);
    }
    {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut subs: Vec<Option<std::net::SocketAddr>> = vec![None; socks.len()];
            let t0 = Instant::now();
            let mut buf = [0u8; 64];
            while !stop.load(Ordering::Relaxed) {
                let t = t0.elapsed().as_secs_f64();
                for (k, s) in socks.iter().enumerate() {
                    if let Ok((_, from)) = s.recv_from(&mut buf) {
                        subs[k] = Some(from);
                    }
                    if let Some(to) = subs[k] {
                        // Marker k circles its own spot of a 5 x 3.2 m floor at 0.3 m/s.
                        let (cx, cy) = ((k % 10) as f64 * 0.55 - 1.5, (k / 10) as f64 * 0.8 - 1.0);
                        let a = t * 3.0 + k as f64;
                        let p = [cx + 0.1 * a.cos(), cy + 0.1 * a.sin(), 0.0];
                        let json = format!(
                            "{{\"t_s\":{t},\"position_world_m\":[{},{},{}]}}",
                            p[0], p[1], p[2]
                        );
                        let _ = s.send_to(json.as_bytes(), to);
                    }
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        });
    }
    // The subscriber.
    let sub = UdpSocket::bind("127.0.0.1:0")?;
    sub.set_read_timeout(Some(Duration::from_millis(100)))?;
    let sub_addr = sub.local_addr()?;
    let received = Arc::new(AtomicU64::new(0));
    {
        let (received, stop) = (received.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut buf = [0u8; 2048];
            while !stop.load(Ordering::Relaxed) {
                if sub.recv(&mut buf).is_ok() {
                    received.fetch_add(1, Ordering::Relaxed);
                }
            }
        });
    }
    let cam = |x: f64, y: f64, id: u16| {
        Camera::synthetic(
            id,
            DownCamera {
                floor_point_m: [x, y],
                height_m: 3.0,
                yaw_rad: 0.0,
                focal_px: 500.0,
                size_px: [640, 480],
            },
            0.3,
        )
    };
    let lab = Lab {
        key: LinkKey::from_hex(&"ab".repeat(32)).map_err(|e| anyhow::anyhow!("{e:?}"))?,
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
        cameras: vec![
            cam(-1.3, -0.9, 1),
            cam(1.9, -0.9, 2),
            cam(-1.3, 1.4, 3),
            cam(1.9, 1.4, 4),
        ],
        markers: truth_addrs
            .iter()
            .enumerate()
            .map(|(k, a)| Marker {
                id: k as u16 + 1,
                colour: 0,
                start_m: None,
                truth: Some(*a),
            })
            .collect(),
        drones: vec![],
        replay: adis_vision::stamp::ReplayPacing::default(),
        flight_volume: None,
    };
    let samples: Arc<Mutex<Vec<Sample>>> = Arc::default();
    let t0 = Instant::now();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let (tx, rx) = tokio::sync::watch::channel(false);
    let last = Arc::new(Mutex::new((0u64, Instant::now())));
    let print = {
        let (samples, last) = (samples.clone(), last.clone());
        move |s: &ServerStats| {
            let mut l = last.lock().unwrap();
            let rate = (s.cycles - l.0) as f64 / l.1.elapsed().as_secs_f64();
            *l = (s.cycles, Instant::now());
            let rss = rss_kib();
            let t = t0.elapsed().as_secs_f64();
            println!(
                "{t:6.0} s: {rate:5.2} Hz, {} tracks, p50 {} us p99 {} us, RSS {rss} KiB, {} late cycles",
                s.tracks, s.latency_us[0], s.latency_us[1], s.late_cycles
            );
            samples
                .lock()
                .unwrap()
                .push((t, rate, s.latency_us[1], rss, s.tracks, s.late_cycles));
        }
    };
    let stats = rt.block_on(async move {
        tokio::spawn(async move {
            tokio::time::sleep(Duration::from_secs_f64(secs)).await;
            let _ = tx.send(true);
        });
        server::run(lab, rx, Some(Duration::from_secs(10)), &print).await
    })?;
    stop.store(true, Ordering::Relaxed);
    let s = samples.lock().unwrap().clone();
    let mut csv = String::from("t_s,rate_hz,latency_p99_us,rss_kib,tracks,late_cycles\n");
    for r in &s {
        csv += &format!("{:.1},{:.3},{},{},{},{}\n", r.0, r.1, r.2, r.3, r.4, r.5);
    }
    std::fs::write(out.join("localize-soak.csv"), csv)?;
    std::fs::write(out.join("localize-soak.svg"), plot(&s, n))?;
    println!(
        "soak: {secs:.0} s, {n} markers, 4 cameras: {} cycles ({:.3} Hz), {} late, latency p50 {} us p99 {} us max {} us, {} datagrams sent, {} received; RSS first {} KiB last {} KiB; wrote {}",
        stats.cycles,
        stats.rate_hz,
        stats.late_cycles,
        stats.latency_us[0],
        stats.latency_us[1],
        stats.latency_us[2],
        stats.datagrams,
        received.load(Ordering::Relaxed),
        s.first().map_or(0, |r| r.3),
        s.last().map_or(0, |r| r.3),
        out.join("localize-soak.svg").display()
    );
    Ok(())
}

fn plot(s: &[Sample], n: usize) -> String {
    let (w, h) = (900.0, 420.0);
    let t_max = s.last().map_or(1.0, |r| r.0).max(1.0);
    let rss_max = s.iter().map(|r| r.3).max().unwrap_or(1).max(1) as f64 * 1.3;
    let x = |t: f64| 60.0 + t / t_max * (w - 90.0);
    let y_rate = |r: f64| 40.0 + (31.0 - r.clamp(28.0, 31.0)) / 3.0 * 140.0;
    let y_rss = |k: f64| 240.0 + (1.0 - k / rss_max) * 140.0;
    let line = |pts: Vec<(f64, f64)>, c: &str| {
        let p: Vec<String> = pts.iter().map(|(a, b)| format!("{a:.1},{b:.1}")).collect();
        format!(
            "<polyline points='{}' fill='none' stroke='{c}' stroke-width='2'/>\n",
            p.join(" ")
        )
    };
    let mut o = format!("<svg xmlns='http://www.w3.org/2000/svg' width='{w}' height='{h}' font-family='sans-serif' font-size='13'><rect width='100%' height='100%' fill='white'/>\n");
    o += &format!("<text x='60' y='25'>localization server soak: {n} markers, 4 cameras, 30 Hz target</text>\n");
    o += "<text x='60' y='200'>cycle rate (Hz, 28-31), every 10 s</text>\n";
    o += "<text x='60' y='400'>resident memory (KiB)</text>\n";
    o += &format!(
        "<line x1='60' x2='{}' y1='{:.1}' y2='{:.1}' stroke='#bbb'/>\n",
        w - 30.0,
        y_rate(30.0),
        y_rate(30.0)
    );
    o += &line(s.iter().map(|r| (x(r.0), y_rate(r.1))).collect(), "#1f77b4");
    o += &line(
        s.iter().map(|r| (x(r.0), y_rss(r.3 as f64))).collect(),
        "#d62728",
    );
    if let (Some(f), Some(l)) = (s.first(), s.last()) {
        o += &format!(
            "<text x='{:.0}' y='{:.0}'>{} KiB</text><text x='{:.0}' y='{:.0}'>{} KiB</text>\n",
            x(f.0),
            y_rss(f.3 as f64) - 6.0,
            f.3,
            x(l.0) - 60.0,
            y_rss(l.3 as f64) - 6.0,
            l.3
        );
        o += &format!(
            "<text x='{:.0}' y='{:.0}'>{:.0} s</text>\n",
            x(l.0) - 30.0,
            h - 5.0,
            l.0
        );
    }
    o + "</svg>\n"
}
