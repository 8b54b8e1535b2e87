//! Twin implicit quantile critics (IQN, Dabney et al. 2018) evaluated as one batched network.
//!
//! The architecture is CODAC's `QuantileMlp` (`distributional/networks.py`, ANCHORS.md section 3.2),
//! for each critic `k`:
//!
//! ```text
//! base_k(z, a)  = ReLU(LN(Linear(F + A -> H)([z, a])))
//! phi_k(tau)    = Sigmoid(LN(Linear(E -> H)([cos(pi * i * tau)]_{i = 1..E})))
//! h             = base_k(z, a) * phi_k(tau)                           (element-wise, per quantile)
//! h             = ReLU(LN(Linear(H -> H)(h)))                         (layers - 1 times)
//! Z_k(z, a; tau) = Linear(H -> 1)(h)
//! ```
//!
//! The two critics are not two modules: every weight carries a leading axis of size 2 (`[2, d_in,
//! d_out]`) and each layer is one batched matmul, so a forward pass over `B` states, `M` actions per
//! state and `N` fractions per state is a fixed number of kernels whatever `B`, `M`, `N` (no loop over
//! critics, samples, quantiles or CQL actions). The first layer's state product is computed once per
//! `b`, its action product and LayerNorm once per `(b, m)`, and the fraction embedding once per
//! `(b, n)`; only the product and the layers after it run on all `B * M * N` combinations.
//!
//! Initialisation is PyTorch's `nn.Linear` default, `U(-1/sqrt(fan_in), 1/sqrt(fan_in))` for weights and
//! biases (as [`MlpConfig`](crate::MlpConfig); CODAC keeps these defaults for `QuantileMlp`), drawn
//! from the backend generator in a fixed order (critic 1 and 2 of each layer together): build inside
//! [`seeded`](crate::seeded). LayerNorm (eps 1e-5, biased variance as PyTorch) starts at scale 1,
//! shift 0.

use burn::module::Param;
use burn::tensor::Distribution;
use serde::{Deserialize, Serialize};

use crate::twin_linear::twin_linear;
use crate::twin_norm::{NormActivation, twin_norm_act};
use crate::{Device, Module, Tensor};

/// Number of critics stacked on the leading axis.
pub const TWIN: usize = 2;

/// Shape of an [`IqnCritic`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IqnCriticConfig {
    /// Feature size `F` of the (latent) state.
    pub obs_dim: usize,
    /// Action dimension `A`.
    pub action_dim: usize,
    /// Hidden width `H` (CODAC: 256).
    pub hidden: usize,
    /// Linear layers from the merge to the output, including the output layer (CODAC's
    /// `hidden_sizes = [256, 256]` gives 2: one `H -> H` layer and `H -> 1`). At least 1.
    pub layers: usize,
    /// Cosine embedding size `E` (CODAC: 64).
    pub embedding: usize,
}

impl IqnCriticConfig {
    /// CODAC's sizes: hidden 256, 2 layers, embedding 64.
    pub fn new(obs_dim: usize, action_dim: usize) -> Self {
        Self {
            obs_dim,
            action_dim,
            hidden: 256,
            layers: 2,
            embedding: 64,
        }
    }

    /// Set the hidden width.
    pub fn with_hidden(mut self, hidden: usize) -> Self {
        self.hidden = hidden;
        self
    }

    /// Set the number of layers after the merge (at least 1).
    pub fn with_layers(mut self, layers: usize) -> Self {
        self.layers = layers;
        self
    }

    /// Set the cosine embedding size.
    pub fn with_embedding(mut self, embedding: usize) -> Self {
        self.embedding = embedding;
        self
    }

    /// Build on `device`; parameters are drawn now, in layer order (base, embedding, hidden layers,
    /// output), from the backend generator: seed it first (see [`seeded`](crate::seeded)).
    ///
    /// # Panics
    /// If `layers`, `hidden` or `embedding` is 0 (a programming error; configs validate these).
    pub fn init(&self, device: &Device) -> IqnCritic {
        assert!(
            self.layers >= 1 && self.hidden >= 1 && self.embedding >= 1,
            "IqnCriticConfig: layers ({}), hidden ({}) and embedding ({}) must be >= 1",
            self.layers,
            self.hidden,
            self.embedding
        );
        let h = self.hidden;
        let base = TwinLinear::new(self.obs_dim + self.action_dim, h, device);
        let base_norm = TwinLayerNorm::new(h, device);
        let tau_embed = TwinLinear::new(self.embedding, h, device);
        let tau_norm = TwinLayerNorm::new(h, device);
        let mut hidden = Vec::with_capacity(self.layers - 1);
        let mut norms = Vec::with_capacity(self.layers - 1);
        for _ in 1..self.layers {
            hidden.push(TwinLinear::new(h, h, device));
            norms.push(TwinLayerNorm::new(h, device));
        }
        let output = TwinLinear::new(h, 1, device);
        IqnCritic {
            base,
            base_norm,
            tau_embed,
            tau_norm,
            hidden,
            norms,
            output,
            embedding: self.embedding,
        }
    }
}

