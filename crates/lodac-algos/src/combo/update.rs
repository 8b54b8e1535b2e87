//! COMBO's networks, losses and update in latent space, as functions of (networks, optimizers, batch,
//! random stream).
//!
//! A batch holds `n_real` rows from `B_latent` (the encoded dataset, `D`) followed by rows from
//! `B_synthetic` (model rollouts, `d_f`). With `beta` the conservative weight and `M` action samples
//! per group (COMBO, Yu et al. 2021, eq. 2 and eq. 4; the CQL(H) estimator of Kumar et al. 2020,
//! App. F, as d3rlpy's `COMBOImpl` computes it; ANCHORS.md section 5):
//!
//! ```text
//! target:  y = r + gamma * (1 - d) * min_k Q'_k(z', a'),  a' ~ pi(.|z')     (no entropy in the backup)
//! TD:      L_TD = sum_k mean_B (Q_k(z, a) - y)^2                            (all rows, real and synthetic)
//! CQL:     for each synthetic state z (with its next state z'), 3M actions and log-densities
//!            a ~ U[-1, 1]^A              log rho = -|A| ln 2
//!            a ~ pi(.|z)                 log rho = log pi(a|z)          (detached)
//!            a ~ pi(.|z'), at z          log rho = log pi(a|z')         (detached)
//!          lse_k(z) = T * log sum_j exp((Q_k(z, a_j) - log rho_j) / T)
//!          gap_k = mean_{z in synthetic} lse_k(z) - mean_{(z, a) in real} Q_k(z, a)
//! critic:  L_Q = L_TD + beta * sum_k gap_k
//! actor:   L_pi = mean_B (alpha * log pi(a~|z) - min_k Q_k(z, a~)),  a~ ~ pi(.|z)
//! alpha:   L_alpha = mean_B (-exp(log_alpha) * (log pi(a~|z) + target_entropy))
//! ```
//!
//! The log-sum-exp over importance-weighted samples estimates `log E_{a~U} exp Q`, the soft maximum
//! that COMBO's `mu` attains (CQL(H)): the push-down acts on synthetic states only (`rho = d_f`, as
//! d3rlpy; OfflineRL-Kit's default `rho_s = "mix"` also uses real states), the push-up on real
//! state-action pairs. Unlike OfflineRL-Kit, the log-sum-exp runs over all `3M` samples of a state
//! (OfflineRL-Kit's discarded `reshape` makes it run over the 3 groups; ANCHORS.md section 5). Each
//! optimizer steps only its own module, so detaching `log rho` and the sampled actions only saves work.

use lodac_nn::{
    Adam, Device, GradNorm, TanhGaussianActor, Tensor, TwinQ, logsumexp, normal_tensor,
    polyak_update,
};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;

use super::config::ComboConfig;
use crate::shared::{Batch, LogScalar, untracked};
use crate::twin_q::{SoftActorCriticNets, SoftActorCriticSizes, TwinCriticMetrics, critic_loss};

/// The networks of COMBO's agent: SAC's, on the latent features.
pub type ComboNets = SoftActorCriticNets;

impl ComboConfig {
    /// COMBO's networks for `feat_dim` latent features and `action_dim` actions (see
    /// [`SoftActorCriticNets::new`] for the order of the draws).
    pub fn nets(&self, feat_dim: usize, action_dim: usize, device: &Device) -> ComboNets {
        let sizes = SoftActorCriticSizes {
            input_dim: feat_dim,
            action_dim,
            actor_hidden: &self.actor_hidden,
            critic_hidden: &self.critic_hidden,
            log_std_bounds: (self.log_std_min, self.log_std_max),
        };
        SoftActorCriticNets::new(&sizes, self.initial_alpha, device)
    }
}

/// The TD target `y = r + gamma * (1 - d) * min_k Q'_k(z', a')` with `a' = tanh(mean + std * noise)`
/// from `pi(.|z')`, without an entropy term (d3rlpy `soft_q_backup = False`, OfflineRL-Kit's
/// deterministic backup); detached.
///
/// # Shapes
/// - `next_obs`: `[batch, F]`, `rewards`, `not_done`: `[batch, 1]`, `noise`: `[batch, |A|]`
/// - returns: `[batch, 1]`
pub fn td_target(
    target_critic: &TwinQ,
    actor: &TanhGaussianActor,
    next_obs: Tensor<2>,
    rewards: Tensor<2>,
    not_done: Tensor<2>,
    gamma: f32,
    noise: Tensor<2>,
) -> Tensor<2> {
    let (next_a, _) = actor.sample(next_obs.clone(), noise);
    let next_q = target_critic.min_q(next_obs, next_a.detach());
    (rewards + not_done * next_q.mul_scalar(gamma)).detach()
}

