//! The world-model probes (`lodac_algos::probe`) against independent computations: the action probe's
//! alignment (the recorded action's first imagined GRU step is the posterior's own), the position
//! probe's reconstructions (the same as `open_loop`'s posterior part), behaviour cloning on features
//! that do and do not determine the action, and the evaluation path replaying a dataset episode.

use crate::common;

use lodac_algos::offline::{evaluate_policy, latent_buffer};
use lodac_algos::probe::{
    BcConfig, ProbeActions, action_sensitivity, behaviour_cloning, position_errors,
};
use lodac_algos::world_model::{WmBatch, open_loop};
use lodac_algos::{HostBatch, ReplayBuffer};
use lodac_core::SeedTree;
use lodac_nn::default_device;
use rand::RngExt;

#[test]
fn action_probe_is_aligned_and_sees_what_actions_change() {
    let data = common::random_action_dataset(60);
    let model = common::debug_world_model();
    let device = default_device();
    let seeds = SeedTree::new(3);
    let p = action_sensitivity(&model, data.episodes(), 5, 64, 3, &seeds, &device).expect("probe");
    assert_eq!((p.starts, p.horizon, p.rows.len()), (64, 3, 9));
    let again =
        action_sensitivity(&model, data.episodes(), 5, 64, 3, &seeds, &device).expect("probe");
    assert_eq!(p, again, "same seed, same probe");
    let rec = p.row(ProbeActions::Recorded, 1).expect("row");
    // The posterior's GRU step from row t took action[t + 1], as the recorded rollout's first step:
    // their deterministic parts agree (a misaligned action would not).
    assert!(
        rec.dist_posterior_deter < 1e-4,
        "recorded k=1 deter distance {}",
        rec.dist_posterior_deter
    );
    assert_eq!(rec.dist_recorded, 0.0);
    for choice in [ProbeActions::Random, ProbeActions::Negated] {
        let r = p.row(choice, 1).expect("row");
        assert!(
            r.dist_posterior_deter > 1e-3 && r.dist_recorded > 1e-3,
            "{choice:?}: an untrained model's GRU still reacts to its actions: {r:?}"
        );
        // Same starts, same data rewards for every action choice.
        assert_eq!(r.reward_data, rec.reward_data);
    }
    assert!(p.pair_distance > 0.0 && p.step_distance > 0.0);
    assert!(action_sensitivity(&model, data.episodes(), 5, 8, 40, &seeds, &device).is_err());
}

#[test]
fn position_probe_matches_the_posterior_reconstructions_of_open_loop() {
    let data = common::random_action_dataset(24);
    let model = common::debug_world_model();
    let device = default_device();
    let seeds = SeedTree::new(6);
    let p = position_errors(&model, data.episodes(), 1, 4, &seeds, &device).expect("probe");
    let e = &data.episodes()[0];
    let t = e.len();
    assert_eq!(p.bins.iter().map(|b| b.rows).sum::<usize>(), t);
    assert_eq!(p.bins.len(), t.div_ceil(4));
    // Independent: open_loop with the whole episode but its last row as context draws the same
    // posterior noise (episode 0's stream) and decodes the same features.
    let batch = WmBatch::from(e);
    let mut rng = seeds.child("posterior").index(0).rng();
    let ol = open_loop(&model, &batch, t - 1, &mut rng, &device);
    let frame = e.height * e.width * 3;
    let mse = |row: usize| -> f64 {
        let at = row * frame..(row + 1) * frame;
        ol.truth[at.clone()]
            .iter()
            .zip(&ol.model[at])
            .map(|(&x, &y)| ((f64::from(x) - f64::from(y)) / 255.0).powi(2))
            .sum::<f64>()
            / frame as f64
    };
    let first_bin: f64 = (0..4).map(mse).sum::<f64>() / 4.0;
    assert!(
        (p.bins[0].image_mse - first_bin).abs() < 1e-5,
        "{} vs {first_bin}",
        p.bins[0].image_mse
    );
    // Rewards: rows 1..4 of bin 0 against the reward head at open_loop's posterior features.
    let want: f64 = (1..4)
        .map(|r| (f64::from(ol.reward[r]) - f64::from(e.reward[r])).powi(2))
        .sum::<f64>()
        / 3.0;
    assert!((p.bins[0].reward_rmse - want.sqrt()).abs() < 1e-4);
}

