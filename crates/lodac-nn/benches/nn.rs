//! Benchmarks of the backend on the shapes lodac uses (`cargo bench -p lodac-nn`).
//!
//! - `matmul`: f32 `[n, n] x [n, n]`; the counter is floating-point operations (`2 n^3`), so divan's
//!   "item/s" column reads as FLOP/s.
//! - `adam_step`: forward, backward, global-norm clipping and Adam update of a `2 x 256` ReLU MLP
//!   (input 64, output 8) on a batch of 256.

use divan::Bencher;
use divan::counter::ItemsCount;
use lodac_nn::{AdamConfig, Distribution, MlpConfig, Tensor, default_device, seed};

fn main() {
    divan::main();
}

#[divan::bench(args = [256, 1024, 2048], sample_count = 10, sample_size = 1)]
fn matmul(bencher: Bencher, n: usize) {
    let device = default_device().without_autodiff();
    seed(&device, 0);
    let a = Tensor::<2>::random([n, n], Distribution::Default, &device);
    let b = Tensor::<2>::random([n, n], Distribution::Default, &device);
    bencher
        .counter(ItemsCount::new(2 * n * n * n))
        .bench_local(|| {
            let c = a.clone().matmul(b.clone());
            device.sync().expect("sync");
            c
        });
}

#[divan::bench(sample_count = 20, sample_size = 5)]
fn adam_step(bencher: Bencher) {
    let device = default_device();
    seed(&device, 0);
    let mut mlp = Some(MlpConfig::new(64, [256, 256], 8).init(&device));
    let x = Tensor::<2>::random([256, 64], Distribution::Normal(0.0, 1.0), &device);
    let y = Tensor::<2>::random([256, 8], Distribution::Normal(0.0, 1.0), &device);
    let mut opt = AdamConfig::new(1e-3).with_max_grad_norm(10.0).init();
    bencher.bench_local(|| {
        let m = mlp.take().expect("model");
        let loss = (m.forward(x.clone()) - y.clone()).square().mean();
        let (m, norm) = opt.step(m, loss);
        mlp = Some(m);
        device.sync().expect("sync");
        norm
    });
}
