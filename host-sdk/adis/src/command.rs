//! `adis command`: one reliable command to a drone's onboard controller (or to `adis fly`), over
//! the ADIS link, with [`navdata::reliable::CommandSender`]: retried with backoff until
//! acknowledged or a deadline; an emergency goes out as several copies at once and never
//! waits.
//!
//! Each invocation is a new process, so its link sequence numbers come from a small state file
//! (a block of [`SEQ_BLOCK`] per invocation, as the firmware reserves its own): the drone never
//! takes a new invocation's datagrams for replays. The command id is the first sequence number
//! of the block, so ids never repeat for a sender either, and the drone's deduplication window
//! applies a retried command once.

use anyhow::{bail, Context, Result};
use navdata::link::{self, AckResult, Action, LinkKey, Message};
use navdata::reliable::{Acked, CommandSender, Poll, RetryPolicy};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// Sequence numbers reserved per invocation.
pub const SEQ_BLOCK: u32 = 1000;

/// The words of a command (`takeoff`, `start NAME`, `setpoint X Y Z [YAW]`...): the one
/// grammar of the console, `adis command` and the dashboard ([`drone_fw::console::parse_action`]).
pub use drone_fw::console::parse_action;

/// How one command ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// The drone answered.
    Acked(Acked),
    /// No answer before the deadline (the command may or may not have been applied).
    TimedOut {
        /// Datagrams sent.
        attempts: u32,
    },
}

/// Sends `action` to `to` as sender `sender_id`, the first sequence number being `first_seq`
/// (also the command id), until acknowledged or the policy's deadline.
pub fn send(
    to: SocketAddr,
    key: &LinkKey,
    sender_id: u16,
    first_seq: u32,
    action: Action,
    policy: RetryPolicy,
) -> Result<Outcome> {
    let bind = if to.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" };
    let sock = UdpSocket::bind(bind).context("command socket")?;
    let mut link_tx = link::Sender::new(sender_id, first_seq);
    let mut link_rx = link::Receiver::<4>::new(key.clone());
    let mut tx = CommandSender::<1>::new(policy);
    let start = Instant::now();
    let now = || start.elapsed().as_micros() as u64;
    let id = first_seq;
    tx.submit(now(), link::Command { id, action })
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut out = vec![0u8; link::MAX_DATAGRAM];
    let mut buf = vec![0u8; 2048];
    loop {
        while let Some(p) = tx.poll(now()) {
            match p {
                Poll::Send(c) => {
                    let n = link_tx
                        .seal(key, &Message::Command(c), &mut out)
                        .map_err(|e| anyhow::anyhow!("sealing the command: {e}"))?;
                    // A send error (no route yet) counts as a lost datagram: the retry follows.
                    let _ = sock.send_to(out.get(..n).unwrap_or(&[]), to);
                }
                Poll::TimedOut { attempts, .. } => return Ok(Outcome::TimedOut { attempts }),
            }
        }
        let Some(wake) = tx.next_wakeup() else {
            bail!("command sender idle without an outcome");
        };
        let wait = wake.saturating_sub(now()).max(1_000);
        sock.set_read_timeout(Some(Duration::from_micros(wait)))?;
        if let Ok((n, _)) = sock.recv_from(&mut buf) {
            if let Ok((_, Message::CommandAck(a))) = link_rx.receive(buf.get(..n).unwrap_or(&[])) {
                if let Some(done) = tx.on_ack(now(), &a) {
                    return Ok(Outcome::Acked(done));
                }
            }
        }
    }
}

/// Whether `action` may go to a drone flying in `volume`: a set-point outside it (NaN and
/// infinity included) is refused with the reason the drone's flight core gives
/// (`OutsideFlightVolume`), so the host refuses early what the drone would refuse.
pub fn check_volume(
    action: &Action,
    volume: &adis_common::volume::FlightVolume,
) -> Result<(), navdata::link::RejectReason> {
    match action {
        Action::SetSetpoint {
            position_world_m, ..
        } if !volume.contains(*position_world_m) => {
            Err(navdata::link::RejectReason::OutsideFlightVolume)
        }
        _ => Ok(()),
    }
}

/// A flight volume in words: `x -2..4 m, y -1.5..1.5 m, z 0..2 m`.
pub fn volume_text(v: &adis_common::volume::FlightVolume) -> String {
    format!(
        "x {}..{} m, y {}..{} m, z {}..{} m",
        v.x_min_m, v.x_max_m, v.y_min_m, v.y_max_m, v.z_min_m, v.z_max_m
    )
}

/// The words for an ack result.
pub fn result_text(r: AckResult) -> String {
    CommandResult::from(r).to_string()
}

/// What became of a command sent from the host: the dashboard's command log, its HTTP answers,
/// `adis command` and the demo report it. Shown (and serialized) as `pending`, `ok`,
/// `refused: REASON` or `no ack`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum CommandResult {
    /// Sent, no answer yet.
    Pending,
    /// The drone applied it.
    Ok,
    /// The drone refused it.
    Refused(navdata::link::RejectReason),
    /// No drone of that id in the lab.
    UnknownDrone,
    /// Not sent: the sender's queue refused it.
    NotSubmitted(navdata::reliable::SubmitError),
    /// No answer before the deadline (it may or may not have been applied).
    NoAck,
}

impl From<AckResult> for CommandResult {
    fn from(r: AckResult) -> Self {
        match r {
            AckResult::Ok => CommandResult::Ok,
            AckResult::Rejected(why) => CommandResult::Refused(why),
        }
    }
}

impl std::fmt::Display for CommandResult {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CommandResult::Pending => f.write_str("pending"),
            CommandResult::Ok => f.write_str("ok"),
            CommandResult::Refused(why) => write!(f, "refused: {why:?}"),
            CommandResult::UnknownDrone => f.write_str("refused: unknown drone"),
            CommandResult::NotSubmitted(e) => write!(f, "refused: {e}"),
            CommandResult::NoAck => f.write_str("no ack"),
        }
    }
}

impl serde::Serialize for CommandResult {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}
