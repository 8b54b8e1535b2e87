//! `lodac world-model train` end to end on the debug preset: run directory, images, checkpoints, and a
//! resumed run that equals an uninterrupted one; `world-model eval`.

use crate::common;

use common::{debug_world_model_args, lodac, make_random_dataset, ok, stderr, stdout};

use std::path::Path;

/// The loss columns of metrics.csv (updates/s depends on the wall clock and is left out).
fn losses(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).expect("metrics.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let keep: Vec<usize> = header
        .iter()
        .enumerate()
        .filter(|(_, h)| !h.ends_with("_per_sec"))
        .map(|(i, _)| i)
        .collect();
    lines
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            keep.iter()
                .map(|&i| cells.get(i).copied().unwrap_or(""))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// `(step, tag, value)` of every line of metrics.jsonl but the wall-clock ones (the wall time and
/// `speed/updates_per_sec`).
fn jsonl_values(dir: &Path) -> Vec<(u64, String, String)> {
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).expect("metrics.jsonl");
    text.lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("a JSON line"))
        .filter(|v| !v["tag"].as_str().unwrap_or("").ends_with("_per_sec"))
        .map(|v| {
            (
                v["step"].as_u64().expect("step"),
                v["tag"].as_str().expect("tag").to_string(),
                v["value"].to_string(),
            )
        })
        .collect()
}

/// The model tensors (`wm.*`) of a safetensors checkpoint, by name. The rest of the file differs
/// between runs: its header records the parameters' ids (per process), and the optimizer blob is keyed
/// by them.
fn model_tensors(path: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let bytes = std::fs::read(path).expect("checkpoint");
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).expect("header");
    let data = &bytes[8 + n..];
    header
        .as_object()
        .expect("object")
        .iter()
        .filter(|(name, _)| name.starts_with("wm."))
        .map(|(name, info)| {
            let range = &info["data_offsets"];
            let (a, b) = (
                range[0].as_u64().expect("a") as usize,
                range[1].as_u64().expect("b") as usize,
            );
            (name.clone(), data[a..b].to_vec())
        })
        .collect()
}

/// A run stopped before its first checkpoint (here: its checkpoint removed, as if it had been killed
/// before writing it, or the disk was full) starts over on `--resume`, and so do its logs: nothing
/// logged by the first attempt is left twice (issue #18: this duplicated every metrics.jsonl line).
#[test]
fn a_run_resumed_before_its_first_checkpoint_logs_as_an_uninterrupted_one() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("data");
    make_random_dataset(&data, 300, 2);
    let data = data.to_str().expect("utf8");
    let whole = tmp.path().join("whole");
    common::train_debug_world_model(data, whole.to_str().expect("utf8"));
    let parts = tmp.path().join("parts");
    let train = debug_world_model_args(data, parts.to_str().expect("utf8"));
    ok(lodac(&[&train[..], &["--stop-after", "13"]].concat()));
    std::fs::remove_file(parts.join("checkpoints/world_model.safetensors")).expect("remove");
    assert!(jsonl_values(&parts).len() > 13, "the first attempt logged");
    ok(lodac(&[&train[..], &["--resume"]].concat()));
    assert_eq!(losses(&parts), losses(&whole));
    assert_eq!(jsonl_values(&parts), jsonl_values(&whole));
}

