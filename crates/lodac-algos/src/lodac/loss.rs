//! The pure loss functions of LODAC's actor-critic, each on plain tensors (no networks), so that each
//! can be checked alone against numpy (`tests/golden/make_lodac_golden.py`).
//!
//! `K` is the number of critics on the leading axis (2 for the twin critics of
//! [`IqnCritic`](lodac_nn::IqnCritic), 1 for a single critic). All values are on the **return** scale
//! (see [`crate::lodac`]).

use lodac_core::risk::RiskMeasure;
use lodac_nn::{Tensor, logsumexp};

use super::fractions::Fractions;

pub use crate::distributional::{quantile_huber_loss, td_target};

/// `ln(0.5)`: the log-density of one action coordinate uniform on `[-1, 1]`.
pub const LN_HALF: f32 = -std::f32::consts::LN_2;

/// The CQL gap of each critic at one quantile fraction per row (CODAC, codac.py:239-267,
/// ANCHORS.md 3.4; the paper's App. C estimator):
///
/// ```text
/// gap_k = (1/B) sum_b LSE_l ( q_cql_{k,b,l} - log_density_{b,l} ) - (1/(B' N)) sum_{b,i} q_data_{k,b,i}
/// ```
///
/// Both terms are means, over their own rows, so the gap does not move when every value moves by
/// the same constant: the penalty only ranks actions and states, and leaves the level of `Z` to the
/// TD loss. (LOMPO's COMBO-style term is written the same way, `1/|B| sum_B LSE - 1/|B_real|
/// sum_{B_real} Q`, ANCHORS.md 1.4. Dividing the push-up by `B N` instead, as lodac did before,
/// leaves a net push-down of `1 - B'/B` on the level of every value: on walker_walk it drove `Z`
/// down by about 0.05 per update, to -315 after 6000 updates, against returns near +20.)
///
/// `q_cql` holds `Z_k(z_b, a_l; tau_hat_{b,m})` for the `L` CQL actions of row `b` at the one fraction
/// column `m`; `log_density` is each action's proposal log-density (`|A| ln 0.5` for uniform actions,
/// the detached `log pi` for policy actions), so the LSE is the importance-sampled `log sum_a exp Z`.
/// The paper's `1/(2M)` factor inside the log is **not** included (as in CODAC): it shifts the gap by
/// the constant `-ln(L)`, which the Lagrange threshold absorbs and no gradient sees.
///
/// # Shapes
/// - `q_cql`: `[K, B, L]`; `log_density`: `[B, L]`; `q_data`: `[K, B', N]` (the data action, all
///   fractions, at the `B' <= B` push-up rows: all `B`, or the first `batch_real` of them)
/// - returns: `[K]`
pub fn cql_gap(q_cql: Tensor<3>, log_density: Tensor<2>, q_data: Tensor<3>) -> Tensor<1> {
    let [k, b, l] = q_cql.dims();
    let [_, b_up, n] = q_data.dims();
    let lse = logsumexp(q_cql - log_density.reshape([1, b, l]), 2); // [K, B, 1]
    let push_down = lse.reshape([k, b]).mean_dim(1).reshape([k]);
    let push_up = q_data.reshape([k, b_up * n]).mean_dim(1).reshape([k]);
    push_down - push_up
}

/// The CQL penalty added to each critic's loss in the Lagrange form (paper App. C; CODAC):
/// `alpha' * (weight * gap_k - threshold)`, with `alpha'` detached (CODAC's critic uses the
/// multiplier from before its own step). The threshold only shifts the value.
///
/// # Shapes
/// - `gap`: `[K]`; `alpha_prime`: `[1]`; returns `[K]`
pub fn cql_penalty(
    gap: Tensor<1>,
    alpha_prime: Tensor<1>,
    weight: f64,
    threshold: f64,
) -> Tensor<1> {
    (gap.mul_scalar(weight).sub_scalar(threshold)) * alpha_prime.detach()
}

