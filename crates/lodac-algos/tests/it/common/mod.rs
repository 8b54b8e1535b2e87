//! Helpers shared by the agent tests: reading the numpy fixtures of `tests/golden/` and comparing
//! against them, and the tiny latent problems (buffers built directly, no world model) the baselines'
//! learning tests train on.

// Each test crate uses its own subset.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Mutex, MutexGuard};

use lodac_algos::{LatentAgent, Metric, ReplayBuffer};
use lodac_core::SeedTree;
use lodac_nn::{
    CheckpointReader, CheckpointWriter, Device, HostTensor, Module, Tensor, TensorData,
    default_device, load_module_from,
};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;
use serde_json::Value;

/// flex's generator is process-global: tests that build networks hold this lock (and build inside
/// `seeded`) so that parallel tests cannot interleave parameter draws.
static RNG_LOCK: Mutex<()> = Mutex::new(());

/// `value` written to JSON and read back (a config's round trip).
pub fn json_round_trip<T: serde::Serialize + serde::de::DeserializeOwned>(value: &T) -> T {
    serde_json::from_value(serde_json::to_value(value).expect("serialise")).expect("parse")
}

/// Hold [`RNG_LOCK`] (a test that panicked while holding it does not poison the others).
pub fn rng_lock() -> MutexGuard<'static, ()> {
    RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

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

/// A stored array as a host tensor.
pub fn stored(v: &Value) -> HostTensor {
    HostTensor {
        shape: shape(v),
        data: data(v),
    }
}

/// A stored array as a rank-2 tensor on the default device.
pub fn tensor2(v: &Value) -> Tensor<2> {
    t(v, &default_device())
}

/// `module` with its parameters replaced by the stored ones (`{name: array}`, PyTorch names).
pub fn load<M: Module>(module: M, params: &Value) -> M {
    let map: BTreeMap<String, HostTensor> = params
        .as_object()
        .expect("params")
        .iter()
        .map(|(k, v)| (k.clone(), stored(v)))
        .collect();
    load_module_from(Path::new("golden fixture"), &map, "", module).expect("load params")
}

/// A stored list of layer widths.
pub fn widths(v: &Value) -> Vec<usize> {
    v.as_array()
        .expect("widths")
        .iter()
        .map(|x| x.as_u64().expect("width") as usize)
        .collect()
}

/// `got` equals numpy's scalar `want` within 1e-5 relative (absolute below 1).
pub fn close_to(what: &str, got: f32, want: f64) {
    assert!(
        (got as f64 - want).abs() <= 1e-5 * want.abs().max(1.0),
        "{what}: {got} vs numpy {want}"
    );
}

