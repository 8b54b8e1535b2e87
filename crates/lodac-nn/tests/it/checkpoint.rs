//! Checkpoint round trip, shape checks, corrupt files, and readback with Python's safetensors.

use crate::common;

use std::path::PathBuf;
use std::process::Command;

use common::rng_lock;
use lodac_nn::{
    Activation, CHECKPOINT_FORMAT_VERSION, CheckpointError, CheckpointReader, CheckpointWriter,
    HostTensor, MlpConfig, Tensor, default_device, seed,
};
use serde_json::{Value, json};

fn actor_config() -> MlpConfig {
    MlpConfig::new(5, [8, 8], 3)
        .with_activation(Activation::Silu)
        .with_layer_norm(true)
}

#[test]
fn round_trip_gives_identical_outputs() {
    let _rng = rng_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("ckpt.safetensors");
    let device = default_device();
    seed(&device, 1);
    let actor = actor_config().init(&device);
    let critic = MlpConfig::new(8, [4], 1).init(&device);
    let log_alpha = Tensor::<1>::from_floats([-0.25], &device);
    let config = json!({"algo": "lodac", "actor": actor_config()});

    let mut w = CheckpointWriter::new(1234, config.clone());
    w.add_module("actor", &actor)
        .add_module("critic", &critic)
        .add_tensor("log_alpha", &log_alpha);
    w.save(&path).expect("save");

    // Fresh modules from another seed: different weights until loaded.
    seed(&device, 2);
    let fresh_actor = actor_config().init(&device);
    let fresh_critic = MlpConfig::new(8, [4], 1).init(&device);
    let x = Tensor::<2>::from_floats(
        [[0.1, -0.2, 0.3, 0.4, -0.5], [1.0, 2.0, -3.0, 0.0, 0.5]],
        &device,
    );
    let out = |m: &lodac_nn::Mlp, x: Tensor<2>| HostTensor::from_tensor(m.forward(x)).data;
    assert_ne!(out(&fresh_actor, x.clone()), out(&actor, x.clone()));

    let r = CheckpointReader::open(&path).expect("open");
    assert_eq!(r.meta().step, 1234);
    assert_eq!(r.meta().config, config);
    assert_eq!(r.meta().format_version, CHECKPOINT_FORMAT_VERSION);
    let loaded_actor = r.load_module("actor", fresh_actor).expect("load actor");
    let loaded_critic = r.load_module("critic", fresh_critic).expect("load critic");
    assert_eq!(out(&loaded_actor, x.clone()), out(&actor, x));
    let h = Tensor::<2>::ones([2, 8], &device);
    assert_eq!(out(&loaded_critic, h.clone()), out(&critic, h));
    let a = r
        .tensor::<1>("log_alpha", Some([1]), &device)
        .expect("log_alpha");
    assert_eq!(a.into_scalar::<f32>(), -0.25);
    // Loaded parameters are trainable again.
    assert!(loaded_actor.output.weight.val().is_require_grad());
    assert!(matches!(
        r.tensor::<2>("log_alpha", None, &device),
        Err(CheckpointError::RankMismatch { .. })
    ));
}

