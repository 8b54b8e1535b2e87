//! The fused ELU (`lodac_nn::elu`) against an `f64` reference (`x` or `exp(x) - 1`, and `dy` or
//! `dy exp(x)`, rounded once) and against burn's own `activation::elu` (an independent implementation
//! from five burn ops, differentiated by burn's autodiff): values and input gradients within 1 ulp of
//! `exp`, at the shapes the networks use, across the parallel chunk boundary, at the special values
//! (zeros of both signs, underflow, NaN), without autodiff, and where the composed backward is wrong
//! (exp overflow). The vectorized loops give the bits of the scalar kernel.

use lodac_nn::elu::elu;
use lodac_nn::exp_kernel::exp_nonpositive;
use lodac_nn::{Distribution, Tensor, TensorData, default_device, gemm_conv::applies_on, seed};

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32 values")
}

fn bits<const D: usize>(t: Tensor<D>) -> Vec<u32> {
    host(t).iter().map(|v| v.to_bits()).collect()
}

fn burn_elu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    lodac_nn::burn::tensor::activation::elu(x, 1.0)
}

/// `exp` of one `f32` to within 1 ulp is an absolute error of at most 2^-24 on `exp(x) - 1` (whose
/// `exp` is at most 1), plus the subtraction's rounding.
const VALUE_TOLERANCE: f32 = 1.2e-7;

/// Values and gradients of the ELU of `x` (with weights `w` as `dy`) against `f64`.
fn assert_near_reference(x: &[f32], dy: &[f32], y: &[f32], dx: &[f32], what: &str) {
    for (((&x, &dy), &y), &dx) in x.iter().zip(dy).zip(y).zip(dx) {
        let e = f64::from(x).exp();
        let (y_ref, dx_ref) = if x > 0.0 {
            (x, dy)
        } else {
            ((e - 1.0) as f32, (f64::from(dy) * e) as f32)
        };
        assert!(
            (y - y_ref).abs() <= VALUE_TOLERANCE,
            "{what}: elu({x}) = {y}, want {y_ref}"
        );
        // 1 ulp of exp, 1/2 ulp of the product and of the reference's rounding
        assert!(
            (dx - dx_ref).abs() <= 2.5e-7 * dx_ref.abs() + 1e-37,
            "{what}: gradient at {x} (dy {dy}) = {dx}, want {dx_ref}"
        );
    }
}

#[test]
fn the_fused_elu_equals_an_f64_reference_and_burns_ops_to_one_ulp_of_exp() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let device = default_device();
    assert!(applies_on(&device), "otherwise both sides are burn's ops");
    seed(&device, 21);
    let normal = Distribution::Normal(0.0, 1.0);
    // [rows, width]: a LOMPO critic layer, an RSSM step, one element, and one past a parallel chunk.
    for (rows, d) in [(512, 256), (16, 200), (1, 1), (16 * 1024 + 3, 1), (7, 33)] {
        let what = format!("{rows}x{d}");
        let x = (Tensor::<2>::random([rows, d], normal, &device) * 4.0).require_grad();
        let w = Tensor::<2>::random([rows, d], normal, &device);
        let fused = elu(x.clone());
        let composed = burn_elu(x.clone());
        assert_eq!(fused.dims(), [rows, d]);
        let g = (fused.clone() * w.clone()).sum().backward();
        let g_ref = (composed.clone() * w.clone()).sum().backward();
        let (dx, dx_burn) = (x.grad(&g).expect("grad"), x.grad(&g_ref).expect("grad"));
        let (xs, ws) = (host(x.clone()), host(w));
        let (y, dx) = (host(fused), host(dx));
        assert_near_reference(&xs, &ws, &y, &dx, &what);
        assert_near_reference(&xs, &ws, &host(composed), &host(dx_burn), "burn's ELU");
        // The vectorized loop gives the scalar kernel's bits.
        for (i, &x) in xs.iter().enumerate() {
            if x <= 0.0 {
                let e = exp_nonpositive(x);
                assert_eq!(y[i].to_bits(), (e - 1.0).to_bits(), "{what}: value at {x}");
                assert_eq!(
                    dx[i].to_bits(),
                    (ws[i] * e + 0.0).to_bits(),
                    "{what}: grad at {x}"
                );
            } else {
                assert_eq!((y[i], dx[i]), (x, ws[i]), "{what}: positive branch at {x}");
            }
        }
    }
}

