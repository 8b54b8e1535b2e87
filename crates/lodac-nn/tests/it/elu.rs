//! The fused ELU (`lodac_nn::elu`) against burn's own `activation::elu` (an independent
//! implementation from five burn ops, differentiated by burn's autodiff): values and input
//! gradients bit for bit, at the shapes the networks use, across the parallel chunk boundary, at the
//! special values (zeros of both signs, underflow, NaN), without autodiff, and where the composed
//! backward is wrong (exp overflow).

use lodac_nn::elu::elu;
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

#[test]
fn the_fused_elu_equals_burns_values_and_gradients_bit_for_bit() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let device = default_device();
    assert!(applies_on(&device), "otherwise both sides are burn's ops");
    seed(&device, 21);
    let normal = Distribution::Normal(0.0, 1.0);
    // [rows, width]: a LOMPO critic layer, an RSSM step, one element, and one past a parallel chunk.
    for (rows, d) in [(512, 256), (16, 200), (1, 1), (16 * 1024 + 3, 1), (7, 33)] {
        let x = (Tensor::<2>::random([rows, d], normal, &device) * 4.0).require_grad();
        let w = Tensor::<2>::random([rows, d], normal, &device);
        let fused = elu(x.clone());
        let composed = burn_elu(x.clone());
        assert_eq!(fused.dims(), [rows, d]);
        assert_eq!(
            bits(fused.clone()),
            bits(composed.clone()),
            "{rows}x{d}: forward"
        );
        let g = (fused * w.clone()).sum().backward();
        let g_ref = (composed * w).sum().backward();
        let (a, b) = (x.grad(&g).expect("grad"), x.grad(&g_ref).expect("grad"));
        assert_eq!(bits(a), bits(b), "{rows}x{d}: input gradient");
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
    assert_eq!(bits(fused.clone()), bits(composed.clone()), "forward");
    let g = (fused * dy.clone()).sum().backward();
    let g_ref = (composed * dy).sum().backward();
    assert_eq!(
        bits(x.grad(&g).expect("grad")),
        bits(x.grad(&g_ref).expect("grad")),
        "gradient"
    );

    // exp(100) is infinite: burn's backward adds 0 * inf = NaN from the masked branch; the
    // derivative of ELU there is 1.
    let x =
        Tensor::<1>::from_data(TensorData::new(vec![100.0f32, -1.0], [2]), &device).require_grad();
    let g = (elu(x.clone()) * 2.0).sum().backward();
    let dx = host(x.grad(&g).expect("grad"));
    assert_eq!(dx[0], 2.0);
    assert_eq!(dx[1], 2.0 * (-1.0f32).exp());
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
    assert_eq!(bits(elu(x.clone())), bits(burn_elu(x.clone())));
    // a strided view (transposed) is made contiguous first
    let t = x.swap_dims(1, 3);
    assert_eq!(bits(elu(t.clone())), bits(burn_elu(t)));
}
