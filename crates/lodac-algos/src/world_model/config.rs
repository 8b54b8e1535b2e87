//! [`WorldModelConfig`]: every key of the world model's shape, loss and training, with its source.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use lodac_nn::{AdamConfig, WorldModelNetConfig};

/// The likelihood of the world model's reward head.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RewardStd {
    /// `Normal(mean, 1)` (LOMPO; ANCHORS.md section 1.3); rollouts use the mean.
    #[default]
    Unit,
    /// `Normal(mean, std(feat)^2)` with a learned std head; rollouts sample from it.
    Learned,
}

/// The world model (LOMPO's latent model, ANCHORS.md section 1; eq. 7 of the paper).
///
/// Presets (constructors; defaults are [`WorldModelConfig::paper`]):
///
/// | key | `debug` | `cpu` | `paper` |
/// |---|---|---|---|
/// | stoch / deter / hidden | 8 / 16 / 16 | 32 / 128 / 128 | 64 / 256 / 256 |
/// | heads K | 2 | 7 | 7 |
/// | depth d | 4 | 16 | 32 |
/// | batch x seq_len | 4 x 8 | 64 x 16 | 64 x 50 |
/// | steps | 40 | 5 000 | 25 000 |
/// | image_every / checkpoint_every | 20 / 20 | 1 000 / 1 000 | 1 000 / 5 000 |
///
/// `min_std` 0.1, `kl_scale` 1, `free_nats` 0, no `kl_balance`, `lr` 6e-4, `eps` 1e-7 and `clip` 100
/// in all three. `cpu` was chosen from step timings on the 2-core development machine (release,
/// `benches/world_model.rs`): the step is dominated by the convolutions (linear in `B x T` frames; the
/// unrolled GRU is under 2% of it). At d 16, 16 x 32 frames it took 2.66 s (PyTorch 1.1-1.2 s), far over
/// budget for 10k steps; 16 x 16 halves the frames: 1.28 s per step
/// (PyTorch 0.65 s on the same shapes), so 5 000 steps finish in about 1.8 h. The batch went from 16
/// to 64 sequences in session 28, once the step had become about 9x faster (137 ms at 16 x 16 on a
/// Zen 5): on walker medium data four times the frames per update raised what the features allow (the
/// latent behaviour-cloning bar) and four of the five agents trained on them, where four times the
/// updates had not (docs/walker.md; the measured values are in `configs/presets/cpu.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct WorldModelConfig {
    /// Stochastic state size. LOMPO `stoch_size` 64 (ANCHORS.md section 1.1).
    #[schemars(range(min = 1, max = 4096))]
    pub stoch: usize,
    /// Deterministic (GRU) state size. LOMPO `deter_size` 256 (ANCHORS.md section 1.1).
    #[schemars(range(min = 1, max = 8192))]
    pub deter: usize,
    /// Hidden width of the RSSM's dense layers and of the reward MLP. LOMPO `RSSME(hidden =
    /// deter_size)` 256 and `num_units` 256 (ANCHORS.md section 1.1).
    #[schemars(range(min = 1, max = 8192))]
    pub hidden: usize,
    /// Number of prior heads K (one drawn per step). LOMPO `num_models` 7 (ANCHORS.md section 1.1).
    #[schemars(range(min = 1, max = 64))]
    pub heads: usize,
    /// Conv depth d: encoder channels d, 2d, 4d, 8d. LOMPO `cnn_depth` 32 (ANCHORS.md section 1.1).
    #[schemars(range(min = 1, max = 256))]
    pub depth: usize,
    /// The reward head's likelihood: `unit` (the default; LOMPO's `Normal(mean, 1)`: the rollouts'
    /// rewards are the predicted means) or `learned` (a second head predicts the std, trained by the same
    /// log-likelihood of eq. 7; the rollouts then **sample** `r ~ N(mean, std^2)`, Algorithm 1's
    /// `r_t ~ r_theta`, so the synthetic rewards keep the spread of a stochastic reward).
    ///
    /// Left out of the stored `config.toml` at its default: the key came after the first runs, and
    /// leaving it out keeps their stage addresses and `--resume` valid.
    #[serde(skip_serializing_if = "lodac_core::config::is_default")]
    pub reward_std: RewardStd,
    /// Added to softplus for every latent std. LOMPO / Dreamer 0.1 (LOMPO models.py; ANCHORS.md 1.2).
    #[schemars(range(min = 0.0, max = 10.0))]
    pub min_std: f64,
    /// Weight of the KL term of eq. 7. LOMPO `kl_scale` 1.0 (ANCHORS.md section 1.1).
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub kl_scale: f64,
    /// Free nats: the batch-mean KL is clamped below at this value (Dreamer's `max(kl, free)`).
    /// LOMPO: 0, none (ANCHORS.md section 0.3); Offline DV2 1.0 (section 2.2).
    #[schemars(range(min = 0.0, max = 100.0))]
    pub free_nats: f64,
    /// KL balancing weight on the prior-training term, DreamerV2's
    /// `(1 - b) max(KL(q || sg p), free) + b max(KL(sg q || p), free)`; `None`: the plain KL. LOMPO: none
    /// (ANCHORS.md section 0.3); Offline DV2 0.8 (section 2.2).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub kl_balance: Option<f64>,
    /// Adam learning rate. LOMPO `model_lr` 6e-4 (ANCHORS.md section 1.1; the paper's value).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub lr: f64,
    /// Adam epsilon. LOMPO uses TF2's Adam default, 1e-7 (ANCHORS.md section 1.1).
    #[schemars(range(min = 0.0, max = 1.0))]
    pub eps: f64,
    /// Global gradient-norm clip. LOMPO 100 (ANCHORS.md section 1.1).
    #[schemars(range(min = 0.0))]
    pub clip: f64,
    /// Sequences per batch B. LOMPO `model_batch_size` 64 (ANCHORS.md section 1.1).
    #[schemars(range(min = 1, max = 65536))]
    pub batch: usize,
    /// Sequence length T. LOMPO 50 (ANCHORS.md section 1.1).
    #[schemars(range(min = 2, max = 100000))]
    pub seq_len: usize,
    /// Training updates. LOMPO `model_train_steps` 25 000 (ANCHORS.md section 1.1).
    #[schemars(range(min = 0))]
    pub steps: u64,
    /// Write open-loop prediction images every this many steps (0: never). Dreamer-style summaries;
    /// project choice.
    #[schemars(range(min = 0))]
    pub image_every: u64,
    /// Write a checkpoint every this many steps (0: only at the end). Project choice.
    #[schemars(range(min = 0))]
    pub checkpoint_every: u64,
}

