//! Summary statistics for reporting results: mean, standard deviation, quantiles, the interquartile
//! mean (IQM) and stratified bootstrap confidence intervals as in rliable (Agarwal et al. 2021),
//! and D4RL-style normalized scores (the paper reports IQMs of normalized scores over 4 seeds).
//!
//! Every function rejects empty input and NaN or infinite values, so a broken run cannot silently
//! turn a table entry into NaN.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// Why a statistic could not be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StatsError {
    /// No values were given (or fewer than the degrees of freedom need).
    #[error("not enough values: need at least {needed}, got {got}")]
    TooFew {
        /// Minimum number of values.
        needed: usize,
        /// Number given.
        got: usize,
    },
    /// A value was NaN or infinite.
    #[error("value {value} at index {index} is not finite")]
    NonFinite {
        /// Position of the offending value.
        index: usize,
        /// The value itself.
        value: f64,
    },
    /// A probability or proportion was out of range.
    #[error("{what} = {value} is out of range")]
    OutOfRange {
        /// Which argument.
        what: &'static str,
        /// The value given.
        value: f64,
    },
    /// The expert and random reference scores were equal, so no normalization exists.
    #[error("expert and random reference scores are both {0}: cannot normalize")]
    DegenerateReference(f64),
    /// A bootstrap group (task) had no runs.
    #[error("bootstrap group {0} is empty")]
    EmptyGroup(usize),
}

/// The arithmetic mean.
pub fn mean(x: &[f64]) -> Result<f64, StatsError> {
    check(x, 1)?;
    Ok(x.iter().sum::<f64>() / x.len() as f64)
}

/// The standard deviation with `ddof` delta degrees of freedom, as `numpy.std(x, ddof=ddof)`:
/// `0` is the population form, `1` the unbiased-variance sample form.
pub fn std(x: &[f64], ddof: usize) -> Result<f64, StatsError> {
    check(x, ddof + 1)?;
    let m = mean(x)?;
    let ss: f64 = x.iter().map(|v| (v - m) * (v - m)).sum();
    Ok((ss / (x.len() - ddof) as f64).sqrt())
}

/// The smallest value.
pub fn min(x: &[f64]) -> Result<f64, StatsError> {
    check(x, 1)?;
    Ok(x.iter().copied().fold(f64::INFINITY, f64::min))
}

/// The largest value.
pub fn max(x: &[f64]) -> Result<f64, StatsError> {
    check(x, 1)?;
    Ok(x.iter().copied().fold(f64::NEG_INFINITY, f64::max))
}

/// The `p`-quantile, `p ∈ [0, 1]`, with linear interpolation between order statistics, as
/// `numpy.quantile(x, p)` (method `"linear"`): position `h = (n - 1) p`.
pub fn quantile(x: &[f64], p: f64) -> Result<f64, StatsError> {
    check(x, 1)?;
    if !(0.0..=1.0).contains(&p) {
        return Err(StatsError::OutOfRange {
            what: "quantile probability",
            value: p,
        });
    }
    Ok(sorted_quantile(&sorted(x), p))
}

/// The mean after cutting `⌊proportion · n⌋` values from each end, exactly as
/// `scipy.stats.trim_mean(x, proportion)` (the cut count truncates `proportion * n` in `f64`).
/// `proportion ∈ [0, 0.5)`.
pub fn trim_mean(x: &[f64], proportion: f64) -> Result<f64, StatsError> {
    check(x, 1)?;
    if !(0.0..0.5).contains(&proportion) {
        return Err(StatsError::OutOfRange {
            what: "trim proportion",
            value: proportion,
        });
    }
    let cut = (proportion * x.len() as f64) as usize;
    let s = sorted(x);
    let kept = &s[cut..s.len() - cut];
    Ok(kept.iter().sum::<f64>() / kept.len() as f64)
}

/// The interquartile mean, `scipy.stats.trim_mean(x, 0.25)` as rliable computes it: with 4 seeds
/// it is the mean of the middle 2; with fewer than 4 values it is the plain mean.
pub fn iqm(x: &[f64]) -> Result<f64, StatsError> {
    trim_mean(x, 0.25)
}

/// The IQM of all runs of all groups pooled together (rliable's aggregate IQM over a
/// runs × tasks score matrix).
pub fn pooled_iqm<G: AsRef<[f64]>>(groups: &[G]) -> Result<f64, StatsError> {
    let all: Vec<f64> = groups
        .iter()
        .flat_map(|g| g.as_ref().iter().copied())
        .collect();
    iqm(&all)
}

