//! Eight f32 lanes for the engine's neighbourhood sums.
//!
//! The sums are written once, generic over [`Lanes`], and built twice: with AVX2 instructions
//! (`Avx`, run only through an [`Avx2`] token that [`Avx2::detect`] makes when the CPU has
//! them) and lane by lane ([`Portable`]). Every
//! operation is IEEE element-wise (no fused multiply-add), so both builds give the same bits;
//! each lane keeps its own partial sums, added in a fixed order at the end, so results depend
//! neither on threads nor on the build. `lane_fn!` writes a sum's entry point, which
//! [`dispatch`]es to one build or the other.

use crate::math::Vec3;

/// Lanes of the sums (one AVX2 register of f32).
pub(crate) const LANES: usize = 8;

/// Eight f32 lanes: the vector operations the sums need, implemented with AVX
/// instructions (`Avx`) and lane by lane ([`Portable`]). Each operation is IEEE
/// element-wise (no fused multiply-add), so both give the same bits. Masks are lanes of all
/// ones or all zeros, applied by a bitwise and.
pub(crate) trait Lanes: Copy {
    fn splat(x: f32) -> Self;
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    fn sqrt(self) -> Self;
    /// All ones where `self < o`.
    fn lt(self, o: Self) -> Self;
    fn div(self, o: Self) -> Self;
    /// Bitwise and (masking).
    fn and(self, o: Self) -> Self;
    /// `o` where `self` (a mask) is clear: `!self & o`.
    fn andnot(self, o: Self) -> Self;
    fn or(self, o: Self) -> Self;
    fn to_array(self) -> [f32; LANES];
    /// The coordinates of `v[idx[l]]` in the lanes (every index in bounds: panics if not).
    fn gather3(v: &[Vec3], idx: &[u32; LANES]) -> [Self; 3];
    /// `v[idx[l]]` in the lanes (every index in bounds: panics if not).
    fn gather1(v: &[f32], idx: &[u32; LANES]) -> Self;
    /// `0, 1, …, 7`.
    fn iota() -> Self;

    /// `v[i..i + 8]` (panics past the end).
    fn load(v: &[f32], i: usize) -> Self;
    /// The lanes from an array.
    fn from_array(a: [f32; LANES]) -> Self;
    /// `self > o ? self : o` per lane (x86's `maxps`: `o` when either is NaN).
    fn max(self, o: Self) -> Self;
    /// `self < o ? self : o` per lane (x86's `minps`: `o` when either is NaN).
    fn min(self, o: Self) -> Self;
    /// True when some lane of a mask is set.
    fn any(self) -> bool;
    /// [`crate::math::exp_neg`] of every lane (the same operations: the same bits).
    fn exp_neg(self) -> Self;

    /// The values `v[i..e]` of a row's last chunk (fewer than eight), read in place when `v`
    /// goes on for eight values (the lanes past `e` then hold other entries: the sums mask
    /// them out with [`Lanes::valid`]), else padded with zeros. Reading in place saves a
    /// variable-length copy per row.
    #[inline(always)]
    fn load_tail(v: &[f32], i: usize, e: usize) -> Self {
        if i + LANES <= v.len() {
            Self::load(v, i)
        } else {
            let mut a = [0.0f32; LANES];
            a[..e - i].copy_from_slice(&v[i..e]);
            Self::from_array(a)
        }
    }

    /// The chunk of a row `..e` that starts at `i`: eight values, or the row's last ones
    /// (see [`Lanes::load_tail`]).
    #[inline(always)]
    fn load_at(v: &[f32], i: usize, e: usize) -> Self {
        if i + LANES <= e {
            Self::load(v, i)
        } else {
            Self::load_tail(v, i, e)
        }
    }

    /// The chunk of a grid row `..e` that starts at slot `i` (coordinates `pos`), seen from
    /// `p`: the offsets `x_k − p`, the squared distances, and the mask of the slots strictly
    /// within `r2` that belong to the row.
    #[inline(always)]
    fn row_chunk(
        pos: [&[f32]; 3],
        i: usize,
        e: usize,
        p: [Self; 3],
        r2: Self,
    ) -> ([Self; 3], Self, Self) {
        // (No closure: the loads must inline into the caller's instruction set.)
        let d = [
            Self::load_at(pos[0], i, e).sub(p[0]),
            Self::load_at(pos[1], i, e).sub(p[1]),
            Self::load_at(pos[2], i, e).sub(p[2]),
        ];
        let d2 = d[0].mul(d[0]).add(d[1].mul(d[1])).add(d[2].mul(d[2]));
        let mut inside = d2.lt(r2);
        if i + LANES > e {
            inside = inside.and(Self::valid(e - i));
        }
        (d, d2, inside)
    }

