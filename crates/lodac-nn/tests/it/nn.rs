//! Layers, optimizer, Polyak update and logsumexp against numpy golden values
//! (`tests/golden/make_nn_golden.py`), plus gradient clipping and determinism.

use crate::common;

use common::{assert_close, golden, host, load, rng_lock};
use lodac_nn::{
    Activation, AdamConfig, Distribution, GradientsParams, HostTensor, Mlp, MlpConfig, Module,
    Tensor, clip_grad_norm, default_device, global_grad_norm, logsumexp, module_tensors,
    polyak_update, seed,
};
use serde_json::Value;

fn activation(name: &str) -> Activation {
    serde_json::from_value(Value::String(name.into())).expect("activation name")
}

fn sizes(v: &Value) -> Vec<usize> {
    v.as_array()
        .expect("sizes")
        .iter()
        .map(|d| d.as_u64().expect("size") as usize)
        .collect()
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    HostTensor::from_tensor(t).data
}

#[test]
fn mlp_forward_matches_numpy() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let g = golden();
    let device = default_device();
    for case in g["mlp"].as_array().expect("cases") {
        let config = MlpConfig::new(
            case["input"].as_u64().expect("input") as usize,
            sizes(&case["hidden"]),
            case["output"].as_u64().expect("output") as usize,
        )
        .with_activation(activation(case["activation"].as_str().expect("act")))
        .with_layer_norm(case["layer_norm"].as_bool().expect("ln"));
        let mlp = load(config.init(&device), &case["params"]);
        let x = host(&case["x"]).to_tensor::<2>(&device).expect("rank 2");
        let y = values(mlp.forward(x));
        let what = format!("mlp {:?} ln={}", config.activation, config.layer_norm);
        assert_close(&what, &y, &host(&case["y"]).data, 1e-5, 1e-5);
    }
}

#[test]
fn mlp_forward_keeps_leading_axes() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let device = default_device();
    let mlp = MlpConfig::new(3, [8], 2).init(&device);
    let x = Tensor::<3>::zeros([4, 5, 3], &device);
    assert_eq!(mlp.forward(x).dims(), [4, 5, 2]);
    assert_eq!((mlp.input_size(), mlp.output_size()), (3, 2));
}

#[test]
fn mlp_init_is_pytorch_uniform_bound() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let device = default_device();
    seed(&device, 3);
    let mlp = MlpConfig::new(64, [32], 4).init(&device);
    for (name, t) in module_tensors(&mlp) {
        let fan_in = if name.starts_with("hidden") {
            64.0
        } else {
            32.0
        };
        let bound = 1.0 / f32::sqrt(fan_in);
        let max = t.data.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!(
            max <= bound,
            "{name}: |w| up to {max} > 1/sqrt(fan_in) = {bound}"
        );
        if t.data.len() >= 100 {
            // Uniform over the full range, not a narrower one (e.g. a wrong gain).
            assert!(
                max > 0.9 * bound,
                "{name}: |w| only up to {max}, bound {bound}"
            );
        }
    }
}

#[test]
fn adam_with_global_clipping_matches_numpy() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let g = golden();
    let device = default_device();
    for case in g["adam"].as_array().expect("cases") {
        let s = sizes(&case["sizes"]);
        let config = MlpConfig::new(s[0], s[1..s.len() - 1].to_vec(), s[s.len() - 1])
            .with_activation(activation(case["activation"].as_str().expect("act")));
        let mut mlp = load(config.init(&device), &case["params"]);
        let mut opt_config = AdamConfig::new(case["lr"].as_f64().expect("lr"))
            .with_weight_decay(case["weight_decay"].as_f64().expect("wd") as f32);
        opt_config.max_grad_norm = case["max_grad_norm"].as_f64().map(|v| v as f32);
        assert_eq!(opt_config.eps, 1e-8, "PyTorch's eps, not burn's 1e-5");
        let mut opt = opt_config.init();
        let x = host(&case["x"]).to_tensor::<2>(&device).expect("x");
        let target = host(&case["target"]).to_tensor::<2>(&device).expect("y");
        for step in 0..6 {
            let loss = (mlp.forward(x.clone()) - target.clone()).square().mean();
            let expected_loss = case["losses"][step].as_f64().expect("loss") as f32;
            let got_loss = loss.clone().into_scalar::<f32>();
            assert_close(
                &format!("loss {step}"),
                &[got_loss],
                &[expected_loss],
                1e-4,
                1e-5,
            );
            let (next, norm) = opt.step(mlp, loss);
            mlp = next;
            let expected_norm = case["grad_norms"][step].as_f64().expect("norm") as f32;
            assert_close(
                &format!("grad norm {step}"),
                &[norm.to_f32()],
                &[expected_norm],
                1e-5,
                1e-4,
            );
            let after = common::host_map(&case["params_after"][step]);
            for (name, t) in module_tensors(&mlp) {
                let what = format!("{name} after step {}", step + 1);
                assert_close(&what, &t.data, &after[&name].data, 2e-5, 1e-4);
            }
        }
    }
}

