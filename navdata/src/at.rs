//! AT commands of the AR.Drone 2.0 (the control channel, UDP port 5556).
//!
//! The drone is flown by text commands of the form `AT*NAME=seq,arg1,arg2,...`,
//! each ended by a carriage return. Several commands may share one datagram of
//! at most [`MAX_DATAGRAM`] bytes.
//!
//! * Sequence numbers are decimal `u32` and must increase; sequence `1` resets
//!   the drone's counter ([`Sequencer`]).
//! * Floating-point arguments travel as the signed decimal `int32` with the
//!   same bits (`f32::to_bits() as i32`): `-0.8` is sent as `-1085485875`.
//! * Strings (`AT*CONFIG`, `AT*CONFIG_IDS`) are sent in double quotes and may
//!   not contain `"`, `\r`, `\n` or NUL.
//!
//! Encoding ([`AtCommand::encode`], [`Batch`]) emits `\r` as terminator.
//! Decoding ([`parse`], [`parse_command`]) is strict, as a simulator of the
//! drone needs it, and accepts `\r`, `\n` and `\r\n` as terminators (the
//! Developer Guide says LF, the SDK sends CR).
//!
//! Everything here is `no_std`, allocation-free and never panics.

use core::fmt;

/// Largest datagram the drone accepts on its AT port, in bytes.
pub const MAX_DATAGRAM: usize = 1024;

/// Most arguments any command takes (`AT*PCMD_MAG`), not counting the sequence number.
const MAX_ARGS: usize = 7;

/// Errors of encoding or decoding AT commands.
///
/// Offsets are byte offsets from the start of the datagram given to [`parse`]
/// (or of the line given to [`parse_command`]). Argument numbers count from 1,
/// the first argument after the sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum AtError {
    /// The batch would grow to `needed` bytes, over its `capacity`.
    #[error("AT batch full: {needed} bytes needed, capacity is {capacity}")]
    BatchFull {
        /// Bytes the batch would hold after the push.
        needed: usize,
        /// Capacity of the batch in bytes.
        capacity: usize,
    },
    /// The output buffer holds `got` bytes but the command needs `needed`.
    #[error("output buffer too small: {needed} bytes needed, {got} available")]
    BufferTooSmall {
        /// Bytes the encoded command needs.
        needed: usize,
        /// Bytes the buffer has.
        got: usize,
    },
    /// The datagram is `len` bytes long, over the drone's limit of `max`.
    #[error("AT datagram of {len} bytes is longer than the {max} bytes the drone accepts")]
    DatagramTooLong {
        /// Length of the datagram.
        len: usize,
        /// Largest accepted length ([`MAX_DATAGRAM`]).
        max: usize,
    },
    /// The command at `offset` does not start with `AT*`.
    #[error("command at byte {offset} does not start with \"AT*\"")]
    MissingPrefix {
        /// Where the command starts.
        offset: usize,
    },
    /// The command name at `offset` is not one this crate knows.
    #[error("unknown AT command name at byte {offset}")]
    UnknownCommand {
        /// Where the name starts.
        offset: usize,
    },
    /// The `=` after the command name is missing at `offset`.
    #[error("expected '=' after the command name at byte {offset}")]
    MissingEquals {
        /// Where the `=` was expected.
        offset: usize,
    },
    /// The sequence number at `offset` is not a decimal `u32`.
    #[error("bad sequence number at byte {offset}: expected a decimal u32")]
    BadSequence {
        /// Where the sequence number starts.
        offset: usize,
    },
    /// Argument `arg` at `offset` is not a valid decimal integer.
    #[error("argument {arg} at byte {offset} is not a valid decimal integer")]
    BadInteger {
        /// Number of the argument, from 1.
        arg: u8,
        /// Where the argument starts.
        offset: usize,
    },
    /// Argument `arg` at `offset` is not a valid quoted string.
    #[error("argument {arg} at byte {offset} is not a valid quoted UTF-8 string")]
    BadString {
        /// Number of the argument, from 1.
        arg: u8,
        /// Where the argument starts.
        offset: usize,
    },
    /// The command has `got` arguments where `expected` are required.
    #[error("AT*{command} takes {expected} arguments, got {got}")]
    WrongArgumentCount {
        /// Name of the command, without `AT*`.
        command: &'static str,
        /// Number of arguments the command takes.
        expected: u8,
        /// Number of arguments found (saturating at 255).
        got: u8,
    },
    /// String argument `arg` contains `byte`, one of `"`, `\r`, `\n` or NUL, which cannot be sent.
    #[error(
        "string argument {arg} contains byte {byte:#04x}, which cannot be sent in an AT command"
    )]
    InvalidString {
        /// Number of the argument, from 1.
        arg: u8,
        /// The offending byte.
        byte: u8,
    },
    /// The last command, starting at `offset`, has no `\r` or `\n` terminator.
    #[error("command at byte {offset} is not terminated by '\\r' or '\\n'")]
    Unterminated {
        /// Where the command starts.
        offset: usize,
    },
}

impl AtError {
    /// The same error with its offsets moved by `base` bytes.
    fn offset_by(self, base: usize) -> Self {
        let mv = |o: usize| o.saturating_add(base);
        match self {
            Self::MissingPrefix { offset } => Self::MissingPrefix { offset: mv(offset) },
            Self::UnknownCommand { offset } => Self::UnknownCommand { offset: mv(offset) },
            Self::MissingEquals { offset } => Self::MissingEquals { offset: mv(offset) },
            Self::BadSequence { offset } => Self::BadSequence { offset: mv(offset) },
            Self::BadInteger { arg, offset } => Self::BadInteger {
                arg,
                offset: mv(offset),
            },
            Self::BadString { arg, offset } => Self::BadString {
                arg,
                offset: mv(offset),
            },
            Self::Unterminated { offset } => Self::Unterminated { offset: mv(offset) },
            other => other,
        }
    }
}

// ---------------------------------------------------------------------------
// Sequence numbers
// ---------------------------------------------------------------------------

/// Source of increasing AT sequence numbers, starting at 1.
///
/// Sending sequence number 1 makes the drone reset its own counter, so a new
/// session should start with [`Sequencer::new`] or [`Sequencer::reset`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Sequencer {
    next: u32,
}

impl Sequencer {
    /// A sequencer whose first number is 1.
    pub const fn new() -> Self {
        Self { next: 1 }
    }

    /// Returns the current number and advances (wrapping past `u32::MAX` to 0).
    // The brief API is `next() -> u32`; a Sequencer is not an Iterator (it never ends).
    #[allow(clippy::should_implement_trait)]
    pub fn next(&mut self) -> u32 {
        let n = self.next;
        self.next = n.wrapping_add(1);
        n
    }

    /// The number the next call to [`Sequencer::next`] returns.
    pub const fn peek(&self) -> u32 {
        self.next
    }

    /// Starts again at 1 (which resets the drone's counter too).
    pub fn reset(&mut self) {
        self.next = 1;
    }
}

impl Default for Sequencer {
    fn default() -> Self {
        Self::new()
    }
}

// ---------------------------------------------------------------------------
// Argument types
// ---------------------------------------------------------------------------

/// Value of `AT*REF`: take off, land, emergency.
///
/// Bits 18, 20, 22, 24 and 28 must always be set ([`RefFlags::BASE`]); bit 9
/// asks to take off (clear: land), bit 8 toggles the emergency state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct RefFlags(pub u32);

