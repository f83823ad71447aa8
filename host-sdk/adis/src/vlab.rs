//! The simulated lab on a virtual clock: simulated drones ([`SimDrone`]), their flight cores
//! ([`FlightCore`], the code `adis-fw` runs, with its runtime's glue: navdata parsing, AT
//! batches, the authenticated link, command deduplication and acks, telemetry sealing), the
//! localization server's cycle ([`ServerCore`], its synthetic cameras fed with the ground
//! truth the simulator sends) and a host that sends reliable commands, all stepped by ONE
//! clock in discrete events. No thread, no socket, no wall clock: a 60 s flight takes as long
//! as its computation, and the same configuration gives bit-identical results on every run.
//!
//! ## Clock domains
//!
//! | domain | type | maps from [`VirtualTime`] `v` |
//! |---|---|---|
//! | the lab's clock | [`VirtualTime`] (us since the lab started) | `v` |
//! | simulated drone k (its `now_us`) | `u64` us | `v` (the simulator starts with the lab) |
//! | firmware of drone k ([`Micros`] since its boot) | [`Micros`] | `v - boot_at_us(k)` (booted [`VlabDrone::boot_at_us`] after the lab's start; before that it does not exist) |
//! | the localization server ([`ServerTime`] since its start) | [`ServerTime`] | `v - server_start_us` |
//! | the host's command client | `u64` us | `v` |
//!
//! ## The network
//!
//! Every datagram the real lab sends over UDP travels here as its real bytes between the
//! real addresses of the lab file and the firmware configurations: navdata and AT commands
//! between a firmware and its drone (the *onboard* segment: 127.0.0.1 on the drone), sealed
//! fixes, telemetry, commands and acks, the ground truth and its subscriptions (the *lab*
//! segment: the lab's Wi-Fi and Ethernet). Each segment has a delay, a jitter (uniform in
//! `[0, jitter_us]`, so datagrams may be reordered as UDP may) and a loss rate, drawn from one
//! seeded RNG ([`NetParams`]). Datagrams in flight to one address are bounded
//! ([`NetParams::queue_capacity`]; more are dropped and counted), and so is the host's inbox
//! ([`HOST_INBOX`]). Datagrams to an address nobody has are dropped and counted (`unrouted`),
//! as the kernel would.
//!
//! ## Events
//!
//! [`VirtualLab::run_until`] repeatedly takes the earliest of: a datagram's delivery, a
//! simulated drone's next navdata packet or ground-truth sample, a firmware's boot or next
//! tick, the server's next cycle, the host's next command retry; it moves the clock there and
//! runs every component due, in a fixed order (drones, firmwares, server, host), delivering
//! what they send at once if its delay is zero. Ties are broken by the order of sending.

use adis_common::rng::Rng;
use adis_localize::config::Lab;
use adis_localize::schedule::ServerTime;
use adis_localize::server_core::{ServerCore, ServerStats};
use adis_sim::{SimDrone, SimParams, Truth};
use drone_fw::core::{FlightCore, Micros};
use drone_fw::registry::Registry;
use drone_fw::runtime::{Config as FwConfig, COMMAND_WINDOW};
use navdata::link::session::{Delivery, Endpoint};
use navdata::link::{self, AckResult, Action, Message};
use navdata::reliable::{CommandSender, Deduplicator, Poll, RetryPolicy};
use navdata::Navdata;
use std::cmp::{Ordering, Reverse};
use std::collections::{BinaryHeap, HashMap, VecDeque};
use std::net::{IpAddr, SocketAddr};

/// The lab's one clock: microseconds since the lab started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct VirtualTime {
    us: u64,
}

impl VirtualTime {
    /// The lab's start.
    pub const ZERO: VirtualTime = VirtualTime { us: 0 };

    /// `us` microseconds after the start.
    pub const fn from_us(us: u64) -> VirtualTime {
        VirtualTime { us }
    }

    /// `ms` milliseconds after the start.
    pub const fn from_ms(ms: u64) -> VirtualTime {
        VirtualTime {
            us: ms.saturating_mul(1000),
        }
    }

    /// `s` seconds after the start (negative or not a number: the start).
    pub fn from_secs_f64(s: f64) -> VirtualTime {
        VirtualTime {
            us: if s.is_finite() && s > 0.0 {
                (s * 1e6) as u64
            } else {
                0
            },
        }
    }

    /// Microseconds since the start.
    pub const fn as_us(self) -> u64 {
        self.us
    }

    /// Seconds since the start.
    pub fn as_secs_f64(self) -> f64 {
        self.us as f64 * 1e-6
    }

    /// `us` microseconds later.
    pub const fn plus_us(self, us: u64) -> VirtualTime {
        VirtualTime {
            us: self.us.saturating_add(us),
        }
    }
}

impl std::fmt::Display for VirtualTime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.6} s", self.as_secs_f64())
    }
}

/// How one segment of the network treats a datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkProfile {
    /// Fixed delay, us.
    pub delay_us: u64,
    /// Extra delay, uniform in `[0, jitter_us]`, us.
    pub jitter_us: u64,
    /// Fraction of datagrams lost, in `[0, 1]`.
    pub loss: f64,
}

impl LinkProfile {
    /// No delay, no jitter, no loss.
    pub const IDEAL: LinkProfile = LinkProfile {
        delay_us: 0,
        jitter_us: 0,
        loss: 0.0,
    };
}

/// Which segment a datagram crosses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Segment {
    /// Between a firmware and its drone's `program.elf` (navdata, AT commands).
    Onboard,
    /// The lab network: fixes, telemetry, commands, acks, ground truth.
    Lab,
}

/// The network's behaviour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetParams {
    /// Navdata and AT commands (127.0.0.1 on the drone).
    pub onboard: LinkProfile,
    /// Everything else.
    pub lab: LinkProfile,
    /// Datagrams in flight to one address at most; more are dropped (a full socket buffer).
    pub queue_capacity: usize,
    /// Seed of the jitter and the losses.
    pub seed: u64,
}

impl Default for NetParams {
    /// Loopback onboard (50 us), a quiet lab network (0.5 ms + up to 0.3 ms, no loss).
    fn default() -> Self {
        NetParams {
            onboard: LinkProfile {
                delay_us: 50,
                jitter_us: 0,
                loss: 0.0,
            },
            lab: LinkProfile {
                delay_us: 500,
                jitter_us: 300,
                loss: 0.0,
            },
            queue_capacity: 1024,
            seed: 1,
        }
    }
}

/// Counters of the network.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NetCounters {
    /// Datagrams sent.
    pub sent: u64,
    /// Datagrams delivered to a component.
    pub delivered: u64,
    /// Datagrams lost (the segment's loss rate).
    pub lost: u64,
    /// Datagrams dropped because [`NetParams::queue_capacity`] were in flight to the address.
    pub overflow: u64,
    /// Datagrams to an address no component has.
    pub unrouted: u64,
    /// Datagrams to an address cut off ([`VirtualLab::cut`]).
    pub cut: u64,
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct InFlight {
    at: VirtualTime,
    seq: u64,
    from: SocketAddr,
    to: SocketAddr,
    bytes: Vec<u8>,
}

impl Ord for InFlight {
    fn cmp(&self, other: &Self) -> Ordering {
        (self.at, self.seq).cmp(&(other.at, other.seq))
    }
}

