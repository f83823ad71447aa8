//! Reliable commands over the datagram link, sans-IO.
//!
//! The paper (section 6) sends positions over UDP, where speed matters and a lost fix is
//! replaced 33 ms later, and everything else over TCP, for reliability. ADIS keeps one
//! authenticated datagram link for both (docs/protocol/link.md) and makes commands reliable on
//! top of it, at the two ends:
//!
//! - the sender ([`CommandSender`]) sends each [`Command`] again, with the same `id` in a new
//!   datagram, until its [`CommandAck`] arrives or a deadline passes: first retry after
//!   [`RetryPolicy::first_retry_us`], the interval doubling up to [`RetryPolicy::max_retry_us`].
//!   A lost datagram therefore never silently loses a command: it is delivered, or the caller
//!   is told it timed out ([`Poll::TimedOut`]).
//! - the receiver ([`Deduplicator`]) remembers the ids (per sender) of the last `N` commands it
//!   applied and their results: a retried command, whose first copy arrived but whose ack was
//!   lost, is answered with the same result and **not applied twice**.
//! - an [`Action::Emergency`] never waits: [`RetryPolicy::emergency_copies`] copies go out in
//!   the first poll, back to back, then one more every [`RetryPolicy::emergency_repeat_us`]
//!   until acknowledged or [`RetryPolicy::emergency_deadline_us`]. All copies carry the same
//!   id, so the receiver applies one (a second emergency *toggles* the drone's emergency state
//!   off again, so applying a copy twice would be wrong).
//!
//! Why not TCP for commands, as the paper does: the drone keeps a single UDP socket per purpose
//! with no connection state to lose when the Wi-Fi drops for a second, a TCP connection's
//! retransmission timer starts at 1 s (RFC 6298), far too slow for an emergency, and head-of-line
//! blocking would hold an emergency behind a lost set-point. Retrying at the application level
//! keeps each command's fate independent and its timing in our hands.
//!
//! Nothing here reads a clock: times are microseconds on the caller's monotonic clock.
//!
//! ```
//! use navdata::link::{AckResult, Action, Command, CommandAck};
//! use navdata::reliable::{CommandSender, Poll, RetryPolicy};
//!
//! let mut tx = CommandSender::<4>::new(RetryPolicy::default());
//! tx.submit(0, Command { id: 7, action: Action::Takeoff }).unwrap();
//! assert!(matches!(tx.poll(0), Some(Poll::Send(c)) if c.id == 7)); // first transmission
//! assert!(tx.poll(0).is_none());
//! assert!(tx.poll(49_999).is_none());
//! assert!(matches!(tx.poll(50_000), Some(Poll::Send(_)))); // no ack: first retry
//! let done = tx.on_ack(60_000, &CommandAck { id: 7, result: AckResult::Ok }).unwrap();
//! assert_eq!(done.attempts, 2);
//! assert!(tx.is_idle());
//! ```

use crate::link::{AckResult, Action, Command, CommandAck};

/// Timing of retries and of the redundant emergency.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetryPolicy {
    /// Wait before the first retry, us.
    pub first_retry_us: u64,
    /// Longest wait between two retries, us (the wait doubles up to this).
    pub max_retry_us: u64,
    /// Give up this long after submission, us.
    pub deadline_us: u64,
    /// Copies of an emergency sent at once, without waiting for anything (at least 1).
    pub emergency_copies: u8,
    /// Then one more copy every this many us until acknowledged.
    pub emergency_repeat_us: u64,
    /// Stop sending emergency copies this long after submission, us.
    pub emergency_deadline_us: u64,
}

impl Default for RetryPolicy {
    /// 50 ms, doubling to 400 ms, for 5 s; emergency: 3 copies, then every 20 ms for 1 s.
    ///
    /// With 30 % loss each way a round trip succeeds with probability 0.49; the 16 attempts of
    /// 5 s all fail with probability 0.51^16 = 2e-5.
    fn default() -> Self {
        RetryPolicy {
            first_retry_us: 50_000,
            max_retry_us: 400_000,
            deadline_us: 5_000_000,
            emergency_copies: 3,
            emergency_repeat_us: 20_000,
            emergency_deadline_us: 1_000_000,
        }
    }
}

