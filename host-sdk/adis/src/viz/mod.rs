//! The dashboard (`adis viz`, and part of `adis demo`): a web page served by the host that
//! shows the lab live and steers the drones' onboard controllers (docs/dashboard.md).
//!
//! - **In**: position fixes as a subscriber of `adis localize` (the lab file's
//!   `[server] subscribers`), telemetry from each drone's firmware on the link's telemetry port
//!   (5571; the firmware's `telemetry_to`), and the lab layout (camera footprints, overlap
//!   zones, drones) from the lab file. Every datagram is checked by [`link::Receiver`] (MAC,
//!   replays); a bad one is counted, never shown.
//! - **Out**: the page (one embedded HTML file, vanilla JS and canvas), `GET /api/layout`,
//!   `GET /api/state` (a JSON snapshot), `GET /events` (the same snapshot as Server-Sent
//!   Events, 15 a second) and `POST /api/command` (`{"drone": 1, "command": "takeoff"}`, the
//!   words of `adis command`), which goes to the drone through
//!   [`navdata::reliable::CommandSender`]: retried until acknowledged, an emergency as several
//!   copies at once. The answer waits for the acknowledgement (or the sender's deadline).
//!
//! HTTP is the one server of [`http`] (shared with the camera node): one request per
//! connection, bounded sizes, times and connections, a Host allow-list; `/events` is a
//! latest-value broadcast that drops viewers who do not read (docs/security.md).

use crate::command::CommandResult;
use crate::http;
use adis_flightlog::Tap;
use adis_localize::config::Lab;
use anyhow::{Context, Result};
use navdata::link::session::Delivery;
use navdata::link::{self, Action, LinkKey, Message, Telemetry};
use navdata::reliable::{CommandSender, Poll, RetryPolicy};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::{mpsc, oneshot, watch};

/// The page.
pub const INDEX_HTML: &str = include_str!("index.html");

/// Default link sender id of a dashboard (host tools are 0x8000 and up).
pub const DEFAULT_SENDER_ID: u16 = 0x8100;

/// Events per second on `/events`.
pub const EVENT_RATE_HZ: f64 = 15.0;

/// A marker not refreshed for this long leaves the map.
const MARKER_TIMEOUT: Duration = Duration::from_millis(1500);

/// Commands remembered for the page's command log.
const COMMAND_LOG: usize = 30;

/// A camera as the map draws it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CameraShape {
    /// Its id.
    pub id: u16,
    /// Its floor footprint, counter-clockwise, metres.
    pub footprint_m: Vec<[f64; 2]>,
    /// The floor point under it, metres.
    pub floor_point_m: [f64; 2],
    /// Its height, metres.
    pub height_m: f64,
}

/// An overlap zone as the map draws it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ZoneShape {
    /// The two cameras' ids.
    pub cameras: [u16; 2],
    /// The zone, counter-clockwise, metres.
    pub polygon_m: Vec<[f64; 2]>,
}

/// A drone the dashboard steers.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DroneEntry {
    /// Its id (telemetry `drone_id`).
    pub id: u16,
    /// The markers it carries.
    pub markers: Vec<u16>,
    /// Where its firmware takes commands.
    pub commands_to: SocketAddr,
}

/// What `/api/layout` answers: the static part of the page.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Layout {
    /// Cameras.
    pub cameras: Vec<CameraShape>,
    /// Overlap zones.
    pub zones: Vec<ZoneShape>,
    /// Drones.
    pub drones: Vec<DroneEntry>,
    /// A title for the page.
    pub title: String,
    /// The lab's flight volume: set-points outside it are refused before they are sent
    /// (`refused: OutsideFlightVolume`, as the drone would answer); none: every one is sent.
    pub flight_volume: Option<VolumeShape>,
}

/// A flight volume for the page and the command path (world m).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct VolumeShape {
    /// Smallest x.
    pub x_min_m: f32,
    /// Largest x.
    pub x_max_m: f32,
    /// Smallest y.
    pub y_min_m: f32,
    /// Largest y.
    pub y_max_m: f32,
    /// Lowest set-point.
    pub z_min_m: f32,
    /// Highest set-point.
    pub z_max_m: f32,
}

