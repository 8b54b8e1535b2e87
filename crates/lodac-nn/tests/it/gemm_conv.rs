//! The GEMM convolutions (`lodac_nn::gemm_conv`) against burn's own `Conv2d` / `ConvTranspose2d`
//! (an independent implementation): forward values and the gradients of x, weight and bias, at
//! the world model's kernel sizes and strides and at odd sizes.

use lodac_nn::burn::nn::PaddingConfig2d;
use lodac_nn::burn::nn::conv::{Conv2dConfig, ConvTranspose2dConfig};
use lodac_nn::gemm_conv::{
    ConvGeometry, applies_on, conv_forward, conv_forward_and_weight_grad, conv_transpose2d,
    conv_weight_grad, conv2d,
};
use lodac_nn::{Distribution, Tensor, default_device, seed};

fn max_rel_diff(a: Tensor<4>, b: Tensor<4>) -> f32 {
    let a = a.into_data().try_to_vec::<f32>().expect("f32 values");
    let b = b.into_data().try_to_vec::<f32>().expect("f32 values");
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(&b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs() / scale))
}

fn max_rel_diff1(a: Tensor<1>, b: Tensor<1>) -> f32 {
    max_rel_diff(a.reshape([1, 1, 1, -1]), b.reshape([1, 1, 1, -1]))
}

/// `(n, c, h, co, k, s)` convolutions: the encoder's layers (smaller batch) and odd cases, one with
/// samples grouped into several GEMMs and a partial last group (40 samples of 3 x 3 outputs).
const CONVS: [(usize, usize, usize, usize, usize, usize); 6] = [
    (40, 2, 7, 3, 3, 2),
    (3, 3, 64, 16, 4, 2),
    (2, 16, 31, 32, 4, 2),
    (4, 5, 9, 7, 3, 1),
    (1, 2, 11, 3, 5, 3),
    (9, 1, 6, 1, 2, 2),
];

#[test]
fn the_gemm_path_applies_on_the_default_device() {
    // Otherwise every comparison below would compare burn with itself.
    assert!(applies_on(&default_device()));
    assert!(applies_on(&default_device().without_autodiff()));
}

#[test]
fn gemm_conv2d_matches_burn_forward_and_gradients() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let device = default_device();
    seed(&device, 7);
    for (n, c, h, co, k, s) in CONVS {
        let conv = Conv2dConfig::new([c, co], [k, k])
            .with_stride([s, s])
            .init(&device);
        let x = Tensor::<4>::random([n, c, h, h], Distribution::Normal(0.0, 1.0), &device)
            .require_grad();
        let out = conv2d(&conv, x.clone());
        let reference = conv.forward(x.clone());
        assert_eq!(
            out.dims(),
            reference.dims(),
            "shape, case {n} {c} {h} {co} {k} {s}"
        );
        let diff = max_rel_diff(out.clone(), reference.clone());
        assert!(
            diff < 1e-5,
            "forward differs by {diff}, case {n} {c} {h} {co} {k} {s}"
        );

        // A loss that weights every output differently, so every gradient entry is exercised.
        let weights = Tensor::<4>::random(out.dims(), Distribution::Normal(0.0, 1.0), &device);
        let g = (out * weights.clone()).sum().backward();
        let g_ref = (reference * weights).sum().backward();
        let bias = conv.bias.as_ref().expect("bias");
        for (what, a, b) in [
            ("x", x.grad(&g), x.grad(&g_ref)),
            (
                "weight",
                conv.weight.val().grad(&g),
                conv.weight.val().grad(&g_ref),
            ),
        ] {
            let diff = max_rel_diff(a.expect("grad"), b.expect("grad"));
            assert!(
                diff < 1e-5,
                "{what} gradient differs by {diff}, case {n} {c} {h} {co} {k} {s}"
            );
        }
        let diff = max_rel_diff1(
            bias.val().grad(&g).expect("grad"),
            bias.val().grad(&g_ref).expect("grad"),
        );
        assert!(diff < 1e-5, "bias gradient differs by {diff}");
    }
}

/// `(n, cin, h, cout, k, s)` transposed convolutions: the decoder's layers and odd cases.
const DECONVS: [(usize, usize, usize, usize, usize, usize); 5] = [
    (3, 32, 1, 16, 5, 2),
    (2, 16, 13, 8, 6, 2),
    (2, 8, 30, 3, 6, 2),
    (4, 3, 5, 2, 3, 1),
    (1, 2, 4, 5, 4, 3),
];

