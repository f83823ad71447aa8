//! `adis localize`: the localization server ([`adis::server`]).

use adis::server;
use adis_common::units::Seconds;
use adis_localize::config;
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::process::ExitCode;

/// Options of `adis localize`.
#[derive(clap::Args, Debug)]
pub struct LocalizeArgs {
    /// The lab file (see docs/localization.md).
    #[arg(long)]
    config: PathBuf,
    /// Stop after this many seconds, at most a year (default: run until Ctrl-C; Ctrl-C or
    /// SIGTERM also ends a timed run, with its summary and its log finished).
    #[arg(long, value_parser = crate::cli::positive_seconds)]
    duration: Option<Seconds>,
    /// Seconds between status lines (0: none; at most a year).
    #[arg(long, default_value = "1")]
    status_every: Seconds,
    /// Status lines and the final summary as JSON.
    #[arg(long)]
    json: bool,
    /// Only check the lab file and print what it describes.
    #[arg(long)]
    check: bool,
    /// The drones' flight height, metres: the overlaps are also reported at this height
    /// (a flying marker crosses from one camera to the next only where their views overlap
    /// there).
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    flight_height_m: f64,
    /// The flight log of the fixes sent (MCAP; default: logs/localize-DATE-TIME.mcap).
    #[arg(long, conflicts_with = "no_log")]
    log: Option<PathBuf>,
    /// Record no flight log.
    #[arg(long)]
    no_log: bool,
    /// Replay speed of the `files` cameras (overrides the lab file's `[replay]`): times real
    /// time (1: as recorded), or `max`: as fast as the machine allows, no frame lost.
    #[arg(long, value_name = "X|max")]
    replay_speed: Option<String>,
    /// Record every local camera's frames into DIR/cam<ID> (PNG files and timestamps.txt, one
    /// time origin for all cameras): the folders replay in step as `files` cameras.
    #[arg(long, value_name = "DIR")]
    record_frames: Option<PathBuf>,
}

pub fn status_line(s: &server::ServerStats, json: bool) -> String {
    if json {
        serde_json::to_string(s).unwrap_or_default()
    } else {
        format!(
            "localize: {:.1} Hz, {} tracks ({} born, {} lost, {} handed over), frames per camera {:?}, detections per camera {:?}, {} datagrams, {} fixes logged, frame to datagram p50 {} us p99 {} us, reorder hold p99 {} us, {} late cycles{}{}{}{}{}{}{}",
            s.rate_hz, s.tracks, s.births, s.deaths, s.handovers, s.frames, s.detections, s.datagrams, s.logged_fixes, s.latency_us[0], s.latency_us[1], s.reorder_us[1], s.late_cycles,
            if s.reorder_dropped.iter().any(|d| *d > 0) { format!(", frames late for the reorder window per camera {:?}", s.reorder_dropped) } else { String::new() },
            if s.remote_rejected > 0 { format!(", {} camera node datagrams refused", s.remote_rejected) } else { String::new() },
            remote_clocks_text(&s.remote_clocks),
            if s.telemetry + s.telemetry_rejected > 0 { format!(", drone telemetry {} ({} refused)", s.telemetry, s.telemetry_rejected) } else { String::new() },
            s.record.as_ref().map_or(String::new(), |r| format!(
                ", recorded frames per camera {:?}{}{}",
                r.written,
                if r.dropped.iter().any(|&d| d > 0) { format!(", {:?} dropped (disk too slow)", r.dropped) } else { String::new() },
                if r.errors > 0 { format!(", {} write errors (last: {})", r.errors, r.last_error.as_deref().unwrap_or("")) } else { String::new() }
            )),
            if s.frames_dropped.iter().any(|&d| d > 0) { format!(", frames dropped per camera {:?} (server behind)", s.frames_dropped) } else { String::new() },
            s.last_camera_error.as_ref().map_or(String::new(), |e| format!(", last camera error: {e}"))
        )
    }
}

/// Each camera node's clock for the status line: `cam 2 clock ±0.4 ms` (the newest frame's
/// error bound), or `cam 2 clock by arrival` while the node has no estimate.
fn remote_clocks_text(clocks: &[server::RemoteClock]) -> String {
    clocks
        .iter()
        .filter(|c| c.mapped_frames + c.unmapped_frames > 0)
        .map(|c| match c.error_us {
            Some(e) => format!(
                ", cam {} clock ±{:.1} ms",
                c.camera_id,
                f64::from(e) / 1000.0
            ),
            None => format!(", cam {} clock by arrival", c.camera_id),
        })
        .collect()
}

