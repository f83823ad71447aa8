//! The camera node's detection rate with 0 and N MJPEG viewers, side by side (docs/benchmarks.md,
//! "Camera node: viewers"): the real `camnode::Node` playing four rendered 640x480 frames in a
//! loop at 30 Hz (three pink markers each), its web view on 127.0.92.20, and N viewers that
//! read `/stream` as fast as they can, in this process. Each run warms up 2 s, then counts the
//! frames detected (and sent) over SECS; it prints frames per second, the JPEG encodings the
//! node made (when it counts them) and what the viewers received.
//!
//!     cargo run --release -p adis --example camera_viewers -- [SECS] [VIEWERS]
use adis::camnode;
use adis_common::rng::Rng;
use adis_vision::synthetic::{webcam_lens, Marker, Renderer, Rig};
use adis_vision::Camera;
use std::io::{Read, Write};
use std::net::{TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const WARM_UP: Duration = Duration::from_secs(2);

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let secs: f64 = args.get(1).map_or(Ok(10.0), |s| s.parse())?;
    let viewers: usize = args.get(2).map_or(Ok(20), |s| s.parse())?;
    let dir = std::env::temp_dir().join(format!("adis-camera-viewers-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("frames"))?;
    std::fs::write(dir.join("lab.key"), "7a".repeat(32))?;
    let rig = Rig::ceiling(webcam_lens(), [0.0, 0.0, 3.0], 0.0, 0.0, 0.0);
    let cam = Camera::new(rig.lens, rig.floor_homography(), None)?;
    std::fs::write(dir.join("cam.toml"), cam.to_toml())?;
    let r = Renderer::lab(rig);
    let mut rng = Rng::new(5);
    let discs = [
        Marker::pink(0, 0.0, 0.0, 0.0, 0.1),
        Marker::pink(1, 0.7, 0.4, 0.0, 0.1),
        Marker::pink(2, -0.5, -0.6, 0.0, 0.1),
    ];
    for k in 0..4 {
        let f = r.render(&discs, &mut rng)?;
        std::fs::write(dir.join(format!("frames/f{k}.png")), f.to_png()?)?;
    }
    // The server's camera port: a socket nobody reads (the datagrams are sent all the same).
    let sink = UdpSocket::bind("127.0.92.20:0")?;
    std::fs::write(
        dir.join("node.toml"),
        format!(
            "[node]\ncamera_id = 1\nkey_file = \"lab.key\"\nserver = \"{}\"\nhttp = \"127.0.92.20:0\"\nrate_hz = 30\n[camera]\nsource = \"files\"\ncamera = \"cam.toml\"\nfiles = \"frames\"\nloop = true\n[[colour]]\nname = \"pink\"\n",
            sink.local_addr()?
        ),
    )?;
    println!("camera node, 640x480 frames at 30 Hz, {secs} s after a 2 s warm-up");
    for n in [0, viewers] {
        run(&dir, secs, n)?;
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn run(dir: &std::path::Path, secs: f64, viewers: usize) -> anyhow::Result<()> {
    let cfg = camnode::load(&dir.join("node.toml"))?;
    let mut node = camnode::Node::start(cfg)?;
    let addr = node
        .http_addr()
        .ok_or_else(|| anyhow::anyhow!("no web view"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let received = Arc::new(AtomicU64::new(0));
    let mut threads = Vec::new();
    for _ in 0..viewers {
        let (stop, received) = (stop.clone(), received.clone());
        threads.push(std::thread::spawn(move || {
            let Ok(mut s) = TcpStream::connect(addr) else {
                return;
            };
            let _ = s.set_read_timeout(Some(Duration::from_secs(1)));
            if write!(s, "GET /stream HTTP/1.1\r\nHost: {addr}\r\n\r\n").is_err() {
                return;
            }
            let mut buf = vec![0u8; 64 << 10];
            while !stop.load(Ordering::Relaxed) {
                match s.read(&mut buf) {
                    Ok(0) => return,
                    Ok(n) => {
                        received.fetch_add(n as u64, Ordering::Relaxed);
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                    Err(_) => return,
                }
            }
        }));
    }
    let t0 = Instant::now();
    let end = WARM_UP + Duration::from_secs_f64(secs);
    let mut at_warm: Option<(Instant, serde_json::Value, u64)> = None;
    let mut last: Option<(Instant, serde_json::Value)> = None;
    let stats = node.run(
        || t0.elapsed() >= end,
        Some(Duration::from_millis(100)),
        &mut |s| {
            let v = serde_json::to_value(s).unwrap_or_default();
            if at_warm.is_none() && t0.elapsed() >= WARM_UP {
                at_warm = Some((Instant::now(), v.clone(), received.load(Ordering::Relaxed)));
            }
            last = Some((Instant::now(), v));
        },
    )?;
    stop.store(true, Ordering::Relaxed);
    let (Some((t1, v1, r1)), Some((t2, v2))) = (at_warm, last) else {
        anyhow::bail!("no stats");
    };
    let span = t2.duration_since(t1).as_secs_f64();
    let count = |k: &str, v: &serde_json::Value| v[k].as_u64();
    let frames = count("frames", &v2).unwrap_or(0) - count("frames", &v1).unwrap_or(0);
    let encoded = match (count("jpeg_encoded", &v1), count("jpeg_encoded", &v2)) {
        (Some(a), Some(b)) => format!("{} JPEG encodings/s", fmt(((b - a) as f64) / span)),
        _ => "JPEG encodings not counted".to_string(),
    };
    let bytes = received.load(Ordering::Relaxed) - r1;
    println!(
        "{viewers:>3} viewers: {} frames detected/s ({frames} frames in {span:.1} s), {encoded}, viewers received {} MB/s ({} viewers counted by the node at the end)",
        fmt(frames as f64 / span),
        fmt(bytes as f64 / span / 1e6),
        stats.viewers,
    );
    drop(node);
    for t in threads {
        let _ = t.join();
    }
    Ok(())
}

fn fmt(v: f64) -> String {
    format!("{v:.1}")
}
