//! The `[lodac_o]` configuration section: O-RAAC (Urpí et al. 2021) in latent space, with the values of
//! O-RAAC's code (`nuria95/O-RAAC`, ANCHORS.md sections 4.1-4.3) and BCQ's VAE where it has none.

use lodac_core::risk::RiskMeasure;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// LODAC-O: a BCQ-style conditional VAE of the behaviour actions, a perturbation actor around its
/// decoded actions and an IQN critic of the **return** (see [`crate::lodac_o`]); the actor maximises
/// the risk measure [`risk`](Self::risk) of the return (`CVaR_0.7`: the mean of the worst 30%).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LodacOConfig {
    /// Hidden layer widths of the VAE's encoder and (the same) of its decoder (O-RAAC / BCQ:
    /// 750-750 ReLU).
    pub vae_hidden: Vec<usize>,
    /// Size of the VAE latent. Omitted: `2 |A|` (O-RAAC / BCQ).
    #[schemars(range(min = 1, max = 4096))]
    pub vae_latent: Option<usize>,
    /// Lower clamp of the encoder's log standard deviation (O-RAAC / BCQ: -4).
    #[schemars(range(min = -100.0, max = 100.0))]
    pub vae_log_std_min: f32,
    /// Upper clamp of the encoder's log standard deviation (O-RAAC / BCQ: 15).
    #[schemars(range(min = -100.0, max = 100.0))]
    pub vae_log_std_max: f32,
    /// Clip `c` of a VAE latent drawn from the prior when decoding actions, `clip(N(0, I), -c, c)`
    /// (O-RAAC / BCQ: 0.5).
    #[schemars(range(min = 0.0, max = 100.0))]
    pub vae_latent_clip: f32,
    /// Weight of the KL term of the VAE loss, `MSE + w KL` (O-RAAC / BCQ: 0.5).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub vae_kl_weight: f64,
    /// VAE learning rate, Adam (O-RAAC: PyTorch's default 1e-3).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub vae_lr: f64,
    /// Hidden layer widths of the perturbation actor (O-RAAC `ORAAC_Actor`: 400-300 ReLU).
    pub actor_hidden: Vec<usize>,
    /// Perturbation scale `phi`: the actor moves the VAE's action by at most `phi` per coordinate
    /// (O-RAAC `lamda`: 0.25 for walker).
    #[schemars(range(min = 0.0, max = 2.0))]
    pub phi: f32,
    /// Hidden width `H` of the IQN critic ([`lodac_nn::IqnCritic`]; O-RAAC's state and action
    /// branches are 256 wide).
    #[schemars(range(min = 1, max = 65536))]
    pub critic_hidden: usize,
    /// Linear layers of the critic after the state-action / fraction merge, output included.
    #[schemars(range(min = 1, max = 64))]
    pub critic_layers: usize,
    /// Size `E` of the cosine fraction embedding (O-RAAC `TAU_EMBEDDING_DIM`: 16).
    #[schemars(range(min = 1, max = 4096))]
    pub embedding: usize,
    /// Fractions `N` of the online critic per update, shared by the batch (O-RAAC
    /// `N_QUANTILES_CRITIC`: 32).
    #[schemars(range(min = 1, max = 4096))]
    pub num_quantiles: usize,
    /// Fractions `N'` of the target per update, shared by the batch (O-RAAC: 32).
    #[schemars(range(min = 1, max = 4096))]
    pub num_target_quantiles: usize,
    /// Fractions `K` of the actor's risk estimate per update, shared by the batch (O-RAAC
    /// `N_QUANTILES_POLICY`: 8).
    #[schemars(range(min = 1, max = 4096))]
    pub num_policy_quantiles: usize,
    /// Threshold `kappa` of the quantile Huber loss (O-RAAC: 1).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub kappa: f64,
    /// Discount factor (O-RAAC `GAMMA`: 0.99).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub gamma: f64,
    /// Polyak rate of the target critic and target actor at each of their updates (O-RAAC
    /// `TARGET_UPDATE_TAU`: 5e-3).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub tau: f64,
    /// The actor and both targets are updated once every this many updates (O-RAAC
    /// `TARGET_UPDATE_FREQUENCY`: 2); the VAE and the critic every update.
    #[schemars(range(min = 1, max = 1000000))]
    pub policy_delay: u64,
    /// Critic learning rate, Adam (O-RAAC `LEARNING_RATE_CRITIC`: 1e-3).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub critic_lr: f64,
    /// Actor learning rate, Adam (O-RAAC `LEARNING_RATE_ACTOR`: 1e-4).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub actor_lr: f64,
    /// The risk measure of the return the actor maximises, estimated with fractions
    /// `tau = distort(u)`, `u ~ U(0, 1)` (this project's lower-tail convention, [`RiskMeasure`];
    /// `CVaR_0.7` samples `tau ~ U(0, 0.3)`).
    pub risk: RiskMeasure,
    /// Rows per update from `B_latent` (O-RAAC's batch of 128 in equal halves).
    #[schemars(range(min = 1, max = 65536))]
    pub batch_real: usize,
    /// Rows per update from `B_synthetic`.
    #[schemars(range(min = 1, max = 65536))]
    pub batch_synthetic: usize,
}

