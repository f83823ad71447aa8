//! Sessions: every datagram travels in a session its receiver granted.
//!
//! The freshness model (docs/protocol/link.md, "Sessions"):
//!
//! * Each run of each party has an **epoch**, a random 64-bit number drawn when it starts.
//! * Before its first datagram to a receiver, a sender asks for a session with a `Hello`
//!   carrying a fresh random nonce. The receiver answers with a `Welcome` that repeats the
//!   nonce and, in its header, names the session: the receiver's epoch and a **grant**, the
//!   receiver's count of sessions granted in this epoch. Nothing is stored for a `Hello`.
//! * Every datagram names its receiver, the epoch and the grant of its session, and a sequence
//!   number of that session, all under the MAC. The receiver accepts it only if it names this
//!   receiver, this epoch, the sender's newest session here (a grant above the sender's
//!   current one starts a new session and ends the old), and a sequence number not seen in
//!   the session's 64-wide window (IPsec's, RFC 4303 section 3.4.3).
//! * So a datagram is accepted by the receiver it was meant for, at most once, and never after
//!   either side restarted: a restarted receiver has another epoch; a restarted sender gets a
//!   higher grant, which ends its earlier session for good.
//! * A datagram whose session the receiver does not hold (it restarted, or forgot the sender)
//!   gets a `Refused` naming that session; the sender drops it and asks again at once. A
//!   restart on either side costs one round trip.
//! * The receiver keeps a bounded table of senders and, when it is full, forgets the least
//!   recently heard one, raising a **floor**: grants at or below it are refused, so a
//!   forgotten session cannot be replayed either; its sender just asks again. A new sender
//!   always gets in (an emergency from a new tool always gets through).
//! * Answers (`Welcome`, `Refused`) are rate-limited (a token bucket), so recorded `Hello`s
//!   replayed at a high rate cannot turn a receiver into an amplifier.
//! * `CommandAck`s and `TimeReply`s are answers too: they repeat the epoch, grant and
//!   sequence number of the `Command` or `TimeRequest` they answer, and are taken only if they
//!   match a session of this run.
//!
//! [`Endpoint`] is sans-IO: it takes datagrams, addresses and a clock in microseconds, and gives
//! back datagrams to send. It never allocates and never panics.

use core::net::SocketAddr;

use super::{
    open, seal, Header, Hello, Kind, LinkError, LinkKey, Message, RefuseReason, Refused, Welcome,
    ANY_RECEIVER, REPLAY_WINDOW,
};

/// How long a sender waits for a `Welcome` before it sends its `Hello` again, µs.
pub const HELLO_RETRY_US: u64 = 25_000;
/// Answers (`Welcome`, `Refused`) an endpoint may send in a burst.
pub const REPLY_BURST: u64 = 64;
/// Answers an endpoint may send per second, sustained.
pub const REPLIES_PER_S: u64 = 1_000;

/// Counts of an endpoint's datagrams, for statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Counters {
    /// Datagrams accepted (data, answers and handshakes).
    pub accepted: u64,
    /// Rejected for a bad MAC (wrong key or damage).
    pub bad_mac: u64,
    /// Rejected as replays within their session's window.
    pub replayed: u64,
    /// Rejected as older than their session's window.
    pub stale: u64,
    /// Rejected: meant for another receiver.
    pub wrong_receiver: u64,
    /// Rejected: a session this endpoint does not hold (another epoch, superseded, forgotten).
    pub unknown_session: u64,
    /// Rejected: an answer (`Welcome`, `Refused`, `CommandAck`) to nothing pending.
    pub unexpected_reply: u64,
    /// Rejected for anything else: length, magic, version, kind, payload.
    pub malformed: u64,
    /// `Hello`s answered with a `Welcome`.
    pub sessions_granted: u64,
    /// Sessions of other senders opened here (their first datagram).
    pub sessions_opened: u64,
    /// Sessions this endpoint got from receivers (`Welcome`s taken).
    pub sessions_joined: u64,
    /// `Refused` sent.
    pub refusals_sent: u64,
    /// `Refused` taken: a receiver had lost a session of ours, which we asked for again.
    pub refusals_taken: u64,
    /// Answers not sent because of the rate limit.
    pub replies_limited: u64,
    /// Senders forgotten because the table was full.
    pub evicted: u64,
    /// Messages not sent because no session was granted yet (a `Hello` went or is pending).
    pub unsent: u64,
}

impl Counters {
    fn reject(&mut self, e: &LinkError) {
        let c = match e {
            LinkError::BadMac { .. } => &mut self.bad_mac,
            LinkError::Replay { .. } => &mut self.replayed,
            LinkError::Stale { .. } => &mut self.stale,
            LinkError::WrongReceiver { .. } => &mut self.wrong_receiver,
            LinkError::UnknownSession { .. } => &mut self.unknown_session,
            LinkError::UnexpectedReply { .. } => &mut self.unexpected_reply,
            _ => &mut self.malformed,
        };
        *c = c.saturating_add(1);
    }

