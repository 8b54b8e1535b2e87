//! Helpers shared by the golden-value tests: reading the numpy fixtures of `tests/golden/` and
//! comparing against them.

// Each test crate uses its own subset.
#![allow(dead_code)]

use lodac_nn::{Device, HostTensor, Tensor, TensorData};
use serde_json::Value;

/// The JSON fixture `tests/golden/{name}`.
pub fn fixture(name: &str) -> Value {
    let path = format!("{}/tests/golden/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// The `shape` of a stored array `{"shape": [...], "data": [...]}`.
pub fn shape(v: &Value) -> Vec<usize> {
    v["shape"]
        .as_array()
        .expect("shape")
        .iter()
        .map(|d| d.as_u64().expect("dim") as usize)
        .collect()
}

/// The `data` of a stored array, as f32.
pub fn data(v: &Value) -> Vec<f32> {
    v["data"]
        .as_array()
        .expect("data")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

/// A stored array as a tensor of rank `D`.
pub fn t<const D: usize>(v: &Value, device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(data(v), shape(v)), device)
}

/// A stored number.
pub fn num(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

/// A tensor's values on the host.
pub fn host<const D: usize>(x: Tensor<D>) -> Vec<f32> {
    HostTensor::from_tensor(x).data
}

/// `got` equals numpy's `want` elementwise within `tol` relative (absolute below 1).
pub fn close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= tol * w.abs().max(1.0),
            "{what}[{i}]: {g} vs numpy {w}"
        );
    }
}
