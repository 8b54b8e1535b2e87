//! Loads the checked-in V-D4RL-layout fixture written by numpy (`tests/fixtures/make_vd4rl_fixture.py`)
//! and checks every value against the formulas in that script.
#![allow(clippy::needless_range_loop)] // indices are the row numbers the assertions talk about

use std::path::PathBuf;

use lodac_data::{Dataset, validate};

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/vd4rl_64px")
}

#[test]
fn loads_vd4rl_layout_written_by_numpy() {
    let ds = Dataset::load(fixture()).expect("load fixture");
    assert_eq!(ds.num_episodes(), 2);
    assert_eq!(ds.num_transitions(), 20, "Dreamer counts T - 1 per episode");
    assert_eq!(ds.image_size(), (64, 64));
    assert_eq!(ds.action_dim(), 6);
    assert_eq!(ds.state_dim(), None, "V-D4RL has no state");
    assert!(!ds.has_reward_clean());
    assert!(ds.manifest().is_none());
    let names: Vec<String> = ds
        .files()
        .iter()
        .map(|f| f.file_name().expect("name").to_string_lossy().into_owned())
        .collect();
    assert!(
        names[0] < names[1] && names[0].starts_with("20220315T101112-"),
        "{names:?}"
    );

    // Image sums computed by numpy: int(d['image'].astype(np.int64).sum()).
    let sums: Vec<u64> = ds
        .episodes()
        .iter()
        .map(|e| e.image.iter().map(|&p| u64::from(p)).sum())
        .collect();
    assert_eq!(sums, vec![20_125_952, 19_926_784]);

    for (e, ep) in ds.episodes().iter().enumerate() {
        assert_eq!(ep.len(), 11);
        assert_eq!(ep.image.len(), 11 * 64 * 64 * 3, "one contiguous buffer");
        for t in [0, 5, 10] {
            let frame = ep.frame(t);
            for (y, x, c) in [(0, 0, 0), (63, 1, 2), (17, 40, 1)] {
                let expected = ((7 * t + y + 2 * x + 50 * c + 31 * e) % 256) as u8;
                assert_eq!(
                    frame[(y * 64 + x) * 3 + c],
                    expected,
                    "e{e} t{t} ({y},{x},{c})"
                );
            }
        }
        assert_eq!(ep.action_at(0), &[0.0; 6]);
        for t in 1..11 {
            for i in 0..6 {
                let expected = ((t as f64 - 5.0) / 10.0 + i as f64 / 100.0) as f32;
                assert_eq!(ep.action_at(t)[i], expected, "action e{e} t{t} i{i}");
            }
            assert_eq!(ep.reward[t], (t as f64 / 4.0 + e as f64) as f32);
        }
        assert_eq!(ep.reward[0], 0.0);
        assert!(ep.is_first[0] && ep.is_first[1..].iter().all(|&f| !f));
        assert!(ep.is_last[10] && ep.is_last[..10].iter().all(|&f| !f));
    }
    // Episode 0 stores is_terminal (all false); episode 1 lacks it and ends with discount 0, so the loader
    // derives a terminal at its last row.
    assert!(ds.episodes()[0].is_terminal.iter().all(|&f| !f));
    assert_eq!(ds.episodes()[0].discount, vec![1.0; 11]);
    let ep1 = &ds.episodes()[1];
    assert_eq!(ep1.discount[10], 0.0);
    assert_eq!(
        ep1.is_terminal,
        (0..11).map(|t| t == 10).collect::<Vec<_>>()
    );
    assert!((ds.returns()[0] - 13.75).abs() < 1e-9);
    assert!((ds.returns()[1] - 23.75).abs() < 1e-9);

    let report = validate(fixture()).expect("validate fixture");
    assert_eq!(
        (report.episodes, report.transitions, report.manifest),
        (2, 20, false)
    );
}
