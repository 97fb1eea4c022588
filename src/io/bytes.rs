//! Binary encoding, shared by the checkpoint format, the OpenVDB worker's replies and the PLY
//! reader and writer. Everything upres writes is little-endian; [`ByteReader`] also reads
//! big-endian input (PLY `binary_big_endian`).
//!
//! Reads are bounds-checked: input that is too short gives `None` (the caller names what is
//! damaged), never a panic. Bulk decoders read whole elements and ignore a partial one at the
//! end; callers check the length first where it matters.

use crate::math::Vec3;
use std::marker::PhantomData;

/// The order of the bytes of a multi-byte value: [`Little`] or [`Big`].
pub trait ByteOrder {
    /// The `u16` of these bytes.
    fn u16(b: [u8; 2]) -> u16;
    /// The `u32` of these bytes.
    fn u32(b: [u8; 4]) -> u32;
    /// The `u64` of these bytes.
    fn u64(b: [u8; 8]) -> u64;
}

/// Least significant byte first.
#[derive(Clone, Copy, Debug)]
pub enum Little {}

/// Most significant byte first.
#[derive(Clone, Copy, Debug)]
pub enum Big {}

impl ByteOrder for Little {
    fn u16(b: [u8; 2]) -> u16 {
        u16::from_le_bytes(b)
    }
    fn u32(b: [u8; 4]) -> u32 {
        u32::from_le_bytes(b)
    }
    fn u64(b: [u8; 8]) -> u64 {
        u64::from_le_bytes(b)
    }
}

impl ByteOrder for Big {
    fn u16(b: [u8; 2]) -> u16 {
        u16::from_be_bytes(b)
    }
    fn u32(b: [u8; 4]) -> u32 {
        u32::from_be_bytes(b)
    }
    fn u64(b: [u8; 8]) -> u64 {
        u64::from_be_bytes(b)
    }
}

/// A cursor over bytes, reading values in byte order `O` (little-endian unless named) front
/// to back.
#[derive(Clone, Debug)]
pub struct ByteReader<'a, O: ByteOrder = Little> {
    bytes: &'a [u8],
    at: usize,
    order: PhantomData<O>,
}

impl<'a> ByteReader<'a> {
    /// A little-endian reader at the start of `bytes`.
    pub fn new(bytes: &'a [u8]) -> Self {
        Self::at(bytes, 0)
    }
}

impl<'a, O: ByteOrder> ByteReader<'a, O> {
    /// A reader at byte `at` of `bytes` (past the end, every read gives `None`).
    pub fn at(bytes: &'a [u8], at: usize) -> Self {
        ByteReader {
            bytes,
            at,
            order: PhantomData,
        }
    }

    /// Bytes read so far.
    pub fn position(&self) -> usize {
        self.at
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.bytes.len().saturating_sub(self.at)
    }

    /// The next `n` bytes, or `None` (and nothing read) when fewer are left.
    pub fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len())?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Some(s)
    }

    /// The next `N` bytes as an array.
    pub fn array<const N: usize>(&mut self) -> Option<[u8; N]> {
        self.take(N)?.try_into().ok()
    }

    /// The next byte.
    pub fn u8(&mut self) -> Option<u8> {
        Some(self.array::<1>()?[0])
    }

    /// The next `u16`.
    pub fn u16(&mut self) -> Option<u16> {
        self.array().map(O::u16)
    }

    /// The next `u32`.
    pub fn u32(&mut self) -> Option<u32> {
        self.array().map(O::u32)
    }

    /// The next `u64`.
    pub fn u64(&mut self) -> Option<u64> {
        self.array().map(O::u64)
    }

    /// The next `f32`.
    pub fn f32(&mut self) -> Option<f32> {
        self.u32().map(f32::from_bits)
    }

    /// The next `f64`.
    pub fn f64(&mut self) -> Option<f64> {
        self.u64().map(f64::from_bits)
    }
}

/// The `u32` at byte `at` of `b`.
pub fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    ByteReader::<Little>::at(b, at).u32()
}

/// The `u64` at byte `at` of `b`.
pub fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    ByteReader::<Little>::at(b, at).u64()
}

/// The `f64` at byte `at` of `b`.
pub fn f64_at(b: &[u8], at: usize) -> Option<f64> {
    ByteReader::<Little>::at(b, at).f64()
}

/// The whole `N`-byte elements of `b`, decoded by `f`.
fn elements<const N: usize, T>(b: &[u8], f: impl Fn([u8; N]) -> T) -> Vec<T> {
    b.chunks_exact(N)
        .map(|c| {
            let mut a = [0u8; N];
            a.copy_from_slice(c);
            f(a)
        })
        .collect()
}

/// The `f32`s of `b`.
pub fn f32s(b: &[u8]) -> Vec<f32> {
    elements(b, f32::from_le_bytes)
}

/// The `u32`s of `b`.
pub(crate) fn u32s(b: &[u8]) -> Vec<u32> {
    elements(b, u32::from_le_bytes)
}

/// The `u64`s of `b`.
pub(crate) fn u64s(b: &[u8]) -> Vec<u64> {
    elements(b, u64::from_le_bytes)
}

/// The `i64`s of `b`.
pub fn i64s(b: &[u8]) -> Vec<i64> {
    elements(b, i64::from_le_bytes)
}