impl RefFlags {
    /// Bits that must always be set (`0x11540000` = 290717696).
    pub const BASE: u32 = 0x1154_0000;
    /// Bit asking to take off (clear means land).
    pub const TAKEOFF_BIT: u32 = 1 << 9;
    /// Bit toggling the emergency state.
    pub const EMERGENCY_BIT: u32 = 1 << 8;
    /// Land (or stay landed): 290717696.
    pub const LAND: Self = Self(Self::BASE);
    /// Take off (or stay flying): 290718208.
    pub const TAKEOFF: Self = Self(Self::BASE | Self::TAKEOFF_BIT);
    /// Toggle emergency (cut the motors, or leave the emergency state): 290717952.
    pub const EMERGENCY: Self = Self(Self::BASE | Self::EMERGENCY_BIT);

    /// Whether the take-off bit is set.
    pub const fn takeoff(self) -> bool {
        self.0 & Self::TAKEOFF_BIT != 0
    }

    /// Whether the emergency bit is set.
    pub const fn emergency(self) -> bool {
        self.0 & Self::EMERGENCY_BIT != 0
    }
}

/// Flag field of `AT*PCMD` and `AT*PCMD_MAG`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct PcmdFlags(pub u32);

impl PcmdFlags {
    /// No flag: the drone ignores the angles and hovers in place.
    pub const HOVER: Self = Self(0);
    /// Bit 0: use the roll/pitch/gaz/yaw arguments (progressive commands).
    pub const PROGRESSIVE: Self = Self(1 << 0);
    /// Bit 1: combined yaw mode (roll also turns the drone).
    pub const COMBINED_YAW: Self = Self(1 << 1);
    /// Bit 2: absolute control (yaw relative to the controller's magnetic heading).
    pub const ABSOLUTE: Self = Self(1 << 2);

    /// Whether every bit of `other` is set in `self`.
    pub const fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }

    /// Bits of both.
    pub const fn union(self, other: Self) -> Self {
        Self(self.0 | other.0)
    }
}

impl core::ops::BitOr for PcmdFlags {
    type Output = Self;
    fn bitor(self, rhs: Self) -> Self {
        self.union(rhs)
    }
}

/// Arguments of `AT*PCMD`: progressive movement.
///
/// Angles and speeds are fractions of the configured maxima, in `[-1, 1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct Pcmd {
    /// Flag field (without [`PcmdFlags::PROGRESSIVE`] the drone hovers).
    pub flags: PcmdFlags,
    /// Left/right tilt; negative tilts left.
    pub roll: f32,
    /// Front/back tilt; negative lowers the nose (flies forward).
    pub pitch: f32,
    /// Vertical speed; positive climbs.
    pub gaz: f32,
    /// Angular speed; positive turns right.
    pub yaw: f32,
}

impl Pcmd {
    /// Hover in place: no flag, all values zero.
    pub const fn hover() -> Self {
        Self {
            flags: PcmdFlags::HOVER,
            roll: 0.0,
            pitch: 0.0,
            gaz: 0.0,
            yaw: 0.0,
        }
    }

    /// A progressive command ([`PcmdFlags::PROGRESSIVE`]) with these values.
    pub const fn progressive(roll: f32, pitch: f32, gaz: f32, yaw: f32) -> Self {
        Self {
            flags: PcmdFlags::PROGRESSIVE,
            roll,
            pitch,
            gaz,
            yaw,
        }
    }

    /// Equality comparing the floats by their bits (NaN equals the same NaN).
    pub fn bits_eq(&self, other: &Self) -> bool {
        self.flags == other.flags
            && f32_bits_eq(self.roll, other.roll)
            && f32_bits_eq(self.pitch, other.pitch)
            && f32_bits_eq(self.gaz, other.gaz)
            && f32_bits_eq(self.yaw, other.yaw)
    }
}

/// Arguments of `AT*PCMD_MAG`: [`Pcmd`] plus the controller's magnetic heading.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct PcmdMag {
    /// Flag field, as in [`Pcmd`].
    pub flags: PcmdFlags,
    /// Left/right tilt, as in [`Pcmd`].
    pub roll: f32,
    /// Front/back tilt, as in [`Pcmd`].
    pub pitch: f32,
    /// Vertical speed, as in [`Pcmd`].
    pub gaz: f32,
    /// Angular speed, as in [`Pcmd`].
    pub yaw: f32,
    /// Magnetic heading of the controller, in `[-1, 1]` (fraction of 180°).
    pub psi: f32,
    /// Accuracy of `psi`, in `[-1, 1]`.
    pub psi_accuracy: f32,
}

impl PcmdMag {
    /// Equality comparing the floats by their bits (NaN equals the same NaN).
    pub fn bits_eq(&self, other: &Self) -> bool {
        self.flags == other.flags
            && f32_bits_eq(self.roll, other.roll)
            && f32_bits_eq(self.pitch, other.pitch)
            && f32_bits_eq(self.gaz, other.gaz)
            && f32_bits_eq(self.yaw, other.yaw)
            && f32_bits_eq(self.psi, other.psi)
            && f32_bits_eq(self.psi_accuracy, other.psi_accuracy)
    }
}

/// Mode argument of `AT*CTRL` (Parrot's `ARDRONE_CONTROL_MODE`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct CtrlMode(pub i32);

impl CtrlMode {
    /// No control mode.
    pub const NO_CONTROL: Self = Self(0);
    /// Firmware update over FTP.
    pub const ARDRONE_UPDATE: Self = Self(1);
    /// PIC (navboard) firmware update.
    pub const PIC_UPDATE: Self = Self(2);
    /// Fetch the logs.
    pub const LOGS_GET: Self = Self(3);
    /// Send the whole configuration over TCP port 5559.
    pub const CFG_GET: Self = Self(4);
    /// Acknowledge a configuration command (clears the navdata ack bit).
    pub const ACK: Self = Self(5);
    /// Send the list of custom configuration ids over TCP port 5559.
    pub const CUSTOM_CFG_GET: Self = Self(6);
}

/// Device argument of `AT*CALIB`: the magnetometer.
pub const CALIB_MAGNETOMETER: i32 = 0;

/// One AT command without its sequence number. Strings are borrowed.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub enum Command<'a> {
    /// `AT*REF=seq,value`: take off, land, emergency.
    Ref(RefFlags),
    /// `AT*PCMD=seq,flag,roll,pitch,gaz,yaw`: move.
    Pcmd(Pcmd),
    /// `AT*PCMD_MAG=seq,flag,roll,pitch,gaz,yaw,psi,psi_accuracy`: move, with the controller's heading.
    PcmdMag(PcmdMag),
    /// `AT*FTRIM=seq`: flat trim (the drone is on level ground).
    Ftrim,
    /// `AT*CALIB=seq,device`: calibrate a device ([`CALIB_MAGNETOMETER`]), in flight.
    Calib {
        /// Device to calibrate.
        device: i32,
    },
    /// `AT*CONFIG=seq,"key","value"`: set one configuration key.
    Config {
        /// Key, such as `general:navdata_demo`.
        key: &'a str,
        /// Value, such as `TRUE`.
        value: &'a str,
    },
    /// `AT*CONFIG_IDS=seq,"session","user","application"`: ids for the next `AT*CONFIG`.
    ConfigIds {
        /// Session id (8 hex digits).
        session: &'a str,
        /// User (profile) id.
        user: &'a str,
        /// Application id.
        application: &'a str,
    },
    /// `AT*CTRL=seq,mode,arg`: control the configuration channel.
    Ctrl {
        /// Control mode.
        mode: CtrlMode,
        /// Mode argument, usually 0.
        arg: i32,
    },
    /// `AT*COMWDG=seq`: reset the communication watchdog.
    Comwdg,
    /// `AT*LED=seq,animation,frequency,duration`: play a LED animation.
    Led {
        /// Animation number.
        animation: i32,
        /// Frequency in Hz.
        frequency: f32,
        /// Duration in seconds.
        duration: i32,
    },
    /// `AT*ANIM=seq,animation,duration`: play a flight animation.
    Anim {
        /// Animation number.
        animation: i32,
        /// Duration in milliseconds.
        duration: i32,
    },
}