    /// All datagrams received.
    pub fn received(&self) -> u64 {
        [
            self.accepted,
            self.bad_mac,
            self.replayed,
            self.stale,
            self.wrong_receiver,
            self.unknown_session,
            self.unexpected_reply,
            self.malformed,
        ]
        .iter()
        .fold(0u64, |a, b| a.saturating_add(*b))
    }

    /// Rejected datagrams of every reason.
    pub fn rejected(&self) -> u64 {
        self.received().saturating_sub(self.accepted)
    }
}

/// One session's newest sequence number and which of the 63 before it were seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Window {
    newest: u64,
    /// Bit `i` set: `newest - i` was accepted.
    seen: u64,
}

impl Window {
    const fn first(seq: u64) -> Window {
        Window {
            newest: seq,
            seen: 1,
        }
    }

    fn check(&mut self, sender: u16, seq: u64) -> Result<(), LinkError> {
        if seq > self.newest {
            let ahead = seq - self.newest;
            self.seen = u32::try_from(ahead)
                .ok()
                .and_then(|a| self.seen.checked_shl(a))
                .unwrap_or(0)
                | 1;
            self.newest = seq;
            return Ok(());
        }
        let age = self.newest - seq;
        let bit = match u32::try_from(age).ok().and_then(|a| 1u64.checked_shl(a)) {
            Some(bit) if age < REPLAY_WINDOW => bit,
            _ => {
                return Err(LinkError::Stale {
                    sender,
                    seq,
                    newest: self.newest,
                })
            }
        };
        if self.seen & bit != 0 {
            return Err(LinkError::Replay { sender, seq });
        }
        self.seen |= bit;
        Ok(())
    }
}

/// A sender this endpoint receives from: its current session and window.
#[derive(Debug, Clone, Copy)]
struct Inbound {
    sender: u16,
    grant: u64,
    window: Window,
    last_us: u64,
}

/// A session granted to us by a receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Session {
    /// The receiver's id (the one its `Welcome` came from).
    pub receiver: u16,
    /// The receiver's epoch.
    pub epoch: u64,
    /// The receiver's grant.
    pub grant: u64,
    /// The sequence number the next datagram gets.
    pub next_seq: u64,
}

/// A destination this endpoint sends to.
#[derive(Debug, Clone, Copy)]
struct Outbound {
    to: SocketAddr,
    /// The receiver id asked for ([`ANY_RECEIVER`]: whoever answers at `to`).
    receiver: u16,
    session: Option<Session>,
    /// The nonce of the `Hello`s sent, and when the last one went.
    hello: Option<(u64, u64)>,
    last_us: u64,
}

/// What [`Endpoint::send`] put into the buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub enum Sent {
    /// The message, sealed in its session: send these many bytes.
    Data(usize),
    /// No session yet: a `Hello` of these many bytes asks for one (the message is dropped;
    /// the next one goes in the session).
    Hello(usize),
    /// No session yet and a `Hello` is on its way: nothing to send, the message is dropped.
    Waiting,
}

impl Sent {
    /// The number of bytes to send, if any.
    pub const fn bytes(self) -> Option<usize> {
        match self {
            Sent::Data(n) | Sent::Hello(n) => Some(n),
            Sent::Waiting => None,
        }
    }
}

/// What a received datagram was.
#[derive(Debug, Clone, PartialEq)]
pub enum Delivery {
    /// A message in a session this endpoint granted: position fixes, telemetry, commands,
    /// camera detections.
    Data(Header, Message),
    /// An answer to a datagram this endpoint sent in its current session (a `CommandAck`).
    Reply(Header, Message),
    /// A handshake datagram, handled here (a `Hello` answered, a `Welcome` or `Refused` taken).
    Control(Kind),
}

/// The outcome of [`Endpoint::receive`].
#[derive(Debug, Clone, PartialEq)]
#[must_use]
pub struct Received {
    /// What the datagram was, or why it was refused.
    pub outcome: Result<Delivery, LinkError>,
    /// An answer to send back to the datagram's source (a `Welcome` or a `Refused`), of these
    /// many bytes in the buffer.
    pub answer: Option<usize>,
}

/// One party of the link: its id and epoch, the sessions it granted to `IN` senders at most,
/// and the sessions it holds with `OUT` destinations at most. Both tables forget their least
/// recently used entry when a new one needs the room.
// Not Clone: two copies would each accept the same datagram once.
#[derive(Debug)]
pub struct Endpoint<const IN: usize, const OUT: usize> {
    key: LinkKey,
    id: u16,
    epoch: u64,
    seed: [u8; 32],
    nonces: u64,
    granted: u64,
    floor: u64,
    inbound: heapless::Vec<Inbound, IN>,
    outbound: heapless::Vec<Outbound, OUT>,
    tokens: u64,
    tokens_at: Option<u64>,
    counters: Counters,
}

impl<const IN: usize, const OUT: usize> Endpoint<IN, OUT> {
    /// Party `id` with the lab `key`, seeded with 32 random bytes (its epoch and nonces come
    /// from them: use [`super::os_seed`], or a seeded generator in simulations). A new
    /// endpoint is a new run: nothing granted before is valid here.
    pub fn new(key: LinkKey, id: u16, seed: [u8; 32]) -> Self {
        let epoch = derive(&seed, b"epoch", 0).max(1);
        Self {
            key,
            id,
            epoch,
            seed,
            nonces: 0,
            granted: 0,
            floor: 0,
            inbound: heapless::Vec::new(),
            outbound: heapless::Vec::new(),
            tokens: REPLY_BURST,
            tokens_at: None,
            counters: Counters::default(),
        }
    }