impl PartialOrd for InFlight {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

#[derive(Debug)]
struct Network {
    params: NetParams,
    rng: Rng,
    heap: BinaryHeap<Reverse<InFlight>>,
    per_dest: HashMap<SocketAddr, usize>,
    delivered_to: HashMap<SocketAddr, u64>,
    cut: Vec<SocketAddr>,
    /// Per-destination loss rates that replace their segment's (a lossy relay in front).
    lossy: Vec<(SocketAddr, f64)>,
    seq: u64,
    counters: NetCounters,
    /// FNV-1a over every delivery (time, addresses, bytes): equal digests, equal runs.
    digest: u64,
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0100_0000_01b3;

fn fnv(mut h: u64, bytes: &[u8]) -> u64 {
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(FNV_PRIME);
    }
    h
}

fn addr_bytes(a: &SocketAddr) -> Vec<u8> {
    let mut v = match a.ip() {
        IpAddr::V4(ip) => ip.octets().to_vec(),
        IpAddr::V6(ip) => ip.octets().to_vec(),
    };
    v.extend_from_slice(&a.port().to_le_bytes());
    v
}

impl Network {
    fn new(params: NetParams) -> Network {
        Network {
            params,
            rng: Rng::new(params.seed),
            heap: BinaryHeap::new(),
            per_dest: HashMap::new(),
            delivered_to: HashMap::new(),
            cut: Vec::new(),
            lossy: Vec::new(),
            seq: 0,
            counters: NetCounters::default(),
            digest: FNV_OFFSET,
        }
    }

    fn send(
        &mut self,
        now: VirtualTime,
        segment: Segment,
        from: SocketAddr,
        to: SocketAddr,
        bytes: &[u8],
    ) {
        self.counters.sent += 1;
        let mut p = match segment {
            Segment::Onboard => self.params.onboard,
            Segment::Lab => self.params.lab,
        };
        if let Some((_, l)) = self.lossy.iter().find(|(a, _)| *a == to) {
            p.loss = *l;
        }
        // Draw both numbers whatever happens, so one datagram's fate does not shift the
        // draws of the others.
        let lost = self.rng.uniform() < p.loss;
        let jitter = (self.rng.uniform() * (p.jitter_us as f64 + 1.0)) as u64;
        if lost {
            self.counters.lost += 1;
            return;
        }
        if self.cut.contains(&to) {
            self.counters.cut += 1;
            return;
        }
        let n = self.per_dest.entry(to).or_insert(0);
        if *n >= self.params.queue_capacity {
            self.counters.overflow += 1;
            return;
        }
        *n += 1;
        self.seq += 1;
        self.heap.push(Reverse(InFlight {
            at: now.plus_us(p.delay_us.saturating_add(jitter.min(p.jitter_us))),
            seq: self.seq,
            from,
            to,
            bytes: bytes.to_vec(),
        }));
    }

    fn next_delivery(&self) -> Option<VirtualTime> {
        self.heap.peek().map(|Reverse(d)| d.at)
    }

    fn pop_due(&mut self, now: VirtualTime) -> Option<InFlight> {
        if self.next_delivery()? > now {
            return None;
        }
        let Reverse(d) = self.heap.pop()?;
        if let Some(n) = self.per_dest.get_mut(&d.to) {
            *n = n.saturating_sub(1);
        }
        *self.delivered_to.entry(d.to).or_insert(0) += 1;
        let mut h = fnv(self.digest, &d.at.as_us().to_le_bytes());
        h = fnv(h, &addr_bytes(&d.from));
        h = fnv(h, &addr_bytes(&d.to));
        self.digest = fnv(h, &d.bytes);
        Some(d)
    }
}

/// One simulated drone of the lab and its firmware.
#[derive(Debug, Clone)]
pub struct VlabDrone {
    /// The simulated drone.
    pub sim: SimParams,
    /// Its address: navdata, AT commands and ground truth on the real drone's ports
    /// (5554, 5556, 5560); a lab file's `truth` address names it.
    pub sim_ip: IpAddr,
    /// Its firmware's configuration (adis-fw's file: `drone_fw::runtime::config`). The
    /// firmware reaches the drone at `navdata_addr` and `at_addr`, listens at `fixes_listen`
    /// and `commands_listen` and sends telemetry to `telemetry_to`.
    pub fw: FwConfig,
    /// When the firmware boots, us after the lab's start (its clock starts there).
    pub boot_at_us: u64,
}

/// The virtual lab's configuration.
#[derive(Debug, Clone)]
pub struct VlabConfig {
    /// The lab file (cameras, markers with their `truth` addresses, drones' fix addresses,
    /// subscribers, `telemetry_listen`).
    pub lab: Lab,
    /// The drones.
    pub drones: Vec<VlabDrone>,
    /// The network.
    pub net: NetParams,
    /// When the server starts, us after the lab's start.
    pub server_start_us: u64,
    /// The address the server sends from (fixes and truth subscriptions).
    pub server_addr: SocketAddr,
    /// The host: its command client sends from here and gets the acks here.
    pub host_commands_addr: SocketAddr,
    /// Addresses whose datagrams go to the host's inbox ([`VirtualLab::take_inbox`]): the
    /// lab's subscribers, a telemetry port.
    pub host_listen: Vec<SocketAddr>,
    /// The host command client's link sender id and retry policy.
    pub host_sender_id: u16,
    /// Retry policy of the host's commands.
    pub policy: RetryPolicy,
}

/// Why a virtual lab cannot be built or a command sent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum VlabError {
    /// Two components claim one address.
    #[error("address {addr} is used twice ({what})")]
    AddressTaken {
        /// The address.
        addr: SocketAddr,
        /// By what.
        what: String,
    },
    /// A firmware's controller to start at boot is not compiled in (or its name too long).
    #[error("drone {drone}: controller {name:?} is not compiled in")]
    UnknownController {
        /// The drone.
        drone: u16,
        /// The name given.
        name: String,
    },
    /// No drone of that id.
    #[error("no drone {drone} in the lab")]
    NoDrone {
        /// The id asked for.
        drone: u16,
    },
    /// The host has too many commands awaiting acks for that drone.
    #[error("drone {drone}: too many commands awaiting their acknowledgement")]
    CommandsFull {
        /// The drone.
        drone: u16,
    },
    /// The virtual clock cannot go back.
    #[error("the virtual clock is at {now}, it cannot go back to {to}")]
    Backwards {
        /// Now.
        now: VirtualTime,
        /// Where it was asked to go.
        to: VirtualTime,
    },
    /// The components kept sending to each other at one instant (a zero-delay loop).
    #[error("more than {limit} rounds at {at} without the clock moving (a zero-delay loop)")]
    Livelock {
        /// When.
        at: VirtualTime,
        /// The bound.
        limit: u32,
    },
}

/// Datagrams the host's inbox holds at most (older ones are dropped and counted).
pub const HOST_INBOX: usize = 8192;
/// Rounds at one instant before [`VlabError::Livelock`].
pub const MAX_ROUNDS_PER_INSTANT: u32 = 10_000;
/// A simulated drone sends its ground truth to each subscriber every this many us of
/// simulated time, as `adis_sim::net` does.
pub use adis_sim::net::TRUTH_PERIOD_US;

/// A link message that reached one of the host's addresses and its link endpoint took (the
/// handshakes are answered there and not listed).
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    /// When.
    pub at: VirtualTime,
    /// From.
    pub from: SocketAddr,
    /// To (one of [`VlabConfig::host_listen`]).
    pub to: SocketAddr,
    /// The datagram's header.
    pub header: link::Header,
    /// The message.
    pub message: Message,
}

/// A firmware's link party, as the runtime's.
type FwEndpoint =
    Endpoint<{ drone_fw::runtime::LINK_SENDERS }, { drone_fw::runtime::LINK_DESTINATIONS }>;

