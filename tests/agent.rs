//! `lodac agent train` and `lodac eval` end to end on the debug preset: B_latent, synthetic rollouts,
//! updates, checkpoint, the evaluation report (deterministic and stochastic reward, normalized scores,
//! histograms, GIFs), and clear errors for a missing world model or agent.

mod common;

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
    ok(lodac(&[
        "world-model",
        "train",
        "--dataset",
        &data,
        "--preset",
        "debug",
        "--run-dir",
        &wm,
    ]));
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
    assert!(stdout(&out).contains("20 updates"), "{}", stdout(&out));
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
    assert!(stdout(&out).contains("20 updates"), "{}", stdout(&out));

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
