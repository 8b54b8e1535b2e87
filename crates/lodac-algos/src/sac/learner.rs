//! [`SacLearner`]: the state of SAC (networks, target, optimizers, update stream) and its checkpoints.

use std::path::Path;

use lodac_core::SeedTree;
use lodac_nn::{
    Adam, AdamConfig, CheckpointError, CheckpointReader, CheckpointWriter, Device, HostTensor,
    TanhGaussianActor, TanhGaussianConfig, Tensor, TensorData, normal_tensor, seeded,
};
use rand::rngs::ChaCha8Rng;

use super::config::SacConfig;
use super::update::{SacNets, update_actor, update_critic, update_temperature};
use crate::shared::{Batch, scalar, twin_mean};
use lodac_data::ReplayBuffer;

/// Host values of one gradient update (for logging and the NaN check), one per critic where SAC
/// has two.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateMetrics {
    /// Critic 1 loss (half of `critic_loss`).
    pub qf1_loss: f32,
    /// Critic 2 loss (the other half of `critic_loss`).
    pub qf2_loss: f32,
    /// Mean `Q_1(s, a)` of the batch (half of `q_mean`).
    pub qf1_value: f32,
    /// Mean `Q_2(s, a)` of the batch (the other half of `q_mean`).
    pub qf2_value: f32,
    /// Actor loss (`actor_loss`).
    pub actor_loss: f32,
    /// Temperature loss (`temperature_loss`; 0 without autotune).
    pub alpha_loss: f32,
    /// Temperature after the update (`temperature`).
    pub alpha: f32,
    /// Entropy estimate `-mean(log pi)` (`entropy`).
    pub entropy: f32,
}