impl From<adis_common::volume::FlightVolume> for VolumeShape {
    fn from(v: adis_common::volume::FlightVolume) -> Self {
        VolumeShape {
            x_min_m: v.x_min_m,
            x_max_m: v.x_max_m,
            y_min_m: v.y_min_m,
            y_max_m: v.y_max_m,
            z_min_m: v.z_min_m,
            z_max_m: v.z_max_m,
        }
    }
}

impl From<VolumeShape> for adis_common::volume::FlightVolume {
    fn from(v: VolumeShape) -> Self {
        adis_common::volume::FlightVolume {
            x_min_m: v.x_min_m,
            x_max_m: v.x_max_m,
            y_min_m: v.y_min_m,
            y_max_m: v.y_max_m,
            z_min_m: v.z_min_m,
            z_max_m: v.z_max_m,
        }
    }
}

/// The layout of a lab file: footprints and zones as the localization server computes them,
/// drones with their command address (the IP of their `fixes_to`, the link's command port,
/// unless `commands` names another for that drone id), the lab's flight volume
/// ([`Lab::volume`]).
pub fn layout_of(lab: &Lab, commands: &HashMap<u16, SocketAddr>, title: &str) -> Layout {
    let pipeline = adis_localize::pipeline::Pipeline::for_lab(lab);
    let fusion = pipeline.fusion();
    let cameras = fusion
        .cameras()
        .iter()
        .map(|c| CameraShape {
            id: c.camera_id,
            footprint_m: c.footprint.vertices_m.clone(),
            floor_point_m: c.floor_point_m,
            height_m: c.height_m,
        })
        .collect();
    let id_of = |i: usize| fusion.cameras().get(i).map_or(0, |c| c.camera_id);
    let zones = fusion
        .zones()
        .iter()
        .map(|z| ZoneShape {
            cameras: [id_of(z.cameras.0), id_of(z.cameras.1)],
            polygon_m: z.polygon.vertices_m.clone(),
        })
        .collect();
    let drones = lab
        .drones
        .iter()
        .map(|d| DroneEntry {
            id: d.id,
            markers: d.markers.clone(),
            commands_to: commands
                .get(&d.id)
                .copied()
                .unwrap_or_else(|| SocketAddr::new(d.fixes_to.ip(), link::COMMAND_PORT)),
        })
        .collect();
    Layout {
        cameras,
        zones,
        drones,
        title: title.to_string(),
        flight_volume: Some(lab.volume().into()),
    }
}

/// How the dashboard runs.
#[derive(Debug, Clone)]
pub struct VizConfig {
    /// The web server's address (port 0: any free port).
    pub http: SocketAddr,
    /// Where fixes arrive (a subscriber address of the lab file).
    pub fixes_listen: SocketAddr,
    /// Where telemetry arrives (the drones' `telemetry_to`).
    pub telemetry_listen: SocketAddr,
    /// The lab key.
    pub key: LinkKey,
    /// This dashboard's link sender id.
    pub sender_id: u16,
    /// Cameras, zones, drones.
    pub layout: Layout,
    /// Retries and deadlines of commands.
    pub policy: RetryPolicy,
    /// Host names the web server answers for besides its addresses and localhost
    /// (`adis viz --allow-host`; any other `Host` is refused, 421: DNS rebinding).
    pub allowed_hosts: Vec<String>,
    /// The flight log: every fix and telemetry message received, every command datagram sent
    /// (retries included, each with its own sequence number) and every answer
    /// ([`Tap::none`]: no log).
    pub tap: Tap,
}

#[derive(Debug, Clone, Serialize)]
struct MarkerLive {
    id: u16,
    position_m: [f32; 2],
    velocity_m_s: [f32; 2],
    quality: f32,
    camera_id: u16,
    #[serde(skip)]
    received: Option<Instant>,
}

#[derive(Debug, Clone, Serialize)]
struct DroneLive {
    id: u16,
    telemetry: Option<Telemetry>,
    #[serde(skip)]
    received: Option<Instant>,
    telemetry_age_ms: Option<u64>,
    telemetry_count: u64,
    /// The controllers the drone's firmware has, as its telemetry last listed them.
    controllers: Vec<String>,
}

