//! The resolved configuration of a lodac command: every section, with its defaults and documentation.
//!
//! Each field's `///` comment is the one description of that key: `lodac config explain` prints it and
//! `lodac config docs` renders it into `docs/config.md`. Numeric bounds are written once as
//! `#[schemars(range(..))]` and checked when the layers are merged (see `lodac_core::config`).

use anyhow::Context;
use lodac_core::config::{Layer, Renamed, Resolved, Source, resolve_renamed};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::cli::ConfigArgs;

/// The whole configuration. Sections map to TOML tables: `[run]`, `[log]`, `[env]`, `[sac]`, ...
#[derive(Clone, Debug, Default, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LodacConfig {
    /// Run-wide settings: the master seed and where run directories go.
    pub run: RunConfig,
    /// Logging: the progress log interval (every run writes TensorBoard, CSV and JSONL metrics).
    pub log: LogConfig,
    /// The environment: task, observation size, action repeat, episode length, stochastic reward (App. B).
    pub env: lodac_envs::EnvConfig,
    /// Soft Actor-Critic for the behaviour policies (`lodac behaviour train`).
    pub sac: lodac_algos::SacConfig,
    /// The latent world model of eq. 7 (`lodac world-model train`): CNN encoder, RSSM with K prior heads,
    /// reward head, decoder, and its training.
    pub world_model: lodac_algos::world_model::WorldModelConfig,
    /// Algorithm 1's loop for every offline agent (`lodac agent train`): iterations, updates per
    /// iteration, synthetic rollouts, buffer sizes, evaluation and checkpoints.
    pub agent: lodac_algos::offline::OfflineConfig,
    /// LODAC's distributional actor-critic (`--algo lodac`; `lodac-neutral` is the same with the
    /// risk-neutral measure): IQN critics, CQL penalty with its Lagrange multiplier, CVaR actor.
    pub lodac: lodac_algos::LodacConfig,
    /// The LOMPO baseline (`--algo lompo`): reward penalty from the prior ensemble's disagreement on
    /// the synthetic rollouts, twin MSE critics, deterministic actor (rmrafailov/LOMPO as coded).
    pub lompo: lodac_algos::LompoConfig,
    /// The COMBO baseline (`--algo combo`): SAC with COMBO's conservative regulariser (Q pushed down at
    /// model states, up at dataset pairs).
    pub combo: lodac_algos::ComboConfig,
    /// The LODAC-O baseline (`--algo lodac-o`): O-RAAC in latent space, an IQN critic, a VAE of the
    /// behaviour actions and a perturbation actor maximising CVaR_0.7.
    pub lodac_o: lodac_algos::LodacOConfig,
    /// The sizes of the stages of `lodac pipeline` / `lodac quickstart` that are command-line arguments
    /// of the single-stage commands.
    pub pipeline: PipelineConfig,
}

/// Stage sizes of `lodac pipeline` (the single-stage commands take them as arguments).
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// Agent steps of the SAC behaviour policy (`behaviour train --steps`). The default, 250K agent
    /// steps with walker_walk's action repeat 2, is the 500K environment steps of the datasets issue.
    #[schemars(range(min = 1, max = 1000000000))]
    pub behaviour_steps: u64,
    /// Transitions in the dataset (`dataset make --transitions`; the paper: 100K).
    #[schemars(range(min = 1, max = 100000000))]
    pub dataset_transitions: usize,
    /// Episodes of each reference return, random and expert (`dataset make --reference-episodes`).
    #[schemars(range(min = 1, max = 100000))]
    pub reference_episodes: u64,
    /// Evaluation episodes per reward (`eval --episodes`; the paper: 100).
    #[schemars(range(min = 1, max = 100000))]
    pub eval_episodes: usize,
    /// Agents (with their evaluations) trained at once when several `--algo` are given. Each agent's
    /// numbers do not depend on this (every agent has its own seed streams); on 2 cores, 2 cuts the
    /// quickstart's agent stages by about a third, since one agent's small matrices do not keep both
    /// cores busy.
    #[schemars(range(min = 1, max = 64))]
    pub parallel_agents: usize,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            behaviour_steps: 250_000,
            dataset_transitions: 100_000,
            reference_episodes: 20,
            eval_episodes: 100,
            parallel_agents: 1,
        }
    }
}

/// Run-wide settings.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Master seed. Every random stream of a run is a named child of it in the seed tree, so the same seed,
    /// binary and machine give the same numbers.
    pub seed: u64,
    /// Folder under which `runs/<name>/` run directories are created when `--run-dir` is not given.
    pub runs_dir: String,
    /// The tensor backend: `flex` (burn's CPU backend, in every build), `wgpu` (wgpu's default
    /// adapter) or `wgpu:N` (the N-th discrete GPU; both need a build with `--features wgpu`). Not
    /// in any stage address, and a `--resume` may change it: the same run may continue on another
    /// device (the numbers then differ in their last bits).
    pub device: lodac_nn::BackendKind,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            runs_dir: "runs".into(),
            device: lodac_nn::BackendKind::Flex,
        }
    }
}

/// Logging settings. Every run writes all three metric sinks (TensorBoard events, `metrics.csv`,
/// `metrics.jsonl`); see `lodac_log::Metrics`.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LogConfig {
    /// Seconds between progress log lines when stderr is not a terminal (no progress bar is drawn then).
    #[schemars(range(min = 1.0))]
    pub progress_interval_secs: f64,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            progress_interval_secs: 30.0,
        }
    }
}