/// The random inputs of [`cql_regularizer`] for `N_s` synthetic states and `M` samples per group,
/// row `i * M + j` belonging to state `i`.
#[derive(Clone, Debug)]
pub struct CqlSamples {
    /// Uniform actions in `[-1, 1]^A`, `[N_s * M, |A|]`.
    pub uniform: Tensor<2>,
    /// Standard normal noise of the samples from `pi(.|z)`, `[N_s * M, |A|]`.
    pub noise_obs: Tensor<2>,
    /// Standard normal noise of the samples from `pi(.|z')`, `[N_s * M, |A|]`.
    pub noise_next: Tensor<2>,
    /// `M`.
    pub per_state: usize,
}

impl CqlSamples {
    /// Draw them from `rng`: the uniform actions, then the noise at `z`, then at `z'`.
    pub fn draw(
        rng: &mut ChaCha8Rng,
        states: usize,
        per_state: usize,
        action_dim: usize,
        device: &Device,
    ) -> Self {
        let n = states * per_state;
        let uniform: Vec<f32> = (0..n * action_dim)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let uniform =
            Tensor::from_data(lodac_nn::TensorData::new(uniform, [n, action_dim]), device);
        let noise_obs = normal_tensor(rng, n, action_dim, device);
        let noise_next = normal_tensor(rng, n, action_dim, device);
        Self {
            uniform,
            noise_obs,
            noise_next,
            per_state,
        }
    }
}

/// The two halves of the conservative regulariser of each critic (one-element tensors with
/// gradients into the critic).
#[derive(Clone, Debug)]
pub struct CqlTerms {
    /// `mean_{z in synthetic} lse_1(z)` `[1]`.
    pub lse1: Tensor<1>,
    /// `mean_{z in synthetic} lse_2(z)` `[1]`.
    pub lse2: Tensor<1>,
    /// `mean_{(z, a) in real} Q_1(z, a)` `[1]`.
    pub data1: Tensor<1>,
    /// `mean_{(z, a) in real} Q_2(z, a)` `[1]`.
    pub data2: Tensor<1>,
}

impl CqlTerms {
    /// `gap_1 + gap_2`, to be scaled by `beta` and added to the critic loss; `[1]`.
    pub fn gap_sum(&self) -> Tensor<1> {
        self.lse1.clone() - self.data1.clone() + self.lse2.clone() - self.data2.clone()
    }
}

/// Repeat each row `m` times: row `i * m + j` of the result is row `i`.
///
/// # Shapes
/// - `x`: `[n, f]`; returns `[n * m, f]`
fn repeat_rows(x: Tensor<2>, m: usize) -> Tensor<2> {
    let [n, f] = x.dims();
    x.unsqueeze_dim::<3>(1)
        .expand([n, m, f])
        .reshape([n * m, f])
}

/// The rows [`cql_regularizer`] reads: synthetic states (pushed down) and real pairs (pushed up).
#[derive(Clone, Debug)]
pub struct CqlBatch {
    /// Synthetic states `z`, `[N_s, F]`.
    pub syn_obs: Tensor<2>,
    /// Their next states `z'` (the third group of actions is drawn there), `[N_s, F]`.
    pub syn_next_obs: Tensor<2>,
    /// Real states, `[N_r, F]`.
    pub real_obs: Tensor<2>,
    /// Real actions, `[N_r, |A|]`.
    pub real_actions: Tensor<2>,
}

impl CqlBatch {
    /// Split `batch` whose first `n_real` rows are real.
    pub fn split(batch: &Batch, n_real: usize) -> Self {
        let n_syn = batch.len() - n_real;
        Self {
            syn_obs: batch.obs.clone().narrow(0, n_real, n_syn),
            syn_next_obs: batch.next_obs.clone().narrow(0, n_real, n_syn),
            real_obs: batch.obs.clone().narrow(0, 0, n_real),
            real_actions: batch.actions.clone().narrow(0, 0, n_real),
        }
    }
}