/// One command of the log.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CommandRecord {
    /// Link command id.
    pub id: u32,
    /// Drone id.
    pub drone: u16,
    /// The words, as typed.
    pub command: String,
    /// `pending`, `ok`, `refused: REASON` or `no ack`.
    pub result: CommandResult,
    /// Datagrams sent.
    pub attempts: u32,
    /// Submission to ack, ms.
    pub after_ms: Option<f64>,
}

/// Datagram counters.
#[derive(Debug, Clone, Default, Serialize)]
pub struct VizCounters {
    /// Fix datagrams accepted.
    pub fix_datagrams: u64,
    /// Telemetry datagrams accepted.
    pub telemetry_datagrams: u64,
    /// Datagrams refused (bad MAC, replays, malformed, wrong kind).
    pub refused: u64,
    /// Event streams open now.
    pub event_streams: u64,
    /// Drones whose command link session is open (the dashboard asks each for one at start,
    /// and again whenever one is lost: a command then goes at once).
    pub command_sessions: u64,
    /// Event streams closed because their viewer did not read.
    pub event_streams_dropped: u64,
    /// HTTP connections that had not sent their request, closed to make room for new ones.
    pub http_evicted: u64,
    /// HTTP connections answered 503 (every slot busy).
    pub http_refused_busy: u64,
}

#[derive(Debug)]
struct Live {
    start: Instant,
    markers: HashMap<u16, MarkerLive>,
    drones: BTreeMap<u16, DroneLive>,
    commands: VecDeque<CommandRecord>,
    counters: VizCounters,
}

impl Live {
    fn snapshot(&mut self) -> serde_json::Value {
        let now = Instant::now();
        self.markers.retain(|_, m| {
            m.received
                .is_some_and(|r| now.duration_since(r) < MARKER_TIMEOUT)
        });
        let mut markers: Vec<&MarkerLive> = self.markers.values().collect();
        markers.sort_by_key(|m| m.id);
        for d in self.drones.values_mut() {
            d.telemetry_age_ms = d.received.map(|r| now.duration_since(r).as_millis() as u64);
        }
        serde_json::json!({
            "t_s": now.duration_since(self.start).as_secs_f64(),
            "markers": markers,
            "drones": self.drones.values().collect::<Vec<_>>(),
            "commands": self.commands,
            "counters": self.counters,
        })
    }
}

/// A command for a drone, from the page or from Rust (`adis demo`).
#[derive(Debug)]
pub struct CommandRequest {
    /// Drone id.
    pub drone: u16,
    /// What to do.
    pub action: Action,
    /// The words, for the log.
    pub text: String,
    /// Gets the final record (acked, refused or timed out).
    pub reply: Option<oneshot::Sender<CommandRecord>>,
}

/// A handle to a running dashboard's command path, for programs that steer the drones the way
/// the page does.
#[derive(Debug, Clone)]
pub struct Commander {
    tx: mpsc::Sender<CommandRequest>,
}

impl Commander {
    /// Sends `words` (as `adis command` takes them) to `drone` and waits for the outcome.
    pub async fn send(&self, drone: u16, words: &str) -> Result<CommandRecord> {
        let parts: Vec<&str> = words.split_whitespace().collect();
        let action = crate::command::parse_action(&parts).map_err(|e| anyhow::anyhow!(e))?;
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(CommandRequest {
                drone,
                action,
                text: parts.join(" "),
                reply: Some(reply),
            })
            .await
            .map_err(|_| anyhow::anyhow!("the dashboard has stopped"))?;
        rx.await
            .map_err(|_| anyhow::anyhow!("the dashboard has stopped"))
    }

    /// Sends `action` (logged as `text`) to `drone` and waits for the outcome.
    pub async fn send_action(
        &self,
        drone: u16,
        action: Action,
        text: &str,
    ) -> Result<CommandRecord> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(CommandRequest {
                drone,
                action,
                text: text.to_string(),
                reply: Some(reply),
            })
            .await
            .map_err(|_| anyhow::anyhow!("the command path has stopped"))?;
        rx.await
            .map_err(|_| anyhow::anyhow!("the command path has stopped"))
    }
}

