//! The telnet console of `adis-fw`, sans-IO: telnet option negotiation, line assembly, the
//! login and command parsing. The runtime moves the bytes and owns the clock.
//!
//! Commands: the console's own `help`, `auth HEX`, `status`, `controllers`, `log` (toggle a
//! 2 Hz status feed) and `quit`, and the link actions of [`parse_action`], the one command
//! grammar that `adis command` and the dashboard use too: `start NAME`, `stop`, `takeoff`,
//! `land`, `emergency`, `param NAME VALUE` (alias `set`), `setpoint X Y Z [YAW]` (alias
//! `goto`), `trim`. Every word takes exactly its arguments: `takeoff now` is an error and
//! runs nothing.
//!
//! ## Login ([`Session`])
//! The console answers only `help`, `auth HEX` and `quit` until the client has answered the
//! challenge of its connection: the greeting prints a fresh 128-bit nonce from the operating
//! system's RNG, and the answer is the keyed BLAKE3 hash of the drone id and the nonce under
//! the console key, `derive_key("ADIS console v1", lab key)`, truncated to 128 bits (32 hex
//! digits, [`ConsoleKey::answer`]). `adis console ADDR --key LAB.key` does it itself;
//! `adis console --answer NONCE --drone ID --key LAB.key` prints the answer to paste into
//! plain telnet. Three wrong answers close the connection, and after three wrong answers in
//! a row on a console ([`Throttle`]) every answer waits out a backoff (1 s, doubling, at most
//! 60 s) before it is even checked. The check is constant-time and the expected answer is
//! never written anywhere. Design and threat model: docs/security.md, `## Console`.

use crate::core::Micros;
use navdata::link::{Action, LinkKey};

/// Telnet command bytes (RFC 854).
const IAC: u8 = 255;
const DONT: u8 = 254;
const DO: u8 = 253;
const WONT: u8 = 252;
const WILL: u8 = 251;
const SB: u8 = 250;
const SE: u8 = 240;
/// Telnet options (RFC 857, 858).
const ECHO: u8 = 1;
const SGA: u8 = 3;

/// What the server says when a client connects: it will suppress go-ahead and lets the client
/// echo and edit lines itself (line mode, what plain `telnet` and BusyBox telnet expect).
pub const GREETING_NEGOTIATION: [u8; 3] = [IAC, WILL, SGA];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TState {
    Data,
    Iac,
    Opt(u8),
    Sub,
    SubIac,
}

/// The longest command line, bytes: a longer line is refused whole ([`Input::TooLong`]).
pub const MAX_LINE: usize = 512;

/// Turns a telnet byte stream into command lines, answering option negotiation. Memory is
/// bounded by [`MAX_LINE`] whatever arrives: a longer line is dropped up to its end of line
/// and reported as [`Input::TooLong`], never cut and run.
#[derive(Debug, Clone)]
pub struct TelnetDecoder {
    state: TState,
    line: Vec<u8>,
    last_cr: bool,
    /// The line in progress went over the limit: its bytes are dropped up to its end.
    discarding: bool,
}

impl Default for TelnetDecoder {
    fn default() -> Self {
        TelnetDecoder {
            state: TState::Data,
            line: Vec::new(),
            last_cr: false,
            discarding: false,
        }
    }
}

/// One line of input.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Input {
    /// A complete line (without CR/LF, trimmed), lossily decoded as UTF-8: at most
    /// [`MAX_LINE`] bytes of input.
    Line(String),
    /// A line longer than [`MAX_LINE`] bytes: dropped whole, nothing of it is run.
    TooLong,
}

/// Output of [`TelnetDecoder::feed`].
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Decoded {
    /// The lines completed, in order.
    pub lines: Vec<Input>,
    /// Negotiation replies to send back.
    pub reply: Vec<u8>,
}

impl TelnetDecoder {
    /// Feeds received bytes.
    pub fn feed(&mut self, bytes: &[u8]) -> Decoded {
        let mut out = Decoded::default();
        for &b in bytes {
            self.state = match (self.state, b) {
                (TState::Data, IAC) => TState::Iac,
                (TState::Data, b'\r') => {
                    self.finish(&mut out);
                    self.last_cr = true;
                    continue;
                }
                (TState::Data, b'\n') => {
                    if !self.last_cr {
                        self.finish(&mut out);
                    }
                    self.last_cr = false;
                    continue;
                }
                (TState::Data, 0) => TState::Data, // CR NUL
                (TState::Data, 8 | 127) => {
                    if !self.discarding {
                        self.line.pop(); // backspace / delete in character mode
                    }
                    TState::Data
                }
                (TState::Data, c) => {
                    self.push(c);
                    TState::Data
                }
                (TState::Iac, IAC) => {
                    self.push(IAC);
                    TState::Data
                }
                (TState::Iac, WILL | WONT | DO | DONT) => TState::Opt(b),
                (TState::Iac, SB) => TState::Sub,
                (TState::Iac, _) => TState::Data, // NOP, GA, AYT...: ignored
                (TState::Opt(verb), opt) => {
                    // Agree to SGA and to the client echoing; refuse everything else.
                    match verb {
                        DO if opt == SGA => {}
                        DO => out.reply.extend_from_slice(&[IAC, WONT, opt]),
                        WILL if opt == SGA || opt == ECHO => {
                            out.reply.extend_from_slice(&[IAC, DO, opt])
                        }
                        WILL => out.reply.extend_from_slice(&[IAC, DONT, opt]),
                        _ => {}
                    }
                    TState::Data
                }
                (TState::Sub, IAC) => TState::SubIac,
                (TState::Sub, _) => TState::Sub,
                (TState::SubIac, SE) => TState::Data,
                (TState::SubIac, _) => TState::Sub,
            };
            self.last_cr = false;
        }
        out
    }

