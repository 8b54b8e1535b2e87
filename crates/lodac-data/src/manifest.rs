//! `manifest.json`: what a dataset folder holds and how it was made (docs/datasets.md lists the fields).

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::episode::Episode;
use crate::error::DataError;

/// The manifest's file name inside a dataset folder.
pub const MANIFEST_FILE: &str = "manifest.json";

/// The current manifest format; a loader refuses newer ones.
pub const FORMAT_VERSION: u32 = 1;

/// Which behaviour data the dataset holds (DESIGN.md section 5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetKind {
    /// Episodes of the final SAC policy.
    Expert,
    /// Episodes of the checkpoint at about half the expert's return.
    Medium,
    /// Episodes from the expert's training replay.
    ExpertReplay,
    /// Anything else (random, mixtures, imported V-D4RL folders).
    Other,
}

/// The seeds that produced the dataset.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Seeds {
    /// The master seed of the [`lodac_core::SeedTree`].
    pub master: u64,
    /// Every stream used, path -> first 16 hex digits of its key ([`lodac_core::SeedTree::used_streams`]).
    #[serde(default)]
    pub streams: BTreeMap<String, String>,
}

/// Statistics of the undiscounted episode returns.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReturnStats {
    /// Mean.
    pub mean: f64,
    /// Population standard deviation (ddof 0, numpy's default).
    pub std: f64,
    /// Worst return.
    pub min: f64,
    /// Best return.
    pub max: f64,
    /// CVaR at level 0.7: the mean of the worst 30% of returns ([`lodac_core::risk::cvar`]).
    #[serde(rename = "cvar_0.7")]
    pub cvar_0_7: f64,
}

impl ReturnStats {
    /// The statistics of `returns` (at least one, all finite).
    pub fn of(returns: &[f64]) -> Result<Self, DataError> {
        let err = |e: String| DataError::InvalidArgument(format!("return statistics: {e}"));
        Ok(Self {
            mean: lodac_core::stats::mean(returns).map_err(|e| err(e.to_string()))?,
            std: lodac_core::stats::std(returns, 0).map_err(|e| err(e.to_string()))?,
            min: lodac_core::stats::min(returns).map_err(|e| err(e.to_string()))?,
            max: lodac_core::stats::max(returns).map_err(|e| err(e.to_string()))?,
            cvar_0_7: lodac_core::risk::cvar(returns, 0.7).map_err(|e| err(e.to_string()))?,
        })
    }

    /// True when every field agrees with `other` to a relative tolerance (JSON round trips floats exactly,
    /// but a summation order may differ).
    pub fn approx_eq(&self, other: &Self, rel: f64) -> bool {
        let close = |a: f64, b: f64| (a - b).abs() <= rel * (1.0 + a.abs().max(b.abs()));
        close(self.mean, other.mean)
            && close(self.std, other.std)
            && close(self.min, other.min)
            && close(self.max, other.max)
            && close(self.cvar_0_7, other.cvar_0_7)
    }
}

/// Where the stochastic penalties were drawn: `SeedTree::new(master)` followed by `child` for each
/// `/`-separated name of `path`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PenaltySeed {
    /// Master seed.
    pub master: u64,
    /// Stream path, e.g. `dataset/penalty`.
    pub path: String,
}

impl PenaltySeed {
    /// The seed tree node of this stream.
    pub fn tree(&self) -> lodac_core::SeedTree {
        self.path
            .split('/')
            .filter(|s| !s.is_empty())
            .fold(lodac_core::SeedTree::new(self.master), |node, name| {
                node.child(name)
            })
    }
}

/// The stochastic reward relabelling of App. B, as applied to this dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StochasticRewardInfo {
    /// Whether `reward` was relabelled (if false, `reward == reward_clean`).
    pub enabled: bool,
    /// The threshold: only transitions with clean reward `> r_bar` can be penalised.
    pub r_bar: Option<f32>,
    /// Penalty size (paper: 8).
    pub lambda: f32,
    /// Penalty probability (paper: 0.1).
    pub p0: f32,
    /// Stream of the Bernoulli draws.
    pub penalty_seed: Option<PenaltySeed>,
    /// Achieved fraction of transitions with clean reward `> r_bar` (about 0.5 after calibration).
    pub fraction_above: Option<f64>,
    /// Number of transitions penalised.
    pub penalised: Option<usize>,
}

impl Default for StochasticRewardInfo {
    fn default() -> Self {
        Self {
            enabled: false,
            r_bar: None,
            lambda: 8.0,
            p0: 0.1,
            penalty_seed: None,
            fraction_above: None,
            penalised: None,
        }
    }
}

/// Reference returns for normalised scores (`100 * (score - random) / (expert - random)`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReferenceReturns {
    /// Mean return of a uniformly random policy.
    pub random: Option<f64>,
    /// Mean return of the expert behaviour policy.
    pub expert: Option<f64>,
}

impl ReferenceReturns {
    /// `(random, expert)` when both are known: what normalized scores need.
    pub fn pair(&self) -> Option<(f64, f64)> {
        self.random.zip(self.expert)
    }
}

