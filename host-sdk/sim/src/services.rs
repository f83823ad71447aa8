//! The sockets of a simulated drone's telnet (23) and FTP (21) services: [`crate::telnet`] and
//! [`crate::ftp`] decide, this moves bytes. One [`Vfs`] per drone, shared by both. Connections
//! are bounded ([`MAX_SESSIONS`] per service; one more is closed at once, FTP with a 421), and
//! so are idle sessions ([`IDLE`]) and the wait for a passive data connection ([`DATA_WAIT`]).

use crate::ftp::{self, Action};
use crate::telnet;
use crate::vfs::Vfs;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, Semaphore};

/// Sessions of each service at once, at most.
pub const MAX_SESSIONS: usize = 4;
/// A session with no input for this long is closed (wall-clock time).
pub const IDLE: Duration = Duration::from_secs(300);
/// How long a passive data listener waits for the client (wall-clock time).
pub const DATA_WAIT: Duration = Duration::from_secs(10);

/// The filesystem of one drone, shared by its services.
pub type SharedVfs = Arc<Mutex<Vfs>>;

/// A drone's telnet and FTP listeners, bound.
#[derive(Debug)]
pub struct Services {
    telnet: TcpListener,
    ftp: TcpListener,
    /// The telnet address actually bound.
    pub telnet_addr: SocketAddr,
    /// The FTP address actually bound.
    pub ftp_addr: SocketAddr,
}

/// Binds telnet and FTP on `ip` (port 0 picks a free one).
pub async fn bind(ip: IpAddr, telnet_port: u16, ftp_port: u16) -> crate::net::Result<Services> {
    let ctx = |what: &'static str, p: u16| {
        move |source| crate::net::NetError::Bind {
            what,
            addr: SocketAddr::new(ip, p),
            source,
        }
    };
    let telnet = TcpListener::bind(SocketAddr::new(ip, telnet_port))
        .await
        .map_err(ctx("telnet", telnet_port))?;
    let ftp = TcpListener::bind(SocketAddr::new(ip, ftp_port))
        .await
        .map_err(ctx("FTP", ftp_port))?;
    Ok(Services {
        telnet_addr: telnet.local_addr()?,
        ftp_addr: ftp.local_addr()?,
        telnet,
        ftp,
    })
}

fn lock(vfs: &SharedVfs) -> std::sync::MutexGuard<'_, Vfs> {
    vfs.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Serves both until `stop` turns true. `log` receives one line per connection.
pub async fn run(
    s: Services,
    vfs: SharedVfs,
    mut stop: watch::Receiver<bool>,
    log: Arc<dyn Fn(String) + Send + Sync>,
) {
    let telnet_slots = Arc::new(Semaphore::new(MAX_SESSIONS));
    let ftp_slots = Arc::new(Semaphore::new(MAX_SESSIONS));
    let tag = s.telnet_addr.ip().to_string();
    let mut next_pid = 1000u32;
    loop {
        tokio::select! {
            _ = stop.changed() => {
                if *stop.borrow() { return; }
            }
            r = s.telnet.accept() => {
                let Ok((mut c, from)) = r else { continue };
                let Ok(permit) = telnet_slots.clone().try_acquire_owned() else {
                    log(format!("[{tag}] telnet from {from} refused: {MAX_SESSIONS} sessions open"));
                    let _ = c.shutdown().await;
                    continue;
                };
                log(format!("[{tag}] telnet session from {from}"));
                next_pid = next_pid.wrapping_add(2).max(1000);
                let (vfs, stop) = (vfs.clone(), stop.clone());
                let pid = next_pid;
                tokio::spawn(async move {
                    let _ = telnet_session(c, pid, vfs, stop).await;
                    drop(permit);
                });
            }
            r = s.ftp.accept() => {
                let Ok((mut c, from)) = r else { continue };
                let Ok(permit) = ftp_slots.clone().try_acquire_owned() else {
                    log(format!("[{tag}] FTP from {from} refused: {MAX_SESSIONS} sessions open"));
                    let _ = c.write_all(b"421 Too many connections\r\n").await;
                    continue;
                };
                log(format!("[{tag}] FTP session from {from}"));
                let (vfs, stop) = (vfs.clone(), stop.clone());
                tokio::spawn(async move {
                    let _ = ftp_session(c, vfs, stop).await;
                    drop(permit);
                });
            }
        }
    }
}

