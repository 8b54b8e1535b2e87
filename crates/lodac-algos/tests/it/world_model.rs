//! World-model training: KL gradient with free nats (finite differences), overfitting a handful of
//! sequences on `debug`, determinism, checkpoints (round trip, corrupt, mismatched), open-loop
//! prediction, `B_latent` encoding and `B_synthetic` rollouts.

use crate::common;
use lodac_algos::world_model::{
    KlConfig, WmBatch, WorldModelConfig, WorldModelError, WorldModelLearner, encode_sequences,
    env_batch, held_out_errors, imagine, kl_term, open_loop, start_states,
};
use lodac_core::SeedTree;
use lodac_nn::{Device, HostTensor, Tensor, TensorData, default_device};

fn learner(cfg: WorldModelConfig, action_dim: usize, s: u64, device: &Device) -> WorldModelLearner {
    let _g = common::rng_lock();
    lodac_nn::seeded(device, s, || {
        WorldModelLearner::new(cfg, action_dim, device)
    })
    .expect("learner")
}

fn batch(b: usize, t: usize) -> WmBatch {
    env_batch("point_mass_risky", b, t, &SeedTree::new(3).child("data")).expect("env batch")
}

fn t3(v: Vec<f32>, shape: [usize; 3]) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v, shape), &default_device())
}

/// KL term value for given host posterior mean (prior fixed).
fn kl_value(mq: &[f32], sq: &[f32], mp: &[f32], sp: &[f32], cfg: KlConfig) -> f64 {
    let s = [1, 2, mq.len() / 2];
    let (loss, _) = kl_term(
        t3(mq.to_vec(), s),
        t3(sq.to_vec(), s),
        t3(mp.to_vec(), s),
        t3(sp.to_vec(), s),
        cfg,
    );
    f64::from(loss.into_scalar::<f32>())
}

/// `horizon` imagined steps with zero actions from every latent of `lat`.
fn zero_action_rollout(
    model: &lodac_nn::WorldModel,
    lat: &lodac_algos::world_model::LatentSequences,
    action_dim: usize,
    horizon: usize,
    rng: &mut rand::rngs::ChaCha8Rng,
) -> lodac_algos::world_model::Rollout {
    let (d0, s0) = start_states(lat, &default_device());
    imagine(
        model,
        d0,
        s0,
        horizon,
        |_, feat: Tensor<2>| Tensor::<2>::zeros([feat.dims()[0], action_dim], &feat.device()),
        rng,
    )
}

#[test]
fn kl_gradient_with_free_nats_matches_finite_differences() {
    let mq = vec![0.3f32, -0.2, 0.5, 0.1, -0.4, 0.25];
    let sq = vec![0.6f32, 0.9, 1.2, 0.5, 0.8, 1.1];
    let mp = vec![0.0f32, 0.1, -0.3, 0.2, 0.0, -0.1];
    let sp = vec![1.0f32, 0.7, 0.9, 1.3, 0.6, 1.0];
    let plain = KlConfig {
        scale: 1.0,
        free_nats: 0.0,
        balance: None,
    };
    let kl = kl_value(&mq, &sq, &mp, &sp, plain);
    assert!(kl > 0.1, "test point needs a clear KL, got {kl}");
    for (free, scale) in [(0.0, 1.0), (kl * 0.5, 2.0), (kl * 2.0, 1.0)] {
        let cfg = KlConfig {
            scale,
            free_nats: free,
            balance: None,
        };
        let device = default_device();
        let s = [1, 2, 3];
        let mq_t = Tensor::<3>::from_data(TensorData::new(mq.clone(), s), &device).require_grad();
        let sq_t = Tensor::<3>::from_data(TensorData::new(sq.clone(), s), &device).require_grad();
        let (loss, _) = kl_term(
            mq_t.clone(),
            sq_t.clone(),
            t3(mp.clone(), s),
            t3(sp.clone(), s),
            cfg,
        );
        let grads = loss.backward();
        let g_mean = mq_t
            .grad(&grads)
            .map(|g| g.into_data().try_into_vec::<f32>().expect("f32"));
        let g_std = sq_t
            .grad(&grads)
            .map(|g| g.into_data().try_into_vec::<f32>().expect("f32"));
        let h = 1e-2f32;
        for (which, analytic) in [("mean", g_mean), ("std", g_std)] {
            let analytic = analytic.unwrap_or_else(|| vec![0.0; 6]);
            for i in 0..6 {
                let (mut up, mut down) = if which == "mean" {
                    (mq.clone(), mq.clone())
                } else {
                    (sq.clone(), sq.clone())
                };
                up[i] += h;
                down[i] -= h;
                let (fu, fd) = if which == "mean" {
                    (
                        kl_value(&up, &sq, &mp, &sp, cfg),
                        kl_value(&down, &sq, &mp, &sp, cfg),
                    )
                } else {
                    (
                        kl_value(&mq, &up, &mp, &sp, cfg),
                        kl_value(&mq, &down, &mp, &sp, cfg),
                    )
                };
                let fd_grad = (fu - fd) / (2.0 * f64::from(h));
                let a = f64::from(analytic[i]);
                assert!(
                    (a - fd_grad).abs() <= 2e-3 + 1e-2 * fd_grad.abs(),
                    "free {free} scale {scale}: d/d{which}[{i}] analytic {a} vs finite difference {fd_grad}"
                );
                if free > kl {
                    assert_eq!(a, 0.0, "below free nats the KL has no gradient");
                }
            }
        }
    }
}

