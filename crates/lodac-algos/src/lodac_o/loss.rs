//! The pure loss functions of LODAC-O on plain tensors (no networks), each checked against numpy
//! (`tests/golden/make_lodac_o_golden.py`). `C` is the number of critics on the leading axis (2 for
//! [`IqnCritic`](lodac_nn::IqnCritic)). All values are on the **return** scale (see
//! [`crate::lodac_o`]).

use lodac_core::risk::RiskMeasure;
use lodac_nn::{Tensor, TensorData};

use crate::distributional::{quantile_huber_loss, td_target};

/// The BCQ / O-RAAC VAE loss (ORAAC.py, ANCHORS.md 4.3):
///
/// ```text
/// recon = mean_{b,a} (a_hat - a)^2
/// kl    = mean_{b,l} -1/2 (1 + 2 log_std - mean^2 - exp(2 log_std))      (KL(N(mean, std) || N(0, I)))
/// loss  = recon + kl_weight * kl
/// ```
///
/// Both means run over rows **and** coordinates, as BCQ's `F.mse_loss` and `.mean()`.
///
/// # Shapes
/// - `recon`, `actions`: `[B, A]`; `mean`, `log_std`: `[B, L]`
/// - returns: (loss `[1]`, recon `[1]`, kl `[1]`)
pub fn vae_loss(
    recon: Tensor<2>,
    actions: Tensor<2>,
    mean: Tensor<2>,
    log_std: Tensor<2>,
    kl_weight: f64,
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    let rec = (recon - actions).square().mean();
    let two_log_std = log_std.mul_scalar(2.0);
    let kl = (two_log_std.clone().add_scalar(1.0) - mean.square() - two_log_std.exp())
        .mean()
        .mul_scalar(-0.5);
    (rec.clone() + kl.clone().mul_scalar(kl_weight), rec, kl)
}

/// O-RAAC's critic loss (ANCHORS.md 4.3) with fractions shared by the whole batch:
///
/// ```text
/// y_{b,j}  = r_b + gamma (1 - d_b) min_c Zbar_c(z'_b, a'_b; tau'_j)
/// loss_c   = mean_{b,i,j} |tau_i - 1{y_j - Z_{c,b,i} < 0}| * H_kappa(y_{b,j} - Z_{c,b,i})
/// ```
///
/// A plain mean over `i` **and** `j` (O-RAAC's scale, `1/N'` times IQN's sum over `j`), via
/// [`quantile_huber_loss`] with uniform target weights `1 / N'` and [`td_target`] without an entropy
/// term. The min over the twin target critics is taken per fraction (clipped double-Q; O-RAAC has
/// one critic).
///
/// # Shapes
/// - `pred`: `[C, B, N]` at the data actions; `rewards`, `not_done`: `[B, 1]`;
///   `next_q`: `[C, B, N']` at `a'`; `taus`: `[N]`
/// - returns: (loss per critic `[C]`, target `[B, N']`)
pub fn critic_loss(
    pred: Tensor<3>,
    rewards: Tensor<2>,
    not_done: Tensor<2>,
    next_q: Tensor<3>,
    taus: Tensor<1>,
    kappa: f64,
    gamma: f64,
) -> (Tensor<1>, Tensor<2>) {
    let [_, b, n] = pred.dims();
    let [_, _, n2] = next_q.dims();
    let device = pred.device();
    let no_entropy = Tensor::<2>::zeros([b, 1], &device);
    let beta = Tensor::<1>::zeros([1], &device);
    let y = td_target(rewards, not_done, next_q, no_entropy, beta, gamma);
    let tau_hat = taus.reshape([1, n]).expand([b, n]);
    let weights = Tensor::<2>::full([b, n2], 1.0 / n2 as f32, &device);
    (
        quantile_huber_loss(pred, y.clone(), tau_hat, weights, kappa),
        y,
    )
}

/// The fractions of the actor's risk estimate: `tau_k = risk.distort(u_k)` for uniforms
/// `u_k ~ U(0, 1)`, so that `mean_k Z(tau_k)` estimates the distorted expectation of the return.
/// For `CVaR_alpha` this is `tau ~ U(0, 1 - alpha)`, the worst `1 - alpha` of returns (this
/// project's convention; O-RAAC's code samples `U(0, alpha)` for its `alpha = 0.1`). Computed in
/// f64, kept inside `[1e-6, 1 - 1e-6]`.
///
/// # Shapes
/// - `u`: `[K]`; returns `[K]`
pub fn risk_fractions(risk: &RiskMeasure, u: &[f64]) -> Vec<f32> {
    u.iter()
        .map(|&x| (risk.distort(x) as f32).clamp(1e-6, 1.0 - 1e-6))
        .collect()
}

/// The actor loss `-mean_b rho_b` with the per-row risk estimate
/// `rho_b = min_c mean_k Z_c(z_b, pi(z_b, a_vae_b); tau_k)` at the fractions of
/// [`risk_fractions`] (O-RAAC's `-mean_{b,k} Z`, here with the min over the twin critics taken after
/// the mean over fractions, as LODAC's actor).
///
/// # Shapes
/// - `q`: `[C, B, K]`; returns (loss `[1]`, `rho` `[B]`)
pub fn actor_loss(q: Tensor<3>) -> (Tensor<1>, Tensor<1>) {
    let [_, b, _] = q.dims();
    let rho = q.mean_dim(2).min_dim(0).reshape([b]);
    (rho.clone().mean().neg(), rho)
}

/// Fractions on the device.
///
/// # Shapes
/// - returns `[N]`
pub(crate) fn fractions_tensor(taus: Vec<f32>, device: &lodac_nn::Device) -> Tensor<1> {
    let n = taus.len();
    Tensor::from_data(TensorData::new(taus, [n]), device)
}
