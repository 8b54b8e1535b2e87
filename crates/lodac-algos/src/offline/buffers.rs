//! `B_latent` and `B_synthetic` (Alg. 1 lines 4-16, 23-31) as [`ReplayBuffer`]s of latent transitions
//! `(z_t, a_{t+1}, r_{t+1}, z_{t+1}, terminal)` with `z = [deter, stoch]`.

use rand::rngs::ChaCha8Rng;
use rand::{Rng, RngExt, SeedableRng};

use lodac_core::SeedTree;
use lodac_data::{Dataset, Episode};
use lodac_nn::{Device, Tensor, TensorData, WorldModel, standard_normal};

use crate::world_model::{Rollout, WmBatch, encode_with_noise, imagine};
use lodac_data::ReplayBuffer;

/// Episodes of `B` equal-length sequences for [`encode_with_noise`].
fn episodes_batch(episodes: &[&Episode]) -> WmBatch {
    let first = episodes[0];
    let t = first.len();
    let mut batch = WmBatch {
        batch: episodes.len(),
        seq_len: t,
        height: first.height,
        width: first.width,
        action_dim: first.action_dim,
        ..WmBatch::default()
    };
    for e in episodes {
        batch.image.extend_from_slice(&e.image);
        batch.action.extend_from_slice(&e.action);
        batch.reward.extend_from_slice(&e.reward);
        batch.is_first.extend_from_slice(&e.is_first);
    }
    batch
}

/// `B_latent` (Alg. 1 lines 4-7; LOMPO lompo.py:519-546, ANCHORS.md section 1.6): every episode of the
/// dataset filtered with the posterior over its whole length (one posterior sample per row), stored as
/// the transitions `(feat[t], action[t + 1], reward[t + 1], feat[t + 1], terminal[t + 1])` for
/// `t = 0 .. T - 2` (the data's alignment: `action[t + 1]` led from row `t` to row `t + 1`).
///
/// Episodes of equal length are filtered `encode_batch` at a time; the posterior noise of episode `i`
/// comes from `seeds.index(i)`, so the buffer does not depend on `encode_batch` or on the order of the
/// groups. `progress` is called with the number of episodes done.
pub fn latent_buffer(
    model: &WorldModel,
    dataset: &Dataset,
    encode_batch: usize,
    seeds: &SeedTree,
    device: &Device,
    mut progress: impl FnMut(usize),
) -> ReplayBuffer {
    let episodes = dataset.episodes();
    let feat_dim = model.rssm.deter_size() + model.rssm.stoch_size();
    let action_dim = dataset.action_dim();
    let mut buffer = ReplayBuffer::new(feat_dim, action_dim, dataset.num_transitions().max(1));
    // Group by length, keeping dataset order inside a group; then write transitions in dataset order.
    let mut order: Vec<usize> = (0..episodes.len()).collect();
    order.sort_by_key(|&i| (episodes[i].len(), i));
    let mut feats: Vec<Option<Vec<f32>>> = vec![None; episodes.len()];
    let mut done = 0;
    for group in order.chunk_by(|&a, &b| episodes[a].len() == episodes[b].len()) {
        for chunk in group.chunks(encode_batch.max(1)) {
            let eps: Vec<&Episode> = chunk.iter().map(|&i| &episodes[i]).collect();
            let batch = episodes_batch(&eps);
            let per_row = batch.seq_len * model.rssm.stoch_size();
            let noise: Vec<f32> = chunk
                .iter()
                .flat_map(|&i| standard_normal(&mut seeds.index(i as u64).rng(), per_row))
                .collect();
            let latents = encode_with_noise(model, &batch, noise, device);
            let row = batch.seq_len * feat_dim;
            for (j, &i) in chunk.iter().enumerate() {
                feats[i] = Some(latents.feat[j * row..(j + 1) * row].to_vec());
            }
            done += chunk.len();
            progress(done);
        }
    }
    for (episode, feat) in episodes.iter().zip(feats) {
        let feat = feat.unwrap_or_default();
        let a = action_dim;
        for t in 0..episode.len().saturating_sub(1) {
            let terminal = episode.is_terminal[t + 1];
            buffer.push(
                &feat[t * feat_dim..(t + 1) * feat_dim],
                &episode.action[(t + 1) * a..(t + 2) * a],
                episode.reward[t + 1],
                &feat[(t + 1) * feat_dim..(t + 2) * feat_dim],
                terminal,
            );
        }
    }
    buffer
}