/// Why [`CommandSender::submit`] refused a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SubmitError {
    /// `capacity` commands are already awaiting their acks.
    #[error("{capacity} commands are already awaiting their acknowledgement")]
    Full {
        /// The sender's capacity.
        capacity: usize,
    },
    /// A command with this id is still pending (ids must be unique per sender).
    #[error("command id {id} is already pending")]
    DuplicateId {
        /// The id.
        id: u32,
    },
}

/// What [`CommandSender::poll`] asks of the caller.
#[derive(Debug, Clone, PartialEq)]
pub enum Poll {
    /// Seal this command in a new datagram (a new sequence number) and send it.
    Send(Command),
    /// No ack came before the deadline: the command may or may not have been applied.
    TimedOut {
        /// The command's id.
        id: u32,
        /// Datagrams sent for it.
        attempts: u32,
    },
}

/// An acknowledged command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Acked {
    /// The command's id.
    pub id: u32,
    /// What the receiver answered.
    pub result: AckResult,
    /// Datagrams sent for it until the ack.
    pub attempts: u32,
    /// From submission to the ack, us.
    pub after_us: u64,
}

#[derive(Debug, Clone, PartialEq)]
struct Pending {
    command: Command,
    submitted_us: u64,
    next_us: u64,
    interval_us: u64,
    attempts: u32,
    /// Emergency copies still to send back to back.
    burst: u8,
}

impl Pending {
    fn emergency(&self) -> bool {
        matches!(self.command.action, Action::Emergency)
    }
}

/// The sending end of reliable commands: at most `N` commands awaiting acks.
#[derive(Debug, Clone)]
pub struct CommandSender<const N: usize> {
    policy: RetryPolicy,
    pending: heapless::Vec<Pending, N>,
}

impl<const N: usize> CommandSender<N> {
    /// An idle sender.
    pub const fn new(policy: RetryPolicy) -> Self {
        CommandSender {
            policy,
            pending: heapless::Vec::new(),
        }
    }

    /// The policy.
    pub fn policy(&self) -> &RetryPolicy {
        &self.policy
    }

    /// Queues `command` for sending at `now`; [`CommandSender::poll`] hands it out.
    pub fn submit(&mut self, now: u64, command: Command) -> Result<(), SubmitError> {
        if self.pending.iter().any(|p| p.command.id == command.id) {
            return Err(SubmitError::DuplicateId { id: command.id });
        }
        let burst = if matches!(command.action, Action::Emergency) {
            self.policy.emergency_copies.max(1)
        } else {
            1
        };
        self.pending
            .push(Pending {
                command,
                submitted_us: now,
                next_us: now,
                interval_us: self.policy.first_retry_us.max(1),
                attempts: 0,
                burst,
            })
            .map_err(|_| SubmitError::Full { capacity: N })
    }

    /// The next thing to do at `now`, if any: call it until it returns `None`, then again at
    /// [`CommandSender::next_wakeup`].
    pub fn poll(&mut self, now: u64) -> Option<Poll> {
        // Emergencies first: a pending set-point retry must not delay one.
        let due = |p: &Pending| p.next_us <= now || self.expired(p, now);
        let i = self
            .pending
            .iter()
            .position(|p| p.emergency() && due(p))
            .or_else(|| self.pending.iter().position(due))?;
        let p = self.pending.get(i)?;
        if self.expired(p, now) {
            let p = self.pending.swap_remove(i);
            return Some(Poll::TimedOut {
                id: p.command.id,
                attempts: p.attempts,
            });
        }
        let policy = self.policy;
        let p = self.pending.get_mut(i)?;
        p.attempts = p.attempts.saturating_add(1);
        if p.emergency() {
            if p.burst > 1 {
                p.burst -= 1; // the next copy is due at once
            } else {
                p.burst = 0;
                p.next_us = now.saturating_add(policy.emergency_repeat_us.max(1));
            }
        } else {
            p.next_us = now.saturating_add(p.interval_us);
            p.interval_us = p
                .interval_us
                .saturating_mul(2)
                .min(policy.max_retry_us.max(1));
        }
        Some(Poll::Send(p.command.clone()))
    }

