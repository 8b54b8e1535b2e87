//! LODAC's networks and its updates, as functions of (networks, optimizers, batch, random stream,
//! config). The losses are in [`super::loss`]; this module draws the randomness (fractions, policy
//! noise, CQL actions, the CQL fraction column) and runs the optimizer steps.

use lodac_nn::burn;
use lodac_nn::{
    Adam, Device, GradNorm, IqnCritic, IqnCriticConfig, Module, TanhGaussianActor,
    TanhGaussianConfig, Tensor, TensorData, normal_tensor, polyak_update, target_network,
};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;

use super::config::{Backup, CqlPushUp, LodacConfig};
use super::fractions::quantile_fractions;
use super::loss::{
    LN_HALF, actor_objective, cql_gap, cql_penalty, imitation_objective, lagrange_loss,
    quantile_huber_loss, risk_weights, td_target,
};
use crate::shared::{Batch, LogScalar, untracked};

/// The networks and learned scalars of LODAC.
#[derive(Module, Debug)]
pub struct LodacNets {
    /// The tanh-Gaussian policy `pi(a|z)`.
    pub actor: TanhGaussianActor,
    /// The twin quantile critics `Z_1, Z_2` (return quantiles).
    pub critic: IqnCritic,
    /// Polyak-averaged copy of `critic` (no gradients).
    pub target_critic: IqnCritic,
    /// The entropy temperature `beta` (SAC's `alpha`).
    pub temperature: LogScalar,
    /// The CQL Lagrange multiplier `alpha'`, stored as `log alpha'` like the temperature.
    pub cql_alpha: LogScalar,
}

impl LodacNets {
    /// Build for features `feat_dim` and actions `action_dim`: actor, then critic (parameters from the
    /// backend generator; wrap in [`lodac_nn::seeded`]). The target starts as a copy.
    pub fn new(config: &LodacConfig, feat_dim: usize, action_dim: usize, device: &Device) -> Self {
        let actor = TanhGaussianConfig::new(feat_dim, config.actor_hidden.clone(), action_dim)
            .with_log_std_bounds(config.log_std_min, config.log_std_max)
            .init(device);
        let critic = IqnCriticConfig::new(feat_dim, action_dim)
            .with_hidden(config.critic_hidden)
            .with_layers(config.critic_layers)
            .with_embedding(config.embedding)
            .init(device);
        let target_critic = target_network(&critic);
        Self {
            actor,
            critic,
            target_critic,
            temperature: LogScalar::new(config.initial_alpha, device),
            cql_alpha: LogScalar::new(config.cql_alpha.max(f64::MIN_POSITIVE), device),
        }
    }
}

/// LODAC's optimizers: one Adam per module and learned scalar.
#[derive(Clone)]
pub struct LodacOptimizers {
    /// Actor.
    pub actor: Adam,
    /// Both critics (one optimizer: the twin weights are one module).
    pub critic: Adam,
    /// Temperature.
    pub alpha: Adam,
    /// CQL Lagrange multiplier.
    pub cql_alpha: Adam,
}

/// Host values of a critic step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CriticMetrics {
    /// Quantile Huber loss, mean of the two critics.
    pub critic_loss: f32,
    /// CQL gap, mean of the two critics (0 with CQL off).
    pub cql_gap: f32,
    /// CQL penalty `alpha' (weight gap - threshold)`, mean of the two critics (0 with CQL off).
    pub cql_penalty: f32,
    /// `alpha'` used by this step (before the Lagrange step).
    pub cql_alpha: f32,
    /// Mean quantile value at the data actions, both critics, all fractions.
    pub q_mean: f32,
    /// Mean over critics and rows of the largest minus the smallest quantile value at the data action
    /// (over the step's `N` fractions).
    pub q_spread: f32,
    /// Global gradient norm of the critic step.
    pub grad_norm: f32,
}

/// Host values of an actor step, and the `log pi` the temperature step reuses.
#[derive(Clone, Debug)]
pub struct ActorMetrics {
    /// The actor loss.
    pub actor_loss: f32,
    /// `-mean(log pi(a~|z))`.
    pub entropy: f32,
    /// Mean over rows of the risk-measure estimate `min_k sum_i w p Z_k` at the policy action.
    pub risk_value: f32,
    /// Global gradient norm of the actor step.
    pub grad_norm: f32,
    /// With `lodac.bc_alpha`: the imitation term's mean squared action difference on `B_latent`.
    pub imitation_mse: Option<f32>,
    /// `log pi(a~|z)`, detached, `[B, 1]`.
    pub log_prob: Tensor<2>,
}

