//! The simulated drone's telnet service, sans-IO: BusyBox telnetd's option negotiation, the
//! terminal's line discipline (echo, erase, `^C`, `^D`, CR LF / CR NUL line ends) and a root
//! [`Shell`] on the drone's filesystem. Bytes in, bytes out; [`crate::services`] holds the
//! socket.
//!
//! What a client sees on connecting is what a stock AR.Drone 2.0 sends (BusyBox 1.14 telnetd
//! started as `telnetd -l /bin/sh`: no login): `IAC DO ECHO, IAC DO NAWS, IAC WILL ECHO,
//! IAC WILL SGA`, ash's banner, and the prompt `# `.

use crate::shell::{Shell, BANNER, MAX_LINE, PROMPT};
use crate::vfs::Vfs;

/// Telnet's "interpret as command" byte.
pub const IAC: u8 = 255;
const SE: u8 = 240;
const SB: u8 = 250;
const WILL: u8 = 251;
const WONT: u8 = 252;
const DO: u8 = 253;
const DONT: u8 = 254;
const OPT_ECHO: u8 = 1;
const OPT_SGA: u8 = 3;
const OPT_NAWS: u8 = 31;

/// What BusyBox telnetd sends first (its `iacs_to_send`).
pub const NEGOTIATION: [u8; 12] = [
    IAC, DO, OPT_ECHO, IAC, DO, OPT_NAWS, IAC, WILL, OPT_ECHO, IAC, WILL, OPT_SGA,
];

/// Bytes of one sub-negotiation, at most (longer ones are skipped to their end unread).
pub const MAX_SUBNEG: usize = 64;

/// One input event of the terminal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// A data byte of the line.
    Byte(u8),
    /// The end of a line (CR LF, CR NUL, CR or LF).
    Eol,
    /// Erase the last character (DEL, BS).
    Erase,
    /// Erase the line (`^U`).
    Kill,
    /// `^C`.
    Interrupt,
    /// `^D`.
    Eof,
    /// An option command (WILL/WONT/DO/DONT and its option).
    Option(u8, u8),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
enum State {
    #[default]
    Data,
    Iac,
    Opt(u8),
    Sub(usize),
    SubIac(usize),
}

/// The telnet protocol decoder: bytes from the network to terminal [`Event`]s. Total: any
/// byte sequence decodes, nothing is buffered beyond one option.
#[derive(Debug, Clone, Default)]
pub struct Decoder {
    state: State,
    after_cr: bool,
}

impl Decoder {
    /// Decodes one byte.
    pub fn feed(&mut self, b: u8) -> Option<Event> {
        match self.state {
            State::Data => {
                if b == IAC {
                    self.state = State::Iac;
                    return None;
                }
                let after_cr = std::mem::take(&mut self.after_cr);
                match b {
                    b'\r' => {
                        self.after_cr = true;
                        Some(Event::Eol)
                    }
                    b'\n' | 0 if after_cr => None,
                    b'\n' => Some(Event::Eol),
                    0 => None,
                    0x7f | 0x08 => Some(Event::Erase),
                    0x15 => Some(Event::Kill),
                    0x03 => Some(Event::Interrupt),
                    0x04 => Some(Event::Eof),
                    b => Some(Event::Byte(b)),
                }
            }
            State::Iac => {
                self.state = State::Data;
                match b {
                    IAC => Some(Event::Byte(IAC)),
                    WILL | WONT | DO | DONT => {
                        self.state = State::Opt(b);
                        None
                    }
                    SB => {
                        self.state = State::Sub(0);
                        None
                    }
                    // Interrupt Process.
                    244 => Some(Event::Interrupt),
                    _ => None,
                }
            }
            State::Opt(cmd) => {
                self.state = State::Data;
                Some(Event::Option(cmd, b))
            }
            State::Sub(n) => {
                self.state = if b == IAC {
                    State::SubIac(n)
                } else {
                    State::Sub(n.saturating_add(1).min(MAX_SUBNEG))
                };
                None
            }
            State::SubIac(n) => {
                self.state = if b == SE { State::Data } else { State::Sub(n) };
                None
            }
        }
    }
}

