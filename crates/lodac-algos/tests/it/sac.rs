//! SAC end to end on `point_mass_risky` with tiny settings: it learns, it is deterministic, a resumed run
//! equals an uninterrupted one, and policy checkpoints give back the same actions.

use std::path::Path;

use lodac_algos::sac::{
    EpisodeFile, PolicyIndex, SacConfig, TrainOptions, TrainSummary, load_policy, policy_action,
    train,
};
use lodac_core::SeedTree;
use lodac_envs::{EnvConfig, RunOptions, episode_seeds, random_policy, run_episodes_with};
use lodac_nn::default_device;

type Log = Vec<(String, u64, f64)>;

fn tiny() -> SacConfig {
    SacConfig {
        hidden: vec![32, 32],
        batch_size: 32,
        learning_starts: 100,
        eval_every: 100,
        eval_episodes: 3,
        log_every: 50,
        ..SacConfig::default()
    }
}

fn options(dir: &Path, sac: SacConfig, total_steps: u64, resume: bool) -> TrainOptions {
    TrainOptions {
        env: EnvConfig {
            image_size: 16,
            ..EnvConfig::default()
        },
        sac,
        total_steps,
        dir: dir.to_path_buf(),
        resume,
        run_config: serde_json::json!({"test": true}),
    }
}

fn run(dir: &Path, sac: SacConfig, total: u64, resume: bool, seed: u64) -> (TrainSummary, Log) {
    let mut log = Log::new();
    let summary = train(
        &options(dir, sac, total, resume),
        &SeedTree::new(seed).child("sac"),
        &default_device(),
        &mut log,
    )
    .expect("train");
    (summary, log)
}

/// Metrics that do not depend on wall-clock time.
fn deterministic(log: &Log) -> Log {
    log.iter()
        .filter(|(t, _, _)| !t.ends_with("_per_sec"))
        .cloned()
        .collect()
}

fn episodes(dir: &Path) -> Vec<EpisodeFile> {
    let mut names: Vec<_> = std::fs::read_dir(dir.join("episodes"))
        .expect("episodes")
        .map(|e| e.expect("entry").path())
        .collect();
    names.sort();
    names
        .iter()
        .map(|p| serde_json::from_str(&std::fs::read_to_string(p).expect("read")).expect("json"))
        .collect()
}

#[test]
fn learns_point_mass_risky_beyond_a_random_policy() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sac = SacConfig {
        hidden: vec![64, 64],
        batch_size: 64,
        learning_starts: 500,
        eval_every: 1000,
        eval_episodes: 10,
        log_every: 100,
        // Per-step rewards are in [0, 1]: alpha = 1 (CleanRL's start) drowns them for thousands of steps.
        initial_alpha: 0.1,
        ..SacConfig::default()
    };
    let (summary, log) = run(dir.path(), sac, 3000, false, 0);
    let final_eval = summary
        .index
        .policies
        .last()
        .expect("eval")
        .eval_return_mean;
    // A uniform random policy on the same evaluation seeds.
    let opts = options(dir.path(), tiny(), 0, false);
    let seeds = episode_seeds(&SeedTree::new(0).child("sac").child("eval_env"), 10);
    let random = run_episodes_with(
        &opts.env,
        &seeds,
        |s| random_policy(2, s),
        RunOptions::default(),
    )
    .expect("random");
    let random_mean = random.iter().map(|r| r.ret).sum::<f64>() / random.len() as f64;
    let evals: Vec<f64> = summary
        .index
        .policies
        .iter()
        .map(|p| p.eval_return_mean)
        .collect();
    println!("random {random_mean:.1}, SAC evaluations {evals:?}");
    assert!(
        final_eval > random_mean + 15.0,
        "SAC {final_eval:.1} vs random {random_mean:.1}"
    );
    assert!(log.iter().any(|(t, _, _)| t == "train/critic_loss"));
    assert_eq!(summary.updates, 2500);
}

