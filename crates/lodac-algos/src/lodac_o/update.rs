//! LODAC-O's update steps as functions of (networks, optimizers, batch, random stream, config). The
//! losses are in [`super::loss`]; this module draws the randomness (VAE noise, prior latents,
//! fractions) host-side from the learner's ChaCha8 stream and runs the optimizer steps.

use lodac_nn::{Adam, Device, Module, Tensor, normal_tensor};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;

use super::config::LodacOConfig;
use super::loss::{actor_loss, critic_loss, fractions_tensor, risk_fractions, vae_loss};
use super::nets::LodacONets;
use crate::shared::Batch;

/// One Adam per trained module.
#[derive(Clone)]
pub struct LodacOOptimizers {
    /// The VAE.
    pub vae: Adam,
    /// The perturbation actor.
    pub actor: Adam,
    /// The (twin) critic.
    pub critic: Adam,
}

/// Host values of a VAE step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VaeMetrics {
    /// `recon + w kl`.
    pub loss: f32,
    /// Reconstruction MSE.
    pub recon: f32,
    /// Mean KL per latent coordinate.
    pub kl: f32,
}

/// Host values of a critic step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CriticMetrics {
    /// Quantile Huber loss, mean of the two critics.
    pub critic_loss: f32,
    /// Mean quantile value at the data actions, both critics, all fractions.
    pub q_mean: f32,
    /// Mean over critics and rows of the largest minus the smallest quantile at the data action.
    pub q_spread: f32,
    /// Mean TD target.
    pub q_target: f32,
    /// Global gradient norm of the critic step.
    pub grad_norm: f32,
}

/// Host values of an actor step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActorMetrics {
    /// `-mean_b rho_b`.
    pub actor_loss: f32,
    /// Mean over rows of the risk estimate `rho_b` at the actor's action.
    pub risk_value: f32,
    /// Mean absolute perturbation `|pi(z, a_vae) - a_vae|` (at most `phi`).
    pub perturbation: f32,
    /// Global gradient norm of the actor step.
    pub grad_norm: f32,
}

fn read(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

/// `rows` VAE latents from the prior, `clip(N(0, I), -c, c)` (BCQ's `decode` without a latent).
///
/// # Shapes
/// - returns `[rows, L]`
pub fn prior_latent(
    rng: &mut ChaCha8Rng,
    rows: usize,
    latent: usize,
    clip: f32,
    device: &Device,
) -> Tensor<2> {
    normal_tensor(rng, rows, latent, device).clamp(-clip, clip)
}

/// `n` uniforms in `[0, 1)` as f64.
fn uniforms(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.random::<f64>()).collect()
}

/// One VAE step on the batch's (state, action) pairs. Randomness: the `[B, L]` posterior noise.
pub fn update_vae(
    nets: &mut LodacONets,
    opt: &mut LodacOOptimizers,
    batch: &Batch,
    rng: &mut ChaCha8Rng,
    config: &LodacOConfig,
) -> VaeMetrics {
    let device = batch.obs.device();
    let noise = normal_tensor(rng, batch.len(), nets.vae.latent, &device);
    let (recon, mean, log_std) = nets
        .vae
        .forward(batch.obs.clone(), batch.actions.clone(), noise);
    let (loss, rec, kl) = vae_loss(
        recon,
        batch.actions.clone(),
        mean,
        log_std,
        config.vae_kl_weight,
    );
    let metrics = VaeMetrics {
        loss: read(loss.clone().detach()),
        recon: read(rec.detach()),
        kl: read(kl.detach()),
    };
    let (vae, _) = opt.vae.step(nets.vae.clone(), loss);
    nets.vae = vae;
    metrics
}

