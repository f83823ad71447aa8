//! The ADIS link: authenticated datagrams between the localization server, the drones and the
//! host tools (docs/protocol/link.md describes every byte, and the threat model).
//!
//! Every datagram is a fixed 34-byte header, a [postcard]-encoded [`Message`] and a 16-byte
//! MAC (BLAKE3 keyed hash with a key derived from the 32-byte lab key, truncated):
//!
//! ```text
//! offset size field
//! 0      4    magic "ADIS"
//! 4      1    version (2)
//! 5      1    message kind (1 PositionFix, 2 Telemetry, 3 Command, 4 CommandAck,
//!             5 CameraDetections, 6 Hello, 7 Welcome, 8 Refused, 9 TimeRequest,
//!             10 TimeReply)
//! 6      2    sender id (u16 LE)
//! 8      2    receiver id (u16 LE; ANY_RECEIVER 0xffff in a Hello only)
//! 10     8    epoch (u64 LE): the receiver's boot epoch the session was granted in
//! 18     8    grant (u64 LE): the receiver's number of the session
//! 26     8    sequence number (u64 LE), per session, from 1
//! 34     n    postcard payload: the Message, its variant index (kind - 1) first
//! 34+n   16   MAC: BLAKE3 keyed hash over bytes 0..34+n, first 16 bytes
//! ```
//!
//! * [`seal`] builds a datagram into a caller buffer; a buffer of [`MAX_DATAGRAM`] bytes holds
//!   every message (all capacities are bounded).
//! * [`open`] checks length, magic, version and the MAC (in constant time, before anything of
//!   the payload is looked at), then decodes strictly: the header's kind must match the
//!   payload's variant, no byte may follow the message, and the encoding must be the canonical
//!   one [`seal`] produces, so `seal(open(d)) == d` for every accepted datagram `d`.
//! * [`session::Endpoint`] holds the sessions: every datagram travels in a session the
//!   receiver granted (a `Hello`/`Welcome` round trip), so it is accepted by exactly that
//!   receiver, in its current run, at most once.
//!
//! Nothing is encrypted: positions and commands are authenticated, not secret.
//! Everything here is `no_std`, allocation-free and never panics.

pub mod clock;
pub mod session;

use core::fmt;

use serde::{Deserialize, Serialize};

/// The 4 bytes every ADIS link datagram starts with.
pub const MAGIC: [u8; 4] = *b"ADIS";
/// The protocol version this module speaks (byte 4).
pub const VERSION: u8 = 2;
/// Length of the fixed header (magic, version, kind, sender, receiver, epoch, grant, sequence
/// number).
pub const HEADER_LEN: usize = 34;
/// Length of the truncated MAC that ends every datagram.
pub const MAC_LEN: usize = 16;
/// Largest datagram, in bytes: fits an Ethernet MTU with IPv4/IPv6 and UDP headers to spare.
pub const MAX_DATAGRAM: usize = 1400;
/// Largest postcard payload a datagram can carry.
pub const MAX_PAYLOAD: usize = MAX_DATAGRAM - HEADER_LEN - MAC_LEN;
/// Smallest datagram any message seals to (an empty [`PositionFix`]: a 2-byte payload).
pub const MIN_DATAGRAM: usize = HEADER_LEN + 2 + MAC_LEN;
/// Width of the replay window: sequence numbers up to this many below a session's newest
/// may still arrive (once each).
pub const REPLAY_WINDOW: u64 = 64;
/// The receiver id of a `Hello` sent to an address whose party's id the sender does not know
/// (a subscriber, a telemetry destination): whoever receives it answers with its own id.
pub const ANY_RECEIVER: u16 = 0xffff;

/// Default UDP port of [`PositionFix`] datagrams (localization server to drones and controllers).
pub const POSITION_PORT: u16 = 5570;
/// Default UDP port of [`Telemetry`] datagrams (drone to host).
pub const TELEMETRY_PORT: u16 = 5571;
/// Default UDP port of [`Command`] datagrams (host to drone); [`CommandAck`]s go back to the
/// command's source address and port.
pub const COMMAND_PORT: u16 = 5572;

/// Most markers one [`PositionFix`] carries.
pub const MAX_MARKERS: usize = 24;
/// Most debug values one [`Telemetry`] carries.
pub const MAX_DEBUG_VALUES: usize = 16;
/// Longest controller name, in bytes of UTF-8.
pub const MAX_CONTROLLER_NAME: usize = 24;
/// Most controller names one [`Telemetry`] lists.
pub const MAX_CONTROLLERS: usize = 16;
/// Longest parameter or debug value name, in bytes of UTF-8.
pub const MAX_PARAM_NAME: usize = 16;
/// Most detections one [`CameraDetections`] carries.
pub const MAX_DETECTIONS: usize = 64;
/// The localization server's port for remote camera nodes' [`CameraDetections`].
pub const CAMERA_PORT: u16 = 5576;

// ---------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------

/// Why a link datagram was not built, or not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LinkError {
    /// The datagram is shorter than the smallest one any message seals to.
    #[error("truncated link datagram: needed at least {needed} bytes, got {got}")]
    Truncated {
        /// Bytes the smallest datagram has ([`MIN_DATAGRAM`]).
        needed: usize,
        /// Bytes received.
        got: usize,
    },
    /// The datagram (or the one being built) is longer than [`MAX_DATAGRAM`].
    #[error("link datagram of {len} bytes is longer than the {max}-byte limit")]
    TooLong {
        /// Its length.
        len: usize,
        /// The limit ([`MAX_DATAGRAM`]).
        max: usize,
    },
    /// The first 4 bytes are not `ADIS`.
    #[error("bad magic {found:02x?}: not an ADIS link datagram")]
    BadMagic {
        /// The 4 bytes found at offset 0.
        found: [u8; 4],
    },
    /// The version byte is not [`VERSION`].
    #[error("link protocol version {found}, this build speaks version 2")]
    BadVersion {
        /// The version byte found at offset 4.
        found: u8,
    },
    /// The MAC does not match: wrong key, or bytes changed on the way.
    #[error("bad MAC on a datagram claiming sender {sender}: wrong key or damaged datagram")]
    BadMac {
        /// The sender id the (unauthenticated, so untrusted) header claims.
        sender: u16,
    },
    /// The authenticated kind byte is none of 1 to 10.
    #[error("unknown message kind {kind}")]
    UnknownKind {
        /// The kind byte found at offset 5.
        kind: u8,
    },
    /// The authenticated payload is not a valid postcard-encoded message.
    #[error("malformed {kind:?} payload: {fault}")]
    Malformed {
        /// The kind the header announced.
        kind: Kind,
        /// What the decoder found wrong.
        fault: DecodeFault,
    },
    /// The header's kind byte and the payload's message variant disagree.
    #[error("header says message kind {header}, payload holds kind {payload}")]
    KindMismatch {
        /// The kind byte of the header.
        header: u8,
        /// The kind of the decoded message.
        payload: u8,
    },
    /// Bytes follow the message in the payload.
    #[error("{count} bytes after the message in the payload")]
    TrailingBytes {
        /// How many bytes follow.
        count: usize,
    },
    /// The payload decodes, but not from its canonical encoding (e.g. an over-long varint).
    #[error("payload is not canonically encoded (over-long varint)")]
    NonCanonical,
    /// The output buffer is too small for the datagram being built.
    #[error("output buffer too small: needed {needed} bytes, got {got}")]
    BufferTooSmall {
        /// Bytes the datagram needs.
        needed: usize,
        /// Bytes available.
        got: usize,
    },
    /// This (session, sequence number) was accepted before.
    #[error("replayed datagram: sender {sender}, sequence number {seq} already seen")]
    Replay {
        /// The sender id.
        sender: u16,
        /// The repeated sequence number.
        seq: u64,
    },
    /// The sequence number is older than the replay window allows.
    #[error("stale datagram: sender {sender}, sequence number {seq}, newest seen {newest}")]
    Stale {
        /// The sender id.
        sender: u16,
        /// The sequence number received.
        seq: u64,
        /// The newest sequence number accepted in this session.
        newest: u64,
    },
    /// The datagram names another receiver: it was meant for someone else.
    #[error("datagram from sender {sender} is for receiver {receiver}, not this one ({me})")]
    WrongReceiver {
        /// The sender id.
        sender: u16,
        /// The receiver it names.
        receiver: u16,
        /// This receiver's id.
        me: u16,
    },
    /// The datagram's session is not one this receiver holds: granted before it restarted
    /// (another epoch), replaced by a newer session of the same sender, or forgotten.
    #[error(
        "sender {sender}: no such session here ({reason:?}, epoch {epoch:016x}, grant {grant})"
    )]
    UnknownSession {
        /// The sender id.
        sender: u16,
        /// The epoch the datagram names.
        epoch: u64,
        /// The grant the datagram names.
        grant: u64,
        /// Why.
        reason: RefuseReason,
    },
    /// A `Welcome`, `Refused`, `CommandAck` or `TimeReply` that answers nothing this endpoint sent (a
    /// replay, a late duplicate, or an answer for an earlier run of this program).
    #[error("unexpected {kind:?} from sender {sender}: it answers nothing pending here")]
    UnexpectedReply {
        /// The sender id.
        sender: u16,
        /// Its kind.
        kind: Kind,
    },
    /// A session's sequence numbers are used up (after 2^64 - 1 datagrams: never in practice).
    #[error("session to receiver {receiver} has used its last sequence number")]
    SequenceExhausted {
        /// The receiver id.
        receiver: u16,
    },
    /// A key file does not hold 64 hex digits once whitespace is trimmed.
    #[error("link key must be 64 hex digits, found {len} characters")]
    BadKeyLength {
        /// Bytes left after trimming surrounding whitespace.
        len: usize,
    },
    /// A key file has a character that is not a hex digit.
    #[error("link key has a non-hex character at byte {offset}")]
    BadKeyDigit {
        /// Byte offset of the character in the text given to [`LinkKey::from_hex`].
        offset: usize,
    },
}

