//! `adis sim`: simulated AR.Drone 2.0 drones on this machine ([`adis_sim`]).

mod netns;

use anyhow::{Context, Result};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Number of drones.
    #[arg(long, default_value_t = 1)]
    drones: u16,
    /// Address of the first drone; drone k listens on this address plus k (loopback aliases
    /// 127.0.0.x need no setup on Linux).
    #[arg(long, default_value = "127.0.0.1")]
    ip: std::net::Ipv4Addr,
    /// Put every drone on --ip and shift drone k's ports by 10 k instead of using aliases.
    #[arg(long)]
    same_ip: bool,
    /// Shift every port by this much (5554 + offset, ...).
    #[arg(long, default_value_t = 0)]
    port_offset: u16,
    /// The drones' telnet port (a root shell on the simulated drone's filesystem; default 23 +
    /// --port-offset; with --same-ip drone k's is this plus 10 k).
    #[arg(long)]
    telnet_port: Option<u16>,
    /// The drones' FTP port (the simulated drone's /data/video; default 21 + --port-offset;
    /// with --same-ip drone k's is this plus 10 k).
    #[arg(long)]
    ftp_port: Option<u16>,
    /// Seed of every noise source (drone k uses seed + k).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Time warp: simulated seconds per wall-clock second (0.001 to 1000).
    #[arg(long, default_value = "1")]
    speed: adis_common::units::Speed,
    /// Dynamics: `realistic` (the rates and delays identified from real AR.Drone flights,
    /// sensor rates and noise) or `ideal` (stiff, immediate loops, light noise).
    #[arg(long, default_value = "realistic")]
    profile: adis_sim::physics::Profile,
    /// Battery charge at start, percent.
    #[arg(long, default_value_t = 100.0)]
    battery: f64,
    /// Mean wind, m/s, as X,Y in the world frame.
    #[arg(long, value_parser = parse_pair, allow_negative_numbers = true)]
    wind: Option<(f64, f64)>,
    /// Gust standard deviation, m/s (with or without --wind).
    #[arg(long, default_value_t = 0.0)]
    gusts: f64,
    /// Start positions: drone k at (k * SPACING, 0) m.
    #[arg(long, default_value_t = 1.5)]
    spacing: f64,
    /// Stop after this many simulated seconds, at most a year (default: until Ctrl-C).
    #[arg(long, value_parser = super::positive_seconds)]
    duration: Option<adis_common::units::Seconds>,
    /// Print a status line per drone every this many wall-clock seconds (0: never; at most a
    /// year).
    #[arg(long, default_value = "5")]
    status_every: adis_common::units::Seconds,
    /// Stand in for the localization system: send 30 Hz position fixes of each drone's marker
    /// (drone k carries marker k + 1) to this address on the ADIS link (repeatable).
    #[arg(long = "mocap-to")]
    mocap_to: Vec<std::net::SocketAddr>,
    /// The lab key file for --mocap-to (64 hex digits).
    #[arg(long)]
    mocap_key: Option<PathBuf>,
    /// Position noise of the fixes, m (standard deviation).
    #[arg(long, default_value_t = 0.01)]
    mocap_noise: f64,
    /// Latency of the fixes, ms (at most 10000).
    #[arg(long, default_value_t = 33.0)]
    mocap_latency_ms: f64,
    /// Fraction of fix datagrams lost.
    #[arg(long, default_value_t = 0.1)]
    mocap_loss: f64,
    /// Height of the (single, overhead) camera, m.
    #[arg(long, default_value_t = 3.0)]
    mocap_camera_height: f32,
    /// Root only: put drone k in a network namespace of its own (PREFIX + k), reached from this
    /// machine through a veth pair, so clients that bind the drone's ports (5554, ...) locally
    /// run unchanged here; drone k answers at NET + 4k + 2 (docs/protocol/sim.md).
    #[arg(long)]
    netns: bool,
    /// Namespace name prefix for --netns (drone k in PREFIX + k; also names the veth pairs).
    #[arg(long, default_value = "adis-drone-", requires = "netns")]
    netns_prefix: String,
    /// The /30 links of --netns start here: drone k's link is NET + 4k /30, the host side
    /// NET + 4k + 1, the drone NET + 4k + 2.
    #[arg(long, default_value = "10.213.0.0", requires = "netns")]
    netns_net: std::net::Ipv4Addr,
    /// Index of the first drone (start position and seed), for the per-namespace children.
    #[arg(long, default_value_t = 0, hide = true)]
    first_index: u16,
}