/// The seed of a party's link endpoint in the virtual lab: deterministic (the same run
/// twice), distinct per party and per start.
fn vlab_seed(what: &str, id: u16, start_us: u64) -> [u8; 32] {
    let mut seed = [0u8; 32];
    for (i, chunk) in seed.chunks_mut(8).enumerate() {
        let mut h = fnv(0xcbf2_9ce4_8422_2325 ^ i as u64, what.as_bytes());
        h = fnv(h, &id.to_le_bytes());
        h = fnv(h, &start_us.to_le_bytes());
        chunk.copy_from_slice(&h.to_le_bytes());
    }
    seed
}

/// A command's outcome at the host.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandOutcome {
    /// The drone.
    pub drone: u16,
    /// The command's id ([`VirtualLab::command`]'s answer).
    pub id: u32,
    /// The drone's answer (None: no ack before the policy's deadline).
    pub result: Option<AckResult>,
    /// Datagrams sent for it.
    pub attempts: u32,
    /// When the host learnt it.
    pub at: VirtualTime,
}

#[derive(Debug)]
struct SimNode {
    drone: SimDrone,
    navdata: SocketAddr,
    at: SocketAddr,
    truth: SocketAddr,
    nav_client: Option<SocketAddr>,
    truth_subs: Vec<SocketAddr>,
    next_truth_us: u64,
    buf: Vec<u8>,
}

/// One firmware: the flight core and what `drone_fw::runtime`'s loop keeps around it.
struct FwNode {
    id: u16,
    cfg: FwConfig,
    boot_at_us: u64,
    core: Option<FlightCore>,
    registry: Registry,
    /// Its command socket's link party, made at boot.
    endpoint: Option<FwEndpoint>,
    /// Its fix socket's link party, made at boot.
    fix_endpoint: Option<FwEndpoint>,
    /// Where the last fix came from (the server's fix socket) and the fix address it came to:
    /// the time requests go back that way.
    fix_source: Option<(SocketAddr, SocketAddr)>,
    dedup: Deduplicator<COMMAND_WINDOW>,
    /// The firmware's own sockets (ephemeral in the runtime): navdata, AT.
    nav_addr: SocketAddr,
    at_addr: SocketAddr,
    urgent: bool,
    applied_commands: u64,
}

impl std::fmt::Debug for FwNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FwNode")
            .field("id", &self.id)
            .field("core", &self.core)
            .finish_non_exhaustive()
    }
}

#[derive(Debug)]
struct HostClient {
    drone: u16,
    to: SocketAddr,
    sender: CommandSender<8>,
}

/// Who owns an address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Port {
    SimNavdata(usize),
    SimAt(usize),
    SimTruth(usize),
    FwNavdata(usize),
    /// Drones sharing a fix address share it.
    FwFixes,
    FwCommands(usize),
    ServerTelemetry,
    ServerTruth,
    HostCommands,
    HostInbox,
}

/// The lab (module docs).
#[derive(Debug)]
pub struct VirtualLab {
    now: VirtualTime,
    net: Network,
    sims: Vec<SimNode>,
    fws: Vec<FwNode>,
    server: Option<ServerCore>,
    /// The server's lab until it starts.
    pending_server: Option<Lab>,
    server_start_us: u64,
    server_addr: SocketAddr,
    ports: HashMap<SocketAddr, Port>,
    fix_routes: HashMap<SocketAddr, Vec<usize>>,
    host_addr: SocketAddr,
    /// The host's link parties: its command socket's, then one per inbox address.
    host: Endpoint<64, 64>,
    host_inboxes: HashMap<SocketAddr, Endpoint<64, 64>>,
    clients: Vec<HostClient>,
    next_command_id: u32,
    outcomes: VecDeque<CommandOutcome>,
    inbox: VecDeque<Received>,
    inbox_dropped: u64,
    cycles: u64,
    buf: Vec<u8>,
}

fn sa(ip: IpAddr, port: u16) -> SocketAddr {
    SocketAddr::new(ip, port)
}

impl VirtualLab {
    /// Builds the lab at virtual time zero; the firmwares boot and the server starts at their
    /// configured times, the controllers of `registry` (`adis_controllers::registry()`).
    pub fn new(cfg: VlabConfig, registry: &Registry) -> Result<VirtualLab, VlabError> {
        let mut ports: HashMap<SocketAddr, Port> = HashMap::new();
        let mut claim = |addr: SocketAddr, port: Port, what: &str| -> Result<(), VlabError> {
            if matches!(port, Port::FwFixes) && ports.get(&addr) == Some(&Port::FwFixes) {
                return Ok(());
            }
            if ports.insert(addr, port).is_some() {
                return Err(VlabError::AddressTaken {
                    addr,
                    what: what.into(),
                });
            }
            Ok(())
        };
        let mut sims = Vec::new();
        let mut fws = Vec::new();
        let mut fix_routes: HashMap<SocketAddr, Vec<usize>> = HashMap::new();
        for (k, d) in cfg.drones.iter().enumerate() {
            let node = SimNode {
                drone: SimDrone::new(d.sim.clone()),
                navdata: sa(d.sim_ip, 5554),
                at: sa(d.sim_ip, 5556),
                truth: sa(d.sim_ip, 5560),
                nav_client: None,
                truth_subs: Vec::new(),
                next_truth_us: 0,
                buf: vec![0u8; navdata::packet::MAX_PACKET_LEN],
            };
            claim(node.navdata, Port::SimNavdata(k), "a drone's navdata")?;
            claim(node.at, Port::SimAt(k), "a drone's AT port")?;
            claim(node.truth, Port::SimTruth(k), "a drone's ground truth")?;
            sims.push(node);
            let id = d.fw.core.drone_id;
            // The runtime's sockets to program.elf are ephemeral: here the firmware's fix
            // address with ports of their own.
            let ip = d.fw.fixes_listen.ip();
            let (nav_addr, at_addr) = (sa(ip, 40554), sa(ip, 40556));
            // Nothing arrives at the AT socket: it only sends.
            claim(nav_addr, Port::FwNavdata(k), "a firmware's navdata socket")?;
            claim(d.fw.fixes_listen, Port::FwFixes, "a firmware's fixes")?;
            claim(
                d.fw.commands_listen,
                Port::FwCommands(k),
                "a firmware's commands",
            )?;
            fix_routes.entry(d.fw.fixes_listen).or_default().push(k);
            if let Some(name) = &d.fw.controller {
                let known = name.len() <= link::MAX_CONTROLLER_NAME
                    && registry.list().any(|(n, _)| n == name.as_str());
                if !known {
                    return Err(VlabError::UnknownController {
                        drone: id,
                        name: name.clone(),
                    });
                }
            }
            fws.push(FwNode {
                id,
                cfg: d.fw.clone(),
                boot_at_us: d.boot_at_us,
                core: None,
                registry: registry.clone(),
                endpoint: None,
                fix_endpoint: None,
                fix_source: None,
                dedup: Deduplicator::new(),
                nav_addr,
                at_addr,
                urgent: false,
                applied_commands: 0,
            });
        }
        if let Some(a) = cfg.lab.telemetry_listen {
            claim(a, Port::ServerTelemetry, "the server's telemetry")?;
        }
        claim(cfg.server_addr, Port::ServerTruth, "the server")?;
        claim(
            cfg.host_commands_addr,
            Port::HostCommands,
            "the host's commands",
        )?;
        for a in &cfg.host_listen {
            claim(*a, Port::HostInbox, "the host's inbox")?;
        }
        let clients = cfg
            .drones
            .iter()
            .map(|d| HostClient {
                drone: d.fw.core.drone_id,
                to: d.fw.commands_listen,
                sender: CommandSender::new(cfg.policy),
            })
            .collect();
        let mut lab = VirtualLab {
            now: VirtualTime::ZERO,
            net: Network::new(cfg.net),
            sims,
            fws,
            server: None,
            pending_server: None,
            server_start_us: cfg.server_start_us,
            server_addr: cfg.server_addr,
            ports,
            fix_routes,
            host_addr: cfg.host_commands_addr,
            host: Endpoint::new(
                cfg.lab.key.clone(),
                cfg.host_sender_id,
                vlab_seed("host", cfg.host_sender_id, 0),
            ),
            host_inboxes: cfg
                .host_listen
                .iter()
                .map(|a| {
                    let seed = vlab_seed(&format!("host inbox {a}"), cfg.host_sender_id, 0);
                    (
                        *a,
                        Endpoint::new(cfg.lab.key.clone(), cfg.host_sender_id, seed),
                    )
                })
                .collect(),
            clients,
            next_command_id: 1,
            outcomes: VecDeque::new(),
            inbox: VecDeque::new(),
            inbox_dropped: 0,
            cycles: 0,
            buf: vec![0u8; link::MAX_DATAGRAM],
        };
        lab.pending_server = Some(cfg.lab);
        Ok(lab)
    }