    fn push(&mut self, c: u8) {
        if self.discarding {
            return;
        }
        if self.line.len() < MAX_LINE {
            self.line.push(c);
        } else {
            self.line.clear();
            self.discarding = true;
        }
    }

    fn finish(&mut self, out: &mut Decoded) {
        if std::mem::take(&mut self.discarding) {
            out.lines.push(Input::TooLong);
            return;
        }
        let line = String::from_utf8_lossy(&self.line).trim().to_string();
        self.line.clear();
        out.lines.push(Input::Line(line));
    }
}

/// A parsed console command: a console-only word, or a link action.
#[derive(Debug, Clone, PartialEq)]
pub enum ConsoleCommand {
    /// An empty line.
    Nothing,
    /// `help`.
    Help,
    /// `status`.
    Status,
    /// `controllers`.
    Controllers,
    /// `log`.
    Log,
    /// `quit`.
    Quit,
    /// `auth HEX`: the answer to the login challenge.
    Auth(String),
    /// One of the words of [`parse_action`]: what `adis command` and the dashboard send.
    Action(Action),
}

/// The help text.
pub const HELP: &str = "\
commands:
  auth HEX             log in: the answer to this connection's challenge (see the greeting;
                       adis console --answer NONCE --drone ID --key LAB.key prints it)
  status               drone, link, controller, failsafe, loop timing
  controllers          the compiled-in controllers
  start NAME           start a controller (it acts while flying)
  stop                 stop the controller (the drone hovers)
  takeoff | land       take off / land
  emergency            cut the motors (again: leave the emergency state)
  set KEY VALUE        set a controller parameter (e.g. set kp 1.2; also: param)
  goto X Y Z [YAW]     set the set-point, world frame, m and rad (also: setpoint)
  trim                 flat trim (on level ground, landed)
  log                  toggle a live status line twice a second
  quit                 close this console";

/// The actions, for error messages.
pub const ACTIONS: &str =
    "takeoff, land, emergency, start NAME, stop, setpoint X Y Z [YAW], param NAME VALUE or trim";

fn number(s: &str, what: &str) -> Result<f32, String> {
    let v: f32 = s
        .parse()
        .map_err(|_| format!("{what}: {s:?} is not a finite number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{what}: {s:?} is not a finite number"))
    }
}

/// The one command grammar of ADIS, shared by the onboard console, `adis command`, `adis fly`'s
/// console and the dashboard: `takeoff`, `land`, `emergency`, `stop`, `trim`, `start NAME`,
/// `setpoint X Y Z [YAW]` (alias `goto`), `param NAME VALUE` (alias `set`). The verb is
/// case-insensitive; numbers must be finite; the error is a message for the user.
pub fn parse_action<S: AsRef<str>>(words: &[S]) -> Result<Action, String> {
    let Some((verb, args)) = words.split_first() else {
        return Err(format!("no command: {ACTIONS}"));
    };
    let verb = verb.as_ref().to_ascii_lowercase();
    let args: Vec<&str> = args.iter().map(AsRef::as_ref).collect();
    let usage =
        |form: &str, want: &str| format!("usage: {verb}{form} ({want}, got {})", args.len());
    let bare = |a: Action| {
        if args.is_empty() {
            Ok(a)
        } else {
            Err(usage("", "no argument"))
        }
    };
    match verb.as_str() {
        "takeoff" => bare(Action::Takeoff),
        "land" => bare(Action::Land),
        "emergency" => bare(Action::Emergency),
        "stop" => bare(Action::StopController),
        "trim" => bare(Action::Trim),
        "start" => match args.as_slice() {
            [name] => heapless::String::try_from(*name)
                .map(|name| Action::StartController { name })
                .map_err(|_| {
                    format!(
                        "controller name {name:?} is too long ({} bytes at most)",
                        navdata::link::MAX_CONTROLLER_NAME
                    )
                }),
            _ => Err(usage(" NAME", "one argument")),
        },
        "setpoint" | "goto" => match args.as_slice() {
            [x, y, z, rest @ ..] if rest.len() <= 1 => Ok(Action::SetSetpoint {
                position_world_m: [number(x, "X")?, number(y, "Y")?, number(z, "Z")?],
                yaw_rad: match rest.first() {
                    Some(yaw) => number(yaw, "YAW")?,
                    None => 0.0,
                },
            }),
            _ => Err(usage(" X Y Z [YAW]", "3 or 4 arguments")),
        },
        "param" | "set" => match args.as_slice() {
            [name, value] => Ok(Action::SetParam {
                name: heapless::String::try_from(*name).map_err(|_| {
                    format!(
                        "parameter name {name:?} is too long ({} bytes at most)",
                        navdata::link::MAX_PARAM_NAME
                    )
                })?,
                value: number(value, "VALUE")?,
            }),
            _ => Err(usage(" NAME VALUE", "2 arguments")),
        },
        other => Err(format!("unknown command {other:?}: {ACTIONS}")),
    }
}