/// How rollouts choose their actions.
pub enum RolloutPolicy<'a> {
    /// Uniform in `[-1, 1]^A` (Alg. 1 line 12, the initial synthetic data).
    Random,
    /// The agent's exploration actions (Alg. 1 lines 23-31): `(feat [N, F], N) -> actions [N, A]`.
    Agent(&'a mut dyn FnMut(&[f32], usize) -> Vec<f32>),
}

/// One batch of synthetic rollouts (Alg. 1 lines 9-15): `starts` posterior latents drawn uniformly from
/// `b_latent` (LOMPO starts from posterior states of the data; ANCHORS.md section 1.5), rolled forward
/// `horizon` steps with the prior (one head drawn per step) and `policy`; rewards from the reward head.
///
/// # Panics
/// If `b_latent` is empty or its feature size is not the model's.
pub fn synthetic_rollout(
    model: &WorldModel,
    b_latent: &ReplayBuffer,
    starts: usize,
    horizon: usize,
    mut policy: RolloutPolicy<'_>,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Rollout {
    let (d, s) = (model.rssm.deter_size(), model.rssm.stoch_size());
    let a = model.rssm.action_size();
    assert_eq!(
        b_latent.dims().0,
        d + s,
        "B_latent features do not match the world model"
    );
    let start = b_latent.sample(starts, rng).obs;
    let (mut deter, mut stoch) = (
        Vec::with_capacity(starts * d),
        Vec::with_capacity(starts * s),
    );
    for row in start.chunks_exact(d + s) {
        deter.extend_from_slice(&row[..d]);
        stoch.extend_from_slice(&row[d..]);
    }
    let deter = Tensor::<2>::from_data(TensorData::new(deter, [starts, d]), device);
    let stoch = Tensor::<2>::from_data(TensorData::new(stoch, [starts, s]), device);
    let mut action_rng = ChaCha8Rng::seed_from_u64(rng.next_u64());
    let act = |_h: usize, feat: Tensor<2>| -> Tensor<2> {
        let actions = match &mut policy {
            RolloutPolicy::Random => (0..starts * a)
                .map(|_| action_rng.random_range(-1.0f32..=1.0))
                .collect(),
            RolloutPolicy::Agent(f) => {
                let host = feat.into_data().try_into_vec::<f32>().unwrap_or_default();
                f(&host, starts)
            }
        };
        Tensor::from_data(TensorData::new(actions, [starts, a]), device)
    };
    imagine(model, deter, stoch, horizon, act, rng)
}

/// Append a rollout to `B_synthetic`: `(feat[h], action[h], reward[h] - penalty_lambda * penalty[h],
/// feat[h + 1], terminal 0)` for every step and start (no termination model, as LOMPO without
/// `pcont`). `penalty_lambda` is LOMPO's `lambda` (ANCHORS.md section 1.5); 0 for the other agents.
pub fn push_rollout(buffer: &mut ReplayBuffer, rollout: &Rollout, penalty_lambda: f32) {
    let (n, f, a) = (rollout.starts, rollout.feat_size, rollout.action_dim);
    let reward = rollout.penalized_reward(penalty_lambda);
    for h in 0..rollout.horizon {
        for i in 0..n {
            let at = |step: usize| &rollout.feat[(step * n + i) * f..(step * n + i + 1) * f];
            buffer.push(
                at(h),
                &rollout.action[(h * n + i) * a..(h * n + i + 1) * a],
                reward[h * n + i],
                at(h + 1),
                false,
            );
        }
    }
}
