//! LODAC-O (O-RAAC in latent space): its losses against numpy (`tests/golden/lodac_o_golden.json`
//! from `tests/golden/make_lodac_o_golden.py`), a tiny latent problem built directly as buffers on
//! which the VAE reconstructs the behaviour actions and the actor improves on them while staying
//! within `phi`, determinism, an exact resume from a checkpoint, and the config checks.

use crate::common;

use common::{close, data, fixture, host, num, t};
use std::path::PathBuf;

use lodac_algos::lodac_o::{
    LodacOConfig, LodacOLearner, actor_loss, critic_loss, risk_fractions, vae_loss,
};
use lodac_algos::{LatentAgent, Metric, ReplayBuffer};
use lodac_core::SeedTree;
use lodac_core::risk::RiskMeasure;
use lodac_nn::{CheckpointReader, CheckpointWriter, default_device};
use rand::RngExt;

fn learner(config: &LodacOConfig, feat_dim: usize, action_dim: usize, seed: u64) -> LodacOLearner {
    let _g = common::rng_lock();
    LodacOLearner::new(
        config,
        feat_dim,
        action_dim,
        &SeedTree::new(seed).child("lodac-o"),
        &default_device(),
    )
    .expect("valid config")
}

// ---------------------------------------------------------------------------------------------
// Losses against numpy.

#[test]
fn vae_loss_matches_numpy() {
    let (f, d) = (fixture("lodac_o_golden.json"), default_device());
    let g = &f["vae"];
    let (loss, rec, kl) = vae_loss(
        t(&g["recon"], &d),
        t(&g["actions"], &d),
        t(&g["mean"], &d),
        t(&g["log_std"], &d),
        num(&g["kl_weight"]),
    );
    close("vae loss", &host(loss), &[num(&g["loss"]) as f32], 1e-5);
    close(
        "vae recon",
        &host(rec),
        &[num(&g["recon_loss"]) as f32],
        1e-5,
    );
    close("vae kl", &host(kl), &[num(&g["kl"]) as f32], 1e-5);
}

#[test]
fn critic_loss_matches_numpy() {
    let (f, d) = (fixture("lodac_o_golden.json"), default_device());
    let g = &f["critic"];
    let (loss, y) = critic_loss(
        t(&g["pred"], &d),
        t(&g["rewards"], &d),
        t(&g["not_done"], &d),
        t(&g["next_q"], &d),
        t(&g["taus"], &d),
        num(&g["kappa"]),
        num(&g["gamma"]),
    );
    close("critic target", &host(y), &data(&g["target"]), 1e-5);
    close("critic loss", &host(loss), &data(&g["loss"]), 1e-5);
}

#[test]
fn cvar_fractions_are_the_worst_tail_and_actor_loss_matches_numpy() {
    let (f, d) = (fixture("lodac_o_golden.json"), default_device());
    let g = &f["fractions"];
    let u: Vec<f64> = data(&g["u"]).iter().map(|&x| f64::from(x)).collect();
    let taus = risk_fractions(
        &RiskMeasure::Cvar {
            alpha: num(&g["alpha"]),
        },
        &u,
    );
    close("cvar fractions", &taus, &data(&g["taus"]), 1e-6);
    // CVaR_0.7 on the return scale looks only at the worst 30%.
    assert!(taus.iter().all(|&x| x > 0.0 && x < 0.3), "{taus:?}");
    // Neutral is the identity.
    assert_eq!(
        risk_fractions(&RiskMeasure::Neutral, &[0.25, 0.75]),
        [0.25, 0.75]
    );
    let g = &f["actor"];
    let (loss, rho) = actor_loss(t(&g["q"], &d));
    close("actor loss", &host(loss), &[num(&g["loss"]) as f32], 1e-5);
    close("actor rho", &host(rho), &data(&g["rho"]), 1e-5);
}

// ---------------------------------------------------------------------------------------------
// A tiny latent problem.

/// Four latent states (F = 2).
const STATES: [[f32; 2]; 4] = [[0.6, -0.4], [-0.5, 0.7], [0.2, 0.3], [-0.3, -0.6]];

