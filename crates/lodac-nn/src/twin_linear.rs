//! The twin critics' linear layer, `x @ W_k + b_k` for both critics, as one operation with its own
//! backward pass.
//!
//! Written with burn's ops it is an `expand` (when both critics read one input), a batched matmul
//! and a broadcast add: three autodiff nodes, and on burn's CPU backend every matmul output is
//! allocated as bytes and then copied into an aligned buffer (`FlexTensor::empty`; the memmove was
//! 4.5% of the `cpu` LODAC update, docs/performance.md, session 22), the add allocates a second
//! output, and the backward's two products copy again. Here each output is one `Vec<f32>` written
//! by the `gemm` crate and owned by the tensor, and the bias is added in place.
//!
//! The arithmetic is burn's, operation for operation, so the results are the same bits (checked in
//! `tests/it/twin_linear.rs`): the same `gemm::gemm` call per critic, on the operands read in place
//! with their own strides (`flex_util::MatrixView`: the `gemm` crate picks its kernels by the
//! strides, so a contiguous copy of a transposed input can round differently), and the same choice
//! of threading as burn-flex's batched matmul; the bias added after the product; the gradients
//! `dx = dy W^T`, `dW = x^T dy` as burn's matmul backward computes them, and `db` (and, for a shared
//! input, `dx` over the two critics) reduced by burn's own `sum_dim`, as its broadcast and `expand`
//! backward passes do. Implemented on burn's CPU backend; [`twin_linear`] falls back to the composed
//! ops on any other backend.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::DType;
use rayon::prelude::*;

use crate::flex_util::{MatrixView, contiguous, flex, readable, values};
use crate::gemm_conv::applies_on;
use crate::{Tensor, iqn::TWIN};

/// burn-flex's threshold (`m n k`) above which one product runs on rayon's threads inside `gemm`.
const PARALLEL_THRESHOLD: usize = 192 * 192 * 192;

/// burn-flex's threshold (total `m n k` of a batch) above which a batch of smaller products runs
/// one product per thread.
const BATCH_PARALLEL_THRESHOLD: usize = 128 * 128 * 128;

/// Rows per parallel block of the bias add.
const ADD_BLOCK_ROWS: usize = 1024;

/// `dst [m, n] = lhs [m, k] rhs [k, n]` for the two critics' operands, threaded as burn-flex's
/// batched matmul threads a batch of two: a large product uses every thread inside `gemm`, two
/// smaller ones run side by side, small ones in turn. Each operand is given by its slice for
/// critic `c` and its (row, column) strides.
fn twin_products<'a>(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    lhs: impl Fn(usize) -> &'a [f32] + Sync,
    lhs_strides: (usize, usize),
    rhs: impl Fn(usize) -> &'a [f32] + Sync,
    rhs_strides: (usize, usize),
) {
    let per_product = m.saturating_mul(n).saturating_mul(k);
    let one = |c: usize, dst: &mut [f32], parallelism| {
        crate::gemm_conv::gemm_strided(
            (m, n, k),
            dst,
            lhs(c),
            lhs_strides,
            rhs(c),
            rhs_strides,
            parallelism,
        );
    };
    if per_product >= PARALLEL_THRESHOLD {
        for (c, dst) in dst.chunks_exact_mut(m * n).enumerate() {
            one(c, dst, gemm::Parallelism::Rayon(0));
        }
    } else if TWIN * per_product >= BATCH_PARALLEL_THRESHOLD {
        dst.par_chunks_exact_mut(m * n)
            .enumerate()
            .for_each(|(c, dst)| one(c, dst, gemm::Parallelism::None));
    } else {
        for (c, dst) in dst.chunks_exact_mut(m * n).enumerate() {
            one(c, dst, gemm::Parallelism::None);
        }
    }
}

