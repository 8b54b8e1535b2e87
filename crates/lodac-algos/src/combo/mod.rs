//! COMBO (Yu et al. 2021, "COMBO: Conservative Offline Model-Based Policy Optimization") in the world
//! model's latent space: SAC (tanh-Gaussian actor, automatic temperature, twin critics) whose critics
//! carry COMBO's conservative regulariser, pushing Q down at synthetic states under the soft-maximum
//! action distribution and up at real state-action pairs (eq. 2). There is no official code; this
//! follows the re-implementations d3rlpy and OfflineRL-Kit (ANCHORS.md section 5).
//!
//! - [`config`] — [`ComboConfig`], the `[combo]` section.
//! - [`update`](mod@update) — [`ComboNets`] and the pure losses / update ([`td_target`], [`cql_regularizer`],
//!   [`actor_loss`], [`temperature_loss`], [`update()`]); the TD loss is
//!   [`twin_q::critic_loss`](crate::twin_q::critic_loss).
//! - [`learner`] — [`ComboLearner`], the [`LatentAgent`](crate::LatentAgent).
//!
//! See `docs/algorithms/combo.md`.

pub mod config;
pub mod learner;
pub mod update;

pub use config::ComboConfig;
pub use learner::{Combo, ComboLearner, ComboOptimizers};
pub use update::{
    ComboNets, ComboStep, CqlBatch, CqlSamples, CqlTerms, UpdateMetrics, actor_loss,
    cql_regularizer, td_target, temperature_loss, update,
};
