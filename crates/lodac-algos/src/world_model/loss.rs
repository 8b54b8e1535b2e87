//! The world model's batch, its host-side noise, and the negative ELBO of eq. 7.
//!
//! Eq. 7 as LOMPO codes it (ANCHORS.md section 1.3), with Dreamer's row alignment (`action[t]` led to
//! `obs[t]`, `reward[t]` came with it):
//!
//! ```text
//! L = kl_scale * max(mean_{b,t} KL(q(s_t | h_t, e_t) || p_{k_t}(s_t | h_t)), free_nats)
//!     - mean_{b,t} log N(o_t; decoder(feat_t), I)          (summed over the 64 x 64 x 3 pixels)
//!     - mean_{b,t} log N(r_t; reward(feat_t), 1)     (or N(r_t; reward(feat_t), std(feat_t)^2) with
//!                                                     `reward_std = "learned"`)
//! ```
//!
//! with `feat_t = [h_t, s_t]`, `s_t` the posterior sample and `k_t` the prior head drawn for step `t`
//! (one for the whole batch, as LOMPO's `img_step`). The log-likelihoods include their `-0.5 ln(2 pi)`
//! constants, so the reported values are true log-densities. With `kl_balance = Some(b)` the KL term
//! is DreamerV2's balanced form (ANCHORS.md section 2.2) instead.

use rand::{Rng, RngExt};

use lodac_nn::{
    Device, LatentSeq, Tensor, TensorData, WorldModel, gaussian_kl, gaussian_log_prob,
    images_to_tensor, standard_normal, unit_gaussian_log_prob,
};

/// A batch of `B` sequences of `T` rows for the world model, flat and row-major (the fields of
/// `lodac_data::SequenceBatch` that the model reads).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WmBatch {
    /// `B`.
    pub batch: usize,
    /// `T`.
    pub seq_len: usize,
    /// Image height (64).
    pub height: usize,
    /// Image width (64).
    pub width: usize,
    /// Action size `A`.
    pub action_dim: usize,
    /// `u8` `[B, T, H, W, 3]`.
    pub image: Vec<u8>,
    /// `[B, T, A]`: `action[b, t]` led to `image[b, t]`.
    pub action: Vec<f32>,
    /// `[B, T]`: the reward that came with `image[b, t]`.
    pub reward: Vec<f32>,
    /// `[B, T]`: an episode starts at this row (state and action are reset there).
    pub is_first: Vec<bool>,
}

impl From<&lodac_data::SequenceBatch> for WmBatch {
    fn from(s: &lodac_data::SequenceBatch) -> Self {
        Self {
            batch: s.batch,
            seq_len: s.seq_len,
            height: s.height,
            width: s.width,
            action_dim: s.action_dim,
            image: s.image.clone(),
            action: s.action.clone(),
            reward: s.reward.clone(),
            is_first: s.is_first.clone(),
        }
    }
}

impl From<&lodac_data::Episode> for WmBatch {
    /// One whole episode as a `B = 1` batch (`T` = its rows).
    fn from(e: &lodac_data::Episode) -> Self {
        Self {
            batch: 1,
            seq_len: e.len(),
            height: e.height,
            width: e.width,
            action_dim: e.action_dim,
            image: e.image.clone(),
            action: e.action.clone(),
            reward: e.reward.clone(),
            is_first: e.is_first.clone(),
        }
    }
}

impl WmBatch {
    /// Check that every buffer has the length its shape says.
    pub fn check(&self) -> Result<(), String> {
        let (b, t) = (self.batch, self.seq_len);
        let want = [
            (
                "image",
                self.image.len(),
                b * t * self.height * self.width * 3,
            ),
            ("action", self.action.len(), b * t * self.action_dim),
            ("reward", self.reward.len(), b * t),
            ("is_first", self.is_first.len(), b * t),
        ];
        for (name, got, expected) in want {
            if got != expected {
                return Err(format!(
                    "world-model batch: `{name}` has {got} values, [B={b}, T={t}, ..] needs {expected}"
                ));
            }
        }
        if b == 0 || t == 0 {
            return Err(format!("world-model batch: empty ({b} x {t})"));
        }
        Ok(())
    }

