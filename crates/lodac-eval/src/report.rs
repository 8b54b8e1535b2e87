//! The evaluation protocol's numbers for one set of episode returns (paper section 5.2: 100 episodes,
//! mean and CVaR_0.7, normalized scores with 0 = random and 100 = expert on the deterministic reward).

use lodac_core::risk;
use lodac_core::stats;
use serde::{Deserialize, Serialize};

/// CVaR levels reported besides the paper's 0.7 (CVaR_alpha = mean of the worst `1 - alpha` of the
/// returns; see `lodac_core::risk`).
pub const CVAR_LEVELS: [f64; 5] = [0.1, 0.3, 0.5, 0.7, 0.9];

/// Statistics of the returns of one evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReturnSummary {
    /// Episodes.
    pub episodes: usize,
    /// Mean return.
    pub mean: f64,
    /// Standard deviation (population).
    pub std: f64,
    /// Worst return.
    pub min: f64,
    /// Best return.
    pub max: f64,
    /// `(alpha, CVaR_alpha)` for each of [`CVAR_LEVELS`].
    pub cvar: Vec<(f64, f64)>,
    /// CVaR_0.7, the paper's risk measure.
    pub cvar_0_7: f64,
    /// `100 (mean - random) / (expert - random)`, when the reference returns are known.
    pub normalized_mean: Option<f64>,
    /// The same normalization of CVaR_0.7.
    pub normalized_cvar_0_7: Option<f64>,
}

/// Why a set of returns has no [`ReturnSummary`] (no returns, or a non-finite one).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SummaryError {
    /// From the mean, spread or extremes.
    #[error("summarizing the returns: {0}")]
    Stats(#[from] stats::StatsError),
    /// From a CVaR.
    #[error("summarizing the returns: {0}")]
    Risk(#[from] risk::RiskError),
}

/// Summarise `returns` (at least one); `reference = (random, expert)` mean returns for the normalized
/// scores.
pub fn summarize(
    returns: &[f64],
    reference: Option<(f64, f64)>,
) -> Result<ReturnSummary, SummaryError> {
    let mean = stats::mean(returns)?;
    let cvar = CVAR_LEVELS
        .iter()
        .map(|&a| Ok((a, risk::cvar(returns, a)?)))
        .collect::<Result<Vec<_>, risk::RiskError>>()?;
    let cvar_0_7 = risk::cvar(returns, 0.7)?;
    let norm = |x: f64| reference.and_then(|(r, e)| stats::normalized_score(x, r, e).ok());
    Ok(ReturnSummary {
        episodes: returns.len(),
        mean,
        std: stats::std(returns, 0)?,
        min: stats::min(returns)?,
        max: stats::max(returns)?,
        cvar,
        cvar_0_7,
        normalized_mean: norm(mean),
        normalized_cvar_0_7: norm(cvar_0_7),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_of_ten_returns_matches_hand_values() {
        let returns: Vec<f64> = (1..=10).map(f64::from).collect();
        let s = summarize(&returns, Some((0.0, 20.0))).expect("summary");
        assert_eq!(s.episodes, 10);
        assert!((s.mean - 5.5).abs() < 1e-12);
        // Worst 30% of 1..10: 1, 2, 3.
        assert!((s.cvar_0_7 - 2.0).abs() < 1e-12);
        assert_eq!((s.min, s.max), (1.0, 10.0));
        assert!((s.std - 8.25f64.sqrt()).abs() < 1e-12);
        let near = |x: Option<f64>, want: f64| x.is_some_and(|x| (x - want).abs() < 1e-9);
        assert!(near(s.normalized_mean, 27.5));
        assert!(near(s.normalized_cvar_0_7, 10.0));
        // CVaR_0.1 = mean of the worst 90%: 1..9.
        assert!((s.cvar[0].1 - 5.0).abs() < 1e-12);
        assert!(summarize(&[], None).is_err());
        assert_eq!(summarize(&returns, None).expect("s").normalized_mean, None);
    }
}