/// COMBO's conservative regulariser (module docs, COMBO eq. 2 with the CQL(H) importance-sampled
/// log-sum-exp) for each critic: the log-sum-exp over `3M` actions at the synthetic states (their
/// next states give the third group) at temperature `temperature`, and the mean Q at the real pairs.
///
/// # Shapes
/// - `rows`: see [`CqlBatch`]; `samples`: for its `N_s` synthetic states (see [`CqlSamples`])
pub fn cql_regularizer(
    critic: &TwinQ,
    actor: &TanhGaussianActor,
    rows: &CqlBatch,
    samples: &CqlSamples,
    temperature: f32,
) -> CqlTerms {
    let (syn_obs, syn_next_obs) = (rows.syn_obs.clone(), rows.syn_next_obs.clone());
    let [ns, _] = syn_obs.dims();
    let m = samples.per_state;
    let a_dim = actor.action_dim;
    let obs_rep = repeat_rows(syn_obs, m);
    let next_rep = repeat_rows(syn_next_obs, m);
    let (a_obs, logp_obs) = actor.sample(obs_rep.clone(), samples.noise_obs.clone());
    let (a_next, logp_next) = actor.sample(next_rep, samples.noise_next.clone());
    let device = obs_rep.device();
    // log density of U[-1, 1]^A: -|A| ln 2.
    let logp_uniform = Tensor::<2>::full(
        [ns * m, 1],
        -(a_dim as f32) * std::f32::consts::LN_2,
        &device,
    );
    let obs3 = Tensor::cat(vec![obs_rep.clone(), obs_rep.clone(), obs_rep], 0);
    let act3 = Tensor::cat(
        vec![a_obs.detach(), a_next.detach(), samples.uniform.clone()],
        0,
    );
    let log_rho = Tensor::cat(vec![logp_obs, logp_next, logp_uniform], 0).detach();
    let (q1, q2) = critic.forward(obs3, act3);
    let lse = |q: Tensor<2>| {
        // [3 N_s M, 1] -> [3, N_s, M] -> [N_s, 3 M]: all samples of one state in one row.
        let x = (q - log_rho.clone())
            .reshape([3, ns, m])
            .swap_dims(0, 1)
            .reshape([ns, 3 * m]);
        logsumexp(x.div_scalar(temperature), 1)
            .mul_scalar(temperature)
            .mean()
    };
    let (d1, d2) = critic.forward(rows.real_obs.clone(), rows.real_actions.clone());
    CqlTerms {
        lse1: lse(q1),
        lse2: lse(q2),
        data1: d1.mean(),
        data2: d2.mean(),
    }
}

/// SAC's actor loss `mean(alpha * log pi(a~|z) - min_k Q_k(z, a~))` with `a~ = tanh(mean + std *
/// noise)`, and the samples' `log pi` `[batch, 1]` (detached, for [`temperature_loss`]).
///
/// # Shapes
/// - `obs`: `[batch, F]`, `noise`: `[batch, |A|]`, `alpha`: `[1]`
/// - returns: (`[1]`, `[batch, 1]`)
pub fn actor_loss(
    actor: &TanhGaussianActor,
    critic: &TwinQ,
    obs: Tensor<2>,
    noise: Tensor<2>,
    alpha: Tensor<1>,
) -> (Tensor<1>, Tensor<2>) {
    let (a, log_prob) = actor.sample(obs.clone(), noise);
    let q = critic.min_q(obs, a);
    let loss = (log_prob.clone() * alpha.detach().unsqueeze::<2>() - q).mean();
    (loss, log_prob.detach())
}

/// SAC v2's temperature loss `mean(-exp(log_alpha) * (log pi + target_entropy))` (log pi detached).
///
/// # Shapes
/// - `log_prob`: `[batch, 1]`; returns `[1]`
pub fn temperature_loss(
    temperature: &LogScalar,
    log_prob: Tensor<2>,
    target_entropy: f32,
) -> Tensor<1> {
    let log_alpha = temperature.log_alpha.val().unsqueeze::<2>(); // [1, 1]
    (log_alpha.exp().neg() * log_prob.detach().add_scalar(target_entropy)).mean()
}

/// The settings of one COMBO update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ComboStep {
    /// Discount.
    pub gamma: f32,
    /// Polyak rate of the target critics.
    pub tau: f64,
    /// `beta`, the conservative weight.
    pub conservative_weight: f32,
    /// `M`, actions per state and group.
    pub cql_action_samples: usize,
    /// `T` of the log-sum-exp.
    pub cql_temperature: f32,
    /// `Some(target entropy)` to learn alpha, `None` to keep it.
    pub target_entropy: Option<f32>,
}

impl ComboStep {
    /// The settings of `config` for `action_dim` actions.
    pub fn from_config(config: &ComboConfig, action_dim: usize) -> Self {
        Self {
            gamma: config.gamma as f32,
            tau: config.tau,
            conservative_weight: config.conservative_weight as f32,
            cql_action_samples: config.cql_action_samples,
            cql_temperature: config.cql_temperature as f32,
            target_entropy: config
                .autotune_alpha
                .then(|| config.target_entropy_for(action_dim) as f32),
        }
    }
}

