//! Diagnostics of a trained world model on a dataset (`lodac probe ...`; docs/walker.md): does the model
//! use the actions, does it stay good along whole episodes, and what return do its features allow?
//!
//! Each probe filters whole dataset episodes with the posterior exactly as `B_latent` is built
//! ([`crate::offline::latent_buffer`]: one episode per row, one posterior sample per row, the noise of
//! episode `i` from `seeds.index(i)`), so what it measures is what the agents train on.
//!
//! - [`action_sensitivity`]: from `N` posterior states, imagine `k = 1..H` steps with the recorded
//!   actions, with uniform random actions and with the negated recorded actions. A model that ignores
//!   its actions predicts the same rewards and the same features for all three: then no agent can learn
//!   anything in it (the synthetic rewards are the data's whatever the policy does).
//! - [`position_errors`]: reconstruction and reward errors by the row's position in the episode, to see
//!   whether filtering past the training window (`world_model.seq_len`) degrades the features.
//! - [`behaviour_cloning`]: an MLP that imitates the data's actions from the features; evaluated from
//!   pixels by the caller through the same filter as every agent, it gives the return the features allow.

use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use serde::Serialize;

use lodac_core::SeedTree;
use lodac_data::Episode;
use lodac_nn::{
    AdamConfig, Device, Mlp, MlpConfig, Module, Tensor, TensorData, WorldModel, standard_normal,
    tensor_to_images,
};

use crate::world_model::{PairMoments, WmBatch, encode_with_noise, imagine};
use lodac_data::ReplayBuffer;

/// Posterior features of one episode, on the host.
struct Filtered {
    /// `T`.
    rows: usize,
    /// `[T, D]`.
    deter: Vec<f32>,
    /// `[T, S]`.
    stoch: Vec<f32>,
    /// `[T, D + S]`.
    feat: Vec<f32>,
}

/// Filter episode `index` with the posterior, its noise from `seeds.index(index)` as in `B_latent`.
fn filter_episode(
    model: &WorldModel,
    episode: &Episode,
    index: usize,
    seeds: &SeedTree,
    device: &Device,
) -> Filtered {
    let batch = WmBatch::from(episode);
    let noise = standard_normal(
        &mut seeds.index(index as u64).rng(),
        batch.seq_len * model.rssm.stoch_size(),
    );
    let latents = encode_with_noise(model, &batch, noise, device);
    Filtered {
        rows: batch.seq_len,
        deter: latents.deter,
        stoch: latents.stoch,
        feat: latents.feat,
    }
}

fn l2(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Row `i` of step `k` of a step-major `[steps, n, f]` array.
fn step_row(feats: &[f32], k: usize, n: usize, f: usize, i: usize) -> &[f32] {
    &feats[(k * n + i) * f..(k * n + i + 1) * f]
}

fn host<const D: usize>(x: Tensor<D>) -> Vec<f32> {
    x.into_data().try_into_vec::<f32>().unwrap_or_default()
}

/// The reward head's mean at `feat` (`[N, F]` row-major, `F = f`); returns `N` values.
pub fn reward_means(model: &WorldModel, feat: &[f32], f: usize, device: &Device) -> Vec<f32> {
    let n = feat.len() / f.max(1);
    let x = Tensor::<2>::from_data(TensorData::new(feat.to_vec(), [n, f]), device);
    host(model.reward_mean(x))
}

/// Which actions an imagined rollout of [`action_sensitivity`] takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProbeActions {
    /// The dataset's actions that followed the start state.
    Recorded,
    /// Uniform in `[-1, 1]^A`.
    Random,
    /// The recorded actions times -1.
    Negated,
}

impl ProbeActions {
    /// All three, in table order.
    pub const ALL: [ProbeActions; 3] = [
        ProbeActions::Recorded,
        ProbeActions::Random,
        ProbeActions::Negated,
    ];

    /// Its name in tables.
    pub fn name(self) -> &'static str {
        match self {
            ProbeActions::Recorded => "recorded",
            ProbeActions::Random => "random",
            ProbeActions::Negated => "negated",
        }
    }
}

