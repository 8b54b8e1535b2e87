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

/// mimalloc instead of glibc's malloc: burn allocates every op's output afresh, and glibc hands
/// allocations above its mmap threshold back to the OS on free, so each step faulted in and zeroed
/// new pages (1.4-1.8x of the `cpu` world-model step and of several agent updates, docs/performance.md).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    init_tracing(&cli);
    lodac_log::progress::set_quiet(cli.quiet);
    let result = match cli.command {
        Command::Agent(command) => cmd::agent::run(command),
        Command::Bench(args) => cmd::bench::run(&args),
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
            let message = format!("{error:#}");
            eprintln!("error: {message}");
            if disk_full(&message) {
                eprintln!(
                    "hint: the disk is full. What was written before this error is intact (every \
                     checkpoint, dataset and report is written atomically): free some space and run \
                     the same command again, with --resume for `train` commands (they continue from \
                     their last checkpoint)"
                );
            }
            std::process::ExitCode::FAILURE
        }
    }
}

/// Whether an error message reports ENOSPC. The I/O errors are kept in the messages of the errors
/// that name their files (not as `source`s, which `{:#}` would print twice), so the OS's own words
/// are what is left to recognise; ENOSPC is 28 on Linux and macOS.
fn disk_full(message: &str) -> bool {
    message.contains("(os error 28)")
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
