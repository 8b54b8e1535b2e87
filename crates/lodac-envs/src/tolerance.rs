//! DMC's soft indicator `tolerance` (dm_control/utils/rewards.py), used by the DMC-style rewards of
//! `cartpole_swingup` here and of the MuJoCo walker later.
//!
//! `tolerance(x, bounds, margin, sigmoid, value_at_margin)` is 1 inside `bounds`, and outside it decays with
//! the distance `d` to the nearest bound, as `sigmoid(d / margin)` scaled so that it equals
//! `value_at_margin` at `d = margin`. With `margin = 0` it is the hard indicator of `bounds`.

/// The shape of the decay outside the bounds (DMC's `sigmoid` argument). Each maps `x = d / margin >= 0`
/// to `(0, 1]`, with value 1 at 0 and `value_at_1` at 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sigmoid {
    /// `exp(-(x s)^2 / 2)`, `s = sqrt(-2 ln v)` (DMC's default).
    Gaussian,
    /// `1 / cosh(x s)`, `s = acosh(1 / v)`.
    Hyperbolic,
    /// `1 / ((x s)^2 + 1)`, `s = sqrt(1/v - 1)`.
    LongTail,
    /// `1 / (|x| s + 1)`, `s = 1/v - 1`.
    Reciprocal,
    /// `(1 + cos(pi x s)) / 2` for `|x s| < 1`, else 0; `s = acos(2v - 1) / pi`.
    Cosine,
    /// `1 - x s` for `|x s| < 1`, else 0; `s = 1 - v`.
    Linear,
    /// `1 - (x s)^2` for `|x s| < 1`, else 0; `s = sqrt(1 - v)`.
    Quadratic,
    /// `1 - tanh(x s)^2`, `s = atanh(sqrt(1 - v))`.
    TanhSquared,
}

/// DMC's default `value_at_margin`.
pub const DEFAULT_VALUE_AT_MARGIN: f64 = 0.1;

/// `sigmoid(x)` with value `value_at_1` at `x = 1` (DMC's `_sigmoids`).
///
/// `value_at_1` must lie in `(0, 1)`, or in `[0, 1)` for `Cosine`, `Linear` and `Quadratic`, as in DMC
/// (checked in debug builds; the arguments are constants of a reward definition, not data).
pub fn sigmoid(x: f64, value_at_1: f64, kind: Sigmoid) -> f64 {
    let allows_zero = matches!(kind, Sigmoid::Cosine | Sigmoid::Linear | Sigmoid::Quadratic);
    debug_assert!(
        if allows_zero {
            (0.0..1.0).contains(&value_at_1)
        } else {
            value_at_1 > 0.0 && value_at_1 < 1.0
        },
        "value_at_1 = {value_at_1} out of range for {kind:?}"
    );
    let v = value_at_1;
    match kind {
        Sigmoid::Gaussian => {
            let scale = (-2.0 * v.ln()).sqrt();
            (-0.5 * (x * scale).powi(2)).exp()
        }
        Sigmoid::Hyperbolic => {
            let scale = (1.0 / v).acosh();
            1.0 / (x * scale).cosh()
        }
        Sigmoid::LongTail => {
            let scale = (1.0 / v - 1.0).sqrt();
            1.0 / ((x * scale).powi(2) + 1.0)
        }
        Sigmoid::Reciprocal => {
            let scale = 1.0 / v - 1.0;
            1.0 / (x.abs() * scale + 1.0)
        }
        Sigmoid::Cosine => {
            let scale = (2.0 * v - 1.0).acos() / std::f64::consts::PI;
            let sx = x * scale;
            if sx.abs() < 1.0 {
                (1.0 + (std::f64::consts::PI * sx).cos()) / 2.0
            } else {
                0.0
            }
        }
        Sigmoid::Linear => {
            let sx = x * (1.0 - v);
            if sx.abs() < 1.0 { 1.0 - sx } else { 0.0 }
        }
        Sigmoid::Quadratic => {
            let sx = x * (1.0 - v).sqrt();
            if sx.abs() < 1.0 { 1.0 - sx * sx } else { 0.0 }
        }
        Sigmoid::TanhSquared => {
            let scale = (1.0 - v).sqrt().atanh();
            1.0 - (x * scale).tanh().powi(2)
        }
    }
}

