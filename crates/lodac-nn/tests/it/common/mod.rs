//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use lodac_nn::{HostTensor, Module, load_module_from};
use serde_json::Value;

/// flex's random generator is one per process; tests that seed it and draw from it hold this lock so
/// that tests running in parallel threads do not interleave their draws.
static RNG_LOCK: Mutex<()> = Mutex::new(());

/// Take the process-wide RNG lock (poisoning from a failed test is ignored).
pub fn rng_lock() -> MutexGuard<'static, ()> {
    RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// The golden fixture written by `tests/golden/make_nn_golden.py`.
pub fn golden() -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden/nn_golden.json");
    let text = std::fs::read_to_string(&path).expect("read nn_golden.json");
    serde_json::from_str(&text).expect("parse nn_golden.json")
}

/// `{"shape": [..], "data": [..]}` as a host tensor.
pub fn host(v: &Value) -> HostTensor {
    let shape = v["shape"]
        .as_array()
        .expect("shape")
        .iter()
        .map(|d| d.as_u64().expect("dim") as usize)
        .collect();
    let data = v["data"]
        .as_array()
        .expect("data")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect();
    HostTensor { shape, data }
}

/// A `{name: tensor}` object as a map.
pub fn host_map(v: &Value) -> BTreeMap<String, HostTensor> {
    v.as_object()
        .expect("object")
        .iter()
        .map(|(k, t)| (k.clone(), host(t)))
        .collect()
}

/// Load named golden parameters into `module`.
pub fn load<M: Module>(module: M, params: &Value) -> M {
    load_module_from(Path::new("nn_golden.json"), &host_map(params), "", module)
        .expect("load golden params")
}

/// Assert `|a - b| <= atol + rtol * |b|` element-wise.
pub fn assert_close(what: &str, a: &[f32], b: &[f32], atol: f32, rtol: f32) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= atol + rtol * y.abs(),
            "{what}[{i}]: got {x}, expected {y} (diff {})",
            (x - y).abs()
        );
    }
}