/// The vectors of `b`, three `f32`s each.
pub fn vec3s(b: &[u8]) -> Vec<Vec3> {
    elements(b, |c: [u8; 12]| {
        let f = |k: usize| f32::from_le_bytes([c[k], c[k + 1], c[k + 2], c[k + 3]]);
        Vec3::new(f(0), f(4), f(8))
    })
}

/// Appending little-endian values to a byte buffer.
pub trait PutLe {
    /// Appends a byte.
    fn put_u8(&mut self, v: u8);
    /// Appends a `u32`.
    fn put_u32(&mut self, v: u32);
    /// Appends an `i32`.
    fn put_i32(&mut self, v: i32);
    /// Appends a `u64`.
    fn put_u64(&mut self, v: u64);
    /// Appends an `i64`.
    fn put_i64(&mut self, v: i64);
    /// Appends an `f32`.
    fn put_f32(&mut self, v: f32);
    /// Appends an `f64`.
    fn put_f64(&mut self, v: f64);
    /// Appends `f32`s.
    fn put_f32s(&mut self, v: &[f32]);
    /// Appends vectors, three `f32`s each.
    fn put_vec3s(&mut self, v: &[Vec3]);
}

impl PutLe for Vec<u8> {
    fn put_u8(&mut self, v: u8) {
        self.push(v);
    }
    fn put_u32(&mut self, v: u32) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn put_i32(&mut self, v: i32) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn put_u64(&mut self, v: u64) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn put_i64(&mut self, v: i64) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn put_f32(&mut self, v: f32) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn put_f64(&mut self, v: f64) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn put_f32s(&mut self, v: &[f32]) {
        self.reserve(4 * v.len());
        for x in v {
            self.put_f32(*x);
        }
    }
    fn put_vec3s(&mut self, v: &[Vec3]) {
        self.reserve(12 * v.len());
        for p in v {
            self.put_f32s(p.as_slice());
        }
    }
}

/// The little-endian bytes of `v`.
pub fn f32_bytes(v: &[f32]) -> Vec<u8> {
    let mut b = Vec::new();
    b.put_f32s(v);
    b
}

/// The little-endian bytes of `v`, three `f32`s per vector.
pub fn vec3_bytes(v: &[Vec3]) -> Vec<u8> {
    let mut b = Vec::new();
    b.put_vec3s(v);
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_what_is_written_and_stops_at_the_end() {
        let mut b = Vec::new();
        b.put_u8(7);
        b.put_u32(0xdead_beef);
        b.put_u64(u64::MAX - 1);
        b.put_f64(-2.5);
        let mut r = ByteReader::new(&b);
        assert_eq!(r.u8(), Some(7));
        assert_eq!(r.u32(), Some(0xdead_beef));
        assert_eq!(r.position(), 5);
        assert_eq!(r.u64(), Some(u64::MAX - 1));
        assert_eq!(r.f64(), Some(-2.5));
        assert_eq!(r.remaining(), 0);
        assert_eq!(r.u8(), None);
        // A short read takes nothing.
        let mut r = ByteReader::new(&b[..3]);
        assert_eq!(r.u32(), None);
        assert_eq!(r.position(), 0);
        assert_eq!(r.take(usize::MAX), None);
        assert_eq!(u32_at(&b, 1), Some(0xdead_beef));
        assert_eq!(u64_at(&b, b.len() - 7), None);
        assert_eq!(f64_at(&b, b.len() + 1), None);
    }

    #[test]
    fn reads_big_endian_and_from_an_offset() {
        let b = [0xAA, 0x01, 0x02, 0x3F, 0x80, 0x00, 0x00];
        let mut r = ByteReader::<Big>::at(&b, 1);
        assert_eq!(r.u16(), Some(0x0102));
        assert_eq!(r.f32(), Some(1.0));
        assert_eq!(r.remaining(), 0);
        assert_eq!(ByteReader::<Little>::at(&b, 1).u16(), Some(0x0201));
        assert_eq!(ByteReader::<Big>::at(&b, 5).u32(), None);
        let mut past = ByteReader::<Big>::at(&b, 9);
        assert_eq!((past.remaining(), past.u8()), (0, None));
        let mut r = ByteReader::<Big>::at(&[0x40, 0x04, 0, 0, 0, 0, 0, 0], 0);
        assert_eq!(r.f64(), Some(2.5));
    }

    #[test]
    fn bulk_decoders_read_whole_elements() {
        let v = [Vec3::new(1.0, -2.0, 3.5), Vec3::new(0.0, 1e-3, -7.0)];
        let b = vec3_bytes(&v);
        assert_eq!(b.len(), 24);
        assert_eq!(vec3s(&b), v);
        assert_eq!(vec3s(&b[..23]), v[..1]);
        assert_eq!(f32s(&f32_bytes(&[1.5, -0.25])), [1.5, -0.25]);
        let mut i = Vec::new();
        i.put_i64(-3);
        i.put_u64(9);
        assert_eq!(i64s(&i), [-3, 9]);
        assert_eq!(u64s(&i[8..]), [9]);
        assert_eq!(u32s(&i[..8]), [u32::MAX - 2, u32::MAX]);
    }
}
