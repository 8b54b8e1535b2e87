//! Tanh-squashed Gaussian policy (SAC's actor) and twin Q critics.
//!
//! The actor follows CleanRL's `sac_continuous_action.py` and CORL's SAC-N: an MLP trunk whose last layer
//! outputs the mean and the log standard deviation of a diagonal Gaussian over pre-squash actions `u`;
//! actions are `a = tanh(u)`, inside the `[-1, 1]` box of every lodac task (so no action scale or bias).
//! One output layer of width `2 |A|` is used instead of two heads of width `|A|`: the two are the same
//! function with the same PyTorch-default initialisation (both heads have fan-in = last hidden width).
//!
//! The log-std is clamped to `[log_std_min, log_std_max]` with defaults `[-5, 2]`, CORL SAC-N's hard clamp
//! (CleanRL uses the same bounds through a tanh rescaling; CODAC's `GaussianPolicy` uses `[-20, 2]`,
//! ANCHORS.md 3.2). The bounds are fields of [`TanhGaussianConfig`], so the LODAC agent can pick CODAC's.
//!
//! Noise is passed in: callers draw it on the host from a [`SeedTree`](lodac_core::SeedTree) stream (see
//! [`standard_normal`](crate::standard_normal)), so that results never depend on the backend's
//! process-global generator.

use serde::{Deserialize, Serialize};

use crate::{Activation, Device, Mlp, MlpConfig, Module, Tensor};

/// `ln(2)`.
const LN_2: f32 = std::f32::consts::LN_2;
/// `0.5 * ln(2 pi)`, the Gaussian log-density constant.
const HALF_LOG_2PI: f32 = 0.918_938_5;

/// Shape and options of a [`TanhGaussianActor`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TanhGaussianConfig {
    /// Observation features.
    pub obs_dim: usize,
    /// Hidden layer widths of the trunk (SAC: `[256, 256]`).
    pub hidden: Vec<usize>,
    /// Action dimension `|A|`.
    pub action_dim: usize,
    /// Non-linearity of the trunk (SAC: ReLU).
    pub activation: Activation,
    /// Lower clamp of the log standard deviation (CORL / CleanRL: -5; CODAC: -20).
    pub log_std_min: f32,
    /// Upper clamp of the log standard deviation (all references: 2).
    pub log_std_max: f32,
}

impl TanhGaussianConfig {
    /// ReLU trunk, log-std clamped to `[-5, 2]`.
    pub fn new(obs_dim: usize, hidden: impl Into<Vec<usize>>, action_dim: usize) -> Self {
        Self {
            obs_dim,
            hidden: hidden.into(),
            action_dim,
            activation: Activation::Relu,
            log_std_min: -5.0,
            log_std_max: 2.0,
        }
    }

    /// Set the log-std clamp.
    pub fn with_log_std_bounds(mut self, min: f32, max: f32) -> Self {
        self.log_std_min = min;
        self.log_std_max = max;
        self
    }

    /// Build on `device` (parameters drawn now, from the backend generator: seed it first, see
    /// [`seeded`](crate::seeded)).
    pub fn init(&self, device: &Device) -> TanhGaussianActor {
        TanhGaussianActor {
            net: MlpConfig::new(self.obs_dim, self.hidden.clone(), 2 * self.action_dim)
                .with_activation(self.activation)
                .init(device),
            action_dim: self.action_dim,
            log_std_min: self.log_std_min,
            log_std_max: self.log_std_max,
        }
    }
}

/// A tanh-squashed diagonal Gaussian policy. Parameters: `net.*` (an [`Mlp`] with output `2 |A|`: the
/// first `|A|` columns are the mean, the last `|A|` the log-std).
#[derive(Module, Debug)]
pub struct TanhGaussianActor {
    /// Trunk and output layer.
    pub net: Mlp,
    /// `|A|`.
    #[module(skip)]
    pub action_dim: usize,
    /// Lower log-std clamp.
    #[module(skip)]
    pub log_std_min: f32,
    /// Upper log-std clamp.
    #[module(skip)]
    pub log_std_max: f32,
}

impl TanhGaussianActor {
    /// Mean and clamped log-std of the pre-squash Gaussian.
    ///
    /// # Shapes
    /// - `obs`: `[batch, obs_dim]`
    /// - returns: (`mean` `[batch, |A|]`, `log_std` `[batch, |A|]`)
    pub fn forward(&self, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let out = self.net.forward(obs);
        let a = self.action_dim;
        let mean = out.clone().narrow(1, 0, a);
        let log_std = out
            .narrow(1, a, a)
            .clamp(self.log_std_min, self.log_std_max);
        (mean, log_std)
    }

