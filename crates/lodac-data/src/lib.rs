//! The dataset store of lodac: V-D4RL / Dreamer-compatible `.npz` episodes plus a `manifest.json`,
//! written crash-safely, loaded into memory once, validated, relabelled with the stochastic reward of
//! the paper's App. B, and sampled reproducibly (DESIGN.md section 5; docs/datasets.md).
//!
//! # Row alignment (Dreamer's, used everywhere in lodac)
//!
//! An episode of `T` rows stores in row `t` the observation at `t` (`image[t]`, `state[t]`) **and the
//! action and reward that led to it** (`action[t]`, `reward[t]`). Row 0 is the reset: `is_first[0]` is
//! true and `action[0]`, `reward[0]` are placeholders (zeros). So the `t`-th transition is
//!
//! ```text
//! (obs_t, action[t + 1], reward[t + 1], obs_{t + 1}, is_terminal[t + 1])     t = 0 .. T - 2
//! ```
//!
//! an episode has `T - 1` transitions, and its return is `sum(reward[1..])`. `discount[t]` is 0 where
//! the episode terminated and 1 elsewhere (a time limit is `is_last` without `is_terminal`).
//!
//! # Pieces
//!
//! - [`Episode`]: one episode, arrays flat and contiguous (`image` is one `Vec<u8>` `[T, H, W, 3]`).
//! - [`write_episode`], [`DatasetWriter`]: files `{index:06}-{T}.npz` in a `{dest}.partial-{pid}` folder
//!   renamed to `dest` by [`DatasetWriter::finish`], which also writes the [`Manifest`].
//! - [`Dataset::load`]: a folder (ours, or a real V-D4RL 64px folder) into memory, every file checked;
//!   every malformed input is a [`DataError`] naming the file and the key.
//! - [`Dataset::sample_sequences`], [`Dataset::sample_transitions`]: batches as flat buffers.
//! - [`calibrate_r_bar`], [`relabel`]: App. B's `r = r_clean - lambda * 1{r_clean > r_bar} * Bernoulli(p0)`.
//! - [`inspect`], [`validate`]: summaries and the full check of a folder.
//! - [`ReplayBuffer`]: the ring buffer of transitions every agent samples (SAC's states, the latent
//!   agents' `B_latent` and `B_synthetic`), with its raw on-disk form.

mod dataset;
mod episode;
mod error;
mod generate;
mod inspect;
mod manifest;
mod npz;
mod relabel;
mod replay;
mod sample;
mod writer;

pub use dataset::Dataset;
pub use episode::{CHANNELS, Episode};
pub use error::DataError;
pub use generate::{
    Policy, RecordedEpisode, collect_episodes, collect_episodes_with_progress, mean_return,
    rerender_episode, rerender_episodes,
};
pub use inspect::{Histogram, Inspection, Validation, inspect, validate};
pub use manifest::{
    BehaviourSource, DatasetKind, FORMAT_VERSION, MANIFEST_FILE, Manifest, PenaltySeed,
    ReferenceReturns, ReturnStats, Seeds, StochasticRewardInfo,
};
pub use npz::{Compression, read_episode, write_episode_file, write_episode_to};
pub use relabel::{
    Calibration, RelabelStats, StochasticReward, calibrate_r_bar, clean_rewards, fraction_above,
    relabel,
};
pub use replay::{HostBatch, LatentGeometry, ReplayBuffer};
pub use sample::{SequenceBatch, TransitionBatch};
pub use writer::{
    DatasetWriter, episode_file_name, is_partial, partial_dir, remove_stale_partials, write_episode,
};
