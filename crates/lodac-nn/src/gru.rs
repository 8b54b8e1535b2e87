//! A GRU cell in PyTorch's layout and equations (`torch.nn.GRUCell`).
//!
//! burn 0.22 has a GRU, but with its own gate layout and the "reset before" form; the world model's
//! reference (LOMPO's TF2 `GRUCell`, whose Keras default `reset_after=True` is the same form as
//! PyTorch's) computes, with gates stacked in the order `r, z, n`:
//!
//! ```text
//! r  = sigmoid(W_ir x + b_ir + W_hr h + b_hr)
//! z  = sigmoid(W_iz x + b_iz + W_hz h + b_hz)
//! n  = tanh(W_in x + b_in + r * (W_hn h + b_hn))
//! h' = (1 - z) * n + z * h
//! ```

use burn::nn::{Initializer, Linear, LinearConfig};

use crate::{Device, Module, Tensor};

/// Shape of a [`GruCell`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GruCellConfig {
    /// Input features.
    pub input: usize,
    /// Hidden (state) features.
    pub hidden: usize,
}

impl GruCellConfig {
    /// A cell of `input` features and `hidden` state features.
    pub fn new(input: usize, hidden: usize) -> Self {
        Self { input, hidden }
    }

    /// Build the cell with PyTorch's `GRUCell` initialisation: every weight and bias
    /// `U(-1/sqrt(hidden), 1/sqrt(hidden))`.
    pub fn init(&self, device: &Device) -> GruCell {
        let k = 1.0 / (self.hidden as f64).sqrt();
        let init = Initializer::Uniform { min: -k, max: k };
        crate::init_params(GruCell {
            input: LinearConfig::new(self.input, 3 * self.hidden)
                .with_initializer(init.clone())
                .init(device),
            hidden: LinearConfig::new(self.hidden, 3 * self.hidden)
                .with_initializer(init)
                .init(device),
        })
    }
}

/// GRU cell; see the module docs for the equations.
///
/// Parameters (checkpoint names; burn's row layout, the transpose of PyTorch's):
/// `input.weight` `[input, 3 * hidden]` = `weight_ih.T`, `input.bias` `[3 * hidden]` = `bias_ih`,
/// `hidden.weight` `[hidden, 3 * hidden]` = `weight_hh.T`, `hidden.bias` = `bias_hh`; the `3 * hidden`
/// columns are the `r, z, n` blocks in that order, as in PyTorch.
#[derive(Module, Debug)]
pub struct GruCell {
    /// `W_i[r|z|n] x + b_i[r|z|n]`.
    pub input: Linear,
    /// `W_h[r|z|n] h + b_h[r|z|n]`.
    pub hidden: Linear,
}

impl GruCell {
    /// One step.
    ///
    /// # Shapes
    /// - `x`: `[batch, input]`
    /// - `h`: `[batch, hidden]`
    /// - returns: `[batch, hidden]`
    pub fn forward(&self, x: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        let gi = self.input.forward(x);
        self.forward_gates(gi, h)
    }

    /// One step from precomputed input gates `gi = W_i x + b_i` (lets a caller compute the input part of
    /// many steps in one matmul when the inputs are known in advance).
    ///
    /// # Shapes
    /// - `gi`: `[batch, 3 * hidden]`
    /// - `h`: `[batch, hidden]`
    /// - returns: `[batch, hidden]`
    pub fn forward_gates(&self, gi: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        let hs = self.hidden_size();
        let gh = self.hidden.forward(h.clone());
        // r and z share one sigmoid over the first 2H columns (fewer ops than two).
        let rz = burn::tensor::activation::sigmoid(
            gi.clone().narrow(1, 0, 2 * hs) + gh.clone().narrow(1, 0, 2 * hs),
        );
        let r = rz.clone().narrow(1, 0, hs);
        let z = rz.narrow(1, hs, hs);
        let n = (gi.narrow(1, 2 * hs, hs) + r * gh.narrow(1, 2 * hs, hs)).tanh();
        // h' = (1 - z) n + z h = n + z (h - n): one op fewer.
        n.clone() + z * (h - n)
    }

    /// Hidden (state) features.
    pub fn hidden_size(&self) -> usize {
        self.hidden.weight.lazy_shape().dims::<2>()[0]
    }

    /// Input features.
    pub fn input_size(&self) -> usize {
        self.input.weight.lazy_shape().dims::<2>()[0]
    }
}