/// What the postcard decoder found wrong in an authenticated payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum DecodeFault {
    /// The payload ended inside the message.
    UnexpectedEnd,
    /// A varint is longer than its type allows or overflows it.
    BadVarint,
    /// A string is not valid UTF-8.
    BadUtf8,
    /// A value the message type rejects: an enum variant index out of range, or a list or
    /// string longer than its capacity.
    Invalid,
    /// Any other decoder error.
    Other,
}

impl fmt::Display for DecodeFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::UnexpectedEnd => "payload ends inside the message",
            Self::BadVarint => "bad varint",
            Self::BadUtf8 => "string is not UTF-8",
            Self::Invalid => "enum variant out of range, or list or string over capacity",
            Self::Other => "undecodable",
        })
    }
}

impl DecodeFault {
    fn from_postcard(e: &postcard::Error) -> Self {
        match e {
            postcard::Error::DeserializeUnexpectedEnd => Self::UnexpectedEnd,
            postcard::Error::DeserializeBadVarint => Self::BadVarint,
            postcard::Error::DeserializeBadUtf8 => Self::BadUtf8,
            postcard::Error::SerdeDeCustom | postcard::Error::DeserializeBadEnum => Self::Invalid,
            _ => Self::Other,
        }
    }
}

// ---------------------------------------------------------------------------
// Messages
// ---------------------------------------------------------------------------

/// One marker located by one ceiling camera.
///
/// The position is where the camera's ray through the marker meets the floor plane; the
/// receiver corrects it for the marker's height with eq. 8 of the ADIS paper, using
/// `camera_height_m` (H) and `camera_floor_point_m` (x3, y3).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MarkerFix {
    /// Id of the marker (a drone knows the ids it carries).
    pub marker_id: u16,
    /// When the camera frame was taken, host clock, microseconds.
    pub timestamp_us: u64,
    /// Position in the world frame, metres (on the floor plane, before height correction).
    pub position_world_m: [f32; 3],
    /// Velocity in the world frame, m/s.
    pub velocity_world_m_s: [f32; 3],
    /// Confidence of the detection, 0 (none) to 1.
    pub quality: f32,
    /// Id of the camera that saw the marker.
    pub camera_id: u16,
    /// Height of the camera above the floor, metres (H of the paper's eq. 8).
    pub camera_height_m: f32,
    /// The floor point under the camera, world frame, metres ((x3, y3) of eq. 8).
    pub camera_floor_point_m: [f32; 2],
}

/// Kind 1: the localization server's fixes of one camera cycle (several markers).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PositionFix {
    /// The markers seen, at most [`MAX_MARKERS`].
    pub markers: heapless::Vec<MarkerFix, MAX_MARKERS>,
}

/// Flight phase of a drone, as its onboard core sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub enum FlightPhase {
    /// On the ground, motors off.
    #[default]
    Landed,
    /// Taking off.
    TakingOff,
    /// Flying (hovering or under a controller).
    Flying,
    /// Landing.
    Landing,
    /// Motors cut by an emergency.
    Emergency,
}

/// The failsafe in force on a drone, if any.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub enum Failsafe {
    /// No failsafe: normal operation.
    #[default]
    None,
    /// Position fixes are stale: hovering in place.
    FixStaleHover,
    /// Position fixes are lost: landing.
    FixLostLanding,
    /// Navdata is stale: asking the drone for it again.
    NavdataStaleRerequest,
    /// Navdata is lost: landing.
    NavdataLostLanding,
    /// Battery low: landing.
    BatteryLowLanding,
    /// The running controller failed (bad output, overrun): hovering without it.
    ControllerFault,
}

/// A named value a controller publishes for the host.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DebugValue {
    /// Its name, at most [`MAX_PARAM_NAME`] bytes.
    pub name: heapless::String<MAX_PARAM_NAME>,
    /// Its value.
    pub value: f32,
}

/// Kind 2: the state of a drone, sent by its onboard firmware to the host.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Telemetry {
    /// Id of the drone.
    pub drone_id: u16,
    /// Drone clock, microseconds.
    pub time_us: u64,
    /// Flight phase.
    pub phase: FlightPhase,
    /// Failsafe in force.
    pub failsafe: Failsafe,
    /// Name of the running controller, empty if none.
    pub controller: heapless::String<MAX_CONTROLLER_NAME>,
    /// Height-corrected position, world frame, metres (NaN when unknown).
    pub position_world_m: [f32; 3],
    /// Velocity, world frame, m/s.
    pub velocity_world_m_s: [f32; 3],
    /// Attitude (roll, pitch, yaw), radians.
    pub attitude_rad: [f32; 3],
    /// Altitude above the floor, metres.
    pub altitude_m: f32,
    /// Battery charge, percent.
    pub battery_percent: f32,
    /// Age of the newest position fix, milliseconds (`u32::MAX` if none).
    pub fix_age_ms: u32,
    /// Position setpoint, world frame, metres.
    pub setpoint_world_m: [f32; 3],
    /// Yaw setpoint, radians.
    pub setpoint_yaw_rad: f32,
    /// Median control loop period, microseconds.
    pub loop_period_us_p50: u32,
    /// 99th percentile control loop period, microseconds.
    pub loop_period_us_p99: u32,
    /// Control loop iterations that overran their period, since start.
    pub loop_overruns: u32,
    /// Values the controller publishes, at most [`MAX_DEBUG_VALUES`].
    pub debug: heapless::Vec<DebugValue, MAX_DEBUG_VALUES>,
    /// The controllers this firmware has (what `start NAME` takes), at most
    /// [`MAX_CONTROLLERS`]; sent in every tenth telemetry message (and the first), empty in
    /// the others, so that a dashboard learns each drone's build from the drone itself.
    pub controllers: heapless::Vec<heapless::String<MAX_CONTROLLER_NAME>, MAX_CONTROLLERS>,
}

/// What a [`Command`] asks the onboard controller to do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Action {
    /// Take off.
    Takeoff,
    /// Land.
    Land,
    /// Cut the motors now.
    Emergency,
    /// Start the compiled-in controller of this name.
    StartController {
        /// Its name, at most [`MAX_CONTROLLER_NAME`] bytes.
        name: heapless::String<MAX_CONTROLLER_NAME>,
    },
    /// Stop the running controller (the drone hovers).
    StopController,
    /// Move the setpoint.
    SetSetpoint {
        /// Position, world frame, metres.
        position_world_m: [f32; 3],
        /// Yaw, radians.
        yaw_rad: f32,
    },
    /// Set a parameter of the running controller.
    SetParam {
        /// Its name, at most [`MAX_PARAM_NAME`] bytes.
        name: heapless::String<MAX_PARAM_NAME>,
        /// Its new value.
        value: f32,
    },
    /// Calibrate the horizontal plane (flat trim; only when landed).
    Trim,
}

/// Kind 3: a command from the host or the dashboard to a drone's onboard controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Id chosen by the sender; the [`CommandAck`] repeats it.
    pub id: u32,
    /// What to do.
    pub action: Action,
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum RejectReason {
    /// No compiled-in controller has that name.
    UnknownController,
    /// The running controller has no parameter of that name.
    UnknownParam,
    /// A value is out of range or not finite.
    BadValue,
    /// The action needs the drone on the ground.
    NotLanded,
    /// The action needs the drone in the air.
    NotFlying,
    /// Another action is still in progress.
    Busy,
    /// A set-point outside the drone's flight volume (or not finite): see docs/security.md.
    OutsideFlightVolume,
}