    // ----- The clock domains (module docs). -----

    /// Simulated drone time (`SimDrone::now_us`) at virtual time `v`.
    pub fn sim_time_us(v: VirtualTime) -> u64 {
        v.as_us()
    }

    /// The virtual time of simulated drone time `sim_us`.
    fn virtual_of_sim(sim_us: u64) -> VirtualTime {
        VirtualTime::from_us(sim_us)
    }

    /// Firmware `k`'s clock ([`Micros`] since its boot) at `v` (None: not booted yet).
    pub fn fw_time(&self, k: usize, v: VirtualTime) -> Option<Micros> {
        let boot = self.fws.get(k)?.boot_at_us;
        v.as_us().checked_sub(boot)
    }

    fn virtual_of_fw(boot_at_us: u64, t: Micros) -> VirtualTime {
        VirtualTime::from_us(boot_at_us.saturating_add(t))
    }

    /// The server's clock at `v` (None: not started yet).
    pub fn server_time(&self, v: VirtualTime) -> Option<ServerTime> {
        v.as_us()
            .checked_sub(self.server_start_us)
            .map(ServerTime::from_us)
    }

    /// The first virtual microsecond at or after server time `t` (its clock counts ns).
    fn virtual_of_server(&self, t: ServerTime) -> VirtualTime {
        let us = u64::try_from(t.since_epoch().as_nanos().div_ceil(1000)).unwrap_or(u64::MAX);
        VirtualTime::from_us(self.server_start_us.saturating_add(us))
    }

    // ----- What a caller sees. -----

    /// Now.
    pub fn now(&self) -> VirtualTime {
        self.now
    }

    /// The drones, in configuration order.
    pub fn drone_count(&self) -> usize {
        self.sims.len()
    }

    /// Simulated drone `k`'s true state.
    pub fn truth(&self, k: usize) -> Option<Truth> {
        self.sims.get(k).map(|s| s.drone.truth())
    }

    /// Simulated drone `k`.
    pub fn sim(&self, k: usize) -> Option<&SimDrone> {
        self.sims.get(k).map(|s| &s.drone)
    }

    /// Drone `k`'s flight core (None: not booted yet).
    pub fn core(&self, k: usize) -> Option<&FlightCore> {
        self.fws.get(k).and_then(|f| f.core.as_ref())
    }

    /// Drone `k`'s id.
    pub fn drone_id(&self, k: usize) -> Option<u16> {
        self.fws.get(k).map(|f| f.id)
    }

    /// Commands drone `k`'s firmware applied (a retried one counts once).
    pub fn applied_commands(&self, k: usize) -> u64 {
        self.fws.get(k).map_or(0, |f| f.applied_commands)
    }

    /// The localization server's counters (None: not started yet).
    pub fn server_stats(&self) -> Option<&ServerStats> {
        self.server.as_ref().map(ServerCore::stats)
    }

    /// The localization server (None: not started yet).
    pub fn server(&self) -> Option<&ServerCore> {
        self.server.as_ref()
    }

    /// The server's final counters (it stops).
    pub fn finish_server(&mut self) -> Option<ServerStats> {
        self.server.take().map(ServerCore::finish)
    }

    /// Cycles the server ran.
    pub fn server_cycles(&self) -> u64 {
        self.cycles
    }

    /// The network's counters.
    pub fn net_counters(&self) -> NetCounters {
        self.net.counters
    }

    /// Datagrams that arrived at `addr` so far (whether anyone has it or not).
    pub fn delivered_to(&self, addr: SocketAddr) -> u64 {
        self.net.delivered_to.get(&addr).copied().unwrap_or(0)
    }

    /// The address the server sends from and gets the ground truth at.
    pub fn server_addr(&self) -> SocketAddr {
        self.server_addr
    }

    /// A digest of every datagram delivered so far (time, addresses, bytes): two runs with
    /// equal digests exchanged the very same bytes at the very same virtual times.
    pub fn digest(&self) -> u64 {
        self.net.digest
    }

    /// Datagrams that reached the host's addresses since the last call, in delivery order.
    pub fn take_inbox(&mut self) -> Vec<Received> {
        self.inbox.drain(..).collect()
    }

    /// Datagrams dropped because the host's inbox was full ([`HOST_INBOX`]).
    pub fn inbox_dropped(&self) -> u64 {
        self.inbox_dropped
    }

    /// Command outcomes since the last call.
    pub fn take_outcomes(&mut self) -> Vec<CommandOutcome> {
        self.outcomes.drain(..).collect()
    }

    /// The host sends `action` to drone `drone` as `adis command` and the dashboard do:
    /// sealed, acknowledged, retried by the policy; the outcome comes from
    /// [`VirtualLab::take_outcomes`] with the returned id.
    pub fn command(&mut self, drone: u16, action: Action) -> Result<u32, VlabError> {
        let id = self.next_command_id;
        let now = self.now.as_us();
        let c = self
            .clients
            .iter_mut()
            .find(|c| c.drone == drone)
            .ok_or(VlabError::NoDrone { drone })?;
        c.sender
            .submit(now, link::Command { id, action })
            .map_err(|_| VlabError::CommandsFull { drone })?;
        self.next_command_id = self.next_command_id.wrapping_add(1).max(1);
        Ok(id)
    }

    /// [`VirtualLab::command`], then runs the lab until its outcome (at most `max_us`): the
    /// drone's answer, or `None` if the host gave up (no ack within its policy's deadline) or
    /// `max_us` passed. Other commands' outcomes stay for [`VirtualLab::take_outcomes`].
    pub fn command_wait(
        &mut self,
        drone: u16,
        action: Action,
        max_us: u64,
    ) -> Result<Option<AckResult>, VlabError> {
        let id = self.command(drone, action)?;
        let until = self.now.plus_us(max_us);
        loop {
            if let Some(i) = self.outcomes.iter().position(|o| o.id == id) {
                return Ok(self.outcomes.remove(i).and_then(|o| o.result));
            }
            if self.now >= until {
                return Ok(None);
            }
            self.run_until(self.now.plus_us(1_000).min(until))?;
        }
    }

