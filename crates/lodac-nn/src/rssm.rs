//! The recurrent state-space model of LOMPO (`RSSME`, models.py:10-81; ANCHORS.md sections 1.2, 1.5):
//! a GRU deterministic state, a diagonal-Gaussian stochastic state, a posterior on `[deter, embed]`,
//! and an ensemble of `K` prior heads over the GRU output, one drawn per step.
//!
//! ```text
//! x_t     = elu(W_in [s_{t-1}, a_t] + b)                 (img1, shared)
//! h_t     = GRU(x_t, h_{t-1})                            (shared)
//! prior_k = Dense(2S)(elu(Dense(H)(h_t)))                (img2_k, img3_k: one pair per head k)
//! post    = Dense(2S)(elu(Dense(H)([h_t, e_t])))         (obs1, obs2)
//! std     = softplus(raw) + min_std                      (min_std 0.1: LOMPO/Dreamer models.py)
//! ```
//!
//! Row alignment is Dreamer's (lodac-data's): `a_t` is the action that led to observation `t`, so step
//! `t` of [`Rssm::observe`] takes `action[:, t]` and `embed[:, t]`. Where `is_first[b, t]` is true the
//! previous state and the action are zeroed first (DreamerV2's reset; LOMPO trains on chunks that never
//! cross an episode start, so it has no flag).
//!
//! The prior heads are stored stacked (`[K, ..]` weights) so that all `K` heads run as one batched
//! matmul; [`Rssm::observe`] leaves the prior out of its sequential loop, because the prior at step `t`
//! depends only on `h_t`: [`Rssm::prior_per_step`] evaluates it afterwards over all `B x T` states at once.
//!
//! Random numbers never come from the backend here: callers pass standard-normal noise and head indices
//! drawn on the host from a `SeedTree` stream (flex has one generator per process).

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::softplus;

use crate::elu::elu;

use crate::{Device, Distribution, Module, Tensor, TensorData};
use crate::{GruCell, GruCellConfig};

/// Shape of an [`Rssm`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RssmConfig {
    /// Stochastic state size `S` (LOMPO 64).
    pub stoch: usize,
    /// Deterministic (GRU) state size `D` (LOMPO 256).
    pub deter: usize,
    /// Hidden width `H` of the input, prior and posterior layers (LOMPO `hidden = deter_size` 256).
    pub hidden: usize,
    /// Action size `A`.
    pub action: usize,
    /// Embedding size `E` (the encoder's output).
    pub embed: usize,
    /// Number of prior heads `K` (LOMPO `num_models` 7).
    pub heads: usize,
    /// Added to `softplus` for every standard deviation (LOMPO / Dreamer 0.1).
    pub min_std: f64,
}

impl RssmConfig {
    /// Build with PyTorch's default `Linear` initialisation for every dense layer (each prior head as
    /// its own `Linear`: `U(+-1/sqrt(fan_in))` for weight and bias) and `GRUCell`'s for the GRU.
    pub fn init(&self, device: &Device) -> Rssm {
        let (s, d, h, a, e, k) = (
            self.stoch,
            self.deter,
            self.hidden,
            self.action,
            self.embed,
            self.heads,
        );
        let uniform = |fan_in: usize, shape: [usize; 3]| {
            let b = 1.0 / (fan_in as f64).sqrt();
            Param::from_tensor(Tensor::<3>::random(
                shape,
                Distribution::Uniform(-b, b),
                device,
            ))
        };
        let img_in = LinearConfig::new(s + a, h).init(device);
        let gru = GruCellConfig::new(h, d).init(device);
        let prior = EnsembleHeads {
            w1: uniform(d, [k, d, h]),
            b1: uniform(d, [k, 1, h]),
            w2: uniform(h, [k, h, 2 * s]),
            b2: uniform(h, [k, 1, 2 * s]),
        };
        let obs1 = LinearConfig::new(d + e, h).init(device);
        let obs2 = LinearConfig::new(h, 2 * s).init(device);
        crate::init_params(Rssm {
            img_in,
            gru,
            prior,
            obs1,
            obs2,
            min_std: self.min_std,
        })
    }
}

/// The `K` prior heads, stacked: head `k` is `Dense(2S)(elu(Dense(H)(h)))` with weights `w1[k]`, `b1[k]`,
/// `w2[k]`, `b2[k]` (burn's row layout: `w1[k]` is PyTorch's `img2_k.weight.T`).
#[derive(Module, Debug)]
pub struct EnsembleHeads {
    /// `[K, D, H]`.
    pub w1: Param<Tensor<3>>,
    /// `[K, 1, H]`.
    pub b1: Param<Tensor<3>>,
    /// `[K, H, 2S]`.
    pub w2: Param<Tensor<3>>,
    /// `[K, 1, 2S]`.
    pub b2: Param<Tensor<3>>,
}

