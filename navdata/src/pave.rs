//! PaVE, the Parrot Video Encapsulation of the AR.Drone 2.0's video stream (TCP 5555).
//!
//! Each encoded frame on the video socket is preceded by a little-endian, packed header
//! (`parrot_video_encapsulation_t`, SDK 2.0 `Soft/Common/video_encapsulation.h`, 64 bytes):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | signature `"PaVE"` |
//! | 4 | 1 | version |
//! | 5 | 1 | video codec ([`CODEC_MPEG4_AVC`] = 4 for H.264) |
//! | 6 | 2 | header size (64; a parser skips what lies past the fields it knows) |
//! | 8 | 4 | payload size, bytes following the header |
//! | 12 | 2+2 | encoded stream width, height (macroblock multiples: 640 x 368) |
//! | 16 | 2+2 | display width, height (640 x 360) |
//! | 20 | 4 | frame number |
//! | 24 | 4 | timestamp, ms |
//! | 28 | 1+1 | total chunks, chunk index (unused: 1, 0) |
//! | 30 | 1 | frame type ([`FRAME_TYPE_IDR`], [`FRAME_TYPE_I`], [`FRAME_TYPE_P`]) |
//! | 31 | 1 | control ([`CONTROL_DATA`] = 0) |
//! | 32 | 4+4 | stream byte position, low and high words |
//! | 40 | 2 | stream id |
//! | 42 | 1+1 | total slices, slice index |
//! | 44 | 1+1 | header1 size (SPS bytes at the payload's start, 0 if none), header2 size (PPS) |
//! | 46 | 2 | reserved |
//! | 48 | 4 | advertised size |
//! | 52 | 12 | reserved |
//!
//! [`PaveHeader::parse`] and [`PaveHeader::emit`] convert one header; [`split_frame`] finds one
//! whole frame (header and payload) at the start of a stream buffer, with a bound on the
//! payload size so that a corrupt length cannot make a reader buffer without limit.

use crate::bytes::{Reader, Writer};

/// The first four bytes of every PaVE header.
pub const SIGNATURE: [u8; 4] = *b"PaVE";
/// Size of the header as the SDK defines it (and as [`PaveHeader::emit`] writes it), bytes.
pub const HEADER_LEN: usize = 64;
/// Largest header size [`PaveHeader::parse`] accepts (a `u16` field; larger ones are corrupt).
pub const MAX_HEADER_LEN: usize = 1024;
/// The version the simulator writes (the AR.Drone 2.0 firmware's encapsulation).
pub const VERSION: u8 = 2;

/// Codec: unknown.
pub const CODEC_UNKNOWN: u8 = 0;
/// Codec: VLIB (AR.Drone 1.0).
pub const CODEC_VLIB: u8 = 1;
/// Codec: P264 (AR.Drone 1.0).
pub const CODEC_P264: u8 = 2;
/// Codec: MPEG-4 part 2.
pub const CODEC_MPEG4_VISUAL: u8 = 3;
/// Codec: MPEG-4 part 10, H.264 (what the 2.0 streams on 5555).
pub const CODEC_MPEG4_AVC: u8 = 4;

/// Frame type: unknown.
pub const FRAME_TYPE_UNKNOWN: u8 = 0;
/// Frame type: headers (SPS, PPS) followed by an I-frame.
pub const FRAME_TYPE_IDR: u8 = 1;
/// Frame type: I-frame.
pub const FRAME_TYPE_I: u8 = 2;
/// Frame type: P-frame.
pub const FRAME_TYPE_P: u8 = 3;
/// Frame type: headers only.
pub const FRAME_TYPE_HEADERS: u8 = 4;

/// Control: an ordinary data frame.
pub const CONTROL_DATA: u8 = 0;
/// Control bit: an advertised frame.
pub const CONTROL_ADVERTISEMENT: u8 = 1;
/// Control bit: the last frame of the stream.
pub const CONTROL_LAST_FRAME: u8 = 1 << 1;