#[test]
fn other_shapes_are_an_error_naming_tensor_and_shapes() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("small.safetensors");
    let device = default_device();
    let small = MlpConfig::new(5, [8], 3).init(&device);
    let mut w = CheckpointWriter::new(0, json!({}));
    w.add_module("q", &small);
    w.save(&path).expect("save");
    let r = CheckpointReader::open(&path).expect("open");

    let wide = MlpConfig::new(5, [16], 3).init(&device);
    let err = r.load_module("q", wide).expect_err("shape mismatch");
    let msg = err.to_string();
    assert!(
        matches!(&err, CheckpointError::ShapeMismatch { name, expected, found, .. }
            if name == "q.hidden.0.weight" && expected == &vec![5, 16] && found == &vec![5, 8]),
        "{err:?}"
    );
    for part in [
        "q.hidden.0.weight",
        "[5, 8]",
        "[5, 16]",
        "small.safetensors",
    ] {
        assert!(msg.contains(part), "message {msg:?} lacks {part:?}");
    }

    let deeper = MlpConfig::new(5, [8, 8], 3).init(&device);
    let err = r.load_module("q", deeper).expect_err("missing layer");
    assert!(
        matches!(
            &err,
            CheckpointError::ShapeMismatch { .. } | CheckpointError::Missing { .. }
        ),
        "{err:?}"
    );

    let with_ln = MlpConfig::new(5, [8], 3)
        .with_layer_norm(true)
        .init(&device);
    let err = r
        .load_module("q", with_ln)
        .expect_err("no LayerNorm in file");
    assert!(
        matches!(&err, CheckpointError::Missing { name, .. } if name == "q.norms.0.gamma"),
        "{err:?}"
    );

    let shallow = MlpConfig::new(5, [], 3).init(&device);
    let err = r
        .load_module("q", shallow)
        .expect_err("extra tensors in file");
    assert!(
        matches!(
            &err,
            CheckpointError::ShapeMismatch { .. } | CheckpointError::Unexpected { .. }
        ),
        "{err:?}"
    );

    let err = r
        .load_module("nothing", MlpConfig::new(5, [8], 3).init(&device))
        .expect_err("prefix");
    assert!(err.to_string().contains("nothing.hidden.0.weight"), "{err}");
}

#[test]
fn truncated_or_corrupt_files_are_errors_naming_the_file() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    let good = dir.path().join("good.safetensors");
    let device = default_device();
    let mut w = CheckpointWriter::new(3, json!({"a": 1}));
    w.add_module("m", &MlpConfig::new(4, [8], 2).init(&device));
    w.save(&good).expect("save");
    let bytes = std::fs::read(&good).expect("read");

    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("truncated.safetensors", bytes[..bytes.len() - 10].to_vec()),
        ("header_only.safetensors", bytes[..40].to_vec()),
        ("tiny.safetensors", bytes[..3].to_vec()),
        ("empty.safetensors", Vec::new()),
        (
            "garbage.safetensors",
            b"this is not a checkpoint at all, just some text".to_vec(),
        ),
    ];
    for (name, content) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, content).expect("write");
        let err = CheckpointReader::open(&path).expect_err(name);
        assert!(err.to_string().contains(name), "{name}: {err}");
    }
    let missing = dir.path().join("missing.safetensors");
    let err = CheckpointReader::open(&missing).expect_err("missing");
    assert!(
        matches!(err, CheckpointError::Io { .. })
            && err.to_string().contains("missing.safetensors"),
        "{err}"
    );
}

#[test]
fn save_is_atomic_and_replaces() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("c.safetensors");
    let device = default_device();
    let m = MlpConfig::new(2, [3], 1).init(&device);
    for step in [1, 2] {
        let mut w = CheckpointWriter::new(step, json!(null));
        w.add_module("m", &m);
        w.save(&path).expect("save");
    }
    assert_eq!(CheckpointReader::open(&path).expect("open").meta().step, 2);
    assert_eq!(
        std::fs::read_dir(dir.path()).expect("ls").count(),
        1,
        "no temp files left"
    );

    let mut w = CheckpointWriter::new(0, json!(null));
    w.add_module("m", &m).add_module("m", &m);
    assert!(matches!(
        w.save(dir.path().join("d.safetensors")),
        Err(CheckpointError::Duplicate { .. })
    ));
}

