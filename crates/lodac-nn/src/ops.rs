//! Tensor functions burn does not have.

use crate::Tensor;

/// `log(sum(exp(x), dim))`, numerically stable: `m + log(sum(exp(x - m), dim))` with `m = max(x, dim)`.
///
/// The max is detached: the result's gradient is `softmax(x, dim)` whatever `m` is, so tracking `m`
/// would only add backward work. Where a whole slice is `-inf` the result is `-inf` (as in PyTorch),
/// not NaN: an infinite max is replaced by 0 before it is subtracted.
///
/// # Shapes
/// - `x`: any shape `[d0, .., d(D-1)]`
/// - returns: the same rank with `dim` reduced to size 1 (keep-dim, like burn's `sum_dim`; use
///   `squeeze_dim` to drop it)
pub fn logsumexp<const D: usize>(x: Tensor<D>, dim: usize) -> Tensor<D> {
    let max = x.clone().max_dim(dim).detach();
    let max = max.clone().mask_fill(max.is_inf(), 0.0);
    (x - max.clone()).exp().sum_dim(dim).log() + max
}