/// DMC's `rewards.tolerance`: 1 when `bounds.0 <= x <= bounds.1`, else `sigmoid(d / margin)` where `d` is
/// the distance to the nearest bound (0 outside the bounds when `margin == 0`).
///
/// Requires `bounds.0 <= bounds.1` and `margin >= 0` (checked in debug builds, as DMC raises).
pub fn tolerance(
    x: f64,
    bounds: (f64, f64),
    margin: f64,
    kind: Sigmoid,
    value_at_margin: f64,
) -> f64 {
    let (lower, upper) = bounds;
    debug_assert!(lower <= upper, "lower bound {lower} > upper bound {upper}");
    debug_assert!(margin >= 0.0, "margin {margin} < 0");
    if lower <= x && x <= upper {
        return 1.0;
    }
    if margin == 0.0 {
        return 0.0;
    }
    let d = if x < lower { lower - x } else { x - upper } / margin;
    sigmoid(d, value_at_margin, kind)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-12, "{a} != {b}");
    }

    #[test]
    fn inside_bounds_is_one() {
        close(tolerance(0.3, (0.0, 0.5), 1.0, Sigmoid::Gaussian, 0.1), 1.0);
        close(tolerance(0.0, (0.0, 0.0), 0.0, Sigmoid::Gaussian, 0.1), 1.0);
    }

    #[test]
    fn zero_margin_is_hard_indicator() {
        close(
            tolerance(0.51, (0.0, 0.5), 0.0, Sigmoid::Gaussian, 0.1),
            0.0,
        );
    }

    #[test]
    fn value_at_margin_is_hit_exactly() {
        for kind in [
            Sigmoid::Gaussian,
            Sigmoid::Hyperbolic,
            Sigmoid::LongTail,
            Sigmoid::Reciprocal,
            Sigmoid::Cosine,
            Sigmoid::Linear,
            Sigmoid::Quadratic,
            Sigmoid::TanhSquared,
        ] {
            // Distance 2 from the upper bound 1, margin 2: d / margin = 1.
            let v = tolerance(3.0, (0.0, 1.0), 2.0, kind, 0.3);
            assert!((v - 0.3).abs() < 1e-12, "{kind:?}: {v}");
            // And symmetric below the lower bound.
            let v = tolerance(-2.0, (0.0, 1.0), 2.0, kind, 0.3);
            assert!((v - 0.3).abs() < 1e-12, "{kind:?}: {v}");
        }
    }

    /// Hand-computed values.
    #[test]
    fn hand_computed_values() {
        // Gaussian, margin 2, default 0.1, x = 1: d = 0.5, scale^2 = -2 ln 0.1, value = 0.1^(0.25).
        close(
            tolerance(1.0, (0.0, 0.0), 2.0, Sigmoid::Gaussian, 0.1),
            0.1f64.powf(0.25),
        );
        // Quadratic with value_at_margin 0 (cartpole's small_control): 1 - u^2 for |u| < 1.
        close(
            tolerance(0.5, (0.0, 0.0), 1.0, Sigmoid::Quadratic, 0.0),
            0.75,
        );
        close(
            tolerance(-1.0, (0.0, 0.0), 1.0, Sigmoid::Quadratic, 0.0),
            0.0,
        );
        // Linear, value 0.5 at margin 1, x = 0.5 past the bound: 1 - 0.5 * 0.5.
        close(tolerance(1.5, (0.0, 1.0), 1.0, Sigmoid::Linear, 0.5), 0.75);
        // Linear beyond the zero crossing: x s = 3 * 0.5 >= 1.
        close(tolerance(4.0, (0.0, 1.0), 1.0, Sigmoid::Linear, 0.5), 0.0);
        // Reciprocal, value 0.5 at 1: s = 1, x = 2 gives 1/3.
        close(
            tolerance(2.0, (0.0, 0.0), 1.0, Sigmoid::Reciprocal, 0.5),
            1.0 / 3.0,
        );
        // Long tail, value 0.5 at 1: s = 1, x = 2 gives 1/5.
        close(tolerance(2.0, (0.0, 0.0), 1.0, Sigmoid::LongTail, 0.5), 0.2);
        // Cosine, value 0.5 at 1: s = 1/2, x = 1 gives (1 + cos(pi/2))/2 = 0.5; x = 2 gives 0.
        close(tolerance(2.0, (0.0, 0.0), 1.0, Sigmoid::Cosine, 0.5), 0.0);
    }
}
