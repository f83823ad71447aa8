//! The ADIS navdata capture format, written by `adis navdata capture` and read by
//! `adis navdata decode`.
//!
//! ```text
//! file   := magic record*
//! magic  := "ADISNAV1"                      8 bytes
//! record := t_us:u64le  len:u32le  packet:[u8; len]
//! ```
//! `t_us` is the receive time in microseconds since the Unix epoch (host clock); `packet` is one
//! UDP datagram exactly as received from port 5554 (valid or not: a capture records what came).
//! `len` is at most [`crate::packet::MAX_PACKET_LEN`]. A file that ends inside a record is
//! truncated: the reader reports it after the complete records.

use crate::bytes::{Reader, Writer};
use crate::error::Error;
use crate::packet::MAX_PACKET_LEN;

/// The 8 bytes every capture file starts with.
pub const MAGIC: [u8; 8] = *b"ADISNAV1";
/// Bytes of a record header (timestamp and length).
pub const RECORD_HEADER_LEN: usize = 12;

/// One captured datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Record<'a> {
    /// Receive time, microseconds since the Unix epoch.
    pub t_us: u64,
    /// The datagram.
    pub packet: &'a [u8],
}

/// Whether `bytes` start like a capture file.
pub fn is_capture(bytes: &[u8]) -> bool {
    bytes.get(..MAGIC.len()) == Some(&MAGIC[..])
}

/// Reads the records of a capture file.
pub fn records(file: &[u8]) -> Result<Records<'_>, Error> {
    if !is_capture(file) {
        return Err(Error::BadCaptureMagic);
    }
    Ok(Records {
        file,
        offset: MAGIC.len(),
    })
}

/// Iterator over capture records; yields an error once and then stops on a damaged record.
#[derive(Debug, Clone)]
pub struct Records<'a> {
    file: &'a [u8],
    offset: usize,
}

impl<'a> Iterator for Records<'a> {
    type Item = Result<Record<'a>, Error>;

    fn next(&mut self) -> Option<Self::Item> {
        let rest = self.file.get(self.offset..)?;
        if rest.is_empty() {
            return None;
        }
        let offset = self.offset;
        self.offset = self.file.len(); // stop after an error
        if rest.len() < RECORD_HEADER_LEN {
            return Some(Err(Error::Truncated {
                needed: offset + RECORD_HEADER_LEN,
                got: self.file.len(),
            }));
        }
        let mut r = Reader::new(rest);
        let t_us: u64 = r.get();
        let len: u32 = r.get();
        let Ok(n) = usize::try_from(len) else {
            return Some(Err(Error::BadCaptureRecord {
                offset,
                len,
                max: MAX_PACKET_LEN,
            }));
        };
        if n > MAX_PACKET_LEN {
            return Some(Err(Error::BadCaptureRecord {
                offset,
                len,
                max: MAX_PACKET_LEN,
            }));
        }
        let Some(packet) = rest.get(RECORD_HEADER_LEN..RECORD_HEADER_LEN + n) else {
            return Some(Err(Error::Truncated {
                needed: offset + RECORD_HEADER_LEN + n,
                got: self.file.len(),
            }));
        };
        self.offset = offset + RECORD_HEADER_LEN + n;
        Some(Ok(Record { t_us, packet }))
    }
}

/// Writes one record into `out`; returns the bytes written.
pub fn encode_record(t_us: u64, packet: &[u8], out: &mut [u8]) -> Result<usize, Error> {
    let needed = RECORD_HEADER_LEN + packet.len();
    let len = u32::try_from(packet.len())
        .ok()
        .filter(|_| packet.len() <= MAX_PACKET_LEN);
    let Some(len) = len else {
        return Err(Error::BadCaptureRecord {
            offset: 0,
            len: u32::try_from(packet.len()).unwrap_or(u32::MAX),
            max: MAX_PACKET_LEN,
        });
    };
    if out.len() < needed {
        return Err(Error::BufferTooSmall {
            needed,
            got: out.len(),
        });
    }
    let mut w = Writer::new(out);
    w.put(&t_us);
    w.put(&len);
    w.bytes(packet);
    Ok(w.pos)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::indexing_slicing)]
    use super::*;

    #[test]
    fn round_trip_and_truncation() {
        let mut file = [0u8; 64];
        file[..8].copy_from_slice(&MAGIC);
        let n1 = encode_record(7, b"abc", &mut file[8..]).unwrap();
        let n2 = encode_record(9, b"de", &mut file[8 + n1..]).unwrap();
        let end = 8 + n1 + n2;
        let recs: heapless::Vec<_, 4> = records(&file[..end]).unwrap().collect();
        assert_eq!(
            recs[0],
            Ok(Record {
                t_us: 7,
                packet: b"abc"
            })
        );
        assert_eq!(
            recs[1],
            Ok(Record {
                t_us: 9,
                packet: b"de"
            })
        );
        assert_eq!(recs.len(), 2);
        let recs: heapless::Vec<_, 4> = records(&file[..end - 1]).unwrap().collect();
        assert_eq!(recs.len(), 2);
        assert_eq!(
            recs[1],
            Err(Error::Truncated {
                needed: end,
                got: end - 1
            })
        );
        assert_eq!(records(b"ADISNAV0").unwrap_err(), Error::BadCaptureMagic);
    }

    #[test]
    fn oversized_record_rejected() {
        let mut file = [0u8; 20];
        file[..8].copy_from_slice(&MAGIC);
        file[16..20].copy_from_slice(&5000u32.to_le_bytes());
        let first = records(&file).unwrap().next().unwrap();
        assert_eq!(
            first,
            Err(Error::BadCaptureRecord {
                offset: 8,
                len: 5000,
                max: MAX_PACKET_LEN
            })
        );
    }
}
