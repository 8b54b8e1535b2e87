//! COMBO in latent space: its losses against numpy (`tests/golden/make_baselines_golden.py`), the
//! conservative regulariser keeping Q at synthetic out-of-data actions below Q at real actions, policy
//! improvement on a one-step problem, same seed -> same metrics, and checkpoint/resume ==
//! uninterrupted. Tiny networks on buffers built directly.

mod common;

use common::fixture;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Mutex, MutexGuard};

use lodac_algos::combo::{
    ComboConfig, ComboLearner, CqlBatch, CqlSamples, actor_loss, cql_regularizer, td_target,
    temperature_loss,
};
use lodac_algos::lompo::critic_loss;
use lodac_algos::sac::Temperature;
use lodac_algos::{Batch, LatentAgent, Metric, ReplayBuffer};
use lodac_core::SeedTree;
use lodac_nn::{
    CheckpointReader, CheckpointWriter, HostTensor, Module, TanhGaussianConfig, Tensor,
    TwinQConfig, default_device, load_module_from, module_tensors, seeded,
};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;
use serde_json::Value;

/// flex's generator is process-global: tests that build networks hold this lock (and build inside
/// `seeded`) so that parallel tests cannot interleave parameter draws.
static RNG_LOCK: Mutex<()> = Mutex::new(());

fn rng_lock() -> MutexGuard<'static, ()> {
    RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn host(v: &Value) -> HostTensor {
    let shape = v["shape"].as_array().expect("shape");
    HostTensor {
        shape: shape
            .iter()
            .map(|d| d.as_u64().expect("dim") as usize)
            .collect(),
        data: v["data"]
            .as_array()
            .expect("data")
            .iter()
            .map(|x| x.as_f64().expect("number") as f32)
            .collect(),
    }
}

fn tensor2(v: &Value) -> Tensor<2> {
    host(v).to_tensor::<2>(&default_device()).expect("rank 2")
}

fn load<M: Module>(module: M, params: &Value) -> M {
    let map: BTreeMap<String, HostTensor> = params
        .as_object()
        .expect("params")
        .iter()
        .map(|(k, v)| (k.clone(), host(v)))
        .collect();
    load_module_from(Path::new("baselines_golden.json"), &map, "", module).expect("load params")
}

fn widths(v: &Value) -> Vec<usize> {
    v.as_array()
        .expect("widths")
        .iter()
        .map(|x| x.as_u64().expect("width") as usize)
        .collect()
}