    /// This party's id.
    pub const fn id(&self) -> u16 {
        self.id
    }

    /// This run's epoch.
    pub const fn epoch(&self) -> u64 {
        self.epoch
    }

    /// The lab key.
    pub const fn key(&self) -> &LinkKey {
        &self.key
    }

    /// The counts so far.
    pub const fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The session held with the destination `to` (asked for as `receiver`), if granted.
    pub fn session(&self, to: SocketAddr, receiver: u16) -> Option<Session> {
        self.outbound
            .iter()
            .find(|o| o.to == to && o.receiver == receiver)
            .and_then(|o| o.session)
    }

    /// The senders whose sessions are held here.
    pub fn senders(&self) -> usize {
        self.inbound.len()
    }

    fn nonce(&mut self) -> u64 {
        self.nonces = self.nonces.wrapping_add(1);
        derive(&self.seed, b"nonce", self.nonces)
    }

    fn take_token(&mut self, now_us: u64) -> bool {
        let at = *self.tokens_at.get_or_insert(now_us);
        let per_token = 1_000_000 / REPLIES_PER_S;
        let earned = now_us.saturating_sub(at) / per_token;
        if earned > 0 {
            self.tokens = self.tokens.saturating_add(earned).min(REPLY_BURST);
            self.tokens_at = Some(at.saturating_add(earned.saturating_mul(per_token)));
        }
        if self.tokens == 0 {
            self.counters.replies_limited = self.counters.replies_limited.saturating_add(1);
            return false;
        }
        self.tokens -= 1;
        true
    }

    /// Seals `msg` for the party at `to` whose id is `receiver` ([`ANY_RECEIVER`]: whoever
    /// answers there) in the session held with it, or, while there is none, a `Hello` that asks
    /// for one (then the message itself is dropped: the next one goes in the session).
    pub fn send(
        &mut self,
        to: SocketAddr,
        receiver: u16,
        msg: &Message,
        now_us: u64,
        out: &mut [u8],
    ) -> Result<Sent, LinkError> {
        let i = self.outbound_slot(to, receiver, now_us);
        let me = self.id;
        let nonce_needed = self
            .outbound
            .get(i)
            .is_some_and(|o| o.session.is_none() && o.hello.is_none());
        let fresh = if nonce_needed { self.nonce() } else { 0 };
        let Some(o) = self.outbound.get_mut(i) else {
            return Ok(Sent::Waiting);
        };
        o.last_us = now_us;
        if let Some(s) = o.session.as_mut() {
            let seq = s.next_seq;
            let h = Header::new(msg.kind(), me, s.receiver, s.epoch, s.grant, seq);
            let n = seal(&self.key, &h, msg, out)?;
            match seq.checked_add(1) {
                Some(next) => s.next_seq = next,
                None => o.session = None,
            }
            return Ok(Sent::Data(n));
        }
        self.counters.unsent = self.counters.unsent.saturating_add(1);
        let (nonce, last) = match o.hello {
            Some((nonce, last)) => (nonce, Some(last)),
            None => (fresh, None),
        };
        if last.is_some_and(|l| now_us < l.saturating_add(HELLO_RETRY_US)) {
            return Ok(Sent::Waiting);
        }
        o.hello = Some((nonce, now_us));
        let h = Header::new(Kind::Hello, me, o.receiver, 0, 0, 0);
        let n = seal(&self.key, &h, &Message::Hello(Hello { nonce }), out)?;
        Ok(Sent::Hello(n))
    }

    /// Asks the party at `to` (`receiver`) for a session ahead of the first message (a
    /// commander opens its sessions before anyone commands): the `Hello` to send, if there is
    /// no session and none was asked for within [`HELLO_RETRY_US`].
    pub fn join(
        &mut self,
        to: SocketAddr,
        receiver: u16,
        now_us: u64,
        out: &mut [u8],
    ) -> Result<Option<usize>, LinkError> {
        let i = self.outbound_slot(to, receiver, now_us);
        let fresh_needed = self
            .outbound
            .get(i)
            .is_some_and(|o| o.session.is_none() && o.hello.is_none());
        let fresh = if fresh_needed { self.nonce() } else { 0 };
        let me = self.id;
        let Some(o) = self.outbound.get_mut(i) else {
            return Ok(None);
        };
        o.last_us = now_us;
        if o.session.is_some() {
            return Ok(None);
        }
        let (nonce, last) = match o.hello {
            Some((nonce, last)) => (nonce, Some(last)),
            None => (fresh, None),
        };
        if last.is_some_and(|l| now_us < l.saturating_add(HELLO_RETRY_US)) {
            return Ok(None);
        }
        o.hello = Some((nonce, now_us));
        let h = Header::new(Kind::Hello, me, o.receiver, 0, 0, 0);
        seal(&self.key, &h, &Message::Hello(Hello { nonce }), out).map(Some)
    }

