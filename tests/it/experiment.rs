//! `lodac experiment`: a grid file is checked before anything runs, cells share stages, a failed cell
//! fails alone and is retried by a rerun, the report's aggregates follow from its cells, and the Slurm
//! scripts run the same stages.

use crate::common;

use std::path::Path;

use common::{lodac, ok, stderr, stdout};

/// A small grid: 2 datasets x 2 seeds x 1 algorithm on point_mass_risky, `debug` preset.
fn grid_file(dir: &Path, extra: &str) -> std::path::PathBuf {
    let runs = dir.join("runs");
    let file = dir.join("grid.toml");
    std::fs::write(
        &file,
        format!(
            r#"[experiment]
name = "grid"
task = "point_mass_risky"
datasets = ["mixed", "random"]
rewards = ["deterministic"]
algos = ["lodac"]
seeds = [0, 1]
preset = "debug"
eval_episodes = 3
set = ["run.runs_dir={}"]
{extra}
"#,
            runs.display()
        ),
    )
    .expect("write grid");
    file
}

/// The folder `lodac pipeline --plan` names for `stage` of one cell of [`grid_file`].
fn planned_dir(dir: &Path, dataset: &str, seed: u32, stage: &str) -> std::path::PathBuf {
    let runs = format!("run.runs_dir={}", dir.join("runs").display());
    let seed = format!("run.seed={seed}");
    let out = ok(lodac(&[
        "pipeline",
        "--task",
        "point_mass_risky",
        "--dataset",
        dataset,
        "--deterministic",
        "--preset",
        "debug",
        "--set",
        &runs,
        "--set",
        &seed,
        "--set",
        "pipeline.eval_episodes=3",
        "--plan",
    ]));
    let text = stdout(&out);
    let line = text
        .lines()
        .find(|l| l.split_whitespace().next() == Some(stage))
        .unwrap_or_else(|| panic!("no {stage} in the plan:\n{text}"));
    line.split_whitespace().last().expect("a folder").into()
}