/// Which command, with its wire name and number of arguments.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Ref,
    Pcmd,
    PcmdMag,
    Ftrim,
    Calib,
    Config,
    ConfigIds,
    Ctrl,
    Comwdg,
    Led,
    Anim,
}

impl Kind {
    const ALL: [Kind; 11] = [
        Kind::Ref,
        Kind::Pcmd,
        Kind::PcmdMag,
        Kind::Ftrim,
        Kind::Calib,
        Kind::Config,
        Kind::ConfigIds,
        Kind::Ctrl,
        Kind::Comwdg,
        Kind::Led,
        Kind::Anim,
    ];

    const fn name(self) -> &'static str {
        match self {
            Kind::Ref => "REF",
            Kind::Pcmd => "PCMD",
            Kind::PcmdMag => "PCMD_MAG",
            Kind::Ftrim => "FTRIM",
            Kind::Calib => "CALIB",
            Kind::Config => "CONFIG",
            Kind::ConfigIds => "CONFIG_IDS",
            Kind::Ctrl => "CTRL",
            Kind::Comwdg => "COMWDG",
            Kind::Led => "LED",
            Kind::Anim => "ANIM",
        }
    }

    const fn arity(self) -> u8 {
        match self {
            Kind::Ref | Kind::Calib => 1,
            Kind::Pcmd => 5,
            Kind::PcmdMag => 7,
            Kind::Ftrim | Kind::Comwdg => 0,
            Kind::Config | Kind::Ctrl | Kind::Anim => 2,
            Kind::ConfigIds | Kind::Led => 3,
        }
    }

    fn from_name(name: &[u8]) -> Option<Self> {
        Self::ALL
            .iter()
            .copied()
            .find(|k| k.name().as_bytes() == name)
    }
}

/// One argument as it goes on the wire.
#[derive(Debug, Clone, Copy)]
enum Arg<'a> {
    /// Signed decimal.
    Int(i32),
    /// Bit field, unsigned decimal.
    Bits(u32),
    /// Float, sent as the signed decimal of its bits.
    Float(f32),
    /// Quoted string.
    Str(&'a str),
}

/// Up to [`MAX_ARGS`] arguments.
struct ArgList<'a> {
    items: [Arg<'a>; MAX_ARGS],
    len: usize,
}

impl<'a> ArgList<'a> {
    fn of(src: &[Arg<'a>]) -> Self {
        let mut items = [Arg::Int(0); MAX_ARGS];
        for (d, s) in items.iter_mut().zip(src) {
            *d = *s;
        }
        Self {
            items,
            len: src.len().min(MAX_ARGS),
        }
    }

    fn iter(&self) -> impl Iterator<Item = &Arg<'a>> {
        self.items.iter().take(self.len)
    }
}

fn f32_bits_eq(a: f32, b: f32) -> bool {
    a.to_bits() == b.to_bits()
}

impl<'a> Command<'a> {
    fn kind(&self) -> Kind {
        match self {
            Command::Ref(_) => Kind::Ref,
            Command::Pcmd(_) => Kind::Pcmd,
            Command::PcmdMag(_) => Kind::PcmdMag,
            Command::Ftrim => Kind::Ftrim,
            Command::Calib { .. } => Kind::Calib,
            Command::Config { .. } => Kind::Config,
            Command::ConfigIds { .. } => Kind::ConfigIds,
            Command::Ctrl { .. } => Kind::Ctrl,
            Command::Comwdg => Kind::Comwdg,
            Command::Led { .. } => Kind::Led,
            Command::Anim { .. } => Kind::Anim,
        }
    }

    /// Wire name without `AT*`: `"REF"`, `"PCMD"`, `"PCMD_MAG"`, ...
    pub fn name(&self) -> &'static str {
        self.kind().name()
    }

    /// Number of arguments on the wire, not counting the sequence number.
    pub fn arity(&self) -> u8 {
        self.kind().arity()
    }

    /// Equality comparing the floats by their bits (NaN equals the same NaN).
    pub fn bits_eq(&self, other: &Self) -> bool {
        match (self, other) {
            (Command::Pcmd(a), Command::Pcmd(b)) => a.bits_eq(b),
            (Command::PcmdMag(a), Command::PcmdMag(b)) => a.bits_eq(b),
            (
                Command::Led {
                    animation: a1,
                    frequency: f1,
                    duration: d1,
                },
                Command::Led {
                    animation: a2,
                    frequency: f2,
                    duration: d2,
                },
            ) => a1 == a2 && f32_bits_eq(*f1, *f2) && d1 == d2,
            // No floats in the other variants.
            (a, b) => a == b,
        }
    }

    fn args(&self) -> ArgList<'a> {
        match *self {
            Command::Ref(v) => ArgList::of(&[Arg::Bits(v.0)]),
            Command::Pcmd(p) => ArgList::of(&[
                Arg::Bits(p.flags.0),
                Arg::Float(p.roll),
                Arg::Float(p.pitch),
                Arg::Float(p.gaz),
                Arg::Float(p.yaw),
            ]),
            Command::PcmdMag(p) => ArgList::of(&[
                Arg::Bits(p.flags.0),
                Arg::Float(p.roll),
                Arg::Float(p.pitch),
                Arg::Float(p.gaz),
                Arg::Float(p.yaw),
                Arg::Float(p.psi),
                Arg::Float(p.psi_accuracy),
            ]),
            Command::Ftrim | Command::Comwdg => ArgList::of(&[]),
            Command::Calib { device } => ArgList::of(&[Arg::Int(device)]),
            Command::Config { key, value } => ArgList::of(&[Arg::Str(key), Arg::Str(value)]),
            Command::ConfigIds {
                session,
                user,
                application,
            } => ArgList::of(&[Arg::Str(session), Arg::Str(user), Arg::Str(application)]),
            Command::Ctrl { mode, arg } => ArgList::of(&[Arg::Int(mode.0), Arg::Int(arg)]),
            Command::Led {
                animation,
                frequency,
                duration,
            } => ArgList::of(&[
                Arg::Int(animation),
                Arg::Float(frequency),
                Arg::Int(duration),
            ]),
            Command::Anim {
                animation,
                duration,
            } => ArgList::of(&[Arg::Int(animation), Arg::Int(duration)]),
        }
    }
}

// ---------------------------------------------------------------------------
// Encoding
// ---------------------------------------------------------------------------

/// Whether a byte may appear inside a quoted string argument.
const fn string_byte_ok(b: u8) -> bool {
    !matches!(b, b'"' | b'\r' | b'\n' | 0)
}

/// Destination of encoded bytes.
trait Sink {
    fn put(&mut self, bytes: &[u8]);
}

/// Counts bytes only.
struct Counter(usize);

impl Sink for Counter {
    fn put(&mut self, bytes: &[u8]) {
        self.0 = self.0.saturating_add(bytes.len());
    }
}

/// Writes into a slice; records overflow instead of panicking.
struct SliceSink<'b> {
    buf: &'b mut [u8],
    pos: usize,
    overflow: bool,
}

