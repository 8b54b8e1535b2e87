//! Sequence and transition sampling: never across episode ends, deterministic, documented shapes.
#![allow(clippy::needless_range_loop)] // indices are the row numbers the assertions talk about

use crate::common;

use lodac_core::SeedTree;
use lodac_data::{Dataset, Episode};

/// Episodes of different lengths (one shorter than the sequence length), 4x4 frames, 2-dim actions and
/// 3-dim state; the action of row t of episode e is `e * 1000 + t + i / 100`.
fn dataset() -> Dataset {
    let lens = [12, 5, 30, 8, 20];
    let episodes: Vec<Episode> = lens
        .iter()
        .enumerate()
        .map(|(e, &len)| common::episode(e, len, 4, 2, 3, false, e == 2))
        .collect();
    Dataset::from_episodes(episodes).expect("dataset")
}

#[test]
fn sequences_stay_inside_one_episode_with_documented_shapes() {
    let ds = dataset();
    let (b, t) = (64, 8);
    let mut rng = SeedTree::new(0).child("sampler").rng();
    let batch = ds.sample_sequences(&mut rng, b, t).expect("sample");
    assert_eq!(
        (batch.batch, batch.seq_len, batch.height, batch.width),
        (b, t, 4, 4)
    );
    assert_eq!(batch.image.len(), b * t * 4 * 4 * 3);
    assert_eq!(batch.action.len(), b * t * 2);
    assert_eq!(batch.state.len(), b * t * 3);
    for v in [&batch.reward, &batch.reward_clean, &batch.discount] {
        assert_eq!(v.len(), b * t);
    }
    for v in [&batch.is_first, &batch.is_last, &batch.is_terminal] {
        assert_eq!(v.len(), b * t);
    }
    assert_eq!((batch.episode.len(), batch.start.len()), (b, b));
    for i in 0..b {
        let (e, s) = (batch.episode[i], batch.start[i]);
        let ep = &ds.episodes()[e];
        assert!(
            s + t <= ep.len(),
            "sequence {i} crosses the end of episode {e}"
        );
        assert_ne!(e, 1, "episode 1 is shorter than the sequence");
        for k in 0..t {
            let row = s + k;
            // The flat layout [B, T, ...] holds episode e's row s + k at (i, k).
            let a = &batch.action[(i * t + k) * 2..(i * t + k + 1) * 2];
            assert_eq!(a, ep.action_at(row));
            if row > 0 {
                assert_eq!(a[0], common::action_value(e, row, 0));
            }
            let frame = &batch.image[(i * t + k) * 48..(i * t + k + 1) * 48];
            assert_eq!(frame, ep.frame(row));
            assert_eq!(frame[0], common::pixel(e, row, 0, 0, 0));
            assert_eq!(batch.reward[i * t + k], ep.reward[row]);
            assert_eq!(batch.is_first[i * t + k], row == 0);
            assert_eq!(batch.is_last[i * t + k], row == ep.len() - 1);
            // A new episode can start only at a sequence's first row.
            assert!(!batch.is_first[i * t + k] || k == 0);
            // Episode ends can only be at a sequence's last row.
            assert!(!batch.is_last[i * t + k] || k == t - 1);
        }
    }
}

#[test]
fn sequence_starts_are_uniform_over_valid_positions() {
    let ds = dataset();
    let t = 8;
    // Valid starts: 5 + 0 + 23 + 1 + 13 = 42.
    let counts_per_episode = [5usize, 0, 23, 1, 13];
    let n = 42_000;
    let mut rng = SeedTree::new(1).child("sampler").rng();
    let batch = ds.sample_sequences(&mut rng, n, t).expect("sample");
    let mut hits = std::collections::HashMap::new();
    for i in 0..n {
        *hits
            .entry((batch.episode[i], batch.start[i]))
            .or_insert(0usize) += 1;
    }
    assert_eq!(hits.len(), 42, "every valid start is reachable, no other");
    for (&(e, s), &c) in &hits {
        assert!(s < counts_per_episode[e]);
        // Each start ~ Binomial(n, 1/42): mean 1000, sd ~31.
        assert!(
            (c as f64 - 1000.0).abs() < 5.0 * 31.0,
            "start ({e}, {s}) drawn {c} times"
        );
    }
}