async fn telnet_session(
    mut c: TcpStream,
    pid: u32,
    vfs: SharedVfs,
    mut stop: watch::Receiver<bool>,
) -> std::io::Result<()> {
    let (mut session, hello) = telnet::Session::start(pid);
    c.write_all(&hello).await?;
    let mut buf = [0u8; 4096];
    loop {
        let n = tokio::select! {
            _ = stop.changed() => return Ok(()),
            r = tokio::time::timeout(IDLE, c.read(&mut buf)) => match r {
                Ok(r) => r?,
                Err(_) => return Ok(()),
            },
        };
        if n == 0 {
            return Ok(());
        }
        // A line at a time, each line's output sent before the next runs: at most one line's
        // output (`shell::MAX_OUTPUT`) is held, however many lines came in one read.
        for piece in buf
            .get(..n)
            .unwrap_or(&[])
            .split_inclusive(|b| *b == b'\n' || *b == b'\r')
        {
            let out = session.feed(&mut lock(&vfs), piece);
            c.write_all(&out).await?;
            if session.closed() {
                c.shutdown().await?;
                return Ok(());
            }
        }
    }
}

async fn ftp_session(
    c: TcpStream,
    vfs: SharedVfs,
    mut stop: watch::Receiver<bool>,
) -> std::io::Result<()> {
    let local_ip = c.local_addr()?.ip();
    let (rd, mut wr) = c.into_split();
    let mut rd = BufReader::new(rd).take(u64::MAX);
    wr.write_all(ftp::Session::GREETING.as_bytes()).await?;
    let mut session = ftp::Session::new();
    let mut passive: Option<TcpListener> = None;
    let mut line = Vec::new();
    loop {
        line.clear();
        // Bounded: one byte past the limit is enough to know the line is too long.
        rd.set_limit(ftp::MAX_COMMAND as u64 + 3);
        let n = tokio::select! {
            _ = stop.changed() => return Ok(()),
            r = tokio::time::timeout(IDLE, rd.read_until(b'\n', &mut line)) => match r {
                Ok(r) => r?,
                Err(_) => return Ok(()),
            },
        };
        if n == 0 {
            return Ok(());
        }
        if !line.ends_with(b"\n") {
            // Too long: skip to the end of the line.
            wr.write_all(b"500 command too long\r\n").await?;
            rd.set_limit(u64::MAX);
            let mut skip = Vec::new();
            loop {
                skip.clear();
                rd.set_limit(4096);
                let k = rd.read_until(b'\n', &mut skip).await?;
                if k == 0 || skip.ends_with(b"\n") {
                    break;
                }
            }
            continue;
        }
        let action = session.handle(&mut lock(&vfs), &line);
        match action {
            Action::Reply(r) => wr.write_all(r.as_bytes()).await?,
            Action::Close(r) => {
                wr.write_all(r.as_bytes()).await?;
                return Ok(());
            }
            Action::OpenPassive { extended } => {
                let l = TcpListener::bind(SocketAddr::new(local_ip, 0)).await?;
                let port = l.local_addr()?.port();
                passive = Some(l);
                wr.write_all(ftp::Session::passive_reply(extended, local_ip, port).as_bytes())
                    .await?;
            }
            Action::Send { start, data, done } => {
                let Some(l) = passive.take() else {
                    wr.write_all(b"425 Use PASV or EPSV first\r\n").await?;
                    continue;
                };
                wr.write_all(start.as_bytes()).await?;
                match tokio::time::timeout(DATA_WAIT, l.accept()).await {
                    Ok(Ok((mut d, _))) => {
                        let ok = tokio::time::timeout(IDLE, d.write_all(&data)).await;
                        let _ = d.shutdown().await;
                        drop(d);
                        if matches!(ok, Ok(Ok(()))) {
                            wr.write_all(done.as_bytes()).await?;
                        } else {
                            wr.write_all(b"426 Connection closed; transfer aborted\r\n")
                                .await?;
                        }
                    }
                    _ => wr.write_all(b"425 Can't open data connection\r\n").await?,
                }
            }
            Action::Receive {
                start,
                path,
                append,
                limit,
            } => {
                let Some(l) = passive.take() else {
                    wr.write_all(b"425 Use PASV or EPSV first\r\n").await?;
                    continue;
                };
                wr.write_all(start.as_bytes()).await?;
                match tokio::time::timeout(DATA_WAIT, l.accept()).await {
                    Ok(Ok((d, _))) => {
                        let mut data = Vec::new();
                        let mut d = d.take(limit as u64 + 1);
                        let r = tokio::time::timeout(IDLE, d.read_to_end(&mut data)).await;
                        let reply = match r {
                            Ok(Ok(_)) => {
                                let truncated = data.len() > limit;
                                ftp::Session::stored(
                                    &mut lock(&vfs),
                                    &path,
                                    append,
                                    &data,
                                    truncated,
                                )
                            }
                            _ => "426 Connection closed; transfer aborted\r\n".to_string(),
                        };
                        wr.write_all(reply.as_bytes()).await?;
                    }
                    _ => wr.write_all(b"425 Can't open data connection\r\n").await?,
                }
            }
        }
    }
}
