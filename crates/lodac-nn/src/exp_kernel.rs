//! `exp(x)` for `x <= 0` as straight-line arithmetic that a compiler turns into SIMD code.
//!
//! libm's `expf` is a function call with a table lookup, so a loop that calls it stays scalar: in
//! LOMPO's `cpu` update on an AVX2 CPU, `__expf_fma` (the fused ELU's `exp`, forward and backward)
//! was 23% of `perf`'s samples and the ELU's element loops another 17% (docs/performance.md, session
//! 19). This is Cephes' `expf` (range reduction `x = n ln 2 + r`, with `ln 2` split in two so that `r`
//! is exact, then a degree-7 polynomial on `|r| <= ln(2)/2`) with no branch and no table: `n` is
//! rounded by adding `1.5 * 2^23`, and `2^n` is built from its bits. Only plain multiplications and
//! additions, no fused multiply-add, so every instruction set gives the same bits.
//!
//! Accuracy (`tests/it/exp_kernel.rs`, every 7th float of `[-87, 0]` against `f64::exp`): at most
//! 1 ulp from the correctly rounded value, relative error below 1e-7. Below `-87` it returns 0 where
//! libm returns a subnormal (`exp(-87) = 1.6e-38`): the ELU's values there are `-1` either way, and
//! its gradients differ by less than `1.7e-38`.

/// Below this the result is 0 (the smallest normal `f32` is `exp(-87.34)`).
pub const EXP_FLOOR: f32 = -87.0;

/// `exp(x)` for `x <= 0` (to 1 ulp; 0 below [`EXP_FLOOR`]). For `x > 0` the result is meaningless but
/// finite for `x < 88`; callers select another branch there. For NaN it is unspecified (callers keep
/// the NaN through their own branch). Inlined into the caller, so that the caller's loop, compiled for
/// the caller's instruction set, is vectorized with it.
#[inline(always)]
pub fn exp_nonpositive(x: f32) -> f32 {
    // Adding 1.5 * 2^23 rounds to the nearest integer, which then sits in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    // ln 2 = LN2_HI + LN2_LO, LN2_HI with few mantissa bits so that n * LN2_HI is exact.
    const LN2_HI: f32 = 0.693_359_4; // 0.693359375 exactly
    const LN2_LO: f32 = -2.121_944_4e-4;
    let xc = if x < EXP_FLOOR { EXP_FLOOR } else { x };
    let shifted = xc * LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = xc - n * LN2_HI - n * LN2_LO;
    // Cephes' expf coefficients: exp(r) = 1 + r + r^2 P(r).
    let p = 1.987_569_1e-4_f32;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5; // Cephes: 5.0000001e-1, the same f32
    let e = p * (r * r) + r + 1.0;
    // 2^n from its exponent bits: n is in [-126, 0], so 2^n is a normal float.
    // (Wrapping: for the lanes a caller discards, x > 0 or NaN, the bits are garbage, never a panic.)
    let biased = shifted
        .to_bits()
        .wrapping_sub(ROUND.to_bits())
        .wrapping_add(127);
    let scale = f32::from_bits(biased << 23);
    if x < EXP_FLOOR { 0.0 } else { e * scale }
}
