//! The twin critics' LayerNorm and the activation after it, as one fused operation with its own
//! backward pass.
//!
//! Written with burn's ops, `act(LN(x) * gamma + beta)` over `[2, rows, H]` is nine forward kernels
//! (mean, centring, square, mean, add, sqrt, division, scale, shift) and the activation, and about
//! fifteen backward ones, each a pass over the whole tensor plus an autodiff node. In LODAC's critic
//! step those passes were most of the time (docs/performance.md, session 11's profile: almost no
//! GEMM, element-wise ops over `[2, rows, 128]`). Here the forward is one pass per row and the
//! backward one more, from the saved input and output:
//!
//! ```text
//! mu = mean(x),  r = 1 / sqrt(mean((x - mu)^2) + eps),  x^ = (x - mu) r        (per row, biased)
//! y  = act(x^ gamma + beta)
//! g  = dy act'(y)            relu: 1 where y > 0 (burn's rule, 0 at 0); sigmoid: y (1 - y)
//! dbeta = sum_rows g,  dgamma = sum_rows g x^,  dx = r (g gamma - mean(g gamma) - x^ mean(g gamma x^))
//! ```
//!
//! Rows are independent, so they run in parallel (rayon); `dgamma` and `dbeta` add fixed blocks of
//! rows in order, so results do not depend on the number of threads. Values and gradients equal the
//! composed burn ops within 1e-5 relative (2e-5 for the gradients; `tests/it/twin_norm.rs`), not bit
//! for bit (other summation order, and the sigmoid's `exp` is
//! [`exp_nonpositive`], within 1 ulp of libm's). Implemented on
//! burn's CPU backend; [`twin_norm_act`] falls back to the composed ops on any other backend.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::DType;
use burn::tensor::activation::{relu, sigmoid};
use multiversion::multiversion;
use rayon::prelude::*;

use crate::exp_kernel::exp_nonpositive;
use crate::flex_util::{contiguous, flex, values};
use crate::gemm_conv::applies_on;
use crate::{Tensor, iqn::TWIN};

/// LayerNorm epsilon (PyTorch's default).
pub(crate) const LN_EPS: f64 = 1e-5;

/// Rows per parallel task and per partial sum of `dgamma` / `dbeta` (fixed, so that the order of
/// the sums does not depend on the thread count).
const BLOCK: usize = 256;

/// The activation after a twin LayerNorm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NormActivation {
    /// `max(0, v)`: after the state-action layer and the hidden layers.
    Relu,
    /// `1 / (1 + exp(-v))`: after the fraction embedding.
    Sigmoid,
}

/// `1 / (1 + exp(-v))`, from `e = exp(-|v|) <= 1` so that the vectorized
/// [`exp_nonpositive`] serves both signs (`e / (1 + e)` for `v < 0`); NaN stays NaN.
#[inline(always)]
fn sigmoid_value(v: f32) -> f32 {
    let e = exp_nonpositive(-v.abs());
    let s = 1.0 / (1.0 + e);
    if v >= 0.0 {
        s
    } else if v < 0.0 {
        e * s
    } else {
        v
    }
}

impl NormActivation {
    /// The derivative, from the output `y`.
    #[inline(always)]
    fn slope(self, y: f32) -> f32 {
        match self {
            Self::Relu => {
                if y > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Self::Sigmoid => y * (1.0 - y),
        }
    }

    fn is_sigmoid(self) -> bool {
        self == Self::Sigmoid
    }

    fn from_sigmoid(sigmoid: bool) -> Self {
        if sigmoid { Self::Sigmoid } else { Self::Relu }
    }
}

/// `sum_j f(x_j)` in eight lanes: a fixed order the compiler can vectorise.
#[inline(always)]
fn lane_sum(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut lanes = [0.0f32; 8];
    let chunks = x.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for (l, &v) in lanes.iter_mut().zip(c) {
            *l += f(v);
        }
    }
    lanes.iter().sum::<f32>() + tail.iter().map(|&v| f(v)).sum::<f32>()
}

/// `sum_j a_j b_j` in eight lanes.
#[inline(always)]
fn lane_dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for ((l, &u), &v) in lanes.iter_mut().zip(x).zip(y) {
            *l += u * v;
        }
    }
    lanes.iter().sum::<f32>() + tail
}

/// Mean and `1 / sqrt(var + eps)` of one row (biased variance, two passes).
#[inline(always)]
fn row_stats(x: &[f32]) -> (f32, f32) {
    let d = x.len() as f32;
    let mu = lane_sum(x, |v| v) / d;
    let var = lane_sum(x, |v| (v - mu) * (v - mu)) / d;
    (mu, 1.0 / (var + LN_EPS as f32).sqrt())
}

/// Forward on host values: `x [2, rows, d]`, `gamma`, `beta` `[2, d]` -> `y [2, rows, d]`.
pub fn forward_values(
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    d: usize,
    act: NormActivation,
) -> Vec<f32> {
    let rows = x.len() / (TWIN * d);
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(BLOCK * d)
        .zip(x.par_chunks(BLOCK * d))
        .enumerate()
        .for_each(|(block, (y, x))| forward_block(y, x, block * BLOCK, rows, gamma, beta, d, act));
    y
}

