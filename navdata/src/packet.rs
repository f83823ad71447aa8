//! Navdata packets: the checked view ([`NavdataView`]) and the typed representation
//! ([`Navdata`]).
//!
//! ```text
//! offset  type  field
//! 0       u32   header 0x55667788
//! 4       u32   drone state (see DroneState)
//! 8       u32   sequence number
//! 12      u32   vision_defined
//! 16..    options: u16 tag, u16 size (including these 4 bytes), payload
//! last    checksum option: tag 0xFFFF, size 8, u32 = wrapping sum of all bytes before it
//! ```
//! All little-endian and packed: options start at any offset.

use crate::bytes::{checksum, Reader, Writer};
use crate::error::Error;
use crate::options::{NavOption, RawOption, CHECKSUM_TAG, OPTION_HEADER_LEN};
use crate::state::DroneState;

/// The navdata header word.
pub const NAVDATA_HEADER: u32 = 0x5566_7788;
/// A second header value some firmware and clients use (node-ar-drone accepts it).
pub const NAVDATA_HEADER_ALT: u32 = 0x5566_7789;
/// Length of the fixed packet header (header, state, sequence, vision flag).
pub const HEADER_LEN: usize = 16;
/// Length of the checksum option.
pub const CHECKSUM_LEN: usize = 8;
/// The smallest valid packet: the header and the checksum option (a bootstrap packet).
pub const MIN_PACKET_LEN: usize = HEADER_LEN + CHECKSUM_LEN;
/// The SDK's receive buffer size (`NAVDATA_MAX_SIZE`); full packets are 1916 bytes on fw 2.x.
pub const MAX_PACKET_LEN: usize = 4096;
/// How many options (besides the checksum) a [`Navdata`] holds without allocating.
pub const MAX_OPTIONS: usize = 48;

/// A checked, zero-copy view of a navdata packet.
///
/// [`NavdataView::new_checked`] validates the header, walks every option (sizes at least 4, none
/// running past the end), requires the checksum option to end the packet and verifies it. After
/// that the accessors cannot fail.
#[derive(Debug, Clone, Copy)]
pub struct NavdataView<'a> {
    buf: &'a [u8],
    checksum_offset: usize,
}

fn u32_at(buf: &[u8], offset: usize) -> u32 {
    let mut r = Reader::new(buf.get(offset..).unwrap_or(&[]));
    r.get()
}

fn u16_at(buf: &[u8], offset: usize) -> u16 {
    let mut r = Reader::new(buf.get(offset..).unwrap_or(&[]));
    r.get()
}

impl<'a> NavdataView<'a> {
    /// Validates `buf` as one navdata packet.
    pub fn new_checked(buf: &'a [u8]) -> Result<Self, Error> {
        if buf.len() < HEADER_LEN {
            return Err(Error::Truncated {
                needed: MIN_PACKET_LEN,
                got: buf.len(),
            });
        }
        let header = u32_at(buf, 0);
        if header != NAVDATA_HEADER && header != NAVDATA_HEADER_ALT {
            return Err(Error::BadHeader { found: header });
        }
        let mut offset = HEADER_LEN;
        loop {
            let remaining = buf.len() - offset;
            if remaining == 0 {
                return Err(Error::MissingChecksum);
            }
            if remaining < OPTION_HEADER_LEN {
                return Err(Error::Truncated {
                    needed: offset + OPTION_HEADER_LEN,
                    got: buf.len(),
                });
            }
            let tag = u16_at(buf, offset);
            let size = u16_at(buf, offset + 2);
            if usize::from(size) < OPTION_HEADER_LEN {
                return Err(Error::BadOptionSize { offset, tag, size });
            }
            if usize::from(size) > remaining {
                return Err(Error::OptionOverrun {
                    offset,
                    tag,
                    size,
                    remaining,
                });
            }
            if tag == CHECKSUM_TAG {
                if usize::from(size) != CHECKSUM_LEN {
                    return Err(Error::BadChecksumSize { offset, size });
                }
                let after = remaining - CHECKSUM_LEN;
                if after != 0 {
                    return Err(Error::TrailingBytes { count: after });
                }
                let expected = u32_at(buf, offset + OPTION_HEADER_LEN);
                let computed = checksum(buf.get(..offset).unwrap_or(&[]));
                if expected != computed {
                    return Err(Error::BadChecksum { expected, computed });
                }
                return Ok(NavdataView {
                    buf,
                    checksum_offset: offset,
                });
            }
            offset += usize::from(size);
        }
    }

