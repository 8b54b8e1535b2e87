//! Evaluation of lodac policies: scores, the paper's tables, and plots.
//!
//! - [`report`] — mean, CVaR at several levels and normalized scores of a set of returns.
//! - [`plot`] — PNG charts (histograms of rewards and returns with the mean and CVaR marked).
//! - [`gif`] — animated GIFs of episodes.
//! - [`grid`] — an experiment grid's results: IQM over seeds with bootstrap intervals, Tables 1-4.

pub mod gif;
pub mod grid;
pub mod plot;
pub mod report;