    /// Seals `msg` (a `CommandAck`) as the answer to the datagram of `request`: to its sender,
    /// repeating its epoch, grant and sequence number.
    pub fn answer(
        &self,
        request: &Header,
        msg: &Message,
        out: &mut [u8],
    ) -> Result<usize, LinkError> {
        let h = Header::new(
            msg.kind(),
            self.id,
            request.sender,
            request.epoch,
            request.grant,
            request.seq,
        );
        seal(&self.key, &h, msg, out)
    }

    /// [`Endpoint::answer`] from the answer budget (the token bucket of `Welcome`s and
    /// `Refused`s, [`REPLY_BURST`], [`REPLIES_PER_S`]): `None` when it is spent (counted in
    /// `replies_limited`). The server answers camera nodes' `TimeRequest`s so.
    pub fn answer_limited(
        &mut self,
        request: &Header,
        msg: &Message,
        now_us: u64,
        out: &mut [u8],
    ) -> Result<Option<usize>, LinkError> {
        if !self.take_token(now_us) {
            return Ok(None);
        }
        self.answer(request, msg, out).map(Some)
    }

    /// Forgets the session held with `to` (the next [`Endpoint::send`] asks for a new one).
    pub fn drop_session(&mut self, to: SocketAddr, receiver: u16) {
        if let Some(o) = self
            .outbound
            .iter_mut()
            .find(|o| o.to == to && o.receiver == receiver)
        {
            o.session = None;
            o.hello = None;
        }
    }

    fn outbound_slot(&mut self, to: SocketAddr, receiver: u16, now_us: u64) -> usize {
        if let Some(i) = self
            .outbound
            .iter()
            .position(|o| o.to == to && o.receiver == receiver)
        {
            return i;
        }
        let fresh = Outbound {
            to,
            receiver,
            session: None,
            hello: None,
            last_us: now_us,
        };
        match self.outbound.push(fresh) {
            Ok(()) => self.outbound.len().saturating_sub(1),
            Err(fresh) => {
                let oldest = self
                    .outbound
                    .iter()
                    .enumerate()
                    .min_by_key(|(_, o)| o.last_us)
                    .map_or(0, |(i, _)| i);
                if let Some(slot) = self.outbound.get_mut(oldest) {
                    *slot = fresh;
                }
                oldest
            }
        }
    }

    /// Checks one datagram received at `now_us`; an answer to send back to its source, if
    /// any, is put into `out` (a [`super::MAX_DATAGRAM`]-byte buffer holds any).
    pub fn receive(&mut self, datagram: &[u8], now_us: u64, out: &mut [u8]) -> Received {
        let mut answer = None;
        let outcome = self.receive_inner(datagram, now_us, out, &mut answer);
        match &outcome {
            Ok(_) => self.counters.accepted = self.counters.accepted.saturating_add(1),
            Err(e) => self.counters.reject(e),
        }
        Received { outcome, answer }
    }

    fn receive_inner(
        &mut self,
        datagram: &[u8],
        now_us: u64,
        out: &mut [u8],
        answer: &mut Option<usize>,
    ) -> Result<Delivery, LinkError> {
        let (h, msg) = open(&self.key, datagram)?;
        let wrong = LinkError::WrongReceiver {
            sender: h.sender,
            receiver: h.receiver,
            me: self.id,
        };
        if let Message::Hello(hello) = &msg {
            if h.receiver != self.id && h.receiver != ANY_RECEIVER {
                return Err(wrong);
            }
            if self.take_token(now_us) {
                self.granted = self.granted.saturating_add(1);
                let w = Header::new(
                    Kind::Welcome,
                    self.id,
                    h.sender,
                    self.epoch,
                    self.granted,
                    0,
                );
                let welcome = Message::Welcome(Welcome { nonce: hello.nonce });
                if let Ok(n) = seal(&self.key, &w, &welcome, out) {
                    *answer = Some(n);
                    self.counters.sessions_granted =
                        self.counters.sessions_granted.saturating_add(1);
                }
            }
            return Ok(Delivery::Control(Kind::Hello));
        }
        if h.receiver != self.id {
            return Err(wrong);
        }
        let unexpected = LinkError::UnexpectedReply {
            sender: h.sender,
            kind: h.kind,
        };
        match &msg {
            Message::Welcome(w) => {
                let o = self
                    .outbound
                    .iter_mut()
                    .find(|o| {
                        o.hello.is_some_and(|(n, _)| n == w.nonce)
                            && (o.receiver == ANY_RECEIVER || o.receiver == h.sender)
                    })
                    .ok_or(unexpected)?;
                o.session = Some(Session {
                    receiver: h.sender,
                    epoch: h.epoch,
                    grant: h.grant,
                    next_seq: 1,
                });
                o.hello = None;
                o.last_us = now_us;
                self.counters.sessions_joined = self.counters.sessions_joined.saturating_add(1);
                Ok(Delivery::Control(Kind::Welcome))
            }
            Message::Refused(_) => {
                let o = self
                    .outbound
                    .iter_mut()
                    .find(|o| o.session.is_some_and(|s| answers(&s, &h)))
                    .ok_or(unexpected)?;
                o.session = None;
                o.hello = None;
                self.counters.refusals_taken = self.counters.refusals_taken.saturating_add(1);
                Ok(Delivery::Control(Kind::Refused))
            }
            Message::CommandAck(_) | Message::TimeReply(_) => {
                if self
                    .outbound
                    .iter()
                    .any(|o| o.session.is_some_and(|s| answers(&s, &h)))
                {
                    Ok(Delivery::Reply(h, msg))
                } else {
                    Err(unexpected)
                }
            }
            _ => match self.check_session(&h, now_us) {
                Ok(()) => Ok(Delivery::Data(h, msg)),
                Err(e) => {
                    if let LinkError::UnknownSession { reason, .. } = e {
                        if self.take_token(now_us) {
                            let r = Header::new(
                                Kind::Refused,
                                self.id,
                                h.sender,
                                h.epoch,
                                h.grant,
                                h.seq,
                            );
                            if let Ok(n) =
                                seal(&self.key, &r, &Message::Refused(Refused { reason }), out)
                            {
                                *answer = Some(n);
                                self.counters.refusals_sent =
                                    self.counters.refusals_sent.saturating_add(1);
                            }
                        }
                    }
                    Err(e)
                }
            },
        }
    }

