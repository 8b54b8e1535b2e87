//! `lodac probe ...` and `lodac world-model eval`'s baselines end to end on the debug preset: each probe
//! prints its table, writes its JSON with the documented fields, is reproducible from its seed, and
//! refuses bad input with a message that names it.

use crate::common;

use common::{args, lodac, ok, stderr, stdout};

fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("read")).expect("json")
}

#[test]
fn probes_a_world_model_and_an_agent() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let path = |p: &str| tmp.path().join(p).to_str().expect("utf8").to_string();
    let (data, wm, agent) = (path("data"), path("wm"), path("agent"));
    // App. B's stochastic reward, so that `probe bc` reports both rewards.
    common::make_random_dataset_with(std::path::Path::new(&data), 400, 2, &["--stochastic"]);
    common::train_debug_world_model(&data, &wm);

    // Open-loop errors beside the two baselines.
    let out = ok(lodac(&[
        "world-model",
        "eval",
        "--run",
        &wm,
        "--sequences",
        "4",
    ]));
    assert!(stdout(&out).contains("last frame"), "{}", stdout(&out));
    let held = json(&tmp.path().join("wm/eval/held_out.json"));
    let errors = &held["errors"];
    for key in [
        "open_loop_image_mse",
        "open_loop_last_frame_mse",
        "open_loop_mean_image_mse",
    ] {
        assert_eq!(errors[key].as_array().expect(key).len(), 10, "{key}");
    }

    // Action sensitivity.
    let actions = [
        "probe",
        "actions",
        "--world-model",
        &wm,
        "--episodes",
        "3",
        "--starts",
        "32",
        "--horizon",
        "4",
    ];
    let out = ok(lodac(&actions));
    let text = stdout(&out);
    assert!(
        text.contains("recorded") && text.contains("negated"),
        "{text}"
    );
    let report = json(&tmp.path().join("wm/probe/actions.json"));
    let rows = report["result"]["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 12, "3 action choices x 4 steps");
    for key in [
        "reward_pred",
        "reward_data",
        "dist_posterior",
        "dist_posterior_deter",
        "dist_recorded",
    ] {
        assert!(rows[0][key].as_f64().is_some(), "{key}");
    }
    assert_eq!(stdout(&ok(lodac(&actions))), text, "same seed, same probe");

    // Errors by position.
    let out = ok(lodac(&[
        "probe",
        "position",
        "--world-model",
        &wm,
        "--episodes",
        "2",
        "--bin",
        "25",
    ]));
    assert!(stdout(&out).contains("image MSE"), "{}", stdout(&out));
    let report = json(&tmp.path().join("wm/probe/position.json"));
    let bins = report["result"]["bins"].as_array().expect("bins");
    // point_mass_risky episodes have 100 steps: rows 0..100 in 4 bins of 25 (and the last row).
    assert!(bins.len() >= 4, "{bins:?}");
    assert_eq!(bins[0]["start"], 0);
    assert_eq!(bins[1]["start"], 25);

    // Latent behaviour cloning, evaluated from pixels.
    let out = ok(lodac(&[
        "probe",
        "bc",
        "--world-model",
        &wm,
        "--updates",
        "30",
        "--hidden",
        "16",
        "--eval-episodes",
        "2",
    ]));
    assert!(stdout(&out).contains("from pixels"), "{}", stdout(&out));
    let report = json(&tmp.path().join("wm/probe/bc.json"));
    assert_eq!(report["returns"].as_array().expect("returns").len(), 2);
    assert!(report["fit"]["held_out_mse"].as_f64().is_some());
    assert!(report["summary"]["normalized_mean"].as_f64().is_some());
    // The penalty only subtracts: on the same episodes the stochastic return is at most the clean one.
    let clean = report["summary"]["mean"].as_f64().expect("clean mean");
    let noisy = report["summary_stochastic"]["mean"]
        .as_f64()
        .expect("stochastic mean");
    assert!(
        noisy <= clean + 1e-9,
        "stochastic {noisy} above clean {clean}"
    );
    assert!(
        stdout(&out).contains("stochastic reward"),
        "{}",
        stdout(&out)
    );

    // The model's reward along an agent's evaluation episodes.
    ok(lodac(&args(
        "agent train --algo lompo --preset debug",
        &[("--world-model", &wm), ("--run-dir", &agent)],
    )));
    let out = ok(lodac(&[
        "probe",
        "agent-reward",
        "--run",
        &agent,
        "--episodes",
        "2",
        "--horizon",
        "3",
    ]));
    assert!(stdout(&out).contains("imagined k=3"), "{}", stdout(&out));
    let report = json(&tmp.path().join("agent/probe/agent_reward.json"));
    let table = report["table"].as_array().expect("table");
    assert_eq!(table.len(), 4, "posterior and 3 imagined steps");
    // One posterior pair per step after the first of each episode (the first observation has no
    // reward before it).
    let lengths = report["lengths"].as_array().expect("lengths");
    let want: u64 = lengths
        .iter()
        .map(|l| l.as_u64().expect("length") - 1)
        .sum();
    assert_eq!(table[0]["pairs"].as_u64(), Some(want));

    // Bad input names the thing.
    let out = lodac(&["probe", "actions", "--world-model", &data]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("data"), "{}", stderr(&out));
    let out = lodac(&["probe", "actions", "--world-model", &wm, "--horizon", "500"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("500"), "{}", stderr(&out));
    let out = lodac(&["probe", "agent-reward", "--run", &wm]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("not an agent run directory"),
        "{}",
        stderr(&out)
    );
}
