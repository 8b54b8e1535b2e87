//! LODAC's distributional actor-critic in latent space (paper section 5.1, eq. 4 and 8-11, App. C,
//! Alg. 1 lines 18-22), following CODAC's code (`JasonMa2016/CODAC`, ANCHORS.md section 3).
//!
//! # Sign convention (the one place it is stated)
//!
//! The paper learns the quantile function of the **cost** `Z = -sum_t gamma^t r_t` and has the actor
//! minimise `CVaR_alpha(Z) = 1/(1 - alpha) int_alpha^1 F_Z^{-1}(tau) dtau` (eq. 9, 11). lodac's
//! critic instead predicts quantiles of the **return** `R = -Z` (as CODAC's code does), at fractions
//! `tau` where **small `tau` is a bad outcome** ([`lodac_core::risk`]). Since
//! `F_R^{-1}(tau) = -F_Z^{-1}(1 - tau)`, minimising `CVaR_alpha(Z)` is maximising
//! `1/(1 - alpha) int_0^{1-alpha} F_R^{-1}(tau) dtau`, the mean of the worst `1 - alpha` of returns:
//! the actor maximises the distorted expectation `sum_i w(tau_hat_i) p_i Z(z, a; tau_hat_i)` with
//! `w = `[`RiskMeasure::weight`](lodac_core::risk::RiskMeasure::weight) (`1{tau < 1 - alpha} /
//! (1 - alpha)` for CVaR). `CVaR_0.7` therefore looks at fractions below 0.3. The TD target is
//! `r + gamma Z'` (not `-r`), and the CQL penalty pushes **return** quantiles of out-of-data actions
//! down, as in CQL.
//!
//! # One update ([`LodacLearner`] as [`LatentAgent`](crate::LatentAgent))
//!
//! 1. Concatenate the `B_latent` and `B_synthetic` batches (128 + 128).
//! 2. Critic ([`update_critic`]): fractions `(tau_hat, p)` and `(tau_hat', p')` per row
//!    ([`quantile_fractions`]); `a' ~ pi(.|z')`; target
//!    `y_j = r + gamma (1 - d) (min_k Z'_k(z', a'; tau_hat'_j) - beta log pi(a'|z'))` ([`td_target`];
//!    without the `beta log pi` term under [`Backup::Plain`], the paper's `delta`);
//!    quantile Huber loss of eq. 4 ([`quantile_huber_loss`]); CQL gap at one fraction column over
//!    uniform, `pi(z)` and `pi(z')` actions ([`cql_gap`]); penalty `alpha' (omega gap - zeta)`
//!    ([`cql_penalty`]); Lagrange step of `alpha'` ([`lagrange_loss`]).
//! 3. Actor ([`update_actor`]): fresh fractions, `a~ ~ pi(.|z)` reparameterised, loss
//!    `mean(beta log pi - min_k sum_i w p Z_k)` ([`actor_objective`]); with the optional
//!    `lodac.bc_alpha` (not in the paper), TD3+BC's imitation term on the `B_latent` rows
//!    ([`imitation_objective`]).
//! 4. Temperature ([`update_temperature`]) to the target entropy `-|A|`.
//! 5. Polyak update of the target critics ([`update_target`]).
//!
//! Differences from CODAC's code are listed in `docs/algorithms/lodac.md`.
//!
//! - [`config`] — [`LodacConfig`], the `[lodac]` section.
//! - [`fractions`] — [`quantile_fractions`]: random-partition or uniform `(tau_hat, p)`.
//! - [`loss`] — the pure loss functions.
//! - [`update`] — [`LodacNets`] and the update steps.
//! - [`learner`] — [`LodacLearner`]: state, [`LatentAgent`](crate::LatentAgent), checkpoints.

pub mod config;
pub mod fractions;
pub mod learner;
pub mod loss;
pub mod update;

pub use config::{Backup, CqlPushUp, FractionKind, LodacConfig};
pub use fractions::{Fractions, quantile_fractions, random_partition};
pub use learner::{Lodac, LodacLearner};
pub use loss::{
    actor_objective, cql_gap, cql_penalty, imitation_objective, lagrange_loss, quantile_huber_loss,
    risk_weights, td_target,
};
pub use update::{
    ActorMetrics, CriticMetrics, LodacNets, LodacOptimizers, update_actor, update_critic,
    update_target, update_temperature,
};
