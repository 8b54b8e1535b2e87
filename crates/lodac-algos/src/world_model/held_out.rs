//! `lodac world-model eval`: the model's errors on held-out sequences (issue: reconstruction error,
//! reward prediction error and correlation, open-loop image and reward error per horizon step).

use rand::Rng;
use serde::Serialize;

use lodac_nn::{Device, WorldModel};

use super::learner::open_loop;
use super::loss::WmBatch;

/// Errors of the world model on held-out sequences. Image errors are mean squared errors of pixel
/// intensities in `[0, 1]` (averaged over pixels and channels); reward errors are on the data's scale.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct HeldOutErrors {
    /// Sequences evaluated.
    pub sequences: usize,
    /// Frames filtered with the posterior before the open-loop part.
    pub context: usize,
    /// Posterior reconstructions (every frame but the last of each sequence): image MSE.
    pub recon_image_mse: f64,
    /// Reward head at the posterior features: RMSE against the data's rewards (reset rows excluded).
    pub recon_reward_rmse: f64,
    /// Pearson correlation of those predicted and true rewards (`NaN` if either is constant).
    pub recon_reward_corr: f64,
    /// Open loop (posterior on `context` frames, then the prior with the recorded actions): image MSE
    /// at horizon step `1..=L` (`L = T - context`).
    pub open_loop_image_mse: Vec<f64>,
    /// Open-loop reward RMSE at horizon step `1..=L`.
    pub open_loop_reward_rmse: Vec<f64>,
    /// Baseline on the same frames: the last context frame repeated, image MSE at step `1..=L`. A
    /// model no better than this has not learned the dynamics.
    pub open_loop_last_frame_mse: Vec<f64>,
    /// Baseline on the same frames: the mean image of all evaluated frames, image MSE at step `1..=L`.
    /// A model no better than this has not learned the scene.
    pub open_loop_mean_image_mse: Vec<f64>,
}

/// Running sums of paired values `(x, y)` (prediction, truth): their means, RMSE and Pearson
/// correlation.
#[derive(Clone, Debug, Default)]
pub struct PairMoments {
    n: f64,
    sum_x: f64,
    sum_y: f64,
    sum_xx: f64,
    sum_yy: f64,
    sum_xy: f64,
}

impl PairMoments {
    /// Add one pair.
    pub fn add(&mut self, x: f64, y: f64) {
        self.n += 1.0;
        self.sum_x += x;
        self.sum_y += y;
        self.sum_xx += x * x;
        self.sum_yy += y * y;
        self.sum_xy += x * y;
    }
    /// Pairs added.
    pub fn count(&self) -> usize {
        self.n as usize
    }
    /// Mean of the `x` (`NaN` with no pair).
    pub fn mean_x(&self) -> f64 {
        self.sum_x / self.n
    }
    /// Mean of the `y` (`NaN` with no pair).
    pub fn mean_y(&self) -> f64 {
        self.sum_y / self.n
    }
    /// Root mean squared difference `x - y`.
    pub fn rmse(&self) -> f64 {
        ((self.sum_xx - 2.0 * self.sum_xy + self.sum_yy) / self.n.max(1.0)).sqrt()
    }
    /// Pearson correlation (`NaN` if either side is constant).
    pub fn corr(&self) -> f64 {
        let n = self.n;
        let cov = self.sum_xy / n - self.sum_x / n * self.sum_y / n;
        let vx = self.sum_xx / n - (self.sum_x / n).powi(2);
        let vy = self.sum_yy / n - (self.sum_y / n).powi(2);
        if vx <= 0.0 || vy <= 0.0 {
            f64::NAN
        } else {
            cov / (vx * vy).sqrt()
        }
    }
}

fn frame_mse(a: &[u8], b: &[u8]) -> f64 {
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| ((f64::from(x) - f64::from(y)) / 255.0).powi(2))
        .sum();
    sum / a.len().max(1) as f64
}

