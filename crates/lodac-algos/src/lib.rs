//! Algorithms of lodac (DESIGN.md section 2): each as pure update functions (`nets, batch, rng ->
//! metrics`) plus a thin learner that owns the state.
//!
//! - [`sac`] — Soft Actor-Critic on low-dimensional states: the behaviour policies that generate the
//!   expert / medium / expert_replay datasets ([`sac::train()`] runs a whole training with evaluation,
//!   policy checkpoints, resumable checkpoints and the recorded training episodes). Its
//!   [`ReplayBuffer`] / [`HostBatch`] / [`Batch`] also carry latent transitions for the offline agents.
//! - [`lodac`] — LODAC's distributional actor-critic in latent space ([`LodacLearner`]): twin IQN
//!   critics with CODAC's CQL penalty and a risk-averse (CVaR) actor.
//! - [`lodac_o`] — the LODAC-O baseline (O-RAAC in latent space, [`LodacOLearner`]): a BCQ-style
//!   VAE of the behaviour actions, a perturbation actor and an IQN critic maximising `CVaR_0.7`.
//! - [`agent`] — [`LatentAgent`], what Algorithm 1 needs from LODAC and each baseline.
//! - [`learner`] — [`Learner`], the one [`LatentAgent`] of every offline algorithm: each algorithm
//!   implements [`Algorithm`] (its networks, optimizers, batch sizes, update and acting) and the
//!   learner does the rest (validation, rows to tensors, streams, checkpoints).
//! - [`lompo`] — the LOMPO baseline in latent space ([`LompoLearner`]).
//! - [`combo`] — the COMBO baseline in latent space ([`ComboLearner`]).
//! - [`shared`], [`distributional`], [`twin_q`] — the building blocks more than one algorithm uses:
//!   batches, the log-scalar, config checks; the quantile Huber loss and distributional TD target
//!   (LODAC, LODAC-O); the MSE twin critics' loss (LOMPO, COMBO). No algorithm module imports another.
//! - [`offline`] — Algorithm 1 around any [`LatentAgent`]: `B_latent`, `B_synthetic`, evaluation from
//!   pixels, the resumable loop.
//! - [`registry`] — [`Algo`], the algorithms by name (`--algo`), and building each one's agent.
//! - [`datasets`] — making offline datasets (`lodac dataset make`): random, scripted and mixed
//!   policies rolled out, and a SAC run's expert, medium and expert_replay data (paper App. B).
//! - [`probe`] — diagnostics of a world model on a dataset: action sensitivity, errors by position in
//!   the episode, latent behaviour cloning (`lodac probe`).

pub mod agent;
pub mod combo;
pub mod datasets;
pub mod distributional;
pub mod learner;
pub mod lodac;
pub mod lodac_o;
pub mod lompo;
pub mod offline;
pub mod probe;
pub mod registry;
pub mod sac;
pub mod shared;
pub mod twin_q;
pub mod world_model;

pub use agent::{LatentAgent, Metric};
pub use combo::{Combo, ComboConfig, ComboLearner};
pub use learner::{Algorithm, Learner, Optimizers, UpdateInput};
pub use lodac::{Lodac, LodacConfig, LodacLearner};
pub use lodac_data::{HostBatch, ReplayBuffer};
pub use lodac_o::{LodacO, LodacOConfig, LodacOLearner};
pub use lompo::{Lompo, LompoConfig, LompoLearner};
pub use registry::{Algo, AlgoConfigs};
pub use sac::{SacConfig, SacLearner};
pub use shared::{Batch, LogScalar, MetricSink};