#[test]
fn python_safetensors_reads_the_checkpoint() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("py.safetensors");
    let device = default_device();
    let actor = actor_config().init(&device);
    let config = json!({"name": "walker", "lr": 3e-4, "hidden": [8, 8]});
    let mut w = CheckpointWriter::new(42, config.clone());
    w.add_module("actor", &actor).add_tensor(
        "stats.mean",
        &Tensor::<2>::from_floats([[1.5, -2.0, 1e-7]], &device),
    );
    w.save(&path).expect("save");

    let tensors: serde_json::Map<String, Value> = w
        .tensors()
        .iter()
        .map(|(k, t)| (k.clone(), json!({"shape": t.shape, "data": t.data})))
        .collect();
    let expected = json!({
        "tensors": tensors,
        "metadata": {
            "format_version": CHECKPOINT_FORMAT_VERSION.to_string(),
            "step": "42",
        },
    });
    let expected_path = dir.path().join("expected.json");
    std::fs::write(&expected_path, expected.to_string()).expect("write expected");

    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/read_checkpoint.py");
    let out = Command::new(
        lodac_core::python::project_python("`safetensors` and `numpy`")
            .unwrap_or_else(|e| panic!("{e}")),
    )
    .arg(&script)
    .arg(&path)
    .arg(&expected_path)
    .output()
    .expect("run python");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "read_checkpoint.py failed:\n{stderr}");
    let summary: Value = serde_json::from_slice(&out.stdout).expect("JSON from read_checkpoint.py");
    assert_eq!(summary["config"], config);
    assert_eq!(summary["shapes"]["actor.hidden.0.weight"], json!([5, 8]));
    assert_eq!(summary["shapes"]["actor.norms.1.gamma"], json!([8]));
    assert_eq!(summary["shapes"]["stats.mean"], json!([1, 3]));
    assert_eq!(
        summary["names"].as_array().map(Vec::len),
        Some(w.tensors().len())
    );
}

/// Every truncation of a small checkpoint, and every single-byte corruption of it (each byte set to
/// 0xFF, then to `"`), read and loaded into a module: never a panic. A truncation is always an error
/// that names the file; a corrupted byte is an error naming the file or, where it only changed a
/// stored value, a load that succeeds.
#[test]
fn no_truncation_or_corrupted_byte_panics_the_reader() {
    let _rng = rng_lock();
    let device = default_device();
    let module = MlpConfig::new(3, [4], 2).init(&device);
    let mut w = CheckpointWriter::new(7, json!({"a": [1, 2]}));
    w.add_module("m", &module)
        .add_bytes("blob", b"{\"k\": 1}".to_vec());
    let bytes = w.to_bytes().expect("serialise");
    let read = |content: &[u8]| {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let r = CheckpointReader::from_bytes("fuzzed.safetensors".into(), content)?;
            let _ = r.bytes("blob");
            r.load_module("m", module.clone()).map(|_| ())
        }))
    };
    for len in 0..bytes.len() {
        match read(&bytes[..len]) {
            Ok(Err(e)) => assert!(e.to_string().contains("fuzzed.safetensors"), "{len}: {e}"),
            Ok(Ok(())) => panic!(
                "a checkpoint truncated to {len} of {} bytes loaded",
                bytes.len()
            ),
            Err(_) => panic!("a checkpoint truncated to {len} bytes panicked the reader"),
        }
    }
    for at in 0..bytes.len() {
        for value in [0xFF, b'"'] {
            let mut corrupt = bytes.clone();
            corrupt[at] = value;
            match read(&corrupt) {
                Ok(Err(e)) => assert!(e.to_string().contains("fuzzed.safetensors"), "{at}: {e}"),
                Ok(Ok(())) => {}
                Err(_) => panic!("byte {at} set to {value:#x} panicked the reader"),
            }
        }
    }
}

