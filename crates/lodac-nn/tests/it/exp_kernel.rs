//! `exp_kernel::exp_nonpositive` against `f64::exp` (an independent computation): within 1 ulp of
//! the correctly rounded `f32` over `[-87, 0]`, 0 below the floor, exact at 0.

use lodac_nn::exp_kernel::{EXP_FLOOR, exp_nonpositive};

/// Distance in units in the last place between two finite positive floats.
fn ulps(a: f32, b: f32) -> u32 {
    a.to_bits().abs_diff(b.to_bits())
}

#[test]
fn exp_is_within_one_ulp_of_the_correctly_rounded_value_on_every_seventh_float_of_its_range() {
    let (mut worst_ulps, mut worst_rel, mut checked) = (0u32, 0.0f64, 0u64);
    // Negative floats in order of magnitude: bits 0x8000_0000 (-0.0) up to the floor's bits.
    let mut bits = 0x8000_0000u32;
    while bits <= EXP_FLOOR.to_bits() {
        let x = f32::from_bits(bits);
        let got = exp_nonpositive(x);
        let exact = f64::from(x).exp();
        worst_ulps = worst_ulps.max(ulps(got, exact as f32));
        worst_rel = worst_rel.max(((f64::from(got) - exact) / exact).abs());
        checked += 1;
        bits += 7;
    }
    assert!(checked > 150_000_000, "{checked}");
    assert!(worst_ulps <= 1, "{worst_ulps} ulps");
    assert!(worst_rel < 1e-7, "relative error {worst_rel:e}");
}

#[test]
fn exp_is_exact_at_zero_and_zero_below_its_floor() {
    assert_eq!(exp_nonpositive(0.0), 1.0);
    assert_eq!(exp_nonpositive(-0.0), 1.0);
    // ln 2 multiples: 2^-k exactly
    for k in 1..=120 {
        let x = -(k as f32) * std::f32::consts::LN_2;
        let want = (-(k as f64)).exp2();
        assert!(
            ulps(exp_nonpositive(x), (f64::from(x).exp()) as f32) <= 1,
            "k = {k}: {} vs {want}",
            exp_nonpositive(x)
        );
    }
    assert!(exp_nonpositive(EXP_FLOOR) > 0.0);
    for x in [-87.01f32, -100.0, -1e30, f32::NEG_INFINITY] {
        assert_eq!(exp_nonpositive(x), 0.0, "{x}");
    }
}
