//! Risk measures of the discounted return: CVaR on samples and on quantile vectors, and the
//! distortion weights that turn sampled quantile fractions into a risk-sensitive actor objective.
//!
//! # Conventions (used everywhere in lodac)
//!
//! - The paper (eq. 2) states CVaR for a **cost** `Z = -(discounted return)`:
//!   `CVaR_α(Z) = min_t { t + E[max(0, Z - t)] / (1 - α) }`
//!   `= 1/(1 - α) ∫_α^1 F_Z^{-1}(τ) dτ` (Acerbi's integral, eq. 5, 9, 11),
//!   the mean of the upper `(1 - α)` tail of the cost.
//! - Every function here takes and returns values on the **return** scale: the CVaR of returns is
//!   `-CVaR_α(Z)`, the mean of the worst `(1 - α)` fraction of returns,
//!   `1/(1 - α) ∫_0^{1-α} F_R^{-1}(τ) dτ`. Higher is better. CVaR_0.7 of 100 episode returns is
//!   the mean of the 30 **worst** returns. (`/work/shared/reference/ANCHORS.md` §10 says "the
//!   70 worst"; that contradicts eq. 2, and we follow the paper.)
//! - `α ∈ [0, 1)`: `α = 0` is the mean, `α → 1` the minimum return. The tail is never flipped for
//!   `α > 0.5` (O-RAAC's `compute_cvar` does, which is a bug).
//! - A quantile fraction `τ ∈ (0, 1)` always refers to the **return** distribution: small `τ` is
//!   a bad outcome. A CVaR_α critic is therefore queried at `τ < 1 - α`.
//!
//! # Distortions
//!
//! A distortion risk measure of the return `R` is `ρ(R) = ∫_0^1 F_R^{-1}(β(τ)) dτ` for an
//! increasing `β: [0,1] → [0,1]` (IQN's form, Dabney et al. 2018: sample `τ ~ U(0,1)`, evaluate the
//! critic at `β(τ)`; [`RiskMeasure::distort`]). Substituting `u = β(τ)` gives the same number as
//! `∫_0^1 F_R^{-1}(u) w(u) du` with `g = β^{-1}` ([`RiskMeasure::cumulative_weight`]) and the
//! weight `w = g'` ([`RiskMeasure::weight`]), so with `τ_i ~ U(0,1)`,
//! `Σ_i w(τ_i) Q(τ_i) / N` estimates `ρ(R)` (CODAC's `distortion_de` form).

use serde::{Deserialize, Serialize};

/// Why a risk measure could not be evaluated.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RiskError {
    /// No values were given.
    #[error("cannot evaluate a risk measure of an empty set of values")]
    Empty,
    /// A value was NaN or infinite.
    #[error("value {value} at index {index} is not finite")]
    NonFinite {
        /// Position of the offending value.
        index: usize,
        /// The value itself.
        value: f64,
    },
    /// The CVaR level was outside `[0, 1)`.
    #[error("CVaR level alpha must be in [0, 1), got {0}")]
    InvalidAlpha(f64),
    /// A distortion parameter was outside its valid range.
    #[error("{measure} parameter eta = {eta} is invalid: {reason}")]
    InvalidEta {
        /// `"wang"` or `"cpw"`.
        measure: &'static str,
        /// The parameter.
        eta: f64,
        /// The valid range.
        reason: &'static str,
    },
    /// A quantile fraction was outside its valid range (`(0, 1)` for quantile values, `[0, 1]` for
    /// weights).
    #[error("quantile fraction tau = {tau} at index {index} is out of range")]
    InvalidFraction {
        /// Position of the offending fraction.
        index: usize,
        /// The fraction itself.
        tau: f64,
    },
    /// Quantile values and fractions had different lengths.
    #[error("{values} quantile values but {fractions} fractions")]
    LengthMismatch {
        /// Number of values.
        values: usize,
        /// Number of fractions.
        fractions: usize,
    },
    /// The weight clamp was not a positive number.
    #[error("weight clamp must be positive, got {0}")]
    InvalidClamp(f64),
}

/// How far from 0 and 1 the Wang and CPW densities are evaluated (see [`RiskMeasure::weight`]).
const DENSITY_EPS: f64 = 1e-12;

/// Smallest CPW parameter for which `β` is increasing on `(0, 1)` (Ingersoll 2008: `η > 0.279`).
pub const CPW_MIN_ETA: f64 = 0.28;