/// Why bytes are not a PaVE header (or frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PaveError {
    /// The input ended before the header (or the output buffer is too small for it).
    #[error("PaVE truncated: needed {needed} bytes, got {got}")]
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        got: usize,
    },
    /// The first four bytes are not `"PaVE"`.
    #[error("not a PaVE header: signature {found:02x?}")]
    BadSignature {
        /// The four bytes found.
        found: [u8; 4],
    },
    /// The header size field is below the 64 bytes of the fields, or above [`MAX_HEADER_LEN`].
    #[error("PaVE header size {size} outside 64..={MAX_HEADER_LEN}")]
    BadHeaderSize {
        /// The declared size.
        size: u16,
    },
    /// The payload size exceeds the reader's bound.
    #[error("PaVE payload of {size} bytes exceeds the bound of {max}")]
    PayloadTooLarge {
        /// The declared size.
        size: u32,
        /// The reader's bound.
        max: usize,
    },
}

/// One PaVE header, every field as on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PaveHeader {
    /// Version code.
    pub version: u8,
    /// Codec of the payload (`CODEC_*`).
    pub video_codec: u8,
    /// Header size, bytes (the payload starts this far from the signature).
    pub header_size: u16,
    /// Payload size, bytes.
    pub payload_size: u32,
    /// Encoded width, pixels.
    pub encoded_width_px: u16,
    /// Encoded height, pixels.
    pub encoded_height_px: u16,
    /// Display width, pixels.
    pub display_width_px: u16,
    /// Display height, pixels.
    pub display_height_px: u16,
    /// Frame number.
    pub frame_number: u32,
    /// Timestamp, ms.
    pub timestamp_ms: u32,
    /// Total chunks (unused by the 2.0: 1).
    pub total_chunks: u8,
    /// Chunk index (unused: 0).
    pub chunk_index: u8,
    /// Frame type (`FRAME_TYPE_*`).
    pub frame_type: u8,
    /// Control bits (`CONTROL_*`).
    pub control: u8,
    /// Byte position of the payload in the encoded stream.
    pub stream_byte_position: u64,
    /// Stream id.
    pub stream_id: u16,
    /// Slices in the frame.
    pub total_slices: u8,
    /// Index of this slice.
    pub slice_index: u8,
    /// Bytes of SPS at the payload's start (0: none).
    pub header1_size: u8,
    /// Bytes of PPS after the SPS (0: none).
    pub header2_size: u8,
    /// Size of advertised frames.
    pub advertised_size: u32,
}

impl PaveHeader {
    /// Decodes the header at the start of `bytes` (the payload is not needed). Fields past the
    /// 64 bytes the SDK defines (a larger `header_size`) are skipped by [`split_frame`].
    pub fn parse(bytes: &[u8]) -> Result<PaveHeader, PaveError> {
        let got = bytes.len();
        let b = bytes.get(..HEADER_LEN).ok_or(PaveError::Truncated {
            needed: HEADER_LEN,
            got,
        })?;
        let mut r = Reader::new(b);
        let sig: [u8; 4] = r.array();
        if sig != SIGNATURE {
            return Err(PaveError::BadSignature { found: sig });
        }
        let version = r.get::<u8>();
        let video_codec = r.get::<u8>();
        let header_size = r.get::<u16>();
        if usize::from(header_size) < HEADER_LEN || usize::from(header_size) > MAX_HEADER_LEN {
            return Err(PaveError::BadHeaderSize { size: header_size });
        }
        let payload_size = r.get::<u32>();
        let encoded_width_px = r.get::<u16>();
        let encoded_height_px = r.get::<u16>();
        let display_width_px = r.get::<u16>();
        let display_height_px = r.get::<u16>();
        let frame_number = r.get::<u32>();
        let timestamp_ms = r.get::<u32>();
        let total_chunks = r.get::<u8>();
        let chunk_index = r.get::<u8>();
        let frame_type = r.get::<u8>();
        let control = r.get::<u8>();
        let lw = r.get::<u32>();
        let uw = r.get::<u32>();
        let stream_id = r.get::<u16>();
        let total_slices = r.get::<u8>();
        let slice_index = r.get::<u8>();
        let header1_size = r.get::<u8>();
        let header2_size = r.get::<u8>();
        let _reserved2: [u8; 2] = r.array();
        let advertised_size = r.get::<u32>();
        Ok(PaveHeader {
            version,
            video_codec,
            header_size,
            payload_size,
            encoded_width_px,
            encoded_height_px,
            display_width_px,
            display_height_px,
            frame_number,
            timestamp_ms,
            total_chunks,
            chunk_index,
            frame_type,
            control,
            stream_byte_position: u64::from(uw) << 32 | u64::from(lw),
            stream_id,
            total_slices,
            slice_index,
            header1_size,
            header2_size,
            advertised_size,
        })
    }

