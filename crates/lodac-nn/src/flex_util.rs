//! Host access to burn CPU (`Flex`) tensors for the hand-written kernels ([`gemm_conv`](crate::gemm_conv),
//! [`twin_norm`](crate::twin_norm)).

use burn::backend::Flex;
use burn::backend::tensor::FloatTensor;
use burn::tensor::{DType, TensorData};

/// The tensor with contiguous f32 storage (a copy only if it was strided).
///
/// # Panics
/// If the tensor is not f32 (callers check the dtype before taking a fused path).
pub(crate) fn contiguous(t: FloatTensor<Flex>) -> FloatTensor<Flex> {
    assert_eq!(t.dtype(), DType::F32, "fused CPU kernels: f32 tensors only");
    t.to_contiguous()
}

/// The values of a tensor made [`contiguous`], without a copy.
pub(crate) fn values(t: &FloatTensor<Flex>) -> &[f32] {
    let (start, end) = t
        .layout()
        .contiguous_offsets()
        .expect("fused CPU kernels: contiguous tensor");
    &t.storage::<f32>()[start..end]
}

/// A CPU tensor of `shape` owning `values`.
pub(crate) fn flex<const D: usize>(values: Vec<f32>, shape: [usize; D]) -> FloatTensor<Flex> {
    FloatTensor::<Flex>::from_data(TensorData::new(values, shape))
}

/// A matrix (or a batch of matrices) in a CPU tensor's storage, read in place as burn-flex's matmul
/// reads its operands: from the storage at the tensor's start offset, with its own strides, so
/// that a `gemm` call on it is the call burn-flex makes (the same bits: the `gemm` crate picks its
/// kernels by the strides too, e.g. a matrix-vector product of a transposed input).
#[derive(Clone, Copy)]
pub(crate) struct MatrixView<'a> {
    /// The storage from the tensor's first element on.
    pub data: &'a [f32],
    /// Elements between matrices of the batch (0 for a rank-2 tensor or a broadcast batch).
    pub batch: usize,
    /// Elements between rows.
    pub rs: usize,
    /// Elements between columns.
    pub cs: usize,
}

impl<'a> MatrixView<'a> {
    /// The view of an f32 tensor of rank 2 or 3, or `None` when a stride is negative (a flipped
    /// tensor), which the caller makes [`contiguous`] first.
    pub fn of(t: &'a FloatTensor<Flex>) -> Option<Self> {
        assert_eq!(t.dtype(), DType::F32, "fused CPU kernels: f32 tensors only");
        let layout = t.layout();
        let strides = layout.strides();
        if strides.iter().any(|&s| s < 0) {
            return None;
        }
        let stride = |i: usize| strides[i] as usize;
        let rank = strides.len();
        let batch = match rank {
            2 => 0,
            // A batch of one, or a broadcast one, is read at offset 0 for every matrix.
            3 if layout.shape()[0] > 1 => stride(0),
            3 => 0,
            _ => panic!("MatrixView: rank {rank}, expected 2 or 3"),
        };
        Some(Self {
            data: &t.storage::<f32>()[layout.start_offset()..],
            batch,
            rs: stride(rank - 2),
            cs: stride(rank - 1),
        })
    }

    /// The `c`-th matrix of the batch.
    pub fn matrix(self, c: usize) -> &'a [f32] {
        &self.data[c * self.batch..]
    }

    /// The strides of the matrix read transposed (burn's `transpose` / `swap_dims` view).
    pub fn transposed(self) -> Self {
        Self {
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    /// `(row stride, column stride)`.
    pub fn strides(self) -> (usize, usize) {
        (self.rs, self.cs)
    }
}

/// The tensor itself when [`MatrixView::of`] can read it in place, else a contiguous copy.
pub(crate) fn readable(t: FloatTensor<Flex>) -> FloatTensor<Flex> {
    if MatrixView::of(&t).is_some() {
        t
    } else {
        contiguous(t)
    }
}
