//! [`LompoLearner`]: LOMPO's agent state (networks, targets, optimizers, random streams) as a
//! [`LatentAgent`].

use lodac_core::SeedTree;
use lodac_nn::{
    Adam, AdamConfig, CheckpointError, CheckpointReader, CheckpointWriter, Device, HostTensor,
    Tensor, TensorData, normal_tensor, seeded,
};
use rand::rngs::ChaCha8Rng;

use super::config::LompoConfig;
use super::update::{LompoNets, update};
use crate::agent::{AgentState, LatentAgent, Metric};
use crate::shared::Batch;
use crate::shared::scalar;
use lodac_data::HostBatch;

/// `[n, cols]` on `device` from row-major host data.
///
/// # Panics
/// If `data.len() != n * cols`.
pub(crate) fn rows(data: &[f32], n: usize, cols: usize, device: &Device) -> Tensor<2> {
    assert_eq!(
        data.len(),
        n * cols,
        "expected {n} rows of {cols} features, got {} floats",
        data.len()
    );
    Tensor::from_data(TensorData::new(data.to_vec(), [n, cols]), device)
}

/// LOMPO's learning state: networks, target critics, two Adam optimizers (global-norm clip), the
/// update stream (unused by LOMPO's deterministic updates but kept so every agent's checkpoint has
/// the same layout) and the rollout-action stream (exploration noise).
pub struct LompoLearner {
    config: LompoConfig,
    obs_dim: usize,
    action_dim: usize,
    device: Device,
    /// The networks.
    pub nets: LompoNets,
    actor_opt: Adam,
    critic_opt: Adam,
    rng: ChaCha8Rng,
    act_rng: ChaCha8Rng,
    updates: u64,
}

impl LompoLearner {
    /// Fresh networks drawn from `seeds.child("init")`, the update stream `seeds.child("update")` and
    /// the rollout-action stream `seeds.child("act")`, for `obs_dim` latent features and `action_dim`
    /// actions.
    pub fn new(
        config: &LompoConfig,
        obs_dim: usize,
        action_dim: usize,
        seeds: &SeedTree,
        device: &Device,
    ) -> Self {
        let nets = seeded(device, seeds.child("init").seed_u64(), || {
            LompoNets::new(config, obs_dim, action_dim, device)
        });
        let adam = |lr: f64| {
            AdamConfig::new(lr)
                .with_max_grad_norm(config.max_grad_norm)
                .init()
        };
        Self {
            config: config.clone(),
            obs_dim,
            action_dim,
            device: device.clone(),
            nets,
            actor_opt: adam(config.actor_lr),
            critic_opt: adam(config.critic_lr),
            rng: seeds.child("update").rng(),
            act_rng: seeds.child("act").rng(),
            updates: 0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &LompoConfig {
        &self.config
    }
}

impl LatentAgent for LompoLearner {
    fn algo(&self) -> &'static str {
        "lompo"
    }

    fn batch_sizes(&self) -> (usize, usize) {
        (
            self.config.real_batch_size,
            self.config.synthetic_batch_size,
        )
    }

    /// One LOMPO update ([`update`]) on `real` followed by `synthetic` (LOMPO's buffer puts the real
    /// rows first, buffer.py:99-124). The synthetic rewards must already be penalised.
    fn update(&mut self, real: &HostBatch, synthetic: &HostBatch) -> Vec<Metric> {
        let n_real = real.rewards.len();
        let host = real.concat(synthetic);
        let batch = Batch::from_host(&host, self.obs_dim, self.action_dim, &self.device);
        let m = update(
            &mut self.nets,
            &mut self.critic_opt,
            &mut self.actor_opt,
            &batch,
            n_real,
            self.config.gamma as f32,
            self.config.tau,
        );
        self.updates += 1;
        vec![
            ("losses/qf1", scalar(&m.qf1_loss)),
            ("losses/qf2", scalar(&m.qf2_loss)),
            ("losses/qf1_values", scalar(&m.qf1_value)),
            ("losses/qf2_values", scalar(&m.qf2_value)),
            ("losses/q_target", scalar(&m.q_target)),
            ("losses/q_real", scalar(&m.q_real)),
            ("losses/q_synthetic", scalar(&m.q_synthetic)),
            ("losses/actor", scalar(&m.actor_loss)),
            ("losses/critic_grad_norm", m.critic_grad_norm.to_f32()),
            ("losses/actor_grad_norm", m.actor_grad_norm.to_f32()),
        ]
    }

    /// `clip(mu(z) + N(0, exploration_noise^2), -1, 1)` (LOMPO's `additive_gaussian` exploration),
    /// noise from the learner's action stream.
    fn act(&mut self, feat: &[f32], n: usize) -> Vec<f32> {
        let obs = rows(feat, n, self.obs_dim, &self.device);
        let noise = normal_tensor(&mut self.act_rng, n, self.action_dim, &self.device);
        let a =
            self.nets.actor.forward(obs).detach() + noise.mul_scalar(self.config.exploration_noise);
        HostTensor::from_tensor(a.clamp(-1.0, 1.0)).data
    }

    /// `mu(z)` (LOMPO evaluates with `eval_noise = 0`).
    fn mean_action(&self, feat: &[f32], n: usize) -> Vec<f32> {
        let obs = rows(feat, n, self.obs_dim, &self.device);
        HostTensor::from_tensor(self.nets.actor.forward(obs).detach()).data
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    /// Modules `agent.actor.*`, `agent.critic.*`, `agent.target_critic.*`, optimizer blobs
    /// `agent.optim.actor`, `agent.optim.critic`, and the JSON blob `agent.state` (algorithm, update
    /// count, stream positions).
    fn add_to_checkpoint(&self, w: &mut CheckpointWriter) {
        w.add_module("agent.actor", &self.nets.actor)
            .add_module("agent.critic", &self.nets.critic)
            .add_module("agent.target_critic", &self.nets.target_critic)
            .add_optimizer("agent.optim.actor", &self.actor_opt)
            .add_optimizer("agent.optim.critic", &self.critic_opt);
        AgentState::new(
            "lompo",
            self.updates,
            &[("update", &self.rng), ("act", &self.act_rng)],
        )
        .write(w);
    }

    fn load_from_checkpoint(&mut self, r: &CheckpointReader) -> Result<(), CheckpointError> {
        let state = AgentState::read(r, "lompo")?;
        let nets = &mut self.nets;
        nets.actor = r.load_module_with_ids("agent.actor", nets.actor.clone())?;
        nets.critic = r.load_module_with_ids("agent.critic", nets.critic.clone())?;
        nets.target_critic =
            r.load_module_with_ids("agent.target_critic", nets.target_critic.clone())?;
        self.actor_opt = r.load_optimizer("agent.optim.actor", self.actor_opt.clone())?;
        self.critic_opt = r.load_optimizer("agent.optim.critic", self.critic_opt.clone())?;
        self.updates = state.updates;
        self.rng = state.stream(r, "update")?;
        self.act_rng = state.stream(r, "act")?;
        Ok(())
    }
}
