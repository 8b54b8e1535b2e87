//! LODAC's agent on tiny latent problems built directly as buffers (`debug`-sized networks): the
//! learned return quantiles of a one-step problem, risk-averse vs risk-neutral action choice in a
//! two-action bandit, CQL keeping out-of-data actions below data actions, the CVaR objective against
//! `lodac_core::risk`, the Lagrange direction, determinism and an exact resume from a checkpoint.

use crate::common;
use std::path::PathBuf;

use lodac_algos::lodac::{
    Backup, CqlPushUp, FractionKind, Fractions, LodacConfig, LodacLearner, actor_objective,
    cql_gap, imitation_objective, lagrange_loss, quantile_fractions, risk_weights,
};
use lodac_algos::{LatentAgent, Metric, ReplayBuffer};
use lodac_core::SeedTree;
use lodac_core::risk::{RiskMeasure, normal_quantile};
use lodac_nn::{
    CheckpointReader, CheckpointWriter, Device, HostTensor, Tensor, TensorData, default_device,
};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;

/// The two latent states of the test problems (F = 2).
const STATES: [[f32; 2]; 2] = [[0.5, -0.5], [-0.3, 0.8]];

fn learner(config: &LodacConfig, seed: u64) -> LodacLearner {
    let _g = common::rng_lock();
    LodacLearner::new(
        config,
        2,
        1,
        &SeedTree::new(seed).child("lodac"),
        &default_device(),
    )
    .expect("valid config")
}

/// Small networks, fast rates, no CQL (the quantile and risk tests check the critic and actor alone).
fn debug_config() -> LodacConfig {
    LodacConfig {
        critic_hidden: 32,
        embedding: 16,
        num_quantiles: 16,
        num_target_quantiles: 16,
        actor_hidden: vec![32, 32],
        critic_lr: 1e-3,
        actor_lr: 1e-3,
        alpha_lr: 1e-3,
        initial_alpha: 0.1,
        cql_weight: 0.0,
        batch_real: 32,
        batch_synthetic: 32,
        ..LodacConfig::default()
    }
}

/// `n` one-step (terminal) transitions at the two states, action from `action`, reward from `reward`.
fn one_step_buffer(
    n: usize,
    rng: &mut ChaCha8Rng,
    action: impl Fn(&mut ChaCha8Rng) -> f32,
    reward: impl Fn(f32, &mut ChaCha8Rng) -> f32,
) -> ReplayBuffer {
    let mut b = ReplayBuffer::new(2, 1, n);
    for i in 0..n {
        let z = STATES[i % 2];
        let a = action(rng);
        let r = reward(a, rng);
        b.push(&z, &[a], r, &z, true);
    }
    b
}

fn train(
    agent: &mut LodacLearner,
    buffer: &ReplayBuffer,
    updates: usize,
    seed: u64,
) -> Vec<Metric> {
    train_on(agent, buffer, buffer, updates, seed)
}

/// [`train`] with the `B_latent` rows from `real` and the `B_synthetic` rows from `synthetic`.
fn train_on(
    agent: &mut LodacLearner,
    real: &ReplayBuffer,
    synthetic: &ReplayBuffer,
    updates: usize,
    seed: u64,
) -> Vec<Metric> {
    let mut rng = SeedTree::new(seed).child("batches").rng();
    let (nr, ns) = agent.batch_sizes();
    let mut last = Vec::new();
    for _ in 0..updates {
        let real = real.sample(nr, &mut rng);
        let synthetic = synthetic.sample(ns, &mut rng);
        last = agent.update(&real, &synthetic);
    }
    for (tag, v) in &last {
        assert!(v.is_finite(), "{tag} = {v}");
    }
    last
}

fn metric(m: &[Metric], tag: &str) -> f32 {
    m.iter()
        .find(|(t, _)| *t == tag)
        .map(|(_, v)| *v)
        .expect(tag)
}

fn states_flat() -> Vec<f32> {
    STATES.iter().flatten().copied().collect()
}

