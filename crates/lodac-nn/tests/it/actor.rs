//! The tanh-Gaussian actor against numpy (`golden/make_actor_golden.py`), the twin Q critic, and optimizer
//! state in checkpoints (a resumed optimizer continues exactly).

use crate::common;

use std::path::Path;

use common::{assert_close, host, host_map, rng_lock};
use lodac_nn::{
    AdamConfig, CheckpointReader, CheckpointWriter, HostTensor, TanhGaussianConfig, Tensor,
    TwinQConfig, default_device, load_module_from, normal_tensor, seeded,
};
use serde_json::Value;

fn golden() -> Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/actor_golden.json");
    serde_json::from_str(&std::fs::read_to_string(path).expect("read")).expect("json")
}

#[test]
fn log_prob_and_actions_match_numpy() {
    let g = golden();
    let device = default_device();
    let hidden: Vec<usize> = g["hidden"]
        .as_array()
        .expect("hidden")
        .iter()
        .map(|v| v.as_u64().expect("width") as usize)
        .collect();
    let cfg = TanhGaussianConfig::new(
        g["obs_dim"].as_u64().expect("obs") as usize,
        hidden,
        g["action_dim"].as_u64().expect("a") as usize,
    );
    let actor = seeded(&device, 0, || cfg.init(&device));
    let actor = load_module_from(
        Path::new("actor_golden.json"),
        &host_map(&g["params"]),
        "",
        actor,
    )
    .expect("load");
    let obs = host(&g["obs"]).to_tensor::<2>(&device).expect("obs");
    let noise = host(&g["noise"]).to_tensor::<2>(&device).expect("noise");
    let (action, log_prob) = actor.sample(obs.clone(), noise);
    let out = |t: Tensor<2>| HostTensor::from_tensor(t).data;
    assert!(
        g["max_abs_u"].as_f64().expect("u") > 5.0,
        "fixture exercises saturation"
    );
    assert_close("action", &out(action), &host(&g["action"]).data, 1e-5, 1e-5);
    assert_close(
        "log_prob",
        &out(log_prob),
        &host(&g["log_prob"]).data,
        1e-4,
        1e-5,
    );
    assert_close(
        "mean_action",
        &out(actor.mean_action(obs)),
        &host(&g["mean_action"]).data,
        1e-5,
        1e-5,
    );
}

#[test]
fn log_prob_is_finite_with_finite_gradients_when_saturated() {
    let device = default_device();
    let actor = seeded(&device, 3, || {
        TanhGaussianConfig::new(2, [8], 2).init(&device)
    });
    // Huge observations drive the mean far into tanh's flat tails (|u| ~ 100).
    let obs = Tensor::<2>::from_floats([[300.0, -300.0], [-500.0, 200.0]], &device);
    let noise = Tensor::<2>::from_floats([[0.5, -0.5], [1.0, 2.0]], &device);
    let (a, log_prob) = actor.sample(obs, noise);
    let lp = HostTensor::from_tensor(log_prob.clone()).data;
    assert!(lp.iter().all(|v| v.is_finite()), "{lp:?}");
    assert!(
        HostTensor::from_tensor(a)
            .data
            .iter()
            .all(|v| v.abs() <= 1.0)
    );
    let grads = log_prob.mean().backward();
    let w = actor.net.output.weight.val().grad(&grads).expect("grad");
    let w = HostTensor::from_tensor(w).data;
    assert!(w.iter().all(|v| v.is_finite()), "{w:?}");
}

#[test]
fn sample_statistics_match_the_gaussian() {
    // Zero weights: mean 0, log_std 0 (std 1), so u = noise and E[log pi] has a closed form.
    let device = default_device();
    let actor = seeded(&device, 0, || {
        TanhGaussianConfig::new(1, [4], 1).init(&device)
    });
    let zero = lodac_nn::burn::module::Param::from_tensor(Tensor::<2>::zeros([4, 2], &device));
    let mut actor = actor;
    actor.net.output.weight = zero;
    actor.net.output.bias = Some(lodac_nn::burn::module::Param::from_tensor(
        Tensor::<1>::zeros([2], &device),
    ));
    let mut rng = lodac_core::SeedTree::new(0).child("t").rng();
    let n = 4000;
    let noise = normal_tensor(&mut rng, n, 1, &device);
    let (a, lp) = actor.sample(Tensor::<2>::zeros([n, 1], &device), noise.clone());
    let a = HostTensor::from_tensor(a).data;
    let u = HostTensor::from_tensor(noise).data;
    for (x, e) in a.iter().zip(&u) {
        assert!((x - e.tanh()).abs() < 1e-6);
    }
    let lp = HostTensor::from_tensor(lp).data;
    for (l, e) in lp.iter().zip(&u) {
        let e = *e as f64;
        let expect =
            -0.5 * e * e - 0.5 * (2.0 * std::f64::consts::PI).ln() - (1.0 - e.tanh().powi(2)).ln();
        assert!((*l as f64 - expect).abs() < 1e-4, "{l} vs {expect}");
    }
}

