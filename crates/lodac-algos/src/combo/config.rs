//! The `[combo]` configuration section.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::shared::{check_hidden, check_range};

/// COMBO's agent in latent space (Yu et al. 2021). There is no official COMBO code; defaults are the
/// re-implementations' (OfflineRL-Kit `run_combo.py`, d3rlpy `COMBO`; ANCHORS.md section 5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ComboConfig {
    /// Hidden widths of the tanh-Gaussian actor, ReLU (OfflineRL-Kit: three layers of 256).
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each of the two Q networks on `[z, a]`, ReLU (OfflineRL-Kit: three layers of
    /// 256).
    pub critic_hidden: Vec<usize>,
    /// Actor learning rate, Adam (OfflineRL-Kit and d3rlpy: 1e-4).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub actor_lr: f64,
    /// Critic learning rate, Adam (OfflineRL-Kit and d3rlpy: 3e-4).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub critic_lr: f64,
    /// Temperature learning rate, Adam (OfflineRL-Kit `alpha_lr` and d3rlpy `temp_learning_rate`: 1e-4).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub alpha_lr: f64,
    /// Rows per update, real and synthetic together (OfflineRL-Kit and d3rlpy: 256).
    #[schemars(range(min = 2, max = 65536))]
    pub batch_size: usize,
    /// Fraction `f` of each batch drawn from `B_latent`; the rest comes from `B_synthetic` (COMBO paper
    /// and both re-implementations: 0.5). `round(f * batch_size)` real rows.
    #[schemars(range(min = 0.0, max = 1.0))]
    pub real_ratio: f64,
    /// Discount factor (0.99).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub gamma: f64,
    /// Polyak rate of the target critics after every update (5e-3).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub tau: f64,
    /// Weight `beta` of the conservative regulariser (COMBO eq. 2). OfflineRL-Kit's default: 5.0 (it
    /// suggests 0.5 or 5.0 per task, ANCHORS.md section 5; d3rlpy's default is 1.0).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub conservative_weight: f64,
    /// Actions per state in each of the three groups of the log-sum-exp (uniform, `pi(.|z)`,
    /// `pi(.|z')` evaluated at `z`): OfflineRL-Kit and d3rlpy: 10.
    #[schemars(range(min = 1, max = 1000))]
    pub cql_action_samples: usize,
    /// Temperature `T` of the log-sum-exp, `T * log sum exp(Q / T)` (OfflineRL-Kit
    /// `temperature`: 1).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub cql_temperature: f64,
    /// Initial SAC temperature alpha (d3rlpy `initial_temperature` and OfflineRL-Kit: 1).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub initial_alpha: f64,
    /// Learn alpha towards `target_entropy` (both re-implementations: yes); if false it stays at
    /// `initial_alpha`.
    pub autotune_alpha: bool,
    /// Target entropy of the automatic temperature. Omitted: `-|A|` (OfflineRL-Kit).
    #[schemars(range(min = -1000.0, max = 1000.0))]
    pub target_entropy: Option<f64>,
    /// Lower clamp of the actor's log standard deviation (OfflineRL-Kit's `TanhDiagGaussian`: -5).
    #[schemars(range(min = -100.0, max = 0.0))]
    pub log_std_min: f32,
    /// Upper clamp of the actor's log standard deviation (2).
    #[schemars(range(min = -10.0, max = 10.0))]
    pub log_std_max: f32,
}

impl Default for ComboConfig {
    fn default() -> Self {
        Self {
            actor_hidden: vec![256, 256, 256],
            critic_hidden: vec![256, 256, 256],
            actor_lr: 1e-4,
            critic_lr: 3e-4,
            alpha_lr: 1e-4,
            batch_size: 256,
            real_ratio: 0.5,
            gamma: 0.99,
            tau: 5e-3,
            conservative_weight: 5.0,
            cql_action_samples: 10,
            cql_temperature: 1.0,
            initial_alpha: 1.0,
            autotune_alpha: true,
            target_entropy: None,
            log_std_min: -5.0,
            log_std_max: 2.0,
        }
    }
}

impl ComboConfig {
    /// `(real, synthetic)` rows per update: `round(real_ratio * batch_size)` and the rest.
    pub fn batch_sizes(&self) -> (usize, usize) {
        let real = (self.real_ratio * self.batch_size as f64).round() as usize;
        let real = real.min(self.batch_size);
        (real, self.batch_size - real)
    }

    /// The target entropy for `action_dim` actions.
    pub fn target_entropy_for(&self, action_dim: usize) -> f64 {
        self.target_entropy.unwrap_or(-(action_dim as f64))
    }

    /// Checks what the schema cannot: non-empty networks, rates in range, both batch parts non-empty
    /// (the regulariser pushes down on synthetic states and up on real pairs).
    pub fn validate(&self) -> Result<(), String> {
        check_hidden("combo.actor_hidden", &self.actor_hidden)?;
        check_hidden("combo.critic_hidden", &self.critic_hidden)?;
        check_range("combo.actor_lr", self.actor_lr, 0.0, 1.0, true)?;
        check_range("combo.critic_lr", self.critic_lr, 0.0, 1.0, true)?;
        check_range("combo.alpha_lr", self.alpha_lr, 0.0, 1.0, true)?;
        check_range("combo.gamma", self.gamma, 0.0, 1.0, false)?;
        check_range("combo.tau", self.tau, 0.0, 1.0, true)?;
        check_range("combo.real_ratio", self.real_ratio, 0.0, 1.0, false)?;
        check_range(
            "combo.conservative_weight",
            self.conservative_weight,
            0.0,
            1000.0,
            false,
        )?;
        check_range(
            "combo.cql_temperature",
            self.cql_temperature,
            0.0,
            1000.0,
            true,
        )?;
        check_range("combo.initial_alpha", self.initial_alpha, 0.0, 1000.0, true)?;
        if self.cql_action_samples == 0 {
            return Err("combo.cql_action_samples = 0 must be >= 1".to_string());
        }
        if self.log_std_min >= self.log_std_max {
            return Err(format!(
                "combo.log_std_min = {} must be below combo.log_std_max = {}",
                self.log_std_min, self.log_std_max
            ));
        }
        let (real, synthetic) = self.batch_sizes();
        if real == 0 || synthetic == 0 {
            return Err(format!(
                "combo.batch_size = {} with combo.real_ratio = {} gives {real} real and {synthetic} \
                 synthetic rows; both must be >= 1",
                self.batch_size, self.real_ratio
            ));
        }
        Ok(())
    }
}
