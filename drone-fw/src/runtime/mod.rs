//! The firmware's runtime: sockets, threads, the clock and the telnet console wired to the
//! sans-IO [`FlightCore`]. `adis-fw` runs it on the drone with one drone (`program.elf` on
//! 127.0.0.1); `adis fly` runs the very same code on a host computer with one or several drones
//! over Wi-Fi (the paper's external-computer architectures, its figures 1 and 2). Only the
//! addresses differ: see docs/host-control.md.
//!
//! Threads, per drone: one per input socket (navdata, commands) and per console client (at most
//! `console.max_clients`, each logged in from the lab key before it may act: [`console::Session`])
//! feed a channel; the drone's loop thread owns its [`FlightCore`], waits on the channel until the next
//! deadline and sends what the core asks. Drones that listen for position fixes on the same
//! address share one socket and one reader, which hands each datagram to the drone it names
//! (the link's receiver id).
//!
//! Each drone's sockets are link parties ([`navdata::link::session::Endpoint`]s, one per socket
//! it receives on, seeded from the operating system at every start: a new epoch, so nothing
//! sent to an earlier run is taken): its fix socket's, which grants the localization server its
//! session, and its command socket's, which grants the commanders theirs and asks the telemetry
//! destinations for its own.
//! The readers check each datagram's MAC before it is queued, and the queue to the drone's loop
//! is bounded ([`QUEUE_CAP`]; what does not fit is dropped and counted): a flood cannot grow
//! the firmware's memory. Telemetry and command acknowledgements leave from the command socket,
//! where the receivers' answers (`Welcome`, `Refused`) come back.
//!
//! Commands from the link are deduplicated by (sender, session, id)
//! ([`navdata::reliable::Deduplicator`]): a command retried because its ack was lost is
//! acknowledged again with the first result and applied once.
//!
//! This module is `std` code for the binaries; as every ADIS library, it reports typed errors
//! ([`RuntimeError`], [`config::ConfigError`]) and leaves `anyhow` to the binaries
//! (docs/decisions.md).

pub mod config;