/// A one-element tensor's value.
pub fn value(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

/// A one-step buffer: `n` terminal transitions with `z ~ U[-1, 1]^obs`, actions from `action`, reward
/// `reward(z, a)`.
pub fn one_step_buffer(
    n: usize,
    obs: usize,
    rng: &mut ChaCha8Rng,
    mut action: impl FnMut(&mut ChaCha8Rng) -> f32,
    reward: impl Fn(&[f32], f32) -> f32,
) -> ReplayBuffer {
    let mut buf = ReplayBuffer::new(obs, 1, n);
    for _ in 0..n {
        let z: Vec<f32> = (0..obs).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let a = action(rng);
        let next: Vec<f32> = (0..obs).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        buf.push(&z, &[a], reward(&z, a), &next, true);
    }
    buf
}

/// `updates` updates on batches drawn from the two buffers with `rng`; every update's metrics.
pub fn train(
    agent: &mut dyn LatentAgent,
    real: &ReplayBuffer,
    synthetic: &ReplayBuffer,
    updates: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec<Metric>> {
    let (nr, ns) = agent.batch_sizes();
    (0..updates)
        .map(|_| {
            let (r, s) = (real.sample(nr, rng), synthetic.sample(ns, rng));
            agent.update(&r, &s)
        })
        .collect()
}

/// The one-step problem of the baselines' learning tests: reward `-(a - 0.6 z_0)^2` on 2 features and
/// 1 action, real and synthetic buffers of 1024 uniform-action transitions drawn from
/// `SeedTree::new(data_seed)`, 1000 updates on batches from `SeedTree::new(batch_seed)`. Returns
/// the expected reward of the agent's mean action on 64 fixed states, before and after training.
pub fn one_step_improvement(
    agent: &mut dyn LatentAgent,
    data_seed: u64,
    batch_seed: u64,
) -> (f32, f32) {
    const OBS: usize = 2;
    let best = |z: &[f32]| 0.6 * z[0];
    let reward = move |z: &[f32], a: f32| -(a - best(z)).powi(2);
    let data = SeedTree::new(data_seed).child("data");
    let uniform = |r: &mut ChaCha8Rng| r.random_range(-1.0f32..1.0);
    let real = one_step_buffer(1024, OBS, &mut data.child("real").rng(), uniform, reward);
    let synthetic = one_step_buffer(
        1024,
        OBS,
        &mut data.child("synthetic").rng(),
        uniform,
        reward,
    );
    let states: Vec<f32> = (0..64).flat_map(|i| [i as f32 / 32.0 - 1.0, 0.3]).collect();
    let policy_reward = |agent: &dyn LatentAgent| {
        let n = states.len() / OBS;
        let a = agent.mean_action(&states, n);
        (0..n)
            .map(|i| -(a[i] - best(&states[i * OBS..(i + 1) * OBS])).powi(2))
            .sum::<f32>()
            / n as f32
    };
    let before = policy_reward(agent);
    train(
        agent,
        &real,
        &synthetic,
        1000,
        &mut SeedTree::new(batch_seed).child("batches").rng(),
    );
    (before, policy_reward(agent))
}

/// Fixed real and synthetic buffers (3 features, 1 action) for the determinism and resume tests:
/// one-step transitions with reward `z_0 - a^2`, and, in the real buffer, 64 non-terminal ones too, so
/// that the targets matter. Drawn from `SeedTree::new(seed).child("data")`.
pub fn fixed_buffers(seed: u64) -> (ReplayBuffer, ReplayBuffer) {
    let data = SeedTree::new(seed).child("data");
    let uniform = |r: &mut ChaCha8Rng| r.random_range(-1.0f32..1.0);
    let reward = |z: &[f32], a: f32| z[0] - a * a;
    let mut real = one_step_buffer(128, 3, &mut data.child("real").rng(), uniform, reward);
    let mut rng = data.child("more").rng();
    for _ in 0..64 {
        let z: Vec<f32> = (0..3).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        real.push(&z, &[0.1], 0.5, &[0.2, -0.1, 0.3], false);
    }
    let synthetic = one_step_buffer(128, 3, &mut data.child("synthetic").rng(), uniform, reward);
    (real, synthetic)
}

/// The latent features the determinism and resume checks act on (2 rows of 3).
pub const FEAT: [f32; 6] = [0.1, 0.2, 0.3, -0.4, 0.5, 0.6];

/// Five updates on [`fixed_buffers`]`(data_seed)` and a rollout action: the same agent seed gives
/// identical metrics and actions, another seed other metrics; every metric is finite and `tags` are
/// among them.
pub fn check_same_seed_same_metrics<A: LatentAgent>(
    make: impl Fn(u64) -> A,
    data_seed: u64,
    tags: &[&str],
) {
    let (real, synthetic) = fixed_buffers(data_seed);
    let run = |seed: u64| {
        let mut l = make(seed);
        let m = train(
            &mut l,
            &real,
            &synthetic,
            5,
            &mut SeedTree::new(1).child("b").rng(),
        );
        let a = l.act(&FEAT, 2);
        (m, a)
    };
    let (a, b, c) = (run(7), run(7), run(8));
    assert_eq!(a, b, "same seed, different metrics or actions");
    assert_ne!(a.0, c.0, "another seed gave the same metrics");
    assert!(a.0.iter().flatten().all(|(_, v)| v.is_finite()));
    let got: Vec<&str> = a.0[0].iter().map(|(t, _)| *t).collect();
    for want in tags {
        assert!(got.contains(want), "metric {want} missing from {got:?}");
    }
}

/// Four updates, a rollout action, four more updates and another action, uninterrupted, against the
/// same run saved after the first action and restored into a fresh agent from `make` (as a resumed run
/// is: the checkpoint holds the streams' positions, the seed tree their keys): the tails' metrics and
/// actions are equal. `after_load(saved, restored)` checks agent-specific state.
pub fn check_resume_equals_uninterrupted<A: LatentAgent>(
    make: impl Fn() -> A,
    data_seed: u64,
    after_load: impl Fn(&A, &A),
) {
    let (real, synthetic) = fixed_buffers(data_seed);
    let mut a = make();
    let mut batches = SeedTree::new(2).child("b").rng();
    train(&mut a, &real, &synthetic, 4, &mut batches);
    a.act(&FEAT, 2);
    let mut batches_resume = SeedTree::new(2).child("b").rng();
    batches_resume.set_word_pos(batches.get_word_pos());
    let tail_a = train(&mut a, &real, &synthetic, 4, &mut batches);
    let act_a = a.act(&FEAT, 2);

    let mut b = make();
    train(
        &mut b,
        &real,
        &synthetic,
        4,
        &mut SeedTree::new(2).child("b").rng(),
    );
    b.act(&FEAT, 2);
    let mut w = CheckpointWriter::new(b.updates(), serde_json::json!({"algo": b.algo()}));
    b.add_to_checkpoint(&mut w);
    let bytes = w.to_bytes().expect("serialise");
    let r = CheckpointReader::from_bytes("mem.safetensors".into(), &bytes).expect("read back");
    let mut c = make();
    c.load_from_checkpoint(&r).expect("load");
    assert_eq!(c.updates(), 4);
    after_load(&b, &c);
    let tail_c = train(&mut c, &real, &synthetic, 4, &mut batches_resume);
    assert_eq!(
        tail_a, tail_c,
        "resumed metrics differ from the uninterrupted run"
    );
    assert_eq!(act_a, c.act(&FEAT, 2), "resumed rollout actions differ");
    assert_eq!(c.updates(), 8);
}

/// point_mass_risky with 12-step episodes: the world-model and Algorithm 1 tests' environment.
pub fn small_env() -> lodac_envs::EnvConfig {
    lodac_envs::EnvConfig {
        episode_steps: Some(12),
        ..lodac_envs::EnvConfig::default()
    }
}

/// Uniformly random-action episodes of [`small_env`]; episode `i` resets from
/// `SeedTree::new(4).index(i)` and draws its actions from `SeedTree::new(9).index(i)`.
pub fn random_action_dataset(transitions: usize) -> lodac_data::Dataset {
    let config = small_env();
    let episodes = lodac_data::collect_episodes(
        || lodac_envs::make(&config.task, &config),
        |i| {
            let mut rng = SeedTree::new(9).index(i).rng();
            Box::new(move |_obs: &lodac_envs::Observation| {
                (0..2).map(|_| rng.random_range(-1.0f32..=1.0)).collect()
            })
        },
        transitions,
        &SeedTree::new(4),
    )
    .expect("episodes");
    lodac_data::Dataset::from_episodes(episodes).expect("dataset")
}

/// An untrained `debug` world model for 2-d actions, its parameters drawn from seed 5.
pub fn debug_world_model() -> lodac_nn::WorldModel {
    use lodac_algos::world_model::{WorldModelConfig, WorldModelLearner};
    let _g = rng_lock();
    let device = default_device();
    lodac_nn::seeded(&device, 5, || {
        WorldModelLearner::new(WorldModelConfig::debug(), 2, &device).expect("learner")
    })
    .model()
    .clone()
}