#[test]
fn learns_the_quantiles_of_a_one_step_return() {
    // r ~ U(-1, 3) whatever the action: F^{-1}(tau) = -1 + 4 tau.
    let mut rng = SeedTree::new(1).child("data").rng();
    let buffer = one_step_buffer(
        4096,
        &mut rng,
        |r| r.random::<f32>() * 2.0 - 1.0,
        |_, r| r.random::<f32>() * 4.0 - 1.0,
    );
    // kappa well below the spread of r: with kappa = 1 the minimiser of eq. 4 is pulled towards the
    // median (for U(-1, 3) the tau = 0.1 fixed point is -0.2, not -0.6), a property of the Huber
    // loss, not of the learner.
    let config = LodacConfig {
        kappa: 0.05,
        ..debug_config()
    };
    let mut agent = learner(&config, 1);
    train(&mut agent, &buffer, 600, 1);
    let taus = [0.1f32, 0.25, 0.5, 0.75, 0.9];
    // Both states, three actions each: [2, 2, 3, 5].
    let actions = [-0.6f32, 0.0, 0.6, -0.6, 0.0, 0.6];
    let q = agent.quantiles(&states_flat(), 2, &actions, &taus);
    let worst = q
        .iter()
        .enumerate()
        .map(|(i, v)| (v - (-1.0 + 4.0 * taus[i % taus.len()])).abs())
        .fold(0.0f32, f32::max);
    eprintln!("one-step quantiles: largest error {worst}");
    for (i, v) in q.iter().enumerate() {
        let want = -1.0 + 4.0 * taus[i % taus.len()];
        assert!(
            (v - want).abs() < 0.3,
            "quantile #{i} at tau {}: {v} vs true {want} (all: {q:?})",
            taus[i % taus.len()]
        );
    }
}

/// `a > 0` risky: 1.5 w.p. 0.8, -3 w.p. 0.2 (mean 0.6, CVaR_0.7 = -1.5); `a <= 0` safe: 0.2.
fn bandit_buffer() -> ReplayBuffer {
    let mut rng = SeedTree::new(2).child("data").rng();
    one_step_buffer(
        4096,
        &mut rng,
        |r| r.random::<f32>() * 2.0 - 1.0,
        |a, r| {
            if a > 0.0 {
                if r.random::<f32>() < 0.8 { 1.5 } else { -3.0 }
            } else {
                0.2
            }
        },
    )
}

#[test]
fn cvar_actor_picks_the_safe_action_and_the_neutral_actor_the_risky_one() {
    let buffer = bandit_buffer();
    for (risk, safe) in [
        (RiskMeasure::Cvar { alpha: 0.7 }, true),
        (RiskMeasure::Neutral, false),
    ] {
        let config = LodacConfig {
            risk,
            ..debug_config()
        };
        let mut agent = learner(&config, 2);
        let m = train(&mut agent, &buffer, 800, 2);
        let actions = agent.mean_action(&states_flat(), 2);
        eprintln!("bandit {risk:?}: mean actions {actions:?}");
        for a in &actions {
            let ok = if safe { *a < -0.2 } else { *a > 0.2 };
            assert!(
                ok,
                "{risk:?}: mean actions {actions:?} (risk value {}), expected {}",
                metric(&m, "risk_value"),
                if safe {
                    "safe (< -0.3)"
                } else {
                    "risky (> 0.3)"
                }
            );
        }
    }
}