    /// The mask of the first `n` lanes.
    #[inline(always)]
    fn valid(n: usize) -> Self {
        Self::iota().lt(Self::splat(n as f32))
    }

    /// The lanes' sum, in lane order.
    #[inline(always)]
    fn sum(self) -> f32 {
        self.to_array().iter().sum()
    }
}

/// [`Lanes`] lane by lane.
#[derive(Clone, Copy)]
pub(crate) struct Portable([f32; LANES]);

impl Portable {
    #[inline(always)]
    fn zip(self, o: Portable, f: impl Fn(f32, f32) -> f32) -> Portable {
        Portable(std::array::from_fn(|l| f(self.0[l], o.0[l])))
    }
}

impl Lanes for Portable {
    #[inline(always)]
    fn splat(x: f32) -> Self {
        Portable([x; LANES])
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        self.zip(o, |a, b| a + b)
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        self.zip(o, |a, b| a - b)
    }
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        self.zip(o, |a, b| a * b)
    }
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        self.zip(o, |a, b| a / b)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        self.zip(self, |a, _| a.sqrt())
    }
    #[inline(always)]
    fn lt(self, o: Self) -> Self {
        self.zip(o, |a, b| f32::from_bits(if a < b { u32::MAX } else { 0 }))
    }
    #[inline(always)]
    fn and(self, o: Self) -> Self {
        self.zip(o, |a, b| f32::from_bits(a.to_bits() & b.to_bits()))
    }
    #[inline(always)]
    fn andnot(self, o: Self) -> Self {
        self.zip(o, |a, b| f32::from_bits(!a.to_bits() & b.to_bits()))
    }
    #[inline(always)]
    fn or(self, o: Self) -> Self {
        self.zip(o, |a, b| f32::from_bits(a.to_bits() | b.to_bits()))
    }
    #[inline(always)]
    fn to_array(self) -> [f32; LANES] {
        self.0
    }
    #[inline(always)]
    fn gather3(v: &[Vec3], idx: &[u32; LANES]) -> [Self; 3] {
        let (mut x, mut y, mut z) = ([0.0f32; LANES], [0.0f32; LANES], [0.0f32; LANES]);
        for l in 0..LANES {
            let q = v[idx[l] as usize];
            (x[l], y[l], z[l]) = (q.x, q.y, q.z);
        }
        [Portable(x), Portable(y), Portable(z)]
    }
    #[inline(always)]
    fn gather1(v: &[f32], idx: &[u32; LANES]) -> Self {
        let mut a = [0.0f32; LANES];
        for l in 0..LANES {
            a[l] = v[idx[l] as usize];
        }
        Portable(a)
    }
    #[inline(always)]
    fn iota() -> Self {
        Portable(std::array::from_fn(|l| l as f32))
    }
    #[inline(always)]
    fn load(v: &[f32], i: usize) -> Self {
        Portable(v[i..i + LANES].try_into().unwrap())
    }
    #[inline(always)]
    fn from_array(a: [f32; LANES]) -> Self {
        Portable(a)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        self.zip(o, |a, b| if a > b { a } else { b })
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        self.zip(o, |a, b| if a < b { a } else { b })
    }
    #[inline(always)]
    fn any(self) -> bool {
        self.0.iter().any(|v| v.to_bits() >> 31 != 0)
    }
    #[inline(always)]
    fn exp_neg(self) -> Self {
        Portable(self.0.map(crate::math::exp_neg))
    }
}

/// A computation generic over [`Lanes`], run by [`dispatch`] with the lanes this CPU has:
/// `run::<V>(args)` is the computation with lanes `V`.
pub(crate) trait LaneFn<A> {
    type Out;
    fn run<V: Lanes>(self, args: A) -> Self::Out;
}