#[test]
fn gemm_conv_transpose2d_matches_burn_forward_and_gradients() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let device = default_device();
    seed(&device, 8);
    for (n, cin, h, cout, k, s) in DECONVS {
        let deconv = ConvTranspose2dConfig::new([cin, cout], [k, k])
            .with_stride([s, s])
            .init(&device);
        let x = Tensor::<4>::random([n, cin, h, h], Distribution::Normal(0.0, 1.0), &device)
            .require_grad();
        let out = conv_transpose2d(&deconv, x.clone());
        let reference = deconv.forward(x.clone());
        assert_eq!(
            out.dims(),
            reference.dims(),
            "shape, case {n} {cin} {h} {cout} {k} {s}"
        );
        let diff = max_rel_diff(out.clone(), reference.clone());
        assert!(
            diff < 1e-5,
            "forward differs by {diff}, case {n} {cin} {h} {cout} {k} {s}"
        );

        let weights = Tensor::<4>::random(out.dims(), Distribution::Normal(0.0, 1.0), &device);
        let g = (out * weights.clone()).sum().backward();
        let g_ref = (reference * weights).sum().backward();
        let bias = deconv.bias.as_ref().expect("bias");
        for (what, a, b) in [
            ("x", x.grad(&g), x.grad(&g_ref)),
            (
                "weight",
                deconv.weight.val().grad(&g),
                deconv.weight.val().grad(&g_ref),
            ),
        ] {
            let diff = max_rel_diff(a.expect("grad"), b.expect("grad"));
            assert!(
                diff < 1e-5,
                "{what} gradient differs by {diff}, case {n} {cin} {h} {cout} {k} {s}"
            );
        }
        let diff = max_rel_diff1(
            bias.val().grad(&g).expect("grad"),
            bias.val().grad(&g_ref).expect("grad"),
        );
        assert!(diff < 1e-5, "bias gradient differs by {diff}");
    }
}

#[test]
fn unsupported_options_fall_back_to_burn() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let device = default_device();
    seed(&device, 9);
    let conv = Conv2dConfig::new([2, 3], [3, 3])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .init(&device);
    let x = Tensor::<4>::random([2, 2, 7, 7], Distribution::Normal(0.0, 1.0), &device);
    let out = conv2d(&conv, x.clone());
    assert_eq!(out.dims(), [2, 3, 7, 7]);
    let diff = max_rel_diff(out, conv.forward(x));
    assert_eq!(diff, 0.0, "the fallback is burn's own convolution");
}

#[test]
fn gemm_conv_without_autodiff_matches_burn() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let device = default_device().without_autodiff();
    seed(&device, 10);
    let conv = Conv2dConfig::new([3, 4], [4, 4])
        .with_stride([2, 2])
        .init(&device);
    let x = Tensor::<4>::random([2, 3, 12, 12], Distribution::Normal(0.0, 1.0), &device);
    let diff = max_rel_diff(conv2d(&conv, x.clone()), conv.forward(x));
    assert!(diff < 1e-5, "forward differs by {diff}");
}

/// Values in [-1, 1) from a fixed integer hash (no generator, so no lock).
fn hashed(n: usize, salt: u32) -> Vec<f32> {
    (0..n as u32)
        .map(|i| {
            let h = (i ^ salt).wrapping_mul(2_654_435_761).rotate_left(13) ^ salt;
            (h % 20_000) as f32 / 10_000.0 - 1.0
        })
        .collect()
}

#[test]
fn the_shared_im2col_pass_equals_the_forward_and_weight_gradient_bit_for_bit() {
    // The backward pass of a transposed convolution runs the forward and the weight gradient of a
    // convolution over the same input in one pass: the decoder's backward shapes at the `cpu`
    // world model's 256 frames (two of them with samples grouped), the encoder's first layer and
    // an odd case with a partial last group.
    let cases = [
        (256, 3, 64, 16, 6, 2),
        (256, 16, 30, 32, 6, 2),
        (256, 32, 13, 64, 5, 2),
        (256, 64, 5, 512, 5, 2),
        (256, 3, 64, 32, 4, 2),
        (40, 2, 7, 3, 3, 2),
    ];
    for (n, c, h, co, k, s) in cases {
        let g = ConvGeometry {
            n,
            c,
            h,
            w: h,
            co,
            k,
            s,
        };
        let x = hashed(n * c * h * h, 1);
        let weight = hashed(co * c * k * k, 2);
        let dy = hashed(n * co * g.ho() * g.wo(), 3);
        let (y, dw) = conv_forward_and_weight_grad(&g, &x, &weight, &dy);
        let case = format!("case {n} {c} {h} {co} {k} {s}");
        assert!(y == conv_forward(&g, &x, &weight, None), "forward, {case}");
        assert!(
            dw == conv_weight_grad(&g, &x, &dy),
            "weight gradient, {case}"
        );
    }
}

#[test]
fn a_transposed_convolution_of_an_untracked_input_gets_its_weight_gradient() {
    // With `x` untracked the backward pass takes the separate weight-gradient path, not the
    // shared one: it must still equal burn's.
    let _rng = crate::common::rng_lock();
    let device = default_device();
    seed(&device, 9);
    for (n, cin, h, cout, k, s) in DECONVS {
        let deconv = ConvTranspose2dConfig::new([cin, cout], [k, k])
            .with_stride([s, s])
            .init(&device);
        let x = Tensor::<4>::random([n, cin, h, h], Distribution::Normal(0.0, 1.0), &device);
        let out = conv_transpose2d(&deconv, x.clone());
        let reference = deconv.forward(x);
        let weights = Tensor::<4>::random(out.dims(), Distribution::Normal(0.0, 1.0), &device);
        let g = (out * weights.clone()).sum().backward();
        let g_ref = (reference * weights).sum().backward();
        let diff = max_rel_diff(
            deconv.weight.val().grad(&g).expect("grad"),
            deconv.weight.val().grad(&g_ref).expect("grad"),
        );
        assert!(
            diff < 1e-5,
            "weight gradient differs by {diff}, case {n} {cin} {h} {cout} {k} {s}"
        );
    }
}
