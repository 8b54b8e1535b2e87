//! Algorithm 1's machinery without a real agent: `B_latent` (determinism, alignment, independence of
//! the encoding batch), synthetic rollouts (layout, LOMPO's penalty), evaluation from pixels
//! (reproducible, independent of which episodes run together), and exact resume of the loop, driven
//! by a small deterministic test agent.

use crate::common;

use lodac_algos::offline::{
    OfflineConfig, OfflineRun, RolloutPolicy, evaluate_policy, latent_buffer, push_rollout,
    synthetic_rollout, train_offline,
};
use lodac_algos::{HostBatch, LatentAgent, Metric, ReplayBuffer};
use lodac_core::SeedTree;
use lodac_data::Dataset;
use lodac_nn::{CheckpointError, CheckpointReader, CheckpointWriter, WorldModel, default_device};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;

fn all_rows(b: &ReplayBuffer) -> HostBatch {
    // Sampling with a fixed stream reads the same rows from two buffers of equal length.
    b.sample(b.len() * 2, &mut SeedTree::new(1).rng())
}

fn close(a: &[f32], b: &[f32], tol: f32) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

#[test]
fn b_latent_is_aligned_deterministic_and_independent_of_the_encoding_batch() {
    let data = common::random_action_dataset(60);
    let model = common::debug_world_model();
    let device = default_device();
    let seeds = SeedTree::new(2).child("b_latent");
    let one = latent_buffer(&model, &data, 1, &seeds, &device, |_| {});
    let again = latent_buffer(&model, &data, 1, &seeds, &device, |_| {});
    let grouped = latent_buffer(&model, &data, 4, &seeds, &device, |_| {});
    assert_eq!(one.len(), data.num_transitions());
    assert_eq!(all_rows(&one), all_rows(&again), "same seed, same buffer");
    let (a, b) = (all_rows(&one), all_rows(&grouped));
    assert!(
        close(&a.obs, &b.obs, 1e-4),
        "encoding 4 episodes at once changed the features"
    );
    assert_eq!(a.actions, b.actions);
    // Alignment: the first transition of episode 0 carries action[1] and reward[1] of the data, and its
    // next feature is the first feature of transition 1.
    let e0 = &data.episodes()[0];
    let rows = rows_in_order(&one);
    assert_eq!(&rows.actions[..2], &e0.action[2..4]);
    assert_eq!(rows.rewards[0], e0.reward[1]);
    let f = one.dims().0;
    assert_eq!(&rows.next_obs[..f], &rows.obs[f..2 * f]);
    let other = latent_buffer(
        &model,
        &data,
        1,
        &SeedTree::new(3).child("b_latent"),
        &device,
        |_| {},
    );
    assert_ne!(
        all_rows(&one).obs,
        all_rows(&other).obs,
        "the posterior noise follows the seed"
    );
}

/// The buffer's rows in slot order, via a save/load round trip of the raw file.
fn rows_in_order(b: &ReplayBuffer) -> HostBatch {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("b.f32");
    b.save(&path).expect("save");
    let bytes = std::fs::read(&path).expect("read");
    let v: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let (n, (f, a)) = (b.len(), b.dims());
    let mut at = 0;
    let mut take = |k: usize| {
        let out = v[at..at + k].to_vec();
        at += k;
        out
    };
    HostBatch {
        obs: take(n * f),
        actions: take(n * a),
        rewards: take(n),
        next_obs: take(n * f),
        terminals: take(n),
    }
}