/// Parses one console line: the console's own words, else [`parse_action`]. Every word takes
/// exactly its arguments (`quit now`, `takeoff now` are errors).
pub fn parse(line: &str) -> Result<ConsoleCommand, String> {
    let words: Vec<&str> = line.split_whitespace().collect();
    let Some((first, args)) = words.split_first() else {
        return Ok(ConsoleCommand::Nothing);
    };
    let verb = first.to_ascii_lowercase();
    let bare = |c: ConsoleCommand| {
        if args.is_empty() {
            Ok(c)
        } else {
            Err(format!(
                "usage: {verb} (no argument, got {}): nothing was done",
                args.len()
            ))
        }
    };
    match verb.as_str() {
        "help" | "?" => bare(ConsoleCommand::Help),
        "status" => bare(ConsoleCommand::Status),
        "controllers" => bare(ConsoleCommand::Controllers),
        "log" => bare(ConsoleCommand::Log),
        "quit" | "exit" => bare(ConsoleCommand::Quit),
        "auth" | "login" => match args {
            [hex] => Ok(ConsoleCommand::Auth((*hex).to_string())),
            _ => Err(format!(
                "usage: {verb} HEX (one argument, got {})",
                args.len()
            )),
        },
        _ => Ok(ConsoleCommand::Action(parse_action(&words).map_err(
            |e| {
                if e.starts_with("unknown command") {
                    format!("{e} (type help)")
                } else {
                    e
                }
            },
        )?)),
    }
}

// ---------------------------------------------------------------------------
// Login
// ---------------------------------------------------------------------------

/// The BLAKE3 `derive_key` context of the console key.
pub const CONSOLE_KEY_CONTEXT: &str = "ADIS console v1";
/// Bytes of a challenge's nonce (32 hex digits).
pub const NONCE_LEN: usize = 16;
/// Bytes of an answer (32 hex digits).
pub const ANSWER_LEN: usize = 16;
/// Wrong answers that close a connection, and that start a console's backoff ([`Throttle`]).
pub const MAX_FAILURES: u32 = 3;
/// The first backoff of a console after [`MAX_FAILURES`] wrong answers in a row, µs.
pub const BACKOFF_FIRST_US: Micros = 1_000_000;
/// The longest backoff, µs.
pub const BACKOFF_MAX_US: Micros = 60_000_000;

/// The console's key, derived from the lab key (never the link's MAC key itself):
/// `derive_key("ADIS console v1", lab key)`. Its `Debug` shows nothing of it.
#[derive(Clone)]
pub struct ConsoleKey([u8; 32]);

impl std::fmt::Debug for ConsoleKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ConsoleKey(..)")
    }
}

impl ConsoleKey {
    /// The console key of a lab key.
    pub fn new(lab: &LinkKey) -> Self {
        ConsoleKey(lab.derive_key(CONSOLE_KEY_CONTEXT))
    }

    /// The answer to the challenge `nonce` of drone `drone_id`: the keyed BLAKE3 hash of
    /// `"auth" || drone_id (big-endian) || nonce`, its first [`ANSWER_LEN`] bytes.
    pub fn answer(&self, drone_id: u16, nonce: &[u8; NONCE_LEN]) -> [u8; ANSWER_LEN] {
        let mut h = blake3::Hasher::new_keyed(&self.0);
        h.update(b"auth");
        h.update(&drone_id.to_be_bytes());
        h.update(nonce);
        let mut out = [0u8; ANSWER_LEN];
        h.finalize_xof().fill(&mut out);
        out
    }
}

/// `bytes` as lower-case hex.
pub fn to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Exactly `2 * N` hex digits (either case) as `N` bytes.
pub fn from_hex<const N: usize>(text: &str) -> Option<[u8; N]> {
    let t = text.as_bytes();
    if t.len() != 2 * N {
        return None;
    }
    let mut out = [0u8; N];
    let digit = |c: u8| char::from(c).to_digit(16);
    for (o, pair) in out.iter_mut().zip(t.chunks_exact(2)) {
        let [hi, lo] = pair else { return None };
        *o = u8::try_from(digit(*hi)? << 4 | digit(*lo)?).ok()?;
    }
    Some(out)
}

/// Compares two answers in time independent of where they differ.
fn answers_equal(a: &[u8; ANSWER_LEN], b: &[u8; ANSWER_LEN]) -> bool {
    let diff = a
        .iter()
        .zip(std::hint::black_box(b))
        .fold(0u8, |d, (x, y)| d | (x ^ y));
    std::hint::black_box(diff) == 0
}

/// The greeting's challenge line: `challenge: drone ID nonce HEX ...`. [`parse_challenge`]
/// reads it back.
pub fn challenge_line(drone_id: u16, nonce: &[u8; NONCE_LEN]) -> String {
    let n = to_hex(nonce);
    format!(
        "challenge: drone {drone_id} nonce {n} -- log in with: auth $(adis console --answer {n} --drone {drone_id} --key LAB.key)"
    )
}

/// The drone id and nonce of the first challenge line in `text`, if any.
pub fn parse_challenge(text: &str) -> Option<(u16, [u8; NONCE_LEN])> {
    text.lines().find_map(|l| {
        let rest = l.trim_start_matches(|c: char| c != 'c');
        let words: Vec<&str> = rest.strip_prefix("challenge: ")?.split(' ').collect();
        match words.as_slice() {
            ["drone", id, "nonce", nonce, ..] => Some((id.parse().ok()?, from_hex(nonce)?)),
            _ => None,
        }
    })
}