    /// Writes the 64 bytes of the header into `out` (whatever `header_size` says: a header
    /// larger than 64 is padded with zeros by the caller) and returns 64.
    pub fn emit(&self, out: &mut [u8]) -> Result<usize, PaveError> {
        let got = out.len();
        let o = out.get_mut(..HEADER_LEN).ok_or(PaveError::Truncated {
            needed: HEADER_LEN,
            got,
        })?;
        o.fill(0);
        let mut w = Writer::new(o);
        w.bytes(&SIGNATURE);
        w.put(&self.version);
        w.put(&self.video_codec);
        w.put(&self.header_size);
        w.put(&self.payload_size);
        w.put(&self.encoded_width_px);
        w.put(&self.encoded_height_px);
        w.put(&self.display_width_px);
        w.put(&self.display_height_px);
        w.put(&self.frame_number);
        w.put(&self.timestamp_ms);
        w.put(&self.total_chunks);
        w.put(&self.chunk_index);
        w.put(&self.frame_type);
        w.put(&self.control);
        w.put(&(self.stream_byte_position as u32));
        w.put(&((self.stream_byte_position >> 32) as u32));
        w.put(&self.stream_id);
        w.put(&self.total_slices);
        w.put(&self.slice_index);
        w.put(&self.header1_size);
        w.put(&self.header2_size);
        w.bytes(&[0, 0]);
        w.put(&self.advertised_size);
        Ok(HEADER_LEN)
    }
}

/// One whole frame found by [`split_frame`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSpan {
    /// Its header.
    pub header: PaveHeader,
    /// Where the payload starts in the buffer (the header size).
    pub payload_start: usize,
    /// Bytes of the buffer the frame occupies (header and payload): drop them to go on.
    pub total_len: usize,
}

/// Finds the frame at the start of `buf`: `Ok(None)` while the header or the payload is still
/// incomplete, an error if the bytes are not a PaVE frame or its payload exceeds
/// `max_payload` bytes (so a reader never buffers more than `max_payload` + [`MAX_HEADER_LEN`]).
pub fn split_frame(buf: &[u8], max_payload: usize) -> Result<Option<FrameSpan>, PaveError> {
    let header = match PaveHeader::parse(buf) {
        Ok(h) => h,
        Err(PaveError::Truncated { .. }) => {
            // A prefix of a header: wait, unless the signature already mismatches.
            let n = buf.len().min(4);
            return match (buf.get(..n), SIGNATURE.get(..n)) {
                (Some(a), Some(b)) if a == b => Ok(None),
                _ => {
                    let mut found = [0u8; 4];
                    for (f, b) in found.iter_mut().zip(buf) {
                        *f = *b;
                    }
                    Err(PaveError::BadSignature { found })
                }
            };
        }
        Err(e) => return Err(e),
    };
    let payload = usize::try_from(header.payload_size).unwrap_or(usize::MAX);
    if payload > max_payload {
        return Err(PaveError::PayloadTooLarge {
            size: header.payload_size,
            max: max_payload,
        });
    }
    let payload_start = usize::from(header.header_size);
    let total_len = payload_start.saturating_add(payload);
    if buf.len() < total_len {
        return Ok(None);
    }
    Ok(Some(FrameSpan {
        header,
        payload_start,
        total_len,
    }))
}