/// The normalized score `100 (R - R_random) / (R_expert - R_random)`: 0 is a random policy,
/// 100 an expert (Fu et al. 2020; the paper's tables).
pub fn normalized_score(score: f64, random: f64, expert: f64) -> Result<f64, StatsError> {
    check(&[score, random, expert], 1)?;
    if expert == random {
        return Err(StatsError::DegenerateReference(expert));
    }
    Ok(100.0 * (score - random) / (expert - random))
}

/// A point estimate with a percentile-bootstrap confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfidenceInterval {
    /// The aggregate on the original data.
    pub estimate: f64,
    /// Lower end, the `(1 - confidence)/2` quantile of the bootstrap distribution.
    pub lower: f64,
    /// Upper end, the `(1 + confidence)/2` quantile of the bootstrap distribution.
    pub upper: f64,
    /// The nominal coverage, e.g. `0.95`.
    pub confidence: f64,
}

/// A stratified percentile-bootstrap confidence interval for `aggregate` (rliable's
/// `StratifiedBootstrap` + `get_interval_estimates`): each resample draws, **within each group**
/// (task), as many runs as the group has, with replacement; `aggregate` is evaluated on every
/// resample, and the interval is the `(1 ∓ confidence)/2` percentiles of those values (linear
/// interpolation, as `numpy.percentile`). rliable uses 50 000 resamples and `confidence = 0.95`.
///
/// Groups may have different sizes. The result is deterministic given the generator state: pass
/// e.g. `seeds.child("bootstrap").rng()`.
pub fn stratified_bootstrap_ci<G, F, R>(
    groups: &[G],
    mut aggregate: F,
    resamples: usize,
    confidence: f64,
    rng: &mut R,
) -> Result<ConfidenceInterval, StatsError>
where
    G: AsRef<[f64]>,
    F: FnMut(&[Vec<f64>]) -> Result<f64, StatsError>,
    R: Rng + ?Sized,
{
    if groups.is_empty() {
        return Err(StatsError::TooFew { needed: 1, got: 0 });
    }
    if resamples == 0 {
        return Err(StatsError::TooFew { needed: 1, got: 0 });
    }
    if !(confidence > 0.0 && confidence < 1.0) {
        return Err(StatsError::OutOfRange {
            what: "confidence",
            value: confidence,
        });
    }
    for (i, g) in groups.iter().enumerate() {
        if g.as_ref().is_empty() {
            return Err(StatsError::EmptyGroup(i));
        }
        check(g.as_ref(), 1)?;
    }
    let original: Vec<Vec<f64>> = groups.iter().map(|g| g.as_ref().to_vec()).collect();
    let estimate = finite(aggregate(&original)?)?;
    let mut buffer = original.clone();
    let mut values = Vec::with_capacity(resamples);
    for _ in 0..resamples {
        for (source, target) in original.iter().zip(buffer.iter_mut()) {
            for slot in target.iter_mut() {
                *slot = source[rng.random_range(0..source.len())];
            }
        }
        values.push(finite(aggregate(&buffer)?)?);
    }
    values.sort_by(f64::total_cmp);
    let tail = 0.5 * (1.0 - confidence);
    Ok(ConfidenceInterval {
        estimate,
        lower: sorted_quantile(&values, tail),
        upper: sorted_quantile(&values, 1.0 - tail),
        confidence,
    })
}

/// numpy's `"linear"` quantile of sorted, non-empty data.
fn sorted_quantile(s: &[f64], p: f64) -> f64 {
    let h = (s.len() - 1) as f64 * p;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(s.len() - 1);
    s[lo] + (h - lo as f64) * (s[hi] - s[lo])
}

fn sorted(x: &[f64]) -> Vec<f64> {
    let mut s = x.to_vec();
    s.sort_by(f64::total_cmp);
    s
}

fn finite(v: f64) -> Result<f64, StatsError> {
    check(&[v], 1).map(|()| v)
}

