//! [`LodacO`]: LODAC-O as an [`Algorithm`] (networks, optimizers, one update, acting);
//! [`LodacOLearner`] is the shared [`Learner`] around it.

use lodac_nn::{AdamConfig, Device, HostTensor, Tensor};
use rand::rngs::ChaCha8Rng;

use super::config::LodacOConfig;
use super::nets::LodacONets;
use super::update::{LodacOOptimizers, prior_latent, update_actor, update_critic, update_vae};
use crate::agent::Metric;
use crate::learner::{Algorithm, Learner, UpdateInput, optimizer_set};
use crate::shared::critic_quantiles;

/// LODAC-O's agent (see [`crate::lodac_o`]). Every random draw (VAE noise, prior latents,
/// fractions, exploration latents) comes from the one update stream.
pub type LodacOLearner = Learner<LodacO>;

/// LODAC-O's settings, checked.
#[derive(Clone, Debug)]
pub struct LodacO {
    config: LodacOConfig,
}

optimizer_set!(LodacOOptimizers { vae, actor, critic });

impl Algorithm for LodacO {
    const NAME: &'static str = "lodac-o";
    const OWN_ACT_STREAM: bool = false;
    type Config = LodacOConfig;
    type Nets = LodacONets;
    type Optimizers = LodacOOptimizers;

    fn new(config: &LodacOConfig, _action_dim: usize) -> Result<Self, String> {
        config.validate()?;
        Ok(Self {
            config: config.clone(),
        })
    }

    fn config(&self) -> &LodacOConfig {
        &self.config
    }

    fn nets(&self, feat_dim: usize, action_dim: usize, device: &Device) -> LodacONets {
        LodacONets::new(&self.config, feat_dim, action_dim, device)
    }

    fn optimizers(&self) -> LodacOOptimizers {
        let c = &self.config;
        LodacOOptimizers {
            vae: AdamConfig::new(c.vae_lr).init(),
            actor: AdamConfig::new(c.actor_lr).init(),
            critic: AdamConfig::new(c.critic_lr).init(),
        }
    }

    fn batch_sizes(&self) -> (usize, usize) {
        (self.config.batch_real, self.config.batch_synthetic)
    }

    /// VAE step on `real` only, critic step on `real` and `synthetic` concatenated; on every
    /// `policy_delay`-th update (the 2nd, 4th, ... with the default 2) also the actor step and the
    /// Polyak update of both targets. The actor's metrics are only returned on those updates.
    ///
    /// The VAE is the model of the *behaviour* policy (O-RAAC fits it to the dataset), so it sees only
    /// `B_latent`'s actions. Fitted to the synthetic rows too, it would learn the uniform actions of the
    /// initial rollouts and then the agent's own rollout actions, and the policy (its decoded action
    /// plus a perturbation of at most phi) would drift by up to phi per round, away from the data: on
    /// point_mass_risky that drove the agent into the opposite wall (return 6.6, below random's 28).
    fn update(
        &self,
        nets: &mut LodacONets,
        opt: &mut LodacOOptimizers,
        step: &UpdateInput,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Metric> {
        let cfg = &self.config;
        let v = update_vae(nets, opt, &step.real_batch(), rng, cfg);
        let c = update_critic(nets, opt, &step.batch, rng, cfg);
        let mut metrics = vec![
            ("vae_loss", v.loss),
            ("vae_recon", v.recon),
            ("vae_kl", v.kl),
            ("critic_loss", c.critic_loss),
            ("q_mean", c.q_mean),
            ("q_spread", c.q_spread),
            ("q_target", c.q_target),
            ("critic_grad_norm", c.grad_norm),
        ];
        if step.index.is_multiple_of(cfg.policy_delay) {
            let a = update_actor(nets, opt, &step.batch, rng, cfg);
            nets.update_targets(cfg.tau);
            metrics.extend([
                ("actor_loss", a.actor_loss),
                ("risk_value", a.risk_value),
                ("perturbation", a.perturbation),
                ("actor_grad_norm", a.grad_norm),
            ]);
        }
        metrics
    }

    /// The perturbed VAE action with a prior latent `clip(N(0, I), -c, c)` drawn from the stream.
    fn act(&self, nets: &LodacONets, feat: Tensor<2>, rng: &mut ChaCha8Rng) -> Tensor<2> {
        let latent = prior_latent(
            rng,
            feat.dims()[0],
            nets.vae.latent,
            self.config.vae_latent_clip,
            &feat.device(),
        );
        policy(nets, feat, latent)
    }

    /// The perturbed VAE action at VAE latent 0.
    fn mean_action(&self, nets: &LodacONets, feat: Tensor<2>) -> Tensor<2> {
        let latent = Tensor::<2>::zeros([feat.dims()[0], nets.vae.latent], &feat.device());
        policy(nets, feat, latent)
    }
}

/// Perturbed VAE actions for a given latent.
///
/// # Shapes
/// - `feat`: `[N, F]`; `latent`: `[N, L]`; returns `[N, A]`
fn policy(nets: &LodacONets, feat: Tensor<2>, latent: Tensor<2>) -> Tensor<2> {
    let vae_a = nets.vae.decode(feat.clone(), latent);
    nets.actor.forward(feat, vae_a)
}

impl LodacOLearner {
    /// The VAE's decoded action at latent 0 (its most likely behaviour action), without the
    /// perturbation.
    ///
    /// # Shapes
    /// - `feat`: `[N, F]` row-major; returns `[N, A]`
    pub fn vae_action(&self, feat: &[f32], n: usize) -> Vec<f32> {
        let z = self.features(feat, n);
        let latent = Tensor::<2>::zeros([n, self.nets.vae.latent], self.device());
        HostTensor::from_tensor(self.nets.vae.decode(z, latent)).data
    }

    /// The actor's action on given VAE actions (for tests and diagnostics).
    ///
    /// # Shapes
    /// - `feat`: `[N, F]`; `vae_actions`: `[N, A]`; returns `[N, A]` row-major
    pub fn perturb(&self, feat: &[f32], vae_actions: &[f32], n: usize) -> Vec<f32> {
        let z = self.features(feat, n);
        let a = self.rows(vae_actions, n, self.dims().1);
        HostTensor::from_tensor(self.nets.actor.forward(z, a)).data
    }

    /// The return quantiles of both critics at `M` actions per row and fractions shared by all rows.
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