/// Gradients of a small regression loss, for the clipping tests.
fn some_grads(device: &lodac_nn::Device) -> (Mlp, GradientsParams) {
    let mlp = MlpConfig::new(4, [16, 16], 3).init(device);
    let x = Tensor::<2>::ones([8, 4], device).mul_scalar(2.0);
    let loss = (mlp.forward(x) - 10.0).square().mean();
    let grads = GradientsParams::from_grads(loss.backward(), &mlp);
    (mlp, grads)
}

fn norm_of(mlp: &Mlp, grads: &GradientsParams) -> f64 {
    // Independent of the library's own norm: sum squares on the host in f64.
    let mut total = 0.0f64;
    let ids: Vec<_> = burn_param_ids(mlp);
    for (id, rank) in ids {
        let data: Vec<f32> = match rank {
            1 => grads.get::<1>(id).map(|t| HostTensor::from_tensor(t).data),
            2 => grads.get::<2>(id).map(|t| HostTensor::from_tensor(t).data),
            _ => unreachable!(),
        }
        .expect("every parameter has a gradient");
        total += data
            .iter()
            .map(|&g| f64::from(g) * f64::from(g))
            .sum::<f64>();
    }
    total.sqrt()
}

fn burn_param_ids(mlp: &Mlp) -> Vec<(lodac_nn::burn::module::ParamId, usize)> {
    let mut out = Vec::new();
    for l in mlp.hidden.iter().chain(std::iter::once(&mlp.output)) {
        out.push((l.weight.id, 2));
        if let Some(b) = &l.bias {
            out.push((b.id, 1));
        }
    }
    out
}

#[test]
fn global_norm_clipping_scales_all_grads_to_max_norm() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let device = default_device();
    let (mlp, mut grads) = some_grads(&device);
    let before = norm_of(&mlp, &grads);
    let reported = global_grad_norm(&mlp, &grads).to_f32();
    assert!(
        (f64::from(reported) - before).abs() < 1e-4 * before,
        "{reported} vs {before}"
    );
    assert!(
        before > 1.0,
        "test needs a norm above the limit, got {before}"
    );

    let returned = clip_grad_norm(&mlp, &mut grads, 0.5).to_f32();
    assert_eq!(returned, reported, "returns the norm before clipping");
    let after = norm_of(&mlp, &grads);
    assert!(
        (after - 0.5).abs() < 1e-5,
        "clipped norm {after}, expected 0.5"
    );
}

#[test]
fn global_norm_clipping_leaves_small_grads_alone() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let device = default_device();
    let (mlp, mut grads) = some_grads(&device);
    let before: Vec<f32> = grads
        .get::<2>(mlp.output.weight.id)
        .map(|t| HostTensor::from_tensor(t).data)
        .expect("grad");
    let norm = norm_of(&mlp, &grads);
    clip_grad_norm(&mlp, &mut grads, (norm * 10.0) as f32);
    let after: Vec<f32> = grads
        .get::<2>(mlp.output.weight.id)
        .map(|t| HostTensor::from_tensor(t).data)
        .expect("grad");
    assert_eq!(before, after);
}

#[test]
fn polyak_update_matches_numpy() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let g = golden();
    let device = default_device();
    for case in g["polyak"].as_array().expect("cases") {
        let s = sizes(&case["sizes"]);
        let config = MlpConfig::new(s[0], s[1..s.len() - 1].to_vec(), s[s.len() - 1]);
        let target = load(config.init(&device), &case["target"]).no_grad();
        let online = load(config.init(&device), &case["online"]);
        let tau = case["tau"].as_f64().expect("tau");
        let updated = polyak_update(target, &online, tau);
        let expected = common::host_map(&case["result"]);
        for (name, t) in module_tensors(&updated) {
            assert_close(
                &format!("{name} tau={tau}"),
                &t.data,
                &expected[&name].data,
                1e-6,
                1e-6,
            );
        }
        // The target stays a constant (no gradients), the online module is untouched.
        assert!(!updated.output.weight.val().is_require_grad());
        assert!(online.output.weight.val().is_require_grad());
    }
}