/// The behaviour policy's mean action at a state (A = 2).
fn behaviour(z: [f32; 2]) -> [f32; 2] {
    [0.5 * z[0], -0.4 * z[1]]
}

fn states_flat() -> Vec<f32> {
    STATES.iter().flatten().copied().collect()
}

/// One-step (terminal) transitions with behaviour actions `behaviour(z) + N(0, 0.03)` and reward
/// `a_0`: the best action within `phi` of the data raises the first coordinate by `phi`.
fn one_step_buffer(n: usize) -> ReplayBuffer {
    let mut rng = SeedTree::new(3).child("data").rng();
    let mut b = ReplayBuffer::new(2, 2, n);
    for i in 0..n {
        let z = STATES[i % STATES.len()];
        let m = behaviour(z);
        let noise = lodac_nn::standard_normal(&mut rng, 2);
        let a = [m[0] + 0.03 * noise[0], m[1] + 0.03 * noise[1]];
        b.push(&z, &a, a[0], &z, true);
    }
    b
}

/// The same states as [`one_step_buffer`] with uniform actions in `[-1, 1]^2` (as the initial
/// synthetic rollouts of Alg. 1) and reward `a_0`: a synthetic buffer whose actions are not the
/// behaviour policy's.
fn uniform_action_buffer(n: usize) -> ReplayBuffer {
    let mut rng = SeedTree::new(4).child("synthetic").rng();
    let mut b = ReplayBuffer::new(2, 2, n);
    for i in 0..n {
        let z = STATES[i % STATES.len()];
        let a = [
            rng.random_range(-1.0f32..1.0),
            rng.random_range(-1.0f32..1.0),
        ];
        b.push(&z, &a, a[0], &z, true);
    }
    b
}

fn train(
    agent: &mut LodacOLearner,
    buffer: &ReplayBuffer,
    updates: usize,
    seed: u64,
) -> Vec<Vec<Metric>> {
    train_mixed(agent, buffer, buffer, updates, seed)
}

/// Updates on `real` rows from `buffer` and `synthetic` rows from `synthetic_buffer`.
fn train_mixed(
    agent: &mut LodacOLearner,
    buffer: &ReplayBuffer,
    synthetic_buffer: &ReplayBuffer,
    updates: usize,
    seed: u64,
) -> Vec<Vec<Metric>> {
    let mut rng = SeedTree::new(seed).child("batches").rng();
    let (nr, ns) = agent.batch_sizes();
    let mut all = Vec::with_capacity(updates);
    for _ in 0..updates {
        let real = buffer.sample(nr, &mut rng);
        let synthetic = synthetic_buffer.sample(ns, &mut rng);
        let m = agent.update(&real, &synthetic);
        for (tag, v) in &m {
            assert!(v.is_finite(), "{tag} = {v}");
        }
        all.push(m);
    }
    all
}

fn metric(m: &[Metric], tag: &str) -> Option<f32> {
    m.iter().find(|(t, _)| *t == tag).map(|(_, v)| *v)
}

/// `debug`-sized networks and faster actor steps.
fn debug_config() -> LodacOConfig {
    LodacOConfig {
        vae_hidden: vec![64, 64],
        actor_hidden: vec![64, 64],
        critic_hidden: 64,
        num_quantiles: 16,
        num_target_quantiles: 16,
        actor_lr: 1e-3,
        batch_real: 32,
        batch_synthetic: 32,
        ..LodacOConfig::default()
    }
}

