//! Helpers of the MSE twin critics (LOMPO's and COMBO's [`TwinQ`]): each critic's TD loss and the
//! mean Q over a part of the batch.

use lodac_nn::{Tensor, TwinQ};

/// The critic's losses on one batch and its Q values (with gradients, for the caller to reduce).
#[derive(Clone, Debug)]
pub struct CriticLoss {
    /// `mean((Q_1(z, a) - y)^2)` `[1]`.
    pub qf1_loss: Tensor<1>,
    /// `mean((Q_2(z, a) - y)^2)` `[1]`.
    pub qf2_loss: Tensor<1>,
    /// `Q_1(z, a)` `[batch, 1]`.
    pub q1: Tensor<2>,
    /// `Q_2(z, a)` `[batch, 1]`.
    pub q2: Tensor<2>,
}

/// The MSE of each critic to `y` (LOMPO's critic loss is `qf1_loss + qf2_loss`).
///
/// # Shapes
/// - `obs`: `[batch, F]`, `actions`: `[batch, |A|]`, `y`: `[batch, 1]`
pub fn critic_loss(critic: &TwinQ, obs: Tensor<2>, actions: Tensor<2>, y: Tensor<2>) -> CriticLoss {
    let (q1, q2) = critic.forward(obs, actions);
    CriticLoss {
        qf1_loss: (q1.clone() - y.clone()).square().mean(),
        qf2_loss: (q2.clone() - y).square().mean(),
        q1,
        q2,
    }
}

/// `mean_k mean(Q_k)` over rows `[start, start + len)`, detached; `[1]`.
pub(crate) fn twin_mean_rows(
    q1: &Tensor<2>,
    q2: &Tensor<2>,
    start: usize,
    len: usize,
) -> Tensor<1> {
    let part = |q: &Tensor<2>| q.clone().narrow(0, start, len).mean();
    ((part(q1) + part(q2)) / 2.0).detach()
}