/// A buffer of `n` random features in `[-1, 1]^8` and 2-d actions from `action(features, rng)`.
fn buffer(
    n: usize,
    action: impl Fn(&[f32], &mut rand::rngs::ChaCha8Rng) -> Vec<f32>,
) -> ReplayBuffer {
    let mut rng = SeedTree::new(11).rng();
    let mut b = ReplayBuffer::new(8, 2, n);
    for _ in 0..n {
        let z: Vec<f32> = (0..8).map(|_| rng.random_range(-1.0f32..=1.0)).collect();
        let a = action(&z, &mut rng);
        b.push(&z, &a, 0.0, &z, false);
    }
    b
}

#[test]
fn behaviour_cloning_learns_actions_the_features_determine_and_not_others() {
    let device = default_device();
    let config = BcConfig {
        hidden: vec![64, 64],
        updates: 600,
        batch: 128,
        lr: 3e-3,
    };
    // a = tanh(2 z0 - z3), tanh(z1 + z2): a function of the features.
    let determined = buffer(2000, |z, _| {
        vec![(2.0 * z[0] - z[3]).tanh(), (z[1] + z[2]).tanh()]
    });
    let (_, fit) = behaviour_cloning(&determined, &config, &mut SeedTree::new(1).rng(), &device);
    assert!(
        fit.held_out_mse < 0.15 * fit.mean_action_mse,
        "determined actions: {fit:?}"
    );
    // Independent noise: nothing to learn; held-out error stays near the constant policy's.
    let noise = buffer(2000, |_, rng| {
        (0..2).map(|_| rng.random_range(-0.9f32..=0.9)).collect()
    });
    let (_, fit) = behaviour_cloning(&noise, &config, &mut SeedTree::new(1).rng(), &device);
    assert!(
        fit.held_out_mse > 0.8 * fit.mean_action_mse,
        "noise actions: {fit:?}"
    );
    // Mean-action MSE of U(-0.9, 0.9): variance 0.27.
    assert!((fit.mean_action_mse - 0.27).abs() < 0.03, "{fit:?}");
}

#[test]
fn a_dataset_episode_replayed_through_the_evaluation_path_gives_its_b_latent_features() {
    let data = common::random_action_dataset(36);
    let model = common::debug_world_model();
    let device = default_device();
    let seeds = SeedTree::new(2).child("b_latent");
    let b_latent = latent_buffer(&model, &data, 4, &seeds, &device, |_| {});
    let rows: HostBatch = b_latent.rows();
    let f = model.rssm.deter_size() + model.rssm.stoch_size();
    // Episode 0: its B_latent posterior noise is `seeds.index(0)`, which is also the evaluation's
    // stream for the first (here the only) episode when it is given the same tree.
    let episode = &data.episodes()[0];
    let t = episode.len();
    let reset = SeedTree::new(4).index(0).seed_u64();
    let a = episode.action_dim;
    let mut feats: Vec<Vec<f32>> = Vec::new();
    let mut policy = |feat: &[f32], _n: usize| {
        // At observation c the recorded action is the one that led to row c + 1.
        feats.push(feat.to_vec());
        let row = feats.len().min(t - 1);
        episode.action[row * a..(row + 1) * a].to_vec()
    };
    let episodes = evaluate_policy(
        &model,
        &common::small_env(),
        &[reset],
        &seeds,
        &mut policy,
        &device,
    )
    .expect("eval");
    assert_eq!(episodes[0].length, t - 1, "same episode length");
    assert_eq!(feats.len(), t - 1);
    for (row, feat) in feats.iter().enumerate() {
        let ours = &rows.obs[row * f..(row + 1) * f];
        let max = ours
            .iter()
            .zip(feat)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(max < 1e-4, "row {row}: features differ by {max}");
    }
    // The replayed rewards are the dataset's clean rewards of the episode.
    let clean = &episode.reward_clean.as_ref().expect("clean")[1..];
    assert_eq!(episodes[0].rewards_clean.len(), t - 1);
    for (got, want) in episodes[0].rewards_clean.iter().zip(clean) {
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }
}