/// A console's wrong answers across its connections: after [`MAX_FAILURES`] in a row, each
/// answer (even a right one) is refused unchecked until a backoff has passed since the last
/// wrong one (1 s, doubling with each further wrong answer, at most 60 s). A right answer
/// clears it.
#[derive(Debug, Clone, Default)]
pub struct Throttle {
    failures: u32,
    locked_until: Micros,
}

impl Throttle {
    /// `Err(wait_us)` while answers are refused unchecked.
    pub fn check(&self, now: Micros) -> Result<(), Micros> {
        if now < self.locked_until {
            Err(self.locked_until - now)
        } else {
            Ok(())
        }
    }

    /// Wrong answers in a row.
    pub fn failures(&self) -> u32 {
        self.failures
    }

    fn fail(&mut self, now: Micros) {
        self.failures = self.failures.saturating_add(1);
        if let Some(extra) = self.failures.checked_sub(MAX_FAILURES) {
            let backoff = BACKOFF_FIRST_US
                .checked_shl(extra)
                .unwrap_or(BACKOFF_MAX_US)
                .min(BACKOFF_MAX_US);
            self.locked_until = now.saturating_add(backoff);
        }
    }

    fn succeed(&mut self) {
        *self = Throttle::default();
    }
}

/// A console's connection limits (`[console]` of the configuration).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConsoleLimits {
    /// Connections at once ([`Admission`] decides who keeps a slot when they are all taken).
    pub max_clients: usize,
    /// Time from connecting to a right answer, µs.
    pub auth_timeout_us: Micros,
    /// Time without a line from the client before it is closed, µs.
    pub idle_timeout_us: Micros,
    /// Time a command waits for the flight core's answer, µs: past it the session says the
    /// core did not answer and nothing was done, and the core, when it gets to the command,
    /// does not run it.
    pub answer_timeout_us: Micros,
}

impl Default for ConsoleLimits {
    fn default() -> Self {
        ConsoleLimits {
            max_clients: 4,
            auth_timeout_us: 10_000_000,
            idle_timeout_us: 300_000_000,
            answer_timeout_us: 5_000_000,
        }
    }
}

/// What a [`Session`] makes of a line.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// Answer this (maybe empty), then the prompt.
    Reply(String),
    /// Run this command (the client is logged in, or it is `help`).
    Run(ConsoleCommand),
    /// Write this, then close the connection.
    Close(String),
}

/// The prompt before the login.
pub const LOGIN_PROMPT: &str = "login> ";
/// The prompt once logged in.
pub const PROMPT: &str = "adis> ";

/// One console connection's login and deadlines, sans-IO: the caller feeds it lines with the
/// time and closes the connection when it says so (a [`Step::Close`], or [`Session::expired`]).
#[derive(Debug, Clone)]
pub struct Session {
    key: ConsoleKey,
    drone_id: u16,
    nonce: [u8; NONCE_LEN],
    limits: ConsoleLimits,
    authenticated: bool,
    failures: u32,
    connected: Micros,
    last_input: Micros,
}

impl Session {
    /// A connection made at `now`, challenged with `nonce` (fresh from the OS RNG).
    pub fn new(
        key: ConsoleKey,
        drone_id: u16,
        nonce: [u8; NONCE_LEN],
        limits: ConsoleLimits,
        now: Micros,
    ) -> Self {
        Session {
            key,
            drone_id,
            nonce,
            limits,
            authenticated: false,
            failures: 0,
            connected: now,
            last_input: now,
        }
    }

    /// The greeting: the banner, the challenge and the login prompt (CR LF line ends).
    pub fn greeting(&self, banner: &str) -> String {
        format!(
            "{banner}\r\n{}\r\n{LOGIN_PROMPT}",
            challenge_line(self.drone_id, &self.nonce)
        )
    }

    /// Whether the client has answered its challenge.
    pub fn authenticated(&self) -> bool {
        self.authenticated
    }