#[test]
fn vae_reconstructs_behaviour_actions_and_the_actor_improves_within_phi() {
    let config = debug_config();
    let phi = config.phi;
    let buffer = one_step_buffer(512);
    let mut agent = learner(&config, 2, 2, 1);
    // Synthetic rows with uniform actions: the VAE must still model the behaviour (real) actions,
    // which it would not if it were fitted to the concatenated batch (it would average in the
    // uniform actions, about halving every behaviour action).
    let log = train_mixed(&mut agent, &buffer, &uniform_action_buffer(512), 600, 2);

    // Schedule: the actor (and targets) on every 2nd update only.
    assert!(metric(&log[0], "actor_loss").is_none());
    assert!(metric(&log[1], "actor_loss").is_some());
    let first = metric(&log[0], "vae_recon").expect("vae_recon");
    let last = metric(&log[599], "vae_recon").expect("vae_recon");
    assert!(last < 0.1 * first, "VAE reconstruction {first} -> {last}");

    let feat = states_flat();
    let n = STATES.len();
    let vae = agent.vae_action(&feat, n);
    let mean = agent.mean_action(&feat, n);
    for (s, z) in STATES.iter().enumerate() {
        let want = behaviour(*z);
        for k in 0..2 {
            let (v, a) = (vae[2 * s + k], mean[2 * s + k]);
            assert!(
                (v - want[k]).abs() < 0.03,
                "state {s} coord {k}: VAE action {v} vs behaviour {}",
                want[k]
            );
            // The actor perturbs the VAE action by at most phi.
            assert!(
                (a - v).abs() <= phi + 1e-6,
                "state {s} coord {k}: {a} vs VAE {v}"
            );
        }
        // The reward is a_0: the actor has learned to push the first coordinate up, most of phi.
        let push = mean[2 * s] - vae[2 * s];
        assert!(
            push > 0.8 * phi,
            "state {s}: perturbation {push} of phi {phi}"
        );
    }
    // Exploration actions sample the VAE latent, and stay near the data too.
    let act = agent.act(&feat, n);
    assert_ne!(act, mean);
    for (s, z) in STATES.iter().enumerate() {
        let want = behaviour(*z);
        for k in 0..2 {
            assert!(
                (act[2 * s + k] - want[k]).abs() <= phi + 0.1,
                "state {s} coord {k}: exploration action {} vs behaviour {}",
                act[2 * s + k],
                want[k]
            );
        }
    }
    // The critic's return quantiles at the behaviour action are close to its reward a_0 (one step,
    // deterministic reward).
    let taus = [0.1f32, 0.5, 0.9];
    let acts: Vec<f32> = STATES.iter().flat_map(|z| behaviour(*z)).collect();
    let q = agent.quantiles(&feat, n, &acts, &taus);
    for s in 0..n {
        let median = q[s * 3 + 1];
        assert!(
            (median - acts[2 * s]).abs() < 0.1,
            "state {s}: median return {median} vs reward {}",
            acts[2 * s]
        );
    }
}

/// One-step transitions at two states with behaviour actions `U(-0.3, 0.3)` (|A| = 1; broad, so that
/// the critic sees how the spread grows with `a`) and reward `a + 3 max(a + 0.25, 0) eps`,
/// `eps ~ N(0, 1)`: around the VAE's action (about 0) the mean return `a` is highest at `+phi`,
/// while `CVaR_0.7 = a - 1.159 * 3 (a + 0.25)` is highest at `-phi`. The critic's training does not
/// depend on the actor here (terminal steps), so both runs share the same critic: only the actor's
/// risk fractions differ.
fn risky_buffer(n: usize) -> ReplayBuffer {
    let mut rng = SeedTree::new(4).child("data").rng();
    let mut b = ReplayBuffer::new(2, 1, n);
    let states = [[0.5f32, -0.5], [-0.3, 0.8]];
    for i in 0..n {
        let z = states[i % 2];
        let e = lodac_nn::standard_normal(&mut rng, 2);
        let a = 0.3 * (rng.random::<f32>() * 2.0 - 1.0);
        b.push(&z, &[a], a + 3.0 * (a + 0.25).max(0.0) * e[0], &z, true);
    }
    b
}

