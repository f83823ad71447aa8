//! Real sockets for simulated drones: what `adis sim` runs.
//!
//! Each drone listens exactly where a real one does: UDP navdata (5554), UDP AT commands
//! (5556), TCP configuration (5559) and TCP video (5555: PaVE-framed H.264 of a synthetic front
//! camera, [`super::video`], served by [`super::video_shell`]). Drones are told apart by address (loopback
//! aliases 127.0.0.x, which Linux routes without setup) or by a port offset.
//!
//! Ground truth: any datagram sent to a drone's truth port (default 5560) subscribes its sender
//! to one JSON object per 10 ms of simulated time ([`super::Truth`], documented in
//! docs/protocol/sim.md).

use super::drone::{SimDrone, SimEvent};
use navdata::packet::MAX_PACKET_LEN;
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::time::Duration;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::watch;
use tokio::time::Instant;

/// Where one simulated drone listens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Endpoint {
    /// Address to bind.
    pub ip: IpAddr,
    /// Navdata UDP port (5554 on a real drone).
    pub navdata_port: u16,
    /// AT command UDP port (5556).
    pub at_port: u16,
    /// Configuration TCP port (5559).
    pub config_port: u16,
    /// Video TCP port (5555).
    pub video_port: u16,
    /// Ground-truth UDP port.
    pub truth_port: u16,
}

impl Endpoint {
    /// The real drone's ports on `ip`, shifted by `offset`.
    pub fn standard(ip: IpAddr, offset: u16) -> Self {
        Endpoint {
            ip,
            navdata_port: 5554 + offset,
            at_port: 5556 + offset,
            config_port: 5559 + offset,
            video_port: 5555 + offset,
            truth_port: 5560 + offset,
        }
    }
}

/// The clock of a simulation run: real time times `speed` (1.0 = real time).
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    start: Instant,
    speed: f64,
}

impl Clock {
    /// Starts now.
    pub fn new(speed: f64) -> Self {
        Clock {
            start: Instant::now(),
            // The bounded factor of `adis_common::units::Speed` (1 if out of range): the
            // instants below stay within a few years of the start.
            speed: adis_common::units::Speed::new(speed).map_or(1.0, |s| s.get()),
        }
    }

    /// Simulated microseconds since the start.
    pub fn now_us(&self) -> u64 {
        (self.start.elapsed().as_secs_f64() * self.speed * 1e6) as u64
    }

    /// The wall-clock instant at which simulated time reaches `t_us`.
    pub fn instant_of(&self, t_us: u64) -> Instant {
        // Past a year of wall-clock time: a year (no simulation waits that long).
        let wall = Duration::try_from_secs_f64(t_us as f64 * 1e-6 / self.speed)
            .unwrap_or(Duration::MAX)
            .min(adis_common::units::Seconds::MAX.duration());
        self.start + wall
    }
}

/// The sockets of one drone, bound.
#[derive(Debug)]
pub struct Bound {
    nav: UdpSocket,
    at: UdpSocket,
    config: TcpListener,
    video: TcpListener,
    truth: UdpSocket,
    /// Where it listens (with the ports actually bound, if 0 was asked).
    pub endpoint: Endpoint,
}

/// Why the simulator's sockets failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NetError {
    /// A port of the drone's could not be bound (taken, or an address not on this machine).
    #[error("cannot bind the {what} port {addr}")]
    Bind {
        /// Which of the drone's ports.
        what: &'static str,
        /// The address asked for.
        addr: SocketAddr,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// Another socket operation failed.
    #[error("simulator socket")]
    Io(#[from] std::io::Error),
}

/// The simulator shell's results.
pub type Result<T> = std::result::Result<T, NetError>;

/// Binds every socket of `ep` (port 0 picks a free port).
pub async fn bind(ep: Endpoint) -> Result<Bound> {
    let sa = |p: u16| SocketAddr::new(ep.ip, p);
    let ctx = |what: &'static str, p: u16| {
        move |source| NetError::Bind {
            what,
            addr: sa(p),
            source,
        }
    };
    let nav = UdpSocket::bind(sa(ep.navdata_port))
        .await
        .map_err(ctx("navdata", ep.navdata_port))?;
    let at = UdpSocket::bind(sa(ep.at_port))
        .await
        .map_err(ctx("AT", ep.at_port))?;
    let config = TcpListener::bind(sa(ep.config_port))
        .await
        .map_err(ctx("config", ep.config_port))?;
    let video = TcpListener::bind(sa(ep.video_port))
        .await
        .map_err(ctx("video", ep.video_port))?;
    let truth = UdpSocket::bind(sa(ep.truth_port))
        .await
        .map_err(ctx("truth", ep.truth_port))?;
    let endpoint = Endpoint {
        ip: ep.ip,
        navdata_port: nav.local_addr()?.port(),
        at_port: at.local_addr()?.port(),
        config_port: config.local_addr()?.port(),
        video_port: video.local_addr()?.port(),
        truth_port: truth.local_addr()?.port(),
    };
    Ok(Bound {
        nav,
        at,
        config,
        video,
        truth,
        endpoint,
    })
}

