//! The latent world model of LODAC (paper section 5.1, eq. 7; App. C; Alg. 1 lines 1-16), LOMPO-style
//! (ANCHORS.md sections 1.2-1.6; DESIGN.md section 6): training with the negative ELBO, open-loop
//! predictions, and the latents the agent trains on.
//!
//! - [`WorldModelConfig`] — every key, with the `debug`, `cpu` and `paper` presets.
//! - [`elbo`], [`kl_term`] — eq. 7 on a [`WmBatch`] with host-drawn [`WmNoise`].
//! - [`train_step`] — one pure update (`model, batch, rng -> metrics`); [`WorldModelLearner`] owns the
//!   model, optimizer and step, and saves and loads checkpoints.
//! - [`open_loop`] — posterior on the first frames, then the prior with the recorded actions.
//! - [`held_out_errors`] — reconstruction, reward and open-loop errors on held-out sequences.
//! - [`encode_sequences`] (`B_latent`) and [`imagine`] (`B_synthetic`, with LOMPO's penalty).
//!
//! - [`env_batch`] — a batch straight from a built-in environment (tests, benches, smoke runs).
//!
//! The networks themselves are `lodac_nn::WorldModel`.

mod config;
mod data;
mod held_out;
mod latent;
mod learner;
mod loss;

pub use config::{RewardStd, WorldModelConfig};
pub use data::env_batch;
pub use held_out::{HeldOutErrors, PairMoments, held_out_errors};
pub use latent::{
    LatentSequences, Rollout, encode_sequences, encode_with_noise, imagine, start_states,
};
pub use learner::{
    OpenLoop, WmMetrics, WorldModelError, WorldModelLearner, check_batch, evaluate, num_params,
    open_loop, train_step,
};
pub use loss::{Elbo, KlConfig, WmBatch, WmNoise, elbo, kl_term};