/// The dashboard's command path alone (no web server, no fix or telemetry socket): reliable
/// link commands to `cfg`'s drones (acknowledged, retried, emergencies as several copies;
/// set-points outside the layout's flight volume refused), for programs that steer drones
/// without the page (`adis ros2`). Ends when `stop` turns true.
pub async fn spawn_commander(
    cfg: VizConfig,
    stop: watch::Receiver<bool>,
) -> Result<(Commander, tokio::task::JoinHandle<()>)> {
    let commands = UdpSocket::bind("0.0.0.0:0")
        .await
        .context("cannot open the command socket")?;
    let live = Arc::new(Mutex::new(Live {
        start: Instant::now(),
        markers: HashMap::new(),
        drones: BTreeMap::new(),
        commands: VecDeque::new(),
        counters: VizCounters::default(),
    }));
    let (tx, rx) = mpsc::channel(64);
    let task = tokio::spawn(command_loop(commands, cfg, rx, live, stop));
    Ok((Commander { tx }, task))
}

/// A dashboard with its sockets bound, not yet serving.
#[derive(Debug)]
pub struct Viz {
    cfg: VizConfig,
    http: TcpListener,
    fixes: UdpSocket,
    telemetry: UdpSocket,
    commands: UdpSocket,
    live: Arc<Mutex<Live>>,
    cmd_tx: mpsc::Sender<CommandRequest>,
    cmd_rx: mpsc::Receiver<CommandRequest>,
}

/// Binds the web server and the link sockets of `cfg` (a taken port is reported here).
pub async fn bind(cfg: VizConfig) -> Result<Viz> {
    let http = TcpListener::bind(cfg.http)
        .await
        .with_context(|| format!("cannot listen for HTTP on {}", cfg.http))?;
    let fixes = UdpSocket::bind(cfg.fixes_listen)
        .await
        .with_context(|| format!("cannot bind the fix subscriber socket {}", cfg.fixes_listen))?;
    let telemetry = UdpSocket::bind(cfg.telemetry_listen)
        .await
        .with_context(|| format!("cannot bind the telemetry socket {}", cfg.telemetry_listen))?;
    let commands = UdpSocket::bind("0.0.0.0:0")
        .await
        .context("cannot open the command socket")?;
    let mut drones = BTreeMap::new();
    for d in &cfg.layout.drones {
        drones.insert(
            d.id,
            DroneLive {
                id: d.id,
                telemetry: None,
                received: None,
                telemetry_age_ms: None,
                telemetry_count: 0,
                controllers: Vec::new(),
            },
        );
    }
    let live = Arc::new(Mutex::new(Live {
        start: Instant::now(),
        markers: HashMap::new(),
        drones,
        commands: VecDeque::new(),
        counters: VizCounters::default(),
    }));
    let (cmd_tx, cmd_rx) = mpsc::channel(64);
    Ok(Viz {
        cfg,
        http,
        fixes,
        telemetry,
        commands,
        live,
        cmd_tx,
        cmd_rx,
    })
}

impl Viz {
    /// The address the web server listens on.
    pub fn http_addr(&self) -> Result<SocketAddr> {
        Ok(self.http.local_addr()?)
    }

    /// The page's URL.
    pub fn url(&self) -> Result<String> {
        let a = self.http_addr()?;
        let host = if a.ip().is_unspecified() {
            "127.0.0.1".to_string()
        } else {
            a.ip().to_string()
        };
        Ok(format!("http://{host}:{}/", a.port()))
    }

    /// A handle to send commands as the page does.
    pub fn commander(&self) -> Commander {
        Commander {
            tx: self.cmd_tx.clone(),
        }
    }

