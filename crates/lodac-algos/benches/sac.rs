//! SAC update throughput on walker-sized shapes (`cargo bench -p lodac-algos`): obs 24, action 6, 2 x 256
//! ReLU networks, batch 256 (SAC paper Table 1). One iteration is one full update: batch sampling and
//! upload, critic step with target Polyak update, actor step, temperature step, and reading the losses
//! back (as [`SacLearner::update`] does every step). divan's "item/s" column reads as updates per second.

use divan::Bencher;
use divan::counter::ItemsCount;
use lodac_algos::ReplayBuffer;
use lodac_algos::sac::{SacConfig, SacLearner};
use lodac_core::SeedTree;
use lodac_nn::default_device;
use rand::RngExt;

fn main() {
    divan::main();
}

fn filled_buffer(obs: usize, act: usize, n: usize) -> ReplayBuffer {
    let mut rng = SeedTree::new(0).child("bench").rng();
    let mut b = ReplayBuffer::new(obs, act, n);
    let mut v = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-1.0f32..1.0)).collect() };
    for _ in 0..n {
        let (o, a, o2) = (v(obs), v(act), v(obs));
        b.push(&o, &a, 0.5, &o2, false);
    }
    b
}

#[divan::bench(args = [256], sample_count = 10, sample_size = 10)]
fn sac_update_walker_shapes(bencher: Bencher, batch: usize) {
    let device = default_device();
    let config = SacConfig {
        batch_size: batch,
        ..SacConfig::default()
    };
    let buffer = filled_buffer(24, 6, 10_000);
    let mut learner = SacLearner::new(&config, 24, 6, &SeedTree::new(0), &device);
    bencher
        .counter(ItemsCount::new(1usize))
        .bench_local(|| learner.update(&buffer));
}
