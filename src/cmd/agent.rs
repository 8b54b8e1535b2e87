//! `lodac agent train`: Algorithm 1 (paper App. D) with one offline agent on a trained world model.
//!
//! The agent's random streams come from the seed tree (`agent/...`, see `lodac_algos::offline`), so the
//! same seed, world model and dataset give the same agent; `--resume` continues exactly.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand};
use lodac_algos::offline::{OfflineRun, train_offline};
use lodac_algos::{AlgoConfigs, LatentAgent};
use lodac_core::SeedTree;
use lodac_data::Manifest;
use lodac_envs::EnvConfig;
use lodac_log::{Metrics, Progress};
use serde::{Deserialize, Serialize};

use crate::cli::{ConfigArgs, RunArgs};
use crate::config::{LodacConfig, resolve_args};

/// `lodac agent ...`
#[derive(Debug, Subcommand)]
pub enum AgentCommand {
    /// Train an offline agent in the latent space of a trained world model (Alg. 1): encode the dataset
    /// into B_latent, fill B_synthetic with model rollouts, then alternate actor-critic updates on 50/50
    /// batches with policy rollouts. Evaluates from pixels during training; `lodac eval` does the final
    /// 100-episode evaluation.
    Train(TrainArgs),
}

pub use lodac_algos::Algo;

/// Arguments of `lodac agent train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Which algorithm.
    #[arg(long, value_enum, default_value_t = Algo::Lodac)]
    pub algo: Algo,
    /// The world-model run directory (`lodac world-model train`).
    #[arg(long, value_name = "DIR")]
    pub world_model: PathBuf,
    /// The dataset (default: the one the world model was trained on).
    #[arg(long, value_name = "DIR")]
    pub dataset: Option<PathBuf>,
    /// Resume from the checkpoint of this update, one of the older ones kept in
    /// `checkpoints/history/` (implies `--resume`): for a run that went bad before its last good
    /// checkpoint, such as a CQL multiplier or temperature that ran off over hundreds of updates.
    /// The later checkpoints are dropped.
    #[arg(long, value_name = "UPDATE", conflicts_with = "force")]
    pub resume_from: Option<u64>,
    /// Run directory options (default name `agent-{algo}-{dataset}-seed{seed}`).
    #[command(flatten)]
    pub run: RunArgs,
    /// Configuration layers (`[agent]`, the algorithm's section, `[env]`, `[run]`).
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// `inputs.json` of an agent run: what it was trained from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentInputs {
    /// The algorithm.
    pub algo: Algo,
    /// The world-model run directory.
    pub world_model: PathBuf,
    /// SHA-256 of its checkpoint.
    pub world_model_sha256: String,
    /// The dataset folder.
    pub dataset: PathBuf,
}

/// Run an `agent` subcommand.
pub fn run(command: AgentCommand) -> anyhow::Result<()> {
    match command {
        AgentCommand::Train(args) => train(&args).map(|_| ()),
    }
}

/// The environment an agent trained on `dataset` is evaluated in: the dataset's task, with the
/// dataset's stochastic reward (App. B) if it was relabelled, else the configured `[env]`.
pub fn dataset_env(
    config: &LodacConfig,
    manifest: Option<&Manifest>,
    stochastic: bool,
) -> EnvConfig {
    let mut env = config.env.clone();
    if let Some(m) = manifest {
        env.task = m.task.clone();
        let s = &m.stochastic_reward;
        env.stochastic_reward.enabled = stochastic;
        env.stochastic_reward.lambda = s.lambda;
        env.stochastic_reward.p0 = s.p0;
        env.stochastic_reward.r_bar = s.r_bar.or(env.stochastic_reward.r_bar);
    } else {
        env.stochastic_reward.enabled = stochastic;
    }
    env
}

/// Whether a dataset's rewards were relabelled with the stochastic reward.
pub fn dataset_is_stochastic(manifest: Option<&Manifest>) -> bool {
    manifest.is_some_and(|m| m.stochastic_reward.enabled)
}

/// The algorithm sections of `config`.
pub fn algo_configs(config: &LodacConfig) -> AlgoConfigs<'_> {
    AlgoConfigs {
        lodac: &config.lodac,
        lompo: &config.lompo,
        combo: &config.combo,
        lodac_o: &config.lodac_o,
    }
}

/// The dotted keys of `section`'s learning rates (its keys named `lr` or `*_lr`) in a resolved table.
pub fn learning_rate_keys(table: &toml::Table, section: &str) -> Vec<String> {
    table
        .get(section)
        .and_then(toml::Value::as_table)
        .map(|t| {
            t.keys()
                .filter(|k| *k == "lr" || k.ends_with("_lr"))
                .map(|k| format!("{section}.{k}"))
                .collect()
        })
        .unwrap_or_default()
}

/// Build the agent of `algo` for features of `feat_dim` and actions of `action_dim`, its parameters
/// and random stream from `seeds.child("learner")`. Also returns LOMPO's reward penalty `lambda` for
/// the synthetic rollouts (0 for the other algorithms).
pub fn build_agent(
    algo: Algo,
    config: &LodacConfig,
    feat_dim: usize,
    action_dim: usize,
    seeds: &SeedTree,
    device: &lodac_nn::Device,
) -> anyhow::Result<(Box<dyn LatentAgent>, f32)> {
    algo_configs(config)
        .build(
            algo,
            (feat_dim, action_dim),
            &seeds.child("learner"),
            device,
        )
        .map_err(anyhow::Error::msg)
}

