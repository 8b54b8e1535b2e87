//! The world model's image encoder and decoder (LOMPO's `ConvEncoder` / `ConvDecoder`, the same as
//! Dreamer's; ANCHORS.md section 1.2), and the pixel conversion they expect.
//!
//! Layouts: burn's (and PyTorch's) convolutions are NCHW, with conv weights `[out, in, k, k]` and
//! transposed-conv weights `[in, out, k, k]`, exactly PyTorch's `Conv2d` / `ConvTranspose2d` layouts.
//! Datasets store images NHWC `u8` (`[N, H, W, 3]`); [`images_to_tensor`] converts on the host, where the
//! transpose costs one pass over bytes that are read anyway, instead of a permute on the device.

use burn::nn::Linear;
use burn::nn::LinearConfig;
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::tensor::activation::relu;

use crate::{Device, Module, Tensor, TensorData};

/// Image side the encoder and decoder are built for (LOMPO's `im_size` 64).
pub const IMAGE_SIZE: usize = 64;

/// Image channels (RGB).
pub const IMAGE_CHANNELS: usize = 3;

/// `u8` NHWC images to `f32` NCHW in `[-0.5, 0.5]`: `x / 255 - 0.5`, Dreamer's and LOMPO's
/// preprocessing (`obs['image'] / 255.0 - 0.5`, LOMPO lompo.py:576; ANCHORS.md section 1.2).
///
/// # Shapes
/// - `images`: `n * h * w * 3` bytes, `[n, h, w, 3]` row-major
/// - returns: `[n, 3, h, w]`
///
/// # Panics
/// If `images.len() != n * h * w * 3`.
pub fn images_to_tensor(images: &[u8], n: usize, h: usize, w: usize, device: &Device) -> Tensor<4> {
    assert_eq!(
        images.len(),
        n * h * w * IMAGE_CHANNELS,
        "images_to_tensor: {} bytes is not [{n}, {h}, {w}, 3]",
        images.len()
    );
    let mut out = vec![0f32; images.len()];
    let plane = h * w;
    for i in 0..n {
        let src = &images[i * plane * 3..(i + 1) * plane * 3];
        let dst = &mut out[i * plane * 3..(i + 1) * plane * 3];
        for p in 0..plane {
            for c in 0..IMAGE_CHANNELS {
                dst[c * plane + p] = f32::from(src[p * 3 + c]) / 255.0 - 0.5;
            }
        }
    }
    Tensor::from_data(TensorData::new(out, [n, IMAGE_CHANNELS, h, w]), device)
}

/// The inverse of [`images_to_tensor`] for display: NCHW values in `[-0.5, 0.5]` to NHWC `u8`
/// (clamped).
///
/// # Shapes
/// - `x`: `[n, 3, h, w]` (host data, e.g. `tensor.into_data()`)
/// - returns: `n * h * w * 3` bytes, `[n, h, w, 3]`
pub fn tensor_to_images(x: &[f32], n: usize, h: usize, w: usize) -> Vec<u8> {
    let plane = h * w;
    let mut out = vec![0u8; n * plane * 3];
    for i in 0..n {
        for c in 0..IMAGE_CHANNELS {
            for p in 0..plane {
                let v = (x[i * plane * 3 + c * plane + p] + 0.5).clamp(0.0, 1.0);
                out[i * plane * 3 + p * 3 + c] = (v * 255.0).round() as u8;
            }
        }
    }
    out
}

/// Shape of a [`ConvEncoder`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvEncoderConfig {
    /// Depth `d`: the four layers have `d, 2d, 4d, 8d` channels (LOMPO `cnn_depth` 32).
    pub depth: usize,
}

impl ConvEncoderConfig {
    /// Build with PyTorch's default `Conv2d` initialisation (burn's default is the same:
    /// Kaiming-uniform with gain `1/sqrt(3)`, bias `U(+-1/sqrt(fan_in))`).
    pub fn init(&self, device: &Device) -> ConvEncoder {
        let d = self.depth;
        let chans = [IMAGE_CHANNELS, d, 2 * d, 4 * d, 8 * d];
        let convs = (0..4)
            .map(|i| {
                Conv2dConfig::new([chans[i], chans[i + 1]], [4, 4])
                    .with_stride([2, 2])
                    .init(device)
            })
            .collect();
        crate::init_params(ConvEncoder { convs })
    }

