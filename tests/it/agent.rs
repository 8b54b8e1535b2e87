//! `lodac agent train` and `lodac eval` end to end on the debug preset: B_latent, synthetic rollouts,
//! updates, checkpoint, the evaluation report (deterministic and stochastic reward, normalized scores,
//! histograms, GIFs), and clear errors for a missing world model or agent.

use crate::common;

use common::{lodac, ok, stderr, stdout};

#[test]
fn trains_an_agent_and_evaluates_it_from_pixels() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let path = |p: &str| tmp.path().join(p).to_str().expect("utf8").to_string();
    let (data, wm, agent) = (path("data"), path("wm"), path("agent"));
    ok(lodac(&[
        "dataset",
        "make",
        "--task",
        "point_mass_risky",
        "--policy",
        "scripted",
        "--stochastic",
        "--transitions",
        "400",
        "--reference-episodes",
        "2",
        "--out",
        &data,
    ]));
    common::train_debug_world_model(&data, &wm);
    let train = [
        "agent",
        "train",
        "--algo",
        "lodac",
        "--world-model",
        &wm,
        "--preset",
        "debug",
        "--run-dir",
        &agent,
    ];
    let out = ok(lodac(&train));
    assert!(
        stdout(&out).contains("20 updates (20 this run)"),
        "{}",
        stdout(&out)
    );
    let dir = tmp.path().join("agent");
    for file in [
        "config.toml",
        "inputs.json",
        "metrics.csv",
        "latent/b_latent.f32",
        "checkpoints/agent.safetensors",
    ] {
        assert!(dir.join(file).is_file(), "{file} missing");
    }
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).expect("csv");
    let header = csv.lines().next().expect("header");
    assert!(header.contains("train/critic_loss"), "{header}");
    assert!(header.contains("eval/return_mean"), "{header}");

    let out = ok(lodac(&["eval", "--run", &agent, "--episodes", "3"]));
    let text = stdout(&out);
    assert!(
        text.contains("deterministic") && text.contains("stochastic"),
        "{text}"
    );
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("eval/report.json")).expect("report"),
    )
    .expect("json");
    let results = report["results"].as_array().expect("results");
    assert_eq!(results.len(), 2);
    for r in results {
        assert_eq!(r["returns"].as_array().expect("returns").len(), 3);
        assert_eq!(r["risk_steps"].as_array().expect("risk_steps").len(), 3);
        assert!(r["summary"]["cvar_0_7"].as_f64().is_some());
        assert!(
            r["summary"]["normalized_mean"].as_f64().is_some(),
            "reference returns missing"
        );
    }
    for file in [
        "returns.csv",
        "return_histogram.png",
        "best.gif",
        "worst.gif",
        "paths.png",
    ] {
        assert!(
            dir.join("eval/stochastic").join(file).is_file(),
            "{file} missing"
        );
    }
    let csv = std::fs::read_to_string(dir.join("eval/deterministic/returns.csv")).expect("csv");
    assert!(
        csv.starts_with("episode,seed,return,clean_return,length,penalties,risk_steps\n"),
        "{csv}"
    );
    assert!(text.contains("risk steps"), "{text}");
    // Same seed, same evaluation.
    let again = ok(lodac(&["eval", "--run", &agent, "--episodes", "3"]));
    assert_eq!(stdout(&again), text);

    // The same directory is refused without --resume / --force; --resume of a finished run is a no-op
    // that keeps the agent.
    assert!(!lodac(&train).status.success());
    let out = ok(lodac(&[&train[..], &["--resume"]].concat()));
    assert!(
        stdout(&out).contains("20 updates (0 this run)"),
        "{}",
        stdout(&out)
    );

    let out = lodac(&[
        "agent",
        "train",
        "--world-model",
        "/nonexistent/wm",
        "--preset",
        "debug",
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("/nonexistent/wm"), "{}", stderr(&out));
    let out = lodac(&["eval", "--run", &wm]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("not an agent run directory"),
        "{}",
        stderr(&out)
    );
}

