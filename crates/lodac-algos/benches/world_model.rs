//! World-model training step at the `debug`, `cpu` and `paper` shapes (divan), with a per-phase
//! profile printed first. The PyTorch peer with the same shapes is `bench/peer/world_model.py`.
//!
//! `cargo bench -p lodac-algos --bench world_model` (release). `WM_BENCH_PAPER=0` skips the paper shape.

use std::time::Instant;

use lodac_algos::world_model::{
    KlConfig, WmBatch, WmNoise, WorldModelConfig, elbo, env_batch, num_params, train_step,
};
use lodac_core::SeedTree;
use lodac_nn::{Device, GradientsParams, WorldModel, default_device, seed};

fn preset(name: &str) -> WorldModelConfig {
    match name {
        "debug" => WorldModelConfig::debug(),
        "cpu" => WorldModelConfig::cpu(),
        _ => WorldModelConfig::paper(),
    }
}

fn setup(name: &str) -> (WorldModelConfig, WmBatch, WorldModel, Device) {
    let cfg = preset(name);
    let device = default_device();
    seed(&device, 0);
    let data = env_batch(
        "point_mass_risky",
        cfg.batch,
        cfg.seq_len,
        &SeedTree::new(0),
    )
    .expect("env");
    let model = cfg.net(data.action_dim).init(&device);
    (cfg, data, model, device)
}

/// Time each phase of one step (mean of `reps`), to see where the time goes.
fn profile(name: &str, reps: usize) {
    let (cfg, data, model, device) = setup(name);
    let (b, t) = (data.batch, data.seq_len);
    let mut rng = SeedTree::new(1).rng();
    let noise = WmNoise::sample(&mut rng, b, t, cfg.stoch, cfg.heads);
    let kl = KlConfig {
        scale: 1.0,
        free_nats: 0.0,
        balance: None,
    };
    let time = |f: &mut dyn FnMut()| {
        f();
        let t0 = Instant::now();
        for _ in 0..reps {
            f();
        }
        t0.elapsed().as_secs_f64() * 1e3 / reps as f64
    };
    let images = data.images(&device);
    let enc = time(&mut || {
        let _ = model.encoder.forward(images.clone()).into_data();
    });
    let embed = model.encoder.forward(images.clone()).detach();
    let e = embed.dims()[1];
    let obs = time(&mut || {
        let p = model.rssm.observe(
            embed.clone().reshape([b, t, e]),
            data.actions(&device),
            &data.is_first,
            noise.posterior_tensor(b, t, &device),
            None,
        );
        let _ = p.stoch.into_data();
    });
    let feat = lodac_nn::Tensor::<2>::zeros([b * t, cfg.deter + cfg.stoch], &device);
    let dec = time(&mut || {
        let _ = model.decoder.forward(feat.clone()).into_data();
    });
    let fwd = time(&mut || {
        let _ = elbo(&model, &data, &noise, kl, &device).loss.into_data();
    });
    let fwd_bwd = time(&mut || {
        let l = elbo(&model, &data, &noise, kl, &device).loss;
        let _ = GradientsParams::from_grads(l.backward(), &model);
    });
    println!(
        "profile {name} (B={b} T={t}): encoder fwd {enc:.1} ms, observe fwd {obs:.1} ms, decoder fwd {dec:.1} ms, \
         full fwd {fwd:.1} ms, fwd+bwd {fwd_bwd:.1} ms"
    );
}

#[divan::bench(args = ["debug", "cpu", "paper"], sample_count = 5, sample_size = 1)]
fn train_step_bench(bencher: divan::Bencher, name: &str) {
    if name == "paper" && std::env::var("WM_BENCH_PAPER").as_deref() == Ok("0") {
        return;
    }
    let (cfg, data, model, device) = setup(name);
    let mut opt = cfg.adam().init();
    let mut rng = SeedTree::new(1).rng();
    let mut model = Some(model);
    let mut step = || {
        let (m, metrics) = train_step(
            model.take().expect("model"),
            &mut opt,
            &data,
            &cfg,
            &mut rng,
            &device,
        );
        model = Some(m);
        metrics.loss
    };
    // Warm-up: the first step allocates Adam's moments.
    step();
    bencher.bench_local(step);
}

fn main() {
    for name in ["debug", "cpu", "paper"] {
        let cfg = preset(name);
        let (_, data, model, _) = setup(name);
        println!(
            "params {name}: {} (action_dim {}, B={} T={})",
            num_params(&model),
            data.action_dim,
            cfg.batch,
            cfg.seq_len
        );
    }
    if std::env::var("WM_PROFILE").as_deref() != Ok("0") {
        profile("debug", 5);
        profile("cpu", 2);
        if std::env::var("WM_BENCH_PAPER").as_deref() != Ok("0") {
            profile("paper", 1);
        }
    }
    divan::main();
}