    fn check_session(&mut self, h: &Header, now_us: u64) -> Result<(), LinkError> {
        let unknown = |reason| LinkError::UnknownSession {
            sender: h.sender,
            epoch: h.epoch,
            grant: h.grant,
            reason,
        };
        if h.epoch != self.epoch {
            return Err(unknown(RefuseReason::OtherEpoch));
        }
        if h.grant == 0 || h.grant > self.granted {
            return Err(unknown(RefuseReason::Forgotten));
        }
        if let Some(p) = self.inbound.iter_mut().find(|p| p.sender == h.sender) {
            if h.grant == p.grant {
                p.window.check(h.sender, h.seq)?;
            } else if h.grant > p.grant {
                p.grant = h.grant;
                p.window = Window::first(h.seq);
                self.counters.sessions_opened = self.counters.sessions_opened.saturating_add(1);
            } else {
                return Err(unknown(RefuseReason::Superseded));
            }
            p.last_us = now_us;
            return Ok(());
        }
        if h.grant <= self.floor {
            return Err(unknown(RefuseReason::Forgotten));
        }
        let fresh = Inbound {
            sender: h.sender,
            grant: h.grant,
            window: Window::first(h.seq),
            last_us: now_us,
        };
        if let Err(fresh) = self.inbound.push(fresh) {
            let oldest = self
                .inbound
                .iter()
                .enumerate()
                .min_by_key(|(_, p)| p.last_us)
                .map(|(i, _)| i);
            if let Some(slot) = oldest.and_then(|i| self.inbound.get_mut(i)) {
                self.floor = self.floor.max(slot.grant);
                *slot = fresh;
                self.counters.evicted = self.counters.evicted.saturating_add(1);
            }
        }
        self.counters.sessions_opened = self.counters.sessions_opened.saturating_add(1);
        Ok(())
    }
}

/// Whether the answer with header `h` answers a datagram sent in session `s`.
fn answers(s: &Session, h: &Header) -> bool {
    s.receiver == h.sender && s.epoch == h.epoch && s.grant == h.grant && h.seq < s.next_seq
}

