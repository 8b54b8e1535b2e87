//! Standard normal noise drawn on the host from a seeded generator.
//!
//! The backend's generator is one per process (see [`seed`](crate::seed)); noise for stochastic policies is
//! instead drawn from a caller-owned generator (a [`SeedTree`](lodac_core::SeedTree) stream), so that it
//! depends only on that stream's position, and uploaded as a tensor.

use rand::Rng;

use crate::{Device, Tensor, TensorData};

/// `n` standard normal draws by the Box-Muller transform (two normals per pair of 53-bit uniforms, computed
/// in f64). `u1` is taken in `(0, 1]` so that `ln(u1)` is finite.
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R, n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n + 1);
    let unit = |rng: &mut R| ((rng.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
    while out.len() < n {
        let u1 = unit(rng);
        let u2 = unit(rng);
        let r = (-2.0 * u1.ln()).sqrt();
        let theta = 2.0 * std::f64::consts::PI * u2;
        out.push((r * theta.cos()) as f32);
        out.push((r * theta.sin()) as f32);
    }
    out.truncate(n);
    out
}

/// A `[rows, cols]` tensor of standard normal noise on `device` (see [`standard_normal`]).
///
/// # Shapes
/// - returns: `[rows, cols]`
pub fn normal_tensor<R: Rng + ?Sized>(
    rng: &mut R,
    rows: usize,
    cols: usize,
    device: &Device,
) -> Tensor<2> {
    let data = standard_normal(rng, rows * cols);
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_are_standard_normal() {
        let mut rng = lodac_core::SeedTree::new(1).child("noise").rng();
        let x = standard_normal(&mut rng, 100_001);
        assert_eq!(x.len(), 100_001);
        let n = x.len() as f64;
        let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 0.02, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
        assert!(x.iter().all(|v| v.is_finite()));
    }
}
