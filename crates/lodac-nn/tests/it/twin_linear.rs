//! The twin linear layer (`lodac_nn::twin_linear`) against the same layer written with burn's own
//! ops (`expand`, batched `matmul`, broadcast add, differentiated by burn's autodiff): values and
//! the gradients of x, the weight and the bias must be the same bits, for a per-critic and a shared
//! input, at shapes on each side of burn-flex's two threading thresholds (one product on every
//! thread, the two products side by side, both in turn).

use lodac_nn::twin_linear::{twin_linear, twin_linear_composed};
use lodac_nn::{Distribution, Tensor, default_device, gemm_conv::applies_on, seed};

fn host<const D: usize>(t: Tensor<D>) -> Vec<u32> {
    t.into_data()
        .try_to_vec::<f32>()
        .expect("f32 values")
        .into_iter()
        .map(f32::to_bits)
        .collect()
}

/// `(inputs: 1 shared or 2, rows, d_in, d_out)`: the critic's layers at the `debug` and `cpu`
/// shapes (hidden 256 x 256 over 2048 rows: one product per thread; 64 x 64 over 512 rows: side by
/// side; the output layer, d_out = 1: in turn), the fraction embedding (shared input), odd sizes.
const CASES: [(usize, usize, usize, usize); 7] = [
    (2, 2048, 256, 256),
    (2, 512, 64, 64),
    (2, 300, 128, 1),
    (1, 640, 64, 256),
    (1, 7, 3, 5),
    (2, 1, 8, 3),
    (2, 33, 17, 9),
];

/// The op against burn's ops on random operands: `inputs` (1 shared or 2) of `groups * per_group`
/// rows, a bias of `groups` rows. The values must equal the definition written out (bias row `g` on
/// the rows of group `g`) and burn's, and the gradients of x, the weight and the bias burn's.
fn assert_burns_bits(inputs: usize, groups: usize, per_group: usize, d_in: usize, d_out: usize) {
    let device = default_device();
    let normal = Distribution::Normal(0.0, 1.0);
    let rows = groups * per_group;
    let case = format!("{inputs} x {groups} x {per_group} x {d_in} -> {d_out}");
    let x = Tensor::<3>::random([inputs, rows, d_in], normal, &device).require_grad();
    let w = (Tensor::<3>::random([2, d_in, d_out], normal, &device) * 0.1).require_grad();
    let b = Tensor::<3>::random([2, groups, d_out], normal, &device).require_grad();
    let ours = twin_linear(x.clone(), w.clone(), b.clone());
    let burns = twin_linear_composed(x.clone(), w.clone(), b.clone());
    assert_eq!(ours.dims(), [2, rows, d_out]);
    assert!(
        host(ours.clone()) == host(burns.clone()),
        "{case}: the values differ from burn's"
    );
    let plain = x
        .clone()
        .expand([2, rows, d_in])
        .matmul(w.clone())
        .reshape([2, groups, per_group, d_out])
        + b.clone().reshape([2, groups, 1, d_out]);
    assert!(
        host(plain.reshape([2, rows, d_out])) == host(ours.clone()),
        "{case}: the bias is not added per group"
    );
    let weights = Tensor::<3>::random([2, rows, d_out], normal, &device);
    let g = (ours * weights.clone()).sum().backward();
    let g_ref = (burns * weights).sum().backward();
    for (what, p) in [("x", &x), ("weight", &w), ("bias", &b)] {
        let (a, r) = (p.grad(&g).expect("grad"), p.grad(&g_ref).expect("grad"));
        assert_eq!(a.dims(), r.dims(), "{case}: {what} gradient shape");
        assert!(
            host(a) == host(r),
            "{case}: the {what} gradient differs from burn's"
        );
    }
}

#[test]
fn the_twin_linear_op_gives_burns_bits_values_and_gradients() {
    // flex's generator is process-wide: no other test may draw while this one does.
    let _rng = crate::common::rng_lock();
    let device = default_device();
    assert!(applies_on(&device), "otherwise both sides are burn's ops");
    seed(&device, 21);
    for (inputs, rows, d_in, d_out) in CASES {
        assert_burns_bits(inputs, 1, rows, d_in, d_out);
    }
}