impl Sink for SliceSink<'_> {
    fn put(&mut self, bytes: &[u8]) {
        let end = self.pos.saturating_add(bytes.len());
        match self.buf.get_mut(self.pos..end) {
            Some(dst) if dst.len() == bytes.len() => {
                dst.copy_from_slice(bytes);
                self.pos = end;
            }
            _ => self.overflow = true,
        }
    }
}

fn put_u32(sink: &mut impl Sink, mut v: u32) {
    let mut buf = [0u8; 10];
    let mut n = 0usize;
    for slot in buf.iter_mut().rev() {
        // `v % 10` is below 10, so the cast is exact.
        *slot = b'0' + (v % 10) as u8;
        v /= 10;
        n += 1;
        if v == 0 {
            break;
        }
    }
    sink.put(buf.get(buf.len().saturating_sub(n)..).unwrap_or(&[]));
}

fn put_i32(sink: &mut impl Sink, v: i32) {
    if v < 0 {
        sink.put(b"-");
    }
    put_u32(sink, v.unsigned_abs());
}

/// A command with its sequence number: one line of the AT protocol.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct AtCommand<'a> {
    /// Sequence number.
    pub seq: u32,
    /// The command and its arguments.
    pub command: Command<'a>,
}

impl<'a> AtCommand<'a> {
    /// A command with sequence number `seq`.
    pub const fn new(seq: u32, command: Command<'a>) -> Self {
        Self { seq, command }
    }

    /// Equality comparing the floats by their bits (NaN equals the same NaN).
    pub fn bits_eq(&self, other: &Self) -> bool {
        self.seq == other.seq && self.command.bits_eq(&other.command)
    }

    /// Checks that every string argument can be sent.
    ///
    /// # Errors
    /// [`AtError::InvalidString`] for the first string holding `"`, `\r`, `\n` or NUL.
    pub fn validate(&self) -> Result<(), AtError> {
        for (i, arg) in self.command.args().iter().enumerate() {
            if let Arg::Str(s) = arg {
                if let Some(&byte) = s.as_bytes().iter().find(|&&b| !string_byte_ok(b)) {
                    return Err(AtError::InvalidString {
                        arg: arg_number(i),
                        byte,
                    });
                }
            }
        }
        Ok(())
    }

    fn write_to(&self, sink: &mut impl Sink, terminator: bool) {
        sink.put(b"AT*");
        sink.put(self.command.name().as_bytes());
        sink.put(b"=");
        put_u32(sink, self.seq);
        for arg in self.command.args().iter() {
            sink.put(b",");
            match *arg {
                Arg::Int(v) => put_i32(sink, v),
                Arg::Bits(v) => put_u32(sink, v),
                // Same bits, read as a signed integer: the protocol's float encoding.
                Arg::Float(f) => put_i32(sink, f.to_bits() as i32),
                Arg::Str(s) => {
                    sink.put(b"\"");
                    sink.put(s.as_bytes());
                    sink.put(b"\"");
                }
            }
        }
        if terminator {
            sink.put(b"\r");
        }
    }

    /// Bytes [`AtCommand::encode`] writes, terminator included.
    ///
    /// Counted whether or not the strings are valid.
    pub fn encoded_len(&self) -> usize {
        let mut c = Counter(0);
        self.write_to(&mut c, true);
        c.0
    }

    /// Writes the command and its `\r` terminator at the start of `out`.
    ///
    /// Returns the number of bytes written; nothing is written on error.
    ///
    /// # Errors
    /// [`AtError::InvalidString`] if a string cannot be sent,
    /// [`AtError::BufferTooSmall`] if `out` is shorter than [`AtCommand::encoded_len`].
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, AtError> {
        self.validate()?;
        let needed = self.encoded_len();
        if out.len() < needed {
            return Err(AtError::BufferTooSmall {
                needed,
                got: out.len(),
            });
        }
        let got = out.len();
        let mut sink = SliceSink {
            buf: out,
            pos: 0,
            overflow: false,
        };
        self.write_to(&mut sink, true);
        if sink.overflow {
            return Err(AtError::BufferTooSmall { needed, got });
        }
        Ok(sink.pos)
    }
}

impl fmt::Display for AtCommand<'_> {
    /// The command as sent, without the `\r` terminator.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        struct FmtSink<'f, 'g> {
            f: &'f mut fmt::Formatter<'g>,
            res: fmt::Result,
        }
        impl Sink for FmtSink<'_, '_> {
            fn put(&mut self, bytes: &[u8]) {
                // Every piece is ASCII or a whole `&str`, so this is valid UTF-8.
                if self.res.is_ok() {
                    if let Ok(text) = core::str::from_utf8(bytes) {
                        self.res = self.f.write_str(text);
                    }
                }
            }
        }
        let mut sink = FmtSink { f, res: Ok(()) };
        self.write_to(&mut sink, false);
        sink.res
    }
}

/// One datagram's worth of encoded commands, at most [`MAX_DATAGRAM`] bytes.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Batch {
    buf: heapless::Vec<u8, MAX_DATAGRAM>,
    count: usize,
}

impl Batch {
    /// An empty batch.
    pub const fn new() -> Self {
        Self {
            buf: heapless::Vec::new(),
            count: 0,
        }
    }

    /// Appends one command. On error the batch is left unchanged.
    ///
    /// # Errors
    /// [`AtError::InvalidString`] if a string cannot be sent,
    /// [`AtError::BatchFull`] if the batch would exceed [`MAX_DATAGRAM`] bytes.
    pub fn push(&mut self, cmd: &AtCommand<'_>) -> Result<(), AtError> {
        cmd.validate()?;
        let old = self.buf.len();
        let needed = old.saturating_add(cmd.encoded_len());
        let full = AtError::BatchFull {
            needed,
            capacity: MAX_DATAGRAM,
        };
        if needed > MAX_DATAGRAM {
            return Err(full);
        }
        self.buf.resize(needed, 0).map_err(|_| full)?;
        let written = match self.buf.get_mut(old..) {
            Some(dst) => cmd.encode(dst),
            None => Err(full),
        };
        match written {
            Ok(_) => {
                self.count = self.count.saturating_add(1);
                Ok(())
            }
            Err(e) => {
                self.buf.truncate(old);
                Err(e)
            }
        }
    }

    /// Appends `command` with the next number of `seq`, which advances only on success.
    ///
    /// Returns the sequence number used.
    ///
    /// # Errors
    /// As [`Batch::push`].
    pub fn push_next(&mut self, seq: &mut Sequencer, command: Command<'_>) -> Result<u32, AtError> {
        let n = seq.peek();
        self.push(&AtCommand::new(n, command))?;
        seq.next();
        Ok(n)
    }

    /// The encoded commands, ready to send as one datagram.
    pub fn as_bytes(&self) -> &[u8] {
        self.buf.as_slice()
    }

    /// Length in bytes.
    pub fn len(&self) -> usize {
        self.buf.len()
    }

    /// Whether no command was pushed.
    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    /// Number of commands pushed.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Bytes still free.
    pub fn remaining(&self) -> usize {
        MAX_DATAGRAM.saturating_sub(self.buf.len())
    }

    /// Removes every command.
    pub fn clear(&mut self) {
        self.buf.clear();
        self.count = 0;
    }
}

// ---------------------------------------------------------------------------
// Decoding
// ---------------------------------------------------------------------------

/// Argument number (from 1) of the argument at index `i` (from 0).
fn arg_number(i: usize) -> u8 {
    u8::try_from(i.saturating_add(1)).unwrap_or(u8::MAX)
}

