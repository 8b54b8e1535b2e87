//! The SAC training loop: warm-up, one update per step, evaluation, checkpoints, recorded episodes.
//!
//! # Files (under the run directory given in [`TrainOptions::dir`])
//!
//! ```text
//! checkpoints/policy-{step:08}.safetensors   the actor at each evaluation (prefix `actor`); metadata
//!                                            `config` = {kind: "sac_policy", task, step, obs_dim,
//!                                            action_dim, sac, env, eval_return_mean, eval_return_std}
//! checkpoints/policies.json                  PolicyIndex: every policy checkpoint with its evaluation
//!                                            return (mean, std, per episode); written atomically
//! checkpoints/resume.safetensors             the full state at the last evaluation (see below)
//! checkpoints/replay-{step:08}.f32           the replay buffer of that state (ReplayBuffer::save layout)
//! episodes/train-{index:06}.json             every finished training episode (EpisodeFile)
//! ```
//!
//! The datasets stage takes the last policy as "expert", the one whose return is closest to half the
//! expert's as "medium", and re-renders the training episodes (`episodes/`, their physics states) for
//! "expert_replay".
//!
//! # Resuming
//!
//! `resume.safetensors` holds the networks, target, temperature and Adam moments
//! ([`SacLearner::add_to_checkpoint`]) and a blob `state` (JSON [`ResumeState`]): step, update count,
//! positions of the two random streams, the replay buffer's file and geometry, and the episode in
//! progress (its reset seed and the actions taken so far). On resume the episode in progress is
//! replayed from its seed with those actions (environments are deterministic), which restores the
//! environment exactly, wrappers included. A resumed run therefore produces the same numbers as an
//! uninterrupted one (tested). The replay file is written before the checkpoint that names it, and older
//! ones are deleted after, so a crash at any point leaves a consistent pair.
//!
//! # Random streams (children of the seed tree node passed in)
//!
//! `init` (network initialisation), `update` (batch indices, policy noise in updates), `act` (warm-up
//! actions and exploration noise), `train_env/{i}` (reset seed of training episode `i`), `eval_env/{i}`
//! (reset seeds of the evaluation episodes, the same at every evaluation).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use lodac_core::SeedTree;
use lodac_envs::{EnvConfig, Observation, RunOptions, episode_seeds, run_episodes};
use lodac_nn::{CheckpointReader, CheckpointWriter, Device};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::config::SacConfig;
use super::learner::{SacLearner, policy_action};
use crate::shared::MetricSink;
use lodac_data::ReplayBuffer;

/// The tag of each finished training episode's return (docs/metrics.md).
pub const EPISODE_RETURN_TAG: &str = "episode/return";

/// What [`EPISODE_RETURN_TAG`] was called before every algorithm logged one vocabulary (CleanRL's
/// name). A run directory written then keeps it in its metrics before the resume point, so whatever
/// reads episode returns back accepts both.
pub const OLD_EPISODE_RETURN_TAG: &str = "charts/episodic_return";

/// What to train.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// The environment (task and wrappers).
    pub env: EnvConfig,
    /// SAC's settings.
    pub sac: SacConfig,
    /// Agent steps to train in total (a resumed run continues up to this).
    pub total_steps: u64,
    /// The run directory (`checkpoints/` and `episodes/` are created in it).
    pub dir: PathBuf,
    /// Continue from `checkpoints/resume.safetensors`.
    pub resume: bool,
    /// The run's whole configuration, stored in checkpoint metadata.
    pub run_config: serde_json::Value,
}

/// One evaluated policy checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyIndexEntry {
    /// Agent step.
    pub step: u64,
    /// File name in `checkpoints/`.
    pub file: String,
    /// Mean evaluation return.
    pub eval_return_mean: f64,
    /// Standard deviation (population) of the evaluation returns.
    pub eval_return_std: f64,
    /// Every evaluation episode's return, in seed order.
    pub eval_returns: Vec<f64>,
}

/// `checkpoints/policies.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PolicyIndex {
    /// Task name.
    pub task: String,
    /// Reset seeds of the evaluation episodes (the same for every entry).
    pub eval_seeds: Vec<u64>,
    /// One entry per evaluation, by step.
    pub policies: Vec<PolicyIndexEntry>,
}