/// A risk measure of the return, selectable from a config as e.g.
/// `risk = { kind = "cvar", alpha = 0.7 }`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RiskMeasure {
    /// The expectation of the return (risk-neutral).
    Neutral,
    /// `CVaR_α`: the mean of the worst `1 - α` fraction of returns (eq. 2, 5), `α ∈ [0, 1)`.
    Cvar {
        /// The level; the tail mass is `1 - alpha`.
        alpha: f64,
    },
    /// Wang's measure, `β(τ) = Φ(Φ^{-1}(τ) + η)`. **`η < 0` is risk-averse** (it moves the sampled
    /// fractions towards low returns, as in IQN's convention); `η > 0` is risk-seeking.
    Wang {
        /// The shift in standard-normal units.
        eta: f64,
    },
    /// Cumulative probability weighting (Tversky & Kahneman 1992),
    /// `β(τ) = τ^η / (τ^η + (1-τ)^η)^{1/η}`, `η ≥` [`CPW_MIN_ETA`]; IQN uses `η = 0.71`.
    Cpw {
        /// The curvature; `1` is neutral.
        eta: f64,
    },
}

impl RiskMeasure {
    /// Checks the parameter range. The scalar methods ([`Self::distort`], [`Self::weight`],
    /// [`Self::cumulative_weight`]) assume a valid measure; the slice methods call this.
    pub fn validate(&self) -> Result<(), RiskError> {
        match *self {
            RiskMeasure::Neutral => Ok(()),
            RiskMeasure::Cvar { alpha } => check_alpha(alpha),
            RiskMeasure::Wang { eta } if !eta.is_finite() => Err(RiskError::InvalidEta {
                measure: "wang",
                eta,
                reason: "must be finite",
            }),
            RiskMeasure::Cpw { eta } if !(eta.is_finite() && eta >= CPW_MIN_ETA) => {
                Err(RiskError::InvalidEta {
                    measure: "cpw",
                    eta,
                    reason: "must be finite and >= 0.28 for the distortion to be increasing",
                })
            }
            RiskMeasure::Wang { .. } | RiskMeasure::Cpw { .. } => Ok(()),
        }
    }

    /// The distorted fraction `β(τ)` at which IQN-style actors query the critic for a uniform
    /// `τ ∈ [0, 1]`: Neutral `τ`; CVaR `τ (1 - α)`; Wang `Φ(Φ^{-1}(τ) + η)`;
    /// CPW `τ^η / (τ^η + (1-τ)^η)^{1/η}`. Then `E_τ[Q(β(τ))] = ρ(R)`.
    pub fn distort(&self, tau: f64) -> f64 {
        match *self {
            RiskMeasure::Neutral => tau,
            RiskMeasure::Cvar { alpha } => tau * (1.0 - alpha),
            RiskMeasure::Wang { eta } => normal_cdf(normal_quantile(tau) + eta),
            RiskMeasure::Cpw { eta } => cpw(tau, eta),
        }
    }

    /// `g(u) = β^{-1}(u)`: the share of the risk measure carried by the worst `u` fraction of
    /// outcomes, so that `ρ(R) = ∫_0^1 F_R^{-1}(u) dg(u)`. CVaR: `min(u / (1 - α), 1)`; Wang:
    /// `Φ(Φ^{-1}(u) - η)`; CPW: the inverse of `β`, found by bisection.
    pub fn cumulative_weight(&self, u: f64) -> f64 {
        match *self {
            RiskMeasure::Neutral => u,
            RiskMeasure::Cvar { alpha } => (u / (1.0 - alpha)).min(1.0),
            RiskMeasure::Wang { eta } => normal_cdf(normal_quantile(u) - eta),
            RiskMeasure::Cpw { eta } => cpw_inverse(u, eta),
        }
    }

    /// The weight `w(u) = g'(u)` of the quantile at fraction `u`, so that with `τ_i ~ U(0, 1)`,
    /// `Σ_i w(τ_i) Q(τ_i) / N` estimates the distorted expectation `ρ(R)`. Neutral: `1`;
    /// CVaR: `1{u < 1 - α} / (1 - α)`; Wang: `exp(η Φ^{-1}(u) - η²/2)`; CPW: `1 / β'(β^{-1}(u))`.
    ///
    /// The Wang and CPW densities are infinite or undefined at `u ∈ {0, 1}`, which a uniform sampler
    /// hits with probability zero in theory but regularly in `f32`; there `u` is first clamped to
    /// `[1e-12, 1 - 1e-12]`, so every weight is finite.
    pub fn weight(&self, u: f64) -> f64 {
        match *self {
            RiskMeasure::Neutral => 1.0,
            RiskMeasure::Cvar { alpha } => {
                if u < 1.0 - alpha {
                    1.0 / (1.0 - alpha)
                } else {
                    0.0
                }
            }
            // φ(x - η) / φ(x) with x = Φ^{-1}(u).
            RiskMeasure::Wang { eta } => {
                let x = normal_quantile(u.clamp(DENSITY_EPS, 1.0 - DENSITY_EPS));
                (eta * x - 0.5 * eta * eta).exp()
            }
            RiskMeasure::Cpw { eta } => {
                let t = cpw_inverse(u.clamp(DENSITY_EPS, 1.0 - DENSITY_EPS), eta);
                1.0 / cpw_derivative(t, eta)
            }
        }
    }