#[test]
fn sampling_is_deterministic_and_reuses_buffers() {
    let ds = dataset();
    let a = ds
        .sample_sequences(&mut SeedTree::new(4).rng(), 16, 5)
        .expect("a");
    let b = ds
        .sample_sequences(&mut SeedTree::new(4).rng(), 16, 5)
        .expect("b");
    assert_eq!(a, b);
    let c = ds
        .sample_sequences(&mut SeedTree::new(5).rng(), 16, 5)
        .expect("c");
    assert_ne!(a.start, c.start);
    let mut reused = c.clone();
    ds.sample_sequences_into(&mut SeedTree::new(4).rng(), 16, 5, &mut reused)
        .expect("into");
    assert_eq!(reused, a, "sample_into overwrites every buffer");

    let ta = ds
        .sample_transitions(&mut SeedTree::new(9).rng(), 32)
        .expect("ta");
    let tb = ds
        .sample_transitions(&mut SeedTree::new(9).rng(), 32)
        .expect("tb");
    assert_eq!(ta, tb);
}

#[test]
fn transitions_follow_the_dreamer_alignment() {
    let ds = dataset();
    let b = 500;
    let batch = ds
        .sample_transitions(&mut SeedTree::new(2).rng(), b)
        .expect("sample");
    assert_eq!(batch.image.len(), b * 48);
    assert_eq!(batch.next_image.len(), b * 48);
    assert_eq!(batch.action.len(), b * 2);
    assert_eq!(batch.state.len(), b * 3);
    assert_eq!(batch.next_state.len(), b * 3);
    let mut saw_terminal = false;
    for i in 0..b {
        let (e, t) = (batch.episode[i], batch.step[i]);
        let ep = &ds.episodes()[e];
        assert!(t + 1 < ep.len());
        assert_eq!(&batch.image[i * 48..(i + 1) * 48], ep.frame(t));
        assert_eq!(&batch.next_image[i * 48..(i + 1) * 48], ep.frame(t + 1));
        // The action taken at t is stored in row t + 1.
        assert_eq!(batch.action[i * 2], common::action_value(e, t + 1, 0));
        assert_eq!(batch.reward[i], common::reward_value(e, t + 1));
        assert_eq!(
            &batch.state[i * 3..(i + 1) * 3],
            ep.state_at(t).expect("state")
        );
        assert_eq!(
            &batch.next_state[i * 3..(i + 1) * 3],
            ep.state_at(t + 1).expect("state")
        );
        let terminal = e == 2 && t + 2 == ep.len();
        assert_eq!(batch.terminal[i], terminal);
        assert_eq!(batch.discount[i], if terminal { 0.0 } else { 1.0 });
        saw_terminal |= terminal;
    }
    assert!(
        saw_terminal,
        "500 draws over 70 transitions hit the terminal one"
    );
    assert_eq!(ds.locate(0), Some((0, 0)));
    assert_eq!(ds.locate(11), Some((1, 0)));
    assert_eq!(ds.locate(ds.num_transitions()), None);
}

#[test]
fn bad_arguments_are_errors() {
    let ds = dataset();
    let mut rng = SeedTree::new(0).rng();
    assert!(ds.sample_sequences(&mut rng, 0, 5).is_err());
    assert!(ds.sample_sequences(&mut rng, 4, 0).is_err());
    let err = ds.sample_sequences(&mut rng, 4, 31).expect_err("too long");
    assert!(err.to_string().contains("longest: 30"), "{err}");
    assert!(
        ds.sample_sequences(&mut rng, 4, 30).is_ok(),
        "a whole episode is one valid start"
    );
    assert!(ds.sample_transitions(&mut rng, 0).is_err());
}
