//! Small math helpers: scalar float functions without libm calls (shared by the kernels, the
//! cells, the grid and the SIMD lanes) and the tangent basis of a normal.

/// Storage vector type of the engine.
pub type Vec3 = nalgebra::Vector3<f32>;

/// `floor(x) as i32` without a libm call (x86-64 without SSE4.1 has no floor instruction);
/// saturates like `as` for out-of-range values.
#[inline(always)]
pub(crate) fn floor_i32(x: f32) -> i32 {
    let i = x as i32;
    if (i as f32) > x {
        // Saturating: below i32::MIN the cast gives MIN, which must stay MIN (not wrap).
        i.saturating_sub(1)
    } else {
        i
    }
}

/// `exp(x)` for `x ≤ 0` to about 3e-7 relative error, without a libm call and without
/// branches (the band sums evaluate hundreds of these per point, in vectorized loops).
/// Arguments below −87 give `exp(−87)` (≈ 1.6e-38) instead of underflowing.
#[inline(always)]
pub(crate) fn exp_neg(x: f32) -> f32 {
    // Round x·log2(e) to the nearest integer n with the 1.5·2²³ trick: adding it leaves n in
    // the low mantissa bits, so every step is a plain float or integer operation (the loops
    // calling this vectorize).
    const MAGIC: f32 = 12_582_912.0;
    let x = x.max(-87.0);
    let r = x * std::f32::consts::LOG2_E + MAGIC;
    let n = (r.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    let nf = r - MAGIC;
    // y = x − n ln 2 in two steps (Cody–Waite) keeps the reduction exact to f32 precision.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let y = (x - nf * LN2_HI) - nf * LN2_LO; // |y| ≤ 0.35
                                             // e^y: the degree-6 Taylor polynomial is within 1.2e-7 on |y| ≤ 0.35.
    let p = 1.0
        + y * (1.0
            + y * (0.5
                + y * (1.0 / 6.0 + y * (1.0 / 24.0 + y * (1.0 / 120.0 + y * (1.0 / 720.0))))));
    // Scale by 2^n through the exponent bits (n ∈ [−126, 0]).
    let bits = ((n + 127) as u32) << 23;
    p * f32::from_bits(bits)
}

/// An orthonormal tangent basis (t1, t2) of a unit normal.
#[inline]
pub(crate) fn tangent_frame(n: &Vec3) -> (Vec3, Vec3) {
    let a = if n.x.abs() < 0.6 {
        Vec3::x()
    } else if n.y.abs() < 0.6 {
        Vec3::y()
    } else {
        Vec3::z()
    };
    let t1 = (a - n * n.dot(&a)).normalize();
    let t2 = n.cross(&t1);
    (t1, t2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_and_floor() {
        for i in 0..20000 {
            let x = -(i as f32) * 0.0043;
            let (a, b) = (exp_neg(x), x.exp());
            assert!((a - b).abs() <= 4e-7 * b + 1e-37, "exp({x}) = {a} vs {b}");
        }
        assert!(exp_neg(-100.0) < 1e-37);
        for x in [
            -2.5f32, -2.0, -0.1, 0.0, 0.3, 7.0, -1e-9, -1e30, 1e30, -3e9, 3e9,
        ] {
            assert_eq!(floor_i32(x), x.floor() as i32);
        }
    }
}