/// Decimal `u32`: digits only, at least one, no overflow.
fn parse_u32(b: &[u8]) -> Option<u32> {
    if b.is_empty() {
        return None;
    }
    let mut v: u32 = 0;
    for &c in b {
        if !c.is_ascii_digit() {
            return None;
        }
        v = v.checked_mul(10)?.checked_add(u32::from(c - b'0'))?;
    }
    Some(v)
}

/// Decimal `i32`: optional `-`, then digits, no overflow.
fn parse_i32(b: &[u8]) -> Option<i32> {
    match b.strip_prefix(b"-") {
        Some(digits) => {
            let mag = i64::from(parse_u32(digits)?);
            i32::try_from(-mag).ok()
        }
        None => i32::try_from(parse_u32(b)?).ok(),
    }
}

/// Bit field: decimal `u32`, or a negative decimal `i32` read by its bits
/// (the drone's own parser reads these fields as `int32`).
fn parse_bits(b: &[u8]) -> Option<u32> {
    if b.starts_with(b"-") {
        // Same bits: the two's-complement reading of the drone.
        parse_i32(b).map(|v| v as u32)
    } else {
        parse_u32(b)
    }
}

/// Comma-separated fields; commas inside double quotes do not split.
struct Fields<'a> {
    rest: &'a [u8],
    offset: usize,
    done: bool,
}

impl<'a> Fields<'a> {
    fn new(rest: &'a [u8], offset: usize) -> Self {
        Self {
            rest,
            offset,
            done: false,
        }
    }
}

impl<'a> Iterator for Fields<'a> {
    /// Offset of the field and its bytes.
    type Item = (usize, &'a [u8]);

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let mut quoted = false;
        let comma = self.rest.iter().position(|&b| {
            if b == b'"' {
                quoted = !quoted;
            }
            b == b',' && !quoted
        });
        let start = self.offset;
        match comma.and_then(|i| self.rest.split_at_checked(i)) {
            Some((field, tail)) => {
                self.rest = tail.get(1..).unwrap_or(&[]);
                self.offset = start.saturating_add(field.len()).saturating_add(1);
                Some((start, field))
            }
            None => {
                self.done = true;
                Some((start, self.rest))
            }
        }
    }
}

/// Typed reader over the arguments of one command (after the sequence number).
struct Args<'a> {
    fields: Fields<'a>,
    index: usize,
    kind: Kind,
}

impl<'a> Args<'a> {
    fn field(&mut self) -> Result<(u8, usize, &'a [u8]), AtError> {
        let arg = arg_number(self.index);
        self.index = self.index.saturating_add(1);
        match self.fields.next() {
            Some((offset, bytes)) => Ok((arg, offset, bytes)),
            // Counted beforehand: only reached if the count check is wrong.
            None => Err(AtError::WrongArgumentCount {
                command: self.kind.name(),
                expected: self.kind.arity(),
                got: arg.saturating_sub(1),
            }),
        }
    }

    fn int(&mut self) -> Result<i32, AtError> {
        let (arg, offset, b) = self.field()?;
        parse_i32(b).ok_or(AtError::BadInteger { arg, offset })
    }

    fn bits(&mut self) -> Result<u32, AtError> {
        let (arg, offset, b) = self.field()?;
        parse_bits(b).ok_or(AtError::BadInteger { arg, offset })
    }

    fn float(&mut self) -> Result<f32, AtError> {
        // Same bits: the protocol's float encoding.
        self.int().map(|v| f32::from_bits(v as u32))
    }

    fn string(&mut self) -> Result<&'a str, AtError> {
        let (arg, offset, b) = self.field()?;
        let bad = AtError::BadString { arg, offset };
        let inner = b
            .strip_prefix(b"\"")
            .and_then(|r| r.strip_suffix(b"\""))
            .ok_or(bad)?;
        if !inner.iter().all(|&c| string_byte_ok(c)) {
            return Err(bad);
        }
        core::str::from_utf8(inner).map_err(|_| bad)
    }
}

/// Parses one command, without its terminator.
///
/// Strict: `AT*`, a known name, `=`, a decimal `u32` sequence number, then
/// exactly the command's arguments: decimal `i32` integers (bit fields may also
/// be written as decimal `u32`), floats as the `i32` of their bits, strings in
/// double quotes holding no `"`, `\r`, `\n` or NUL and valid UTF-8. Offsets in
/// errors count from the start of `line`.
///
/// # Errors
/// The first problem found, left to right.
pub fn parse_command(line: &[u8]) -> Result<AtCommand<'_>, AtError> {
    let after_prefix = line
        .strip_prefix(b"AT*")
        .ok_or(AtError::MissingPrefix { offset: 0 })?;
    let name_len = after_prefix
        .iter()
        .position(|&b| !(b.is_ascii_alphanumeric() || b == b'_'))
        .unwrap_or(after_prefix.len());
    let (name, after_name) = after_prefix
        .split_at_checked(name_len)
        .ok_or(AtError::UnknownCommand { offset: 3 })?;
    let kind = Kind::from_name(name).ok_or(AtError::UnknownCommand { offset: 3 })?;
    let eq_offset = 3usize.saturating_add(name_len);
    let body = after_name
        .strip_prefix(b"=")
        .ok_or(AtError::MissingEquals { offset: eq_offset })?;
    let body_offset = eq_offset.saturating_add(1);

    let mut fields = Fields::new(body, body_offset);
    let (seq_offset, seq_bytes) = fields.next().ok_or(AtError::BadSequence {
        offset: body_offset,
    })?;
    let seq = parse_u32(seq_bytes).ok_or(AtError::BadSequence { offset: seq_offset })?;

    let got = Fields::new(body, body_offset).count().saturating_sub(1);
    if got != usize::from(kind.arity()) {
        return Err(AtError::WrongArgumentCount {
            command: kind.name(),
            expected: kind.arity(),
            got: u8::try_from(got).unwrap_or(u8::MAX),
        });
    }

    let mut a = Args {
        fields,
        index: 0,
        kind,
    };
    let command = match kind {
        Kind::Ref => Command::Ref(RefFlags(a.bits()?)),
        Kind::Pcmd => Command::Pcmd(Pcmd {
            flags: PcmdFlags(a.bits()?),
            roll: a.float()?,
            pitch: a.float()?,
            gaz: a.float()?,
            yaw: a.float()?,
        }),
        Kind::PcmdMag => Command::PcmdMag(PcmdMag {
            flags: PcmdFlags(a.bits()?),
            roll: a.float()?,
            pitch: a.float()?,
            gaz: a.float()?,
            yaw: a.float()?,
            psi: a.float()?,
            psi_accuracy: a.float()?,
        }),
        Kind::Ftrim => Command::Ftrim,
        Kind::Calib => Command::Calib { device: a.int()? },
        Kind::Config => Command::Config {
            key: a.string()?,
            value: a.string()?,
        },
        Kind::ConfigIds => Command::ConfigIds {
            session: a.string()?,
            user: a.string()?,
            application: a.string()?,
        },
        Kind::Ctrl => Command::Ctrl {
            mode: CtrlMode(a.int()?),
            arg: a.int()?,
        },
        Kind::Comwdg => Command::Comwdg,
        Kind::Led => Command::Led {
            animation: a.int()?,
            frequency: a.float()?,
            duration: a.int()?,
        },
        Kind::Anim => Command::Anim {
            animation: a.int()?,
            duration: a.int()?,
        },
    };
    Ok(AtCommand { seq, command })
}

