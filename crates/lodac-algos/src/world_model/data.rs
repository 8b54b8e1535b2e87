//! A [`WmBatch`] straight from a built-in environment with a uniform random policy, for tests, benches
//! and smoke runs without a dataset on disk (real training samples `lodac_data::Dataset` sequences).

use rand::RngExt;

use lodac_core::SeedTree;
use lodac_envs::{EnvConfig, EnvError};

use super::loss::WmBatch;

/// `batch` episodes of `seq_len` rows from `task`, each from its own reset, actions uniform in
/// `[-1, 1]`, in the data's row alignment: row 0 is the reset (`is_first`, zero action and reward), row
/// `t` the observation after `action[t]`. An episode that ends early is continued from a new reset
/// (marked `is_first`). Seeds come from `seeds` (`reset/{b}/{i}` and `actions`).
pub fn env_batch(
    task: &str,
    batch: usize,
    seq_len: usize,
    seeds: &SeedTree,
) -> Result<WmBatch, EnvError> {
    let mut env = lodac_envs::make(task, &EnvConfig::default())?;
    let spec = env.observation_spec();
    let a = env.action_spec().dim;
    let mut rng = seeds.child("actions").rng();
    let mut out = WmBatch {
        batch,
        seq_len,
        height: spec.height,
        width: spec.width,
        action_dim: a,
        ..WmBatch::default()
    };
    for b in 0..batch {
        // Row b's r-th reset.
        let reset_seed = |r: u64| seeds.child("reset").index(b as u64).index(r).seed_u64();
        let mut resets = 0u64;
        let mut obs = env.reset(reset_seed(resets))?;
        let mut first = true;
        for _ in 0..seq_len {
            if first {
                out.image.extend_from_slice(&obs.image);
                out.action.extend(std::iter::repeat_n(0.0, a));
                out.reward.push(0.0);
                out.is_first.push(true);
                first = false;
                continue;
            }
            let action: Vec<f32> = (0..a).map(|_| rng.random_range(-1.0f32..=1.0)).collect();
            let step = env.step(&action)?;
            out.image.extend_from_slice(&step.obs.image);
            out.action.extend_from_slice(&action);
            out.reward.push(step.reward);
            out.is_first.push(false);
            if step.done() {
                resets += 1;
                obs = env.reset(reset_seed(resets))?;
                first = true;
            } else {
                obs = step.obs;
            }
        }
    }
    Ok(out)
}