    /// Cuts off (or reconnects) `addr`: datagrams sent to it from now on are dropped, as
    /// through a pulled cable (those already in flight still arrive).
    pub fn cut(&mut self, addr: SocketAddr, cut: bool) {
        self.net.cut.retain(|a| *a != addr);
        if cut {
            self.net.cut.push(addr);
        }
    }

    /// Datagrams sent to `addr` from now on are lost at `loss` (in `[0, 1]`) instead of their
    /// segment's rate, as through a lossy relay in front of it; `None` restores the segment's.
    pub fn set_loss(&mut self, addr: SocketAddr, loss: Option<f64>) {
        self.net.lossy.retain(|(a, _)| *a != addr);
        if let Some(l) = loss {
            self.net.lossy.push((addr, l.clamp(0.0, 1.0)));
        }
    }

    /// The two ends of drone `k`'s navdata: its drone's port 5554 and its firmware's socket
    /// (cut both to cut the navdata link).
    pub fn navdata_addrs(&self, k: usize) -> Option<[SocketAddr; 2]> {
        Some([self.sims.get(k)?.navdata, self.fws.get(k)?.nav_addr])
    }

    /// Drone `k`'s firmware's fix address (`fixes_listen`).
    pub fn fixes_addr(&self, k: usize) -> Option<SocketAddr> {
        self.fws.get(k).map(|f| f.cfg.fixes_listen)
    }

    // ----- The event loop. -----

    /// The earliest thing due after now (or now).
    fn next_event(&self) -> Option<VirtualTime> {
        let mut t: Option<VirtualTime> = self.net.next_delivery();
        let mut at = |v: VirtualTime| t = Some(t.map_or(v, |t: VirtualTime| t.min(v)));
        for s in &self.sims {
            at(Self::virtual_of_sim(s.drone.next_deadline_us()));
            if !s.truth_subs.is_empty() {
                at(Self::virtual_of_sim(s.next_truth_us));
            }
        }
        for f in &self.fws {
            match &f.core {
                None => at(VirtualTime::from_us(f.boot_at_us)),
                Some(c) => at(Self::virtual_of_fw(f.boot_at_us, c.next_deadline())),
            }
        }
        match &self.server {
            Some(s) => at(self.virtual_of_server(s.deadline())),
            None if self.pending_server.is_some() => at(VirtualTime::from_us(self.server_start_us)),
            None => {}
        }
        for c in &self.clients {
            if let Some(w) = c.sender.next_wakeup() {
                at(VirtualTime::from_us(w));
            }
        }
        t
    }

    /// Runs every event up to `end`, then leaves the clock at `end`.
    pub fn run_until(&mut self, end: VirtualTime) -> Result<(), VlabError> {
        if end < self.now {
            return Err(VlabError::Backwards {
                now: self.now,
                to: end,
            });
        }
        // A component whose deadline passed without anything to do must not hold the clock:
        // after an idle instant the clock moves on by at least a microsecond.
        let mut idle_at: Option<VirtualTime> = None;
        loop {
            let mut next = self.next_event().unwrap_or(end).max(self.now);
            if idle_at == Some(next) {
                next = next.plus_us(1);
            }
            if next > end {
                break;
            }
            self.now = next;
            idle_at = (!self.step()?).then_some(next);
        }
        self.now = end;
        // The physics up to now, for truth() and the caller's samples.
        for s in &mut self.sims {
            s.drone.advance(Self::sim_time_us(end));
        }
        Ok(())
    }

    /// Runs for `us` more microseconds.
    pub fn run_for_us(&mut self, us: u64) -> Result<(), VlabError> {
        self.run_until(self.now.plus_us(us))
    }

    /// Everything due now, until nothing is; whether anything was.
    fn step(&mut self) -> Result<bool, VlabError> {
        let v = self.now;
        let mut any = false;
        for round in 0.. {
            if round >= MAX_ROUNDS_PER_INSTANT {
                return Err(VlabError::Livelock {
                    at: v,
                    limit: MAX_ROUNDS_PER_INSTANT,
                });
            }
            let mut busy = false;
            while let Some(d) = self.net.pop_due(v) {
                busy = true;
                self.deliver(d);
            }
            busy |= self.run_sims(v);
            busy |= self.run_fws(v);
            busy |= self.run_server(v);
            busy |= self.run_host(v);
            if !busy {
                break;
            }
            any = true;
        }
        Ok(any)
    }

    fn deliver(&mut self, d: InFlight) {
        let v = d.at.max(self.now);
        let Some(port) = self.ports.get(&d.to).copied() else {
            self.net.counters.unrouted += 1;
            return;
        };
        self.net.counters.delivered += 1;
        match port {
            Port::SimNavdata(k) => {
                if let Some(s) = self.sims.get_mut(k) {
                    s.drone.on_navdata_wakeup(Self::sim_time_us(v));
                    s.nav_client = Some(d.from);
                }
            }
            Port::SimAt(k) => {
                if let Some(s) = self.sims.get_mut(k) {
                    s.drone.on_at_datagram(Self::sim_time_us(v), &d.bytes);
                }
            }
            Port::SimTruth(k) => {
                if let Some(s) = self.sims.get_mut(k) {
                    if !s.truth_subs.contains(&d.from) {
                        s.truth_subs.push(d.from);
                    }
                }
            }
            Port::FwNavdata(k) => self.fw_navdata(k, v, &d.bytes),
            Port::FwFixes => {
                // The runtime's fix reader: to the drone the datagram names (on an address of
                // one drone, everything to it).
                let routes = self.fix_routes.get(&d.to).cloned().unwrap_or_default();
                let only = if routes.len() == 1 {
                    routes.first().copied()
                } else {
                    None
                };
                let k = link::Header::peek_receiver(&d.bytes)
                    .and_then(|r| {
                        routes
                            .iter()
                            .copied()
                            .find(|k| self.fws.get(*k).is_some_and(|f| f.id == r))
                    })
                    .or(only);
                if let Some(k) = k {
                    self.fw_fix(k, v, &d.bytes, d.from, d.to);
                }
            }
            Port::FwCommands(k) => self.fw_command(k, v, &d.bytes, d.from),
            Port::ServerTelemetry => {
                if let (Some(t), Some(s)) = (self.server_time(v), self.server.as_mut()) {
                    let got = s.telemetry_datagram(t, &d.bytes);
                    if let Some(a) = got.answer {
                        self.net.send(v, Segment::Lab, d.to, d.from, &a);
                    }
                }
            }
            Port::ServerTruth => {
                if let (Some(t), Some(s)) = (self.server_time(v), self.server.as_mut()) {
                    // The fixes leave from this address: the link's answers come back here
                    // beside the simulated drones' ground truth (JSON).
                    if d.bytes.starts_with(&link::MAGIC) {
                        let got = s.fix_answer(t, &d.bytes);
                        if let Some(a) = got.answer {
                            self.net.send(v, Segment::Lab, d.to, d.from, &a);
                        }
                    } else {
                        s.truth_datagram(d.from, &d.bytes);
                    }
                }
            }
            Port::HostCommands | Port::HostInbox => {
                let ep = match port {
                    Port::HostInbox => self.host_inboxes.get_mut(&d.to),
                    _ => None,
                };
                let r = match ep {
                    Some(ep) => ep.receive(&d.bytes, v.as_us(), &mut self.buf),
                    None => self.host.receive(&d.bytes, v.as_us(), &mut self.buf),
                };
                if let Some(n) = r.answer {
                    let b = self.buf.get(..n).unwrap_or(&[]).to_vec();
                    self.net.send(v, Segment::Lab, d.to, d.from, &b);
                }
                match r.outcome {
                    Ok(Delivery::Reply(h, Message::CommandAck(ack))) => self.host_ack(v, &h, &ack),
                    Ok(Delivery::Data(header, message)) if port == Port::HostInbox => {
                        if self.inbox.len() >= HOST_INBOX {
                            self.inbox.pop_front();
                            self.inbox_dropped += 1;
                        }
                        self.inbox.push_back(Received {
                            at: v,
                            from: d.from,
                            to: d.to,
                            header,
                            message,
                        });
                    }
                    _ => {}
                }
            }
        }
    }

