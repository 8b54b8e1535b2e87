//! LOMPO's networks, losses and updates in latent space, as functions of (networks, optimizer, batch).
//!
//! As rmrafailov/LOMPO codes them (`lompo.py:347-413`, ANCHORS.md section 1.4), on a batch of `n_real`
//! rows from `B_latent` followed by rows from `B_synthetic`:
//!
//! ```text
//! target: y = r + gamma * (1 - d) * min_k Q'_k(z', mu(z'))      mu the *online* actor (no target actor)
//! critic: L_Q = sum_k mean_B (Q_k(z, a) - y)^2                   (MSE; LOMPO's Huber is never used)
//! actor:  L_mu = -mean_B min_k Q_k(z, mu(z))                     (deterministic, DDPG-style, no entropy)
//! ```
//!
//! The synthetic rewards already carry the model-uncertainty penalty `r - lambda * u` (the driver
//! applies [`Rollout::penalized_reward`](crate::world_model::Rollout::penalized_reward) when it fills
//! `B_synthetic`), so nothing here knows about the penalty. LOMPO's optional CQL term (`alpha = 0`) is
//! off in its code and not implemented. The updates draw no randomness: LOMPO's only noise is the
//! exploration noise of the rollout policy ([`LompoLearner::act`](super::LompoLearner)).

use lodac_nn::burn;
use lodac_nn::{
    Activation, Adam, Device, GradNorm, Mlp, MlpConfig, Module, Tensor, TwinQ, TwinQConfig,
    polyak_update, target_network,
};

use super::config::LompoConfig;
use crate::shared::{Batch, untracked};
use crate::twin_q::TwinCriticMetrics;
pub use crate::twin_q::{CriticLoss, critic_loss};

/// LOMPO's deterministic actor `mu(z) = tanh(MLP(z))` (ELU MLP; `ActorNetwork`, models.py:236-250).
/// Parameters `net.*`.
#[derive(Module, Debug)]
pub struct DeterministicActor {
    /// The MLP before the tanh.
    pub net: Mlp,
}

impl DeterministicActor {
    /// An ELU MLP `feat_dim -> hidden.. -> action_dim` with PyTorch-default initialisation (drawn now,
    /// from the backend generator: wrap in [`lodac_nn::seeded`]).
    pub fn new(feat_dim: usize, hidden: &[usize], action_dim: usize, device: &Device) -> Self {
        Self {
            net: MlpConfig::new(feat_dim, hidden.to_vec(), action_dim)
                .with_activation(Activation::Elu)
                .init(device),
        }
    }

    /// The action in `(-1, 1)^A`.
    ///
    /// # Shapes
    /// - `feat`: `[batch, feat_dim]`
    /// - returns: `[batch, |A|]`
    pub fn forward(&self, feat: Tensor<2>) -> Tensor<2> {
        self.net.forward(feat).tanh()
    }

    /// `|A|`.
    pub fn action_dim(&self) -> usize {
        self.net.output_size()
    }
}

/// The networks of LOMPO's agent.
#[derive(Module, Debug)]
pub struct LompoNets {
    /// The deterministic policy `mu`.
    pub actor: DeterministicActor,
    /// The two Q networks (ELU).
    pub critic: TwinQ,
    /// Polyak-averaged copy of `critic` (no gradients).
    pub target_critic: TwinQ,
}

impl LompoNets {
    /// Build for `feat_dim` latent features and `action_dim` actions: actor first, then `q1`, `q2`
    /// (parameters from the backend generator; wrap in [`lodac_nn::seeded`]). The target critics start
    /// as copies of the online critics: LOMPO deep-copies its critics before their layers exist, so its
    /// targets start from *independent* random weights (ANCHORS.md sections 1.4 and 7.8); that is a bug,
    /// not repeated here.
    pub fn new(config: &LompoConfig, feat_dim: usize, action_dim: usize, device: &Device) -> Self {
        let actor = DeterministicActor::new(feat_dim, &config.actor_hidden, action_dim, device);
        let mut twin = TwinQConfig::new(feat_dim, action_dim, config.critic_hidden.clone());
        twin.activation = Activation::Elu;
        let critic = twin.init(device);
        let target_critic = target_network(&critic);
        Self {
            actor,
            critic,
            target_critic,
        }
    }
}