    /// The packet's bytes.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.buf
    }

    /// The header word (0x55667788, or 0x55667789).
    pub fn header(&self) -> u32 {
        u32_at(self.buf, 0)
    }

    /// The drone state word.
    pub fn state(&self) -> DroneState {
        DroneState(u32_at(self.buf, 4))
    }

    /// The sequence number.
    pub fn sequence(&self) -> u32 {
        u32_at(self.buf, 8)
    }

    /// The vision_defined flag.
    pub fn vision_defined(&self) -> u32 {
        u32_at(self.buf, 12)
    }

    /// The value of the checksum option (verified equal to the bytes' sum).
    pub fn checksum(&self) -> u32 {
        u32_at(self.buf, self.checksum_offset + OPTION_HEADER_LEN)
    }

    /// Every option before the checksum option, in packet order, as raw bytes.
    pub fn options(&self) -> OptionIter<'a> {
        OptionIter {
            buf: self.buf.get(..self.checksum_offset).unwrap_or(&[]),
            offset: HEADER_LEN,
        }
    }
}

/// Iterator over the options of a checked packet.
#[derive(Debug, Clone)]
pub struct OptionIter<'a> {
    buf: &'a [u8],
    offset: usize,
}

impl<'a> Iterator for OptionIter<'a> {
    type Item = RawOption<'a>;

    fn next(&mut self) -> Option<RawOption<'a>> {
        let tag = u16_at(self.buf, self.offset);
        let size = usize::from(u16_at(self.buf, self.offset + 2));
        let data = self
            .buf
            .get(self.offset + OPTION_HEADER_LEN..self.offset.checked_add(size)?)?;
        self.offset += size;
        Some(RawOption { tag, data })
    }
}

/// A decoded navdata packet: the header fields and the options in packet order.
///
/// Parsing validates the packet and indexes its options; each option is decoded to its typed
/// struct when asked for ([`Navdata::options`], or an accessor such as [`Navdata::demo`]), from
/// the packet's bytes. So a `Navdata` is small (about 1.2 KB) and cheap to return, and a reader
/// pays only for the options it reads. It borrows the packet. `emit` writes the options' bytes
/// back in order with a fresh checksum: `emit(parse(bytes)) == bytes` for every accepted packet.
/// To build or change a packet, use [`NavdataBuilder`].
#[derive(Debug, Clone, PartialEq)]
pub struct Navdata<'a> {
    /// The header word (0x55667788, or 0x55667789).
    pub header: u32,
    /// The drone state bits.
    pub state: DroneState,
    /// The sequence number.
    pub sequence: u32,
    /// The vision_defined flag.
    pub vision_defined: u32,
    entries: heapless::Vec<RawOption<'a>, MAX_OPTIONS>,
}

impl<'a> Navdata<'a> {
    /// Validates and indexes a packet.
    pub fn parse(buf: &'a [u8]) -> Result<Self, Error> {
        Self::from_view(&NavdataView::new_checked(buf)?)
    }

    /// Indexes a checked view.
    pub fn from_view(view: &NavdataView<'a>) -> Result<Self, Error> {
        let mut nav = Navdata {
            header: view.header(),
            state: view.state(),
            sequence: view.sequence(),
            vision_defined: view.vision_defined(),
            entries: heapless::Vec::new(),
        };
        for raw in view.options() {
            nav.entries
                .push(raw)
                .map_err(|_| Error::TooManyOptions { max: MAX_OPTIONS })?;
        }
        Ok(nav)
    }

    /// Every option before the checksum, decoded, in packet order.
    pub fn options(&self) -> impl ExactSizeIterator<Item = NavOption<'a>> + '_ {
        self.entries
            .iter()
            .map(|r| NavOption::decode(r.tag, r.data))
    }

