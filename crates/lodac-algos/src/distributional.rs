//! The distributional losses both IQN agents share (LODAC and LODAC-O): the quantile Huber loss of
//! eq. 4 and the distributional TD target. Each is on plain tensors, checked against numpy in
//! `tests/it/lodac_golden.rs` (`tests/golden/make_lodac_golden.py`). Values are on the return scale.

use lodac_nn::Tensor;

/// The quantile Huber loss of eq. 4 over all `N x N'` pairs (CODAC's `quantile_regression_loss`,
/// dsac.py:14-28, ANCHORS.md 3.4), per critic:
///
/// ```text
/// delta_{b,i,j} = target_{b,j} - pred_{k,b,i}
/// L_kappa(delta) = delta^2 / (2 kappa)      if |delta| < kappa
///                = |delta| - kappa / 2      otherwise                 (eq. 4; = smooth_l1 with beta = kappa)
/// rho_{k,b,i,j}  = |tau_hat_{b,i} - 1{delta < 0}| * L_kappa(delta) * p'_{b,j}
/// loss_k         = (1 / (B N)) sum_{b,i} sum_j rho_{k,b,i,j}
/// ```
///
/// The indicator is `1/2` at `delta = 0` (CODAC's `sign(.)/2 + 1/2`) and is not differentiated;
/// `target` should be detached. With uniform fractions `p' = 1/N'`, the sum over `j` is IQN's mean.
///
/// # Shapes
/// - `pred`: `[K, B, N]`; `target`: `[B, N']`; `tau_hat`: `[B, N]`; `target_weights`: `[B, N']`
/// - returns: `[K]`
pub fn quantile_huber_loss(
    pred: Tensor<3>,
    target: Tensor<2>,
    tau_hat: Tensor<2>,
    target_weights: Tensor<2>,
    kappa: f64,
) -> Tensor<1> {
    let [k, b, n] = pred.dims();
    let [_, n2] = target.dims();
    let delta = target.reshape([1, b, 1, n2]) - pred.reshape([k, b, n, 1]); // [K, B, N, N']
    let abs = delta.clone().abs();
    let clipped = abs.clone().clamp_max(kappa);
    // c (|d| - c/2) / kappa with c = min(|d|, kappa): both branches of eq. 4 in one smooth expression.
    let huber = (clipped.clone() * (abs - clipped.mul_scalar(0.5))).div_scalar(kappa);
    let below = delta.detach().sign().mul_scalar(-0.5).add_scalar(0.5); // 1{delta < 0}, 1/2 at 0
    let asym = (tau_hat.reshape([1, b, n, 1]) - below).abs();
    let rho = asym * huber * target_weights.reshape([1, b, 1, n2]);
    rho.sum_dim(3).reshape([k, b * n]).mean_dim(1).reshape([k])
}

/// The distributional TD target (eq. 8's `r + gamma Q(eta', z', a')`, with SAC's entropy term as in
/// CODAC, ANCHORS.md 3.4), per target fraction `j`:
/// `y_{b,j} = r_b + gamma (1 - terminal_b) (min_k Z'_{k,b,j} - beta log pi(a'_b|z'_b))`.
/// The min over the twin target critics is taken per fraction. Detached.
///
/// # Shapes
/// - `rewards`, `not_done`, `next_log_prob`: `[B, 1]`; `next_q`: `[K, B, N']`; `beta`: `[1]`
/// - returns: `[B, N']`
pub fn td_target(
    rewards: Tensor<2>,
    not_done: Tensor<2>,
    next_q: Tensor<3>,
    next_log_prob: Tensor<2>,
    beta: Tensor<1>,
    gamma: f64,
) -> Tensor<2> {
    let [_, b, n2] = next_q.dims();
    let min_q = next_q.min_dim(0).reshape([b, n2]);
    let soft = min_q - next_log_prob * beta.reshape([1, 1]);
    (rewards + not_done * soft.mul_scalar(gamma)).detach()
}