    /// Length of the flattened embedding for 64x64 inputs: `8d * 2 * 2 = 32d` (1024 at d = 32).
    pub fn embed_size(&self) -> usize {
        32 * self.depth
    }
}

/// LOMPO's `ConvEncoder` (models.py:166-179): 4 x `Conv2D(kernel 4, stride 2, VALID)` with ReLU, depths
/// `d, 2d, 4d, 8d`; on 64x64 the maps are 31, 14, 6, 2, flattened to `32d`.
///
/// Parameters: `convs.{i}.weight` `[out, in, 4, 4]`, `convs.{i}.bias` `[out]` (PyTorch's layout).
#[derive(Module, Debug)]
pub struct ConvEncoder {
    /// The four convolutions.
    pub convs: Vec<Conv2d>,
}

impl ConvEncoder {
    /// Encode a batch of images (all `B x T` frames of a batch in one call).
    ///
    /// # Shapes
    /// - `x`: `[n, 3, 64, 64]` in `[-0.5, 0.5]` (from [`images_to_tensor`])
    /// - returns: `[n, 32d]`, flattened in NCHW order (`c, h, w`)
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = x;
        for conv in &self.convs {
            x = relu(crate::gemm_conv::conv2d(conv, x));
        }
        x.flatten(1, 3)
    }

    /// Embedding length `32d` (for 64x64 inputs).
    pub fn embed_size(&self) -> usize {
        let last = self
            .convs
            .last()
            .map_or(0, |c| c.weight.lazy_shape().dims::<4>()[0]);
        4 * last
    }
}

/// Shape of a [`ConvDecoder`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvDecoderConfig {
    /// Input features (the latent feature `[deter, stoch]`).
    pub input: usize,
    /// Depth `d` (LOMPO `cnn_depth` 32).
    pub depth: usize,
}

impl ConvDecoderConfig {
    /// Build with PyTorch's default initialisation of `Linear` and `ConvTranspose2d`.
    pub fn init(&self, device: &Device) -> ConvDecoder {
        let d = self.depth;
        let dense = LinearConfig::new(self.input, 32 * d).init(device);
        // (in, out, kernel) of Dreamer's / LOMPO's deconvolutions (ANCHORS.md section 1.2).
        let layers = [
            (32 * d, 4 * d, 5),
            (4 * d, 2 * d, 5),
            (2 * d, d, 6),
            (d, IMAGE_CHANNELS, 6),
        ];
        let deconvs = layers
            .iter()
            .map(|&(i, o, k)| {
                ConvTranspose2dConfig::new([i, o], [k, k])
                    .with_stride([2, 2])
                    .init(device)
            })
            .collect();
        crate::init_params(ConvDecoder { dense, deconvs })
    }
}

/// LOMPO's `ConvDecoder` (models.py:182-197): `Dense(32d)` (linear), reshape to `[32d, 1, 1]`, then
/// transposed convs to `4d` (k5, s2), `2d` (k5, s2), `d` (k6, s2), `3` (k6, s2) with ReLU except after
/// the last; spatial sizes 1 -> 5 -> 13 -> 30 -> 64. The output is the mean of
/// `Independent(Normal(mean, 1), 3)`.
///
/// Parameters: `dense.weight` `[input, 32d]`, `dense.bias`, `deconvs.{i}.weight` `[in, out, k, k]`
/// (PyTorch's `ConvTranspose2d` layout), `deconvs.{i}.bias` `[out]`.
#[derive(Module, Debug)]
pub struct ConvDecoder {
    /// Feature to `32d`.
    pub dense: Linear,
    /// The four transposed convolutions.
    pub deconvs: Vec<ConvTranspose2d>,
}

impl ConvDecoder {
    /// Decode a batch of features (all `B x T` of a batch in one call).
    ///
    /// # Shapes
    /// - `feat`: `[n, input]`
    /// - returns: `[n, 3, 64, 64]`, the image mean in `[-0.5, 0.5]` units
    pub fn forward(&self, feat: Tensor<2>) -> Tensor<4> {
        let x = self.dense.forward(feat);
        let [n, c] = x.dims();
        let mut x = x.reshape([n, c, 1, 1]);
        let last = self.deconvs.len().saturating_sub(1);
        for (i, deconv) in self.deconvs.iter().enumerate() {
            x = crate::gemm_conv::conv_transpose2d(deconv, x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }
}
