//! [`LodacOLearner`]: LODAC-O's learning state (networks, targets, optimizers, its random stream)
//! behind [`LatentAgent`].

use lodac_core::SeedTree;
use lodac_nn::{
    AdamConfig, CheckpointError, CheckpointReader, CheckpointWriter, Device, HostTensor, Tensor,
    TensorData, seeded,
};
use rand::rngs::ChaCha8Rng;

use super::config::LodacOConfig;
use super::nets::LodacONets;
use super::update::{LodacOOptimizers, prior_latent, update_actor, update_critic, update_vae};
use crate::agent::{AgentState, LatentAgent, Metric};
use crate::shared::Batch;
use lodac_data::HostBatch;

/// Checkpoint names (modules are stored under `agent.<field>`).
const PREFIX: &str = "agent";

/// LODAC-O's agent (see [`crate::lodac_o`]). Every random draw (VAE noise, prior latents,
/// fractions, exploration latents of [`act`](LatentAgent::act)) comes from one ChaCha8 stream
/// seeded by `seeds.child("update")`; networks are drawn from `seeds.child("init")`.
pub struct LodacOLearner {
    config: LodacOConfig,
    feat_dim: usize,
    action_dim: usize,
    device: Device,
    /// The networks.
    pub nets: LodacONets,
    opt: LodacOOptimizers,
    rng: ChaCha8Rng,
    updates: u64,
}

impl LodacOLearner {
    /// Fresh networks drawn from `seeds.child("init")`, the stream `seeds.child("update")`.
    ///
    /// # Errors
    /// If `config` does not [`validate`](LodacOConfig::validate), or a dimension is 0.
    pub fn new(
        config: &LodacOConfig,
        feat_dim: usize,
        action_dim: usize,
        seeds: &SeedTree,
        device: &Device,
    ) -> Result<Self, String> {
        config.validate()?;
        if feat_dim == 0 || action_dim == 0 {
            return Err(format!(
                "lodac-o: feature dim {feat_dim} and action dim {action_dim} must be >= 1"
            ));
        }
        let nets = seeded(device, seeds.child("init").seed_u64(), || {
            LodacONets::new(config, feat_dim, action_dim, device)
        });
        let opt = LodacOOptimizers {
            vae: AdamConfig::new(config.vae_lr).init(),
            actor: AdamConfig::new(config.actor_lr).init(),
            critic: AdamConfig::new(config.critic_lr).init(),
        };
        Ok(Self {
            config: config.clone(),
            feat_dim,
            action_dim,
            device: device.clone(),
            nets,
            opt,
            rng: seeds.child("update").rng(),
            updates: 0,
        })
    }

    /// The settings.
    pub fn config(&self) -> &LodacOConfig {
        &self.config
    }

    /// The update stream's position (ChaCha8 word position).
    pub fn rng_word_pos(&self) -> u128 {
        self.rng.get_word_pos()
    }

    fn feat_tensor(&self, feat: &[f32], n: usize) -> Tensor<2> {
        assert_eq!(
            feat.len(),
            n * self.feat_dim,
            "lodac-o: {} feature floats for {n} rows of {}",
            feat.len(),
            self.feat_dim
        );
        Tensor::from_data(
            TensorData::new(feat.to_vec(), [n, self.feat_dim]),
            &self.device,
        )
    }

    /// The VAE's decoded action at latent 0 (its most likely behaviour action), without the
    /// perturbation.
    ///
    /// # Shapes
    /// - `feat`: `[N, F]` row-major; returns `[N, A]`
    pub fn vae_action(&self, feat: &[f32], n: usize) -> Vec<f32> {
        let z = self.feat_tensor(feat, n);
        let latent = Tensor::<2>::zeros([n, self.nets.vae.latent], &self.device);
        HostTensor::from_tensor(self.nets.vae.decode(z, latent)).data
    }

    /// The actor's action on given VAE actions (for tests and diagnostics).
    ///
    /// # Shapes
    /// - `feat`: `[N, F]`; `vae_actions`: `[N, A]`; returns `[N, A]` row-major
    pub fn perturb(&self, feat: &[f32], vae_actions: &[f32], n: usize) -> Vec<f32> {
        let z = self.feat_tensor(feat, n);
        let a = Tensor::<2>::from_data(
            TensorData::new(vae_actions.to_vec(), [n, self.action_dim]),
            &self.device,
        );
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
        let m = actions.len() / (n * self.action_dim).max(1);
        assert_eq!(
            actions.len(),
            n * m * self.action_dim,
            "lodac-o: {} action floats is not [{n}, M, {}]",
            actions.len(),
            self.action_dim
        );
        let z = self.feat_tensor(feat, n);
        let a = Tensor::<3>::from_data(
            TensorData::new(actions.to_vec(), [n, m, self.action_dim]),
            &self.device,
        );
        let t = Tensor::<2>::from_data(
            TensorData::new(taus.to_vec(), [1, taus.len()]),
            &self.device,
        );
        HostTensor::from_tensor(self.nets.critic.forward(z, a, t)).data
    }

