//! Algorithm 1's loop (paper App. D, lines 4-31) around any [`LatentAgent`].
//!
//! # Files (under [`OfflineRun::dir`])
//!
//! ```text
//! latent/b_latent.f32              B_latent (ReplayBuffer::save layout); built once, reused on resume
//! latent/b_latent.json             its geometry (lodac_data::LatentGeometry: transitions, feature
//!                                  and action sizes)
//! checkpoints/agent.safetensors    the agent (LatentAgent::add_to_checkpoint) and a `state` blob
//!                                  (OfflineState: iteration, B_synthetic's file and geometry)
//! checkpoints/synthetic-{it:06}.f32  B_synthetic at that checkpoint (older ones deleted after)
//! ```
//!
//! # Random streams (children of the seed tree node passed in)
//!
//! `b_latent/{episode}` (posterior noise of each dataset episode), `initial_rollout/{b}` (random-action
//! rollouts), `batches/{iteration}` (which rows each update gets), `rollout/{iteration}/{b}` (start
//! states, prior heads and noise of the policy rollouts), `eval/{i}` (posterior noise of evaluation
//! episode `i`), `eval_env` (their reset seeds). Each stream is a pure function of its index and the
//! agent checkpoints its own stream, so a resumed run continues exactly as an uninterrupted one.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use lodac_core::SeedTree;
use lodac_core::checkpoint_history::History;
use lodac_data::Dataset;
use lodac_envs::{EnvConfig, episode_seeds};
use lodac_nn::{CheckpointReader, CheckpointWriter, Device, WorldModel};
use serde::{Deserialize, Serialize};

use super::buffers::{RolloutPolicy, latent_buffer, push_rollout, synthetic_rollout};
use super::config::OfflineConfig;
use super::evaluate::evaluate_policy;
use crate::agent::LatentAgent;
use crate::shared::MetricSink;
use lodac_data::{LatentGeometry, ReplayBuffer};

/// What to train.
pub struct OfflineRun<'a> {
    /// Alg. 1's counts.
    pub config: &'a OfflineConfig,
    /// The pretrained world model (Alg. 1 lines 1-3).
    pub model: &'a WorldModel,
    /// The offline dataset the model was trained on.
    pub dataset: &'a Dataset,
    /// The environment of the evaluations during training (reward as the dataset's: stochastic or
    /// not).
    pub eval_env: EnvConfig,
    /// The reward penalty `lambda` on synthetic rewards (LOMPO's, or `lodac.penalty_lambda`; 0 for the
    /// other agents).
    pub penalty_lambda: f32,
    /// The run directory.
    pub dir: PathBuf,
    /// Keep the checkpoint this run resumes from as the pinned entry of its history
    /// ([`History::pin`]): the caller sets it when the resume changed a learning rate, so that the
    /// run can go back to it (`--resume-from`) if the new rate ruins it over many checkpoints.
    pub pin_resume_point: bool,
    /// Continue from `checkpoints/agent.safetensors`.
    pub resume: bool,
}

/// The `state` blob of the agent checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct OfflineState {
    /// Iterations completed.
    pub iteration: u64,
    /// `B_synthetic`'s file in `checkpoints/`.
    pub synthetic_file: String,
    /// Its stored transitions.
    pub synthetic_len: usize,
    /// Its next slot.
    pub synthetic_pos: usize,
}

/// What a training did.
#[derive(Clone, Debug)]
pub struct OfflineSummary {
    /// Iterations completed in total.
    pub iterations: u64,
    /// Updates in total.
    pub updates: u64,
    /// Updates done before this process (those of the checkpoint it resumed from; 0 for a new run).
    pub resumed_from: u64,
    /// `B_latent` transitions.
    pub latent_transitions: usize,
    /// `B_synthetic` transitions at the end.
    pub synthetic_transitions: usize,
    /// The last evaluation's mean return, if any.
    pub last_eval_return: Option<f64>,
    /// Seconds this process trained.
    pub wall_secs: f64,
}

