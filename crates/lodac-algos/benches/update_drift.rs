//! Does an agent's update slow down as it runs? (`cargo bench -p lodac-algos --bench update_drift
//! -- [BLOCKS]`). Runs BLOCKS x 500 LODAC updates at the `debug` shapes of `benches/lodac.rs` (on one
//! fixed batch) and prints the mean time per update of each block of 500.
//!
//! The times must stay flat. A rise from block to block means autodiff graphs are leaking: a tracked
//! operation whose result nothing runs backward on (acting with the tracked policy, or `exp` of a
//! tracked log-scalar) leaves nodes in burn-autodiff 0.22.1's registry, and every later backward
//! sweeps them all. Session 14 measured 124, 161 and 307 ms per update in the first three blocks
//! before `LogScalar::alpha` detached its parameter before the `exp`, and 111, 107, 105, 105 after
//! (beside two training runs on the 2-core Xeon; docs/performance.md).

use std::time::Instant;

use lodac_algos::LatentAgent;
use lodac_algos::lodac::{CqlPushUp, LodacConfig, LodacLearner};
use lodac_core::SeedTree;
use lodac_nn::default_device;

mod lodac_shapes;

use lodac_shapes::{batch, shapes};

fn main() {
    // `cargo bench` passes `--bench`; the first other argument is the block count.
    let blocks: usize = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .map_or(6, |s| s.parse().expect("BLOCKS is a number"));
    // The `debug` shapes with the walker `cpu` preset's fixed temperature and push-up rows.
    let (debug, feat, act) = shapes("debug");
    let config = LodacConfig {
        autotune_alpha: false,
        initial_alpha: 0.2,
        cql_push_up: CqlPushUp::Real,
        ..debug
    };
    let device = default_device();
    let mut agent =
        LodacLearner::new(&config, feat, act, &SeedTree::new(0), &device).expect("valid config");
    let real = batch(feat, act, config.batch_real, 1);
    let synthetic = batch(feat, act, config.batch_synthetic, 2);
    for block in 0..blocks {
        let started = Instant::now();
        for _ in 0..500 {
            agent.update(&real, &synthetic);
        }
        let ms = started.elapsed().as_secs_f64() * 1000.0 / 500.0;
        println!("block {block}: {ms:.2} ms per update");
    }
}