#[test]
fn bad_grid_files_are_errors_that_name_the_key() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let file = grid_file(tmp.path(), "bogus = 1");
    common::fails_with(
        &["experiment", "status", file.to_str().expect("utf-8")],
        &["bogus"],
    );

    let status_fails = |text: &str, words: &[&str]| {
        let f = tmp.path().join("bad.toml");
        std::fs::write(&f, text).expect("write");
        common::fails_with(&["experiment", "status", f.to_str().expect("utf-8")], words);
    };
    let base = std::fs::read_to_string(&file)
        .expect("read")
        .replace("bogus = 1", "");
    status_fails(
        &base.replace(r#"algos = ["lodac"]"#, r#"algos = ["lodac", "nosuch"]"#),
        &["experiment.algos", "nosuch", "lompo"],
    );
    status_fails(
        &base.replace("seeds = [0, 1]", "seeds = [0, 0]"),
        &["experiment.seeds", "twice"],
    );
    status_fails(
        &base.replace("seeds = [0, 1]", "seeds = []"),
        &["experiment.seeds", "empty"],
    );
    status_fails(
        &base.replace(r#"rewards = ["deterministic"]"#, r#"rewards = ["noisy"]"#),
        &["experiment.rewards", "noisy"],
    );
    status_fails(
        &base.replace("task = \"point_mass_risky\"", "task = \"nosuch\""),
        &["nosuch"],
    );
    status_fails(&format!("{base}\n[slurm]\nqueue = \"x\"\n"), &["queue"]);
    // Nothing was made.
    assert!(!tmp.path().join("runs").exists());
}

#[test]
fn a_failed_cell_fails_alone_a_rerun_finishes_it_and_the_report_follows_from_the_cells() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let file = grid_file(tmp.path(), "");
    let file_arg = file.to_str().expect("utf-8");
    // Block the world model of random/seed1: a non-empty folder that is not a run.
    let blocked = planned_dir(tmp.path(), "random", 1, "world_model");
    std::fs::create_dir_all(&blocked).expect("mkdir");
    std::fs::write(blocked.join("precious.txt"), "not a run").expect("write");

    let out = lodac(&["-q", "experiment", "run", file_arg]);
    assert!(!out.status.success(), "a failed cell fails the run");
    let err = stderr(&out);
    assert!(
        err.contains("1 of 4 cells failed") && err.contains("deterministic/random/seed1/lodac"),
        "{err}"
    );
    let status = stdout(&ok(lodac(&["experiment", "status", file_arg])));
    assert!(
        status.contains("3 done") && status.contains("1 failed"),
        "{status}"
    );
    assert!(
        status.contains("failed deterministic/random/seed1/lodac"),
        "{status}"
    );

    // Partial report: three cells, the missing one named.
    let report = stdout(&ok(lodac(&["-q", "experiment", "report", file_arg])));
    assert!(report.contains("3 of 4 cells finished"), "{report}");
    assert!(report.contains("Missing cells (1): deterministic/random/seed1/lodac"));

    // Unblock and rerun: only the failed cell's stages run. A temporary file that a killed runner
    // left in `timings/` (what an atomic write leaves when killed before its rename) is removed by
    // the next write there.
    std::fs::remove_dir_all(&blocked).expect("unblock");
    let timings = tmp.path().join("runs/experiments/grid/timings");
    let stale = timings.join(".agent-old.json.4194304.tmp");
    std::fs::write(&stale, "{\"kind\":").expect("plant a stale temporary");
    let out = ok(lodac(&["-q", "experiment", "run", file_arg]));
    assert!(!stale.exists(), "the stale temporary in timings/ stayed");
    let text = stdout(&out);
    assert_eq!(
        text.matches("[pipeline] world model:").count(),
        1,
        "only the blocked world model is trained:\n{text}"
    );
    let status = stdout(&ok(lodac(&["experiment", "status", file_arg])));
    assert!(
        status.contains("4 done") && status.contains("nothing left"),
        "{status}"
    );

    // The report: each aggregate (2 seeds: the IQM is the plain mean) follows from the cells.
    ok(lodac(&["-q", "experiment", "report", file_arg]));
    let report_dir = tmp.path().join("runs/experiments/grid/report");
    for f in ["tables.md", "tables.tex", "iqm.png", "returns.png"] {
        assert!(report_dir.join(f).is_file(), "no {f}");
    }
    let cells = std::fs::read_to_string(report_dir.join("cells.csv")).expect("cells.csv");
    let aggregates =
        std::fs::read_to_string(report_dir.join("aggregates.csv")).expect("aggregates.csv");
    let column = |header: &str, name: &str| {
        header
            .split(',')
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    let cell_lines: Vec<Vec<&str>> = cells
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(cell_lines.len(), 4);
    let ch = cells.lines().next().expect("header");
    let ah = aggregates.lines().next().expect("header");
    for line in aggregates.lines().skip(1) {
        let row: Vec<&str> = line.split(',').collect();
        let dataset = row[column(ah, "dataset")];
        let normalized = row[column(ah, "normalized")] == "true";
        let score_column = if normalized {
            "normalized_mean"
        } else {
            "mean"
        };
        let scores: Vec<f64> = cell_lines
            .iter()
            .filter(|c| c[column(ch, "dataset")] == dataset)
            .map(|c| c[column(ch, score_column)].parse().expect("a number"))
            .collect();
        assert_eq!(scores.len(), 2);
        let iqm: f64 = row[column(ah, "mean_iqm")].parse().expect("a number");
        assert!(
            (iqm - (scores[0] + scores[1]) / 2.0).abs() < 1e-9,
            "{dataset}: IQM {iqm} of {scores:?}"
        );
        // Resampling two seeds gives {a, a}, {a, b}, {b, a}, {b, b} equally often: a quarter of the
        // resampled means are the smaller score and a quarter the larger, so the 2.5 and 97.5
        // percentiles are exactly those two scores.
        let lower: f64 = row[column(ah, "mean_lower")].parse().expect("a number");
        let upper: f64 = row[column(ah, "mean_upper")].parse().expect("a number");
        assert_eq!(lower, scores[0].min(scores[1]), "{dataset}");
        assert_eq!(upper, scores[0].max(scores[1]), "{dataset}");
    }
    // Each cell's mean is its agent's evaluation report's mean.
    let agent = planned_dir(tmp.path(), "mixed", 0, "eval:lodac");
    let eval: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(agent.join("eval/report.json")).expect("eval report"),
    )
    .expect("json");
    let det = eval["results"]
        .as_array()
        .expect("results")
        .iter()
        .find(|r| r["reward"] == "deterministic")
        .expect("deterministic results");
    let mean = det["summary"]["mean"].as_f64().expect("mean");
    let row = cell_lines
        .iter()
        .find(|c| c[column(ch, "dataset")] == "mixed" && c[column(ch, "seed")] == "0")
        .expect("mixed seed 0");
    let ours: f64 = row[column(ch, "mean")].parse().expect("a number");
    assert_eq!(ours, mean);
}

