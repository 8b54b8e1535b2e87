//! SAC's networks and its three updates, as functions of (networks, optimizer, batch, random stream).
//!
//! The losses are CleanRL's `sac_continuous_action.py` (and the SAC v2 paper, eqs. 5, 7 and 18):
//!
//! ```text
//! critic:      y = r + gamma * (1 - terminal) * (min_j Q'_j(s', a') - alpha * log pi(a'|s')),  a' ~ pi(.|s')
//!              L_Q = mean((Q_1(s, a) - y)^2) + mean((Q_2(s, a) - y)^2)
//! actor:       L_pi = mean(alpha * log pi(a~|s) - min_j Q_j(s, a~)),                          a~ ~ pi(.|s)
//! temperature: L_alpha = mean(-exp(log_alpha) * (log pi(a~|s) + target_entropy))     (log pi detached)
//! ```
//!
//! The temperature loss reuses the actor step's `log pi` (as the SAC authors' softlearning code does;
//! CleanRL draws a second sample, which only changes the noise). The target `y` is detached; only the
//! optimizer's own module is updated by each step (see [`lodac_nn::Adam::step`]).

use lodac_nn::burn::module::Param;
use lodac_nn::{
    Adam, Device, Module, TanhGaussianActor, TanhGaussianConfig, Tensor, TensorData, TwinQ,
    TwinQConfig, normal_tensor, polyak_update, target_network,
};
use rand::rngs::ChaCha8Rng;

use super::config::SacConfig;
use super::replay::HostBatch;
use lodac_nn::burn;

/// The learned temperature, `alpha = exp(log_alpha)`. Parameter `log_alpha` `[1]`.
#[derive(Module, Debug)]
pub struct Temperature {
    /// `ln(alpha)`.
    pub log_alpha: Param<Tensor<1>>,
}

impl Temperature {
    /// A temperature starting at `alpha`.
    pub fn new(alpha: f64, device: &Device) -> Self {
        Self {
            log_alpha: Param::from_tensor(Tensor::from_floats([alpha.ln() as f32], device)),
        }
    }

    /// `exp(log_alpha)`, detached.
    ///
    /// # Shapes
    /// - returns: `[1]`
    pub fn alpha(&self) -> Tensor<1> {
        self.log_alpha.val().exp().detach()
    }
}

/// The networks of SAC.
#[derive(Module, Debug)]
pub struct SacNets {
    /// The policy.
    pub actor: TanhGaussianActor,
    /// The two Q networks.
    pub critic: TwinQ,
    /// Polyak-averaged copy of `critic` (no gradients).
    pub target_critic: TwinQ,
    /// The temperature.
    pub temperature: Temperature,
}

impl SacNets {
    /// Build for `obs_dim` / `action_dim` from `config`: actor first, then `q1`, `q2` (parameters drawn
    /// from the backend generator; wrap in [`lodac_nn::seeded`]). The target starts as a copy.
    pub fn new(config: &SacConfig, obs_dim: usize, action_dim: usize, device: &Device) -> Self {
        let actor = TanhGaussianConfig::new(obs_dim, config.hidden.clone(), action_dim)
            .with_log_std_bounds(config.log_std_min, config.log_std_max)
            .init(device);
        let critic = TwinQConfig::new(obs_dim, action_dim, config.hidden.clone()).init(device);
        let target_critic = target_network(&critic);
        Self {
            actor,
            critic,
            target_critic,
            temperature: Temperature::new(config.initial_alpha, device),
        }
    }
}

/// A batch of transitions on the device.
#[derive(Clone, Debug)]
pub struct Batch {
    /// `[batch, obs_dim]`.
    pub obs: Tensor<2>,
    /// `[batch, |A|]`.
    pub actions: Tensor<2>,
    /// `[batch, 1]`.
    pub rewards: Tensor<2>,
    /// `[batch, obs_dim]`.
    pub next_obs: Tensor<2>,
    /// `[batch, 1]`: `1 - terminal` (1 after a truncation: bootstrap).
    pub not_done: Tensor<2>,
}

impl Batch {
    /// Upload a host batch.
    pub fn from_host(b: &HostBatch, obs_dim: usize, action_dim: usize, device: &Device) -> Self {
        let n = b.rewards.len();
        let t = |data: &[f32], cols: usize| {
            Tensor::<2>::from_data(TensorData::new(data.to_vec(), [n, cols]), device)
        };
        let not_done: Vec<f32> = b.terminals.iter().map(|t| 1.0 - t).collect();
        Self {
            obs: t(&b.obs, obs_dim),
            actions: t(&b.actions, action_dim),
            rewards: t(&b.rewards, 1),
            next_obs: t(&b.next_obs, obs_dim),
            not_done: t(&not_done, 1),
        }
    }