/// Parses a datagram into its commands, in order.
///
/// Commands end at `\r`, `\n` or `\r\n`; empty lines are skipped. A bad
/// command yields its error and parsing goes on at the next terminator. A
/// last command without terminator yields [`AtError::Unterminated`]. A
/// datagram longer than [`MAX_DATAGRAM`] yields only
/// [`AtError::DatagramTooLong`], as the drone drops it whole.
pub fn parse(datagram: &[u8]) -> Commands<'_> {
    Commands {
        data: datagram,
        pos: 0,
        too_long: datagram.len() > MAX_DATAGRAM,
    }
}

/// Iterator over the commands of a datagram; see [`parse`].
#[derive(Debug, Clone)]
pub struct Commands<'a> {
    data: &'a [u8],
    pos: usize,
    too_long: bool,
}

impl<'a> Iterator for Commands<'a> {
    type Item = Result<AtCommand<'a>, AtError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.too_long {
            self.too_long = false;
            self.pos = self.data.len();
            return Some(Err(AtError::DatagramTooLong {
                len: self.data.len(),
                max: MAX_DATAGRAM,
            }));
        }
        let rest = self.data.get(self.pos..)?;
        let skip = rest
            .iter()
            .position(|&b| b != b'\r' && b != b'\n')
            .unwrap_or(rest.len());
        let start = self.pos.saturating_add(skip);
        let rest = self.data.get(start..)?;
        if rest.is_empty() {
            self.pos = start;
            return None;
        }
        match rest.iter().position(|&b| b == b'\r' || b == b'\n') {
            Some(end) => {
                let line = rest.get(..end).unwrap_or(&[]);
                self.pos = start.saturating_add(end).saturating_add(1);
                Some(parse_command(line).map_err(|e| e.offset_by(start)))
            }
            None => {
                self.pos = self.data.len();
                Some(Err(AtError::Unterminated { offset: start }))
            }
        }
    }
}

impl core::iter::FusedIterator for Commands<'_> {}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    clippy::indexing_slicing,
    clippy::panic,
    clippy::expect_used
)]
mod tests {
    use super::*;

    fn enc(cmd: &AtCommand<'_>) -> heapless::Vec<u8, MAX_DATAGRAM> {
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = cmd.encode(&mut buf).unwrap();
        assert_eq!(n, cmd.encoded_len());
        heapless::Vec::from_slice(&buf[..n]).unwrap()
    }

    fn at(seq: u32, command: Command<'_>) -> AtCommand<'_> {
        AtCommand::new(seq, command)
    }

    fn one(datagram: &[u8]) -> Result<AtCommand<'_>, AtError> {
        let mut it = parse(datagram);
        let r = it.next().expect("one item");
        assert!(it.next().is_none(), "more than one item");
        r
    }

    #[test]
    fn float_encoding_exact_values() {
        assert_eq!((-0.8f32).to_bits() as i32, -1085485875);
        assert_eq!(0.5f32.to_bits() as i32, 1056964608);
        assert_eq!(1.0f32.to_bits() as i32, 1065353216);
        let c = at(
            1,
            Command::Pcmd(Pcmd {
                flags: PcmdFlags::PROGRESSIVE,
                roll: -0.8,
                pitch: 0.5,
                gaz: 1.0,
                yaw: 0.0,
            }),
        );
        assert_eq!(
            enc(&c).as_slice(),
            b"AT*PCMD=1,1,-1085485875,1056964608,1065353216,0\r"
        );
    }

    #[test]
    fn sequencer() {
        let mut s = Sequencer::new();
        assert_eq!(s.peek(), 1);
        assert_eq!(s.next(), 1);
        assert_eq!(s.next(), 2);
        assert_eq!(s.peek(), 3);
        s.reset();
        assert_eq!(s.next(), 1);
        let mut w = Sequencer { next: u32::MAX };
        assert_eq!(w.next(), u32::MAX);
        assert_eq!(w.next(), 0);
        assert_eq!(Sequencer::default(), Sequencer::new());
    }

    #[test]
    fn ref_flags() {
        assert_eq!(RefFlags::LAND.0, 290717696);
        assert_eq!(RefFlags::TAKEOFF.0, 290718208);
        assert_eq!(RefFlags::EMERGENCY.0, 290717952);
        assert!(RefFlags::TAKEOFF.takeoff());
        assert!(!RefFlags::TAKEOFF.emergency());
        assert!(RefFlags::EMERGENCY.emergency());
        assert!(!RefFlags::LAND.takeoff() && !RefFlags::LAND.emergency());
    }