/// The loss of `log alpha'` (paper App. C's `max_{alpha' >= 0}`; CODAC's `-0.5 (P_1 + P_2)`):
/// `-clip(exp(log alpha'), 0, alpha_max) * mean_k(weight * gap_k - threshold)`, gaps detached.
/// Gradient descent on it raises `alpha'` while the scaled gap exceeds the threshold and lowers it
/// (towards 0) otherwise.
///
/// # Shapes
/// - `log_alpha_prime`: `[1]` (the parameter); `gap`: `[K]`; returns `[1]`
pub fn lagrange_loss(
    log_alpha_prime: Tensor<1>,
    gap: Tensor<1>,
    weight: f64,
    threshold: f64,
    alpha_max: f64,
) -> Tensor<1> {
    let alpha = log_alpha_prime.exp().clamp(0.0, alpha_max);
    let excess = gap.detach().mul_scalar(weight).sub_scalar(threshold).mean();
    (alpha * excess).neg()
}

/// The risk weights `w(tau_hat_{b,i}) * p_{b,i}` of the actor objective, with `w` =
/// [`RiskMeasure::weight`] clamped from above at `clamp` (CODAC: 5; ANCHORS.md 3.5), computed in f64.
/// For CVaR with random-partition fractions, `sum_i w p Z_i` is the midpoint rule for
/// `1/(1 - alpha) int_0^{1-alpha} F^{-1}(u) du`, eq. 9 on the return scale.
///
/// # Shapes
/// - returns: `[B, N]` row-major, as `fractions`
pub fn risk_weights(risk: &RiskMeasure, clamp: Option<f64>, fractions: &Fractions) -> Vec<f32> {
    let clamp = clamp.unwrap_or(f64::INFINITY);
    fractions
        .tau_hat
        .iter()
        .zip(&fractions.weights)
        .map(|(&t, &p)| (risk.weight(f64::from(t)).min(clamp) * f64::from(p)) as f32)
        .collect()
}

/// The actor objective (ANCHORS.md 3.5; paper eq. 9 / 11 as "maximise the distorted expectation of
/// the return"): per row `rho_b = min_k sum_i rw_{b,i} Z_k(z_b, a~_b; tau_hat_{b,i})` (the min taken
/// after weighting, as CODAC), and the loss `mean_b(beta log pi(a~_b|z_b) - rho_b)`.
///
/// # Shapes
/// - `q`: `[K, B, N]` at the reparameterised actions; `risk_weights`: `[B, N]`
///   ([`risk_weights`]); `log_prob`: `[B, 1]`; `beta`: `[1]` (detached temperature)
/// - returns: (loss `[1]`, `rho` `[B]`)
pub fn actor_objective(
    q: Tensor<3>,
    risk_weights: Tensor<2>,
    log_prob: Tensor<2>,
    beta: Tensor<1>,
) -> (Tensor<1>, Tensor<1>) {
    let [_, b, n] = q.dims();
    let weighted = (q * risk_weights.reshape([1, b, n])).sum_dim(2); // [K, B, 1]
    let rho = weighted.min_dim(0).reshape([b]);
    let entropy_term = (log_prob * beta.reshape([1, 1])).reshape([b]);
    ((entropy_term - rho.clone()).mean(), rho)
}

/// TD3+BC's actor loss (Fujimoto and Gu 2021, their eq. 3 with an entropy-regularised objective in
/// place of `-Q`; [`super::LodacConfig::bc_alpha`]): `alpha * objective / mean_b |rho_b| +
/// mean_{r, j} (a~_{r, j} - a_{r, j})^2`. The scale `mean |rho|` is detached, as TD3+BC's `lambda`.
///
/// # Shapes
/// - `objective`: `[1]` ([`actor_objective`]'s loss); `rho`: `[B]` ([`actor_objective`]'s);
///   `actions`: `[R, |A|]` reparameterised actions of the `B_latent` rows; `data_actions`: `[R, |A|]`
/// - returns: (loss `[1]`, the mean squared difference `[1]`)
pub fn imitation_objective(
    objective: Tensor<1>,
    rho: Tensor<1>,
    actions: Tensor<2>,
    data_actions: Tensor<2>,
    alpha: f64,
) -> (Tensor<1>, Tensor<1>) {
    // A floor keeps a critic whose values are all exactly zero (a fresh one can be) from dividing by 0.
    let lambda = rho
        .detach()
        .abs()
        .mean()
        .clamp_min(1e-6)
        .recip()
        .mul_scalar(alpha);
    let mse = (actions - data_actions).powi_scalar(2).mean();
    (objective * lambda + mse.clone(), mse)
}
