//! Backend and device selection, and seeding.
//!
//! burn 0.22 picks the backend at run time from a [`Device`] value rather than a type parameter, so a
//! model is written once and placed with [`BackendKind::device`]. The default is burn's pure-Rust CPU
//! backend `flex` with autodiff: it needs nothing but `cargo build` on every machine.

use serde::{Deserialize, Serialize};

use crate::Device;

/// Which tensor backend to run on. Serialisable so it can sit in a config file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackendKind {
    /// burn's pure-Rust CPU backend (`flex`, with SIMD kernels and rayon threads).
    #[default]
    Flex,
    /// burn's CUDA backend on the GPU with this index. Only in builds with the `cuda` feature.
    Cuda(usize),
}

/// Error for a backend this build cannot run.
#[derive(Debug, thiserror::Error)]
#[error("backend {0:?} is not available in this build (rebuild lodac with `--features cuda`)")]
pub struct BackendUnavailable(pub BackendKind);

impl BackendKind {
    /// The autodiff-enabled device of this backend: tensors created on it record gradients when they
    /// `require_grad`. Use [`Device::without_autodiff`] for inference-only work.
    pub fn device(self) -> Result<Device, BackendUnavailable> {
        match self {
            BackendKind::Flex => Ok(Device::flex().autodiff()),
            #[cfg(feature = "cuda")]
            BackendKind::Cuda(index) => Ok(Device::cuda(index).autodiff()),
            #[cfg(not(feature = "cuda"))]
            BackendKind::Cuda(_) => Err(BackendUnavailable(self)),
        }
    }
}

/// The default device: `flex` with autodiff.
pub fn default_device() -> Device {
    Device::flex().autodiff()
}

/// Seed the backend's random number generator (parameter init, [`Tensor::random`](crate::Tensor::random),
/// dropout).
///
/// flex keeps one generator per process (a mutex-guarded static), so the seed is global, not per
/// device: reproducibility needs the random draws to happen in a fixed order after the call. Models
/// built with [`MlpConfig::init`](crate::MlpConfig::init) draw all their parameters at construction
/// (not lazily at first use) for that reason.
pub fn seed(device: &Device, seed: u64) {
    device.seed(seed);
}
