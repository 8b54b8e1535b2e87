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