/// A telnet session with the drone's root shell.
#[derive(Debug, Clone)]
pub struct Session {
    decoder: Decoder,
    line: Vec<u8>,
    too_long: bool,
    shell: Shell,
    closed: bool,
}

/// `\n` to `\r\n` (the terminal's ONLCR) and IAC doubled.
fn to_wire(out: &mut Vec<u8>, text: &[u8]) {
    for &b in text {
        match b {
            b'\n' => out.extend_from_slice(b"\r\n"),
            IAC => out.extend_from_slice(&[IAC, IAC]),
            b => out.push(b),
        }
    }
}

impl Session {
    /// A new session whose shell has process id `pid`; returns it and what the server sends
    /// first (negotiation, banner, prompt).
    pub fn start(pid: u32) -> (Session, Vec<u8>) {
        let mut out = NEGOTIATION.to_vec();
        to_wire(&mut out, BANNER.as_bytes());
        out.extend_from_slice(PROMPT.as_bytes());
        (
            Session {
                decoder: Decoder::default(),
                line: Vec::new(),
                too_long: false,
                shell: Shell::new(pid),
                closed: false,
            },
            out,
        )
    }

    /// The shell ran `exit` (or `^D`): the server closes the connection after sending what
    /// [`Session::feed`] returned.
    pub fn closed(&self) -> bool {
        self.closed
    }

    /// Bytes from the client; returns what goes back (echo, command output, prompts).
    pub fn feed(&mut self, vfs: &mut Vfs, input: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        for &b in input {
            if self.closed {
                break;
            }
            let Some(ev) = self.decoder.feed(b) else {
                continue;
            };
            match ev {
                Event::Byte(c) => {
                    if self.line.len() >= MAX_LINE {
                        self.too_long = true;
                    } else {
                        self.line.push(c);
                        to_wire(&mut out, &[c]);
                    }
                }
                Event::Erase => {
                    if self.line.pop().is_some() {
                        out.extend_from_slice(b"\x08 \x08");
                    }
                }
                Event::Kill => {
                    for _ in 0..self.line.len() {
                        out.extend_from_slice(b"\x08 \x08");
                    }
                    self.line.clear();
                }
                Event::Interrupt => {
                    self.line.clear();
                    self.too_long = false;
                    out.extend_from_slice(b"^C\r\n");
                    out.extend_from_slice(PROMPT.as_bytes());
                }
                Event::Eof => {
                    if self.line.is_empty() {
                        out.extend_from_slice(b"\r\n");
                        self.closed = true;
                    }
                }
                Event::Option(..) => {}
                Event::Eol => {
                    out.extend_from_slice(b"\r\n");
                    let line = std::mem::take(&mut self.line);
                    if std::mem::take(&mut self.too_long) {
                        to_wire(
                            &mut out,
                            format!("sh: line too long (at most {MAX_LINE} bytes)\n").as_bytes(),
                        );
                    } else {
                        let text = String::from_utf8_lossy(&line);
                        let o = self.shell.run_line(vfs, &text);
                        to_wire(&mut out, &o.output);
                        if o.exit {
                            self.closed = true;
                            break;
                        }
                    }
                    out.extend_from_slice(PROMPT.as_bytes());
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_session_echoes_runs_and_exits() {
        let mut v = Vfs::drone();
        let (mut s, hello) = Session::start(700);
        assert!(hello.starts_with(&NEGOTIATION));
        assert!(hello.ends_with(b"# "));
        let out = s.feed(&mut v, b"\xff\xfd\x03ech\x7fho hi\r\0");
        assert_eq!(out, b"ech\x08 \x08ho hi\r\nhi\r\n# ");
        let out = s.feed(&mut v, b"exit\r\n");
        assert_eq!(out, b"exit\r\n");
        assert!(s.closed());
    }
}
