//! The dataset writer never leaves a folder that looks complete unless `finish` succeeded.

use crate::common;

use std::fs;

use lodac_data::{
    DataError, Dataset, DatasetKind, DatasetWriter, Episode, MANIFEST_FILE, Manifest, Seeds,
    inspect, partial_dir, remove_stale_partials,
};

fn episodes() -> Vec<Episode> {
    (0..3)
        .map(|e| common::episode(e, 7, 8, 2, 2, true, e == 0))
        .collect()
}

fn manifest(eps: &[Episode]) -> Manifest {
    let mut seeds = Seeds {
        master: 11,
        ..Seeds::default()
    };
    seeds
        .streams
        .insert("dataset/behaviour".into(), "00ff".into());
    let mut m =
        Manifest::describe("point_mass_risky", DatasetKind::Medium, seeds, eps).expect("manifest");
    m.behaviour_checkpoint = Some("sha256:abc".into());
    m.reference_returns.expert = Some(900.0);
    m
}

#[test]
fn finish_moves_a_complete_folder_into_place() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dest = tmp.path().join("medium");
    let eps = episodes();
    let mut writer = DatasetWriter::create(&dest).expect("create");
    let partial = writer.partial_dir().to_path_buf();
    assert_eq!(partial, partial_dir(&dest));
    assert!(
        partial
            .to_string_lossy()
            .ends_with(&format!("medium.partial-{}", std::process::id()))
    );
    for ep in &eps {
        writer.push(ep).expect("push");
    }
    assert!(!dest.exists(), "nothing at the destination before finish");
    assert!(!partial.join(MANIFEST_FILE).exists());
    let m = manifest(&eps);
    assert_eq!(writer.finish(&m).expect("finish"), dest);
    assert!(!partial.exists());
    let mut names: Vec<String> = fs::read_dir(&dest)
        .expect("ls")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "000000-7.npz",
            "000001-7.npz",
            "000002-7.npz",
            "manifest.json"
        ]
    );

    let ds = Dataset::load(&dest).expect("load");
    assert_eq!(
        ds.episodes(),
        &eps[..],
        "physics, state and flags round-trip exactly"
    );
    assert_eq!(ds.manifest(), Some(&m));
    let text = fs::read_to_string(dest.join(MANIFEST_FILE)).expect("read");
    for field in [
        "format_version",
        "\"kind\": \"medium\"",
        "cvar_0.7",
        "stochastic_reward",
        "created_by",
    ] {
        assert!(text.contains(field), "manifest lacks {field}: {text}");
    }
    lodac_data::validate(&dest).expect("valid");

    let again = DatasetWriter::create(&dest).expect_err("dest exists");
    assert!(matches!(again, DataError::Exists { .. }), "{again:?}");
}

#[test]
fn failure_before_finish_leaves_nothing_that_looks_complete() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dest = tmp.path().join("ds");
    let eps = episodes();

    // An error path drops the writer: the temporary folder goes away, the destination never appears.
    {
        let mut writer = DatasetWriter::create(&dest).expect("create");
        writer.push(&eps[0]).expect("push");
        assert!(writer.partial_dir().exists());
    }
    assert!(!dest.exists());
    assert!(!partial_dir(&dest).exists());

    // A killed process (simulated: the writer is never dropped) leaves the `.partial-` folder, without a
    // manifest, and the loader refuses it.
    let mut writer = DatasetWriter::create(&dest).expect("create");
    writer.push(&eps[0]).expect("push");
    writer.push(&eps[1]).expect("push");
    let partial = writer.partial_dir().to_path_buf();
    std::mem::forget(writer);
    assert!(!dest.exists());
    assert!(!partial.join(MANIFEST_FILE).exists());
    let err = Dataset::load(&partial).expect_err("partial folder");
    assert!(matches!(err, DataError::Incomplete { .. }), "{err:?}");
    assert!(lodac_data::validate(&partial).is_err());

    // A manifest that disagrees with what was written: finish fails and nothing appears at dest.
    let mut writer =
        DatasetWriter::create(&dest).expect("create (stale partial of this pid removed)");
    writer.push(&eps[0]).expect("push");
    let err = writer.finish(&manifest(&eps)).expect_err("counts differ");
    assert!(matches!(err, DataError::Manifest { .. }), "{err:?}");
    assert!(!dest.exists());
    assert!(
        !partial_dir(&dest).exists(),
        "dropped after the failed finish"
    );

    // Episodes whose layout differs from the first are refused.
    let mut writer = DatasetWriter::create(&dest).expect("create");
    writer.push(&eps[0]).expect("push");
    let other = common::episode(5, 7, 16, 2, 2, true, false);
    assert!(matches!(
        writer.push(&other),
        Err(DataError::Inconsistent { .. })
    ));
    writer.abort().expect("abort");
    assert!(!partial_dir(&dest).exists());
}