/// Two linear layers stacked: `weight` `[2, d_in, d_out]`, `bias` `[2, 1, d_out]`.
#[derive(Module, Debug)]
pub struct TwinLinear {
    /// `[2, d_in, d_out]` (burn's row layout: `x @ W`).
    pub weight: Param<Tensor<3>>,
    /// `[2, 1, d_out]`.
    pub bias: Param<Tensor<3>>,
}

impl TwinLinear {
    /// PyTorch-default initialisation, critic 1's weight, critic 2's weight, then the biases.
    fn new(d_in: usize, d_out: usize, device: &Device) -> Self {
        let bound = 1.0 / (d_in as f64).sqrt();
        let u = Distribution::Uniform(-bound, bound);
        Self {
            weight: Param::from_tensor(Tensor::random([TWIN, d_in, d_out], u, device)),
            bias: Param::from_tensor(Tensor::random([TWIN, 1, d_out], u, device)),
        }
    }

    /// `x @ W_k + b_k` for each critic `k`.
    ///
    /// # Shapes
    /// - `x`: `[2, rows, d_in]` (or `[1, rows, d_in]`, shared by both critics)
    /// - returns: `[2, rows, d_out]`
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        twin_linear(x, self.weight.val(), self.bias.val())
    }
}

/// Two LayerNorms stacked: `gamma`, `beta` `[2, 1, d]`.
#[derive(Module, Debug)]
pub struct TwinLayerNorm {
    /// Scale, `[2, 1, d]`.
    pub gamma: Param<Tensor<3>>,
    /// Shift, `[2, 1, d]`.
    pub beta: Param<Tensor<3>>,
}

impl TwinLayerNorm {
    fn new(d: usize, device: &Device) -> Self {
        Self {
            gamma: Param::from_tensor(Tensor::ones([TWIN, 1, d], device)),
            beta: Param::from_tensor(Tensor::zeros([TWIN, 1, d], device)),
        }
    }

    /// `act(LN(x))`: LayerNorm over the last axis with each critic's own scale and shift, then the
    /// activation, as one fused operation on the CPU ([`twin_norm_act`]).
    ///
    /// # Shapes
    /// - `x`: `[2, rows, d]`; returns the same
    pub fn forward(&self, x: Tensor<3>, act: NormActivation) -> Tensor<3> {
        twin_norm_act(x, self.gamma.val(), self.beta.val(), act)
    }
}

/// Twin IQN critics `Z_1, Z_2` (see the module docs). Parameter names: `base.*`, `base_norm.*`,
/// `tau_embed.*`, `tau_norm.*`, `hidden.{i}.*`, `norms.{i}.*`, `output.*`.
#[derive(Module, Debug)]
pub struct IqnCritic {
    /// `Linear(F + A -> H)`.
    pub base: TwinLinear,
    /// LayerNorm after `base`.
    pub base_norm: TwinLayerNorm,
    /// `Linear(E -> H)` on the cosine embedding.
    pub tau_embed: TwinLinear,
    /// LayerNorm after `tau_embed`.
    pub tau_norm: TwinLayerNorm,
    /// `Linear(H -> H)` after the merge (`layers - 1` of them).
    pub hidden: Vec<TwinLinear>,
    /// LayerNorm after each of `hidden`.
    pub norms: Vec<TwinLayerNorm>,
    /// `Linear(H -> 1)`.
    pub output: TwinLinear,
    /// Cosine embedding size `E`.
    #[module(skip)]
    pub embedding: usize,
}

impl IqnCritic {
    /// Hidden width `H`.
    pub fn hidden_size(&self) -> usize {
        self.base.weight.lazy_shape().dims::<3>()[2]
    }