/// One row of [`ActionSensitivity`]: one action choice at one imagined step `k`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ActionProbeRow {
    /// Which actions.
    pub actions: ProbeActions,
    /// Imagined step `k` (1-based).
    pub step: usize,
    /// Mean over the starts of the reward head's mean at the imagined feature.
    pub reward_pred: f64,
    /// Mean of the dataset's reward at row `t + k` (the same for every action choice).
    pub reward_data: f64,
    /// RMSE of the predicted against the dataset's reward at `t + k`.
    pub reward_rmse: f64,
    /// Mean L2 distance of the imagined feature to the posterior feature at `t + k`.
    pub dist_posterior: f64,
    /// The same on the deterministic (GRU) part alone, which carries no sampling noise: at `k = 1` with
    /// the recorded actions it is 0, since the posterior's own GRU step took the same input.
    pub dist_posterior_deter: f64,
    /// Mean L2 distance of the imagined feature to the recorded-action rollout's at step `k` (0 for
    /// `recorded`): how far the actions move the imagined state.
    pub dist_recorded: f64,
}

/// What [`action_sensitivity`] measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ActionSensitivity {
    /// Start states.
    pub starts: usize,
    /// Episodes they were drawn from.
    pub episodes: usize,
    /// Imagined steps `H`.
    pub horizon: usize,
    /// Mean L2 distance between the posterior features of random pairs of rows: the scale of the
    /// distances (a rollout at this distance from the posterior knows nothing of the state).
    pub pair_distance: f64,
    /// Mean L2 distance between the posterior features of consecutive rows `t, t + 1`: how far one real
    /// step moves the feature.
    pub step_distance: f64,
    /// Every (actions, step) pair, actions in [`ProbeActions::ALL`] order, steps ascending.
    pub rows: Vec<ActionProbeRow>,
}

impl ActionSensitivity {
    /// The row of `actions` at step `k`.
    pub fn row(&self, actions: ProbeActions, k: usize) -> Option<&ActionProbeRow> {
        self.rows
            .iter()
            .find(|r| r.actions == actions && r.step == k)
    }
}