/// Ground-truth period, simulated microseconds (100 Hz).
pub const TRUTH_PERIOD_US: u64 = 10_000;

/// Runs one drone until `stop` turns true. `log` receives one line per event.
pub async fn run(
    drone: SimDrone,
    sockets: Bound,
    clock: Clock,
    stop: watch::Receiver<bool>,
    log: Arc<dyn Fn(String) + Send + Sync>,
) -> Result<SimDrone> {
    run_with_truth(drone, sockets, clock, stop, log, None).await
}

/// [`run`], also publishing the ground truth after every step into `truth` (for [`mocap`]).
pub async fn run_with_truth(
    mut drone: SimDrone,
    sockets: Bound,
    clock: Clock,
    mut stop: watch::Receiver<bool>,
    log: Arc<dyn Fn(String) + Send + Sync>,
    truth_tx: Option<watch::Sender<super::Truth>>,
) -> Result<SimDrone> {
    let Bound {
        nav,
        at,
        config,
        video,
        truth,
        endpoint,
    } = sockets;
    let mut nav_client: Option<SocketAddr> = None;
    let mut truth_subs: Vec<SocketAddr> = Vec::new();
    let mut config_conns: Vec<TcpStream> = Vec::new();
    let (video_tx, video_rx) = watch::channel(super::video_shell::VideoInput {
        truth: drone.truth(),
        mode: super::video::VideoMode::from_config(drone.config()),
        delay_us: drone.params().video_delay_us,
    });
    let video_task = tokio::spawn(super::video_shell::serve(
        video,
        clock,
        video_rx,
        stop.clone(),
        Arc::clone(&log),
        endpoint.ip.to_string(),
    ));
    let mut pending_dump: Option<(Vec<u8>, u64)> = None;
    let mut next_truth_us = 0u64;
    let mut rx_nav = vec![0u8; 2048];
    let mut rx_at = vec![0u8; 65_536];
    let mut rx_truth = [0u8; 64];
    let mut out = vec![0u8; MAX_PACKET_LEN];
    let tag = endpoint.ip.to_string();

    loop {
        let mut deadline = drone.next_deadline_us();
        if !truth_subs.is_empty() {
            deadline = deadline.min(next_truth_us);
        }
        let wake = clock.instant_of(deadline);
        tokio::select! {
            _ = stop.changed() => {
                if *stop.borrow() { break; }
            }
            r = nav.recv_from(&mut rx_nav) => {
                if let Ok((_, from)) = r {
                    drone.on_navdata_wakeup(clock.now_us());
                    if nav_client != Some(from) {
                        log(format!("[{tag} {:8.3} s] navdata to {from}", drone.now_us() as f64 * 1e-6));
                    }
                    nav_client = Some(from);
                }
            }
            r = at.recv_from(&mut rx_at) => {
                if let Ok((n, _)) = r {
                    drone.on_at_datagram(clock.now_us(), rx_at.get(..n).unwrap_or(&[]));
                }
            }
            r = truth.recv_from(&mut rx_truth) => {
                if let Ok((_, from)) = r {
                    if !truth_subs.contains(&from) {
                        log(format!("[{tag}] ground truth to {from}"));
                        truth_subs.push(from);
                    }
                }
            }
            r = config.accept() => {
                if let Ok((s, from)) = r {
                    log(format!("[{tag}] config connection from {from}"));
                    config_conns.push(s);
                }
            }
            _ = tokio::time::sleep_until(wake) => {}
        }
        let now = clock.now_us();
        while let Some(n) = drone.poll_navdata(now, &mut out) {
            if let Some(to) = nav_client {
                let _ = nav.send_to(out.get(..n).unwrap_or(&[]), to).await;
            }
        }
        if let Some(dump) = drone.take_config_dump() {
            pending_dump = Some((dump, now));
        }
        // The dump goes to the connected config clients; if none is connected yet, to the first
        // that connects within 2 s (clients often send AT*CTRL=4 before connecting).
        if let Some((dump, since)) = &pending_dump {
            if !config_conns.is_empty() {
                let mut alive = Vec::new();
                for mut c in config_conns.drain(..) {
                    if c.write_all(dump).await.is_ok() {
                        alive.push(c);
                    }
                }
                config_conns = alive;
                pending_dump = None;
            } else if now.saturating_sub(*since) > 2_000_000 {
                pending_dump = None;
            }
        }
        if !truth_subs.is_empty() && now >= next_truth_us {
            let json = serde_json::to_vec(&drone.truth()).unwrap_or_default();
            for s in &truth_subs {
                let _ = truth.send_to(&json, *s).await;
            }
            next_truth_us = now - now % TRUTH_PERIOD_US + TRUTH_PERIOD_US;
        }
        if let Some(tx) = &truth_tx {
            let _ = tx.send(drone.truth());
        }
        video_tx.send_replace(super::video_shell::VideoInput {
            truth: drone.truth(),
            mode: super::video::VideoMode::from_config(drone.config()),
            delay_us: drone.params().video_delay_us,
        });
        let t = drone.now_us() as f64 * 1e-6;
        let events: Vec<SimEvent> = drone.drain_events().collect();
        for e in events {
            log(format!("[{tag} {t:8.3} s] {e}"));
        }
    }
    // The video task ends on the same `stop` (aborting its writers); a second at most.
    let _ = tokio::time::timeout(Duration::from_secs(1), video_task).await;
    Ok(drone)
}