    fn expired(&self, p: &Pending, now: u64) -> bool {
        let limit = if p.emergency() {
            self.policy.emergency_deadline_us
        } else {
            self.policy.deadline_us
        };
        // An emergency's first burst always goes out, whatever the deadline.
        now.saturating_sub(p.submitted_us) >= limit && !(p.emergency() && p.burst > 0)
    }

    /// An ack arrived: returns the command it completes, or `None` for an ack of no pending
    /// command (a duplicate, or late after a timeout).
    pub fn on_ack(&mut self, now: u64, ack: &CommandAck) -> Option<Acked> {
        let i = self.pending.iter().position(|p| p.command.id == ack.id)?;
        let p = self.pending.swap_remove(i);
        Some(Acked {
            id: ack.id,
            result: ack.result,
            attempts: p.attempts,
            after_us: now.saturating_sub(p.submitted_us),
        })
    }

    /// When [`CommandSender::poll`] next has something to do (`None`: idle).
    pub fn next_wakeup(&self) -> Option<u64> {
        self.pending
            .iter()
            .map(|p| {
                let limit = if p.emergency() {
                    self.policy.emergency_deadline_us
                } else {
                    self.policy.deadline_us
                };
                p.next_us.min(p.submitted_us.saturating_add(limit))
            })
            .min()
    }

    /// Nothing awaits an ack.
    pub fn is_idle(&self) -> bool {
        self.pending.is_empty()
    }

    /// Commands awaiting an ack.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }
}

/// The receiving end: the last `N` (sender, session, command id) triples applied and their
/// results, so that a command retried because its ack was lost is acknowledged again but
/// applied once. The session is the link session's grant (`link::Header::grant`): a restarted
/// sender, whose ids start again, has a new session, so its first commands are not taken for
/// retries of the previous run's.
///
/// The window is a ring: an id is forgotten after `N` newer commands (from any sender). With
/// the default policy a sender retries for 5 s, so `N` must exceed the commands all senders
/// can issue in 5 s; the firmware keeps 64.
#[derive(Debug, Clone)]
pub struct Deduplicator<const N: usize> {
    seen: heapless::Deque<(u16, u64, u32, AckResult), N>,
    duplicates: u64,
}

impl<const N: usize> Default for Deduplicator<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> Deduplicator<N> {
    /// Nothing seen yet.
    pub const fn new() -> Self {
        Deduplicator {
            seen: heapless::Deque::new(),
            duplicates: 0,
        }
    }

    /// Applies the command `id` of `sender`'s `session` with `apply`, unless it was applied
    /// before; either way returns the result to acknowledge.
    pub fn apply(
        &mut self,
        sender: u16,
        session: u64,
        id: u32,
        apply: impl FnOnce() -> AckResult,
    ) -> AckResult {
        if let Some(r) = self.lookup(sender, session, id) {
            self.duplicates = self.duplicates.saturating_add(1);
            return r;
        }
        let r = apply();
        if self.seen.is_full() {
            let _ = self.seen.pop_front();
        }
        let _ = self.seen.push_back((sender, session, id, r));
        r
    }

    /// The result of command `id` of `sender`'s `session`, if it is in the window.
    pub fn lookup(&self, sender: u16, session: u64, id: u32) -> Option<AckResult> {
        self.seen
            .iter()
            .find(|(s, g, i, _)| *s == sender && *g == session && *i == id)
            .map(|e| e.3)
    }