    /// Serves until `stop` turns true.
    pub async fn run(self, stop: watch::Receiver<bool>) -> Result<()> {
        let Viz {
            cfg,
            http,
            fixes,
            telemetry,
            commands,
            live,
            cmd_tx,
            cmd_rx,
        } = self;
        let layout_json = Arc::new(serde_json::to_string(&cfg.layout)?);
        let drone_ids: Arc<Vec<u16>> = Arc::new(cfg.layout.drones.iter().map(|d| d.id).collect());
        let rx_task = tokio::spawn(receive_link(
            fixes,
            telemetry,
            cfg.key.clone(),
            cfg.sender_id,
            live.clone(),
            cfg.tap.clone(),
        ));
        let cmd_task = tokio::spawn(command_loop(
            commands,
            cfg.clone(),
            cmd_rx,
            live.clone(),
            stop.clone(),
        ));
        let server = http::Server::new(&http, &cfg.allowed_hosts, http::ErrorStyle::Json);
        let (events_tx, events_rx) = watch::channel(None);
        let events_task = tokio::spawn(publish_events(
            events_tx,
            live.clone(),
            server.stats.clone(),
        ));
        let ctx = Ctx {
            live: live.clone(),
            layout_json: layout_json.clone(),
            drone_ids: drone_ids.clone(),
            cmd_tx: cmd_tx.clone(),
            events: events_rx,
            stats: server.stats.clone(),
        };
        server
            .serve(http, stop.clone(), move |req| handle(req, ctx.clone()))
            .await;
        events_task.abort();
        rx_task.abort();
        let _ = cmd_task.await;
        Ok(())
    }
}

#[derive(Debug, Clone)]
struct Ctx {
    live: Arc<Mutex<Live>>,
    layout_json: Arc<String>,
    drone_ids: Arc<Vec<u16>>,
    cmd_tx: mpsc::Sender<CommandRequest>,
    /// The latest `/events` chunk.
    events: watch::Receiver<Option<Arc<Vec<u8>>>>,
    stats: Arc<http::ServerStats>,
}

fn lock(live: &Mutex<Live>) -> std::sync::MutexGuard<'_, Live> {
    live.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn snapshot(live: &Mutex<Live>, stats: &http::ServerStats) -> serde_json::Value {
    use std::sync::atomic::Ordering::Relaxed;
    let mut l = lock(live);
    l.counters.event_streams = stats.streams() as u64;
    l.counters.event_streams_dropped = stats.streams_dropped.load(Relaxed);
    l.counters.http_evicted = stats.evicted.load(Relaxed);
    l.counters.http_refused_busy = stats.refused_busy.load(Relaxed);
    l.snapshot()
}

/// Answers one request (the server has checked its size, time and Host).
async fn handle(req: http::Request, ctx: Ctx) -> http::Reply {
    use http::Reply;
    match (req.method.as_str(), req.path.as_str()) {
        ("GET", "/" | "/index.html") => Reply::Full {
            status: 200,
            content_type: "text/html; charset=utf-8",
            body: INDEX_HTML.as_bytes().to_vec(),
        },
        ("GET", "/api/layout") => Reply::json(200, ctx.layout_json.as_bytes().to_vec()),
        ("GET", "/api/state") => Reply::json(
            200,
            snapshot(&ctx.live, &ctx.stats).to_string().into_bytes(),
        ),
        ("GET", "/events") => Reply::Stream {
            content_type: "text/event-stream",
            chunks: ctx.events.clone(),
        },
        ("POST", "/api/command") if req.cross_origin() => {
            Reply::json_error(403, "commands from another site's page are refused")
        }
        ("POST", "/api/command") if !req.is_json() => {
            Reply::json_error(415, "send the command as Content-Type: application/json")
        }
        ("POST", "/api/command") => {
            let (status, body) = command_request(&req.body, &ctx).await;
            Reply::json(status, body.to_string().into_bytes())
        }
        (_, "/" | "/index.html" | "/api/layout" | "/api/state" | "/events" | "/api/command") => {
            Reply::json_error(405, &format!("{} not allowed on {}", req.method, req.path))
        }
        _ => Reply::json_error(404, &format!("no such page: {}", req.path)),
    }
}

/// The `/events` producer: the snapshot, [`EVENT_RATE_HZ`] times a second while someone
/// watches, serialized once for every stream.
async fn publish_events(
    tx: watch::Sender<Option<Arc<Vec<u8>>>>,
    live: Arc<Mutex<Live>>,
    stats: Arc<http::ServerStats>,
) {
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / EVENT_RATE_HZ));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tick.tick().await;
        if tx.receiver_count() > 1 {
            let json = snapshot(&live, &stats).to_string();
            tx.send_replace(Some(Arc::new(http::sse_event(&json))));
        }
    }
}

/// The body of `POST /api/command`: `{"drone": ID, "command": "WORDS"}`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct CommandBody {
    drone: u16,
    command: String,
}