/// The twin linear layer as a burn backend extension: implemented on burn's CPU backend (`Flex`)
/// and, with its backward pass, under autodiff.
#[backend_extension(Flex, Autodiff)]
pub trait TwinLinearBackend: Backend {
    /// `x @ W_k + b_k`: `x [2, rows, d_in]` (or `[1, rows, d_in]`, read by both critics),
    /// `weight [2, d_in, d_out]`, `bias [2, G, d_out]` -> `[2, rows, d_out]`, bias row `g` added to
    /// the `g`-th block of `rows / G` rows (`G = 1`: one bias for every row).
    fn twin_linear(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self>;

    /// The gradient of the two critics' inputs, `dy_k W_k^T`: `dy [2, rows, d_out]`, `weight
    /// [2, d_in, d_out]` -> `[2, rows, d_in]` (a shared input's gradient is its sum over `k`). Not
    /// differentiable.
    fn twin_linear_input_grad(
        dy: FloatTensor<Self>,
        weight: FloatTensor<Self>,
    ) -> FloatTensor<Self>;

    /// The gradient of the weight, `x_k^T dy_k`: `x [2 or 1, rows, d_in]`, `dy [2, rows, d_out]` ->
    /// `[2, d_in, d_out]`. Not differentiable.
    fn twin_linear_weight_grad(x: FloatTensor<Self>, dy: FloatTensor<Self>) -> FloatTensor<Self>;
}

impl TwinLinearBackend for Flex {
    fn twin_linear(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let [_, rows, d_in] = x.shape().dims::<3>();
        let d_out = weight.shape().dims::<3>()[2];
        let groups = bias.shape().dims::<3>()[1];
        let (x, weight, bias) = (readable(x), readable(weight), contiguous(bias));
        let (xv, wv, bv) = (view(&x), view(&weight), values(&bias));
        let mut y = vec![0.0f32; TWIN * rows * d_out];
        twin_products(
            (rows, d_out, d_in),
            &mut y,
            |c| xv.matrix(c),
            xv.strides(),
            |c| wv.matrix(c),
            wv.strides(),
        );
        // The bias after the product, as burn's broadcast add (one f32 addition per value), in
        // blocks of rows on rayon's threads (at the `cpu` shape the CQL rows make this a pass over
        // about 126 MB).
        if d_out > 0 && rows > 0 {
            let group_rows = rows / groups;
            for (y, b) in y
                .chunks_exact_mut(rows * d_out)
                .zip(bv.chunks_exact(groups * d_out))
            {
                y.par_chunks_mut(ADD_BLOCK_ROWS * d_out)
                    .enumerate()
                    .for_each(|(block_index, block)| {
                        let first_row = block_index * ADD_BLOCK_ROWS;
                        for (i, row) in block.chunks_exact_mut(d_out).enumerate() {
                            let g = (first_row + i) / group_rows;
                            for (v, b) in row.iter_mut().zip(&b[g * d_out..(g + 1) * d_out]) {
                                *v += b;
                            }
                        }
                    });
            }
        }
        flex(y, [TWIN, rows, d_out])
    }

    fn twin_linear_input_grad(
        dy: FloatTensor<Self>,
        weight: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let [_, d_in, d_out] = weight.shape().dims::<3>();
        let rows = dy.shape().dims::<3>()[1];
        let (dy, weight) = (readable(dy), readable(weight));
        let (dyv, wv) = (view(&dy), view(&weight));
        let mut dx = vec![0.0f32; TWIN * rows * d_in];
        twin_products(
            (rows, d_in, d_out),
            &mut dx,
            |c| dyv.matrix(c),
            dyv.strides(),
            |c| wv.matrix(c),
            wv.transposed().strides(),
        );
        flex(dx, [TWIN, rows, d_in])
    }

    fn twin_linear_weight_grad(x: FloatTensor<Self>, dy: FloatTensor<Self>) -> FloatTensor<Self> {
        let [_, rows, d_in] = x.shape().dims::<3>();
        let d_out = dy.shape().dims::<3>()[2];
        let (x, dy) = (readable(x), readable(dy));
        let (xv, dyv) = (view(&x), view(&dy));
        let mut dw = vec![0.0f32; TWIN * d_in * d_out];
        twin_products(
            (d_in, d_out, rows),
            &mut dw,
            |c| xv.matrix(c),
            xv.transposed().strides(),
            |c| dyv.matrix(c),
            dyv.strides(),
        );
        flex(dw, [TWIN, d_in, d_out])
    }
}

/// The in-place view of a tensor [`readable`] returned.
fn view(t: &FloatTensor<Flex>) -> MatrixView<'_> {
    MatrixView::of(t).expect("readable: no negative strides")
}

/// The op's backward. State: the input `x` and the weight (inner-backend tensors, shared, not
/// copied), and the bias's number of row groups `G`.
#[derive(Debug)]
struct TwinLinearBackward;

impl<B: Backend + TwinLinearBackend> Backward<B, 3> for TwinLinearBackward {
    type State = (FloatTensor<B>, FloatTensor<B>, usize);

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [node_x, node_w, node_b] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        let (x, weight, groups) = ops.state;
        // Only the gradients of tracked operands, as burn's matmul skips the product of an
        // untracked one (the actor's step differentiates through the critic, not into its weights).
        if let Some(node) = node_x {
            let shared = x.shape().dims::<3>()[0] == 1;
            let dx = B::twin_linear_input_grad(dy.clone(), weight);
            // A shared input was expanded to both critics: burn's `expand` backward sums over them.
            let dx = if shared { B::float_sum_dim(dx, 0) } else { dx };
            grads.register::<B>(node.id, dx);
        }
        if let Some(node) = node_w {
            grads.register::<B>(node.id, B::twin_linear_weight_grad(x, dy.clone()));
        }
        if let Some(node) = node_b {
            // burn's broadcast add backward: the sum over the rows (of each group, a group's bias
            // having been broadcast over its rows as `[2, G, 1, d_out]` over `[2, G, rows / G,
            // d_out]`).
            let db = if groups == 1 {
                B::float_sum_dim(dy, 1)
            } else {
                let [_, rows, d_out] = dy.shape().dims::<3>();
                let dy = B::float_reshape(dy, [TWIN, groups, rows / groups, d_out].into());
                B::float_reshape(B::float_sum_dim(dy, 2), [TWIN, groups, d_out].into())
            };
            grads.register::<B>(node.id, db);
        }
    }
}