#[test]
fn twin_q_shapes_and_independent_heads() {
    let device = default_device();
    let q = seeded(&device, 1, || {
        TwinQConfig::new(3, 2, [16, 16]).init(&device)
    });
    let obs = Tensor::<2>::ones([5, 3], &device);
    let act = Tensor::<2>::zeros([5, 2], &device);
    let (q1, q2) = q.forward(obs.clone(), act.clone());
    assert_eq!(q1.dims(), [5, 1]);
    assert_eq!(q2.dims(), [5, 1]);
    let (h1, h2) = (
        HostTensor::from_tensor(q1).data,
        HostTensor::from_tensor(q2).data,
    );
    assert_ne!(h1, h2, "the two heads are initialised independently");
    let m = HostTensor::from_tensor(q.min_q(obs, act)).data;
    for i in 0..5 {
        assert_eq!(m[i], h1[i].min(h2[i]));
    }
}

#[test]
fn seeded_construction_is_reproducible() {
    let device = default_device();
    let build = || TwinQConfig::new(3, 2, [8]).init(&device);
    let a = seeded(&device, 5, build);
    let b = seeded(&device, 5, build);
    let c = seeded(&device, 6, build);
    let ta = lodac_nn::module_tensors(&a);
    assert_eq!(ta, lodac_nn::module_tensors(&b));
    assert_ne!(ta, lodac_nn::module_tensors(&c));
}

/// Train a critic for `n` steps on fixed data.
fn train(
    mut q: lodac_nn::TwinQ,
    opt: &mut lodac_nn::Adam,
    n: usize,
    device: &lodac_nn::Device,
) -> lodac_nn::TwinQ {
    for k in 0..n {
        let obs = Tensor::<2>::from_floats([[0.1, 0.2, k as f32], [1.0, -1.0, 0.5]], device);
        let act = Tensor::<2>::from_floats([[0.5, -0.5], [0.0, 1.0]], device);
        let y = Tensor::<2>::from_floats([[1.0], [-2.0]], device);
        let (q1, q2) = q.forward(obs, act);
        let loss = (q1 - y.clone()).square().mean() + (q2 - y).square().mean();
        q = opt.step(q, loss).0;
    }
    q
}

#[test]
fn optimizer_state_round_trip_continues_exactly() {
    let _rng = rng_lock();
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("resume.safetensors");
    let device = default_device();
    let cfg = TwinQConfig::new(3, 2, [8, 8]);
    let adam = AdamConfig::new(1e-2);
    let mut opt = adam.init();
    let q = seeded(&device, 9, || cfg.init(&device));
    let q = train(q, &mut opt, 3, &device);
    let mut w = CheckpointWriter::new(3, serde_json::json!({}));
    w.add_module("q", &q).add_optimizer("q_optim", &opt);
    w.save(&path).expect("save");
    let uninterrupted = lodac_nn::module_tensors(&train(q, &mut opt, 4, &device));

    // A fresh process-like start: new modules (new ids), new optimizer, state from the file.
    let r = CheckpointReader::open(&path).expect("open");
    let fresh = seeded(&device, 10, || cfg.init(&device));
    let q = r.load_module_with_ids("q", fresh).expect("load");
    let mut opt = r.load_optimizer("q_optim", adam.init()).expect("optim");
    let resumed = lodac_nn::module_tensors(&train(q, &mut opt, 4, &device));
    assert_eq!(resumed, uninterrupted);

    // Without the moments, the continuation differs (the test would be vacuous otherwise).
    let fresh = seeded(&device, 10, || cfg.init(&device));
    let q = r.load_module_with_ids("q", fresh).expect("load");
    let mut cold = adam.init();
    let cold = lodac_nn::module_tensors(&train(q, &mut cold, 4, &device));
    assert_ne!(cold, uninterrupted);

    let Err(err) = r.load_optimizer("nope", adam.init()) else {
        panic!("missing blob loaded");
    };
    assert!(err.to_string().contains("`nope` is missing"), "{err}");
}