#[test]
fn rollouts_fill_the_synthetic_buffer_step_major_with_the_penalty_applied() {
    let data = common::random_action_dataset(40);
    let model = common::debug_world_model();
    let device = default_device();
    let b_latent = latent_buffer(&model, &data, 8, &SeedTree::new(2), &device, |_| {});
    let mut rng: ChaCha8Rng = SeedTree::new(7).rng();
    let rollout = synthetic_rollout(
        &model,
        &b_latent,
        6,
        3,
        RolloutPolicy::Random,
        &mut rng,
        &device,
    );
    assert_eq!((rollout.starts, rollout.horizon), (6, 3));
    assert!(rollout.action.iter().all(|a| (-1.0..=1.0).contains(a)));
    assert!(rollout.penalty.iter().all(|&u| u >= 0.0 && u.is_finite()));
    let (f, a) = b_latent.dims();
    // Start states are rows of B_latent.
    let starts = &rollout.feat[..6 * f];
    let rows = rows_in_order(&b_latent);
    for start in starts.chunks_exact(f) {
        assert!(
            rows.obs.chunks_exact(f).any(|r| r == start),
            "a start state is not in B_latent"
        );
    }
    let mut plain = ReplayBuffer::new(f, a, 100);
    let mut penalised = ReplayBuffer::new(f, a, 100);
    push_rollout(&mut plain, &rollout, 0.0);
    push_rollout(&mut penalised, &rollout, 5.0);
    assert_eq!(plain.len(), 18);
    let (p, q) = (rows_in_order(&plain), rows_in_order(&penalised));
    for i in 0..18 {
        let want = rollout.reward[i] - 5.0 * rollout.penalty[i];
        assert!((q.rewards[i] - want).abs() < 1e-6);
        assert_eq!(p.rewards[i], rollout.reward[i]);
    }
    // Row (h = 1, start 2): feature h = 1 of start 2, next feature h = 2 of start 2.
    let row = 6 + 2;
    assert_eq!(
        &p.obs[row * f..(row + 1) * f],
        &rollout.feat[row * f..(row + 1) * f]
    );
    assert_eq!(
        &p.next_obs[row * f..(row + 1) * f],
        &rollout.feat[(row + 6) * f..(row + 7) * f]
    );
    assert!(p.terminals.iter().all(|&t| t == 0.0));
    // Same stream, same rollout.
    let again = synthetic_rollout(
        &model,
        &b_latent,
        6,
        3,
        RolloutPolicy::Random,
        &mut SeedTree::new(7).rng(),
        &device,
    );
    assert_eq!(again, rollout);
}

/// A fixed deterministic map of the feature, so that the actions depend on the filter: per row of
/// `feat [N, F]`, the tanh of the features `k` from the start and from the end.
fn feature_policy(k: usize) -> impl FnMut(&[f32], usize) -> Vec<f32> {
    move |feat: &[f32], n: usize| {
        let f = feat.len() / n;
        (0..n)
            .flat_map(|i| {
                let row = &feat[i * f..(i + 1) * f];
                [row[k].tanh(), row[f - 1 - k].tanh()]
            })
            .collect()
    }
}

#[test]
fn evaluation_from_pixels_is_reproducible_and_per_episode() {
    let model = common::debug_world_model();
    let device = default_device();
    let config = common::small_env();
    let seeds = [11u64, 12, 13];
    let noise = SeedTree::new(8);
    let mut policy = feature_policy(0);
    let all = evaluate_policy(&model, &config, &seeds, &noise, &mut policy, &device).expect("eval");
    let again =
        evaluate_policy(&model, &config, &seeds, &noise, &mut policy, &device).expect("eval");
    assert_eq!(all, again);
    assert_eq!(all.len(), 3);
    assert!(all.iter().all(|e| e.length == 12 && e.physics.len() == 13));
    // Episode 0 alone (same noise stream index 0) gives the same trajectory as in the batch.
    let alone =
        evaluate_policy(&model, &config, &seeds[..1], &noise, &mut policy, &device).expect("eval");
    assert!(
        (alone[0].ret - all[0].ret).abs() < 1e-4,
        "{} vs {}",
        alone[0].ret,
        all[0].ret
    );
}

