//! The checkpoint reader on arbitrary bytes: `lodac_core::checkpoint::parse_checkpoint`, the parser
//! `lodac_nn::CheckpointReader::from_bytes` runs (the safetensors header JSON, offsets, dtypes,
//! each shape times its dtype size against the data, the `__metadata__` entries: format version,
//! step, config, parameter ids). It must return an error naming the file, never panic, and never
//! allocate more than the input can hold (run with `-malloc_limit_mb`); a parsed tensor holds
//! exactly as many values as its shape.
//!
//! With the feature `nn` (which builds burn: over 80 minutes under the sanitizer on 2 busy cores,
//! 46 minutes without one, `-s none`, beside other work) it also runs what the loaders do with the result: `CheckpointReader::from_bytes`, every tensor
//! read back at ranks 1 and 2, a small MLP loaded from prefix `m` with and without its stored
//! parameter ids, and every byte blob restored as an Adam state.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lodac_core::checkpoint::parse_checkpoint;

#[cfg(feature = "nn")]
thread_local! {
    /// Set while `load_optimizer` runs: burn 0.22.1's Adam-state loader panics on some corrupt
    /// states, and `lodac_nn::Adam::load_state` catches that panic and returns an error (its docs).
    /// libfuzzer-sys's panic hook aborts at the panic itself, before any `catch_unwind`, so it would
    /// report that handled panic as a crash; the hook below stays silent for it. A panic that
    /// escapes `load_optimizer` still reaches the fuzz target's own `catch_unwind` and aborts.
    static IN_CAUGHT_LOADER: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

#[cfg(feature = "nn")]
fn load(data: &[u8]) {
    use lodac_nn::{AdamConfig, CheckpointReader, Device, Mlp, MlpConfig, default_device};
    use std::sync::OnceLock;
    static MODULE: OnceLock<(Device, Mlp)> = OnceLock::new();
    let (device, mlp) = MODULE.get_or_init(|| {
        let abort_hook = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_CAUGHT_LOADER.with(std::cell::Cell::get) {
                abort_hook(info);
            }
        }));
        let device = default_device();
        let mlp = MlpConfig::new(3, [4], 2).init(&device);
        (device, mlp)
    });
    let Ok(r) = CheckpointReader::from_bytes("fuzz.safetensors".into(), data) else {
        return;
    };
    for name in r.tensors().keys() {
        let _ = r.tensor::<1>(name, None, device).map_err(|e| e.to_string());
        let _ = r.tensor::<2>(name, None, device).map_err(|e| e.to_string());
        let _ = r
            .tensor::<2>(name, Some([4, 2]), device)
            .map_err(|e| e.to_string());
    }
    let _ = r.load_module("m", mlp.clone()).map_err(|e| e.to_string());
    let _ = r
        .load_module_with_ids("m", mlp.clone())
        .map_err(|e| e.to_string());
    for name in r.blob_names() {
        IN_CAUGHT_LOADER.with(|c| c.set(true));
        let loaded = r
            .load_optimizer(name, AdamConfig::new(1e-3).init())
            .map_err(|e| e.to_string());
        IN_CAUGHT_LOADER.with(|c| c.set(false));
        let _ = loaded;
    }
}

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.safetensors");
    match parse_checkpoint(path, data) {
        Ok(parsed) => {
            let _ = (parsed.meta.step, parsed.meta.config.to_string());
            for (name, (shape, values)) in &parsed.tensors {
                let n = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
                assert_eq!(n, Some(values.len()), "tensor `{name}` of shape {shape:?}");
            }
            if let Some(state) = parsed.blobs.get("state") {
                let _ = serde_json::from_slice::<serde_json::Value>(state);
            }
        }
        Err(e) => {
            let message = e.to_string();
            assert!(message.contains("fuzz.safetensors"), "{message}");
        }
    }
    #[cfg(feature = "nn")]
    load(data);
});