/// A stand-in for the localization system: position fixes of the drones' markers made from the
/// ground truth the way ceiling cameras see them, one `PositionFix` datagram per 30 Hz frame
/// for all the drones (as a localization server sends them), sealed on the ADIS link.
#[derive(Debug, Clone)]
pub struct Mocap {
    /// Where to send the fixes (the drones' firmware, controllers). Each address gets one
    /// datagram per drone per frame, addressed to link receiver id = the drone's marker id
    /// (the lab's convention: drone `k` has id and marker `k + 1`).
    pub to: Vec<SocketAddr>,
    /// The lab key.
    pub key: navdata::link::LinkKey,
    /// Per drone: its marker id and the floor point under the camera that sees it, m.
    pub markers: Vec<(u16, [f32; 2])>,
    /// Camera height above the floor, m (eq. 8's H).
    pub camera_height_m: f32,
    /// Position noise (standard deviation), m.
    pub noise_m: f64,
    /// Latency from the camera to the datagram, s.
    pub latency_s: f64,
    /// Fraction of datagrams lost.
    pub loss: f64,
    /// Seed of the noise and the losses.
    pub seed: u64,
    /// Link sender id (1: the localization server).
    pub sender_id: u16,
}

/// Frames of [`Mocap`] in flight (its latency) at most; older ones are dropped.
pub const MOCAP_QUEUE: usize = 64;
/// (address, drone) pairs [`Mocap`] holds link sessions with at most.
pub const MOCAP_DESTINATIONS: usize = 64;

/// The decisions of [`mocap`], sans-IO: a frame every 33 333 us of simulated time, the noise,
/// the losses, the latency queue and the sealing. [`mocap`] drives it from its clock and
/// sockets; a test drives it on a manual clock.
#[derive(Debug)]
pub struct MocapCore {
    m: Mocap,
    rng: adis_common::rng::Rng,
    endpoint: navdata::link::session::Endpoint<4, MOCAP_DESTINATIONS>,
    queue: std::collections::VecDeque<(u64, navdata::link::Message)>,
    next_frame_us: u64,
    latency_us: u64,
    frames: u64,
    lost: u64,
}

impl MocapCore {
    /// Period of the frames, simulated us (30 Hz).
    pub const FRAME_US: u64 = 33_333;

    /// A camera system whose first frame is at simulated time 0; `link_seed` seeds its link
    /// endpoint (a new run each time: `navdata::link::os_seed`).
    pub fn new(m: Mocap, link_seed: [u8; 32]) -> MocapCore {
        MocapCore {
            rng: adis_common::rng::Rng::new(m.seed),
            endpoint: navdata::link::session::Endpoint::new(m.key.clone(), m.sender_id, link_seed),
            queue: std::collections::VecDeque::new(),
            next_frame_us: 0,
            latency_us: (m.latency_s.max(0.0) * 1e6) as u64,
            frames: 0,
            lost: 0,
            m,
        }
    }

    /// Where the datagrams go.
    pub fn destinations(&self) -> &[SocketAddr] {
        &self.m.to
    }

    /// When [`MocapCore::poll`] has something to do next, simulated us.
    pub fn next_deadline_us(&self) -> u64 {
        self.queue
            .front()
            .map_or(self.next_frame_us, |(d, _)| (*d).min(self.next_frame_us))
    }

    /// Frames taken so far, and how many of them were lost.
    pub fn counts(&self) -> (u64, u64) {
        (self.frames, self.lost)
    }