/// TD3+BC's loss by hand: `objective = -mean(rho)` with `rho = [1, -3]` (so `mean |rho| = 2` and
/// `lambda = alpha / 2`), one `B_latent` row `a~ = [0.5, -0.5]` against the data's `[0, 0.5]`.
#[test]
fn imitation_objective_matches_td3_bc_by_hand_and_its_scale_passes_no_gradient() {
    let device = default_device();
    let rho = Tensor::<1>::from_floats([1.0f32, -3.0], &device).require_grad();
    let actions = Tensor::<2>::from_floats([[0.5f32, -0.5]], &device).require_grad();
    let data = Tensor::<2>::from_floats([[0.0f32, 0.5]], &device);
    let objective = rho.clone().mean().neg();
    let (loss, mse) = imitation_objective(objective, rho.clone(), actions.clone(), data, 2.5);
    // mse = (0.5^2 + 1^2) / 2 = 0.625; loss = 2.5 / 2 * (-(1 - 3) / 2) + 0.625 = 1.25 + 0.625.
    assert!((host(mse)[0] - 0.625).abs() < 1e-6);
    assert!((host(loss.clone())[0] - 1.875).abs() < 1e-6);
    let grads = loss.backward();
    // d/d rho_b = -lambda / B = -0.625 each: the detached scale adds nothing (it would add
    // -objective * alpha sign(rho_b) / (B mean|rho|^2) = +-0.3125 otherwise).
    let g_rho = host(rho.grad(&grads).expect("rho grad"));
    assert!(g_rho.iter().all(|g| (g + 0.625).abs() < 1e-6), "{g_rho:?}");
    // d/d a~ = 2 (a~ - a) / (R |A|) = [0.5, -1].
    let g_a = host(actions.grad(&grads).expect("action grad"));
    assert!(
        (g_a[0] - 0.5).abs() < 1e-6 && (g_a[1] + 1.0).abs() < 1e-6,
        "{g_a:?}"
    );
}

/// In the bandit whose risky action a risk-neutral actor prefers, with `B_latent` rows that all act
/// -0.5: a strong imitation term (small `bc_alpha`) holds the actor at the data's action, a weak one
/// (large `bc_alpha`) leaves the choice to the critic, and without the key no imitation metric is
/// logged.
#[test]
fn imitation_term_holds_the_actor_at_the_data_action_in_proportion_to_its_weight() {
    let synthetic = bandit_buffer();
    let mut rng = SeedTree::new(3).child("data").rng();
    let real = one_step_buffer(4096, &mut rng, |_| -0.5, |_, _| 0.2);
    for (bc_alpha, near_data) in [(Some(0.05), true), (Some(100.0), false), (None, false)] {
        let config = LodacConfig {
            risk: RiskMeasure::Neutral,
            bc_alpha,
            ..debug_config()
        };
        let mut agent = learner(&config, 2);
        let m = train_on(&mut agent, &real, &synthetic, 800, 2);
        let actions = agent.mean_action(&states_flat(), 2);
        eprintln!("bc_alpha {bc_alpha:?}: mean actions {actions:?}");
        for a in &actions {
            let ok = if near_data {
                (a + 0.5).abs() < 0.15
            } else {
                *a > 0.2
            };
            assert!(ok, "bc_alpha {bc_alpha:?}: mean actions {actions:?}");
        }
        let logged = m.iter().any(|(t, _)| *t == "actor_imitation_mse");
        assert_eq!(logged, bc_alpha.is_some(), "bc_alpha {bc_alpha:?}: {m:?}");
    }
}

/// A self-loop at each state (`z' = z`, never terminal) with reward 1 and a random action.
fn self_loop_buffer(n: usize) -> ReplayBuffer {
    let mut rng = SeedTree::new(5).child("data").rng();
    let mut b = ReplayBuffer::new(2, 1, n);
    for i in 0..n {
        let z = STATES[i % 2];
        b.push(&z, &[rng.random::<f32>() * 2.0 - 1.0], 1.0, &z, false);
    }
    b
}

