//! `lodac pipeline --preset debug` end to end with LODAC, LOMPO, COMBO and LODAC-O: every stage runs, the
//! results table is printed, and a second invocation reuses every finished stage while a changed LODAC
//! setting retrains only LODAC; two agents at a time give the same numbers; `--behaviour-run` takes an
//! existing SAC run instead of training one; `--dataset-dir` takes an existing dataset folder; `--plan`
//! names the same folders without running anything.

use crate::common;

use common::{lodac, ok, stdout};

#[test]
fn debug_pipeline_runs_every_stage_and_reuses_finished_ones() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let runs = format!("run.runs_dir={}", tmp.path().display());
    let record = tmp.path().join("record.json");
    let record_arg = record.to_str().expect("utf8");
    let args = common::args(
        "pipeline --task point_mass_risky --dataset medium --algo lodac,lompo,combo,lodac-o \
         --preset debug",
        &[("--set", &runs), ("--record", record_arg)],
    );
    let read_record = || -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(&record).expect("record")).expect("json")
    };
    let first = stdout(&ok(lodac(&args)));
    let first_record = read_record();
    for stage in [
        "behaviour",
        "dataset",
        "world_model",
        "agent:lodac",
        "eval:lodac",
        "agent:lompo",
        "eval:lompo",
        "agent:combo",
        "eval:combo",
        "agent:lodac-o",
        "eval:lodac-o",
    ] {
        assert!(first.contains(stage), "stage {stage} missing:\n{first}");
    }
    assert!(!first.contains("(reused)"), "{first}");
    assert!(first.contains("stochastic"), "{first}");

    let second = stdout(&ok(lodac(&args)));
    assert_eq!(second.matches("(reused)").count(), 11, "{second}");
    // The rerun's record keeps the time each stage took when it was made.
    let (made, kept) = (&first_record["stages"], &read_record()["stages"]);
    for (a, b) in made
        .as_array()
        .expect("stages")
        .iter()
        .zip(kept.as_array().expect("stages"))
    {
        assert_eq!(
            (&a["reused"], &b["reused"]),
            (&false.into(), &true.into()),
            "{b}"
        );
        assert_eq!(a["made_secs"], a["secs"], "{a}");
        assert_eq!(b["made_secs"], a["secs"], "{b}");
    }
    // `--plan` addresses the same folders without running anything: every stage done, each folder
    // one the run printed.
    let plan = stdout(&ok(lodac(&[&args[..], &["--plan"]].concat())));
    assert_eq!(plan.lines().count(), 11, "{plan}");
    for line in plan.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(words[1], "done", "{line}");
        assert!(
            first.contains(words[2]),
            "{} not in the run:\n{first}",
            words[2]
        );
    }
    // An unknown task is an error before any folder is made.
    let empty = tempfile::tempdir().expect("tempdir");
    let runs_empty = format!("run.runs_dir={}", empty.path().join("runs").display());
    common::fails_with(
        &[
            "pipeline",
            "--task",
            "nosuch",
            "--preset",
            "debug",
            "--set",
            &runs_empty,
        ],
        &["nosuch"],
    );
    assert!(!empty.path().join("runs").exists(), "a folder was made");
    // The same results table.
    let table = |s: &str| s[s.find("results").expect("table")..].to_string();
    assert_eq!(table(&first), table(&second));

    // Two agents at a time, from scratch in another folder: the same numbers.
    let tmp2 = tempfile::tempdir().expect("tempdir");
    let runs2 = format!("run.runs_dir={}", tmp2.path().display());
    let mut parallel_args = args.to_vec();
    parallel_args.truncate(parallel_args.len() - 2);
    parallel_args.extend([
        "--set",
        runs2.as_str(),
        "--set",
        "pipeline.parallel_agents=2",
    ]);
    let parallel = stdout(&ok(lodac(&parallel_args)));
    assert_eq!(
        table(&first),
        table(&parallel),
        "parallel_agents = 2 changed results"
    );

    // A different LODAC setting: only LODAC's agent and evaluation run again.
    let third = stdout(&ok(lodac(
        &[&args[..], &["--set", "lodac.critic_lr=0.001"]].concat(),
    )));
    assert_eq!(third.matches("(reused)").count(), 9, "{third}");

    // An existing SAC run as the behaviour policy: no behaviour training, a dataset made from it.
    let behaviour = std::fs::read_dir(tmp.path().join("pipeline"))
        .expect("pipeline folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("behaviour-"))
        })
        .expect("a behaviour stage folder");
    let behaviour = behaviour.to_str().expect("utf8");
    let given = |dataset: &str, run: &str| {
        lodac(&[
            "pipeline",
            "--task",
            "point_mass_risky",
            "--dataset",
            dataset,
            "--algo",
            "lompo",
            "--behaviour-run",
            run,
            "--preset",
            "debug",
            "--set",
            &runs,
        ])
    };
    let fourth = stdout(&ok(given("expert", behaviour)));
    assert!(fourth.contains("(given)"), "{fourth}");
    assert!(
        fourth.contains("[pipeline] dataset:"),
        "a new dataset:\n{fourth}"
    );
    // Errors: a dataset that needs no behaviour policy, and a folder that is not a SAC run.
    let out = given("mixed", behaviour);
    assert!(!out.status.success());
    assert!(
        common::stderr(&out).contains("--behaviour-run is only for"),
        "{}",
        common::stderr(&out)
    );
    let missing = tmp.path().join("no-such-run");
    let out = given("expert", missing.to_str().expect("utf8"));
    assert!(!out.status.success());
    assert!(
        common::stderr(&out).contains("policies.json"),
        "{}",
        common::stderr(&out)
    );
}