impl<B: Backend + TwinLinearBackend, C: CheckpointStrategy> TwinLinearBackend for Autodiff<B, C> {
    fn twin_linear(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        match TwinLinearBackward
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let groups = bias.shape().dims::<3>()[1];
                let (x, weight) = (x.into_primitive(), weight.into_primitive());
                let y = B::twin_linear(x.clone(), weight.clone(), bias.into_primitive());
                prep.finish((x, weight, groups), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::twin_linear(
                x.into_primitive(),
                weight.into_primitive(),
                bias.into_primitive(),
            )),
        }
    }

    fn twin_linear_input_grad(
        dy: FloatTensor<Self>,
        weight: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        FloatTensor::<Self>::new(B::twin_linear_input_grad(
            dy.into_primitive(),
            weight.into_primitive(),
        ))
    }

    fn twin_linear_weight_grad(x: FloatTensor<Self>, dy: FloatTensor<Self>) -> FloatTensor<Self> {
        FloatTensor::<Self>::new(B::twin_linear_weight_grad(
            x.into_primitive(),
            dy.into_primitive(),
        ))
    }
}

/// `x @ W_k + b_k` with burn's own ops: the definition, and the path on other backends.
///
/// # Shapes
/// - `x`: `[2, rows, d_in]` or `[1, rows, d_in]`; `weight`: `[2, d_in, d_out]`; `bias`:
///   `[2, G, d_out]` (row `g` for the `g`-th block of `rows / G` rows); returns `[2, rows, d_out]`
pub fn twin_linear_composed(x: Tensor<3>, weight: Tensor<3>, bias: Tensor<3>) -> Tensor<3> {
    let [k, rows, d_in] = x.dims();
    let x = if k == TWIN {
        x
    } else {
        x.expand([TWIN, rows, d_in])
    };
    let groups = bias.dims()[1];
    if groups == 1 {
        return x.matmul(weight) + bias;
    }
    let product = x.matmul(weight);
    let d_out = product.dims()[2];
    (bias.reshape([TWIN, groups, 1, d_out]) + product.reshape([TWIN, groups, rows / groups, d_out]))
        .reshape([TWIN, rows, d_out])
}

/// `x @ W_k + b_k` for each critic `k`: the one-node operation on burn's CPU backend (f32, the
/// same bits as [`twin_linear_composed`]), the composed ops elsewhere.
///
/// The bias may hold one row per group of rows: with `x` the `[B * M]` rows of `M` actions for
/// each of `B` states and `bias` `[2, B, d_out]` a per-state term, this is `state_b + a_{b,m} W_k`
/// in one pass (the IQN critic's first layer), without the broadcast add's second output.
///
/// # Shapes
/// - `x`: `[2, rows, d_in]` or `[1, rows, d_in]` (shared by both critics); `weight`:
///   `[2, d_in, d_out]`; `bias`: `[2, G, d_out]` with `G` dividing `rows` (`G = 1`: one bias for
///   every row); returns `[2, rows, d_out]`
pub fn twin_linear(x: Tensor<3>, weight: Tensor<3>, bias: Tensor<3>) -> Tensor<3> {
    let [k, rows, d_in] = x.dims();
    let [kw, w_in, d_out] = weight.dims();
    let [kb, groups, b_out] = bias.dims();
    assert!(
        (k == 1 || k == TWIN) && kw == TWIN && w_in == d_in,
        "twin_linear: x {:?}, weight {:?} (x [1 or 2, rows, d_in], weight [2, d_in, d_out])",
        x.dims(),
        weight.dims()
    );
    assert!(
        kb == TWIN && b_out == d_out && groups >= 1 && rows % groups == 0,
        "twin_linear: bias {:?} for {rows} rows of {d_out} (bias [2, G, d_out], G dividing rows)",
        bias.dims()
    );
    if x.dtype() == DType::F32 && applies_on(&x.device()) {
        Tensor::from_dispatch(<Dispatch as TwinLinearBackend>::twin_linear(
            x.into_dispatch(),
            weight.into_dispatch(),
            bias.into_dispatch(),
        ))
    } else {
        twin_linear_composed(x, weight, bias)
    }
}