#[test]
fn the_twin_linear_op_runs_without_autodiff_and_on_an_untracked_input() {
    let _rng = crate::common::rng_lock();
    let device = default_device();
    seed(&device, 22);
    let normal = Distribution::Normal(0.0, 1.0);
    // No autodiff at all (acting, evaluation).
    let plain = device.clone().without_autodiff();
    let x = Tensor::<3>::random([2, 40, 6], normal, &plain);
    let w = Tensor::<3>::random([2, 6, 4], normal, &plain);
    let b = Tensor::<3>::random([2, 1, 4], normal, &plain);
    assert!(
        host(twin_linear(x.clone(), w.clone(), b.clone())) == host(twin_linear_composed(x, w, b))
    );
    // An input that needs no gradient (the fraction embedding of fixed fractions): only the
    // parameters get one.
    let x = Tensor::<3>::random([1, 40, 6], normal, &device);
    let w = Tensor::<3>::random([2, 6, 4], normal, &device).require_grad();
    let b = Tensor::<3>::random([2, 1, 4], normal, &device).require_grad();
    let g = twin_linear(x.clone(), w.clone(), b.clone())
        .sum()
        .backward();
    let g_ref = twin_linear_composed(x.clone(), w.clone(), b.clone())
        .sum()
        .backward();
    assert!(x.grad(&g).is_none());
    assert!(host(w.grad(&g).expect("dw")) == host(w.grad(&g_ref).expect("dw")));
    assert!(host(b.grad(&g).expect("db")) == host(b.grad(&g_ref).expect("db")));
}

/// burn-flex's matmul reads its operands in place with their own strides, and the `gemm` crate
/// picks its kernels by them (a matrix-vector product of a transposed input rounds differently
/// from the same product of a contiguous copy): the op reads a transposed or sliced input, and a
/// transposed output gradient, as burn does.
#[test]
fn strided_inputs_give_burns_bits() {
    let _rng = crate::common::rng_lock();
    let device = default_device();
    seed(&device, 23);
    let normal = Distribution::Normal(0.0, 1.0);
    for (rows, d_in, d_out) in [(300, 128, 1), (64, 32, 48)] {
        let w = (Tensor::<3>::random([2, d_in, d_out], normal, &device) * 0.1).require_grad();
        let b = Tensor::<3>::random([2, 1, d_out], normal, &device).require_grad();
        let transposed = Tensor::<3>::random([2, d_in, rows], normal, &device).require_grad();
        let wide = Tensor::<3>::random([2, rows, d_in + 5], normal, &device).require_grad();
        // Each side gets its own view node of the leaf (a graph is consumed by its backward).
        let views: [(&str, &dyn Fn() -> Tensor<3>); 2] = [
            ("transposed", &|| transposed.clone().swap_dims(1, 2)),
            ("sliced", &|| {
                wide.clone().slice([0..2, 0..rows, 2..2 + d_in])
            }),
        ];
        for (what, x) in views {
            let case = format!("{rows} x {d_in} -> {d_out}, {what}");
            let ours = twin_linear(x(), w.clone(), b.clone());
            let burns = twin_linear_composed(x(), w.clone(), b.clone());
            assert!(host(ours.clone()) == host(burns.clone()), "{case}: values");
            let weights = Tensor::<3>::random([2, d_out, rows], normal, &device).swap_dims(1, 2);
            let g = (ours * weights.clone()).sum().backward();
            let g_ref = (burns * weights).sum().backward();
            assert!(
                host(w.grad(&g).expect("dw")) == host(w.grad(&g_ref).expect("dw")),
                "{case}: weight gradient"
            );
        }
    }
}

/// A bias of one row per group of rows (`[2, G, d_out]`), as the IQN critic's first layer uses it
/// (the state's term for each state's `M` action rows), against burn's broadcast add of
/// `[2, G, 1, d_out]` over the product reshaped `[2, G, rows / G, d_out]`: values and gradients.
#[test]
fn a_grouped_bias_gives_burns_bits() {
    let _rng = crate::common::rng_lock();
    seed(&default_device(), 24);
    // (inputs, groups, rows per group, d_in, d_out): the `cpu` LODAC critic's CQL rows (256 states
    // of 31 actions, walker's 6 action dimensions, hidden 256), a block of rows spanning groups,
    // odd sizes.
    for (inputs, groups, per_group, d_in, d_out) in [
        (1, 256, 31, 6, 256),
        (1, 3, 1500, 4, 8),
        (2, 33, 3, 17, 9),
        (1, 4, 3, 3, 5),
    ] {
        assert_burns_bits(inputs, groups, per_group, d_in, d_out);
    }
}