/// Writes the seed corpus of the `checkpoint` fuzz target (`fuzz/fuzz_targets/checkpoint.rs`) into
/// the folder `LODAC_FUZZ_SEEDS` names: checkpoints of the module that target loads (an MLP 3 -> 4 ->
/// 2 under `m`, with an Adam state under `optim.m` after one update, a `state` blob and a scalar),
/// one with metadata only, and truncated and corrupted copies. Run by hand:
/// `LODAC_FUZZ_SEEDS=fuzz/corpus/checkpoint cargo test --release -p lodac-nn --test it -- --ignored
/// checkpoint_fuzz_seeds`.
#[test]
#[ignore = "writes the fuzz corpus's seeds; run by hand"]
fn checkpoint_fuzz_seeds() {
    let Some(dir) = std::env::var_os("LODAC_FUZZ_SEEDS").map(PathBuf::from) else {
        panic!("set LODAC_FUZZ_SEEDS to the folder to write the seeds to");
    };
    std::fs::create_dir_all(&dir).expect("create the seed folder");
    let _rng = rng_lock();
    let device = default_device();
    seed(&device, 3);
    let mlp = MlpConfig::new(3, [4], 2).init(&device);
    let mut opt = lodac_nn::AdamConfig::new(1e-2).init();
    let x = Tensor::<2>::from_floats([[0.1, -0.2, 0.3]], &device);
    let loss = mlp.clone().forward(x).square().mean();
    let mlp = opt.step(mlp, loss).0;
    let log_alpha = Tensor::<1>::from_floats([-0.5], &device);

    let mut full = CheckpointWriter::new(12, json!({"kind": "fuzz", "hidden": [4]}));
    full.add_module("m", &mlp)
        .add_optimizer("optim.m", &opt)
        .add_tensor("log_alpha", &log_alpha)
        .add_bytes("state", br#"{"iteration":1,"synthetic_len":4}"#.to_vec());
    let full = full.to_bytes().expect("serialise");
    let mut module_only = CheckpointWriter::new(0, json!({}));
    module_only.add_module("m", &mlp);
    let module_only = module_only.to_bytes().expect("serialise");
    let empty = CheckpointWriter::new(0, json!(null))
        .to_bytes()
        .expect("serialise");
    let header = 8 + u64::from_le_bytes(full[..8].try_into().expect("8 bytes")) as usize;
    let mut seeds = vec![
        ("full", full.clone()),
        ("module-only", module_only),
        ("metadata-only", empty),
        ("cut-in-header", full[..header / 2].to_vec()),
        ("cut-after-header", full[..header].to_vec()),
        ("cut-in-data", full[..full.len() - 7].to_vec()),
    ];
    for (name, at, value) in [("flip-length", 0, 0x7F), ("flip-header", header / 3, b'9')] {
        let mut bytes = full.clone();
        bytes[at] = value;
        seeds.push((name, bytes));
    }
    let mut corrupt_optimizer = full.clone();
    let end = corrupt_optimizer.len();
    corrupt_optimizer[header..end].fill(0xFF);
    seeds.push(("corrupt-data", corrupt_optimizer));
    for (name, bytes) in seeds {
        std::fs::write(dir.join(format!("{name}.safetensors")), bytes).expect("write a seed");
    }
}

/// A safetensors file of one tensor `w` with this dtype and shape and no data, and lodac's metadata.
fn header_only(dtype: &str, shape: &str) -> Vec<u8> {
    let header = format!(
        r#"{{"__metadata__":{{"format_version":"1","step":"0","config":"null"}},"w":{{"dtype":"{dtype}","shape":{shape},"data_offsets":[0,0]}}}}"#
    );
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header.as_bytes());
    bytes
}

/// safetensors accepts a shape with a zero in it whatever its other dimensions are (its element
/// count is 0), so `[0, 2^40, 2^40]` passed and reached the backend, whose strides overflow on it.
/// Found by review while the `checkpoint` fuzz target was written: a shape whose nonzero dimensions
/// multiply past 2^64 is an error naming the file and the tensor; an empty tensor of sane dimensions
/// still loads.
#[test]
fn a_zero_size_tensor_whose_dimensions_multiply_past_2_64_is_an_error() {
    let huge = CheckpointReader::from_bytes(
        "huge.safetensors".into(),
        &header_only("F32", "[0,1099511627776,1099511627776]"),
    )
    .expect_err("a shape past 2^64");
    assert!(
        matches!(huge, CheckpointError::Corrupt { .. })
            && huge.to_string().contains("huge.safetensors")
            && huge.to_string().contains("`w`"),
        "{huge}"
    );
    let blob = CheckpointReader::from_bytes(
        "huge.safetensors".into(),
        &header_only("U8", "[0,18446744073709551615,2]"),
    )
    .expect_err("a blob shape past 2^64");
    assert!(blob.to_string().contains("past 2^64"), "{blob}");
    let empty = CheckpointReader::from_bytes(
        "empty.safetensors".into(),
        &header_only("F32", "[0,1099511627776]"),
    )
    .expect("an empty tensor");
    assert_eq!(empty.tensors()["w"].shape, [0, 1 << 40]);
    assert!(empty.tensors()["w"].data.is_empty());
}

