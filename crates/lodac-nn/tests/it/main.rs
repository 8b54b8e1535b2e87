//! lodac-nn: layers, networks and checkpoints against numpy / PyTorch goldens.
//!
//! One test binary per crate (not one per file): every file under `tests/` would otherwise be its own
//! binary, each linking and monomorphising burn's backend again, which was most of the suite's build
//! time. Each former file is a module here; `cargo test --test it MODULE::` runs one of them.

mod actor;
mod checkpoint;
mod common;
mod elu;
mod exp_kernel;
mod gemm_conv;
mod nn;
mod twin_linear;
mod twin_norm;
mod world_model_golden;
mod world_model_nets;
