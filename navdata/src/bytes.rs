//! Byte-wise little-endian reading and writing that cannot panic.
//!
//! Callers check lengths first; a read past the end yields zeros and sets `overrun`, a write past
//! the end is dropped and sets `overrun`, so a logic error surfaces as a typed error, never a panic.

/// A fixed-size little-endian wire value.
pub(crate) trait Wire: Sized {
    /// Encoded size in bytes.
    const SIZE: usize;
    /// Reads one value.
    fn read(r: &mut Reader<'_>) -> Self;
    /// Writes one value.
    fn write(&self, w: &mut Writer<'_>);
}

/// A cursor over bytes.
#[derive(Debug)]
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    pub(crate) overrun: bool,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Reader {
            buf,
            pos: 0,
            overrun: false,
        }
    }

    pub(crate) fn array<const N: usize>(&mut self) -> [u8; N] {
        let end = self.pos.saturating_add(N);
        match self.buf.get(self.pos..end) {
            Some(s) => {
                let mut a = [0u8; N];
                a.copy_from_slice(s);
                self.pos = end;
                a
            }
            None => {
                self.overrun = true;
                [0u8; N]
            }
        }
    }

    pub(crate) fn get<T: Wire>(&mut self) -> T {
        T::read(self)
    }
}

/// A cursor writing into a byte buffer.
#[derive(Debug)]
pub(crate) struct Writer<'a> {
    buf: &'a mut [u8],
    pub(crate) pos: usize,
    pub(crate) overrun: bool,
}

impl<'a> Writer<'a> {
    pub(crate) fn new(buf: &'a mut [u8]) -> Self {
        Writer {
            buf,
            pos: 0,
            overrun: false,
        }
    }

    pub(crate) fn bytes(&mut self, b: &[u8]) {
        let end = self.pos.saturating_add(b.len());
        match self.buf.get_mut(self.pos..end) {
            Some(s) => {
                s.copy_from_slice(b);
                self.pos = end;
            }
            None => self.overrun = true,
        }
    }

    pub(crate) fn put<T: Wire>(&mut self, v: &T) {
        v.write(self)
    }
}

macro_rules! wire_prim {
    ($($t:ty),*) => {$(
        impl Wire for $t {
            const SIZE: usize = core::mem::size_of::<$t>();
            #[inline]
            fn read(r: &mut Reader<'_>) -> Self {
                <$t>::from_le_bytes(r.array())
            }
            #[inline]
            fn write(&self, w: &mut Writer<'_>) {
                w.bytes(&self.to_le_bytes())
            }
        }
    )*};
}
wire_prim!(u8, i8, u16, i16, u32, i32, u64, f32, f64);

impl<T: Wire + Copy + Default, const N: usize> Wire for [T; N] {
    const SIZE: usize = T::SIZE * N;
    #[inline]
    fn read(r: &mut Reader<'_>) -> Self {
        let mut a = [T::default(); N];
        for v in a.iter_mut() {
            *v = T::read(r);
        }
        a
    }
    #[inline]
    fn write(&self, w: &mut Writer<'_>) {
        for v in self {
            v.write(w)
        }
    }
}

/// 32-bit wrapping sum of bytes: the navdata checksum.
#[inline]
pub(crate) fn checksum(bytes: &[u8]) -> u32 {
    bytes
        .iter()
        .fold(0u32, |a, &b| a.wrapping_add(u32::from(b)))
}