/// The `checkpoint` fuzz target runs without burn (building it under the sanitizer takes over an
/// hour here), so the one reader of checkpoint bytes it cannot reach, burn's parser of an Adam state
/// blob, is exercised here: every truncation of a real state, and every byte of it set to 0xFF and
/// to 0, restored with `load_optimizer`: never a panic, and an error names the file and the blob.
/// Before `Adam::load_state` caught them, 68 of the corrupted bytes panicked inside burn 0.22.1 (64
/// a state tensor without a parameter id, `module_optimizer.rs:277`; 4 a tensor operation error on
/// a state of the wrong shape, `burn-tensor` `base.rs:2347`).
#[test]
fn no_truncated_or_corrupted_optimizer_state_panics_the_loader() {
    let _rng = rng_lock();
    let device = default_device();
    seed(&device, 4);
    let mlp = MlpConfig::new(3, [4], 2).init(&device);
    let adam = lodac_nn::AdamConfig::new(1e-2);
    let mut opt = adam.init();
    let x = Tensor::<2>::from_floats([[0.1, -0.2, 0.3]], &device);
    let loss = mlp.clone().forward(x).square().mean();
    let mlp = opt.step(mlp, loss).0;
    let state = opt.state_bytes().expect("state");
    let restore = |bytes: Vec<u8>| {
        let mut w = CheckpointWriter::new(1, json!({}));
        w.add_module("m", &mlp).add_bytes("optim.m", bytes);
        let file = w.to_bytes().expect("serialise");
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let r = CheckpointReader::from_bytes("optim.safetensors".into(), &file)
                .expect("a valid file");
            r.load_optimizer("optim.m", adam.init()).map(|_| ())
        }))
    };
    assert!(matches!(restore(state.clone()), Ok(Ok(()))));
    let names_it = |e: CheckpointError| {
        let text = e.to_string();
        assert!(
            text.contains("optim.safetensors") && text.contains("optim.m"),
            "{text}"
        );
    };
    for len in 0..state.len() {
        match restore(state[..len].to_vec()) {
            Ok(Err(e)) => names_it(e),
            Ok(Ok(())) => {}
            Err(_) => panic!(
                "an Adam state truncated to {len} of {} bytes panicked",
                state.len()
            ),
        }
    }
    for at in 0..state.len() {
        for value in [0xFF, 0] {
            let mut corrupt = state.clone();
            corrupt[at] = value;
            match restore(corrupt) {
                Ok(Err(e)) => names_it(e),
                Ok(Ok(())) => {}
                Err(_) => panic!("Adam state byte {at} set to {value:#x} panicked the loader"),
            }
        }
    }
}

/// A crash the `checkpoint` fuzz target found with `--features nn` (session 21, the first run of the
/// burn loaders): one flipped bit in a checkpoint's Adam state, so that a state tensor has no parameter
/// id. burn 0.22.1's loader panics there (`module_optimizer.rs:277`); `load_optimizer` must turn that
/// into an error naming the file and the blob, and the MLP beside it must still load.
#[test]
fn the_fuzzers_adam_state_without_a_parameter_id_is_an_error_not_a_panic() {
    let _rng = rng_lock();
    let device = default_device();
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/fuzz-checkpoint-adam-state-without-param-id.safetensors");
    let bytes = std::fs::read(&path).expect("the fixture");
    let r = CheckpointReader::from_bytes("fuzz.safetensors".into(), &bytes).expect("a valid file");
    let mlp = MlpConfig::new(3, [4], 2).init(&device);
    r.load_module_with_ids("m", mlp).expect("the module loads");
    let loaded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        r.load_optimizer("optim.m", lodac_nn::AdamConfig::new(1e-3).init())
            .map(|_| ())
    }))
    .expect("load_optimizer must not panic");
    let err = loaded
        .expect_err("a state tensor without a parameter id")
        .to_string();
    assert!(
        err.contains("fuzz.safetensors") && err.contains("optim.m") && err.contains("parameter id"),
        "{err}"
    );
}
