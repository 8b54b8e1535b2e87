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
    train_steps(dir, "300", extra)
}

fn train_steps(dir: &Path, steps: &str, extra: &[&str]) -> Output {
    let dir = dir.to_str().expect("utf-8 path");
    let mut args = common::args(
        "-q behaviour train --task point_mass_risky --preset debug --set env.image_size=16",
        &[("--steps", steps), ("--run-dir", dir)],
    );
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

    // A run written before a key was renamed stores the old name, and still resumes.
    common::store_config_with_old_key_names(&run);
    let out = train(&run, &["--resume"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("(0 this run"), "{}", text(&out));

    // A run written before `run.device` existed has no such key, and still resumes.
    let config_path = run.join("config.toml");
    let stored = std::fs::read_to_string(&config_path).expect("config");
    let without_device = stored.replace("device = \"flex\"\n", "");
    assert_ne!(without_device, stored, "the run stored its device");
    std::fs::write(&config_path, without_device).expect("write config");
    let out = train(&run, &["--resume"]);
    assert!(out.status.success(), "{}", text(&out));

    // --force starts over.
    let out = train(&run, &["--force"]);
    assert!(out.status.success(), "{}", text(&out));
}

/// The tags `lodac behaviour train` wrote before the vocabulary of docs/metrics.md, by their names
/// now (the twin critics' two tags each, merged now, are stood in for by the first).
const OLD_TAGS: [(&str, &str); 10] = [
    ("episode/return", "charts/episodic_return"),
    ("episode/length", "charts/episodic_length"),
    ("train/critic_loss", "losses/qf1"),
    ("train/q_mean", "losses/qf1_values"),
    ("train/actor_loss", "losses/actor"),
    ("train/temperature_loss", "losses/alpha"),
    ("train/temperature", "charts/alpha"),
    ("train/entropy", "charts/entropy"),
    ("speed/env_steps_per_sec", "charts/sps"),
    ("speed/updates_per_sec", "charts/updates_per_sec"),
];

fn old_name(tag: &str) -> &str {
    OLD_TAGS
        .iter()
        .find(|(new, _)| *new == tag)
        .map_or(tag, |(_, old)| old)
}

/// `(step, tag)` of every line of a run's metrics.jsonl.
fn jsonl_tags(run: &Path) -> Vec<(u64, String)> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .expect("metrics.jsonl")
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("a JSON line");
            (
                v["step"].as_u64().expect("step"),
                v["tag"].as_str().expect("tag").to_string(),
            )
        })
        .collect()
}

#[test]
fn a_run_written_with_the_old_tags_resumes_and_keeps_them_before_the_checkpoint() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = tmp.path().join("run");
    let out = train_steps(&run, "200", &[]);
    assert!(out.status.success(), "{}", text(&out));

    // Make it a run of a binary from before the rename: every tag back to its old name.
    let jsonl = run.join("metrics.jsonl");
    let old: String = std::fs::read_to_string(&jsonl)
        .expect("jsonl")
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).expect("a JSON line");
            let tag = old_name(v["tag"].as_str().expect("tag")).to_string();
            v["tag"] = tag.into();
            format!("{v}\n")
        })
        .collect();
    std::fs::write(&jsonl, old).expect("write jsonl");
    let csv_path = run.join("metrics.csv");
    let csv = std::fs::read_to_string(&csv_path).expect("csv");
    let (header, rows) = csv.split_once('\n').expect("a header");
    let header: Vec<&str> = header.split(',').map(old_name).collect();
    std::fs::write(&csv_path, format!("{}\n{rows}", header.join(","))).expect("write csv");

    let out = train_steps(&run, "300", &["--resume"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("(100 this run"), "{}", text(&out));
    let tags = jsonl_tags(&run);
    let is_new = |tag: &str| OLD_TAGS.iter().any(|(new, _)| *new == tag);
    let is_old = |tag: &str| OLD_TAGS.iter().any(|(_, old)| *old == tag);
    // The lines up to the checkpoint (step 200) keep the old names, the later ones have the new.
    assert!(tags.iter().all(|(step, tag)| !is_new(tag) || *step > 200));
    assert!(tags.iter().all(|(step, tag)| !is_old(tag) || *step <= 200));
    for (new, old) in [
        ("episode/return", "charts/episodic_return"),
        ("train/critic_loss", "losses/qf1"),
    ] {
        assert!(tags.iter().any(|(_, t)| t == new), "{new}");
        assert!(tags.iter().any(|(_, t)| t == old), "{old}");
    }
    let header = std::fs::read_to_string(&csv_path).expect("csv");
    let header: Vec<&str> = header.lines().next().expect("header").split(',').collect();
    assert!(header.contains(&"charts/episodic_return") && header.contains(&"episode/return"));
}