/// `--dataset-dir`: an existing dataset, stages addressed by its episode bytes (a copy of the folder
/// reuses the same world model); `--until world-model` stops there and a later run continues;
/// `--record` names every stage's folder.
#[test]
fn a_given_dataset_folder_is_addressed_by_its_episodes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let runs = format!("run.runs_dir={}", tmp.path().display());
    let data = tmp.path().join("data");
    common::make_random_dataset(&data, 300, 2);
    let record = tmp.path().join("record.json");
    let run = |dir: &std::path::Path, extra: &[&str]| {
        let mut args = vec![
            "pipeline",
            "--task",
            "point_mass_risky",
            "--dataset-dir",
            dir.to_str().expect("utf8"),
            "--algo",
            "lompo",
            "--preset",
            "debug",
            "--set",
            &runs,
            "--record",
            record.to_str().expect("utf8"),
        ];
        args.extend_from_slice(extra);
        lodac(&args)
    };
    let first = stdout(&ok(run(&data, &["--until", "world-model"])));
    assert!(first.contains("(given)"), "{first}");
    assert!(first.contains("world_model"), "{first}");
    assert!(
        !first.contains("agent:lompo"),
        "stopped before the agents:\n{first}"
    );
    let recorded: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).expect("record")).expect("json");
    let stages = recorded["stages"].as_array().expect("stages");
    assert_eq!(stages.len(), 2, "{stages:?}");
    let wm = stages[1]["dir"].as_str().expect("dir").to_string();

    // A copy of the folder elsewhere: the same world model, reused; then the agent.
    let copy = tmp.path().join("copy");
    std::fs::create_dir_all(&copy).expect("mkdir");
    for entry in std::fs::read_dir(&data).expect("ls") {
        let path = entry.expect("entry").path();
        std::fs::copy(&path, copy.join(path.file_name().expect("name"))).expect("copy");
    }
    let second = stdout(&ok(run(&copy, &[])));
    assert!(second.contains("agent:lompo"), "{second}");
    let recorded: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&record).expect("record")).expect("json");
    let stages = recorded["stages"].as_array().expect("stages");
    assert_eq!(stages[1]["dir"].as_str(), Some(wm.as_str()));
    assert_eq!(stages[1]["reused"], true);
    assert_eq!(recorded["reports"].as_array().expect("reports").len(), 1);

    // Another task's data, and --dataset-dir with --behaviour-run, are refused.
    let out = lodac(&[
        "pipeline",
        "--task",
        "cartpole_swingup",
        "--dataset-dir",
        data.to_str().expect("utf8"),
        "--preset",
        "debug",
        "--set",
        &runs,
    ]);
    assert!(!out.status.success());
    assert!(
        common::stderr(&out).contains("not of --task cartpole_swingup"),
        "{}",
        common::stderr(&out)
    );
    let out = lodac(&[
        "pipeline",
        "--task",
        "point_mass_risky",
        "--dataset-dir",
        data.to_str().expect("utf8"),
        "--behaviour-run",
        data.to_str().expect("utf8"),
    ]);
    assert!(!out.status.success());
}

/// Two pipelines on one `runs_dir` at once (as two experiment runners on a cluster): both finish with
/// the same results, and every stage is trained once, by one of them.
#[test]
fn two_pipelines_on_one_runs_dir_train_each_stage_once() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let runs = format!("run.runs_dir={}", tmp.path().display());
    let args = common::args(
        "pipeline --task point_mass_risky --dataset mixed --algo lodac,lompo --preset debug",
        &[("--set", &runs)],
    );
    let spawn = || {
        std::process::Command::new(env!("CARGO_BIN_EXE_lodac"))
            .args(&args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn lodac")
    };
    let first = spawn();
    // Start the second once the first holds a stage (its world model), so that they overlap.
    let started = std::time::Instant::now();
    let pipeline = tmp.path().join("pipeline");
    while !std::fs::read_dir(&pipeline).is_ok_and(|d| {
        d.flatten()
            .any(|e| e.file_name().to_string_lossy().starts_with("world-model-"))
    }) {
        assert!(
            started.elapsed().as_secs() < 60,
            "the first pipeline made no world model"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let second = spawn();
    let outputs = [first, second].map(|c| c.wait_with_output().expect("wait"));
    let texts: Vec<String> = outputs
        .iter()
        .map(|o| {
            assert!(o.status.success(), "{}", common::stderr(o));
            stdout(o)
        })
        .collect();
    assert!(
        texts[1].contains("being made by another process"),
        "the second did not wait:\n{}",
        texts[1]
    );
    let table = |s: &str| s[s.find("results").expect("table")..].to_string();
    assert_eq!(table(&texts[0]), table(&texts[1]));
    for entry in std::fs::read_dir(&pipeline)
        .expect("pipeline folder")
        .flatten()
    {
        let commands = entry.path().join("command.txt");
        if commands.is_file() {
            let text = std::fs::read_to_string(&commands).expect("command.txt");
            assert_eq!(
                text.lines().count(),
                1,
                "{} trained twice:\n{text}",
                entry.path().display()
            );
        }
    }
}
