//! `lodac pipeline --preset debug` end to end with LODAC, LOMPO, COMBO and LODAC-O: every stage runs, the
//! results table is printed, and a second invocation reuses every finished stage while a changed LODAC
//! setting retrains only LODAC; two agents at a time give the same numbers; `--behaviour-run` takes an
//! existing SAC run instead of training one.

mod common;

use common::{lodac, ok, stdout};

#[test]
fn debug_pipeline_runs_every_stage_and_reuses_finished_ones() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let runs = format!("run.runs_dir={}", tmp.path().display());
    let args = [
        "pipeline",
        "--task",
        "point_mass_risky",
        "--dataset",
        "medium",
        "--algo",
        "lodac,lompo,combo,lodac-o",
        "--preset",
        "debug",
        "--set",
        &runs,
    ];
    let first = stdout(&ok(lodac(&args)));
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