/// `episodes/train-{index:06}.json`: one finished training episode, enough to re-render its pixels and
/// rebuild its transitions. `T` = `actions.len()`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeFile {
    /// `"lodac-sac-episode-v1"`.
    pub format: String,
    /// Task name.
    pub task: String,
    /// Episode number in the run (0-based).
    pub index: u64,
    /// Reset seed.
    pub seed: u64,
    /// Global agent step of the first action (1-based: the run's steps are `1..=total`).
    pub start_step: u64,
    /// `T + 1` physics states ([`lodac_envs::Env::physics_state`]): after the reset, then after each step.
    pub physics_states: Vec<Vec<f64>>,
    /// `T + 1` low-dimensional observations aligned with `physics_states`.
    pub states: Vec<Vec<f32>>,
    /// `T` actions as executed (in `[-1, 1]`).
    pub actions: Vec<Vec<f32>>,
    /// `T` rewards.
    pub rewards: Vec<f32>,
    /// `T` clean rewards (before the stochastic reward wrapper, if any).
    pub rewards_clean: Vec<f32>,
    /// Whether the last step was terminal (not a truncation).
    pub terminated: bool,
    /// Sum of `rewards`.
    pub episode_return: f64,
}

/// The episode in progress, as stored in a resumable checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeInProgress {
    /// Episode number.
    pub index: u64,
    /// Reset seed.
    pub seed: u64,
    /// Global step of its first action.
    pub start_step: u64,
    /// Actions taken so far.
    pub actions: Vec<Vec<f32>>,
}

/// The `state` blob of `resume.safetensors`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ResumeState {
    /// Layout version (1).
    pub format: u32,
    /// Agent steps done.
    pub step: u64,
    /// Gradient updates done.
    pub updates: u64,
    /// Finished episodes.
    pub episodes: u64,
    /// Word position of the `update` stream (decimal).
    pub update_rng_word_pos: String,
    /// Word position of the `act` stream (decimal).
    pub act_rng_word_pos: String,
    /// Replay file name in `checkpoints/`.
    pub replay_file: String,
    /// Stored transitions.
    pub replay_len: usize,
    /// Next slot.
    pub replay_pos: usize,
    /// Capacity.
    pub replay_capacity: usize,
    /// Observation features.
    pub obs_dim: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// The episode in progress.
    pub episode: EpisodeInProgress,
}

/// What a training run did.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSummary {
    /// Agent steps done (in total).
    pub steps: u64,
    /// Gradient updates done (in total).
    pub updates: u64,
    /// Finished training episodes (in total).
    pub episodes: u64,
    /// The step this process started from (0 for a fresh run).
    pub resumed_from: u64,
    /// Every evaluation so far.
    pub index: PolicyIndex,
    /// Seconds this process trained.
    pub wall_secs: f64,
}

/// The current training episode and its record.
struct Episode {
    env: Box<dyn lodac_envs::Env>,
    index: u64,
    seed: u64,
    start_step: u64,
    obs: Observation,
    file: EpisodeFile,
}

impl Episode {
    fn start(
        config: &EnvConfig,
        seeds: &SeedTree,
        index: u64,
        start_step: u64,
    ) -> anyhow::Result<Self> {
        let mut env = lodac_envs::make(&config.task, config)?;
        let seed = seeds.child("train_env").index(index).seed_u64();
        let obs = env.reset(seed)?;
        let file = EpisodeFile {
            format: "lodac-sac-episode-v1".into(),
            task: config.task.clone(),
            index,
            seed,
            start_step,
            physics_states: vec![env.physics_state()],
            states: vec![obs.state.clone()],
            actions: Vec::new(),
            rewards: Vec::new(),
            rewards_clean: Vec::new(),
            terminated: false,
            episode_return: 0.0,
        };
        Ok(Self {
            env,
            index,
            seed,
            start_step,
            obs,
            file,
        })
    }