#[test]
fn trains_checkpoints_and_resumes_exactly() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("data");
    make_random_dataset(&data, 300, 2);
    let data = data.to_str().expect("utf8");
    let whole = tmp.path().join("whole");
    let whole_s = whole.to_str().expect("utf8");
    common::train_debug_world_model(data, whole_s);
    for file in [
        "config.toml",
        "metrics.csv",
        "dataset.txt",
        "checkpoints/world_model.safetensors",
    ] {
        assert!(whole.join(file).exists(), "{file} missing");
    }
    assert!(whole.join("images/open_loop_000000040.png").is_file());
    let rows = losses(&whole);
    assert_eq!(rows.len(), 40, "one row per update");

    // Refuses to reuse the directory without --resume / --force.
    let out = lodac(&debug_world_model_args(data, whole_s));
    assert!(!out.status.success());

    // Interrupted after 13 updates, then resumed: same losses and the same final weights.
    let parts = tmp.path().join("parts");
    let parts_s = parts.to_str().expect("utf8");
    let train = debug_world_model_args(data, parts_s);
    ok(lodac(&[&train[..], &["--stop-after", "13"]].concat()));
    assert_eq!(losses(&parts).len(), 13);
    ok(lodac(&[&train[..], &["--resume"]].concat()));
    assert_eq!(
        losses(&parts),
        rows,
        "resumed metrics differ from the uninterrupted run"
    );
    assert_eq!(jsonl_values(&parts), jsonl_values(&whole));
    let weights = |dir: &Path| model_tensors(&dir.join("checkpoints/world_model.safetensors"));
    assert!(weights(&whole).len() > 10, "model tensors found");
    assert!(weights(&parts) == weights(&whole), "resumed weights differ");

    // A finished shorter run extended with --resume and more updates equals the longer run.
    let short = tmp.path().join("short");
    let short_train = [&train[..7], &[short.to_str().expect("utf8")]].concat();
    ok(lodac(
        &[&short_train[..], &["--set", "world_model.steps=25"]].concat(),
    ));
    assert_eq!(losses(&short).len(), 25);
    ok(lodac(&[&short_train[..], &["--resume"]].concat()));
    assert_eq!(
        losses(&short),
        rows,
        "extended metrics differ from the longer run"
    );
    assert!(
        weights(&short) == weights(&whole),
        "extended weights differ"
    );
    // Other keys still may not change on --resume.
    let out = lodac(
        &[
            &short_train[..],
            &["--resume", "--set", "world_model.kl_scale=0.5"],
        ]
        .concat(),
    );
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("world_model.kl_scale"),
        "{}",
        stderr(&out)
    );

    // `world-model eval` reports every horizon step and writes its report and grid.
    let out = ok(lodac(&[
        "world-model",
        "eval",
        "--run",
        whole_s,
        "--sequences",
        "4",
        "--context",
        "3",
        "--horizon",
        "4",
    ]));
    let text = stdout(&out);
    assert!(text.contains("reconstruction image MSE"), "{text}");
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(whole.join("eval/held_out.json")).expect("report"),
    )
    .expect("json");
    let per_step = report["errors"]["open_loop_image_mse"]
        .as_array()
        .expect("array");
    assert_eq!(per_step.len(), 4);
    assert!(
        per_step
            .iter()
            .all(|v| v.as_f64().is_some_and(f64::is_finite))
    );
    assert!(whole.join("eval/open_loop.png").is_file());
    // A missing run directory is a clear error.
    let out = lodac(&["world-model", "eval", "--run", "/nonexistent/run"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("/nonexistent/run"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn refuses_a_dataset_made_with_another_task_revision() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("data");
    let data_s = data.to_str().expect("utf8");
    make_random_dataset(&data, 100, 1);
    let path = data.join("manifest.json");
    let mut manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("manifest")).expect("json");
    assert_eq!(
        manifest["task_revision"], 2,
        "point_mass_risky is at revision 2"
    );

    // A manifest written before revisions existed reads as revision 1: the old point-mass dynamics.
    manifest
        .as_object_mut()
        .expect("object")
        .remove("task_revision");
    std::fs::write(&path, manifest.to_string()).expect("write manifest");
    let run_dir = tmp.path().join("wm");
    let out = lodac(&debug_world_model_args(
        data_s,
        run_dir.to_str().expect("utf8"),
    ));
    assert!(!out.status.success(), "old data must be refused");
    let err = stderr(&out);
    assert!(
        err.contains("point_mass_risky revision 1") && err.contains("is revision 2"),
        "{err}"
    );
    assert!(!run_dir.join("checkpoints").exists(), "nothing trained");

    // Inspecting it still works, with a warning.
    let out = ok(lodac(&["dataset", "inspect", data_s]));
    assert!(stdout(&out).contains("warning:"), "{}", stdout(&out));
}

/// A run driven to NaN (learning rate 1) stops, names the last good checkpoint only if one exists,
/// and otherwise says that none has been written yet. A checkpoint is good when its weights gave a
/// finite loss: a sane run resumed with a learning rate of 1 diverges, names the sane checkpoint (not
/// the one written one update before the NaN, which holds the diverged weights), and `--resume` with
/// the sane rate continues from it to the end.
#[test]
fn divergence_names_the_last_good_checkpoint_or_says_there_is_none() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("data");
    make_random_dataset(&data, 200, 2);
    let train = |run: &std::path::Path, extra: &[&str]| {
        let mut args = vec![
            "world-model",
            "train",
            "--dataset",
            data.to_str().expect("utf8"),
            "--preset",
            "debug",
            "--set",
            "world_model.checkpoint_every=1",
            "--run-dir",
            run.to_str().expect("utf8"),
        ];
        args.extend(extra);
        lodac(&args)
    };
    // From the start: no good checkpoint exists.
    let never = tmp.path().join("never");
    let out = train(
        &never,
        &[
            "--set",
            "world_model.lr=1",
            "--set",
            "world_model.checkpoint_every=0",
        ],
    );
    assert!(!out.status.success(), "lr 1 did not diverge");
    let err = stderr(&out);
    assert!(err.contains("no checkpoint has been written yet"), "{err}");
    assert!(!err.contains("the last good checkpoint"), "{err}");

    // From a sane run's checkpoint.
    let run = tmp.path().join("sane");
    ok(train(&run, &["--set", "world_model.steps=10"]));
    let sane = std::fs::read(run.join("checkpoints/world_model.safetensors")).expect("checkpoint");
    let out = train(
        &run,
        &[
            "--resume",
            "--set",
            "world_model.steps=40",
            "--set",
            "world_model.lr=1",
        ],
    );
    assert!(!out.status.success(), "lr 1 did not diverge");
    let err = stderr(&out);
    assert!(err.contains("the last good checkpoint"), "{err}");
    assert!(
        err.contains("older checkpoints") && err.contains("--resume-from"),
        "{err}"
    );
    // The resume that set the rate of 1 pinned its starting checkpoint (step 10) in the history,
    // whenever the divergence shows: going back to it (in a copy of the run), a longer resume at the
    // preset's rate trains on finite.
    assert!(
        err.contains("10 (where the last resume with new learning rates started)"),
        "{err}"
    );
    let copy = tmp.path().join("sane-copy");
    let copied = std::process::Command::new("cp")
        .arg("-r")
        .arg(&run)
        .arg(&copy)
        .status()
        .expect("cp");
    assert!(copied.success());
    ok(train(
        &copy,
        &["--resume-from", "10", "--set", "world_model.steps=30"],
    ));
    let step: u64 = err
        .split("the loss diverged at step ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no step in: {err}"));
    // The checkpoint kept is the one written at step - 2: its weights gave the sane loss of step - 1.
    // The one written at step - 1 held the weights whose loss diverged; it was never promoted. With
    // the bound on the loss's size (6.8e34 at step 12 on the EPYCs of docs/reliability.md, finite),
    // that is the sane run's own last checkpoint when the divergence shows at step 12.
    assert!(err.contains(&format!("(step {};", step - 2)), "{err}");
    assert!(
        run.join("checkpoints/world_model.pending.safetensors")
            .is_file(),
        "the unchecked checkpoint stays pending"
    );
    let kept = std::fs::read(run.join("checkpoints/world_model.safetensors")).expect("checkpoint");
    assert_eq!(
        kept == sane,
        step == 12,
        "the kept checkpoint is the one of step {}",
        step - 2
    );
    // Resumed with a tiny rate for one update, it gives a finite loss again (with lr 1, though,
    // one update already broke the weights: a longer sane resume diverges too; docs/reliability.md).
    let one_more = format!("world_model.steps={}", step - 1);
    let out = ok(train(
        &run,
        &[
            "--resume",
            "--set",
            &one_more,
            "--set",
            "world_model.lr=0.0000001",
        ],
    ));
    assert!(
        stdout(&out).contains(&format!("{} updates", step - 1)),
        "{}",
        stdout(&out)
    );

    // A NaN from a healthy state (one reward of step 15 set to NaN by the fault-injection hook, as a
    // corrupted input would): the run stops, names the checkpoint of step 13 (step 14's stays
    // pending: its loss at step 15 was the NaN), and a resume at the same sane rate trains to the end.
    let run = tmp.path().join("injected");
    ok(train(&run, &["--set", "world_model.steps=10"]));
    let mut args =
        debug_world_model_args(data.to_str().expect("utf8"), run.to_str().expect("utf8")).to_vec();
    args.extend(["--set", "world_model.checkpoint_every=1", "--resume"]);
    args.extend(["--set", "world_model.steps=20"]);
    let out = common::lodac_injecting_nan(&args, Some(15));
    assert!(!out.status.success(), "the NaN was not caught");
    let err = stderr(&out);
    assert!(err.contains("the loss diverged at step 15"), "{err}");
    assert!(err.contains("the last good checkpoint"), "{err}");
    let out = ok(train(&run, &["--resume", "--set", "world_model.steps=20"]));
    assert!(stdout(&out).contains("20 updates"), "{}", stdout(&out));
}