    /// The simulated drones: navdata packets due, ground truth due (adis_sim::net's loop).
    fn run_sims(&mut self, v: VirtualTime) -> bool {
        let mut busy = false;
        let now = Self::sim_time_us(v);
        for k in 0..self.sims.len() {
            let mut sends: Vec<(Segment, SocketAddr, SocketAddr, Vec<u8>)> = Vec::new();
            let Some(s) = self.sims.get_mut(k) else {
                continue;
            };
            while let Some(n) = s.drone.poll_navdata(now, &mut s.buf) {
                if let Some(to) = s.nav_client {
                    sends.push((
                        Segment::Onboard,
                        s.navdata,
                        to,
                        s.buf.get(..n).unwrap_or(&[]).to_vec(),
                    ));
                }
            }
            // The configuration dump goes over TCP to config clients; the firmware has none.
            let _ = s.drone.take_config_dump();
            if !s.truth_subs.is_empty() && now >= s.next_truth_us {
                let json = serde_json::to_vec(&s.drone.truth()).unwrap_or_default();
                for sub in &s.truth_subs {
                    sends.push((Segment::Lab, s.truth, *sub, json.clone()));
                }
                s.next_truth_us = now - now % TRUTH_PERIOD_US + TRUTH_PERIOD_US;
            }
            s.drone.drain_events().for_each(drop);
            busy |= !sends.is_empty();
            for (seg, from, to, b) in sends {
                self.net.send(v, seg, from, to, &b);
            }
        }
        busy
    }

    fn fw_navdata(&mut self, k: usize, v: VirtualTime, bytes: &[u8]) {
        let Some(t) = self.fw_time(k, v) else { return };
        let Some(core) = self.fws.get_mut(k).and_then(|f| f.core.as_mut()) else {
            return;
        };
        if let Ok(n) = Navdata::parse(bytes) {
            core.on_navdata(t, &n);
        }
    }

    fn fw_fix(&mut self, k: usize, v: VirtualTime, bytes: &[u8], from: SocketAddr, to: SocketAddr) {
        let Some(t) = self.fw_time(k, v) else { return };
        let Some(f) = self.fws.get_mut(k) else { return };
        let (Some(core), Some(ep)) = (f.core.as_mut(), f.fix_endpoint.as_mut()) else {
            return;
        };
        let r = ep.receive(bytes, t, &mut self.buf);
        if let Some(n) = r.answer {
            let b = self.buf.get(..n).unwrap_or(&[]).to_vec();
            self.net.send(v, Segment::Lab, to, from, &b);
        }
        match r.outcome {
            Ok(Delivery::Data(_, Message::PositionFix(fix))) => {
                for m in &fix.markers {
                    core.on_fix(t, m);
                }
                // The time requests go where the fixes come from.
                f.fix_source = Some((from, to));
            }
            Ok(Delivery::Reply(h, Message::TimeReply(rep))) => core.on_time_reply(t, h.epoch, &rep),
            _ => {}
        }
    }

    fn fw_command(&mut self, k: usize, v: VirtualTime, bytes: &[u8], from: SocketAddr) {
        let Some(t) = self.fw_time(k, v) else { return };
        let Some(f) = self.fws.get_mut(k) else { return };
        let (Some(core), Some(ep)) = (f.core.as_mut(), f.endpoint.as_mut()) else {
            return;
        };
        let here = f.cfg.commands_listen;
        let r = ep.receive(bytes, t, &mut self.buf);
        if let Some(n) = r.answer {
            let b = self.buf.get(..n).unwrap_or(&[]).to_vec();
            self.net.send(v, Segment::Lab, here, from, &b);
        }
        let Ok(Delivery::Data(h, Message::Command(c))) = r.outcome else {
            return;
        };
        let mut applied = false;
        let applied_count = &mut f.applied_commands;
        let result = f.dedup.apply(h.sender, h.grant, c.id, || {
            applied = true;
            *applied_count += 1;
            core.on_action(t, &c.action)
        });
        f.urgent |= applied && matches!(c.action, Action::Emergency);
        let ack = Message::CommandAck(link::CommandAck { id: c.id, result });
        if let Ok(n) = ep.answer(&h, &ack, &mut self.buf) {
            let b = self.buf.get(..n).unwrap_or(&[]).to_vec();
            self.net.send(v, Segment::Lab, here, from, &b);
        }
    }

    /// The firmwares: boot, then a poll whenever the core's deadline passed or an emergency
    /// came (drone_fw::runtime's loop).
    fn run_fws(&mut self, v: VirtualTime) -> bool {
        let mut busy = false;
        for k in 0..self.fws.len() {
            let Some(t) = self.fw_time(k, v) else {
                continue;
            };
            let Some(f) = self.fws.get_mut(k) else {
                continue;
            };
            if f.core.is_none() {
                let mut core = FlightCore::new(f.cfg.core.clone(), f.registry.clone(), t);
                if let Some(name) = &f.cfg.controller {
                    if let Ok(n) = heapless::String::try_from(name.as_str()) {
                        let _ = core.on_action(t, &Action::StartController { name: n });
                    }
                }
                f.core = Some(core);
                f.endpoint = Some(Endpoint::new(
                    f.cfg.key.clone(),
                    f.id,
                    vlab_seed("fw commands", f.id, f.boot_at_us),
                ));
                f.fix_endpoint = Some(Endpoint::new(
                    f.cfg.key.clone(),
                    f.id,
                    vlab_seed("fw fixes", f.id, f.boot_at_us),
                ));
                busy = true;
            }
            let Some(core) = f.core.as_mut() else {
                continue;
            };
            if t < core.next_deadline() && !f.urgent {
                continue;
            }
            f.urgent = false;
            busy = true;
            let out = core.poll(t);
            let mut sends: Vec<(Segment, SocketAddr, SocketAddr, Vec<u8>)> = Vec::new();
            if out.wakeup {
                sends.push((
                    Segment::Onboard,
                    f.nav_addr,
                    f.cfg.navdata_addr,
                    vec![1, 0, 0, 0],
                ));
            }
            if !out.at.is_empty() {
                sends.push((
                    Segment::Onboard,
                    f.at_addr,
                    f.cfg.at_addr,
                    out.at.as_bytes().to_vec(),
                ));
            }
            if let (Some(q), Some((server, here)), Some(ep)) =
                (out.time_request, f.fix_source, f.fix_endpoint.as_mut())
            {
                // From the fix socket to the server's (the runtime's fix reader).
                let msg = Message::TimeRequest(q);
                if let Ok(sent) = ep.send(server, link::ANY_RECEIVER, &msg, t, &mut self.buf) {
                    if let Some(n) = sent.bytes() {
                        let b = self.buf.get(..n).unwrap_or(&[]).to_vec();
                        sends.push((Segment::Lab, here, server, b));
                    }
                }
            }
            if let (Some(tel), Some(ep)) = (out.telemetry, f.endpoint.as_mut()) {
                // From the command socket, as the runtime: the answers come back there.
                let msg = Message::Telemetry(tel);
                for to in &f.cfg.telemetry_to {
                    if let Ok(sent) = ep.send(*to, link::ANY_RECEIVER, &msg, t, &mut self.buf) {
                        if let Some(n) = sent.bytes() {
                            let b = self.buf.get(..n).unwrap_or(&[]).to_vec();
                            sends.push((Segment::Lab, f.cfg.commands_listen, *to, b));
                        }
                    }
                }
            }
            for (seg, from, to, b) in sends {
                self.net.send(v, seg, from, to, &b);
            }
        }
        busy
    }