/// `lodac eval` reports the deterministic reward from its stochastic pass: the same episodes with the
/// task's own reward must equal a pass without App. B's reward, bit for bit.
#[test]
fn the_stochastic_pass_without_its_reward_is_the_deterministic_pass() {
    let model = common::debug_world_model();
    let device = default_device();
    let deterministic = common::small_env();
    let mut stochastic = common::small_env();
    stochastic.stochastic_reward.enabled = true;
    // A threshold every reward is above and an even chance, so that the penalty strikes often.
    stochastic.stochastic_reward.r_bar = Some(-1e3);
    stochastic.stochastic_reward.p0 = 0.5;
    stochastic.stochastic_reward.seed = 5;
    let seeds = [21u64, 22, 23, 24];
    let noise = SeedTree::new(2);
    let mut policy = feature_policy(1);
    let with = evaluate_policy(&model, &stochastic, &seeds, &noise, &mut policy, &device)
        .expect("stochastic pass");
    let without = evaluate_policy(&model, &deterministic, &seeds, &noise, &mut policy, &device)
        .expect("deterministic pass");
    for (w, d) in with.iter().zip(&without) {
        assert_eq!(&w.without_reward_wrapper(), d);
        assert!(
            w.penalties > w.task_penalties,
            "App. B's penalty never struck"
        );
        assert!(w.ret < w.ret_clean);
        assert_eq!(d.penalties, d.task_penalties);
    }
}

/// A deterministic learner for the loop's tests: its "policy" is a bias vector moved by each update
/// towards the mean action of the batches, and its exploration noise comes from its own stream.
struct ToyAgent {
    bias: Vec<f32>,
    updates: u64,
    rng: ChaCha8Rng,
}

impl ToyAgent {
    fn new(action_dim: usize) -> Self {
        Self {
            bias: vec![0.0; action_dim],
            updates: 0,
            rng: SeedTree::new(21).rng(),
        }
    }
}

impl LatentAgent for ToyAgent {
    fn algo(&self) -> &'static str {
        "toy"
    }
    fn batch_sizes(&self) -> (usize, usize) {
        (8, 8)
    }
    fn update(&mut self, real: &HostBatch, synthetic: &HostBatch) -> Vec<Metric> {
        let a = self.bias.len();
        for (j, b) in self.bias.iter_mut().enumerate() {
            let rows = real
                .actions
                .iter()
                .chain(&synthetic.actions)
                .skip(j)
                .step_by(a);
            let mean = rows.sum::<f32>() / 16.0;
            *b = 0.9 * *b + 0.1 * mean + 0.01 * synthetic.rewards[0];
        }
        self.updates += 1;
        vec![("bias0", self.bias[0])]
    }
    fn act(&mut self, _feat: &[f32], n: usize) -> Vec<f32> {
        (0..n)
            .flat_map(|_| self.bias.clone())
            .map(|b| (b + self.rng.random_range(-0.5f32..0.5)).clamp(-1.0, 1.0))
            .collect()
    }
    fn mean_action(&self, _feat: &[f32], n: usize) -> Vec<f32> {
        (0..n).flat_map(|_| self.bias.clone()).collect()
    }
    fn updates(&self) -> u64 {
        self.updates
    }
    fn add_to_checkpoint(&self, w: &mut CheckpointWriter) {
        let state = serde_json::json!({
            "bias": self.bias,
            "updates": self.updates,
            "rng": self.rng.get_word_pos().to_string(),
        });
        w.add_bytes("toy", serde_json::to_vec(&state).expect("json"));
    }
    fn load_from_checkpoint(&mut self, r: &CheckpointReader) -> Result<(), CheckpointError> {
        let v: serde_json::Value =
            serde_json::from_slice(r.bytes("toy").unwrap_or_default()).expect("toy state");
        self.bias = serde_json::from_value(v["bias"].clone()).expect("bias");
        self.updates = v["updates"].as_u64().expect("updates");
        self.rng
            .set_word_pos(v["rng"].as_str().expect("rng").parse().expect("u128"));
        Ok(())
    }
}

fn loop_config(iterations: u64) -> OfflineConfig {
    OfflineConfig {
        iterations,
        actor_critic_steps: 5,
        rollout_batches: 1,
        rollout_starts: 4,
        horizon: 2,
        initial_synthetic: 16,
        synthetic_capacity: 40,
        encode_batch: 4,
        eval_every: 2,
        eval_episodes: 2,
        checkpoint_every: 2,
        log_every: 1,
    }
}

fn run_loop(
    dir: &std::path::Path,
    data: &Dataset,
    model: &WorldModel,
    iterations: u64,
    resume: bool,
) -> (ToyAgent, Vec<(String, u64, f64)>) {
    let cfg = loop_config(iterations);
    let run = OfflineRun {
        config: &cfg,
        model,
        dataset: data,
        eval_env: common::small_env(),
        penalty_lambda: 1.0,
        dir: dir.to_path_buf(),
        resume,
        pin_resume_point: false,
    };
    let mut agent = ToyAgent::new(2);
    let mut sink = Vec::new();
    train_offline(
        &run,
        &mut agent,
        &SeedTree::new(6),
        &default_device(),
        &mut sink,
    )
    .expect("train");
    (agent, sink)
}