    /// Images as `[B * T, 3, H, W]` in `[-0.5, 0.5]`.
    pub fn images(&self, device: &Device) -> Tensor<4> {
        images_to_tensor(
            &self.image,
            self.batch * self.seq_len,
            self.height,
            self.width,
            device,
        )
    }

    /// Actions as `[B, T, A]`.
    pub fn actions(&self, device: &Device) -> Tensor<3> {
        Tensor::from_data(
            TensorData::new(
                self.action.clone(),
                [self.batch, self.seq_len, self.action_dim],
            ),
            device,
        )
    }

    /// Rewards as `[B, T, 1]`.
    pub fn rewards(&self, device: &Device) -> Tensor<3> {
        Tensor::from_data(
            TensorData::new(self.reward.clone(), [self.batch, self.seq_len, 1]),
            device,
        )
    }
}

/// The random numbers of one world-model forward pass, drawn on the host (flex has one backend
/// generator per process; see `lodac_nn::seed`).
#[derive(Clone, Debug, PartialEq)]
pub struct WmNoise {
    /// `[B, T, S]` standard normals for the posterior samples.
    pub posterior: Vec<f32>,
    /// `T` prior-head indices, one per step for the whole batch (LOMPO).
    pub heads: Vec<usize>,
}

impl WmNoise {
    /// Draw the noise for a `B x T` batch: first the heads, then the normals.
    pub fn sample<R: Rng + ?Sized>(
        rng: &mut R,
        batch: usize,
        seq_len: usize,
        stoch: usize,
        heads: usize,
    ) -> Self {
        let heads = (0..seq_len).map(|_| rng.random_range(0..heads)).collect();
        let posterior = standard_normal(rng, batch * seq_len * stoch);
        Self { posterior, heads }
    }

    /// [`sample`](Self::sample) sized for `model` and `batch`.
    pub fn for_batch<R: Rng + ?Sized>(rng: &mut R, model: &WorldModel, batch: &WmBatch) -> Self {
        Self::sample(
            rng,
            batch.batch,
            batch.seq_len,
            model.rssm.stoch_size(),
            model.rssm.heads(),
        )
    }

    /// The posterior noise as `[B, T, S]`.
    pub fn posterior_tensor(&self, batch: usize, seq_len: usize, device: &Device) -> Tensor<3> {
        let s = self.posterior.len() / (batch * seq_len).max(1);
        Tensor::from_data(
            TensorData::new(self.posterior.clone(), [batch, seq_len, s]),
            device,
        )
    }
}

/// The KL settings of eq. 7's loss.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KlConfig {
    /// Weight of the KL term.
    pub scale: f64,
    /// Lower clamp of the batch-mean KL.
    pub free_nats: f64,
    /// DreamerV2 balancing weight on the prior term, or `None` for the plain KL.
    pub balance: Option<f64>,
}

/// Every term of eq. 7 for one batch, as device tensors (`[1]` each), and what they came from.
#[derive(Clone, Debug)]
pub struct Elbo {
    /// The loss to minimise: `kl_loss - image_ll - reward_ll`.
    pub loss: Tensor<1>,
    /// Mean over `B x T` of the image log-likelihood (summed over pixels).
    pub image_ll: Tensor<1>,
    /// Mean over `B x T` of the reward log-likelihood.
    pub reward_ll: Tensor<1>,
    /// Mean over `B x T` of `KL(posterior || prior)` (summed over the stochastic dimensions), before
    /// free nats and scale.
    pub kl: Tensor<1>,
    /// The KL term as it enters the loss (free nats, balance and scale applied).
    pub kl_loss: Tensor<1>,
    /// The posterior `[B, T, ..]`.
    pub posterior: LatentSeq,
}

/// `kl(mean of KL) -> max(., free)`, with a constant-free clamp so the gradient below `free` is zero.
fn free(kl: Tensor<1>, free_nats: f64) -> Tensor<1> {
    if free_nats > 0.0 {
        kl.clamp_min(free_nats)
    } else {
        kl
    }
}