#[test]
fn same_seed_same_metrics_other_seed_other_metrics() {
    let (a, b, c) = (
        tempfile::tempdir().expect("a"),
        tempfile::tempdir().expect("b"),
        tempfile::tempdir().expect("c"),
    );
    let (_, la) = run(a.path(), tiny(), 300, false, 1);
    let (_, lb) = run(b.path(), tiny(), 300, false, 1);
    let (_, lc) = run(c.path(), tiny(), 300, false, 2);
    assert_eq!(deterministic(&la), deterministic(&lb));
    assert_ne!(deterministic(&la), deterministic(&lc));
    assert_eq!(episodes(a.path()), episodes(b.path()));
}

#[test]
fn resumed_run_equals_uninterrupted_run() {
    let (a, b) = (
        tempfile::tempdir().expect("a"),
        tempfile::tempdir().expect("b"),
    );
    // 250 is mid-episode (episodes are 100 steps) and after the warm-up; checkpoints every 100.
    let sac = SacConfig {
        eval_every: 125,
        ..tiny()
    };
    let (full, lfull) = run(a.path(), sac.clone(), 500, false, 3);
    let (first, mut lb) = run(b.path(), sac.clone(), 250, false, 3);
    assert_eq!(first.steps, 250);
    let (second, l2) = run(b.path(), sac, 500, true, 3);
    assert_eq!(second.resumed_from, 250);
    lb.extend(l2);
    assert_eq!(deterministic(&lfull), deterministic(&lb));
    assert_eq!(full.index, second.index);
    assert_eq!(full.updates, second.updates);
    assert_eq!(episodes(a.path()), episodes(b.path()));
    // The final policy's weights are identical (the files differ only in burn's random parameter ids).
    let weights = |d: &Path| {
        lodac_nn::CheckpointReader::open(d.join("checkpoints/policy-00000500.safetensors"))
            .expect("open")
            .tensors()
            .clone()
    };
    assert_eq!(weights(a.path()), weights(b.path()));
    // Resuming a finished run does nothing.
    let (again, l3) = run(b.path(), tiny(), 500, true, 3);
    assert_eq!(again.steps, 500);
    assert!(l3.is_empty(), "{l3:?}");
}

#[test]
fn policy_checkpoints_give_identical_actions_and_an_index() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (summary, _) = run(dir.path(), tiny(), 200, false, 4);
    let text =
        std::fs::read_to_string(dir.path().join("checkpoints/policies.json")).expect("index");
    let index: PolicyIndex = serde_json::from_str(&text).expect("json");
    assert_eq!(index, summary.index);
    assert_eq!(
        index.policies.iter().map(|p| p.step).collect::<Vec<_>>(),
        [100, 200]
    );
    let device = default_device();
    let (actor, meta) = load_policy(
        &dir.path().join("checkpoints").join(&index.policies[1].file),
        &device,
    )
    .expect("load");
    assert_eq!(meta["task"], "point_mass_risky");
    assert_eq!(meta["step"], 200);
    // Re-evaluating the loaded policy on the index's seeds gives the recorded returns.
    let opts = options(dir.path(), tiny(), 0, false);
    let policy = |o: &lodac_envs::Observation| policy_action(&actor, &o.state);
    let results =
        lodac_envs::run_episodes(&opts.env, &index.eval_seeds, &policy, RunOptions::default())
            .expect("eval");
    let returns: Vec<f64> = results.iter().map(|r| r.ret).collect();
    assert_eq!(returns, index.policies[1].eval_returns);
    // Episodes record T + 1 physics states that re-render.
    let eps = episodes(dir.path());
    assert_eq!(eps.len(), 2);
    assert_eq!(eps[0].physics_states.len(), eps[0].actions.len() + 1);
    assert_eq!(eps[1].start_step, 101);
}

#[test]
fn divergence_stops_with_an_error_naming_the_loss_and_step() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sac = SacConfig {
        critic_lr: 1e30,
        actor_lr: 1e30,
        ..tiny()
    };
    let mut log = Log::new();
    let err = train(
        &options(dir.path(), sac, 400, false),
        &SeedTree::new(0).child("sac"),
        &default_device(),
        &mut log,
    )
    .expect_err("diverges");
    let text = err.to_string();
    assert!(text.contains("SAC diverged: train/"), "{text}");
    assert!(text.contains(" at step "), "{text}");
    assert!(text.contains("policy-00000100.safetensors"), "{text}");
}