#[test]
fn plain_backup_learns_the_return_alone_and_soft_adds_the_entropy_bonus() {
    // Reward 1 forever, gamma 0.5: every return quantile is 1 / (1 - 0.5) = 2 (the paper's delta).
    // The soft target adds -beta log pi(a'|z') per step; with beta = 1 fixed the actor spreads out
    // (log pi < 0 on [-1, 1]), so the soft values sit above 2.
    let buffer = self_loop_buffer(1024);
    let mean_q = |backup: Backup| -> f32 {
        let config = LodacConfig {
            backup,
            gamma: 0.5,
            tau: 0.05, // a target that keeps up within the 600 updates
            kappa: 0.05,
            autotune_alpha: false,
            initial_alpha: 1.0,
            ..debug_config()
        };
        let mut agent = learner(&config, 5);
        train(&mut agent, &buffer, 600, 5);
        let taus: Vec<f32> = (0..8).map(|i| (i as f32 + 0.5) / 8.0).collect();
        let actions = [-0.5f32, 0.0, 0.5, -0.5, 0.0, 0.5];
        let q = agent.quantiles(&states_flat(), 2, &actions, &taus);
        q.iter().sum::<f32>() / q.len() as f32
    };
    let (plain, soft) = (mean_q(Backup::Plain), mean_q(Backup::Soft));
    eprintln!("self-loop, reward 1, gamma 0.5: mean Z plain {plain}, soft {soft}");
    assert!(
        (plain - 2.0).abs() < 0.1,
        "plain backup: mean Z {plain}, expected 2"
    );
    assert!(
        soft > plain + 0.5,
        "soft backup: mean Z {soft} not above the plain {plain} by the entropy bonus"
    );
}

#[test]
fn cql_keeps_out_of_data_actions_below_data_actions() {
    // Data actions only in [-0.2, 0.2], reward 1.
    let mut rng = SeedTree::new(3).child("data").rng();
    let buffer = one_step_buffer(
        2048,
        &mut rng,
        |r| r.random::<f32>() * 0.4 - 0.2,
        |_, _| 1.0,
    );
    let config = LodacConfig {
        cql_weight: 10.0,
        ..debug_config()
    };
    let mut agent = learner(&config, 3);
    let first = train(&mut agent, &buffer, 1, 3);
    let m = train(&mut agent, &buffer, 300, 4);
    let taus: Vec<f32> = (0..8).map(|i| (i as f32 + 0.5) / 8.0).collect();
    let mean_q = |acts: &[f32]| -> f32 {
        let per_state: Vec<f32> = (0..2).flat_map(|_| acts.iter().copied()).collect();
        let q = agent.quantiles(&states_flat(), 2, &per_state, &taus);
        q.iter().sum::<f32>() / q.len() as f32
    };
    let q_data = mean_q(&[-0.15, 0.0, 0.15]);
    let q_ood = mean_q(&[-1.0, -0.8, 0.8, 1.0]);
    eprintln!(
        "CQL: mean Q data {q_data}, out of data {q_ood}, alpha' {}",
        metric(&m, "cql_alpha")
    );
    assert!(
        q_ood < q_data - 0.5,
        "CQL: mean Q out of data {q_ood} not below data {q_data} - 0.5 (gap {})",
        metric(&m, "cql_gap")
    );
    // The scaled gap stays above the threshold here (10 * gap > 10), so alpha' grows.
    assert!(
        metric(&m, "cql_alpha") > metric(&first, "cql_alpha"),
        "alpha' {} did not grow from {}",
        metric(&m, "cql_alpha"),
        metric(&first, "cql_alpha")
    );
}

/// Mean quantile value of `agent` at state `z` over `actions` (8 evenly spaced fractions).
fn mean_q_at(agent: &LodacLearner, z: [f32; 2], actions: &[f32]) -> f32 {
    let taus: Vec<f32> = (0..8).map(|i| (i as f32 + 0.5) / 8.0).collect();
    let q = agent.quantiles(&z, 1, actions, &taus);
    q.iter().sum::<f32>() / q.len() as f32
}

