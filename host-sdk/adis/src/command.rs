//! `adis command`: one reliable command to a drone's onboard controller (or to `adis fly`), over
//! the ADIS link, with [`navdata::reliable::CommandSender`]: retried with backoff until
//! acknowledged or a deadline; an emergency goes out as several copies at once and never
//! waits.
//!
//! Each invocation is a new run of its link sender: it asks the drone for a session (one round
//! trip), and the drone takes nothing of an earlier invocation. The command id is 1: ids are
//! per session, and the drone's deduplication window (keyed by sender, session and id)
//! applies a retried command once. Its first copy waits for the session; an emergency's
//! copies go out the moment the `Welcome` is in.

use anyhow::{bail, Context, Result};
use navdata::link::session::Sent;
use navdata::link::{self, AckResult, Action, LinkKey, Message};
use navdata::reliable::{Acked, CommandSender, Poll, RetryPolicy};
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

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

/// Sends `action` to the drone `receiver` (its id, or [`link::ANY_RECEIVER`]: whichever
/// drone answers at `to`) as sender `sender_id`, until acknowledged or the policy's deadline.
pub fn send(
    to: SocketAddr,
    receiver: u16,
    key: &LinkKey,
    sender_id: u16,
    action: Action,
    policy: RetryPolicy,
) -> Result<Outcome> {
    let bind = if to.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" };
    let sock = UdpSocket::bind(bind).context("command socket")?;
    let mut link = crate::link_io::LinkSocket::new(sock, key, sender_id)
        .context("the link endpoint (reading /dev/urandom)")?;
    let mut tx = CommandSender::<1>::new(policy);
    let now0 = link.now_us();
    tx.submit(now0, link::Command { id: 1, action })
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // The session first: a Hello every 25 ms until the Welcome, within the deadline.
    let join_by = Duration::from_micros(policy.deadline_us.max(policy.emergency_deadline_us));
    let hello = Message::Command(link::Command {
        id: 0,
        action: Action::Land,
    });
    let start = std::time::Instant::now();
    while link.endpoint.session(to, receiver).is_none() {
        if start.elapsed() >= join_by {
            return Ok(Outcome::TimedOut { attempts: 0 });
        }
        // Only a Hello goes out while there is no session (the message is never sent).
        let mut out = vec![0u8; link::MAX_DATAGRAM];
        let now = link.now_us();
        if let Ok(sent @ (Sent::Hello(_) | Sent::Waiting)) =
            link.endpoint.send(to, receiver, &hello, now, &mut out)
        {
            if let Some(n) = sent.bytes() {
                let _ = link.socket.send_to(out.get(..n).unwrap_or(&[]), to);
            }
        }
        let _ = link.recv(Duration::from_millis(5))?;
    }
    loop {
        while let Some(p) = tx.poll(link.now_us()) {
            match p {
                Poll::Send(c) => {
                    // A send error (no route yet) counts as a lost datagram: the retry follows.
                    let _ = link.send(to, receiver, &Message::Command(c));
                }
                Poll::TimedOut { attempts, .. } => return Ok(Outcome::TimedOut { attempts }),
            }
        }
        let Some(wake) = tx.next_wakeup() else {
            bail!("command sender idle without an outcome");
        };
        let wait = wake.saturating_sub(link.now_us()).max(1_000);
        if let Some((_, Message::CommandAck(a), _)) = link.recv(Duration::from_micros(wait))? {
            if let Some(done) = tx.on_ack(link.now_us(), &a) {
                return Ok(Outcome::Acked(done));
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
