//! [`LodacLearner`]: LODAC's learning state (networks, target, optimizers, its random stream) behind
//! [`LatentAgent`].

use lodac_core::SeedTree;
use lodac_nn::{
    AdamConfig, CheckpointError, CheckpointReader, CheckpointWriter, Device, HostTensor, Tensor,
    TensorData, normal_tensor, seeded,
};
use rand::rngs::ChaCha8Rng;

use super::config::LodacConfig;
use super::update::{
    LodacNets, LodacOptimizers, update_actor, update_critic, update_target, update_temperature,
};
use crate::agent::{AgentState, LatentAgent, Metric};
use crate::shared::Batch;
use lodac_data::HostBatch;

/// Checkpoint names (modules are stored under `agent.<field>`).
const PREFIX: &str = "agent";

/// LODAC's agent: twin IQN critics with a CQL penalty, a risk-averse tanh-Gaussian actor, automatic
/// temperature (see [`crate::lodac`]). Every random draw (fractions, policy noise, CQL actions,
/// exploration actions) comes from one ChaCha8 stream seeded at construction.
pub struct LodacLearner {
    config: LodacConfig,
    feat_dim: usize,
    action_dim: usize,
    device: Device,
    /// The networks.
    pub nets: LodacNets,
    opt: LodacOptimizers,
    rng: ChaCha8Rng,
    updates: u64,
}

impl LodacLearner {
    /// Fresh networks drawn from `seeds.child("init")`, the stream `seeds.child("update")`.
    ///
    /// # Errors
    /// If `config` does not [`validate`](LodacConfig::validate), or a dimension is 0.
    pub fn new(
        config: &LodacConfig,
        feat_dim: usize,
        action_dim: usize,
        seeds: &SeedTree,
        device: &Device,
    ) -> Result<Self, String> {
        config.validate()?;
        if feat_dim == 0 || action_dim == 0 {
            return Err(format!(
                "lodac: feature dim {feat_dim} and action dim {action_dim} must be >= 1"
            ));
        }
        let nets = seeded(device, seeds.child("init").seed_u64(), || {
            LodacNets::new(config, feat_dim, action_dim, device)
        });
        let opt = LodacOptimizers {
            actor: AdamConfig::new(config.actor_lr).init(),
            critic: AdamConfig::new(config.critic_lr).init(),
            alpha: AdamConfig::new(config.alpha_lr).init(),
            cql_alpha: AdamConfig::new(config.cql_alpha_lr).init(),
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
    pub fn config(&self) -> &LodacConfig {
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
            "lodac: {} feature floats for {n} rows of {}",
            feat.len(),
            self.feat_dim
        );
        Tensor::from_data(
            TensorData::new(feat.to_vec(), [n, self.feat_dim]),
            &self.device,
        )
    }

    /// The return quantiles of both critics at `M` actions per row and fractions shared by all rows
    /// (for tests and diagnostics).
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
            "lodac: {} action floats is not [{n}, M, {}]",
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
}

impl LatentAgent for LodacLearner {
    fn algo(&self) -> &'static str {
        "lodac"
    }

    fn batch_sizes(&self) -> (usize, usize) {
        (self.config.batch_real, self.config.batch_synthetic)
    }

    /// Critic step (with the CQL penalty and the Lagrange step), actor step, temperature step, then
    /// the Polyak update of the target critics, on `real` and `synthetic` concatenated (paper
    /// section 5.1: equal halves).
    fn update(&mut self, real: &HostBatch, synthetic: &HostBatch) -> Vec<Metric> {
        let host = real.concat(synthetic);
        let batch = Batch::from_host(&host, self.feat_dim, self.action_dim, &self.device);
        let cfg = &self.config;
        let c = update_critic(&mut self.nets, &mut self.opt, &batch, &mut self.rng, cfg);
        let a = update_actor(&mut self.nets, &mut self.opt, &batch, &mut self.rng, cfg);
        let alpha_loss = if cfg.autotune_alpha {
            let target = cfg.target_entropy_for(self.action_dim);
            update_temperature(&mut self.nets, &mut self.opt, a.log_prob.clone(), target)
        } else {
            0.0
        };
        update_target(&mut self.nets, cfg.tau);
        self.updates += 1;
        vec![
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
            ("alpha_loss", alpha_loss),
            (
                "temperature",
                self.nets.temperature.alpha().into_scalar::<f32>(),
            ),
        ]
    }

