//! Soft Actor-Critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications", SAC v2 with
//! automatic temperature) on low-dimensional states, as in CleanRL's `sac_continuous_action.py`.
//!
//! - [`config`] — [`SacConfig`], the `[sac]` section.
//! - [`update`] — the networks ([`SacNets`]) and the pure update functions [`update_critic`],
//!   [`update_actor`], [`update_temperature`].
//! - [`learner`] — [`SacLearner`]: nets, target, optimizers, the update stream; checkpoints.
//! - [`run`] — reading a finished run: [`SacRun`], which checkpoint is the expert and which the medium
//!   policy, and which recorded episodes `expert_replay` takes.
//! - [`train`](mod@train) — [`train()`]: the environment loop with warm-up, evaluation, policy checkpoints, a
//!   resumable full-state checkpoint and the recorded training episodes (see that module for the files).

pub mod config;
pub mod learner;
pub mod run;
pub mod train;
pub mod update;

pub use config::SacConfig;
pub use learner::{SacLearner, UpdateMetrics, load_policy, policy_action};
pub use run::{ReplayPart, SacRun, select_expert, select_medium, select_replay};
pub use train::{
    EPISODE_RETURN_TAG, EpisodeFile, OLD_EPISODE_RETURN_TAG, PolicyIndex, PolicyIndexEntry,
    ResumeState, TrainOptions, TrainSummary, train,
};
pub use update::{
    ActorMetrics, CriticMetrics, SacNets, update_actor, update_critic, update_temperature,
};