    /// [`Self::weight`] for each sampled fraction in `[0, 1]`, optionally clamped from above at
    /// `clamp` (CODAC clamps at 5). For CVaR the weight is `1 / (1 - α)`, so a clamp of 5 binds only
    /// for tail masses `1 - α < 0.2`; Wang (`η < 0`) weights are unbounded as `u → 0`, so any clamp
    /// binds in the far tail. A clamp biases the estimate; the default is none.
    pub fn weights(&self, taus: &[f64], clamp: Option<f64>) -> Result<Vec<f64>, RiskError> {
        self.validate()?;
        let clamp = match clamp {
            Some(c) if c.is_nan() || c <= 0.0 => return Err(RiskError::InvalidClamp(c)),
            Some(c) => c,
            None => f64::INFINITY,
        };
        taus.iter()
            .enumerate()
            .map(|(index, &tau)| {
                if (0.0..=1.0).contains(&tau) {
                    Ok(self.weight(tau).min(clamp))
                } else {
                    Err(RiskError::InvalidFraction { index, tau })
                }
            })
            .collect()
    }

    /// The exact distorted expectation of the empirical distribution of `returns`:
    /// `Σ_i r_(i) [g(i/n) - g((i-1)/n)]` over the sorted returns `r_(1) ≤ … ≤ r_(n)`. For CVaR this
    /// equals [`cvar`].
    pub fn of_returns(&self, returns: &[f64]) -> Result<f64, RiskError> {
        self.validate()?;
        let sorted = sorted_finite(returns)?;
        let n = sorted.len() as f64;
        Ok(self.integrate_cells(&sorted, |k| k as f64 / n))
    }

    /// The distorted expectation of a return distribution given by quantile values `values[i]` at
    /// fractions `taus[i] ∈ (0, 1)` (e.g. IQN outputs; any order, any spacing).
    ///
    /// The quantile function is taken as piecewise constant: after sorting by `τ`, value `k` covers
    /// the cell between the midpoints to its neighbours (and `0`, `1` at the ends), and the measure
    /// integrates it exactly (eq. 11 for CVaR). Values are not rearranged, so crossing quantiles
    /// stay paired with their fractions. For the equally spaced midpoints `τ_i = (i + 0.5)/N` the
    /// cells are `[i/N, (i+1)/N]` (see [`Self::of_midpoint_quantiles`]).
    pub fn of_quantiles(&self, values: &[f64], taus: &[f64]) -> Result<f64, RiskError> {
        self.validate()?;
        if values.len() != taus.len() {
            return Err(RiskError::LengthMismatch {
                values: values.len(),
                fractions: taus.len(),
            });
        }
        check_finite(values)?;
        if let Some((index, &tau)) = taus
            .iter()
            .enumerate()
            .find(|(_, t)| !(**t > 0.0 && **t < 1.0))
        {
            return Err(RiskError::InvalidFraction { index, tau });
        }
        let mut pairs: Vec<(f64, f64)> = taus.iter().copied().zip(values.iter().copied()).collect();
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let sorted: Vec<f64> = pairs.iter().map(|p| p.1).collect();
        let n = pairs.len();
        Ok(self.integrate_cells(&sorted, |k| match k {
            0 => 0.0,
            k if k == n => 1.0,
            k => 0.5 * (pairs[k - 1].0 + pairs[k].0),
        }))
    }

    /// [`Self::of_quantiles`] for values at the equally spaced midpoints `τ_i = (i + 0.5)/N`, in
    /// that order (cells `[i/N, (i+1)/N]`).
    pub fn of_midpoint_quantiles(&self, values: &[f64]) -> Result<f64, RiskError> {
        self.validate()?;
        check_finite(values)?;
        let n = values.len() as f64;
        Ok(self.integrate_cells(values, |k| k as f64 / n))
    }

    /// `Σ_k v_k [g(b_{k+1}) - g(b_k)]` for cell boundaries `b_0 = 0 < … < b_n = 1`.
    fn integrate_cells(&self, values: &[f64], boundary: impl Fn(usize) -> f64) -> f64 {
        let mut lower = self.cumulative_weight(boundary(0));
        let mut total = 0.0;
        for (k, &v) in values.iter().enumerate() {
            let upper = self.cumulative_weight(boundary(k + 1));
            // CVaR cells past the tail have zero mass; skipping them avoids 0 * huge round-off.
            if upper > lower {
                total += v * (upper - lower);
            }
            lower = upper;
        }
        total
    }
}