#[test]
fn kl_balance_splits_the_gradient() {
    let device = default_device();
    let s = [1, 1, 3];
    let mk = |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, s), &device).require_grad();
    let grads_of = |balance: Option<f64>| {
        let (mq, sq, mp, sp) = (
            mk(vec![0.3, -0.2, 0.5]),
            mk(vec![0.6, 0.9, 1.2]),
            mk(vec![0.0, 0.1, -0.3]),
            mk(vec![1.0, 0.7, 0.9]),
        );
        let (loss, kl) = kl_term(
            mq.clone(),
            sq.clone(),
            mp.clone(),
            sp.clone(),
            KlConfig {
                scale: 1.0,
                free_nats: 0.0,
                balance,
            },
        );
        let v = (loss.clone().into_scalar::<f32>(), kl.into_scalar::<f32>());
        let g = loss.backward();
        let host = |x: &Tensor<3>| {
            x.grad(&g)
                .expect("grad")
                .into_data()
                .try_into_vec::<f32>()
                .expect("f32")
        };
        (v, host(&mq), host(&mp))
    };
    let ((l0, k0), gq0, gp0) = grads_of(None);
    let ((l1, k1), gq1, gp1) = grads_of(Some(0.8));
    assert!(
        (l0 - l1).abs() < 1e-6 && (k0 - k1).abs() < 1e-6,
        "balancing changes gradients, not the value"
    );
    for i in 0..3 {
        assert!(
            (gq1[i] - 0.2 * gq0[i]).abs() < 1e-6,
            "posterior gets (1 - b) of the gradient"
        );
        assert!(
            (gp1[i] - 0.8 * gp0[i]).abs() < 1e-6,
            "prior gets b of the gradient"
        );
    }
}

#[test]
fn debug_model_overfits_a_handful_of_sequences() {
    let device = default_device();
    let mut cfg = WorldModelConfig::debug();
    cfg.lr = 3e-3;
    let data = batch(cfg.batch, cfg.seq_len);
    let mut l = learner(cfg.clone(), data.action_dim, 1, &device);
    let mut rng = SeedTree::new(1).child("train").rng();
    let first = l.train_step(&data, &mut rng).expect("step");
    let mut last = first;
    for _ in 1..60 {
        last = l.train_step(&data, &mut rng).expect("step");
    }
    // The reconstruction error (the image NLL less its constant 0.5 ln(2 pi) per pixel) must fall
    // below 15% of its initial value on the same 4 sequences.
    let c = (64 * 64 * 3) as f32 * 0.918_938_5;
    let (e0, e1) = (-first.image_ll - c, -last.image_ll - c);
    eprintln!("first {first:?}\nlast {last:?}\nrecon error {e0} -> {e1}");
    assert!(e1 < 0.15 * e0, "reconstruction error {e0} -> {e1}");
    assert!(last.loss < first.loss);
    assert!(last.grad_norm.is_finite() && last.grad_norm > 0.0);
    // `world-model eval`'s errors agree: the trained model reconstructs the sequences better than a
    // fresh one, and the open-loop report has one entry per horizon step.
    let fresh = learner(cfg.clone(), data.action_dim, 1, &device);
    let context = 3;
    let errors = |m: &lodac_nn::WorldModel| {
        held_out_errors(
            m,
            std::slice::from_ref(&data),
            context,
            &mut SeedTree::new(2).rng(),
            &device,
        )
    };
    let (before, after) = (errors(fresh.model()), errors(l.model()));
    eprintln!("held-out errors before {before:?}\nafter {after:?}");
    assert_eq!(after.open_loop_image_mse.len(), cfg.seq_len - context);
    assert_eq!(after.sequences, cfg.batch);
    assert!(after.recon_image_mse < 0.5 * before.recon_image_mse);
    assert!(
        after.recon_reward_rmse.is_finite()
            && after.open_loop_reward_rmse.iter().all(|x| x.is_finite())
    );
}