/// Proof that this CPU runs AVX2: made only by [`Avx2::detect`], after checking. The AVX2
/// lanes (`Avx`, private to this module) are used only through [`Avx2::run`], so no safe
/// code runs AVX2 instructions on a CPU without them.
#[derive(Clone, Copy)]
pub(crate) struct Avx2 {
    _checked: (),
}

impl Avx2 {
    /// The token when the CPU has AVX2 (`is_x86_feature_detected!`, cached by std).
    #[inline(always)]
    pub(crate) fn detect() -> Option<Avx2> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Some(Avx2 { _checked: () });
        }
        None
    }

    /// `f` with the AVX2 lanes, compiled with AVX2 instructions.
    #[inline(always)]
    pub(crate) fn run<A, F: LaneFn<A>>(self, f: F, args: A) -> F::Out {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: `self` exists only when `detect` found AVX2 on this CPU.
            unsafe { run_avx2(f, args) }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = (f, args);
            unreachable!("no Avx2 token off x86_64")
        }
    }
}

/// # Safety
///
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn run_avx2<A, F: LaneFn<A>>(f: F, args: A) -> F::Out {
    f.run::<avx::Avx>(args)
}

/// `f` with the AVX2 lanes when the CPU has them, else with the portable ones (both give
/// the same bits).
#[inline(always)]
pub(crate) fn dispatch<A, F: LaneFn<A>>(f: F, args: A) -> F::Out {
    match Avx2::detect() {
        Some(cpu) => cpu.run(f, args),
        None => f.run::<Portable>(args),
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    // The AVX2 instructions below are sound: `Avx` is private to `lanes`, whose only use of
    // it is `run_avx2`, compiled with AVX2 and called only with an `Avx2` token (this CPU
    // has AVX2); every load reads in-bounds memory (indices checked by slicing).
    use super::{Lanes, LANES};
    use crate::math::Vec3;
    use std::arch::x86_64::*;

    /// [`Lanes`] in one AVX register; only used inside `run_avx2`, compiled with AVX2.
    #[derive(Clone, Copy)]
    pub(super) struct Avx(__m256);

    /// `v[j]` in the first three floats of a register (the fourth: whatever follows it).
    #[inline(always)]
    fn load3(v: &[Vec3], j: u32) -> __m128 {
        let j = j as usize;
        if j + 1 < v.len() {
            // SAFETY: SSE (every x86_64 CPU has it); 16 bytes from v[j]: v[j] and the first
            // float of v[j + 1], both in bounds.
            unsafe { _mm_loadu_ps(v[j..j + 2].as_ptr() as *const f32) }
        } else {
            let q = v[j];
            // SAFETY: SSE (every x86_64 CPU has it), on registers.
            unsafe { _mm_set_ps(0.0, q.z, q.y, q.x) }
        }
    }

    impl From<__m256> for Avx {
        #[inline(always)]
        fn from(v: __m256) -> Avx {
            Avx(v)
        }
    }

    impl Lanes for Avx {
        #[inline(always)]
        fn splat(x: f32) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_add_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_sub_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_mul_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn div(self, o: Self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_div_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_sqrt_ps(self.0) })
        }
        #[inline(always)]
        fn lt(self, o: Self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_cmp_ps::<_CMP_LT_OQ>(self.0, o.0) })
        }
        #[inline(always)]
        fn and(self, o: Self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_and_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn andnot(self, o: Self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_andnot_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn or(self, o: Self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_or_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn to_array(self) -> [f32; LANES] {
            let mut a = [0.0f32; LANES];
            // SAFETY: AVX (see the note at the top of this module); writes the 8 floats of `a`.
            unsafe { _mm256_storeu_ps(a.as_mut_ptr(), self.0) };
            a
        }
        #[inline(always)]
        fn gather3(v: &[Vec3], idx: &[u32; LANES]) -> [Self; 3] {
            let r = [
                load3(v, idx[0]),
                load3(v, idx[1]),
                load3(v, idx[2]),
                load3(v, idx[3]),
                load3(v, idx[4]),
                load3(v, idx[5]),
                load3(v, idx[6]),
                load3(v, idx[7]),
            ];
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            unsafe {
                // Rows (entry l in the low half, l + 4 in the high half), then a 4×4
                // transpose within each half.
                let a0 = _mm256_set_m128(r[4], r[0]);
                let a1 = _mm256_set_m128(r[5], r[1]);
                let a2 = _mm256_set_m128(r[6], r[2]);
                let a3 = _mm256_set_m128(r[7], r[3]);
                let t0 = _mm256_unpacklo_ps(a0, a1);
                let t1 = _mm256_unpackhi_ps(a0, a1);
                let t2 = _mm256_unpacklo_ps(a2, a3);
                let t3 = _mm256_unpackhi_ps(a2, a3);
                [
                    Avx(_mm256_shuffle_ps::<0x44>(t0, t2)),
                    Avx(_mm256_shuffle_ps::<0xEE>(t0, t2)),
                    Avx(_mm256_shuffle_ps::<0x44>(t1, t3)),
                ]
            }
        }
        #[inline(always)]
        fn gather1(v: &[f32], idx: &[u32; LANES]) -> Self {
            let g = |l: usize| v[idx[l] as usize];
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_set_ps(g(7), g(6), g(5), g(4), g(3), g(2), g(1), g(0)) })
        }
        #[inline(always)]
        fn iota() -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_set_ps(7.0, 6.0, 5.0, 4.0, 3.0, 2.0, 1.0, 0.0) })
        }
        #[inline(always)]
        fn load(v: &[f32], i: usize) -> Self {
            let s = &v[i..i + LANES];
            // SAFETY: AVX (see the note at the top of this module); reads the 8 floats of `s`.
            Avx(unsafe { _mm256_loadu_ps(s.as_ptr()) })
        }
        #[inline(always)]
        fn from_array(a: [f32; LANES]) -> Self {
            // SAFETY: AVX (see the note at the top of this module); reads the 8 floats of `a`.
            Avx(unsafe { _mm256_loadu_ps(a.as_ptr()) })
        }
        #[inline(always)]
        fn max(self, o: Self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_max_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn min(self, o: Self) -> Self {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            Avx(unsafe { _mm256_min_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn any(self) -> bool {
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            unsafe { _mm256_movemask_ps(self.0) != 0 }
        }
        #[inline(always)]
        fn exp_neg(self) -> Self {
            // math::exp_neg step by step (see there).
            // SAFETY: AVX2 on registers (see the note at the top of this module).
            unsafe {
                let c = |v: f32| _mm256_set1_ps(v);
                let magic = c(12_582_912.0);
                let x = _mm256_max_ps(self.0, c(-87.0));
                let r = _mm256_add_ps(_mm256_mul_ps(x, c(std::f32::consts::LOG2_E)), magic);
                let n = _mm256_sub_epi32(_mm256_castps_si256(r), _mm256_castps_si256(magic));
                let nf = _mm256_sub_ps(r, magic);
                let y = _mm256_sub_ps(
                    _mm256_sub_ps(x, _mm256_mul_ps(nf, c(0.693_145_75))),
                    _mm256_mul_ps(nf, c(1.428_606_8e-6)),
                );
                let mut p = c(1.0 / 720.0);
                for k in [1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
                    p = _mm256_add_ps(c(k), _mm256_mul_ps(y, p));
                }
                let bits = _mm256_slli_epi32::<23>(_mm256_add_epi32(n, _mm256_set1_epi32(127)));
                _mm256_mul_ps(p, _mm256_castsi256_ps(bits))
            }
            .into()
        }
    }
}

/// A radial kernel summed in lanes: its value at squared distance `d2`.
pub(crate) trait LaneKernel {
    fn eval<V: Lanes>(&self, d2: V) -> V;
}

/// The metaball falloff `D` of eq 6 (`kernel::metaball_density_kernel`, the same
/// operations).
pub(crate) struct Metaball {
    pub(crate) lambda_c: f32,
}

impl LaneKernel for Metaball {
    #[inline(always)]
    fn eval<V: Lanes>(&self, d2: V) -> V {
        let l2 = self.lambda_c * self.lambda_c;
        V::splat(-2.0).mul(d2).div(V::splat(l2)).exp_neg()
    }
}

/// The triangular kernel `1 − d/δ` of eq 1, given `1/δ`.
pub(crate) struct Tri {
    pub(crate) inv_delta: f32,
}

impl LaneKernel for Tri {
    #[inline(always)]
    fn eval<V: Lanes>(&self, d2: V) -> V {
        V::splat(1.0).sub(d2.sqrt().mul(V::splat(self.inv_delta)))
    }
}

/// A sum's entry point, [`dispatch`]ed to the AVX2 or the portable build of the generic
/// function over [`Lanes`]; in the tests also `$avx2`, the AVX2 build alone (`None` without
/// AVX2), for the tests that compare both builds.
macro_rules! lane_fn {
    ($(#[$doc:meta])* $vis:vis fn $name:ident, $avx2:ident = $generic:ident($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        $(#[$doc])*
        $vis fn $name($($arg: $ty),*) -> $ret {
            $crate::lanes::lane_fn!(@call $generic($($arg: $ty),*) -> $ret);
            $crate::lanes::dispatch(Call, ($($arg,)*))
        }

        #[cfg(test)]
        #[allow(dead_code)]
        fn $avx2($($arg: $ty),*) -> Option<$ret> {
            $crate::lanes::lane_fn!(@call $generic($($arg: $ty),*) -> $ret);
            $crate::lanes::Avx2::detect().map(|cpu| cpu.run(Call, ($($arg,)*)))
        }
    };
    (@call $generic:ident($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        struct Call;
        impl $crate::lanes::LaneFn<($($ty,)*)> for Call {
            type Out = $ret;
            #[inline(always)]
            fn run<V: $crate::lanes::Lanes>(self, ($($arg,)*): ($($ty,)*)) -> $ret {
                $generic::<V>($($arg),*)
            }
        }
    };
}
pub(crate) use lane_fn;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn avx2_and_portable_operations_give_the_same_bits() {
        // Arguments of exp over its whole range (and past it), with the special values.
        let mut xs: Vec<f32> = (0..4000).map(|i| -(i as f32) * 0.0237).collect();
        xs.extend([
            0.0,
            -0.0,
            -87.0,
            -87.5,
            -1e30,
            f32::NEG_INFINITY,
            f32::NAN,
            1e-30,
        ]);
        while xs.len() % LANES != 0 {
            xs.push(-1.0);
        }
        let bits = |a: [f32; LANES]| a.map(f32::to_bits);
        for (k, c) in xs.chunks(LANES).enumerate() {
            let a: [f32; LANES] = c.try_into().unwrap();
            let p = Portable(a);
            let want = p.exp_neg().to_array();
            for l in 0..LANES {
                assert_eq!(want[l].to_bits(), crate::math::exp_neg(a[l]).to_bits());
            }
            let b: [f32; LANES] = std::array::from_fn(|l| xs[(k * 7 + l * 13) % xs.len()]);
            let q = Portable(b);
            if let Some(cpu) = Avx2::detect() {
                let got = cpu.run(Ops, (a, b));
                assert_eq!(bits(got[0]), bits(want), "exp of {a:?}");
                assert_eq!(bits(got[1]), bits(p.max(q).to_array()));
                assert_eq!(bits(got[2]), bits(p.min(q).to_array()));
                assert_eq!(got[3][0] != 0.0, p.lt(q).any());
            }
        }
        // any() looks at whole-lane masks.
        assert!(!Portable::splat(1.0).lt(Portable::splat(0.0)).any());
        assert!(Portable::valid(1).any() && !Portable::valid(0).any());
        // A tail read in place, or padded at the end of the array.
        let v: Vec<f32> = (0..20).map(|i| i as f32).collect();
        assert_eq!(
            Portable::load_tail(&v, 3, 6).to_array()[..3],
            [3.0, 4.0, 5.0]
        );
        assert_eq!(
            Portable::load_tail(&v, 16, 20).to_array(),
            [16.0, 17.0, 18.0, 19.0, 0.0, 0.0, 0.0, 0.0]
        );
    }

    /// exp, max, min and any of two arrays' lanes.
    struct Ops;

    impl LaneFn<([f32; LANES], [f32; LANES])> for Ops {
        type Out = [[f32; LANES]; 4];
        #[inline(always)]
        fn run<V: Lanes>(self, (a, b): ([f32; LANES], [f32; LANES])) -> Self::Out {
            let (p, q) = (V::from_array(a), V::from_array(b));
            let any = if p.lt(q).any() { 1.0 } else { 0.0 };
            [
                p.exp_neg().to_array(),
                p.max(q).to_array(),
                p.min(q).to_array(),
                [any; LANES],
            ]
        }
    }
}