/// The outcome of a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum AckResult {
    /// Done, or under way.
    Ok,
    /// Refused, for this reason.
    Rejected(RejectReason),
}

/// Kind 4: a drone's answer to a [`Command`], sent back to the command's source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct CommandAck {
    /// The id of the command answered.
    pub id: u32,
    /// Its outcome.
    pub result: AckResult,
}

/// One marker seen by a remote camera node in one frame: its floor point (the node applied
/// its own calibration: undistortion and the floor homography, paper eq. 6) and the pixel.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FloorDetection {
    /// Colour class: index into the node's list of marker colours.
    pub colour: u8,
    /// Where the camera's ray through the marker meets the floor plane, world frame, metres
    /// (before height correction).
    pub position_floor_m: [f32; 2],
    /// The detected centroid, distorted pixel coordinates (u, v), px.
    pub pixel_px: [f32; 2],
}

/// Kind 5: what a remote camera node detected in one frame, sent to the localization server.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraDetections {
    /// Id of the camera (as the lab file names it).
    pub camera_id: u16,
    /// Frame counter of the node, from 0.
    pub frame_seq: u32,
    /// When the frame was captured, node clock, microseconds.
    pub timestamp_us: u64,
    /// Capture to send time on the node (detection included), microseconds.
    pub capture_to_send_us: u32,
    /// The capture time on the server's clock, as the node's clock estimate maps
    /// `timestamp_us` ([`clock::ClockFilter`]); `None` while the node has no estimate (the
    /// server then takes the arrival less `capture_to_send_us`).
    pub server_capture: Option<ServerCapture>,
    /// The markers seen, at most [`MAX_DETECTIONS`].
    pub detections: heapless::Vec<FloorDetection, MAX_DETECTIONS>,
}

/// A frame's capture time mapped onto the localization server's clock by a camera node's
/// clock estimate (docs/protocol/link.md, "Clocks").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct ServerCapture {
    /// The capture time, server time, microseconds.
    pub capture_us: u64,
    /// The estimate's error bound, microseconds: the true capture time on the server's clock
    /// is within `capture_us ± error_us` (given the clocks drift apart by at most
    /// [`clock::MAX_DRIFT_PPM`]).
    pub error_us: u32,
}

/// Kind 9: a camera node asks the server for its clock (an NTP-style exchange on the camera
/// link); the server answers with a [`TimeReply`] in the node's session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct TimeRequest {
    /// When the node sent it, node time, microseconds (t1).
    pub t1_us: u64,
}

/// Kind 10: the server's answer to a [`TimeRequest`]; its header repeats the request's
/// session and sequence number (an answer, as a `CommandAck`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct TimeReply {
    /// The request's `t1_us`, echoed (node time).
    pub t1_us: u64,
    /// When the request arrived, server time, microseconds (t2).
    pub t2_us: u64,
    /// When the reply left, server time, microseconds (t3).
    pub t3_us: u64,
}

/// Kind 6: asks the receiver for a session (sent before the first datagram to a receiver, and
/// again whenever the receiver refuses the session).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Hello {
    /// A fresh random number of the sender's: the `Welcome` repeats it.
    pub nonce: u64,
}

/// Kind 7: the receiver grants a session; the header's `epoch` and `grant` name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Welcome {
    /// The nonce of the `Hello` answered.
    pub nonce: u64,
}

/// Why a receiver refused a datagram's session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum RefuseReason {
    /// The session was granted in another epoch: the receiver has restarted since.
    OtherEpoch,
    /// The sender has a newer session here: this one is over.
    Superseded,
    /// The receiver no longer holds (or never granted) the session.
    Forgotten,
}

/// Kind 8: the receiver does not hold the session a datagram came in (the header's `epoch`,
/// `grant` and `seq` echo that datagram's); the sender asks for a new one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Refused {
    /// Why.
    pub reason: RefuseReason,
}

/// The kind byte of a datagram (offset 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Kind {
    /// [`PositionFix`].
    PositionFix = 1,
    /// [`Telemetry`].
    Telemetry = 2,
    /// [`Command`].
    Command = 3,
    /// [`CommandAck`].
    CommandAck = 4,
    /// [`CameraDetections`].
    CameraDetections = 5,
    /// [`Hello`].
    Hello = 6,
    /// [`Welcome`].
    Welcome = 7,
    /// [`Refused`].
    Refused = 8,
    /// [`TimeRequest`].
    TimeRequest = 9,
    /// [`TimeReply`].
    TimeReply = 10,
}

impl Kind {
    /// The kind of this byte, if it is one.
    pub const fn from_byte(byte: u8) -> Option<Self> {
        match byte {
            1 => Some(Self::PositionFix),
            2 => Some(Self::Telemetry),
            3 => Some(Self::Command),
            4 => Some(Self::CommandAck),
            5 => Some(Self::CameraDetections),
            6 => Some(Self::Hello),
            7 => Some(Self::Welcome),
            8 => Some(Self::Refused),
            9 => Some(Self::TimeRequest),
            10 => Some(Self::TimeReply),
            _ => None,
        }
    }

    /// Its byte.
    pub const fn byte(self) -> u8 {
        self as u8
    }
}

/// Any message of the link. Its postcard encoding starts with the variant index, `kind - 1`.
// A datagram's worth of markers lives inline: there is no allocator to box it.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// Kind 1.
    PositionFix(PositionFix),
    /// Kind 2.
    Telemetry(Telemetry),
    /// Kind 3.
    Command(Command),
    /// Kind 4.
    CommandAck(CommandAck),
    /// Kind 5.
    CameraDetections(CameraDetections),
    /// Kind 6.
    Hello(Hello),
    /// Kind 7.
    Welcome(Welcome),
    /// Kind 8.
    Refused(Refused),
    /// Kind 9.
    TimeRequest(TimeRequest),
    /// Kind 10.
    TimeReply(TimeReply),
}

impl Message {
    /// The kind byte this message travels with.
    pub const fn kind(&self) -> Kind {
        match self {
            Self::PositionFix(_) => Kind::PositionFix,
            Self::Telemetry(_) => Kind::Telemetry,
            Self::Command(_) => Kind::Command,
            Self::CommandAck(_) => Kind::CommandAck,
            Self::CameraDetections(_) => Kind::CameraDetections,
            Self::Hello(_) => Kind::Hello,
            Self::Welcome(_) => Kind::Welcome,
            Self::Refused(_) => Kind::Refused,
            Self::TimeRequest(_) => Kind::TimeRequest,
            Self::TimeReply(_) => Kind::TimeReply,
        }
    }

    /// Length of the whole sealed datagram (header, payload and MAC), in bytes.
    pub fn sealed_len(&self) -> usize {
        let size = postcard::ser_flavors::Size::default();
        let payload = postcard::serialize_with_flavor(self, size).unwrap_or(usize::MAX);
        payload.saturating_add(HEADER_LEN + MAC_LEN)
    }
}

impl From<PositionFix> for Message {
    fn from(m: PositionFix) -> Self {
        Self::PositionFix(m)
    }
}

impl From<Telemetry> for Message {
    fn from(m: Telemetry) -> Self {
        Self::Telemetry(m)
    }
}

impl From<Command> for Message {
    fn from(m: Command) -> Self {
        Self::Command(m)
    }
}

impl From<CommandAck> for Message {
    fn from(m: CommandAck) -> Self {
        Self::CommandAck(m)
    }
}

impl From<CameraDetections> for Message {
    fn from(m: CameraDetections) -> Self {
        Self::CameraDetections(m)
    }
}

// ---------------------------------------------------------------------------
// Key and MAC
// ---------------------------------------------------------------------------

/// The 32-byte pre-shared lab key.
///
/// Its `Debug` shows a 32-bit fingerprint ([`LinkKey::fingerprint`]), never the key. Datagram
/// MACs use a key derived from it ([`LinkKey::mac_key`]), so the lab key itself also keys
/// other things (the console's challenge) without one use helping an attack on another.
#[derive(Clone)]
pub struct LinkKey {
    lab: [u8; 32],
    mac: [u8; 32],
}

/// The BLAKE3 `derive_key` context of the datagram MAC key.
pub const MAC_KEY_CONTEXT: &str = "ADIS link v2 datagram MAC";

