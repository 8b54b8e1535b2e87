//! End to end: `lodac dataset make --kind expert|medium|expert_replay --from RUN` on a tiny SAC run
//! (debug preset, seconds): the datasets load and validate, the manifest names the behaviour, the
//! actions are the policy's, the replay frames are re-renders of the recorded physics, and bad inputs
//! are clear errors.

use crate::common;

use std::path::{Path, PathBuf};

use common::{lodac, ok, stderr};
use lodac_algos::sac::{EpisodeFile, PolicyIndex, load_policy, policy_action};
use lodac_data::{Dataset, DatasetKind, Manifest, validate};
use lodac_envs::{Env, EnvConfig};
use sha2::{Digest, Sha256};

/// A 300-step SAC run on point_mass_risky (evaluations at 100, 200, 300; three 100-step episodes),
/// rendered at 16 px: the datasets must render at their own 64 px.
fn sac_run(root: &Path) -> PathBuf {
    let run = root.join("run");
    ok(lodac(&common::args(
        "-q behaviour train --task point_mass_risky --steps 300 --preset debug --set env.image_size=16",
        &[("--run-dir", run.to_str().expect("utf-8"))],
    )));
    run
}

fn make(run: &Path, kind: &str, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "-q",
        "dataset",
        "make",
        "--kind",
        kind,
        "--from",
        run.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ];
    if !extra.contains(&"--transitions") {
        args.extend_from_slice(&["--transitions", "250"]);
    }
    args.extend_from_slice(extra);
    lodac(&args)
}

fn index(run: &Path) -> PolicyIndex {
    let text = std::fs::read_to_string(run.join("checkpoints/policies.json")).expect("index");
    serde_json::from_str(&text).expect("parse index")
}

fn sha256(path: &Path) -> String {
    let bytes = std::fs::read(path).expect("read");
    let digest = Sha256::digest(&bytes);
    format!(
        "sha256:{}",
        digest
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<String>()
    )
}

/// Load, validate, and check what every SAC-made dataset's manifest must say.
fn load_checked(dir: &Path, kind: DatasetKind) -> (Dataset, Manifest) {
    validate(dir).expect("validate");
    let ds = Dataset::load(dir).expect("load");
    let m = ds.manifest().expect("manifest").clone();
    assert_eq!(m.kind, kind);
    assert_eq!(m.task, "point_mass_risky");
    assert_eq!(m.transitions, 250);
    assert_eq!(ds.num_transitions(), 250);
    assert_eq!(m.image_size, [64, 64], "datasets render at 64 px");
    assert!(m.reference_returns.random.is_some());
    assert!(m.reference_returns.expert.is_some());
    assert!(
        m.behaviour_checkpoint
            .as_deref()
            .is_some_and(|h| h.starts_with("sha256:") && h.len() == 7 + 64),
        "{:?}",
        m.behaviour_checkpoint
    );
    assert!(m.behaviour.is_some());
    (ds, m)
}

#[test]
fn expert_and_medium_are_rollouts_of_the_chosen_checkpoints() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = sac_run(tmp.path());
    let idx = index(&run);
    let expert = idx.policies.last().expect("expert").clone();
    // Medium: the earlier checkpoint closest to half the expert's evaluation return.
    let half = 0.5 * expert.eval_return_mean;
    let earlier = &idx.policies[..idx.policies.len() - 1];
    let medium = earlier
        .iter()
        .min_by(|a, b| {
            (a.eval_return_mean - half)
                .abs()
                .total_cmp(&(b.eval_return_mean - half).abs())
        })
        .expect("medium")
        .clone();

    for (kind, dataset_kind, entry) in [
        ("expert", DatasetKind::Expert, &expert),
        ("medium", DatasetKind::Medium, &medium),
    ] {
        let out = tmp.path().join(kind);
        ok(make(&run, kind, &out, &["--deterministic-actions"]));
        let (ds, m) = load_checked(&out, dataset_kind);
        let policy_path = run.join("checkpoints").join(&entry.file);
        assert_eq!(m.behaviour_checkpoint, Some(sha256(&policy_path)), "{kind}");
        let b = m.behaviour.as_ref().expect("behaviour");
        assert_eq!(b.policy_file, entry.file, "{kind}");
        assert_eq!(b.policy_step, entry.step);
        assert_eq!(b.expert_eval_return, expert.eval_return_mean);
        assert_eq!(b.actions, "deterministic");
        assert!(Path::new(&b.run_dir).is_absolute(), "{}", b.run_dir);
        // Every stored action is the checkpoint's tanh(mean) at the previous row's state.
        let (actor, _) = load_policy(&policy_path, &lodac_nn::default_device()).expect("policy");
        for e in ds.episodes() {
            for t in 0..e.transitions() {
                let want = policy_action(&actor, e.state_at(t).expect("state"));
                let got = e.action_at(t + 1);
                for (a, w) in got.iter().zip(&want) {
                    assert!(
                        (a - w).abs() < 1e-5,
                        "{kind} row {}: {got:?} vs {want:?}",
                        t + 1
                    );
                }
            }
        }
    }

    // The default: sampled actions, recorded as such, and not the deterministic ones.
    let out = tmp.path().join("expert-sampled");
    ok(make(&run, "expert", &out, &[]));
    let (sampled, m) = load_checked(&out, DatasetKind::Expert);
    assert_eq!(m.behaviour.expect("behaviour").actions, "sampled");
    let det = Dataset::load(tmp.path().join("expert")).expect("load");
    assert_ne!(
        sampled.episodes()[0].action_at(1),
        det.episodes()[0].action_at(1)
    );
    // Same seed, same bytes (the sampling noise comes from the seed tree, not the backend's RNG).
    let again = tmp.path().join("expert-sampled-again");
    // The old flag is still accepted and changes nothing.
    ok(make(&run, "expert", &again, &["--sample-actions"]));
    let names = |dir: &Path| {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .expect("ls")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(names(&out), names(&again));
    for name in names(&out) {
        let (a, b) = (out.join(&name), again.join(&name));
        assert!(
            std::fs::read(a).expect("a") == std::fs::read(b).expect("b"),
            "{name} differs between two runs with the same seed"
        );
    }
}