/// `--resume` may change an agent's learning rates. LODAC and LODAC-neutral driven to divergence that
/// way (all four of their rates at 1: the temperature's and the CQL multiplier's log-scalars run off,
/// and a gradient norm overflows, after 100-800 updates) stop, naming the metric and the last good
/// checkpoint, and that checkpoint loads at its update with the preset's rates (it is already run
/// off, so it cannot train on: docs/reliability.md). The other three agents stay finite
/// with every rate at 1 (gradient clipping and Adam's bounded steps; LOMPO measured to 10 000 updates;
/// its NaN at update 22 before session 18 was burn's ELU backward, `0 * inf` where `exp` overflowed,
/// fixed by `lodac_nn::elu`), so for them the test checks the resume with changed rates.
#[test]
fn a_resume_may_change_the_learning_rates_and_a_diverged_agent_continues_from_its_checkpoint() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let path = |p: &str| tmp.path().join(p).to_str().expect("utf8").to_string();
    let (data, wm) = (path("data"), path("wm"));
    common::make_random_dataset(tmp.path().join("data").as_path(), 400, 2);
    common::train_debug_world_model(&data, &wm);
    for (algo, section) in [
        ("lodac", "lodac"),
        ("lodac-neutral", "lodac"),
        ("lompo", "lompo"),
        ("combo", "combo"),
        ("lodac-o", "lodac_o"),
    ] {
        let run = path(algo);
        let train = |extra: &[&str]| {
            let mut args = vec![
                "agent",
                "train",
                "--algo",
                algo,
                "--world-model",
                &wm,
                "--preset",
                "debug",
                "--run-dir",
                &run,
                "--set",
                "agent.checkpoint_every=1",
            ];
            args.extend(extra);
            lodac(&args)
        };
        ok(train(&[]));
        if algo == "lompo" {
            common::store_config_with_old_key_names(&tmp.path().join(algo));
        }
        let diverges = section == "lodac";
        let mut rates = vec![
            format!("{section}.critic_lr=1"),
            format!("{section}.actor_lr=1"),
        ];
        if diverges {
            rates.push(format!("{section}.alpha_lr=1"));
            rates.push(format!("{section}.cql_alpha_lr=1"));
        }
        // 200 iterations of 10 updates give LODAC room to diverge (near update 100 on one debug
        // world model, 700-800 on another); the others stop at 4.
        let iterations = if diverges {
            "agent.iterations=200"
        } else {
            "agent.iterations=4"
        };
        let mut args = vec!["--resume", "--set", iterations];
        for rate in &rates {
            args.extend(["--set", rate.as_str()]);
        }
        let out = train(&args);
        // The iterations done when this branch ends: resuming to them trains nothing more.
        let done = if diverges {
            assert!(
                !out.status.success(),
                "{algo}: learning rates of 1 did not diverge"
            );
            let err = stderr(&out);
            assert!(err.contains(" = NaN") || err.contains(" = inf"), "{err}");
            assert!(err.contains("the last good checkpoint is"), "{err}");
            // The last good checkpoint is the last one written (every 10 updates) before the update
            // that failed, and it loads with the preset's rates. It cannot train on from there: the
            // log-scalars ran off over hundreds of updates, so that checkpoint is finite but already
            // diverged (critic loss about 1e19 at update 710 on this data), and its next updates
            // overflow at any rate. A sudden NaN from a healthy state (LOMPO's, before the ELU fix)
            // did continue from it (docs/reliability.md).
            let failed: u64 = err
                .split("update ")
                .nth(1)
                .and_then(|rest| rest.split(':').next())
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("no failing update in {err}"));
            let checkpoint = (failed - 1) / 10 * 10;
            let at_checkpoint = format!("agent.iterations={}", checkpoint / 10);
            let out = ok(train(&["--resume", "--set", &at_checkpoint]));
            assert!(
                stdout(&out).contains(&format!("{checkpoint} updates (0 this run)")),
                "{}",
                stdout(&out)
            );
            at_checkpoint
        } else {
            let out = ok(out);
            // Resumed at the debug preset's 2 iterations x 10 updates.
            assert!(
                stdout(&out).contains("40 updates (20 this run)"),
                "{algo}: {}",
                stdout(&out)
            );
            let config = std::fs::read_to_string(tmp.path().join(algo).join("config.toml"))
                .expect("config.toml");
            assert!(
                config.contains("critic_lr = 1.0"),
                "{algo}: the new rate is stored"
            );
            "agent.iterations=4".to_string()
        };
        // Other keys still may not change on resume.
        let out = train(&["--resume", "--set", &done, "--set", "run.seed=9"]);
        assert!(!out.status.success(), "{algo}: a changed seed was accepted");
        // Another algorithm's section is not this agent's configuration: a change there (a new key
        // in a preset, say) resumes; the same change in its own section does not.
        let other = if section == "lodac" {
            "lompo.gamma=0.9"
        } else {
            "lodac.gamma=0.9"
        };
        ok(train(&["--resume", "--set", &done, "--set", other]));
        let own = format!("{section}.gamma=0.9");
        let out = train(&["--resume", "--set", &done, "--set", &own]);
        assert!(
            !out.status.success(),
            "{algo}: a changed {own} was accepted"
        );
        assert!(
            stderr(&out).contains(&format!("{section}.gamma")),
            "{}",
            stderr(&out)
        );
    }
}
