//! Backend and device selection, and seeding.
//!
//! burn 0.22 picks the backend at run time from a [`Device`] value rather than a type parameter, so a
//! model is written once and placed with [`BackendKind::device`]. The default is burn's pure-Rust CPU
//! backend `flex` with autodiff: it needs nothing but `cargo build` on every machine.
//!
//! The GPU backend is burn's `wgpu` (cargo feature `wgpu` of this crate and of the `lodac` binary):
//! Vulkan, Metal or DX12 through wgpu, with no build script that downloads anything, so it builds on
//! an offline machine once its crates are fetched. There is no `cuda` feature: burn 0.22.1's `cuda`
//! pulls in `cubecl-llvm`, whose build script (`tracel-llvm-bundler`) downloads an LLVM bundle at build
//! time, so `cargo check --features cuda` fails offline. [`BackendKind::Cuda`] exists so that configs
//! can name it and get a clear error; adding it means `cuda = ["burn/cuda"]` in this crate's
//! `Cargo.toml` and a `Device::cuda(index).autodiff()` arm in [`BackendKind::device`].
//!
//! The GEMM convolutions and the fused twin layer norm are CPU kernels (`flex` only); on another
//! backend the same layers run burn's own ops, with the same parameters and results up to the order
//! of floating-point sums.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use burn::module::{ModuleVisitor, Param};

use crate::{Device, Module, Tensor};

/// Which tensor backend to run on, written as a string in configs (`run.device`): `flex` (the CPU),
/// `wgpu` (wgpu's default adapter, a high-power GPU first), `wgpu:N` (the N-th discrete GPU) or
/// `cuda:N` (not available in any build yet, see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum BackendKind {
    /// burn's pure-Rust CPU backend (`flex`, with SIMD kernels and rayon threads).
    #[default]
    Flex,
    /// burn's wgpu backend on its default adapter (`None`) or on the discrete GPU of this index.
    /// Needs the `wgpu` feature.
    Wgpu(Option<usize>),
    /// burn's CUDA backend on the GPU with this index. Not available in this build (see the module
    /// docs); [`BackendKind::device`] returns an error for it.
    Cuda(usize),
}

impl fmt::Display for BackendKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BackendKind::Flex => write!(f, "flex"),
            BackendKind::Wgpu(None) => write!(f, "wgpu"),
            BackendKind::Wgpu(Some(i)) => write!(f, "wgpu:{i}"),
            BackendKind::Cuda(i) => write!(f, "cuda:{i}"),
        }
    }
}

/// A `run.device` value that names no backend.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown device `{0}`: expected `flex`, `wgpu`, `wgpu:N` or `cuda:N` (N a GPU index)")]
pub struct UnknownDevice(pub String);

impl FromStr for BackendKind {
    type Err = UnknownDevice;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let unknown = || UnknownDevice(s.to_string());
        let index = |i: &str| i.parse::<usize>().map_err(|_| unknown());
        match s.split_once(':') {
            None if s == "flex" => Ok(BackendKind::Flex),
            None if s == "wgpu" => Ok(BackendKind::Wgpu(None)),
            Some(("wgpu", i)) => Ok(BackendKind::Wgpu(Some(index(i)?))),
            Some(("cuda", i)) => Ok(BackendKind::Cuda(index(i)?)),
            _ => Err(unknown()),
        }
    }
}

impl TryFrom<String> for BackendKind {
    type Error = UnknownDevice;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<BackendKind> for String {
    fn from(kind: BackendKind) -> Self {
        kind.to_string()
    }
}

impl schemars::JsonSchema for BackendKind {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "BackendKind".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "string",
            "pattern": "^(flex|wgpu|wgpu:[0-9]+|cuda:[0-9]+)$",
        })
    }
}

/// Why a backend cannot run here.
#[derive(Debug, thiserror::Error)]
pub enum BackendUnavailable {
    /// The build has no such backend.
    #[error("device `{0}` is not available in this build of lodac: {hint}", hint = not_built_hint(*.0))]
    NotBuilt(BackendKind),
    /// The build has it, but the machine offers no device for it.
    #[error("device `{kind}`: {why}; use `--set run.device=flex` for the CPU")]
    NoDevice {
        /// What was asked for.
        kind: BackendKind,
        /// What the backend found.
        why: String,
    },
}

