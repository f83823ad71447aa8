//! The firmware's runtime: sockets, threads, the clock and the telnet console wired to the
//! sans-IO [`FlightCore`]. `adis-fw` runs it on the drone with one drone (`program.elf` on
//! 127.0.0.1); `adis fly` runs the very same code on a host computer with one or several drones
//! over Wi-Fi (the paper's external-computer architectures, its figures 1 and 2). Only the
//! addresses differ: see docs/host-control.md.
//!
//! Threads, per drone: one per input socket (navdata, commands) and per console client feed a
//! channel; the drone's loop thread owns its [`FlightCore`], waits on the channel until the next
//! deadline and sends what the core asks. Drones that listen for position fixes on the same
//! address share one socket and one reader, which hands every datagram to each of them (a
//! `PositionFix` carries the markers of every drone; each core keeps its own).
//!
//! Commands from the link are deduplicated by (sender, id) ([`navdata::reliable::Deduplicator`]):
//! a command retried because its ack was lost is acknowledged again with the first result and
//! applied once.
//!
//! This module is `std` code for the binaries; as every ADIS library, it reports typed errors
//! ([`RuntimeError`], [`SeqFileError`], [`config::ConfigError`]) and leaves `anyhow` to the
//! binaries (docs/decisions.md).

pub mod config;

use crate::console::{self, ConsoleCommand, TelnetDecoder};
use crate::core::{FlightCore, Micros};
use crate::registry::Registry;
pub use config::Config;
use navdata::link::{self, AckResult, Action, Message};
use navdata::reliable::Deduplicator;
use navdata::Navdata;
use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A socket of a drone's runtime, as [`RuntimeError`] names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Socket {
    /// The UDP socket talking to program.elf's navdata port (ephemeral).
    Navdata,
    /// The UDP socket sending AT commands to program.elf (ephemeral).
    At,
    /// The UDP socket where link commands arrive (`link.commands_listen`).
    Commands,
    /// The UDP socket sending telemetry (ephemeral).
    Telemetry,
    /// The telnet console's TCP listener (`console.listen`).
    Console,
    /// The UDP socket where position fixes arrive (`link.fixes_listen`), shared by the drones
    /// listening on the same address.
    Fixes,
}

impl std::fmt::Display for Socket {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Socket::Navdata => "navdata",
            Socket::At => "AT",
            Socket::Commands => "commands",
            Socket::Telemetry => "telemetry",
            Socket::Console => "the console",
            Socket::Fixes => "fixes",
        })
    }
}

/// `"drone N: "`, or nothing for what no single drone owns.
fn drone_prefix(drone: &Option<u16>) -> String {
    drone.map_or(String::new(), |d| format!("drone {d}: "))
}