    /// The server: start, then a cycle when its deadline passed (adis::server's loop).
    fn run_server(&mut self, v: VirtualTime) -> bool {
        let Some(t) = self.server_time(v) else {
            return false;
        };
        let mut busy = false;
        if self.server.is_none() {
            let Some(lab) = self.pending_server.take() else {
                return false;
            };
            let seed = vlab_seed("server", lab.sender_id, self.server_start_us);
            self.server = Some(ServerCore::new(lab, t, seed));
            busy = true;
        }
        let from = self.server_addr;
        let Some(s) = self.server.as_mut() else {
            return busy;
        };
        let Some(out) = s.poll(t) else { return busy };
        self.cycles += 1;
        for a in &out.truth_subscriptions {
            self.net.send(v, Segment::Lab, from, *a, b"sub");
        }
        let mut sent = Vec::with_capacity(out.datagrams.len());
        for d in &out.datagrams {
            self.net.send(v, Segment::Lab, from, d.to, &d.bytes);
            sent.push(true);
        }
        s.cycle_sent(&out, &sent, t);
        true
    }

    /// The host's command client: sends and retries what its policy asks.
    fn run_host(&mut self, v: VirtualTime) -> bool {
        let mut busy = false;
        let now = v.as_us();
        for i in 0..self.clients.len() {
            while let Some(c) = self.clients.get_mut(i) {
                let (drone, to) = (c.drone, c.to);
                match c.sender.poll(now) {
                    None => break,
                    Some(Poll::Send(cmd)) => {
                        busy = true;
                        let msg = Message::Command(cmd);
                        // In the drone's session, or the Hello that asks for it (the
                        // command's retry then goes in the session).
                        if let Ok(sent) = self.host.send(to, drone, &msg, now, &mut self.buf) {
                            if let Some(n) = sent.bytes() {
                                let b = self.buf.get(..n).unwrap_or(&[]).to_vec();
                                self.net.send(v, Segment::Lab, self.host_addr, to, &b);
                            }
                        }
                    }
                    Some(Poll::TimedOut { id, attempts }) => {
                        busy = true;
                        self.outcomes.push_back(CommandOutcome {
                            drone,
                            id,
                            result: None,
                            attempts,
                            at: v,
                        });
                    }
                }
            }
        }
        busy
    }