    /// Rows.
    pub fn len(&self) -> usize {
        self.obs.dims()[0]
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Losses and values of a critic update (one-element tensors; read them with [`scalar`]).
#[derive(Clone, Debug)]
pub struct CriticMetrics {
    /// `mean((Q_1 - y)^2)`.
    pub qf1_loss: Tensor<1>,
    /// `mean((Q_2 - y)^2)`.
    pub qf2_loss: Tensor<1>,
    /// `mean(Q_1(s, a))`.
    pub qf1_value: Tensor<1>,
    /// `mean(Q_2(s, a))`.
    pub qf2_value: Tensor<1>,
}

/// Losses of an actor update.
#[derive(Clone, Debug)]
pub struct ActorMetrics {
    /// `L_pi`.
    pub actor_loss: Tensor<1>,
    /// `-mean(log pi)`, the policy's entropy estimate.
    pub entropy: Tensor<1>,
    /// `log pi(a~|s)` of the step's samples, detached, `[batch, 1]` (input of [`update_temperature`]).
    pub log_prob: Tensor<2>,
}

/// Read a one-element tensor.
pub fn scalar(t: &Tensor<1>) -> f32 {
    t.clone().into_scalar::<f32>()
}

/// One critic step (see the module docs), then the Polyak update of the target with `tau`. Draws the
/// next-action noise `[batch, |A|]` from `rng`.
pub fn update_critic(
    nets: &mut SacNets,
    optimizer: &mut Adam,
    batch: &Batch,
    rng: &mut ChaCha8Rng,
    gamma: f32,
    tau: f64,
) -> CriticMetrics {
    let device = batch.obs.device();
    let (n, a_dim) = (batch.len(), nets.actor.action_dim);
    let noise = normal_tensor(rng, n, a_dim, &device);
    let (next_a, next_logp) = nets.actor.sample(batch.next_obs.clone(), noise);
    let alpha = nets.temperature.alpha().unsqueeze::<2>(); // [1, 1]
    let next_q = nets.target_critic.min_q(batch.next_obs.clone(), next_a) - next_logp * alpha;
    let y = (batch.rewards.clone() + batch.not_done.clone() * next_q.mul_scalar(gamma)).detach();
    let (q1, q2) = nets
        .critic
        .forward(batch.obs.clone(), batch.actions.clone());
    let qf1_value = q1.clone().mean().detach();
    let qf2_value = q2.clone().mean().detach();
    let qf1_loss = (q1 - y.clone()).square().mean();
    let qf2_loss = (q2 - y).square().mean();
    let loss = qf1_loss.clone() + qf2_loss.clone();
    let (critic, _) = optimizer.step(nets.critic.clone(), loss);
    nets.critic = critic;
    nets.target_critic = polyak_update(nets.target_critic.clone(), &nets.critic, tau);
    CriticMetrics {
        qf1_loss: qf1_loss.detach(),
        qf2_loss: qf2_loss.detach(),
        qf1_value,
        qf2_value,
    }
}

/// One actor step (see the module docs). Draws the action noise `[batch, |A|]` from `rng`.
pub fn update_actor(
    nets: &mut SacNets,
    optimizer: &mut Adam,
    batch: &Batch,
    rng: &mut ChaCha8Rng,
) -> ActorMetrics {
    let device = batch.obs.device();
    let noise = normal_tensor(rng, batch.len(), nets.actor.action_dim, &device);
    let (a, log_prob) = nets.actor.sample(batch.obs.clone(), noise);
    let alpha = nets.temperature.alpha().unsqueeze::<2>();
    let q = nets.critic.min_q(batch.obs.clone(), a);
    let loss = (log_prob.clone() * alpha - q).mean();
    let log_prob = log_prob.detach();
    let entropy = log_prob.clone().mean().neg();
    let (actor, _) = optimizer.step(nets.actor.clone(), loss.clone());
    nets.actor = actor;
    ActorMetrics {
        actor_loss: loss.detach(),
        entropy,
        log_prob,
    }
}

/// One temperature step on the actor step's `log_prob` `[batch, 1]`; returns `L_alpha` `[1]`.
pub fn update_temperature(
    nets: &mut SacNets,
    optimizer: &mut Adam,
    log_prob: Tensor<2>,
    target_entropy: f32,
) -> Tensor<1> {
    let log_alpha = nets.temperature.log_alpha.val().unsqueeze::<2>(); // [1, 1]
    let loss = (log_alpha.exp().neg() * log_prob.detach().add_scalar(target_entropy)).mean();
    let (temperature, _) = optimizer.step(nets.temperature.clone(), loss.clone());
    nets.temperature = temperature;
    loss.detach()
}