#[test]
fn the_loop_resumed_from_a_checkpoint_equals_an_uninterrupted_one() {
    let data = common::random_action_dataset(40);
    let model = common::debug_world_model();
    let straight = tempfile::tempdir().expect("tempdir");
    let (full, full_log) = run_loop(straight.path(), &data, &model, 6, false);
    assert_eq!(full.updates, 30);
    let evals: Vec<_> = full_log
        .iter()
        .filter(|(t, _, _)| t == "eval/return_mean")
        .collect();
    assert_eq!(evals.len(), 3, "evaluations at iterations 2, 4, 6");

    let split = tempfile::tempdir().expect("tempdir");
    let (_, first_log) = run_loop(split.path(), &data, &model, 4, false);
    let (resumed, second_log) = run_loop(split.path(), &data, &model, 6, true);
    assert_eq!(resumed.bias, full.bias, "resumed agent differs");
    assert_eq!(resumed.updates, full.updates);
    let joined: Vec<_> = first_log.into_iter().chain(second_log).collect();
    assert_eq!(joined, full_log, "metrics of the resumed run differ");
    let synthetic: Vec<_> = std::fs::read_dir(split.path().join("checkpoints"))
        .expect("dir")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("synthetic-"))
        .collect();
    assert_eq!(synthetic.len(), 1, "older B_synthetic files are deleted");
}

/// A resume reads `latent/b_latent.json` and the agent checkpoint's `state` blob as outside bytes: a
/// corrupt geometry, or a `state` naming B_synthetic's file outside `checkpoints/` (a path, `..`), is
/// an error naming the file at fault, never a panic or a read elsewhere.
#[test]
fn a_resume_from_a_corrupt_geometry_or_state_is_an_error_naming_the_file() {
    let data = common::random_action_dataset(40);
    let model = common::debug_world_model();
    let dir = tempfile::tempdir().expect("tempdir");
    run_loop(dir.path(), &data, &model, 2, false);
    let cfg = loop_config(4);
    let resume = || {
        let run = OfflineRun {
            config: &cfg,
            model: &model,
            dataset: &data,
            eval_env: common::small_env(),
            penalty_lambda: 1.0,
            dir: dir.path().to_path_buf(),
            resume: true,
            pin_resume_point: false,
        };
        let mut agent = ToyAgent::new(2);
        let seeds = SeedTree::new(6);
        let mut sink: Vec<(String, u64, f64)> = Vec::new();
        let e = train_offline(&run, &mut agent, &seeds, &default_device(), &mut sink)
            .expect_err("a corrupt resume");
        format!("{e:#}")
    };

    let meta = dir.path().join("latent").join("b_latent.json");
    let geometry = std::fs::read(&meta).expect("geometry");
    std::fs::write(&meta, b"{\"transitions\": 40,").expect("write");
    let e = resume();
    assert!(
        e.contains("b_latent.json") && e.contains("not a B_latent geometry"),
        "{e}"
    );
    std::fs::write(&meta, &geometry).expect("restore");

    let ck = lodac_algos::offline::agent_checkpoint(dir.path());
    let r = CheckpointReader::open(&ck).expect("open");
    let mut state: serde_json::Value =
        serde_json::from_slice(r.bytes("state").expect("state")).expect("json");
    for name in ["../latent/b_latent.f32", "/etc/hostname", "..", ""] {
        state["synthetic_file"] = name.into();
        let mut w = CheckpointWriter::new(r.meta().step, r.meta().config.clone());
        w.add_bytes("toy", r.bytes("toy").expect("toy").to_vec())
            .add_bytes("state", serde_json::to_vec(&state).expect("json"));
        w.save(&ck).expect("save");
        let e = resume();
        assert!(
            e.contains("agent.safetensors") && e.contains("is not a file name"),
            "{name}: {e}"
        );
    }
}
