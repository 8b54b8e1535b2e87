//! The `lodac` command line: parse, resolve, dispatch. No algorithm logic lives here.

#[macro_use]
mod output;
mod cli;
mod cmd;
mod config;
mod version;

use clap::Parser;
use tracing_subscriber::EnvFilter;

use cli::{Cli, Command};

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    init_tracing(&cli);
    lodac_log::progress::set_quiet(cli.quiet);
    let result = match cli.command {
        Command::Agent(command) => cmd::agent::run(command),
        Command::Behaviour(command) => cmd::behaviour::run(command),
        Command::Config(command) => cmd::config::run(command),
        Command::Env(command) => cmd::env::run(command),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Experiment(command) => cmd::experiment::run(command),
        Command::Pipeline(args) => cmd::pipeline::run(args),
        Command::Probe(command) => cmd::probe::run(command),
        Command::Quickstart(args) => cmd::pipeline::quickstart(args),
        Command::Dataset(command) => cmd::dataset::run(command),
        Command::WorldModel(command) => cmd::world_model::run(command),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Log to stderr: `-q` warnings only, default info, `-v` debug, `-vv` trace; `RUST_LOG` overrides.
fn init_tracing(cli: &Cli) {
    let level = match (cli.quiet, cli.verbose) {
        (true, _) => "warn",
        (false, 0) => "info",
        (false, 1) => "debug",
        (false, _) => "trace",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(level));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}
