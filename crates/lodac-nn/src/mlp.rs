//! Multi-layer perceptron.

use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use serde::{Deserialize, Serialize};

use crate::{Device, Module, Tensor};

/// Non-linearity between hidden layers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `max(x, 0)`.
    #[default]
    Relu,
    /// `x` for `x > 0`, else `exp(x) - 1` (alpha = 1, PyTorch's default; fused on the CPU,
    /// [`crate::elu`]).
    Elu,
    /// `tanh(x)`.
    Tanh,
    /// `x * sigmoid(x)` (a.k.a. swish).
    Silu,
}

impl Activation {
    /// Apply element-wise.
    ///
    /// # Shapes
    /// - `x`: any; returns the same shape
    pub fn forward<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        use burn::tensor::activation as act;
        match self {
            Activation::Relu => act::relu(x),
            Activation::Elu => crate::elu::elu(x),
            Activation::Tanh => act::tanh(x),
            Activation::Silu => act::silu(x),
        }
    }
}

/// Shape and options of an [`Mlp`]: `input -> hidden[0] -> .. -> hidden[n-1] -> output`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MlpConfig {
    /// Input features.
    pub input: usize,
    /// Width of each hidden layer (may be empty: then the MLP is one linear map).
    pub hidden: Vec<usize>,
    /// Output features.
    pub output: usize,
    /// Non-linearity after each hidden layer (never after the output layer).
    #[serde(default)]
    pub activation: Activation,
    /// Apply LayerNorm (eps 1e-5, learnable scale and shift) after each hidden linear layer, before
    /// the activation.
    #[serde(default)]
    pub layer_norm: bool,
}

impl MlpConfig {
    /// A config with ReLU and no LayerNorm.
    pub fn new(input: usize, hidden: impl Into<Vec<usize>>, output: usize) -> Self {
        Self {
            input,
            hidden: hidden.into(),
            output,
            activation: Activation::Relu,
            layer_norm: false,
        }
    }

    /// Set the activation.
    pub fn with_activation(mut self, activation: Activation) -> Self {
        self.activation = activation;
        self
    }

    /// Turn LayerNorm after each hidden linear layer on or off.
    pub fn with_layer_norm(mut self, layer_norm: bool) -> Self {
        self.layer_norm = layer_norm;
        self
    }

    /// Build the MLP on `device` with PyTorch's default `nn.Linear` initialisation: weight and bias
    /// both `U(-1/sqrt(fan_in), 1/sqrt(fan_in))` (PyTorch's `kaiming_uniform_(a=sqrt(5))` works out to
    /// that bound; burn's `LinearConfig` default is the same). LayerNorm starts at scale 1, shift 0.
    ///
    /// Parameters are drawn here, in layer order, from the backend's generator (see
    /// [`seed`](crate::seed)), not lazily at first use: two models built in a different order than
    /// they are first used would otherwise get each other's numbers.
    pub fn init(&self, device: &Device) -> Mlp {
        let mut hidden = Vec::with_capacity(self.hidden.len());
        let mut norms = Vec::new();
        let mut d_in = self.input;
        for &width in &self.hidden {
            hidden.push(LinearConfig::new(d_in, width).init(device));
            if self.layer_norm {
                norms.push(LayerNormConfig::new(width).init(device));
            }
            d_in = width;
        }
        let output = LinearConfig::new(d_in, self.output).init(device);
        crate::init_params(Mlp {
            hidden,
            norms,
            output,
            activation: self.activation,
        })
    }
}

/// Multi-layer perceptron built by [`MlpConfig::init`].
///
/// Parameter names (as in checkpoints): `hidden.{i}.weight` `[d_in, d_out]`, `hidden.{i}.bias`
/// `[d_out]`, `norms.{i}.gamma` / `norms.{i}.beta` `[d_out]` (with LayerNorm), `output.weight`,
/// `output.bias`.
#[derive(Module, Debug)]
pub struct Mlp {
    /// Hidden linear layers.
    pub hidden: Vec<Linear>,
    /// One LayerNorm per hidden layer, or empty.
    pub norms: Vec<LayerNorm>,
    /// Output linear layer (no activation after it).
    pub output: Linear,
    /// Non-linearity after each hidden layer.
    #[module(skip)]
    pub activation: Activation,
}

impl Mlp {
    /// Forward pass over the last axis.
    ///
    /// # Shapes
    /// - `x`: `[.., input]` (any leading axes, e.g. `[batch, input]` or `[batch, n, input]`)
    /// - returns: `[.., output]`
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let mut x = x;
        for (i, layer) in self.hidden.iter().enumerate() {
            x = layer.forward(x);
            if let Some(norm) = self.norms.get(i) {
                x = norm.forward(x);
            }
            x = self.activation.forward(x);
        }
        self.output.forward(x)
    }

    /// Input features.
    pub fn input_size(&self) -> usize {
        match self.hidden.first() {
            Some(l) => l.weight.lazy_shape().dims::<2>()[0],
            None => self.output.weight.lazy_shape().dims::<2>()[0],
        }
    }

    /// Output features.
    pub fn output_size(&self) -> usize {
        self.output.weight.lazy_shape().dims::<2>()[1]
    }
}