#[test]
fn special_values_match_burn_and_an_overflowing_exp_gives_the_right_gradient() {
    let device = default_device();
    let xs = [
        0.0f32,
        -0.0,
        1e-30,
        -1e-30,
        -1.0,
        -30.0,
        -120.0, // exp underflows to 0
        f32::NAN,
        f32::NEG_INFINITY,
        3.0,
    ];
    let dys = [1.0f32, -2.0, 0.5, -0.0, 3.0, -1.0, -4.0, 1.0, 2.0, -1.5];
    let x =
        Tensor::<1>::from_data(TensorData::new(xs.to_vec(), [xs.len()]), &device).require_grad();
    let dy = Tensor::<1>::from_data(TensorData::new(dys.to_vec(), [dys.len()]), &device);
    let (fused, composed) = (elu(x.clone()), burn_elu(x.clone()));
    let g = (fused.clone() * dy.clone()).sum().backward();
    let g_ref = (composed.clone() * dy).sum().backward();
    let (y, y_burn) = (host(fused), host(composed));
    let (dx, dx_burn) = (
        host(x.grad(&g).expect("grad")),
        host(x.grad(&g_ref).expect("grad")),
    );
    for i in 0..xs.len() {
        let what = format!("x = {}, dy = {}", xs[i], dys[i]);
        if xs[i].is_nan() {
            assert!(y[i].is_nan() && dx[i].is_nan(), "{what}: NaN stays NaN");
            assert!(y_burn[i].is_nan() && dx_burn[i].is_nan(), "{what}: burn");
            continue;
        }
        // Exact here (exp is exact at 0 and both give 0 or -1 at the extremes), but for -1 and -30,
        // which are within 1 ulp of exp.
        if xs[i] == -1.0 || xs[i] == -30.0 {
            assert!((y[i] - y_burn[i]).abs() <= VALUE_TOLERANCE, "{what}: value");
            assert!(
                (dx[i] - dx_burn[i]).abs() <= 2.5e-7 * dx_burn[i].abs(),
                "{what}: gradient"
            );
        } else {
            assert_eq!(y[i].to_bits(), y_burn[i].to_bits(), "{what}: value");
            assert_eq!(dx[i].to_bits(), dx_burn[i].to_bits(), "{what}: gradient");
        }
    }

    // exp(100) is infinite: burn's backward adds 0 * inf = NaN from the masked branch; the
    // derivative of ELU there is 1.
    let x =
        Tensor::<1>::from_data(TensorData::new(vec![100.0f32, -1.0], [2]), &device).require_grad();
    let g = (elu(x.clone()) * 2.0).sum().backward();
    let dx = host(x.grad(&g).expect("grad"));
    assert_eq!(dx[0], 2.0);
    assert_eq!(dx[1], 2.0 * exp_nonpositive(-1.0));
    let g_ref = (burn_elu(x.clone()) * 2.0).sum().backward();
    let dx_ref = host(x.grad(&g_ref).expect("grad"));
    assert!(
        dx_ref[0].is_nan(),
        "burn's composed ELU backward no longer gives NaN at x = 100 ({}): update the module docs",
        dx_ref[0]
    );
}

#[test]
fn the_fused_elu_runs_without_autodiff_and_on_higher_ranks() {
    let _rng = crate::common::rng_lock();
    let device = default_device().without_autodiff();
    seed(&device, 22);
    let x = Tensor::<4>::random([3, 5, 7, 11], Distribution::Normal(0.0, 2.0), &device);
    let (y, y_burn) = (host(elu(x.clone())), host(burn_elu(x.clone())));
    for (a, b) in y.iter().zip(&y_burn) {
        assert!((a - b).abs() <= VALUE_TOLERANCE, "{a} vs {b}");
    }
    // a strided view (transposed) is made contiguous first: the same values, moved
    let t = x.clone().swap_dims(1, 3);
    assert_eq!(bits(elu(t)), bits(elu(x).swap_dims(1, 3)));
}
