//! `lodac env list | info | render`: what the tasks are and what an agent sees.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use lodac_envs::{FramePolicy, render_frames, write_frames};

use crate::cli::ConfigArgs;
use crate::config::resolve_args;

/// `lodac env ...`
#[derive(Debug, Subcommand)]
pub enum EnvCommand {
    /// List the tasks of this build, with one line each.
    List,
    /// Describe a task: dynamics, reward, spaces, defaults.
    Info {
        /// Task name (see `lodac env list`).
        task: String,
    },
    /// Roll out a policy and write what the agent sees: PNG frames and a contact sheet.
    Render(RenderArgs),
}

/// Which policy drives `env render`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum PolicyArg {
    /// Uniform random actions.
    Random,
    /// The task's scripted policy (point_mass_risky: the safe detour; cartpole_swingup: swing up).
    Scripted,
}

/// Arguments of `lodac env render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Task name; defaults to the configuration's `env.task`.
    pub task: Option<String>,
    /// Agent steps to roll out (fewer frames if the episode ends first).
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    /// Output folder for `frame_NNNN.png` and `contact_sheet.png`.
    #[arg(long, default_value = "runs/frames")]
    pub out: PathBuf,
    /// Policy that drives the rollout.
    #[arg(long, value_enum, default_value_t = PolicyArg::Scripted)]
    pub policy: PolicyArg,
    /// Reset seed of the episode.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Configuration layers (`[env]` sets image size, action repeat, episode length, stochastic reward).
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// Run an `env` subcommand.
pub fn run(command: EnvCommand) -> anyhow::Result<()> {
    match command {
        EnvCommand::List => {
            for task in lodac_envs::tasks() {
                let note = if task.available {
                    ""
                } else {
                    "  [not in this build]"
                };
                println!("{:<18} {}{note}", task.name, task.description);
            }
        }
        EnvCommand::Info { task } => print!("{}", lodac_envs::info(&task)?),
        EnvCommand::Render(args) => render(args)?,
    }
    Ok(())
}

fn render(args: RenderArgs) -> anyhow::Result<()> {
    let config = resolve_args(&args.config)?.value;
    let task = args.task.unwrap_or_else(|| config.env.task.clone());
    let policy = match args.policy {
        PolicyArg::Random => FramePolicy::Random,
        PolicyArg::Scripted => FramePolicy::Scripted,
    };
    let frames = render_frames(&task, &config.env, args.steps, args.seed, policy)?;
    let written = write_frames(&frames, &args.out)
        .with_context(|| format!("writing frames to {}", args.out.display()))?;
    let total: f32 = frames.rewards.iter().sum();
    println!(
        "{task}: {} steps, return {total:.3}; wrote {} frames and {}",
        frames.rewards.len(),
        written.frames.len(),
        written.contact_sheet.display()
    );
    Ok(())
}
