//! Neural-network layer of lodac: the only crate that names the tensor backend.
//!
//! Everything above this crate builds models from [`Tensor`], [`Module`] and the helpers here, and never
//! depends on `burn` directly (it is re-exported as [`burn`] for deriving modules). What is here is what
//! burn 0.22 lacks or sets differently from PyTorch, which the paper's reference code uses:
//!
//! - [`device`] — backend selection ([`BackendKind`]: pure-Rust CPU `flex`, or wgpu's GPU backend with
//!   the `wgpu` feature; no CUDA, see [`device`]) and [`seed`].
//! - [`mlp`] — [`Mlp`] with PyTorch-default initialisation and optional LayerNorm.
//! - [`optim`] — [`Adam`] with PyTorch's defaults (eps 1e-8, not burn's 1e-5) and *global-norm* gradient
//!   clipping (burn clips per parameter only), one call per update.
//! - [`polyak`] — [`polyak_update`] for target networks.
//! - [`actor`] — [`TanhGaussianActor`] (SAC's tanh-squashed Gaussian policy) and [`TwinQ`] critics.
//! - [`iqn`] — [`IqnCritic`]: twin implicit quantile critics (CODAC's `QuantileMlp`) as one batched
//!   network.
//! - [`twin_norm`] — the twin critics' LayerNorm and activation fused into one CPU operation with its
//!   own backward pass ([`gemm_conv`] does the same for the world model's convolutions).
//! - [`twin_linear`] — the twin critics' linear layer as one CPU operation with its own backward
//!   pass, the same bits as burn's matmul and add without their output copies.
//! - [`noise`] — standard normal noise drawn on the host from a seeded generator.
//! - [`ops`] — [`logsumexp`].
//! - [`checkpoint`] — named modules and tensors in one safetensors file with JSON metadata, shape-checked
//!   loading, atomic writes.
//!
//! # Conventions
//!
//! Tensors have no backend type parameter in burn 0.22: a [`Tensor<D>`] lives on a [`Device`], and
//! gradients are recorded only for tensors created on an autodiff device ([`Device::autodiff`]).
//! Linear weights are stored `[d_input, d_output]` (burn's row layout), the transpose of PyTorch's
//! `[out, in]`.
//!
//! # A module, a training step, a target network
//!
//! ```
//! use lodac_nn::burn; // the derive below expands to `burn::...` paths
//! use lodac_nn::{
//!     AdamConfig, Mlp, MlpConfig, Module, Tensor, default_device, polyak_update, seed, target_network,
//! };
//!
//! #[derive(Module, Debug)]
//! struct Critic {
//!     q: Mlp,
//! }
//!
//! let device = default_device(); // flex + autodiff
//! seed(&device, 0);
//! let mut critic = Critic { q: MlpConfig::new(4, [32, 32], 1).init(&device) };
//! // A target network: a copy that never records gradients.
//! let mut target = target_network(&critic);
//! let mut opt = AdamConfig::new(3e-4).with_max_grad_norm(10.0).init();
//!
//! let obs = Tensor::<2>::zeros([8, 4], &device);
//! let y = Tensor::<2>::ones([8, 1], &device);
//! let loss = (critic.q.forward(obs) - y).square().mean(); // [1]
//! let (updated, grad_norm) = opt.step(critic, loss); // the optimizer takes the module by value
//! critic = updated;
//! target = polyak_update(target, &critic, 0.005);
//! assert!(grad_norm.to_f32() > 0.0);
//! # let _ = target;
//! ```

pub mod actor;
pub mod checkpoint;
pub mod conv;
pub mod device;
pub mod elu;
pub mod exp_kernel;
mod flex_util;
pub mod gaussian;
pub mod gemm_conv;
pub mod gru;
pub mod iqn;
pub mod mlp;
pub mod noise;
pub mod ops;
pub mod optim;
pub mod polyak;
pub mod rssm;
pub mod twin_linear;
pub mod twin_norm;
pub mod world_model;

/// The tensor library, re-exported so that other crates can `#[derive(Module)]` without naming it in
/// their own `Cargo.toml` (write `use lodac_nn::burn;` next to the derive).
pub use burn;

pub use burn::module::{Module, Param};
pub use burn::tensor::{Bool, Device, Distribution, Int, Tensor, TensorData};

pub use actor::{TanhGaussianActor, TanhGaussianConfig, TwinQ, TwinQConfig};
pub use checkpoint::{
    CHECKPOINT_FORMAT_VERSION, CheckpointError, CheckpointMeta, CheckpointReader, CheckpointWriter,
    HostTensor, load_module_from, module_param_ids, module_tensors,
};
pub use conv::{
    ConvDecoder, ConvDecoderConfig, ConvEncoder, ConvEncoderConfig, images_to_tensor,
    tensor_to_images,
};
pub use device::{
    BackendKind, BackendUnavailable, UnknownDevice, default_device, init_params, seed, seeded,
};
pub use gaussian::{gaussian_kl, gaussian_log_prob, unit_gaussian_log_prob};
pub use gru::{GruCell, GruCellConfig};
pub use iqn::{IqnCritic, IqnCriticConfig, TwinLayerNorm, TwinLinear};
pub use mlp::{Activation, Mlp, MlpConfig};
pub use noise::{normal_tensor, standard_normal};
pub use ops::logsumexp;
pub use optim::{Adam, AdamConfig, GradNorm, GradientsParams, clip_grad_norm, global_grad_norm};
pub use polyak::{polyak_update, target_network};
pub use rssm::{EnsembleHeads, LatentSeq, Rssm, RssmConfig};
pub use twin_norm::{NormActivation, twin_norm_act};
pub use world_model::{REWARD_MIN_STD, WorldModel, WorldModelNetConfig};