/// The agent checkpoint of a run directory.
pub fn agent_checkpoint(dir: &Path) -> PathBuf {
    dir.join("checkpoints").join("agent.safetensors")
}

/// Build `B_latent` or load it from `latent/` if a previous invocation built it.
fn latent(
    run: &OfflineRun<'_>,
    seeds: &SeedTree,
    device: &Device,
    sink: &mut dyn MetricSink,
) -> anyhow::Result<ReplayBuffer> {
    let dir = run.dir.join("latent");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let (file, meta) = (dir.join("b_latent.f32"), dir.join("b_latent.json"));
    let feat_dim = run.model.rssm.deter_size() + run.model.rssm.stoch_size();
    let action_dim = run.dataset.action_dim();
    if run.resume && file.is_file() && meta.is_file() {
        return ReplayBuffer::load_with_geometry(&meta, &file, feat_dim, action_dim)
            .with_context(|| format!("resuming B_latent from {}", dir.display()));
    }
    let episodes = run.dataset.num_episodes();
    let buffer = latent_buffer(
        run.model,
        run.dataset,
        run.config.encode_batch,
        &seeds.child("b_latent"),
        device,
        |done| {
            sink.progress(
                0,
                Some(&format!("B_latent: {done}/{episodes} episodes encoded")),
            );
        },
    );
    buffer
        .save(&file)
        .with_context(|| format!("writing {}", file.display()))?;
    let geometry = LatentGeometry {
        transitions: buffer.len(),
        feat_dim,
        action_dim,
    };
    geometry
        .write(&meta)
        .with_context(|| format!("writing {}", meta.display()))?;
    Ok(buffer)
}

/// The environment variable of the fault-injection hook for reliability tests: with
/// `LODAC_INJECT_NAN_AT_UPDATE=N`, update `N` of an agent (its first `B_latent` row) or of the world
/// model (its first sequence's first step) gets a NaN reward, so that a NaN runs through the real
/// losses and update, as a corrupted input or an overflow would. Used by `tests/it/agent.rs` and
/// `tests/it/world_model.rs` to drive training to NaN from a healthy state on any CPU: learning rates
/// of 1 do so for the agents only on some CPUs, and they wreck the weights before a loss shows it
/// (docs/reliability.md). Unset in normal use; a value that is not a number is an error, not ignored.
pub const INJECT_NAN_ENV: &str = "LODAC_INJECT_NAN_AT_UPDATE";

/// The update of [`INJECT_NAN_ENV`], if set.
pub fn injected_nan_update() -> anyhow::Result<Option<u64>> {
    match std::env::var(INJECT_NAN_ENV) {
        Ok(v) => v
            .trim()
            .parse()
            .map(Some)
            .with_context(|| format!("{INJECT_NAN_ENV} = {v:?} is not an update number")),
        Err(_) => Ok(None),
    }
}