#[test]
fn cql_gap_does_not_move_when_every_value_moves_by_a_constant() {
    // The penalty must rank actions, not set the level of Z: with a push-up over only some rows (the
    // B_latent half), a gap that moved with the level pushed every value down without bound (the
    // session-7 walker runs fell to Q = -315 that way).
    let device = default_device();
    let (k, b, l, n) = (2, 6, 4, 3);
    let values = |len: usize, offset: f32| -> Vec<f32> {
        (0..len)
            .map(|i| (i as f32 * 0.37).sin() * 2.0 + offset)
            .collect()
    };
    let log_density = Tensor::<2>::from_data(TensorData::new(values(b * l, 0.0), [b, l]), &device);
    for rows in [b, 2] {
        let gap_at = |shift: f32| -> f32 {
            let q_cql = Tensor::<3>::from_data(
                TensorData::new(values(k * b * l, shift), [k, b, l]),
                &device,
            );
            let q_up = Tensor::<3>::from_data(
                TensorData::new(values(k * rows * n, shift + 1.0), [k, rows, n]),
                &device,
            );
            HostTensor::from_tensor(cql_gap(q_cql, log_density.clone(), q_up)).data[0]
        };
        let (base, shifted) = (gap_at(0.0), gap_at(-300.0));
        assert!(
            (base - shifted).abs() < 1e-3,
            "push-up over {rows} of {b} rows: gap {base} at the base level, {shifted} 300 lower"
        );
    }
}

#[test]
fn cql_push_up_real_is_conservative_on_synthetic_states_and_batch_is_not() {
    // B_latent at state 0, B_synthetic at state 1 (a state only the model visits), the same actions
    // in [-0.2, 0.2] and reward 1 in both. With push-up on every row (eq. 8 as written) the synthetic
    // rows count as data, so both states end up alike; with push-up on the real rows only (COMBO),
    // state 1 is only pushed down and state 0 pushed up on balance.
    let make = |state: [f32; 2], seed: u64| {
        let mut rng = SeedTree::new(seed).child("data").rng();
        let mut b = ReplayBuffer::new(2, 1, 1024);
        for _ in 0..1024 {
            let a = rng.random::<f32>() * 0.4 - 0.2;
            b.push(&state, &[a], 1.0, &state, true);
        }
        b
    };
    let (real, synthetic) = (make(STATES[0], 5), make(STATES[1], 6));
    let run = |push_up: CqlPushUp| {
        let config = LodacConfig {
            cql_weight: 5.0,
            cql_lagrange: false,
            cql_push_up: push_up,
            ..debug_config()
        };
        let mut agent = learner(&config, 5);
        let mut rng = SeedTree::new(7).child("batches").rng();
        for _ in 0..300 {
            let (r, s) = (real.sample(32, &mut rng), synthetic.sample(32, &mut rng));
            agent.update(&r, &s);
        }
        let acts = [-0.15, 0.0, 0.15];
        (
            mean_q_at(&agent, STATES[0], &acts),
            mean_q_at(&agent, STATES[1], &acts),
        )
    };
    let (batch_real, batch_synth) = run(CqlPushUp::Batch);
    let (real_real, real_synth) = run(CqlPushUp::Real);
    eprintln!(
        "push-up batch: Q real {batch_real}, synthetic {batch_synth}; push-up real: Q real {real_real}, synthetic {real_synth}"
    );
    assert!(
        (batch_real - batch_synth).abs() < 0.3,
        "push-up batch: Q at the real state {batch_real} and the synthetic one {batch_synth} differ"
    );
    assert!(
        real_synth < real_real - 0.5,
        "push-up real: Q at the synthetic state {real_synth} not below the real one {real_real} - 0.5"
    );
    // The penalty moves no level on balance: what it takes from the synthetic state it gives to the
    // real one (COMBO's regulariser overestimates on the data, ANCHORS.md section 5), so the mean of
    // the two stays near the true value 1 while they are pushed apart.
    assert!(
        real_real > 1.0,
        "push-up real: Q at the real state {real_real} was pushed below its value 1"
    );
    let level = 0.5 * (real_real + real_synth);
    assert!(
        (level - 1.0).abs() < 1.0,
        "push-up real: the mean of Q at both states {level} moved away from the true value 1"
    );
}

