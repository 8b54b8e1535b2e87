//! `lodac behaviour train`: SAC on a task's low-dimensional states, the behaviour policies of the
//! datasets (DESIGN.md section 5). The algorithm is `lodac_algos::sac`; this command only sets up the
//! run directory, metrics and progress around it.

use anyhow::Context;
use clap::{Args, Subcommand};
use lodac_algos::MetricSink;
use lodac_algos::sac::{EPISODE_RETURN_TAG, TrainOptions, train};
use lodac_core::SeedTree;
use lodac_log::run_dir::RunDir;
use lodac_log::{Metrics, Progress};

use crate::cli::{ConfigArgs, RunArgs};
use crate::config::resolve_args;

/// `lodac behaviour ...`
#[derive(Debug, Subcommand)]
pub enum BehaviourCommand {
    /// Train a SAC policy on the task's states; writes evaluated policy checkpoints
    /// (checkpoints/policy-*.safetensors, checkpoints/policies.json), a resumable checkpoint and the
    /// training episodes (episodes/) to the run directory.
    Train(TrainArgs),
}

/// Arguments of `lodac behaviour train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Task name (see `lodac env list`); sets `env.task`.
    #[arg(long)]
    pub task: String,
    /// Agent steps to train in total (a resumed run continues up to this).
    #[arg(long)]
    pub steps: u64,
    /// Run directory options (default name `behaviour-{task}-seed{seed}`).
    #[command(flatten)]
    pub run: RunArgs,
    /// Configuration layers (`[sac]`, `[env]`, `[run]`).
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// Run a `behaviour` subcommand.
pub fn run(command: BehaviourCommand) -> anyhow::Result<()> {
    match command {
        BehaviourCommand::Train(args) => train_command(args),
    }
}

/// Metrics to the run's sinks, progress to the terminal.
struct Sink {
    metrics: Metrics,
    progress: Progress,
    last_eval: String,
}

impl MetricSink for Sink {
    fn scalar(&mut self, tag: &str, step: u64, value: f64) -> anyhow::Result<()> {
        self.metrics.scalar(tag, step, value)?;
        if tag == EPISODE_RETURN_TAG && self.last_eval.is_empty() {
            self.progress
                .set_message(format!("episode return {value:.1}"));
        }
        Ok(())
    }
    fn flush(&mut self) -> anyhow::Result<()> {
        Ok(self.metrics.flush()?)
    }
    fn progress(&mut self, step: u64, message: Option<&str>) {
        self.progress.set_position(step);
        if let Some(m) = message {
            self.last_eval = m.to_string();
            self.progress.set_message(m.to_string());
        }
    }
}

pub fn train_command(mut args: TrainArgs) -> anyhow::Result<()> {
    // The task goes into the configuration (and so into config.toml), as the last layer.
    args.config.set.push(format!("env.task={}", args.task));
    let resolved = resolve_args(&args.config)?;
    let config = resolved.value.clone();
    let config_toml = resolved.to_toml();
    let dir = args.run.dir(
        &config.run.runs_dir,
        &format!("behaviour-{}-seed{}", args.task, config.run.seed),
    );
    let reuse = args.run.reuse();
    let command_line = std::env::args().collect::<Vec<_>>().join(" ");
    let run_dir = RunDir::open(
        &dir,
        reuse,
        &config_toml,
        &command_line,
        &crate::version::build_info(),
    )?;
    let resume_file = run_dir.checkpoints().join("resume.safetensors");
    let resume = run_dir.resumed() && resume_file.is_file();
    let checkpoint_step = if resume {
        Some(lodac_nn::CheckpointReader::open(&resume_file)?.meta().step)
    } else {
        if run_dir.resumed() {
            tracing::warn!(
                "{} has no resumable checkpoint yet (interrupted before the first evaluation): starting over",
                dir.display()
            );
        }
        None
    };
    let metrics = Metrics::for_run(run_dir.path(), run_dir.resumed(), checkpoint_step)?;
    let seeds = SeedTree::new(config.run.seed);
    let sac_seeds = seeds.child("sac");
    let options = TrainOptions {
        env: config.env.clone(),
        sac: config.sac.clone(),
        total_steps: args.steps,
        dir: run_dir.path().to_path_buf(),
        resume,
        run_config: serde_json::to_value(&config)?,
    };
    let mut sink = Sink {
        metrics,
        progress: Progress::new(args.steps, format!("sac {}", args.task)),
        last_eval: String::new(),
    };
    let device = lodac_nn::default_device();
    let result = train(&options, &sac_seeds, &device, &mut sink);
    sink.progress.finish();
    run_dir.write_seeds(&seeds)?;
    let summary = result.with_context(|| format!("behaviour training in {}", dir.display()))?;
    let last = summary.index.policies.last();
    outln!(
        "{}: {} steps ({} this run, {:.0} s), {} updates, {} episodes; final eval return {}; run directory {}",
        args.task,
        summary.steps,
        summary.steps - summary.resumed_from,
        summary.wall_secs,
        summary.updates,
        summary.episodes,
        last.map_or("-".into(), |p| format!(
            "{:.2} ± {:.2} (step {})",
            p.eval_return_mean, p.eval_return_std, p.step
        )),
        dir.display()
    );
    Ok(())
}