fn read(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

fn grad(g: &GradNorm) -> f32 {
    g.to_f32()
}

/// `M` reparameterised actions per row of `obs` from `actor`, detached, with their log-densities.
///
/// # Shapes
/// - `obs`: `[B, F]`; returns (`[B, M, A]`, `[B, M]`)
fn policy_actions(
    actor: &TanhGaussianActor,
    obs: Tensor<2>,
    m: usize,
    rng: &mut ChaCha8Rng,
) -> (Tensor<3>, Tensor<2>) {
    let [b, f] = obs.dims();
    let a = actor.action_dim;
    let rep = obs
        .unsqueeze_dim::<3>(1)
        .expand([b, m, f])
        .reshape([b * m, f]);
    let noise = normal_tensor(rng, b * m, a, &rep.device());
    let (act, logp) = actor.sample(rep, noise);
    (
        act.detach().reshape([b, m, a]),
        logp.detach().reshape([b, m]),
    )
}

/// One critic step: distributional target from the target critics at `a' ~ pi(.|z')` (the current
/// policy; CODAC uses a Polyak target policy), quantile Huber loss of both critics, plus the CQL
/// penalty (if `config.cql_enabled()`; with [`CqlPushUp::Real`] the first `config.batch_real` rows
/// of `batch` are taken as the `B_latent` rows), then the Lagrange step of `alpha'` (if `config.cql_lagrange`).
/// Randomness, in order: `N` and `N'` fractions per row, the next-action noise, then (CQL) the
/// fraction column, uniform actions, policy noise at `z`, policy noise at `z'`.
pub fn update_critic(
    nets: &mut LodacNets,
    opt: &mut LodacOptimizers,
    batch: &Batch,
    rng: &mut ChaCha8Rng,
    config: &LodacConfig,
) -> CriticMetrics {
    let device = batch.obs.device();
    let (b, a_dim) = (batch.len(), nets.actor.action_dim);
    let (n, n2) = (config.num_quantiles, config.num_target_quantiles);
    let fr = quantile_fractions(config.fractions, b, n, rng);
    let fr_next = quantile_fractions(config.fractions, b, n2, rng);
    let (tau_hat, _) = fr.to_tensors(&device);
    let (tau_next, p_next) = fr_next.to_tensors(&device);

    // The temperature in the target: the learned one (soft backup) or none (the paper's delta).
    let beta = match config.backup {
        Backup::Soft => nets.temperature.alpha(),
        Backup::Plain => Tensor::<1>::zeros([1], &device),
    };
    let noise = normal_tensor(rng, b, a_dim, &device);
    // The target and CQL actions are detached: sample them without recording a graph.
    let actor = untracked(&nets.actor);
    let (next_a, next_logp) = actor.sample(batch.next_obs.clone(), noise);
    let next_q = nets
        .target_critic
        .forward(
            batch.next_obs.clone(),
            next_a.detach().reshape([b, 1, a_dim]),
            tau_next,
        )
        .reshape([2, b, n2]);
    let y = td_target(
        batch.rewards.clone(),
        batch.not_done.clone(),
        next_q,
        next_logp.detach(),
        beta,
        config.gamma,
    );
    let q = nets
        .critic
        .forward(
            batch.obs.clone(),
            batch.actions.clone().reshape([b, 1, a_dim]),
            tau_hat.clone(),
        )
        .reshape([2, b, n]);
    let qr = quantile_huber_loss(q.clone(), y, tau_hat, p_next, config.kappa);
    let mut loss = qr.clone().sum();

    let alpha_prime = nets.cql_alpha.alpha().clamp_max(config.cql_alpha_max);
    let (mut gap_value, mut penalty_value) = (0.0, 0.0);
    if config.cql_enabled() {
        let m = rng.random_range(0..n);
        let tau_m = fr.column(m, &device);
        let mu = config.cql_uniform_actions;
        let (mut actions, mut log_density) = (Vec::new(), Vec::new());
        if mu > 0 {
            let uniform: Vec<f32> = (0..b * mu * a_dim)
                .map(|_| rng.random::<f32>() * 2.0 - 1.0)
                .collect();
            actions.push(Tensor::<3>::from_data(
                TensorData::new(uniform, [b, mu, a_dim]),
                &device,
            ));
            // Importance weight 1 / 0.5^|A|: subtract the uniform log-density |A| ln 0.5.
            log_density.push(Tensor::<2>::full([b, mu], LN_HALF * a_dim as f32, &device));
        }
        for (obs, count) in [
            (&batch.obs, config.cql_policy_actions),
            (&batch.next_obs, config.cql_next_policy_actions),
        ] {
            if count > 0 {
                let (act, logp) = policy_actions(&actor, obs.clone(), count, rng);
                actions.push(act);
                log_density.push(logp);
            }
        }
        let actions = Tensor::cat(actions, 1);
        let log_density = Tensor::cat(log_density, 1);
        let l = config.cql_actions();
        let q_cql = nets
            .critic
            .forward(batch.obs.clone(), actions, tau_m)
            .reshape([2, b, l]);
        // The push-up rows: all, or the B_latent half (the learner puts its rows first).
        let q_up = match config.cql_push_up {
            CqlPushUp::Batch => q.clone(),
            CqlPushUp::Real => q.clone().slice([0..2, 0..config.batch_real.min(b), 0..n]),
        };
        let gap = cql_gap(q_cql, log_density, q_up);
        let penalty = cql_penalty(
            gap.clone(),
            alpha_prime.clone(),
            config.cql_weight,
            config.cql_threshold,
        );
        loss = loss + penalty.clone().sum();
        gap_value = read(gap.clone().detach().mean());
        penalty_value = read(penalty.detach().mean());
        if config.cql_lagrange {
            let l_loss = lagrange_loss(
                nets.cql_alpha.log_alpha.val(),
                gap,
                config.cql_weight,
                config.cql_threshold,
                config.cql_alpha_max,
            );
            let (cql_alpha, _) = opt.cql_alpha.step(nets.cql_alpha.clone(), l_loss);
            nets.cql_alpha = cql_alpha;
        }
    }
    let q_host = q.detach();
    let q_mean = read(q_host.clone().mean());
    let spread = q_host.clone().max_dim(2) - q_host.min_dim(2);
    let q_spread = read(spread.mean());
    let critic_loss = read(qr.detach().mean());
    let (critic, norm) = opt.critic.step(nets.critic.clone(), loss);
    nets.critic = critic;
    CriticMetrics {
        critic_loss,
        cql_gap: gap_value,
        cql_penalty: penalty_value,
        cql_alpha: read(alpha_prime),
        q_mean,
        q_spread,
        grad_norm: grad(&norm),
    }
}

/// One actor step on the risk objective ([`actor_objective`]) with fresh fractions and a
/// reparameterised `a~ ~ pi(.|z)`. Randomness: `N` fractions per row, then the action noise.
pub fn update_actor(
    nets: &mut LodacNets,
    opt: &mut LodacOptimizers,
    batch: &Batch,
    rng: &mut ChaCha8Rng,
    config: &LodacConfig,
) -> ActorMetrics {
    let device = batch.obs.device();
    let (b, a_dim, n) = (batch.len(), nets.actor.action_dim, config.num_quantiles);
    let fr = quantile_fractions(config.fractions, b, n, rng);
    let rw = risk_weights(&config.risk, config.risk_weight_clamp, &fr);
    let rw = Tensor::<2>::from_data(TensorData::new(rw, [b, n]), &device);
    let (tau_hat, _) = fr.to_tensors(&device);
    let noise = normal_tensor(rng, b, a_dim, &device);
    let (a, log_prob) = nets.actor.sample(batch.obs.clone(), noise);
    // The critic is only read here: a copy without gradient tracking still passes gradients to the
    // actions, and skips the weight gradients the actor's optimizer would discard (about a third of
    // this step's backward work). Its parameters are initialised eagerly, so `no_grad` on the copy
    // leaves the online critic's flags alone (see `lodac_nn::init_params`).
    let critic = nets.critic.clone().no_grad();
    let q = critic
        .forward(batch.obs.clone(), a.clone().reshape([b, 1, a_dim]), tau_hat)
        .reshape([2, b, n]);
    let (loss, rho) = actor_objective(q, rw, log_prob.clone(), nets.temperature.alpha());
    let (loss, imitation_mse) = match config.bc_alpha {
        Some(alpha) => {
            let real = config.batch_real.min(b);
            let (loss, mse) = imitation_objective(
                loss,
                rho.clone(),
                a.slice([0..real, 0..a_dim]),
                batch.actions.clone().slice([0..real, 0..a_dim]),
                alpha,
            );
            (loss, Some(read(mse.detach())))
        }
        None => (loss, None),
    };
    let log_prob = log_prob.detach();
    let actor_loss = read(loss.clone().detach());
    let (actor, norm) = opt.actor.step(nets.actor.clone(), loss);
    nets.actor = actor;
    ActorMetrics {
        actor_loss,
        entropy: -read(log_prob.clone().mean()),
        risk_value: read(rho.detach().mean()),
        grad_norm: grad(&norm),
        imitation_mse,
        log_prob,
    }
}

/// One temperature step on the actor step's `log pi` `[B, 1]` (SAC v2):
/// `L = mean(-exp(log beta) (log pi + target_entropy))`. Returns `L`.
pub fn update_temperature(
    nets: &mut LodacNets,
    opt: &mut LodacOptimizers,
    log_prob: Tensor<2>,
    target_entropy: f64,
) -> f32 {
    let log_beta = nets.temperature.log_alpha.val().unsqueeze::<2>();
    let loss = (log_beta.exp().neg() * log_prob.detach().add_scalar(target_entropy)).mean();
    let value = read(loss.clone().detach());
    let (temperature, _) = opt.alpha.step(nets.temperature.clone(), loss);
    nets.temperature = temperature;
    value
}

/// `target <- tau * online + (1 - tau) * target` for the critics.
pub fn update_target(nets: &mut LodacNets, tau: f64) {
    nets.target_critic = polyak_update(nets.target_critic.clone(), &nets.critic, tau);
}