/// The presets shipped in `configs/presets/`, embedded so the binary works from any folder.
pub const PRESETS: &[(&str, &str)] = &[
    ("debug", include_str!("../configs/presets/debug.toml")),
    ("quick", include_str!("../configs/presets/quick.toml")),
    ("cpu", include_str!("../configs/presets/cpu.toml")),
    ("paper", include_str!("../configs/presets/paper.toml")),
];

/// Keys that were renamed, with the name they had: every layer (presets, `--config` files, `--set`,
/// and the `config.toml` of runs made before the rename) may still use the old name, which is read as
/// the new one with a warning. One vocabulary for the batch keys: `batch_real` and `batch_synthetic`,
/// the rows an update draws from `B_latent` and `B_synthetic` (COMBO keeps its paper's
/// `batch_size` + `real_ratio`, the total and the real fraction `f`). The rename moved the stage
/// addresses of LOMPO agents (docs/config.md).
pub const RENAMED_KEYS: &[Renamed] = &[
    Renamed {
        old: "lompo.real_batch_size",
        new: "lompo.batch_real",
    },
    Renamed {
        old: "lompo.synthetic_batch_size",
        new: "lompo.batch_synthetic",
    },
];

/// The text of a named preset.
pub fn preset(name: &str) -> anyhow::Result<&'static str> {
    PRESETS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
        .with_context(|| {
            let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
            format!("unknown preset `{name}`; presets are: {}", names.join(", "))
        })
}

/// Resolve the configuration from the command line's `--preset`, `--config` and `--set`, in that order,
/// and apply its process-wide `[log]` settings (every command resolves its configuration once, first).
pub fn resolve_args(args: &ConfigArgs) -> anyhow::Result<Resolved<LodacConfig>> {
    let mut layers = Vec::new();
    if let Some(name) = &args.preset {
        layers.push(Layer::from_toml(
            Source::Preset(name.clone()),
            preset(name)?,
        )?);
    }
    for path in &args.config {
        layers.push(Layer::from_file(path)?);
    }
    for expr in &args.set {
        layers.push(Layer::from_set(expr)?);
    }
    let resolved: Resolved<LodacConfig> = resolve_renamed(&layers, RENAMED_KEYS)?;
    for used in &resolved.renamed_uses {
        tracing::warn!(
            "{}: config key `{}` is now `{}`; it was read as the new name",
            used.origin,
            used.renamed.old,
            used.renamed.new
        );
    }
    // The task is a plain string to the schema: name it, its layer and the tasks there are here.
    let task = &resolved.value.env.task;
    if let Err(e) = lodac_envs::task_info(task) {
        let origin = resolved
            .origins
            .get("env.task")
            .map_or("default".to_string(), ToString::to_string);
        anyhow::bail!("env.task = `{task}` (from {origin}): {e}");
    }
    apply_log_settings(&resolved.value);
    Ok(resolved)
}

/// The device of `run.device` in `config` (autodiff-enabled), or an error that says why it cannot run
/// here.
pub fn device_of(config: &LodacConfig) -> anyhow::Result<lodac_nn::Device> {
    Ok(config.run.device.device()?)
}

/// The device a run directory was made for (its `config.toml`'s `run.device`): where its checkpoints
/// are evaluated and probed.
pub fn run_device(run_dir: &std::path::Path) -> anyhow::Result<lodac_nn::Device> {
    device_of(&load_run_config(run_dir)?)
}

/// The configuration a run directory was made with (its `config.toml`).
pub fn load_run_config(run_dir: &std::path::Path) -> anyhow::Result<LodacConfig> {
    let path = run_dir.join("config.toml");
    anyhow::ensure!(
        path.is_file(),
        "{}: no config.toml (not a lodac run directory?)",
        run_dir.display()
    );
    let layer = Layer::from_file(&path)?;
    Ok(resolve_renamed::<LodacConfig>(&[layer], RENAMED_KEYS)
        .with_context(|| format!("reading {}", path.display()))?
        .value)
}

/// Apply the process-wide settings of `[log]` (progress log interval) before a long-running stage.
fn apply_log_settings(config: &LodacConfig) {
    lodac_log::progress::set_log_interval(std::time::Duration::from_secs_f64(
        config.log.progress_interval_secs,
    ));
}

/// The Markdown reference of every key, as written to `docs/config.md`.
pub fn docs_markdown() -> String {
    let mut docs = lodac_core::config::markdown_docs::<LodacConfig>(
        "Configuration reference",
        "Generated by `lodac config docs` from the doc comments of the config structs; do not edit by hand \
(a test fails when this file is stale).\n\n\
Every command resolves its configuration in layers, later ones winning: built-in defaults < \
`--preset NAME` (`configs/presets/NAME.toml`: `debug`, `quick`, `cpu`, `paper`) < `--config FILE` \
(repeatable, in order) < `--set section.key=value` (repeatable). `lodac config explain` shows each key's \
value and the layer it came from; unknown keys, wrong types and out-of-range values are errors that name \
the key.",
    );
    docs.push_str(
        "\n## Renamed keys\n\nEvery layer may still use the old name, including the `config.toml` of \
a run made before the rename (it resumes). A stage address hashes the new names, so `lodac pipeline` \
does not find the LOMPO agents it made before the rename (commit 9c6a03b and earlier) under their old \
folders; `lodac agent train --resume --run-dir DIR` still resumes such a folder.\n\n| old name | new name |\n|---|---|\n",
    );
    for r in RENAMED_KEYS {
        docs.push_str(&format!("| `{}` | `{}` |\n", r.old, r.new));
    }
    docs
}
