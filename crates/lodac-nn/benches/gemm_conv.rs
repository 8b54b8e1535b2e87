//! The three convolution kernels of `lodac_nn::gemm_conv` at the `cpu` world model's layer geometries
//! (`cargo bench -p lodac-nn --bench gemm_conv`): 256 frames (16 sequences of 16), the encoder's four
//! `k4 s2` convolutions and the decoder's four transposed ones, each given by the convolution it is the
//! input gradient of. Per geometry: the forward (`conv_forward`), the input gradient (`conv_input_grad`,
//! also the transposed convolution's forward) and the weight gradient (`conv_weight_grad`). The time is
//! mostly the GEMMs and the im2col / col2im copies around them.

use divan::Bencher;
use lodac_nn::gemm_conv::{
    ConvGeometry, conv_forward, conv_forward_and_weight_grad, conv_input_grad, conv_weight_grad,
};

fn main() {
    divan::main();
}

const FRAMES: usize = 256;

/// `(name, C, H, Co, k)` with stride 2: the encoder `[3, 64] -> 16 -> 32 -> 64 -> 128`, and the convolutions
/// whose input gradients are the decoder's transposed convolutions (`64 -> 32 -> 16 -> 3` on planes of
/// 5, 13, 30, 64).
const LAYERS: [(&str, usize, usize, usize, usize); 8] = [
    ("enc1", 3, 64, 16, 4),
    ("enc2", 16, 31, 32, 4),
    ("enc3", 32, 14, 64, 4),
    ("enc4", 64, 6, 128, 4),
    ("dec1", 64, 5, 512, 5),
    ("dec2", 32, 13, 64, 5),
    ("dec3", 16, 30, 32, 6),
    ("dec4", 3, 64, 16, 6),
];

fn geometry(name: &str) -> ConvGeometry {
    let &(_, c, h, co, k) = LAYERS.iter().find(|l| l.0 == name).expect("layer");
    ConvGeometry {
        n: FRAMES,
        c,
        h,
        w: h,
        co,
        k,
        s: 2,
    }
}

/// Deterministic values in [-1, 1) (no RNG crate needed for a timing).
fn values(n: usize, salt: u32) -> Vec<f32> {
    (0..n as u32)
        .map(|i| {
            let x = i.wrapping_mul(2_654_435_761).wrapping_add(salt) >> 8;
            x as f32 / (1u32 << 23) as f32 - 1.0
        })
        .collect()
}

fn operands(g: &ConvGeometry) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let x = values(g.n * g.c * g.h * g.w, 1);
    let w = values(g.co * g.c * g.k * g.k, 2);
    let dy = values(g.n * g.co * g.ho() * g.wo(), 3);
    (x, w, dy)
}

const NAMES: [&str; 8] = [
    "enc1", "enc2", "enc3", "enc4", "dec1", "dec2", "dec3", "dec4",
];

#[divan::bench(args = NAMES, sample_count = 10, sample_size = 1)]
fn forward(bencher: Bencher, name: &str) {
    let g = geometry(name);
    let (x, w, _) = operands(&g);
    bencher.bench_local(|| conv_forward(&g, &x, &w, None));
}

#[divan::bench(args = NAMES, sample_count = 10, sample_size = 1)]
fn input_grad(bencher: Bencher, name: &str) {
    let g = geometry(name);
    let (_, w, dy) = operands(&g);
    bencher.bench_local(|| conv_input_grad(&g, &dy, &w));
}

#[divan::bench(args = NAMES, sample_count = 10, sample_size = 1)]
fn weight_grad(bencher: Bencher, name: &str) {
    let g = geometry(name);
    let (x, _, dy) = operands(&g);
    bencher.bench_local(|| conv_weight_grad(&g, &x, &dy));
}

/// The decoder's layers, whose backward passes are [`conv_forward_and_weight_grad`]'s pair.
const DECODER: [&str; 4] = ["dec1", "dec2", "dec3", "dec4"];

/// A transposed convolution's input and weight gradients as two passes, each with its own im2col
/// of the output gradient (the backward pass before session 24).
#[divan::bench(args = DECODER, sample_count = 10, sample_size = 1)]
fn transposed_backward_separate(bencher: Bencher, name: &str) {
    let g = geometry(name);
    let (x, w, dy) = operands(&g);
    bencher.bench_local(|| {
        (
            conv_forward(&g, &x, &w, None),
            conv_weight_grad(&g, &x, &dy),
        )
    });
}

/// The same two gradients in one pass that shares the im2col.
#[divan::bench(args = DECODER, sample_count = 10, sample_size = 1)]
fn transposed_backward_shared(bencher: Bencher, name: &str) {
    let g = geometry(name);
    let (x, w, dy) = operands(&g);
    bencher.bench_local(|| conv_forward_and_weight_grad(&g, &x, &w, &dy));
}
