//! Backend and device selection, and seeding.
//!
//! burn 0.22 picks the backend at run time from a [`Device`] value rather than a type parameter, so a
//! model is written once and placed with [`BackendKind::device`]. The default is burn's pure-Rust CPU
//! backend `flex` with autodiff: it needs nothing but `cargo build` on every machine.
//!
//! There is no `cuda` feature yet: burn 0.22.1's `cuda` feature pulls in `cubecl-llvm`, whose build
//! script (`tracel-llvm-bundler`) downloads an LLVM bundle from the network at build time, so
//! `cargo check --features cuda` fails on an offline machine. [`BackendKind::Cuda`] exists so that
//! configs can name it; adding the feature means `cuda = ["burn/cuda"]` in this crate's
//! `Cargo.toml` and a `Device::cuda(index).autodiff()` arm in [`BackendKind::device`].

use serde::{Deserialize, Serialize};

use burn::module::{ModuleVisitor, Param};

use crate::{Device, Module, Tensor};

/// Which tensor backend to run on. Serialisable so it can sit in a config file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackendKind {
    /// burn's pure-Rust CPU backend (`flex`, with SIMD kernels and rayon threads).
    #[default]
    Flex,
    /// burn's CUDA backend on the GPU with this index. Not available in this build (see the module
    /// docs); [`BackendKind::device`] returns an error for it.
    Cuda(usize),
}

/// Error for a backend this build cannot run.
#[derive(Debug, thiserror::Error)]
#[error("backend {0:?} is not available in this build of lodac (only `flex`, the CPU backend)")]
pub struct BackendUnavailable(pub BackendKind);

impl BackendKind {
    /// The autodiff-enabled device of this backend: tensors created on it record gradients when they
    /// `require_grad`. Use [`Device::without_autodiff`] for inference-only work.
    pub fn device(self) -> Result<Device, BackendUnavailable> {
        match self {
            BackendKind::Flex => Ok(Device::flex().autodiff()),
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
/// device: reproducibility needs the random draws to happen in a fixed order after the call. burn's
/// layers draw their parameters lazily, at first use; [`init_params`] draws them at construction
/// instead ([`MlpConfig::init`](crate::MlpConfig::init) calls it).
pub fn seed(device: &Device, seed: u64) {
    device.seed(seed);
}

/// Visits every float parameter and reads it, which runs a lazy initialiser.
struct ForceInit;

impl ModuleVisitor for ForceInit {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let _ = param.val();
    }
}

/// Draw all of `module`'s lazily initialised parameters now, in visiting order. Call it right after
/// building a module from burn layers (`LinearConfig::init`, ...).
///
/// burn 0.22 initialises a parameter at its first use, and clones share that pending initialiser.
/// Without this, (a) the random draws happen in first-use order rather than construction order, and
/// (b) `let target = online.clone().no_grad();` also turns off gradients of `online`, because
/// `no_grad` on a not-yet-initialised clone edits the shared initialiser (observed in 0.22.1).
pub fn init_params<M: Module>(module: M) -> M {
    module.visit(&mut ForceInit);
    module
}

/// Serialises [`seeded`] sections: flex's generator is process-global.
static SEED_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Seed the backend generator and run `build` (e.g. construct networks) while holding a process-wide
/// lock, so that two threads building models at once (parallel tests, two learners) cannot interleave
/// their parameter draws. The draws of `build` are then a pure function of `seed_value` and the order of
/// construction inside `build`. Do not call `seeded` again from inside `build` (the lock is not
/// re-entrant).
pub fn seeded<R>(device: &Device, seed_value: u64, build: impl FnOnce() -> R) -> R {
    let _guard = SEED_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    seed(device, seed_value);
    build()
}