impl LinkKey {
    /// A key from its 32 bytes.
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        Self {
            lab: bytes,
            mac: blake3::derive_key(MAC_KEY_CONTEXT, &bytes),
        }
    }

    /// The 32 bytes of the lab key (to derive other keys from it).
    pub fn lab_bytes(&self) -> &[u8; 32] {
        &self.lab
    }

    /// The key of the datagram MAC: BLAKE3 `derive_key` with context [`MAC_KEY_CONTEXT`] of
    /// the lab key.
    pub fn mac_key(&self) -> &[u8; 32] {
        &self.mac
    }

    /// A key from the lab key file format: 64 hex digits (either case), surrounding whitespace
    /// (a trailing newline) allowed.
    pub fn from_hex(text: &str) -> Result<Self, LinkError> {
        let digits = text.trim();
        let lead = text.len().saturating_sub(text.trim_start().len());
        if digits.len() != 64 {
            return Err(LinkError::BadKeyLength { len: digits.len() });
        }
        let mut key = [0u8; 32];
        for (i, (byte, pair)) in key
            .iter_mut()
            .zip(digits.as_bytes().chunks_exact(2))
            .enumerate()
        {
            let at = lead + 2 * i;
            let (hi, lo) = match pair {
                [hi, lo] => (*hi, *lo),
                _ => return Err(LinkError::BadKeyLength { len: digits.len() }),
            };
            let hi = hex_value(hi).ok_or(LinkError::BadKeyDigit { offset: at })?;
            let lo = hex_value(lo).ok_or(LinkError::BadKeyDigit { offset: at + 1 })?;
            *byte = (hi << 4) | lo;
        }
        Ok(Self::from_bytes(key))
    }

    /// A 32-bit fingerprint of the key (BLAKE3 `derive_key` with context
    /// `"ADIS link v1 key fingerprint"`, first 4 bytes, big-endian): tells two keys apart in
    /// logs without revealing them.
    pub fn fingerprint(&self) -> u32 {
        let d = blake3::derive_key("ADIS link v1 key fingerprint", &self.lab);
        let (first, _) = d.split_first_chunk::<4>().unwrap_or((&[0; 4], &[]));
        u32::from_be_bytes(*first)
    }

    /// A key for another purpose, derived from this one with BLAKE3 `derive_key(context, key)`
    /// (the console's is `"ADIS console v1"`): it reveals nothing of the lab key and differs
    /// from the link's MAC key, so a secret of one use never serves another.
    pub fn derive_key(&self, context: &str) -> [u8; 32] {
        blake3::derive_key(context, &self.lab)
    }
}

impl fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "LinkKey(fingerprint {:08x})", self.fingerprint())
    }
}

fn hex_value(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

/// The MAC of `authenticated` (bytes `0..34+n` of a datagram): the BLAKE3 keyed hash with
/// the key's [`LinkKey::mac_key`], truncated to its first [`MAC_LEN`] bytes.
pub fn mac(key: &LinkKey, authenticated: &[u8]) -> [u8; MAC_LEN] {
    mac_parts(key, &[], authenticated)
}

fn mac_parts(key: &LinkKey, header: &[u8], payload: &[u8]) -> [u8; MAC_LEN] {
    let mut hasher = blake3::Hasher::new_keyed(&key.mac);
    hasher.update(header);
    hasher.update(payload);
    let mut out = [0u8; MAC_LEN];
    hasher.finalize_xof().fill(&mut out);
    out
}

/// Compares all 16 bytes, without an early exit.
fn macs_equal(a: &[u8; MAC_LEN], b: &[u8; MAC_LEN]) -> bool {
    let diff = core::hint::black_box(a)
        .iter()
        .zip(core::hint::black_box(b).iter())
        .fold(0u8, |acc, (x, y)| acc | (x ^ y));
    core::hint::black_box(diff) == 0
}

// ---------------------------------------------------------------------------
// Sealing and opening
// ---------------------------------------------------------------------------

/// A datagram's header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Header {
    /// Protocol version ([`VERSION`]).
    pub version: u8,
    /// Message kind.
    pub kind: Kind,
    /// Sender id.
    pub sender: u16,
    /// Receiver id ([`ANY_RECEIVER`] only in a `Hello` to a party of unknown id).
    pub receiver: u16,
    /// The receiver's epoch (a random number of each run of it) the session was granted in;
    /// 0 in a `Hello`.
    pub epoch: u64,
    /// The receiver's number of the session (from 1, per epoch); 0 in a `Hello`.
    pub grant: u64,
    /// Sequence number of the datagram in its session, from 1; 0 in a `Hello` and a
    /// `Welcome`. A `Refused` and a `CommandAck` repeat the one of the datagram they answer.
    pub seq: u64,
}

impl Header {
    /// A header of `kind` with these fields and the current [`VERSION`].
    pub const fn new(
        kind: Kind,
        sender: u16,
        receiver: u16,
        epoch: u64,
        grant: u64,
        seq: u64,
    ) -> Self {
        Self {
            version: VERSION,
            kind,
            sender,
            receiver,
            epoch,
            grant,
            seq,
        }
    }

    /// Its 34 bytes on the wire.
    pub fn to_bytes(&self) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        let parts: [&[u8]; 8] = [
            &MAGIC,
            &[self.version, self.kind.byte()],
            &self.sender.to_le_bytes(),
            &self.receiver.to_le_bytes(),
            &self.epoch.to_le_bytes(),
            &self.grant.to_le_bytes(),
            &self.seq.to_le_bytes(),
            &[],
        ];
        let mut at = 0;
        for p in parts {
            for (dst, src) in b.iter_mut().skip(at).zip(p) {
                *dst = *src;
            }
            at += p.len();
        }
        b
    }

    /// The receiver id of a datagram, read without checking anything (to route datagrams of a
    /// shared socket to their receiver before its MAC is checked there).
    pub fn peek_receiver(datagram: &[u8]) -> Option<u16> {
        match datagram.get(8..10) {
            Some(&[a, b]) => Some(u16::from_le_bytes([a, b])),
            _ => None,
        }
    }
}

fn u64_at(b: &[u8; HEADER_LEN], at: usize) -> u64 {
    let mut v = [0u8; 8];
    for (d, s) in v.iter_mut().zip(b.iter().skip(at)) {
        *d = *s;
    }
    u64::from_le_bytes(v)
}

/// Builds the datagram of `msg` with `header` (its `kind` and `version` are taken from `msg`
/// and [`VERSION`]) into `out`, and returns its length. A buffer of [`MAX_DATAGRAM`] bytes is
/// always large enough.
///
/// This is the bare datagram layer: [`session::Endpoint`] chooses the header.
pub fn seal(
    key: &LinkKey,
    header: &Header,
    msg: &Message,
    out: &mut [u8],
) -> Result<usize, LinkError> {
    let got = out.len();
    let too_small = || {
        let needed = msg.sealed_len();
        if needed > MAX_DATAGRAM {
            LinkError::TooLong {
                len: needed,
                max: MAX_DATAGRAM,
            }
        } else {
            LinkError::BufferTooSmall { needed, got }
        }
    };
    let (head, rest) = out
        .split_first_chunk_mut::<HEADER_LEN>()
        .ok_or_else(too_small)?;
    let room = rest.len().saturating_sub(MAC_LEN);
    let (payload_room, _) = rest.split_at_mut_checked(room).ok_or_else(too_small)?;
    let n = match postcard::to_slice(msg, payload_room) {
        Ok(p) => p.len(),
        Err(_) => return Err(too_small()),
    };
    let len = HEADER_LEN + n + MAC_LEN;
    if len > MAX_DATAGRAM {
        return Err(LinkError::TooLong {
            len,
            max: MAX_DATAGRAM,
        });
    }
    *head = Header {
        version: VERSION,
        kind: msg.kind(),
        ..*header
    }
    .to_bytes();
    let (payload, tail) = rest.split_at_mut_checked(n).ok_or_else(too_small)?;
    let (mac_out, _) = tail
        .split_first_chunk_mut::<MAC_LEN>()
        .ok_or_else(too_small)?;
    *mac_out = mac_parts(key, head, payload);
    Ok(len)
}

