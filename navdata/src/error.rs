//! The errors of navdata decoding and encoding.

/// Why a navdata packet (or a capture file) was rejected.
///
/// Every variant carries the facts needed to debug the input without a hex dump.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The input ended before a structure was complete.
    #[error("truncated: needed {needed} bytes, got {got}")]
    Truncated {
        /// Bytes the structure needs.
        needed: usize,
        /// Bytes that were available.
        got: usize,
    },
    /// The first word is not a navdata header (0x55667788 or 0x55667789).
    #[error("bad header 0x{found:08x}: not a navdata packet (expected 0x55667788)")]
    BadHeader {
        /// The word found at offset 0.
        found: u32,
    },
    /// The checksum option does not match the sum of the bytes before it.
    #[error("bad checksum: the packet says {expected}, its bytes sum to {computed}")]
    BadChecksum {
        /// The value carried by the checksum option.
        expected: u32,
        /// The 32-bit wrapping sum of every byte before the checksum option.
        computed: u32,
    },
    /// The packet has no checksum option (tag 0xFFFF); the drone always sends one.
    #[error("no checksum option (tag 0xffff) in the packet")]
    MissingChecksum,
    /// An option header declares a size below 4 (the SDK stops parsing on size 0).
    #[error(
        "option tag {tag} at offset {offset} declares size {size}, below its own 4-byte header"
    )]
    BadOptionSize {
        /// Byte offset of the option header in the packet.
        offset: usize,
        /// The option's tag.
        tag: u16,
        /// The declared size.
        size: u16,
    },
    /// An option's declared size runs past the end of the packet.
    #[error("option tag {tag} at offset {offset} declares {size} bytes, only {remaining} remain")]
    OptionOverrun {
        /// Byte offset of the option header in the packet.
        offset: usize,
        /// The option's tag.
        tag: u16,
        /// The declared size.
        size: u16,
        /// Bytes left in the packet from the option's start.
        remaining: usize,
    },
    /// The checksum option has a size other than 8.
    #[error("checksum option at offset {offset} has size {size}, expected 8")]
    BadChecksumSize {
        /// Byte offset of the checksum option.
        offset: usize,
        /// The declared size.
        size: u16,
    },
    /// Bytes follow the checksum option, which must be the last one.
    #[error("{count} bytes after the checksum option, which must end the packet")]
    TrailingBytes {
        /// How many bytes follow.
        count: usize,
    },
    /// More options than this crate keeps without allocating.
    #[error("more than {max} options in one packet")]
    TooManyOptions {
        /// The limit ([`crate::packet::MAX_OPTIONS`]).
        max: usize,
    },
    /// The output buffer is too small for the packet being emitted.
    #[error("output buffer too small: needed {needed} bytes, got {got}")]
    BufferTooSmall {
        /// Bytes the packet needs.
        needed: usize,
        /// Bytes available.
        got: usize,
    },
    /// An option's payload is larger than a u16 size field can say.
    #[error("option tag {tag} is {len} bytes long, more than an option can hold")]
    OptionTooLong {
        /// The option's tag.
        tag: u16,
        /// Its length in bytes including the 4-byte header.
        len: usize,
    },
    /// A capture file does not start with the capture magic.
    #[error("not an ADIS navdata capture (bad magic)")]
    BadCaptureMagic,
    /// A capture record declares an impossible length.
    #[error("capture record at offset {offset} declares {len} bytes, beyond the {max}-byte limit")]
    BadCaptureRecord {
        /// Byte offset of the record in the file.
        offset: usize,
        /// The declared packet length.
        len: u32,
        /// The largest navdata packet a capture may hold.
        max: usize,
    },
}