async fn command_request(body: &[u8], ctx: &Ctx) -> (u16, serde_json::Value) {
    let err = |status: u16, msg: String| (status, serde_json::json!({ "error": msg }));
    let parsed: CommandBody = match serde_json::from_slice(body) {
        Ok(b) => b,
        Err(e) => {
            return err(
                400,
                format!("expected {{\"drone\": ID, \"command\": \"WORDS\"}}: {e}"),
            )
        }
    };
    if !ctx.drone_ids.contains(&parsed.drone) {
        return err(
            404,
            format!(
                "no drone {} in this lab (drones: {:?})",
                parsed.drone, ctx.drone_ids
            ),
        );
    }
    let words: Vec<&str> = parsed.command.split_whitespace().collect();
    let action = match crate::command::parse_action(&words) {
        Ok(a) => a,
        Err(e) => return err(400, e),
    };
    let (reply, rx) = oneshot::channel();
    let req = CommandRequest {
        drone: parsed.drone,
        action,
        text: words.join(" "),
        reply: Some(reply),
    };
    if ctx.cmd_tx.send(req).await.is_err() {
        return err(503, "the dashboard is stopping".into());
    }
    match rx.await {
        Ok(rec) => {
            let status = if rec.result == CommandResult::NoAck {
                504
            } else {
                200
            };
            (
                status,
                serde_json::to_value(&rec).unwrap_or(serde_json::Value::Null),
            )
        }
        Err(_) => err(503, "the dashboard is stopping".into()),
    }
}

/// Receives fixes and telemetry into `live`.
async fn receive_link(
    fixes: UdpSocket,
    telemetry: UdpSocket,
    key: LinkKey,
    sender_id: u16,
    live: Arc<Mutex<Live>>,
    tap: Tap,
) {
    // A link party per socket: the server's session with the fix socket, the drones' with
    // the telemetry socket.
    let (Ok(mut fix_ep), Ok(mut tel_ep)) = (
        crate::link_io::endpoint(&key, sender_id),
        crate::link_io::endpoint(&key, sender_id),
    ) else {
        eprintln!("viz: cannot read /dev/urandom for the link: no fixes or telemetry");
        return;
    };
    let start = Instant::now();
    let mut b1 = vec![0u8; 2048];
    let mut b2 = vec![0u8; 2048];
    let mut answer = vec![0u8; link::MAX_DATAGRAM];
    loop {
        tokio::select! {
            r = fixes.recv_from(&mut b1) => {
                let Ok((n, from)) = r else { continue };
                let now = Instant::now();
                let got = fix_ep.receive(b1.get(..n).unwrap_or(&[]), start.elapsed().as_micros() as u64, &mut answer);
                if let Some(a) = got.answer {
                    let _ = fixes.send_to(answer.get(..a).unwrap_or(&[]), from).await;
                }
                let mut l = lock(&live);
                match got.outcome {
                    Ok(Delivery::Control(_)) => {}
                    Ok(Delivery::Data(h, Message::PositionFix(f))) => {
                        l.counters.fix_datagrams += 1;
                        if tap.is_recording() {
                            tap.link_owned(&h, Message::PositionFix(f.clone()));
                        }
                        for m in &f.markers {
                            l.markers.insert(m.marker_id, MarkerLive {
                                id: m.marker_id,
                                position_m: [m.position_world_m[0], m.position_world_m[1]],
                                velocity_m_s: [m.velocity_world_m_s[0], m.velocity_world_m_s[1]],
                                quality: m.quality,
                                camera_id: m.camera_id,
                                received: Some(now),
                            });
                        }
                    }
                    _ => l.counters.refused += 1,
                }
            }
            r = telemetry.recv_from(&mut b2) => {
                let Ok((n, from)) = r else { continue };
                let now = Instant::now();
                let got = tel_ep.receive(b2.get(..n).unwrap_or(&[]), start.elapsed().as_micros() as u64, &mut answer);
                if let Some(a) = got.answer {
                    let _ = telemetry.send_to(answer.get(..a).unwrap_or(&[]), from).await;
                }
                let mut l = lock(&live);
                match got.outcome {
                    Ok(Delivery::Control(_)) => {}
                    Ok(Delivery::Data(h, Message::Telemetry(t))) => {
                        l.counters.telemetry_datagrams += 1;
                        if tap.is_recording() {
                            tap.link_owned(&h, Message::Telemetry(t.clone()));
                        }
                        let d = l.drones.entry(t.drone_id).or_insert_with(|| DroneLive {
                            id: t.drone_id,
                            telemetry: None,
                            received: None,
                            telemetry_age_ms: None,
                            telemetry_count: 0,
                            controllers: Vec::new(),
                        });
                        if !t.controllers.is_empty() {
                            d.controllers = t.controllers.iter().map(|n| n.to_string()).collect();
                        }
                        d.telemetry = Some(t);
                        d.received = Some(now);
                        d.telemetry_count += 1;
                    }
                    _ => l.counters.refused += 1,
                }
            }
        }
    }
}

