//! The fused twin LayerNorm + activation (`lodac_nn::twin_norm`) against the same function written
//! with burn's own ops (an independent implementation, differentiated by burn's autodiff): values
//! and the gradients of x, gamma and beta, for both activations, at the critics' widths and at odd
//! row counts (a partial last block, and blocks straddling the two critics).

use lodac_nn::twin_norm::{NormActivation, twin_norm_act, twin_norm_act_composed};
use lodac_nn::{Distribution, Tensor, default_device, gemm_conv::applies_on, seed};

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32 values")
}

fn max_rel_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
    let (a, b) = (host(a), host(b));
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(&b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs() / scale))
}

/// `(rows per critic, width)`.
const CASES: [(usize, usize); 6] = [(1, 8), (7, 5), (300, 128), (257, 32), (512, 16), (3, 1)];

#[test]
fn the_fused_norm_matches_burns_ops_values_and_gradients() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let device = default_device();
    assert!(applies_on(&device), "otherwise both sides are burn's ops");
    seed(&device, 11);
    for act in [NormActivation::Relu, NormActivation::Sigmoid] {
        for (rows, d) in CASES {
            let normal = Distribution::Normal(0.0, 1.0);
            let x = (Tensor::<3>::random([2, rows, d], normal, &device) * 3.0 + 0.5).require_grad();
            let gamma =
                (Tensor::<3>::random([2, 1, d], normal, &device) * 0.5 + 1.0).require_grad();
            let beta = (Tensor::<3>::random([2, 1, d], normal, &device) * 0.5).require_grad();
            let fused = twin_norm_act(x.clone(), gamma.clone(), beta.clone(), act);
            let composed = twin_norm_act_composed(x.clone(), gamma.clone(), beta.clone(), act);
            assert_eq!(fused.dims(), [2, rows, d]);
            let diff = max_rel_diff(fused.clone(), composed.clone());
            assert!(diff < 1e-5, "{act:?} {rows}x{d}: forward differs by {diff}");

            let w = Tensor::<3>::random([2, rows, d], normal, &device);
            let g = (fused * w.clone()).sum().backward();
            let g_ref = (composed * w).sum().backward();
            for (what, p) in [("x", &x), ("gamma", &gamma), ("beta", &beta)] {
                let (a, b) = (p.grad(&g), p.grad(&g_ref));
                let diff = max_rel_diff(a.expect("grad"), b.expect("grad"));
                assert!(
                    diff < 2e-5,
                    "{act:?} {rows}x{d}: {what} gradient differs by {diff}"
                );
            }
        }
    }
}

#[test]
fn the_fused_norm_runs_without_autodiff_and_does_not_depend_on_the_thread_count() {
    let _rng = crate::common::rng_lock();
    let device = default_device().without_autodiff();
    seed(&device, 12);
    let normal = Distribution::Normal(0.0, 1.0);
    let x = Tensor::<3>::random([2, 1000, 64], normal, &device);
    let gamma = Tensor::<3>::random([2, 1, 64], normal, &device);
    let beta = Tensor::<3>::random([2, 1, 64], normal, &device);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool");
        pool.install(|| {
            let ad = default_device();
            let x = Tensor::<3>::from_data(x.to_data(), &ad).require_grad();
            let gamma = Tensor::<3>::from_data(gamma.to_data(), &ad).require_grad();
            let beta = Tensor::<3>::from_data(beta.to_data(), &ad).require_grad();
            let y = twin_norm_act(x.clone(), gamma.clone(), beta.clone(), NormActivation::Relu);
            let g = (y.clone() * y.clone()).sum().backward();
            [
                host(y),
                host(x.grad(&g).expect("grad")),
                host(gamma.grad(&g).expect("grad")),
                host(beta.grad(&g).expect("grad")),
            ]
        })
    };
    assert_eq!(run(1), run(3));
    let plain = twin_norm_act(
        x.clone(),
        gamma.clone(),
        beta.clone(),
        NormActivation::Sigmoid,
    );
    let reference = twin_norm_act_composed(x, gamma, beta, NormActivation::Sigmoid);
    assert!(max_rel_diff(plain, reference) < 1e-5);
}