#[test]
fn same_seed_gives_identical_losses() {
    let device = default_device();
    let cfg = WorldModelConfig::debug();
    let data = batch(cfg.batch, cfg.seq_len);
    let run = || {
        let mut l = learner(cfg.clone(), data.action_dim, 5, &device);
        let mut rng = SeedTree::new(5).child("train").rng();
        (0..3)
            .map(|_| l.train_step(&data, &mut rng).expect("step"))
            .collect::<Vec<_>>()
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    let c = {
        let mut l = learner(cfg.clone(), data.action_dim, 6, &device);
        let mut rng = SeedTree::new(5).child("train").rng();
        l.train_step(&data, &mut rng).expect("step")
    };
    assert_ne!(a[0], c, "another seed gives other weights");
}

#[test]
fn checkpoints_round_trip_and_reject_corrupt_or_mismatched_files() {
    let device = default_device();
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = WorldModelConfig::debug();
    let data = batch(2, 4);
    let mut l = learner(cfg.clone(), data.action_dim, 2, &device);
    let mut rng = SeedTree::new(2).child("train").rng();
    l.train_step(&data, &mut rng).expect("step");
    let path = dir.path().join("wm.safetensors");
    l.save(&path).expect("save");

    let mut other = learner(cfg.clone(), data.action_dim, 9, &device);
    other.load(&path).expect("load");
    assert_eq!(other.step, 1);
    let eval = |l: &WorldModelLearner| {
        let mut rng = SeedTree::new(4).rng();
        lodac_algos::world_model::evaluate(l.model(), &data, &l.config, &mut rng, &device)
    };
    assert_eq!(
        eval(&l),
        eval(&other),
        "loaded model computes the same loss"
    );

    // Another network shape: a clear mismatch naming the key.
    let mut wide = WorldModelConfig::debug();
    wide.deter = 32;
    let mut w = learner(wide, data.action_dim, 2, &device);
    let err = w.load(&path).expect_err("other deter");
    assert!(matches!(err, WorldModelError::Mismatch { .. }), "{err}");
    assert!(err.to_string().contains("deter"), "{err}");
    // Another action size.
    let mut a3 = learner(cfg.clone(), data.action_dim + 1, 2, &device);
    let err = a3.load(&path).expect_err("other action size");
    assert!(err.to_string().contains("action_dim"), "{err}");
    // A truncated file.
    let bytes = std::fs::read(&path).expect("read");
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).expect("write");
    let err = other.load(&bad).expect_err("truncated");
    assert!(matches!(err, WorldModelError::Checkpoint(_)), "{err}");
    assert!(err.to_string().contains("bad.safetensors"), "{err}");
    // Garbage.
    std::fs::write(&bad, b"not a checkpoint").expect("write");
    assert!(other.load(&bad).is_err());
}

#[test]
fn open_loop_latents_and_rollouts_have_the_documented_shapes() {
    let device = default_device();
    let cfg = WorldModelConfig::debug();
    let data = batch(2, 8);
    let l = learner(cfg.clone(), data.action_dim, 3, &device);
    let mut rng = SeedTree::new(3).child("eval").rng();
    let ol = open_loop(l.model(), &data, 5, &mut rng, &device);
    assert_eq!(ol.model.len(), data.image.len());
    assert_eq!(ol.truth, data.image);
    let (grid, h, w) = ol.grid();
    assert_eq!((h, w), (3 * 2 * 64, 8 * 64));
    assert_eq!(grid.len(), h * w * 3);

    let lat = encode_sequences(l.model(), &data, &mut rng, &device);
    let f = cfg.deter + cfg.stoch;
    assert_eq!(lat.feat.len(), 2 * 8 * f);
    assert_eq!(lat.deter.len(), 2 * 8 * cfg.deter);
    // feat = [deter, stoch]
    assert_eq!(lat.feat[..cfg.deter], lat.deter[..cfg.deter]);
    assert_eq!(lat.feat[cfg.deter..f], lat.stoch[..cfg.stoch]);

    let n = 16;
    let a = data.action_dim;
    let horizon = 5;
    let ro = zero_action_rollout(l.model(), &lat, a, horizon, &mut rng);
    assert_eq!(ro.feat.len(), (horizon + 1) * n * f);
    assert_eq!(ro.action.len(), horizon * n * a);
    assert_eq!(ro.reward.len(), horizon * n);
    assert_eq!(ro.penalty.len(), horizon * n);
    assert_eq!(ro.heads.len(), horizon);
    assert!(ro.penalty.iter().all(|&p| p.is_finite() && p >= 0.0));
    assert!(
        ro.penalty.iter().any(|&p| p > 0.0),
        "untrained heads disagree"
    );
    let pen = ro.penalized_reward(5.0);
    assert!((pen[0] - (ro.reward[0] - 5.0 * ro.penalty[0])).abs() < 1e-6);
}

