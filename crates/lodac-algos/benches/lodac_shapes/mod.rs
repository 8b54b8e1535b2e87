//! The LODAC benches' shapes and batches (`benches/lodac.rs` documents the shapes), shared with
//! `benches/update_drift.rs`.

use lodac_algos::HostBatch;
use lodac_algos::lodac::{CqlPushUp, LodacConfig};
use lodac_core::SeedTree;
use rand::RngExt;

/// `n` rows of uniform [-1, 1) features, actions and rewards (no terminals), from `seed`.
pub fn batch(feat: usize, act: usize, n: usize, seed: u64) -> HostBatch {
    let mut rng = SeedTree::new(seed).child("bench").rng();
    let mut v = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-1.0f32..1.0)).collect() };
    HostBatch {
        obs: v(n * feat),
        actions: v(n * act),
        rewards: v(n),
        next_obs: v(n * feat),
        terminals: vec![0.0; n],
    }
}

/// The config, feature and action dimensions of `preset` (`debug`, `cpu`, else `paper`).
pub fn shapes(preset: &str) -> (LodacConfig, usize, usize) {
    match preset {
        "debug" => (
            LodacConfig {
                critic_hidden: 32,
                actor_hidden: vec![32, 32],
                batch_real: 32,
                batch_synthetic: 32,
                ..LodacConfig::default()
            },
            24,
            2,
        ),
        "cpu" => (
            LodacConfig {
                critic_hidden: 128,
                num_quantiles: 16,
                num_target_quantiles: 16,
                autotune_alpha: false,
                initial_alpha: 0.2,
                cql_push_up: CqlPushUp::Real,
                ..LodacConfig::default()
            },
            160,
            6,
        ),
        _ => (LodacConfig::default(), 320, 6),
    }
}
