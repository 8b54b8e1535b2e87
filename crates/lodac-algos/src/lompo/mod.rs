//! LOMPO (Rafailov et al. 2021, "Offline Reinforcement Learning from Images with Latent Space Models")
//! as its code trains the agent in latent space (rmrafailov/LOMPO `lompo.py`, ANCHORS.md section 1):
//! twin MSE critics and a deterministic tanh actor on 256 `B_latent` + 256 `B_synthetic` rows, where
//! the synthetic rewards carry the ensemble-disagreement penalty `r - lambda * std_k log p_k(s')`
//! (applied by the Algorithm 1 driver, [`crate::world_model::Rollout::penalized_reward`]).
//!
//! - [`config`] — [`LompoConfig`], the `[lompo]` section.
//! - [`update`](mod@update) — [`LompoNets`] and the pure losses / update ([`td_target`], [`critic_loss`],
//!   [`actor_loss`], [`update()`]).
//! - [`learner`] — [`LompoLearner`], the [`LatentAgent`](crate::LatentAgent).
//!
//! See `docs/algorithms/lompo.md`.

pub mod config;
pub mod learner;
pub mod update;

pub use config::LompoConfig;
pub use learner::{Lompo, LompoLearner, LompoOptimizers};
pub use update::{
    CriticLoss, DeterministicActor, LompoNets, UpdateMetrics, actor_loss, critic_loss, td_target,
    update,
};
