//! [`ComboLearner`]: COMBO's agent state (networks, targets, temperature, optimizers, random streams)
//! as a [`LatentAgent`].

use lodac_core::SeedTree;
use lodac_nn::{
    Adam, AdamConfig, CheckpointError, CheckpointReader, CheckpointWriter, Device, HostTensor,
    normal_tensor, seeded,
};
use rand::rngs::ChaCha8Rng;

use super::config::ComboConfig;
use super::update::{ComboNets, ComboStep, update};
use crate::agent::AgentState;
use crate::agent::{LatentAgent, Metric};
use crate::lompo::learner::rows;
use crate::shared::Batch;
use crate::shared::scalar;
use lodac_data::HostBatch;

/// COMBO's learning state: networks, target critics, temperature, three Adam optimizers (PyTorch
/// defaults, no clipping, as both re-implementations), the update stream (target actions, CQL samples,
/// actor noise) and the rollout-action stream.
pub struct ComboLearner {
    config: ComboConfig,
    step: ComboStep,
    obs_dim: usize,
    action_dim: usize,
    device: Device,
    /// The networks.
    pub nets: ComboNets,
    critic_opt: Adam,
    actor_opt: Adam,
    alpha_opt: Adam,
    rng: ChaCha8Rng,
    act_rng: ChaCha8Rng,
    updates: u64,
}

impl ComboLearner {
    /// Fresh networks drawn from `seeds.child("init")`, the update stream `seeds.child("update")` and
    /// the rollout-action stream `seeds.child("act")`, for `obs_dim` latent features and `action_dim`
    /// actions.
    pub fn new(
        config: &ComboConfig,
        obs_dim: usize,
        action_dim: usize,
        seeds: &SeedTree,
        device: &Device,
    ) -> Self {
        let nets = seeded(device, seeds.child("init").seed_u64(), || {
            ComboNets::new(config, obs_dim, action_dim, device)
        });
        Self {
            config: config.clone(),
            step: ComboStep::from_config(config, action_dim),
            obs_dim,
            action_dim,
            device: device.clone(),
            nets,
            critic_opt: AdamConfig::new(config.critic_lr).init(),
            actor_opt: AdamConfig::new(config.actor_lr).init(),
            alpha_opt: AdamConfig::new(config.alpha_lr).init(),
            rng: seeds.child("update").rng(),
            act_rng: seeds.child("act").rng(),
            updates: 0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &ComboConfig {
        &self.config
    }
}

impl LatentAgent for ComboLearner {
    fn algo(&self) -> &'static str {
        "combo"
    }

    /// `round(real_ratio * batch_size)` real rows and the rest synthetic.
    fn batch_sizes(&self) -> (usize, usize) {
        self.config.batch_sizes()
    }

    /// One COMBO update ([`update`]) on `real` followed by `synthetic`.
    fn update(&mut self, real: &HostBatch, synthetic: &HostBatch) -> Vec<Metric> {
        let n_real = real.rewards.len();
        let host = real.concat(synthetic);
        let batch = Batch::from_host(&host, self.obs_dim, self.action_dim, &self.device);
        let m = update(
            &mut self.nets,
            [
                &mut self.critic_opt,
                &mut self.actor_opt,
                &mut self.alpha_opt,
            ],
            &batch,
            n_real,
            &mut self.rng,
            &self.step,
        );
        self.updates += 1;
        vec![
            ("losses/qf1", scalar(&m.qf1_loss)),
            ("losses/qf2", scalar(&m.qf2_loss)),
            ("losses/qf1_values", scalar(&m.qf1_value)),
            ("losses/qf2_values", scalar(&m.qf2_value)),
            ("losses/q_real", scalar(&m.q_real)),
            ("losses/q_synthetic", scalar(&m.q_synthetic)),
            ("losses/cql_lse", scalar(&m.cql_lse)),
            ("losses/cql_gap", scalar(&m.cql_gap)),
            ("losses/cql_penalty", scalar(&m.cql_penalty)),
            ("losses/critic", scalar(&m.critic_loss)),
            ("losses/actor", scalar(&m.actor_loss)),
            ("losses/alpha", scalar(&m.alpha_loss)),
            ("charts/alpha", scalar(&m.alpha)),
            ("charts/entropy", scalar(&m.entropy)),
            ("losses/critic_grad_norm", m.critic_grad_norm.to_f32()),
            ("losses/actor_grad_norm", m.actor_grad_norm.to_f32()),
        ]
    }

    /// A sample `tanh(mean + std * noise)` of the policy, noise from the learner's action stream.
    fn act(&mut self, feat: &[f32], n: usize) -> Vec<f32> {
        let obs = rows(feat, n, self.obs_dim, &self.device);
        let noise = normal_tensor(&mut self.act_rng, n, self.action_dim, &self.device);
        let (a, _) = self.nets.actor.sample(obs, noise);
        HostTensor::from_tensor(a.detach()).data
    }

    /// `tanh(mean)`.
    fn mean_action(&self, feat: &[f32], n: usize) -> Vec<f32> {
        let obs = rows(feat, n, self.obs_dim, &self.device);
        HostTensor::from_tensor(self.nets.actor.mean_action(obs).detach()).data
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    /// Modules `agent.actor.*`, `agent.critic.*`, `agent.target_critic.*`, `agent.temperature.*`,
    /// optimizer blobs `agent.optim.{actor,critic,alpha}`, and the JSON blob `agent.state`
    /// (algorithm, update count, stream positions).
    fn add_to_checkpoint(&self, w: &mut CheckpointWriter) {
        w.add_module("agent.actor", &self.nets.actor)
            .add_module("agent.critic", &self.nets.critic)
            .add_module("agent.target_critic", &self.nets.target_critic)
            .add_module("agent.temperature", &self.nets.temperature)
            .add_optimizer("agent.optim.actor", &self.actor_opt)
            .add_optimizer("agent.optim.critic", &self.critic_opt)
            .add_optimizer("agent.optim.alpha", &self.alpha_opt);
        AgentState::new(
            "combo",
            self.updates,
            &[("update", &self.rng), ("act", &self.act_rng)],
        )
        .write(w);
    }

    fn load_from_checkpoint(&mut self, r: &CheckpointReader) -> Result<(), CheckpointError> {
        let state = AgentState::read(r, "combo")?;
        let nets = &mut self.nets;
        nets.actor = r.load_module_with_ids("agent.actor", nets.actor.clone())?;
        nets.critic = r.load_module_with_ids("agent.critic", nets.critic.clone())?;
        nets.target_critic =
            r.load_module_with_ids("agent.target_critic", nets.target_critic.clone())?;
        nets.temperature = r.load_module_with_ids("agent.temperature", nets.temperature.clone())?;
        self.actor_opt = r.load_optimizer("agent.optim.actor", self.actor_opt.clone())?;
        self.critic_opt = r.load_optimizer("agent.optim.critic", self.critic_opt.clone())?;
        self.alpha_opt = r.load_optimizer("agent.optim.alpha", self.alpha_opt.clone())?;
        self.updates = state.updates;
        self.rng = state.stream(r, "update")?;
        self.act_rng = state.stream(r, "act")?;
        Ok(())
    }
}