    /// `cos(pi * i * tau)` for `i = 1..E`.
    ///
    /// # Shapes
    /// - `taus`: `[R, N]`
    /// - returns: `[R, N, E]`
    pub fn cosine_embedding(&self, taus: Tensor<2>) -> Tensor<3> {
        let [r, n] = taus.dims();
        let e = self.embedding;
        let device = taus.device();
        let i: Vec<f32> = (1..=e).map(|i| std::f32::consts::PI * i as f32).collect();
        let i = Tensor::<1>::from_floats(i.as_slice(), &device).reshape([1, 1, e]);
        (taus.reshape([r, n, 1]) * i).cos()
    }

    /// Quantile values of both critics for `M` actions per state at `N` fractions per state.
    ///
    /// # Shapes
    /// - `obs`: `[B, F]`
    /// - `actions`: `[B, M, A]` (`M = 1` for the data action)
    /// - `taus`: `[B, N]`, or `[1, N]` for fractions shared by every row
    /// - returns: `[2, B, M, N]`, `Z_k(obs_b, actions_{b,m}; taus_{b,n})`
    pub fn forward(&self, obs: Tensor<2>, actions: Tensor<3>, taus: Tensor<2>) -> Tensor<4> {
        let [b, f] = obs.dims();
        let [ba, m, a] = actions.dims();
        let [bt, n] = taus.dims();
        assert!(
            ba == b && (bt == b || bt == 1),
            "IqnCritic::forward: obs has {b} rows, actions {ba}, taus {bt} (must be {b} or 1)"
        );
        let h = self.hidden_size();
        // State-action part: Linear([z, a]) = z W_z + a W_a + b, with the state's product once per
        // b and only the action's per (b, m) (with M = 30 CQL actions this was most of the critic's
        // matrix work), then LN and ReLU per (b, m): [2, B*M, H]. The state's term [2, B, H] is
        // the action product's bias, one row for each state's M rows.
        let weight = self.base.weight.val();
        let w_z = weight.clone().slice([0..TWIN, 0..f, 0..h]);
        let w_a = weight.slice([0..TWIN, f..f + a, 0..h]);
        let state = twin_linear(obs.reshape([1, b, f]), w_z, self.base.bias.val());
        let x = twin_linear(actions.reshape([1, b * m, a]), w_a, state);
        let base = self.base_norm.forward(x, NormActivation::Relu);
        // Fraction part, once per (b, n): [2, Bt*N, H].
        let emb = self
            .cosine_embedding(taus)
            .reshape([1, bt * n, self.embedding]);
        let phi = self
            .tau_norm
            .forward(self.tau_embed.forward(emb), NormActivation::Sigmoid);
        // Merge: [2, B, M, 1, H] * [2, Bt, 1, N, H] -> [2, B*M*N, H].
        let hx = base.reshape([TWIN, b, m, 1, h]) * phi.reshape([TWIN, bt, 1, n, h]);
        let mut hx = hx.reshape([TWIN, b * m * n, h]);
        for (layer, norm) in self.hidden.iter().zip(&self.norms) {
            hx = norm.forward(layer.forward(hx), NormActivation::Relu);
        }
        self.output.forward(hx).reshape([TWIN, b, m, n])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{HostTensor, TensorData, polyak_update, seeded, target_network};

    trait ToHost {
        fn to_host(self) -> Vec<f32>;
    }

    impl<const D: usize> ToHost for Tensor<D> {
        fn to_host(self) -> Vec<f32> {
            HostTensor::from_tensor(self).data
        }
    }

    fn critic(device: &Device) -> IqnCritic {
        seeded(device, 3, || {
            IqnCriticConfig::new(3, 2)
                .with_hidden(8)
                .with_layers(3)
                .with_embedding(4)
                .init(device)
        })
    }

    /// One critic, one state-action, one fraction, computed naively on the host from the weights.
    fn naive(c: &IqnCritic, k: usize, z: &[f32], a: &[f32], tau: f32) -> f32 {
        let get = |p: &Param<Tensor<3>>| -> (Vec<f32>, [usize; 3]) {
            let t = p.val();
            let d = t.dims();
            (HostTensor::from_tensor(t).data, d)
        };
        let linear = |l: &TwinLinear, x: &[f32]| -> Vec<f32> {
            let (w, [_, i, o]) = get(&l.weight);
            let (bias, _) = get(&l.bias);
            (0..o)
                .map(|j| {
                    bias[k * o + j] + (0..i).map(|r| x[r] * w[k * i * o + r * o + j]).sum::<f32>()
                })
                .collect()
        };
        let ln = |n: &TwinLayerNorm, x: Vec<f32>| -> Vec<f32> {
            let (g, [_, _, d]) = get(&n.gamma);
            let (b, _) = get(&n.beta);
            let mean = x.iter().sum::<f32>() / d as f32;
            let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / d as f32;
            x.iter()
                .enumerate()
                .map(|(j, v)| (v - mean) / (var + 1e-5).sqrt() * g[k * d + j] + b[k * d + j])
                .collect()
        };
        let x: Vec<f32> = z.iter().chain(a).copied().collect();
        let base: Vec<f32> = ln(&c.base_norm, linear(&c.base, &x))
            .into_iter()
            .map(|v| v.max(0.0))
            .collect();
        let emb: Vec<f32> = (1..=c.embedding)
            .map(|i| (std::f32::consts::PI * i as f32 * tau).cos())
            .collect();
        let phi: Vec<f32> = ln(&c.tau_norm, linear(&c.tau_embed, &emb))
            .into_iter()
            .map(|v| 1.0 / (1.0 + (-v).exp()))
            .collect();
        let mut h: Vec<f32> = base.iter().zip(&phi).map(|(x, y)| x * y).collect();
        for (l, n) in c.hidden.iter().zip(&c.norms) {
            h = ln(n, linear(l, &h))
                .into_iter()
                .map(|v| v.max(0.0))
                .collect();
        }
        linear(&c.output, &h)[0]
    }

    #[test]
    fn batched_forward_matches_a_naive_per_critic_evaluation() {
        let device = Device::flex();
        let c = critic(&device);
        let (b, m, n) = (2, 3, 4);
        let zs: Vec<f32> = (0..b * 3).map(|i| (i as f32 * 0.37).sin()).collect();
        let acts: Vec<f32> = (0..b * m * 2).map(|i| (i as f32 * 0.71).cos()).collect();
        let taus: Vec<f32> = (0..b * n)
            .map(|i| (i as f32 + 0.5) / (b * n) as f32)
            .collect();
        let out = c.forward(
            Tensor::from_data(TensorData::new(zs.clone(), [b, 3]), &device),
            Tensor::from_data(TensorData::new(acts.clone(), [b, m, 2]), &device),
            Tensor::from_data(TensorData::new(taus.clone(), [b, n]), &device),
        );
        assert_eq!(out.dims(), [2, b, m, n]);
        let out = out.to_host();
        for k in 0..2 {
            for bi in 0..b {
                for mi in 0..m {
                    for ni in 0..n {
                        let want = naive(
                            &c,
                            k,
                            &zs[bi * 3..bi * 3 + 3],
                            &acts[(bi * m + mi) * 2..(bi * m + mi) * 2 + 2],
                            taus[bi * n + ni],
                        );
                        let got = out[((k * b + bi) * m + mi) * n + ni];
                        assert!(
                            (got - want).abs() < 1e-5,
                            "[{k},{bi},{mi},{ni}] {got} vs {want}"
                        );
                    }
                }
            }
        }
        // The two critics are different functions.
        assert!((out[0] - out[b * m * n]).abs() > 1e-6);
    }

    #[test]
    fn shared_fractions_broadcast_and_polyak_moves_the_target() {
        let device = Device::flex();
        let c = critic(&device);
        let z = Tensor::<2>::from_data(
            TensorData::new(vec![0.1f32, 0.2, 0.3, -0.4, 0.5, 0.6], [2, 3]),
            &device,
        );
        let a = Tensor::<3>::from_data(
            TensorData::new(vec![0.5f32, -0.5, 0.25, 0.75], [2, 1, 2]),
            &device,
        );
        let shared = Tensor::<2>::from_data(TensorData::new(vec![0.2f32, 0.7], [1, 2]), &device);
        let per_row = Tensor::<2>::from_data(
            TensorData::new(vec![0.2f32, 0.7, 0.2, 0.7], [2, 2]),
            &device,
        );
        let x = c.forward(z.clone(), a.clone(), shared).to_host();
        let y = c.forward(z.clone(), a.clone(), per_row.clone()).to_host();
        assert_eq!(x, y);
        let target = target_network(&c);
        let other = seeded(&device, 4, || {
            IqnCriticConfig::new(3, 2)
                .with_hidden(8)
                .with_layers(3)
                .with_embedding(4)
                .init(&device)
        });
        let moved = polyak_update(target, &other, 1.0);
        let w = moved.forward(z.clone(), a.clone(), per_row.clone());
        let o = other.forward(z, a, per_row);
        assert_eq!(w.to_host(), o.to_host());
    }
}