    /// A reparameterised sample `a = tanh(mean + std * noise)` and its log-density under the squashed
    /// distribution:
    ///
    /// ```text
    /// log pi(a|s) = sum_i [ -noise_i^2 / 2 - log_std_i - ln(2 pi) / 2 ]     (Gaussian log-density of u)
    ///             - sum_i 2 (ln 2 - u_i - softplus(-2 u_i))                 (log |d tanh(u) / du|)
    /// ```
    ///
    /// The second line is `log(1 - tanh(u)^2)` written stably (CleanRL and the SAC paper's App. C use
    /// `log(1 - a^2 + 1e-6)`, which is biased near the box edges; this form is exact, as in
    /// `torch.distributions.TanhTransform`). `(u - mean) / std` equals `noise` exactly, so the noise is
    /// used directly; gradients reach `mean` and `log_std` through `u` and the `-log_std` term.
    ///
    /// # Shapes
    /// - `obs`: `[batch, obs_dim]`
    /// - `noise`: `[batch, |A|]`, standard normal
    /// - returns: (`action` `[batch, |A|]` in `(-1, 1)`, `log_prob` `[batch, 1]`)
    pub fn sample(&self, obs: Tensor<2>, noise: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let (mean, log_std) = self.forward(obs);
        let u = mean + log_std.clone().exp() * noise.clone();
        let gaussian = (noise.square().mul_scalar(-0.5) - log_std).sub_scalar(HALF_LOG_2PI);
        let neg_2u = u.clone().mul_scalar(-2.0);
        let correction = (u.clone().neg().add_scalar(LN_2)
            - burn::tensor::activation::softplus(neg_2u, 1.0))
        .mul_scalar(2.0);
        let log_prob = (gaussian - correction).sum_dim(1);
        (u.tanh(), log_prob)
    }

    /// The deterministic action `tanh(mean)` (evaluation).
    ///
    /// # Shapes
    /// - `obs`: `[batch, obs_dim]`
    /// - returns: `[batch, |A|]`
    pub fn mean_action(&self, obs: Tensor<2>) -> Tensor<2> {
        self.forward(obs).0.tanh()
    }
}

/// Shape of a [`TwinQ`]: two independent Q networks on `[obs, action]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TwinQConfig {
    /// Observation features.
    pub obs_dim: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// Hidden widths of each Q network (SAC: `[256, 256]`).
    pub hidden: Vec<usize>,
    /// Non-linearity (SAC: ReLU).
    pub activation: Activation,
}

impl TwinQConfig {
    /// ReLU networks.
    pub fn new(obs_dim: usize, action_dim: usize, hidden: impl Into<Vec<usize>>) -> Self {
        Self {
            obs_dim,
            action_dim,
            hidden: hidden.into(),
            activation: Activation::Relu,
        }
    }

    /// Build on `device`: `q1` first, then `q2` (parameters drawn now).
    pub fn init(&self, device: &Device) -> TwinQ {
        let cfg = MlpConfig::new(self.obs_dim + self.action_dim, self.hidden.clone(), 1)
            .with_activation(self.activation);
        let q1 = cfg.init(device);
        let q2 = cfg.init(device);
        TwinQ { q1, q2 }
    }
}

/// Two Q networks (clipped double Q, Fujimoto et al. 2018, as used by SAC). Parameters `q1.*`, `q2.*`.
#[derive(Module, Debug)]
pub struct TwinQ {
    /// First Q network.
    pub q1: Mlp,
    /// Second Q network.
    pub q2: Mlp,
}

impl TwinQ {
    /// Both Q values of `(obs, action)`.
    ///
    /// # Shapes
    /// - `obs`: `[batch, obs_dim]`, `action`: `[batch, |A|]`
    /// - returns: (`q1` `[batch, 1]`, `q2` `[batch, 1]`)
    pub fn forward(&self, obs: Tensor<2>, action: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let x = Tensor::cat(vec![obs, action], 1);
        (self.q1.forward(x.clone()), self.q2.forward(x))
    }

    /// `min(q1, q2)`.
    ///
    /// # Shapes
    /// - `obs`: `[batch, obs_dim]`, `action`: `[batch, |A|]`
    /// - returns: `[batch, 1]`
    pub fn min_q(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let (q1, q2) = self.forward(obs, action);
        q1.min_pair(q2)
    }
}
