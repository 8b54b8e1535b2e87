//! The `[lompo]` configuration section.

use crate::shared::{check_hidden, check_range};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// LOMPO's agent in latent space (Rafailov et al. 2021). Defaults are what rmrafailov/LOMPO codes
/// (`define_config`, ANCHORS.md sections 1.1, 1.2 and 1.4), not what its paper says where the two differ.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LompoConfig {
    /// Hidden widths of each of the two Q networks on `[z, a]`, ELU between layers (LOMPO
    /// `DenseNetwork(1, 3, 256, elu)`: three layers of 256; ANCHORS.md 1.2).
    pub critic_hidden: Vec<usize>,
    /// Hidden widths of the deterministic actor, ELU between layers, tanh on the output (LOMPO
    /// `ActorNetwork(|A|, 4, 256, elu)`: four layers of 256; ANCHORS.md 1.2).
    pub actor_hidden: Vec<usize>,
    /// Critic learning rate, Adam (LOMPO `q_lr`: 3e-4).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub critic_lr: f64,
    /// Actor learning rate, Adam (LOMPO `actor_lr`: 3e-4).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub actor_lr: f64,
    /// Global gradient-norm clip of both optimizers (LOMPO's `tools.Adam(clip=100)`).
    #[schemars(range(min = 0.0, max = 1000000.0))]
    pub max_grad_norm: f32,
    /// Rows per update drawn from `B_latent`, the encoded dataset (LOMPO `agent_batch_size`: 256 per
    /// source; ANCHORS.md 1.1).
    #[schemars(range(min = 1, max = 65536))]
    #[serde(alias = "real_batch_size")]
    pub batch_real: usize,
    /// Rows per update drawn from `B_synthetic`, the model rollouts (LOMPO: 256, as many as real).
    #[schemars(range(min = 1, max = 65536))]
    #[serde(alias = "synthetic_batch_size")]
    pub batch_synthetic: usize,
    /// Discount factor (LOMPO `discount`: 0.99).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub gamma: f64,
    /// Polyak rate of the target critics after every update (LOMPO `tau`: 5e-3, every step).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub tau: f64,
    /// Standard deviation of the additive Gaussian exploration noise of the rollout policy,
    /// `a = clip(mu(z) + N(0, s^2), -1, 1)` (LOMPO `expl = additive_gaussian`, `expl_amount`: 0.2).
    #[schemars(range(min = 0.0, max = 10.0))]
    pub exploration_noise: f32,
    /// Weight `lambda` of the model-uncertainty penalty on synthetic rewards, `r - lambda * std_k log
    /// p_k(s')`, applied by the Algorithm 1 driver when it stores rollouts (LOMPO `lmbd`: 5;
    /// ANCHORS.md 1.5). The agent's update itself trains on the rewards it is given.
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub penalty_lambda: f32,
}

impl Default for LompoConfig {
    fn default() -> Self {
        Self {
            critic_hidden: vec![256, 256, 256],
            actor_hidden: vec![256, 256, 256, 256],
            critic_lr: 3e-4,
            actor_lr: 3e-4,
            max_grad_norm: 100.0,
            batch_real: 256,
            batch_synthetic: 256,
            gamma: 0.99,
            tau: 5e-3,
            exploration_noise: 0.2,
            penalty_lambda: 5.0,
        }
    }
}

impl LompoConfig {
    /// Checks what the schema cannot: non-empty networks, rates and batch sizes in range.
    pub fn validate(&self) -> Result<(), String> {
        check_hidden("lompo.critic_hidden", &self.critic_hidden)?;
        check_hidden("lompo.actor_hidden", &self.actor_hidden)?;
        check_range("lompo.critic_lr", self.critic_lr, 0.0, 1.0, true)?;
        check_range("lompo.actor_lr", self.actor_lr, 0.0, 1.0, true)?;
        check_range(
            "lompo.max_grad_norm",
            self.max_grad_norm.into(),
            0.0,
            1e6,
            true,
        )?;
        check_range("lompo.gamma", self.gamma, 0.0, 1.0, false)?;
        check_range("lompo.tau", self.tau, 0.0, 1.0, true)?;
        check_range(
            "lompo.exploration_noise",
            self.exploration_noise.into(),
            0.0,
            10.0,
            false,
        )?;
        check_range(
            "lompo.penalty_lambda",
            self.penalty_lambda.into(),
            0.0,
            1000.0,
            false,
        )?;
        if self.batch_real == 0 || self.batch_synthetic == 0 {
            return Err(format!(
                "lompo.batch_real = {} and lompo.batch_synthetic = {} must both be >= 1",
                self.batch_real, self.batch_synthetic
            ));
        }
        Ok(())
    }
}