/// Run (or continue) Algorithm 1 with `agent` (built by the caller from the same config and seed as the
/// run being resumed). `seeds` is the run's `agent` node of the seed tree.
pub fn train_offline(
    run: &OfflineRun<'_>,
    agent: &mut dyn LatentAgent,
    seeds: &SeedTree,
    device: &Device,
    sink: &mut dyn MetricSink,
) -> anyhow::Result<OfflineSummary> {
    let cfg = run.config;
    cfg.validate().map_err(anyhow::Error::msg)?;
    let inject_nan_at = injected_nan_update()?;
    let started = Instant::now();
    let ck_dir = run.dir.join("checkpoints");
    std::fs::create_dir_all(&ck_dir).with_context(|| format!("creating {}", ck_dir.display()))?;
    let ck_path = agent_checkpoint(&run.dir);
    // As the world model's: a checkpoint is first written as pending and becomes the checkpoint only
    // when the next update's metrics are finite, so that a divergence (which the metrics show one
    // update after the weights went bad) never names, or resumes from, the weights that diverged. A
    // pending file left by a killed run was never checked: drop it (its B_synthetic file goes at the
    // next promotion).
    let pending = ck_path.with_file_name(PENDING_CHECKPOINT);
    lodac_core::fs::remove_if_present(&pending)
        .with_context(|| format!("removing {}", pending.display()))?;
    // The pending checkpoint's B_synthetic file and update, once written.
    let mut pending_synthetic: Option<(String, u64)> = None;
    // The checkpoints before the current one (`--resume-from`), and the current one's B_synthetic
    // file and update.
    let history = History::new(&ck_dir);
    let mut current: Option<(String, u64)> = None;
    let b_latent = latent(run, seeds, device, sink)?;
    if b_latent.is_empty() {
        bail!("B_latent is empty: the dataset has no transitions");
    }
    let (feat_dim, action_dim) = b_latent.dims();
    let capacity = usize::try_from(cfg.synthetic_capacity).unwrap_or(usize::MAX);
    let per_batch = cfg.rollout_starts * cfg.horizon;

    let (mut iteration, mut synthetic) = if run.resume && ck_path.is_file() {
        let r = CheckpointReader::open(&ck_path)?;
        let state: OfflineState = serde_json::from_slice(
            r.bytes("state")
                .with_context(|| format!("{}: no `state` blob", ck_path.display()))?,
        )
        .with_context(|| format!("{}: `state` blob", ck_path.display()))?;
        agent
            .load_from_checkpoint(&r)
            .with_context(|| format!("resuming the agent from {}", ck_path.display()))?;
        // `save` writes a bare file name; anything else (a path, `..`) would read outside
        // `checkpoints/`.
        let plain = Path::new(&state.synthetic_file)
            .file_name()
            .is_some_and(|n| n == state.synthetic_file.as_str());
        if !plain {
            bail!(
                "{}: `state` blob: B_synthetic's file {:?} is not a file name in {}",
                ck_path.display(),
                state.synthetic_file,
                ck_dir.display()
            );
        }
        let file = ck_dir.join(&state.synthetic_file);
        let synthetic = ReplayBuffer::load(
            &file,
            feat_dim,
            action_dim,
            capacity,
            state.synthetic_len,
            state.synthetic_pos,
        )
        .with_context(|| format!("loading B_synthetic from {}", file.display()))?;
        current = Some((state.synthetic_file.clone(), agent.updates()));
        if run.pin_resume_point {
            history
                .pin(agent.updates(), &[&ck_path, &file])
                .with_context(|| format!("pinning {} in the history", ck_path.display()))?;
        }
        (state.iteration, synthetic)
    } else {
        // Alg. 1 lines 8-16: random-action rollouts until `initial_synthetic` transitions exist.
        let mut synthetic = ReplayBuffer::new(feat_dim, action_dim, capacity);
        let batches = cfg.initial_synthetic.div_ceil(per_batch as u64);
        for b in 0..batches {
            let mut rng = seeds.child("initial_rollout").index(b).rng();
            let rollout = synthetic_rollout(
                run.model,
                &b_latent,
                cfg.rollout_starts,
                cfg.horizon,
                RolloutPolicy::Random,
                &mut rng,
                device,
            );
            push_rollout(&mut synthetic, &rollout, run.penalty_lambda);
        }
        (0, synthetic)
    };
    // Random-action rollouts do not update the agent: a new run starts at 0.
    let resumed_from = agent.updates();
    if resumed_from > 0 {
        sink.resumed_at(resumed_from);
    }

    let eval_seeds = episode_seeds(&seeds.child("eval_env"), cfg.eval_episodes);
    let (real_rows, synthetic_rows) = agent.batch_sizes();
    let mut last_eval = None;
    while iteration < cfg.iterations {
        // Lines 18-22: actor-critic updates on batches from both buffers.
        let mut rng = seeds.child("batches").index(iteration).rng();
        for _ in 0..cfg.actor_critic_steps {
            let mut real = b_latent.sample(real_rows, &mut rng);
            if inject_nan_at == Some(agent.updates() + 1) {
                real.rewards[0] = f32::NAN;
            }
            let model = synthetic.sample(synthetic_rows, &mut rng);
            let metrics = agent.update(&real, &model);
            let updates = agent.updates();
            if let Some((tag, value)) = metrics
                .iter()
                .find(|(_, v)| crate::shared::diverged(f64::from(*v)))
            {
                let beyond = if value.is_finite() {
                    format!(
                        " (beyond +-{:e}: diverged)",
                        crate::shared::DIVERGENCE_BOUND
                    )
                } else {
                    String::new()
                };
                if ck_path.is_file() {
                    // The checkpoint a divergence names: the current one (the one resumed from, or
                    // the last promoted).
                    let good_update = current.as_ref().map_or(resumed_from, |(_, u)| *u);
                    bail!(
                        "update {updates}: {tag} = {value}{beyond}; the last good checkpoint is {} (update \
                         {good_update}; `--resume` continues from it, also with lower learning \
                         rates, e.g. `--resume --set <algorithm section>.critic_lr=...`){}",
                        ck_path.display(),
                        history
                            .describe()
                            .map_or(String::new(), |h| format!("; {h}"))
                    );
                }
                bail!(
                    "update {updates}: {tag} = {value}{beyond}; no agent checkpoint has been written yet, so \
                     start again with other settings (`--force`)"
                );
            }
            if let Some((name, update)) = pending_synthetic.take() {
                archive(&history, &ck_dir, &ck_path, current.as_ref())?;
                promote(&ck_dir, &pending, &ck_path, &name)?;
                current = Some((name, update));
            }
            if updates.is_multiple_of(cfg.log_every) {
                for (tag, value) in &metrics {
                    sink.scalar(&format!("train/{tag}"), updates, f64::from(*value))?;
                }
            }
            sink.progress(updates, None);
        }
        // Lines 23-31: policy rollouts into B_synthetic.
        for b in 0..cfg.rollout_batches {
            let mut rng = seeds.child("rollout").index(iteration).index(b).rng();
            let mut act = |feat: &[f32], n: usize| agent.act(feat, n);
            let rollout = synthetic_rollout(
                run.model,
                &b_latent,
                cfg.rollout_starts,
                cfg.horizon,
                RolloutPolicy::Agent(&mut act),
                &mut rng,
                device,
            );
            push_rollout(&mut synthetic, &rollout, run.penalty_lambda);
            let n = rollout.reward.len().max(1) as f64;
            let updates = agent.updates();
            let mean = |v: &[f32]| v.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
            sink.scalar("rollout/reward_mean", updates, mean(&rollout.reward))?;
            sink.scalar("rollout/penalty_mean", updates, mean(&rollout.penalty))?;
        }
        iteration += 1;
        let updates = agent.updates();
        sink.scalar("buffers/synthetic", updates, synthetic.len() as f64)?;
        let last = iteration == cfg.iterations;
        if (cfg.eval_every > 0 && iteration.is_multiple_of(cfg.eval_every)) || last {
            let mut policy = |feat: &[f32], n: usize| agent.mean_action(feat, n);
            let episodes = evaluate_policy(
                run.model,
                &run.eval_env,
                &eval_seeds,
                &seeds.child("eval"),
                &mut policy,
                device,
            )?;
            let returns: Vec<f64> = episodes.iter().map(|e| e.ret).collect();
            let clean: Vec<f64> = episodes.iter().map(|e| e.ret_clean).collect();
            let mean = lodac_core::risk::mean_return(&returns)?;
            sink.scalar("eval/return_mean", updates, mean)?;
            sink.scalar(
                "eval/return_cvar_0.7",
                updates,
                lodac_core::risk::cvar(&returns, 0.7)?,
            )?;
            sink.scalar(
                "eval/clean_return_mean",
                updates,
                lodac_core::risk::mean_return(&clean)?,
            )?;
            sink.progress(
                updates,
                Some(&format!("iteration {iteration}: eval return {mean:.1}")),
            );
            last_eval = Some(mean);
        }
        if iteration.is_multiple_of(cfg.checkpoint_every) || last {
            sink.flush()?;
            if last {
                // The last update's weights are the run's result: no next update checks them.
                archive(&history, &ck_dir, &ck_path, current.as_ref())?;
                let name = save(&ck_dir, &ck_path, agent, &synthetic, iteration)?;
                remove_other_synthetic_files(&ck_dir, &name);
                current = Some((name, agent.updates()));
            } else {
                let name = save(&ck_dir, &pending, agent, &synthetic, iteration)?;
                pending_synthetic = Some((name, agent.updates()));
            }
        }
    }
    Ok(OfflineSummary {
        iterations: iteration,
        updates: agent.updates(),
        resumed_from,
        latent_transitions: b_latent.len(),
        synthetic_transitions: synthetic.len(),
        last_eval_return: last_eval,
        wall_secs: started.elapsed().as_secs_f64(),
    })
}

