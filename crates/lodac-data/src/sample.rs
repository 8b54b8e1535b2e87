//! Reproducible sampling of training batches: sequences for the world model and single transitions for
//! state-based learners. Every batch is a set of flat, contiguous, row-major buffers whose shapes are
//! documented on the fields; the `*_into` variants reuse a batch's buffers so a training loop does not
//! allocate.
//!
//! Callers pass a `SeedTree::child(..).rng()` (ChaCha8); the same generator state gives the same batch.

use rand::{Rng, RngExt};

use crate::dataset::Dataset;
use crate::error::DataError;

/// `B` sequences of `T` consecutive rows, each inside one episode (never crossing an episode end).
/// The row alignment is the stored one: row `t` has the observation at `t` and the action and reward
/// that led to it, so a sequence that starts at an episode's row 0 has `is_first[.., 0]` true and a
/// placeholder action and reward there, exactly as Dreamer trains on them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SequenceBatch {
    /// `B`.
    pub batch: usize,
    /// `T`.
    pub seq_len: usize,
    /// Image height `H`.
    pub height: usize,
    /// Image width `W`.
    pub width: usize,
    /// Action dimension `A`.
    pub action_dim: usize,
    /// State dimension `S` (0 if no state is recorded).
    pub state_dim: usize,
    /// `u8` `[B, T, H, W, 3]`.
    pub image: Vec<u8>,
    /// `[B, T, A]`.
    pub action: Vec<f32>,
    /// `[B, T]`.
    pub reward: Vec<f32>,
    /// `[B, T]`; empty if no clean reward is recorded.
    pub reward_clean: Vec<f32>,
    /// `[B, T]`.
    pub discount: Vec<f32>,
    /// `[B, T]`.
    pub is_first: Vec<bool>,
    /// `[B, T]`.
    pub is_last: Vec<bool>,
    /// `[B, T]`.
    pub is_terminal: Vec<bool>,
    /// `[B, T, S]`; empty if no state is recorded.
    pub state: Vec<f32>,
    /// `[B]`: the episode each sequence came from.
    pub episode: Vec<usize>,
    /// `[B]`: its first row within that episode.
    pub start: Vec<usize>,
}

/// `B` transitions `(obs_t, action_{t+1}, reward_{t+1}, obs_{t+1}, terminal_{t+1})`, uniform over all
/// transitions of the dataset.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransitionBatch {
    /// `B`.
    pub batch: usize,
    /// Image height `H`.
    pub height: usize,
    /// Image width `W`.
    pub width: usize,
    /// Action dimension `A`.
    pub action_dim: usize,
    /// State dimension `S` (0 if no state is recorded).
    pub state_dim: usize,
    /// `u8` `[B, H, W, 3]`: observation `t`.
    pub image: Vec<u8>,
    /// `u8` `[B, H, W, 3]`: observation `t + 1`.
    pub next_image: Vec<u8>,
    /// `[B, S]`: state `t` (empty if not recorded).
    pub state: Vec<f32>,
    /// `[B, S]`: state `t + 1` (empty if not recorded).
    pub next_state: Vec<f32>,
    /// `[B, A]`: the action taken at `t`, stored in row `t + 1`.
    pub action: Vec<f32>,
    /// `[B]`: the reward of the transition, stored in row `t + 1`.
    pub reward: Vec<f32>,
    /// `[B]`: the clean reward (empty if not recorded).
    pub reward_clean: Vec<f32>,
    /// `[B]`: `discount[t + 1]` (0 at a true terminal).
    pub discount: Vec<f32>,
    /// `[B]`: `is_terminal[t + 1]`; bootstrap from `obs_{t+1}` only when false.
    pub terminal: Vec<bool>,
    /// `[B]`: episode index.
    pub episode: Vec<usize>,
    /// `[B]`: `t`.
    pub step: Vec<usize>,
}