#[test]
fn a_stage_task_needs_its_prerequisites_and_slurm_scripts_run_the_stages() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let file = grid_file(
        tmp.path(),
        "[slurm]\npartition = \"cpu\"\ntime = \"00:05:00\"\nextra = [\"#SBATCH --mem=1G\"]\n",
    );
    let file_arg = file.to_str().expect("utf-8");
    let stage = |index: &str, words: &[&str]| {
        common::fails_with(
            &[
                "experiment",
                "run",
                file_arg,
                "--stage",
                "agent",
                "--index",
                index,
            ],
            words,
        )
    };
    stage("0", &["dataset stage is not finished"]);
    stage("9", &["has 4 agent stage(s)"]);

    // A stage folder whose lock another process holds shows its cells as running.
    let dataset = planned_dir(tmp.path(), "mixed", 0, "dataset");
    std::fs::create_dir_all(&dataset).expect("mkdir");
    let lock = std::fs::File::create(dataset.join(".lock")).expect("lock file");
    lock.lock().expect("lock");
    std::fs::write(dataset.join(".lock"), "4242\n").expect("pid");
    let status = stdout(&ok(lodac(&["experiment", "status", file_arg])));
    assert!(
        status.contains("1 running") && status.contains("running dataset"),
        "{status}"
    );
    drop(lock);
    let status = stdout(&ok(lodac(&["experiment", "status", file_arg])));
    assert!(status.contains("0 running"), "{status}");

    let out = ok(lodac(&[
        "experiment",
        "submit",
        file_arg,
        "--slurm",
        "--dry-run",
    ]));
    let scripts = stdout(&out);
    // No behaviour stage (mixed and random need none); 4 datasets, 4 world models, 4 agents, 4 evals.
    assert!(!scripts.contains("behaviour.sbatch"));
    for stage in ["dataset", "world-model", "agent", "eval"] {
        assert!(
            scripts.contains(&format!("{stage}.sbatch")),
            "no {stage} script"
        );
        assert!(scripts.contains(&format!("--stage {stage} --index \"$SLURM_ARRAY_TASK_ID\"")));
    }
    assert_eq!(scripts.matches("#SBATCH --array=0-3").count(), 4);
    assert!(scripts.contains("#SBATCH --partition=cpu") && scripts.contains("#SBATCH --mem=1G"));
    let out = lodac(&["experiment", "submit", file_arg]);
    assert!(stderr(&out).contains("--slurm"), "{}", stderr(&out));
}

