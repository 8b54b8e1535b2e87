//! What Algorithm 1 (paper App. D) needs from an offline agent in latent space, so that LODAC and the
//! baselines (LOMPO, COMBO, LODAC-O) share one training loop, one evaluation and one checkpoint layout.
//!
//! Observations are world-model features `z = [deter, stoch]` (`F = D + S` floats per row). Every
//! agent receives two batches per update: one from `B_latent` (posterior latents of the dataset, "real")
//! and one from `B_synthetic` (prior rollouts, "model"); LODAC simply concatenates them (paper section
//! 5.1: 50/50), COMBO needs them apart for its regulariser, LOMPO takes 256 + 256.

use lodac_nn::{CheckpointError, CheckpointReader, CheckpointWriter};

use lodac_data::HostBatch;

/// One scalar metric of an update: (TensorBoard tag without prefix, value).
pub type Metric = (&'static str, f32);

/// An offline actor-critic agent on latent features.
pub trait LatentAgent {
    /// The algorithm's name as in `--algo` (`lodac`, `lompo`, `combo`, `lodac-o`).
    fn algo(&self) -> &'static str;

    /// Rows per update drawn from `B_latent` and from `B_synthetic`.
    fn batch_sizes(&self) -> (usize, usize);

    /// One update (critic, actor, temperature, targets as the algorithm schedules them) on a batch of
    /// `real` rows from `B_latent` and `synthetic` rows from `B_synthetic` (sizes from
    /// [`batch_sizes`](Self::batch_sizes)). Returns every logged scalar.
    fn update(&mut self, real: &HostBatch, synthetic: &HostBatch) -> Vec<Metric>;

    /// Exploration actions for policy rollouts in the model (Alg. 1 lines 23-31).
    ///
    /// # Shapes
    /// - `feat`: `[N, F]` row-major; returns `[N, A]`
    fn act(&mut self, feat: &[f32], n: usize) -> Vec<f32>;

    /// The deterministic evaluation action (tanh of the mean, or the actor's output).
    ///
    /// # Shapes
    /// - `feat`: `[N, F]` row-major; returns `[N, A]`
    fn mean_action(&self, feat: &[f32], n: usize) -> Vec<f32>;

    /// Updates done so far.
    fn updates(&self) -> u64;

    /// Every module, optimizer, the update count and the agent's random-stream position (a JSON blob),
    /// everything an exact resume needs.
    fn add_to_checkpoint(&self, w: &mut CheckpointWriter);

    /// Restore what [`add_to_checkpoint`](Self::add_to_checkpoint) wrote.
    fn load_from_checkpoint(&mut self, r: &CheckpointReader) -> Result<(), CheckpointError>;
}

/// A random stream's full state: its key (64 hex digits), stream id and word position (a decimal
/// string: JSON numbers cannot hold every `u128`). Restoring it needs nothing from the learner that
/// loads it, so a learner built from any seed resumes exactly.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamState {
    /// The ChaCha8 key.
    pub seed: String,
    /// The stream id.
    pub stream: u64,
    /// The word position.
    pub word_pos: String,
}

impl StreamState {
    /// The state of `rng`.
    pub fn of(rng: &rand::rngs::ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed().iter().map(|b| format!("{b:02x}")).collect(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    /// The stream this state describes.
    pub fn restore(&self) -> Result<rand::rngs::ChaCha8Rng, String> {
        use rand::SeedableRng;
        let hex = &self.seed;
        if hex.len() != 64 || !hex.is_ascii() {
            return Err(format!("seed `{hex}` is not 64 hex digits"));
        }
        let mut key = [0u8; 32];
        for (i, byte) in key.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)
                .map_err(|_| format!("seed `{hex}` is not 64 hex digits"))?;
        }
        let pos: u128 = self
            .word_pos
            .parse()
            .map_err(|e| format!("word_pos `{}`: {e}", self.word_pos))?;
        let mut rng = rand::rngs::ChaCha8Rng::from_seed(key);
        rng.set_stream(self.stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
}

/// The JSON blob [`AgentState::BLOB`] of every agent checkpoint: which agent wrote it, its update count
/// and its named random streams. Read it before loading any module, so that another agent's checkpoint
/// is refused by name and changes nothing.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentState {
    /// The algorithm (`LatentAgent::algo`).
    pub algo: String,
    /// Updates done.
    pub updates: u64,
    /// Each random stream by name.
    pub streams: std::collections::BTreeMap<String, StreamState>,
}

impl AgentState {
    /// The blob's name in the checkpoint.
    pub const BLOB: &'static str = "agent.state";

    /// The state of an agent with these streams.
    pub fn new(algo: &str, updates: u64, streams: &[(&str, &rand::rngs::ChaCha8Rng)]) -> Self {
        Self {
            algo: algo.to_string(),
            updates,
            streams: streams
                .iter()
                .map(|(name, rng)| (name.to_string(), StreamState::of(rng)))
                .collect(),
        }
    }

    /// Add the blob to a checkpoint.
    pub fn write(&self, w: &mut CheckpointWriter) {
        // A struct of strings and integers always serialises.
        let bytes = serde_json::to_vec(self).unwrap_or_default();
        w.add_bytes(Self::BLOB, bytes);
    }

    /// Read the blob and check that `algo` wrote it and that every stream in it restores.
    pub fn read(r: &CheckpointReader, algo: &str) -> Result<Self, CheckpointError> {
        let blob = Self::BLOB;
        let bad = |message: String| CheckpointError::Metadata {
            path: r.path().to_path_buf(),
            message,
        };
        let bytes = r.bytes(blob).ok_or_else(|| CheckpointError::Missing {
            path: r.path().to_path_buf(),
            name: blob.to_string(),
        })?;
        let state: Self =
            serde_json::from_slice(bytes).map_err(|e| bad(format!("blob `{blob}`: {e}")))?;
        if state.algo != algo {
            return Err(bad(format!(
                "blob `{blob}` was written by the `{}` agent, not `{algo}`",
                state.algo
            )));
        }
        for (name, s) in &state.streams {
            s.restore()
                .map_err(|e| bad(format!("blob `{blob}`: stream `{name}`: {e}")))?;
        }
        Ok(state)
    }

    /// The named stream (checked by [`read`](Self::read)).
    pub fn stream(
        &self,
        r: &CheckpointReader,
        name: &str,
    ) -> Result<rand::rngs::ChaCha8Rng, CheckpointError> {
        let bad = |message: String| CheckpointError::Metadata {
            path: r.path().to_path_buf(),
            message: format!("blob `{}`: {message}", Self::BLOB),
        };
        self.streams
            .get(name)
            .ok_or_else(|| bad(format!("no stream `{name}`")))?
            .restore()
            .map_err(bad)
    }
}
