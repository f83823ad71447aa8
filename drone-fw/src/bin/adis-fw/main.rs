//! `adis-fw`: the ADIS onboard firmware.
//!
//! Runs on the drone (a static ARM binary in the USB chroot) or on any host for tests. It reads
//! navdata from `program.elf` (never binding 5554/5556 itself), receives authenticated position
//! fixes and commands over the ADIS link, runs the flight core at 30 Hz, sends AT commands,
//! telemetry, and serves a telnet console.
//!
//! Threads: one per input socket and per console client feed a channel; the main thread owns
//! the [`FlightCore`], waits on the channel until the next deadline and sends what the core asks.

mod config;

use anyhow::{Context, Result};
use drone_fw::console::{self, ConsoleCommand, TelnetDecoder};
use drone_fw::core::{FlightCore, Micros};
use navdata::link::{self, AckResult, Action, Message};
use navdata::Navdata;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

enum Event {
    Navdata(Vec<u8>),
    Fix(Vec<u8>),
    Command(Vec<u8>, SocketAddr),
    Console(String, Sender<String>),
    Subscribe(Sender<String>),
}

fn usage() -> ! {
    eprintln!("usage: adis-fw --config FILE\n       adis-fw --check-config FILE   (validate and exit)\n       adis-fw --version");
    std::process::exit(2)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (path, check) = match args.as_slice() {
        [f, p] if f == "--config" => (p.clone(), false),
        [f, p] if f == "--check-config" => (p.clone(), true),
        [f] if f == "--version" => {
            println!("adis-fw {}", env!("CARGO_PKG_VERSION"));
            return;
        }
        [f] if f == "--help" || f == "-h" => usage(),
        _ => usage(),
    };
    let cfg = match config::load(std::path::Path::new(&path)) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("adis-fw: error: {e:#}");
            std::process::exit(1);
        }
    };
    if check {
        println!(
            "configuration OK: drone {} markers {:?}",
            cfg.core.drone_id, cfg.core.marker_ids
        );
        return;
    }
    if let Err(e) = run(cfg) {
        eprintln!("adis-fw: error: {e:#}");
        std::process::exit(1);
    }
}

fn spawn_udp_reader(sock: UdpSocket, tx: Sender<Event>, wrap: fn(Vec<u8>, SocketAddr) -> Event) {
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 4096];
        loop {
            match sock.recv_from(&mut buf) {
                Ok((n, from)) => {
                    if tx
                        .send(wrap(buf.get(..n).unwrap_or(&[]).to_vec(), from))
                        .is_err()
                    {
                        return;
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(_) => std::thread::sleep(Duration::from_millis(10)),
            }
        }
    });
}

fn run(cfg: config::Config) -> Result<()> {
    let start = Instant::now();
    let now = move || -> Micros { start.elapsed().as_micros() as Micros };
    let mut registry = drone_fw::registry::Registry::new();
    drone_fw::examples::register_all(&mut registry);
    let mut core = FlightCore::new(cfg.core.clone(), registry, now());
    if let Some(name) = &cfg.controller {
        let mut n = heapless::String::new();
        n.push_str(name)
            .map_err(|_| anyhow::anyhow!("controller name too long"))?;
        if core.on_action(now(), &Action::StartController { name: n }) != AckResult::Ok {
            anyhow::bail!(
                "controller {name:?} is not compiled in (adis-fw has: {})",
                names(&core)
            );
        }
    }

    // program.elf: an ephemeral socket of our own, never 5554/5556.
    let nav = UdpSocket::bind(("0.0.0.0", 0)).context("navdata socket")?;
    let at = UdpSocket::bind(("0.0.0.0", 0)).context("AT socket")?;
    let fixes = UdpSocket::bind(cfg.fixes_listen)
        .with_context(|| format!("cannot bind fixes on {}", cfg.fixes_listen))?;
    let commands = UdpSocket::bind(cfg.commands_listen)
        .with_context(|| format!("cannot bind commands on {}", cfg.commands_listen))?;
    let telemetry = UdpSocket::bind(("0.0.0.0", 0)).context("telemetry socket")?;
    let listener = TcpListener::bind(cfg.console_listen)
        .with_context(|| format!("cannot bind the console on {}", cfg.console_listen))?;
    eprintln!(
        "adis-fw {}: drone {} markers {:?}; program.elf at {} / {}; fixes on {}, commands on {}, console on {}",
        env!("CARGO_PKG_VERSION"), cfg.core.drone_id, cfg.core.marker_ids, cfg.navdata_addr, cfg.at_addr,
        cfg.fixes_listen, cfg.commands_listen, cfg.console_listen
    );

    let (tx, rx) = mpsc::channel::<Event>();
    spawn_udp_reader(nav.try_clone()?, tx.clone(), |b, _| Event::Navdata(b));
    spawn_udp_reader(fixes, tx.clone(), |b, _| Event::Fix(b));
    let cmd_sock = commands.try_clone()?;
    spawn_udp_reader(commands, tx.clone(), Event::Command);
    let ctx = tx.clone();
    std::thread::spawn(move || {
        for conn in listener.incoming().flatten() {
            let tx = ctx.clone();
            std::thread::spawn(move || console_client(conn, tx));
        }
    });
    drop(tx);
    main_loop(&mut core, &rx, &now, &cfg, &nav, &at, &telemetry, &cmd_sock)
}

fn names(core: &FlightCore) -> String {
    core.registry()
        .list()
        .map(|(n, _)| n)
        .collect::<Vec<_>>()
        .join(", ")
}

