//! Command-line arguments (clap derive). Only argument shapes live here; the commands are in `cmd/`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// Risk-sensitive offline reinforcement learning from pixels: LODAC and its baselines.
///
/// Every command takes its settings from layered configuration: built-in defaults < --preset <
/// --config FILE < --set key=value. See `lodac config explain` and docs/config.md.
#[derive(Debug, Parser)]
#[command(name = "lodac", version = crate::version::SHORT, long_version = crate::version::LONG)]
pub struct Cli {
    /// More log output (-v: debug, -vv: trace). RUST_LOG, if set, takes precedence.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// Only warnings and errors; no progress bars.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    pub quiet: bool,
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Top-level commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train offline agents (LODAC and the baselines) in the latent space of a world model.
    #[command(subcommand)]
    Agent(crate::cmd::agent::AgentCommand),
    /// Train behaviour policies (SAC on low-dimensional states) for the datasets.
    #[command(subcommand)]
    Behaviour(crate::cmd::behaviour::BehaviourCommand),
    /// Show, explain and document the configuration.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Generate, inspect and validate offline datasets.
    #[command(subcommand)]
    Dataset(crate::cmd::dataset::DatasetCommand),
    /// Train the latent world model on a dataset, and evaluate it on held-out episodes.
    #[command(subcommand, name = "world-model")]
    WorldModel(crate::cmd::world_model::WorldModelCommand),
    /// Evaluate a trained agent from pixels: 100 episodes on the deterministic and the stochastic reward,
    /// mean, CVaR at several levels, normalized scores, histograms and GIFs (writes `eval/`).
    Eval(crate::cmd::eval::EvalArgs),
    /// Diagnostics of a trained world model on a dataset (action sensitivity, errors by position, latent
    /// behaviour cloning) and of an agent in it (model reward against true reward); each prints a table
    /// and writes JSON under `probe/` in the run directory.
    #[command(subcommand)]
    Probe(crate::cmd::probe::ProbeCommand),
    /// Run every stage for a task: behaviour policy, dataset, world model, agents, evaluation; finished
    /// stages are reused (content-addressed by their configuration), interrupted ones resumed.
    Pipeline(crate::cmd::pipeline::PipelineArgs),
    /// A grid of pipelines declared in a TOML file (`experiments/*.toml`): run it here or on Slurm,
    /// follow it, and report it as the paper's Tables 1-4.
    #[command(subcommand)]
    Experiment(crate::cmd::experiment::ExperimentCommand),
    /// The 15-minute demo: the pipeline on point_mass_risky (quick preset, a dataset of its risky and
    /// safe paths, its stochastic reward), LODAC (CVaR_0.7) against the same agent with the
    /// risk-neutral measure and the baselines LOMPO, COMBO and LODAC-O, with a results table.
    Quickstart(crate::cmd::pipeline::QuickstartArgs),
    /// List, describe and render the environments.
    #[command(subcommand)]
    Env(crate::cmd::env::EnvCommand),
    /// Time one training step (world model, an agent update, SAC) at a configuration's shapes on
    /// random data; `cargo xtask bench` runs it beside the PyTorch peers (`bench/peer/steps.py`).
    Bench(crate::cmd::bench::BenchArgs),
}

/// `lodac config ...`
#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Print the resolved configuration as TOML (the same text a run stores in config.toml).
    Show(ConfigArgs),
    /// Print every key with its value, where the value came from, and what it means.
    Explain(ConfigArgs),
    /// Write the Markdown reference of every key (docs/config.md).
    Docs {
        /// Where to write it.
        #[arg(long, default_value = "docs/config.md")]
        out: PathBuf,
        /// Do not write; exit with an error if the file differs from what would be written.
        #[arg(long)]
        check: bool,
    },
}

/// The configuration layers of a command, applied in this order.
#[derive(Debug, Clone, Default, Args)]
pub struct ConfigArgs {
    /// A named preset: debug (tiny, seconds; used by tests), quick (the point_mass_risky demo, minutes),
    /// cpu (walker_walk sized for a 2-core CPU, hours), paper (the paper's hyper-parameters, for a GPU).
    #[arg(long, value_name = "NAME", value_parser = ["debug", "quick", "cpu", "paper"])]
    pub preset: Option<String>,
    /// A TOML file of overrides (repeatable; later files win).
    #[arg(long = "config", value_name = "FILE")]
    pub config: Vec<PathBuf>,
    /// Override one key, e.g. --set run.seed=3 (repeatable; applied last, in order).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Where a training command writes its run directory, and what to do if it already holds a run.
#[derive(Debug, Clone, Default, Args)]
pub struct RunArgs {
    /// Run directory. Default: `{run.runs_dir}/{--name}`, or a name built from the command's inputs.
    #[arg(long, value_name = "DIR", conflicts_with = "name")]
    pub run_dir: Option<PathBuf>,
    /// Name of the run directory under `run.runs_dir`.
    #[arg(long)]
    pub name: Option<String>,
    /// Continue the run in the run directory from its last checkpoint (same configuration required).
    #[arg(long, conflicts_with = "force")]
    pub resume: bool,
    /// Delete the run in the run directory and start again.
    #[arg(long)]
    pub force: bool,
}

impl RunArgs {
    /// The run directory: `--run-dir`, else `runs_dir/--name`, else `runs_dir/default_name`.
    pub fn dir(&self, runs_dir: &str, default_name: &str) -> PathBuf {
        match (&self.run_dir, &self.name) {
            (Some(dir), _) => dir.clone(),
            (None, Some(name)) => PathBuf::from(runs_dir).join(name),
            (None, None) => PathBuf::from(runs_dir).join(default_name),
        }
    }

    /// What `--resume` / `--force` ask for.
    pub fn reuse(&self) -> lodac_log::run_dir::Reuse {
        use lodac_log::run_dir::Reuse;
        match (self.resume, self.force) {
            (true, _) => Reuse::Resume,
            (_, true) => Reuse::Force,
            _ => Reuse::Refuse,
        }
    }
}
