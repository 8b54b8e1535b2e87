//! The IQN critic's first layer at the `cpu` LODAC shape (`cargo bench -p lodac-nn --bench
//! twin_linear`): 256 states with 31 actions each (the data action and 30 CQL actions), walker's 6
//! action dimensions, hidden 256, forward and backward, written with burn's ops (`composed`: the
//! action product, then the state's term added by a broadcast add) and as one op with the state's
//! term as a grouped bias (`fused`). Both give the same bits (`tests/it/twin_linear.rs`), so the
//! two rows are the same arithmetic and only their passes over memory differ.

use divan::Bencher;
use lodac_nn::twin_linear::{twin_linear, twin_linear_composed};
use lodac_nn::{Distribution, Tensor, default_device, seed};

fn main() {
    divan::main();
}

const STATES: usize = 256;
const ACTIONS: usize = 31;
const ACTION_DIM: usize = 6;
const HIDDEN: usize = 256;

fn first_layer(bencher: Bencher, op: fn(Tensor<3>, Tensor<3>, Tensor<3>) -> Tensor<3>) {
    let device = default_device();
    seed(&device, 0);
    let normal = Distribution::Normal(0.0, 1.0);
    let rows = STATES * ACTIONS;
    let x = Tensor::<3>::random([1, rows, ACTION_DIM], normal, &device).require_grad();
    let w = Tensor::<3>::random([2, ACTION_DIM, HIDDEN], normal, &device).require_grad();
    let state = Tensor::<3>::random([2, STATES, HIDDEN], normal, &device).require_grad();
    let weights = Tensor::<3>::random([2, rows, HIDDEN], normal, &device);
    bencher.bench_local(|| {
        let y = op(x.clone(), w.clone(), state.clone());
        let grads = (y * weights.clone()).sum().backward();
        device.sync().expect("sync");
        grads
    });
}

#[divan::bench(sample_count = 30, sample_size = 3)]
fn composed(bencher: Bencher) {
    first_layer(bencher, twin_linear_composed);
}

#[divan::bench(sample_count = 30, sample_size = 3)]
fn fused(bencher: Bencher) {
    first_layer(bencher, twin_linear);
}