/// Evaluate on `batches` of `B x T` held-out sequences, `T > context`. Each batch gets two passes: the
/// posterior over frames `0..T-1` (reconstruction) and the open loop after `context` frames.
///
/// # Panics
/// If `context` is 0 or not below a batch's `T - 1`, or a batch does not fit the model.
pub fn held_out_errors<R: Rng + ?Sized>(
    model: &WorldModel,
    batches: &[WmBatch],
    context: usize,
    rng: &mut R,
    device: &Device,
) -> HeldOutErrors {
    let mut recon_image = (0.0, 0usize);
    let mut recon_reward = PairMoments::default();
    let horizon = batches.first().map_or(0, |b| b.seq_len - context);
    let mut ol_image = vec![(0.0, 0usize); horizon];
    let mut ol_reward: Vec<PairMoments> = (0..horizon).map(|_| PairMoments::default()).collect();
    let mut sequences = 0;
    // The mean image of every evaluated frame, for the baseline.
    let frame_len = batches.first().map_or(0, |b| b.height * b.width * 3);
    let mut mean_image = vec![0.0f64; frame_len];
    let mut frames = 0usize;
    for batch in batches {
        for frame in batch.image.chunks_exact(frame_len.max(1)) {
            for (m, &x) in mean_image.iter_mut().zip(frame) {
                *m += f64::from(x);
            }
            frames += 1;
        }
    }
    let mean_image: Vec<u8> = mean_image
        .iter()
        .map(|m| (m / frames.max(1) as f64).round().clamp(0.0, 255.0) as u8)
        .collect();
    let mut last_frame = vec![(0.0, 0usize); horizon];
    let mut mean_frame = vec![(0.0, 0usize); horizon];
    for batch in batches {
        let (b, t) = (batch.batch, batch.seq_len);
        let frame = batch.height * batch.width * 3;
        sequences += b;
        let recon = open_loop(model, batch, t - 1, rng, device);
        for i in 0..b {
            for step in 0..t - 1 {
                let row = i * t + step;
                let at = row * frame..(row + 1) * frame;
                recon_image.0 += frame_mse(&recon.truth[at.clone()], &recon.model[at]);
                recon_image.1 += 1;
                if !batch.is_first[row] {
                    recon_reward.add(f64::from(recon.reward[row]), f64::from(batch.reward[row]));
                }
            }
        }
        let ol = open_loop(model, batch, context, rng, device);
        for i in 0..b {
            for h in 0..(t - context).min(horizon) {
                let row = i * t + context + h;
                let at = row * frame..(row + 1) * frame;
                ol_image[h].0 += frame_mse(&ol.truth[at.clone()], &ol.model[at.clone()]);
                ol_image[h].1 += 1;
                let last_row = i * t + context - 1;
                let last = &batch.image[last_row * frame..(last_row + 1) * frame];
                last_frame[h].0 += frame_mse(&batch.image[at.clone()], last);
                last_frame[h].1 += 1;
                mean_frame[h].0 += frame_mse(&batch.image[at], &mean_image);
                mean_frame[h].1 += 1;
                ol_reward[h].add(f64::from(ol.reward[row]), f64::from(batch.reward[row]));
            }
        }
    }
    let mean = |(sum, n): (f64, usize)| sum / n.max(1) as f64;
    HeldOutErrors {
        sequences,
        context,
        recon_image_mse: mean(recon_image),
        recon_reward_rmse: recon_reward.rmse(),
        recon_reward_corr: recon_reward.corr(),
        open_loop_image_mse: ol_image.into_iter().map(mean).collect(),
        open_loop_reward_rmse: ol_reward.iter().map(PairMoments::rmse).collect(),
        open_loop_last_frame_mse: last_frame.into_iter().map(mean).collect(),
        open_loop_mean_image_mse: mean_frame.into_iter().map(mean).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rmse_and_correlation_match_hand_values() {
        let mut m = PairMoments::default();
        // x = prediction, y = truth: errors 1, -1, 2 -> RMSE sqrt(6 / 3).
        for (x, y) in [(1.0, 0.0), (1.0, 2.0), (5.0, 3.0)] {
            m.add(x, y);
        }
        assert!((m.rmse() - 2f64.sqrt()).abs() < 1e-12);
        // corr of (1, 1, 5) and (0, 2, 3): cov = 16/9, var_x = 32/9, var_y = 14/9.
        let want = (16.0 / 9.0) / ((32.0f64 / 9.0) * (14.0 / 9.0)).sqrt();
        assert!((m.corr() - want).abs() < 1e-12);
        let mut flat = PairMoments::default();
        flat.add(1.0, 2.0);
        flat.add(1.0, 3.0);
        assert!(flat.corr().is_nan());
    }

    #[test]
    fn frame_error_is_in_unit_intensity() {
        assert_eq!(frame_mse(&[0, 255], &[0, 255]), 0.0);
        assert!((frame_mse(&[0, 0], &[255, 0]) - 0.5).abs() < 1e-12);
    }
}
