//! LOMPO in latent space: its losses against numpy (`tests/golden/make_baselines_golden.py`), target
//! initialisation, the reward penalty's effect on Q, policy improvement on a one-step problem, same seed
//! -> same metrics, and checkpoint/resume == uninterrupted. Tiny networks on buffers built directly.

use crate::common;

use common::{
    check_resume_equals_uninterrupted, check_same_seed_same_metrics, close_to, fixture, load,
    one_step_buffer, rng_lock, stored, tensor2, train, value, widths,
};

use lodac_algos::lompo::{
    DeterministicActor, LompoConfig, LompoLearner, actor_loss, critic_loss, td_target,
};
use lodac_algos::{Batch, HostBatch, LatentAgent, ReplayBuffer};
use lodac_core::SeedTree;
use lodac_nn::{
    Activation, CheckpointReader, CheckpointWriter, HostTensor, TwinQConfig, default_device,
    module_tensors, seeded,
};
use rand::RngExt;

#[test]
fn losses_match_numpy() {
    let _g = rng_lock();
    let f = fixture("baselines_golden.json");
    let c = &f["lompo"];
    let device = default_device();
    let (obs, act) = (3, 2);
    let (actor, critic, target) = seeded(&device, 0, || {
        let actor = DeterministicActor::new(obs, &widths(&c["actor_hidden"]), act, &device);
        let mut twin = TwinQConfig::new(obs, act, widths(&c["critic_hidden"]));
        twin.activation = Activation::Elu;
        (actor, twin.init(&device), twin.init(&device))
    });
    let actor = load(actor, &c["actor"]);
    let critic = load(critic, &c["critic"]);
    let target = load(target, &c["target_critic"]);
    let b = &c["batch"];
    let y = td_target(
        &target,
        &actor,
        tensor2(&b["next_obs"]),
        tensor2(&b["rewards"]),
        tensor2(&b["not_done"]),
        c["gamma"].as_f64().expect("gamma") as f32,
    );
    let want = stored(&c["td_target"]).data;
    for (i, (g, w)) in HostTensor::from_tensor(y.clone())
        .data
        .iter()
        .zip(&want)
        .enumerate()
    {
        close_to(&format!("td_target[{i}]"), *g, *w as f64);
    }
    let l = critic_loss(&critic, tensor2(&b["obs"]), tensor2(&b["actions"]), y);
    close_to(
        "qf1_loss",
        value(l.qf1_loss),
        c["qf1_loss"].as_f64().expect("qf1"),
    );
    close_to(
        "qf2_loss",
        value(l.qf2_loss),
        c["qf2_loss"].as_f64().expect("qf2"),
    );
    let a = actor_loss(&actor, &critic, tensor2(&b["obs"]));
    close_to(
        "actor_loss",
        value(a),
        c["actor_loss"].as_f64().expect("actor"),
    );
}

fn tiny() -> LompoConfig {
    LompoConfig {
        critic_hidden: vec![32, 32],
        actor_hidden: vec![32, 32],
        batch_real: 32,
        batch_synthetic: 32,
        ..LompoConfig::default()
    }
}

fn learner(config: &LompoConfig, seed: u64, feat_dim: usize, act: usize) -> LompoLearner {
    let _g = rng_lock();
    LompoLearner::new(
        config,
        feat_dim,
        act,
        &SeedTree::new(seed).child("lompo"),
        &default_device(),
    )
    .expect("valid config")
}

#[test]
fn target_critics_start_as_copies_of_the_critics() {
    let l = learner(&tiny(), 3, 4, 2);
    let online = module_tensors(&l.nets.critic);
    let target = module_tensors(&l.nets.target_critic);
    assert_eq!(online.len(), target.len());
    for (name, t) in &online {
        assert_eq!(
            Some(t),
            target.get(name),
            "target {name} differs from the critic"
        );
    }
    // ... and the two critics are independent draws.
    assert_ne!(
        online.get("q1.output.weight").map(|t| &t.data),
        online.get("q2.output.weight").map(|t| &t.data)
    );
}

