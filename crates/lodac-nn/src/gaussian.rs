//! Diagonal-Gaussian helpers for the world model (eq. 7's KL and log-likelihoods, LOMPO's penalty).

use crate::Tensor;

/// `0.5 * ln(2 pi)`.
pub const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// `KL(N(mean_q, std_q) || N(mean_p, std_p))` summed over the last axis (the stochastic dimensions, as
/// LOMPO's `Independent` distributions do; ANCHORS.md section 1.3):
/// `sum(ln(std_p / std_q) + (std_q^2 + (mean_q - mean_p)^2) / (2 std_p^2) - 1/2)`.
///
/// # Shapes
/// - all four: the same shape `[.., S]`
/// - returns: `[.., 1]` (the last axis reduced, kept)
pub fn gaussian_kl<const D: usize>(
    mean_q: Tensor<D>,
    std_q: Tensor<D>,
    mean_p: Tensor<D>,
    std_p: Tensor<D>,
) -> Tensor<D> {
    let var_ratio = (std_q.clone() / std_p.clone()).square();
    let t = ((mean_q - mean_p) / std_p).square();
    // ln(std_p / std_q) = -0.5 ln(var_ratio)
    ((var_ratio.clone() + t - var_ratio.log())
        .mul_scalar(0.5)
        .sub_scalar(0.5))
    .sum_dim(D - 1)
}

/// `log N(x; mean, std)` summed over the last axis.
///
/// # Shapes
/// - `x`, `mean`, `std`: the same shape `[.., S]` (or broadcastable to it)
/// - returns: `[.., 1]`
pub fn gaussian_log_prob<const D: usize>(
    x: Tensor<D>,
    mean: Tensor<D>,
    std: Tensor<D>,
) -> Tensor<D> {
    let z = (x - mean) / std.clone();
    let s = z.dims()[D - 1] as f64;
    (z.square().mul_scalar(-0.5) - std.log())
        .sum_dim(D - 1)
        .sub_scalar(s * HALF_LN_2PI)
}

/// `log N(x; mean, 1)` summed over the last axis: the unit-variance likelihood of eq. 7's image and
/// reward terms (LOMPO: `Normal(mean, 1)`; ANCHORS.md section 1.3), `-0.5 (x - mean)^2 - 0.5 ln(2 pi)`
/// per element.
///
/// # Shapes
/// - `x`, `mean`: the same shape `[.., S]`
/// - returns: `[.., 1]`
pub fn unit_gaussian_log_prob<const D: usize>(x: Tensor<D>, mean: Tensor<D>) -> Tensor<D> {
    let s = x.dims()[D - 1] as f64;
    (x - mean)
        .square()
        .sum_dim(D - 1)
        .mul_scalar(-0.5)
        .sub_scalar(s * HALF_LN_2PI)
}