/// The action-sensitivity probe: `starts` start rows drawn uniformly from the first `episodes` episodes
/// long enough for `horizon` more rows, filtered as `B_latent`; `horizon` imagined steps with each of
/// [`ProbeActions::ALL`]. The three rollouts share their prior heads and noise (the same `rng` stream), so
/// they differ only by their actions.
///
/// Row alignment is the data's: from the posterior state at row `t`, the recorded action of step `k` is
/// `action[t + k]` and its outcome is row `t + k`.
///
/// # Errors
/// If no episode has `horizon + 1` rows, or `starts`, `episodes` or `horizon` is 0.
pub fn action_sensitivity(
    model: &WorldModel,
    episodes: &[Episode],
    max_episodes: usize,
    starts: usize,
    horizon: usize,
    seeds: &SeedTree,
    device: &Device,
) -> Result<ActionSensitivity, String> {
    if starts == 0 || max_episodes == 0 || horizon == 0 {
        return Err("the action probe needs --starts, --episodes and --horizon >= 1".into());
    }
    let used: Vec<usize> = (0..episodes.len())
        .filter(|&i| episodes[i].len() > horizon)
        .take(max_episodes)
        .collect();
    if used.is_empty() {
        return Err(format!(
            "no episode has more than {horizon} rows for a {horizon}-step probe"
        ));
    }
    let (d, s, a) = (
        model.rssm.deter_size(),
        model.rssm.stoch_size(),
        model.rssm.action_size(),
    );
    let f = d + s;
    let posterior = seeds.child("posterior");
    let filtered: Vec<Filtered> = used
        .iter()
        .map(|&i| filter_episode(model, &episodes[i], i, &posterior, device))
        .collect();

    // The starts: (episode slot, row t) with t + horizon < T.
    let mut rng = seeds.child("starts").rng();
    let picks: Vec<(usize, usize)> = (0..starts)
        .map(|_| {
            let j = rng.random_range(0..used.len());
            let t = rng.random_range(0..filtered[j].rows - horizon);
            (j, t)
        })
        .collect();

    // Distance scales: random pairs of rows, and consecutive rows.
    let mut pair = 0.0;
    let mut step = 0.0;
    for _ in 0..starts {
        let (j1, j2) = (
            rng.random_range(0..used.len()),
            rng.random_range(0..used.len()),
        );
        let (t1, t2) = (
            rng.random_range(0..filtered[j1].rows),
            rng.random_range(0..filtered[j2].rows),
        );
        let row = |j: usize, t: usize| &filtered[j].feat[t * f..(t + 1) * f];
        pair += l2(row(j1, t1), row(j2, t2));
        let t = rng.random_range(0..filtered[j1].rows - 1);
        step += l2(row(j1, t), row(j1, t + 1));
    }

    let mut deter = Vec::with_capacity(starts * d);
    let mut stoch = Vec::with_capacity(starts * s);
    for &(j, t) in &picks {
        deter.extend_from_slice(&filtered[j].deter[t * d..(t + 1) * d]);
        stoch.extend_from_slice(&filtered[j].stoch[t * s..(t + 1) * s]);
    }
    let recorded_action = |k: usize| -> Vec<f32> {
        picks
            .iter()
            .flat_map(|&(j, t)| {
                let e = &episodes[used[j]];
                e.action[(t + k) * a..(t + k + 1) * a].to_vec()
            })
            .collect()
    };
    let rollout_seed = seeds.child("rollout").seed_u64();
    let mut action_rng = seeds.child("random_actions").rng();
    let mut imagined: Vec<Vec<f32>> = Vec::new(); // per choice: [H + 1, N, F]
    for choice in ProbeActions::ALL {
        let mut prior_rng = ChaCha8Rng::seed_from_u64(rollout_seed);
        let policy = |h: usize, _feat: Tensor<2>| -> Tensor<2> {
            let acts: Vec<f32> = match choice {
                ProbeActions::Recorded => recorded_action(h + 1),
                ProbeActions::Negated => recorded_action(h + 1).iter().map(|x| -x).collect(),
                ProbeActions::Random => (0..starts * a)
                    .map(|_| action_rng.random_range(-1.0f32..=1.0))
                    .collect(),
            };
            Tensor::from_data(TensorData::new(acts, [starts, a]), device)
        };
        let rollout = imagine(
            model,
            Tensor::from_data(TensorData::new(deter.clone(), [starts, d]), device),
            Tensor::from_data(TensorData::new(stoch.clone(), [starts, s]), device),
            horizon,
            policy,
            &mut prior_rng,
        );
        imagined.push(rollout.feat);
    }

    let mut rows = Vec::new();
    for (c, choice) in ProbeActions::ALL.iter().enumerate() {
        for k in 1..=horizon {
            let at = |c: usize, i: usize| step_row(&imagined[c], k, starts, f, i);
            let step_feats = &imagined[c][k * starts * f..(k + 1) * starts * f];
            let pred = reward_means(model, step_feats, f, device);
            let mut reward = PairMoments::default();
            let (mut dist, mut dist_deter, mut dist_rec) = (0.0, 0.0, 0.0);
            for (i, &(j, t)) in picks.iter().enumerate() {
                reward.add(
                    f64::from(pred[i]),
                    f64::from(episodes[used[j]].reward[t + k]),
                );
                let post = &filtered[j].feat[(t + k) * f..(t + k + 1) * f];
                dist += l2(at(c, i), post);
                dist_deter += l2(&at(c, i)[..d], &post[..d]);
                dist_rec += l2(at(c, i), at(0, i));
            }
            let n = starts as f64;
            rows.push(ActionProbeRow {
                actions: *choice,
                step: k,
                reward_pred: reward.mean_x(),
                reward_data: reward.mean_y(),
                reward_rmse: reward.rmse(),
                dist_posterior: dist / n,
                dist_posterior_deter: dist_deter / n,
                dist_recorded: dist_rec / n,
            });
        }
    }
    Ok(ActionSensitivity {
        starts,
        episodes: used.len(),
        horizon,
        pair_distance: pair / starts as f64,
        step_distance: step / starts as f64,
        rows,
    })
}