/// 8 bytes of BLAKE3 keyed by `seed` over `label` and `n`.
fn derive(seed: &[u8; 32], label: &[u8], n: u64) -> u64 {
    let mut hasher = blake3::Hasher::new_keyed(seed);
    hasher.update(label);
    hasher.update(&n.to_le_bytes());
    let mut b = [0u8; 8];
    hasher.finalize_xof().fill(&mut b);
    u64::from_le_bytes(b)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::link::{AckResult, Action, Command, CommandAck, PositionFix, MAX_DATAGRAM};
    use std::vec::Vec;

    type Ep = Endpoint<4, 4>;

    fn key() -> LinkKey {
        LinkKey::from_bytes([7; 32])
    }

    fn addr(n: u8) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, n], 5570))
    }

    fn fix() -> Message {
        Message::PositionFix(PositionFix::default())
    }

    /// What `ep` sends to `to`/`rx` for `msg` at `now`.
    fn send(ep: &mut Ep, to: u8, rx: u16, msg: &Message, now: u64) -> (Sent, Vec<u8>) {
        let mut out = [0u8; MAX_DATAGRAM];
        let s = ep.send(addr(to), rx, msg, now, &mut out).unwrap();
        (s, out[..s.bytes().unwrap_or(0)].to_vec())
    }

    fn recv(ep: &mut Ep, d: &[u8], now: u64) -> (Result<Delivery, LinkError>, Option<Vec<u8>>) {
        let mut out = [0u8; MAX_DATAGRAM];
        let r = ep.receive(d, now, &mut out);
        (r.outcome, r.answer.map(|n| out[..n].to_vec()))
    }

    /// `tx` gets a session with `rx` (at address 1): Hello, Welcome. Returns the first data
    /// datagram `tx` seals in it.
    fn join(tx: &mut Ep, rx: &mut Ep, asked: u16, now: u64) -> Vec<u8> {
        let (s, hello) = send(tx, 1, asked, &fix(), now);
        assert!(matches!(s, Sent::Hello(_)), "{s:?}");
        let (o, welcome) = recv(rx, &hello, now);
        assert_eq!(o, Ok(Delivery::Control(Kind::Hello)));
        let (o, none) = recv(tx, &welcome.unwrap(), now);
        assert_eq!(o, Ok(Delivery::Control(Kind::Welcome)));
        assert!(none.is_none());
        let (s, d) = send(tx, 1, asked, &fix(), now);
        assert!(matches!(s, Sent::Data(_)));
        d
    }

    #[test]
    fn a_session_then_each_datagram_once() {
        let mut server = Ep::new(key(), 1, [1; 32]);
        let mut drone = Ep::new(key(), 11, [2; 32]);
        let d = join(&mut server, &mut drone, 11, 0);
        let (o, _) = recv(&mut drone, &d, 10);
        let Ok(Delivery::Data(h, _)) = o else {
            panic!("{o:?}")
        };
        assert_eq!(
            (h.sender, h.receiver, h.epoch, h.grant, h.seq),
            (1, 11, drone.epoch(), 1, 1)
        );
        assert_eq!(
            recv(&mut drone, &d, 20).0,
            Err(LinkError::Replay { sender: 1, seq: 1 })
        );
        // Reordered within the window: each once.
        let later: Vec<_> = (0..5)
            .map(|i| send(&mut server, 1, 11, &fix(), 30 + i).1)
            .collect();
        for d in later.iter().rev() {
            assert!(recv(&mut drone, d, 40).0.is_ok());
        }
        for d in &later {
            assert!(matches!(
                recv(&mut drone, d, 50).0,
                Err(LinkError::Replay { .. })
            ));
        }
        for i in 0..70 {
            let _ = send(&mut server, 1, 11, &fix(), 60 + i);
        }
        let d = send(&mut server, 1, 11, &fix(), 200).1;
        assert!(recv(&mut drone, &d, 200).0.is_ok());
        assert!(matches!(
            recv(&mut drone, &later[0], 210).0,
            Err(LinkError::Stale { .. })
        ));
        assert_eq!(drone.counters().sessions_opened, 1);
    }

    #[test]
    fn a_datagram_for_one_drone_is_refused_by_another() {
        let mut host = Ep::new(key(), 0x8000, [1; 32]);
        let mut d1 = Ep::new(key(), 1, [2; 32]);
        let mut d2 = Ep::new(key(), 2, [3; 32]);
        let cmd = Message::Command(Command {
            id: 1,
            action: Action::Takeoff,
        });
        let _ = join(&mut host, &mut d1, 1, 0);
        let (_, for_d1) = send(&mut host, 1, 1, &cmd, 1);
        assert!(matches!(
            recv(&mut d1, &for_d1, 2).0,
            Ok(Delivery::Data(..))
        ));
        assert_eq!(
            recv(&mut d2, &for_d1, 3),
            (
                Err(LinkError::WrongReceiver {
                    sender: 0x8000,
                    receiver: 1,
                    me: 2
                }),
                None
            )
        );
        // Even a Hello aimed at drone 1 is not answered by drone 2.
        let mut other = Ep::new(key(), 0x8001, [4; 32]);
        let (_, hello) = send(&mut other, 1, 1, &cmd, 4);
        assert!(matches!(
            recv(&mut d2, &hello, 5).0,
            Err(LinkError::WrongReceiver { .. })
        ));
    }

    #[test]
    fn nothing_from_before_a_receiver_restart() {
        let mut host = Ep::new(key(), 0x8000, [1; 32]);
        let mut drone = Ep::new(key(), 1, [2; 32]);
        let takeoff = Message::Command(Command {
            id: 9,
            action: Action::Takeoff,
        });
        let _ = join(&mut host, &mut drone, 1, 0);
        let (_, captured) = send(&mut host, 1, 1, &takeoff, 1);
        assert!(recv(&mut drone, &captured, 2).0.is_ok());
        // The firmware restarts (a new run: a new seed, as os_seed gives).
        let mut drone = Ep::new(key(), 1, [9; 32]);
        let (o, refused) = recv(&mut drone, &captured, 240_000_000);
        assert!(
            matches!(
                o,
                Err(LinkError::UnknownSession {
                    reason: RefuseReason::OtherEpoch,
                    ..
                })
            ),
            "{o:?}"
        );
        // The genuine sender takes the Refused and is back after one round trip.
        assert_eq!(
            recv(&mut host, &refused.unwrap(), 240_000_001).0,
            Ok(Delivery::Control(Kind::Refused))
        );
        let d = join(&mut host, &mut drone, 1, 240_000_002);
        assert!(recv(&mut drone, &d, 240_000_003).0.is_ok());
        // The captured take-off still is nothing.
        assert!(recv(&mut drone, &captured, 240_000_004).0.is_err());
        assert_eq!(drone.counters().accepted, 2, "the Hello and one datagram");
    }

    #[test]
    fn a_restarted_sender_is_in_at_once_and_its_old_session_is_over() {
        let mut server = Ep::new(key(), 1, [1; 32]);
        let mut drone = Ep::new(key(), 11, [2; 32]);
        let _ = join(&mut server, &mut drone, 11, 0);
        // A day of fixes at 30 Hz: the sequence number does not matter to the next run.
        let mut old = Vec::new();
        for i in 0..200u64 {
            let (_, d) = send(&mut server, 1, 11, &fix(), i);
            assert!(recv(&mut drone, &d, i).0.is_ok());
            old.push(d);
        }
        let mut server = Ep::new(key(), 1, [3; 32]);
        let d = join(&mut server, &mut drone, 11, 1_000);
        assert!(
            recv(&mut drone, &d, 1_001).0.is_ok(),
            "first datagram of the new run"
        );
        for d in &old {
            let (o, answer) = recv(&mut drone, d, 1_002);
            assert!(
                matches!(
                    o,
                    Err(LinkError::UnknownSession {
                        reason: RefuseReason::Superseded,
                        ..
                    })
                ),
                "{o:?}"
            );
            // The Refused names the old session: the new run ignores it.
            if let Some(a) = answer {
                assert!(matches!(
                    recv(&mut server, &a, 1_003).0,
                    Err(LinkError::UnexpectedReply { .. })
                ));
            }
        }
        let (_, d) = send(&mut server, 1, 11, &fix(), 1_004);
        assert!(
            recv(&mut drone, &d, 1_005).0.is_ok(),
            "the new session still stands"
        );
    }

    #[test]
    fn a_full_table_forgets_the_oldest_and_its_old_datagrams() {
        let mut drone = Ep::new(key(), 1, [2; 32]);
        let mut senders: Vec<Ep> = (0..6)
            .map(|i| Ep::new(key(), 0x8000 + i, [10 + i as u8; 32]))
            .collect();
        let mut first = Vec::new();
        for (i, s) in senders.iter_mut().enumerate() {
            let d = join(s, &mut drone, 1, i as u64);
            assert!(
                recv(&mut drone, &d, i as u64).0.is_ok(),
                "sender {i} always gets in"
            );
            first.push(d);
        }
        assert_eq!(drone.senders(), 4);
        assert_eq!(drone.counters().evicted, 2);
        // Sender 0 was forgotten: its next datagram is refused, it asks again, it is back.
        let (_, d) = send(&mut senders[0], 1, 1, &fix(), 100);
        let (o, refused) = recv(&mut drone, &d, 100);
        assert!(
            matches!(
                o,
                Err(LinkError::UnknownSession {
                    reason: RefuseReason::Forgotten,
                    ..
                })
            ),
            "{o:?}"
        );
        assert!(recv(&mut senders[0], &refused.unwrap(), 101).0.is_ok());
        let d = join(&mut senders[0], &mut drone, 1, 102);
        assert!(recv(&mut drone, &d, 103).0.is_ok());
        // A recorded datagram of a forgotten session stays refused.
        assert!(recv(&mut drone, &first[1], 104).0.is_err());
    }

    #[test]
    fn replayed_handshakes_change_nothing() {
        let mut server = Ep::new(key(), 1, [1; 32]);
        let mut drone = Ep::new(key(), 11, [2; 32]);
        let (_, hello) = send(&mut server, 1, 11, &fix(), 0);
        let (_, welcome) = recv(&mut drone, &hello, 0);
        let welcome = welcome.unwrap();
        assert!(recv(&mut server, &welcome, 1).0.is_ok());
        let (_, d) = send(&mut server, 1, 11, &fix(), 2);
        assert!(recv(&mut drone, &d, 3).0.is_ok());
        // The recorded Hello, replayed 200 times: answered (rate-limited), session unchanged.
        let mut answers = 0;
        for i in 0..200 {
            let (o, a) = recv(&mut drone, &hello, 10 + i);
            assert!(o.is_ok());
            if let Some(a) = a {
                answers += 1;
                // Its Welcome goes nowhere: the genuine server has no Hello pending.
                assert!(matches!(
                    recv(&mut server, &a, 11 + i).0,
                    Err(LinkError::UnexpectedReply { .. })
                ));
            }
        }
        assert!(answers <= REPLY_BURST as usize + 1, "{answers}");
        assert!(drone.counters().replies_limited > 0);
        assert!(matches!(
            recv(&mut server, &welcome, 500).0,
            Err(LinkError::UnexpectedReply { .. })
        ));
        let (_, d) = send(&mut server, 1, 11, &fix(), 501);
        assert!(recv(&mut drone, &d, 502).0.is_ok());
    }

    #[test]
    fn time_replies_are_rate_limited_answers_of_this_run() {
        let mut node = Ep::new(key(), 1002, [1; 32]);
        let mut server = Ep::new(key(), 1, [2; 32]);
        let _ = join(&mut node, &mut server, 1, 0);
        let (_, q) = send(
            &mut node,
            1,
            1,
            &Message::TimeRequest(crate::link::TimeRequest { t1_us: 10 }),
            1,
        );
        let Ok(Delivery::Data(h, _)) = recv(&mut server, &q, 2).0 else {
            panic!()
        };
        let reply = Message::TimeReply(crate::link::TimeReply {
            t1_us: 10,
            t2_us: 20,
            t3_us: 21,
        });
        let mut out = [0u8; MAX_DATAGRAM];
        let n = server
            .answer_limited(&h, &reply, 2, &mut out)
            .unwrap()
            .unwrap();
        let a = out[..n].to_vec();
        assert!(matches!(recv(&mut node, &a, 3).0, Ok(Delivery::Reply(_, m)) if m == reply));
        // The same request replayed is not accepted, so it is not answered again.
        assert!(recv(&mut server, &q, 4).0.is_err());
        // A restarted node takes no reply of its earlier run.
        let mut node = Ep::new(key(), 1002, [3; 32]);
        assert!(matches!(
            recv(&mut node, &a, 5).0,
            Err(LinkError::UnexpectedReply { .. })
        ));
        // The budget: a burst, then nothing until tokens come back.
        let answered = (0..2 * REPLY_BURST)
            .filter(|_| {
                server
                    .answer_limited(&h, &reply, 10, &mut out)
                    .unwrap()
                    .is_some()
            })
            .count();
        assert!(answered < REPLY_BURST as usize, "{answered}");
    }

    #[test]
    fn acks_answer_only_this_run() {
        let mut host = Ep::new(key(), 0x8000, [1; 32]);
        let mut drone = Ep::new(key(), 1, [2; 32]);
        let _ = join(&mut host, &mut drone, 1, 0);
        let (_, c) = send(
            &mut host,
            1,
            1,
            &Message::Command(Command {
                id: 4,
                action: Action::Land,
            }),
            1,
        );
        let Ok(Delivery::Data(h, _)) = recv(&mut drone, &c, 2).0 else {
            panic!()
        };
        let ack = Message::CommandAck(CommandAck {
            id: 4,
            result: AckResult::Ok,
        });
        let mut out = [0u8; MAX_DATAGRAM];
        let n = drone.answer(&h, &ack, &mut out).unwrap();
        let a = out[..n].to_vec();
        assert!(matches!(recv(&mut host, &a, 3).0, Ok(Delivery::Reply(..))));
        // The host restarts: the recorded ack answers nothing of the new run.
        let mut host = Ep::new(key(), 0x8000, [5; 32]);
        assert!(matches!(
            recv(&mut host, &a, 4).0,
            Err(LinkError::UnexpectedReply { .. })
        ));
        let _ = join(&mut host, &mut drone, 1, 5);
        assert!(matches!(
            recv(&mut host, &a, 6).0,
            Err(LinkError::UnexpectedReply { .. })
        ));
    }

    #[test]
    fn hello_retries_wait_and_a_late_welcome_is_taken() {
        let mut server = Ep::new(key(), 1, [1; 32]);
        let mut drone = Ep::new(key(), 11, [2; 32]);
        let (s, h1) = send(&mut server, 1, 11, &fix(), 0);
        assert!(matches!(s, Sent::Hello(_)));
        assert_eq!(send(&mut server, 1, 11, &fix(), 1).0, Sent::Waiting);
        let (s, h2) = send(&mut server, 1, 11, &fix(), HELLO_RETRY_US);
        assert!(matches!(s, Sent::Hello(_)));
        assert_eq!(h1, h2, "a retry repeats the Hello");
        // A Welcome for the first one, arriving late, still opens the session.
        let (_, w) = recv(&mut drone, &h1, HELLO_RETRY_US + 5);
        assert!(recv(&mut server, &w.unwrap(), HELLO_RETRY_US + 6).0.is_ok());
        assert!(matches!(
            send(&mut server, 1, 11, &fix(), HELLO_RETRY_US + 7).0,
            Sent::Data(_)
        ));
        assert_eq!(server.counters().unsent, 3);
    }

    #[test]
    fn wildcard_hello_learns_the_receiver_id() {
        let mut drone = Ep::new(key(), 3, [1; 32]);
        let mut dashboard = Ep::new(key(), 0x8123, [2; 32]);
        let d = join(&mut drone, &mut dashboard, ANY_RECEIVER, 0);
        let Ok(Delivery::Data(h, _)) = recv(&mut dashboard, &d, 1).0 else {
            panic!()
        };
        assert_eq!(h.receiver, 0x8123);
        assert_eq!(
            drone.session(addr(1), ANY_RECEIVER).map(|s| s.receiver),
            Some(0x8123)
        );
    }

    /// A fix sealed for a subscriber (the dashboard) and forwarded to a drone within
    /// milliseconds is refused by the drone: it names the subscriber.
    #[test]
    fn a_fix_for_a_subscriber_is_refused_by_a_drone() {
        let mut server = Ep::new(key(), 1, [1; 32]);
        let mut dashboard = Ep::new(key(), 0x8100, [2; 32]);
        let mut drone = Ep::new(key(), 3, [3; 32]);
        let for_dashboard = join(&mut server, &mut dashboard, ANY_RECEIVER, 0);
        assert!(recv(&mut dashboard, &for_dashboard, 1).0.is_ok());
        assert_eq!(
            recv(&mut drone, &for_dashboard, 3).0,
            Err(LinkError::WrongReceiver {
                sender: 1,
                receiver: 0x8100,
                me: 3
            })
        );
    }
}
