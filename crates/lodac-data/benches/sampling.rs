//! Sampling speed: a world-model batch of 64 sequences x 50 rows of 64x64 frames (39 MB of pixels),
//! and a state-based batch of 256 transitions. Run with `cargo bench -p lodac-data --bench sampling`.

use divan::Bencher;
use lodac_core::SeedTree;
use lodac_data::{Dataset, Episode, SequenceBatch, TransitionBatch};

fn main() {
    divan::main();
}

/// 20 episodes of 501 rows (10K transitions, 123 MB of frames): large enough that sampled frames miss
/// the caches, as with a full dataset.
fn dataset() -> Dataset {
    let (h, a, s, len) = (64, 6, 24, 501);
    let episodes = (0..20)
        .map(|e| {
            let frame = |t: usize| -> Vec<u8> {
                (0..h * h * 3)
                    .map(|i| ((i + 7 * t + 31 * e) % 251) as u8)
                    .collect()
            };
            let state = vec![0.5f32; s];
            let mut ep = Episode::start(h, h, a, &frame(0), Some(&state), None);
            for t in 1..len {
                ep.push(
                    &[0.1; 6],
                    1.0,
                    &frame(t),
                    Some(&state),
                    None,
                    false,
                    t == len - 1,
                );
            }
            ep
        })
        .collect();
    Dataset::from_episodes(episodes).expect("valid synthetic dataset")
}

#[divan::bench(sample_count = 30)]
fn sequences_64x50(bencher: Bencher) {
    let ds = dataset();
    let mut rng = SeedTree::new(0).child("bench").rng();
    let mut batch = SequenceBatch::default();
    bencher.bench_local(|| {
        ds.sample_sequences_into(&mut rng, 64, 50, &mut batch)
            .expect("sample");
        divan::black_box(&batch);
    });
}

#[divan::bench(sample_count = 100)]
fn transitions_256(bencher: Bencher) {
    let ds = dataset();
    let mut rng = SeedTree::new(0).child("bench").rng();
    let mut batch = TransitionBatch::default();
    bencher.bench_local(|| {
        ds.sample_transitions_into(&mut rng, 256, &mut batch)
            .expect("sample");
        divan::black_box(&batch);
    });
}
