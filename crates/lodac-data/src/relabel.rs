//! Offline stochastic-reward relabelling (paper App. B):
//! `r = r_clean - lambda * 1{r_clean > r_bar} * Bernoulli(p0)`, with `lambda = 8`, `p0 = 0.1` and `r_bar`
//! calibrated per dataset so that about half of the transitions lie above it.
//!
//! The penalty is drawn **once per stored transition** from a recorded seed (as O-RAAC caches its
//! relabelled data), so every algorithm trains on identical rewards. One Bernoulli draw is consumed for
//! every transition, above `r_bar` or not, so the draw for a transition does not depend on the other
//! transitions' rewards. The online version of the same formula is `lodac_envs::wrappers::StochasticReward`.

use rand::Rng;

use crate::episode::Episode;
use crate::error::DataError;

/// Parameters of the stochastic reward.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StochasticReward {
    /// Penalty size (paper: 8).
    pub lambda: f32,
    /// Penalty probability (paper: 0.1).
    pub p0: f32,
    /// Threshold: only `r_clean > r_bar` can be penalised.
    pub r_bar: f32,
}

impl StochasticReward {
    /// The paper's `lambda = 8`, `p0 = 0.1` with a calibrated threshold.
    pub fn paper(r_bar: f32) -> Self {
        Self {
            lambda: 8.0,
            p0: 0.1,
            r_bar,
        }
    }
}

/// A calibrated threshold and the fraction of rewards strictly above it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    /// The threshold.
    pub r_bar: f32,
    /// Fraction of the given rewards with `r > r_bar` (0.5 unless ties prevent it).
    pub fraction_above: f64,
}

/// Choose `r_bar` so that the fraction of `rewards` strictly above it is as close to 1/2 as the data
/// allows. With distinct values this is the median. With ties (DMC rewards saturate at their maximum,
/// so many transitions share one value) the plain median can leave far fewer than half above it; here
/// the candidate thresholds are the gaps between distinct values, and the one whose fraction above is
/// closest to 1/2 wins (the lower one on a tie of distances). `r_bar` is the midpoint of its gap, so
/// that `r > r_bar` does not hinge on float rounding of a data value. Record `fraction_above` in the
/// manifest: it is the achieved fraction.
pub fn calibrate_r_bar(rewards: &[f32]) -> Result<Calibration, DataError> {
    if rewards.is_empty() {
        return Err(DataError::InvalidArgument(
            "calibrate_r_bar: no rewards".into(),
        ));
    }
    if let Some(i) = rewards.iter().position(|r| !r.is_finite()) {
        return Err(DataError::InvalidArgument(format!(
            "calibrate_r_bar: reward {i} is {}",
            rewards[i]
        )));
    }
    let mut sorted = rewards.to_vec();
    sorted.sort_by(f32::total_cmp);
    let n = sorted.len();
    // Candidate k: threshold between sorted[k - 1] and sorted[k] (distinct), leaving n - k above.
    // k = n (threshold at the maximum, nothing above) is always available.
    let mut best: Option<(usize, f32)> = None;
    let distance = |k: usize| ((n - k) as f64 / n as f64 - 0.5).abs();
    let mut consider = |k: usize, thr: f32| {
        if best.is_none_or(|(bk, _)| distance(k) < distance(bk)) {
            best = Some((k, thr));
        }
    };
    for k in 1..n {
        let (lo, hi) = (sorted[k - 1], sorted[k]);
        if lo < hi {
            let mid = lo + (hi - lo) / 2.0;
            // Adjacent floats: the midpoint rounds onto `hi`; use `lo` (still `lo < r` iff `r >= hi`).
            let thr = if mid < hi { mid } else { lo };
            consider(k, thr);
        }
    }
    consider(n, sorted[n - 1]);
    let (_, r_bar) = best.unwrap_or((n, sorted[n - 1]));
    Ok(Calibration {
        r_bar,
        fraction_above: fraction_above(rewards, r_bar),
    })
}

/// Fraction of `rewards` with `r > r_bar` (0 for an empty slice).
pub fn fraction_above(rewards: &[f32], r_bar: f32) -> f64 {
    if rewards.is_empty() {
        return 0.0;
    }
    rewards.iter().filter(|&&r| r > r_bar).count() as f64 / rewards.len() as f64
}

/// The clean reward of every transition: rows `1..` of `reward_clean` (or of `reward` when no clean
/// reward is recorded), episode after episode. Row 0 is a placeholder and is left out.
pub fn clean_rewards(episodes: &[Episode]) -> Vec<f32> {
    episodes
        .iter()
        .flat_map(|e| {
            e.reward_clean
                .as_deref()
                .unwrap_or(&e.reward)
                .iter()
                .skip(1)
                .copied()
        })
        .collect()
}

/// What [`relabel`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelabelStats {
    /// Transitions seen.
    pub transitions: usize,
    /// Transitions with clean reward `> r_bar`.
    pub above: usize,
    /// Transitions penalised.
    pub penalised: usize,
    /// `above / transitions`.
    pub fraction_above: f64,
}

/// One Bernoulli(p) draw from 53 random bits: a fixed algorithm (unlike `random_bool`, whose method rand
/// may change), so the penalties of a recorded seed stay the same across dependency updates.
fn bernoulli<R: Rng + ?Sized>(rng: &mut R, p: f32) -> bool {
    let u = (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
    u < f64::from(p)
}

/// Relabel `episodes` in place (App. B): keep the clean reward in `reward_clean` (taken from `reward`
/// when not yet recorded) and set `reward[t] = reward_clean[t] - lambda * 1{reward_clean[t] > r_bar} *
/// Bernoulli(p0)` for rows `t >= 1`; row 0's placeholder is copied unchanged. Relabelling always starts
/// from the clean reward, so applying it twice with the same seed gives the same data.
///
/// Pass `SeedTree::child("penalty").rng()` (or similar) and record the path in the manifest's
/// `stochastic_reward.penalty_seed`.
pub fn relabel<R: Rng + ?Sized>(
    episodes: &mut [Episode],
    params: &StochasticReward,
    rng: &mut R,
) -> Result<RelabelStats, DataError> {
    if !(params.lambda.is_finite() && params.r_bar.is_finite() && (0.0..=1.0).contains(&params.p0))
    {
        return Err(DataError::InvalidArgument(format!(
            "stochastic reward parameters {params:?}: lambda and r_bar must be finite, p0 in [0, 1]"
        )));
    }
    let (mut transitions, mut above, mut penalised) = (0, 0, 0);
    for episode in episodes.iter_mut() {
        let clean = episode
            .reward_clean
            .get_or_insert_with(|| episode.reward.clone());
        if clean.len() != episode.reward.len() {
            return Err(DataError::InvalidArgument(format!(
                "relabel: reward_clean has {} rows, reward {}",
                clean.len(),
                episode.reward.len()
            )));
        }
        if let (Some(r0), Some(&c0)) = (episode.reward.first_mut(), clean.first()) {
            *r0 = c0;
        }
        for (r, &c) in episode.reward.iter_mut().zip(clean.iter()).skip(1) {
            let hit = bernoulli(rng, params.p0);
            transitions += 1;
            *r = c;
            if c > params.r_bar {
                above += 1;
                if hit {
                    *r = c - params.lambda;
                    penalised += 1;
                }
            }
        }
    }
    Ok(RelabelStats {
        transitions,
        above,
        penalised,
        fraction_above: if transitions == 0 {
            0.0
        } else {
            above as f64 / transitions as f64
        },
    })
}
