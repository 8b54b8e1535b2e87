//! `lodac behaviour train`: SAC on a task's low-dimensional states, the behaviour policies of the
//! datasets (DESIGN.md section 5). The algorithm is `lodac_algos::sac`; this command only sets up the
//! run directory, metrics and progress around it.

use std::path::Path;

use anyhow::Context;
use clap::{Args, Subcommand};
use lodac_algos::MetricSink;
use lodac_algos::sac::{EPISODE_RETURN_TAG, OLD_EPISODE_RETURN_TAG, TrainOptions, train};
use lodac_core::SeedTree;
use lodac_log::jsonl::{JSONL_FILE, last_value};
use lodac_log::{Metrics, Progress};

use crate::cli::{ConfigArgs, RunArgs};
use crate::cmd::RunSink;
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

/// A [`RunSink`] that shows the last training episode's return until the first evaluation's.
struct Sink {
    run: RunSink,
    last_eval: String,
}

impl MetricSink for Sink {
    fn scalar(&mut self, tag: &str, step: u64, value: f64) -> anyhow::Result<()> {
        self.run.scalar(tag, step, value)?;
        if tag == EPISODE_RETURN_TAG && self.last_eval.is_empty() {
            self.run.progress.set_message(episode_message(value));
        }
        Ok(())
    }
    fn flush(&mut self) -> anyhow::Result<()> {
        self.run.flush()
    }
    fn resumed_at(&mut self, step: u64) {
        self.run.resumed_at(step);
    }
    fn progress(&mut self, step: u64, message: Option<&str>) {
        if let Some(m) = message {
            self.last_eval = m.to_string();
        }
        self.run.progress(step, message);
    }
}

fn episode_message(episode_return: f64) -> String {
    format!("episode return {episode_return:.1}")
}

/// The return of the last training episode in the run's `metrics.jsonl` (after a resume, the lines
/// up to the checkpoint), under its tag or the one used before the shared vocabulary of
/// docs/metrics.md: a run written then, resumed by this binary, has only the old tag there.
fn last_episode_return(run: &Path) -> anyhow::Result<Option<f64>> {
    let path = run.join(JSONL_FILE);
    let last = last_value(&path, &[EPISODE_RETURN_TAG, OLD_EPISODE_RETURN_TAG])
        .with_context(|| format!("reading the last episode return from {}", path.display()))?;
    Ok(last.map(|(_, value)| value))
}

pub fn train_command(mut args: TrainArgs) -> anyhow::Result<()> {
    // The task goes into the configuration (and so into config.toml), as the last layer.
    args.config.set.push(format!("env.task={}", args.task));
    let resolved = resolve_args(&args.config)?;
    let config = resolved.value.clone();
    // Before any folder is made: a device this build or machine lacks is an error.
    let device = crate::config::device_of(&config)?;
    let config_toml = resolved.to_toml();
    let dir = args.run.dir(
        &config.run.runs_dir,
        &format!("behaviour-{}-seed{}", args.task, config.run.seed),
    );
    let reuse = args.run.reuse();
    let run_dir = crate::cmd::open_run_dir(&dir, reuse, &config_toml, &[])?;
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
        run: RunSink {
            metrics,
            progress: Progress::new(args.steps, format!("sac {}", args.task)),
        },
        last_eval: String::new(),
    };
    if resume {
        // Until its first episode ends, a resumed run shows the last one before the checkpoint. Only
        // the progress message depends on it, so an unreadable file is a warning, not a failure.
        match last_episode_return(run_dir.path()) {
            Ok(Some(value)) => sink.run.progress.set_message(episode_message(value)),
            Ok(None) => {}
            Err(e) => tracing::warn!("{e:#}"),
        }
    }
    let result = train(&options, &sac_seeds, &device, &mut sink);
    sink.run.progress.finish();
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A run directory's metrics as `lodac behaviour train` wrote them before the shared vocabulary
    /// of docs/metrics.md: lines of steps 9500 and 10000 of a walker_walk SAC run (CleanRL's tags,
    /// `charts/episodic_return` among them).
    const OLD_RUN: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/sac-run-old-tags"
    );

    #[test]
    fn the_last_episode_return_is_read_from_a_run_written_before_the_vocabulary() {
        let old = Path::new(OLD_RUN);
        let text = std::fs::read_to_string(old.join(JSONL_FILE)).expect("fixture");
        assert!(
            !text.contains(EPISODE_RETURN_TAG),
            "the fixture has the old tags only"
        );
        assert_eq!(
            last_episode_return(old).expect("read"),
            Some(33.88868901692331)
        );

        // Resumed by this binary: the old tag before the resume point, the new one after it.
        let dir = tempfile::tempdir().expect("tempdir");
        let resumed = format!(
            "{text}{{\"step\":10500,\"tag\":\"{EPISODE_RETURN_TAG}\",\"value\":40.5,\"wall_time\":1.0}}\n\
             {{\"step\":10500,\"tag\":\"train/critic_loss\",\"value\":0.5,\"wall_time\":1.0}}\n"
        );
        std::fs::write(dir.path().join(JSONL_FILE), resumed).expect("write");
        assert_eq!(last_episode_return(dir.path()).expect("read"), Some(40.5));

        // A run without any episode yet (or without the file) has none.
        let empty = tempfile::tempdir().expect("tempdir");
        assert_eq!(last_episode_return(empty.path()).expect("read"), None);
    }
}
