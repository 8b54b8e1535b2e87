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