#[test]
fn expert_replay_rerenders_the_recorded_training_episodes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = sac_run(tmp.path());
    let out = tmp.path().join("replay");
    ok(make(
        &run,
        "expert_replay",
        &out,
        &["--replay-part", "first"],
    ));
    let (ds, m) = load_checked(&out, DatasetKind::ExpertReplay);
    let expert = index(&run).policies.last().expect("expert").clone();
    assert_eq!(
        m.behaviour_checkpoint,
        Some(sha256(&run.join("checkpoints").join(&expert.file)))
    );
    let b = m.behaviour.as_ref().expect("behaviour");
    assert_eq!(b.actions, "recorded");
    assert_eq!(b.replay_part.as_deref(), Some("first"));
    assert_eq!(b.episodes_available, Some(3));
    assert_eq!(
        b.episode_files,
        [
            "train-000000.json",
            "train-000001.json",
            "train-000002.json"
        ]
    );
    assert!(b.episodes_sha256.as_deref().is_some_and(|h| h.len() == 71));
    assert_eq!(ds.num_episodes(), 3);

    let config = EnvConfig::default();
    for (e, name) in ds.episodes().iter().zip(&b.episode_files) {
        let text = std::fs::read_to_string(run.join("episodes").join(name)).expect("episode");
        let rec: EpisodeFile = serde_json::from_str(&text).expect("parse episode");
        // Images: a fresh 64 px environment restored to each recorded physics state renders the frame.
        let mut env = lodac_envs::make_task("point_mass_risky", 64).expect("env");
        for t in 0..e.len() {
            env.set_physics_state(&rec.physics_states[t])
                .expect("state");
            assert_eq!(env.render(), e.frame(t), "{name} row {t}: frame");
            assert_eq!(
                e.state_at(t).expect("state"),
                rec.states[t].as_slice(),
                "{name} row {t}: state"
            );
            if t > 0 {
                assert_eq!(e.action_at(t), rec.actions[t - 1].as_slice());
                assert_eq!(e.reward[t], rec.rewards_clean[t - 1]);
            }
        }
        // The recording itself is what the environment does: replaying its actions from its reset seed
        // reproduces its states and rewards.
        let mut env = lodac_envs::make("point_mass_risky", &config).expect("env");
        let obs = env.reset(rec.seed).expect("reset");
        assert_eq!(obs.state, rec.states[0]);
        for (k, a) in rec.actions.iter().enumerate() {
            let s = env.step(a).expect("step");
            assert_eq!(s.obs.state, rec.states[k + 1], "{name} step {k}: state");
            assert_eq!(s.info.reward_clean, rec.rewards_clean[k], "{name} step {k}");
        }
    }
    // The last episode is cut to the exact count.
    assert_eq!(ds.episodes()[2].transitions(), 50);

    // --stochastic relabels the replay like any dataset (and validate checks the penalties).
    let out = tmp.path().join("replay-stochastic");
    ok(make(&run, "expert_replay", &out, &["--stochastic"]));
    let (_, m) = load_checked(&out, DatasetKind::ExpertReplay);
    assert!(m.stochastic_reward.enabled);
    assert!(m.stochastic_reward.r_bar.is_some());
    assert_eq!(
        m.behaviour.expect("behaviour").replay_part.as_deref(),
        Some("spread")
    );
}

#[test]
fn bad_inputs_are_clear_errors() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = sac_run(tmp.path());
    let out = tmp.path().join("out");
    let fails = |o: std::process::Output, needle: &str| {
        assert!(!o.status.success(), "should fail: {needle}");
        let err = stderr(&o);
        assert!(err.contains(needle), "expected `{needle}` in: {err}");
        assert!(!out.exists(), "a failed make left {}", out.display());
    };
    fails(
        make(&tmp.path().join("missing"), "expert", &out, &[]),
        "does not exist",
    );
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).expect("mkdir");
    fails(
        make(&empty, "expert", &out, &[]),
        "no checkpoints/policies.json",
    );
    fails(
        make(&run, "medium", &out, &["--task", "cartpole_swingup"]),
        "--task cartpole_swingup does not match",
    );
    fails(
        make(&run, "expert_replay", &out, &["--transitions", "301"]),
        "recorded 300 transitions in 3 training episodes, fewer than the 301",
    );
    fails(
        make(&run, "expert", &out, &["--policy", "random"]),
        "cannot be used with",
    );
    fails(
        lodac(&[
            "dataset",
            "make",
            "--kind",
            "expert",
            "--out",
            out.to_str().expect("utf-8"),
        ]),
        "--from",
    );
    fails(
        make(&run, "expert_replay", &out, &["--deterministic-actions"]),
        "--deterministic-actions is for expert and medium",
    );
    fails(
        make(&run, "expert", &out, &["--set", "env.episode_steps=50"]),
        "differs from the behaviour run's",
    );
    std::fs::remove_dir_all(run.join("episodes")).expect("rm episodes");
    fails(make(&run, "expert_replay", &out, &[]), "has no episodes/");
}
