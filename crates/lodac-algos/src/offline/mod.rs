//! Algorithm 1 (paper App. D) around any [`LatentAgent`](crate::LatentAgent): the latent buffers, the
//! online posterior filter that lets a latent policy act on pixels, and evaluation in the real
//! environment.
//!
//! - [`OfflineConfig`] — the `[agent]` section: iterations, updates per iteration, rollouts, buffers.
//! - [`latent_buffer`] — `B_latent` (lines 4-7); [`synthetic_rollout`] and [`push_rollout`] —
//!   `B_synthetic` (lines 8-16 and 23-31).
//! - [`LatentFilter`], [`evaluate_policy`], [`evaluate_protocol`] — acting from pixels in the real
//!   environment.
//! - [`train_offline`] — the loop of lines 17-31 with evaluation and exact resume.

mod buffers;
mod config;
mod evaluate;
mod train;

pub use buffers::{RolloutPolicy, latent_buffer, push_rollout, synthetic_rollout};
pub use config::OfflineConfig;
pub use evaluate::{EvalEpisode, LatentFilter, evaluate_policy, evaluate_protocol, render_episode};
pub use train::{
    INJECT_NAN_ENV, OfflineRun, OfflineState, OfflineSummary, agent_checkpoint,
    injected_nan_update, train_offline,
};