/// Checks and decodes one datagram.
///
/// In order: length ([`MIN_DATAGRAM`]..=[`MAX_DATAGRAM`]), magic, version, MAC (constant
/// time; nothing of the payload is decoded before it passes), kind byte, then a strict decode:
/// the payload must hold exactly one message, of the header's kind, canonically encoded.
///
/// This checks neither the receiver, the session nor replays: [`session::Endpoint::receive`]
/// does.
pub fn open(key: &LinkKey, datagram: &[u8]) -> Result<(Header, Message), LinkError> {
    let got = datagram.len();
    if got < MIN_DATAGRAM {
        return Err(LinkError::Truncated {
            needed: MIN_DATAGRAM,
            got,
        });
    }
    if got > MAX_DATAGRAM {
        return Err(LinkError::TooLong {
            len: got,
            max: MAX_DATAGRAM,
        });
    }
    let truncated = LinkError::Truncated {
        needed: MIN_DATAGRAM,
        got,
    };
    let (head, rest) = datagram
        .split_first_chunk::<HEADER_LEN>()
        .ok_or(truncated)?;
    let (payload, tag) = rest.split_last_chunk::<MAC_LEN>().ok_or(truncated)?;
    let [m0, m1, m2, m3, version, kind, s0, s1, r0, r1, ..] = *head;
    if [m0, m1, m2, m3] != MAGIC {
        return Err(LinkError::BadMagic {
            found: [m0, m1, m2, m3],
        });
    }
    if version != VERSION {
        return Err(LinkError::BadVersion { found: version });
    }
    let sender = u16::from_le_bytes([s0, s1]);
    if !macs_equal(&mac_parts(key, head, payload), tag) {
        return Err(LinkError::BadMac { sender });
    }
    let kind = Kind::from_byte(kind).ok_or(LinkError::UnknownKind { kind })?;
    let (msg, rest) =
        postcard::take_from_bytes::<Message>(payload).map_err(|e| LinkError::Malformed {
            kind,
            fault: DecodeFault::from_postcard(&e),
        })?;
    if msg.kind() != kind {
        return Err(LinkError::KindMismatch {
            header: kind.byte(),
            payload: msg.kind().byte(),
        });
    }
    if !rest.is_empty() {
        return Err(LinkError::TrailingBytes { count: rest.len() });
    }
    let mut canonical = [0u8; MAX_PAYLOAD];
    match postcard::to_slice(&msg, &mut canonical) {
        Ok(bytes) if *bytes == *payload => {}
        _ => return Err(LinkError::NonCanonical),
    }
    Ok((
        Header {
            version,
            kind,
            sender,
            receiver: u16::from_le_bytes([r0, r1]),
            epoch: u64_at(head, 10),
            grant: u64_at(head, 18),
            seq: u64_at(head, 26),
        },
        msg,
    ))
}

/// Why a lab key file gave no key ([`LinkKey::from_file`]).
#[cfg(feature = "std")]
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum KeyFileError {
    /// The file could not be read.
    #[error("cannot read the lab key {}: {error}", path.display())]
    Read {
        /// The key file.
        path: std::path::PathBuf,
        /// The operating system's reason.
        error: std::io::Error,
    },
    /// The file does not hold a key.
    #[error("lab key {}: {error} (64 hex digits expected)", path.display())]
    Invalid {
        /// The key file.
        path: std::path::PathBuf,
        /// What is wrong with its text.
        error: LinkError,
    },
    /// Not a regular file (a directory, a FIFO, a device such as `/dev/urandom`): never read.
    #[error("lab key {}: not a regular file ({kind}): give a file of 64 hex digits", path.display())]
    NotAFile {
        /// The key file.
        path: std::path::PathBuf,
        /// What it is.
        kind: &'static str,
    },
    /// Longer than [`MAX_KEY_FILE_BYTES`]: not a key file (read no further).
    #[error("lab key {}: more than {max} bytes: not a key file (64 hex digits expected)", path.display())]
    TooLarge {
        /// The key file.
        path: std::path::PathBuf,
        /// The limit, bytes.
        max: usize,
    },
}

/// The most a lab key file may hold: 64 hex digits and generous whitespace.
#[cfg(feature = "std")]
pub const MAX_KEY_FILE_BYTES: usize = 256;

#[cfg(feature = "std")]
impl KeyFileError {
    /// The key file.
    pub fn path(&self) -> &std::path::Path {
        match self {
            KeyFileError::Read { path, .. }
            | KeyFileError::Invalid { path, .. }
            | KeyFileError::NotAFile { path, .. }
            | KeyFileError::TooLarge { path, .. } => path,
        }
    }

    /// Why, without the path (for errors that name the file themselves).
    pub fn reason(&self) -> std::string::String {
        use std::string::ToString;
        match self {
            KeyFileError::Read { error, .. } => error.to_string(),
            KeyFileError::Invalid { error, .. } => {
                std::format!("{error} (64 hex digits expected)")
            }
            KeyFileError::NotAFile { kind, .. } => {
                std::format!("not a regular file ({kind}): give a file of 64 hex digits")
            }
            KeyFileError::TooLarge { max, .. } => {
                std::format!("more than {max} bytes: not a key file (64 hex digits expected)")
            }
        }
    }
}

#[cfg(feature = "std")]
impl LinkKey {
    /// The key in a lab key file (64 hex digits, surrounding whitespace allowed): the one
    /// loader every ADIS program uses.
    ///
    /// Never blocks and reads at most [`MAX_KEY_FILE_BYTES`] (+1, to tell a longer file): a
    /// path that is not a regular file (a directory, a FIFO, `/dev/urandom`, a socket) is
    /// refused before it is read ([`KeyFileError::NotAFile`]; on Linux it is opened
    /// `O_NONBLOCK`, so a FIFO swapped in after the check cannot block either), a longer file
    /// is [`KeyFileError::TooLarge`]. A key file readable by group or others (mode `& 0o044`)
    /// is loaded with a warning on stderr naming the file and `chmod 600` (refusing it would
    /// stop labs whose key a shared account reads on purpose; docs/security.md).
    pub fn from_file(path: &std::path::Path) -> Result<LinkKey, KeyFileError> {
        use std::io::Read;
        let read_err = |error| KeyFileError::Read {
            path: path.to_path_buf(),
            error,
        };
        let not_a_file = |t: std::fs::FileType| {
            #[cfg(unix)]
            use std::os::unix::fs::FileTypeExt;
            let kind = if t.is_dir() {
                "a directory"
            } else {
                #[cfg(unix)]
                {
                    if t.is_fifo() {
                        "a FIFO"
                    } else if t.is_char_device() {
                        "a character device"
                    } else if t.is_block_device() {
                        "a block device"
                    } else if t.is_socket() {
                        "a socket"
                    } else {
                        "not a file"
                    }
                }
                #[cfg(not(unix))]
                "not a file"
            };
            KeyFileError::NotAFile {
                path: path.to_path_buf(),
                kind,
            }
        };
        // Before opening: opening a FIFO for reading blocks until a writer comes.
        let before = std::fs::metadata(path).map_err(read_err)?;
        if !before.file_type().is_file() {
            return Err(not_a_file(before.file_type()));
        }
        let mut open = std::fs::OpenOptions::new();
        open.read(true);
        // O_NONBLOCK, where its value is the generic one (x86, ARM, RISC-V): no wait on a
        // FIFO that replaced the file since the check; no effect on a regular file.
        #[cfg(all(
            target_os = "linux",
            any(
                target_arch = "x86",
                target_arch = "x86_64",
                target_arch = "arm",
                target_arch = "aarch64",
                target_arch = "riscv64"
            )
        ))]
        {
            use std::os::unix::fs::OpenOptionsExt;
            open.custom_flags(0o4000);
        }
        let f = open.open(path).map_err(read_err)?;
        let meta = f.metadata().map_err(read_err)?;
        if !meta.file_type().is_file() {
            return Err(not_a_file(meta.file_type()));
        }
        let mut bytes = std::vec::Vec::with_capacity(MAX_KEY_FILE_BYTES + 1);
        f.take(MAX_KEY_FILE_BYTES as u64 + 1)
            .read_to_end(&mut bytes)
            .map_err(read_err)?;
        if bytes.len() > MAX_KEY_FILE_BYTES {
            return Err(KeyFileError::TooLarge {
                path: path.to_path_buf(),
                max: MAX_KEY_FILE_BYTES,
            });
        }
        let text = std::string::String::from_utf8(bytes).map_err(|_| {
            read_err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                "stream did not contain valid UTF-8",
            ))
        })?;
        let key = LinkKey::from_hex(&text).map_err(|error| KeyFileError::Invalid {
            path: path.to_path_buf(),
            error,
        })?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = meta.permissions().mode() & 0o777;
            if mode & 0o044 != 0 {
                std::eprintln!(
                    "warning: the lab key {} is readable by {} (mode {mode:03o}): chmod 600 {}",
                    path.display(),
                    if mode & 0o004 != 0 {
                        "every user"
                    } else {
                        "its group"
                    },
                    path.display()
                );
            }
        }
        Ok(key)
    }
}

