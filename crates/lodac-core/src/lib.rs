//! Vocabulary shared by every lodac crate, with no tensor backend: the seed tree, risk measures and
//! statistics, the layered configuration machinery, atomic file writes, and the `Env` trait.

pub mod checkpoint;
pub mod checkpoint_history;
pub mod config;
pub mod env;
pub mod fs;
pub mod python;
pub mod risk;
pub mod seed;
pub mod stats;

pub use env::{Env, EnvError, Observation, Step, StepInfo};
pub use seed::SeedTree;