#[test]
fn logsumexp_matches_numpy_and_is_stable() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let g = golden();
    let device = default_device();
    for case in g["logsumexp"].as_array().expect("cases") {
        let x = host(&case["x"]).to_tensor::<2>(&device).expect("x");
        let dim = case["dim"].as_u64().expect("dim") as usize;
        let y = logsumexp(x, dim);
        let expected = host(&case["y"]);
        assert_eq!(y.dims().to_vec(), expected.shape);
        assert_close(
            &format!("logsumexp dim {dim}"),
            &values(y),
            &expected.data,
            1e-5,
            1e-6,
        );
    }
    // A slice of -inf gives -inf, not NaN.
    let x = Tensor::<2>::full([2, 3], f32::NEG_INFINITY, &device);
    assert!(
        values(logsumexp(x, 1))
            .iter()
            .all(|v| *v == f32::NEG_INFINITY)
    );
}

#[test]
fn logsumexp_gradient_is_softmax() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let device = default_device();
    let x = Tensor::<2>::from_floats([[1000.0, 1001.0, 999.0], [0.0, 0.0, 0.0]], &device)
        .require_grad();
    let grads = logsumexp(x.clone(), 1).sum().backward();
    let g = values(x.grad(&grads).expect("grad"));
    let e = [1.0f32, std::f32::consts::E, 1.0 / std::f32::consts::E];
    let s: f32 = e.iter().sum();
    let expected = [
        e[0] / s,
        e[1] / s,
        e[2] / s,
        1.0 / 3.0,
        1.0 / 3.0,
        1.0 / 3.0,
    ];
    assert_close("d logsumexp / dx", &g, &expected, 1e-6, 1e-5);
}

/// Init and a few Adam steps from one seed.
fn seeded_run(seed_value: u64) -> (Vec<HostTensor>, Vec<f32>) {
    let device = default_device();
    seed(&device, seed_value);
    let config = MlpConfig::new(6, [32, 32], 2)
        .with_activation(Activation::Elu)
        .with_layer_norm(true);
    let mut mlp = config.init(&device);
    let init = module_tensors(&mlp).into_values().collect();
    let x = Tensor::<2>::random([16, 6], Distribution::Normal(0.0, 1.0), &device);
    let y = Tensor::<2>::random([16, 2], Distribution::Normal(0.0, 1.0), &device);
    let mut opt = AdamConfig::new(1e-2).with_max_grad_norm(1.0).init();
    let mut losses = Vec::new();
    for _ in 0..4 {
        let loss = (mlp.forward(x.clone()) - y.clone()).square().mean();
        losses.push(loss.clone().into_scalar::<f32>());
        mlp = opt.step(mlp, loss).0;
    }
    (init, losses)
}

#[test]
fn same_seed_same_init_and_losses() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let (init_a, losses_a) = seeded_run(7);
    let (init_b, losses_b) = seeded_run(7);
    assert_eq!(init_a, init_b, "same seed, same parameters");
    assert_eq!(losses_a, losses_b, "same seed, same losses (bit for bit)");
    assert!(
        losses_a[3] < losses_a[0],
        "training reduces the loss: {losses_a:?}"
    );
    let (init_c, _) = seeded_run(8);
    assert_ne!(init_a, init_c, "another seed, other parameters");
}

#[test]
fn target_network_leaves_online_trainable() {
    // Every test of this binary takes the lock: flex has one process-wide generator, and a test
    // that initialises a module while another has just seeded it would break that one's determinism.
    let _rng = rng_lock();
    let device = default_device();
    let online = MlpConfig::new(4, [8], 1).init(&device);
    let target = lodac_nn::target_network(&online);
    assert!(online.output.weight.val().is_require_grad());
    assert!(!target.output.weight.val().is_require_grad());
    assert_eq!(
        module_tensors(&online),
        module_tensors(&target),
        "same values"
    );

    // A module built from burn layers directly is lazy until `init_params`; then a clone's
    // `no_grad` cannot reach the original.
    let lazy = lodac_nn::burn::nn::LinearConfig::new(3, 2).init(&device);
    let lazy = lodac_nn::init_params(lazy);
    let frozen = lazy.clone().no_grad();
    assert!(lazy.weight.val().is_require_grad());
    assert!(!frozen.weight.val().is_require_grad());
}