impl UpdateMetrics {
    /// `(name, value)` pairs in the vocabulary of every algorithm (docs/metrics.md), logged as
    /// `train/<name>`: the twin critics' losses and values as their mean.
    pub fn tagged(&self) -> [(&'static str, f32); 6] {
        [
            ("critic_loss", twin_mean(self.qf1_loss, self.qf2_loss)),
            ("q_mean", twin_mean(self.qf1_value, self.qf2_value)),
            ("actor_loss", self.actor_loss),
            ("temperature_loss", self.alpha_loss),
            ("temperature", self.alpha),
            ("entropy", self.entropy),
        ]
    }

    /// The first non-finite value, named by the tag it is logged in (and the critic, for the two
    /// halves of a mean). Each critic's own value is checked, not their mean (infinite when the sum
    /// of two finite values overflows), so that a run stops at the same update as when each critic
    /// had a tag of its own.
    pub fn first_non_finite(&self) -> Option<(&'static str, f32)> {
        [
            ("train/critic_loss (critic 1)", self.qf1_loss),
            ("train/critic_loss (critic 2)", self.qf2_loss),
            ("train/q_mean (critic 1)", self.qf1_value),
            ("train/q_mean (critic 2)", self.qf2_value),
            ("train/actor_loss", self.actor_loss),
            ("train/temperature_loss", self.alpha_loss),
            ("train/temperature", self.alpha),
            ("train/entropy", self.entropy),
        ]
        .into_iter()
        .find(|(_, v)| !v.is_finite())
    }
}

/// SAC's learning state: networks, target critic, temperature, three Adam optimizers and the random
/// stream of the updates (batch indices and policy noise), seeded from the seed tree.
pub struct SacLearner {
    config: SacConfig,
    obs_dim: usize,
    action_dim: usize,
    device: Device,
    /// The networks.
    pub nets: SacNets,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    rng: ChaCha8Rng,
    updates: u64,
}

impl SacLearner {
    /// Fresh networks drawn from `seeds.child("init")` and the update stream `seeds.child("update")`.
    pub fn new(
        config: &SacConfig,
        obs_dim: usize,
        action_dim: usize,
        seeds: &SeedTree,
        device: &Device,
    ) -> Self {
        let nets = seeded(device, seeds.child("init").seed_u64(), || {
            config.nets(obs_dim, action_dim, device)
        });
        Self {
            config: config.clone(),
            obs_dim,
            action_dim,
            device: device.clone(),
            nets,
            actor_opt: AdamConfig::new(config.actor_lr).init(),
            critic_opt: AdamConfig::new(config.critic_lr).init(),
            alpha_opt: AdamConfig::new(config.alpha_lr).init(),
            rng: seeds.child("update").rng(),
            updates: 0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &SacConfig {
        &self.config
    }

    /// Gradient updates done.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// One SAC update on a batch drawn from `buffer`: critic (and target), actor, temperature, in
    /// CleanRL's order.
    pub fn update(&mut self, buffer: &ReplayBuffer) -> UpdateMetrics {
        let host = buffer.sample(self.config.batch_size, &mut self.rng);
        let batch = Batch::from_host(&host, self.obs_dim, self.action_dim, &self.device);
        let c = update_critic(
            &mut self.nets,
            &mut self.critic_opt,
            &batch,
            &mut self.rng,
            self.config.gamma as f32,
            self.config.tau,
        );
        let a = update_actor(&mut self.nets, &mut self.actor_opt, &batch, &mut self.rng);
        let alpha_loss = if self.config.autotune_alpha {
            let target = self.config.target_entropy_for(self.action_dim) as f32;
            scalar(&update_temperature(
                &mut self.nets,
                &mut self.alpha_opt,
                a.log_prob.clone(),
                target,
            ))
        } else {
            0.0
        };
        self.updates += 1;
        UpdateMetrics {
            qf1_loss: scalar(&c.qf1_loss),
            qf2_loss: scalar(&c.qf2_loss),
            qf1_value: scalar(&c.qf1_value),
            qf2_value: scalar(&c.qf2_value),
            actor_loss: scalar(&a.actor_loss),
            alpha_loss,
            alpha: scalar(&self.nets.temperature.alpha()),
            entropy: scalar(&a.entropy),
        }
    }

    fn obs_tensor(&self, obs: &[f32]) -> Tensor<2> {
        Tensor::from_data(
            TensorData::new(obs.to_vec(), [1, self.obs_dim]),
            &self.device,
        )
    }

    /// A stochastic action for one observation (training rollouts), noise from `rng`.
    pub fn act(&self, obs: &[f32], rng: &mut ChaCha8Rng) -> Vec<f32> {
        let noise = normal_tensor(rng, 1, self.action_dim, &self.device);
        let (a, _) = self.nets.actor.sample(self.obs_tensor(obs), noise);
        HostTensor::from_tensor(a).data
    }

    /// The deterministic action `tanh(mean)` for one observation (evaluation).
    pub fn mean_action(&self, obs: &[f32]) -> Vec<f32> {
        policy_action(&self.nets.actor, obs)
    }

    /// The update stream's position (ChaCha8 word position), for resumable checkpoints.
    pub fn rng_word_pos(&self) -> u128 {
        self.rng.get_word_pos()
    }

    /// Add networks, temperature and optimizer moments to a checkpoint (modules with their parameter
    /// ids): `actor.*`, `critic.*`, `target_critic.*`, `temperature.log_alpha`, and blobs
    /// `optim.actor`, `optim.critic`, `optim.alpha`.
    pub fn add_to_checkpoint(&self, w: &mut CheckpointWriter) {
        w.add_module("actor", &self.nets.actor)
            .add_module("critic", &self.nets.critic)
            .add_module("target_critic", &self.nets.target_critic)
            .add_module("temperature", &self.nets.temperature)
            .add_optimizer("optim.actor", &self.actor_opt)
            .add_optimizer("optim.critic", &self.critic_opt)
            .add_optimizer("optim.alpha", &self.alpha_opt);
    }

    /// Restore what [`add_to_checkpoint`](Self::add_to_checkpoint) wrote, the update count and the
    /// update stream's position.
    pub fn load_from_checkpoint(
        &mut self,
        r: &CheckpointReader,
        updates: u64,
        rng_word_pos: u128,
    ) -> Result<(), CheckpointError> {
        let nets = &mut self.nets;
        nets.actor = r.load_module_with_ids("actor", nets.actor.clone())?;
        nets.critic = r.load_module_with_ids("critic", nets.critic.clone())?;
        nets.target_critic = r.load_module_with_ids("target_critic", nets.target_critic.clone())?;
        nets.temperature = r.load_module_with_ids("temperature", nets.temperature.clone())?;
        self.actor_opt = r.load_optimizer("optim.actor", self.actor_opt.clone())?;
        self.critic_opt = r.load_optimizer("optim.critic", self.critic_opt.clone())?;
        self.alpha_opt = r.load_optimizer("optim.alpha", self.alpha_opt.clone())?;
        self.updates = updates;
        self.rng.set_word_pos(rng_word_pos);
        Ok(())
    }
}

/// `tanh(mean)` of `actor` for one observation.
pub fn policy_action(actor: &TanhGaussianActor, obs: &[f32]) -> Vec<f32> {
    let device = actor.net.output.weight.val().device();
    let x = Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [1, obs.len()]), &device);
    HostTensor::from_tensor(actor.mean_action(x)).data
}

/// Load a policy checkpoint written by [`train`](super::train()) (`checkpoints/policy-*.safetensors`):
/// the actor, built from the `obs_dim`, `action_dim` and `sac` entries of its metadata, and that metadata
/// (task, step, evaluation return, configs).
pub fn load_policy(
    path: &Path,
    device: &Device,
) -> Result<(TanhGaussianActor, serde_json::Value), CheckpointError> {
    let r = CheckpointReader::open(path)?;
    let meta = r.meta().config.clone();
    let bad = |message: String| CheckpointError::Metadata {
        path: path.to_path_buf(),
        message,
    };
    let dim = |key: &str| {
        meta.get(key)
            .and_then(serde_json::Value::as_u64)
            .map(|v| v as usize)
            .ok_or_else(|| bad(format!("no `{key}` (not a lodac SAC policy checkpoint?)")))
    };
    let (obs_dim, action_dim) = (dim("obs_dim")?, dim("action_dim")?);
    let sac: SacConfig = serde_json::from_value(meta.get("sac").cloned().unwrap_or_default())
        .map_err(|e| bad(format!("sac: {e}")))?;
    let actor = seeded(device, 0, || {
        TanhGaussianConfig::new(obs_dim, sac.hidden.clone(), action_dim)
            .with_log_std_bounds(sac.log_std_min, sac.log_std_max)
            .init(device)
    });
    Ok((r.load_module("actor", actor)?, meta))
}
