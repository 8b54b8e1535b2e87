//! lodac-algos: every algorithm's losses against numpy / PyTorch, and each agent's learning, determinism and resume.
//!
//! One test binary per crate (not one per file): every file under `tests/` would otherwise be its own
//! binary, each linking and monomorphising burn's backend again, which was most of the suite's build
//! time. Each former file is a module here; `cargo test --test it MODULE::` runs one of them.

mod combo;
mod common;
mod contract;
mod lodac;
mod lodac_golden;
mod lodac_o;
mod lompo;
mod offline;
mod probe;
mod sac;
mod world_model;
mod world_model_golden;
