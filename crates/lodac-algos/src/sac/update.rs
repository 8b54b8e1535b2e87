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

use lodac_nn::{Adam, Device, Tensor, normal_tensor, polyak_update};
use rand::rngs::ChaCha8Rng;

use super::config::SacConfig;
use crate::shared::{Batch, untracked};
use crate::twin_q::{SoftActorCriticNets, SoftActorCriticSizes};

/// The networks of SAC.
pub type SacNets = SoftActorCriticNets;

impl SacConfig {
    /// SAC's networks for `obs_dim` observations and `action_dim` actions, actor and critics of the
    /// same `hidden` sizes (see [`SoftActorCriticNets::new`] for the order of the draws).
    pub fn nets(&self, obs_dim: usize, action_dim: usize, device: &Device) -> SacNets {
        let sizes = SoftActorCriticSizes {
            input_dim: obs_dim,
            action_dim,
            actor_hidden: &self.hidden,
            critic_hidden: &self.hidden,
            log_std_bounds: (self.log_std_min, self.log_std_max),
        };
        SoftActorCriticNets::new(&sizes, self.initial_alpha, device)
    }
}

/// Losses and values of a critic update (one-element tensors; read them with [`scalar`](crate::shared::scalar)).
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
    // The target action is detached: sample it without recording a graph.
    let (next_a, next_logp) = untracked(&nets.actor).sample(batch.next_obs.clone(), noise);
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
