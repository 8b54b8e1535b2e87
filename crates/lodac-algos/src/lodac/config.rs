//! The `[lodac]` configuration section: the distributional actor-critic of LODAC (paper section 5.1,
//! App. C), with CODAC's values where the paper gives none (ANCHORS.md sections 3.1 and 10).

use lodac_core::risk::RiskMeasure;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How the quantile fractions `tau_hat` (and their weights `p`) of each row are drawn.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FractionKind {
    /// CODAC's `tau_type = "iqn"` (codac.py:148-163, ANCHORS.md 3.3): a random partition of `[0, 1]`,
    /// `p_i = (u_i + 0.1) / sum_j (u_j + 0.1)` with `u ~ U(0, 1)^N`, `tau_i = sum_{j <= i} p_j`, and
    /// the midpoints `tau_hat_i = (tau_{i-1} + tau_i) / 2` (`tau_0 = 0`).
    #[default]
    RandomPartition,
    /// IQN's i.i.d. fractions `tau_hat_i ~ U(0, 1)` with equal weights `p_i = 1 / N` (the paper's
    /// `eta ~ Uniform[0, 1]`, eq. 8).
    Uniform,
}

/// Which rows of a batch the CQL term pushes **up** (its `E_{(z,a)}[Q(eta, z, a)]` part); the
/// log-sum-exp push-down runs over every row either way.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CqlPushUp {
    /// Every row of the batch, `B = B_latent ∪ B_synthetic`: eq. 8 as the paper writes it. On the
    /// synthetic rows the "data" action is the policy's own rollout action, so those rows are not
    /// pushed down on balance.
    #[default]
    Batch,
    /// Only the `B_latent` rows (the first `batch_real`): COMBO's regulariser (push down on model
    /// states, up on dataset state-actions; ANCHORS.md section 5), which also makes the critic
    /// conservative on states the world model invents. The push-up is the mean over those rows and the
    /// push-down the mean over all rows, so the penalty ranks `B_latent` pairs above everything the
    /// policy and the model propose without moving the level of `Z` ([`super::cql_gap`]).
    Real,
}

/// What the quantile target adds to the next state's return quantiles (the critic's backup).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Backup {
    /// CODAC's soft target `min_k Z'_k(z', a') - beta log pi(a'|z')` (ANCHORS.md 3.4): the critic
    /// learns the distribution of the return **plus the policy's future entropy bonus**, and the
    /// per-sample `log pi` noise widens that distribution.
    #[default]
    Soft,
    /// The paper's `delta = r + gamma Q(eta', z', a') - Q(eta, z, a)` (section 2, eq. 8): no entropy
    /// term, so the quantiles are those of the return alone and the CVaR the actor maximises is the
    /// reward's risk. CQL's and COMBO's default (`backup_entropy = False`, `soft_q_backup = False`,
    /// ANCHORS.md 5). The actor keeps its `beta log pi` regulariser either way.
    Plain,
}

