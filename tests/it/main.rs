//! The `lodac` binary end to end, as a user runs it.
//!
//! One test binary per crate (not one per file): every file under `tests/` would otherwise be its own
//! binary, each linking and monomorphising burn's backend again, which was most of the suite's build
//! time. Each former file is a module here; `cargo test --test it MODULE::` runs one of them.

mod agent;
mod behaviour;
mod cli;
mod common;
mod dataset_sac;
mod experiment;
mod kill9;
mod pipeline;
mod probe;
mod slurm;
mod world_model;