    /// Perturbed VAE actions for a given latent.
    ///
    /// # Shapes
    /// - `latent`: `[N, L]`; returns `[N, A]`
    fn policy(&self, feat: &[f32], n: usize, latent: Tensor<2>) -> Vec<f32> {
        let z = self.feat_tensor(feat, n);
        let vae_a = self.nets.vae.decode(z.clone(), latent);
        HostTensor::from_tensor(self.nets.actor.forward(z, vae_a)).data
    }
}

impl LatentAgent for LodacOLearner {
    fn algo(&self) -> &'static str {
        "lodac-o"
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
    fn update(&mut self, real: &HostBatch, synthetic: &HostBatch) -> Vec<Metric> {
        let host = real.concat(synthetic);
        let batch = Batch::from_host(&host, self.feat_dim, self.action_dim, &self.device);
        let behaviour = Batch::from_host(real, self.feat_dim, self.action_dim, &self.device);
        let cfg = &self.config;
        let v = update_vae(
            &mut self.nets,
            &mut self.opt,
            &behaviour,
            &mut self.rng,
            cfg,
        );
        let c = update_critic(&mut self.nets, &mut self.opt, &batch, &mut self.rng, cfg);
        self.updates += 1;
        let mut metrics = vec![
            ("vae_loss", v.loss),
            ("vae_recon", v.recon),
            ("vae_kl", v.kl),
            ("critic_loss", c.critic_loss),
            ("q_mean", c.q_mean),
            ("q_spread", c.q_spread),
            ("target_mean", c.target_mean),
            ("critic_grad_norm", c.grad_norm),
        ];
        if self.updates.is_multiple_of(cfg.policy_delay) {
            let a = update_actor(&mut self.nets, &mut self.opt, &batch, &mut self.rng, cfg);
            self.nets.update_targets(cfg.tau);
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
    fn act(&mut self, feat: &[f32], n: usize) -> Vec<f32> {
        let latent = prior_latent(
            &mut self.rng,
            n,
            self.nets.vae.latent,
            self.config.vae_latent_clip,
            &self.device,
        );
        self.policy(feat, n, latent)
    }

    /// The perturbed VAE action at VAE latent 0.
    fn mean_action(&self, feat: &[f32], n: usize) -> Vec<f32> {
        let latent = Tensor::<2>::zeros([n, self.nets.vae.latent], &self.device);
        self.policy(feat, n, latent)
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    /// Modules `agent.{vae, actor, target_actor, critic, target_critic}.*`, blobs
    /// `agent.optim.{vae, actor, critic}` and the JSON blob `agent.state`
    /// ([`AgentState`]: algorithm, update count, the `update` stream).
    fn add_to_checkpoint(&self, w: &mut CheckpointWriter) {
        let nets = &self.nets;
        w.add_module(&format!("{PREFIX}.vae"), &nets.vae)
            .add_module(&format!("{PREFIX}.actor"), &nets.actor)
            .add_module(&format!("{PREFIX}.target_actor"), &nets.target_actor)
            .add_module(&format!("{PREFIX}.critic"), &nets.critic)
            .add_module(&format!("{PREFIX}.target_critic"), &nets.target_critic)
            .add_optimizer(&format!("{PREFIX}.optim.vae"), &self.opt.vae)
            .add_optimizer(&format!("{PREFIX}.optim.actor"), &self.opt.actor)
            .add_optimizer(&format!("{PREFIX}.optim.critic"), &self.opt.critic);
        AgentState::new(self.algo(), self.updates, &[("update", &self.rng)]).write(w);
    }

    fn load_from_checkpoint(&mut self, r: &CheckpointReader) -> Result<(), CheckpointError> {
        let state = AgentState::read(r, self.algo())?;
        let rng = state.stream(r, "update")?;
        let nets = &mut self.nets;
        nets.vae = r.load_module_with_ids(&format!("{PREFIX}.vae"), nets.vae.clone())?;
        nets.actor = r.load_module_with_ids(&format!("{PREFIX}.actor"), nets.actor.clone())?;
        nets.target_actor =
            r.load_module_with_ids(&format!("{PREFIX}.target_actor"), nets.target_actor.clone())?;
        nets.critic = r.load_module_with_ids(&format!("{PREFIX}.critic"), nets.critic.clone())?;
        nets.target_critic = r.load_module_with_ids(
            &format!("{PREFIX}.target_critic"),
            nets.target_critic.clone(),
        )?;
        let opt = &mut self.opt;
        opt.vae = r.load_optimizer(&format!("{PREFIX}.optim.vae"), opt.vae.clone())?;
        opt.actor = r.load_optimizer(&format!("{PREFIX}.optim.actor"), opt.actor.clone())?;
        opt.critic = r.load_optimizer(&format!("{PREFIX}.optim.critic"), opt.critic.clone())?;
        self.updates = state.updates;
        self.rng = rng;
        Ok(())
    }
}
