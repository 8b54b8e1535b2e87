//! lodac-data: datasets written, read, sampled and relabelled, and every malformed input refused.
//!
//! One test binary per crate (not one per file): every file under `tests/` would otherwise be its own
//! binary, each linking and monomorphising burn's backend again, which was most of the suite's build
//! time. Each former file is a module here; `cargo test --test it MODULE::` runs one of them.

mod common;
mod malformed;
mod numpy_reads_ours;
mod relabel;
mod sampling;
mod vd4rl_fixture;
mod writer;