    fn host_ack(&mut self, v: VirtualTime, h: &link::Header, ack: &link::CommandAck) {
        let Some(c) = self.clients.iter_mut().find(|c| c.drone == h.sender) else {
            return;
        };
        if let Some(done) = c.sender.on_ack(v.as_us(), ack) {
            self.outcomes.push_back(CommandOutcome {
                drone: c.drone,
                id: done.id,
                result: Some(done.result),
                attempts: done.attempts,
                at: v,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::demo::{self, Net};

    /// The demo's lab, written into a fresh directory (the files are how a lab is loaded).
    fn demo_lab(tag: &str, net: NetParams) -> VirtualLab {
        let dir = std::env::temp_dir().join(format!("adis-vlab-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("lab.key"), demo::VIRTUAL_KEY_HEX).unwrap();
        let n = Net(91);
        let drones = demo::demo_drones();
        let lab_path = dir.join("lab.toml");
        std::fs::write(&lab_path, demo::lab_toml(n, &drones)).unwrap();
        let lab = adis_localize::config::load(&lab_path).unwrap();
        let fws = drones
            .iter()
            .enumerate()
            .map(|(k, d)| {
                drone_fw::runtime::config::parse(&demo::fw_toml(n, k as u8, d), &dir).unwrap()
            })
            .collect();
        let cfg = demo::virtual_lab_config(n, &drones, lab, fws, net);
        let lab = VirtualLab::new(cfg, &adis_controllers::registry()).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        lab
    }

    fn take_off(lab: &mut VirtualLab) {
        lab.run_until(VirtualTime::from_ms(300)).unwrap();
        for id in [1u16, 2] {
            for a in [
                Action::StartController {
                    name: "hover".try_into().unwrap(),
                },
                Action::Takeoff,
            ] {
                // Busy until the firmware's navdata handshake is done.
                let mut r = lab.command_wait(id, a.clone(), 2_000_000).unwrap();
                while r == Some(AckResult::Rejected(link::RejectReason::Busy)) {
                    lab.run_for_us(200_000).unwrap();
                    r = lab.command_wait(id, a.clone(), 2_000_000).unwrap();
                }
                assert_eq!(r, Some(AckResult::Ok), "drone {id}: {a:?}");
            }
        }
    }

    /// What a run is, in numbers: everything delivered, the truths, the server's counters.
    fn fingerprint(lab: &VirtualLab) -> (u64, Vec<[f64; 3]>, ServerStats, NetCounters) {
        (
            lab.digest(),
            (0..lab.drone_count())
                .map(|k| lab.truth(k).unwrap().position_world_m)
                .collect(),
            lab.server_stats().unwrap().clone(),
            lab.net_counters(),
        )
    }

    #[test]
    fn same_configuration_same_bytes_and_another_seed_other_bytes() {
        let net = NetParams {
            lab: LinkProfile {
                delay_us: 2_000,
                jitter_us: 3_000,
                loss: 0.05,
            },
            ..NetParams::default()
        };
        let run = |net| {
            let mut lab = demo_lab("same", net);
            take_off(&mut lab);
            lab.run_until(VirtualTime::from_ms(8_000)).unwrap();
            fingerprint(&lab)
        };
        let a = run(net);
        assert_eq!(a, run(net), "two runs of one configuration differ");
        let b = run(NetParams { seed: 2, ..net });
        assert_ne!(a.0, b.0, "the network's seed changes nothing");
        // Both flew: 8 s, 30 Hz cycles, airborne, datagrams lost at 5 %.
        assert!(a.2.cycles >= 235, "{:?}", a.2);
        assert!(a.1.iter().all(|p| p[2] > 0.8), "{:?}", a.1);
        let lost = a.3.lost as f64 / a.3.sent as f64;
        assert!(a.3.lost > 0 && lost < 0.05 + 0.02, "{:?}", a.3);
    }

    #[test]
    fn clock_domains_map_virtual_time_to_each_components_clock() {
        let mut lab = demo_lab("clocks", NetParams::default());
        let v = VirtualTime::from_us(2_500);
        // The demo boots drone 2's firmware 3 ms after drone 1's and starts the server at 1 ms.
        assert_eq!(lab.fw_time(0, v), Some(2_500));
        assert_eq!(lab.fw_time(1, v), None);
        assert_eq!(lab.fw_time(1, VirtualTime::from_us(3_250)), Some(250));
        assert_eq!(lab.server_time(v), Some(ServerTime::from_us(1_500)));
        assert_eq!(lab.server_time(VirtualTime::from_us(999)), None);
        assert_eq!(VirtualLab::sim_time_us(v), 2_500);
        // A server deadline between two microseconds maps to the later one: the cycle is
        // never asked for before it is due (the first version mapped it to the earlier one
        // and spun there forever on the 33 333.33 us period).
        let t = ServerTime::from_elapsed(std::time::Duration::from_nanos(33_333_333));
        assert_eq!(
            lab.virtual_of_server(t),
            VirtualTime::from_us(1_000 + 33_334)
        );
        lab.run_until(VirtualTime::from_ms(1_000)).unwrap();
        assert_eq!(lab.now(), VirtualTime::from_ms(1_000));
        // 30 Hz from 1 ms on, the first a period after the start: 34.3, 67.7, ..., 967.7 ms.
        assert_eq!(lab.server_cycles(), 29);
        assert!(matches!(
            lab.run_until(VirtualTime::from_ms(999)),
            Err(VlabError::Backwards { .. })
        ));
    }

    #[test]
    fn lost_datagrams_are_retried_and_commands_applied_once() {
        let net = NetParams {
            lab: LinkProfile {
                delay_us: 5_000,
                jitter_us: 10_000,
                loss: 0.3,
            },
            ..NetParams::default()
        };
        let mut lab = demo_lab("loss", net);
        take_off(&mut lab);
        // Two commands acknowledged per drone, each applied exactly once however often it
        // was sent (a Busy answer is an applied command too: the deduplicator ran it).
        let applied: u64 = (0..2).map(|k| lab.applied_commands(k)).sum();
        let issued = u64::from(lab.next_command_id - 1);
        assert!(issued >= 4, "{issued}");
        assert_eq!(
            applied, issued,
            "a retried command applied twice, or one lost"
        );
        let c = lab.net_counters();
        assert!(c.lost > 0, "{c:?}");
        // Every datagram is accounted for.
        let in_flight = lab.net.heap.len() as u64;
        assert_eq!(
            c.sent,
            c.lost + c.cut + c.overflow + c.delivered + c.unrouted + in_flight,
            "{c:?}"
        );
    }

    /// One drone after [`hover_on_a_path`]: counters, failsafe, phase, how fix ages are judged,
    /// the estimate (offset, bound, µs) and the true offset (µs).
    type PathRun = (
        drone_fw::core::CoreCounters,
        link::Failsafe,
        drone_fw::controller::Phase,
        drone_fw::fixtime::AgeMode,
        Option<(i64, u64)>,
        i64,
    );

    /// The lab network delays every datagram by a constant `delay_us` (plus the usual 0.3 ms
    /// of jitter): the two drones take off and hover for 6 s of virtual time. Per drone: its
    /// core's counters, failsafe and phase, and the time exchange's estimate of the server's
    /// clock against the true offset (server time minus firmware time, from the clock
    /// domains).
    fn hover_on_a_path(delay_us: u64) -> Vec<PathRun> {
        let net = NetParams {
            lab: LinkProfile {
                delay_us,
                jitter_us: 300,
                loss: 0.0,
            },
            ..NetParams::default()
        };
        let mut lab = demo_lab(&format!("path-{delay_us}"), net);
        take_off(&mut lab);
        lab.run_for_us(6_000_000).unwrap();
        let v = lab.now();
        (0..lab.drone_count())
            .map(|k| {
                let core = lab.core(k).unwrap();
                let t = lab.fw_time(k, v).unwrap();
                let truth = lab.server_time(v).unwrap().as_us() as i64 - t as i64;
                let e = core.server_clock().estimate(t);
                (
                    core.counters(),
                    core.failsafe(),
                    core.phase(),
                    core.fix_age_mode(t),
                    e.map(|e| (e.offset_us, e.error_us)),
                    truth,
                )
            })
            .collect()
    }

    #[test]
    fn a_large_constant_path_delay_sends_the_drones_to_their_fix_failsafe() {
        // The quiet lab (0.5 ms): the drones fly as before, every fix judged by its absolute
        // age and used; the estimate is within its bound of the true offset.
        for (k, (c, failsafe, phase, mode, est, truth)) in
            hover_on_a_path(500).into_iter().enumerate()
        {
            eprintln!("0.5 ms, drone {k}: {c:?} {failsafe:?} {phase:?} {mode:?} estimate {est:?} true {truth}");
            assert_eq!(mode, drone_fw::fixtime::AgeMode::Absolute);
            let (off, err) = est.unwrap();
            assert!(off.abs_diff(truth) <= err, "{off} ± {err} vs {truth}");
            assert!(err < 1_000, "{err}");
            assert_eq!((c.fixes_old, c.fixes_late), (0, 0), "{c:?}");
            assert!(c.fixes_absolute > 150 && c.fixes > 150, "{c:?}");
            assert!(c.time_samples[0] >= 8, "{c:?}");
            assert_eq!(failsafe, link::Failsafe::None);
            assert_eq!(phase, drone_fw::controller::Phase::Flying);
        }
        // 300 ms each way: the fixes look fresh to each other, but the estimate (exact for
        // symmetric paths, bound ±300 ms) dates them 300 ms old: refused, and the drones
        // land on their fix failsafe instead of flying on them.
        for (k, (c, failsafe, phase, mode, est, truth)) in
            hover_on_a_path(300_000).into_iter().enumerate()
        {
            eprintln!("300 ms, drone {k}: {c:?} {failsafe:?} {phase:?} {mode:?} estimate {est:?} true {truth}");
            assert_eq!(mode, drone_fw::fixtime::AgeMode::Absolute);
            let (off, err) = est.unwrap();
            assert!(off.abs_diff(truth) <= err, "{off} ± {err} vs {truth}");
            assert!(off.abs_diff(truth) < 1_000, "{off} vs {truth}");
            assert!(c.fixes_old > 150, "{c:?}");
            assert_eq!(c.fixes_late, 0, "{c:?}");
            assert_eq!(failsafe, link::Failsafe::FixLostLanding);
            assert_ne!(phase, drone_fw::controller::Phase::Flying);
        }
    }

    #[test]
    fn queues_are_bounded_and_nothing_is_delivered_nowhere() {
        // A 10 s delay and room for 4 datagrams per address: the rest overflow.
        let net = NetParams {
            lab: LinkProfile {
                delay_us: 10_000_000,
                jitter_us: 0,
                loss: 0.0,
            },
            queue_capacity: 4,
            ..NetParams::default()
        };
        let mut lab = demo_lab("bounded", net);
        lab.run_until(VirtualTime::from_ms(2_000)).unwrap();
        let c = lab.net_counters();
        assert!(c.overflow > 100, "{c:?}");
        assert!(lab.net.per_dest.values().all(|n| *n <= 4));
        assert_eq!(c.unrouted, 0, "{c:?}");
        // With the lab network cut, no command is ever answered: the host gives up.
        let mut cut = demo_lab(
            "cut",
            NetParams {
                lab: LinkProfile {
                    loss: 1.0,
                    ..LinkProfile::IDEAL
                },
                ..NetParams::default()
            },
        );
        assert_eq!(
            cut.command_wait(1, Action::Takeoff, 6_000_000).unwrap(),
            None
        );
        assert!(matches!(
            cut.command(9, Action::Takeoff),
            Err(VlabError::NoDrone { drone: 9 })
        ));
        // The dashboard's ports have no one in the virtual demo: counted, not delivered.
        let mut lab = demo_lab("unrouted", NetParams::default());
        lab.run_until(VirtualTime::from_ms(2_000)).unwrap();
        assert!(lab.net_counters().unrouted > 0);
        assert!(!lab.take_inbox().is_empty());
    }
}
