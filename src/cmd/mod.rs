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