#[test]
fn lagrange_step_raises_alpha_prime_above_the_threshold_and_lowers_it_below() {
    let device = default_device();
    for (gap, grows) in [(1.5f32, true), (0.5, false)] {
        let log_alpha = Tensor::<1>::from_floats([0.0f32], &device).require_grad();
        let gap = Tensor::<1>::from_floats([gap, gap], &device);
        let loss = lagrange_loss(log_alpha.clone(), gap, 10.0, 10.0, 1e6);
        let g = HostTensor::from_tensor(log_alpha.grad(&loss.backward()).expect("grad")).data[0];
        // Gradient descent moves log alpha' by -lr * g.
        assert_eq!(g < 0.0, grows, "gradient {g}");
    }
}

fn host<const D: usize>(x: Tensor<D>) -> Vec<f32> {
    HostTensor::from_tensor(x).data
}

/// `sum_i w(tau_hat_i) p_i Z_i` of one row through [`actor_objective`] (beta = 0).
fn risk_of_row(risk: RiskMeasure, fr: &Fractions, values: &[f32]) -> f32 {
    let device = Device::flex();
    let n = values.len();
    let rw = risk_weights(&risk, None, fr);
    let q = Tensor::<3>::from_data(TensorData::new(values.to_vec(), [1, 1, n]), &device);
    let (_, rho) = actor_objective(
        q,
        Tensor::from_data(TensorData::new(rw, [1, n]), &device),
        Tensor::<2>::zeros([1, 1], &device),
        Tensor::<1>::zeros([1], &device),
    );
    host(rho)[0]
}

