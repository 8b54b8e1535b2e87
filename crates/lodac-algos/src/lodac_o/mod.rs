//! LODAC-O: O-RAAC (Urpí, Curi and Krause 2021, `nuria95/O-RAAC`, ANCHORS.md section 4) on the world
//! model's latent features, the paper's "LODAC-O" baseline (issue #7).
//!
//! # Sign convention
//!
//! As in [`crate::lodac`], the critic predicts quantiles of the **return** at fractions `tau` where
//! small `tau` is a bad outcome ([`lodac_core::risk`]). The actor maximises the distorted
//! expectation `E_u[Z(z, a; risk.distort(u))]`, `u ~ U(0, 1)`; for `CVaR_0.7` that is the mean of
//! the worst 30% of returns, fractions `tau ~ U(0, 0.3)`. O-RAAC's own `compute_cvar` would take the
//! **upper** tail for `alpha > 0.5` (ANCHORS.md 7.7); lodac does not copy it.
//!
//! # One update ([`LodacOLearner`] as [`LatentAgent`](crate::LatentAgent))
//!
//! 1. Concatenate the `B_latent` and `B_synthetic` batches (64 + 64 = O-RAAC's 128).
//! 2. VAE ([`update_vae`]): `MSE(D(z, l), a) + 0.5 KL(q(l | z, a) || N(0, I))` ([`vae_loss`]).
//! 3. Critic ([`update_critic`]): `a' = pibar(z', D(z', clip(N(0, I), -0.5, 0.5)))`,
//!    `y_j = r + gamma (1 - d) min_c Zbar_c(z', a'; tau'_j)`, quantile Huber loss with fractions
//!    `tau, tau' ~ U(0, 1)` shared by the batch ([`critic_loss`]).
//! 4. Every [`policy_delay`](LodacOConfig::policy_delay) updates: the actor ([`update_actor`],
//!    [`actor_loss`]), then the Polyak update of the target actor and the target critic.
//!
//! Differences from O-RAAC's code are listed in `docs/algorithms/lodac_o.md`.
//!
//! - [`config`] — [`LodacOConfig`], the `[lodac_o]` section.
//! - [`nets`] — [`ActionVae`], [`PerturbationActor`], [`LodacONets`].
//! - [`loss`] — the pure loss functions.
//! - [`update`] — the update steps.
//! - [`learner`] — [`LodacOLearner`]: state, [`LatentAgent`](crate::LatentAgent), checkpoints.

pub mod config;
pub mod learner;
pub mod loss;
pub mod nets;
pub mod update;

pub use config::LodacOConfig;
pub use learner::{LodacO, LodacOLearner};
pub use loss::{actor_loss, critic_loss, risk_fractions, vae_loss};
pub use nets::{ActionVae, LodacONets, PerturbationActor};
pub use update::{
    ActorMetrics, CriticMetrics, LodacOOptimizers, VaeMetrics, prior_latent, update_actor,
    update_critic, update_vae,
};
