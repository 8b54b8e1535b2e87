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
