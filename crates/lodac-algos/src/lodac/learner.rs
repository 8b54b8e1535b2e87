//! [`Lodac`]: LODAC as an [`Algorithm`] (networks, optimizers, one update, acting); [`LodacLearner`]
//! is the shared [`Learner`] around it.

use lodac_nn::{AdamConfig, Device, Tensor};
use rand::rngs::ChaCha8Rng;

use super::config::LodacConfig;
use super::update::{
    LodacNets, LodacOptimizers, update_actor, update_critic, update_target, update_temperature,
};
use crate::agent::Metric;
use crate::learner::{Algorithm, Learner, UpdateInput, optimizer_set};
use crate::shared::critic_quantiles;
use crate::shared::sample_tanh_gaussian;

/// LODAC's agent: twin IQN critics with a CQL penalty, a risk-averse tanh-Gaussian actor, automatic
/// or fixed temperature (see [`crate::lodac`]). Every random draw (fractions, policy noise, CQL
/// actions, exploration actions) comes from the one update stream.
pub type LodacLearner = Learner<Lodac>;

/// LODAC's settings, checked.
#[derive(Clone, Debug)]
pub struct Lodac {
    config: LodacConfig,
    /// The temperature's entropy target for this action dimension.
    target_entropy: f64,
}

optimizer_set!(LodacOptimizers {
    actor,
    critic,
    alpha,
    cql_alpha
});

impl Algorithm for Lodac {
    const NAME: &'static str = "lodac";
    const OWN_ACT_STREAM: bool = false;
    type Config = LodacConfig;
    type Nets = LodacNets;
    type Optimizers = LodacOptimizers;

    fn new(config: &LodacConfig, action_dim: usize) -> Result<Self, String> {
        config.validate()?;
        Ok(Self {
            config: config.clone(),
            target_entropy: config.target_entropy_for(action_dim),
        })
    }

    fn config(&self) -> &LodacConfig {
        &self.config
    }

    fn nets(&self, feat_dim: usize, action_dim: usize, device: &Device) -> LodacNets {
        LodacNets::new(&self.config, feat_dim, action_dim, device)
    }

    fn optimizers(&self) -> LodacOptimizers {
        let c = &self.config;
        LodacOptimizers {
            actor: AdamConfig::new(c.actor_lr).init(),
            critic: AdamConfig::new(c.critic_lr).init(),
            alpha: AdamConfig::new(c.alpha_lr).init(),
            cql_alpha: AdamConfig::new(c.cql_alpha_lr).init(),
        }
    }

    fn batch_sizes(&self) -> (usize, usize) {
        (self.config.batch_real, self.config.batch_synthetic)
    }

    /// Critic step (with the CQL penalty and the Lagrange step), actor step, temperature step, then
    /// the Polyak update of the target critics, on `real` and `synthetic` concatenated (paper
    /// section 5.1: equal halves).
    fn update(
        &self,
        nets: &mut LodacNets,
        opt: &mut LodacOptimizers,
        step: &UpdateInput,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Metric> {
        let cfg = &self.config;
        let batch = &step.batch;
        let c = update_critic(nets, opt, batch, rng, cfg);
        let a = update_actor(nets, opt, batch, rng, cfg);
        let temperature_loss = if cfg.autotune_alpha {
            update_temperature(nets, opt, a.log_prob.clone(), self.target_entropy)
        } else {
            0.0
        };
        update_target(nets, cfg.tau);
        let mut metrics = vec![
            ("critic_loss", c.critic_loss),
            ("cql_gap", c.cql_gap),
            ("cql_penalty", c.cql_penalty),
            ("cql_alpha", c.cql_alpha),
            ("q_mean", c.q_mean),
            ("q_spread", c.q_spread),
            ("critic_grad_norm", c.grad_norm),
            ("actor_loss", a.actor_loss),
            ("entropy", a.entropy),
            ("risk_value", a.risk_value),
            ("actor_grad_norm", a.grad_norm),
            ("temperature_loss", temperature_loss),
            ("temperature", nets.temperature.alpha().into_scalar::<f32>()),
        ];
        if let Some(mse) = a.imitation_mse {
            metrics.push(("actor_imitation_mse", mse));
        }
        metrics
    }

    /// A sample of the tanh-Gaussian policy.
    fn act(&self, nets: &LodacNets, feat: Tensor<2>, rng: &mut ChaCha8Rng) -> Tensor<2> {
        sample_tanh_gaussian(&nets.actor, feat, rng)
    }

    /// `tanh(mean)`.
    fn mean_action(&self, nets: &LodacNets, feat: Tensor<2>) -> Tensor<2> {
        nets.actor.mean_action(feat)
    }
}

impl LodacLearner {
    /// The return quantiles of both critics at `M` actions per row and fractions shared by all rows
    /// (for tests and diagnostics).
    ///
    /// # Shapes
    /// - `feat`: `[B, F]`; `actions`: `[B, M, A]`; `taus`: `[N]`; returns `[2, B, M, N]` row-major
    ///
    /// # Panics
    /// If the slices do not have these shapes.
    pub fn quantiles(&self, feat: &[f32], n: usize, actions: &[f32], taus: &[f32]) -> Vec<f32> {
        let z = self.features(feat, n);
        critic_quantiles(&self.nets.critic, z, actions, self.dims().1, taus)
    }
}