impl EnsembleHeads {
    /// Number of heads `K`.
    pub fn len(&self) -> usize {
        self.w1.lazy_shape().dims::<3>()[0]
    }

    /// Whether there are no heads.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// All heads on the same inputs, as one batched matmul per layer.
    ///
    /// # Shapes
    /// - `h`: `[n, D]`
    /// - returns: `[K, n, 2S]` (raw mean and pre-softplus std, concatenated)
    pub fn forward_all(&self, h: Tensor<2>) -> Tensor<3> {
        let [n, d] = h.dims();
        let k = self.len();
        let x = h.unsqueeze_dim::<3>(0).expand([k, n, d]);
        let x = elu(x.matmul(self.w1.val()) + self.b1.val());
        x.matmul(self.w2.val()) + self.b2.val()
    }

    /// One head.
    ///
    /// # Shapes
    /// - `h`: `[n, D]`
    /// - returns: `[n, 2S]`
    pub fn forward_one(&self, h: Tensor<2>, k: usize) -> Tensor<2> {
        let w1 = self.w1.val().narrow(0, k, 1).squeeze_dim::<2>(0);
        let b1 = self.b1.val().narrow(0, k, 1).squeeze_dim::<2>(0);
        let w2 = self.w2.val().narrow(0, k, 1).squeeze_dim::<2>(0);
        let b2 = self.b2.val().narrow(0, k, 1).squeeze_dim::<2>(0);
        let x = elu(h.matmul(w1) + b1);
        x.matmul(w2) + b2
    }
}

/// LOMPO's RSSM with an ensemble of prior heads; see the module docs.
///
/// Parameters: `img_in.*` (`[S + A, H]`: rows `0..S` act on the stoch, `S..` on the action), `gru.*`
/// (see [`GruCell`]), `prior.{w1,b1,w2,b2}` (see [`EnsembleHeads`]), `obs1.*` (`[D + E, H]`: rows
/// `0..D` on the deter, `D..` on the embedding), `obs2.*` (`[H, 2S]`: columns `0..S` the mean, `S..` the
/// pre-softplus std).
#[derive(Module, Debug)]
pub struct Rssm {
    /// `[stoch, action] -> H`, elu.
    pub img_in: Linear,
    /// The deterministic transition.
    pub gru: GruCell,
    /// The `K` prior heads.
    pub prior: EnsembleHeads,
    /// `[deter, embed] -> H`, elu.
    pub obs1: Linear,
    /// `H -> 2S`: posterior mean and pre-softplus std.
    pub obs2: Linear,
    /// Minimum standard deviation.
    #[module(skip)]
    pub min_std: f64,
}

/// A Gaussian over the stochastic state, with the deterministic state it belongs to.
#[derive(Clone, Debug)]
pub struct LatentSeq {
    /// `[B, T, D]`.
    pub deter: Tensor<3>,
    /// `[B, T, S]`: a sample `mean + std * noise`.
    pub stoch: Tensor<3>,
    /// `[B, T, S]`.
    pub mean: Tensor<3>,
    /// `[B, T, S]`.
    pub std: Tensor<3>,
}

impl LatentSeq {
    /// The feature `[deter, stoch]` the heads read.
    ///
    /// # Shapes
    /// - returns: `[B, T, D + S]`
    pub fn feature(&self) -> Tensor<3> {
        Tensor::cat(vec![self.deter.clone(), self.stoch.clone()], 2)
    }
}

impl Rssm {
    /// Stochastic size `S`.
    pub fn stoch_size(&self) -> usize {
        self.obs2.weight.lazy_shape().dims::<2>()[1] / 2
    }

    /// Deterministic size `D`.
    pub fn deter_size(&self) -> usize {
        self.gru.hidden_size()
    }

    /// Action size `A`.
    pub fn action_size(&self) -> usize {
        self.img_in.weight.lazy_shape().dims::<2>()[0] - self.stoch_size()
    }

    /// Number of prior heads `K`.
    pub fn heads(&self) -> usize {
        self.prior.len()
    }

    /// Raw `[mean, pre-std]` to `(mean, softplus(pre-std) + min_std)` over the last axis.
    ///
    /// # Shapes
    /// - `raw`: `[.., 2S]`; returns two `[.., S]`
    pub fn split_stats<const R: usize>(&self, raw: Tensor<R>) -> (Tensor<R>, Tensor<R>) {
        let s = raw.dims()[R - 1] / 2;
        let mean = raw.clone().narrow(R - 1, 0, s);
        let std = softplus(raw.narrow(R - 1, s, s), 1.0).add_scalar(self.min_std);
        (mean, std)
    }