/// LODAC's actor-critic in latent space. The critic predicts quantiles of the **return** (see the
/// module docs of [`crate::lodac`]). Naming of the two CQL constants: the paper's App. C writes the
/// Lagrange objective as `alpha' * (omega * gap - zeta)`, so its `omega` is the **scale** and its
/// `zeta` the **threshold**; CODAC's code (and ANCHORS.md section 3.4) calls the scale `min_z_weight`
/// (written zeta there) and the threshold `lagrange_thresh` (written omega). Here they are
/// [`cql_weight`](Self::cql_weight) and [`cql_threshold`](Self::cql_threshold), whatever the letter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LodacConfig {
    /// Hidden width `H` of the quantile critics (CODAC `hidden_size`: 256).
    #[schemars(range(min = 1, max = 65536))]
    pub critic_hidden: usize,
    /// Linear layers of each critic after the state-action / fraction merge, output layer included
    /// (CODAC's `QuantileMlp` with `[256, 256]`: 2).
    #[schemars(range(min = 1, max = 64))]
    pub critic_layers: usize,
    /// Size `E` of the cosine fraction embedding `cos(pi i tau), i = 1..E` (CODAC: 64).
    #[schemars(range(min = 1, max = 4096))]
    pub embedding: usize,
    /// Hidden layer widths of the tanh-Gaussian actor (CODAC `GaussianPolicy`: 2 x 256 ReLU).
    pub actor_hidden: Vec<usize>,
    /// Lower clamp of the actor's log standard deviation (CODAC: -20; CleanRL / CORL: -5).
    #[schemars(range(min = -100.0, max = 0.0))]
    pub log_std_min: f32,
    /// Upper clamp of the actor's log standard deviation (CODAC: 2).
    #[schemars(range(min = -10.0, max = 10.0))]
    pub log_std_max: f32,
    /// Quantile fractions `N` per row of the online critic (CODAC `num_quantiles`: 32).
    #[schemars(range(min = 1, max = 4096))]
    pub num_quantiles: usize,
    /// Quantile fractions `N'` per row of the target (CODAC draws 32 for the target too).
    #[schemars(range(min = 1, max = 4096))]
    pub num_target_quantiles: usize,
    /// How fractions are drawn (CODAC: random partition).
    pub fractions: FractionKind,
    /// Threshold `kappa` of the quantile Huber loss, eq. 4 (CODAC: 1, `F.smooth_l1_loss`).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub kappa: f64,
    /// Discount factor (CODAC, LOMPO: 0.99).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub gamma: f64,
    /// Polyak rate of the target critics after every update (CODAC `soft_target_tau`, LOMPO: 5e-3).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub tau: f64,
    /// Critic learning rate, Adam (CODAC: 3e-4).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub critic_lr: f64,
    /// Actor learning rate, Adam (LOMPO: 3e-4; CODAC's CLI default is 3e-5).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub actor_lr: f64,
    /// Temperature learning rate, Adam (CODAC uses the actor lr; 3e-4 as SAC).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub alpha_lr: f64,
    /// Learn the temperature `beta` towards the target entropy (CODAC `--entropy true`); if false, it
    /// stays at `initial_alpha`.
    pub autotune_alpha: bool,
    /// Initial temperature (CODAC: log alpha starts at 0, so 1).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub initial_alpha: f64,
    /// Target entropy of the automatic temperature. Omitted: `-|A|` (SAC v2). CODAC hard-codes -3
    /// whatever the action dimension (ANCHORS.md section 7.3), which lodac does not copy.
    #[schemars(range(min = -1000.0, max = 1000.0))]
    pub target_entropy: Option<f64>,
    /// The critic's backup: `soft` (CODAC's, with `-beta log pi(a'|z')`; the default) or `plain` (the
    /// paper's `delta`, no entropy term).
    ///
    /// Left out of the stored `config.toml` at its default, so that runs made before the key keep
    /// their stage addresses.
    #[serde(skip_serializing_if = "lodac_core::config::is_default")]
    pub backup: Backup,
    /// The risk measure the actor maximises on the return quantiles (paper: `CVaR_0.7`).
    pub risk: RiskMeasure,
    /// Upper clamp of the distortion weights `w(tau)` (CODAC clamps at 5; none by default, which is
    /// unbiased; for `CVaR_0.7` the weight is 1/0.3 and a clamp of 5 would not bind anyway).
    #[schemars(range(min = 0.0, max = 1000000.0))]
    pub risk_weight_clamp: Option<f64>,
    /// CQL actions per state drawn uniformly from `[-1, 1]^|A|` (CODAC `num_random`, paper `M`: 10).
    #[schemars(range(min = 0, max = 1024))]
    pub cql_uniform_actions: usize,
    /// CQL actions per state drawn from `pi(.|z)` (CODAC and paper: 10).
    #[schemars(range(min = 0, max = 1024))]
    pub cql_policy_actions: usize,
    /// CQL actions per state drawn from `pi(.|z')` and evaluated at `z`: CODAC's code has this third
    /// group of 10 (codac.py:239-267), the paper's App. C estimator does not (use 0 for it).
    #[schemars(range(min = 0, max = 1024))]
    pub cql_next_policy_actions: usize,
    /// Scale of the CQL gap (the paper's App. C `omega`, CODAC's `min_z_weight`: 10). 0 turns the
    /// penalty off (and skips its evaluation).
    #[schemars(range(min = 0.0, max = 1000000.0))]
    pub cql_weight: f64,
    /// Threshold of the scaled gap in the Lagrange form (the paper's App. C `zeta`, CODAC's
    /// `lagrange_thresh`: 10).
    #[schemars(range(min = -1000000.0, max = 1000000.0))]
    pub cql_threshold: f64,
    /// Which rows the CQL term pushes up: `batch` (eq. 8 as written; the default) or `real`
    /// (`B_latent` only, as COMBO).
    ///
    /// Left out of the stored `config.toml` at its default: the key came after the first runs, and
    /// leaving it out keeps their stage addresses and `--resume` valid.
    #[serde(skip_serializing_if = "lodac_core::config::is_default")]
    pub cql_push_up: CqlPushUp,
    /// Learn the Lagrange multiplier `alpha' >= 0` (CODAC with `lagrange_thresh >= 0`); if false,
    /// `alpha'` stays at `cql_alpha`.
    pub cql_lagrange: bool,
    /// Initial (Lagrange) or fixed value of `alpha'` (CODAC: log alpha' starts at 0, so 1).
    #[schemars(range(min = 0.0, max = 1000000.0))]
    pub cql_alpha: f64,
    /// Learning rate of `log alpha'`, Adam (CODAC `lr`: 3e-4).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub cql_alpha_lr: f64,
    /// Upper clip of `alpha'` (CODAC: 1e6).
    #[schemars(range(min = 0.0, max = 1.0e12))]
    pub cql_alpha_max: f64,
    /// Rows per update from `B_latent` (paper section 5.1: equal halves of CODAC's 256).
    #[schemars(range(min = 1, max = 65536))]
    pub batch_real: usize,
    /// Rows per update from `B_synthetic`.
    #[schemars(range(min = 1, max = 65536))]
    pub batch_synthetic: usize,
    /// TD3+BC's imitation term (Fujimoto and Gu 2021), **not in the paper**, off when omitted (the
    /// default). With a value `alpha_bc` the actor's loss becomes
    /// `alpha_bc * L / mean_b |rho_b| + mean((a~ - a)^2)`: `L` is the paper's actor loss
    /// (`lodac::actor_objective`), scaled by TD3+BC's `lambda = alpha / mean|Q|` so that the
    /// trade-off does not depend on the return's size, and the squared difference between the
    /// reparameterised action and the data's is averaged over the `B_latent` rows (the first
    /// `batch_real`) and the action's entries (`lodac::imitation_objective`). TD3+BC's value: 2.5;
    /// a smaller value imitates more (it must be > 0).
    /// Why it exists: on narrow expert data every latent-space agent of this project lies still
    /// (docs/walker.md), as V-D4RL's Offline DreamerV2 does (4.8 on walker_walk expert, where
    /// behaviour cloning from pixels scores 91.5; ANCHORS.md section 1).
    ///
    /// Left out of the stored `config.toml` when omitted, so that runs made before the key keep their
    /// stage addresses.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0, max = 1000000.0))]
    pub bc_alpha: Option<f64>,
    /// LOMPO's model-uncertainty penalty on the synthetic rewards, `r - lambda * std_k log p_k(z')`
    /// over the world model's ensemble heads, applied when rollouts are stored in `B_synthetic`
    /// (LOMPO `lmbd`: 5; ANCHORS.md 1.5). **Not in the paper as written**, whose section 5.1 stores
    /// the reward estimator's rewards; 0 (the default) leaves them so. Why it exists: along LODAC's
    /// own walker episodes the model's reward is far from the true one while LOMPO's, trained on
    /// penalised rewards in the same model, follows it (`lodac probe agent-reward`, docs/walker.md),
    /// and the paper builds its latent model and data generation on LOMPO's (Rafailov et al. 2021).
    /// Measured on walker's medium data (session 26): 5 moved LODAC by +3.4 / -3.4 (mean / CVaR_0.7),
    /// inside the agent seed's spread, so the `cpu` preset leaves it at 0.
    ///
    /// Left out of the stored `config.toml` at its default, so that runs made before the key keep
    /// their stage addresses.
    #[serde(skip_serializing_if = "lodac_core::config::is_default")]
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub penalty_lambda: f32,
}

