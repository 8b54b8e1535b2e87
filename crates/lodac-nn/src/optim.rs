//! Adam with PyTorch's defaults and global-norm gradient clipping, one call per update.
//!
//! burn's `AdamConfig` defaults to `epsilon = 1e-5` and its gradient clipping works per parameter
//! tensor; the reference implementations use PyTorch's `Adam(eps=1e-8)` and
//! `clip_grad_norm_(params, max_norm)`, which clips the norm of *all* gradients taken together. Both
//! are set here explicitly.

use burn::module::{ModuleVisitor, Param, ParamId};
use burn::optim::ModuleOptimizer;
use burn::optim::decay::WeightDecayConfig;
use serde::{Deserialize, Serialize};

pub use burn::optim::GradientsParams;

use crate::{Module, Tensor};

/// Adam settings; `Default` is PyTorch's `torch.optim.Adam` with `lr = 1e-3` and no clipping.
///
/// The update (PyTorch's, bias-corrected, epsilon outside the square root), per parameter `p` with
/// gradient `g` at step `t = 1, 2, ..`:
///
/// ```text
/// g  <- g + weight_decay * p                      (L2 penalty, as torch.optim.Adam; not AdamW)
/// m  <- beta1 * m + (1 - beta1) * g
/// v  <- beta2 * v + (1 - beta2) * g^2
/// p  <- p - lr * (m / (1 - beta1^t)) / (sqrt(v / (1 - beta2^t)) + eps)
/// ```
///
/// burn's Adam computes exactly this (in the algebraically equal form
/// `m * sqrt(1-beta2^t)/(1-beta1^t) / (sqrt(v) + eps*sqrt(1-beta2^t))`); this struct only fixes the
/// defaults and adds the global clipping before it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// Decay of the first moment (PyTorch: 0.9).
    pub beta1: f32,
    /// Decay of the second moment (PyTorch: 0.999).
    pub beta2: f32,
    /// Added to the bias-corrected root second moment (PyTorch: 1e-8; burn's own default is 1e-5).
    pub eps: f32,
    /// L2 penalty added to the gradient (PyTorch: 0).
    pub weight_decay: f32,
    /// Clip the global gradient norm to this value before the update (`None`: no clipping).
    pub max_grad_norm: Option<f32>,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
            max_grad_norm: None,
        }
    }
}

impl AdamConfig {
    /// PyTorch defaults with this learning rate.
    pub fn new(lr: f64) -> Self {
        Self {
            lr,
            ..Self::default()
        }
    }

    /// Clip the global gradient norm to `max_norm` before each update.
    pub fn with_max_grad_norm(mut self, max_norm: f32) -> Self {
        self.max_grad_norm = Some(max_norm);
        self
    }

    /// Set the L2 penalty.
    pub fn with_weight_decay(mut self, weight_decay: f32) -> Self {
        self.weight_decay = weight_decay;
        self
    }

    /// Build the optimizer (its moment state starts empty and is keyed by parameter id).
    pub fn init(&self) -> Adam {
        let mut burn_config = burn::optim::AdamConfig::new()
            .with_beta_1(self.beta1)
            .with_beta_2(self.beta2)
            .with_epsilon(self.eps);
        if self.weight_decay != 0.0 {
            burn_config =
                burn_config.with_weight_decay(Some(WeightDecayConfig::new(self.weight_decay)));
        }
        Adam {
            // No burn-side clipping: it would clip per parameter.
            inner: burn_config.init(),
            config: self.clone(),
        }
    }
}

/// The global gradient norm of one update, as a one-element tensor so that reading it (a device sync
/// on a GPU) happens only when the caller logs it.
#[derive(Clone, Debug)]
pub struct GradNorm(pub Tensor<1>);

impl GradNorm {
    /// The norm as a number (before clipping). Reads the value back from the device.
    pub fn to_f32(&self) -> f32 {
        self.0.clone().into_scalar::<f32>()
    }
}

/// Adam over all parameters of one module. The moment state belongs to the parameters' ids, so use
/// one `Adam` per module (or per set of modules stepped together).
#[derive(Clone)]
pub struct Adam {
    inner: ModuleOptimizer,
    config: AdamConfig,
}

impl Adam {
    /// The settings.
    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// Change the learning rate for later steps (schedules).
    pub fn set_lr(&mut self, lr: f64) {
        self.config.lr = lr;
    }

    /// The moment state (first and second moments and step count of every parameter stepped so far) as
    /// bytes, in burn's burnpack format, keyed by [`ParamId`]. Restore it with
    /// [`load_state`](Self::load_state) into an optimizer whose module has the *same parameter ids*: a
    /// checkpoint stores them ([`CheckpointWriter::add_module`](crate::CheckpointWriter::add_module)) and
    /// [`CheckpointReader::load_module_with_ids`](crate::CheckpointReader::load_module_with_ids) restores
    /// them. [`CheckpointWriter::add_optimizer`](crate::CheckpointWriter::add_optimizer) does both halves.
    pub fn state_bytes(&self) -> Result<Vec<u8>, String> {
        self.inner
            .into_bytes()
            .map(|b| b.to_vec())
            .map_err(|e| format!("serialising Adam state: {e:?}"))
    }