    /// `x = elu(W_in [stoch, action] + b)` split into its two row blocks, so that the action part of a
    /// whole sequence can be computed in one matmul.
    fn img_in_parts(&self) -> (Tensor<2>, Tensor<2>, Tensor<1>) {
        let s = self.stoch_size();
        let w = self.img_in.weight.val();
        let [rows, cols] = w.dims();
        let b = match &self.img_in.bias {
            Some(b) => b.val(),
            None => Tensor::zeros([cols], &w.device()),
        };
        (w.clone().narrow(0, 0, s), w.narrow(0, s, rows - s), b)
    }

    fn obs1_parts(&self) -> (Tensor<2>, Tensor<2>, Tensor<1>) {
        let d = self.deter_size();
        let w = self.obs1.weight.val();
        let [rows, cols] = w.dims();
        let b = match &self.obs1.bias {
            Some(b) => b.val(),
            None => Tensor::zeros([cols], &w.device()),
        };
        (w.clone().narrow(0, 0, d), w.narrow(0, d, rows - d), b)
    }

    /// The deterministic transition `h' = GRU(elu(W_in [stoch, action] + b), h)` (LOMPO `img_step`'s
    /// shared part).
    ///
    /// # Shapes
    /// - `deter`: `[n, D]`, `stoch`: `[n, S]`, `action`: `[n, A]`
    /// - returns: `[n, D]`
    pub fn deter_step(&self, deter: Tensor<2>, stoch: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let x = elu(self.img_in.forward(Tensor::cat(vec![stoch, action], 1)));
        self.gru.forward(x, deter)
    }

    /// All `K` prior heads at the given deterministic states.
    ///
    /// # Shapes
    /// - `deter`: `[n, D]`
    /// - returns: `(mean, std)`, each `[K, n, S]`
    pub fn prior_all(&self, deter: Tensor<2>) -> (Tensor<3>, Tensor<3>) {
        self.split_stats(self.prior.forward_all(deter))
    }

    /// Prior head `k`.
    ///
    /// # Shapes
    /// - `deter`: `[n, D]`
    /// - returns: `(mean, std)`, each `[n, S]`
    pub fn prior_one(&self, deter: Tensor<2>, k: usize) -> (Tensor<2>, Tensor<2>) {
        self.split_stats(self.prior.forward_one(deter, k))
    }

    /// The prior of a whole sequence with head `heads[t]` at step `t` (the same head for the whole
    /// batch, as LOMPO draws one `k` per `img_step` call). All `K` heads run as one batched matmul over
    /// all `B x T` states and a one-hot mask picks each step's head, which is cheaper on the CPU than `T`
    /// small calls; only the picked head gets gradient.
    ///
    /// # Shapes
    /// - `deter`: `[B, T, D]`; `heads`: `T` indices `< K`
    /// - returns: `(mean, std)`, each `[B, T, S]`
    ///
    /// # Panics
    /// If `heads.len() != T` or an index is `>= K`.
    pub fn prior_per_step(&self, deter: Tensor<3>, heads: &[usize]) -> (Tensor<3>, Tensor<3>) {
        let [b, t, d] = deter.dims();
        let k = self.heads();
        assert_eq!(
            heads.len(),
            t,
            "prior_per_step: {} head indices for {t} steps",
            heads.len()
        );
        assert!(
            heads.iter().all(|&h| h < k),
            "prior_per_step: head index >= K = {k}"
        );
        let device = deter.device();
        if heads.iter().all(|&h| h == heads[0]) {
            let raw = self.prior.forward_one(deter.reshape([b * t, d]), heads[0]);
            let two_s = raw.dims()[1];
            return self.split_stats(raw.reshape([b, t, two_s]));
        }
        let raw = self.prior.forward_all(deter.reshape([b * t, d]));
        let two_s = raw.dims()[2];
        let raw = raw.reshape([k, b, t, two_s]);
        let mut onehot = vec![0f32; k * t];
        for (step, &h) in heads.iter().enumerate() {
            onehot[h * t + step] = 1.0;
        }
        let mask = Tensor::<4>::from_data(TensorData::new(onehot, [k, 1, t, 1]), &device);
        let picked = (raw * mask).sum_dim(0).reshape([b, t, two_s]);
        self.split_stats(picked)
    }