#[test]
fn a_given_dataset_folder_is_addressed_as_pipeline_dataset_dir_addresses_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let data = tmp.path().join("data");
    common::make_random_dataset(&data, 200, 2);
    let data_arg = data.to_str().expect("utf-8");
    // Deterministic data given to a deterministic cell (random/seed0); the other cells make theirs.
    let file = grid_file(
        tmp.path(),
        &format!("[experiment.dataset_dirs]\n\"deterministic/random/seed0\" = \"{data_arg}\"\n"),
    );
    let file_arg = file.to_str().expect("utf-8");
    let runs = format!("run.runs_dir={}", tmp.path().join("runs").display());
    let plan = stdout(&ok(lodac(&[
        "pipeline",
        "--task",
        "point_mass_risky",
        "--dataset-dir",
        data_arg,
        "--preset",
        "debug",
        "--set",
        &runs,
        "--set",
        "run.seed=0",
        "--plan",
    ])));
    let wm = plan
        .lines()
        .find(|l| l.trim_start().starts_with("world_model"))
        .and_then(|l| l.split_whitespace().last())
        .expect("a world model folder")
        .to_string();
    // Train only the world models: the given dataset's is the pipeline's.
    for stage in ["dataset", "world-model"] {
        ok(lodac(&[
            "-q",
            "experiment",
            "run",
            file_arg,
            "--stage",
            stage,
        ]));
    }
    assert!(
        Path::new(&wm).join("done.json").is_file(),
        "{wm} not trained"
    );
    let status = stdout(&ok(lodac(&["experiment", "status", file_arg])));
    assert!(
        status.contains("4 pending") && status.contains("pending agent"),
        "{status}"
    );

    // Errors name the key: a cell that is not in the grid, a folder with no dataset, a dataset of
    // the other reward.
    let bad = |dirs: &str, words: &[&str]| {
        let f = grid_file(tmp.path(), &format!("[experiment.dataset_dirs]\n{dirs}\n"));
        common::fails_with(&["experiment", "status", f.to_str().expect("utf-8")], words);
    };
    bad(
        &format!("\"stochastic/random/seed0\" = \"{data_arg}\""),
        &["stochastic/random/seed0", "not a reward/dataset/seedN"],
    );
    // A given folder with no dataset yet: `run` refuses the grid, naming the key; `status` and
    // `report` show the other rows and list that row's cells as waiting and missing.
    let missing = tmp.path().join("nothing");
    let f = grid_file(
        tmp.path(),
        &format!(
            "[experiment.dataset_dirs]\n\"deterministic/random/seed1\" = \"{}\"\n",
            missing.display()
        ),
    );
    let f_arg = f.to_str().expect("utf-8");
    common::fails_with(
        &["experiment", "run", f_arg],
        &["deterministic/random/seed1", "no manifest.json"],
    );
    let status = stdout(&ok(lodac(&["experiment", "status", f_arg])));
    assert!(
        status.contains("waiting for its dataset: deterministic/random/seed1")
            && status.contains(
                "(4 cells: 0 done, 0 running, 3 pending, 0 failed, 1 waiting for a dataset)"
            ),
        "{status}"
    );
    let rows = status
        .lines()
        .filter(|l| l.trim_start().starts_with("deterministic/"))
        .count();
    assert_eq!(rows, 3, "{status}");
    let report_dir = tmp.path().join("report");
    ok(lodac(&[
        "experiment",
        "report",
        f_arg,
        "--out",
        report_dir.to_str().expect("utf-8"),
    ]));
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(report_dir.join("report.json")).expect("report.json"),
    )
    .expect("json");
    let listed = report["missing"].as_array().expect("missing");
    assert!(
        listed
            .iter()
            .any(|m| m == "deterministic/random/seed1/lodac"),
        "{report}"
    );
    let stochastic = tmp.path().join("stochastic-data");
    common::make_random_dataset_with(&stochastic, 200, 2, &["--stochastic"]);
    bad(
        &format!(
            "\"deterministic/random/seed1\" = \"{}\"",
            stochastic.display()
        ),
        &["a dataset with the stochastic reward, for a deterministic cell"],
    );
}