impl Default for LodacConfig {
    fn default() -> Self {
        Self {
            critic_hidden: 256,
            critic_layers: 2,
            embedding: 64,
            actor_hidden: vec![256, 256],
            log_std_min: -20.0,
            log_std_max: 2.0,
            num_quantiles: 32,
            num_target_quantiles: 32,
            fractions: FractionKind::RandomPartition,
            kappa: 1.0,
            gamma: 0.99,
            tau: 5e-3,
            critic_lr: 3e-4,
            actor_lr: 3e-4,
            alpha_lr: 3e-4,
            autotune_alpha: true,
            initial_alpha: 1.0,
            target_entropy: None,
            backup: Backup::Soft,
            risk: RiskMeasure::Cvar { alpha: 0.7 },
            risk_weight_clamp: None,
            cql_uniform_actions: 10,
            cql_policy_actions: 10,
            cql_next_policy_actions: 10,
            cql_weight: 10.0,
            cql_threshold: 10.0,
            cql_push_up: CqlPushUp::Batch,
            cql_lagrange: true,
            cql_alpha: 1.0,
            cql_alpha_lr: 3e-4,
            cql_alpha_max: 1e6,
            batch_real: 128,
            batch_synthetic: 128,
            bc_alpha: None,
            penalty_lambda: 0.0,
        }
    }
}

