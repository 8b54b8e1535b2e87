//! Summaries of a dataset (`lodac dataset inspect`) and the full validation (`lodac dataset validate`).

use std::path::Path;

use crate::dataset::Dataset;
use crate::episode::Episode;
use crate::error::DataError;
use crate::manifest::{MANIFEST_FILE, ReturnStats};
use crate::relabel::fraction_above;

/// Counts of values in equal-width bins, as `numpy.histogram(values, bins)`: the range is
/// `[min, max]` (widened by 0.5 on each side when all values are equal), every bin is half-open
/// except the last, which includes `max`.
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    /// `bins + 1` increasing edges.
    pub edges: Vec<f64>,
    /// `bins` counts.
    pub counts: Vec<u64>,
}

impl Histogram {
    /// The histogram of `values` (finite) with `bins >= 1` bins; empty counts for no values.
    pub fn new(values: &[f64], bins: usize) -> Self {
        let bins = bins.max(1);
        let (mut lo, mut hi) = values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        if values.is_empty() {
            (lo, hi) = (0.0, 1.0);
        }
        if lo == hi {
            lo -= 0.5;
            hi += 0.5;
        }
        let width = (hi - lo) / bins as f64;
        let edges = (0..=bins).map(|i| lo + width * i as f64).collect();
        let mut counts = vec![0u64; bins];
        for &v in values {
            let bin = (((v - lo) / width) as usize).min(bins - 1);
            counts[bin] += 1;
        }
        Self { edges, counts }
    }
}

/// What `lodac dataset inspect` prints and plots.
#[derive(Clone, Debug, PartialEq)]
pub struct Inspection {
    /// Number of episodes.
    pub episodes: usize,
    /// Number of transitions, `sum(T - 1)`.
    pub transitions: usize,
    /// Shortest episode, in rows.
    pub min_len: usize,
    /// Longest episode, in rows.
    pub max_len: usize,
    /// Statistics of the returns of `reward` (mean, std, min, max, CVaR_0.7 = mean of the worst 30%).
    pub returns: ReturnStats,
    /// Statistics of the returns of `reward_clean`, if recorded.
    pub returns_clean: Option<ReturnStats>,
    /// The threshold from the manifest, if any.
    pub r_bar: Option<f32>,
    /// Fraction of transitions whose clean reward is above `r_bar`.
    pub fraction_above_r_bar: Option<f64>,
    /// Fraction of transitions penalised (`reward != reward_clean`), if clean rewards are recorded.
    pub fraction_penalised: Option<f64>,
    /// Histogram of the per-transition rewards (rows 1.. of `reward`).
    pub reward_histogram: Histogram,
    /// Histogram of the episode returns.
    pub return_histogram: Histogram,
}

/// Summarise `dataset` with `bins`-bin histograms. `r_bar` is taken from the manifest when not given.
pub fn inspect(
    dataset: &Dataset,
    bins: usize,
    r_bar: Option<f32>,
) -> Result<Inspection, DataError> {
    let returns = dataset.returns();
    let clean: Option<Vec<f64>> = dataset
        .episodes()
        .iter()
        .map(Episode::clean_return)
        .collect();
    let r_bar = r_bar.or_else(|| dataset.manifest().and_then(|m| m.stochastic_reward.r_bar));
    let clean_rewards = dataset.clean_rewards();
    let rewards: Vec<f64> = dataset
        .episodes()
        .iter()
        .flat_map(|e| e.reward.iter().skip(1).map(|&r| f64::from(r)))
        .collect();
    let fraction_penalised = dataset.has_reward_clean().then(|| {
        let penalised: usize = dataset
            .episodes()
            .iter()
            .map(|e| {
                e.reward_clean.as_ref().map_or(0, |c| {
                    e.reward
                        .iter()
                        .zip(c)
                        .skip(1)
                        .filter(|(r, c)| r != c)
                        .count()
                })
            })
            .sum();
        penalised as f64 / dataset.num_transitions().max(1) as f64
    });
    Ok(Inspection {
        episodes: dataset.num_episodes(),
        transitions: dataset.num_transitions(),
        min_len: dataset
            .episodes()
            .iter()
            .map(Episode::len)
            .min()
            .unwrap_or(0),
        max_len: dataset
            .episodes()
            .iter()
            .map(Episode::len)
            .max()
            .unwrap_or(0),
        returns: ReturnStats::of(&returns)?,
        returns_clean: clean.as_deref().map(ReturnStats::of).transpose()?,
        r_bar,
        fraction_above_r_bar: r_bar.map(|r| fraction_above(&clean_rewards, r)),
        fraction_penalised,
        reward_histogram: Histogram::new(&rewards, bins),
        return_histogram: Histogram::new(&returns, bins),
    })
}

/// What [`validate`] checked.
#[derive(Clone, Debug, PartialEq)]
pub struct Validation {
    /// Episode files read.
    pub episodes: usize,
    /// Transitions.
    pub transitions: usize,
    /// Whether a manifest was present (and checked against the episodes).
    pub manifest: bool,
    /// Entries of the folder that are not episodes.
    pub ignored: usize,
}