    fn act(&mut self, feat: &[f32], n: usize) -> Vec<f32> {
        let z = self.feat_tensor(feat, n);
        let noise = normal_tensor(&mut self.rng, n, self.action_dim, &self.device);
        let (a, _) = self.nets.actor.sample(z, noise);
        HostTensor::from_tensor(a).data
    }

    fn mean_action(&self, feat: &[f32], n: usize) -> Vec<f32> {
        HostTensor::from_tensor(self.nets.actor.mean_action(self.feat_tensor(feat, n))).data
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    /// Modules `agent.{actor, critic, target_critic, temperature, cql_alpha}.*`, blobs
    /// `agent.optim.{actor, critic, alpha, cql_alpha}` and the JSON blob `agent.state`
    /// ([`AgentState`]: algorithm, update count, the `update` stream).
    fn add_to_checkpoint(&self, w: &mut CheckpointWriter) {
        let nets = &self.nets;
        w.add_module(&format!("{PREFIX}.actor"), &nets.actor)
            .add_module(&format!("{PREFIX}.critic"), &nets.critic)
            .add_module(&format!("{PREFIX}.target_critic"), &nets.target_critic)
            .add_module(&format!("{PREFIX}.temperature"), &nets.temperature)
            .add_module(&format!("{PREFIX}.cql_alpha"), &nets.cql_alpha)
            .add_optimizer(&format!("{PREFIX}.optim.actor"), &self.opt.actor)
            .add_optimizer(&format!("{PREFIX}.optim.critic"), &self.opt.critic)
            .add_optimizer(&format!("{PREFIX}.optim.alpha"), &self.opt.alpha)
            .add_optimizer(&format!("{PREFIX}.optim.cql_alpha"), &self.opt.cql_alpha);
        AgentState::new(self.algo(), self.updates, &[("update", &self.rng)]).write(w);
    }

    fn load_from_checkpoint(&mut self, r: &CheckpointReader) -> Result<(), CheckpointError> {
        let state = AgentState::read(r, self.algo())?;
        let rng = state.stream(r, "update")?;
        let nets = &mut self.nets;
        nets.actor = r.load_module_with_ids(&format!("{PREFIX}.actor"), nets.actor.clone())?;
        nets.critic = r.load_module_with_ids(&format!("{PREFIX}.critic"), nets.critic.clone())?;
        nets.target_critic = r.load_module_with_ids(
            &format!("{PREFIX}.target_critic"),
            nets.target_critic.clone(),
        )?;
        nets.temperature =
            r.load_module_with_ids(&format!("{PREFIX}.temperature"), nets.temperature.clone())?;
        nets.cql_alpha =
            r.load_module_with_ids(&format!("{PREFIX}.cql_alpha"), nets.cql_alpha.clone())?;
        let opt = &mut self.opt;
        opt.actor = r.load_optimizer(&format!("{PREFIX}.optim.actor"), opt.actor.clone())?;
        opt.critic = r.load_optimizer(&format!("{PREFIX}.optim.critic"), opt.critic.clone())?;
        opt.alpha = r.load_optimizer(&format!("{PREFIX}.optim.alpha"), opt.alpha.clone())?;
        opt.cql_alpha =
            r.load_optimizer(&format!("{PREFIX}.optim.cql_alpha"), opt.cql_alpha.clone())?;
        self.updates = state.updates;
        self.rng = rng;
        Ok(())
    }
}
