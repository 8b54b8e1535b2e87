//! Metrics and run bookkeeping for lodac.

pub mod run_dir;