/// The SAC behaviour run a dataset was made from (`expert`, `medium`, `expert_replay`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BehaviourSource {
    /// The SAC run directory, as given to `--from`.
    pub run_dir: String,
    /// The policy checkpoint in the run's `checkpoints/`: the one that acted (expert, medium), or the
    /// run's final policy (expert_replay, whose actions are the recorded ones).
    pub policy_file: String,
    /// The agent step of that checkpoint.
    pub policy_step: u64,
    /// Its mean evaluation return, from `checkpoints/policies.json`.
    pub policy_eval_return: f64,
    /// The final (expert) policy's mean evaluation return, from `checkpoints/policies.json`.
    pub expert_eval_return: f64,
    /// How the actions were chosen: `deterministic` (`tanh(mean)`), `sampled` (from the tanh-Gaussian
    /// policy, as in SAC's training rollouts) or `recorded` (expert_replay: the training run's own actions).
    pub actions: String,
    /// expert_replay: which recorded training episodes were taken (`spread`, `first` or `last`).
    pub replay_part: Option<String>,
    /// expert_replay: the number of recorded training episodes in the run.
    pub episodes_available: Option<usize>,
    /// expert_replay: the recorded episode files used (in the run's `episodes/`), in dataset order.
    #[serde(default)]
    pub episode_files: Vec<String>,
    /// expert_replay: `sha256:{hex}` over the used episode files, each contributing its name, a NUL byte
    /// and the SHA-256 of its bytes, in dataset order.
    pub episodes_sha256: Option<String>,
}

/// Serde's default for [`Manifest::task_revision`].
fn first_revision() -> u32 {
    1
}

/// The contents of `manifest.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`FORMAT_VERSION`] when written.
    pub format_version: u32,
    /// Task name, e.g. `point_mass_risky`.
    pub task: String,
    /// The task's revision when the data was made (`lodac env info` shows the current one): a new
    /// revision changes the dynamics, reward or rendering, so data of another revision does not
    /// describe the environment an agent is evaluated in. Manifests written before the field existed
    /// read as revision 1, which every task had then.
    #[serde(default = "first_revision")]
    pub task_revision: u32,
    /// Which behaviour data.
    pub kind: DatasetKind,
    /// Seeds used.
    pub seeds: Seeds,
    /// Hash of the behaviour policy's checkpoint, if one produced the data: `sha256:{hex}` of the
    /// safetensors file (for `expert_replay`, of the run's final policy).
    pub behaviour_checkpoint: Option<String>,
    /// Where the behaviour data came from, for datasets made from a SAC run; `null` otherwise (and in
    /// manifests written before this field existed).
    #[serde(default)]
    pub behaviour: Option<BehaviourSource>,
    /// Number of episode files.
    pub episodes: usize,
    /// Number of transitions, `sum(T - 1)`.
    pub transitions: usize,
    /// Statistics of the returns of `reward` (relabelled if enabled).
    pub returns: ReturnStats,
    /// Statistics of the returns of `reward_clean`, if recorded.
    pub returns_clean: Option<ReturnStats>,
    /// The stochastic reward relabelling.
    pub stochastic_reward: StochasticRewardInfo,
    /// Reference returns.
    pub reference_returns: ReferenceReturns,
    /// Image `[height, width]`.
    pub image_size: [usize; 2],
    /// Action dimension `A`.
    pub action_dim: usize,
    /// State dimension `S`, if `state` is recorded.
    pub state_dim: Option<usize>,
    /// The program that wrote it, e.g. `lodac-data 0.1.0`.
    pub created_by: String,
}

impl Manifest {
    /// A manifest describing `episodes` (counts, returns, shapes), with task revision 1, no
    /// relabelling, no reference returns and no checkpoint; callers fill those in.
    pub fn describe(
        task: &str,
        kind: DatasetKind,
        seeds: Seeds,
        episodes: &[Episode],
    ) -> Result<Self, DataError> {
        let first = episodes.first().ok_or_else(|| {
            DataError::InvalidArgument("a manifest needs at least one episode".into())
        })?;
        let returns: Vec<f64> = episodes.iter().map(Episode::episode_return).collect();
        let clean: Option<Vec<f64>> = episodes.iter().map(Episode::clean_return).collect();
        Ok(Self {
            format_version: FORMAT_VERSION,
            task: task.to_string(),
            task_revision: first_revision(),
            kind,
            seeds,
            behaviour_checkpoint: None,
            behaviour: None,
            episodes: episodes.len(),
            transitions: episodes.iter().map(Episode::transitions).sum(),
            returns: ReturnStats::of(&returns)?,
            returns_clean: clean.as_deref().map(ReturnStats::of).transpose()?,
            stochastic_reward: StochasticRewardInfo::default(),
            reference_returns: ReferenceReturns::default(),
            image_size: [first.height, first.width],
            action_dim: first.action_dim,
            state_dim: first.state.as_ref().map(|_| first.state_dim),
            created_by: format!("lodac-data {}", env!("CARGO_PKG_VERSION")),
        })
    }

    /// Read and parse `path`.
    pub fn read(path: &Path) -> Result<Self, DataError> {
        let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
        let manifest: Self = serde_json::from_str(&text).map_err(|e| DataError::Manifest {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        if manifest.format_version > FORMAT_VERSION {
            return Err(DataError::Manifest {
                path: path.to_path_buf(),
                message: format!(
                    "format_version {} is newer than this build understands ({FORMAT_VERSION})",
                    manifest.format_version
                ),
            });
        }
        Ok(manifest)
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> Result<String, DataError> {
        serde_json::to_string_pretty(self)
            .map_err(|e| DataError::InvalidArgument(format!("serializing the manifest: {e}")))
    }
}
