//! One module per top-level command.

pub mod behaviour;
pub mod config;
pub mod dataset;
pub mod env;
pub mod world_model;