impl Default for LodacOConfig {
    fn default() -> Self {
        Self {
            vae_hidden: vec![750, 750],
            vae_latent: None,
            vae_log_std_min: -4.0,
            vae_log_std_max: 15.0,
            vae_latent_clip: 0.5,
            vae_kl_weight: 0.5,
            vae_lr: 1e-3,
            actor_hidden: vec![400, 300],
            phi: 0.25,
            critic_hidden: 256,
            critic_layers: 2,
            embedding: 16,
            num_quantiles: 32,
            num_target_quantiles: 32,
            num_policy_quantiles: 8,
            kappa: 1.0,
            gamma: 0.99,
            tau: 5e-3,
            policy_delay: 2,
            critic_lr: 1e-3,
            actor_lr: 1e-4,
            risk: RiskMeasure::Cvar { alpha: 0.7 },
            batch_real: 64,
            batch_synthetic: 64,
        }
    }
}

impl LodacOConfig {
    /// The VAE latent size for `action_dim` actions: [`vae_latent`](Self::vae_latent) or `2 |A|`.
    pub fn vae_latent_for(&self, action_dim: usize) -> usize {
        self.vae_latent.unwrap_or(2 * action_dim)
    }

    /// Checks what the schema cannot: sizes >= 1, ordered clamps, finite positive rates, a valid
    /// risk measure.
    pub fn validate(&self) -> Result<(), String> {
        crate::shared::check_positive(&[
            ("lodac_o.critic_hidden", self.critic_hidden),
            ("lodac_o.critic_layers", self.critic_layers),
            ("lodac_o.embedding", self.embedding),
            ("lodac_o.num_quantiles", self.num_quantiles),
            ("lodac_o.num_target_quantiles", self.num_target_quantiles),
            ("lodac_o.num_policy_quantiles", self.num_policy_quantiles),
            ("lodac_o.batch_real", self.batch_real),
            ("lodac_o.batch_synthetic", self.batch_synthetic),
        ])?;
        if self.vae_latent == Some(0) {
            return Err("lodac_o.vae_latent = 0: must be >= 1 (or omitted for 2 |A|)".into());
        }
        for (name, widths) in [
            ("lodac_o.vae_hidden", &self.vae_hidden),
            ("lodac_o.actor_hidden", &self.actor_hidden),
        ] {
            if widths.is_empty() || widths.contains(&0) {
                return Err(format!(
                    "{name} = {widths:?}: give at least one layer, each of width >= 1"
                ));
            }
        }
        if self.vae_log_std_min.partial_cmp(&self.vae_log_std_max) != Some(std::cmp::Ordering::Less)
        {
            return Err(format!(
                "lodac_o.vae_log_std_min = {} must be below lodac_o.vae_log_std_max = {}",
                self.vae_log_std_min, self.vae_log_std_max
            ));
        }
        if !(self.vae_latent_clip.is_finite() && self.vae_latent_clip >= 0.0) {
            return Err(format!(
                "lodac_o.vae_latent_clip = {} must be >= 0",
                self.vae_latent_clip
            ));
        }
        if !(self.phi.is_finite() && self.phi >= 0.0) {
            return Err(format!("lodac_o.phi = {} must be >= 0", self.phi));
        }
        if !(self.kappa.is_finite() && self.kappa > 0.0) {
            return Err(format!("lodac_o.kappa = {} must be > 0", self.kappa));
        }
        if !(self.vae_kl_weight.is_finite() && self.vae_kl_weight >= 0.0) {
            return Err(format!(
                "lodac_o.vae_kl_weight = {} must be >= 0",
                self.vae_kl_weight
            ));
        }
        for (name, v) in [("lodac_o.gamma", self.gamma), ("lodac_o.tau", self.tau)] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(format!("{name} = {v} must be in [0, 1]"));
            }
        }
        for (name, v) in [
            ("lodac_o.vae_lr", self.vae_lr),
            ("lodac_o.critic_lr", self.critic_lr),
            ("lodac_o.actor_lr", self.actor_lr),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} = {v} must be > 0"));
            }
        }
        if self.policy_delay == 0 {
            return Err("lodac_o.policy_delay = 0: must be >= 1".into());
        }
        self.risk
            .validate()
            .map_err(|e| format!("lodac_o.risk: {e}"))
    }
}
