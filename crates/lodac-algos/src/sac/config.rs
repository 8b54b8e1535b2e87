//! The `[sac]` configuration section.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Soft Actor-Critic for the behaviour policies (`lodac behaviour train`). Defaults are the SAC paper's
/// (Haarnoja et al. 2018, Table 1) and CleanRL's `sac_continuous_action.py`, as in DESIGN.md section 5.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Hidden layer widths of the actor and of each Q network (SAC paper Table 1 and CleanRL: two layers
    /// of 256, ReLU).
    pub hidden: Vec<usize>,
    /// Actor learning rate (SAC paper Table 1: 3e-4, Adam).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub actor_lr: f64,
    /// Critic learning rate (SAC paper Table 1: 3e-4; CleanRL uses 1e-3).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub critic_lr: f64,
    /// Temperature learning rate (SAC paper Table 1 and CleanRL's autotune: 3e-4).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub alpha_lr: f64,
    /// Transitions per gradient update (SAC paper Table 1 and CleanRL: 256).
    #[schemars(range(min = 1, max = 65536))]
    pub batch_size: usize,
    /// Discount factor (SAC paper Table 1 and CleanRL: 0.99).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub gamma: f64,
    /// Polyak rate of the target critics, `target <- tau * online + (1 - tau) * target`, after every
    /// update (SAC paper Table 1 and CleanRL: 0.005).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub tau: f64,
    /// Agent steps of uniform random actions before learning starts; updates begin after this step
    /// (CleanRL `learning_starts`: 5000).
    #[schemars(range(min = 0, max = 100000000))]
    pub learning_starts: u64,
    /// Gradient updates per agent step after the warm-up (SAC paper Table 1 and CleanRL: 1).
    #[schemars(range(min = 1, max = 1000))]
    pub updates_per_step: u32,
    /// Replay buffer capacity in transitions; the oldest are overwritten beyond it. Memory grows with
    /// the transitions stored, so a run shorter than this never allocates it all (SAC paper Table 1 and
    /// CleanRL: 1e6).
    #[schemars(range(min = 1, max = 100000000))]
    pub buffer_capacity: u64,
    /// Initial temperature alpha (CleanRL: `log_alpha` starts at 0, so 1).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub initial_alpha: f64,
    /// Learn the temperature to reach `target_entropy` (SAC v2, CleanRL `autotune = True`); if false,
    /// alpha stays at `initial_alpha`.
    pub autotune_alpha: bool,
    /// Target entropy of the automatic temperature. Omitted: `-|A|`, the action dimension (SAC v2 paper,
    /// section 5, and CleanRL).
    #[schemars(range(min = -1000.0, max = 1000.0))]
    pub target_entropy: Option<f64>,
    /// Lower clamp of the actor's log standard deviation (CORL SAC-N and CleanRL: -5; CODAC uses -20).
    #[schemars(range(min = -100.0, max = 0.0))]
    pub log_std_min: f32,
    /// Upper clamp of the actor's log standard deviation (CleanRL, CORL and CODAC: 2).
    #[schemars(range(min = -10.0, max = 10.0))]
    pub log_std_max: f32,
    /// Agent steps between evaluations. Each evaluation also writes a policy checkpoint (the datasets
    /// stage picks "medium" among them) and the resumable checkpoint (lodac choice; CleanRL has none,
    /// SAC_PyTorch evaluates every 5000 steps).
    #[schemars(range(min = 1, max = 100000000))]
    pub eval_every: u64,
    /// Episodes per evaluation, run with the deterministic mean action `tanh(mean)` (lodac choice; the
    /// SAC paper reports the mean action's return).
    #[schemars(range(min = 1, max = 10000))]
    pub eval_episodes: u32,
    /// Agent steps between logged losses and throughput (CleanRL: 100).
    #[schemars(range(min = 1, max = 100000000))]
    pub log_every: u64,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            alpha_lr: 3e-4,
            batch_size: 256,
            gamma: 0.99,
            tau: 0.005,
            learning_starts: 5000,
            updates_per_step: 1,
            buffer_capacity: 1_000_000,
            initial_alpha: 1.0,
            autotune_alpha: true,
            target_entropy: None,
            log_std_min: -5.0,
            log_std_max: 2.0,
            eval_every: 10_000,
            eval_episodes: 10,
            log_every: 100,
        }
    }
}

impl SacConfig {
    /// The target entropy for an action space of `action_dim` entries.
    pub fn target_entropy_for(&self, action_dim: usize) -> f64 {
        self.target_entropy.unwrap_or(-(action_dim as f64))
    }

    /// Checks what the schema cannot: a non-empty network, finite values.
    pub fn validate(&self) -> Result<(), String> {
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(format!(
                "sac.hidden = {:?}: give at least one layer, each of width >= 1",
                self.hidden
            ));
        }
        if self.log_std_min >= self.log_std_max {
            return Err(format!(
                "sac.log_std_min = {} must be below sac.log_std_max = {}",
                self.log_std_min, self.log_std_max
            ));
        }
        if self.initial_alpha <= 0.0 {
            return Err(format!(
                "sac.initial_alpha = {} must be > 0",
                self.initial_alpha
            ));
        }
        Ok(())
    }
}
