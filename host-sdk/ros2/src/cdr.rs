//! Plain CDR (OMG CDR as ROS 2 puts it on the wire: XCDR1, little endian), the encoding of
//! every ROS 2 message on DDS and in ROS 2 bags: a 4-byte encapsulation header (`00 01 00 00`,
//! CDR_LE), then each field aligned to its own size (counted from the end of the header);
//! strings as a `u32` length that counts a terminating NUL, the bytes and the NUL; sequences as
//! a `u32` count and the elements.
//!
//! The reader takes untrusted bytes (a DDS sample from anyone on the network): every length
//! is checked against what is left, strings must be UTF-8 and NUL-terminated, and it never
//! panics.

/// CDR_LE, the encapsulation ROS 2 writes.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// CDR_BE, which a reader must also take.
pub const CDR_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// The longest string the reader takes, bytes (a frame id, a command).
pub const MAX_STRING: usize = 256;

/// What can be wrong with a CDR message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Shorter than the 4-byte encapsulation header.
    #[error("no CDR encapsulation header")]
    NoHeader,
    /// An encapsulation this reader does not take (XCDR2, parameter lists).
    #[error("unsupported CDR encapsulation {0:02x}{1:02x} (plain CDR only: 0000 or 0001)")]
    Encapsulation(u8, u8),
    /// The message ends inside a field.
    #[error("the message ends inside a field")]
    Truncated,
    /// A string without its NUL, or longer than [`MAX_STRING`].
    #[error("bad string (no terminating NUL, or longer than {MAX_STRING} bytes)")]
    BadString,
    /// A string that is not UTF-8.
    #[error("string is not UTF-8")]
    NotUtf8,
}

/// Writes one CDR_LE message.
#[derive(Debug, Clone)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Default for Writer {
    fn default() -> Self {
        Writer::new()
    }
}

impl Writer {
    /// A message with its encapsulation header.
    pub fn new() -> Writer {
        let mut buf = Vec::with_capacity(128);
        buf.extend_from_slice(&CDR_LE);
        Writer { buf }
    }

    fn align(&mut self, n: usize) {
        let pad = (n - (self.buf.len() - 4) % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// A `uint8` / `bool`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float32`.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `string`.
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A sequence's count.
    pub fn count(&mut self, n: usize) {
        self.u32(n as u32);
    }

    /// The message.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads one CDR message (either byte order).
#[derive(Debug, Clone)]
pub struct Reader<'a> {
    body: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> Reader<'a> {
    /// The message `bytes`, header included.
    pub fn new(bytes: &'a [u8]) -> Result<Reader<'a>, CdrError> {
        let (head, body) = bytes.split_at_checked(4).ok_or(CdrError::NoHeader)?;
        let little = match [head[0], head[1]] {
            [0, 1] => true,
            [0, 0] => false,
            [a, b] => return Err(CdrError::Encapsulation(a, b)),
        };
        Ok(Reader {
            body,
            pos: 0,
            little,
        })
    }

    fn take<const N: usize>(&mut self) -> Result<[u8; N], CdrError> {
        let pad = (N - self.pos % N) % N;
        let start = self.pos.checked_add(pad).ok_or(CdrError::Truncated)?;
        let end = start.checked_add(N).ok_or(CdrError::Truncated)?;
        let s = self.body.get(start..end).ok_or(CdrError::Truncated)?;
        self.pos = end;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        if !self.little {
            a.reverse();
        }
        Ok(a)
    }

    /// A `uint8` / `bool`.
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take::<1>()?[0])
    }

    /// A `uint32`.
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.take()?))
    }

    /// An `int32`.
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.take()?))
    }

    /// A `float32`.
    pub fn f32(&mut self) -> Result<f32, CdrError> {
        Ok(f32::from_le_bytes(self.take()?))
    }

    /// A `float64`.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.take()?))
    }

    /// A `string` (at most [`MAX_STRING`] bytes).
    pub fn string(&mut self) -> Result<String, CdrError> {
        let n = self.u32()? as usize;
        if n == 0 || n > MAX_STRING + 1 {
            return Err(CdrError::BadString);
        }
        let end = self.pos.checked_add(n).ok_or(CdrError::Truncated)?;
        let s = self.body.get(self.pos..end).ok_or(CdrError::Truncated)?;
        let (text, nul) = s.split_at(n - 1);
        if nul != [0] {
            return Err(CdrError::BadString);
        }
        self.pos = end;
        std::str::from_utf8(text)
            .map(str::to_owned)
            .map_err(|_| CdrError::NotUtf8)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_after_the_header() {
        let mut w = Writer::new();
        w.u8(7);
        w.f64(1.0);
        w.string("ab");
        let b = w.finish();
        // header, u8, 7 pad bytes, f64, len 3, "ab\0"
        assert_eq!(b.len(), 4 + 1 + 7 + 8 + 4 + 3);
        let mut r = Reader::new(&b).unwrap();
        assert_eq!(r.u8().unwrap(), 7);
        assert_eq!(r.f64().unwrap(), 1.0);
        assert_eq!(r.string().unwrap(), "ab");
        assert_eq!(r.u32(), Err(CdrError::Truncated));
    }

    #[test]
    fn big_endian_is_read_and_others_refused() {
        let b = [0, 0, 0, 0, 0, 0, 0, 5];
        assert_eq!(Reader::new(&b).unwrap().u32().unwrap(), 5);
        assert_eq!(
            Reader::new(&[0, 7, 0, 0]).err(),
            Some(CdrError::Encapsulation(0, 7))
        );
        assert_eq!(Reader::new(&[0, 1]).err(), Some(CdrError::NoHeader));
    }

    #[test]
    fn strings_need_their_nul() {
        let b = [0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b'];
        assert_eq!(Reader::new(&b).unwrap().string(), Err(CdrError::BadString));
        let b = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff];
        assert_eq!(Reader::new(&b).unwrap().string(), Err(CdrError::BadString));
    }
}