struct InFlight {
    drone: u16,
    to: SocketAddr,
    reply: Option<oneshot::Sender<CommandRecord>>,
}

fn record_result(live: &Mutex<Live>, rec: &CommandRecord) {
    let mut l = lock(live);
    if let Some(r) = l.commands.iter_mut().find(|r| r.id == rec.id) {
        *r = rec.clone();
    }
}

/// Sends the commands: one [`CommandSender`] for all drones (a command id is unique per sender
/// id whatever the destination), acks from any drone on one socket.
async fn command_loop(
    sock: UdpSocket,
    cfg: VizConfig,
    mut requests: mpsc::Receiver<CommandRequest>,
    live: Arc<Mutex<Live>>,
    mut stop: watch::Receiver<bool>,
) {
    // A new link party at each start: the drones take nothing of an earlier run, and command
    // ids are per session (the drones deduplicate by sender, session and id).
    let Ok(mut endpoint) = crate::link_io::endpoint(&cfg.key, cfg.sender_id) else {
        eprintln!("viz: cannot read /dev/urandom for the link: no commands");
        return;
    };
    let mut next_id = 1u32;
    let mut tx = CommandSender::<16>::new(cfg.policy);
    // Every drone's session is opened ahead of the first command (and again when lost).
    let mut join_tick = tokio::time::interval(Duration::from_millis(250));
    let start = Instant::now();
    let now = || start.elapsed().as_micros() as u64;
    let mut inflight: HashMap<u32, InFlight> = HashMap::new();
    let mut out = vec![0u8; link::MAX_DATAGRAM];
    let mut buf = vec![0u8; 2048];
    loop {
        // Send what is due.
        while let Some(p) = tx.poll(now()) {
            match p {
                Poll::Send(c) => {
                    let Some(f) = inflight.get(&c.id) else {
                        continue;
                    };
                    let msg = Message::Command(c.clone());
                    // In the drone's session, or the Hello that asks for one (the command's
                    // retry 50 ms later then goes in it).
                    if let Ok(sent) = endpoint.send(f.to, f.drone, &msg, now(), &mut out) {
                        if let Some(n) = sent.bytes() {
                            let d = out.get(..n).unwrap_or(&[]);
                            let _ = sock.send_to(d, f.to).await;
                            if let (navdata::link::session::Sent::Data(_), Ok((h, _))) =
                                (sent, link::open(&cfg.key, d))
                            {
                                cfg.tap.link(&h, &msg);
                            }
                        }
                    }
                    let mut l = lock(&live);
                    if let Some(r) = l.commands.iter_mut().find(|r| r.id == c.id) {
                        r.attempts += 1;
                    }
                }
                Poll::TimedOut { id, attempts } => {
                    if let Some(mut f) = inflight.remove(&id) {
                        let rec = {
                            let l = lock(&live);
                            l.commands.iter().find(|r| r.id == id).cloned()
                        };
                        let mut rec = rec.unwrap_or(CommandRecord {
                            id,
                            drone: f.drone,
                            command: String::new(),
                            result: CommandResult::NoAck,
                            attempts,
                            after_ms: None,
                        });
                        rec.result = CommandResult::NoAck;
                        rec.attempts = attempts;
                        record_result(&live, &rec);
                        if let Some(r) = f.reply.take() {
                            let _ = r.send(rec);
                        }
                    }
                }
            }
        }
        let wait = tx.next_wakeup().map_or(Duration::from_secs(3600), |w| {
            Duration::from_micros(w.saturating_sub(now()))
        });
        tokio::select! {
            _ = stop.changed() => if *stop.borrow() { return; },
            _ = tokio::time::sleep(wait) => {}
            _ = join_tick.tick() => {
                let mut open = 0;
                for d in &cfg.layout.drones {
                    if endpoint.session(d.commands_to, d.id).is_some() {
                        open += 1;
                    } else if let Ok(Some(n)) = endpoint.join(d.commands_to, d.id, now(), &mut out) {
                        let _ = sock.send_to(out.get(..n).unwrap_or(&[]), d.commands_to).await;
                    }
                }
                lock(&live).counters.command_sessions = open;
            }
            r = requests.recv() => {
                let Some(req) = r else { return };
                let Some(to) = cfg.layout.drones.iter().find(|d| d.id == req.drone).map(|d| d.commands_to) else {
                    if let Some(reply) = req.reply {
                        let _ = reply.send(CommandRecord { id: 0, drone: req.drone, command: req.text, result: CommandResult::UnknownDrone, attempts: 0, after_ms: None });
                    }
                    continue;
                };
                // Refused early: a set-point outside the lab's flight volume never leaves.
                let outside = cfg.layout.flight_volume.and_then(|v| crate::command::check_volume(&req.action, &v.into()).err());
                if let Some(why) = outside {
                    let rec = CommandRecord { id: 0, drone: req.drone, command: req.text, result: CommandResult::Refused(why), attempts: 0, after_ms: None };
                    let mut l = lock(&live);
                    l.commands.push_back(rec.clone());
                    while l.commands.len() > COMMAND_LOG { l.commands.pop_front(); }
                    drop(l);
                    if let Some(reply) = req.reply { let _ = reply.send(rec); }
                    continue;
                }
                let id = next_id;
                next_id = next_id.wrapping_add(1).max(1);
                let rec = CommandRecord { id, drone: req.drone, command: req.text, result: CommandResult::Pending, attempts: 0, after_ms: None };
                match tx.submit(now(), link::Command { id, action: req.action }) {
                    Ok(()) => {
                        let mut l = lock(&live);
                        l.commands.push_back(rec);
                        while l.commands.len() > COMMAND_LOG { l.commands.pop_front(); }
                        drop(l);
                        inflight.insert(id, InFlight { drone: req.drone, to, reply: req.reply });
                    }
                    Err(e) => {
                        let rec = CommandRecord { result: CommandResult::NotSubmitted(e), ..rec };
                        if let Some(reply) = req.reply { let _ = reply.send(rec); }
                    }
                }
            }
            r = sock.recv_from(&mut buf) => {
                let Ok((n, from)) = r else { continue };
                let got = endpoint.receive(buf.get(..n).unwrap_or(&[]), now(), &mut out);
                if let Some(a) = got.answer {
                    let _ = sock.send_to(out.get(..a).unwrap_or(&[]), from).await;
                }
                if let Ok(Delivery::Reply(h, Message::CommandAck(a))) = got.outcome {
                    cfg.tap.link_owned(&h, Message::CommandAck(a));
                    if let Some(done) = tx.on_ack(now(), &a) {
                        if let Some(mut f) = inflight.remove(&done.id) {
                            let rec = {
                                let l = lock(&live);
                                l.commands.iter().find(|r| r.id == done.id).cloned()
                            };
                            if let Some(mut rec) = rec {
                                rec.result = done.result.into();
                                rec.attempts = done.attempts;
                                rec.after_ms = Some(done.after_us as f64 / 1000.0);
                                record_result(&live, &rec);
                                if let Some(r) = f.reply.take() { let _ = r.send(rec); }
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_of_the_sim_lab() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../labs/sim-lab.toml");
        let lab = adis_localize::config::load(&path).unwrap();
        let l = layout_of(&lab, &HashMap::new(), "t");
        assert_eq!(l.cameras.len(), 2);
        assert_eq!(l.zones.len(), 1);
        assert_eq!(l.zones[0].cameras, [1, 2]);
        assert!(l.cameras.iter().all(|c| c.footprint_m.len() >= 4));
        assert_eq!(
            l.drones[0].commands_to,
            "127.0.1.1:5572".parse::<SocketAddr>().unwrap()
        );
    }
}