fn check(x: &[f64], needed: usize) -> Result<(), StatsError> {
    if let Some((index, &value)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(StatsError::NonFinite { index, value });
    }
    if x.len() < needed {
        return Err(StatsError::TooFew {
            needed,
            got: x.len(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SeedTree;

    #[test]
    fn basics() {
        let x = [3.0, 1.0, 4.0, 1.0, 5.0];
        assert_eq!(mean(&x), Ok(2.8));
        assert_eq!(min(&x), Ok(1.0));
        assert_eq!(max(&x), Ok(5.0));
        assert!((std(&x, 0).expect("std") - 1.6).abs() < 1e-12);
        assert!((std(&x, 1).expect("std") - 3.2_f64.sqrt()).abs() < 1e-12);
        assert_eq!(quantile(&x, 0.5), Ok(3.0));
        assert_eq!(quantile(&x, 0.0), Ok(1.0));
        assert_eq!(quantile(&x, 1.0), Ok(5.0));
        assert_eq!(quantile(&x, 0.375), Ok(2.0)); // h = 1.5 between sorted[1] = 1 and sorted[2] = 3
        // IQM of 4 seeds drops one at each end.
        assert_eq!(iqm(&[10.0, 0.0, 2.0, 4.0]), Ok(3.0));
        assert_eq!(iqm(&[1.0, 2.0, 9.0]), Ok(4.0));
        assert_eq!(normalized_score(55.0, 10.0, 100.0), Ok(50.0));
    }

    #[test]
    fn errors() {
        assert_eq!(mean(&[]), Err(StatsError::TooFew { needed: 1, got: 0 }));
        assert_eq!(
            std(&[1.0], 1),
            Err(StatsError::TooFew { needed: 2, got: 1 })
        );
        assert!(matches!(
            mean(&[1.0, f64::NAN]),
            Err(StatsError::NonFinite { index: 1, .. })
        ));
        assert!(matches!(
            quantile(&[1.0], 1.5),
            Err(StatsError::OutOfRange { .. })
        ));
        assert!(matches!(
            trim_mean(&[1.0], 0.5),
            Err(StatsError::OutOfRange { .. })
        ));
        assert_eq!(
            normalized_score(1.0, 2.0, 2.0),
            Err(StatsError::DegenerateReference(2.0))
        );
        let mut rng = SeedTree::new(0).rng();
        let empty: [Vec<f64>; 2] = [vec![1.0], vec![]];
        assert_eq!(
            stratified_bootstrap_ci(&empty, pooled_iqm, 10, 0.95, &mut rng),
            Err(StatsError::EmptyGroup(1))
        );
        assert!(matches!(
            stratified_bootstrap_ci(&[vec![1.0]], pooled_iqm, 10, 1.0, &mut rng),
            Err(StatsError::OutOfRange { .. })
        ));
        assert!(stratified_bootstrap_ci(&[vec![1.0]], pooled_iqm, 0, 0.9, &mut rng).is_err());
    }

    #[test]
    fn bootstrap_is_deterministic_and_sensible() {
        let seeds = SeedTree::new(3);
        let groups = vec![
            vec![1.0, 2.0, 3.0, 4.0, 100.0],
            vec![10.0, 11.0, 12.0, 13.0, 14.0],
        ];
        let run = || {
            let mut rng = seeds.child("bootstrap").rng();
            stratified_bootstrap_ci(&groups, pooled_iqm, 2000, 0.95, &mut rng).expect("ci")
        };
        let a = run();
        assert_eq!(a, run(), "same stream, same interval");
        assert_eq!(a.estimate, pooled_iqm(&groups).expect("iqm"));
        assert!(a.lower <= a.estimate && a.estimate <= a.upper, "{a:?}");
        assert!(a.upper - a.lower > 0.5, "{a:?}");
        // Stratification: each resample keeps 5 runs per group, so the per-group means stay
        // inside the groups' ranges.
        let mut rng = seeds.child("bootstrap2").rng();
        let mean_of_second = |g: &[Vec<f64>]| mean(&g[1]);
        let ci = stratified_bootstrap_ci(&groups, mean_of_second, 500, 0.9, &mut rng).expect("ci");
        assert!(ci.lower >= 10.0 && ci.upper <= 14.0, "{ci:?}");
        // A constant group has a degenerate interval.
        let mut rng = seeds.child("bootstrap3").rng();
        let ci =
            stratified_bootstrap_ci(&[vec![2.0; 4]], pooled_iqm, 100, 0.95, &mut rng).expect("ci");
        assert_eq!((ci.lower, ci.estimate, ci.upper), (2.0, 2.0, 2.0));
    }

    /// With many resamples the percentile interval of a group mean approaches the normal-theory
    /// one, `mean ± 1.96 σ / √n` (σ with ddof 0, as the bootstrap's plug-in).
    #[test]
    fn bootstrap_width_matches_normal_theory() {
        let x: Vec<f64> = (0..400).map(|i| ((i * 37) % 101) as f64).collect();
        let mut rng = SeedTree::new(9).rng();
        let ci = stratified_bootstrap_ci(
            std::slice::from_ref(&x),
            |g: &[Vec<f64>]| mean(&g[0]),
            4000,
            0.95,
            &mut rng,
        )
        .expect("ci");
        let half = 1.959964 * std(&x, 0).expect("std") / (x.len() as f64).sqrt();
        let got = 0.5 * (ci.upper - ci.lower);
        assert!((got - half).abs() < 0.1 * half, "{got} vs {half}");
    }
}
