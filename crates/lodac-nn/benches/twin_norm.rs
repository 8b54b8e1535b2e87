//! The twin critics' fused LayerNorm and activation at the `cpu` LODAC shape (`cargo bench -p
//! lodac-nn --bench twin_norm`): the CQL rows (256 states x 30 actions) and the quantile rows (256
//! states x 32 fractions), hidden 256, forward and backward, with ReLU and with the sigmoid of the
//! fraction embedding.

use divan::Bencher;
use lodac_nn::{Distribution, NormActivation, Tensor, default_device, seed, twin_norm_act};

fn main() {
    divan::main();
}

const HIDDEN: usize = 256;

fn norm(bencher: Bencher, rows: usize, act: NormActivation) {
    let device = default_device();
    seed(&device, 0);
    let normal = Distribution::Normal(0.0, 1.0);
    let x = Tensor::<3>::random([2, rows, HIDDEN], normal, &device).require_grad();
    let gamma = Tensor::<3>::random([2, 1, HIDDEN], normal, &device).require_grad();
    let beta = Tensor::<3>::random([2, 1, HIDDEN], normal, &device).require_grad();
    let weights = Tensor::<3>::random([2, rows, HIDDEN], normal, &device);
    bencher.bench_local(|| {
        let y = twin_norm_act(x.clone(), gamma.clone(), beta.clone(), act);
        let grads = (y * weights.clone()).sum().backward();
        device.sync().expect("sync");
        grads
    });
}

#[divan::bench(args = [256 * 30, 256 * 32], sample_count = 30, sample_size = 3)]
fn relu(bencher: Bencher, rows: usize) {
    norm(bencher, rows, NormActivation::Relu);
}

#[divan::bench(args = [256 * 32], sample_count = 30, sample_size = 3)]
fn sigmoid(bencher: Bencher, rows: usize) {
    norm(bencher, rows, NormActivation::Sigmoid);
}