impl Default for WorldModelConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl WorldModelConfig {
    /// LOMPO's values (ANCHORS.md section 1.1), the paper's scale.
    pub fn paper() -> Self {
        Self {
            stoch: 64,
            deter: 256,
            hidden: 256,
            heads: 7,
            depth: 32,
            reward_std: RewardStd::Unit,
            min_std: 0.1,
            kl_scale: 1.0,
            free_nats: 0.0,
            kl_balance: None,
            lr: 6e-4,
            eps: 1e-7,
            clip: 100.0,
            batch: 64,
            seq_len: 50,
            steps: 25_000,
            image_every: 1_000,
            checkpoint_every: 5_000,
        }
    }

    /// Tiny networks and a few dozen steps, for tests (seconds).
    pub fn debug() -> Self {
        Self {
            stoch: 8,
            deter: 16,
            hidden: 16,
            heads: 2,
            depth: 4,
            batch: 4,
            seq_len: 8,
            steps: 40,
            image_every: 20,
            checkpoint_every: 20,
            ..Self::paper()
        }
    }

    /// A scale that trains a useful model in about 2 h on 2 CPU cores (chosen from measured step
    /// times; see the struct docs).
    pub fn cpu() -> Self {
        Self {
            stoch: 32,
            deter: 128,
            hidden: 128,
            heads: 7,
            depth: 16,
            batch: 64,
            seq_len: 16,
            steps: 5_000,
            image_every: 1_000,
            checkpoint_every: 1_000,
            ..Self::paper()
        }
    }

    /// The network shapes for an action space of `action` dimensions.
    pub fn net(&self, action: usize) -> WorldModelNetConfig {
        WorldModelNetConfig {
            action,
            stoch: self.stoch,
            deter: self.deter,
            hidden: self.hidden,
            heads: self.heads,
            depth: self.depth,
            min_std: self.min_std,
            learned_reward_std: self.reward_std == RewardStd::Learned,
        }
    }

    /// The optimizer: Adam with `lr`, `eps` and global-norm clipping at `clip` (LOMPO's model
    /// optimizer; ANCHORS.md section 1.1).
    pub fn adam(&self) -> AdamConfig {
        let mut adam = AdamConfig::new(self.lr);
        adam.eps = self.eps as f32;
        if self.clip > 0.0 {
            adam.max_grad_norm = Some(self.clip as f32);
        }
        adam
    }

    /// Check the values a schema cannot express; every error names the key.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("stoch", self.stoch),
            ("deter", self.deter),
            ("hidden", self.hidden),
            ("heads", self.heads),
            ("depth", self.depth),
            ("batch", self.batch),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(format!("world_model.{name} must be positive, got 0"));
            }
        }
        if self.seq_len < 2 {
            return Err(format!(
                "world_model.seq_len must be >= 2, got {}",
                self.seq_len
            ));
        }
        let finite = [
            ("min_std", self.min_std),
            ("kl_scale", self.kl_scale),
            ("free_nats", self.free_nats),
            ("lr", self.lr),
            ("eps", self.eps),
            ("clip", self.clip),
        ];
        for (name, v) in finite {
            if !v.is_finite() || v < 0.0 {
                return Err(format!(
                    "world_model.{name} must be finite and >= 0, got {v}"
                ));
            }
        }
        if let Some(b) = self.kl_balance
            && !(0.0..=1.0).contains(&b)
        {
            return Err(format!("world_model.kl_balance must be in [0, 1], got {b}"));
        }
        Ok(())
    }
}
