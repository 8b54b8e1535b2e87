//! Helpers shared by the end-to-end tests: run the real `lodac` binary and read its output.

#![allow(dead_code)] // each test file uses a subset

use std::process::{Command, Output};

/// Run `lodac` with `args` from the repository root.
pub fn lodac(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lodac"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run lodac")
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
    let (transitions, reference_episodes) =
        (transitions.to_string(), reference_episodes.to_string());
    let mut args = vec![
        "dataset",
        "make",
        "--task",
        "point_mass_risky",
        "--policy",
        "random",
        "--transitions",
        &transitions,
        "--reference-episodes",
        &reference_episodes,
        "--out",
        out.to_str().expect("utf8"),
    ];
    args.extend(extra);
    ok(lodac(&args));
}
