//! [`Lompo`]: LOMPO as an [`Algorithm`] (networks, optimizers, one update, acting); [`LompoLearner`]
//! is the shared [`Learner`] around it.

use lodac_nn::{Adam, AdamConfig, Device, Tensor, normal_tensor};
use rand::rngs::ChaCha8Rng;

use super::config::LompoConfig;
use super::update::{LompoNets, update};
use crate::agent::Metric;
use crate::learner::{Algorithm, Learner, UpdateInput, optimizer_set};
use crate::shared::scalar;

/// LOMPO's learning state: networks, target critics, two Adam optimizers (global-norm clip), the
/// update stream (unused by LOMPO's deterministic updates but kept so every agent's checkpoint has
/// the same layout) and the rollout-action stream (exploration noise).
pub type LompoLearner = Learner<Lompo>;

/// LOMPO's settings, checked.
#[derive(Clone, Debug)]
pub struct Lompo {
    config: LompoConfig,
    action_dim: usize,
}

/// LOMPO's two optimizers.
#[derive(Clone)]
pub struct LompoOptimizers {
    /// The actor's.
    pub actor: Adam,
    /// The twin critics'.
    pub critic: Adam,
}

optimizer_set!(LompoOptimizers { actor, critic });

impl Algorithm for Lompo {
    const NAME: &'static str = "lompo";
    const OWN_ACT_STREAM: bool = true;
    type Config = LompoConfig;
    type Nets = LompoNets;
    type Optimizers = LompoOptimizers;

    fn new(config: &LompoConfig, action_dim: usize) -> Result<Self, String> {
        config.validate()?;
        Ok(Self {
            config: config.clone(),
            action_dim,
        })
    }

    fn config(&self) -> &LompoConfig {
        &self.config
    }

    fn nets(&self, feat_dim: usize, action_dim: usize, device: &Device) -> LompoNets {
        LompoNets::new(&self.config, feat_dim, action_dim, device)
    }

    fn optimizers(&self) -> LompoOptimizers {
        let adam = |lr: f64| {
            AdamConfig::new(lr)
                .with_max_grad_norm(self.config.max_grad_norm)
                .init()
        };
        LompoOptimizers {
            actor: adam(self.config.actor_lr),
            critic: adam(self.config.critic_lr),
        }
    }

    fn batch_sizes(&self) -> (usize, usize) {
        (self.config.batch_real, self.config.batch_synthetic)
    }

    /// One LOMPO update ([`update`]) on `real` followed by `synthetic` (LOMPO's buffer puts the real
    /// rows first, buffer.py:99-124). The synthetic rewards must already be penalised.
    fn update(
        &self,
        nets: &mut LompoNets,
        opt: &mut LompoOptimizers,
        step: &UpdateInput,
        _rng: &mut ChaCha8Rng,
    ) -> Vec<Metric> {
        let m = update(
            nets,
            &mut opt.critic,
            &mut opt.actor,
            &step.batch,
            step.n_real,
            self.config.gamma as f32,
            self.config.tau,
        );
        let mut tags = m.critic.tagged(&[("q_target", scalar(&m.q_target))]);
        tags.extend([
            ("actor_loss", scalar(&m.actor_loss)),
            ("critic_grad_norm", m.critic_grad_norm.to_f32()),
            ("actor_grad_norm", m.actor_grad_norm.to_f32()),
        ]);
        tags
    }

    /// `clip(mu(z) + N(0, exploration_noise^2), -1, 1)` (LOMPO's `additive_gaussian` exploration),
    /// noise from the learner's action stream.
    fn act(&self, nets: &LompoNets, feat: Tensor<2>, rng: &mut ChaCha8Rng) -> Tensor<2> {
        let noise = normal_tensor(rng, feat.dims()[0], self.action_dim, &feat.device());
        let a = nets.actor.forward(feat).detach() + noise.mul_scalar(self.config.exploration_noise);
        a.clamp(-1.0, 1.0)
    }

    /// `mu(z)` (LOMPO evaluates with `eval_noise = 0`).
    fn mean_action(&self, nets: &LompoNets, feat: Tensor<2>) -> Tensor<2> {
        nets.actor.forward(feat)
    }
}