    /// Every option as its tag and payload bytes, in packet order.
    pub fn raw(&self) -> &[RawOption<'a>] {
        &self.entries
    }

    /// Number of options (the checksum option not counted).
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether the packet has no option but the checksum (a bootstrap packet).
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Options this crate has no typed layout for: unknown tags, or known tags of an unexpected
    /// size.
    pub fn raw_options(&self) -> impl Iterator<Item = RawOption<'a>> + '_ {
        self.options().filter_map(|o| match o {
            NavOption::Raw(r) => Some(r),
            _ => None,
        })
    }

    /// The first option of layout `T`, decoded.
    pub(crate) fn get<T: crate::options::OptionLayout + crate::bytes::Wire>(&self) -> Option<T> {
        self.entries
            .iter()
            .find(|r| {
                r.tag == T::TAG
                    && r.data.len() + OPTION_HEADER_LEN == <T as crate::options::OptionLayout>::SIZE
            })
            .map(|r| crate::bytes::Reader::new(r.data).get())
    }

    /// The number of bytes [`Navdata::emit`] writes (the parsed packet's length).
    pub fn buffer_len(&self) -> usize {
        HEADER_LEN
            + self
                .entries
                .iter()
                .map(|r| r.data.len() + OPTION_HEADER_LEN)
                .sum::<usize>()
            + CHECKSUM_LEN
    }

    /// Writes the packet, with its checksum, into `out`; returns the bytes written.
    pub fn emit(&self, out: &mut [u8]) -> Result<usize, Error> {
        emit_packet(
            [
                self.header,
                self.state.0,
                self.sequence,
                self.vision_defined,
            ],
            self.entries.iter().map(|r| {
                (
                    r.tag,
                    r.data.len() + OPTION_HEADER_LEN,
                    Payload::Bytes(r.data),
                )
            }),
            self.buffer_len(),
            out,
        )
    }

    /// A builder holding this packet's options, typed, to change and re-emit.
    pub fn to_builder(&self) -> NavdataBuilder<'a> {
        let mut b = NavdataBuilder {
            header: self.header,
            state: self.state,
            sequence: self.sequence,
            vision_defined: self.vision_defined,
            options: heapless::Vec::new(),
        };
        for o in self.options() {
            // Both hold at most MAX_OPTIONS.
            let _ = b.options.push(o);
        }
        b
    }
}

enum Payload<'x, 'a> {
    Bytes(&'x [u8]),
    Typed(&'x NavOption<'a>),
}

fn emit_packet<'x, 'a: 'x>(
    words: [u32; 4],
    options: impl Iterator<Item = (u16, usize, Payload<'x, 'a>)>,
    needed: usize,
    out: &mut [u8],
) -> Result<usize, Error> {
    let got = out.len();
    if got < needed {
        return Err(Error::BufferTooSmall { needed, got });
    }
    let mut w = Writer::new(out);
    for word in words {
        w.put(&word);
    }
    for (tag, len, payload) in options {
        let size = u16::try_from(len).map_err(|_| Error::OptionTooLong { tag, len })?;
        w.put(&tag);
        w.put(&size);
        match payload {
            Payload::Bytes(b) => w.bytes(b),
            Payload::Typed(o) => o.write_payload(&mut w),
        }
    }
    let (body_len, overrun) = (w.pos, w.overrun);
    let (body, rest) = out
        .split_at_mut_checked(body_len)
        .ok_or(Error::BufferTooSmall { needed, got })?;
    let sum = checksum(body);
    let mut w = Writer::new(rest);
    w.put(&CHECKSUM_TAG);
    w.put(&(CHECKSUM_LEN as u16));
    w.put(&sum);
    if overrun || w.overrun || body_len + w.pos != needed {
        return Err(Error::BufferTooSmall { needed, got });
    }
    Ok(needed)
}

/// A navdata packet being built from typed options (the simulator's packets, test packets).
#[derive(Debug, Clone, PartialEq)]
pub struct NavdataBuilder<'a> {
    /// The header word ([`NAVDATA_HEADER`]).
    pub header: u32,
    /// The drone state bits.
    pub state: DroneState,
    /// The sequence number.
    pub sequence: u32,
    /// The vision_defined flag.
    pub vision_defined: u32,
    /// The options before the checksum, in order.
    pub options: heapless::Vec<NavOption<'a>, MAX_OPTIONS>,
}

