//! The world model's outputs for the agent: posterior features of whole sequences (`B_latent`, paper
//! section 5.1 and Alg. 1 lines 4-7) and imagined prior rollouts with LOMPO's uncertainty penalty
//! (`B_synthetic`, Alg. 1 lines 8-16; ANCHORS.md section 1.5).

use rand::{Rng, RngExt};

use lodac_nn::{
    Device, Module, Tensor, TensorData, WorldModel, gaussian_log_prob, normal_tensor,
    standard_normal,
};

use super::loss::WmBatch;

/// Posterior latents of `B` sequences of `T` rows, on the host.
///
/// Row alignment is the data's: `feat[b, t]` encodes `image[b, t]`, which `action[b, t]` led to. So the
/// latent transitions are `(feat[t], action[t + 1], reward[t + 1], feat[t + 1])` for `t = 0 .. T - 2`
/// (LOMPO lompo.py:519-546; ANCHORS.md section 1.6).
#[derive(Clone, Debug, PartialEq)]
pub struct LatentSequences {
    /// `B`.
    pub batch: usize,
    /// `T`.
    pub seq_len: usize,
    /// Deterministic size `D`.
    pub deter_size: usize,
    /// Stochastic size `S`.
    pub stoch_size: usize,
    /// `[B, T, D]`.
    pub deter: Vec<f32>,
    /// `[B, T, S]`: posterior samples (LOMPO stores samples, not means).
    pub stoch: Vec<f32>,
    /// `[B, T, D + S]`: the feature `[deter, stoch]`.
    pub feat: Vec<f32>,
}

fn host<const D: usize>(x: Tensor<D>) -> Vec<f32> {
    x.into_data().try_into_vec::<f32>().unwrap_or_default()
}

/// Filter whole sequences with the posterior (no gradients): `B_latent`'s features. For full episodes
/// pass one episode per row (`B = 1, T = episode length`) or several of equal length.
///
/// # Panics
/// If the batch does not fit the model.
pub fn encode_sequences<R: Rng + ?Sized>(
    model: &WorldModel,
    batch: &WmBatch,
    rng: &mut R,
    device: &Device,
) -> LatentSequences {
    let (b, t) = (batch.batch, batch.seq_len);
    let noise = standard_normal(rng, b * t * model.rssm.stoch_size());
    encode_with_noise(model, batch, noise, device)
}

/// [`encode_sequences`] with given posterior noise.
///
/// # Shapes
/// - `noise`: `[B, T, S]` row-major standard-normal draws
///
/// # Panics
/// If the batch or the noise does not fit the model.
pub fn encode_with_noise(
    model: &WorldModel,
    batch: &WmBatch,
    noise: Vec<f32>,
    device: &Device,
) -> LatentSequences {
    let model = model.clone().no_grad();
    let (b, t) = (batch.batch, batch.seq_len);
    let s = model.rssm.stoch_size();
    let embed = model.encoder.forward(batch.images(device));
    let e = embed.dims()[1];
    let noise = Tensor::<3>::from_data(TensorData::new(noise, [b, t, s]), device);
    let post = model.rssm.observe(
        embed.reshape([b, t, e]),
        batch.actions(device),
        &batch.is_first,
        noise,
        None,
    );
    let feat = post.feature();
    LatentSequences {
        batch: b,
        seq_len: t,
        deter_size: model.rssm.deter_size(),
        stoch_size: s,
        deter: host(post.deter),
        stoch: host(post.stoch),
        feat: host(feat),
    }
}

/// Imagined rollouts of `L` steps from `N` start states, on the host (LOMPO's latent data generation).
///
/// Step `h = 0 .. L - 1`: `action[h] = policy(h, feat[h])`; `h' = GRU(...)`; every prior head `k` gives
/// `p_k(s | h')`; one head, drawn per step for the whole batch, samples `s'`; `reward[h] =
/// reward_head(feat[h + 1])` (the reward predicted from the *next* feature; with a learned reward std
/// a sample `mean + std * eps`, Algorithm 1's `r_t ~ r_theta`); `penalty[h] = std_k log
/// p_k(s')` (population std over the `K` heads, TF's `reduce_std`; ANCHORS.md section 1.5).
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout {
    /// Start states `N`.
    pub starts: usize,
    /// Horizon `L`.
    pub horizon: usize,
    /// Feature size `D + S`.
    pub feat_size: usize,
    /// Action size `A`.
    pub action_dim: usize,
    /// `[L + 1, N, D + S]`: `feat[0]` the start states.
    pub feat: Vec<f32>,
    /// `[L, N, A]`.
    pub action: Vec<f32>,
    /// `[L, N]`: the reward head's mean at `feat[h + 1]`, or a sample of its Gaussian when the model
    /// learns the reward std.
    pub reward: Vec<f32>,
    /// `[L, N]`: the std over the `K` heads of `log p_k(s_{h+1})`.
    pub penalty: Vec<f32>,
    /// `L`: the head that sampled each step.
    pub heads: Vec<usize>,
}