    /// The posterior over a sequence (LOMPO / Dreamer `observe`): filter `h_t`, `s_t ~ q(s_t | h_t, e_t)`
    /// step by step. The prior is not computed here; see [`Rssm::prior_per_step`].
    ///
    /// The action and embedding parts of the first layers are computed for all steps at once (one
    /// matmul each) outside the sequential loop; inside it run only the stoch part of `img_in`, the GRU
    /// and the posterior MLP.
    ///
    /// # Shapes
    /// - `embed`: `[B, T, E]`; `action`: `[B, T, A]` (`action[:, t]` led to observation `t`)
    /// - `is_first`: `B * T` flags, row-major `[B, T]`: zero the previous state and the action there
    /// - `noise`: `[B, T, S]` standard-normal draws for the posterior samples
    /// - `init`: `(deter [B, D], stoch [B, S])`, or zeros when `None`
    /// - returns: the posterior [`LatentSeq`] `[B, T, ..]`
    ///
    /// # Panics
    /// If the shapes disagree.
    pub fn observe(
        &self,
        embed: Tensor<3>,
        action: Tensor<3>,
        is_first: &[bool],
        noise: Tensor<3>,
        init: Option<(Tensor<2>, Tensor<2>)>,
    ) -> LatentSeq {
        let [b, t, e] = embed.dims();
        let [_, _, a] = action.dims();
        assert_eq!(
            action.dims()[..2],
            [b, t],
            "observe: action is not [B, T, A]"
        );
        assert_eq!(is_first.len(), b * t, "observe: is_first is not [B, T]");
        let (s, d) = (self.stoch_size(), self.deter_size());
        let device = embed.device();
        let any_first = is_first.iter().any(|&f| f);
        let step_first: Vec<bool> = (0..t)
            .map(|step| (0..b).any(|i| is_first[i * t + step]))
            .collect();
        let keep_mask = |step: usize| {
            let keep: Vec<f32> = (0..b)
                .map(|i| if is_first[i * t + step] { 0.0 } else { 1.0 })
                .collect();
            Tensor::<2>::from_data(TensorData::new(keep, [b, 1]), &device)
        };
        let action = if any_first {
            let keep: Vec<f32> = is_first
                .iter()
                .map(|&f| if f { 0.0 } else { 1.0 })
                .collect();
            action * Tensor::<3>::from_data(TensorData::new(keep, [b, t, 1]), &device)
        } else {
            action
        };
        let (w_s, w_a, b_in) = self.img_in_parts();
        let (w_h, w_e, b_obs) = self.obs1_parts();
        let h = w_s.dims()[1];
        // Time-major so that step `t` is a contiguous slice.
        let a_part = (action.swap_dims(0, 1).reshape([t * b, a]).matmul(w_a) + b_in.unsqueeze())
            .reshape([t, b, h]);
        let e_part = (embed.reshape([b * t, e]).matmul(w_e) + b_obs.unsqueeze())
            .reshape([b, t, h])
            .swap_dims(0, 1);
        let noise = noise.swap_dims(0, 1);
        let (mut deter, mut stoch) = match init {
            Some((d0, s0)) => (d0, s0),
            None => (
                Tensor::<2>::zeros([b, d], &device),
                Tensor::<2>::zeros([b, s], &device),
            ),
        };
        let mut deters = Vec::with_capacity(t);
        let mut stochs = Vec::with_capacity(t);
        let mut means = Vec::with_capacity(t);
        let mut stds = Vec::with_capacity(t);
        for (step, &first) in step_first.iter().enumerate() {
            if first {
                let keep = keep_mask(step);
                deter = deter * keep.clone();
                stoch = stoch * keep;
            }
            let x =
                elu(stoch.matmul(w_s.clone()) + a_part.clone().narrow(0, step, 1).reshape([b, h]));
            deter = self.gru.forward(x, deter);
            let y = elu(deter.clone().matmul(w_h.clone())
                + e_part.clone().narrow(0, step, 1).reshape([b, h]));
            let (mean, std) = self.split_stats(self.obs2.forward(y));
            stoch = mean.clone() + std.clone() * noise.clone().narrow(0, step, 1).reshape([b, s]);
            deters.push(deter.clone());
            stochs.push(stoch.clone());
            means.push(mean);
            stds.push(std);
        }
        LatentSeq {
            deter: Tensor::stack(deters, 1),
            stoch: Tensor::stack(stochs, 1),
            mean: Tensor::stack(means, 1),
            std: Tensor::stack(stds, 1),
        }
    }

    /// One prior (imagination) step with head `k` (LOMPO `img_step(prev, a, k)`).
    ///
    /// # Shapes
    /// - `deter`: `[n, D]`, `stoch`: `[n, S]`, `action`: `[n, A]`, `noise`: `[n, S]`
    /// - returns: `(deter', stoch', mean, std)` with `deter'` `[n, D]`, the rest `[n, S]`
    pub fn imagine_step(
        &self,
        deter: Tensor<2>,
        stoch: Tensor<2>,
        action: Tensor<2>,
        noise: Tensor<2>,
        k: usize,
    ) -> (Tensor<2>, Tensor<2>, Tensor<2>, Tensor<2>) {
        let deter = self.deter_step(deter, stoch, action);
        let (mean, std) = self.prior_one(deter.clone(), k);
        let stoch = mean.clone() + std.clone() * noise;
        (deter, stoch, mean, std)
    }
}