/// The mean return: the risk-neutral measure ([`RiskMeasure::Neutral`]).
pub fn mean_return(returns: &[f64]) -> Result<f64, RiskError> {
    check_finite(returns)?;
    if returns.is_empty() {
        return Err(RiskError::Empty);
    }
    Ok(returns.iter().sum::<f64>() / returns.len() as f64)
}

/// `CVaR_α` of a sample of returns, on the return scale: the mean of the worst `m = (1 - α) n`
/// returns with a fractional last one (eq. 2 and 5 applied to the empirical distribution of
/// `Z = -R`). The `⌊m⌋` worst returns count fully, the next one with weight `m - ⌊m⌋`, and the sum
/// is divided by `m`. `α = 0` gives the mean; `α → 1` the minimum.
pub fn cvar(returns: &[f64], alpha: f64) -> Result<f64, RiskError> {
    check_alpha(alpha)?;
    let sorted = sorted_finite(returns)?;
    let mass = (1.0 - alpha) * sorted.len() as f64;
    // Round-off can put `mass` a hair above an integer `n` or below what it should be; clamp so the
    // whole sample is never exceeded.
    let whole = (mass.floor() as usize).min(sorted.len());
    let mut total: f64 = sorted[..whole].iter().sum();
    let frac = mass - whole as f64;
    if whole < sorted.len() && frac > 0.0 {
        total += frac * sorted[whole];
    }
    Ok(total / mass)
}

/// `CVaR_α` of a return distribution given by quantile values at fractions `τ_i ∈ (0, 1)` (any
/// order and spacing): eq. 11 with a piecewise-constant quantile function, see
/// [`RiskMeasure::of_quantiles`].
pub fn cvar_of_quantiles(values: &[f64], taus: &[f64], alpha: f64) -> Result<f64, RiskError> {
    RiskMeasure::Cvar { alpha }.of_quantiles(values, taus)
}

/// `CVaR_α` of a return distribution given by `N` quantile values at the midpoints
/// `τ_i = (i + 0.5)/N`, in that order: `1/(1-α) ∫_0^{1-α} Q(τ) dτ` with `Q = values[i]` on
/// `[i/N, (i+1)/N]` (eq. 11).
pub fn cvar_of_midpoint_quantiles(values: &[f64], alpha: f64) -> Result<f64, RiskError> {
    RiskMeasure::Cvar { alpha }.of_midpoint_quantiles(values)
}

/// The standard normal CDF `Φ(x)`, with relative error below `1e-13` in both tails.
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * erfc(-x * std::f64::consts::FRAC_1_SQRT_2)
}

