//! `adis camera`: a remote camera node ([`adis::camnode`]).

use adis::camnode;
use adis_common::units::Seconds;
use anyhow::Result;
use std::path::PathBuf;
use std::process::ExitCode;

/// Options of `adis camera`.
#[derive(clap::Args, Debug)]
pub struct CameraArgs {
    /// The camera node file (see docs/camera-node.md).
    #[arg(long)]
    config: PathBuf,
    /// Stop after this many seconds, at most a year (default: run until Ctrl-C or SIGTERM).
    #[arg(long, value_parser = super::positive_seconds)]
    duration: Option<Seconds>,
    /// Seconds between status refreshes (0: none; at most a year).
    #[arg(long, default_value = "0.5")]
    status_every: Seconds,
    /// Status lines and the final summary as JSON.
    #[arg(long)]
    json: bool,
    /// Only check the file and print what it describes.
    #[arg(long)]
    check: bool,
    /// Replay speed of a `files` or `depth-files` source: times real time (1: as recorded),
    /// or `max`: as fast as the machine allows, no frame lost.
    #[arg(long, value_name = "X|max")]
    replay_speed: Option<String>,
    /// Record the camera's frames into DIR (PNG files and their capture times in
    /// timestamps.txt): the folder replays as a `files` source.
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// Tests only: the node's clock off by this many microseconds (a clock unlike the
    /// server's, which the time requests map).
    #[arg(long, hide = true, default_value_t = 0, allow_negative_numbers = true)]
    clock_offset_us: i64,
    /// Tests only: the node's clock running this many ppm fast (-1000 to 1000).
    #[arg(
        long,
        hide = true,
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    clock_drift_ppm: f64,
}

/// `--replay-speed`: a positive number (times real time) or `max`.
pub fn parse_replay_speed(s: &str) -> Result<adis_vision::stamp::ReplayPacing> {
    use adis_vision::stamp::ReplayPacing;
    if s.eq_ignore_ascii_case("max") {
        return Ok(ReplayPacing::AsFastAsPossible);
    }
    match s.parse::<adis_common::units::Speed>() {
        Ok(v) => Ok(ReplayPacing::Speed(v.get())),
        Err(e) => anyhow::bail!(
            "--replay-speed {s:?}: give a speed from 0.001 to 1000 (times real time), or max ({e})"
        ),
    }
}

pub fn node_status(s: &camnode::NodeStats) -> String {
    format!(
        "camera: {:.1} fps, {} markers (frame {}), {} datagrams, link {}, capture to send p50 {} us p99 {} us, {}{}{}{}{}",
        s.rate_hz,
        s.last_detections,
        s.frames,
        s.datagrams,
        s.link,
        s.capture_to_send_us[0],
        s.capture_to_send_us[1],
        match s.clock {
            Some(c) => format!(
                "clock {:+.3} s ±{:.1} ms (delay {:.1} ms{})",
                c.offset_us as f64 * 1e-6,
                c.error_us as f64 / 1000.0,
                c.delay_us as f64 / 1000.0,
                c.drift_ppm.map_or(String::new(), |(d, b)| format!(", drift {d:+.0} ±{b:.0} ppm"))
            ),
            None => "clock not mapped yet".to_string(),
        },
        s.view.map_or(String::new(), |v| format!(
            ", view {v:?} ({} viewers{})",
            s.viewers,
            match s.viewers_dropped {
                0 => String::new(),
                d => format!(", {d} dropped for not reading"),
            }
        )),
        if s.dropped > 0 { format!(", {} frames dropped (slow machine)", s.dropped) } else { String::new() },
        s.record.as_ref().map_or(String::new(), |r| format!(
            ", recorded {} frames{}{}",
            r.written.iter().sum::<u64>(),
            match r.dropped.iter().sum::<u64>() { 0 => String::new(), d => format!(", {d} dropped (disk too slow)") },
            if r.errors > 0 { format!(", {} write errors (last: {})", r.errors, r.last_error.as_deref().unwrap_or("")) } else { String::new() }
        )),
        s.last_camera_error
            .as_ref()
            .map_or(String::new(), |e| format!(", {} camera errors (last: {e})", s.camera_errors))
    )
}

/// `adis camera`.
pub fn camera_cmd(a: &CameraArgs) -> Result<ExitCode> {
    use std::io::IsTerminal;
    let mut cfg = camnode::load(&a.config)?;
    if let Some(s) = &a.replay_speed {
        cfg.replay = parse_replay_speed(s)?;
    }
    cfg.record.clone_from(&a.record);
    anyhow::ensure!(
        a.clock_drift_ppm.is_finite() && a.clock_drift_ppm.abs() <= 1000.0,
        "--clock-drift-ppm must be -1000 to 1000, got {}",
        a.clock_drift_ppm
    );
    cfg.clock_skew = camnode::ClockSkew {
        offset_us: a.clock_offset_us,
        drift_ppm: a.clock_drift_ppm,
    };
    eprintln!(
        "camera {}: to {} as link sender {}, {} colours",
        cfg.camera_id,
        cfg.server,
        cfg.sender_id,
        cfg.camera.colours.len()
    );
    // What opening the source refuses without a device (a source kind this build lacks, a
    // recording without frames, a device path that is no device): refused by --check too.
    let warnings = adis_vision::live::check_source(&cfg.camera).map_err(|e| {
        let cause = std::error::Error::source(&e).map_or(String::new(), |s| format!(": {s}"));
        anyhow::anyhow!(
            "camera {}: cannot open its source: {e}{cause}",
            cfg.camera_id
        )
    })?;
    for w in warnings {
        eprintln!("camera {}: warning: {w}", cfg.camera_id);
    }
    if a.check {
        return Ok(ExitCode::SUCCESS);
    }
    let mut node = camnode::Node::start(cfg)?;
    eprintln!("camera: source {}", node.describe());
    if let Some(h) = node.http_addr() {
        eprintln!("camera: web view at http://{h}/ (MJPEG at /stream; click the image to switch)");
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = std::thread::Builder::new()
            .name("ctrl-c".into())
            .spawn(move || {
                if let Ok(rt) = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    rt.block_on(async {
                        super::Shutdown::listen().recv().await;
                    });
                    stop.store(true, std::sync::atomic::Ordering::Relaxed);
                }
            });
    }
    let t0 = std::time::Instant::now();
    let duration = a.duration.map(Seconds::duration);
    let until = || {
        stop.load(std::sync::atomic::Ordering::Relaxed)
            || duration.is_some_and(|d| t0.elapsed() >= d)
    };
    let json = a.json;
    let tty = std::io::stderr().is_terminal() && !json;
    let every = a.status_every.nonzero();
    let mut print = |s: &camnode::NodeStats| {
        if json {
            eprintln!("{}", serde_json::to_string(s).unwrap_or_default());
        } else if tty {
            // One line, refreshed in place.
            eprint!("\r{}\x1b[K", node_status(s));
        } else {
            eprintln!("{}", node_status(s));
        }
    };
    let mut stats = node.run(until, every, &mut print)?;
    if let Some(r) = node.finish_recording()? {
        if let Some(dir) = &a.record {
            eprintln!(
                "camera: recorded {} frames into {} ({} dropped, {} write errors)",
                r.written.iter().sum::<u64>(),
                dir.display(),
                r.dropped.iter().sum::<u64>(),
                r.errors
            );
        }
        stats.record = Some(r);
    }
    if tty {
        eprintln!();
    }
    if json {
        println!("{}", serde_json::to_string(&stats)?);
    } else {
        println!("{}", node_status(&stats));
    }
    Ok(ExitCode::SUCCESS)
}
