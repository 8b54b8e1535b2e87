//! The world model's convolutions as im2col + GEMM, with their own backward pass.
//!
//! burn-flex 0.22 runs the encoder's first layer (3 input channels) on a direct "small channel"
//! kernel, and every transposed convolution (the decoder, and every convolution's input gradient)
//! as one small GEMM per sample followed by a scalar col2im loop. Measured on the `cpu` world
//! model's shapes (256 frames of 64x64, depth 16; docs/performance.md), the convolutions were
//! nearly all of a training step, at 2-22 GFLOP/s. Here every convolution, forward and backward, is
//! one GEMM per group of samples on an im2col matrix, the layout of Caffe's and PyTorch's CPU
//! convolutions:
//!
//! ```text
//! cols[(c, ki, kj), (oh, ow)] = x[c, oh * s + ki, ow * s + kj]       (im2col, [C k k, Ho Wo])
//! y      = W cols + b                                               (forward, W: [Co, C k k])
//! dx     = col2im(W^T dy)                                           (input gradient)
//! dW     = sum_n dy_n cols_n^T,   db = sum_{n, oh, ow} dy           (weight and bias gradients)
//! ```
//!
//! A transposed convolution with weight `[Cin, Cout, k, k]` is the input gradient of the
//! convolution with the same weight read as `[Co = Cin, C = Cout, k, k]`, so the same three kernels
//! serve both; its backward pass is that convolution's forward and weight gradient over the same
//! output gradient, run from one im2col ([`conv_forward_and_weight_grad`]). Only what the world
//! model uses is supported: square kernels, one stride, no padding, no dilation, one group, f32;
//! [`conv2d`] and [`conv_transpose2d`] fall back to burn's own operations for anything else, and
//! on any backend but burn's CPU backend.
//!
//! A group is one sample, or several whose output planes are small (see `group_size`: fixed by
//! the shapes alone). Groups run in parallel (rayon); each result is computed in a fixed order, and
//! the weight gradient adds the groups' partial sums in order, so results do not depend on the
//! number of threads.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, DispatchDevice, Flex, TensorMetadata, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::tensor::DType;
use rayon::prelude::*;

use crate::flex_util::{contiguous, flex, values};
use crate::{Device, Tensor};

/// The geometry of one convolution `[N, C, H, W] -> [N, Co, Ho, Wo]`, kernel `k`, stride `s`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Batch `N`.
    pub n: usize,
    /// Input channels `C`.
    pub c: usize,
    /// Input height `H`.
    pub h: usize,
    /// Input width `W`.
    pub w: usize,
    /// Output channels `Co`.
    pub co: usize,
    /// Kernel size `k` (square).
    pub k: usize,
    /// Stride `s` (both axes).
    pub s: usize,
}

impl ConvGeometry {
    /// Output height `(H - k) / s + 1`.
    pub fn ho(&self) -> usize {
        (self.h - self.k) / self.s + 1
    }

    /// Output width `(W - k) / s + 1`.
    pub fn wo(&self) -> usize {
        (self.w - self.k) / self.s + 1
    }

    fn ckk(&self) -> usize {
        self.c * self.k * self.k
    }

    fn out_plane(&self) -> usize {
        self.ho() * self.wo()
    }

    fn in_sample(&self) -> usize {
        self.c * self.h * self.w
    }
}