    /// Commands answered from the window instead of being applied again.
    pub fn duplicates(&self) -> u64 {
        self.duplicates
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use std::vec::Vec;

    fn cmd(id: u32, action: Action) -> Command {
        Command { id, action }
    }

    fn drain(tx: &mut CommandSender<8>, now: u64) -> usize {
        let mut n = 0;
        while let Some(p) = tx.poll(now) {
            assert!(matches!(p, Poll::Send(_)), "{p:?}");
            n += 1;
        }
        n
    }

    #[test]
    fn backoff_doubles_to_the_cap_then_times_out() {
        let mut tx = CommandSender::<8>::new(RetryPolicy::default());
        tx.submit(0, cmd(1, Action::Land)).unwrap();
        let mut sent_at = Vec::new();
        let mut t = 0;
        let timed_out = loop {
            match tx.poll(t) {
                Some(Poll::Send(_)) => sent_at.push(t),
                Some(Poll::TimedOut { id, attempts }) => break (id, attempts, t),
                None => t = tx.next_wakeup().unwrap(),
            }
        };
        assert_eq!(
            &sent_at[..7],
            &[0, 50_000, 150_000, 350_000, 750_000, 1_150_000, 1_550_000]
        );
        assert_eq!(timed_out, (1, sent_at.len() as u32, 5_000_000));
        assert!(tx.is_idle());
        assert_eq!(tx.next_wakeup(), None);
    }

    #[test]
    fn emergency_goes_out_in_copies_at_once_and_jumps_the_queue() {
        let mut tx = CommandSender::<8>::new(RetryPolicy::default());
        tx.submit(0, cmd(1, Action::Takeoff)).unwrap();
        tx.submit(0, cmd(2, Action::Emergency)).unwrap();
        let first: Vec<_> = core::iter::from_fn(|| tx.poll(0)).collect();
        let ids: Vec<u32> = first
            .iter()
            .map(|p| match p {
                Poll::Send(c) => c.id,
                Poll::TimedOut { .. } => panic!(),
            })
            .collect();
        assert_eq!(ids, [2, 2, 2, 1]);
        assert_eq!(tx.next_wakeup(), Some(20_000));
        assert_eq!(drain(&mut tx, 20_000), 1);
        let a = tx
            .on_ack(
                25_000,
                &CommandAck {
                    id: 2,
                    result: AckResult::Ok,
                },
            )
            .unwrap();
        assert_eq!((a.attempts, a.after_us), (4, 25_000));
        // A second ack of the same id completes nothing.
        assert!(tx
            .on_ack(
                26_000,
                &CommandAck {
                    id: 2,
                    result: AckResult::Ok
                }
            )
            .is_none());
        assert_eq!(tx.pending(), 1);
    }

    #[test]
    fn unacknowledged_emergency_stops_after_its_deadline() {
        let p = RetryPolicy {
            emergency_deadline_us: 0,
            ..RetryPolicy::default()
        };
        let mut tx = CommandSender::<8>::new(p);
        tx.submit(0, cmd(9, Action::Emergency)).unwrap();
        // Even a zero deadline sends the burst first.
        assert_eq!(drain_until_timeout(&mut tx, 0), (3, true));
    }

    fn drain_until_timeout(tx: &mut CommandSender<8>, now: u64) -> (usize, bool) {
        let mut n = 0;
        while let Some(p) = tx.poll(now) {
            match p {
                Poll::Send(_) => n += 1,
                Poll::TimedOut { attempts, .. } => return (attempts as usize, n == 3),
            }
        }
        (n, false)
    }

    #[test]
    fn submit_refuses_duplicates_and_overflow() {
        let mut tx = CommandSender::<2>::new(RetryPolicy::default());
        tx.submit(0, cmd(1, Action::Land)).unwrap();
        assert_eq!(
            tx.submit(0, cmd(1, Action::Takeoff)),
            Err(SubmitError::DuplicateId { id: 1 })
        );
        tx.submit(0, cmd(2, Action::Land)).unwrap();
        assert_eq!(
            tx.submit(0, cmd(3, Action::Land)),
            Err(SubmitError::Full { capacity: 2 })
        );
    }

    #[test]
    fn deduplicator_applies_once_per_sender_and_id() {
        let mut d = Deduplicator::<3>::new();
        let mut applied = 0;
        for _ in 0..3 {
            let r = d.apply(1, 9, 5, || {
                applied += 1;
                AckResult::Ok
            });
            assert_eq!(r, AckResult::Ok);
        }
        assert_eq!((applied, d.duplicates()), (1, 2));
        // Same id from another sender is another command.
        d.apply(2, 9, 5, || {
            applied += 1;
            AckResult::Ok
        });
        assert_eq!(applied, 2);
        // Same id in another session of the same sender (it restarted): another command.
        d.apply(1, 10, 5, || {
            applied += 1;
            AckResult::Ok
        });
        assert_eq!(applied, 3);
        // The window holds 3: a fourth command evicts the first.
        d.apply(1, 9, 6, || AckResult::Ok);
        assert_eq!(d.lookup(1, 9, 5), None);
        assert_eq!(d.lookup(2, 9, 5), Some(AckResult::Ok));
    }
}