impl LodacConfig {
    /// The target entropy for an action space of `action_dim` entries.
    pub fn target_entropy_for(&self, action_dim: usize) -> f64 {
        self.target_entropy.unwrap_or(-(action_dim as f64))
    }

    /// CQL actions per state, all groups.
    pub fn cql_actions(&self) -> usize {
        self.cql_uniform_actions + self.cql_policy_actions + self.cql_next_policy_actions
    }

    /// Whether the CQL penalty is evaluated at all.
    pub fn cql_enabled(&self) -> bool {
        self.cql_weight > 0.0 && self.cql_actions() > 0
    }

    /// Checks what the schema cannot: sizes >= 1, finite positive rates, a valid risk measure.
    pub fn validate(&self) -> Result<(), String> {
        crate::shared::check_positive(&[
            ("lodac.critic_hidden", self.critic_hidden),
            ("lodac.critic_layers", self.critic_layers),
            ("lodac.embedding", self.embedding),
            ("lodac.num_quantiles", self.num_quantiles),
            ("lodac.num_target_quantiles", self.num_target_quantiles),
        ])?;
        crate::shared::check_hidden("lodac.actor_hidden", &self.actor_hidden)?;
        if self.log_std_min >= self.log_std_max {
            return Err(format!(
                "lodac.log_std_min = {} must be below lodac.log_std_max = {}",
                self.log_std_min, self.log_std_max
            ));
        }
        if !(self.kappa.is_finite() && self.kappa > 0.0) {
            return Err(format!("lodac.kappa = {} must be > 0", self.kappa));
        }
        if !(self.initial_alpha.is_finite() && self.initial_alpha > 0.0) {
            return Err(format!(
                "lodac.initial_alpha = {} must be > 0",
                self.initial_alpha
            ));
        }
        if self.cql_lagrange && !(self.cql_alpha.is_finite() && self.cql_alpha > 0.0) {
            return Err(format!(
                "lodac.cql_alpha = {} must be > 0 with cql_lagrange (it is learned as log alpha')",
                self.cql_alpha
            ));
        }
        if !(self.cql_alpha.is_finite() && self.cql_alpha >= 0.0) {
            return Err(format!("lodac.cql_alpha = {} must be >= 0", self.cql_alpha));
        }
        if self.cql_alpha > self.cql_alpha_max {
            return Err(format!(
                "lodac.cql_alpha = {} is above lodac.cql_alpha_max = {}",
                self.cql_alpha, self.cql_alpha_max
            ));
        }
        self.risk
            .validate()
            .map_err(|e| format!("lodac.risk: {e}"))?;
        if let Some(c) = self.risk_weight_clamp
            && !(c.is_finite() && c > 0.0)
        {
            return Err(format!("lodac.risk_weight_clamp = {c} must be > 0"));
        }
        if let Some(a) = self.bc_alpha
            && !(a.is_finite() && a > 0.0)
        {
            return Err(format!(
                "lodac.bc_alpha = {a} must be > 0 (omit the key for no imitation term)"
            ));
        }
        crate::shared::check_range(
            "lodac.penalty_lambda",
            self.penalty_lambda.into(),
            0.0,
            1000.0,
            false,
        )?;
        Ok(())
    }
}