/// The im2col rows of one sample `x [C, H, W]`: row `(c, ki, kj)` of `cols` starts at `row * ld`
/// and holds the `Ho Wo` values of that kernel offset. `ld >= Ho Wo` lets several samples share one
/// matrix `[C k k, G Ho Wo]` (the caller passes the slice starting at the sample's column).
fn im2col(g: &ConvGeometry, x: &[f32], cols: &mut [f32], ld: usize) {
    let (ho, wo) = (g.ho(), g.wo());
    for c in 0..g.c {
        for ki in 0..g.k {
            for kj in 0..g.k {
                let row = &mut cols[((c * g.k + ki) * g.k + kj) * ld..][..ho * wo];
                for (oh, dst) in row.chunks_exact_mut(wo).enumerate() {
                    let src = &x[(c * g.h + oh * g.s + ki) * g.w + kj..];
                    match g.s {
                        1 => dst.copy_from_slice(&src[..wo]),
                        2 => gather_every_second(dst, src),
                        s => {
                            for (d, &v) in dst.iter_mut().zip(src.iter().step_by(s)) {
                                *d = v;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// `dst[j] = src[2 j]`: the stride-2 row copy of [`im2col`], written so that the compiler vectorises
/// it (a constant stride and no bounds checks in the loop; a runtime `step_by` stays scalar, and
/// these copies were a quarter of a world-model step, docs/performance.md).
#[inline]
fn gather_every_second(dst: &mut [f32], src: &[f32]) {
    let Some((last, body)) = dst.split_last_mut() else {
        return;
    };
    for (d, pair) in body.iter_mut().zip(src.chunks_exact(2)) {
        *d = pair[0];
    }
    *last = src[2 * body.len()];
}

/// `dx [C, H, W] += col2im(dcols)` for one sample, the adjoint of [`im2col`] (same `ld`). Each element
/// of `dx` receives its terms in the same order, `(c, ki, kj)` then row, whatever the stride's code path.
fn col2im(g: &ConvGeometry, dcols: &[f32], ld: usize, dx: &mut [f32]) {
    let (ho, wo) = (g.ho(), g.wo());
    for c in 0..g.c {
        for ki in 0..g.k {
            for kj in 0..g.k {
                let row = &dcols[((c * g.k + ki) * g.k + kj) * ld..][..ho * wo];
                for (oh, src) in row.chunks_exact(wo).enumerate() {
                    let dst = &mut dx[(c * g.h + oh * g.s + ki) * g.w + kj..];
                    match g.s {
                        1 => {
                            for (d, &v) in dst.iter_mut().zip(src) {
                                *d += v;
                            }
                        }
                        2 => scatter_add_every_second(dst, src),
                        s => {
                            for (d, &v) in dst.iter_mut().step_by(s).zip(src) {
                                *d += v;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// `dst[2 j] += src[j]`: the stride-2 row of [`col2im`] (see [`gather_every_second`]).
#[inline]
fn scatter_add_every_second(dst: &mut [f32], src: &[f32]) {
    let Some((last, body)) = src.split_last() else {
        return;
    };
    for (pair, &v) in dst.chunks_exact_mut(2).zip(body) {
        pair[0] += v;
    }
    dst[2 * body.len()] += *last;
}

/// `dst [m, n] = lhs [m, k] rhs [k, n]`, each operand given by its (row, column) strides, with
/// `parallelism` inside the product.
#[allow(unsafe_code)]
pub(crate) fn gemm_strided(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    lhs: &[f32],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[f32],
    (rhs_rs, rhs_cs): (usize, usize),
    parallelism: gemm::Parallelism,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(dst.len() >= m * n, "gemm: destination too small");
    if k > 0 {
        assert!(
            lhs.len() > (m - 1) * lhs_rs + (k - 1) * lhs_cs,
            "gemm: lhs too small"
        );
        assert!(
            rhs.len() > (k - 1) * rhs_rs + (n - 1) * rhs_cs,
            "gemm: rhs too small"
        );
    }
    // SAFETY: the asserts above keep every element gemm reads (lhs, rhs) or writes (dst, row-major
    // m x n) inside its slice; `dst` is a unique borrow, so it aliases neither operand.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// Columns per GEMM: samples whose output planes are small (the decoder's first layers: 1 and 25
/// positions) are grouped into one `[C k k, G Ho Wo]` matrix, so that each GEMM is a matrix
/// product rather than a matrix-vector one.
const TARGET_COLUMNS: usize = 256;

/// Samples per group (fixed by the shapes alone, so results do not depend on the thread count).
fn group_size(g: &ConvGeometry) -> usize {
    TARGET_COLUMNS
        .div_ceil(g.out_plane().max(1))
        .clamp(1, g.n.max(1))
}

/// Parallelism inside each GEMM: rayon when there are fewer groups than threads, else none (the
/// groups themselves run in parallel).
fn inner_parallelism(groups: usize) -> gemm::Parallelism {
    if groups < rayon::current_num_threads() {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    }
}

/// `dst [Co, G P]` from `G` samples `src [G, Co, P]` (the group's gradient as one matrix).
fn gather_planes(src: &[f32], co: usize, plane: usize, dst: &mut [f32]) {
    let g = src.len() / (co * plane).max(1);
    for (j, s_j) in src.chunks(co * plane).enumerate() {
        for (c, row) in s_j.chunks(plane).enumerate() {
            dst[c * g * plane + j * plane..][..plane].copy_from_slice(row);
        }
    }
}

/// The inverse of [`gather_planes`]: `dst [G, Co, P]` (plus `bias [Co]`) from `src [Co, G P]`.
fn scatter_planes(src: &[f32], co: usize, plane: usize, bias: Option<&[f32]>, dst: &mut [f32]) {
    let g = dst.len() / (co * plane).max(1);
    for (j, d_j) in dst.chunks_mut(co * plane).enumerate() {
        for (c, row) in d_j.chunks_mut(plane).enumerate() {
            let b = bias.map_or(0.0, |b| b[c]);
            for (d, &v) in row
                .iter_mut()
                .zip(&src[c * g * plane + j * plane..][..plane])
            {
                *d = v + b;
            }
        }
    }
}

/// The im2col matrix `[C k k, G Ho Wo]` of a group of samples `x_g [G, C, H, W]`, and its row
/// stride `G Ho Wo`.
fn group_im2col(g: &ConvGeometry, x_g: &[f32]) -> (Vec<f32>, usize) {
    let plane = g.out_plane();
    let ld = x_g.len() / g.in_sample().max(1) * plane;
    let mut cols = vec![0.0; g.ckk() * ld];
    for (j, x_n) in x_g.chunks(g.in_sample().max(1)).enumerate() {
        im2col(g, x_n, &mut cols[j * plane..], ld);
    }
    (cols, ld)
}

/// The gradient of a group `dy_g [G, Co, Ho, Wo]` as one matrix `[Co, G Ho Wo]`.
fn group_planes(g: &ConvGeometry, dy_g: &[f32], ld: usize) -> Vec<f32> {
    let mut dy_mat = vec![0.0; g.co * ld];
    gather_planes(dy_g, g.co, g.out_plane(), &mut dy_mat);
    dy_mat
}

/// Convolution forward: `y [N, Co, Ho, Wo] = W cols + b` from `x [N, C, H, W]`,
/// `weight [Co, C, k, k]` and `bias [Co]` (or none).
pub fn conv_forward(g: &ConvGeometry, x: &[f32], weight: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let gs = group_size(g);
    let out_sample = g.co * g.out_plane();
    let par = inner_parallelism(g.n.div_ceil(gs));
    let mut y = vec![0.0; g.n * out_sample];
    y.par_chunks_mut((gs * out_sample).max(1))
        .zip(x.par_chunks((gs * g.in_sample()).max(1)))
        .for_each(|(y_g, x_g)| {
            let (cols, ld) = group_im2col(g, x_g);
            forward_group(g, weight, bias, (&cols, ld), par, y_g);
        });
    y
}

/// One group's `y_g [G, Co, Ho, Wo] = W cols + b` from its im2col matrix `cols [C k k, ld]`.
fn forward_group(
    g: &ConvGeometry,
    weight: &[f32],
    bias: Option<&[f32]>,
    (cols, ld): (&[f32], usize),
    par: gemm::Parallelism,
    y_g: &mut [f32],
) {
    let ckk = g.ckk();
    let mut out = vec![0.0; g.co * ld];
    gemm_strided(
        (g.co, ld, ckk),
        &mut out,
        weight,
        (ckk, 1),
        cols,
        (ld, 1),
        par,
    );
    scatter_planes(&out, g.co, g.out_plane(), bias, y_g);
}

/// Convolution input gradient: `dx [N, C, H, W] = col2im(W^T dy)` from `dy [N, Co, Ho, Wo]` and
/// `weight [Co, C, k, k]`. Also the forward of the transposed convolution.
pub fn conv_input_grad(g: &ConvGeometry, dy: &[f32], weight: &[f32]) -> Vec<f32> {
    let (plane, ckk, gs) = (g.out_plane(), g.ckk(), group_size(g));
    let par = inner_parallelism(g.n.div_ceil(gs));
    let mut dx = vec![0.0; g.n * g.in_sample()];
    dx.par_chunks_mut((gs * g.in_sample()).max(1))
        .zip(dy.par_chunks((gs * g.co * plane).max(1)))
        .for_each(|(dx_g, dy_g)| {
            let ld = dx_g.len() / g.in_sample().max(1) * plane;
            let dy_mat = group_planes(g, dy_g, ld);
            let mut dcols = vec![0.0; ckk * ld];
            // W^T [C k k, Co]: element (i, j) is weight[j * ckk + i].
            let dims = (ckk, ld, g.co);
            gemm_strided(dims, &mut dcols, weight, (1, ckk), &dy_mat, (ld, 1), par);
            for (j, dx_n) in dx_g.chunks_mut(g.in_sample().max(1)).enumerate() {
                col2im(g, &dcols[j * plane..], ld, dx_n);
            }
        });
    dx
}

/// Convolution weight gradient: `dW [Co, C, k, k] = sum_groups dy_g cols_g^T` from
/// `x [N, C, H, W]` and `dy [N, Co, Ho, Wo]`, the groups' partial sums added in order.
pub fn conv_weight_grad(g: &ConvGeometry, x: &[f32], dy: &[f32]) -> Vec<f32> {
    let gs = group_size(g);
    let par = inner_parallelism(g.n.div_ceil(gs));
    let partials: Vec<Vec<f32>> = x
        .par_chunks((gs * g.in_sample()).max(1))
        .zip(dy.par_chunks((gs * g.co * g.out_plane()).max(1)))
        .map(|(x_g, dy_g)| {
            let (cols, ld) = group_im2col(g, x_g);
            weight_grad_group(g, (&cols, ld), dy_g, par)
        })
        .collect();
    sum_in_order(&partials, g.co * g.ckk())
}

/// [`conv_forward`] without bias and [`conv_weight_grad`] of the same `x` in one pass, sharing each
/// group's im2col: `(y = W cols(x), dW = sum_groups dy_g cols_g(x)^T)`, where `dy [N, Co, Ho, Wo]`
/// is any array of `y`'s shape. The backward pass of a transposed convolution is this pair with `x`
/// its output gradient (its input gradient is the convolution's forward, its weight gradient the
/// convolution's weight gradient with input and gradient swapped), so the decoder's im2col
/// matrices, the largest of the world-model step, are built once instead of twice. Both results
/// equal the two functions' bit for bit (the same groups, products and order of sums).
pub fn conv_forward_and_weight_grad(
    g: &ConvGeometry,
    x: &[f32],
    weight: &[f32],
    dy: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let gs = group_size(g);
    let out_sample = g.co * g.out_plane();
    let out_group = (gs * out_sample).max(1);
    let par = inner_parallelism(g.n.div_ceil(gs));
    let mut y = vec![0.0; g.n * out_sample];
    let partials: Vec<Vec<f32>> = y
        .par_chunks_mut(out_group)
        .zip(x.par_chunks((gs * g.in_sample()).max(1)))
        .zip(dy.par_chunks(out_group))
        .map(|((y_g, x_g), dy_g)| {
            let (cols, ld) = group_im2col(g, x_g);
            forward_group(g, weight, None, (&cols, ld), par, y_g);
            weight_grad_group(g, (&cols, ld), dy_g, par)
        })
        .collect();
    (y, sum_in_order(&partials, g.co * g.ckk()))
}

/// One group's term of the weight gradient, `dy_g cols_g^T [Co, C k k]`.
fn weight_grad_group(
    g: &ConvGeometry,
    (cols, ld): (&[f32], usize),
    dy_g: &[f32],
    par: gemm::Parallelism,
) -> Vec<f32> {
    let ckk = g.ckk();
    let dy_mat = group_planes(g, dy_g, ld);
    let mut dw = vec![0.0; g.co * ckk];
    // cols^T [G P, C k k]: element (i, j) is cols[j * ld + i].
    gemm_strided(
        (g.co, ckk, ld),
        &mut dw,
        &dy_mat,
        (ld, 1),
        cols,
        (1, ld),
        par,
    );
    dw
}

/// The element-wise sum of `partials` (each `len` long), added in their order.
fn sum_in_order(partials: &[Vec<f32>], len: usize) -> Vec<f32> {
    let mut sum = vec![0.0; len];
    for p in partials {
        for (d, v) in sum.iter_mut().zip(p) {
            *d += v;
        }
    }
    sum
}

impl ConvGeometry {
    /// The geometry of a convolution of `x [n, c, h, w]` by a `[co, c, k, k]` kernel at `stride`.
    fn of([n, c, h, w]: [usize; 4], co: usize, k: usize, stride: usize) -> Self {
        Self {
            n,
            c,
            h,
            w,
            co,
            k,
            s: stride,
        }
    }

    /// `self`, after checking that a gradient `dy [.., .., ho, wo]` has its output size.
    fn checked_against(self, dy: &FloatTensor<Flex>) -> Self {
        let [_, _, ho, wo] = dy.shape().dims::<4>();
        assert_eq!(
            (self.ho(), self.wo()),
            (ho, wo),
            "gemm_conv: gradient and input sizes disagree"
        );
        self
    }
}

fn flex_conv_forward(
    x: FloatTensor<Flex>,
    weight: FloatTensor<Flex>,
    bias: Option<FloatTensor<Flex>>,
    stride: usize,
) -> FloatTensor<Flex> {
    let [co, _, k, _] = weight.shape().dims::<4>();
    let g = ConvGeometry::of(x.shape().dims::<4>(), co, k, stride);
    let (x, weight, bias) = (contiguous(x), contiguous(weight), bias.map(contiguous));
    let y = conv_forward(&g, values(&x), values(&weight), bias.as_ref().map(values));
    flex(y, [g.n, co, g.ho(), g.wo()])
}

fn flex_conv_input_grad(
    dy: FloatTensor<Flex>,
    weight: FloatTensor<Flex>,
    stride: usize,
    height: usize,
    width: usize,
) -> FloatTensor<Flex> {
    let [n, co, _, _] = dy.shape().dims::<4>();
    let [_, c, k, _] = weight.shape().dims::<4>();
    let g = ConvGeometry::of([n, c, height, width], co, k, stride).checked_against(&dy);
    let (dy, weight) = (contiguous(dy), contiguous(weight));
    flex(
        conv_input_grad(&g, values(&dy), values(&weight)),
        [n, c, height, width],
    )
}

fn flex_conv_weight_grad(
    x: FloatTensor<Flex>,
    dy: FloatTensor<Flex>,
    kernel: usize,
    stride: usize,
) -> FloatTensor<Flex> {
    let co = dy.shape().dims::<4>()[1];
    let g = ConvGeometry::of(x.shape().dims::<4>(), co, kernel, stride).checked_against(&dy);
    let (x, dy) = (contiguous(x), contiguous(dy));
    flex(
        conv_weight_grad(&g, values(&x), values(&dy)),
        [co, g.c, kernel, kernel],
    )
}

fn flex_conv_transposed_grads(
    dy: FloatTensor<Flex>,
    x: FloatTensor<Flex>,
    weight: FloatTensor<Flex>,
    stride: usize,
) -> (FloatTensor<Flex>, FloatTensor<Flex>) {
    let [cin, cout, k, _] = weight.shape().dims::<4>();
    let g = ConvGeometry::of(dy.shape().dims::<4>(), cin, k, stride).checked_against(&x);
    let (dy, x, weight) = (contiguous(dy), contiguous(x), contiguous(weight));
    let (dx, dw) = conv_forward_and_weight_grad(&g, values(&dy), values(&weight), values(&x));
    (
        flex(dx, [g.n, cin, g.ho(), g.wo()]),
        flex(dw, [cin, cout, k, k]),
    )
}

/// GEMM convolutions as a burn backend extension: implemented on burn's CPU backend (`Flex`) and,
/// with their backward pass (on `Flex` too), under autodiff.
#[backend_extension(Flex, Autodiff)]
pub trait GemmConvBackend: Backend {
    /// Convolution, `x [N, C, H, W]`, `weight [Co, C, k, k]`, `bias [Co]` -> `[N, Co, Ho, Wo]`; or,
    /// `transposed`, the transposed convolution, `x [N, Cin, h, w]`, `weight [Cin, Cout, k, k]`,
    /// `bias [Cout]` -> `[N, Cout, (h - 1) s + k, (w - 1) s + k]`.
    fn gemm_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        transposed: bool,
    ) -> FloatTensor<Self>;
}

impl GemmConvBackend for Flex {
    fn gemm_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        transposed: bool,
    ) -> FloatTensor<Self> {
        if !transposed {
            return flex_conv_forward(x, weight, Some(bias), stride);
        }
        let [_, _, hin, win] = x.shape().dims::<4>();
        let [_, _, k, _] = weight.shape().dims::<4>();
        let (h, w) = ((hin - 1) * stride + k, (win - 1) * stride + k);
        let y = flex_conv_input_grad(x, weight, stride, h, w);
        let cout = bias.shape().dims::<1>()[0];
        Flex::float_add(y, Flex::float_reshape(bias, [1, cout, 1, 1].into()))
    }
}

/// The backward pass of both GEMM convolutions. State: the checkpointed `x` and `weight`, and the
/// stride.
#[derive(Debug)]
struct GemmConvBackward {
    /// A transposed convolution (else a convolution).
    transposed: bool,
}

impl Backward<Flex, 3> for GemmConvBackward {
    type State = (NodeId, NodeId, usize);

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_w, node_b] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (x_state, w_state, stride) = ops.state;
        let x = checkpointer.retrieve_node_output::<FloatTensor<Flex>>(x_state);
        let w = checkpointer.retrieve_node_output::<FloatTensor<Flex>>(w_state);
        let [batch, _, h, wd] = x.shape().dims::<4>();
        let [w0, w1, k, _] = w.shape().dims::<4>();
        // A convolution's weight is [Co, C, k, k]; a transposed one's is [Cin, Cout, k, k] and it is
        // the input gradient of the convolution with that weight: its input gradient is that
        // convolution's forward, and its weight gradient swaps the roles of x and dy. When both
        // are wanted, they share the im2col of `grad`.
        match (&node_x, &node_w) {
            (Some(nx), Some(nw)) if self.transposed => {
                let (dx, dw) = flex_conv_transposed_grads(grad.clone(), x, w, stride);
                grads.register::<Flex>(nx.id, dx);
                grads.register::<Flex>(nw.id, dw);
            }
            _ => {
                if let Some(node) = &node_x {
                    let dx = if self.transposed {
                        flex_conv_forward(grad.clone(), w.clone(), None, stride)
                    } else {
                        flex_conv_input_grad(grad.clone(), w.clone(), stride, h, wd)
                    };
                    grads.register::<Flex>(node.id, dx);
                }
                if let Some(node) = &node_w {
                    let dw = if self.transposed {
                        flex_conv_weight_grad(grad.clone(), x, k, stride)
                    } else {
                        flex_conv_weight_grad(x, grad.clone(), k, stride)
                    };
                    grads.register::<Flex>(node.id, dw);
                }
            }
        }
        if let Some(node) = node_b {
            let channels = if self.transposed { w1 } else { w0 };
            grads.register::<Flex>(node.id, bias_grad(grad, batch, channels));
        }
    }
}

impl<C: CheckpointStrategy> GemmConvBackend for Autodiff<Flex, C> {
    fn gemm_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        stride: usize,
        transposed: bool,
    ) -> FloatTensor<Self> {
        let forward = |x, weight, bias| Flex::gemm_conv2d(x, weight, bias, stride, transposed);
        let op = GemmConvBackward { transposed };
        match op
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let x_state = prep.checkpoint(&x);
                let w_state = prep.checkpoint(&weight);
                let out = forward(
                    x.into_primitive(),
                    weight.into_primitive(),
                    bias.into_primitive(),
                );
                prep.finish((x_state, w_state, stride), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(
                x.into_primitive(),
                weight.into_primitive(),
                bias.into_primitive(),
            )),
        }
    }
}

/// `sum_{n, h, w} grad` `[Co]` of a `[N, Co, H, W]` gradient, with the backend's own ops.
fn bias_grad(grad: FloatTensor<Flex>, batch: usize, co: usize) -> FloatTensor<Flex> {
    let dims = grad.shape().dims::<4>();
    let rest = batch * dims[2] * dims[3];
    let swapped = Flex::float_swap_dims(grad, 0, 1);
    let flat = Flex::float_reshape(swapped, [co, rest].into());
    Flex::float_reshape(Flex::float_sum_dim(flat, 1), [co].into())
}

/// Whether `device` is burn's CPU backend (with or without autodiff), where the GEMM
/// convolutions are implemented and [`conv2d`] and [`conv_transpose2d`] use them.
pub fn applies_on(device: &Device) -> bool {
    matches!(
        device.clone().inner().as_dispatch(),
        DispatchDevice::Flex(_)
    )
}

/// The square kernel, equal strides, no dilation, one group, f32 on the CPU backend: what the GEMM
/// convolutions implement (groups and padding are checked by the caller).
fn gemm_applies(
    x: &Tensor<4>,
    stride: [usize; 2],
    kernel: [usize; 2],
    dilation: [usize; 2],
) -> bool {
    stride[0] == stride[1]
        && kernel[0] == kernel[1]
        && dilation == [1, 1]
        && x.dtype() == DType::F32
        && applies_on(&x.device())
}

/// The GEMM convolution (`transposed` or not) of `x` with `weight` and `bias` at `stride`.
fn gemm_forward(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Tensor<1>,
    stride: usize,
    transposed: bool,
) -> Tensor<4> {
    Tensor::from_dispatch(<Dispatch as GemmConvBackend>::gemm_conv2d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        stride,
        transposed,
    ))
}

/// [`Conv2d`]'s forward: the GEMM convolution where it applies (see the module docs), burn's
/// otherwise. Same parameters, same result up to the order of floating-point sums.
///
/// # Shapes
/// - `x`: `[N, C, H, W]`; returns `[N, Co, Ho, Wo]`
pub fn conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let supported = gemm_applies(&x, conv.stride, conv.kernel_size, conv.dilation)
        && conv.groups == 1
        && matches!(conv.padding, PaddingConfig2d::Valid);
    match (&conv.bias, supported) {
        (Some(bias), true) => gemm_forward(x, conv.weight.val(), bias.val(), conv.stride[0], false),
        _ => conv.forward(x),
    }
}

/// [`ConvTranspose2d`]'s forward: the GEMM transposed convolution where it applies (see the module
/// docs), burn's otherwise.
///
/// # Shapes
/// - `x`: `[N, Cin, h, w]`; returns `[N, Cout, (h - 1) s + k, (w - 1) s + k]`
pub fn conv_transpose2d(deconv: &ConvTranspose2d, x: Tensor<4>) -> Tensor<4> {
    let supported = gemm_applies(&x, deconv.stride, deconv.kernel_size, deconv.dilation)
        && deconv.groups == 1
        && deconv.padding == [0, 0]
        && deconv.padding_out == [0, 0];
    match (&deconv.bias, supported) {
        (Some(bias), true) => {
            gemm_forward(x, deconv.weight.val(), bias.val(), deconv.stride[0], true)
        }
        _ => deconv.forward(x),
    }
}