impl<'a> NavdataBuilder<'a> {
    /// An empty packet (a bootstrap packet when emitted as is).
    pub fn new(state: DroneState, sequence: u32) -> Self {
        NavdataBuilder {
            header: NAVDATA_HEADER,
            state,
            sequence,
            vision_defined: 0,
            options: heapless::Vec::new(),
        }
    }

    /// Appends an option.
    pub fn push(&mut self, option: impl Into<NavOption<'a>>) -> Result<(), Error> {
        self.options
            .push(option.into())
            .map_err(|_| Error::TooManyOptions { max: MAX_OPTIONS })
    }

    /// The number of bytes [`NavdataBuilder::emit`] writes.
    pub fn buffer_len(&self) -> usize {
        HEADER_LEN
            + self
                .options
                .iter()
                .map(NavOption::encoded_len)
                .sum::<usize>()
            + CHECKSUM_LEN
    }

    /// Writes the packet, with its checksum, into `out`; returns the bytes written.
    pub fn emit(&self, out: &mut [u8]) -> Result<usize, Error> {
        emit_packet(
            [
                self.header,
                self.state.0,
                self.sequence,
                self.vision_defined,
            ],
            self.options
                .iter()
                .map(|o| (o.tag(), o.encoded_len(), Payload::Typed(o))),
            self.buffer_len(),
            out,
        )
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::indexing_slicing)]
    use super::*;

    const BOOT: &[u8] = include_bytes!("../tests/fixtures/navdata-bootstrap.bin");

    #[test]
    fn bootstrap_decodes() {
        let nav = Navdata::parse(BOOT).unwrap();
        assert_eq!(nav.state, DroneState(0x4f80_0c10));
        assert_eq!(nav.sequence, 1);
        assert_eq!(nav.vision_defined, 0);
        assert!(nav.is_empty());
        assert_eq!(NavdataView::new_checked(BOOT).unwrap().checksum(), 678);
        let mut out = [0u8; 64];
        let n = nav.emit(&mut out).unwrap();
        assert_eq!(&out[..n], BOOT);
    }

    #[test]
    fn errors_carry_facts() {
        assert_eq!(
            NavdataView::new_checked(&BOOT[..10]).unwrap_err(),
            Error::Truncated {
                needed: 24,
                got: 10
            }
        );
        let mut bad = BOOT.to_vec();
        bad[0] = 0;
        assert!(matches!(
            NavdataView::new_checked(&bad),
            Err(Error::BadHeader { found: 0x5566_7700 })
        ));
        assert_eq!(
            NavdataView::new_checked(&BOOT[..16]).unwrap_err(),
            Error::MissingChecksum
        );
        let mut bad = BOOT.to_vec();
        bad[8] = 2; // sequence 2: checksum now off by one
        assert_eq!(
            NavdataView::new_checked(&bad).unwrap_err(),
            Error::BadChecksum {
                expected: 678,
                computed: 679
            }
        );
        let mut long = BOOT.to_vec();
        long.push(0);
        assert_eq!(
            NavdataView::new_checked(&long).unwrap_err(),
            Error::TrailingBytes { count: 1 }
        );
    }

    #[test]
    fn zero_size_option_is_an_error() {
        let mut p = BOOT[..16].to_vec();
        p.extend_from_slice(&[0, 0, 0, 0]);
        p.extend_from_slice(&BOOT[16..]);
        assert_eq!(
            NavdataView::new_checked(&p).unwrap_err(),
            Error::BadOptionSize {
                offset: 16,
                tag: 0,
                size: 0
            }
        );
    }

    #[test]
    fn emit_reports_small_buffer() {
        let nav = Navdata::parse(BOOT).unwrap();
        let mut out = [0u8; 23];
        assert_eq!(
            nav.emit(&mut out).unwrap_err(),
            Error::BufferTooSmall {
                needed: 24,
                got: 23
            }
        );
    }
}