pub fn parse_pair(s: &str) -> std::result::Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("expected X,Y (two numbers separated by a comma), got {s:?}"))?;
    let p = |x: &str| {
        x.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{x:?} is not a number"))
    };
    Ok((p(a)?, p(b)?))
}

pub fn sim_cmd(a: SimArgs) -> Result<ExitCode> {
    use adis_sim::{net, SimDrone, SimParams, Wind};
    use std::sync::Arc;
    anyhow::ensure!(a.drones >= 1, "--drones must be at least 1");
    anyhow::ensure!(
        (0.0..=100.0).contains(&a.battery),
        "--battery must be 0-100 %, got {}",
        a.battery
    );
    anyhow::ensure!(
        a.gusts.is_finite() && a.gusts >= 0.0,
        "--gusts must be >= 0, got {}",
        a.gusts
    );
    let mocap_key = match (&a.mocap_key, a.mocap_to.is_empty()) {
        (_, true) => None,
        (None, false) => anyhow::bail!("--mocap-to needs --mocap-key FILE (the lab key)"),
        (Some(p), false) => Some(navdata::link::LinkKey::from_file(p)?),
    };
    anyhow::ensure!(
        a.mocap_noise.is_finite() && a.mocap_noise >= 0.0,
        "--mocap-noise must be >= 0"
    );
    anyhow::ensure!(
        a.mocap_latency_ms.is_finite() && (0.0..=10_000.0).contains(&a.mocap_latency_ms),
        "--mocap-latency-ms must be 0 to 10000"
    );
    anyhow::ensure!(
        (0.0..1.0).contains(&a.mocap_loss),
        "--mocap-loss must be in [0, 1)"
    );
    anyhow::ensure!(
        a.mocap_camera_height.is_finite() && a.mocap_camera_height > 0.5,
        "--mocap-camera-height must be above 0.5 m"
    );
    if a.netns {
        return netns::run(&a);
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let clock = net::Clock::new(a.speed.get());
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let log: Arc<dyn Fn(String) + Send + Sync> = Arc::new(|l| eprintln!("{l}"));
        let mut tasks = Vec::new();
        let mut truths = Vec::new();
        let mut mocap_truths = Vec::new();
        let mut mocap_markers = Vec::new();
        eprintln!(
            "dynamics: {} profile (docs/protocol/sim.md, \"Profiles\")",
            a.profile.name()
        );
        for k in 0..a.drones {
            let index = a.first_index + k;
            let ip = if a.same_ip {
                a.ip
            } else {
                let v = u32::from(a.ip).checked_add(u32::from(k)).context("--ip + --drones overflows")?;
                std::net::Ipv4Addr::from(v)
            };
            let offset = a.port_offset + if a.same_ip { 10 * k } else { 0 };
            let ep = net::Endpoint::standard(ip.into(), offset);
            let bound = net::bind(ep).await?;
            let e = bound.endpoint;
            eprintln!(
                "drone {index}: navdata udp {ip}:{}, AT udp {ip}:{}, config tcp {ip}:{}, video tcp {ip}:{}, truth udp {ip}:{}",
                e.navdata_port, e.at_port, e.config_port, e.video_port, e.truth_port
            );
            let shift = if a.same_ip { 10 * k } else { 0 };
            let port = |given: Option<u16>, stock: u16| -> Result<u16> {
                given
                    .map_or(Some(stock + offset), |p| p.checked_add(shift))
                    .context("telnet/FTP port out of range")
            };
            let (tp, fp) = (port(a.telnet_port, 23)?, port(a.ftp_port, 21)?);
            match adis_sim::services::bind(ip.into(), tp, fp).await {
                Ok(s) => {
                    eprintln!("drone {index}: telnet tcp {}, FTP tcp {}", s.telnet_addr, s.ftp_addr);
                    let vfs = Arc::new(std::sync::Mutex::new(adis_sim::vfs::Vfs::drone()));
                    tokio::spawn(adis_sim::services::run(s, vfs, stop_rx.clone(), log.clone()));
                }
                // The stock ports need root: without it (and without --telnet-port/--ftp-port)
                // the drone flies without its telnet and FTP.
                Err(e) if a.telnet_port.is_none() && a.ftp_port.is_none() => {
                    eprintln!("drone {index}: no telnet or FTP: {:#} (--telnet-port/--ftp-port choose others)", anyhow::Error::from(e));
                }
                Err(e) => return Err(e.into()),
            }
            let wind = (a.wind.is_some() || a.gusts > 0.0).then(|| Wind {
                mean_world_m_s: a.wind.map_or([0.0; 3], |(x, y)| [x, y, 0.0]),
                gust_sigma_m_s: a.gusts,
                gust_tau_s: 2.0,
            });
            let params = SimParams {
                seed: a.seed + u64::from(index),
                start_position_world_m: [a.spacing * f64::from(index), 0.0],
                battery_percent: a.battery,
                wind,
                ..SimParams::of(a.profile)
            };
            let (truth_tx, truth_rx) = tokio::sync::watch::channel(None);
            truths.push(truth_rx);
            let stop = stop_rx.clone();
            let log = log.clone();
            let drone = SimDrone::new(params);
            let live = mocap_key.as_ref().map(|_| {
                let (tx, rx) = tokio::sync::watch::channel(drone.truth());
                mocap_truths.push(rx);
                mocap_markers.push((k + 1, [(a.spacing * f64::from(k)) as f32, 0.0]));
                tx
            });
            tasks.push(tokio::spawn(async move {
                let r = net::run_with_truth(drone, bound, clock, stop, log, live).await;
                let _ = truth_tx.send(r.as_ref().ok().map(|d| (d.truth(), d.counters())));
                r.map(|_| ())
            }));
        }
        if let Some(key) = mocap_key {
            let m = net::Mocap {
                to: a.mocap_to.clone(),
                key,
                markers: mocap_markers,
                camera_height_m: a.mocap_camera_height,
                noise_m: a.mocap_noise,
                latency_s: a.mocap_latency_ms * 1e-3,
                loss: a.mocap_loss,
                seed: a.seed + 1000,
                sender_id: 1,
            };
            eprintln!(
                "simulated cameras: markers {:?} (drone k carries marker k + 1), fixes to {:?}, noise {} m, latency {} ms, loss {:.0} %",
                m.markers.iter().map(|x| x.0).collect::<Vec<_>>(), a.mocap_to, a.mocap_noise, a.mocap_latency_ms, 100.0 * a.mocap_loss
            );
            let stop_m = stop_rx.clone();
            tokio::spawn(async move {
                let _ = net::mocap(m, clock, mocap_truths, stop_m).await;
            });
        }
        eprintln!("simulating {} drone(s) at {} real time; Ctrl-C stops", a.drones, a.speed);
        let status = a.status_every.nonzero();
        let end_us = a.duration.map(adis_common::units::Seconds::as_micros);
        let mut tick = tokio::time::interval(std::time::Duration::from_millis(100));
        let mut last_status = std::time::Instant::now();
        loop {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => { eprintln!("interrupted"); break; }
                _ = tick.tick() => {}
            }
            if end_us.is_some_and(|e| clock.now_us() >= e) {
                break;
            }
            if status.is_some_and(|e| last_status.elapsed() >= e) {
                eprintln!("[{:8.3} s] running", clock.now_us() as f64 * 1e-6);
                last_status = std::time::Instant::now();
            }
            if tasks.iter().any(|t| t.is_finished()) {
                break;
            }
        }
        let _ = stop_tx.send(true);
        for t in tasks {
            t.await.context("simulator task")??;
        }
        for (k, mut t) in (a.first_index..).zip(truths) {
            if let Some((truth, c)) = *t.borrow_and_update() {
                eprintln!(
                    "drone {k}: {} at ({:.2}, {:.2}, {:.2}) m, battery {:.0} %; {} AT commands, {} stale, {} malformed, {} navdata packets",
                    truth.control_state, truth.position_world_m[0], truth.position_world_m[1], truth.position_world_m[2],
                    truth.battery_percent, c.at_commands, c.stale, c.malformed, c.navdata_sent
                );
            }
        }
        Ok(ExitCode::SUCCESS)
    })
}