#[test]
fn cvar_actor_perturbs_towards_the_safe_side_and_the_neutral_actor_towards_the_risky_side() {
    let feat = [0.5f32, -0.5, -0.3, 0.8];
    let buffer = risky_buffer(1024);
    let mut pushes = Vec::new();
    for risk in [RiskMeasure::Cvar { alpha: 0.7 }, RiskMeasure::Neutral] {
        // O-RAAC's actor lr (1e-4, not the faster debug one): the critic must learn how the spread
        // grows with `a` before the actor commits, or the perturbation saturates at +phi while the
        // critic is still mean-like and tanh's vanishing gradient keeps it there.
        let config = LodacOConfig {
            kappa: 0.1,
            risk,
            actor_lr: 1e-4,
            ..debug_config()
        };
        let mut agent = learner(&config, 2, 1, 5);
        train(&mut agent, &buffer, 800, 6);
        let vae = agent.vae_action(&feat, 2);
        let mean = agent.mean_action(&feat, 2);
        pushes.push([mean[0] - vae[0], mean[1] - vae[1]]);
    }
    let phi = debug_config().phi;
    for (s, (cvar, neutral)) in pushes[0].iter().zip(&pushes[1]).enumerate() {
        assert!(
            *cvar < -0.5 * phi,
            "CVaR_0.7, state {s}: perturbation {cvar} (want towards -phi)"
        );
        assert!(
            *neutral > 0.5 * phi,
            "neutral, state {s}: perturbation {neutral} (want towards +phi)"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Determinism, checkpoints, config.

fn multi_step_buffer() -> ReplayBuffer {
    let mut rng = SeedTree::new(6).child("data").rng();
    let mut b = ReplayBuffer::new(3, 2, 128);
    for i in 0..128 {
        let z: Vec<f32> = (0..3).map(|_| rng.random::<f32>()).collect();
        let z2: Vec<f32> = (0..3).map(|_| rng.random::<f32>()).collect();
        let a = [rng.random::<f32>() * 2.0 - 1.0, rng.random::<f32>() - 0.5];
        b.push(&z, &a, z[0] - z[1], &z2, i % 7 == 0);
    }
    b
}

pub(crate) fn small_config() -> LodacOConfig {
    LodacOConfig {
        vae_hidden: vec![16],
        actor_hidden: vec![16],
        critic_hidden: 16,
        embedding: 8,
        num_quantiles: 8,
        num_target_quantiles: 6,
        num_policy_quantiles: 4,
        batch_real: 16,
        batch_synthetic: 16,
        ..LodacOConfig::default()
    }
}

#[test]
fn same_seed_same_metrics_and_a_resumed_run_equals_an_uninterrupted_one() {
    let config = small_config();
    let buffer = multi_step_buffer();
    let feat: Vec<f32> = (0..6).map(|i| (i as f32 * 0.3).sin()).collect();
    let mut a = learner(&config, 3, 2, 7);
    let mut b = learner(&config, 3, 2, 7);
    let ma = train(&mut a, &buffer, 3, 8);
    let mb = train(&mut b, &buffer, 3, 8);
    assert_eq!(ma, mb);
    assert_eq!(a.act(&feat, 2), b.act(&feat, 2));

    // Save `a` after an odd number of updates (mid actor period), load into a learner built from
    // another seed, continue both.
    let mut w = CheckpointWriter::new(a.updates(), serde_json::json!({"test": true}));
    a.add_to_checkpoint(&mut w);
    let bytes = w.to_bytes().expect("checkpoint bytes");
    let r =
        CheckpointReader::from_bytes(PathBuf::from("memory.safetensors"), &bytes).expect("read");
    let mut c = learner(&config, 3, 2, 99);
    assert_ne!(c.mean_action(&feat, 2), a.mean_action(&feat, 2));
    c.load_from_checkpoint(&r).expect("load");
    assert_eq!(c.updates(), 3);
    assert_eq!(c.rng_word_pos(), a.rng_word_pos());
    let ma = train(&mut a, &buffer, 3, 9);
    let mc = train(&mut c, &buffer, 3, 9);
    assert_eq!(ma, mc);
    assert_eq!(a.act(&feat, 2), c.act(&feat, 2));
    assert_eq!(a.mean_action(&feat, 2), c.mean_action(&feat, 2));
    assert_eq!(a.vae_action(&feat, 2), c.vae_action(&feat, 2));
    assert_eq!(c.updates(), 6);
    // Update 4 and 6 step the actor; 5 does not.
    assert!(metric(&mc[0], "actor_loss").is_some());
    assert!(metric(&mc[1], "actor_loss").is_none());
    assert!(metric(&mc[2], "critic_grad_norm").expect("critic grad") > 0.0);
    assert!(metric(&mc[2], "actor_grad_norm").expect("actor grad") > 0.0);

    // A LODAC-O checkpoint refuses to load into another seed's state only by content, never by name:
    // a blob from another agent is rejected.
    let mut w = CheckpointWriter::new(0, serde_json::json!({}));
    w.add_bytes(
        "agent.state",
        br#"{"algo":"lodac","updates":0,"streams":{}}"#.to_vec(),
    );
    let bytes = w.to_bytes().expect("bytes");
    let r = CheckpointReader::from_bytes(PathBuf::from("other.safetensors"), &bytes).expect("read");
    let err = c.load_from_checkpoint(&r).expect_err("other agent");
    assert!(err.to_string().contains("lodac-o"), "{err}");
}

#[test]
fn invalid_settings_are_rejected_by_name() {
    let cases: Vec<(LodacOConfig, &str)> = vec![
        (
            LodacOConfig {
                num_policy_quantiles: 0,
                ..LodacOConfig::default()
            },
            "lodac_o.num_policy_quantiles",
        ),
        (
            LodacOConfig {
                vae_hidden: vec![],
                ..LodacOConfig::default()
            },
            "lodac_o.vae_hidden",
        ),
        (
            LodacOConfig {
                vae_log_std_min: 2.0,
                vae_log_std_max: 1.0,
                ..LodacOConfig::default()
            },
            "lodac_o.vae_log_std_min",
        ),
        (
            LodacOConfig {
                policy_delay: 0,
                ..LodacOConfig::default()
            },
            "lodac_o.policy_delay",
        ),
        (
            LodacOConfig {
                phi: -0.1,
                ..LodacOConfig::default()
            },
            "lodac_o.phi",
        ),
        (
            LodacOConfig {
                risk: RiskMeasure::Cvar { alpha: 1.0 },
                ..LodacOConfig::default()
            },
            "lodac_o.risk",
        ),
    ];
    for (config, name) in cases {
        let err = config.validate().expect_err(name);
        assert!(err.contains(name), "{name}: {err}");
    }
    let err = LodacOLearner::new(
        &LodacOConfig::default(),
        0,
        2,
        &SeedTree::new(0),
        &default_device(),
    )
    .err()
    .expect("feature dim 0");
    assert!(err.contains("feature dim"), "{err}");
    assert!(serde_json::from_value::<LodacOConfig>(serde_json::json!({"phii": 0.1})).is_err());
}

#[test]
fn config_defaults_are_o_raacs_and_round_trip() {
    let d = LodacOConfig::default();
    assert_eq!(d.validate(), Ok(()));
    assert_eq!(common::json_round_trip(&d), d);
    assert_eq!(d.vae_hidden, [750, 750]);
    assert_eq!(d.vae_latent_for(6), 12);
    assert_eq!(d.actor_hidden, [400, 300]);
    assert_eq!((d.phi, d.embedding, d.num_quantiles), (0.25, 16, 32));
    assert_eq!(
        (d.critic_lr, d.actor_lr, d.tau, d.policy_delay),
        (1e-3, 1e-4, 5e-3, 2)
    );
    assert_eq!(d.batch_real + d.batch_synthetic, 128);
    assert_eq!(d.risk, RiskMeasure::Cvar { alpha: 0.7 });
    let partial: LodacOConfig = serde_json::from_value(serde_json::json!({
        "risk": {"kind": "wang", "eta": -0.75},
        "vae_latent": 3
    }))
    .expect("partial section");
    assert_eq!(partial.vae_latent_for(6), 3);
    assert_eq!(partial.num_policy_quantiles, 8);
}