/// The TD target `y = r + gamma * (1 - d) * min_k Q'_k(z', mu(z'))`, detached.
///
/// # Shapes
/// - `next_obs`: `[batch, F]`, `rewards`, `not_done`: `[batch, 1]`
/// - returns: `[batch, 1]`
pub fn td_target(
    target_critic: &TwinQ,
    actor: &DeterministicActor,
    next_obs: Tensor<2>,
    rewards: Tensor<2>,
    not_done: Tensor<2>,
    gamma: f32,
) -> Tensor<2> {
    let next_a = actor.forward(next_obs.clone()).detach();
    let next_q = target_critic.min_q(next_obs, next_a);
    (rewards + not_done * next_q.mul_scalar(gamma)).detach()
}

/// The actor loss `-mean min_k Q_k(z, mu(z))` (lompo.py: the minimum of the two online critics).
///
/// # Shapes
/// - `obs`: `[batch, F]`; returns `[1]`
pub fn actor_loss(actor: &DeterministicActor, critic: &TwinQ, obs: Tensor<2>) -> Tensor<1> {
    let a = actor.forward(obs.clone());
    critic.min_q(obs, a).mean().neg()
}

/// Values of one LOMPO update (one-element tensors, detached).
#[derive(Clone, Debug)]
pub struct UpdateMetrics {
    /// The twin critics' TD losses and values.
    pub critic: TwinCriticMetrics,
    /// `mean(y)`, the TD target (LOMPO's `agent/Q_target`).
    pub q_target: Tensor<1>,
    /// `L_mu`.
    pub actor_loss: Tensor<1>,
    /// Global gradient norm of the critics before clipping (LOMPO's `agent/Q_grad_norm`).
    pub critic_grad_norm: GradNorm,
    /// Global gradient norm of the actor before clipping (LOMPO's `agent/actor_grad_norm`).
    pub actor_grad_norm: GradNorm,
}

/// One LOMPO update on `batch` (its first `n_real` rows from `B_latent`, the rest from
/// `B_synthetic`), as `_agent_train_step` orders it: the critic loss *and* the actor loss are both built
/// from the networks as they are before the update (the actor's loss uses the old critics), then both
/// optimizers step, then the target critics move by Polyak with `tau` (`_update_target_critics`, every
/// step).
///
/// # Panics
/// If `n_real` is not in `1..batch.len()` (both parts must be non-empty).
pub fn update(
    nets: &mut LompoNets,
    critic_opt: &mut Adam,
    actor_opt: &mut Adam,
    batch: &Batch,
    n_real: usize,
    gamma: f32,
    tau: f64,
) -> UpdateMetrics {
    let n = batch.len();
    assert!(
        n_real >= 1 && n_real < n,
        "LOMPO batch of {n} rows with n_real = {n_real}: both parts must be non-empty"
    );
    // The target action is detached: the actor runs without recording a graph.
    let y = td_target(
        &nets.target_critic,
        &untracked(&nets.actor),
        batch.next_obs.clone(),
        batch.rewards.clone(),
        batch.not_done.clone(),
        gamma,
    );
    let q_target = y.clone().mean();
    let c = critic_loss(&nets.critic, batch.obs.clone(), batch.actions.clone(), y);
    let a_loss = actor_loss(&nets.actor, &nets.critic, batch.obs.clone());
    let critic_metrics = c.metrics(n_real);
    let (critic, critic_grad_norm) =
        critic_opt.step(nets.critic.clone(), c.qf1_loss.clone() + c.qf2_loss.clone());
    let (actor, actor_grad_norm) = actor_opt.step(nets.actor.clone(), a_loss.clone());
    nets.critic = critic;
    nets.actor = actor;
    nets.target_critic = polyak_update(nets.target_critic.clone(), &nets.critic, tau);
    UpdateMetrics {
        critic: critic_metrics,
        q_target,
        actor_loss: a_loss.detach(),
        critic_grad_norm,
        actor_grad_norm,
    }
}