/// Values of one COMBO update (one-element tensors, detached).
#[derive(Clone, Debug)]
pub struct UpdateMetrics {
    /// The twin critics' TD losses and values.
    pub critic: TwinCriticMetrics,
    /// `mean_k mean_z lse_k(z)`, the soft maximum of Q at synthetic states.
    pub cql_lse: Tensor<1>,
    /// `mean_k gap_k`: soft maximum at synthetic states minus Q at real pairs.
    pub cql_gap: Tensor<1>,
    /// `beta * sum_k gap_k`, what the regulariser adds to the critic loss.
    pub cql_penalty: Tensor<1>,
    /// The whole critic loss `L_Q`.
    pub critic_loss: Tensor<1>,
    /// `L_pi`.
    pub actor_loss: Tensor<1>,
    /// `L_alpha` (0 without autotune).
    pub alpha_loss: Tensor<1>,
    /// alpha after the update.
    pub alpha: Tensor<1>,
    /// `-mean(log pi)` of the actor step's samples.
    pub entropy: Tensor<1>,
    /// Global gradient norm of the critics.
    pub critic_grad_norm: GradNorm,
    /// Global gradient norm of the actor.
    pub actor_grad_norm: GradNorm,
}

/// One COMBO update on `batch` (first `n_real` rows real, the rest synthetic), in the order of the SAC
/// module: critic step and Polyak update of the targets, then actor step (on the updated critics), then
/// temperature step. Draws, in this order, the target-action noise `[B, |A|]`, the [`CqlSamples`] of
/// the synthetic rows, and the actor noise `[B, |A|]` from `rng`.
///
/// # Panics
/// If `n_real` is not in `1..batch.len()` (both parts must be non-empty).
pub fn update(
    nets: &mut ComboNets,
    optimizers: [&mut Adam; 3],
    batch: &Batch,
    n_real: usize,
    rng: &mut ChaCha8Rng,
    step: &ComboStep,
) -> UpdateMetrics {
    let [critic_opt, actor_opt, alpha_opt] = optimizers;
    let n = batch.len();
    assert!(
        n_real >= 1 && n_real < n,
        "COMBO batch of {n} rows with n_real = {n_real}: both parts must be non-empty"
    );
    let n_syn = n - n_real;
    let device = batch.obs.device();
    let a_dim = nets.actor.action_dim;
    let alpha = nets.temperature.alpha();

    // Critic. The target and CQL actions are detached: the actor runs without recording a graph.
    let actor = untracked(&nets.actor);
    let noise = normal_tensor(rng, n, a_dim, &device);
    let y = td_target(
        &nets.target_critic,
        &actor,
        batch.next_obs.clone(),
        batch.rewards.clone(),
        batch.not_done.clone(),
        step.gamma,
        noise,
    );
    let td = critic_loss(&nets.critic, batch.obs.clone(), batch.actions.clone(), y);
    let samples = CqlSamples::draw(rng, n_syn, step.cql_action_samples, a_dim, &device);
    let cql = cql_regularizer(
        &nets.critic,
        &actor,
        &CqlBatch::split(batch, n_real),
        &samples,
        step.cql_temperature,
    );
    let cql_penalty = cql.gap_sum().mul_scalar(step.conservative_weight);
    let critic_total = td.qf1_loss.clone() + td.qf2_loss.clone() + cql_penalty.clone();
    let critic_metrics = td.metrics(n_real);
    let cql_lse = ((cql.lse1.clone() + cql.lse2.clone()) / 2.0).detach();
    let cql_gap = (cql.gap_sum() / 2.0).detach();
    let (critic, critic_grad_norm) = critic_opt.step(nets.critic.clone(), critic_total.clone());
    nets.critic = critic;
    nets.target_critic = polyak_update(nets.target_critic.clone(), &nets.critic, step.tau);

    // Actor.
    let noise = normal_tensor(rng, n, a_dim, &device);
    let (a_loss, log_prob) = actor_loss(&nets.actor, &nets.critic, batch.obs.clone(), noise, alpha);
    let (actor, actor_grad_norm) = actor_opt.step(nets.actor.clone(), a_loss.clone());
    nets.actor = actor;
    let entropy = log_prob.clone().mean().neg();

    // Temperature.
    let alpha_loss = match step.target_entropy {
        Some(target) => {
            let loss = temperature_loss(&nets.temperature, log_prob, target);
            let (temperature, _) = alpha_opt.step(nets.temperature.clone(), loss.clone());
            nets.temperature = temperature;
            loss.detach()
        }
        None => Tensor::zeros([1], &device),
    };
    UpdateMetrics {
        critic: critic_metrics,
        cql_lse,
        cql_gap,
        cql_penalty: cql_penalty.detach(),
        critic_loss: critic_total.detach(),
        actor_loss: a_loss.detach(),
        alpha_loss,
        alpha: nets.temperature.alpha(),
        entropy,
        critic_grad_norm,
        actor_grad_norm,
    }
}
