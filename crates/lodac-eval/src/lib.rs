//! Evaluation of lodac policies: scores, the paper's tables, and plots.
//!
//! So far: [`plot`], PNG charts (histograms of rewards and returns with the mean and CVaR marked).

pub mod plot;
