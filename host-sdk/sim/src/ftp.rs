//! The simulated drone's FTP service, sans-IO: the command parser and the session (what a
//! command does to the drone's filesystem and what to answer), serving `/data/video` of the
//! drone's [`Vfs`] as its root, as the stock drone's BusyBox ftpd does (anonymous, writable).
//! [`crate::services`] holds the control and passive data sockets.
//!
//! Paths are resolved inside `/data/video` ([`Vfs::resolve`] never goes above the root), so a
//! client sees nothing else of the drone and nothing of the host.

use crate::vfs::{Node, Vfs};

/// A command line's length, at most (bytes, without CR LF).
pub const MAX_COMMAND: usize = 512;
/// One upload's size, at most (bytes; also bounded by the filesystem's free space).
pub const MAX_UPLOAD: usize = 8 << 20;
/// What the drone's FTP serves.
pub const ROOT: &str = "/data/video";

/// Why a command line does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum FtpParseError {
    /// Longer than [`MAX_COMMAND`].
    #[error("command too long (at most {MAX_COMMAND} bytes)")]
    TooLong,
    /// Not UTF-8, or a control character in it.
    #[error("command is not text")]
    NotText,
    /// No verb, or one that is not 3-4 letters.
    #[error("no command")]
    NoVerb,
    /// A command that needs an argument came without one.
    #[error("{0} needs an argument")]
    MissingArgument(&'static str),
}

/// A parsed FTP command (RFC 959 and the extensions ftplib and BusyBox use).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FtpCommand {
    /// USER name.
    User(String),
    /// PASS password.
    Pass(String),
    /// SYST.
    Syst,
    /// TYPE A/I.
    Type(String),
    /// PWD / XPWD.
    Pwd,
    /// CWD dir.
    Cwd(String),
    /// CDUP.
    Cdup,
    /// PASV.
    Pasv,
    /// EPSV.
    Epsv,
    /// LIST [path] (options such as `-la` ignored).
    List(Option<String>),
    /// NLST [path].
    Nlst(Option<String>),
    /// RETR file.
    Retr(String),
    /// STOR file.
    Stor(String),
    /// APPE file.
    Appe(String),
    /// SIZE file.
    Size(String),
    /// DELE file.
    Dele(String),
    /// MKD dir.
    Mkd(String),
    /// RMD dir.
    Rmd(String),
    /// RNFR from.
    Rnfr(String),
    /// RNTO to.
    Rnto(String),
    /// NOOP.
    Noop,
    /// QUIT.
    Quit,
    /// FEAT.
    Feat,
    /// PORT / EPRT (active mode, not offered).
    Active,
    /// Any other verb (upper-cased).
    Other(String),
}

/// Parses one command line (CR LF or LF already removed, or still there).
pub fn parse_command(line: &[u8]) -> Result<FtpCommand, FtpParseError> {
    let line = line.strip_suffix(b"\n").unwrap_or(line);
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    if line.len() > MAX_COMMAND {
        return Err(FtpParseError::TooLong);
    }
    let text = std::str::from_utf8(line).map_err(|_| FtpParseError::NotText)?;
    if text.chars().any(char::is_control) {
        return Err(FtpParseError::NotText);
    }
    let (verb, arg) = match text.split_once(' ') {
        Some((v, a)) => (v, a),
        None => (text, ""),
    };
    if !(3..=4).contains(&verb.len()) || !verb.chars().all(|c| c.is_ascii_alphabetic()) {
        return Err(FtpParseError::NoVerb);
    }
    let verb = verb.to_ascii_uppercase();
    let need = |name: &'static str| {
        if arg.is_empty() {
            Err(FtpParseError::MissingArgument(name))
        } else {
            Ok(arg.to_string())
        }
    };
    // LIST/NLST: ls-style options are not paths.
    let path_opt = || {
        let p: Vec<&str> = arg
            .split(' ')
            .filter(|w| !w.is_empty() && !w.starts_with('-'))
            .collect();
        (!p.is_empty()).then(|| p.join(" "))
    };
    Ok(match verb.as_str() {
        "USER" => FtpCommand::User(arg.to_string()),
        "PASS" => FtpCommand::Pass(arg.to_string()),
        "SYST" => FtpCommand::Syst,
        "TYPE" => FtpCommand::Type(need("TYPE")?),
        "PWD" | "XPWD" => FtpCommand::Pwd,
        "CWD" | "XCWD" => FtpCommand::Cwd(need("CWD")?),
        "CDUP" | "XCUP" => FtpCommand::Cdup,
        "PASV" => FtpCommand::Pasv,
        "EPSV" => FtpCommand::Epsv,
        "LIST" => FtpCommand::List(path_opt()),
        "NLST" => FtpCommand::Nlst(path_opt()),
        "RETR" => FtpCommand::Retr(need("RETR")?),
        "STOR" => FtpCommand::Stor(need("STOR")?),
        "APPE" => FtpCommand::Appe(need("APPE")?),
        "SIZE" => FtpCommand::Size(need("SIZE")?),
        "DELE" => FtpCommand::Dele(need("DELE")?),
        "MKD" | "XMKD" => FtpCommand::Mkd(need("MKD")?),
        "RMD" | "XRMD" => FtpCommand::Rmd(need("RMD")?),
        "RNFR" => FtpCommand::Rnfr(need("RNFR")?),
        "RNTO" => FtpCommand::Rnto(need("RNTO")?),
        "NOOP" => FtpCommand::Noop,
        "QUIT" => FtpCommand::Quit,
        "FEAT" => FtpCommand::Feat,
        "PORT" | "EPRT" => FtpCommand::Active,
        _ => FtpCommand::Other(verb),
    })
}