// The row loops below are compiled for AVX2 (and the baseline) and chosen at run time. They have no
// fused multiply-add and fixed summation orders, so each version gives the same bits
// (docs/performance.md, session 21).

/// [`forward_values`] on the rows of one block, whose first row is row `first` of `[2 * rows, d]`.
#[multiversion(targets("x86_64+avx2", "aarch64+neon"))]
#[allow(clippy::too_many_arguments)]
fn forward_block(
    y: &mut [f32],
    x: &[f32],
    first: usize,
    rows: usize,
    gamma: &[f32],
    beta: &[f32],
    d: usize,
    act: NormActivation,
) {
    // A block may straddle the two critics: each row's critic comes from its global index.
    for (i, (y, x)) in y.chunks_mut(d).zip(x.chunks(d)).enumerate() {
        let k = (first + i) / rows;
        let (g, b) = (&gamma[k * d..][..d], &beta[k * d..][..d]);
        let (mu, r) = row_stats(x);
        for (((y, &x), &g), &b) in y.iter_mut().zip(x).zip(g).zip(b) {
            *y = (x - mu) * r * g + b;
        }
        match act {
            NormActivation::Relu => y.iter_mut().for_each(|v| *v = v.max(0.0)),
            NormActivation::Sigmoid => y.iter_mut().for_each(|v| *v = sigmoid_value(*v)),
        }
    }
}

/// Backward on host values: from `x`, `gamma`, the forward's `y` and `dy` (all as in
/// [`forward_values`]) to `(dx [2, rows, d], dgamma [2, d], dbeta [2, d])`.
pub fn backward_values(
    x: &[f32],
    gamma: &[f32],
    y: &[f32],
    dy: &[f32],
    d: usize,
    act: NormActivation,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let rows = x.len() / (TWIN * d);
    let mut dx = vec![0.0f32; x.len()];
    // Per block: partial (dgamma, dbeta) of the critic each row belongs to, [2, d] each.
    let partials: Vec<(Vec<f32>, Vec<f32>)> = dx
        .par_chunks_mut(BLOCK * d)
        .zip(x.par_chunks(BLOCK * d))
        .zip(y.par_chunks(BLOCK * d))
        .zip(dy.par_chunks(BLOCK * d))
        .enumerate()
        .map(|(block, (((dx, x), y), dy))| {
            backward_block(dx, x, y, dy, block * BLOCK, rows, gamma, d, act)
        })
        .collect();
    let mut dgamma = vec![0.0f32; TWIN * d];
    let mut dbeta = vec![0.0f32; TWIN * d];
    for (pg, pb) in &partials {
        for (a, b) in dgamma.iter_mut().zip(pg) {
            *a += b;
        }
        for (a, b) in dbeta.iter_mut().zip(pb) {
            *a += b;
        }
    }
    (dx, dgamma, dbeta)
}

/// [`backward_values`] on the rows of one block (first row `first`): writes `dx` and returns the
/// block's partial `(dgamma, dbeta)`, `[2, d]` each.
#[multiversion(targets("x86_64+avx2", "aarch64+neon"))]
#[allow(clippy::too_many_arguments)]
fn backward_block(
    dx: &mut [f32],
    x: &[f32],
    y: &[f32],
    dy: &[f32],
    first: usize,
    rows: usize,
    gamma: &[f32],
    d: usize,
    act: NormActivation,
) -> (Vec<f32>, Vec<f32>) {
    let mut dgamma = vec![0.0f32; TWIN * d];
    let mut dbeta = vec![0.0f32; TWIN * d];
    let mut g = vec![0.0f32; d];
    let mut xhat = vec![0.0f32; d];
    let rows_here = x.len() / d;
    for i in 0..rows_here {
        let k = (first + i) / rows;
        let gam = &gamma[k * d..][..d];
        let (x, y, dy) = (&x[i * d..][..d], &y[i * d..][..d], &dy[i * d..][..d]);
        let (mu, r) = row_stats(x);
        let (dgam, dbet) = (&mut dgamma[k * d..][..d], &mut dbeta[k * d..][..d]);
        for j in 0..d {
            xhat[j] = (x[j] - mu) * r;
            let gj = dy[j] * act.slope(y[j]);
            dbet[j] += gj;
            dgam[j] += gj * xhat[j];
            g[j] = gj * gam[j];
        }
        let mean_g = lane_sum(&g, |v| v) / d as f32;
        let mean_gx = lane_dot(&g, &xhat) / d as f32;
        let dx = &mut dx[i * d..][..d];
        for j in 0..d {
            dx[j] = r * (g[j] - mean_g - xhat[j] * mean_gx);
        }
    }
    (dgamma, dbeta)
}

/// The fused twin LayerNorm as a burn backend extension: implemented on burn's CPU backend (`Flex`)
/// and, with its backward pass (on `Flex` too), under autodiff.
#[backend_extension(Flex, Autodiff)]
pub trait TwinNormBackend: Backend {
    /// `act(LN(x) gamma + beta)`: `x [2, rows, d]`, `gamma`, `beta` `[2, 1, d]` -> `[2, rows, d]`;
    /// `sigmoid` picks the activation (else ReLU).
    fn twin_norm_act(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        sigmoid: bool,
    ) -> FloatTensor<Self>;
}