/// The standard normal quantile `Φ^{-1}(p)` for `p ∈ [0, 1]` (`±∞` at the ends, NaN outside).
///
/// Starts from Abramowitz & Stegun 26.2.23 (error `< 4.5e-4`) and polishes with Halley steps on
/// [`normal_cdf`], which converge cubically, so the result is as accurate as `Φ` itself.
pub fn normal_quantile(p: f64) -> f64 {
    if !(0.0..=1.0).contains(&p) {
        return f64::NAN;
    }
    if p > 0.5 {
        // Symmetry keeps the lower tail, where `Φ` has full relative precision, in charge.
        return -normal_quantile(1.0 - p);
    }
    if p == 0.0 {
        return f64::NEG_INFINITY;
    }
    let t = (-2.0 * p.ln()).sqrt();
    let mut x = -(t
        - (2.515517 + t * (0.802853 + t * 0.010328))
            / (1.0 + t * (1.432788 + t * (0.189269 + t * 0.001308))));
    for _ in 0..4 {
        let density = (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
        if density == 0.0 {
            break; // |x| > 38: the start is already within 1e-4 and Φ underflows anyway
        }
        let u = (normal_cdf(x) - p) / density;
        let step = u / (1.0 + 0.5 * x * u);
        x -= step;
        if step.abs() <= 1e-15 * x.abs().max(1.0) {
            break;
        }
    }
    x
}

/// `erfc(x)`: `1 - erf(x)` from the positive series below 2.5, and a continued fraction above,
/// where it keeps full relative precision down to the underflow of `exp(-x²)`.
fn erfc(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    if x < 2.5 {
        return 1.0 - erf_series(x);
    }
    if x > 27.3 {
        return 0.0; // exp(-x²) underflows
    }
    // erfc(x) = exp(-x²)/√π · 1/(x + (1/2)/(x + 1/(x + (3/2)/(x + …)))), by the modified Lentz
    // method.
    let tiny = 1e-300;
    let mut f = x;
    let mut c = x;
    let mut d = 0.0;
    for k in 1..500 {
        let a = 0.5 * k as f64;
        d = x + a * d;
        d = if d == 0.0 { 1.0 / tiny } else { 1.0 / d };
        c = x + a / c;
        if c == 0.0 {
            c = tiny;
        }
        let delta = c * d;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    (-x * x).exp() / (std::f64::consts::PI.sqrt() * f)
}

/// `erf(x) = 2/√π · exp(-x²) · Σ_n (2x²)^n x / (2n+1)!!`, all terms positive (no cancellation).
fn erf_series(x: f64) -> f64 {
    let two_x2 = 2.0 * x * x;
    let mut term = x;
    let mut sum = x;
    for n in 1..200 {
        term *= two_x2 / (2 * n + 1) as f64;
        sum += term;
        if term < 1e-17 * sum {
            break;
        }
    }
    2.0 / std::f64::consts::PI.sqrt() * (-x * x).exp() * sum
}

/// CPW's `β(τ) = τ^η / (τ^η + (1-τ)^η)^{1/η}`.
fn cpw(tau: f64, eta: f64) -> f64 {
    let a = tau.powf(eta);
    a / (a + (1.0 - tau).powf(eta)).powf(1.0 / eta)
}

/// `β'(t)` for CPW, from `d ln β/dt = η/t - (t^{η-1} - (1-t)^{η-1}) / (t^η + (1-t)^η)`.
fn cpw_derivative(t: f64, eta: f64) -> f64 {
    let s = t.powf(eta) + (1.0 - t).powf(eta);
    cpw(t, eta) * (eta / t - (t.powf(eta - 1.0) - (1.0 - t).powf(eta - 1.0)) / s)
}

/// `β^{-1}(u)` for CPW by bisection (`β` is increasing for `η ≥` [`CPW_MIN_ETA`]).
fn cpw_inverse(u: f64, eta: f64) -> f64 {
    if u <= 0.0 || u >= 1.0 {
        return u.clamp(0.0, 1.0);
    }
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if cpw(mid, eta) < u {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

fn check_alpha(alpha: f64) -> Result<(), RiskError> {
    if (0.0..1.0).contains(&alpha) {
        Ok(())
    } else {
        Err(RiskError::InvalidAlpha(alpha))
    }
}

fn check_finite(values: &[f64]) -> Result<(), RiskError> {
    match values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((index, &value)) => Err(RiskError::NonFinite { index, value }),
        None if values.is_empty() => Err(RiskError::Empty),
        None => Ok(()),
    }
}

fn sorted_finite(values: &[f64]) -> Result<Vec<f64>, RiskError> {
    check_finite(values)?;
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    Ok(sorted)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};

    fn returns() -> impl Strategy<Value = Vec<f64>> {
        prop::collection::vec(-1e3..1e3f64, 1..60)
    }

    fn close(a: f64, b: f64, scale: f64) -> bool {
        (a - b).abs() <= 1e-9 * scale.max(1.0)
    }

    fn max_abs(x: &[f64]) -> f64 {
        x.iter().fold(0.0, |m, v| m.max(v.abs()))
    }

    proptest! {
        #[test]
        fn cvar_is_at_most_the_mean(x in returns(), alpha in 0.0..0.999f64) {
            let mean = mean_return(&x).expect("mean");
            prop_assert!(cvar(&x, alpha).expect("cvar") <= mean + 1e-9 * max_abs(&x).max(1.0));
        }

        #[test]
        fn cvar_is_non_increasing_in_alpha(x in returns(), a in 0.0..0.999f64, b in 0.0..0.999f64) {
            let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
            let scale = max_abs(&x);
            prop_assert!(cvar(&x, hi).expect("cvar") <= cvar(&x, lo).expect("cvar") + 1e-9 * scale.max(1.0));
        }

        #[test]
        fn cvar_at_zero_is_the_mean(x in returns()) {
            let mean = mean_return(&x).expect("mean");
            prop_assert!(close(cvar(&x, 0.0).expect("cvar"), mean, max_abs(&x)));
        }

        #[test]
        fn cvar_near_one_is_the_minimum(x in returns()) {
            let alpha = 1.0 - 1.0 / (2.0 * x.len() as f64);
            let min = x.iter().copied().fold(f64::INFINITY, f64::min);
            prop_assert!(close(cvar(&x, alpha).expect("cvar"), min, max_abs(&x)));
        }

        #[test]
        fn cvar_is_translation_equivariant(x in returns(), alpha in 0.0..0.999f64, c in -1e3..1e3f64) {
            let shifted: Vec<f64> = x.iter().map(|v| v + c).collect();
            let lhs = cvar(&shifted, alpha).expect("cvar");
            let rhs = cvar(&x, alpha).expect("cvar") + c;
            prop_assert!(close(lhs, rhs, max_abs(&shifted).max(max_abs(&x))), "{lhs} vs {rhs}");
        }

        #[test]
        fn cvar_is_positively_homogeneous(x in returns(), alpha in 0.0..0.999f64, k in 1e-3..1e3f64) {
            let scaled: Vec<f64> = x.iter().map(|v| k * v).collect();
            let lhs = cvar(&scaled, alpha).expect("cvar");
            let rhs = k * cvar(&x, alpha).expect("cvar");
            prop_assert!(close(lhs, rhs, max_abs(&scaled)), "{lhs} vs {rhs}");
        }

        #[test]
        fn cvar_matches_the_distortion_form(x in returns(), alpha in 0.0..0.999f64) {
            let direct = cvar(&x, alpha).expect("cvar");
            let distorted = RiskMeasure::Cvar { alpha }.of_returns(&x).expect("of_returns");
            prop_assert!(close(direct, distorted, max_abs(&x)));
        }

        /// For N equally spaced midpoints the quantile vector is a sample with weights 1/N each.
        #[test]
        fn midpoint_quantiles_of_a_sorted_vector_equal_sample_cvar(x in returns(), alpha in 0.0..0.999f64) {
            let mut sorted = x.clone();
            sorted.sort_by(f64::total_cmp);
            let n = sorted.len();
            let taus: Vec<f64> = (0..n).map(|i| (i as f64 + 0.5) / n as f64).collect();
            let sample = cvar(&x, alpha).expect("cvar");
            let mid = cvar_of_midpoint_quantiles(&sorted, alpha).expect("midpoints");
            let general = cvar_of_quantiles(&sorted, &taus, alpha).expect("quantiles");
            prop_assert!(close(sample, mid, max_abs(&x)));
            prop_assert!(close(sample, general, max_abs(&x)));
        }

        #[test]
        fn normal_quantile_inverts_the_cdf(p in 1e-12..(1.0 - 1e-12f64)) {
            let x = normal_quantile(p);
            let back = normal_cdf(x);
            // Relative in the lower tail (the quantile is accurate to ~1e-13 relative, and Φ amplifies
            // an error in x by φ(x)/Φ(x); seen: 1.9e-13 at p = 3.5e-4); near 1 a few ulps of 1.0 is the
            // best Φ can do.
            let tol = 1e-12 * p.min(1.0 - p) + 4.0 * f64::EPSILON * p;
            prop_assert!((back - p).abs() <= tol, "{p} -> {x} -> {back}");
        }
    }

    #[test]
    fn examples() {
        let x: Vec<f64> = (1..=100).map(f64::from).collect();
        // The 30 worst of 1..=100 are 1..=30, mean 15.5.
        assert!((cvar(&x, 0.7).expect("cvar") - 15.5).abs() < 1e-12);
        // Tail mass 2.5 of [1, 2, 3, 4]: (1 + 2 + 0.5 * 3) / 2.5.
        let v = cvar(&[4.0, 2.0, 3.0, 1.0], 0.375).expect("cvar");
        assert!((v - 4.5 / 2.5).abs() < 1e-12, "{v}");
        assert_eq!(cvar(&[7.0], 0.9), Ok(7.0));
    }

    #[test]
    fn errors() {
        assert_eq!(cvar(&[], 0.5), Err(RiskError::Empty));
        assert!(matches!(
            cvar(&[1.0, f64::NAN], 0.5),
            Err(RiskError::NonFinite { index: 1, .. })
        ));
        assert!(matches!(
            cvar(&[f64::INFINITY], 0.5),
            Err(RiskError::NonFinite { index: 0, .. })
        ));
        for alpha in [1.0, -0.1, 1.5, f64::NAN] {
            assert!(matches!(
                cvar(&[1.0], alpha),
                Err(RiskError::InvalidAlpha(_))
            ));
        }
        assert_eq!(mean_return(&[]), Err(RiskError::Empty));
        assert_eq!(
            cvar_of_quantiles(&[1.0, 2.0], &[0.5], 0.5),
            Err(RiskError::LengthMismatch {
                values: 2,
                fractions: 1
            })
        );
        for tau in [0.0, 1.0, -0.5, f64::NAN] {
            assert!(matches!(
                cvar_of_quantiles(&[1.0, 2.0], &[0.5, tau], 0.5),
                Err(RiskError::InvalidFraction { index: 1, .. })
            ));
        }
        assert_eq!(cvar_of_midpoint_quantiles(&[], 0.5), Err(RiskError::Empty));
        let cvar7 = RiskMeasure::Cvar { alpha: 0.7 };
        assert!(matches!(
            cvar7.weights(&[0.5, 1.5], None),
            Err(RiskError::InvalidFraction { index: 1, .. })
        ));
        assert_eq!(
            cvar7.weights(&[0.5], Some(0.0)),
            Err(RiskError::InvalidClamp(0.0))
        );
        assert!(matches!(
            RiskMeasure::Cpw { eta: 0.1 }.validate(),
            Err(RiskError::InvalidEta { .. })
        ));
        assert!(matches!(
            RiskMeasure::Wang { eta: f64::INFINITY }.of_returns(&[1.0]),
            Err(RiskError::InvalidEta { .. })
        ));
        assert!(matches!(
            RiskMeasure::Cvar { alpha: 1.0 }.weights(&[0.5], None),
            Err(RiskError::InvalidAlpha(_))
        ));
    }

    /// Quantile vectors and large samples of the same distribution give the same CVaR. Normal(1, 2)
    /// and a two-point mixture (0 w.p. 0.2, 10 w.p. 0.8). Sampling error of a tail mean over 1e6
    /// draws is about `σ / sqrt(1e6 (1 - α))` < 0.006; discretisation error of 2000 midpoints is
    /// below 1e-3; tolerance 0.02.
    #[test]
    fn quantile_vectors_agree_with_large_samples() {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(7);
        let n_quantiles = 2000;
        let mids: Vec<f64> = (0..n_quantiles)
            .map(|i| (i as f64 + 0.5) / n_quantiles as f64)
            .collect();
        let mut random_taus: Vec<f64> = (0..n_quantiles)
            .map(|_| rng.random_range(1e-9..1.0 - 1e-9))
            .collect();
        random_taus.reverse();
        type Dist = (&'static str, fn(f64) -> f64);
        let dists: [Dist; 2] = [
            ("normal", |u| 1.0 + 2.0 * normal_quantile(u)),
            ("mixture", |u| if u < 0.2 { 0.0 } else { 10.0 }),
        ];
        for (name, quantile) in dists {
            let sample: Vec<f64> = (0..1_000_000)
                .map(|_| quantile(rng.random_range(0.0..1.0)))
                .collect();
            for alpha in [0.0, 0.5, 0.7, 0.9] {
                let from_sample = cvar(&sample, alpha).expect("sample");
                let q: Vec<f64> = mids.iter().map(|&u| quantile(u)).collect();
                let from_mid = cvar_of_midpoint_quantiles(&q, alpha).expect("mid");
                let q: Vec<f64> = random_taus.iter().map(|&u| quantile(u)).collect();
                let from_random = cvar_of_quantiles(&q, &random_taus, alpha).expect("random");
                for got in [from_mid, from_random] {
                    assert!(
                        (got - from_sample).abs() < 0.02,
                        "{name} alpha={alpha}: quantiles {got} vs sample {from_sample}"
                    );
                }
            }
        }
        // Analytic check for the mixture: CVaR_0.7 is the mean of the worst 30%: (0.2*0 + 0.1*10)/0.3.
        let q: Vec<f64> = mids
            .iter()
            .map(|&u| if u < 0.2 { 0.0 } else { 10.0 })
            .collect();
        let v = cvar_of_midpoint_quantiles(&q, 0.7).expect("mixture");
        assert!((v - 10.0 / 3.0).abs() < 1e-9, "{v}");
    }

    /// The analytic CVaR of N(μ, σ²) returns: `μ - σ φ(Φ^{-1}(1-α)) / (1-α)`.
    fn normal_cvar(mu: f64, sigma: f64, alpha: f64) -> f64 {
        let z = normal_quantile(1.0 - alpha);
        let density = (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
        mu - sigma * density / (1.0 - alpha)
    }

    /// `Σ w(τ_i) Q(τ_i) / N` over uniform τ estimates the distorted expectation; checked against
    /// analytic values (CVaR, Wang of a Normal is a shifted mean: `μ + η σ`).
    #[test]
    fn weighted_uniform_fractions_estimate_the_measure() {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(11);
        let (mu, sigma) = (3.0, 2.0);
        let quantile = |u: f64| mu + sigma * normal_quantile(u);
        let taus: Vec<f64> = (0..400_000).map(|_| rng.random_range(0.0..1.0)).collect();
        let estimate = |m: RiskMeasure| {
            let w = m.weights(&taus, None).expect("weights");
            w.iter()
                .zip(&taus)
                .map(|(w, &t)| w * quantile(t))
                .sum::<f64>()
                / taus.len() as f64
        };
        for alpha in [0.0, 0.5, 0.7, 0.9] {
            let got = estimate(RiskMeasure::Cvar { alpha });
            let want = normal_cvar(mu, sigma, alpha);
            assert!((got - want).abs() < 0.03, "alpha={alpha}: {got} vs {want}");
            // The IQN form: E[Q(β(τ))] with β(τ) = τ(1-α).
            let m = RiskMeasure::Cvar { alpha };
            let iqn = taus.iter().map(|&t| quantile(m.distort(t))).sum::<f64>() / taus.len() as f64;
            assert!(
                (iqn - want).abs() < 0.03,
                "alpha={alpha}: iqn {iqn} vs {want}"
            );
        }
        for eta in [-0.75, 0.5] {
            let got = estimate(RiskMeasure::Wang { eta });
            assert!((got - (mu + eta * sigma)).abs() < 0.03, "wang {eta}: {got}");
        }
        // Neutral weights are exactly 1; CPW's weighted and distorted forms agree.
        let ones = RiskMeasure::Neutral
            .weights(&taus[..100], None)
            .expect("neutral");
        assert!(ones.iter().all(|&w| w == 1.0));
        let cpw = RiskMeasure::Cpw { eta: 0.71 };
        let weighted = estimate(cpw);
        let distorted =
            taus.iter().map(|&t| quantile(cpw.distort(t))).sum::<f64>() / taus.len() as f64;
        assert!(
            (weighted - distorted).abs() < 0.03,
            "cpw {weighted} vs {distorted}"
        );
    }

    #[test]
    fn clamp_binds_only_for_small_tail_mass() {
        let w = |alpha: f64| {
            RiskMeasure::Cvar { alpha }
                .weights(&[0.01], Some(5.0))
                .expect("weights")[0]
        };
        assert!((w(0.7) - 1.0 / 0.3).abs() < 1e-12);
        assert!((w(0.8) - 5.0).abs() < 1e-9);
        assert_eq!(w(0.9), 5.0);
        let m = RiskMeasure::Cvar { alpha: 0.7 };
        assert_eq!(
            m.weight(0.300001),
            0.0,
            "only the tail tau < 1 - alpha counts"
        );
        assert!(m.weight(0.299999) > 0.0);
    }

    #[test]
    fn distortions_are_consistent() {
        for m in [
            RiskMeasure::Neutral,
            RiskMeasure::Cvar { alpha: 0.7 },
            RiskMeasure::Wang { eta: -0.75 },
            RiskMeasure::Wang { eta: 0.3 },
            RiskMeasure::Cpw { eta: 0.71 },
            RiskMeasure::Cpw { eta: 2.0 },
        ] {
            m.validate().expect("valid");
            for i in 1..100 {
                let u = i as f64 / 100.0;
                // g = β^{-1} on the range of β.
                let t = m.distort(u);
                assert!((m.cumulative_weight(t) - u).abs() < 1e-9, "{m:?} at {u}");
                // w = g' (central difference).
                let h = 1e-6;
                if !matches!(m, RiskMeasure::Cvar { .. }) {
                    let fd = (m.cumulative_weight(u + h) - m.cumulative_weight(u - h)) / (2.0 * h);
                    assert!(
                        (m.weight(u) - fd).abs() < 1e-5 * fd.max(1.0),
                        "{m:?} at {u}"
                    );
                }
            }
        }
        // Weights stay finite at the ends of [0, 1], where f32 samplers do land.
        for m in [
            RiskMeasure::Wang { eta: -0.75 },
            RiskMeasure::Wang { eta: 0.0 },
            RiskMeasure::Cpw { eta: 0.71 },
            RiskMeasure::Cpw { eta: 1.0 },
            RiskMeasure::Cpw { eta: 2.0 },
        ] {
            let w = m.weights(&[0.0, 1.0], None).expect("weights");
            assert!(w.iter().all(|w| w.is_finite() && *w >= 0.0), "{m:?}: {w:?}");
        }
        assert_eq!(RiskMeasure::Wang { eta: 0.0 }.weight(0.0), 1.0);
        // Risk-averse Wang moves the sampled fractions down.
        assert!(RiskMeasure::Wang { eta: -0.75 }.distort(0.5) < 0.5);
    }

    #[test]
    fn serde_round_trip() {
        let m = RiskMeasure::Cvar { alpha: 0.7 };
        let json = serde_json::to_string(&m).expect("serialize");
        assert_eq!(json, r#"{"kind":"cvar","alpha":0.7}"#);
        assert_eq!(serde_json::from_str::<RiskMeasure>(&json).expect("de"), m);
        let toml_form: RiskMeasure = toml::from_str("kind = \"wang\"\neta = -0.75").expect("toml");
        assert_eq!(toml_form, RiskMeasure::Wang { eta: -0.75 });
        assert_eq!(
            serde_json::from_str::<RiskMeasure>(r#"{"kind":"neutral"}"#).expect("neutral"),
            RiskMeasure::Neutral
        );
        assert!(
            serde_json::from_str::<RiskMeasure>(r#"{"kind":"cvar","alpha":0.7,"x":1}"#).is_err()
        );
    }
}
