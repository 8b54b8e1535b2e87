//! LOMPO's latent world model as one module: [`ConvEncoder`], [`Rssm`] with `K` prior heads, a reward
//! MLP and a [`ConvDecoder`] (ANCHORS.md section 1.2; DESIGN.md section 6). The ELBO of eq. 7 and its
//! training live in `lodac-algos` (`world_model`); this module only holds the networks.

use crate::{
    Activation, ConvDecoder, ConvDecoderConfig, ConvEncoder, ConvEncoderConfig, Device, Mlp,
    MlpConfig, Module, Rssm, RssmConfig, Tensor,
};

/// Shape of a [`WorldModel`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldModelNetConfig {
    /// Action size `A`.
    pub action: usize,
    /// Stochastic state size `S` (LOMPO 64).
    pub stoch: usize,
    /// Deterministic state size `D` (LOMPO 256).
    pub deter: usize,
    /// Hidden width of the RSSM layers and of the reward MLP (LOMPO 256).
    pub hidden: usize,
    /// Prior heads `K` (LOMPO 7).
    pub heads: usize,
    /// Conv depth `d` (LOMPO 32).
    pub depth: usize,
    /// Minimum std (LOMPO 0.1).
    pub min_std: f64,
    /// Learn the reward's standard deviation with a second head (`sigma(feat) = softplus(raw) +`
    /// [`REWARD_MIN_STD`]); `false`: LOMPO's unit variance.
    pub learned_reward_std: bool,
}

/// Floor of a learned reward standard deviation (the latents' `min_std` of LOMPO / Dreamer).
pub const REWARD_MIN_STD: f64 = 0.1;

impl WorldModelNetConfig {
    /// Feature size `D + S`.
    pub fn feature_size(&self) -> usize {
        self.deter + self.stoch
    }

    /// Build all four parts, in the order encoder, RSSM, reward, decoder (their parameters are drawn
    /// in that order from the backend's generator; see [`seed`](crate::seed)).
    pub fn init(&self, device: &Device) -> WorldModel {
        let enc = ConvEncoderConfig { depth: self.depth };
        let encoder = enc.init(device);
        let rssm = RssmConfig {
            stoch: self.stoch,
            deter: self.deter,
            hidden: self.hidden,
            action: self.action,
            embed: enc.embed_size(),
            heads: self.heads,
            min_std: self.min_std,
        }
        .init(device);
        // LOMPO's reward head: DenseDecoder((), 2, 256, elu) (lompo.py:240).
        let reward = MlpConfig::new(self.feature_size(), [self.hidden, self.hidden], 1)
            .with_activation(Activation::Elu)
            .init(device);
        let decoder = ConvDecoderConfig {
            input: self.feature_size(),
            depth: self.depth,
        }
        .init(device);
        // Built last, so that a model without it draws the same parameters as before.
        let reward_std = self.learned_reward_std.then(|| {
            MlpConfig::new(self.feature_size(), [self.hidden, self.hidden], 1)
                .with_activation(Activation::Elu)
                .init(device)
        });
        WorldModel {
            encoder,
            rssm,
            reward,
            decoder,
            reward_std,
        }
    }
}

/// The world model's networks.
///
/// Checkpoint names are prefixed by field: `encoder.convs.{i}.*`, `rssm.*` (see [`Rssm`]),
/// `reward.*` (see [`Mlp`]), `decoder.*` (see [`ConvDecoder`]), and with a learned reward std
/// `reward_std.*`.
#[derive(Module, Debug)]
pub struct WorldModel {
    /// Image to embedding.
    pub encoder: ConvEncoder,
    /// Latent dynamics.
    pub rssm: Rssm,
    /// Feature to reward mean (unit-variance Gaussian).
    pub reward: Mlp,
    /// Feature to image mean (unit-variance Gaussian).
    pub decoder: ConvDecoder,
    /// Feature to the raw reward std (`None`: unit variance).
    pub reward_std: Option<Mlp>,
}

impl WorldModel {
    /// Predicted reward means.
    ///
    /// # Shapes
    /// - `feat`: `[.., D + S]`
    /// - returns: `[..]` with the last axis kept as size 1: `[.., 1]`
    pub fn reward_mean<const R: usize>(&self, feat: Tensor<R>) -> Tensor<R> {
        self.reward.forward(feat)
    }

    /// Predicted reward standard deviations, `softplus(raw) + REWARD_MIN_STD`; `None` for a model with
    /// LOMPO's unit-variance reward.
    ///
    /// # Shapes
    /// - `feat`: `[.., D + S]`
    /// - returns: `[.., 1]`
    pub fn reward_std<const R: usize>(&self, feat: Tensor<R>) -> Option<Tensor<R>> {
        self.reward_std.as_ref().map(|head| {
            crate::burn::tensor::activation::softplus(head.forward(feat), 1.0)
                .add_scalar(REWARD_MIN_STD)
        })
    }

    /// Number of scalar parameters.
    pub fn num_params(&self) -> usize {
        self.num_params_inner()
    }

    fn num_params_inner(&self) -> usize {
        Module::num_params(self)
    }
}