use crate::console::{
    self, ConsoleCommand, ConsoleKey, Input, Session, Step, TelnetDecoder, Throttle,
};
use crate::core::{FlightCore, Micros};
use crate::registry::Registry;
pub use config::Config;
use navdata::link::session::{Delivery, Endpoint};
use navdata::link::{self, AckResult, Action, Message, ANY_RECEIVER};
use navdata::reliable::Deduplicator;
use navdata::Navdata;
use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A socket of a drone's runtime, as [`RuntimeError`] names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Socket {
    /// The UDP socket talking to program.elf's navdata port (ephemeral).
    Navdata,
    /// The UDP socket sending AT commands to program.elf (ephemeral).
    At,
    /// The UDP socket where link commands and the answers to telemetry arrive
    /// (`link.commands_listen`); telemetry and acknowledgements leave from it.
    Commands,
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
    /// The operating system gave no random seed for the drone's link endpoint.
    #[error("drone {drone}: cannot read /dev/urandom for the link's epoch")]
    Entropy {
        /// The drone.
        drone: u16,
        /// The operating system's reason.
        #[source]
        source: std::io::Error,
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

/// Datagrams and navdata packets queued to a drone's loop at most (what does not fit is dropped
/// and counted: `status` shows it).
pub const QUEUE_CAP: usize = 256;

/// Senders a drone's link endpoint holds sessions for (the least recently heard is forgotten
/// for a new one, which then always gets in).
pub const LINK_SENDERS: usize = 32;
/// Destinations a drone's link endpoint holds sessions with (its telemetry destinations and
/// the localization server's answers).
pub const LINK_DESTINATIONS: usize = 16;

/// The drones listening on one fix address, by id: each one's queue.
type FixRoutes = HashMap<u16, (Sender<Event>, Arc<Queue>)>;

/// A drone's link party.
type DroneEndpoint = Endpoint<LINK_SENDERS, LINK_DESTINATIONS>;

/// The bound on a drone's queue, shared by its readers and its loop.
#[derive(Debug, Default)]
struct Queue {
    /// Events queued and not yet taken.
    queued: AtomicUsize,
    /// Events dropped because the queue was full.
    dropped: AtomicU64,
    /// Datagrams dropped by the readers for a bad MAC (or anything else `link::open` refuses).
    unauthenticated: AtomicU64,
}

impl Queue {
    /// Queues `ev` unless the queue is full (then counts it). False once the loop is gone.
    fn offer(&self, tx: &Sender<Event>, ev: Event) -> bool {
        if self.queued.fetch_add(1, Ordering::AcqRel) >= QUEUE_CAP {
            self.queued.fetch_sub(1, Ordering::AcqRel);
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return true;
        }
        tx.send(ev).is_ok()
    }

    fn taken(&self) {
        self.queued.fetch_sub(1, Ordering::AcqRel);
    }
}

enum Event {
    Navdata(Vec<u8>),
    Fix(Vec<u8>, SocketAddr),
    Command(Vec<u8>, SocketAddr),
    Console(String, Sender<String>, Arc<ConsoleClaim>),
    Subscribe(Sender<String>),
}

/// A console command on its way to the flight core: the core takes it, or the session gives up
/// waiting for it, whichever comes first and once. A session that has told its user "nothing was
/// done" has given it up, and the core, however late it gets to the command, does not run it;
/// a command the core took is answered, however late.
#[derive(Debug, Default)]
struct ConsoleClaim(AtomicU8);

impl ConsoleClaim {
    const PENDING: u8 = 0;
    const TAKEN: u8 = 1;
    const GIVEN_UP: u8 = 2;

    /// The core's side: true if it is to run the command.
    fn take(&self) -> bool {
        self.0
            .compare_exchange(
                Self::PENDING,
                Self::TAKEN,
                Ordering::AcqRel,
                Ordering::Acquire,
            )
            .is_ok()
    }

    /// The session's side: true if the command will never run.
    fn give_up(&self) -> bool {
        self.0
            .compare_exchange(
                Self::PENDING,
                Self::GIVEN_UP,
                Ordering::AcqRel,
                Ordering::Acquire,
            )
            .is_ok()
    }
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
    console: TcpListener,
}

/// Starts `cfg`'s boot controller (`controller`) on `core`: what the run refuses of a
/// configuration before it binds anything.
fn start_boot_controller(core: &mut FlightCore, cfg: &Config, now: Micros) -> Result<()> {
    let id = cfg.core.drone_id;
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
    Ok(())
}

/// Checks `cfg` as [`run`] does before it binds a socket, with the controllers of `registry`:
/// the boot controller (`controller`) is compiled in, its name fits the link, and it starts
/// (constructor and `reset` do not panic). With [`config::load`]'s checks (values, addresses,
/// the key file), `Ok` means [`run`] does not refuse the configuration; it may still fail to
/// bind an address (taken, or not this computer's: [`RuntimeError::Bind`]).
/// `adis-fw --check-config` runs it.
pub fn check(cfg: &Config, registry: &Registry) -> Result<()> {
    let mut core = FlightCore::new(cfg.core.clone(), registry.clone(), 0);
    start_boot_controller(&mut core, cfg, 0)
}

fn bind(cfg: Config, registry: Registry, now: Micros) -> Result<Bound> {
    let id = cfg.core.drone_id;
    let mut core = FlightCore::new(cfg.core.clone(), registry, now);
    start_boot_controller(&mut core, &cfg, now)?;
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
    let mut keys: HashMap<SocketAddr, link::LinkKey> = HashMap::new();
    for b in &bound {
        let a = b.cfg.fixes_listen;
        keys.entry(a).or_insert_with(|| b.cfg.key.clone());
        if let std::collections::hash_map::Entry::Vacant(e) = fix_sockets.entry(a) {
            e.insert(UdpSocket::bind(a).map_err(|source| RuntimeError::Bind {
                drone: None,
                socket: Socket::Fixes,
                addr: a,
                source,
            })?);
        }
    }
    let mut fix_routes: HashMap<SocketAddr, FixRoutes> = HashMap::new();
    let mut fix_replies: HashMap<SocketAddr, UdpSocket> = HashMap::new();
    for (a, s) in &fix_sockets {
        let c = s.try_clone().map_err(|source| RuntimeError::Socket {
            drone: None,
            socket: Socket::Fixes,
            source,
        })?;
        fix_replies.insert(*a, c);
    }
    let mut loops = Vec::new();
    for b in bound {
        let Bound {
            cfg,
            mut core,
            nav,
            at,
            commands,
            console: listener,
        } = b;
        eprintln!(
            "{} {}: drone {} markers {:?}; program.elf at {} / {}; fixes on {}, commands on {}, console on {}",
            cfg.label, env!("CARGO_PKG_VERSION"), cfg.core.drone_id, cfg.core.marker_ids, cfg.navdata_addr, cfg.at_addr,
            cfg.fixes_listen, cfg.commands_listen, cfg.console_listen
        );
        let id = cfg.core.drone_id;
        let seed = || link::os_seed().map_err(|source| RuntimeError::Entropy { drone: id, source });
        let endpoint = DroneEndpoint::new(cfg.key.clone(), id, seed()?);
        let fix_endpoint = DroneEndpoint::new(cfg.key.clone(), id, seed()?);
        let queue = Arc::new(Queue::default());
        let (tx, rx) = mpsc::channel::<Event>();
        fix_routes
            .entry(cfg.fixes_listen)
            .or_default()
            .insert(id, (tx.clone(), queue.clone()));
        let second_handle = |s: &UdpSocket, socket| {
            s.try_clone().map_err(|source| RuntimeError::Socket {
                drone: Some(id),
                socket,
                source,
            })
        };
        let (t, q) = (tx.clone(), queue.clone());
        spawn_udp_reader(
            format!("navdata-{id}"),
            (Some(id), Socket::Navdata),
            second_handle(&nav, Socket::Navdata)?,
            stop.clone(),
            move |d, _| q.offer(&t, Event::Navdata(d.to_vec())),
        )?;
        let (t, q, key) = (tx.clone(), queue.clone(), cfg.key.clone());
        spawn_udp_reader(
            format!("commands-{id}"),
            (Some(id), Socket::Commands),
            second_handle(&commands, Socket::Commands)?,
            stop.clone(),
            move |d, from| {
                if link::open(&key, d).is_err() {
                    q.unauthenticated.fetch_add(1, Ordering::Relaxed);
                    return true;
                }
                q.offer(&t, Event::Command(d.to_vec(), from))
            },
        )?;
        let fix_reply = fix_replies
            .get(&cfg.fixes_listen)
            .map(|s| s.try_clone())
            .transpose()
            .map_err(|source| RuntimeError::Socket {
                drone: Some(id),
                socket: Socket::Fixes,
                source,
            })?;
        spawn_console(listener, &cfg, tx.clone(), stop.clone())?;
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
                    commands,
                    fixes: fix_reply,
                };
                let taps = Taps { tap };
                let mut link = Link {
                    endpoint,
                    fix_endpoint,
                    queue,
                    dedup: Deduplicator::new(),
                    applied_commands: 0,
                };
                main_loop(
                    &mut core, &rx, &now, &cfg, &sockets, &stop, &taps, &mut link,
                )
            })
            .map_err(thread_error(&name))?;
        loops.push((id, handle));
    }
    for (addr, sock) in fix_sockets {
        let routes = fix_routes.remove(&addr).unwrap_or_default();
        let (name, what) = (format!("fixes-{addr}"), (None, Socket::Fixes));
        // The first drone's key on this socket: the drones of one runtime are of one lab.
        let key = keys.get(&addr).cloned();
        spawn_udp_reader(name, what, sock, stop.clone(), move |d, from| {
            // Route by the receiver the datagram names; on a socket of one drone everything
            // goes to it (a Hello to whoever listens, garbage to be counted); its MAC is
            // checked before it is queued.
            let only = if routes.len() == 1 {
                routes.values().next()
            } else {
                None
            };
            let to = link::Header::peek_receiver(d)
                .and_then(|r| routes.get(&r))
                .or(only);
            let Some((tx, q)) = to else {
                return true;
            };
            if key.as_ref().is_none_or(|k| link::open(k, d).is_err()) {
                q.unauthenticated.fetch_add(1, Ordering::Relaxed);
                return true;
            }
            // A drone whose loop ended drops out; the reader goes on for the others.
            let _ = q.offer(tx, Event::Fix(d.to_vec(), from));
            true
        })?;
    }
    let mut result = Ok(());
    for (id, h) in loops {
        let r = match h.join() {
            Ok(r) => r,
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
    /// Commands in, telemetry and acknowledgements out, answers to telemetry in.
    commands: UdpSocket,
    /// The (shared) fix socket, to answer the localization server's `Hello`s.
    fixes: Option<UdpSocket>,
}

/// A drone loop's view of the [`Tap`].
struct Taps {
    tap: Option<Tap>,
}

impl Taps {
    fn received(&self, h: &link::Header, m: &Message) {
        if let Some(t) = &self.tap {
            t(h, m);
        }
    }

    /// A message just sealed into `datagram`.
    fn sent(&self, datagram: &[u8], m: &Message) {
        if let Some(t) = &self.tap {
            if let Some(h) = header_of(datagram) {
                t(&h, m);
            }
        }
    }
}

/// The header of a datagram this runtime sealed (the MAC is not checked: it is ours).
fn header_of(datagram: &[u8]) -> Option<link::Header> {
    let b: &[u8; link::HEADER_LEN] = datagram.get(..link::HEADER_LEN)?.try_into().ok()?;
    let kind = link::Kind::from_byte(b[5])?;
    let u64_at = |at: usize| -> Option<u64> {
        Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
    };
    Some(link::Header::new(
        kind,
        u16::from_le_bytes([b[6], b[7]]),
        u16::from_le_bytes([b[8], b[9]]),
        u64_at(10)?,
        u64_at(18)?,
        u64_at(26)?,
    ))
}

/// A drone loop's link state: its endpoints, its queue's counters, the command window.
struct Link {
    /// The command socket's party (commands in, telemetry out).
    endpoint: DroneEndpoint,
    /// The fix socket's party.
    fix_endpoint: DroneEndpoint,
    queue: Arc<Queue>,
    dedup: Deduplicator<COMMAND_WINDOW>,
    applied_commands: u64,
}

impl Link {
    fn stats(&self) -> String {
        let line = |what: &str, c: &navdata::link::session::Counters| {
            format!(
                "link {what}: {} accepted, {} bad MAC, {} replayed, {} stale, {} for another receiver, {} of unknown sessions, {} unexpected answers, {} malformed; sessions {} granted, {} opened, {} joined, {} refused, {} answers rate-limited, {} senders forgotten",
                c.accepted, c.bad_mac, c.replayed, c.stale, c.wrong_receiver, c.unknown_session, c.unexpected_reply, c.malformed,
                c.sessions_granted, c.sessions_opened, c.sessions_joined, c.refusals_sent, c.replies_limited, c.evicted,
            )
        };
        let q = &self.queue;
        format!(
            "{}\n{}\nqueue: {} dropped full, {} dropped unauthenticated; commands: {} applied, {} retries answered from the window",
            line("fixes", self.fix_endpoint.counters()),
            line("commands", self.endpoint.counters()),
            q.dropped.load(Ordering::Relaxed), q.unauthenticated.load(Ordering::Relaxed),
            self.applied_commands, self.dedup.duplicates()
        )
    }
}

#[allow(clippy::too_many_arguments)]
fn main_loop(
    core: &mut FlightCore,
    rx: &Receiver<Event>,
    now: &dyn Fn() -> Micros,
    cfg: &Config,
    sockets: &Sockets,
    stop: &Stop,
    taps: &Taps,
    link: &mut Link,
) -> Result<()> {
    let Sockets {
        nav,
        at,
        commands: cmd_sock,
        fixes: fix_sock,
    } = sockets;
    let mut subscribers: Vec<Sender<String>> = Vec::new();
    let mut last_log = 0u64;
    let mut buf = vec![0u8; link::MAX_DATAGRAM];
    let mut land_by: Option<Micros> = None;
    // The server's fix socket: where the last fix came from.
    let mut fix_source: Option<SocketAddr> = None;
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
                    link.queue.taken();
                    if let Ok(n) = Navdata::parse(&b) {
                        core.on_navdata(now(), &n);
                    }
                }
                Event::Fix(b, from) => {
                    link.queue.taken();
                    let r = link.fix_endpoint.receive(&b, now(), &mut buf);
                    if let (Some(n), Some(s)) = (r.answer, fix_sock) {
                        let _ = s.send_to(buf.get(..n).unwrap_or(&[]), from);
                    }
                    match &r.outcome {
                        Ok(Delivery::Data(h, msg @ Message::PositionFix(_))) => {
                            if let Message::PositionFix(f) = msg {
                                let t = now();
                                for m in &f.markers {
                                    core.on_fix(t, m);
                                }
                            }
                            // The time requests go where the fixes come from.
                            fix_source = Some(from);
                            taps.received(h, msg);
                        }
                        Ok(Delivery::Reply(h, Message::TimeReply(rep))) => {
                            core.on_time_reply(now(), h.epoch, rep);
                        }
                        _ => {}
                    }
                }
                Event::Command(b, from) => {
                    link.queue.taken();
                    let r = link.endpoint.receive(&b, now(), &mut buf);
                    if let Some(n) = r.answer {
                        let _ = cmd_sock.send_to(buf.get(..n).unwrap_or(&[]), from);
                    }
                    if let Ok(Delivery::Data(h, msg @ Message::Command(_))) = &r.outcome {
                        if let Message::Command(c) = msg {
                            taps.received(h, msg);
                            let mut applied = false;
                            let Link {
                                dedup,
                                applied_commands,
                                endpoint,
                                ..
                            } = &mut *link;
                            let result = dedup.apply(h.sender, h.grant, c.id, || {
                                applied = true;
                                *applied_commands += 1;
                                core.on_action(now(), &c.action)
                            });
                            urgent = applied && matches!(c.action, Action::Emergency);
                            let ack = Message::CommandAck(link::CommandAck { id: c.id, result });
                            if let Ok(n) = endpoint.answer(h, &ack, &mut buf) {
                                let d = buf.get(..n).unwrap_or(&[]);
                                let _ = cmd_sock.send_to(d, from);
                                taps.sent(d, &ack);
                            }
                        }
                    }
                }
                Event::Console(line, reply, claim) => {
                    // A command its session gave up on was never done, and is not.
                    if claim.take() {
                        let link_stats = link.stats();
                        let (text, is_emergency) = console_command(core, now(), &line, &link_stats);
                        urgent = is_emergency;
                        let _ = reply.send(text);
                    }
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
            if let (Some(q), Some(to), Some(s)) = (out.time_request, fix_source, fix_sock) {
                // In the session held with the server's fix socket (a Hello first).
                let msg = Message::TimeRequest(q);
                if let Ok(sent) = link.fix_endpoint.send(to, ANY_RECEIVER, &msg, t, &mut buf) {
                    if let Some(n) = sent.bytes() {
                        let _ = s.send_to(buf.get(..n).unwrap_or(&[]), to);
                    }
                }
            }
            if let Some(tel) = out.telemetry {
                let msg = Message::Telemetry(tel);
                for to in &cfg.telemetry_to {
                    if let Ok(sent) = link.endpoint.send(*to, ANY_RECEIVER, &msg, t, &mut buf) {
                        if let Some(n) = sent.bytes() {
                            let d = buf.get(..n).unwrap_or(&[]);
                            let _ = cmd_sock.send_to(d, to);
                            if matches!(sent, navdata::link::session::Sent::Data(_)) {
                                taps.sent(d, &msg);
                            }
                        }
                    }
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
        "{:?} at {p}, fix age {} ms ({}), altitude {:.2} m, yaw {:.1} deg, battery {:.0} %, controller {}, failsafe {:?}{why}",
        s.phase,
        if s.fix_age_s.is_finite() { format!("{:.0}", s.fix_age_s * 1000.0) } else { "-".into() },
        fix_age_text(core, t),
        s.altitude_m,
        s.attitude.yaw_rad.to_degrees(),
        s.battery_percent,
        core.controller_name().unwrap_or("none"),
        core.failsafe()
    )
}

/// How fix ages are judged: "fix age: absolute (server clock ± error)" with the time
/// exchange's estimate, "fix age: relative" without.
pub fn fix_age_text(core: &FlightCore, t: Micros) -> String {
    match core.server_clock().estimate(t) {
        Some(e) => format!(
            "fix age: absolute, server clock {:+} us ± {} us",
            e.offset_us, e.error_us
        ),
        None => "fix age: relative".into(),
    }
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
                "{}\n{link_stats}\nlink {:?}; navdata {} packets, fixes {} used / {} other drones' / {} rejected / {} too late (fix clock restarted {} times) / {} too old by the server clock ({} judged so; time replies {} taken, {} refused), controller faults {}\nloop: {} ticks, period p50 {} us p99 {} us, lateness p99 {} us, max {} us, overruns {}; fix to tick p50 {} us p95 {} us ({} fixes)\nset-point {:?}, params {:?}",
                status_line(core, t), core.link_state(), c.navdata, c.fixes, c.fixes_foreign, c.fixes_rejected, c.fixes_late, core.fix_clock().rebases(), c.fixes_old, c.fixes_absolute, c.time_samples[0], c.time_samples[1], c.controller_faults,
                st.ticks, st.period_percentile_us(0.5), st.period_percentile_us(0.99), st.lateness_percentile_us(0.99), st.max_lateness_us, st.overruns, st.fix_wait_percentile_us(0.5), st.fix_wait_percentile_us(0.95), st.fix_waits(),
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
        ConsoleCommand::Log | ConsoleCommand::Quit | ConsoleCommand::Auth(_) => String::new(),
    };
    (text, false)
}

/// The console's accept loop: at most `console_limits.max_clients` connections at once, each
/// in a thread of its own (two while its `log` feed is on), sharing one [`Throttle`] of wrong
/// answers. Who keeps a slot when connections come faster than they log in is
/// [`console::Admission`]'s: a newcomer replaces a connection that has not logged in (one
/// peer's oldest beyond its share, else the oldest), and only a console full of logged-in
/// connections answers `busy`.
fn spawn_console(listener: TcpListener, cfg: &Config, tx: Sender<Event>, stop: Stop) -> Result<()> {
    let id = cfg.core.drone_id;
    let name = format!("console-{id}");
    let ctx = Arc::new(ConsoleContext {
        key: ConsoleKey::new(&cfg.key),
        drone_id: id,
        banner: cfg.console_banner.clone(),
        limits: cfg.console_limits,
        throttle: Mutex::new(Throttle::default()),
        start: Instant::now(),
        slots: Mutex::new(Slots::default()),
    });
    std::thread::Builder::new()
        .name(name.clone())
        .spawn(move || {
            while !stop.finished() {
                let (conn, peer) = match listener.accept() {
                    Ok(c) => c,
                    Err(_) => {
                        std::thread::sleep(Duration::from_millis(50));
                        continue;
                    }
                };
                let _ = conn.set_nonblocking(false);
                let _ = conn.set_write_timeout(Some(Duration::from_secs(5)));
                let admitted = {
                    let mut slots = ctx.slots();
                    let now = ctx.now();
                    match slots
                        .admission
                        .admit(peer.ip(), now, ctx.limits.max_clients)
                    {
                        console::Admit::Busy => None,
                        console::Admit::In { id, evict } => {
                            if let Some(old) = evict.and_then(|e| slots.open.remove(&e)) {
                                // Its thread sees the closed socket, ends and leaves (a no-op).
                                let _ = old.shutdown(std::net::Shutdown::Both);
                            }
                            if let Ok(c) = conn.try_clone() {
                                slots.open.insert(id, c);
                            }
                            Some(id)
                        }
                    }
                };
                let Some(slot_id) = admitted else {
                    let mut c = &conn;
                    let _ = c.write_all(b"busy\r\n");
                    let _ = conn.shutdown(std::net::Shutdown::Both);
                    continue;
                };
                let slot = Slot(ctx.clone(), slot_id);
                let (tx, ctx, stop) = (tx.clone(), ctx.clone(), stop.clone());
                // A thread that cannot start frees its slot (the closure and its guard drop).
                let _ = std::thread::Builder::new()
                    .name(format!("console-client-{id}"))
                    .spawn(move || {
                        let slot = slot;
                        console_session(&conn, &tx, &ctx, &stop, slot.1);
                        let _ = conn.shutdown(std::net::Shutdown::Both);
                    });
            }
        })
        .map_err(thread_error(&name))?;
    Ok(())
}

/// What a console's connections share.
struct ConsoleContext {
    key: ConsoleKey,
    drone_id: u16,
    banner: String,
    limits: console::ConsoleLimits,
    throttle: Mutex<Throttle>,
    /// The sessions' clock.
    start: Instant,
    /// Who holds a slot, and their sockets (to close one that is replaced).
    slots: Mutex<Slots>,
}

/// The console's slots: the admission policy and the open connections by id.
#[derive(Default)]
struct Slots {
    admission: console::Admission,
    open: std::collections::HashMap<u64, TcpStream>,
}

impl ConsoleContext {
    fn now(&self) -> Micros {
        self.start.elapsed().as_micros() as Micros
    }

    fn slots(&self) -> std::sync::MutexGuard<'_, Slots> {
        self.slots.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A connection's slot, given back when its thread ends.
struct Slot(Arc<ConsoleContext>, u64);

impl Drop for Slot {
    fn drop(&mut self) {
        let mut slots = self.0.slots();
        slots.admission.left(self.1);
        slots.open.remove(&self.1);
    }
}

/// A fresh nonce from the operating system's RNG (`/dev/urandom`: the drone's 2.6.32 kernel
/// has no `getrandom` call).
fn fresh_nonce() -> std::io::Result<[u8; console::NONCE_LEN]> {
    let mut n = [0u8; console::NONCE_LEN];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut n)?;
    Ok(n)
}

fn console_session(
    conn: &TcpStream,
    tx: &Sender<Event>,
    ctx: &ConsoleContext,
    stop: &Stop,
    slot_id: u64,
) {
    let mut conn = conn;
    let _ = conn.set_nodelay(true);
    let mut w = match conn.try_clone() {
        Ok(w) => w,
        Err(_) => return,
    };
    let nonce = match fresh_nonce() {
        Ok(n) => n,
        Err(e) => {
            let _ =
                w.write_all(format!("error: no random challenge ({e}): closing\r\n").as_bytes());
            return;
        }
    };
    let mut session = Session::new(ctx.key.clone(), ctx.drone_id, nonce, ctx.limits, ctx.now());
    let _ = w.write_all(&console::GREETING_NEGOTIATION);
    let _ = w.write_all(session.greeting(&ctx.banner).as_bytes());
    let mut dec = TelnetDecoder::default();
    let mut buf = [0u8; 1024];
    // The log feed: a thread writing the 2 Hz status lines while `logging`, until `alive` is
    // cleared (joined before the connection's slot is given back).
    let logging = Arc::new(AtomicBool::new(false));
    let alive = Arc::new(AtomicBool::new(true));
    let mut log_feed: Option<std::thread::JoinHandle<()>> = None;
    let close = |w: &mut TcpStream, text: &str| {
        let _ = w.write_all(format!("{text}\r\n").as_bytes());
    };
    'session: while !stop.finished() {
        let now = ctx.now();
        if let Some(why) = session.expired(now) {
            close(&mut w, &why);
            break;
        }
        // Wake up by the deadline, and at least once a second to see `stop`.
        let wait = session
            .deadline()
            .saturating_sub(now)
            .clamp(1_000, 1_000_000);
        let _ = conn.set_read_timeout(Some(Duration::from_micros(wait)));
        let n = match conn.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                continue
            }
            Err(_) => break,
        };
        let out = dec.feed(buf.get(..n).unwrap_or(&[]));
        if !out.reply.is_empty() {
            let _ = w.write_all(&out.reply);
        }
        for input in &out.lines {
            let was_in = session.authenticated();
            let step = {
                let mut th = ctx.throttle.lock().unwrap_or_else(|p| p.into_inner());
                session.on_input(ctx.now(), input, &mut th)
            };
            if !was_in && session.authenticated() {
                ctx.slots().admission.logged_in(slot_id);
            }
            let reply = match step {
                Step::Close(text) => {
                    close(&mut w, &text);
                    break 'session;
                }
                Step::Reply(text) => text,
                Step::Run(ConsoleCommand::Log) => {
                    let on = !logging.load(Ordering::Relaxed);
                    logging.store(on, Ordering::Relaxed);
                    if on && log_feed.is_none() {
                        let (stx, srx) = mpsc::channel::<String>();
                        if tx.send(Event::Subscribe(stx)).is_err() {
                            break 'session;
                        }
                        let Ok(mut w2) = w.try_clone() else {
                            break 'session;
                        };
                        let (flag, alive) = (logging.clone(), alive.clone());
                        log_feed = std::thread::Builder::new()
                            .name(format!("console-log-{}", ctx.drone_id))
                            .spawn(move || {
                                for l in srx {
                                    if !alive.load(Ordering::Relaxed) {
                                        return;
                                    }
                                    if flag.load(Ordering::Relaxed)
                                        && w2
                                            .write_all(format!("[log] {l}\r\n").as_bytes())
                                            .is_err()
                                    {
                                        return;
                                    }
                                }
                            })
                            .ok();
                    }
                    if on { "log on" } else { "log off" }.to_string()
                }
                Step::Run(_) => {
                    let Input::Line(line) = input else {
                        continue;
                    };
                    let (rtx, rrx) = mpsc::channel();
                    let claim = Arc::new(ConsoleClaim::default());
                    if tx
                        .send(Event::Console(line.clone(), rtx, claim.clone()))
                        .is_err()
                    {
                        break 'session;
                    }
                    let wait = Duration::from_micros(ctx.limits.answer_timeout_us);
                    match rrx.recv_timeout(wait) {
                        Ok(text) => text,
                        // The loop ended (the firmware is stopping): the command went with it.
                        Err(RecvTimeoutError::Disconnected) => {
                            "error: the flight core has stopped: nothing was done".into()
                        }
                        Err(RecvTimeoutError::Timeout) if claim.give_up() => format!(
                            "error: the flight core did not answer within {:.1} s: nothing was done",
                            wait.as_secs_f64()
                        ),
                        // Taken as the wait ended: its answer is on its way.
                        Err(RecvTimeoutError::Timeout) => rrx.recv().unwrap_or_else(|_| {
                            "error: the flight core stopped while it ran the command".into()
                        }),
                    }
                }
            };
            let mut text = reply.replace('\n', "\r\n");
            if !text.is_empty() {
                text.push_str("\r\n");
            }
            text.push_str(session.prompt());
            if w.write_all(text.as_bytes()).is_err() {
                break 'session;
            }
        }
    }
    // The log feed holds a clone of the stream: close it for everyone, then wait for the
    // feed (it ends at its next line, within half a second).
    alive.store(false, Ordering::Relaxed);
    let _ = conn.shutdown(std::net::Shutdown::Both);
    if let Some(h) = log_feed {
        let _ = h.join();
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

    fn config(d: &std::path::Path, extra_top: &str, link_extra: &str) -> Config {
        std::fs::write(d.join("lab.key"), "ab".repeat(32)).unwrap();
        let text = format!(
            "drone_id = 7\nmarker_ids = [7]\n{extra_top}\n[link]\nkey_file = \"lab.key\"\n{link_extra}\n[console]\nlisten = \"127.0.0.1:0\"\n"
        );
        config::parse(&text, d).unwrap()
    }

    /// Reads from a console connection until `want` is in what it said.
    fn read_until(s: &mut TcpStream, out: &mut String, want: &str) {
        let mut buf = [0u8; 1024];
        while !out.contains(want) {
            match s.read(&mut buf) {
                Ok(n) if n > 0 => out.push_str(&String::from_utf8_lossy(&buf[..n])),
                r => panic!("the console closed or stalled ({r:?}) before {want:?}: {out:?}"),
            }
        }
    }

    #[test]
    fn a_console_command_the_core_was_too_late_for_is_never_done() {
        // A session whose flight core does not answer within the answer timeout (a stalled or
        // overloaded loop) tells its user nothing was done, and the core, when it gets to the
        // command, does not run it. A command the core takes in time is answered as ever.
        let lab = navdata::link::LinkKey::from_hex(&"ab".repeat(32)).unwrap();
        let ctx = ConsoleContext {
            key: ConsoleKey::new(&lab),
            drone_id: 7,
            banner: "test".into(),
            limits: console::ConsoleLimits {
                answer_timeout_us: 100_000,
                ..console::ConsoleLimits::default()
            },
            throttle: Mutex::new(Throttle::default()),
            start: Instant::now(),
            slots: Mutex::new(Slots::default()),
        };
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = mpsc::channel::<Event>();
        let server = std::thread::spawn(move || {
            let (conn, _) = listener.accept().unwrap();
            console_session(&conn, &tx, &ctx, &Stop::new(), 0);
        });
        let mut c = TcpStream::connect(addr).unwrap();
        c.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let mut said = String::new();
        read_until(&mut c, &mut said, console::LOGIN_PROMPT);
        let (id, nonce) = console::parse_challenge(&said).unwrap();
        let answer = ConsoleKey::new(&lab).answer(id, &nonce);
        c.write_all(format!("auth {}\r\ntakeoff\r\n", console::to_hex(&answer)).as_bytes())
            .unwrap();
        // Nobody takes the command: after 0.1 s the session gives up.
        read_until(&mut c, &mut said, "nothing was done");
        assert!(
            said.contains("error: the flight core did not answer within 0.1 s: nothing was done"),
            "{said}"
        );
        // The core gets to it late: it is not to run it.
        match rx.recv_timeout(Duration::from_secs(10)).unwrap() {
            Event::Console(line, _, claim) => {
                assert_eq!(line, "takeoff");
                assert!(!claim.take(), "a command given up on would still run");
            }
            _ => panic!("not a console command"),
        }
        // Taken in time: answered.
        c.write_all(b"status\r\n").unwrap();
        match rx.recv_timeout(Duration::from_secs(10)).unwrap() {
            Event::Console(line, reply, claim) => {
                assert_eq!(line, "status");
                assert!(claim.take());
                reply.send("all well".into()).unwrap();
            }
            _ => panic!("not a console command"),
        }
        read_until(&mut c, &mut said, "all well");
        c.write_all(b"quit\r\n").unwrap();
        server.join().unwrap();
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
