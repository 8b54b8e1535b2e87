//! `lodac agent train` and `lodac eval` end to end on the debug preset: B_latent, synthetic rollouts,
//! updates, checkpoint, the evaluation report (deterministic and stochastic reward, normalized scores,
//! histograms, GIFs), and clear errors for a missing world model or agent.

use crate::common;

use common::{args, lodac, ok, stderr, stdout};

#[test]
fn trains_an_agent_and_evaluates_it_from_pixels() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let path = |p: &str| tmp.path().join(p).to_str().expect("utf8").to_string();
    let (data, wm, agent) = (path("data"), path("wm"), path("agent"));
    ok(lodac(&args(
        "dataset make --task point_mass_risky --policy scripted --stochastic --transitions 400 \
         --reference-episodes 2",
        &[("--out", &data)],
    )));
    common::train_debug_world_model(&data, &wm);
    let train = args(
        "agent train --algo lodac --preset debug",
        &[("--world-model", &wm), ("--run-dir", &agent)],
    );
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

/// `--resume` may change an agent's learning rates (here all of them to 1), and an agent driven to
/// NaN stops, naming the metric and its last good checkpoint (or saying that none exists yet), and
/// continues from that checkpoint with sane rates. The NaN is injected into one `B_latent` reward
/// (`LODAC_INJECT_NAN_AT_UPDATE`), so that it runs through each agent's real losses and update on
/// every CPU. Learning rates of 1 do not do that reliably for the agents: LODAC diverged after
/// 100-800 updates on an AVX-512 EPYC and stayed finite for 2000 on an AVX2 one (its temperature
/// stalls where Adam's squared gradient overflows), and the other agents clip their gradients
/// (docs/reliability.md). The world model's test drives it to NaN with a rate of 1.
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
        let base = |run: &str| -> Vec<String> {
            [
                "agent",
                "train",
                "--algo",
                algo,
                "--world-model",
                &wm,
                "--preset",
                "debug",
                "--run-dir",
                run,
                "--set",
                "agent.checkpoint_every=1",
            ]
            .map(String::from)
            .to_vec()
        };
        let run_with = |run: &str, extra: &[String], nan_at: Option<u64>| {
            common::lodac_injecting_nan(&[base(run), extra.to_vec()].concat(), nan_at)
        };
        let train = |extra: &[&str]| {
            let extra: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
            run_with(&run, &extra, None)
        };
        let rate_keys: &[&str] = match section {
            "lodac" => &["critic_lr", "actor_lr", "alpha_lr", "cql_alpha_lr"],
            "combo" => &["critic_lr", "actor_lr", "alpha_lr"],
            _ => &["critic_lr", "actor_lr"],
        };
        let resume = |iterations: u64, rate: &str| -> Vec<String> {
            let mut args = vec![
                "--resume".to_string(),
                "--set".to_string(),
                format!("agent.iterations={iterations}"),
            ];
            for key in rate_keys {
                args.extend(["--set".to_string(), format!("{section}.{key}={rate}")]);
            }
            args
        };

        // A run stopped by the NaN at `update`: its error, which names the update and the metric.
        let stopped_at = |out: &std::process::Output, update: u64| -> String {
            assert!(!out.status.success(), "{algo}: the NaN was not caught");
            let err = stderr(out);
            let at = format!("update {update}: ");
            assert!(err.contains(&at) && err.contains(" = NaN"), "{err}");
            err
        };
        // NaN before the first checkpoint: nothing to go back to.
        let err = stopped_at(&run_with(&path(&format!("{algo}-early")), &[], Some(5)), 5);
        assert!(
            err.contains("no agent checkpoint has been written yet"),
            "{err}"
        );

        ok(train(&[]));
        if algo == "lompo" {
            common::store_config_with_old_key_names(&tmp.path().join(algo));
        }
        // Every rate to 0.01 on resume (33 times the presets'; rates of 1 drive LODAC's metrics past
        // the divergence bound within tens of updates on some CPUs and not others, docs/reliability.md):
        // trains on from the debug preset's 2 iterations x 10 updates,
        // and the new rates are stored.
        let out = ok(run_with(&run, &resume(4, "0.01"), None));
        assert!(
            stdout(&out).contains("40 updates (20 this run)"),
            "{algo}: {}",
            stdout(&out)
        );
        let config = std::fs::read_to_string(tmp.path().join(algo).join("config.toml"))
            .expect("config.toml");
        assert!(
            config.contains("critic_lr = 0.01"),
            "{algo}: the new rate is stored"
        );
        // A NaN at update 45 stops the run, naming the metric and the checkpoint of update 40 ...
        let err = stopped_at(&run_with(&run, &resume(6, "0.01"), Some(45)), 45);
        assert!(
            err.contains("the last good checkpoint is")
                && err.contains("agent.safetensors (update 40;"),
            "{err}"
        );

        // ... from which a resume with sane rates trains on to the end.
        let out = ok(run_with(&run, &resume(6, "0.0003"), None));
        assert!(
            stdout(&out).contains("60 updates (20 this run)"),
            "{algo}: {}",
            stdout(&out)
        );
        // A NaN at the first update after a checkpoint (71, after update 70's) names the one
        // before (60): update 70's stays pending until an update from its weights is finite, since
        // a divergence shows one update after the weights went bad; it is never promoted or resumed
        // from.
        let err = stopped_at(&run_with(&run, &resume(8, "0.0003"), Some(71)), 71);
        assert!(err.contains("agent.safetensors (update 60;"), "{err}");
        let checkpoints = tmp.path().join(algo).join("checkpoints");
        assert!(checkpoints.join("agent.pending.safetensors").is_file());
        // The two checkpoints before the current one (60) are kept, and the one the last resume
        // with new learning rates started from (40, pinned), and the error lists them, for a run
        // that went bad over more than one checkpoint (docs/reliability.md): `--resume-from 40` goes
        // back to it and trains updates 41-60 again, to the same metrics.
        assert!(
            err.contains("older checkpoints in ",)
                && err.contains(
                    "steps 30, 40 (where the last resume with new learning rates started), 50"
                ),
            "{err}"
        );
        let before = common::logged_up_to(&tmp.path().join(algo), 60);
        let back = [
            resume(6, "0.0003"),
            vec!["--resume-from".into(), "40".into()],
        ]
        .concat();
        let out = ok(run_with(&run, &back, None));
        assert!(
            stdout(&out).contains("60 updates (20 this run)"),
            "{algo}: {}",
            stdout(&out)
        );
        assert_eq!(
            common::logged_up_to(&tmp.path().join(algo), 60),
            before,
            "{algo}: going back to update 40 changed what updates 41-60 log"
        );
        assert!(checkpoints.join("history/40").is_dir() && checkpoints.join("history/50").is_dir());
        // An update with no kept checkpoint is an error that lists those there are.
        let out = train(&["--resume-from", "30", "--set", "agent.iterations=6"]);
        assert!(
            !out.status.success(),
            "{algo}: an unknown checkpoint was accepted"
        );
        assert!(
            stderr(&out).contains("there are steps 40, 50, 60 (the current one)"),
            "{}",
            stderr(&out)
        );
        let done = "agent.iterations=6";
        // Other keys still may not change on resume.
        let out = train(&["--resume", "--set", done, "--set", "run.seed=9"]);
        assert!(!out.status.success(), "{algo}: a changed seed was accepted");
        // Another algorithm's section is not this agent's configuration: a change there (a new key
        // in a preset, say) resumes; the same change in its own section does not.
        let other = if section == "lodac" {
            "lompo.gamma=0.9"
        } else {
            "lodac.gamma=0.9"
        };
        ok(train(&["--resume", "--set", done, "--set", other]));
        let own = format!("{section}.gamma=0.9");
        let out = train(&["--resume", "--set", done, "--set", &own]);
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