#[test]
fn inspection_numbers() {
    let eps: Vec<Episode> = (0..10)
        .map(|e| common::episode(e, 11, 2, 1, 0, false, false))
        .collect();
    let ds = Dataset::from_episodes(eps).expect("dataset");
    let report = inspect(&ds, 5, Some(0.45)).expect("inspect");
    assert_eq!(
        (
            report.episodes,
            report.transitions,
            report.min_len,
            report.max_len
        ),
        (10, 100, 11, 11)
    );
    let returns = ds.returns();
    let mut sorted = returns.clone();
    sorted.sort_by(f64::total_cmp);
    // CVaR_0.7: the mean of the worst 30% (3 of 10 episodes).
    let worst3 = sorted[..3].iter().sum::<f64>() / 3.0;
    assert!(
        (report.returns.cvar_0_7 - worst3).abs() < 1e-9,
        "{report:?}"
    );
    assert_eq!(report.returns.min, sorted[0]);
    assert_eq!(report.returns.max, sorted[9]);
    let above = ds.clean_rewards().iter().filter(|&&r| r > 0.45).count() as f64 / 100.0;
    assert_eq!(report.fraction_above_r_bar, Some(above));
    assert_eq!(report.reward_histogram.counts.iter().sum::<u64>(), 100);
    assert_eq!(report.return_histogram.counts.iter().sum::<u64>(), 10);
    assert_eq!(report.reward_histogram.edges.len(), 6);
    assert_eq!(report.fraction_penalised, Some(0.0));
    // numpy.histogram([0, 0.1, ..., 0.9] x 10, bins=5): 20 per bin.
    assert_eq!(report.reward_histogram.counts, vec![20; 5]);
}

#[test]
fn the_partial_folders_of_killed_generations_are_removed_and_nothing_else() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dest = tmp.path().join("ds");
    // Two killed generations (other pids), each with an episode and an unfinished temporary in it.
    for pid in ["123", "4567"] {
        let partial = tmp.path().join(format!("ds.partial-{pid}"));
        fs::create_dir_all(&partial).expect("mkdir");
        fs::write(partial.join("000000-7.npz"), b"x").expect("write");
        fs::write(partial.join(".000001-7.npz.123.tmp"), b"x").expect("write");
    }
    // Not partial folders of `ds`: another dataset's, a name that only starts alike, the claim.
    for other in ["ds2.partial-123", "ds.partial-x", "ds.claim"] {
        fs::create_dir_all(tmp.path().join(other)).expect("mkdir");
    }
    let removed = remove_stale_partials(&dest).expect("remove");
    assert_eq!(
        removed,
        vec![
            tmp.path().join("ds.partial-123"),
            tmp.path().join("ds.partial-4567")
        ]
    );
    let mut left: Vec<String> = fs::read_dir(tmp.path())
        .expect("ls")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    assert_eq!(left, ["ds.claim", "ds.partial-x", "ds2.partial-123"]);
    // Nothing to remove, and a parent that does not exist, are not errors.
    assert!(remove_stale_partials(&dest).expect("again").is_empty());
    assert!(
        remove_stale_partials(&tmp.path().join("no/such/ds"))
            .expect("none")
            .is_empty()
    );
}