/// The KL term of eq. 7 from the posterior and prior statistics: `scale * max(mean KL, free)`, or the
/// balanced form.
///
/// # Shapes
/// - all four: `[B, T, S]`
/// - returns: `(kl_loss [1], mean KL [1])`
pub fn kl_term(
    post_mean: Tensor<3>,
    post_std: Tensor<3>,
    prior_mean: Tensor<3>,
    prior_std: Tensor<3>,
    cfg: KlConfig,
) -> (Tensor<1>, Tensor<1>) {
    let kl = gaussian_kl(
        post_mean.clone(),
        post_std.clone(),
        prior_mean.clone(),
        prior_std.clone(),
    )
    .mean()
    .reshape([1]);
    let loss = match cfg.balance {
        None => free(kl.clone(), cfg.free_nats),
        Some(b) => {
            // lhs trains the posterior (prior frozen), rhs the prior (posterior frozen).
            let lhs = gaussian_kl(
                post_mean.clone(),
                post_std.clone(),
                prior_mean.clone().detach(),
                prior_std.clone().detach(),
            )
            .mean()
            .reshape([1]);
            let rhs = gaussian_kl(post_mean.detach(), post_std.detach(), prior_mean, prior_std)
                .mean()
                .reshape([1]);
            free(lhs, cfg.free_nats).mul_scalar(1.0 - b) + free(rhs, cfg.free_nats).mul_scalar(b)
        }
    };
    (loss.mul_scalar(cfg.scale), kl)
}

/// The negative ELBO of eq. 7 on one batch (a pure function of the model, the batch and the noise).
///
/// The encoder runs over all `B x T` frames in one call and the decoder over all `B x T` features in
/// one call; only the GRU and the posterior MLP are unrolled over `T` (see `Rssm::observe`), and the
/// `K` prior heads are evaluated afterwards in one batched matmul (`Rssm::prior_per_step`).
///
/// # Panics
/// If the batch's buffers disagree with its shape (call [`WmBatch::check`] on untrusted input), or if
/// the noise does not match the batch.
pub fn elbo(
    model: &WorldModel,
    batch: &WmBatch,
    noise: &WmNoise,
    kl: KlConfig,
    device: &Device,
) -> Elbo {
    let (b, t) = (batch.batch, batch.seq_len);
    let images = batch.images(device);
    let embed = model.encoder.forward(images.clone());
    let e = embed.dims()[1];
    let post = model.rssm.observe(
        embed.reshape([b, t, e]),
        batch.actions(device),
        &batch.is_first,
        noise.posterior_tensor(b, t, device),
        None,
    );
    let (prior_mean, prior_std) = model.rssm.prior_per_step(post.deter.clone(), &noise.heads);
    let feat = post.feature();
    let f = feat.dims()[2];
    let recon = model.decoder.forward(feat.clone().reshape([b * t, f]));
    let [n, c, h, w] = recon.dims();
    // Unit-variance Gaussian over all pixels of a frame (LOMPO: Independent(Normal(mean, 1), 3)).
    let image_ll = unit_gaussian_log_prob(
        images.reshape([n, c * h * w]),
        recon.reshape([n, c * h * w]),
    )
    .mean()
    .reshape([1]);
    let (rewards, mean) = (batch.rewards(device), model.reward_mean(feat.clone()));
    let reward_ll = match model.reward_std(feat) {
        Some(std) => gaussian_log_prob(rewards, mean, std),
        None => unit_gaussian_log_prob(rewards, mean),
    }
    .mean()
    .reshape([1]);
    let (kl_loss, kl_mean) = kl_term(
        post.mean.clone(),
        post.std.clone(),
        prior_mean,
        prior_std,
        kl,
    );
    let loss = kl_loss.clone() - image_ll.clone() - reward_ll.clone();
    Elbo {
        loss,
        image_ll,
        reward_ll,
        kl: kl_mean,
        kl_loss,
        posterior: post,
    }
}