#[test]
fn config_defaults_validate_and_errors_name_the_key() {
    let c = LompoConfig::default();
    c.validate().expect("defaults are valid");
    assert_eq!((c.batch_real, c.batch_synthetic), (256, 256));
    assert_eq!(c.penalty_lambda, 5.0);
    let bad = LompoConfig {
        actor_hidden: vec![],
        ..LompoConfig::default()
    };
    assert!(
        bad.validate()
            .expect_err("empty")
            .contains("lompo.actor_hidden")
    );
    let bad = LompoConfig {
        tau: 0.0,
        ..LompoConfig::default()
    };
    assert!(bad.validate().expect_err("tau").contains("lompo.tau"));
    let unknown: Result<LompoConfig, _> = serde_json::from_str(r#"{"penalty_lamda": 1.0}"#);
    assert!(unknown.is_err(), "a misspelt key must be refused");
    let partial: LompoConfig = serde_json::from_str(r#"{"penalty_lambda": 1.0}"#).expect("partial");
    assert_eq!(partial.penalty_lambda, 1.0);
    assert_eq!(partial.tau, 5e-3);
}

/// `mean_k Q_k(z, a)` of the online critics on a host batch.
fn mean_q(l: &LompoLearner, b: &HostBatch, obs: usize) -> f32 {
    let batch = Batch::from_host(b, obs, 1, &default_device());
    let (q1, q2) = l.nets.critic.forward(batch.obs, batch.actions);
    (q1.mean().into_scalar::<f32>() + q2.mean().into_scalar::<f32>()) / 2.0
}

fn batch_where(buf: &ReplayBuffer, keep: impl Fn(&[f32]) -> bool, obs: usize) -> HostBatch {
    let all = buf.sample(4 * buf.len(), &mut SeedTree::new(9).child("eval").rng());
    let mut out = HostBatch {
        obs: vec![],
        actions: vec![],
        rewards: vec![],
        next_obs: vec![],
        terminals: vec![],
    };
    for i in 0..all.rewards.len() {
        let z = &all.obs[i * obs..(i + 1) * obs];
        if keep(z) {
            out.obs.extend_from_slice(z);
            out.actions.push(all.actions[i]);
            out.rewards.push(all.rewards[i]);
            out.next_obs
                .extend_from_slice(&all.next_obs[i * obs..(i + 1) * obs]);
            out.terminals.push(all.terminals[i]);
        }
    }
    out
}

#[test]
fn the_reward_penalty_lowers_the_value_of_high_disagreement_transitions() {
    // Synthetic transitions earn reward 1; where z[1] > 0 the ensemble disagrees (penalty u = 0.5),
    // elsewhere it agrees (u = 0). The driver stores `r - lambda * u` (Rollout::penalized_reward);
    // with lambda = 5 the high-disagreement rewards become -1.5.
    let obs = 2;
    let lambda = LompoConfig::default().penalty_lambda;
    let penalty = |z: &[f32]| if z[1] > 0.0 { 0.5 } else { 0.0 };
    let data = SeedTree::new(11).child("data");
    let real = one_step_buffer(
        512,
        obs,
        &mut data.child("real").rng(),
        |r| r.random_range(-1.0f32..1.0),
        |_, _| 0.0,
    );
    let build = |lam: f32| {
        one_step_buffer(
            512,
            obs,
            &mut data.child("synthetic").rng(),
            |r| r.random_range(-1.0f32..1.0),
            |z, _| 1.0 - lam * penalty(z),
        )
    };
    let (penalised, raw) = (build(lambda), build(0.0));
    let run = |synthetic: &ReplayBuffer| {
        let mut l = learner(&tiny(), 5, obs, 1);
        train(
            &mut l,
            &real,
            synthetic,
            300,
            &mut SeedTree::new(5).child("batches").rng(),
        );
        l
    };
    let (with_penalty, without) = (run(&penalised), run(&raw));
    let high = batch_where(&raw, |z| z[1] > 0.0, obs);
    let low = batch_where(&raw, |z| z[1] <= 0.0, obs);
    let (qh_pen, qh_raw) = (
        mean_q(&with_penalty, &high, obs),
        mean_q(&without, &high, obs),
    );
    let (ql_pen, ql_raw) = (
        mean_q(&with_penalty, &low, obs),
        mean_q(&without, &low, obs),
    );
    assert!(
        qh_pen < qh_raw - 0.5,
        "high-disagreement Q with the penalty {qh_pen} should be well below without {qh_raw}"
    );
    assert!(
        qh_pen < ql_pen - 0.5,
        "with the penalty, Q at high disagreement {qh_pen} should be below Q at low disagreement {ql_pen}"
    );
    assert!(
        (ql_pen - ql_raw).abs() < (qh_pen - qh_raw).abs(),
        "the penalty should change Q mostly where it applies: low {ql_pen} vs {ql_raw}, high {qh_pen} vs {qh_raw}"
    );
}

#[test]
fn improves_its_policy_on_a_one_step_problem() {
    let mut l = learner(&tiny(), 6, 2, 1);
    let (before, after) = common::one_step_improvement(&mut l, 12, 6);
    assert!(
        after > -0.03 && after > before + 0.1,
        "expected reward of the deterministic policy: {before} before, {after} after training"
    );
}

pub(crate) fn small() -> LompoConfig {
    LompoConfig {
        critic_hidden: vec![16],
        actor_hidden: vec![16],
        batch_real: 8,
        batch_synthetic: 8,
        ..LompoConfig::default()
    }
}

#[test]
fn same_seed_gives_identical_metrics_and_another_seed_does_not() {
    check_same_seed_same_metrics(
        |seed| learner(&small(), seed, 3, 1),
        13,
        &[
            "critic_loss",
            "q_mean",
            "q_target",
            "q_real",
            "q_synthetic",
            "actor_loss",
            "critic_grad_norm",
        ],
    );
}

#[test]
fn checkpoint_then_continue_equals_uninterrupted() {
    check_resume_equals_uninterrupted(|| learner(&small(), 21, 3, 1), 13, |_, _| {});
}

#[test]
fn a_checkpoint_of_another_agent_or_without_state_is_refused_by_name() {
    let mut l = learner(&small(), 1, 3, 1);
    let before = module_tensors(&l.nets.actor);
    let mut w = CheckpointWriter::new(1, serde_json::json!({}));
    w.add_bytes(
        "agent.state",
        br#"{"algo":"combo","updates":3,"streams":{}}"#.to_vec(),
    );
    let bytes = w.to_bytes().expect("serialise");
    let r = CheckpointReader::from_bytes("other.safetensors".into(), &bytes).expect("read");
    let err = l
        .load_from_checkpoint(&r)
        .expect_err("another agent's state")
        .to_string();
    assert!(
        err.contains("combo") && err.contains("agent.state"),
        "{err}"
    );
    assert_eq!(l.updates(), 0);
    assert_eq!(
        before,
        module_tensors(&l.nets.actor),
        "a refused checkpoint changed the actor"
    );

    let w = CheckpointWriter::new(1, serde_json::json!({}));
    let bytes = w.to_bytes().expect("serialise");
    let r = CheckpointReader::from_bytes("empty.safetensors".into(), &bytes).expect("read");
    let err = l
        .load_from_checkpoint(&r)
        .expect_err("no state")
        .to_string();
    assert!(
        err.contains("agent.state") && err.contains("empty.safetensors"),
        "{err}"
    );
}
