//! COMBO in latent space: its losses against numpy (`tests/golden/make_baselines_golden.py`), the
//! conservative regulariser keeping Q at synthetic out-of-data actions below Q at real actions, policy
//! improvement on a one-step problem, same seed -> same metrics, and checkpoint/resume ==
//! uninterrupted. Tiny networks on buffers built directly.

use crate::common;

use common::{
    check_resume_equals_uninterrupted, check_same_seed_same_metrics, close_to, fixture, load, num,
    one_step_buffer, rng_lock, stored, tensor2, train, value, widths,
};

use lodac_algos::Batch;
use lodac_algos::LogScalar;
use lodac_algos::combo::{
    ComboConfig, ComboLearner, CqlBatch, CqlSamples, actor_loss, cql_regularizer, td_target,
    temperature_loss,
};
use lodac_algos::twin_q::critic_loss;
use lodac_core::SeedTree;
use lodac_nn::{
    HostTensor, TanhGaussianConfig, Tensor, TwinQConfig, default_device, module_tensors, seeded,
};
use rand::RngExt;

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
    let want = stored(&c["td_target"]).data;
    let got = HostTensor::from_tensor(y.clone()).data;
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        close_to(&format!("td_target[{i}]"), *g, *w as f64);
    }
    let l = critic_loss(&critic, batch.obs.clone(), batch.actions.clone(), y);
    close_to("qf1_loss", value(l.qf1_loss), num(&c["qf1_loss"]));
    close_to("qf2_loss", value(l.qf2_loss), num(&c["qf2_loss"]));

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
    close_to("lse1", value(t.lse1.clone()), num(&c["lse1"]));
    close_to("lse2", value(t.lse2.clone()), num(&c["lse2"]));
    close_to("data1", value(t.data1.clone()), num(&c["data1"]));
    close_to("data2", value(t.data2.clone()), num(&c["data2"]));
    let gap = num(&c["lse1"]) - num(&c["data1"]) + num(&c["lse2"]) - num(&c["data2"]);
    close_to("gap_sum", value(t.gap_sum()), gap);

    let alpha = num(&c["alpha"]);
    let temperature = LogScalar::new(alpha, &device);
    let (a_loss, log_prob) = actor_loss(
        &actor,
        &critic,
        batch.obs.clone(),
        tensor2(&c["noise_actor"]),
        temperature.alpha(),
    );
    close_to("actor_loss", value(a_loss), num(&c["actor_loss"]));
    let t_loss = temperature_loss(&temperature, log_prob, num(&c["target_entropy"]) as f32);
    close_to("alpha_loss", value(t_loss), num(&c["alpha_loss"]));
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

fn learner(config: &ComboConfig, seed: u64, feat_dim: usize, act: usize) -> ComboLearner {
    let _g = rng_lock();
    ComboLearner::new(
        config,
        feat_dim,
        act,
        &SeedTree::new(seed).child("combo"),
        &default_device(),
    )
    .expect("valid config")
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

#[test]
fn improves_its_policy_on_a_one_step_problem() {
    let mut l = learner(&tiny(), 9, 2, 1);
    let (before, after) = common::one_step_improvement(&mut l, 32, 9);
    assert!(
        after > -0.03 && after > before + 0.05,
        "expected reward of the mean action: {before} before, {after} after training"
    );
}

pub(crate) fn small() -> ComboConfig {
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
    check_same_seed_same_metrics(
        |seed| learner(&small(), seed, 3, 1),
        33,
        &[
            "critic_loss",
            "q_mean",
            "q_real",
            "q_synthetic",
            "cql_gap",
            "cql_penalty",
            "critic_total_loss",
            "actor_loss",
            "temperature",
            "entropy",
            "critic_grad_norm",
        ],
    );
}

#[test]
fn checkpoint_then_continue_equals_uninterrupted() {
    check_resume_equals_uninterrupted(
        || learner(&small(), 21, 3, 1),
        33,
        |saved, restored| {
            assert_eq!(
                module_tensors(&saved.nets.temperature),
                module_tensors(&restored.nets.temperature)
            );
        },
    );
}