    /// Step and record; returns the step.
    fn step(&mut self, action: &[f32]) -> anyhow::Result<lodac_envs::Step> {
        let s = self.env.step(action)?;
        let f = &mut self.file;
        f.actions.push(action.to_vec());
        f.rewards.push(s.reward);
        f.rewards_clean.push(s.info.reward_clean);
        f.physics_states.push(self.env.physics_state());
        f.states.push(s.obs.state.clone());
        f.episode_return += s.reward as f64;
        f.terminated = s.terminated;
        self.obs = s.obs.clone();
        Ok(s)
    }
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let text = serde_json::to_string(value)?;
    lodac_core::fs::atomic_write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The checkpoint and episode folders of a run directory.
fn folders(dir: &Path) -> anyhow::Result<(PathBuf, PathBuf)> {
    let ck = dir.join("checkpoints");
    let ep = dir.join("episodes");
    for d in [&ck, &ep] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    Ok((ck, ep))
}

/// Run (or continue) a SAC training. `seeds` is the run's `sac` node of the seed tree; `device` the
/// (autodiff) device of the networks.
pub fn train(
    options: &TrainOptions,
    seeds: &SeedTree,
    device: &Device,
    sink: &mut dyn MetricSink,
) -> anyhow::Result<TrainSummary> {
    let sac = &options.sac;
    sac.validate().map_err(anyhow::Error::msg)?;
    options.env.validate()?;
    let started = Instant::now();
    let (ck_dir, ep_dir) = folders(&options.dir)?;
    let probe = lodac_envs::make(&options.env.task, &options.env)?;
    let obs_dim = probe.observation_spec().state_dim;
    let action_dim = probe.action_spec().dim;
    drop(probe);
    let eval_seeds = episode_seeds(&seeds.child("eval_env"), sac.eval_episodes as usize);
    let capacity = usize::try_from(sac.buffer_capacity).unwrap_or(usize::MAX);

    let mut learner = SacLearner::new(sac, obs_dim, action_dim, seeds, device);
    let mut act_rng: ChaCha8Rng = seeds.child("act").rng();
    let index_path = ck_dir.join("policies.json");
    let resume_path = ck_dir.join("resume.safetensors");

    let (mut step, mut episodes, mut buffer, mut episode, mut index) = if options.resume {
        let r = CheckpointReader::open(&resume_path)
            .with_context(|| "resuming (run without --resume to start over)".to_string())?;
        let state: ResumeState = serde_json::from_slice(
            r.bytes("state")
                .with_context(|| format!("{}: no `state` blob", resume_path.display()))?,
        )
        .with_context(|| format!("{}: `state` blob", resume_path.display()))?;
        if (state.obs_dim, state.action_dim) != (obs_dim, action_dim) {
            bail!(
                "{}: dims (obs {}, action {}) differ from the task's ({obs_dim}, {action_dim})",
                resume_path.display(),
                state.obs_dim,
                state.action_dim
            );
        }
        let wp = |s: &str| {
            s.parse::<u128>()
                .with_context(|| format!("{}: bad rng position `{s}`", resume_path.display()))
        };
        learner.load_from_checkpoint(&r, state.updates, wp(&state.update_rng_word_pos)?)?;
        act_rng.set_word_pos(wp(&state.act_rng_word_pos)?);
        let buffer = ReplayBuffer::load(
            &ck_dir.join(&state.replay_file),
            obs_dim,
            action_dim,
            state.replay_capacity,
            state.replay_len,
            state.replay_pos,
        )?;
        let e = &state.episode;
        let mut episode = Episode::start(&options.env, seeds, e.index, e.start_step)?;
        if episode.seed != e.seed {
            bail!("{}: episode seed mismatch", resume_path.display());
        }
        for a in &e.actions {
            let s = episode.step(a)?;
            if s.done() {
                bail!(
                    "{}: replaying the episode in progress ended it early (environment changed?)",
                    resume_path.display()
                );
            }
        }
        let text = std::fs::read_to_string(&index_path)
            .with_context(|| format!("reading {}", index_path.display()))?;
        let mut index: PolicyIndex = serde_json::from_str(&text)?;
        // Evaluations after the checkpoint (an interrupted run) are redone.
        index.policies.retain(|p| p.step <= state.step);
        (state.step, state.episodes, buffer, episode, index)
    } else {
        let index = PolicyIndex {
            task: options.env.task.clone(),
            eval_seeds: eval_seeds.clone(),
            policies: Vec::new(),
        };
        let buffer = ReplayBuffer::new(obs_dim, action_dim, capacity);
        let episode = Episode::start(&options.env, seeds, 0, 1)?;
        (0, 0, buffer, episode, index)
    };
    let resumed_from = step;
    if resumed_from > 0 {
        sink.resumed_at(resumed_from);
    }
    let last_good = |index: &PolicyIndex| {
        index.policies.last().map_or_else(
            || "none yet".to_string(),
            |p| ck_dir.join(&p.file).display().to_string(),
        )
    };

    let mut last = None;
    let mut timer = (Instant::now(), step, learner.updates());
    while step < options.total_steps {
        step += 1;
        let obs = episode.obs.state.clone();
        let action: Vec<f32> = if step <= sac.learning_starts {
            (0..action_dim)
                .map(|_| act_rng.random_range(-1.0f32..=1.0))
                .collect()
        } else {
            learner.act(&obs, &mut act_rng)
        };
        let s = episode.step(&action)?;
        buffer.push(&obs, &action, s.reward, &s.obs.state, s.terminated);
        if s.done() {
            let f = &episode.file;
            sink.scalar(EPISODE_RETURN_TAG, step, f.episode_return)?;
            sink.scalar("episode/length", step, f.actions.len() as f64)?;
            write_json(&ep_dir.join(format!("train-{:06}.json", episode.index)), f)?;
            episodes += 1;
            episode = Episode::start(&options.env, seeds, episode.index + 1, step + 1)?;
        }
        if step > sac.learning_starts {
            for _ in 0..sac.updates_per_step {
                let m = learner.update(&buffer);
                if let Some((tag, v)) = m.first_non_finite() {
                    bail!(
                        "SAC diverged: {tag} = {v} at step {step} (update {}); stopping without saving. \
                         The last good policy checkpoint is {} (resume from checkpoints/resume.safetensors \
                         with different settings, e.g. a lower learning rate)",
                        learner.updates(),
                        last_good(&index)
                    );
                }
                last = Some(m);
            }
        }
        if step % sac.log_every == 0 {
            if let Some(m) = last {
                for (name, v) in m.tagged() {
                    sink.scalar(&format!("train/{name}"), step, v as f64)?;
                }
            }
            let secs = timer.0.elapsed().as_secs_f64().max(1e-9);
            sink.scalar(
                "speed/env_steps_per_sec",
                step,
                (step - timer.1) as f64 / secs,
            )?;
            sink.scalar(
                "speed/updates_per_sec",
                step,
                (learner.updates() - timer.2) as f64 / secs,
            )?;
            timer = (Instant::now(), step, learner.updates());
        }
        let mut message = None;
        if step % sac.eval_every == 0 || step == options.total_steps {
            let actor = &learner.nets.actor;
            let policy = |o: &Observation| policy_action(actor, &o.state);
            let results = run_episodes(&options.env, &eval_seeds, &policy, RunOptions::default())?;
            let returns: Vec<f64> = results.iter().map(|r| r.ret).collect();
            let (mean, std) = mean_std(&returns);
            sink.scalar("eval/return_mean", step, mean)?;
            sink.scalar("eval/return_std", step, std)?;
            sink.flush()?;
            let file = format!("policy-{step:08}.safetensors");
            let meta = serde_json::json!({
                "kind": "sac_policy",
                "task": options.env.task,
                "step": step,
                "obs_dim": obs_dim,
                "action_dim": action_dim,
                "sac": sac,
                "env": options.env,
                "eval_return_mean": mean,
                "eval_return_std": std,
                "run": options.run_config,
            });
            let mut w = CheckpointWriter::new(step, meta);
            w.add_module("actor", actor);
            w.save(ck_dir.join(&file))?;
            index.policies.retain(|p| p.step != step);
            index.policies.push(PolicyIndexEntry {
                step,
                file,
                eval_return_mean: mean,
                eval_return_std: std,
                eval_returns: returns,
            });
            write_json(&index_path, &index)?;
            save_resume(
                &ck_dir,
                &learner,
                &buffer,
                &act_rng,
                &episode,
                step,
                episodes,
                &options.run_config,
            )?;
            message = Some(format!("eval return {mean:.1} ± {std:.1}"));
        }
        sink.progress(step, message.as_deref());
    }
    sink.flush()?;
    Ok(TrainSummary {
        steps: step,
        updates: learner.updates(),
        episodes,
        resumed_from,
        index,
        wall_secs: started.elapsed().as_secs_f64(),
    })
}

#[allow(clippy::too_many_arguments)]
fn save_resume(
    ck_dir: &Path,
    learner: &SacLearner,
    buffer: &ReplayBuffer,
    act_rng: &ChaCha8Rng,
    episode: &Episode,
    step: u64,
    episodes: u64,
    run_config: &serde_json::Value,
) -> anyhow::Result<()> {
    let replay_file = format!("replay-{step:08}.f32");
    buffer
        .save(&ck_dir.join(&replay_file))
        .with_context(|| format!("writing {replay_file}"))?;
    let (obs_dim, action_dim) = buffer.dims();
    let state = ResumeState {
        format: 1,
        step,
        updates: learner.updates(),
        episodes,
        update_rng_word_pos: learner.rng_word_pos().to_string(),
        act_rng_word_pos: act_rng.get_word_pos().to_string(),
        replay_file: replay_file.clone(),
        replay_len: buffer.len(),
        replay_pos: buffer.position(),
        replay_capacity: buffer.capacity(),
        obs_dim,
        action_dim,
        episode: EpisodeInProgress {
            index: episode.index,
            seed: episode.seed,
            start_step: episode.start_step,
            actions: episode.file.actions.clone(),
        },
    };
    let mut w = CheckpointWriter::new(step, run_config.clone());
    learner.add_to_checkpoint(&mut w);
    w.add_bytes("state", serde_json::to_vec(&state)?);
    w.save(ck_dir.join("resume.safetensors"))?;
    // Older replay files are no longer referenced.
    for entry in std::fs::read_dir(ck_dir)?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with("replay-") && name.ends_with(".f32") && name != replay_file {
            let _ = std::fs::remove_file(entry.path());
        }
    }
    Ok(())
}