/// One position bin of [`PositionErrors`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PositionBin {
    /// First row of the bin.
    pub start: usize,
    /// One past its last row.
    pub end: usize,
    /// Rows in the bin, over all episodes.
    pub rows: usize,
    /// Posterior reconstruction: image MSE (intensities in `[0, 1]`).
    pub image_mse: f64,
    /// Reward head at the posterior feature against the dataset's reward: RMSE (rows after the first).
    pub reward_rmse: f64,
    /// Mean of (predicted - dataset reward).
    pub reward_bias: f64,
    /// Mean dataset reward in the bin.
    pub reward_data: f64,
}

/// What [`position_errors`] measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PositionErrors {
    /// Episodes filtered.
    pub episodes: usize,
    /// Bin width in rows.
    pub bin: usize,
    /// The bins, in order.
    pub bins: Vec<PositionBin>,
}

/// Reconstruction and reward errors by row position: the first `max_episodes` episodes filtered whole as
/// `B_latent`, every row decoded, errors averaged in bins of `bin` rows.
///
/// # Errors
/// If `bin` or `max_episodes` is 0 or the dataset is empty.
pub fn position_errors(
    model: &WorldModel,
    episodes: &[Episode],
    max_episodes: usize,
    bin: usize,
    seeds: &SeedTree,
    device: &Device,
) -> Result<PositionErrors, String> {
    if bin == 0 || max_episodes == 0 || episodes.is_empty() {
        return Err("the position probe needs --bin >= 1, --episodes >= 1 and episodes".into());
    }
    let f = model.rssm.deter_size() + model.rssm.stoch_size();
    let posterior = seeds.child("posterior");
    let longest = episodes.iter().take(max_episodes).map(Episode::len).max();
    let nbins = longest.unwrap_or(0).div_ceil(bin);
    // Per bin: rows, image SE sum, reward count, reward SE, reward error sum, data reward sum.
    let mut acc = vec![(0usize, 0.0f64, 0usize, 0.0f64, 0.0f64, 0.0f64); nbins];
    let used = episodes.len().min(max_episodes);
    let model_ng = model.clone().no_grad();
    for (i, e) in episodes.iter().take(used).enumerate() {
        let filtered = filter_episode(model, e, i, &posterior, device);
        let t = filtered.rows;
        let frame = e.height * e.width * 3;
        let rewards = reward_means(model, &filtered.feat, f, device);
        // Decode in chunks to bound memory.
        for chunk in (0..t).step_by(128) {
            let n = (t - chunk).min(128);
            let x = Tensor::<2>::from_data(
                TensorData::new(filtered.feat[chunk * f..(chunk + n) * f].to_vec(), [n, f]),
                device,
            );
            let decoded = host(model_ng.decoder.forward(x));
            let images = tensor_to_images(&decoded, n, e.height, e.width);
            for r in 0..n {
                let row = chunk + r;
                let truth = &e.image[row * frame..(row + 1) * frame];
                let ours = &images[r * frame..(r + 1) * frame];
                let se: f64 = truth
                    .iter()
                    .zip(ours)
                    .map(|(&x, &y)| ((f64::from(x) - f64::from(y)) / 255.0).powi(2))
                    .sum::<f64>()
                    / frame as f64;
                let b = &mut acc[row / bin];
                b.0 += 1;
                b.1 += se;
                if row > 0 {
                    let err = f64::from(rewards[row]) - f64::from(e.reward[row]);
                    b.2 += 1;
                    b.3 += err * err;
                    b.4 += err;
                    b.5 += f64::from(e.reward[row]);
                }
            }
        }
    }
    let bins = acc
        .iter()
        .enumerate()
        .filter(|(_, b)| b.0 > 0)
        .map(|(k, b)| {
            let nr = b.2.max(1) as f64;
            PositionBin {
                start: k * bin,
                end: (k + 1) * bin,
                rows: b.0,
                image_mse: b.1 / b.0 as f64,
                reward_rmse: (b.3 / nr).sqrt(),
                reward_bias: b.4 / nr,
                reward_data: b.5 / nr,
            }
        })
        .collect();
    Ok(PositionErrors {
        episodes: used,
        bin,
        bins,
    })
}

/// Settings of [`behaviour_cloning`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BcConfig {
    /// Hidden widths of the policy MLP (ReLU).
    pub hidden: Vec<usize>,
    /// Adam updates.
    pub updates: usize,
    /// Rows per update.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            updates: 5000,
            batch: 256,
            lr: 1e-3,
        }
    }
}

