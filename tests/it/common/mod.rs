//! Helpers shared by the end-to-end tests: run the real `lodac` binary and read its output.

#![allow(dead_code)] // each test file uses a subset

use std::process::{Command, Output};

/// Run `lodac` with `args` from the repository root.
pub fn lodac(args: &[&str]) -> Output {
    lodac_injecting_nan(args, None)
}

/// [`lodac`], with a NaN injected into the reward of update `nan_at` of the training it runs
/// (`lodac_algos::offline::INJECT_NAN_ENV`), if given.
pub fn lodac_injecting_nan<S: AsRef<std::ffi::OsStr>>(args: &[S], nan_at: Option<u64>) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lodac"));
    cmd.args(args).current_dir(env!("CARGO_MANIFEST_DIR"));
    if let Some(update) = nan_at {
        cmd.env(lodac_algos::offline::INJECT_NAN_ENV, update.to_string());
    }
    cmd.output().expect("run lodac")
}

/// Command-line arguments: `words` split at whitespace (flags and plain values), then each
/// `(flag, value)` of `with` (paths and other values that may hold spaces).
pub fn args<'a>(words: &'a str, with: &[(&'a str, &'a str)]) -> Vec<&'a str> {
    let mut all: Vec<&str> = words.split_whitespace().collect();
    for (flag, value) in with {
        all.extend([*flag, *value]);
    }
    all
}

/// Standard output as text.
pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Standard error as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Assert the command succeeded (showing its stderr otherwise) and return its output.
pub fn ok(out: Output) -> Output {
    assert!(out.status.success(), "{}", stderr(&out));
    out
}

/// Run `lodac` with `args`, assert it failed, and return its standard error with each of `words` in it.
pub fn fails_with(args: &[&str], words: &[&str]) -> String {
    let out = lodac(args);
    assert!(!out.status.success(), "{args:?} succeeded");
    let err = stderr(&out);
    for w in words {
        assert!(err.contains(w), "{args:?}: no `{w}` in:\n{err}");
    }
    err
}

/// The arguments of `lodac world-model train --preset debug` on `data` into `run`.
pub fn debug_world_model_args<'a>(data: &'a str, run: &'a str) -> [&'a str; 8] {
    [
        "world-model",
        "train",
        "--dataset",
        data,
        "--preset",
        "debug",
        "--run-dir",
        run,
    ]
}

/// `lodac world-model train --preset debug` on `data` into `run`.
pub fn train_debug_world_model(data: &str, run: &str) {
    ok(lodac(&debug_world_model_args(data, run)));
}

/// `lodac dataset make` of `transitions` random-policy point_mass_risky transitions into `out`, with
/// `reference_episodes` episodes per reference return.
pub fn make_random_dataset(out: &std::path::Path, transitions: u32, reference_episodes: u32) {
    make_random_dataset_with(out, transitions, reference_episodes, &[]);
}

/// [`make_random_dataset`] with more `dataset make` arguments (e.g. `--stochastic`).
pub fn make_random_dataset_with(
    out: &std::path::Path,
    transitions: u32,
    reference_episodes: u32,
    extra: &[&str],
) {
    let reference_episodes = reference_episodes.to_string();
    let mut args = vec!["--reference-episodes", &reference_episodes];
    args.extend(extra);
    ok(random_dataset_make(out, transitions, &args));
}

/// `lodac dataset make` of `transitions` random-policy transitions of point_mass_risky into `out`,
/// with `extra` arguments; its output, whether it succeeded or not.
pub fn random_dataset_make(out: &std::path::Path, transitions: u32, extra: &[&str]) -> Output {
    let transitions = transitions.to_string();
    let mut args = vec![
        "dataset",
        "make",
        "--task",
        "point_mass_risky",
        "--policy",
        "random",
        "--transitions",
        &transitions,
        "--out",
        out.to_str().expect("utf8"),
    ];
    args.extend(extra);
    lodac(&args)
}

/// Rewrite the `config.toml` of a run as lodac wrote it before LOMPO's batch keys were renamed
/// (`real_batch_size`, `synthetic_batch_size`), so that the resumes after it test that such a run still
/// resumes. The rewritten `[lompo]` section must equal the one the old binary wrote for the `debug`
/// preset (`tests/fixtures/config-before-key-rename.toml`, `lodac config show --preset debug` at
/// commit 9c6a03b).
pub fn store_config_with_old_key_names(run: &std::path::Path) {
    // `(start, end)` of the `[lompo]` section in a config.toml: its header line to the next header.
    fn lompo_section(text: &str) -> (usize, usize) {
        let start = text.find("\n[lompo]\n").expect("a [lompo] section") + 1;
        let end = text[start + 1..]
            .find("\n[")
            .map_or(text.len(), |e| start + 1 + e + 1);
        (start, end)
    }
    let path = run.join("config.toml");
    let new = std::fs::read_to_string(&path).expect("config.toml");
    let (start, end) = lompo_section(&new);
    // Only LOMPO's keys were renamed: LODAC's `batch_real` is the same name before and after.
    let section = new[start..end]
        .replace("\nbatch_real = ", "\nreal_batch_size = ")
        .replace("\nbatch_synthetic = ", "\nsynthetic_batch_size = ");
    let old = format!("{}{section}{}", &new[..start], &new[end..]);
    let fixture = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/config-before-key-rename.toml"),
    )
    .expect("fixture");
    let (f_start, f_end) = lompo_section(&fixture);
    assert_eq!(
        section,
        &fixture[f_start..f_end],
        "the old binary's [lompo] section"
    );
    assert_ne!(old, new, "the run stored the new names");
    std::fs::write(&path, old).expect("write config.toml");
}

/// Every metric a run logged at updates up to `last` (`metrics.jsonl`: update, tag and value, without
/// the wall time and the throughput tags), in order.
pub fn logged_up_to(run: &std::path::Path, last: u64) -> Vec<(u64, String, String)> {
    let text = std::fs::read_to_string(run.join("metrics.jsonl")).expect("metrics.jsonl");
    text.lines()
        .map(|line| serde_json::from_str::<serde_json::Value>(line).expect("a JSON line"))
        .map(|v| {
            (
                v["step"].as_u64().expect("step"),
                v["tag"].as_str().expect("tag").to_string(),
                v["value"].to_string(),
            )
        })
        .filter(|(step, tag, _)| *step <= last && !tag.ends_with("_per_sec"))
        .collect()
}