/// `adis localize`.
pub fn localize_cmd(a: &LocalizeArgs) -> Result<ExitCode> {
    let mut lab = config::load(&a.config)?;
    if let Some(v) = &a.replay_speed {
        lab.replay = crate::cli::camera::parse_replay_speed(v)?;
    }
    anyhow::ensure!(
        a.flight_height_m.is_finite() && (0.0..10.0).contains(&a.flight_height_m),
        "--flight-height-m must be 0..10 m, got {}",
        a.flight_height_m
    );
    let pipeline = adis_localize::pipeline::Pipeline::for_lab(&lab);
    eprintln!(
        "localize: {} cameras, {} overlap zones, {} markers, {} drones, {} subscribers, {} Hz",
        lab.cameras.len(),
        pipeline.fusion().zones().len(),
        lab.markers.len(),
        lab.drones.len(),
        lab.subscribers.len(),
        lab.rate_hz
    );
    for c in &lab.cameras {
        eprintln!(
            "  camera {} ({}): H {:.2} m over ({:.2}, {:.2}) m, footprint {:.2} m2",
            c.id,
            c.source_name(),
            c.height_m,
            c.floor_point_m[0],
            c.floor_point_m[1],
            c.footprint.area_m2()
        );
    }
    for z in pipeline.fusion().zones() {
        let id = |i: usize| {
            pipeline
                .fusion()
                .cameras()
                .get(i)
                .map_or(0, |c| c.camera_id)
        };
        // The same overlap for a marker at the flight height: each footprint scaled towards
        // its camera's floor point by (H - h)/H.
        let h = a.flight_height_m;
        let at_height = |i: usize| {
            pipeline.fusion().cameras().get(i).map(|c| {
                c.footprint
                    .scaled_about(c.floor_point_m, (c.height_m - h) / c.height_m)
            })
        };
        let aloft = match (at_height(z.cameras.0), at_height(z.cameras.1)) {
            (Some(p), Some(q)) => p.intersect(&q),
            _ => Default::default(),
        };
        let aloft_text = if aloft.is_empty() {
            format!(
                "none at {h:.2} m: a drone crossing from one to the other at that height loses its fixes between them"
            )
        } else {
            format!("{:.2} m at its narrowest at {h:.2} m", aloft.min_width_m())
        };
        eprintln!(
            "  overlap cameras {} and {}: {:.2} m2, {:.2} m at its narrowest on the floor; {aloft_text}",
            id(z.cameras.0),
            id(z.cameras.1),
            z.polygon.area_m2(),
            z.polygon.min_width_m()
        );
    }
    // What the run refuses at start of the cameras (a source this build lacks, a recording
    // without frames...), and of --record-frames: refused by --check too.
    for w in server::check_lab(&lab)? {
        eprintln!("localize: warning: {w}");
    }
    if a.record_frames.is_some() {
        anyhow::ensure!(
            lab.cameras
                .iter()
                .any(|c| matches!(c.source, config::CameraSource::Local(_))),
            "--record-frames: the lab has no camera whose frames come to this server (device, files, render)"
        );
    }
    if a.check {
        return Ok(ExitCode::SUCCESS);
    }
    // The runtime and the signal handlers before the log: from its creation on, Ctrl-C or
    // SIGTERM end the run and the log is finished.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the runtime")?;
    let mut signals = {
        let _in_rt = rt.enter();
        crate::cli::Shutdown::listen()
    };
    let log_path = crate::cli::log_path("localize", a.log.as_deref(), a.no_log);
    let mut log = match &log_path {
        Some(p) => {
            eprintln!(
                "localize: recording the fixes to {} (--no-log: none)",
                p.display()
            );
            let mut log = crate::cli::open_log(p, "localize")?;
            log.record(
                adis_flightlog::now_ns(),
                adis_flightlog::topic::CARRIERS,
                &adis_flightlog::schema::CARRIERS,
                &adis_flightlog::carriers_value(
                    lab.drones.iter().map(|d| (d.id, d.markers.as_slice())),
                ),
            )?;
            Some(log)
        }
        None => None,
    };
    let sender = lab.sender_id;
    let json = a.json;
    let every = a.status_every.nonzero();
    let duration = a.duration;
    let record_frames = a.record_frames.clone();
    if let Some(d) = &record_frames {
        eprintln!(
            "localize: recording the local cameras' frames into {}/cam<ID>",
            d.display()
        );
    }
    let log_ref = &mut log;
    let stats = rt.block_on(async move {
        let (tx, rx) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            // Ctrl-C (or SIGTERM) ends a run, also one with a --duration.
            match duration {
                Some(d) => tokio::select! {
                    _ = tokio::time::sleep(d.duration()) => {}
                    _ = signals.recv() => {}
                },
                None => signals.recv().await,
            }
            let _ = tx.send(true);
        });
        let print = move |s: &server::ServerStats| eprintln!("{}", status_line(s, json));
        let mut on_fixes = |t_ns: u64,
                            markers: &[navdata::link::MarkerFix],
                            sources: &[server::FixSource]|
         -> Result<()> {
            if let Some(l) = log_ref.as_mut() {
                l.record(
                    t_ns,
                    adis_flightlog::topic::FIXES,
                    &adis_flightlog::schema::POSITION_FIX,
                    &adis_flightlog::fixes_value(
                        sender,
                        markers,
                        sources.iter().map(|s| adis_flightlog::FixFrame {
                            capture_time_us: s.capture_time_us,
                            camera_id: s.camera_id,
                            frame_index: s.frame_index,
                            clock_error_us: s.clock_error_us,
                        }),
                    ),
                )?;
            }
            Ok(())
        };
        server::run_recorded(
            lab,
            rx,
            every,
            &print,
            &mut on_fixes,
            record_frames.as_deref(),
        )
        .await
    });
    // The log is finished also when the run failed: what it recorded stays readable.
    if let (Some(l), Some(p)) = (log, &log_path) {
        crate::cli::close_log(l, p)?;
    }
    let stats = stats?;
    println!("{}", status_line(&stats, json));
    Ok(ExitCode::SUCCESS)
}
