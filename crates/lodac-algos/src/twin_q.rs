//! The MSE twin critics ([`TwinQ`]) of SAC, LOMPO and COMBO: the soft actor-critic networks of SAC
//! and COMBO, each critic's TD loss and the mean Q over a part of the batch.

use lodac_nn::{
    Device, Module, TanhGaussianActor, TanhGaussianConfig, Tensor, TwinQ, TwinQConfig, burn,
    target_network,
};

use crate::Metric;
use crate::shared::{LogScalar, scalar, twin_mean};

/// The networks of a soft actor-critic over twin MSE critics: SAC's ([`crate::sac::SacNets`]) and
/// COMBO's ([`crate::combo::ComboNets`]), which differ only in their sizes and inputs.
#[derive(Module, Debug)]
pub struct SoftActorCriticNets {
    /// The tanh-Gaussian policy.
    pub actor: TanhGaussianActor,
    /// The two Q networks.
    pub critic: TwinQ,
    /// Polyak-averaged copy of `critic` (no gradients).
    pub target_critic: TwinQ,
    /// The SAC temperature `alpha`.
    pub temperature: LogScalar,
}

/// The sizes of [`SoftActorCriticNets`].
#[derive(Clone, Debug)]
pub struct SoftActorCriticSizes<'a> {
    /// Input features (SAC: the observation; COMBO: the latent feature).
    pub input_dim: usize,
    /// Action dimensions `|A|`.
    pub action_dim: usize,
    /// The actor's hidden layers.
    pub actor_hidden: &'a [usize],
    /// Each critic's hidden layers.
    pub critic_hidden: &'a [usize],
    /// `(min, max)` clamp of the actor's log standard deviation.
    pub log_std_bounds: (f32, f32),
}

impl SoftActorCriticNets {
    /// Build: actor, then `q1`, `q2` (parameters from the backend generator; wrap in
    /// [`lodac_nn::seeded`]). The target critics start as copies, the temperature at `initial_alpha`.
    pub fn new(sizes: &SoftActorCriticSizes, initial_alpha: f64, device: &Device) -> Self {
        let (min, max) = sizes.log_std_bounds;
        let actor = TanhGaussianConfig::new(
            sizes.input_dim,
            sizes.actor_hidden.to_vec(),
            sizes.action_dim,
        )
        .with_log_std_bounds(min, max)
        .init(device);
        let critic = TwinQConfig::new(
            sizes.input_dim,
            sizes.action_dim,
            sizes.critic_hidden.to_vec(),
        )
        .init(device);
        Self {
            target_critic: target_network(&critic),
            critic,
            actor,
            temperature: LogScalar::new(initial_alpha, device),
        }
    }
}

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

impl CriticLoss {
    /// The logged values of these losses, detached, on a batch whose first `n_real` rows come from
    /// `B_latent` and the rest from `B_synthetic`.
    pub fn metrics(&self, n_real: usize) -> TwinCriticMetrics {
        let n = self.q1.dims()[0];
        TwinCriticMetrics {
            qf1_loss: self.qf1_loss.clone().detach(),
            qf2_loss: self.qf2_loss.clone().detach(),
            qf1_value: self.q1.clone().mean().detach(),
            qf2_value: self.q2.clone().mean().detach(),
            q_real: twin_mean_rows(&self.q1, &self.q2, 0, n_real),
            q_synthetic: twin_mean_rows(&self.q1, &self.q2, n_real, n - n_real),
        }
    }
}

/// Values of the twin MSE critics in one update (one-element tensors, detached).
#[derive(Clone, Debug)]
pub struct TwinCriticMetrics {
    /// `mean((Q_1 - y)^2)` over the batch.
    pub qf1_loss: Tensor<1>,
    /// `mean((Q_2 - y)^2)` over the batch.
    pub qf2_loss: Tensor<1>,
    /// `mean(Q_1(z, a))` over the batch.
    pub qf1_value: Tensor<1>,
    /// `mean(Q_2(z, a))` over the batch.
    pub qf2_value: Tensor<1>,
    /// `mean_k mean(Q_k(z, a))` over the `B_latent` rows.
    pub q_real: Tensor<1>,
    /// `mean_k mean(Q_k(z, a))` over the `B_synthetic` rows (their stored actions).
    pub q_synthetic: Tensor<1>,
}

impl TwinCriticMetrics {
    /// The tags of docs/metrics.md, read back: `critic_loss` and `q_mean` (each the twins' mean: one
    /// name per quantity across the algorithms), then `between`, then `q_real` and `q_synthetic`.
    pub fn tagged(&self, between: &[Metric]) -> Vec<Metric> {
        let mut tags = vec![
            (
                "critic_loss",
                twin_mean(scalar(&self.qf1_loss), scalar(&self.qf2_loss)),
            ),
            (
                "q_mean",
                twin_mean(scalar(&self.qf1_value), scalar(&self.qf2_value)),
            ),
        ];
        tags.extend_from_slice(between);
        tags.push(("q_real", scalar(&self.q_real)));
        tags.push(("q_synthetic", scalar(&self.q_synthetic)));
        tags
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