impl Rollout {
    /// LOMPO's penalised reward `reward - lambda * penalty` (lambda 5 in LOMPO; ANCHORS.md section 1.5).
    ///
    /// # Shapes
    /// - returns: `[L, N]`
    pub fn penalized_reward(&self, lambda: f32) -> Vec<f32> {
        self.reward
            .iter()
            .zip(&self.penalty)
            .map(|(r, u)| r - lambda * u)
            .collect()
    }
}

/// Start states for [`imagine`] from the posterior of a batch: every `(b, t)` row (LOMPO starts from
/// all `64 x 50` posterior states of a model batch).
///
/// # Shapes
/// - returns: `(deter [B * T, D], stoch [B * T, S])`
pub fn start_states(latents: &LatentSequences, device: &Device) -> (Tensor<2>, Tensor<2>) {
    let n = latents.batch * latents.seq_len;
    (
        Tensor::from_data(
            TensorData::new(latents.deter.clone(), [n, latents.deter_size]),
            device,
        ),
        Tensor::from_data(
            TensorData::new(latents.stoch.clone(), [n, latents.stoch_size]),
            device,
        ),
    )
}

/// Roll the prior out for `horizon` steps from `(deter, stoch)` with actions from `policy(h, feat_h)`
/// (give recorded actions with `|h, _| actions[h].clone()`, or random ones for Alg. 1's first
/// synthetic data). No gradients flow (the model is used without them); all `K` heads run as one
/// batched matmul per step. See [`Rollout`] for what is recorded.
///
/// # Shapes
/// - `deter`: `[N, D]`, `stoch`: `[N, S]`
/// - `policy`: `(h, feat [N, D + S]) -> action [N, A]`
pub fn imagine<R, P>(
    model: &WorldModel,
    deter: Tensor<2>,
    stoch: Tensor<2>,
    horizon: usize,
    mut policy: P,
    rng: &mut R,
) -> Rollout
where
    R: Rng + ?Sized,
    P: FnMut(usize, Tensor<2>) -> Tensor<2>,
{
    let model = model.clone().no_grad();
    let rssm = &model.rssm;
    let device = deter.device();
    let [n, d] = deter.dims();
    let s = rssm.stoch_size();
    let k = rssm.heads();
    let (mut deter, mut stoch) = (deter.detach(), stoch.detach());
    let mut feat = Tensor::cat(vec![deter.clone(), stoch.clone()], 1);
    let mut feats = vec![host(feat.clone())];
    let (mut actions, mut rewards, mut penalties, mut heads) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut action_dim = 0;
    for h in 0..horizon {
        let action = policy(h, feat.clone()).detach();
        action_dim = action.dims()[1];
        deter = rssm.deter_step(deter, stoch, action.clone());
        let (mean, std) = rssm.prior_all(deter.clone()); // [K, N, S]
        let head = rng.random_range(0..k);
        let eps = normal_tensor(rng, n, s, &device);
        let pick = |x: Tensor<3>| x.narrow(0, head, 1).reshape([n, s]);
        stoch = pick(mean.clone()) + pick(std.clone()) * eps;
        // log p_k(s') for every head k: [K, N]
        let logp = gaussian_log_prob(
            stoch.clone().unsqueeze_dim::<3>(0).expand([k, n, s]),
            mean,
            std,
        )
        .reshape([k, n]);
        let centred = logp.clone() - logp.mean_dim(0);
        let penalty = centred.square().mean_dim(0).sqrt().reshape([n]);
        feat = Tensor::cat(vec![deter.clone(), stoch.clone()], 1);
        let mut reward = model.reward_mean(feat.clone());
        if let Some(std) = model.reward_std(feat.clone()) {
            // Drawn after the latent's noise, and only for such models: unit-variance models keep
            // their random stream.
            reward = reward + std * normal_tensor(rng, n, 1, &device);
        }
        let reward = reward.reshape([n]);
        feats.push(host(feat.clone()));
        actions.extend(host(action));
        rewards.extend(host(reward));
        penalties.extend(host(penalty));
        heads.push(head);
    }
    Rollout {
        starts: n,
        horizon,
        feat_size: d + s,
        action_dim,
        feat: feats.concat(),
        action: actions,
        reward: rewards,
        penalty: penalties,
        heads,
    }
}
