//! ELU as one fused operation with its own backward pass.
//!
//! burn's `activation::elu` is five kernels (`x <= 0`, `exp`, `- 1`, `* alpha`, `mask_where`) and
//! about as many backward ones, each an autodiff node and a pass over memory; `mask_where` alone is a
//! slow indexed loop on burn's CPU backend. In LOMPO's update at the `paper` shapes (ELU critics and
//! actor) the composed ELU was half the time: `mask_where` 32% and `expf` 12% of `perf`'s samples
//! (docs/performance.md, session 18). Here the forward is one pass and the backward one more, from
//! the saved input (alpha = 1, PyTorch's default and the only value the networks use):
//!
//! ```text
//! y  = x                 if x > 0,   exp(x) - 1   otherwise
//! dx = dy                if x > 0,   dy exp(x)    if x <= 0,   NaN for a NaN x
//! ```
//!
//! The backward recomputes `exp(x)` from the input, as burn's `exp` backward does. `exp` is
//! [`exp_nonpositive`], not libm's: a call to libm keeps the loop
//! scalar, and in LOMPO's `cpu` update on an AVX2 CPU libm's `expf` and the ELU's element loops were 40%
//! of the time (docs/performance.md, session 21). The loops are compiled for AVX2 and chosen at run
//! time. So values and gradients equal the composed ops' to within 1 ulp of `exp` (`tests/it/elu.rs`:
//! both against an `f64` reference), no longer bit for bit, and they are right in one place where the
//! composed op is not: for `x > 88.7` (`exp` overflows to infinity) burn's backward adds `0 * inf =
//! NaN` from the masked branch, the fused one gives `dy`. Implemented on burn's CPU backend; [`elu`]
//! falls back to burn's ops on any other backend.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::{DType, TensorData};
use multiversion::multiversion;
use rayon::prelude::*;

use crate::Tensor;
use crate::exp_kernel::exp_nonpositive;
use crate::flex_util::{contiguous, values};
use crate::gemm_conv::applies_on;

/// Elements per parallel task: element-wise work, so the split changes no value.
const CHUNK: usize = 16 * 1024;

/// `x` for `x > 0`, else `exp(x) - 1`, written as burn's `elu` computes it (`x <= 0` picks the
/// exponential branch, so a NaN input stays NaN). `exp` is computed on every lane and selected, so
/// that the loop around it is vectorized.
#[inline(always)]
fn elu_value(x: f32) -> f32 {
    let e = exp_nonpositive(x);
    if x <= 0.0 { e - 1.0 } else { x }
}

/// `dy` for `x > 0`, else `dy exp(x)`; NaN for a NaN input, as burn's composed backward gives. The
/// `+ 0.0` is the zero gradient that burn's `mask_where` backward adds from the other branch: it
/// turns a `-0.0` into `+0.0` exactly as the composed ops do.
#[inline(always)]
fn elu_grad(x: f32, dy: f32) -> f32 {
    let e = exp_nonpositive(x);
    let negative = dy * e + 0.0;
    if x > 0.0 {
        dy
    } else if x <= 0.0 {
        negative
    } else {
        x
    }
}

// The element loops, compiled for AVX2 (and the baseline) and chosen at run time. The arithmetic
// has no fused multiply-add, so each version gives the same bits.
#[multiversion(targets("x86_64+avx2", "aarch64+neon"))]
fn elu_values_into(xs: &[f32], out: &mut [f32]) {
    for (o, &x) in out.iter_mut().zip(xs) {
        *o = elu_value(x);
    }
}

#[multiversion(targets("x86_64+avx2", "aarch64+neon"))]
fn elu_grads_into(xs: &[f32], dys: &[f32], out: &mut [f32]) {
    for ((o, &x), &dy) in out.iter_mut().zip(xs).zip(dys) {
        *o = elu_grad(x, dy);
    }
}

/// ELU of `xs` (with `dys`: its input gradient) into a new vector, in parallel chunks.
fn map_elements(xs: &[f32], dys: Option<&[f32]>) -> Vec<f32> {
    let mut out = vec![0.0f32; xs.len()];
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(i, o)| {
        let start = i * CHUNK;
        let x = &xs[start..start + o.len()];
        match dys {
            Some(dys) => elu_grads_into(x, &dys[start..start + o.len()], o),
            None => elu_values_into(x, o),
        }
    });
    out
}

/// The fused ELU as a burn backend extension: implemented on burn's CPU backend (`Flex`) and, with
/// its backward pass, under autodiff.
#[backend_extension(Flex, Autodiff)]
pub trait EluBackend: Backend {
    /// ELU (alpha 1) of `x`, any shape.
    fn fused_elu(x: FloatTensor<Self>) -> FloatTensor<Self>;

    /// Its input gradient from the input `x` and `dy` (same shape). Not differentiable.
    fn fused_elu_backward(x: FloatTensor<Self>, dy: FloatTensor<Self>) -> FloatTensor<Self>;
}

impl EluBackend for Flex {
    fn fused_elu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let shape = x.shape();
        let x = contiguous(x);
        let y = map_elements(values(&x), None);
        FloatTensor::<Flex>::from_data(TensorData::new(y, shape))
    }

    fn fused_elu_backward(x: FloatTensor<Self>, dy: FloatTensor<Self>) -> FloatTensor<Self> {
        let shape = x.shape();
        let (x, dy) = (contiguous(x), contiguous(dy));
        let dx = map_elements(values(&x), Some(values(&dy)));
        FloatTensor::<Flex>::from_data(TensorData::new(dx, shape))
    }
}

/// The fused op's backward. State: the input `x` (an inner-backend tensor, shared, not copied).
#[derive(Debug)]
struct EluBackward;

impl<B: Backend + EluBackend> Backward<B, 1> for EluBackward {
    type State = FloatTensor<B>;

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [node_x] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        if let Some(node) = node_x {
            grads.register::<B>(node.id, B::fused_elu_backward(ops.state, dy));
        }
    }
}

impl<B: Backend + EluBackend, C: CheckpointStrategy> EluBackend for Autodiff<B, C> {
    fn fused_elu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        match EluBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let x = x.into_primitive();
                let y = B::fused_elu(x.clone());
                prep.finish(x, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::fused_elu(x.into_primitive())),
        }
    }

    fn fused_elu_backward(x: FloatTensor<Self>, dy: FloatTensor<Self>) -> FloatTensor<Self> {
        FloatTensor::<Self>::new(B::fused_elu_backward(
            x.into_primitive(),
            dy.into_primitive(),
        ))
    }
}

/// ELU with alpha 1: the fused operation on burn's CPU backend (f32), burn's
/// `activation::elu` elsewhere.
///
/// # Shapes
/// - `x`: any; returns the same shape
pub fn elu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if x.dtype() == DType::F32 && applies_on(&x.device()) {
        Tensor::from_dispatch(<Dispatch as EluBackend>::fused_elu(x.into_dispatch()))
    } else {
        burn::tensor::activation::elu(x, 1.0)
    }
}