#[test]
fn a_world_model_goes_back_to_an_older_checkpoint_and_trains_the_same_updates_again() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("data");
    make_random_dataset(&data, 200, 2);
    let run = tmp.path().join("run");
    let train = |extra: &[&str]| {
        let mut args =
            debug_world_model_args(data.to_str().expect("utf8"), run.to_str().expect("utf8"))
                .to_vec();
        args.extend(["--set", "world_model.checkpoint_every=1"]);
        args.extend(extra);
        lodac(&args)
    };
    ok(train(&["--set", "world_model.steps=6"]));
    // The two checkpoints before the current one (step 6).
    let history = run.join("checkpoints/history");
    for step in ["4", "5"] {
        assert!(history.join(step).join("world_model.safetensors").is_file());
    }
    assert!(!history.join("3").exists());
    // `--resume-from STEP` to `steps` updates, `this_run` of them in this process.
    let go_back = |step: &str, steps: u64, this_run: u64, extra: &[&str]| {
        let length = format!("world_model.steps={steps}");
        let mut args = vec!["--resume-from", step, "--set", &length];
        args.extend(extra);
        let out = ok(train(&args));
        let want = format!("{steps} updates ({this_run} this run)");
        assert!(stdout(&out).contains(&want), "{}", stdout(&out));
    };
    let before = common::logged_up_to(&run, 6);
    go_back("4", 6, 2, &[]);
    assert_eq!(
        common::logged_up_to(&run, 6),
        before,
        "going back to step 4 changed what steps 5 and 6 log"
    );
    assert!(history.join("4").is_dir() && history.join("5").is_dir());
    let out = train(&["--resume-from", "2", "--set", "world_model.steps=6"]);
    assert!(!out.status.success(), "an unknown checkpoint was accepted");
    assert!(
        stderr(&out).contains("there are steps 4, 5, 6 (the current one)"),
        "{}",
        stderr(&out)
    );
    // A resume that changes the learning rate pins the checkpoint it starts from (6): it outlives
    // the two newest entries, so the run can go back to it after many more checkpoints.
    ok(train(&[
        "--resume",
        "--set",
        "world_model.steps=12",
        "--set",
        "world_model.lr=0.0002",
    ]));
    for step in ["6", "10", "11"] {
        assert!(history.join(step).is_dir(), "no history entry {step}");
    }
    assert!(!history.join("9").exists());
    go_back("6", 7, 1, &["--set", "world_model.lr=0.0002"]);
}