    /// Replace the moment state with one written by [`state_bytes`](Self::state_bytes).
    ///
    /// # Errors
    /// If the bytes are not such a state. burn 0.22.1's loader panics on some corrupt states (a
    /// state tensor without a parameter id, `module_optimizer.rs:277`; a state of the wrong shape, a
    /// tensor operation error) instead of returning its error; that panic is caught here and returned as an error, and the state is left as it was
    /// (the default panic hook still prints burn's message to stderr).
    pub fn load_state(&mut self, bytes: &[u8]) -> Result<(), String> {
        let bytes = burn::tensor::Bytes::from_bytes_vec(bytes.to_vec());
        let inner = self.inner.clone();
        let loaded =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| inner.from_bytes(bytes)))
                .map_err(|panic| {
                    let why = panic
                        .downcast_ref::<&str>()
                        .map(|s| s.to_string())
                        .or_else(|| panic.downcast_ref::<String>().cloned())
                        .unwrap_or_else(|| "no message".to_string());
                    format!("reading Adam state: corrupt state (burn's loader panicked: {why})")
                })?;
        self.inner = loaded.map_err(|e| format!("reading Adam state: {e:?}"))?;
        Ok(())
    }

    /// Backpropagate `loss`, clip, and update `model`'s parameters: the whole training update in one
    /// call. burn's optimizer takes the module by value and returns the updated one.
    ///
    /// Only `model`'s own gradients are used; other modules the loss flows through are untouched
    /// (their gradients are computed and dropped).
    ///
    /// # Shapes
    /// - `loss`: `[1]` (a scalar loss, e.g. from `.mean()`)
    pub fn step<M: Module>(&mut self, model: M, loss: Tensor<1>) -> (M, GradNorm) {
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        self.step_grads(model, grads)
    }

    /// Like [`step`](Self::step) with gradients already extracted, e.g. when one backward pass feeds
    /// several modules: `let mut g = loss.backward(); let ga = GradientsParams::from_module(&mut g, &a);`.
    pub fn step_grads<M: Module>(&mut self, model: M, mut grads: GradientsParams) -> (M, GradNorm) {
        let norm = match self.config.max_grad_norm {
            Some(max_norm) => clip_grad_norm(&model, &mut grads, max_norm),
            None => global_grad_norm(&model, &grads),
        };
        let model = self.inner.step(self.config.lr, model, grads);
        (model, norm)
    }
}

/// Sums the squared gradients of all of a module's parameters.
struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    total: Option<Tensor<1>>,
    seen: Vec<ParamId>,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        // A parameter shared by two submodules is visited twice; count it once.
        if self.seen.contains(&param.id) {
            return;
        }
        self.seen.push(param.id);
        if let Some(g) = self.grads.get::<D>(param.id) {
            let sq = g.square().sum();
            self.total = Some(match self.total.take() {
                Some(t) => t + sq,
                None => sq,
            });
        }
    }
}

/// Multiplies every gradient of a module by one scalar.
struct Scale<'a> {
    grads: &'a mut GradientsParams,
    scale: Tensor<1>,
    seen: Vec<ParamId>,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        // A parameter shared by two submodules is visited twice; scale it once.
        if self.seen.contains(&param.id) {
            return;
        }
        if let Some(g) = self.grads.remove::<D>(param.id) {
            let scale = self.scale.clone().unsqueeze::<D>();
            self.grads.register::<D>(param.id, g * scale);
            self.seen.push(param.id);
        }
    }
}

/// `sqrt(sum over all of module's parameters of sum(grad^2))`, the norm PyTorch's `clip_grad_norm_`
/// returns. Parameters without a gradient count as zero.
///
/// # Shapes
/// - returns: `[1]`
pub fn global_grad_norm<M: Module>(module: &M, grads: &GradientsParams) -> GradNorm {
    let mut v = SquaredNorm {
        grads,
        total: None,
        seen: Vec::new(),
    };
    module.visit(&mut v);
    let total = match v.total {
        Some(t) => t.sqrt(),
        // No gradients at all: norm 0. Any device works for a constant; take the module's.
        None => {
            let device = module.devices().into_iter().next().unwrap_or_default();
            Tensor::<1>::zeros([1], &device.without_autodiff())
        }
    };
    GradNorm(total)
}

/// Global-norm gradient clipping, as PyTorch's `clip_grad_norm_(params, max_norm)`: with `total` the
/// [`global_grad_norm`], scales every gradient by `min(1, max_norm / (total + 1e-6))` (the 1e-6 is
/// PyTorch's, against division by zero). Returns the norm *before* clipping. The scale is computed on
/// the device, so nothing is read back.
pub fn clip_grad_norm<M: Module>(
    module: &M,
    grads: &mut GradientsParams,
    max_norm: f32,
) -> GradNorm {
    let norm = global_grad_norm(module, grads);
    let scale = norm
        .0
        .clone()
        .add_scalar(1e-6)
        .recip()
        .mul_scalar(max_norm)
        .clamp_max(1.0);
    let mut v = Scale {
        grads,
        scale,
        seen: Vec::new(),
    };
    module.visit(&mut v);
    norm
}