/// The file name of a checkpoint that the next update has not checked yet, beside `agent.safetensors`.
const PENDING_CHECKPOINT: &str = "agent.pending.safetensors";

/// Write `B_synthetic` as a new file, then the checkpoint `ck_path` that names it; returns the buffer
/// file's name. Older buffer files stay (the promoted checkpoint may still name one), so a crash at any
/// point leaves a consistent pair.
fn save(
    ck_dir: &Path,
    ck_path: &Path,
    agent: &dyn LatentAgent,
    synthetic: &ReplayBuffer,
    iteration: u64,
) -> anyhow::Result<String> {
    let name = format!("synthetic-{iteration:06}.f32");
    let file = ck_dir.join(&name);
    synthetic
        .save(&file)
        .with_context(|| format!("writing {}", file.display()))?;
    let state = OfflineState {
        iteration,
        synthetic_file: name.clone(),
        synthetic_len: synthetic.len(),
        synthetic_pos: synthetic.position(),
    };
    let mut w = CheckpointWriter::new(
        agent.updates(),
        serde_json::json!({"kind": "offline_agent", "algo": agent.algo(), "iteration": iteration}),
    );
    agent.add_to_checkpoint(&mut w);
    w.add_bytes("state", serde_json::to_vec(&state)?);
    w.save(ck_path)
        .with_context(|| format!("writing {}", ck_path.display()))?;
    Ok(name)
}