/// What the IO shell does for a command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    /// Send this reply (CR LF included).
    Reply(String),
    /// Send this reply, then close the connection.
    Close(String),
    /// Open a passive data listener on the control connection's local address and answer
    /// with [`Session::passive_reply`].
    OpenPassive {
        /// EPSV (`229 (|||port|)`) rather than PASV.
        extended: bool,
    },
    /// On the passive data connection: send `start`, the bytes, close it, send `done`.
    Send {
        /// The 150 reply.
        start: String,
        /// The data.
        data: Vec<u8>,
        /// The 226 reply.
        done: String,
    },
    /// Send `start`, read the data connection to its end (at most `limit` bytes), then call
    /// [`Session::stored`].
    Receive {
        /// The 150 reply.
        start: String,
        /// Where it goes in the drone's filesystem.
        path: String,
        /// Append rather than replace.
        append: bool,
        /// Bytes accepted at most.
        limit: usize,
    },
}

/// One FTP control connection's state.
#[derive(Debug, Clone, Default)]
pub struct Session {
    /// Working directory relative to [`ROOT`] ("/" is /data/video).
    cwd: String,
    rename_from: Option<String>,
}

fn reply(code: u16, text: &str) -> Action {
    Action::Reply(format!("{code} {text}\r\n"))
}

impl Session {
    /// The server's greeting (BusyBox ftpd's).
    pub const GREETING: &'static str = "220 Operation successful\r\n";

    /// A new session in the root.
    pub fn new() -> Session {
        Session {
            cwd: "/".into(),
            rename_from: None,
        }
    }

    /// The path in the drone's filesystem of a client's path.
    pub fn real_path(&self, p: &str) -> Option<String> {
        let inner = Vfs::resolve(&self.cwd, p).ok()?;
        Some(if inner == "/" {
            ROOT.to_string()
        } else {
            format!("{ROOT}{inner}")
        })
    }

    /// The 227/229 reply for a passive listener at `ip:port`.
    pub fn passive_reply(extended: bool, ip: std::net::IpAddr, port: u16) -> String {
        match (extended, ip) {
            (false, std::net::IpAddr::V4(v4)) => {
                let o = v4.octets();
                format!(
                    "227 Entering Passive Mode ({},{},{},{},{},{})\r\n",
                    o[0],
                    o[1],
                    o[2],
                    o[3],
                    port >> 8,
                    port & 0xff
                )
            }
            _ => format!("229 Entering Extended Passive Mode (|||{port}|)\r\n"),
        }
    }

    /// What a data upload of `data` to `path` (an [`Action::Receive`]) leads to.
    pub fn stored(vfs: &mut Vfs, path: &str, append: bool, data: &[u8], truncated: bool) -> String {
        if truncated {
            return "552 Exceeded storage allocation\r\n".into();
        }
        match vfs.write(path, data, append) {
            Ok(()) => "226 Operation successful\r\n".into(),
            Err(e) => format!("451 {e}\r\n"),
        }
    }