#[test]
fn learned_reward_std_fits_a_noisy_reward_and_rollouts_sample_it() {
    use lodac_algos::world_model::RewardStd;
    use rand::RngExt;
    let device = default_device();
    let mut cfg = WorldModelConfig::debug();
    cfg.lr = 3e-3;
    cfg.reward_std = RewardStd::Learned;
    // Rewards 0.5 + 2 u with u uniform on [-sqrt 3, sqrt 3] (mean 0.5, std 2), drawn afresh for every
    // step: noise no feature can predict (or memorise), so the std head must learn about 2 (it starts
    // near softplus(0) + 0.1 = 0.79).
    let mut data = batch(cfg.batch, cfg.seq_len);
    let mut noise = SeedTree::new(9).child("noise").rng();
    let root3 = 3f32.sqrt();
    let mut l = learner(cfg.clone(), data.action_dim, 4, &device);
    let mut rng = SeedTree::new(4).child("train").rng();
    for _ in 0..200 {
        for r in data.reward.iter_mut() {
            *r = 0.5 + 2.0 * noise.random_range(-root3..root3);
        }
        l.train_step(&data, &mut rng).expect("step");
    }
    let lat = encode_sequences(l.model(), &data, &mut rng, &device);
    let f = cfg.deter + cfg.stoch;
    let n = lat.feat.len() / f;
    let feat = Tensor::<2>::from_data(TensorData::new(lat.feat.clone(), [n, f]), &device);
    let std_of = |feat: Tensor<2>| -> Vec<f32> {
        HostTensor::from_tensor(l.model().reward_std(feat).expect("a learned std head")).data
    };
    let stds = std_of(feat);
    let mean_std = stds.iter().sum::<f32>() / stds.len() as f32;
    eprintln!("learned reward std on the data: mean {mean_std}");
    assert!(
        (1.5..2.5).contains(&mean_std),
        "learned reward std {mean_std}, the noise's is 2"
    );
    assert!(stds.iter().all(|&s| s >= 0.1), "std below its floor 0.1");

    // Rollouts sample r ~ N(mean(feat'), std(feat')^2): the standardised residuals are about N(0, 1).
    let a = data.action_dim;
    let horizon = 25;
    let ro = zero_action_rollout(l.model(), &lat, a, horizon, &mut rng);
    let next = Tensor::<2>::from_data(
        TensorData::new(ro.feat[n * f..].to_vec(), [horizon * n, f]),
        &device,
    );
    let mean = HostTensor::from_tensor(l.model().reward_mean(next.clone())).data;
    let std = std_of(next);
    let z: Vec<f32> = (0..horizon * n)
        .map(|i| (ro.reward[i] - mean[i]) / std[i])
        .collect();
    let zm = z.iter().sum::<f32>() / z.len() as f32;
    let zs = (z.iter().map(|v| (v - zm) * (v - zm)).sum::<f32>() / z.len() as f32).sqrt();
    eprintln!(
        "standardised rollout residuals ({} samples): mean {zm}, std {zs}",
        z.len()
    );
    assert!(
        zm.abs() < 0.2 && (0.8..1.2).contains(&zs),
        "residuals mean {zm}, std {zs}"
    );

    // A unit-variance model's rollouts use the mean itself.
    let unit = learner(WorldModelConfig::debug(), a, 4, &device);
    assert!(
        unit.model()
            .reward_std(Tensor::<2>::zeros([1, f], &device))
            .is_none()
    );
}