/// Train (or resume) an agent; returns its run directory.
pub fn train(args: &TrainArgs) -> anyhow::Result<PathBuf> {
    let resolved = resolve_args(&args.config)?;
    let config = resolved.value.clone();
    let device = crate::config::device_of(&config)?;
    let trained = crate::cmd::world_model::load_trained(&args.world_model, &device)?;
    let dataset_dir = args
        .dataset
        .clone()
        .unwrap_or_else(|| trained.dataset.clone());
    let dataset = lodac_algos::datasets::load_dataset(&dataset_dir)?;
    let name = format!(
        "agent-{}-{}-seed{}",
        args.algo.name(),
        dataset_dir
            .file_name()
            .map_or("dataset".into(), |n| n.to_string_lossy().into_owned()),
        config.run.seed
    );
    let dir = args.run.dir(&config.run.runs_dir, &name);
    // `agent.iterations` may grow on --resume: Algorithm 1 continues from the checkpoint, and each
    // iteration draws from its own streams (`batches.index(i)`, `rollout.index(i)`). The algorithm's
    // learning rates may change too, to continue a run that diverged from its last good checkpoint.
    // The other algorithms' sections are not read by this agent (its stage address leaves them out):
    // a change there, such as a new `[lodac]` key in a preset, must not stop it from resuming.
    let mut resumable = vec!["agent.iterations".to_string()];
    resumable.extend(learning_rate_keys(&resolved.table, args.algo.section()));
    resumable.extend(
        Algo::ALL
            .iter()
            .map(|a| a.section())
            .filter(|s| *s != args.algo.section())
            .map(|s| format!("{s}.")),
    );
    resumable.dedup();
    let resumable: Vec<&str> = resumable.iter().map(String::as_str).collect();
    let mut run_args = args.run.clone();
    run_args.resume |= args.resume_from.is_some();
    let run_dir =
        crate::cmd::open_run_dir(&dir, run_args.reuse(), &resolved.to_toml(), &resumable)?;
    if let Some(update) = args.resume_from {
        crate::cmd::go_back_to_checkpoint(
            &lodac_algos::offline::agent_checkpoint(run_dir.path()),
            update,
        )?;
    }
    let inputs = AgentInputs {
        algo: args.algo,
        world_model: std::fs::canonicalize(&args.world_model)?,
        world_model_sha256: trained.checkpoint_sha256.clone(),
        dataset: std::fs::canonicalize(&dataset_dir)?,
    };
    let inputs_path = run_dir.path().join("inputs.json");
    if run_dir.resumed() && inputs_path.is_file() {
        let before: AgentInputs = serde_json::from_str(&std::fs::read_to_string(&inputs_path)?)
            .with_context(|| format!("parsing {}", inputs_path.display()))?;
        anyhow::ensure!(
            before == inputs,
            "{}: the run was trained from {:?}, not from {:?}; use --force to start over",
            inputs_path.display(),
            before,
            inputs
        );
    }
    run_dir.write("inputs.json", serde_json::to_string_pretty(&inputs)?)?;

    let seeds = SeedTree::new(config.run.seed).child("agent");
    let model = &trained.model;
    let feat_dim = model.rssm.deter_size() + model.rssm.stoch_size();
    let (mut agent, penalty_lambda) = build_agent(
        args.algo,
        &config,
        feat_dim,
        dataset.action_dim(),
        &seeds,
        &device,
    )?;
    let resume =
        run_dir.resumed() && lodac_algos::offline::agent_checkpoint(run_dir.path()).is_file();
    // Interrupted before its first checkpoint, a resumed run starts over, and so do its logs.
    let checkpoint_step = if resume {
        let r = lodac_nn::CheckpointReader::open(lodac_algos::offline::agent_checkpoint(
            run_dir.path(),
        ))?;
        Some(r.meta().step)
    } else {
        None
    };
    let metrics = Metrics::for_run(run_dir.path(), run_dir.resumed(), checkpoint_step)?;
    let total = config.agent.total_updates();
    let mut sink = crate::cmd::RunSink {
        metrics,
        progress: Progress::new(total, args.algo.name()),
    };
    let run = OfflineRun {
        config: &config.agent,
        model,
        dataset: &dataset,
        eval_env: dataset_env(
            &config,
            dataset.manifest(),
            dataset_is_stochastic(dataset.manifest()),
        ),
        penalty_lambda,
        dir: run_dir.path().to_path_buf(),
        resume,
        pin_resume_point: crate::cmd::changes_a_learning_rate(run_dir.changed_keys()),
    };
    tracing::info!(
        "{}: {} iterations x {} updates on {} ({} transitions); world model {}",
        args.algo.name(),
        config.agent.iterations,
        config.agent.actor_critic_steps,
        dataset_dir.display(),
        dataset.num_transitions(),
        args.world_model.display()
    );
    let summary = train_offline(&run, agent.as_mut(), &seeds, &device, &mut sink)?;
    sink.progress.finish();
    sink.metrics.flush()?;
    run_dir.write_seeds(&SeedTree::new(config.run.seed))?;
    outln!(
        "{}: {} updates ({} this run) in {:.0} s; B_latent {} / B_synthetic {} transitions; last \
         evaluation return {}; run {}",
        args.algo.name(),
        summary.updates,
        summary.updates - summary.resumed_from,
        summary.wall_secs,
        summary.latent_transitions,
        summary.synthetic_transitions,
        summary
            .last_eval_return
            .map_or("-".into(), |r| format!("{r:.1}")),
        run_dir.path().display()
    );
    Ok(run_dir.path().to_path_buf())
}

/// The world-model run, dataset and algorithm of an agent run directory.
pub fn read_inputs(run_dir: &Path) -> anyhow::Result<AgentInputs> {
    let path = run_dir.join("inputs.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("{}: not an agent run directory", run_dir.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}