fn num(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn close(what: &str, got: f32, want: f64) {
    assert!(
        (got as f64 - want).abs() <= 1e-5 * want.abs().max(1.0),
        "{what}: {got} vs numpy {want}"
    );
}

fn value(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

#[test]
fn losses_match_numpy() {
    let _g = rng_lock();
    let f = fixture("baselines_golden.json");
    let c = &f["combo"];
    let device = default_device();
    let (obs, act, n_real, m) = (3, 2, 3, 2);
    let (actor, critic, target) = seeded(&device, 0, || {
        let actor = TanhGaussianConfig::new(obs, widths(&c["actor_hidden"]), act).init(&device);
        let twin = TwinQConfig::new(obs, act, widths(&c["critic_hidden"]));
        (actor, twin.init(&device), twin.init(&device))
    });
    let actor = load(actor, &c["actor"]);
    let critic = load(critic, &c["critic"]);
    let target = load(target, &c["target_critic"]);
    let b = &c["batch"];
    let batch = Batch {
        obs: tensor2(&b["obs"]),
        actions: tensor2(&b["actions"]),
        rewards: tensor2(&b["rewards"]),
        next_obs: tensor2(&b["next_obs"]),
        not_done: tensor2(&b["not_done"]),
    };
    let y = td_target(
        &target,
        &actor,
        batch.next_obs.clone(),
        batch.rewards.clone(),
        batch.not_done.clone(),
        num(&c["gamma"]) as f32,
        tensor2(&c["noise_target"]),
    );
    let want = host(&c["td_target"]).data;
    let got = HostTensor::from_tensor(y.clone()).data;
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        close(&format!("td_target[{i}]"), *g, *w as f64);
    }
    let l = critic_loss(&critic, batch.obs.clone(), batch.actions.clone(), y);
    close("qf1_loss", value(l.qf1_loss), num(&c["qf1_loss"]));
    close("qf2_loss", value(l.qf2_loss), num(&c["qf2_loss"]));

    let samples = CqlSamples {
        uniform: tensor2(&c["uniform"]),
        noise_obs: tensor2(&c["noise_obs"]),
        noise_next: tensor2(&c["noise_next"]),
        per_state: m,
    };
    let t = cql_regularizer(
        &critic,
        &actor,
        &CqlBatch::split(&batch, n_real),
        &samples,
        num(&c["cql_temperature"]) as f32,
    );
    close("lse1", value(t.lse1.clone()), num(&c["lse1"]));
    close("lse2", value(t.lse2.clone()), num(&c["lse2"]));
    close("data1", value(t.data1.clone()), num(&c["data1"]));
    close("data2", value(t.data2.clone()), num(&c["data2"]));
    let gap = num(&c["lse1"]) - num(&c["data1"]) + num(&c["lse2"]) - num(&c["data2"]);
    close("gap_sum", value(t.gap_sum()), gap);

    let alpha = num(&c["alpha"]);
    let temperature = Temperature::new(alpha, &device);
    let (a_loss, log_prob) = actor_loss(
        &actor,
        &critic,
        batch.obs.clone(),
        tensor2(&c["noise_actor"]),
        temperature.alpha(),
    );
    close("actor_loss", value(a_loss), num(&c["actor_loss"]));
    let t_loss = temperature_loss(&temperature, log_prob, num(&c["target_entropy"]) as f32);
    close("alpha_loss", value(t_loss), num(&c["alpha_loss"]));
}

#[test]
fn config_defaults_validate_and_errors_name_the_key() {
    let c = ComboConfig::default();
    c.validate().expect("defaults are valid");
    assert_eq!(c.batch_sizes(), (128, 128));
    assert_eq!(c.conservative_weight, 5.0);
    let bad = ComboConfig {
        real_ratio: 1.0,
        ..ComboConfig::default()
    };
    let err = bad.validate().expect_err("no synthetic rows");
    assert!(err.contains("combo.real_ratio"), "{err}");
    let bad = ComboConfig {
        critic_hidden: vec![0],
        ..ComboConfig::default()
    };
    assert!(
        bad.validate()
            .expect_err("zero width")
            .contains("combo.critic_hidden")
    );
    let unknown: Result<ComboConfig, _> = serde_json::from_str(r#"{"beta": 1.0}"#);
    assert!(unknown.is_err(), "an unknown key must be refused");
}

fn tiny() -> ComboConfig {
    ComboConfig {
        actor_hidden: vec![32, 32],
        critic_hidden: vec![32, 32],
        batch_size: 64,
        initial_alpha: 0.1,
        ..ComboConfig::default()
    }
}

fn learner(config: &ComboConfig, seed: u64, obs: usize, act: usize) -> ComboLearner {
    let _g = rng_lock();
    ComboLearner::new(
        config,
        obs,
        act,
        &SeedTree::new(seed).child("combo"),
        &default_device(),
    )
}

/// A one-step buffer: `n` terminal transitions with `z ~ U[-1, 1]^obs`, actions from `action`,
/// reward `reward(z, a)`.
fn one_step_buffer(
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

fn train(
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

/// `mean_k Q_k(z, a)` of the online critics at the rows of `obs` with action `action(row)`.
fn mean_q(l: &ComboLearner, obs: &[f32], dim: usize, action: impl Fn(usize) -> f32) -> f32 {
    let n = obs.len() / dim;
    let device = default_device();
    let z = Tensor::<2>::from_data(lodac_nn::TensorData::new(obs.to_vec(), [n, dim]), &device);
    let a: Vec<f32> = (0..n).map(action).collect();
    let a = Tensor::<2>::from_data(lodac_nn::TensorData::new(a, [n, 1]), &device);
    let (q1, q2) = l.nets.critic.forward(z, a);
    (q1.mean().into_scalar::<f32>() + q2.mean().into_scalar::<f32>()) / 2.0
}

#[test]
fn q_at_synthetic_out_of_data_actions_stays_below_q_at_real_actions() {
    // The dataset's actions stay near 0 and earn 0. The (wrong) model claims reward 1 for actions above
    // 0.5, which the data never tried: without the regulariser Q follows the model there; with it, Q at
    // those out-of-data actions ends below Q at the real pairs.
    let obs = 2;
    let data = SeedTree::new(31).child("data");
    let real = one_step_buffer(
        512,
        obs,
        &mut data.child("real").rng(),
        |r| r.random_range(-0.2f32..0.2),
        |_, _| 0.0,
    );
    let synthetic = one_step_buffer(
        512,
        obs,
        &mut data.child("synthetic").rng(),
        |r| r.random_range(-1.0f32..1.0),
        |_, a| if a > 0.5 { 1.0 } else { 0.0 },
    );
    let run = |beta: f64| {
        let config = ComboConfig {
            conservative_weight: beta,
            ..tiny()
        };
        let mut l = learner(&config, 8, obs, 1);
        train(
            &mut l,
            &real,
            &synthetic,
            400,
            &mut SeedTree::new(8).child("batches").rng(),
        );
        l
    };
    let (combo, plain) = (run(ComboConfig::default().conservative_weight), run(0.0));
    let probe = one_step_buffer(
        256,
        obs,
        &mut data.child("probe").rng(),
        |_| 0.0,
        |_, _| 0.0,
    )
    .sample(256, &mut data.child("probe-rows").rng());
    let ood = |l: &ComboLearner| mean_q(l, &probe.obs, obs, |i| 0.6 + 0.3 * (i % 2) as f32);
    let real_rows = real.sample(256, &mut data.child("real-rows").rng());
    let at_data = |l: &ComboLearner| mean_q(l, &real_rows.obs, obs, |i| real_rows.actions[i]);
    let (ood_combo, data_combo) = (ood(&combo), at_data(&combo));
    let (ood_plain, data_plain) = (ood(&plain), at_data(&plain));
    assert!(
        ood_plain > data_plain + 0.5,
        "without the regulariser Q should follow the model's reward at out-of-data actions: \
         {ood_plain} vs {data_plain} at data"
    );
    assert!(
        ood_combo < data_combo,
        "with beta = 5 Q at out-of-data actions {ood_combo} should be below Q at real pairs {data_combo}"
    );
}

fn policy_reward(agent: &dyn LatentAgent, states: &[f32], obs: usize) -> f32 {
    let n = states.len() / obs;
    let a = agent.mean_action(states, n);
    (0..n)
        .map(|i| -(a[i] - 0.6 * states[i * obs]).powi(2))
        .sum::<f32>()
        / n as f32
}

#[test]
fn improves_its_policy_on_a_one_step_problem() {
    let obs = 2;
    let reward = |z: &[f32], a: f32| -(a - 0.6 * z[0]).powi(2);
    let data = SeedTree::new(32).child("data");
    let uniform = |r: &mut ChaCha8Rng| r.random_range(-1.0f32..1.0);
    let real = one_step_buffer(1024, obs, &mut data.child("real").rng(), uniform, reward);
    let synthetic = one_step_buffer(
        1024,
        obs,
        &mut data.child("synthetic").rng(),
        uniform,
        reward,
    );
    let mut l = learner(&tiny(), 9, obs, 1);
    let states: Vec<f32> = (0..64).flat_map(|i| [i as f32 / 32.0 - 1.0, 0.3]).collect();
    let before = policy_reward(&l, &states, obs);
    train(
        &mut l,
        &real,
        &synthetic,
        1000,
        &mut SeedTree::new(9).child("batches").rng(),
    );
    let after = policy_reward(&l, &states, obs);
    assert!(
        after > -0.03 && after > before + 0.05,
        "expected reward of the mean action: {before} before, {after} after training"
    );
}

fn fixed_buffers() -> (ReplayBuffer, ReplayBuffer) {
    let data = SeedTree::new(33).child("data");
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

fn small() -> ComboConfig {
    ComboConfig {
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        batch_size: 16,
        cql_action_samples: 3,
        ..ComboConfig::default()
    }
}

#[test]
fn same_seed_gives_identical_metrics_and_another_seed_does_not() {
    let (real, synthetic) = fixed_buffers();
    let run = |seed: u64| {
        let mut l = learner(&small(), seed, 3, 1);
        let m = train(
            &mut l,
            &real,
            &synthetic,
            5,
            &mut SeedTree::new(1).child("b").rng(),
        );
        let a = l.act(&[0.1, 0.2, 0.3, -0.4, 0.5, 0.6], 2);
        (m, a)
    };
    let (a, b, c) = (run(7), run(7), run(8));
    assert_eq!(a, b, "same seed, different metrics or actions");
    assert_ne!(a.0, c.0, "another seed gave the same metrics");
    assert!(a.0.iter().flatten().all(|(_, v)| v.is_finite()));
    let tags: Vec<&str> = a.0[0].iter().map(|(t, _)| *t).collect();
    for want in [
        "losses/qf1",
        "losses/q_real",
        "losses/q_synthetic",
        "losses/cql_gap",
        "losses/cql_penalty",
        "losses/actor",
        "charts/alpha",
        "charts/entropy",
        "losses/critic_grad_norm",
    ] {
        assert!(tags.contains(&want), "metric {want} missing from {tags:?}");
    }
}

#[test]
fn checkpoint_then_continue_equals_uninterrupted() {
    let (real, synthetic) = fixed_buffers();
    let feat = [0.1, 0.2, 0.3, -0.4, 0.5, 0.6];
    let mut a = learner(&small(), 21, 3, 1);
    let mut batches = SeedTree::new(2).child("b").rng();
    train(&mut a, &real, &synthetic, 4, &mut batches);
    a.act(&feat, 2);
    let mut batches_resume = SeedTree::new(2).child("b").rng();
    batches_resume.set_word_pos(batches.get_word_pos());
    let tail_a = train(&mut a, &real, &synthetic, 4, &mut batches);
    let act_a = a.act(&feat, 2);

    // Interrupted at the same point: save, restore into a fresh learner built from the same seeds.
    let mut b = learner(&small(), 21, 3, 1);
    train(
        &mut b,
        &real,
        &synthetic,
        4,
        &mut SeedTree::new(2).child("b").rng(),
    );
    b.act(&feat, 2);
    let mut w = CheckpointWriter::new(b.updates(), serde_json::json!({"algo": "combo"}));
    b.add_to_checkpoint(&mut w);
    let bytes = w.to_bytes().expect("serialise");
    let r = CheckpointReader::from_bytes("mem.safetensors".into(), &bytes).expect("read back");
    let mut c = learner(&small(), 21, 3, 1);
    c.load_from_checkpoint(&r).expect("load");
    assert_eq!(c.updates(), 4);
    assert_eq!(
        module_tensors(&b.nets.temperature),
        module_tensors(&c.nets.temperature)
    );
    let tail_c = train(&mut c, &real, &synthetic, 4, &mut batches_resume);
    assert_eq!(
        tail_a, tail_c,
        "resumed metrics differ from the uninterrupted run"
    );
    assert_eq!(act_a, c.act(&feat, 2), "resumed rollout actions differ");
}