/// 32 bytes from the operating system's random source (`/dev/urandom`): the seed of a
/// [`session::Endpoint`] (its epoch and its `Hello` nonces).
#[cfg(feature = "std")]
pub fn os_seed() -> std::io::Result<[u8; 32]> {
    use std::io::Read;
    let mut seed = [0u8; 32];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut seed)?;
    Ok(seed)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::format;
    use std::string::String;
    use std::vec::Vec;

    fn key() -> LinkKey {
        let mut k = [0u8; 32];
        for (i, b) in k.iter_mut().enumerate() {
            *b = i as u8;
        }
        LinkKey::from_bytes(k)
    }

    fn hs<const N: usize>(s: &str) -> heapless::String<N> {
        heapless::String::try_from(s).unwrap()
    }

    /// The documented test vector's message (docs/protocol/link.md).
    fn vector_fix() -> Message {
        let mut markers = heapless::Vec::new();
        markers
            .push(MarkerFix {
                marker_id: 7,
                timestamp_us: 1_000_000,
                position_world_m: [1.5, -2.25, 0.0],
                velocity_world_m_s: [0.5, 0.0, -0.125],
                quality: 0.875,
                camera_id: 2,
                camera_height_m: 3.0,
                camera_floor_point_m: [1.0, 2.0],
            })
            .unwrap();
        Message::PositionFix(PositionFix { markers })
    }

    const VECTOR_HEX: &str = "41444953020101000700080706050403020103000000000000002a00000000000000000107c0843d0000c03f000010c0000000000000003f00000000000000be0000603f02000040400000803f00000040b03289cdcb777fecc96ea3fcf4cfebec";

    fn full_fix() -> Message {
        let mut markers = heapless::Vec::new();
        for i in 0..MAX_MARKERS as u16 {
            markers
                .push(MarkerFix {
                    marker_id: u16::MAX - i,
                    timestamp_us: u64::MAX - u64::from(i),
                    position_world_m: [f32::MAX, f32::MIN, f32::NAN],
                    velocity_world_m_s: [-0.0, f32::INFINITY, 1e-40],
                    quality: 1.0,
                    camera_id: u16::MAX,
                    camera_height_m: 3.1,
                    camera_floor_point_m: [-1.0, 1.0],
                })
                .unwrap();
        }
        Message::PositionFix(PositionFix { markers })
    }

    fn full_telemetry() -> Message {
        let mut debug = heapless::Vec::new();
        for i in 0..MAX_DEBUG_VALUES {
            debug
                .push(DebugValue {
                    name: hs(&format!("debug_value_{i:04}")),
                    value: i as f32,
                })
                .unwrap();
        }
        Message::Telemetry(Telemetry {
            drone_id: u16::MAX,
            time_us: u64::MAX,
            phase: FlightPhase::Emergency,
            failsafe: Failsafe::ControllerFault,
            controller: hs("abcdefghijklmnopqrstuvwx"),
            position_world_m: [1.0, 2.0, 3.0],
            velocity_world_m_s: [0.1, 0.2, 0.3],
            attitude_rad: [0.01, -0.02, 3.0],
            altitude_m: 1.2,
            battery_percent: 87.5,
            fix_age_ms: u32::MAX,
            setpoint_world_m: [0.0, 0.0, 1.0],
            setpoint_yaw_rad: -1.5,
            loop_period_us_p50: u32::MAX,
            loop_period_us_p99: u32::MAX,
            loop_overruns: u32::MAX,
            debug,
            controllers: (0..MAX_CONTROLLERS)
                .map(|i| hs(&format!("controller_name_{i:08}")))
                .collect(),
        })
    }

    fn all_actions() -> Vec<Action> {
        std::vec![
            Action::Takeoff,
            Action::Land,
            Action::Emergency,
            Action::StartController {
                name: hs("abcdefghijklmnopqrstuvwx"),
            },
            Action::StopController,
            Action::SetSetpoint {
                position_world_m: [1.0, -1.0, 1.5],
                yaw_rad: 0.5,
            },
            Action::SetParam {
                name: hs("kp_xy_0123456789"),
                value: 0.25,
            },
            Action::Trim,
        ]
    }

    fn full_detections() -> Message {
        let mut detections = heapless::Vec::new();
        for i in 0..MAX_DETECTIONS {
            detections
                .push(FloorDetection {
                    colour: u8::MAX - i as u8,
                    position_floor_m: [i as f32 * 0.25, -1.5],
                    pixel_px: [639.5, 0.5 + i as f32],
                })
                .unwrap();
        }
        Message::CameraDetections(CameraDetections {
            camera_id: u16::MAX,
            frame_seq: u32::MAX,
            timestamp_us: u64::MAX,
            capture_to_send_us: u32::MAX,
            server_capture: Some(ServerCapture {
                capture_us: u64::MAX,
                error_us: u32::MAX,
            }),
            detections,
        })
    }

    fn samples() -> Vec<Message> {
        let mut v = std::vec![
            Message::Hello(Hello { nonce: u64::MAX }),
            Message::Welcome(Welcome { nonce: 0 }),
            Message::Refused(Refused {
                reason: RefuseReason::Superseded
            }),
            Message::PositionFix(PositionFix::default()),
            vector_fix(),
            full_fix(),
            Message::CameraDetections(CameraDetections::default()),
            full_detections(),
            Message::Telemetry(Telemetry::default()),
            full_telemetry(),
            Message::TimeRequest(TimeRequest { t1_us: u64::MAX }),
            Message::TimeRequest(TimeRequest::default()),
            Message::TimeReply(TimeReply {
                t1_us: u64::MAX,
                t2_us: 1,
                t3_us: u64::MAX,
            }),
            Message::TimeReply(TimeReply::default()),
        ];
        for (i, action) in all_actions().into_iter().enumerate() {
            v.push(Message::Command(Command {
                id: u32::MAX - i as u32,
                action,
            }));
        }
        let reasons = [
            RejectReason::UnknownController,
            RejectReason::UnknownParam,
            RejectReason::BadValue,
            RejectReason::NotLanded,
            RejectReason::NotFlying,
            RejectReason::Busy,
        ];
        v.push(Message::CommandAck(CommandAck {
            id: 0,
            result: AckResult::Ok,
        }));
        for (i, r) in reasons.into_iter().enumerate() {
            v.push(Message::CommandAck(CommandAck {
                id: 1000 + i as u32,
                result: AckResult::Rejected(r),
            }));
        }
        v
    }

    /// The header the tests seal with (its kind is the message's).
    fn test_header() -> Header {
        Header::new(
            Kind::PositionFix,
            0x0102,
            0x0a0b,
            0x1112_1314_1516_1718,
            0x2122_2324_2526_2728,
            0x3132_3334_3536_3738,
        )
    }

    fn sealed(msg: &Message) -> Vec<u8> {
        let mut out = [0u8; MAX_DATAGRAM];
        let n = seal(&key(), &test_header(), msg, &mut out).unwrap();
        out[..n].to_vec()
    }

    fn vector_header() -> Header {
        Header::new(Kind::PositionFix, 1, 7, 0x0102_0304_0506_0708, 3, 42)
    }

    /// Rewrites the MAC of a (modified) datagram so that only the decoder can reject it.
    fn remac(d: &mut [u8]) {
        let n = d.len() - MAC_LEN;
        let m = mac(&key(), &d[..n]);
        d[n..].copy_from_slice(&m);
    }

    /// A datagram with `payload` and a valid MAC.
    fn forge(kind: u8, payload: &[u8]) -> Vec<u8> {
        let mut d = test_header().to_bytes().to_vec();
        d[5] = kind;
        d.extend_from_slice(payload);
        d.extend_from_slice(&[0; MAC_LEN]);
        remac(&mut d);
        d
    }

    fn bits_eq(a: &Message, b: &Message) -> bool {
        // The encoding is canonical and keeps every float bit: equal bytes, equal messages.
        let mut x = [0u8; MAX_PAYLOAD];
        let mut y = [0u8; MAX_PAYLOAD];
        postcard::to_slice(a, &mut x).unwrap() == postcard::to_slice(b, &mut y).unwrap()
    }

    #[test]
    fn header_bytes_are_exact() {
        let d = sealed(&Message::CommandAck(CommandAck {
            id: 5,
            result: AckResult::Ok,
        }));
        assert_eq!(
            d[..HEADER_LEN],
            [
                b'A', b'D', b'I', b'S', 2, 4, 0x02, 0x01, 0x0b, 0x0a, 0x18, 0x17, 0x16, 0x15, 0x14,
                0x13, 0x12, 0x11, 0x28, 0x27, 0x26, 0x25, 0x24, 0x23, 0x22, 0x21, 0x38, 0x37, 0x36,
                0x35, 0x34, 0x33, 0x32, 0x31
            ]
        );
        assert_eq!(Header::peek_receiver(&d), Some(0x0a0b));
        // Payload: variant index 3 (kind - 1), id 5, AckResult::Ok.
        assert_eq!(d[HEADER_LEN..d.len() - MAC_LEN], [3, 5, 0]);
        assert_eq!(d.len(), HEADER_LEN + 3 + MAC_LEN);
        for (msg, kind) in [
            (Message::PositionFix(PositionFix::default()), 1u8),
            (Message::Telemetry(Telemetry::default()), 2),
            (
                Message::Command(Command {
                    id: 1,
                    action: Action::Land,
                }),
                3,
            ),
            (Message::CameraDetections(CameraDetections::default()), 5),
            (Message::Hello(Hello { nonce: 1 }), 6),
            (Message::Welcome(Welcome { nonce: 1 }), 7),
            (
                Message::Refused(Refused {
                    reason: RefuseReason::OtherEpoch,
                }),
                8,
            ),
            (Message::TimeRequest(TimeRequest::default()), 9),
            (Message::TimeReply(TimeReply::default()), 10),
        ] {
            let d = sealed(&msg);
            assert_eq!(d[5], kind);
            assert_eq!(
                d[HEADER_LEN],
                kind - 1,
                "payload starts with the variant index"
            );
            assert_eq!(msg.kind().byte(), kind);
        }
    }

    #[test]
    fn every_kind_round_trips() {
        for msg in samples() {
            let d = sealed(&msg);
            assert_eq!(d.len(), msg.sealed_len());
            let (h, back) = open(&key(), &d).unwrap();
            assert_eq!(
                h,
                Header {
                    kind: msg.kind(),
                    ..test_header()
                }
            );
            assert!(bits_eq(&msg, &back), "{msg:?} came back as {back:?}");
            if !matches!(msg, Message::PositionFix(ref p) if !p.markers.is_empty() && p.markers[0].marker_id == u16::MAX)
            {
                assert_eq!(back, msg);
            }
            assert_eq!(sealed(&back), d, "seal(open(d)) == d");
        }
    }

    #[test]
    fn largest_messages_fit_and_smallest_is_min_datagram() {
        let fix = full_fix();
        let tel = full_telemetry();
        assert!(fix.sealed_len() <= MAX_DATAGRAM, "{}", fix.sealed_len());
        assert!(tel.sealed_len() <= MAX_DATAGRAM, "{}", tel.sealed_len());
        // Every marker at its longest: 3 + 10 + 12 + 12 + 4 + 3 + 4 + 8 = 56 bytes.
        assert_eq!(fix.sealed_len(), HEADER_LEN + 1 + 1 + 24 * 56 + MAC_LEN);
        // The largest of the other kinds (docs/protocol/link.md).
        assert_eq!(tel.sealed_len(), HEADER_LEN + 859 + MAC_LEN);
        let longest = |action| {
            Message::Command(Command {
                id: u32::MAX,
                action,
            })
            .sealed_len()
        };
        let cmd = all_actions().into_iter().map(longest).max().unwrap();
        assert_eq!(cmd, HEADER_LEN + 32 + MAC_LEN);
        let ack = Message::CommandAck(CommandAck {
            id: u32::MAX,
            result: AckResult::Rejected(RejectReason::Busy),
        });
        assert_eq!(ack.sealed_len(), HEADER_LEN + 8 + MAC_LEN);
        // Kind 5 at its longest: 1 + 3 + 5 + 10 + 5 + (1 + 10 + 5) + 1 + 64 * (1 + 8 + 8)
        // = 1129 bytes.
        let det = full_detections();
        assert_eq!(det.sealed_len(), HEADER_LEN + 1129 + MAC_LEN);
        // Kinds 9 and 10 at their longest: 1 + 10 and 1 + 3 * 10 bytes.
        let reply = Message::TimeReply(TimeReply {
            t1_us: u64::MAX,
            t2_us: u64::MAX,
            t3_us: u64::MAX,
        });
        assert_eq!(reply.sealed_len(), HEADER_LEN + 31 + MAC_LEN);
        let request = Message::TimeRequest(TimeRequest { t1_us: u64::MAX });
        assert_eq!(request.sealed_len(), HEADER_LEN + 11 + MAC_LEN);
        assert!(det.sealed_len() <= MAX_DATAGRAM);
        for msg in samples() {
            assert!(msg.sealed_len() >= MIN_DATAGRAM);
        }
        assert_eq!(
            Message::PositionFix(PositionFix::default()).sealed_len(),
            MIN_DATAGRAM
        );
    }

    #[test]
    fn documented_camera_detections_payload() {
        let mut detections = heapless::Vec::new();
        detections
            .push(FloorDetection {
                colour: 1,
                position_floor_m: [1.5, -2.25],
                pixel_px: [320.0, 240.5],
            })
            .unwrap();
        let d = sealed(&Message::CameraDetections(CameraDetections {
            camera_id: 5,
            frame_seq: 300,
            timestamp_us: 1000,
            capture_to_send_us: 700,
            server_capture: None,
            detections: detections.clone(),
        }));
        assert_eq!(d[5], 5);
        assert_eq!(
            d[HEADER_LEN..d.len() - MAC_LEN],
            [
                0x04, 0x05, 0xac, 0x02, 0xe8, 0x07, 0xbc, 0x05, 0x00, 0x01, 0x01, 0x00, 0x00, 0xc0,
                0x3f, 0x00, 0x00, 0x10, 0xc0, 0x00, 0x00, 0xa0, 0x43, 0x00, 0x80, 0x70, 0x43
            ]
        );
        // The same frame with its capture time mapped to server time 5 000 000 µs, ± 400 µs.
        let d = sealed(&Message::CameraDetections(CameraDetections {
            camera_id: 5,
            frame_seq: 300,
            timestamp_us: 1000,
            capture_to_send_us: 700,
            server_capture: Some(ServerCapture {
                capture_us: 5_000_000,
                error_us: 400,
            }),
            detections,
        }));
        assert_eq!(
            d[HEADER_LEN..HEADER_LEN + 16],
            [
                0x04, 0x05, 0xac, 0x02, 0xe8, 0x07, 0xbc, 0x05, 0x01, 0xc0, 0x96, 0xb1, 0x02, 0x90,
                0x03, 0x01
            ]
        );
    }

    #[test]
    fn documented_time_payloads() {
        let d = sealed(&Message::TimeRequest(TimeRequest { t1_us: 1000 }));
        assert_eq!(d[5], 9);
        assert_eq!(d[HEADER_LEN..d.len() - MAC_LEN], [0x08, 0xe8, 0x07]);
        let d = sealed(&Message::TimeReply(TimeReply {
            t1_us: 1000,
            t2_us: 5_000_000,
            t3_us: 5_000_010,
        }));
        assert_eq!(d[5], 10);
        assert_eq!(
            d[HEADER_LEN..d.len() - MAC_LEN],
            [0x09, 0xe8, 0x07, 0xc0, 0x96, 0xb1, 0x02, 0xca, 0x96, 0xb1, 0x02]
        );
    }

    #[test]
    fn documented_command_payload() {
        let d = sealed(&Message::Command(Command {
            id: 300,
            action: Action::SetParam {
                name: hs("kp"),
                value: 0.5,
            },
        }));
        assert_eq!(
            d[HEADER_LEN..d.len() - MAC_LEN],
            [0x02, 0xac, 0x02, 0x06, 0x02, 0x6b, 0x70, 0x00, 0x00, 0x00, 0x3f]
        );
    }

    #[test]
    fn every_flipped_bit_is_rejected() {
        for msg in [vector_fix(), full_telemetry()] {
            let d = sealed(&msg);
            for i in 0..d.len() {
                for bit in 0..8 {
                    let mut m = d.clone();
                    m[i] ^= 1 << bit;
                    let e = open(&key(), &m).unwrap_err();
                    match i {
                        0..=3 => assert!(matches!(e, LinkError::BadMagic { .. }), "{i}: {e}"),
                        4 => assert_eq!(
                            e,
                            LinkError::BadVersion {
                                found: 2 ^ (1 << bit)
                            }
                        ),
                        _ => assert!(matches!(e, LinkError::BadMac { .. }), "{i}: {e}"),
                    }
                }
            }
        }
    }

    #[test]
    fn wrong_key_is_bad_mac() {
        let d = sealed(&vector_fix());
        let mut other = [0u8; 32];
        other[31] = 1;
        assert_eq!(
            open(&LinkKey::from_bytes(other), &d),
            Err(LinkError::BadMac { sender: 0x0102 })
        );
    }

    #[test]
    fn short_and_long_datagrams() {
        let d = sealed(&vector_fix());
        for n in 0..MIN_DATAGRAM {
            assert_eq!(
                open(&key(), &d[..n]),
                Err(LinkError::Truncated {
                    needed: MIN_DATAGRAM,
                    got: n
                })
            );
        }
        // Longer truncations lose the end of the MAC: indistinguishable from damage.
        for n in MIN_DATAGRAM..d.len() {
            assert!(matches!(
                open(&key(), &d[..n]),
                Err(LinkError::BadMac { .. })
            ));
        }
        let mut long = d.clone();
        long.resize(MAX_DATAGRAM + 1, 0);
        assert_eq!(
            open(&key(), &long),
            Err(LinkError::TooLong {
                len: MAX_DATAGRAM + 1,
                max: MAX_DATAGRAM
            })
        );
    }

    #[test]
    fn kind_byte_must_match_payload() {
        let mut d = sealed(&vector_fix());
        d[5] = Kind::Telemetry.byte();
        remac(&mut d);
        assert_eq!(
            open(&key(), &d),
            Err(LinkError::KindMismatch {
                header: 2,
                payload: 1
            })
        );
        // An ack's payload would decode as a command if read by the header's kind alone.
        let mut d = sealed(&Message::CommandAck(CommandAck {
            id: 9,
            result: AckResult::Ok,
        }));
        d[5] = Kind::Command.byte();
        remac(&mut d);
        assert_eq!(
            open(&key(), &d),
            Err(LinkError::KindMismatch {
                header: 3,
                payload: 4
            })
        );
        for kind in [0u8, 11, 255] {
            let mut d = sealed(&vector_fix());
            d[5] = kind;
            remac(&mut d);
            assert_eq!(open(&key(), &d), Err(LinkError::UnknownKind { kind }));
        }
    }

    #[test]
    fn strict_payload_decoding() {
        // Trailing byte after an ack.
        assert_eq!(
            open(&key(), &forge(4, &[3, 5, 0, 0])),
            Err(LinkError::TrailingBytes { count: 1 })
        );
        // Over-long varint for id 5.
        assert_eq!(
            open(&key(), &forge(4, &[3, 0x85, 0x00, 0])),
            Err(LinkError::NonCanonical)
        );
        let malformed = |kind: u8, payload: &[u8]| match open(&key(), &forge(kind, payload)) {
            Err(LinkError::Malformed { fault, .. }) => fault,
            other => panic!("{payload:?}: {other:?}"),
        };
        // Message variant 10 does not exist; AckResult variant 2 neither; RejectReason 7 neither.
        assert_eq!(malformed(4, &[10, 0]), DecodeFault::Invalid);
        // 65 detections are over the capacity of 64.
        let mut over = std::vec![4u8, 1, 0, 0, 0, 0, 65];
        over.resize(over.len() + 65 * 17, 0);
        assert_eq!(malformed(5, &over), DecodeFault::Invalid);
        assert_eq!(malformed(4, &[3, 5, 2]), DecodeFault::Invalid);
        assert_eq!(malformed(4, &[3, 5, 1, 7]), DecodeFault::Invalid);
        // Payload ends inside the message.
        assert_eq!(malformed(4, &[3, 5]), DecodeFault::UnexpectedEnd);
        assert_eq!(malformed(1, &[0, 1]), DecodeFault::UnexpectedEnd);
        // 25 markers, over the capacity of 24.
        let mut many = std::vec![0u8, 25];
        many.extend(core::iter::repeat_n(0u8, 25 * 43));
        assert_eq!(malformed(1, &many), DecodeFault::Invalid);
        // A marker id (u16) varint over 65535 (0xff 0xff 0x04), and a 6-byte u32 varint.
        assert_eq!(
            malformed(1, &[0, 1, 0xff, 0xff, 0x04]),
            DecodeFault::BadVarint
        );
        assert_eq!(
            malformed(4, &[3, 0x80, 0x80, 0x80, 0x80, 0x80, 0x00, 0]),
            DecodeFault::BadVarint
        );
        // StartController with a name that is not UTF-8, and one over 24 bytes.
        assert_eq!(malformed(3, &[2, 1, 3, 1, 0xff]), DecodeFault::BadUtf8);
        let mut long = std::vec![2u8, 1, 3, 25];
        long.extend_from_slice(&[b'a'; 25]);
        assert_eq!(malformed(3, &long), DecodeFault::Invalid);
        // And the canonical forms of the above open.
        assert!(open(&key(), &forge(4, &[3, 5, 1, 5])).is_ok());
        assert!(open(&key(), &forge(3, &[2, 0xff, 0xff, 0x03, 1])).is_ok());
    }

    #[test]
    fn seal_into_small_buffers() {
        let msg = vector_fix();
        let need = msg.sealed_len();
        let mut buf = std::vec![0u8; need];
        assert_eq!(seal(&key(), &vector_header(), &msg, &mut buf), Ok(need));
        for n in 0..need {
            let mut small = std::vec![0u8; n];
            assert_eq!(
                seal(&key(), &vector_header(), &msg, &mut small),
                Err(LinkError::BufferTooSmall {
                    needed: need,
                    got: n
                })
            );
        }
    }

    #[test]
    fn mac_known_answer() {
        let d = sealed(&full_telemetry());
        let n = d.len() - MAC_LEN;
        let lab: [u8; 32] = core::array::from_fn(|i| i as u8);
        let mut keyed = blake3::Hasher::new_keyed(&blake3::derive_key(MAC_KEY_CONTEXT, &lab));
        keyed.update(&d[..n]);
        let full = keyed.finalize();
        assert_eq!(d[n..], full.as_bytes()[..MAC_LEN]);
        assert_eq!(mac(&key(), &d[..n]), d[n..]);
    }

    #[test]
    fn documented_test_vector() {
        let mut out = [0u8; MAX_DATAGRAM];
        let n = seal(&key(), &vector_header(), &vector_fix(), &mut out).unwrap();
        let hex: String = out[..n].iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, VECTOR_HEX);
    }

    #[test]
    #[cfg(feature = "std")]
    fn link_key_from_file() {
        let dir = std::env::temp_dir().join(std::format!("adis-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.key");
        std::fs::write(&good, std::format!("{}\n", "aB".repeat(32))).unwrap();
        assert_eq!(
            LinkKey::from_file(&good).unwrap().fingerprint(),
            LinkKey::from_bytes([0xab; 32]).fingerprint()
        );
        let bad = dir.join("bad.key");
        std::fs::write(&bad, "abcd\n").unwrap();
        let e = LinkKey::from_file(&bad).unwrap_err();
        assert!(matches!(
            e,
            KeyFileError::Invalid {
                error: LinkError::BadKeyLength { len: 4 },
                ..
            }
        ));
        assert!(std::format!("{e}").starts_with("lab key "), "{e}");
        assert_eq!(e.path(), bad.as_path());
        let missing = dir.join("missing.key");
        let e = LinkKey::from_file(&missing).unwrap_err();
        assert!(matches!(e, KeyFileError::Read { .. }), "{e}");
        assert!(
            std::format!("{e}").contains("cannot read the lab key"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn link_key_from_hex() {
        let hex = "000102030405060708090a0b0c0d0e0f101112131415161718191A1B1C1D1E1F";
        let k = LinkKey::from_hex(&format!("  {hex}\n")).unwrap();
        assert_eq!(k.lab_bytes(), key().lab_bytes());
        assert!(matches!(
            LinkKey::from_hex(" \n"),
            Err(LinkError::BadKeyLength { len: 0 })
        ));
        assert!(matches!(
            LinkKey::from_hex(&hex[..62]),
            Err(LinkError::BadKeyLength { len: 62 })
        ));
        assert!(matches!(
            LinkKey::from_hex(&format!("{hex}00")),
            Err(LinkError::BadKeyLength { len: 66 })
        ));
        let mut bad = String::from(hex);
        bad.replace_range(10..11, "g");
        assert!(matches!(
            LinkKey::from_hex(&format!("\t{bad}")),
            Err(LinkError::BadKeyDigit { offset: 11 })
        ));
        let inner = format!("{} {}", &hex[..31], &hex[32..]);
        assert!(matches!(
            LinkKey::from_hex(&inner),
            Err(LinkError::BadKeyDigit { offset: 31 })
        ));
        let multibyte = format!("é{}", &hex[2..]);
        assert!(matches!(
            LinkKey::from_hex(&multibyte),
            Err(LinkError::BadKeyDigit { offset: 0 })
        ));
    }

    #[test]
    fn link_key_debug_hides_the_key() {
        let k = key();
        let shown = format!("{k:?}");
        assert_eq!(
            shown,
            format!("LinkKey(fingerprint {:08x})", k.fingerprint())
        );
        let hex: String = k.lab_bytes().iter().map(|b| format!("{b:02x}")).collect();
        for w in 0..=(64 - 8) {
            assert!(!shown.contains(&hex[w..w + 8]), "{shown}");
        }
        assert_ne!(LinkKey::from_bytes([0; 32]).fingerprint(), k.fingerprint());
    }

    #[test]
    fn errors_display() {
        let e = LinkError::Malformed {
            kind: Kind::Command,
            fault: DecodeFault::BadUtf8,
        };
        assert_eq!(
            format!("{e}"),
            "malformed Command payload: string is not UTF-8"
        );
        let e = LinkError::BadMagic { found: *b"ADIZ" };
        assert_eq!(
            format!("{e}"),
            "bad magic [41, 44, 49, 5a]: not an ADIS link datagram"
        );
    }
}