/// One critic step (O-RAAC's TD step): `a' = pibar(z', D(z', l))` with a clipped prior latent `l`,
/// target from the target critics at `N'` fractions, quantile Huber loss of both critics at `N`
/// fractions ([`critic_loss`]). Randomness, in order: `N` fractions, `N'` fractions (each shared by
/// the batch, as O-RAAC), the `[B, L]` prior latent at `z'`.
pub fn update_critic(
    nets: &mut LodacONets,
    opt: &mut LodacOOptimizers,
    batch: &Batch,
    rng: &mut ChaCha8Rng,
    config: &LodacOConfig,
) -> CriticMetrics {
    let device = batch.obs.device();
    let b = batch.len();
    let a_dim = batch.actions.dims()[1];
    let (n, n2) = (config.num_quantiles, config.num_target_quantiles);
    let as_f32 = |u: Vec<f64>| u.into_iter().map(|x| x as f32).collect::<Vec<_>>();
    let taus = fractions_tensor(as_f32(uniforms(rng, n)), &device);
    let taus_next = fractions_tensor(as_f32(uniforms(rng, n2)), &device);
    let latent = prior_latent(rng, b, nets.vae.latent, config.vae_latent_clip, &device);
    let next_vae = nets.vae.decode(batch.next_obs.clone(), latent).detach();
    let next_a = nets
        .target_actor
        .forward(batch.next_obs.clone(), next_vae)
        .detach();
    let next_q = nets
        .target_critic
        .forward(
            batch.next_obs.clone(),
            next_a.reshape([b, 1, a_dim]),
            taus_next.reshape([1, n2]),
        )
        .reshape([2, b, n2])
        .detach();
    let q = nets
        .critic
        .forward(
            batch.obs.clone(),
            batch.actions.clone().reshape([b, 1, a_dim]),
            taus.clone().reshape([1, n]),
        )
        .reshape([2, b, n]);
    let (losses, y) = critic_loss(
        q.clone(),
        batch.rewards.clone(),
        batch.not_done.clone(),
        next_q,
        taus,
        config.kappa,
        config.gamma,
    );
    let q_host = q.detach();
    let spread = q_host.clone().max_dim(2) - q_host.clone().min_dim(2);
    // Read before the step consumes the graph.
    let critic_loss = read(losses.clone().detach().mean());
    let (q_mean, q_spread, q_target) = (read(q_host.mean()), read(spread.mean()), read(y.mean()));
    let (critic, norm) = opt.critic.step(nets.critic.clone(), losses.sum());
    nets.critic = critic;
    CriticMetrics {
        critic_loss,
        q_mean,
        q_spread,
        q_target,
        grad_norm: norm.to_f32(),
    }
}

/// One actor step: `a = pi(z, sg(D(z, l)))` with a clipped prior latent `l`, loss
/// [`actor_loss`] at `K` fractions `risk.distort(u)`, `u ~ U(0, 1)` shared by the batch.
/// Randomness, in order: the `K` uniforms, the `[B, L]` prior latent.
pub fn update_actor(
    nets: &mut LodacONets,
    opt: &mut LodacOOptimizers,
    batch: &Batch,
    rng: &mut ChaCha8Rng,
    config: &LodacOConfig,
) -> ActorMetrics {
    let device = batch.obs.device();
    let b = batch.len();
    let a_dim = batch.actions.dims()[1];
    let k = config.num_policy_quantiles;
    let taus = fractions_tensor(risk_fractions(&config.risk, &uniforms(rng, k)), &device);
    let latent = prior_latent(rng, b, nets.vae.latent, config.vae_latent_clip, &device);
    let vae_a = nets.vae.decode(batch.obs.clone(), latent).detach();
    let a = nets.actor.forward(batch.obs.clone(), vae_a.clone());
    let perturbation = read((a.clone().detach() - vae_a).abs().mean());
    // The critic is only read: a copy without gradient tracking still passes gradients to the
    // actions and skips the weight gradients (as LODAC's actor step).
    let critic = nets.critic.clone().no_grad();
    let q = critic
        .forward(
            batch.obs.clone(),
            a.reshape([b, 1, a_dim]),
            taus.reshape([1, k]),
        )
        .reshape([2, b, k]);
    let (loss, rho) = actor_loss(q);
    let actor_loss_value = read(loss.clone().detach());
    let (actor, norm) = opt.actor.step(nets.actor.clone(), loss);
    nets.actor = actor;
    ActorMetrics {
        actor_loss: actor_loss_value,
        risk_value: read(rho.detach().mean()),
        perturbation,
        grad_norm: norm.to_f32(),
    }
}