impl TwinNormBackend for Flex {
    fn twin_norm_act(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        sigmoid: bool,
    ) -> FloatTensor<Self> {
        let shape = x.shape().dims::<3>();
        let (x, gamma, beta) = (contiguous(x), contiguous(gamma), contiguous(beta));
        let y = forward_values(
            values(&x),
            values(&gamma),
            values(&beta),
            shape[2],
            NormActivation::from_sigmoid(sigmoid),
        );
        flex(y, shape)
    }
}

/// The gradients `(dx, dgamma, dbeta)` of [`TwinNormBackend::twin_norm_act`] from `x`, `gamma`,
/// the output `y` and `dy`, on `Flex`.
fn flex_twin_norm_backward(
    x: FloatTensor<Flex>,
    gamma: FloatTensor<Flex>,
    y: FloatTensor<Flex>,
    dy: FloatTensor<Flex>,
    sigmoid: bool,
) -> (FloatTensor<Flex>, FloatTensor<Flex>, FloatTensor<Flex>) {
    let shape = x.shape().dims::<3>();
    let d = shape[2];
    let (x, gamma, y, dy) = (
        contiguous(x),
        contiguous(gamma),
        contiguous(y),
        contiguous(dy),
    );
    let (dx, dgamma, dbeta) = backward_values(
        values(&x),
        values(&gamma),
        values(&y),
        values(&dy),
        d,
        NormActivation::from_sigmoid(sigmoid),
    );
    (
        flex(dx, shape),
        flex(dgamma, [TWIN, 1, d]),
        flex(dbeta, [TWIN, 1, d]),
    )
}

/// The fused op's backward. State: the input `x`, `gamma` and the output `y` (`Flex` tensors,
/// shared, not copied), and the activation.
#[derive(Debug)]
struct TwinNormBackward;

impl Backward<Flex, 3> for TwinNormBackward {
    type State = (
        FloatTensor<Flex>,
        FloatTensor<Flex>,
        FloatTensor<Flex>,
        bool,
    );

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node);
        let (x, gamma, y, sigmoid) = ops.state;
        let (dx, dgamma, dbeta) = flex_twin_norm_backward(x, gamma, y, dy, sigmoid);
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, dx);
        }
        if let Some(node) = node_gamma {
            grads.register::<Flex>(node.id, dgamma);
        }
        if let Some(node) = node_beta {
            grads.register::<Flex>(node.id, dbeta);
        }
    }
}

impl<C: CheckpointStrategy> TwinNormBackend for Autodiff<Flex, C> {
    fn twin_norm_act(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        sigmoid: bool,
    ) -> FloatTensor<Self> {
        match TwinNormBackward
            .prepare::<C>([x.node(), gamma.node(), beta.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let (x, gamma) = (x.into_primitive(), gamma.into_primitive());
                let y =
                    Flex::twin_norm_act(x.clone(), gamma.clone(), beta.into_primitive(), sigmoid);
                prep.finish((x, gamma, y.clone(), sigmoid), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::twin_norm_act(
                x.into_primitive(),
                gamma.into_primitive(),
                beta.into_primitive(),
                sigmoid,
            )),
        }
    }
}

/// `act(LN(x) gamma + beta)` with burn's own ops: the definition, and the path on backends
/// without the fused op.
///
/// # Shapes
/// - `x`: `[2, rows, d]`; `gamma`, `beta`: `[2, 1, d]`; returns `[2, rows, d]`
pub fn twin_norm_act_composed(
    x: Tensor<3>,
    gamma: Tensor<3>,
    beta: Tensor<3>,
    act: NormActivation,
) -> Tensor<3> {
    let mean = x.clone().mean_dim(2);
    let centred = x - mean;
    let var = centred.clone().square().mean_dim(2);
    let normed = centred / var.add_scalar(LN_EPS).sqrt() * gamma + beta;
    match act {
        NormActivation::Relu => relu(normed),
        NormActivation::Sigmoid => sigmoid(normed),
    }
}

/// `act(LN(x) gamma + beta)` over the last axis with each critic's own scale and shift: the fused
/// operation on burn's CPU backend (f32), [`twin_norm_act_composed`] elsewhere.
///
/// # Shapes
/// - `x`: `[2, rows, d]`; `gamma`, `beta`: `[2, 1, d]`; returns `[2, rows, d]`
pub fn twin_norm_act(
    x: Tensor<3>,
    gamma: Tensor<3>,
    beta: Tensor<3>,
    act: NormActivation,
) -> Tensor<3> {
    if x.dtype() == DType::F32 && applies_on(&x.device()) && x.dims()[0] == TWIN {
        Tensor::from_dispatch(<Dispatch as TwinNormBackend>::twin_norm_act(
            x.into_dispatch(),
            gamma.into_dispatch(),
            beta.into_dispatch(),
            act.is_sigmoid(),
        ))
    } else {
        twin_norm_act_composed(x, gamma, beta, act)
    }
}