#[test]
fn cvar_actor_objective_agrees_with_lodac_core_risk() {
    let cvar = RiskMeasure::Cvar { alpha: 0.7 };
    // Midpoint fractions with 1 - alpha on a cell boundary: exactly the piecewise-constant CVaR.
    let n = 10;
    let mid = Fractions {
        rows: 1,
        n,
        tau_hat: (0..n).map(|i| (i as f32 + 0.5) / n as f32).collect(),
        weights: vec![1.0 / n as f32; n],
    };
    let values: Vec<f32> = (0..n)
        .map(|i| (i as f32 * 0.7).sin() * 3.0 + i as f32)
        .collect();
    let want = cvar
        .of_midpoint_quantiles(&values.iter().map(|&v| f64::from(v)).collect::<Vec<_>>())
        .expect("cvar");
    let got = risk_of_row(cvar, &mid, &values);
    assert!((f64::from(got) - want).abs() < 1e-5, "{got} vs {want}");

    // CODAC's random partition, N = 512, quantiles of N(1, 2^2): the analytic lower-tail CVaR is
    // mu - sigma phi(Phi^{-1}(0.3)) / 0.3.
    let mut rng = SeedTree::new(5).child("fr").rng();
    let fr = quantile_fractions(FractionKind::RandomPartition, 1, 512, &mut rng);
    let values: Vec<f32> = fr
        .tau_hat
        .iter()
        .map(|&t| (1.0 + 2.0 * normal_quantile(f64::from(t))) as f32)
        .collect();
    let x = normal_quantile(0.3);
    let exact = 1.0 - 2.0 * (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt() / 0.3;
    let taus: Vec<f64> = fr.tau_hat.iter().map(|&t| f64::from(t)).collect();
    let vals: Vec<f64> = values.iter().map(|&v| f64::from(v)).collect();
    let core = cvar.of_quantiles(&vals, &taus).expect("cvar");
    let got = f64::from(risk_of_row(cvar, &fr, &values));
    assert!(
        (got - exact).abs() < 0.02,
        "objective {got} vs exact CVaR {exact}"
    );
    assert!(
        (got - core).abs() < 0.02,
        "objective {got} vs lodac_core {core}"
    );
}

/// Defaults but `debug` sizes, CQL on with all three action groups, so every path is exercised.
fn full_config() -> LodacConfig {
    LodacConfig {
        critic_hidden: 16,
        embedding: 8,
        actor_hidden: vec![16],
        num_quantiles: 8,
        num_target_quantiles: 6,
        cql_uniform_actions: 3,
        cql_policy_actions: 2,
        cql_next_policy_actions: 2,
        batch_real: 16,
        batch_synthetic: 16,
        ..LodacConfig::default()
    }
}

fn multi_step_buffer() -> ReplayBuffer {
    let mut rng = SeedTree::new(6).child("data").rng();
    let mut b = ReplayBuffer::new(2, 1, 256);
    for i in 0..256 {
        let z = [rng.random::<f32>(), rng.random::<f32>()];
        let z2 = [rng.random::<f32>(), rng.random::<f32>()];
        b.push(
            &z,
            &[rng.random::<f32>() * 2.0 - 1.0],
            z[0] - z[1],
            &z2,
            i % 7 == 0,
        );
    }
    b
}

#[test]
fn same_seed_same_metrics_and_a_resumed_run_equals_an_uninterrupted_one() {
    let config = full_config();
    let buffer = multi_step_buffer();
    let mut a = learner(&config, 7);
    let mut b = learner(&config, 7);
    let ma = train(&mut a, &buffer, 3, 8);
    let mb = train(&mut b, &buffer, 3, 8);
    assert_eq!(ma, mb);
    assert_eq!(a.act(&states_flat(), 2), b.act(&states_flat(), 2));

    // Save `a`, load into a learner built from another seed, continue both.
    let mut w = CheckpointWriter::new(a.updates(), serde_json::json!({"test": true}));
    a.add_to_checkpoint(&mut w);
    let bytes = w.to_bytes().expect("checkpoint bytes");
    let r =
        CheckpointReader::from_bytes(PathBuf::from("memory.safetensors"), &bytes).expect("read");
    let mut c = learner(&config, 99);
    assert_ne!(
        c.mean_action(&states_flat(), 2),
        a.mean_action(&states_flat(), 2)
    );
    c.load_from_checkpoint(&r).expect("load");
    assert_eq!(c.updates(), 3);
    assert_eq!(c.rng_word_pos(), a.rng_word_pos());
    let ma = train(&mut a, &buffer, 3, 9);
    let mc = train(&mut c, &buffer, 3, 9);
    assert_eq!(ma, mc);
    assert_eq!(a.act(&states_flat(), 2), c.act(&states_flat(), 2));
    assert_eq!(
        a.mean_action(&states_flat(), 2),
        c.mean_action(&states_flat(), 2)
    );
    assert_eq!(c.updates(), 6);
    for tag in [
        "critic_loss",
        "cql_gap",
        "cql_penalty",
        "cql_alpha",
        "actor_loss",
        "entropy",
        "temperature",
        "q_mean",
        "q_spread",
        "risk_value",
        "critic_grad_norm",
        "actor_grad_norm",
    ] {
        assert!(metric(&mc, tag).is_finite(), "{tag}");
    }
    assert!(metric(&mc, "cql_gap") != 0.0 && metric(&mc, "critic_grad_norm") > 0.0);
}

#[test]
fn invalid_settings_are_rejected_by_name() {
    let bad = LodacConfig {
        num_quantiles: 0,
        ..LodacConfig::default()
    };
    let err = LodacLearner::new(&bad, 2, 1, &SeedTree::new(0), &default_device())
        .err()
        .expect("rejected");
    assert!(err.contains("lodac.num_quantiles"), "{err}");
    let bad = LodacConfig {
        risk: RiskMeasure::Cvar { alpha: 1.0 },
        ..LodacConfig::default()
    };
    assert!(bad.validate().expect_err("alpha 1").contains("lodac.risk"));
    for bc_alpha in [0.0, -1.0, f64::NAN] {
        let bad = LodacConfig {
            bc_alpha: Some(bc_alpha),
            ..LodacConfig::default()
        };
        let err = bad.validate().expect_err("bc_alpha");
        assert!(err.contains("lodac.bc_alpha"), "{err}");
    }
    for penalty_lambda in [-1.0, f32::NAN, 2000.0] {
        let bad = LodacConfig {
            penalty_lambda,
            ..LodacConfig::default()
        };
        let err = bad.validate().expect_err("penalty_lambda");
        assert!(err.contains("lodac.penalty_lambda"), "{err}");
    }
    let toml_like = serde_json::json!({"lodac_typo": 1});
    assert!(serde_json::from_value::<LodacConfig>(toml_like).is_err());
}

#[test]
fn config_defaults_round_trip_and_partial_sections_fill_in_defaults() {
    let d = LodacConfig::default();
    assert_eq!(d.validate(), Ok(()));
    assert_eq!(common::json_round_trip(&d), d);
    let partial: LodacConfig = serde_json::from_value(serde_json::json!({
        "risk": {"kind": "wang", "eta": -0.75},
        "fractions": "uniform",
        "cql_next_policy_actions": 0
    }))
    .expect("partial section");
    assert_eq!(partial.risk, RiskMeasure::Wang { eta: -0.75 });
    assert_eq!(partial.fractions, FractionKind::Uniform);
    assert_eq!(partial.cql_actions(), 20);
    assert_eq!(partial.num_quantiles, 32);
    assert_eq!(d.risk, RiskMeasure::Cvar { alpha: 0.7 });
    assert_eq!((d.batch_real, d.batch_synthetic), (128, 128));
    // The imitation term came after the first runs: omitted, it is not written, so their stage
    // addresses (the hash of the written section) stay as they were.
    let written = serde_json::to_value(&d).expect("serialise");
    assert!(written.get("bc_alpha").is_none(), "{written}");
    let with = LodacConfig {
        bc_alpha: Some(2.5),
        ..d
    };
    assert_eq!(common::json_round_trip(&with).bc_alpha, Some(2.5));
    // So did the reward penalty: at its default 0 it is not written either.
    assert!(written.get("penalty_lambda").is_none(), "{written}");
    let with = LodacConfig {
        penalty_lambda: 5.0,
        ..LodacConfig::default()
    };
    assert_eq!(common::json_round_trip(&with).penalty_lambda, 5.0);
}

/// `lodac.penalty_lambda` reaches the Algorithm 1 driver for LODAC and its neutral twin (the value the
/// registry hands back is what `push_rollout` subtracts), and only LOMPO's own lambda for LOMPO.
#[test]
fn registry_hands_the_lodac_reward_penalty_to_the_driver() {
    use lodac_algos::combo::ComboConfig;
    use lodac_algos::lodac_o::LodacOConfig;
    use lodac_algos::lompo::LompoConfig;
    use lodac_algos::registry::{Algo, AlgoConfigs};
    let lodac = LodacConfig {
        penalty_lambda: 2.5,
        ..LodacConfig::default()
    };
    let (lompo, combo, lodac_o) = (
        LompoConfig::default(),
        ComboConfig::default(),
        LodacOConfig::default(),
    );
    let configs = AlgoConfigs {
        lodac: &lodac,
        lompo: &lompo,
        combo: &combo,
        lodac_o: &lodac_o,
    };
    let _g = common::rng_lock();
    let lambda = |configs: &AlgoConfigs, algo| {
        let built = configs.build(algo, (4, 2), &SeedTree::new(0), &default_device());
        built.map(|(_, lambda)| lambda).expect("built")
    };
    assert_eq!(lambda(&configs, Algo::Lodac), 2.5);
    assert_eq!(lambda(&configs, Algo::LodacNeutral), 2.5);
    assert_eq!(lambda(&configs, Algo::Lompo), lompo.penalty_lambda);
    assert_eq!(lambda(&configs, Algo::Combo), 0.0);
    let plain = AlgoConfigs {
        lodac: &LodacConfig::default(),
        ..configs
    };
    assert_eq!(lambda(&plain, Algo::Lodac), 0.0);
}
