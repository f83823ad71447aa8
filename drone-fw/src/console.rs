//! The telnet console of `adis-fw`, sans-IO: telnet option negotiation, line assembly and
//! command parsing. The binary moves the bytes.
//!
//! Commands: `help`, `status`, `controllers`, `start NAME`, `stop`, `takeoff`, `land`,
//! `emergency`, `set KEY VALUE` (a controller parameter), `goto X Y Z [YAW]` (the set-point),
//! `trim`, `log` (toggle a 2 Hz status feed), `quit`.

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

/// Turns a telnet byte stream into command lines, answering option negotiation.
#[derive(Debug, Clone)]
pub struct TelnetDecoder {
    state: TState,
    line: Vec<u8>,
    last_cr: bool,
    max_line: usize,
}

impl Default for TelnetDecoder {
    fn default() -> Self {
        TelnetDecoder {
            state: TState::Data,
            line: Vec::new(),
            last_cr: false,
            max_line: 512,
        }
    }
}

/// Output of [`TelnetDecoder::feed`].
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Decoded {
    /// Complete lines (without CR/LF), lossily decoded as UTF-8.
    pub lines: Vec<String>,
    /// Negotiation replies to send back.
    pub reply: Vec<u8>,
    /// A line exceeded the limit and was cut.
    pub overlong: bool,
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
                    self.line.pop(); // backspace / delete in character mode
                    TState::Data
                }
                (TState::Data, c) => {
                    if self.line.len() < self.max_line {
                        self.line.push(c);
                    } else {
                        out.overlong = true;
                    }
                    TState::Data
                }
                (TState::Iac, IAC) => {
                    if self.line.len() < self.max_line {
                        self.line.push(IAC);
                    }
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

    fn finish(&mut self, out: &mut Decoded) {
        let line = String::from_utf8_lossy(&self.line).trim().to_string();
        self.line.clear();
        out.lines.push(line);
    }
}

/// A parsed console command.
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
    /// `start NAME`.
    Start(String),
    /// `stop`.
    Stop,
    /// `takeoff`.
    Takeoff,
    /// `land`.
    Land,
    /// `emergency`.
    Emergency,
    /// `set KEY VALUE`.
    Set(String, f32),
    /// `goto X Y Z [YAW]`.
    Goto([f32; 3], f32),
    /// `trim`.
    Trim,
    /// `log`.
    Log,
    /// `quit`.
    Quit,
}

/// The help text.
pub const HELP: &str = "\
commands:
  status               drone, link, controller, failsafe, loop timing
  controllers          the compiled-in controllers
  start NAME           start a controller (it acts while flying)
  stop                 stop the controller (the drone hovers)
  takeoff | land       take off / land
  emergency            cut the motors (again: leave the emergency state)
  set KEY VALUE        set a controller parameter (e.g. set kp 1.2)
  goto X Y Z [YAW]     set the set-point, world frame, m and rad
  trim                 flat trim (on level ground, landed)
  log                  toggle a live status line twice a second
  quit                 close this console";

fn number(s: &str, what: &str) -> Result<f32, String> {
    let v: f32 = s
        .parse()
        .map_err(|_| format!("{what}: {s:?} is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{what}: {s:?} is not a finite number"))
    }
}

/// Parses one line; the error is a message for the user.
pub fn parse(line: &str) -> Result<ConsoleCommand, String> {
    let words: Vec<&str> = line.split_whitespace().collect();
    let Some((&cmd, args)) = words.split_first() else {
        return Ok(ConsoleCommand::Nothing);
    };
    let want = |n: usize, usage: &str| {
        if args.len() == n {
            Ok(())
        } else {
            Err(format!("usage: {usage}"))
        }
    };
    Ok(match cmd.to_ascii_lowercase().as_str() {
        "help" | "?" => ConsoleCommand::Help,
        "status" => ConsoleCommand::Status,
        "controllers" => ConsoleCommand::Controllers,
        "start" => {
            want(1, "start NAME")?;
            ConsoleCommand::Start(args[0].to_string())
        }
        "stop" => ConsoleCommand::Stop,
        "takeoff" => ConsoleCommand::Takeoff,
        "land" => ConsoleCommand::Land,
        "emergency" => ConsoleCommand::Emergency,
        "set" => {
            want(2, "set KEY VALUE")?;
            ConsoleCommand::Set(args[0].to_string(), number(args[1], "VALUE")?)
        }
        "goto" => {
            if !(3..=4).contains(&args.len()) {
                return Err("usage: goto X Y Z [YAW]".into());
            }
            let p = [
                number(args[0], "X")?,
                number(args[1], "Y")?,
                number(args[2], "Z")?,
            ];
            let yaw = match args.get(3) {
                Some(y) => number(y, "YAW")?,
                None => 0.0,
            };
            ConsoleCommand::Goto(p, yaw)
        }
        "trim" => ConsoleCommand::Trim,
        "log" => ConsoleCommand::Log,
        "quit" | "exit" => ConsoleCommand::Quit,
        other => return Err(format!("unknown command {other:?}: type help")),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn negotiation_and_lines() {
        let mut d = TelnetDecoder::default();
        // A Linux telnet client opens with DO SGA, WILL TTYPE, WILL NAWS..., then a line.
        let out = d.feed(&[
            IAC, DO, SGA, IAC, WILL, 24, IAC, WILL, 31, IAC, SB, 31, 0, 80, 0, 24, IAC, SE, b's',
            b't', b'a', b't', b'u', b's', b'\r', 0,
        ]);
        assert_eq!(out.lines, vec!["status".to_string()]);
        assert_eq!(out.reply, vec![IAC, DONT, 24, IAC, DONT, 31]);
        // CR LF, bare LF, split across reads, backspace, IAC IAC.
        let out = d.feed(b"tak");
        assert!(out.lines.is_empty());
        let out = d.feed(b"eoff\r\nland\nx\x08stop\r\n");
        assert_eq!(out.lines, vec!["takeoff", "land", "stop"]);
    }

    #[test]
    fn overlong_lines_are_cut_not_grown() {
        let mut d = TelnetDecoder::default();
        let out = d.feed(&vec![b'a'; 10_000]);
        assert!(out.overlong);
        let out = d.feed(b"\n");
        assert_eq!(out.lines[0].len(), 512);
    }

    #[test]
    fn commands_parse_with_clear_errors() {
        assert_eq!(
            parse("  start   pid ").unwrap(),
            ConsoleCommand::Start("pid".into())
        );
        assert_eq!(
            parse("set kp 1.5").unwrap(),
            ConsoleCommand::Set("kp".into(), 1.5)
        );
        assert_eq!(
            parse("goto 1 2 1.5").unwrap(),
            ConsoleCommand::Goto([1.0, 2.0, 1.5], 0.0)
        );
        assert_eq!(
            parse("GOTO 1 2 1.5 0.5").unwrap(),
            ConsoleCommand::Goto([1.0, 2.0, 1.5], 0.5)
        );
        assert_eq!(parse("").unwrap(), ConsoleCommand::Nothing);
        assert!(parse("set kp").unwrap_err().contains("usage"));
        assert!(parse("set kp nan").unwrap_err().contains("finite"));
        assert!(parse("goto a 2 3").unwrap_err().contains("not a number"));
        assert!(parse("fly").unwrap_err().contains("unknown command"));
        assert!(parse("start").unwrap_err().contains("usage: start NAME"));
    }
}
