//! End to end: `lodac behaviour train` on the debug preset writes a complete run directory, refuses to
//! reuse it silently, and `--resume` of a finished run is a no-op that keeps the results.

use crate::common;

use common::lodac;

use std::path::Path;
use std::process::Output;

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn train(dir: &Path, extra: &[&str]) -> Output {
    let dir = dir.to_str().expect("utf-8 path");
    let mut args = vec![
        "-q",
        "behaviour",
        "train",
        "--task",
        "point_mass_risky",
        "--steps",
        "300",
        "--preset",
        "debug",
        "--set",
        "env.image_size=16",
        "--run-dir",
        dir,
    ];
    args.extend_from_slice(extra);
    lodac(&args)
}

#[test]
fn behaviour_train_writes_a_run_directory_and_resumes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    let out = train(&run, &[]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("final eval return"), "{}", text(&out));
    for f in [
        "config.toml",
        "command.txt",
        "run.json",
        "seeds.json",
        "metrics.csv",
        "metrics.jsonl",
        "checkpoints/policies.json",
        "checkpoints/policy-00000100.safetensors",
        "checkpoints/policy-00000300.safetensors",
        "checkpoints/resume.safetensors",
        "checkpoints/replay-00000300.f32",
        "episodes/train-000000.json",
        "episodes/train-000002.json",
    ] {
        assert!(run.join(f).is_file(), "missing {f}");
    }
    let config = std::fs::read_to_string(run.join("config.toml")).expect("config");
    assert!(
        config.contains("[sac]") && config.contains("point_mass_risky"),
        "{config}"
    );
    let seeds = std::fs::read_to_string(run.join("seeds.json")).expect("seeds");
    assert!(
        seeds.contains("sac/update") && seeds.contains("sac/eval_env/0"),
        "{seeds}"
    );
    let csv = std::fs::read_to_string(run.join("metrics.csv")).expect("csv");
    for tag in [
        "episode/return",
        "episode/length",
        "train/critic_loss",
        "train/q_mean",
        "train/actor_loss",
        "train/temperature_loss",
        "train/temperature",
        "train/entropy",
        "eval/return_mean",
        "speed/env_steps_per_sec",
        "speed/updates_per_sec",
    ] {
        assert!(csv.lines().next().expect("header").contains(tag), "{tag}");
    }
    let index = std::fs::read_to_string(run.join("checkpoints/policies.json")).expect("index");
    let rows_before = csv.lines().count();

    // Reusing the folder needs --resume or --force.
    let out = train(&run, &[]);
    assert!(!out.status.success());
    assert!(text(&out).contains("--resume"), "{}", text(&out));

    // Resuming a finished run trains nothing and keeps the results.
    let out = train(&run, &["--resume"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("(0 this run"), "{}", text(&out));
    let after = std::fs::read_to_string(run.join("checkpoints/policies.json")).expect("index");
    assert_eq!(index, after);
    let csv = std::fs::read_to_string(run.join("metrics.csv")).expect("csv");
    assert_eq!(csv.lines().count(), rows_before);
    let commands = std::fs::read_to_string(run.join("command.txt")).expect("commands");
    assert_eq!(commands.lines().count(), 2, "{commands}");

    // --force starts over.
    let out = train(&run, &["--force"]);
    assert!(out.status.success(), "{}", text(&out));
}
