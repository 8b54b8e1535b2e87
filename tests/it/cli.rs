//! End-to-end tests of the `lodac` binary as a user runs it.

use crate::common;

use common::{args, lodac, ok, stderr, stdout};

use std::path::Path;

#[test]
fn help_lists_commands_and_explains_layers() {
    let out = lodac(&["--help"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("config"), "{text}");
    assert!(
        text.contains("--preset") || text.contains("--set key=value"),
        "{text}"
    );
    for sub in [&["config", "--help"][..], &["config", "explain", "--help"]] {
        let out = lodac(sub);
        assert!(out.status.success(), "{sub:?}: {}", stderr(&out));
    }
}

#[test]
fn version_names_the_commit() {
    let out = lodac(&["--version"]);
    assert!(out.status.success());
    let text = stdout(&out);
    assert!(
        text.starts_with(&format!("lodac {}", env!("CARGO_PKG_VERSION"))),
        "{text}"
    );
    assert!(text.contains("commit: "), "{text}");
}

#[test]
fn explain_debug_preset_shows_sources() {
    let out = lodac(&[
        "config",
        "explain",
        "--preset",
        "debug",
        "--set",
        "run.seed=7",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("from preset `debug`"), "{text}");
    assert!(text.contains("seed = 7"), "{text}");
    assert!(text.contains("from --set run.seed=7"), "{text}");
}

#[test]
fn every_preset_resolves_and_show_round_trips() {
    let tmp = tempfile::tempdir().expect("tempdir");
    for preset in ["debug", "quick", "cpu", "paper"] {
        let out = lodac(&["config", "show", "--preset", preset]);
        assert!(out.status.success(), "{preset}: {}", stderr(&out));
        let shown = stdout(&out);
        let file = tmp.path().join(format!("{preset}.toml"));
        std::fs::write(&file, &shown).expect("write");
        let again = lodac(&["config", "show", "--config", file.to_str().expect("utf8")]);
        assert!(again.status.success(), "{preset}: {}", stderr(&again));
        assert_eq!(
            stdout(&again),
            shown,
            "{preset}: show output fed back must resolve the same"
        );
    }
}

/// A configuration written before the LOMPO batch keys were renamed (`lodac config show --preset
/// debug` at commit 9c6a03b) still resolves, to the same values under the new names, with a warning
/// that names the file and both names.
#[test]
fn a_config_file_with_old_key_names_resolves_under_the_new_names() {
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/config-before-key-rename.toml");
    let old = std::fs::read_to_string(&fixture).expect("fixture");
    assert!(
        old.contains("\nreal_batch_size = 32\n"),
        "the fixture uses the old names"
    );
    let out = ok(lodac(&[
        "config",
        "show",
        "--config",
        fixture.to_str().expect("utf8"),
    ]));
    let shown = stdout(&out);
    assert!(
        shown.contains("\nbatch_real = 32\nbatch_synthetic = 32\n"),
        "{shown}"
    );
    assert!(!shown.contains("real_batch_size"), "{shown}");
    let err = stderr(&out);
    assert!(
        err.contains("config-before-key-rename.toml")
            && err.contains("`lompo.real_batch_size` is now `lompo.batch_real`"),
        "{err}"
    );
    // One layer with both names is refused, naming both.
    let out = lodac(&[
        "config",
        "show",
        "--set",
        "lompo.real_batch_size=8",
        "--set",
        "lompo.batch_real=9",
    ]);
    assert!(out.status.success(), "two layers: the later one wins");
    assert!(
        stdout(&out).contains("\nbatch_real = 9\n"),
        "{}",
        stdout(&out)
    );
    let both = tempfile::NamedTempFile::new().expect("temp");
    std::fs::write(
        both.path(),
        "[lompo]\nreal_batch_size = 8\nbatch_real = 9\n",
    )
    .expect("write");
    let out = lodac(&[
        "config",
        "show",
        "--config",
        both.path().to_str().expect("utf8"),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("`lompo.real_batch_size`") && err.contains("`lompo.batch_real`"),
        "{err}"
    );
}

#[test]
fn bad_config_input_is_a_clear_error() {
    let out = lodac(&["config", "show", "--set", "run.sed=1"]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(err.contains("unknown config key `run.sed`"), "{err}");
    assert!(err.contains("did you mean `run.seed`"), "{err}");

    let out = lodac(&["config", "show", "--set", "log.progress_interval_secs=0.5"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains(">= 1"), "{}", stderr(&out));

    let out = lodac(&["config", "show", "--set", "run.seed=many"]);
    assert!(
        stderr(&out).contains("must be an integer"),
        "{}",
        stderr(&out)
    );

    let out = lodac(&["config", "show", "--config", "no/such/file.toml"]);
    assert!(
        stderr(&out).contains("no/such/file.toml"),
        "{}",
        stderr(&out)
    );

    let out = lodac(&["config", "show", "--preset", "nope"]);
    assert_eq!(out.status.code(), Some(2), "clap rejects unknown presets");
}

/// Mistakes a new user makes, each with the words its error must contain.
#[test]
fn command_line_mistakes_name_what_was_typed() {
    // One field of a tagged table keeps the others.
    let out = ok(lodac(&[
        "config",
        "show",
        "--preset",
        "cpu",
        "--set",
        "lodac.risk.alpha=0.5",
    ]));
    let shown = stdout(&out);
    assert!(
        shown.contains("[lodac.risk]\nkind = \"cvar\"\nalpha = 0.5"),
        "{shown}"
    );
    let cases: [(&[&str], &[&str]); 6] = [
        (
            &["config", "show", "--set", "lodac.risk.eta=0.5"],
            &[
                "eta",
                "`lodac.risk` (from --set lodac.risk.eta=0.5)",
                "kind=\"cvar\"",
            ],
        ),
        (
            &["config", "show", "--set", "lodac.critic_lr=fast"],
            &["lodac.critic_lr", "--set lodac.critic_lr=fast"],
        ),
        (
            &["config", "show", "--set", "lodac.nosuch=1"],
            &["lodac.nosuch", "--set"],
        ),
        (&["config", "show", "--set", "env.task=nosuch"], &["nosuch"]),
        (
            &[
                "pipeline",
                "--task",
                "point_mass_risky",
                "--algo",
                "lodac,nosuch",
            ],
            &["nosuch", "lompo"],
        ),
        (
            &["agent", "train", "--algo", "sac", "--world-model", "x"],
            &["sac", "lodac-o"],
        ),
    ];
    for (args, words) in cases {
        common::fails_with(args, words);
    }
}

#[test]
fn config_docs_file_is_current() {
    let committed = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/config.md");
    let tmp = tempfile::tempdir().expect("tempdir");
    let fresh = tmp.path().join("config.md");
    let out = lodac(&["config", "docs", "--out", fresh.to_str().expect("utf8")]);
    assert!(out.status.success(), "{}", stderr(&out));
    let fresh = std::fs::read_to_string(fresh).expect("read fresh");
    let committed = std::fs::read_to_string(&committed).unwrap_or_default();
    assert!(
        fresh == committed,
        "docs/config.md is stale: run `cargo run -- config docs` and commit it"
    );
}

#[test]
fn env_list_info_and_render_work() {
    let out = lodac(&["env", "list"]);
    assert!(out.status.success(), "{}", stderr(&out));
    for task in ["point_mass_risky", "cartpole_swingup", "walker_walk"] {
        assert!(stdout(&out).contains(task), "{}", stdout(&out));
    }
    let out = lodac(&["env", "info", "cartpole_swingup"]);
    assert!(
        out.status.success() && stdout(&out).contains("action"),
        "{}",
        stderr(&out)
    );
    let out = lodac(&["env", "info", "cartpole_swingp"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("cartpole_swingup"),
        "suggests: {}",
        stderr(&out)
    );

    let tmp = tempfile::tempdir().expect("tempdir");
    for task in ["point_mass_risky", "cartpole_swingup"] {
        let dir = tmp.path().join(task);
        let out = lodac(&[
            "env",
            "render",
            task,
            "--steps",
            "12",
            "--out",
            dir.to_str().expect("utf8"),
            "--set",
            "env.image_size=32",
        ]);
        assert!(out.status.success(), "{task}: {}", stderr(&out));
        assert!(dir.join("contact_sheet.png").is_file());
        assert!(dir.join("frame_0012.png").is_file());
    }
}

#[test]
fn dataset_inspect_and_validate_on_a_vd4rl_folder() {
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/lodac-data/tests/fixtures/vd4rl_64px");
    let tmp = tempfile::tempdir().expect("tempdir");
    let out_dir = tmp.path().join("inspect");
    let out = lodac(&[
        "dataset",
        "inspect",
        fixture.to_str().expect("utf8"),
        "--out",
        out_dir.to_str().expect("utf8"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("episodes 2"), "{}", stdout(&out));
    for png in ["reward_histogram.png", "return_histogram.png", "frames.png"] {
        assert!(out_dir.join(png).is_file(), "{png} missing");
    }
    let out = lodac(&["dataset", "validate", fixture.to_str().expect("utf8")]);
    assert!(out.status.success(), "{}", stderr(&out));

    // A truncated episode file makes validate fail naming the file.
    let broken = tmp.path().join("broken");
    std::fs::create_dir_all(&broken).expect("mkdir");
    for entry in std::fs::read_dir(&fixture).expect("ls") {
        let path = entry.expect("entry").path();
        let bytes = std::fs::read(&path).expect("read");
        let name = path.file_name().expect("name");
        std::fs::write(broken.join(name), &bytes[..bytes.len() / 2]).expect("write");
    }
    let out = lodac(&["dataset", "validate", broken.to_str().expect("utf8")]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains(".npz"), "{}", stderr(&out));
}

#[test]
fn dataset_make_is_valid_reproducible_and_calibrated() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let make = |name: &str| {
        let out_dir = tmp.path().join(name);
        let out = lodac(&args(
            "dataset make --task point_mass_risky --policy scripted --transitions 450 --stochastic \
             --reference-episodes 3 --set env.image_size=32",
            &[("--out", out_dir.to_str().expect("utf8"))],
        ));
        assert!(out.status.success(), "{}", stderr(&out));
        out_dir
    };
    let a = make("a");
    let out = lodac(&["dataset", "validate", a.to_str().expect("utf8")]);
    assert!(out.status.success(), "{}", stderr(&out));
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("manifest.json")).expect("read"))
            .expect("json");
    assert_eq!(manifest["transitions"], 450);
    let fraction = manifest["stochastic_reward"]["fraction_above"]
        .as_f64()
        .expect("fraction");
    assert!(
        (fraction - 0.5).abs() < 0.05,
        "r_bar calibration: {fraction}"
    );
    assert!(manifest["reference_returns"]["random"].is_number());
    // Same seed, same bytes.
    let b = make("b");
    for entry in std::fs::read_dir(&a).expect("ls") {
        let name = entry.expect("entry").file_name();
        assert_eq!(
            std::fs::read(a.join(&name)).expect("a"),
            std::fs::read(b.join(&name)).expect("b"),
            "{name:?} differs between two runs with the same seed"
        );
    }
    // An existing folder is never overwritten.
    let out = common::random_dataset_make(&a, 10, &[]);
    assert!(!out.status.success());
}

#[test]
fn a_dataset_another_process_is_making_is_refused_naming_that_process() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dest = tmp.path().join("d");
    let make = || common::random_dataset_make(&dest, 20, &["--set", "env.image_size=32"]);
    // This test process holds the claim that `dataset make` (and the pipeline's dataset stage) takes.
    let claim = lodac_log::run_dir::lock_folder(&tmp.path().join("d.claim")).expect("claim");
    let out = make();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let expected = format!(
        "being made by another lodac process, pid {}",
        std::process::id()
    );
    assert!(stderr(&out).contains(&expected), "{}", stderr(&out));
    assert!(
        !dest.exists(),
        "the refused command made {}",
        dest.display()
    );
    // Once the other process is gone, the same command makes it.
    drop(claim);
    let out = make();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(dest.join("manifest.json").is_file());
}

#[test]
fn a_closed_stdout_ends_the_command_quietly_with_status_141() {
    // `lodac env list | head -0`: the reader is gone before the first write. The pipe's read end is
    // dropped before the child starts, so every write gets EPIPE (no race with the reader).
    let (reader, writer) = std::io::pipe().expect("pipe");
    drop(reader);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lodac"))
        .args(["env", "list"])
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .expect("run lodac");
    let err = stderr(&out);
    assert_eq!(
        out.status.code(),
        Some(141),
        "status {:?}: {err}",
        out.status
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.is_empty(), "a broken pipe printed: {err}");
}

#[test]
fn bench_times_each_step_and_writes_the_shapes_the_peer_reads() {
    let dir = tempfile::tempdir().expect("tempdir");
    // The steps `cargo xtask bench` times, in its table's order.
    let listed = stdout(&ok(lodac(&["bench", "--list-steps"])));
    assert_eq!(
        listed.lines().collect::<Vec<_>>(),
        "world-model lodac lodac-neutral lompo combo lodac-o sac"
            .split_whitespace()
            .collect::<Vec<_>>(),
        "{listed}"
    );
    for step in [
        "world-model",
        "lodac-neutral",
        "lompo",
        "combo",
        "lodac-o",
        "sac",
    ] {
        // The SPEC: the configuration section the step trains with and its sizes.
        let spec = dir.path().join(format!("{step}.json"));
        let spec_arg = spec.to_str().expect("utf-8 path");
        ok(lodac(&[
            "bench", "--step", step, "--preset", "debug", "--spec", spec_arg,
        ]));
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&spec).expect("spec written")).expect("json");
        assert_eq!(v["step"], step, "{v}");
        assert_eq!(v["preset"], "debug", "{v}");
        assert_eq!(v["action_dim"], 6, "walker_walk's actions: {v}");
        assert!(v["config"].is_object(), "{v}");
        match step {
            "world-model" => assert_eq!(v["config"]["deter"], 16, "{v}"),
            "sac" => assert_eq!(v["obs_dim"], 24, "walker_walk's state: {v}"),
            // The debug world model's 16 deterministic + 8 stochastic features.
            _ => assert_eq!(v["feat_dim"], 24, "{v}"),
        }
        if step == "lodac-neutral" {
            assert_eq!(v["config"]["risk"]["kind"], "neutral", "{v}");
        }
    }
    // One timed step: the last stdout line is the JSON `cargo xtask bench` parses.
    let out = ok(lodac(&[
        "bench", "--step", "lodac", "--preset", "debug", "--reps", "2", "--warmup", "0", "-q",
    ]));
    let text = stdout(&out);
    let last = text.lines().last().expect("a line");
    let v: serde_json::Value = serde_json::from_str(last).expect("json line");
    assert_eq!(v["ms"].as_array().map(Vec::len), Some(2), "{v}");
    assert!(v["median_ms"].as_f64().is_some_and(|m| m > 0.0), "{v}");
    common::fails_with(
        &["bench", "--step", "ppo", "--preset", "debug"],
        &["unknown step `ppo`", "world-model", "lodac-o"],
    );
}

/// `run.device` names the backend; one this build lacks (`wgpu` without `--features wgpu`) is refused
/// with how to get it, before any stage starts or any folder is made, and a name that is no device
/// is named with the `--set` that gave it.
#[cfg(not(feature = "wgpu"))]
#[test]
fn a_device_this_build_lacks_is_refused_before_anything_is_written() {
    use common::fails_with;
    fails_with(
        &[
            "config",
            "show",
            "--preset",
            "debug",
            "--set",
            "run.device=gpu",
        ],
        &[
            "config key `run.device` in --set run.device=gpu",
            "expected `flex`, `wgpu`, `wgpu:N` or `cuda:N`",
        ],
    );
    let tmp = tempfile::tempdir().expect("tempdir");
    let runs = tmp.path().join("runs");
    let runs_dir = format!("run.runs_dir={}", runs.display());
    let wgpu = ["device `wgpu`", "--features wgpu"];
    fails_with(
        &[
            "pipeline",
            "--task",
            "point_mass_risky",
            "--preset",
            "debug",
            "--set",
            &runs_dir,
            "--set",
            "run.device=wgpu",
        ],
        &wgpu,
    );
    let run = tmp.path().join("sac");
    let run_arg = run.to_str().expect("utf-8");
    let behaviour = |device: &str| -> Vec<String> {
        [
            "behaviour",
            "train",
            "--task",
            "point_mass_risky",
            "--steps",
            "10",
            "--preset",
            "debug",
            "--set",
            device,
            "--run-dir",
            run_arg,
        ]
        .map(String::from)
        .to_vec()
    };
    let args = behaviour("run.device=wgpu");
    fails_with(&args.iter().map(String::as_str).collect::<Vec<_>>(), &wgpu);
    assert!(!runs.exists(), "the pipeline made {}", runs.display());
    assert!(!run.exists(), "behaviour train made {}", run.display());
    let args = behaviour("run.device=cuda:0");
    fails_with(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        &["device `cuda:0`", "downloads LLVM"],
    );
}