/// Keep the current checkpoint (whose `B_synthetic` file and update are `current`, if there is one)
/// and its buffer file in the history before a newer checkpoint replaces it.
fn archive(
    history: &History,
    ck_dir: &Path,
    ck_path: &Path,
    current: Option<&(String, u64)>,
) -> anyhow::Result<()> {
    if let Some((synthetic, update)) = current.filter(|_| ck_path.is_file()) {
        let buffer = ck_dir.join(synthetic);
        history
            .archive(*update, &[ck_path, &buffer])
            .with_context(|| format!("keeping the checkpoint of update {update} in the history"))?;
    }
    Ok(())
}

/// The pending checkpoint (whose `B_synthetic` file is `synthetic_name`) becomes the checkpoint: one
/// rename, then the buffer files no checkpoint names are deleted.
fn promote(
    ck_dir: &Path,
    pending: &Path,
    ck_path: &Path,
    synthetic_name: &str,
) -> anyhow::Result<()> {
    std::fs::rename(pending, ck_path)
        .with_context(|| format!("promoting {} to {}", pending.display(), ck_path.display()))?;
    remove_other_synthetic_files(ck_dir, synthetic_name);
    Ok(())
}

/// Delete every `synthetic-*.f32` in `ck_dir` but `keep` (best effort: a leftover is only disk).
fn remove_other_synthetic_files(ck_dir: &Path, keep: &str) {
    let Ok(entries) = std::fs::read_dir(ck_dir) else {
        return;
    };
    for entry in entries.flatten() {
        let n = entry.file_name().to_string_lossy().into_owned();
        if n.starts_with("synthetic-") && n.ends_with(".f32") && n != keep {
            std::fs::remove_file(entry.path()).ok();
        }
    }
}
