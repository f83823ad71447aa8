//! `adis console`: the onboard console (of `adis-fw`, or of `adis fly`) with its login done
//! here from the lab key, then stdin and stdout relayed; or, with `--answer`, the answer to a
//! challenge for someone on plain telnet. The login: [`drone_fw::console`] and
//! docs/security.md (`## Console`).

use adis::navdata_tool::capture;
use anyhow::{bail, Context, Result};
use drone_fw::console::{self, ConsoleKey};
use std::io::{BufRead, Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// The console's port unless given.
pub const CONSOLE_PORT: u16 = 2323;

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  adis console 192.168.1.1 --key lab.key\n  adis console --answer 3f0c...e1 --drone 1 --key lab.key   (then, in telnet: auth ANSWER)"
)]
pub struct ConsoleArgs {
    /// The console: HOST or HOST:PORT (default port 2323).
    #[arg(required_unless_present = "answer", conflicts_with = "answer")]
    addr: Option<String>,
    /// The lab key file (64 hex digits).
    #[arg(long)]
    key: PathBuf,
    /// Print the answer to this challenge nonce (32 hex digits, from the console's greeting)
    /// and exit: for a login with plain telnet (`auth ANSWER`).
    #[arg(long, value_name = "NONCE")]
    answer: Option<String>,
    /// With --answer: the drone id of the challenge (its greeting says `drone ID`).
    #[arg(long, default_value_t = 1, requires = "answer")]
    drone: u16,
    /// Give up if the console has not answered within this many seconds.
    #[arg(long, default_value_t = 5.0)]
    timeout: f64,
}

pub fn console_cmd(a: ConsoleArgs) -> Result<ExitCode> {
    let lab = navdata::link::LinkKey::from_file(&a.key)?;
    let key = ConsoleKey::new(&lab);
    if let Some(nonce) = &a.answer {
        let n: [u8; console::NONCE_LEN] = console::from_hex(nonce.trim()).with_context(|| {
            format!(
                "--answer: {nonce:?} is not a nonce ({} hex digits)",
                2 * console::NONCE_LEN
            )
        })?;
        println!("{}", console::to_hex(&key.answer(a.drone, &n)));
        return Ok(ExitCode::SUCCESS);
    }
    anyhow::ensure!(
        a.timeout.is_finite() && a.timeout > 0.0 && a.timeout <= 3600.0,
        "--timeout must be a number of seconds in (0, 3600], got {}",
        a.timeout
    );
    let timeout = Duration::from_secs_f64(a.timeout);
    let given = a.addr.unwrap_or_default();
    let to = capture::resolve(&given, CONSOLE_PORT)?;
    let conn = TcpStream::connect_timeout(&to, timeout)
        .with_context(|| format!("cannot reach the console at {to}"))?;
    let _ = conn.set_nodelay(true);
    let mut rd = Telnet::new(
        conn.try_clone()
            .context("a second handle on the connection")?,
    );
    let mut wr = conn;

    // The greeting, its challenge, the answer.
    let greeting = rd.until(timeout, |t| t.ends_with(console::LOGIN_PROMPT))?;
    let Some((drone, nonce)) = console::parse_challenge(&greeting) else {
        bail!("{to} sent no login challenge:\n{}", greeting.trim_end());
    };
    let banner = greeting.lines().next().unwrap_or("").trim_end();
    wr.write_all(format!("auth {}\r\n", console::to_hex(&key.answer(drone, &nonce))).as_bytes())
        .context("cannot send the login")?;
    let answer = rd.until(timeout, |t| {
        t.ends_with(console::PROMPT) || t.ends_with(console::LOGIN_PROMPT)
    })?;
    if !answer.contains("logged in") {
        bail!(
            "{to} refused the login (is {} its lab key?): {}",
            a.key.display(),
            answer
                .trim_end_matches(console::LOGIN_PROMPT)
                .trim()
                .replace("\r\n", " ")
        );
    }
    let mut out = std::io::stdout();
    write!(out, "{banner}\n{}", answer.replace("\r\n", "\n"))?;
    out.flush()?;

    // The relay: the console's output to stdout, in a thread; stdin's lines to the console.
    // At the end of stdin, `quit`; the output goes on until the console closes, which ends
    // this process (also while it waits for a line of stdin: `quit`, an idle timeout).
    let printer = std::thread::spawn(move || {
        let mut out = std::io::stdout();
        while let Some(chunk) = rd.next_chunk() {
            if out
                .write_all(chunk.replace("\r\n", "\n").as_bytes())
                .is_err()
            {
                break;
            }
            let _ = out.flush();
        }
        let _ = out.flush();
        std::process::exit(0);
    });
    for line in std::io::stdin().lock().lines() {
        let line = line.context("cannot read stdin")?;
        if wr
            .write_all(format!("{}\r\n", line.trim_end()).as_bytes())
            .is_err()
        {
            break;
        }
    }
    let _ = wr.write_all(b"quit\r\n");
    let _ = printer.join();
    Ok(ExitCode::SUCCESS)
}

/// The console's output without its telnet negotiation (it only offers to suppress go-ahead
/// and answers options it is offered; this client offers none).
struct Telnet {
    conn: TcpStream,
    iac: u8,
    text: String,
}

impl Telnet {
    fn new(conn: TcpStream) -> Self {
        Telnet {
            conn,
            iac: 0,
            text: String::new(),
        }
    }

    /// The next bytes received as text, `None` once the console has closed.
    fn next_chunk(&mut self) -> Option<String> {
        let mut buf = [0u8; 4096];
        loop {
            let n = match self.conn.read(&mut buf) {
                Ok(0) => return None,
                Ok(n) => n,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    return Some(String::new())
                }
                Err(_) => return None,
            };
            let mut data = Vec::with_capacity(n);
            for &b in buf.get(..n).unwrap_or(&[]) {
                // IAC VERB OPTION: 2 bytes to skip after the IAC (IAC IAC is a data 255).
                match (self.iac, b) {
                    (0, 255) => self.iac = 1,
                    (0, b) => data.push(b),
                    (1, 255) => {
                        data.push(255);
                        self.iac = 0
                    }
                    (1, 251..=254) => self.iac = 2,
                    (_, _) => self.iac = 0,
                }
            }
            if !data.is_empty() {
                return Some(String::from_utf8_lossy(&data).into_owned());
            }
        }
    }

    /// Reads until the text since the last call satisfies `done`; returns it.
    fn until(&mut self, timeout: Duration, done: impl Fn(&str) -> bool) -> Result<String> {
        let t0 = Instant::now();
        let _ = self.conn.set_read_timeout(Some(Duration::from_millis(100)));
        while !done(&self.text) {
            if t0.elapsed() > timeout {
                bail!(
                    "the console did not answer within {} s (it said {:?})",
                    timeout.as_secs_f64(),
                    self.text
                );
            }
            match self.next_chunk() {
                Some(t) => self.text.push_str(&t),
                None => bail!("the console closed the connection: {}", self.text.trim()),
            }
        }
        let _ = self.conn.set_read_timeout(None);
        Ok(std::mem::take(&mut self.text))
    }
}