    #[test]
    fn exact_encodings() {
        let cases: &[(AtCommand<'_>, &[u8])] = &[
            (
                at(1, Command::Ref(RefFlags::TAKEOFF)),
                b"AT*REF=1,290718208\r",
            ),
            (at(2, Command::Ref(RefFlags::LAND)), b"AT*REF=2,290717696\r"),
            (
                at(3, Command::Ref(RefFlags::EMERGENCY)),
                b"AT*REF=3,290717952\r",
            ),
            (
                at(
                    5,
                    Command::Pcmd(Pcmd {
                        flags: PcmdFlags::PROGRESSIVE,
                        roll: -0.8,
                        pitch: 0.0,
                        gaz: 0.5,
                        yaw: 0.0,
                    }),
                ),
                b"AT*PCMD=5,1,-1085485875,0,1056964608,0\r",
            ),
            (
                at(6, Command::Pcmd(Pcmd::hover())),
                b"AT*PCMD=6,0,0,0,0,0\r",
            ),
            (
                at(
                    7,
                    Command::PcmdMag(PcmdMag {
                        flags: PcmdFlags::PROGRESSIVE | PcmdFlags::ABSOLUTE,
                        roll: 0.0,
                        pitch: 0.0,
                        gaz: 0.0,
                        yaw: 0.5,
                        psi: -0.8,
                        psi_accuracy: 1.0,
                    }),
                ),
                b"AT*PCMD_MAG=7,5,0,0,0,1056964608,-1085485875,1065353216\r",
            ),
            (at(8, Command::Ftrim), b"AT*FTRIM=8\r"),
            (
                at(
                    9,
                    Command::Calib {
                        device: CALIB_MAGNETOMETER,
                    },
                ),
                b"AT*CALIB=9,0\r",
            ),
            (
                at(
                    3,
                    Command::Config {
                        key: "general:navdata_demo",
                        value: "TRUE",
                    },
                ),
                b"AT*CONFIG=3,\"general:navdata_demo\",\"TRUE\"\r",
            ),
            (
                at(
                    10,
                    Command::ConfigIds {
                        session: "d2e081a3",
                        user: "be27e2e4",
                        application: "d87f7e0c",
                    },
                ),
                b"AT*CONFIG_IDS=10,\"d2e081a3\",\"be27e2e4\",\"d87f7e0c\"\r",
            ),
            (
                at(
                    4,
                    Command::Ctrl {
                        mode: CtrlMode::ACK,
                        arg: 0,
                    },
                ),
                b"AT*CTRL=4,5,0\r",
            ),
            (
                at(
                    11,
                    Command::Ctrl {
                        mode: CtrlMode::CFG_GET,
                        arg: 0,
                    },
                ),
                b"AT*CTRL=11,4,0\r",
            ),
            (at(12, Command::Comwdg), b"AT*COMWDG=12\r"),
            (
                at(
                    13,
                    Command::Led {
                        animation: 1,
                        frequency: 2.0,
                        duration: 3,
                    },
                ),
                b"AT*LED=13,1,1073741824,3\r",
            ),
            (
                at(
                    14,
                    Command::Anim {
                        animation: 3,
                        duration: 1000,
                    },
                ),
                b"AT*ANIM=14,3,1000\r",
            ),
            (
                at(u32::MAX, Command::Calib { device: i32::MIN }),
                b"AT*CALIB=4294967295,-2147483648\r",
            ),
        ];
        for (cmd, wire) in cases {
            assert_eq!(enc(cmd).as_slice(), *wire, "{cmd:?}");
            assert_eq!(cmd.encoded_len(), wire.len());
            // And back.
            let back = one(wire).unwrap();
            assert!(back.bits_eq(cmd), "{back:?} != {cmd:?}");
        }
    }

    #[test]
    fn names() {
        assert_eq!(Command::Ref(RefFlags::LAND).name(), "REF");
        assert_eq!(
            Command::PcmdMag(PcmdMag {
                flags: PcmdFlags::HOVER,
                roll: 0.0,
                pitch: 0.0,
                gaz: 0.0,
                yaw: 0.0,
                psi: 0.0,
                psi_accuracy: 0.0,
            })
            .name(),
            "PCMD_MAG"
        );
        assert_eq!(Command::Comwdg.name(), "COMWDG");
        assert_eq!(Command::Comwdg.arity(), 0);
    }

    #[test]
    fn display_matches_wire() {
        let c = at(
            3,
            Command::Config {
                key: "general:ardrone_name",
                value: "drône, 1",
            },
        );
        let mut s: heapless::String<128> = heapless::String::new();
        core::fmt::write(&mut s, format_args!("{c}")).unwrap();
        let wire = enc(&c);
        assert_eq!(s.as_bytes(), &wire[..wire.len() - 1]);
    }

    #[test]
    fn encode_errors() {
        let c = at(1, Command::Ref(RefFlags::TAKEOFF));
        let mut small = [0u8; 18];
        assert_eq!(
            c.encode(&mut small),
            Err(AtError::BufferTooSmall {
                needed: 19,
                got: 18
            })
        );
        assert_eq!(small, [0u8; 18]);
        let mut exact = [0u8; 19];
        assert_eq!(c.encode(&mut exact), Ok(19));

        for (bad, byte) in [
            ("a\"b", b'"'),
            ("a\rb", b'\r'),
            ("a\nb", b'\n'),
            ("a\0b", 0),
        ] {
            let c = at(
                1,
                Command::Config {
                    key: "k",
                    value: bad,
                },
            );
            assert_eq!(
                c.encode(&mut [0u8; 64]),
                Err(AtError::InvalidString { arg: 2, byte })
            );
            let mut b = Batch::new();
            assert_eq!(b.push(&c), Err(AtError::InvalidString { arg: 2, byte }));
            assert!(b.is_empty());
        }
        let c = at(
            1,
            Command::ConfigIds {
                session: "s",
                user: "u",
                application: "\"",
            },
        );
        assert_eq!(
            c.validate(),
            Err(AtError::InvalidString { arg: 3, byte: b'"' })
        );
        // Commas are fine inside strings.
        let c = at(
            1,
            Command::Config {
                key: "a,b",
                value: ",",
            },
        );
        let wire = enc(&c);
        assert_eq!(one(&wire), Ok(c));
    }

    #[test]
    fn batch_basics() {
        let mut b = Batch::new();
        assert!(b.is_empty());
        assert_eq!(b.count(), 0);
        let mut seq = Sequencer::new();
        assert_eq!(b.push_next(&mut seq, Command::Ref(RefFlags::LAND)), Ok(1));
        assert_eq!(b.push_next(&mut seq, Command::Comwdg), Ok(2));
        assert_eq!(b.as_bytes(), b"AT*REF=1,290717696\rAT*COMWDG=2\r");
        assert_eq!(b.len(), b.as_bytes().len());
        assert_eq!(b.count(), 2);
        assert_eq!(b.remaining(), MAX_DATAGRAM - b.len());
        {
            let cmds: heapless::Vec<_, 4> = parse(b.as_bytes()).map(Result::unwrap).collect();
            assert_eq!(
                cmds.as_slice(),
                &[at(1, Command::Ref(RefFlags::LAND)), at(2, Command::Comwdg)]
            );
        }
        // A failed push_next does not consume a sequence number.
        assert!(b
            .push_next(
                &mut seq,
                Command::Config {
                    key: "\"",
                    value: ""
                }
            )
            .is_err());
        assert_eq!(seq.peek(), 3);
        b.clear();
        assert!(b.is_empty());
        assert_eq!(b.count(), 0);
    }

    #[test]
    fn batch_overflow_exactly_at_1024() {
        // "AT*COMWDG=1\r" is 12 bytes; fill to 1012 with 1-digit-seq lines... use
        // fixed-length lines of seq 100..: "AT*COMWDG=100\r" = 14 bytes.
        let mut b = Batch::new();
        let mut seq = 100u32;
        while b.len() + 14 <= 1010 {
            b.push(&at(seq, Command::Comwdg)).unwrap();
            seq += 1;
        }
        assert_eq!(b.len(), 1008);
        // 16 bytes left: a 17-byte command (1025 total) must fail...
        let long = at(12345, Command::Comwdg); // "AT*COMWDG=12345\r" = 16 bytes
        let too_long = at(123456, Command::Comwdg); // 17 bytes
        assert_eq!(long.encoded_len(), 16);
        assert_eq!(too_long.encoded_len(), 17);
        let before = b.clone();
        assert_eq!(
            b.push(&too_long),
            Err(AtError::BatchFull {
                needed: 1025,
                capacity: 1024
            })
        );
        assert_eq!(b, before);
        assert_eq!(b.count(), before.count());
        // ...and a 16-byte one (exactly 1024) succeeds.
        b.push(&long).unwrap();
        assert_eq!(b.len(), 1024);
        assert_eq!(b.remaining(), 0);
        assert_eq!(
            b.push(&at(1, Command::Comwdg)),
            Err(AtError::BatchFull {
                needed: 1036,
                capacity: 1024
            })
        );
        assert_eq!(b.len(), 1024);
        // The full batch is still a valid datagram.
        assert!(parse(b.as_bytes()).all(|r| r.is_ok()));
        assert_eq!(parse(b.as_bytes()).count(), b.count());
    }

    #[test]
    fn terminators() {
        let expect = [at(1, Command::Comwdg), at(2, Command::Ftrim)];
        for d in [
            &b"AT*COMWDG=1\rAT*FTRIM=2\r"[..],
            b"AT*COMWDG=1\nAT*FTRIM=2\n",
            b"AT*COMWDG=1\r\nAT*FTRIM=2\r\n",
            b"\r\n\rAT*COMWDG=1\n\n\r\nAT*FTRIM=2\r\r",
        ] {
            let got: heapless::Vec<_, 4> = parse(d).map(Result::unwrap).collect();
            assert_eq!(got.as_slice(), &expect, "{d:?}");
        }
        assert_eq!(parse(b"").count(), 0);
        assert_eq!(parse(b"\r\n\r\n").count(), 0);
    }

    #[test]
    fn unterminated_and_resync() {
        assert_eq!(
            one(b"AT*COMWDG=1"),
            Err(AtError::Unterminated { offset: 0 })
        );
        let mut it = parse(b"AT*COMWDG=1\rAT*BOGUS=2\rAT*FTRIM=3\rAT*REF=4,2");
        assert_eq!(it.next(), Some(Ok(at(1, Command::Comwdg))));
        assert_eq!(it.next(), Some(Err(AtError::UnknownCommand { offset: 15 })));
        assert_eq!(it.next(), Some(Ok(at(3, Command::Ftrim))));
        assert_eq!(it.next(), Some(Err(AtError::Unterminated { offset: 34 })));
        assert_eq!(it.next(), None);
        assert_eq!(it.next(), None);
    }

    #[test]
    fn datagram_too_long() {
        let mut d = [b'\r'; 1025];
        d[..12].copy_from_slice(b"AT*COMWDG=1\r");
        let mut it = parse(&d);
        assert_eq!(
            it.next(),
            Some(Err(AtError::DatagramTooLong {
                len: 1025,
                max: 1024
            }))
        );
        assert_eq!(it.next(), None);
        // 1024 is fine.
        assert_eq!(
            parse(&d[..1024])
                .collect::<heapless::Vec<_, 2>>()
                .as_slice(),
            &[Ok(at(1, Command::Comwdg))]
        );
    }

    #[test]
    fn malformed_forms() {
        use AtError::*;
        let cases: &[(&[u8], AtError)] = &[
            (b"", MissingPrefix { offset: 0 }),
            (b"AT", MissingPrefix { offset: 0 }),
            (b"at*REF=1,0", MissingPrefix { offset: 0 }),
            (b" AT*REF=1,0", MissingPrefix { offset: 0 }),
            (b"AT*", UnknownCommand { offset: 3 }),
            (b"AT*FOO=1", UnknownCommand { offset: 3 }),
            (b"AT*ref=1,0", UnknownCommand { offset: 3 }),
            (b"AT*PCMDX=1", UnknownCommand { offset: 3 }),
            (b"AT*REF", MissingEquals { offset: 6 }),
            (b"AT*REF 1,0", MissingEquals { offset: 6 }),
            (b"AT*REF,1,0", MissingEquals { offset: 6 }),
            (b"AT*REF=", BadSequence { offset: 7 }),
            (b"AT*REF=,0", BadSequence { offset: 7 }),
            (b"AT*REF=-1,0", BadSequence { offset: 7 }),
            (b"AT*REF=+1,0", BadSequence { offset: 7 }),
            (b"AT*REF=4294967296,0", BadSequence { offset: 7 }),
            (b"AT*REF=1x,0", BadSequence { offset: 7 }),
            (b"AT*COMWDG=1 ", BadSequence { offset: 10 }),
            (
                b"AT*REF=1",
                WrongArgumentCount {
                    command: "REF",
                    expected: 1,
                    got: 0,
                },
            ),
            (
                b"AT*REF=1,0,0",
                WrongArgumentCount {
                    command: "REF",
                    expected: 1,
                    got: 2,
                },
            ),
            (
                b"AT*FTRIM=1,",
                WrongArgumentCount {
                    command: "FTRIM",
                    expected: 0,
                    got: 1,
                },
            ),
            (
                b"AT*PCMD=1,1,0,0,0",
                WrongArgumentCount {
                    command: "PCMD",
                    expected: 5,
                    got: 4,
                },
            ),
            (
                b"AT*CONFIG=1,\"a,b\"",
                WrongArgumentCount {
                    command: "CONFIG",
                    expected: 2,
                    got: 1,
                },
            ),
            (b"AT*REF=1,", BadInteger { arg: 1, offset: 9 }),
            (b"AT*REF=1,x", BadInteger { arg: 1, offset: 9 }),
            (b"AT*REF=1,+5", BadInteger { arg: 1, offset: 9 }),
            (b"AT*REF=1,4294967296", BadInteger { arg: 1, offset: 9 }),
            (b"AT*REF=1,-2147483649", BadInteger { arg: 1, offset: 9 }),
            (b"AT*REF=1,290717696 ", BadInteger { arg: 1, offset: 9 }),
            (b"AT*CALIB=1,2147483648", BadInteger { arg: 1, offset: 11 }),
            (b"AT*CALIB=1,-", BadInteger { arg: 1, offset: 11 }),
            (b"AT*CALIB=1,--1", BadInteger { arg: 1, offset: 11 }),
            (b"AT*CALIB=1,1.5", BadInteger { arg: 1, offset: 11 }),
            (b"AT*PCMD=1,1,0,0,0,0.5", BadInteger { arg: 5, offset: 18 }),
            (
                b"AT*PCMD=1,1,0,2147483648,0,0",
                BadInteger { arg: 3, offset: 14 },
            ),
            (b"AT*LED=1,1,2.0,3", BadInteger { arg: 2, offset: 11 }),
            (b"AT*CONFIG=1,a,\"b\"", BadString { arg: 1, offset: 12 }),
            (b"AT*CONFIG=1,\"a\",b", BadString { arg: 2, offset: 16 }),
            (b"AT*CONFIG=1,\"a\",\"b", BadString { arg: 2, offset: 16 }),
            (b"AT*CONFIG=1,\"a\",\"", BadString { arg: 2, offset: 16 }),
            (
                b"AT*CONFIG=1,\"a\",\"b\"x",
                BadString { arg: 2, offset: 16 },
            ),
            (
                b"AT*CONFIG=1,\"a\",\"b\"\"",
                BadString { arg: 2, offset: 16 },
            ),
            (
                b"AT*CONFIG=1,\"a\"\"b\",\"c\"",
                BadString { arg: 1, offset: 12 },
            ),
            (
                b"AT*CONFIG=1,\"a\",\"\xff\"",
                BadString { arg: 2, offset: 16 },
            ),
            (
                b"AT*CONFIG=1,\"a\",\"\0\"",
                BadString { arg: 2, offset: 16 },
            ),
            (
                b"AT*CONFIG=1,\"a\",\"x\ry\"",
                BadString { arg: 2, offset: 16 },
            ),
            (
                b"AT*CONFIG=1, \"a\",\"b\"",
                BadString { arg: 1, offset: 12 },
            ),
        ];
        for (line, err) in cases {
            assert_eq!(
                parse_command(line),
                Err(*err),
                "{:?}",
                core::str::from_utf8(line)
            );
        }
    }

    #[test]
    fn accepted_integer_forms() {
        // Bit fields may be written as int32 (the drone's own reading).
        assert_eq!(
            parse_command(b"AT*REF=1,-1"),
            Ok(at(1, Command::Ref(RefFlags(u32::MAX))))
        );
        assert_eq!(
            parse_command(b"AT*REF=1,4294967295"),
            Ok(at(1, Command::Ref(RefFlags(u32::MAX))))
        );
        assert_eq!(
            parse_command(b"AT*CALIB=0,-2147483648"),
            Ok(at(0, Command::Calib { device: i32::MIN }))
        );
        assert_eq!(
            parse_command(b"AT*CALIB=0,-0"),
            Ok(at(0, Command::Calib { device: 0 }))
        );
        // Empty strings are fine.
        assert_eq!(
            parse_command(b"AT*CONFIG=1,\"\",\"\""),
            Ok(at(1, Command::Config { key: "", value: "" }))
        );
        // NaN survives a round trip by bits.
        let nan = f32::from_bits(0x7fc0_0001);
        let c = at(
            1,
            Command::Led {
                animation: 0,
                frequency: nan,
                duration: 0,
            },
        );
        let wire = enc(&c);
        let back = one(&wire).unwrap();
        assert!(back.bits_eq(&c));
        assert_ne!(back, c);
    }

    #[test]
    fn offsets_in_datagram() {
        let mut it = parse(b"AT*COMWDG=1\r\nAT*REF=2,x\r");
        assert!(it.next().unwrap().is_ok());
        assert_eq!(
            it.next(),
            Some(Err(AtError::BadInteger { arg: 1, offset: 22 }))
        );
        assert_eq!(it.next(), None);
    }
}