    /// Handles one command line.
    pub fn handle(&mut self, vfs: &mut Vfs, line: &[u8]) -> Action {
        let cmd = match parse_command(line) {
            Ok(c) => c,
            Err(e) => return reply(500, &e.to_string()),
        };
        if !matches!(cmd, FtpCommand::Rnto(_)) {
            // RNTO must follow RNFR directly.
            if !matches!(cmd, FtpCommand::Rnfr(_)) {
                self.rename_from = None;
            }
        }
        let bad_path = || reply(550, "Invalid path");
        match cmd {
            FtpCommand::User(_) => reply(331, "Specify password"),
            FtpCommand::Pass(_) => reply(230, "Operation successful"),
            FtpCommand::Syst => reply(215, "UNIX Type: L8"),
            FtpCommand::Type(t) => match t.to_ascii_uppercase().as_str() {
                "I" | "A" | "L 8" | "A N" => reply(200, "Operation successful"),
                _ => reply(504, "Unsupported type"),
            },
            FtpCommand::Pwd => Action::Reply(format!("257 \"{}\"\r\n", self.cwd)),
            FtpCommand::Cwd(d) => self.cwd_to(vfs, &d),
            FtpCommand::Cdup => self.cwd_to(vfs, ".."),
            FtpCommand::Pasv => Action::OpenPassive { extended: false },
            FtpCommand::Epsv => Action::OpenPassive { extended: true },
            FtpCommand::Active => reply(502, "Active mode is not offered: use PASV or EPSV"),
            FtpCommand::List(p) | FtpCommand::Nlst(p) => {
                let names_only =
                    matches!(line.get(..4), Some(v) if v.eq_ignore_ascii_case(b"NLST"));
                let Some(path) = self.real_path(p.as_deref().unwrap_or(".")) else {
                    return bad_path();
                };
                let entries: Vec<(String, Node)> = match vfs.get(&path) {
                    Some(Node::Dir { .. }) => vfs
                        .list(&path)
                        .map(|v| v.into_iter().map(|(n, x)| (n, x.clone())).collect())
                        .unwrap_or_default(),
                    Some(n) => vec![(Vfs::base_name(&path).to_string(), n.clone())],
                    None => return reply(550, "No such file or directory"),
                };
                let mut data = String::new();
                for (name, n) in entries {
                    if names_only {
                        data.push_str(&format!("{name}\r\n"));
                    } else {
                        let (t, mode, size) = match &n {
                            Node::Dir { mode } => ('d', *mode, 0),
                            Node::File { data, mode } => ('-', *mode, data.len()),
                        };
                        let mut m = String::from(t);
                        for shift in [6u32, 3, 0] {
                            let b = (mode >> shift) & 7;
                            m.push(if b & 4 != 0 { 'r' } else { '-' });
                            m.push(if b & 2 != 0 { 'w' } else { '-' });
                            m.push(if b & 1 != 0 { 'x' } else { '-' });
                        }
                        data.push_str(&format!(
                            "{m}    1 root     root     {size:>9} Jan  1 00:00 {name}\r\n"
                        ));
                    }
                }
                Action::Send {
                    start: "150 Here comes the directory listing\r\n".into(),
                    data: data.into_bytes(),
                    done: "226 Operation successful\r\n".into(),
                }
            }
            FtpCommand::Retr(f) => {
                let Some(path) = self.real_path(&f) else {
                    return bad_path();
                };
                match vfs.read(&path) {
                    Ok(d) => Action::Send {
                        start: format!(
                            "150 Opening BINARY connection for {f} ({} bytes)\r\n",
                            d.len()
                        ),
                        data: d.to_vec(),
                        done: "226 Operation successful\r\n".into(),
                    },
                    Err(e) => reply(550, &e.to_string()),
                }
            }
            FtpCommand::Stor(f) | FtpCommand::Appe(f) => {
                let append = matches!(line.get(..4), Some(v) if v.eq_ignore_ascii_case(b"APPE"));
                let Some(path) = self.real_path(&f) else {
                    return bad_path();
                };
                if path == ROOT || vfs.is_dir(&path) {
                    return reply(550, "Is a directory");
                }
                Action::Receive {
                    start: "150 Ok to send data\r\n".into(),
                    path,
                    append,
                    limit: MAX_UPLOAD.min(vfs.free_bytes()),
                }
            }
            FtpCommand::Size(f) => {
                match self.real_path(&f).map(|p| vfs.read(&p).map(<[u8]>::len)) {
                    Some(Ok(n)) => reply(213, &n.to_string()),
                    Some(Err(e)) => reply(550, &e.to_string()),
                    None => bad_path(),
                }
            }
            FtpCommand::Dele(f) => match self.real_path(&f) {
                Some(p) if !vfs.is_dir(&p) => match vfs.remove(&p, false) {
                    Ok(()) => reply(250, "Operation successful"),
                    Err(e) => reply(550, &e.to_string()),
                },
                Some(_) => reply(550, "Is a directory"),
                None => bad_path(),
            },
            FtpCommand::Mkd(d) => match self.real_path(&d) {
                Some(p) => match vfs.mkdir(&p) {
                    Ok(()) => reply(257, "Operation successful"),
                    Err(e) => reply(550, &e.to_string()),
                },
                None => bad_path(),
            },
            FtpCommand::Rmd(d) => match self.real_path(&d) {
                Some(p) if p != ROOT && vfs.is_dir(&p) => match vfs.remove(&p, false) {
                    Ok(()) => reply(250, "Operation successful"),
                    Err(e) => reply(550, &e.to_string()),
                },
                _ => reply(550, "Not a directory"),
            },
            FtpCommand::Rnfr(f) => match self.real_path(&f) {
                Some(p) if p != ROOT && vfs.get(&p).is_some() => {
                    self.rename_from = Some(p);
                    reply(350, "Ready for RNTO")
                }
                _ => reply(550, "No such file or directory"),
            },
            FtpCommand::Rnto(t) => {
                let Some(from) = self.rename_from.take() else {
                    return reply(503, "RNFR first");
                };
                match self.real_path(&t) {
                    Some(to) if to != ROOT => match vfs.rename(&from, &to) {
                        Ok(()) => reply(250, "Operation successful"),
                        Err(e) => reply(550, &e.to_string()),
                    },
                    _ => bad_path(),
                }
            }
            FtpCommand::Noop => reply(200, "Operation successful"),
            FtpCommand::Feat => {
                Action::Reply("211-Features:\r\n EPSV\r\n PASV\r\n SIZE\r\n211 End\r\n".into())
            }
            FtpCommand::Quit => Action::Close("221 Goodbye\r\n".into()),
            FtpCommand::Other(_) => reply(502, "Unknown command"),
        }
    }

