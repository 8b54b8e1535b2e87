//! LODAC update throughput (`cargo bench -p lodac-algos --bench lodac`). One iteration is one full
//! [`LatentAgent::update`]: concatenation and upload of 2 x B/2 latent rows, critic step (target
//! quantiles at `pi(z')`, quantile Huber loss over N x N' pairs, CQL over 30 actions per state at one
//! fraction, Lagrange step), actor step, temperature step, Polyak update, and reading the metrics back.
//! divan's "item/s" column reads as updates per second. Shapes (`bench/peer/lodac_agent.py` has the
//! same):
//!
//! - `debug`: F = 24 (the debug world model's 16 deter + 8 stoch), |A| = 2 (point_mass_risky), critic
//!   hidden 32, actor 2 x 32, E = 64, N = N' = 32, batch 32 + 32.
//! - `cpu`: the walker `cpu` preset (configs/presets): F = 160 (128 deter + 32 stoch), |A| = 6, critic
//!   hidden 128, actor 2 x 256, E = 64, N = N' = 16, batch 128 + 128, fixed temperature 0.2, CQL push-up
//!   on the real rows.
//! - `paper`: F = 320 (256 deter + 64 stoch), |A| = 6 (walker_walk), hidden 256, actor 2 x 256, E = 64,
//!   N = N' = 32, batch 128 + 128 (the [`LodacConfig`] defaults).

use divan::Bencher;
use divan::counter::ItemsCount;
use lodac_algos::LatentAgent;
use lodac_algos::lodac::LodacLearner;
use lodac_core::SeedTree;
use lodac_nn::default_device;

mod lodac_shapes;

use lodac_shapes::{batch, shapes};

fn main() {
    divan::main();
}

#[divan::bench(args = ["debug", "cpu", "paper"], sample_count = 5, sample_size = 4)]
fn lodac_update(bencher: Bencher, preset: &str) {
    let (config, feat, act) = shapes(preset);
    let device = default_device();
    let mut agent =
        LodacLearner::new(&config, feat, act, &SeedTree::new(0), &device).expect("valid config");
    let real = batch(feat, act, config.batch_real, 1);
    let synthetic = batch(feat, act, config.batch_synthetic, 2);
    bencher
        .counter(ItemsCount::new(1usize))
        .bench_local(|| agent.update(&real, &synthetic));
}