    /// The prompt to show now.
    pub fn prompt(&self) -> &'static str {
        if self.authenticated {
            PROMPT
        } else {
            LOGIN_PROMPT
        }
    }

    /// When the connection is to be closed if nothing arrives: the login deadline before the
    /// login, the idle deadline after.
    pub fn deadline(&self) -> Micros {
        if self.authenticated {
            self.last_input.saturating_add(self.limits.idle_timeout_us)
        } else {
            self.connected.saturating_add(self.limits.auth_timeout_us)
        }
    }

    /// Why the connection is to be closed at `now`, if it is.
    pub fn expired(&self, now: Micros) -> Option<String> {
        (now >= self.deadline()).then(|| {
            if self.authenticated {
                format!(
                    "error: idle for {} s: closing",
                    self.limits.idle_timeout_us as f64 / 1e6
                )
            } else {
                format!(
                    "error: not logged in within {} s: closing",
                    self.limits.auth_timeout_us as f64 / 1e6
                )
            }
        })
    }

    /// One line from the client at `now`; `throttle` is the console's (shared by its
    /// connections).
    pub fn on_input(&mut self, now: Micros, input: &Input, throttle: &mut Throttle) -> Step {
        self.last_input = now;
        let line = match input {
            Input::TooLong => {
                return Step::Reply(format!(
                    "error: line too long ({MAX_LINE} bytes at most): nothing of it was run"
                ))
            }
            Input::Line(l) => l,
        };
        let cmd = match parse(line) {
            Ok(c) => c,
            Err(e) => return Step::Reply(format!("error: {e}")),
        };
        match (cmd, self.authenticated) {
            (ConsoleCommand::Nothing, _) => Step::Reply(String::new()),
            (ConsoleCommand::Quit, _) => Step::Close("bye".into()),
            (ConsoleCommand::Help, false) => Step::Reply(format!(
                "{HELP}\nlog in first: auth HEX, the answer to this connection's challenge:\n{}",
                challenge_line(self.drone_id, &self.nonce)
            )),
            (ConsoleCommand::Auth(_), true) => Step::Reply("already logged in".into()),
            (ConsoleCommand::Auth(hex), false) => self.answer(now, &hex, throttle),
            (_, false) => Step::Reply(
                "error: not logged in: nothing was done (answer the challenge: auth HEX; type help)"
                    .into(),
            ),
            (cmd, true) => Step::Run(cmd),
        }
    }

    fn answer(&mut self, now: Micros, hex: &str, throttle: &mut Throttle) -> Step {
        self.failures = self.failures.saturating_add(1);
        let refused = match throttle.check(now) {
            Err(wait) => format!(
                "error: too many wrong answers on this console: answers are refused for {:.1} s more",
                wait as f64 / 1e6
            ),
            Ok(()) => {
                let expected = self.key.answer(self.drone_id, &self.nonce);
                // Not hex, or not 32 digits: compared as all zeros, a wrong answer all the same.
                let given = from_hex::<ANSWER_LEN>(hex).unwrap_or([0; ANSWER_LEN]);
                if answers_equal(&given, &expected) {
                    self.authenticated = true;
                    self.failures = 0;
                    throttle.succeed();
                    return Step::Reply(format!(
                        "logged in to drone {}: type help",
                        self.drone_id
                    ));
                }
                throttle.fail(now);
                "error: wrong answer".to_string()
            }
        };
        if self.failures >= MAX_FAILURES {
            Step::Close(format!(
                "{refused} ({MAX_FAILURES} of {MAX_FAILURES}): closing"
            ))
        } else {
            Step::Reply(format!("{refused} ({} of {MAX_FAILURES})", self.failures))
        }
    }
}

/// Which connections a console keeps when they come faster than they log in: a sans-IO
/// admission policy over its `max_clients` slots.
///
/// Without it, anyone on the lab network could hold every slot by connecting and never
/// answering the challenge (each for `auth_timeout`, again and again), and the lab's own
/// `adis console` would be told `busy`. So, while a slot is free, anyone gets it; when every
/// slot is taken, a newcomer replaces a connection that has not logged in:
/// - its own address's oldest, if that address already holds [`Admission::per_peer`] or more
///   such connections (a squatter only churns its own);
/// - else the oldest of all;
/// - and only when all are logged in is it told `busy`.
///
/// A logged-in connection is never replaced. A lab tool answers the challenge in one round
/// trip, so it would take an attacker several connections in that round trip, from several
/// addresses, to push it out before it logs in (docs/security.md, "Console").
#[derive(Debug, Default)]
pub struct Admission {
    next_id: u64,
    held: std::vec::Vec<Held>,
}

#[derive(Debug, Clone, Copy)]
struct Held {
    id: u64,
    peer: core::net::IpAddr,
    authenticated: bool,
    since: Micros,
}

/// What [`Admission::admit`] decides about a new connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admit {
    /// It gets slot `id`; the connection `evict`, if any, is to be closed for it.
    In {
        /// The new connection's id.
        id: u64,
        /// A connection that had not logged in, closed to make room.
        evict: Option<u64>,
    },
    /// Every slot holds a logged-in connection: tell it `busy` and close it.
    Busy,
}

impl Admission {
    /// Connections not yet logged in that one peer address may hold: half the slots, at least 1.
    pub fn per_peer(max_clients: usize) -> usize {
        (max_clients / 2).max(1)
    }

    /// Decides about a connection from `peer` at `now`.
    pub fn admit(&mut self, peer: core::net::IpAddr, now: Micros, max_clients: usize) -> Admit {
        let oldest_waiting = |held: &[Held], of: Option<core::net::IpAddr>| {
            held.iter()
                .filter(|h| !h.authenticated && of.is_none_or(|p| h.peer == p))
                .min_by_key(|h| (h.since, h.id))
                .map(|h| h.id)
        };
        let waiting_of_peer = self
            .held
            .iter()
            .filter(|h| !h.authenticated && h.peer == peer)
            .count();
        let evict = if self.held.len() < max_clients.max(1) {
            None
        } else if waiting_of_peer >= Self::per_peer(max_clients) {
            oldest_waiting(&self.held, Some(peer))
        } else {
            match oldest_waiting(&self.held, None) {
                Some(id) => Some(id),
                None => return Admit::Busy,
            }
        };
        if let Some(e) = evict {
            self.held.retain(|h| h.id != e);
        }
        let id = self.next_id;
        self.next_id += 1;
        self.held.push(Held {
            id,
            peer,
            authenticated: false,
            since: now,
        });
        Admit::In { id, evict }
    }

    /// Connection `id` has logged in: it keeps its slot until it leaves.
    pub fn logged_in(&mut self, id: u64) {
        if let Some(h) = self.held.iter_mut().find(|h| h.id == id) {
            h.authenticated = true;
        }
    }

    /// Connection `id` has closed (a replaced one is already gone: nothing happens).
    pub fn left(&mut self, id: u64) {
        self.held.retain(|h| h.id != id);
    }