    /// A datagram that came back to the camera system's socket (the drones' `Welcome`s and
    /// `Refused`s) at simulated time `now_us`.
    pub fn receive(&mut self, datagram: &[u8], now_us: u64) {
        let mut out = [0u8; navdata::link::MAX_DATAGRAM];
        let _ = self.endpoint.receive(datagram, now_us, &mut out);
    }

    /// The link counters of the camera system.
    pub fn link_counters(&self) -> navdata::link::session::Counters {
        *self.endpoint.counters()
    }

    /// At simulated time `now_us`, with the drones' true states (in the order of
    /// [`Mocap::markers`]): takes the frames due, and returns the datagrams whose latency has
    /// passed, sealed for each destination and drone (or the `Hello`s that ask for sessions),
    /// with where each goes.
    pub fn poll(&mut self, now_us: u64, truths: &[super::Truth]) -> Vec<(SocketAddr, Vec<u8>)> {
        use navdata::link::{self, MarkerFix, Message, PositionFix};
        while now_us >= self.next_frame_us {
            let t_frame = self.next_frame_us;
            self.next_frame_us += Self::FRAME_US;
            self.frames += 1;
            let mut markers = heapless::Vec::new();
            for (t, (id, c)) in truths.iter().zip(&self.m.markers) {
                let [x, y, z] = t.position_world_m;
                let h = f64::from(self.m.camera_height_m);
                let floor = [f64::from(c[0]), f64::from(c[1])];
                // A marker within 5 cm of the camera is seen as if 5 cm below it.
                let p = adis_common::height::apparent([x, y], z.min(h - 0.05), h, floor)
                    .unwrap_or([x, y]);
                let _ = markers.push(MarkerFix {
                    marker_id: *id,
                    timestamp_us: t_frame,
                    position_world_m: [
                        (p[0] + self.rng.gauss(self.m.noise_m)) as f32,
                        (p[1] + self.rng.gauss(self.m.noise_m)) as f32,
                        0.0,
                    ],
                    velocity_world_m_s: [
                        t.velocity_world_m_s[0] as f32,
                        t.velocity_world_m_s[1] as f32,
                        f32::NAN,
                    ],
                    quality: 1.0,
                    camera_id: 0,
                    camera_height_m: self.m.camera_height_m,
                    camera_floor_point_m: *c,
                });
            }
            if self.rng.uniform() < self.m.loss {
                self.lost += 1;
                continue;
            }
            if self.queue.len() >= MOCAP_QUEUE {
                self.queue.pop_front();
            }
            self.queue.push_back((
                t_frame + self.latency_us,
                Message::PositionFix(PositionFix { markers }),
            ));
        }
        let mut due = Vec::new();
        let mut d = [0u8; link::MAX_DATAGRAM];
        while self.queue.front().is_some_and(|(d, _)| *d <= now_us) {
            let Some((_, msg)) = self.queue.pop_front() else {
                break;
            };
            for to in &self.m.to {
                for (drone, _) in &self.m.markers {
                    if let Ok(sent) = self.endpoint.send(*to, *drone, &msg, now_us, &mut d) {
                        if let Some(n) = sent.bytes() {
                            due.push((*to, d.get(..n).unwrap_or(&[]).to_vec()));
                        }
                    }
                }
            }
        }
        due
    }
}

/// Sends 30 Hz fixes (simulated time) from the drones' `truths` (in the order of
/// [`Mocap::markers`]) until `stop`: each marker is seen where the floor homography of a camera
/// at `camera_height_m` puts it (eq. 8 in reverse), with noise, latency and loss, so the
/// firmware's height correction is exercised ([`MocapCore`] decides, this sends).
pub async fn mocap(
    m: Mocap,
    clock: Clock,
    truths: Vec<watch::Receiver<super::Truth>>,
    mut stop: watch::Receiver<bool>,
) -> Result<()> {
    let sock = UdpSocket::bind("0.0.0.0:0").await?;
    let mut core = MocapCore::new(m, navdata::link::os_seed()?);
    let mut buf = vec![0u8; 2048];
    loop {
        let now = clock.now_us();
        let due = core.next_deadline_us();
        tokio::select! {
            _ = stop.changed() => if *stop.borrow() { return Ok(()); },
            _ = tokio::time::sleep_until(clock.instant_of(due.max(now))) => {}
            r = sock.recv_from(&mut buf) => {
                if let Ok((n, _)) = r {
                    core.receive(buf.get(..n).unwrap_or(&[]), clock.now_us());
                }
                continue;
            }
        }
        let now = clock.now_us();
        let t: Vec<super::Truth> = truths.iter().map(|rx| *rx.borrow()).collect();
        for (to, d) in core.poll(now, &t) {
            let _ = sock.send_to(&d, to).await;
        }
    }
}