#[allow(clippy::too_many_arguments)]
fn main_loop(
    core: &mut FlightCore,
    rx: &Receiver<Event>,
    now: &dyn Fn() -> Micros,
    cfg: &config::Config,
    nav: &UdpSocket,
    at: &UdpSocket,
    telemetry: &UdpSocket,
    cmd_sock: &UdpSocket,
) -> Result<()> {
    let mut fix_rx = link::Receiver::<16>::new(cfg.key.clone());
    let mut cmd_rx = link::Receiver::<16>::new(cfg.key.clone());
    let first_seq = reserve_sequence(&cfg.seq_file)?;
    let mut tele_tx = link::Sender::new(cfg.core.drone_id, first_seq);
    let mut subscribers: Vec<Sender<String>> = Vec::new();
    let mut last_log = 0u64;
    let mut buf = vec![0u8; link::MAX_DATAGRAM];
    loop {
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
                    if let Ok((_, Message::PositionFix(f))) = fix_rx.receive(&b) {
                        let t = now();
                        for m in &f.markers {
                            core.on_fix(t, m);
                        }
                    }
                }
                Event::Command(b, from) => {
                    if let Ok((_, Message::Command(c))) = cmd_rx.receive(&b) {
                        let result = core.on_action(now(), &c.action);
                        urgent = matches!(c.action, Action::Emergency);
                        let ack = Message::CommandAck(link::CommandAck { id: c.id, result });
                        if let Ok(n) = tele_tx.seal(&cfg.key, &ack, &mut buf) {
                            let _ = cmd_sock.send_to(buf.get(..n).unwrap_or(&[]), from);
                        }
                    }
                }
                Event::Console(line, reply) => {
                    let (f, c) = (fix_rx.counters(), cmd_rx.counters());
                    let link_stats = format!(
                        "link fixes: {} accepted, {} bad MAC, {} replayed, {} stale, {} malformed; commands: {} accepted, {} bad MAC, {} replayed, {} stale, {} malformed",
                        f.accepted, f.bad_mac, f.replayed, f.stale, f.malformed, c.accepted, c.bad_mac, c.replayed, c.stale, c.malformed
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
                if let Ok(n) = tele_tx.seal(&cfg.key, &Message::Telemetry(tel), &mut buf) {
                    for to in &cfg.telemetry_to {
                        let _ = telemetry.send_to(buf.get(..n).unwrap_or(&[]), to);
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

/// Sequence numbers are reserved in blocks persisted in `path`, so that after a restart the
/// firmware's datagrams are never taken for replays (the drone has no real-time clock).
const SEQ_BLOCK: u32 = 1_000_000;

fn reserve_sequence(path: &std::path::Path) -> Result<u32> {
    let last: u32 = match std::fs::read_to_string(path) {
        Ok(t) => t
            .trim()
            .parse()
            .with_context(|| format!("{}: not a sequence number", path.display()))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    let first = last
        .checked_add(1)
        .context("link sequence numbers exhausted: rotate the lab key")?;
    let reserved = first.saturating_add(SEQ_BLOCK);
    std::fs::write(path, format!("{reserved}\n"))
        .with_context(|| format!("cannot write {}", path.display()))?;
    // Starting at the end of the previous reservation is safe whether or not it was used up.
    Ok(first)
}

fn status_line(core: &FlightCore, t: Micros) -> String {
    let s = core.state(t);
    let p = s.position_world_m.map_or("no fix".to_string(), |p| {
        format!("({:.2}, {:.2}, {:.2}) m", p[0], p[1], p[2])
    });
    format!(
        "{:?} at {p}, fix age {} ms, altitude {:.2} m, yaw {:.1} deg, battery {:.0} %, controller {}, failsafe {:?}",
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
                "{}\n{link_stats}\nlink {:?}; navdata {} packets, fixes {} used / {} other drones' / {} rejected, controller faults {}\nloop: {} ticks, period p50 {} us p99 {} us, lateness p99 {} us, max {} us, overruns {}\nset-point {:?}, params {:?}",
                status_line(core, t), core.link_state(), c.navdata, c.fixes, c.fixes_foreign, c.fixes_rejected, c.controller_faults,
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
        ConsoleCommand::Start(name) => match heapless::String::try_from(name.as_str()) {
            Ok(n) => match core.on_action(t, &Action::StartController { name: n }) {
                AckResult::Ok => format!("started {name}"),
                r => format!("{}: try one of {}", ack_text(r), names(core)),
            },
            Err(_) => "error: controller names are at most 24 bytes".into(),
        },
        ConsoleCommand::Stop => act(core, Action::StopController),
        ConsoleCommand::Takeoff => act(core, Action::Takeoff),
        ConsoleCommand::Land => act(core, Action::Land),
        ConsoleCommand::Emergency => return (act(core, Action::Emergency), true),
        ConsoleCommand::Set(k, v) => match heapless::String::try_from(k.as_str()) {
            Ok(name) => act(core, Action::SetParam { name, value: v }),
            Err(_) => "error: parameter names are at most 16 bytes".into(),
        },
        ConsoleCommand::Goto(p, yaw) => act(
            core,
            Action::SetSetpoint {
                position_world_m: p,
                yaw_rad: yaw,
            },
        ),
        ConsoleCommand::Trim => act(core, Action::Trim),
        ConsoleCommand::Log | ConsoleCommand::Quit => String::new(),
    };
    (text, false)
}

fn console_client(conn: TcpStream, tx: Sender<Event>) {
    console_session(&conn, tx);
    let _ = conn.shutdown(std::net::Shutdown::Both);
}

fn console_session(conn: &TcpStream, tx: Sender<Event>) {
    let mut conn = conn;
    let _ = conn.set_nodelay(true);
    let mut w = match conn.try_clone() {
        Ok(w) => w,
        Err(_) => return,
    };
    let _ = w.write_all(&console::GREETING_NEGOTIATION);
    let _ = w.write_all(b"ADIS onboard console: type help\r\nadis> ");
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