/// Why [`run`] could not start or ended with an error. The message says what failed; the
/// underlying error, if any, is the `source()` (print the chain, as anyhow's `{:#}` does).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RuntimeError {
    /// [`run`] was given no configuration.
    #[error("no drone to fly")]
    NoDrone,
    /// A socket could not be bound: its address is taken or not this computer's.
    #[error("{}cannot bind {socket} on {addr}", drone_prefix(drone))]
    Bind {
        /// The drone (none for the fix socket, which drones may share).
        drone: Option<u16>,
        /// Which socket.
        socket: Socket,
        /// The address it was to be bound to.
        addr: SocketAddr,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// A bound socket could not be configured (timeout, non-blocking mode, a second handle).
    #[error("{}cannot set up the {socket} socket", drone_prefix(drone))]
    Socket {
        /// The drone (none for the fix socket).
        drone: Option<u16>,
        /// Which socket.
        socket: Socket,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// A thread could not be started.
    #[error("cannot start the thread {thread}")]
    Thread {
        /// The thread's name (`drone-1`, `console-1`, `fixes-0.0.0.0:5570`).
        thread: String,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// The controller to start at boot (`controller`) is longer than a link name may be.
    #[error("drone {drone}: controller name {name:?} too long (24 bytes at most)")]
    ControllerName {
        /// The drone.
        drone: u16,
        /// The name given.
        name: String,
    },
    /// The controller to start at boot (`controller`) is not in this build.
    #[error("drone {drone}: controller {name:?} is not compiled in (this build has: {})", compiled.join(", "))]
    UnknownController {
        /// The drone.
        drone: u16,
        /// The name given.
        name: String,
        /// The controllers this build has.
        compiled: Vec<String>,
    },
    /// A drone's loop panicked (a bug; the other drones were stopped).
    #[error("drone {drone}: its loop panicked")]
    Panicked {
        /// The drone.
        drone: u16,
    },
    /// A drone's loop could not reserve its link sequence numbers.
    #[error("drone {drone}: cannot reserve link sequence numbers")]
    Sequence {
        /// The drone.
        drone: u16,
        /// What is wrong with its sequence file (`link.seq_file`).
        #[source]
        source: SeqFileError,
    },
}

/// What can go wrong with a sequence reservation file ([`reserve_sequence`]). The message
/// names the file; the operating system's or the parser's reason is the `source()`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SeqFileError {
    /// The file exists but cannot be read.
    #[error("cannot read {}", path.display())]
    Read {
        /// The sequence file.
        path: std::path::PathBuf,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// The file does not hold a sequence number (a decimal `u32`).
    #[error("{}: not a sequence number", path.display())]
    Parse {
        /// The sequence file.
        path: std::path::PathBuf,
        /// The parser's reason.
        #[source]
        source: std::num::ParseIntError,
    },
    /// The new reservation cannot be written.
    #[error("cannot write {}", path.display())]
    Write {
        /// The sequence file.
        path: std::path::PathBuf,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
    },
    /// Every sequence number was reserved: the key must change before this sender sends again.
    #[error("link sequence numbers exhausted in {}: rotate the lab key", path.display())]
    Exhausted {
        /// The sequence file.
        path: std::path::PathBuf,
    },
}

type Result<T, E = RuntimeError> = std::result::Result<T, E>;

fn thread_error(thread: &str) -> impl FnOnce(std::io::Error) -> RuntimeError + '_ {
    move |source| RuntimeError::Thread {
        thread: thread.into(),
        source,
    }
}

/// Commands remembered for deduplication (see [`Deduplicator`]).
pub const COMMAND_WINDOW: usize = 64;

enum Event {
    Navdata(Vec<u8>),
    Fix(Arc<[u8]>),
    Command(Vec<u8>, SocketAddr),
    Console(String, Sender<String>),
    Subscribe(Sender<String>),
}

/// Sees every link message a drone's loop accepted or sent: the position fixes it took (once
/// per fix socket, not once per drone sharing it), the commands it received, and the
/// acknowledgements and telemetry it sent, with their datagram headers. `adis fly` records its
/// flight log through one; it runs on the drone's loop thread, so it must not block.
pub type Tap = Arc<dyn Fn(&link::Header, &Message) + Send + Sync>;

/// Asks [`run`] to return. Each drone still in the air is first told to land (as `land` would),
/// and its loop goes on until the drone reports it has landed or [`LAND_ON_STOP`] has passed;
/// then every thread ends within about 250 ms and the sockets are closed.
#[derive(Debug, Clone, Default)]
pub struct Stop {
    requested: Arc<AtomicBool>,
    finished: Arc<AtomicBool>,
}

/// How long a stopping drone's loop waits for it to land.
pub const LAND_ON_STOP: Duration = Duration::from_secs(10);

impl Stop {
    /// A stop that is never requested (the firmware runs until killed).
    pub fn never() -> Stop {
        Stop::default()
    }

    /// A fresh stop handle; clone it to request the stop from another thread.
    pub fn new() -> Stop {
        Stop::default()
    }

    /// Requests the stop.
    pub fn request(&self) {
        self.requested.store(true, Ordering::Relaxed);
    }

    /// Whether the stop was requested.
    pub fn requested(&self) -> bool {
        self.requested.load(Ordering::Relaxed)
    }

    fn finish(&self) {
        self.finished.store(true, Ordering::Relaxed);
    }

    fn finished(&self) -> bool {
        self.finished.load(Ordering::Relaxed)
    }
}

/// How long reader threads block before looking at the stop flag.
const POLL_STOP: Duration = Duration::from_millis(200);

fn spawn_udp_reader(
    name: String,
    (drone, socket): (Option<u16>, Socket),
    sock: UdpSocket,
    stop: Stop,
    deliver: impl FnMut(&[u8], SocketAddr) -> bool + Send + 'static,
) -> Result<()> {
    let mut deliver = deliver;
    sock.set_read_timeout(Some(POLL_STOP))
        .map_err(|source| RuntimeError::Socket {
            drone,
            socket,
            source,
        })?;
    let builder = std::thread::Builder::new().name(name.clone());
    let spawned = builder.spawn(move || {
        let mut buf = vec![0u8; 4096];
        while !stop.finished() {
            match sock.recv_from(&mut buf) {
                Ok((n, from)) => {
                    if !deliver(buf.get(..n).unwrap_or(&[]), from) {
                        return;
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::Interrupted
                            | std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => std::thread::sleep(Duration::from_millis(10)),
            }
        }
    });
    spawned.map_err(thread_error(&name))?;
    Ok(())
}

/// One drone's sockets, bound before any thread starts so that a taken port is reported at
/// once.
struct Bound {
    cfg: Config,
    core: FlightCore,
    nav: UdpSocket,
    at: UdpSocket,
    commands: UdpSocket,
    telemetry: UdpSocket,
    console: TcpListener,
}

fn bind(cfg: Config, registry: Registry, now: Micros) -> Result<Bound> {
    let id = cfg.core.drone_id;
    let mut core = FlightCore::new(cfg.core.clone(), registry, now);
    if let Some(name) = &cfg.controller {
        let mut n = heapless::String::new();
        n.push_str(name).map_err(|_| RuntimeError::ControllerName {
            drone: id,
            name: name.clone(),
        })?;
        if core.on_action(now, &Action::StartController { name: n }) != AckResult::Ok {
            return Err(RuntimeError::UnknownController {
                drone: id,
                name: name.clone(),
                compiled: core.registry().list().map(|(n, _)| n.to_string()).collect(),
            });
        }
    }
    let udp = |socket, addr: SocketAddr| {
        UdpSocket::bind(addr).map_err(|source| RuntimeError::Bind {
            drone: Some(id),
            socket,
            addr,
            source,
        })
    };
    // program.elf: an ephemeral socket of our own, never 5554/5556.
    let ephemeral = SocketAddr::from(([0, 0, 0, 0], 0));
    let nav = udp(Socket::Navdata, ephemeral)?;
    let at = udp(Socket::At, ephemeral)?;
    let commands = udp(Socket::Commands, cfg.commands_listen)?;
    let telemetry = udp(Socket::Telemetry, ephemeral)?;
    let console = TcpListener::bind(cfg.console_listen).map_err(|source| RuntimeError::Bind {
        drone: Some(id),
        socket: Socket::Console,
        addr: cfg.console_listen,
        source,
    })?;
    console
        .set_nonblocking(true)
        .map_err(|source| RuntimeError::Socket {
            drone: Some(id),
            socket: Socket::Console,
            source,
        })?;
    Ok(Bound {
        cfg,
        core,
        nav,
        at,
        commands,
        telemetry,
        console,
    })
}

/// Runs the drones of `cfgs` until `stop` is requested (or forever): one flight core per drone,
/// each with its own navdata, AT, command and console sockets, flying the controllers of
/// `registry` (the firmware's build: `adis_controllers::registry()`). Returns the first error of any
/// drone's loop; a bind error comes before anything starts.
pub fn run(cfgs: Vec<Config>, registry: &Registry, stop: Stop) -> Result<()> {
    run_tapped(cfgs, registry, stop, None)
}

/// [`run`], with every message accepted or sent handed to `tap` (see [`Tap`]).
pub fn run_tapped(
    cfgs: Vec<Config>,
    registry: &Registry,
    stop: Stop,
    tap: Option<Tap>,
) -> Result<()> {
    if cfgs.is_empty() {
        return Err(RuntimeError::NoDrone);
    }
    let start = Instant::now();
    let now = move || -> Micros { start.elapsed().as_micros() as Micros };
    let mut bound = Vec::new();
    for cfg in cfgs {
        bound.push(bind(cfg, registry.clone(), now())?);
    }
    let mut fix_sockets: HashMap<SocketAddr, UdpSocket> = HashMap::new();
    for b in &bound {
        let a = b.cfg.fixes_listen;
        if let std::collections::hash_map::Entry::Vacant(e) = fix_sockets.entry(a) {
            e.insert(UdpSocket::bind(a).map_err(|source| RuntimeError::Bind {
                drone: None,
                socket: Socket::Fixes,
                addr: a,
                source,
            })?);
        }
    }
    let mut fix_routes: HashMap<SocketAddr, Vec<Sender<Event>>> = HashMap::new();
    let mut loops = Vec::new();
    for b in bound {
        let Bound {
            cfg,
            mut core,
            nav,
            at,
            commands,
            telemetry,
            console: listener,
        } = b;
        eprintln!(
            "{} {}: drone {} markers {:?}; program.elf at {} / {}; fixes on {}, commands on {}, console on {}",
            cfg.label, env!("CARGO_PKG_VERSION"), cfg.core.drone_id, cfg.core.marker_ids, cfg.navdata_addr, cfg.at_addr,
            cfg.fixes_listen, cfg.commands_listen, cfg.console_listen
        );
        let id = cfg.core.drone_id;
        let (tx, rx) = mpsc::channel::<Event>();
        let routes = fix_routes.entry(cfg.fixes_listen).or_default();
        // The first drone on a fix socket shows its fixes to the tap; the others get the same.
        let tap_fixes = routes.is_empty();
        routes.push(tx.clone());
        let second_handle = |s: &UdpSocket, socket| {
            s.try_clone().map_err(|source| RuntimeError::Socket {
                drone: Some(id),
                socket,
                source,
            })
        };
        let t = tx.clone();
        spawn_udp_reader(
            format!("navdata-{id}"),
            (Some(id), Socket::Navdata),
            second_handle(&nav, Socket::Navdata)?,
            stop.clone(),
            move |d, _| t.send(Event::Navdata(d.to_vec())).is_ok(),
        )?;
        let t = tx.clone();
        spawn_udp_reader(
            format!("commands-{id}"),
            (Some(id), Socket::Commands),
            second_handle(&commands, Socket::Commands)?,
            stop.clone(),
            move |d, from| t.send(Event::Command(d.to_vec(), from)).is_ok(),
        )?;
        let (ctx, st) = (tx.clone(), stop.clone());
        let banner = cfg.console_banner.clone();
        let name = format!("console-{id}");
        std::thread::Builder::new()
            .name(name.clone())
            .spawn(move || {
                while !st.finished() {
                    match listener.accept() {
                        Ok((conn, _)) => {
                            let (tx, banner) = (ctx.clone(), banner.clone());
                            let _ = conn.set_nonblocking(false);
                            let _ = std::thread::Builder::new()
                                .name(format!("console-client-{id}"))
                                .spawn(move || console_client(conn, tx, &banner));
                        }
                        Err(_) => std::thread::sleep(Duration::from_millis(50)),
                    }
                }
            })
            .map_err(thread_error(&name))?;
        drop(tx);
        let stop = stop.clone();
        let tap = tap.clone();
        let name = format!("drone-{id}");
        let handle = std::thread::Builder::new()
            .name(name.clone())
            .spawn(move || {
                let sockets = Sockets {
                    nav,
                    at,
                    telemetry,
                    commands,
                };
                let taps = Taps {
                    tap,
                    fixes: tap_fixes,
                };
                main_loop(&mut core, &rx, &now, &cfg, &sockets, &stop, &taps)
            })
            .map_err(thread_error(&name))?;
        loops.push((id, handle));
    }
    for (addr, sock) in fix_sockets {
        let routes = fix_routes.remove(&addr).unwrap_or_default();
        let (name, what) = (format!("fixes-{addr}"), (None, Socket::Fixes));
        spawn_udp_reader(name, what, sock, stop.clone(), move |d, _| {
            let shared: Arc<[u8]> = Arc::from(d);
            // A drone whose loop ended drops out; the reader ends with the last one.
            let mut any = false;
            for r in &routes {
                any |= r.send(Event::Fix(shared.clone())).is_ok();
            }
            any
        })?;
    }
    let mut result = Ok(());
    for (id, h) in loops {
        let r = match h.join() {
            Ok(r) => r.map_err(|source| RuntimeError::Sequence { drone: id, source }),
            Err(_) => Err(RuntimeError::Panicked { drone: id }),
        };
        if result.is_ok() {
            result = r;
        }
        // One drone failing stops the others: a half-running fleet is worse than none.
        stop.request();
    }
    stop.finish();
    result
}

fn names(core: &FlightCore) -> String {
    core.registry()
        .list()
        .map(|(n, _)| n)
        .collect::<Vec<_>>()
        .join(", ")
}

struct Sockets {
    nav: UdpSocket,
    at: UdpSocket,
    telemetry: UdpSocket,
    commands: UdpSocket,
}

/// A drone loop's view of the [`Tap`].
struct Taps {
    tap: Option<Tap>,
    /// Whether this loop shows its fixes (see [`run_tapped`]).
    fixes: bool,
}

impl Taps {
    fn received(&self, h: &link::Header, m: &Message) {
        if let Some(t) = &self.tap {
            t(h, m);
        }
    }

    /// A message just sealed by `sender` (whose sequence number it used).
    fn sent(&self, sender: &link::Sender, m: &Message) {
        if let Some(t) = &self.tap {
            let seq = sender.next_seq().map_or(u32::MAX, |n| n.wrapping_sub(1));
            let h = link::Header {
                version: link::VERSION,
                kind: m.kind(),
                sender: sender.id(),
                seq,
            };
            t(&h, m);
        }
    }
}

fn main_loop(
    core: &mut FlightCore,
    rx: &Receiver<Event>,
    now: &dyn Fn() -> Micros,
    cfg: &Config,
    sockets: &Sockets,
    stop: &Stop,
    taps: &Taps,
) -> Result<(), SeqFileError> {
    let Sockets {
        nav,
        at,
        telemetry,
        commands: cmd_sock,
    } = sockets;
    let mut fix_rx = link::Receiver::<16>::new(cfg.key.clone());
    let mut cmd_rx = link::Receiver::<16>::new(cfg.key.clone());
    let mut dedup = Deduplicator::<COMMAND_WINDOW>::new();
    let first_seq = reserve_sequence(&cfg.seq_file, SEQ_BLOCK)?;
    let mut tele_tx = link::Sender::new(cfg.core.drone_id, first_seq);
    let mut subscribers: Vec<Sender<String>> = Vec::new();
    let mut last_log = 0u64;
    let mut buf = vec![0u8; link::MAX_DATAGRAM];
    let mut land_by: Option<Micros> = None;
    let mut applied_commands = 0u64;
    loop {
        if stop.requested() {
            let t = now();
            let by = *land_by.get_or_insert_with(|| {
                let _ = core.on_action(t, &Action::Land);
                t + LAND_ON_STOP.as_micros() as Micros
            });
            if core.phase() == crate::controller::Phase::Landed || t >= by {
                return Ok(());
            }
        }
        let deadline = core.next_deadline();
        let t = now();
        let wait = Duration::from_micros(deadline.saturating_sub(t));
        let mut urgent = false;
        match rx.recv_timeout(wait) {
            Ok(ev) => match ev {
                Event::Navdata(b) => {
                    if let Ok(n) = Navdata::parse(&b) {
                        core.on_navdata(now(), &n);
                    }
                }
                Event::Fix(b) => {
                    if let Ok((h, msg)) = fix_rx.receive(&b) {
                        if let Message::PositionFix(f) = &msg {
                            let t = now();
                            for m in &f.markers {
                                core.on_fix(t, m);
                            }
                            if taps.fixes {
                                taps.received(&h, &msg);
                            }
                        }
                    }
                }
                Event::Command(b, from) => {
                    if let Ok((h, msg)) = cmd_rx.receive(&b) {
                        if let Message::Command(c) = &msg {
                            taps.received(&h, &msg);
                            let mut applied = false;
                            let result = dedup.apply(h.sender, c.id, || {
                                applied = true;
                                applied_commands += 1;
                                core.on_action(now(), &c.action)
                            });
                            urgent = applied && matches!(c.action, Action::Emergency);
                            let ack = Message::CommandAck(link::CommandAck { id: c.id, result });
                            if let Ok(n) = tele_tx.seal(&cfg.key, &ack, &mut buf) {
                                let _ = cmd_sock.send_to(buf.get(..n).unwrap_or(&[]), from);
                                taps.sent(&tele_tx, &ack);
                            }
                        }
                    }
                }
                Event::Console(line, reply) => {
                    let (f, c) = (fix_rx.counters(), cmd_rx.counters());
                    let link_stats = format!(
                        "link fixes: {} accepted, {} bad MAC, {} replayed, {} stale, {} malformed; commands: {} accepted, {applied_commands} applied, {} retries answered from the window, {} bad MAC, {} replayed, {} stale, {} malformed",
                        f.accepted, f.bad_mac, f.replayed, f.stale, f.malformed, c.accepted, dedup.duplicates(), c.bad_mac, c.replayed, c.stale, c.malformed
                    );
                    let (text, is_emergency) = console_command(core, now(), &line, &link_stats);
                    urgent = is_emergency;
                    let _ = reply.send(text);
                }
                Event::Subscribe(s) => subscribers.push(s),
            },
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(()),
        }
        let t = now();
        if t >= core.next_deadline() || urgent {
            let out = core.poll(t);
            if out.wakeup {
                let _ = nav.send_to(&[1, 0, 0, 0], cfg.navdata_addr);
            }
            if !out.at.is_empty() {
                let _ = at.send_to(out.at.as_bytes(), cfg.at_addr);
            }
            if let Some(tel) = out.telemetry {
                let msg = Message::Telemetry(tel);
                if let Ok(n) = tele_tx.seal(&cfg.key, &msg, &mut buf) {
                    for to in &cfg.telemetry_to {
                        let _ = telemetry.send_to(buf.get(..n).unwrap_or(&[]), to);
                    }
                    taps.sent(&tele_tx, &msg);
                }
            }
            if !subscribers.is_empty() && t.saturating_sub(last_log) >= 500_000 {
                last_log = t;
                let line = status_line(core, t);
                subscribers.retain(|s| s.send(line.clone()).is_ok());
            }
        }
    }
}

/// Sequence numbers are reserved in blocks persisted in `path`, so that after a restart the
/// firmware's datagrams are never taken for replays (the drone has no real-time clock).
pub const SEQ_BLOCK: u32 = 1_000_000;

/// Reserves `block` link sequence numbers in `path` (created if missing) and returns the first:
/// the numbers above everything reserved there before. `adis command` uses it too.
pub fn reserve_sequence(path: &std::path::Path, block: u32) -> Result<u32, SeqFileError> {
    let last: u32 = match std::fs::read_to_string(path) {
        Ok(t) => t.trim().parse().map_err(|source| SeqFileError::Parse {
            path: path.to_path_buf(),
            source,
        })?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
        Err(source) => {
            return Err(SeqFileError::Read {
                path: path.to_path_buf(),
                source,
            })
        }
    };
    let first = last.checked_add(1).ok_or_else(|| SeqFileError::Exhausted {
        path: path.to_path_buf(),
    })?;
    let reserved = first.saturating_add(block);
    std::fs::write(path, format!("{reserved}\n")).map_err(|source| SeqFileError::Write {
        path: path.to_path_buf(),
        source,
    })?;
    // Starting at the end of the previous reservation is safe whether or not it was used up.
    Ok(first)
}

fn status_line(core: &FlightCore, t: Micros) -> String {
    let s = core.state(t);
    let p = s.position_world_m.map_or("no fix".to_string(), |p| {
        format!("({:.2}, {:.2}, {:.2}) m", p[0], p[1], p[2])
    });
    // Why: the last controller panic, and the flight volume's edge holding the drone.
    let mut why = String::new();
    if let Some(f) = core.last_fault() {
        why.push_str(&format!("; last fault: {f}"));
    }
    if core.fence_axes() != 0 {
        why.push_str(&format!(
            "; held at the flight volume's edge ({})",
            ["x", "y", "z"]
                .iter()
                .enumerate()
                .filter(|(i, _)| core.fence_axes() & (1 << i) != 0)
                .map(|(_, a)| *a)
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    format!(
        "{:?} at {p}, fix age {} ms, altitude {:.2} m, yaw {:.1} deg, battery {:.0} %, controller {}, failsafe {:?}{why}",
        s.phase,
        if s.fix_age_s.is_finite() { format!("{:.0}", s.fix_age_s * 1000.0) } else { "-".into() },
        s.altitude_m,
        s.attitude.yaw_rad.to_degrees(),
        s.battery_percent,
        core.controller_name().unwrap_or("none"),
        core.failsafe()
    )
}

fn ack_text(r: AckResult) -> String {
    match r {
        AckResult::Ok => "ok".into(),
        AckResult::Rejected(why) => format!("refused: {why:?}"),
    }
}

fn console_command(
    core: &mut FlightCore,
    t: Micros,
    line: &str,
    link_stats: &str,
) -> (String, bool) {
    let cmd = match console::parse(line) {
        Ok(c) => c,
        Err(e) => return (format!("error: {e}"), false),
    };
    let act = |core: &mut FlightCore, a: Action| ack_text(core.on_action(t, &a));
    let text = match cmd {
        ConsoleCommand::Nothing => String::new(),
        ConsoleCommand::Help => console::HELP.to_string(),
        ConsoleCommand::Status => {
            let st = core.stats();
            let c = core.counters();
            format!(
                "{}\n{link_stats}\nlink {:?}; navdata {} packets, fixes {} used / {} other drones' / {} rejected / {} too late (fix clock restarted {} times), controller faults {}\nloop: {} ticks, period p50 {} us p99 {} us, lateness p99 {} us, max {} us, overruns {}\nset-point {:?}, params {:?}",
                status_line(core, t), core.link_state(), c.navdata, c.fixes, c.fixes_foreign, c.fixes_rejected, c.fixes_late, core.fix_clock().rebases(), c.controller_faults,
                st.ticks, st.period_percentile_us(0.5), st.period_percentile_us(0.99), st.lateness_percentile_us(0.99), st.max_lateness_us, st.overruns,
                core.setpoint().position_world_m, core.params().iter().collect::<Vec<_>>()
            )
        }
        ConsoleCommand::Controllers => core
            .registry()
            .list()
            .map(|(n, a)| format!("  {n:<12} {a}"))
            .collect::<Vec<_>>()
            .join("\n"),
        ConsoleCommand::Action(Action::StartController { name }) => {
            match core.on_action(t, &Action::StartController { name: name.clone() }) {
                AckResult::Ok => format!("started {name}"),
                r => format!("{}: try one of {}", ack_text(r), names(core)),
            }
        }
        ConsoleCommand::Action(a @ Action::Emergency) => return (act(core, a), true),
        ConsoleCommand::Action(a) => act(core, a),
        ConsoleCommand::Log | ConsoleCommand::Quit => String::new(),
    };
    (text, false)
}

fn console_client(conn: TcpStream, tx: Sender<Event>, banner: &str) {
    console_session(&conn, tx, banner);
    let _ = conn.shutdown(std::net::Shutdown::Both);
}

fn console_session(conn: &TcpStream, tx: Sender<Event>, banner: &str) {
    let mut conn = conn;
    let _ = conn.set_nodelay(true);
    let mut w = match conn.try_clone() {
        Ok(w) => w,
        Err(_) => return,
    };
    let _ = w.write_all(&console::GREETING_NEGOTIATION);
    let _ = w.write_all(format!("{banner}\r\nadis> ").as_bytes());
    let mut dec = TelnetDecoder::default();
    let mut buf = [0u8; 1024];
    let mut log_feed: Option<std::thread::JoinHandle<()>> = None;
    let (stop_tx, _) = mpsc::channel::<()>();
    let _ = stop_tx;
    let logging = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    loop {
        let n = match conn.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        let out = dec.feed(buf.get(..n).unwrap_or(&[]));
        if !out.reply.is_empty() {
            let _ = w.write_all(&out.reply);
        }
        if out.overlong {
            let _ = w.write_all(b"error: line too long (512 bytes at most)\r\n");
        }
        for line in out.lines {
            match console::parse(&line) {
                Ok(ConsoleCommand::Quit) => {
                    let _ = w.write_all(b"bye\r\n");
                    // The log feed holds a clone of the stream: close it for everyone.
                    let _ = conn.shutdown(std::net::Shutdown::Both);
                    return;
                }
                Ok(ConsoleCommand::Log) => {
                    let on = !logging.load(std::sync::atomic::Ordering::Relaxed);
                    logging.store(on, std::sync::atomic::Ordering::Relaxed);
                    if on && log_feed.is_none() {
                        let (stx, srx) = mpsc::channel::<String>();
                        if tx.send(Event::Subscribe(stx)).is_err() {
                            return;
                        }
                        let mut w2 = match w.try_clone() {
                            Ok(w) => w,
                            Err(_) => return,
                        };
                        let flag = logging.clone();
                        log_feed = Some(std::thread::spawn(move || {
                            for l in srx {
                                if flag.load(std::sync::atomic::Ordering::Relaxed)
                                    && w2.write_all(format!("[log] {l}\r\n").as_bytes()).is_err()
                                {
                                    return;
                                }
                            }
                        }));
                    }
                    let _ = w.write_all(if on {
                        b"log on\r\nadis> " as &[u8]
                    } else {
                        b"log off\r\nadis> "
                    });
                    continue;
                }
                _ => {}
            }
            let (rtx, rrx) = mpsc::channel();
            if tx.send(Event::Console(line, rtx)).is_err() {
                return;
            }
            let reply = rrx
                .recv_timeout(Duration::from_secs(2))
                .unwrap_or_else(|_| "error: the flight core did not answer".into());
            let mut text = reply.replace('\n', "\r\n");
            if !text.is_empty() {
                text.push_str("\r\n");
            }
            text.push_str("adis> ");
            if w.write_all(text.as_bytes()).is_err() {
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn chain(e: &dyn std::error::Error) -> String {
        let mut s = e.to_string();
        let mut c = e.source();
        while let Some(e) = c {
            s = format!("{s}: {e}");
            c = e.source();
        }
        s
    }

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("drone-fw-rt-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn sequence_file_errors() {
        let d = dir("seq");
        let p = d.join("a.seq");
        let _ = std::fs::remove_file(&p);
        assert_eq!(reserve_sequence(&p, 10).unwrap(), 1);
        assert_eq!(reserve_sequence(&p, 10).unwrap(), 12);
        std::fs::write(&p, "twelve\n").unwrap();
        let e = reserve_sequence(&p, 10).unwrap_err();
        assert!(matches!(e, SeqFileError::Parse { .. }), "{e:?}");
        assert!(chain(&e).contains("a.seq: not a sequence number: invalid digit"));
        std::fs::write(&p, format!("{}\n", u32::MAX)).unwrap();
        let e = reserve_sequence(&p, 10).unwrap_err();
        assert!(matches!(e, SeqFileError::Exhausted { .. }), "{e:?}");
        assert!(e.to_string().contains("exhausted") && e.to_string().contains("a.seq"));
        // A directory can be neither read nor written as a file.
        let e = reserve_sequence(&d, 10).unwrap_err();
        assert!(matches!(e, SeqFileError::Read { .. }), "{e:?}");
        assert!(chain(&e).starts_with(&format!("cannot read {}: ", d.display())));
    }

    fn config(d: &std::path::Path, extra_top: &str, link_extra: &str) -> Config {
        std::fs::write(d.join("lab.key"), "ab".repeat(32)).unwrap();
        let text = format!(
            "drone_id = 7\nmarker_ids = [7]\n{extra_top}\n[link]\nkey_file = \"lab.key\"\n{link_extra}\n[console]\nlisten = \"127.0.0.1:0\"\n"
        );
        config::parse(&text, d).unwrap()
    }

    #[test]
    fn start_errors_name_the_drone_socket_and_address() {
        let d = dir("start");
        let e = run(vec![], &Registry::new(), Stop::new()).unwrap_err();
        assert!(matches!(e, RuntimeError::NoDrone), "{e:?}");

        let taken = UdpSocket::bind("127.0.0.1:0").unwrap();
        let a = taken.local_addr().unwrap();
        let cfg = config(&d, "", &format!("commands_listen = \"{a}\""));
        let e = run(vec![cfg], &Registry::new(), Stop::new()).unwrap_err();
        assert!(
            matches!(e, RuntimeError::Bind { drone: Some(7), socket: Socket::Commands, addr, .. } if addr == a),
            "{e:?}"
        );
        let text = chain(&e);
        assert!(
            text.starts_with(&format!("drone 7: cannot bind commands on {a}: ")),
            "{text}"
        );
        assert_eq!(text.matches("in use").count(), 1, "{text}");

        let cfg = config(
            &d,
            "",
            &format!("fixes_listen = \"{a}\"\ncommands_listen = \"127.0.0.1:0\""),
        );
        let e = run(vec![cfg], &Registry::new(), Stop::new()).unwrap_err();
        assert!(
            matches!(
                e,
                RuntimeError::Bind {
                    drone: None,
                    socket: Socket::Fixes,
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(e
            .to_string()
            .starts_with(&format!("cannot bind fixes on {a}")));

        let cfg = config(&d, "controller = \"nope\"", "");
        let e = run(vec![cfg], &Registry::new(), Stop::new()).unwrap_err();
        assert!(
            matches!(&e, RuntimeError::UnknownController { drone: 7, name, .. } if name == "nope"),
            "{e:?}"
        );
        assert!(e
            .to_string()
            .contains("controller \"nope\" is not compiled in (this build has: )"));
    }
}