/// A latent behaviour-cloning policy: `a = tanh(mlp(feat))`.
#[derive(Clone, Debug)]
pub struct BcPolicy {
    mlp: Mlp,
    device: Device,
}

impl BcPolicy {
    /// Actions for `n` features.
    ///
    /// # Shapes
    /// - `feat`: `[n, F]` row-major; returns `[n, A]`
    pub fn act(&self, feat: &[f32], n: usize) -> Vec<f32> {
        let f = self.mlp.input_size();
        let x = Tensor::<2>::from_data(TensorData::new(feat.to_vec(), [n, f]), &self.device);
        host(self.mlp.forward(x).tanh())
    }
}

/// What [`behaviour_cloning`] measured while fitting.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BcFit {
    /// Mean squared action error on the training rows, over the last 100 updates.
    pub train_mse: f64,
    /// Mean squared action error on the held-out rows (every 10th transition of `B_latent`).
    pub held_out_mse: f64,
    /// The same for the constant policy that always takes the training rows' mean action: an MSE near
    /// this means the features say nothing about the action.
    pub mean_action_mse: f64,
}

/// Fit `a_{t+1} ~ tanh(mlp(z_t))` on `B_latent`'s transitions by mean squared error (every 10th row held
/// out). Which rows each update gets comes from `rng`.
///
/// # Panics
/// If `b_latent` holds fewer than 10 transitions.
pub fn behaviour_cloning(
    b_latent: &ReplayBuffer,
    config: &BcConfig,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> (BcPolicy, BcFit) {
    let (f, a) = b_latent.dims();
    let all = b_latent.rows();
    let n = b_latent.len();
    assert!(n >= 10, "behaviour cloning needs at least 10 transitions");
    let (train, held): (Vec<usize>, Vec<usize>) = (0..n).partition(|i| i % 10 != 0);
    let mut mean = vec![0.0f64; a];
    for &i in &train {
        for (m, x) in mean.iter_mut().zip(&all.actions[i * a..(i + 1) * a]) {
            *m += f64::from(*x) / train.len() as f64;
        }
    }
    let gather = |rows: &[usize]| -> (Vec<f32>, Vec<f32>) {
        let mut obs = Vec::with_capacity(rows.len() * f);
        let mut act = Vec::with_capacity(rows.len() * a);
        for &i in rows {
            obs.extend_from_slice(&all.obs[i * f..(i + 1) * f]);
            act.extend_from_slice(&all.actions[i * a..(i + 1) * a]);
        }
        (obs, act)
    };
    let mut mlp = MlpConfig::new(f, config.hidden.clone(), a).init(device);
    let mut adam = AdamConfig::new(config.lr).init();
    let mut recent = Vec::new();
    for _ in 0..config.updates {
        let rows: Vec<usize> = (0..config.batch)
            .map(|_| train[rng.random_range(0..train.len())])
            .collect();
        let (obs, act) = gather(&rows);
        let x = Tensor::<2>::from_data(TensorData::new(obs, [rows.len(), f]), device);
        let y = Tensor::<2>::from_data(TensorData::new(act, [rows.len(), a]), device);
        let loss = (mlp.forward(x).tanh() - y).square().mean();
        recent.push(f64::from(
            host(loss.clone()).first().copied().unwrap_or(0.0),
        ));
        if recent.len() > 100 {
            recent.remove(0);
        }
        mlp = adam.step(mlp, loss).0;
    }
    let policy = BcPolicy {
        mlp: mlp.no_grad(),
        device: device.clone(),
    };
    let (obs, act) = gather(&held);
    let pred = policy.act(&obs, held.len());
    let mse = |p: &dyn Fn(usize, usize) -> f64| -> f64 {
        let mut s = 0.0;
        for r in 0..held.len() {
            for c in 0..a {
                s += (p(r, c) - f64::from(act[r * a + c])).powi(2);
            }
        }
        s / (held.len() * a) as f64
    };
    let fit = BcFit {
        train_mse: recent.iter().sum::<f64>() / recent.len().max(1) as f64,
        held_out_mse: mse(&|r, c| f64::from(pred[r * a + c])),
        mean_action_mse: mse(&|_, c| mean[c]),
    };
    (policy, fit)
}