/// How to get a backend this build lacks.
fn not_built_hint(kind: BackendKind) -> &'static str {
    match kind {
        BackendKind::Wgpu(_) => {
            "build it with `--features wgpu` (cargo build --release --features wgpu)"
        }
        _ => {
            "burn's CUDA backend downloads LLVM while it builds, so lodac has no `cuda` feature; use `wgpu`"
        }
    }
}

impl BackendKind {
    /// The autodiff-enabled device of this backend: tensors created on it record gradients when they
    /// `require_grad`. Use [`Device::without_autodiff`] for inference-only work. A GPU backend is
    /// checked for a device first, so that a machine without one gets an error, not a panic at the
    /// first tensor.
    pub fn device(self) -> Result<Device, BackendUnavailable> {
        match self {
            BackendKind::Flex => Ok(default_device()),
            BackendKind::Wgpu(index) => wgpu_device(self, index),
            BackendKind::Cuda(_) => Err(BackendUnavailable::NotBuilt(self)),
        }
    }
}

#[cfg(feature = "wgpu")]
fn wgpu_device(kind: BackendKind, index: Option<usize>) -> Result<Device, BackendUnavailable> {
    use burn::tensor::{DeviceKind, DeviceType};
    // wgpu panics when it initialises without an adapter: ask what there is first. The adapter
    // probe itself can panic inside wgpu on a broken driver, so it is caught and reported.
    let found = std::panic::catch_unwind(|| Device::enumerate(DeviceType::Wgpu).into_vec().len())
        .map_err(|_| BackendUnavailable::NoDevice {
        kind,
        why: "wgpu failed while looking for an adapter (no usable GPU driver?)".into(),
    })?;
    if found == 0 {
        return Err(BackendUnavailable::NoDevice {
            kind,
            why: "wgpu found no adapter (no GPU, or no Vulkan / Metal / DX12 driver)".into(),
        });
    }
    let device_kind = match index {
        None => DeviceKind::DefaultDevice,
        Some(i) => DeviceKind::DiscreteGpu(i),
    };
    Ok(Device::wgpu(device_kind).autodiff())
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device(kind: BackendKind, _index: Option<usize>) -> Result<Device, BackendUnavailable> {
    Err(BackendUnavailable::NotBuilt(kind))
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_names_parse_and_print_back() {
        for (text, kind) in [
            ("flex", BackendKind::Flex),
            ("wgpu", BackendKind::Wgpu(None)),
            ("wgpu:1", BackendKind::Wgpu(Some(1))),
            ("cuda:0", BackendKind::Cuda(0)),
        ] {
            assert_eq!(text.parse::<BackendKind>(), Ok(kind), "{text}");
            assert_eq!(kind.to_string(), text);
        }
        for bad in ["gpu", "wgpu:", "wgpu:x", "cuda", "flex:0", "Flex", ""] {
            let err = bad.parse::<BackendKind>().expect_err(bad);
            assert!(err.to_string().contains(&format!("`{bad}`")), "{err}");
        }
    }

    #[test]
    fn the_cpu_device_is_flex_with_autodiff() {
        let device = BackendKind::Flex.device().expect("flex is in every build");
        assert!(device.is_autodiff());
        assert!(crate::gemm_conv::applies_on(&device));
    }

    #[test]
    fn cuda_is_refused_with_the_reason() {
        let err = BackendKind::Cuda(0).device().expect_err("no cuda build");
        assert!(err.to_string().contains("downloads LLVM"), "{err}");
    }

    #[cfg(not(feature = "wgpu"))]
    #[test]
    fn wgpu_without_the_feature_says_how_to_build_it() {
        let err = BackendKind::Wgpu(None).device().expect_err("not built");
        assert!(err.to_string().contains("--features wgpu"), "{err}");
    }
}