    fn cwd_to(&mut self, vfs: &Vfs, d: &str) -> Action {
        let Ok(inner) = Vfs::resolve(&self.cwd, d) else {
            return reply(550, "Invalid path");
        };
        match self.real_path(d) {
            Some(p) if vfs.is_dir(&p) => {
                self.cwd = inner;
                reply(250, "Operation successful")
            }
            _ => reply(550, "No such directory"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_root_is_data_video_and_cannot_be_left() {
        let mut v = Vfs::drone();
        let mut s = Session::new();
        assert_eq!(
            s.real_path("../../etc/init.d/rcS").unwrap(),
            "/data/video/etc/init.d/rcS"
        );
        assert!(
            matches!(s.handle(&mut v, b"RETR ../../etc/init.d/rcS\r\n"), Action::Reply(r) if r.starts_with("550"))
        );
        assert!(
            matches!(s.handle(&mut v, b"CWD ..\r\n"), Action::Reply(r) if r.starts_with("250"))
        );
        assert!(matches!(s.handle(&mut v, b"PWD\r\n"), Action::Reply(r) if r == "257 \"/\"\r\n"));
        assert!(
            matches!(s.handle(&mut v, b"STOR a.bin\r\n"), Action::Receive { path, .. } if path == "/data/video/a.bin")
        );
        assert_eq!(
            parse_command(b"stor\r\n"),
            Err(FtpParseError::MissingArgument("STOR"))
        );
    }
}