impl Dataset {
    /// Sample `batch` sequences of `seq_len` rows, each start uniform over every valid start position
    /// of the dataset (episode `i` of `T_i >= seq_len` rows offers `T_i - seq_len + 1`). Consumes one
    /// `random_range` per sequence. Errors if `batch` or `seq_len` is 0 or no episode is long enough.
    pub fn sample_sequences<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        batch: usize,
        seq_len: usize,
    ) -> Result<SequenceBatch, DataError> {
        let mut out = SequenceBatch::default();
        self.sample_sequences_into(rng, batch, seq_len, &mut out)?;
        Ok(out)
    }

    /// [`Dataset::sample_sequences`] into `out`, reusing its buffers.
    pub fn sample_sequences_into<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        batch: usize,
        seq_len: usize,
        out: &mut SequenceBatch,
    ) -> Result<(), DataError> {
        if batch == 0 || seq_len == 0 {
            return Err(DataError::InvalidArgument(format!(
                "sequence batch {batch} x {seq_len}: both must be positive"
            )));
        }
        // Cumulative count of valid starts; O(episodes) per call, negligible next to the copies.
        let mut cum = Vec::with_capacity(self.num_episodes() + 1);
        cum.push(0usize);
        for e in self.episodes() {
            let starts = (e.len() + 1).saturating_sub(seq_len);
            cum.push(cum[cum.len() - 1] + starts);
        }
        let total = cum[cum.len() - 1];
        if total == 0 {
            let longest = self.episodes().iter().map(|e| e.len()).max().unwrap_or(0);
            return Err(DataError::InvalidArgument(format!(
                "sequence length {seq_len} is longer than every episode (longest: {longest} rows)"
            )));
        }
        let (h, w) = self.image_size();
        let (a, s) = (self.action_dim(), self.state_dim().unwrap_or(0));
        let frame = h * w * 3;
        let rows = batch * seq_len;
        out.batch = batch;
        out.seq_len = seq_len;
        out.height = h;
        out.width = w;
        out.action_dim = a;
        out.state_dim = s;
        clear_all(out);
        out.image.reserve(rows * frame);
        for _ in 0..batch {
            let u = rng.random_range(0..total);
            let index = cum.partition_point(|&c| c <= u) - 1;
            let start = u - cum[index];
            let e = &self.episodes()[index];
            let end = start + seq_len;
            out.image
                .extend_from_slice(&e.image[start * frame..end * frame]);
            out.action.extend_from_slice(&e.action[start * a..end * a]);
            out.reward.extend_from_slice(&e.reward[start..end]);
            if let Some(c) = &e.reward_clean {
                out.reward_clean.extend_from_slice(&c[start..end]);
            }
            out.discount.extend_from_slice(&e.discount[start..end]);
            out.is_first.extend_from_slice(&e.is_first[start..end]);
            out.is_last.extend_from_slice(&e.is_last[start..end]);
            out.is_terminal
                .extend_from_slice(&e.is_terminal[start..end]);
            if let Some(st) = &e.state {
                out.state.extend_from_slice(&st[start * s..end * s]);
            }
            out.episode.push(index);
            out.start.push(start);
        }
        Ok(())
    }

    /// Sample `batch` transitions uniformly over all `sum(T - 1)` transitions. Consumes one
    /// `random_range` per transition.
    pub fn sample_transitions<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        batch: usize,
    ) -> Result<TransitionBatch, DataError> {
        let mut out = TransitionBatch::default();
        self.sample_transitions_into(rng, batch, &mut out)?;
        Ok(out)
    }

    /// [`Dataset::sample_transitions`] into `out`, reusing its buffers.
    pub fn sample_transitions_into<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        batch: usize,
        out: &mut TransitionBatch,
    ) -> Result<(), DataError> {
        if batch == 0 {
            return Err(DataError::InvalidArgument(
                "transition batch size must be positive".into(),
            ));
        }
        let total = self.num_transitions();
        let (h, w) = self.image_size();
        let (a, s) = (self.action_dim(), self.state_dim().unwrap_or(0));
        out.batch = batch;
        out.height = h;
        out.width = w;
        out.action_dim = a;
        out.state_dim = s;
        for v in [&mut out.image, &mut out.next_image] {
            v.clear();
        }
        for v in [
            &mut out.state,
            &mut out.next_state,
            &mut out.action,
            &mut out.reward,
            &mut out.reward_clean,
            &mut out.discount,
        ] {
            v.clear();
        }
        out.terminal.clear();
        out.episode.clear();
        out.step.clear();
        for _ in 0..batch {
            let u = rng.random_range(0..total);
            let Some((index, t)) = self.locate(u) else {
                return Err(DataError::InvalidArgument(format!(
                    "transition {u} out of range {total}"
                )));
            };
            let e = &self.episodes()[index];
            out.image.extend_from_slice(e.frame(t));
            out.next_image.extend_from_slice(e.frame(t + 1));
            if let Some(st) = &e.state {
                out.state.extend_from_slice(&st[t * s..(t + 1) * s]);
                out.next_state
                    .extend_from_slice(&st[(t + 1) * s..(t + 2) * s]);
            }
            out.action.extend_from_slice(e.action_at(t + 1));
            out.reward.push(e.reward[t + 1]);
            if let Some(c) = &e.reward_clean {
                out.reward_clean.push(c[t + 1]);
            }
            out.discount.push(e.discount[t + 1]);
            out.terminal.push(e.is_terminal[t + 1]);
            out.episode.push(index);
            out.step.push(t);
        }
        Ok(())
    }
}

fn clear_all(out: &mut SequenceBatch) {
    out.image.clear();
    for v in [
        &mut out.action,
        &mut out.reward,
        &mut out.reward_clean,
        &mut out.discount,
        &mut out.state,
    ] {
        v.clear();
    }
    for v in [&mut out.is_first, &mut out.is_last, &mut out.is_terminal] {
        v.clear();
    }
    out.episode.clear();
    out.start.clear();
}
