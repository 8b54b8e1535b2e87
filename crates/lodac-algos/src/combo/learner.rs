//! [`Combo`]: COMBO as an [`Algorithm`] (networks, optimizers, one update, acting); [`ComboLearner`]
//! is the shared [`Learner`] around it.

use lodac_nn::{Adam, AdamConfig, Device, Tensor};
use rand::rngs::ChaCha8Rng;

use super::config::ComboConfig;
use super::update::{ComboNets, ComboStep, update};
use crate::agent::Metric;
use crate::learner::{Algorithm, Learner, UpdateInput, optimizer_set};
use crate::shared::{sample_tanh_gaussian, scalar};

/// COMBO's learning state: networks, target critics, temperature, three Adam optimizers (PyTorch
/// defaults, no clipping, as both re-implementations), the update stream (target actions, CQL samples,
/// actor noise) and the rollout-action stream.
pub type ComboLearner = Learner<Combo>;

/// COMBO's settings, checked, and the update's settings derived from them.
#[derive(Clone, Debug)]
pub struct Combo {
    config: ComboConfig,
    step: ComboStep,
}

/// COMBO's three optimizers.
#[derive(Clone)]
pub struct ComboOptimizers {
    /// The twin critics'.
    pub critic: Adam,
    /// The actor's.
    pub actor: Adam,
    /// The temperature's.
    pub alpha: Adam,
}

optimizer_set!(ComboOptimizers {
    actor,
    critic,
    alpha
});

impl Algorithm for Combo {
    const NAME: &'static str = "combo";
    const OWN_ACT_STREAM: bool = true;
    type Config = ComboConfig;
    type Nets = ComboNets;
    type Optimizers = ComboOptimizers;

    fn new(config: &ComboConfig, action_dim: usize) -> Result<Self, String> {
        config.validate()?;
        Ok(Self {
            config: config.clone(),
            step: ComboStep::from_config(config, action_dim),
        })
    }

    fn config(&self) -> &ComboConfig {
        &self.config
    }

    fn nets(&self, feat_dim: usize, action_dim: usize, device: &Device) -> ComboNets {
        self.config.nets(feat_dim, action_dim, device)
    }

    fn optimizers(&self) -> ComboOptimizers {
        ComboOptimizers {
            critic: AdamConfig::new(self.config.critic_lr).init(),
            actor: AdamConfig::new(self.config.actor_lr).init(),
            alpha: AdamConfig::new(self.config.alpha_lr).init(),
        }
    }

    /// `round(real_ratio * batch_size)` real rows and the rest synthetic.
    fn batch_sizes(&self) -> (usize, usize) {
        self.config.batch_sizes()
    }

    /// One COMBO update ([`update`]) on `real` followed by `synthetic`.
    fn update(
        &self,
        nets: &mut ComboNets,
        opt: &mut ComboOptimizers,
        step: &UpdateInput,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Metric> {
        let m = update(
            nets,
            [&mut opt.critic, &mut opt.actor, &mut opt.alpha],
            &step.batch,
            step.n_real,
            rng,
            &self.step,
        );
        let mut tags = m.critic.tagged(&[]);
        tags.extend([
            ("cql_lse", scalar(&m.cql_lse)),
            ("cql_gap", scalar(&m.cql_gap)),
            ("cql_penalty", scalar(&m.cql_penalty)),
            ("critic_total_loss", scalar(&m.critic_loss)),
            ("actor_loss", scalar(&m.actor_loss)),
            ("temperature_loss", scalar(&m.alpha_loss)),
            ("temperature", scalar(&m.alpha)),
            ("entropy", scalar(&m.entropy)),
            ("critic_grad_norm", m.critic_grad_norm.to_f32()),
            ("actor_grad_norm", m.actor_grad_norm.to_f32()),
        ]);
        tags
    }

    /// A sample `tanh(mean + std * noise)` of the policy, noise from the learner's action stream.
    fn act(&self, nets: &ComboNets, feat: Tensor<2>, rng: &mut ChaCha8Rng) -> Tensor<2> {
        sample_tanh_gaussian(&nets.actor, feat, rng)
    }

    /// `tanh(mean)`.
    fn mean_action(&self, nets: &ComboNets, feat: Tensor<2>) -> Tensor<2> {
        nets.actor.mean_action(feat)
    }
}