/// Run every check on the dataset folder `dir` and return the first problem: each file's keys, dtypes,
/// shapes, lengths, finiteness and flags, the consistency of all episodes, and, when a manifest is
/// present, that its counts, shapes and return statistics match the episodes and that the rewards are
/// what its stochastic-reward section says (placeholders untouched; penalties of exactly `lambda`, only
/// above `r_bar`; `fraction_above` and `penalised` as recorded).
pub fn validate(dir: impl AsRef<Path>) -> Result<Validation, DataError> {
    let dir = dir.as_ref();
    let dataset = Dataset::load(dir)?;
    if let Some(manifest) = dataset.manifest() {
        let path = dir.join(MANIFEST_FILE);
        let bad = |message: String| DataError::Manifest {
            path: path.clone(),
            message,
        };
        if manifest.episodes != dataset.num_episodes()
            || manifest.transitions != dataset.num_transitions()
        {
            return Err(bad(format!(
                "says {} episodes / {} transitions, the folder has {} / {}",
                manifest.episodes,
                manifest.transitions,
                dataset.num_episodes(),
                dataset.num_transitions()
            )));
        }
        let (h, w) = dataset.image_size();
        if manifest.image_size != [h, w]
            || manifest.action_dim != dataset.action_dim()
            || manifest.state_dim != dataset.state_dim()
        {
            return Err(bad(format!(
                "image_size {:?} / action_dim {} / state_dim {:?} differ from the episodes' {h}x{w} / {} / {:?}",
                manifest.image_size,
                manifest.action_dim,
                manifest.state_dim,
                dataset.action_dim(),
                dataset.state_dim()
            )));
        }
        let stats = ReturnStats::of(&dataset.returns())?;
        if !stats.approx_eq(&manifest.returns, 1e-6) {
            return Err(bad(format!(
                "return statistics {:?} differ from the episodes' {stats:?}",
                manifest.returns
            )));
        }
        check_rewards(&dataset, &path)?;
    }
    Ok(Validation {
        episodes: dataset.num_episodes(),
        transitions: dataset.num_transitions(),
        manifest: dataset.manifest().is_some(),
        ignored: dataset.ignored().len(),
    })
}

/// The rewards agree with the manifest's stochastic-reward section.
fn check_rewards(dataset: &Dataset, manifest_path: &Path) -> Result<(), DataError> {
    let Some(manifest) = dataset.manifest() else {
        return Ok(());
    };
    let info = &manifest.stochastic_reward;
    if !dataset.has_reward_clean() {
        if info.enabled {
            return Err(DataError::Manifest {
                path: manifest_path.to_path_buf(),
                message: "stochastic reward is enabled but the episodes have no `reward_clean`"
                    .into(),
            });
        }
        return Ok(());
    }
    let r_bar = match (info.enabled, info.r_bar) {
        (true, Some(r)) => Some(r),
        (true, None) => {
            return Err(DataError::Manifest {
                path: manifest_path.to_path_buf(),
                message: "stochastic reward is enabled but r_bar is missing".into(),
            });
        }
        (false, _) => None,
    };
    let mut penalised = 0usize;
    for (episode, file) in dataset.episodes().iter().zip(dataset.files()) {
        let Some(clean) = &episode.reward_clean else {
            continue;
        };
        for (t, (&r, &c)) in episode.reward.iter().zip(clean).enumerate() {
            if r == c {
                continue;
            }
            let allowed = t > 0 && r_bar.is_some_and(|rb| c > rb) && r == c - info.lambda;
            if !allowed {
                let why = match r_bar {
                    _ if t == 0 => "the row-0 placeholder must not be penalised".to_string(),
                    None => "stochastic reward is disabled, so reward must equal reward_clean"
                        .to_string(),
                    Some(rb) if c <= rb => format!("reward_clean {c} <= r_bar {rb} was penalised"),
                    Some(_) => format!("the penalty is not lambda = {}", info.lambda),
                };
                return Err(DataError::invalid(
                    file,
                    "reward",
                    format!("reward[{t}] = {r}, reward_clean[{t}] = {c}: {why}"),
                ));
            }
            penalised += 1;
        }
    }
    if let Some(rb) = r_bar {
        if let Some(recorded) = info.penalised
            && recorded != penalised
        {
            return Err(DataError::Manifest {
                path: manifest_path.to_path_buf(),
                message: format!(
                    "records {recorded} penalised transitions, the rewards show {penalised}"
                ),
            });
        }
        let achieved = fraction_above(&dataset.clean_rewards(), rb);
        if let Some(recorded) = info.fraction_above
            && (recorded - achieved).abs() > 1e-9
        {
            return Err(DataError::Manifest {
                path: manifest_path.to_path_buf(),
                message: format!(
                    "records fraction_above = {recorded}, the clean rewards give {achieved}"
                ),
            });
        }
    }
    Ok(())
}