    /// Connections held.
    pub fn len(&self) -> usize {
        self.held.len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(last: u8) -> core::net::IpAddr {
        core::net::IpAddr::V4(core::net::Ipv4Addr::new(192, 168, 50, last))
    }

    #[test]
    fn one_peer_cannot_hold_the_console_it_has_not_logged_into() {
        let mut a = Admission::default();
        let mallory = ip(66);
        // Mallory connects again and again and never logs in: she fills the 4 slots, then
        // each of her connections replaces her own oldest.
        let mut evicted = 0;
        for t in 0..100 {
            match a.admit(mallory, t, 4) {
                Admit::In { evict, .. } => evicted += usize::from(evict.is_some()),
                Admit::Busy => panic!("busy for one peer"),
            }
        }
        assert_eq!(a.len(), 4);
        assert_eq!(evicted, 96);
        // The lab's tool from another address gets in (replacing one of hers), and keeps its
        // slot once logged in: hers only replace hers.
        let Admit::In { id, evict } = a.admit(ip(10), 100, 4) else {
            panic!("the lab was refused")
        };
        assert!(evict.is_some());
        a.logged_in(id);
        for t in 101..200 {
            assert!(matches!(a.admit(mallory, t, 4), Admit::In { evict: Some(e), .. } if e != id));
        }
        assert_eq!(a.len(), 4);
        // A second lab tool, from a third address, gets in too.
        assert!(matches!(
            a.admit(ip(11), 200, 4),
            Admit::In { evict: Some(_), .. }
        ));
    }

    #[test]
    fn a_full_console_replaces_the_oldest_waiting_connection_never_a_logged_in_one() {
        let mut a = Admission::default();
        let mut ids = std::vec::Vec::new();
        for k in 0..4 {
            let Admit::In { id, evict: None } = a.admit(ip(20 + k), u64::from(k), 4) else {
                panic!()
            };
            ids.push(id);
        }
        a.logged_in(ids[0]);
        a.logged_in(ids[2]);
        // Full: the oldest that has not logged in (ids[1]) makes room.
        assert!(matches!(a.admit(ip(30), 10, 4), Admit::In { evict: Some(e), .. } if e == ids[1]));
        assert!(matches!(a.admit(ip(31), 11, 4), Admit::In { evict: Some(e), .. } if e == ids[3]));
        // The two newcomers log in: every slot is a logged-in one, the next is told busy.
        a.logged_in(4);
        a.logged_in(5);
        assert_eq!(a.admit(ip(32), 12, 4), Admit::Busy);
        a.left(ids[0]);
        assert!(matches!(
            a.admit(ip(32), 13, 4),
            Admit::In { evict: None, .. }
        ));
        // Leaving twice (a replaced connection's thread ending) changes nothing.
        a.left(ids[1]);
        assert_eq!(a.len(), 4);
    }

    #[test]
    fn one_slot_consoles_still_admit_the_lab() {
        let mut a = Admission::default();
        assert!(matches!(
            a.admit(ip(66), 0, 1),
            Admit::In { evict: None, .. }
        ));
        // The single slot is held by someone who has not logged in: replaced.
        assert!(matches!(
            a.admit(ip(10), 1, 1),
            Admit::In { evict: Some(0), .. }
        ));
        a.logged_in(1);
        assert_eq!(a.admit(ip(66), 2, 1), Admit::Busy);
    }

    #[test]
    fn negotiation_and_lines() {
        let mut d = TelnetDecoder::default();
        // A Linux telnet client opens with DO SGA, WILL TTYPE, WILL NAWS..., then a line.
        let out = d.feed(&[
            IAC, DO, SGA, IAC, WILL, 24, IAC, WILL, 31, IAC, SB, 31, 0, 80, 0, 24, IAC, SE, b's',
            b't', b'a', b't', b'u', b's', b'\r', 0,
        ]);
        assert_eq!(out.lines, vec![Input::Line("status".into())]);
        assert_eq!(out.reply, vec![IAC, DONT, 24, IAC, DONT, 31]);
        // CR LF, bare LF, split across reads, backspace, IAC IAC.
        let out = d.feed(b"tak");
        assert!(out.lines.is_empty());
        let out = d.feed(b"eoff\r\nland\nx\x08stop\r\n");
        let line = |l: &str| Input::Line(l.into());
        assert_eq!(out.lines, vec![line("takeoff"), line("land"), line("stop")]);
    }

    #[test]
    fn overlong_lines_are_refused_whole() {
        let mut d = TelnetDecoder::default();
        let mut long = vec![b'a'; 10_000];
        long.splice(0..0, b"goto 0 0 1 ".iter().copied());
        let out = d.feed(&long);
        assert!(out.lines.is_empty());
        let out = d.feed(b"\nstatus\r\n");
        assert_eq!(
            out.lines,
            vec![Input::TooLong, Input::Line("status".into())]
        );
        // Exactly the limit is a line; one byte more is not.
        let out = d.feed(&[&[b'x'; MAX_LINE][..], b"\n"].concat());
        assert_eq!(out.lines, vec![Input::Line("x".repeat(MAX_LINE))]);
        let out = d.feed(&[&[b'x'; MAX_LINE + 1][..], b"\n"].concat());
        assert_eq!(out.lines, vec![Input::TooLong]);
    }

    #[test]
    fn commands_parse_with_clear_errors() {
        let act = |a: Action| ConsoleCommand::Action(a);
        assert_eq!(
            parse("  start   pid ").unwrap(),
            act(Action::StartController {
                name: "pid".try_into().unwrap()
            })
        );
        let kp = act(Action::SetParam {
            name: "kp".try_into().unwrap(),
            value: 1.5,
        });
        // The aliases are one grammar: `set` and `param`, `goto` and `setpoint`.
        assert_eq!(parse("set kp 1.5").unwrap(), kp);
        assert_eq!(parse("param kp 1.5").unwrap(), kp);
        let sp = |yaw_rad| {
            act(Action::SetSetpoint {
                position_world_m: [1.0, 2.0, 1.5],
                yaw_rad,
            })
        };
        assert_eq!(parse("goto 1 2 1.5").unwrap(), sp(0.0));
        assert_eq!(parse("setpoint 1 2 1.5").unwrap(), sp(0.0));
        assert_eq!(parse("GOTO 1 2 1.5 0.5").unwrap(), sp(0.5));
        assert_eq!(parse("emergency").unwrap(), act(Action::Emergency));
        assert_eq!(parse("").unwrap(), ConsoleCommand::Nothing);
        assert!(parse("set kp").unwrap_err().contains("usage"));
        assert!(parse("set kp nan").unwrap_err().contains("finite"));
        assert!(parse("goto a 2 3")
            .unwrap_err()
            .contains("\"a\" is not a finite number"));
        assert!(parse("fly").unwrap_err().contains("unknown command"));
        assert!(parse("start").unwrap_err().contains("usage: start NAME"));
        assert!(parse("fly").unwrap_err().contains("type help"));
        // Extra words are errors, for the console's own words too.
        for bad in [
            "takeoff now",
            "quit now",
            "log please",
            "status x",
            "help me",
            "auth",
            "auth a b",
        ] {
            assert!(parse(bad).unwrap_err().contains("usage"), "{bad}");
        }
        assert_eq!(
            parse("auth 00ff").unwrap(),
            ConsoleCommand::Auth("00ff".into())
        );
    }

    const NONCE: [u8; NONCE_LEN] = [7; NONCE_LEN];

    fn key() -> ConsoleKey {
        ConsoleKey::new(&LinkKey::from_bytes([0xab; 32]))
    }

    fn session(now: Micros) -> Session {
        Session::new(key(), 7, NONCE, ConsoleLimits::default(), now)
    }

    fn line(l: &str) -> Input {
        Input::Line(l.into())
    }

    fn right_answer() -> String {
        format!("auth {}", to_hex(&key().answer(7, &NONCE)))
    }

    #[test]
    fn the_console_key_is_derived_and_the_answer_binds_drone_and_nonce() {
        // Not the lab key itself (the link's MAC key), and a known derivation.
        assert_ne!(key().0, [0xab; 32]);
        assert_eq!(key().0, blake3::derive_key("ADIS console v1", &[0xab; 32]));
        assert_eq!(format!("{:?}", key()), "ConsoleKey(..)");
        let a = key().answer(7, &NONCE);
        assert_ne!(a, key().answer(8, &NONCE), "another drone");
        assert_ne!(a, key().answer(7, &[8; NONCE_LEN]), "another nonce");
        let other = ConsoleKey::new(&LinkKey::from_bytes([0xac; 32]));
        assert_ne!(a, other.answer(7, &NONCE), "another lab key");
        // The challenge line reads back.
        let g = session(0).greeting("ADIS onboard console");
        assert_eq!(parse_challenge(&g), Some((7, NONCE)));
        assert!(g.ends_with(LOGIN_PROMPT));
        assert_eq!(from_hex::<2>("0aFf"), Some([0x0a, 0xff]));
        assert_eq!(from_hex::<2>("0aF"), None);
        assert_eq!(from_hex::<2>("0aFg"), None);
        assert_eq!(from_hex::<1>("+1"), None);
    }

    #[test]
    fn only_help_auth_and_quit_before_the_login() {
        let mut th = Throttle::default();
        let mut s = session(0);
        for cmd in [
            "goto 0 0 1",
            "takeoff",
            "emergency",
            "status",
            "log",
            "start hover",
            "set kp 1",
            "controllers",
        ] {
            match s.on_input(1, &line(cmd), &mut th) {
                Step::Reply(r) => assert!(r.starts_with("error: not logged in"), "{cmd}: {r}"),
                other => panic!("{cmd}: {other:?}"),
            }
        }
        assert!(!s.authenticated());
        assert!(
            matches!(s.on_input(1, &line("help"), &mut th), Step::Reply(r) if r.contains("challenge: drone 7"))
        );
        assert_eq!(s.prompt(), LOGIN_PROMPT);
        assert_eq!(
            s.on_input(2, &line(&right_answer()), &mut th),
            Step::Reply("logged in to drone 7: type help".into())
        );
        assert!(s.authenticated());
        assert_eq!(s.prompt(), PROMPT);
        assert_eq!(
            s.on_input(3, &line("goto 0 0 1"), &mut th),
            Step::Run(ConsoleCommand::Action(Action::SetSetpoint {
                position_world_m: [0.0, 0.0, 1.0],
                yaw_rad: 0.0
            }))
        );
        assert!(
            matches!(s.on_input(3, &line("takeoff now"), &mut th), Step::Reply(r) if r.starts_with("error: usage"))
        );
        assert!(
            matches!(s.on_input(3, &Input::TooLong, &mut th), Step::Reply(r) if r.contains("nothing of it was run"))
        );
        assert_eq!(
            s.on_input(4, &line("quit"), &mut th),
            Step::Close("bye".into())
        );
    }

    #[test]
    fn wrong_answers_close_the_connection_and_back_off_the_console() {
        let s_ = 1_000_000;
        let mut th = Throttle::default();
        let mut s = session(0);
        // Another nonce's answer, a short one, not hex: wrong, wrong, closed.
        let replayed = format!("auth {}", to_hex(&key().answer(7, &[9; NONCE_LEN])));
        assert!(
            matches!(s.on_input(1, &line(&replayed), &mut th), Step::Reply(r) if r == "error: wrong answer (1 of 3)")
        );
        assert!(
            matches!(s.on_input(2, &line("auth 00"), &mut th), Step::Reply(r) if r.contains("(2 of 3)"))
        );
        assert!(
            matches!(s.on_input(3, &line("auth zz"), &mut th), Step::Close(r) if r.contains("(3 of 3): closing"))
        );
        assert!(!s.authenticated());
        assert_eq!(th.failures(), 3);
        // Locked for 1 s after the third: even the right answer is refused unchecked.
        let mut s = session(4);
        assert!(
            matches!(s.on_input(5, &line(&right_answer()), &mut th), Step::Reply(r) if r.contains("refused for 1.0 s more"))
        );
        assert!(!s.authenticated());
        assert_eq!(th.check(3 + s_), Ok(()));
        // A fourth wrong answer: 2 s; a fifth 4 s, then 8, ... at most 60 s.
        let mut s = session(3 + s_);
        assert!(matches!(
            s.on_input(3 + s_, &line("auth 00"), &mut th),
            Step::Reply(_)
        ));
        assert_eq!(th.check(3 + s_), Err(2 * s_));
        for k in 0..20 {
            let t = 10 * s_ + k * 100 * s_;
            let mut s = session(t);
            let _ = s.on_input(t, &line("auth 00"), &mut th);
        }
        assert_eq!(th.check(1910 * s_), Err(BACKOFF_MAX_US));
        // Once it has passed, the right answer logs in and clears the count.
        let t = 1910 * s_ + BACKOFF_MAX_US;
        let mut s = session(t);
        assert!(
            matches!(s.on_input(t, &line(&right_answer()), &mut th), Step::Reply(r) if r.starts_with("logged in"))
        );
        assert_eq!(th.failures(), 0);
        assert_eq!(th.check(t), Ok(()));
    }

    #[test]
    fn login_and_idle_deadlines_on_a_manual_clock() {
        let limits = ConsoleLimits {
            max_clients: 4,
            auth_timeout_us: 10_000_000,
            idle_timeout_us: 300_000_000,
            ..ConsoleLimits::default()
        };
        let mut th = Throttle::default();
        let mut s = Session::new(key(), 7, NONCE, limits, 1_000);
        assert_eq!(s.deadline(), 10_001_000);
        // Lines before the login do not extend its deadline.
        let _ = s.on_input(9_000_000, &line("help"), &mut th);
        assert_eq!(s.expired(10_000_999), None);
        assert!(s
            .expired(10_001_000)
            .unwrap()
            .contains("not logged in within 10 s"));
        let mut s = Session::new(key(), 7, NONCE, limits, 0);
        let _ = s.on_input(5_000_000, &line(&right_answer()), &mut th);
        assert_eq!(s.deadline(), 305_000_000);
        let _ = s.on_input(100_000_000, &line(""), &mut th);
        assert_eq!(s.expired(399_999_999), None);
        assert!(s.expired(400_000_000).unwrap().contains("idle for 300 s"));
    }

    proptest::proptest! {
        #[test]
        fn the_decoder_takes_any_bytes_and_bounds_every_line(
            chunks in proptest::collection::vec(proptest::collection::vec(proptest::num::u8::ANY, 0..1500), 0..8)
        ) {
            let mut d = TelnetDecoder::default();
            for c in &chunks {
                let out = d.feed(c);
                proptest::prop_assert!(out.lines.len() <= c.len());
                proptest::prop_assert!(out.reply.len() <= c.len());
                for l in &out.lines {
                    if let Input::Line(l) = l {
                        proptest::prop_assert!(l.chars().count() <= MAX_LINE);
                    }
                }
                proptest::prop_assert!(d.line.len() <= MAX_LINE);
            }
        }
    }

    #[test]
    fn actions_from_words() {
        assert_eq!(parse_action(&["takeoff"]), Ok(Action::Takeoff));
        assert_eq!(parse_action(&["Land"]), Ok(Action::Land));
        assert_eq!(
            parse_action(&["setpoint", "1", "-2.5", "1.2"]),
            Ok(Action::SetSetpoint {
                position_world_m: [1.0, -2.5, 1.2],
                yaw_rad: 0.0
            })
        );
        for (bad, want) in [
            (&["setpoint", "1", "2"][..], "3 or 4 arguments"),
            (
                &["goto", "1", "2", "3", "4", "5"][..],
                "usage: goto X Y Z [YAW]",
            ),
            (&["setpoint", "1", "2", "NaN"][..], "not a finite number"),
            (&["param", "kp", "inf"][..], "not a finite number"),
            (&["param", "kp"][..], "2 arguments"),
            (
                &["start", "a-very-long-controller-name-indeed"][..],
                "too long",
            ),
            (
                &["param", "a-very-long-parameter-name", "1"][..],
                "too long",
            ),
            (&["land", "now"][..], "no argument"),
            (&["fly"][..], "unknown command"),
            (&[][..], "no command"),
        ] {
            let e = parse_action(bad).unwrap_err();
            assert!(e.contains(want), "{bad:?}: {e}");
        }
    }
}
