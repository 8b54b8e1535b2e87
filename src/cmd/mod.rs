//! One module per top-level command.

pub mod agent;
pub mod behaviour;
pub mod bench;
pub mod config;
pub mod dataset;
pub mod env;
pub mod eval;
pub mod experiment;
pub mod pipeline;
pub mod probe;
pub mod world_model;

use std::path::Path;

use lodac_core::checkpoint_history::History;
use lodac_log::run_dir::Reuse;
use lodac_log::run_dir::RunDir;

/// Open the run directory `dir` of a training command with its resolved configuration, recording
/// this process's command line and build. A `--resume` may change the dotted keys in `extendable`
/// (see [`RunDir::open_extendable`]) and `run.device` (a run may continue on another device, and runs
/// made before the key existed resume), and a run made before a key was renamed
/// ([`crate::config::RENAMED_KEYS`]) stores the old name, compared as the new one, so it still
/// resumes.
pub fn open_run_dir(
    dir: &Path,
    reuse: Reuse,
    config_toml: &str,
    extendable: &[&str],
) -> Result<RunDir, lodac_log::run_dir::RunDirError> {
    let command_line = std::env::args().collect::<Vec<_>>().join(" ");
    let mut extendable = extendable.to_vec();
    extendable.push("run.device");
    RunDir::open_extendable(
        dir,
        reuse,
        config_toml,
        &command_line,
        &crate::version::build_info(),
        &extendable,
        crate::config::RENAMED_KEYS,
    )
}

/// The claim folder of a stage (or a dataset being made) in `dir`: its sibling `<name>.claim`,
/// which holds only a `.lock`. A process holds it from before the work until the work is marked
/// done, so two processes never make the same folder at once (the pipeline's stages and `lodac
/// dataset make` use the same one).
pub fn claim_dir(dir: &Path) -> std::path::PathBuf {
    let mut name = dir.file_name().unwrap_or_default().to_os_string();
    name.push(".claim");
    dir.with_file_name(name)
}

/// Whether a resume's changed keys include a learning rate (`world_model.lr`, an algorithm's
/// `*_lr`): such a resume pins the checkpoint it starts from in the run's history.
pub fn changes_a_learning_rate(changed: &[String]) -> bool {
    changed.iter().any(|k| k.ends_with("lr"))
}

/// `--resume-from STEP`: make the checkpoint of `step` kept in `checkpoints/history/` (with the
/// files it names) the run's current `checkpoint`, so that the resume continues from it; the entries
/// from `step` on are dropped, since they belong to the run being abandoned. Nothing changes when the
/// current checkpoint is of `step` already. An unknown step is an error that lists the steps there are.
pub fn go_back_to_checkpoint(checkpoint: &Path, step: u64) -> anyhow::Result<()> {
    use anyhow::Context;
    let current = if checkpoint.is_file() {
        Some(lodac_nn::CheckpointReader::open(checkpoint)?.meta().step)
    } else {
        None
    };
    if current == Some(step) {
        return Ok(());
    }
    let dir = checkpoint
        .parent()
        .context("a checkpoint path has a folder")?;
    let history = History::new(dir);
    let steps = history
        .steps()
        .with_context(|| format!("reading {}", history.dir().display()))?;
    if !steps.contains(&step) {
        let mut known: Vec<String> = steps.iter().map(u64::to_string).collect();
        if let Some(c) = current {
            known.push(format!("{c} (the current one)"));
        }
        anyhow::bail!(
            "--resume-from {step}: no checkpoint of step {step} in {} or {}; there {}",
            history.dir().display(),
            checkpoint.display(),
            if known.is_empty() {
                "is none yet".to_string()
            } else {
                format!("are steps {}", known.join(", "))
            }
        );
    }
    let name = checkpoint
        .file_name()
        .and_then(|n| n.to_str())
        .context("a checkpoint file name is UTF-8")?;
    history
        .restore(step, dir, name)
        .with_context(|| format!("restoring the checkpoint of step {step}"))?;
    tracing::info!(
        "went back to the checkpoint of step {step} ({}); the later ones are dropped",
        checkpoint.display()
    );
    Ok(())
}

/// Where a training loop reports: its scalars to the run's metrics files, its steps to the progress
/// bar or log lines.
pub struct RunSink {
    pub metrics: lodac_log::Metrics,
    pub progress: lodac_log::Progress,
}

impl lodac_algos::MetricSink for RunSink {
    fn scalar(&mut self, tag: &str, step: u64, value: f64) -> anyhow::Result<()> {
        Ok(self.metrics.scalar(tag, step, value)?)
    }
    fn flush(&mut self) -> anyhow::Result<()> {
        Ok(self.metrics.flush()?)
    }
    fn resumed_at(&mut self, step: u64) {
        self.progress.resume_at(step);
    }
    fn progress(&mut self, step: u64, message: Option<&str>) {
        self.progress.set_position(step);
        if let Some(m) = message {
            self.progress.set_message(m.to_string());
        }
    }
}
