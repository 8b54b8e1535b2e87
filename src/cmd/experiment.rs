//! `lodac experiment`: a grid of pipelines (tasks x datasets x rewards x algorithms x seeds) declared in
//! one TOML file, run on this machine or as Slurm job arrays, and reported as the paper's Tables 1-4.
//!
//! Every cell is planned as a one-algorithm `lodac pipeline` ([`crate::cmd::pipeline::plan`]), so cells
//! share stages exactly as pipelines do: one behaviour policy per seed, one dataset and one world
//! model per dataset, reward and seed, for every algorithm. The experiment's own folder,
//! `{run.runs_dir}/experiments/{name}`, holds only what the stages do not: each failed cell's error
//! (`failed/`) and each stage's measured time (`timings/`, for the ETA), and the report. A cell's
//! state is read from its stages' folders, so a local run, a Slurm array and `status` agree.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use serde::{Deserialize, Serialize};

use crate::cli::ConfigArgs;
use crate::cmd::agent::Algo;
use crate::cmd::pipeline::{
    BehaviourSource, PipelineArgs, PipelineDataset, Plan, StageRecord, in_parallel,
};
use lodac_eval::grid::{self, CellResult, PaperNumbers};

/// `lodac experiment` subcommands.
#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// Run every cell of an experiment file on this machine (resumable: rerun to continue).
    Run(RunArgs),
    /// Show each cell's state (pending, running, done, failed) and the ETA.
    Status(FileArgs),
    /// Aggregate the finished cells: per-cell numbers, IQM over seeds with 95% intervals, Tables
    /// 1-4 beside the paper's, CSV, LaTeX and PNGs.
    Report(ReportArgs),
    /// Write (and submit) Slurm job arrays, one task per stage, chained by dependencies.
    Submit(SubmitArgs),
}

/// An experiment file.
#[derive(Debug, Args)]
pub struct FileArgs {
    /// The experiment file (e.g. `experiments/smoke.toml`).
    pub file: PathBuf,
}

/// Arguments of `lodac experiment run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The experiment file.
    pub file: PathBuf,
    /// Run only the stages of this kind (with `--index`: one of them). This is what each Slurm array
    /// task runs; its prerequisites must be finished.
    #[arg(long, value_enum)]
    pub stage: Option<StageKind>,
    /// Which stage of `--stage` (0-based, in `status` order; a Slurm array's task id).
    #[arg(long, requires = "stage")]
    pub index: Option<usize>,
}

/// Arguments of `lodac experiment report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The experiment file.
    pub file: PathBuf,
    /// Output folder (default: `{run.runs_dir}/experiments/{name}/report`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Arguments of `lodac experiment submit`.
#[derive(Debug, Args)]
pub struct SubmitArgs {
    /// The experiment file.
    pub file: PathBuf,
    /// Submit to Slurm (sbatch); the only scheduler so far.
    #[arg(long)]
    pub slurm: bool,
    /// Print the scripts instead of submitting them.
    #[arg(long)]
    pub dry_run: bool,
    /// Slurm partition (overrides `[slurm] partition`).
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit per task, e.g. `12:00:00` (overrides `[slurm] time`).
    #[arg(long)]
    pub time: Option<String>,
    /// CPUs per task (overrides `[slurm] cpus_per_task`).
    #[arg(long)]
    pub cpus: Option<u32>,
    /// GPUs per task (overrides `[slurm] gpus`).
    #[arg(long)]
    pub gpus: Option<u32>,
}

/// The kinds of stage, in dependency order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StageKind {
    /// SAC behaviour policies (one per seed).
    Behaviour,
    /// Datasets (one per dataset, reward and seed).
    Dataset,
    /// World models (one per dataset).
    WorldModel,
    /// Agents (one per cell).
    Agent,
    /// Evaluations (one per cell).
    Eval,
}

impl StageKind {
    const ALL: [StageKind; 5] = [
        StageKind::Behaviour,
        StageKind::Dataset,
        StageKind::WorldModel,
        StageKind::Agent,
        StageKind::Eval,
    ];

    fn name(self) -> &'static str {
        match self {
            StageKind::Behaviour => "behaviour",
            StageKind::Dataset => "dataset",
            StageKind::WorldModel => "world-model",
            StageKind::Agent => "agent",
            StageKind::Eval => "eval",
        }
    }
}

/// `experiments/*.toml`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentFile {
    /// The grid.
    pub experiment: ExperimentSpec,
    /// Slurm settings for `lodac experiment submit --slurm`.
    #[serde(default)]
    pub slurm: SlurmSpec,
}

/// `[experiment]`: the grid and the configuration every cell shares.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentSpec {
    /// Names the experiment's folder, `{run.runs_dir}/experiments/{name}`.
    pub name: String,
    /// The task (see `lodac env list`).
    pub task: String,
    /// Datasets: expert, medium, expert_replay, random, scripted, mixed.
    pub datasets: Vec<String>,
    /// Rewards: stochastic (App. B), deterministic.
    pub rewards: Vec<String>,
    /// Algorithms: lodac, lodac-neutral, lompo, combo, lodac-o.
    pub algos: Vec<String>,
    /// Seeds (`run.seed` of every stage of the cell).
    pub seeds: Vec<u64>,
    /// The preset: debug, quick, cpu, paper.
    pub preset: String,
    /// Configuration files layered on the preset, relative to the experiment file.
    #[serde(default)]
    pub config: Vec<PathBuf>,
    /// `KEY=VALUE` overrides, as `--set` (applied after the files, before the seed).
    #[serde(default)]
    pub set: Vec<String>,
    /// Evaluation episodes per cell (`pipeline.eval_episodes`; the paper: 100).
    #[serde(default)]
    pub eval_episodes: Option<usize>,
    /// SAC datasets act with tanh(mean) instead of sampled actions.
    #[serde(default)]
    pub deterministic_actions: bool,
    /// Existing dataset folders for some cells, instead of the behaviour and dataset stages: keys
    /// `reward/dataset/seedN` (e.g. `stochastic/medium/seed0`), folders relative to the working
    /// directory (as `run.runs_dir`). The world models and agents of those cells are addressed by the
    /// folder's episode bytes, as `lodac pipeline --dataset-dir` does, so runs made that way are found.
    #[serde(default)]
    pub dataset_dirs: BTreeMap<String, PathBuf>,
    /// The paper's numbers to print beside ours (a `paper-numbers.toml`, relative to the experiment
    /// file), used when its task is this experiment's.
    #[serde(default)]
    pub paper_numbers: Option<PathBuf>,
}

/// `[slurm]`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlurmSpec {
    /// `--partition`.
    #[serde(default)]
    pub partition: Option<String>,
    /// `--time` per task, e.g. `12:00:00`.
    #[serde(default)]
    pub time: Option<String>,
    /// `--cpus-per-task`.
    #[serde(default)]
    pub cpus_per_task: Option<u32>,
    /// GPUs per task (`--gres=gpu:N`).
    #[serde(default)]
    pub gpus: Option<u32>,
    /// Extra lines for every script (e.g. `#SBATCH --mem=16G`, `module load cuda`).
    #[serde(default)]
    pub extra: Vec<String>,
}

/// One cell: a (reward, dataset, seed, algorithm) and its planned stages.
#[derive(Debug, Clone)]
pub struct Cell {
    /// `stochastic` or `deterministic`.
    pub reward: String,
    /// Dataset name.
    pub dataset: String,
    /// The seed.
    pub seed: u64,
    /// Algorithm name.
    pub algo: String,
    /// Its stages (one agent).
    pub plan: Plan,
}

impl Cell {
    /// `stochastic/medium/seed0/lodac`.
    pub fn id(&self) -> String {
        format!(
            "{}/{}/seed{}/{}",
            self.reward, self.dataset, self.seed, self.algo
        )
    }

    fn file_id(&self) -> String {
        self.id().replace('/', "-")
    }

    /// The folder of this cell's stage of `kind` (`None`: no behaviour stage).
    fn stage_dir(&self, kind: StageKind) -> Option<&Path> {
        let p = &self.plan;
        match kind {
            StageKind::Behaviour => match &p.behaviour {
                BehaviourSource::Trained(s) => Some(&s.dir),
                _ => None,
            },
            StageKind::Dataset => Some(&p.dataset.dir),
            StageKind::WorldModel => Some(&p.world_model.dir),
            StageKind::Agent | StageKind::Eval => Some(&p.agents[0].1.dir),
        }
    }

    fn stage_done(&self, kind: StageKind) -> bool {
        let p = &self.plan;
        match kind {
            StageKind::Behaviour => p.behaviour_done(),
            StageKind::Dataset => p.dataset_done(),
            StageKind::WorldModel => p.world_model_done(),
            StageKind::Agent => p.agent_done(0),
            StageKind::Eval => p.eval_done(0),
        }
    }

    /// The first unfinished stage, `None` when the cell is done.
    fn next_stage(&self) -> Option<StageKind> {
        StageKind::ALL.into_iter().find(|&k| !self.stage_done(k))
    }

    /// Run the stage of `kind`; its record (`None`: the cell has no such stage).
    fn run_stage(&self, kind: StageKind) -> anyhow::Result<Option<StageRecord>> {
        let p = &self.plan;
        match kind {
            StageKind::Behaviour => p.run_behaviour(),
            StageKind::Dataset => p.run_dataset().map(Some),
            StageKind::WorldModel => p.run_world_model().map(Some),
            StageKind::Agent => p.run_agent(0).map(Some),
            StageKind::Eval => p.run_eval(0).map(|(record, _)| Some(record)),
        }
    }
}

/// A loaded experiment: its file, cells and folder.
pub struct Experiment {
    /// The file as parsed.
    pub file: ExperimentFile,
    /// The file's path.
    pub path: PathBuf,
    /// Every cell, in grid order (reward, dataset, seed, algorithm).
    pub cells: Vec<Cell>,
    /// The rows (`reward/dataset/seedN`) whose given dataset folder is not made yet, with that folder:
    /// their cells cannot be planned (the dataset's bytes address them). Only
    /// [`Experiment::load_partial`] keeps such rows; [`Experiment::load`] refuses them.
    pub unmade: Vec<(String, PathBuf)>,
    /// `{run.runs_dir}/experiments/{name}`.
    pub dir: PathBuf,
    /// Agents trained at once (`pipeline.parallel_agents` of the resolved configuration).
    pub parallel_agents: usize,
}

/// Write `text` to `path` atomically, making its folder first. The folder is locked while the file
/// is written (waiting for another writer: the tasks of one experiment on a cluster write `timings/`
/// and `failed/` at once), so a temporary file found there under the lock was left by a writer that
/// was killed: [`lock_folder`](lodac_log::run_dir::lock_folder) removes it (found by
/// `tests/it/kill9.rs`: a runner killed while it wrote a timing left `.NAME.PID.tmp` for good).
fn write_file(path: &Path, text: impl AsRef<[u8]>) -> anyhow::Result<()> {
    let _lock = match path.parent() {
        Some(parent) => Some(lock_folder_waiting(parent)?),
        None => None,
    };
    // The error names the file.
    Ok(lodac_core::fs::atomic_write(path, text)?)
}

/// How long [`write_file`] waits for another writer of the same folder.
const FOLDER_LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(60);

/// [`lodac_log::run_dir::lock_folder`], waiting up to [`FOLDER_LOCK_WAIT`] while another process
/// holds it (each holder writes one small file).
fn lock_folder_waiting(dir: &Path) -> anyhow::Result<lodac_log::run_dir::FolderLock> {
    let started = Instant::now();
    loop {
        match lodac_log::run_dir::lock_folder(dir) {
            Ok(lock) => return Ok(lock),
            Err(lodac_log::run_dir::RunDirError::Locked(..))
                if started.elapsed() < FOLDER_LOCK_WAIT =>
            {
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            Err(e) => return Err(e.into()),
        }
    }
}

/// Parse `value` as one of clap's values for `T`, or an error naming `key` and the allowed values.
fn parse_value<T: ValueEnum>(key: &str, value: &str) -> anyhow::Result<T> {
    T::from_str(value, false).map_err(|_| {
        let allowed: Vec<String> = T::value_variants()
            .iter()
            .filter_map(|v| v.to_possible_value().map(|p| p.get_name().to_string()))
            .collect();
        anyhow::anyhow!(
            "experiment.{key}: unknown value `{value}`; allowed: {}",
            allowed.join(", ")
        )
    })
}

/// A given dataset folder exists and its reward is the cell's: App. B's relabelling on for a
/// stochastic cell, off for a deterministic one.
fn check_given_dataset(dir: &Path, stochastic: bool) -> anyhow::Result<()> {
    let manifest = dir.join("manifest.json");
    anyhow::ensure!(
        manifest.is_file(),
        "{}: no dataset there (no manifest.json); make it first (e.g. scripts/walker.sh, or `lodac \
         dataset make`)",
        dir.display()
    );
    let m = lodac_data::Manifest::read(&manifest)?;
    anyhow::ensure!(
        m.stochastic_reward.enabled == stochastic,
        "{}: a dataset with the {} reward, for a {} cell",
        dir.display(),
        if m.stochastic_reward.enabled {
            "stochastic"
        } else {
            "deterministic"
        },
        if stochastic {
            "stochastic"
        } else {
            "deterministic"
        }
    );
    Ok(())
}

/// Every entry of `values` once, and at least one.
fn check_list<T: PartialEq + std::fmt::Debug>(key: &str, values: &[T]) -> anyhow::Result<()> {
    anyhow::ensure!(!values.is_empty(), "experiment.{key}: the list is empty");
    for (i, v) in values.iter().enumerate() {
        anyhow::ensure!(
            !values[..i].contains(v),
            "experiment.{key}: {v:?} is listed twice"
        );
    }
    Ok(())
}

impl Experiment {
    /// Read, check and plan every cell of `path`; nothing is run or created.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        Self::load_with(path, false)
    }

    /// As [`Experiment::load`], but a row whose given dataset (`experiment.dataset_dirs`) is not made
    /// yet is listed in [`Experiment::unmade`] instead of refused, so that `status` and `report` show
    /// the cells that exist while the rest of the grid is still being made.
    pub fn load_partial(path: &Path) -> anyhow::Result<Self> {
        Self::load_with(path, true)
    }

    fn load_with(path: &Path, allow_unmade: bool) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading experiment file {}", path.display()))?;
        let file: ExperimentFile =
            toml::from_str(&text).with_context(|| format!("experiment file {}", path.display()))?;
        let spec = &file.experiment;
        let base = path.parent().unwrap_or(Path::new("."));
        let name_ok = !spec.name.is_empty()
            && spec
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
        anyhow::ensure!(
            name_ok && !spec.name.starts_with('.'),
            "{}: experiment.name `{}` must be letters, digits, `-`, `_` or `.` (it names a folder)",
            path.display(),
            spec.name
        );
        let context = || format!("experiment file {}", path.display());
        check_list("datasets", &spec.datasets).with_context(context)?;
        check_list("rewards", &spec.rewards).with_context(context)?;
        check_list("algos", &spec.algos).with_context(context)?;
        check_list("seeds", &spec.seeds).with_context(context)?;
        let datasets = spec
            .datasets
            .iter()
            .map(|d| parse_value::<PipelineDataset>("datasets", d))
            .collect::<anyhow::Result<Vec<_>>>()
            .with_context(context)?;
        let algos = spec
            .algos
            .iter()
            .map(|a| parse_value::<Algo>("algos", a))
            .collect::<anyhow::Result<Vec<_>>>()
            .with_context(context)?;
        for r in &spec.rewards {
            anyhow::ensure!(
                r == "stochastic" || r == "deterministic",
                "{}: experiment.rewards: unknown value `{r}`; allowed: stochastic, deterministic",
                path.display()
            );
        }
        anyhow::ensure!(
            spec.eval_episodes != Some(0),
            "{}: experiment.eval_episodes must be at least 1",
            path.display()
        );
        crate::config::preset(&spec.preset)
            .with_context(|| format!("{}: experiment.preset", path.display()))?;
        for s in &spec.set {
            anyhow::ensure!(
                !s.trim_start().starts_with("run.seed") && !s.trim_start().starts_with("env.task"),
                "{}: experiment.set `{s}`: the seed and the task are the grid's (experiment.seeds, \
                 experiment.task)",
                path.display()
            );
        }

        for key in spec.dataset_dirs.keys() {
            let known = spec.rewards.iter().any(|r| {
                spec.datasets.iter().any(|d| {
                    spec.seeds
                        .iter()
                        .any(|seed| key == &format!("{r}/{d}/seed{seed}"))
                })
            });
            anyhow::ensure!(
                known,
                "{}: experiment.dataset_dirs: `{key}` is not a reward/dataset/seedN of this grid (e.g. \
                 `{}/{}/seed{}`)",
                path.display(),
                spec.rewards[0],
                spec.datasets[0],
                spec.seeds[0]
            );
        }

        let mut cells = Vec::new();
        let mut unmade = Vec::new();
        for reward in &spec.rewards {
            for (dataset, &kind) in spec.datasets.iter().zip(&datasets) {
                for &seed in &spec.seeds {
                    let row = format!("{reward}/{dataset}/seed{seed}");
                    // A given dataset is checked once for its row, before any of its cells.
                    let given = spec.dataset_dirs.get(&row);
                    if let Some(dir) = given {
                        if allow_unmade && !dir.join("manifest.json").is_file() {
                            unmade.push((row, dir.clone()));
                            continue;
                        }
                        check_given_dataset(dir, reward == "stochastic").with_context(|| {
                            format!("{}: experiment.dataset_dirs.\"{row}\"", path.display())
                        })?;
                    }
                    for (algo, &a) in spec.algos.iter().zip(&algos) {
                        let mut set = spec.set.clone();
                        set.push(format!("run.seed={seed}"));
                        if let Some(e) = spec.eval_episodes {
                            set.push(format!("pipeline.eval_episodes={e}"));
                        }
                        let args = PipelineArgs {
                            task: spec.task.clone(),
                            dataset: kind,
                            algo: vec![a],
                            deterministic: reward == "deterministic",
                            deterministic_actions: spec.deterministic_actions,
                            behaviour_run: None,
                            dataset_dir: given.cloned(),
                            until: None,
                            record: None,
                            plan: false,
                            config: ConfigArgs {
                                preset: Some(spec.preset.clone()),
                                config: spec.config.iter().map(|c| base.join(c)).collect(),
                                set,
                            },
                        };
                        let plan = crate::cmd::pipeline::plan(&args).with_context(|| {
                            format!(
                                "{}: cell {reward}/{dataset}/seed{seed}/{algo}",
                                path.display()
                            )
                        })?;
                        cells.push(Cell {
                            reward: reward.clone(),
                            dataset: dataset.clone(),
                            seed,
                            algo: algo.clone(),
                            plan,
                        });
                    }
                }
            }
        }
        let Some(first) = cells.first() else {
            let dirs: Vec<String> = unmade
                .iter()
                .map(|(_, d)| d.display().to_string())
                .collect();
            anyhow::bail!(
                "{}: no cell can be planned yet: none of its given datasets is made ({})",
                path.display(),
                dirs.join(", ")
            );
        };
        let config = &first.plan.config;
        let dir = PathBuf::from(&config.run.runs_dir)
            .join("experiments")
            .join(&spec.name);
        let parallel_agents = config.pipeline.parallel_agents;
        Ok(Self {
            file,
            path: path.to_path_buf(),
            cells,
            unmade,
            dir,
            parallel_agents,
        })
    }

    /// The ids of the cells of [`Experiment::unmade`]'s rows, in grid order within each row.
    fn unmade_cells(&self) -> impl Iterator<Item = String> + '_ {
        self.unmade.iter().flat_map(|(row, _)| {
            self.file
                .experiment
                .algos
                .iter()
                .map(move |algo| format!("{row}/{algo}"))
        })
    }

    /// The stages of `kind`, each once (by folder), as the index of the first cell that needs it.
    pub fn stages(&self, kind: StageKind) -> Vec<usize> {
        let mut seen = HashSet::new();
        self.cells
            .iter()
            .enumerate()
            .filter(|(_, c)| {
                c.stage_dir(kind)
                    .is_some_and(|d| seen.insert(d.to_path_buf()))
            })
            .map(|(i, _)| i)
            .collect()
    }

    fn failure_file(&self, cell: &Cell) -> PathBuf {
        self.dir
            .join("failed")
            .join(format!("{}.txt", cell.file_id()))
    }

    fn record_failure(&self, cell: &Cell, error: &anyhow::Error) -> anyhow::Result<()> {
        let file = self.failure_file(cell);
        write_file(&file, format!("{error:#}\n"))
    }

    fn clear_failure(&self, cell: &Cell) {
        // Absent already is the usual case.
        let _ = std::fs::remove_file(self.failure_file(cell));
    }

    fn failure(&self, cell: &Cell) -> Option<String> {
        std::fs::read_to_string(self.failure_file(cell))
            .ok()
            .map(|t| t.trim().to_string())
    }

    /// Run the stage of `kind` of `cell` unless finished, timing it into `timings/`.
    fn run_timed(&self, cell: &Cell, kind: StageKind) -> anyhow::Result<()> {
        if cell.stage_done(kind) {
            return Ok(());
        }
        // A stage another process finished while this one waited is not a measured time.
        let Some(record) = cell.run_stage(kind)?.filter(|r| !r.reused) else {
            return Ok(());
        };
        if let Some(dir) = cell.stage_dir(kind) {
            let name = dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let timing = Timing {
                kind: kind.name().into(),
                secs: record.secs,
            };
            let file = self
                .dir
                .join("timings")
                .join(format!("{}-{name}.json", kind.name()));
            write_file(&file, serde_json::to_string(&timing)?)?;
        }
        Ok(())
    }

    /// Mean measured seconds per stage kind.
    fn mean_timings(&self) -> HashMap<String, f64> {
        let mut sums: HashMap<String, (f64, usize)> = HashMap::new();
        let entries = std::fs::read_dir(self.dir.join("timings"))
            .into_iter()
            .flatten();
        for entry in entries.flatten() {
            let t = std::fs::read_to_string(entry.path())
                .ok()
                .and_then(|t| serde_json::from_str::<Timing>(&t).ok());
            if let Some(t) = t {
                let s = sums.entry(t.kind).or_default();
                s.0 += t.secs;
                s.1 += 1;
            }
        }
        sums.into_iter()
            .map(|(k, (s, n))| (k, s / n as f64))
            .collect()
    }

    /// The remaining time from the measured stage times: `Ok(secs)`, or `Err(kinds)` naming the stage
    /// kinds still to run that have no measured time yet.
    fn eta(&self) -> Result<f64, Vec<&'static str>> {
        let means = self.mean_timings();
        let mut secs = 0.0;
        let mut unknown = Vec::new();
        for kind in StageKind::ALL {
            let pending = self
                .stages(kind)
                .into_iter()
                .filter(|&i| !self.cells[i].stage_done(kind))
                .count();
            if pending == 0 {
                continue;
            }
            match means.get(kind.name()) {
                Some(m) => {
                    let parallel = if matches!(kind, StageKind::Agent | StageKind::Eval) {
                        self.parallel_agents.max(1)
                    } else {
                        1
                    };
                    secs += m * pending.div_ceil(parallel) as f64;
                }
                None => unknown.push(kind.name()),
            }
        }
        if unknown.is_empty() {
            Ok(secs)
        } else {
            Err(unknown)
        }
    }

    /// Each cell's state: `done`, `failed`, `running <stage>` (its stage folder is locked by a
    /// process, or `running` names it) or `pending <stage>`.
    fn cell_state(&self, cell: &Cell, running: &HashSet<String>) -> CellState {
        let Some(next) = cell.next_stage() else {
            return CellState::Done;
        };
        let locked = cell
            .stage_dir(next)
            .is_some_and(|d| lodac_log::run_dir::held_by(d).is_some());
        if running.contains(&cell.id()) || locked {
            CellState::Running(next)
        } else if self.failure(cell).is_some() {
            CellState::Failed
        } else {
            CellState::Pending(next)
        }
    }

    /// The status table: one row per (reward, dataset, seed), one column per algorithm, then the
    /// counts and the ETA.
    pub fn status_table(&self, running: &HashSet<String>) -> String {
        let spec = &self.file.experiment;
        let mut out = String::new();
        let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
        let width = spec
            .algos
            .iter()
            .map(String::len)
            .max()
            .unwrap_or(0)
            .max(18);
        let _ = write!(out, "  {:<32}", "reward/dataset/seed");
        for a in &spec.algos {
            let _ = write!(out, " {a:<width$}");
        }
        out.push('\n');
        for row in self.cells.chunks(spec.algos.len()) {
            let c = &row[0];
            let _ = write!(
                out,
                "  {:<32}",
                format!("{}/{}/seed{}", c.reward, c.dataset, c.seed)
            );
            for cell in row {
                let state = self.cell_state(cell, running);
                *counts.entry(state.word()).or_default() += 1;
                let _ = write!(out, " {:<width$}", state.to_string());
            }
            out.push('\n');
        }
        let mut summary: Vec<String> = ["done", "running", "pending", "failed"]
            .iter()
            .map(|w| format!("{} {w}", counts.get(w).copied().unwrap_or(0)))
            .collect();
        let waiting = self.unmade_cells().count();
        if waiting > 0 {
            summary.push(format!("{waiting} waiting for a dataset"));
        }
        let eta = match self.eta() {
            Ok(s) if s <= 0.0 => "nothing left".to_string(),
            Ok(s) => format!(
                "ETA {} (from the stage times measured so far)",
                human_secs(s)
            ),
            Err(kinds) => format!(
                "ETA unknown until one stage of each kind has run here (not yet: {})",
                kinds.join(", ")
            ),
        };
        format!(
            "experiment {} ({} cells: {}); {eta}\n{out}",
            spec.name,
            self.cells.len() + waiting,
            summary.join(", ")
        )
    }
}

/// One stage's measured time, `timings/{kind}-{folder}.json`.
#[derive(Debug, Serialize, Deserialize)]
struct Timing {
    kind: String,
    secs: f64,
}

/// A cell's state in the status table.
#[derive(Debug, Clone, Copy, PartialEq)]
enum CellState {
    Done,
    Failed,
    Running(StageKind),
    Pending(StageKind),
}

impl CellState {
    fn word(self) -> &'static str {
        match self {
            CellState::Done => "done",
            CellState::Failed => "failed",
            CellState::Running(_) => "running",
            CellState::Pending(_) => "pending",
        }
    }
}

impl std::fmt::Display for CellState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CellState::Done | CellState::Failed => f.write_str(self.word()),
            CellState::Running(k) | CellState::Pending(k) => {
                write!(f, "{} {}", self.word(), k.name())
            }
        }
    }
}

/// `2 h 05 min`, `12 min`, `40 s`.
fn human_secs(s: f64) -> String {
    let s = s.round() as u64;
    match s {
        0..=99 => format!("{s} s"),
        100..=5999 => format!("{} min", (s + 30) / 60),
        _ => format!("{} h {:02} min", s / 3600, (s % 3600 + 30) / 60),
    }
}

/// Run `lodac experiment`.
pub fn run(command: ExperimentCommand) -> anyhow::Result<()> {
    match command {
        ExperimentCommand::Run(args) => run_command(&args),
        ExperimentCommand::Status(args) => {
            let exp = Experiment::load_partial(&args.file)?;
            out!("{}", exp.status_table(&HashSet::new()));
            for (row, dir) in &exp.unmade {
                outln!(
                    "waiting for its dataset: {row} ({} has no manifest.json yet)",
                    dir.display()
                );
            }
            for cell in &exp.cells {
                if let Some(e) = exp.failure(cell) {
                    outln!("failed {}: {e}", cell.id());
                }
            }
            Ok(())
        }
        ExperimentCommand::Report(args) => report(&args),
        ExperimentCommand::Submit(args) => submit(&args),
    }
}

/// `lodac experiment run`: everything here, or one stage (`--stage`, `--index`).
fn run_command(args: &RunArgs) -> anyhow::Result<()> {
    let exp = Experiment::load(&args.file)?;
    if let Some(kind) = args.stage {
        let stages = exp.stages(kind);
        let chosen: Vec<usize> = match args.index {
            Some(i) => vec![*stages.get(i).with_context(|| {
                format!(
                    "--stage {} --index {i}: the experiment has {} {} stage(s)",
                    kind.name(),
                    stages.len(),
                    kind.name()
                )
            })?],
            None => stages,
        };
        return run_stages(&exp, kind, &chosen);
    }
    run_all(&exp)
}

/// Run the stages of `kind` of the cells `chosen` (one per stage), checking that each one's
/// prerequisites are finished, recording failures against every cell the stage serves.
fn run_stages(exp: &Experiment, kind: StageKind, chosen: &[usize]) -> anyhow::Result<()> {
    let mut failed = 0;
    for &i in chosen {
        let cell = &exp.cells[i];
        let served: Vec<&Cell> = exp
            .cells
            .iter()
            .filter(|c| c.stage_dir(kind) == cell.stage_dir(kind))
            .collect();
        let result = StageKind::ALL
            .iter()
            .take_while(|&&k| k != kind)
            .find(|&&k| !cell.stage_done(k))
            .map_or(Ok(()), |&k| {
                Err(anyhow::anyhow!(
                    "cell {}: its {} stage is not finished (submit's dependencies run it first)",
                    cell.id(),
                    k.name()
                ))
            })
            .and_then(|()| exp.run_timed(cell, kind));
        match result {
            Ok(()) => {
                if kind == StageKind::Eval {
                    exp.clear_failure(cell);
                }
            }
            Err(e) => {
                failed += 1;
                eprintln!(
                    "[experiment] {} stage of {} failed: {e:#}",
                    kind.name(),
                    cell.id()
                );
                let e = e.context(format!("{} stage", kind.name()));
                for c in served {
                    exp.record_failure(c, &e)?;
                }
            }
        }
    }
    anyhow::ensure!(failed == 0, "{failed} {} stage(s) failed", kind.name());
    Ok(())
}

/// Run every cell here: per world model (in grid order) its behaviour, dataset and world-model stages,
/// then its cells' agents and evaluations, `pipeline.parallel_agents` at a time. A failed stage fails
/// the cells that need it, not the others; failures are listed at the end.
fn run_all(exp: &Experiment) -> anyhow::Result<()> {
    std::fs::create_dir_all(&exp.dir).with_context(|| format!("creating {}", exp.dir.display()))?;
    let running: Mutex<HashSet<String>> = Mutex::new(HashSet::new());
    let print_status = || {
        let running = running.lock().map(|r| r.clone()).unwrap_or_default();
        outln!("\n{}", exp.status_table(&running));
    };
    print_status();
    // Stages that failed in this invocation are not retried by the next cell that needs them.
    let mut failed_stages: HashMap<PathBuf, String> = HashMap::new();
    let started = Instant::now();
    for &first in &exp.stages(StageKind::WorldModel) {
        let wm_dir = exp.cells[first].plan.world_model.dir.clone();
        let group: Vec<&Cell> = exp
            .cells
            .iter()
            .filter(|c| c.plan.world_model.dir == wm_dir && c.next_stage().is_some())
            .collect();
        let Some(lead) = group.first() else { continue };
        let mut prepared = Ok(());
        if let Ok(mut r) = running.lock() {
            r.extend(group.iter().map(|c| c.id()));
        }
        for kind in [
            StageKind::Behaviour,
            StageKind::Dataset,
            StageKind::WorldModel,
        ] {
            let Some(dir) = lead.stage_dir(kind).map(Path::to_path_buf) else {
                continue;
            };
            if let Some(e) = failed_stages.get(&dir) {
                prepared = Err(anyhow::anyhow!("{e}"));
                break;
            }
            if let Err(e) = exp.run_timed(lead, kind) {
                let e = e.context(format!("{} stage", kind.name()));
                failed_stages.insert(dir, format!("{e:#}"));
                prepared = Err(e);
                break;
            }
        }
        if let Ok(mut r) = running.lock() {
            r.clear();
        }
        if let Err(e) = prepared {
            eprintln!("[experiment] {e:#}");
            for c in &group {
                exp.record_failure(c, &e)?;
            }
            print_status();
            continue;
        }
        let outcomes = in_parallel(group.len(), exp.parallel_agents, false, |j| {
            let cell = group[j];
            if let Ok(mut r) = running.lock() {
                r.insert(cell.id());
            }
            let result = exp
                .run_timed(cell, StageKind::Agent)
                .and_then(|()| exp.run_timed(cell, StageKind::Eval));
            if let Ok(mut r) = running.lock() {
                r.remove(&cell.id());
            }
            match &result {
                Ok(()) => exp.clear_failure(cell),
                Err(e) => {
                    eprintln!("[experiment] cell {} failed: {e:#}", cell.id());
                    exp.record_failure(cell, e)?;
                }
            }
            print_status();
            result
        });
        drop(outcomes);
    }
    outln!(
        "\nexperiment {} finished this run in {}",
        exp.file.experiment.name,
        human_secs(started.elapsed().as_secs_f64())
    );
    let failures: Vec<String> = exp
        .cells
        .iter()
        .filter_map(|c| exp.failure(c).map(|e| format!("  {}: {e}", c.id())))
        .collect();
    anyhow::ensure!(
        failures.is_empty(),
        "{} of {} cells failed (the others are done; fix the cause and rerun to retry them):\n{}",
        failures.len(),
        exp.cells.len(),
        failures.join("\n")
    );
    Ok(())
}

/// The finished cells' results, and the ids of the cells not finished.
fn cell_results(exp: &Experiment) -> anyhow::Result<(Vec<CellResult>, Vec<String>)> {
    let mut results = Vec::new();
    let mut missing = Vec::new();
    for cell in &exp.cells {
        if !cell.plan.eval_done(0) {
            missing.push(cell.id());
            continue;
        }
        let report = cell.plan.eval_report(0)?;
        let r = report
            .results
            .iter()
            .find(|r| r.reward == cell.reward)
            .with_context(|| {
                format!(
                    "{}: no {} results in {}",
                    cell.id(),
                    cell.reward,
                    cell.plan.agents[0].1.dir.join("eval/report.json").display()
                )
            })?;
        results.push(CellResult {
            reward: cell.reward.clone(),
            dataset: cell.dataset.clone(),
            algo: cell.algo.clone(),
            seed: cell.seed,
            episodes: r.summary.episodes,
            mean: r.summary.mean,
            cvar_0_7: r.summary.cvar_0_7,
            normalized_mean: r.summary.normalized_mean,
            normalized_cvar_0_7: r.summary.normalized_cvar_0_7,
            returns: r.returns.clone(),
        });
    }
    missing.extend(exp.unmade_cells());
    Ok((results, missing))
}

/// The paper's numbers for this experiment's task, if its file names some.
fn paper_numbers(exp: &Experiment) -> anyhow::Result<Option<PaperNumbers>> {
    let Some(rel) = &exp.file.experiment.paper_numbers else {
        return Ok(None);
    };
    let path = exp.path.parent().unwrap_or(Path::new(".")).join(rel);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("experiment.paper_numbers: reading {}", path.display()))?;
    let numbers: PaperNumbers =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok((numbers.task == exp.file.experiment.task).then_some(numbers))
}

/// The report's Markdown: Tables 1-4 and the missing cells.
fn report_markdown(
    exp: &Experiment,
    results: &[CellResult],
    aggregates: &[grid::Aggregate],
    missing: &[String],
    paper: Option<&PaperNumbers>,
) -> (String, String) {
    let spec = &exp.file.experiment;
    let mut md = format!(
        "# Experiment `{}`: {} on {}, preset `{}`\n\n{} of {} cells finished.{}\n\n",
        spec.name,
        spec.algos.join(", "),
        spec.task,
        spec.preset,
        results.len(),
        exp.cells.len(),
        match paper {
            Some(p) => format!(" The paper's numbers: {}.", p.source),
            None => " The paper has no numbers for this task.".into(),
        }
    );
    let mut tex = String::new();
    // Table 1 (stochastic) before 2 (deterministic), then 3 (deterministic) before 4 (stochastic).
    let mut tables = Vec::new();
    for reward in ["stochastic", "deterministic"] {
        if spec.rewards.iter().any(|r| r == reward) {
            tables.push(grid::normalized_table(
                reward,
                &spec.datasets,
                &spec.algos,
                aggregates,
                paper,
            ));
        }
    }
    for reward in ["deterministic", "stochastic"] {
        if spec.rewards.iter().any(|r| r == reward) {
            tables.push(grid::raw_table(
                reward,
                &spec.datasets,
                &spec.algos,
                &spec.seeds,
                results,
                paper,
            ));
        }
    }
    for t in &tables {
        md += &t.markdown();
        md += "\n";
        tex += &t.latex();
        tex += "\n";
    }
    if !missing.is_empty() {
        md += &format!(
            "Missing cells ({}): {}\n",
            missing.len(),
            missing.join(", ")
        );
    }
    (md, tex)
}

/// `lodac experiment report`.
fn report(args: &ReportArgs) -> anyhow::Result<()> {
    let exp = Experiment::load_partial(&args.file)?;
    let out = args.out.clone().unwrap_or_else(|| exp.dir.join("report"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let (results, missing) = cell_results(&exp)?;
    let paper = paper_numbers(&exp)?;
    let mut rng = lodac_core::seed::SeedTree::new(0)
        .child("report/bootstrap")
        .rng();
    let aggregates = grid::aggregate(&results, &mut rng)?;
    let (md, tex) = report_markdown(&exp, &results, &aggregates, &missing, paper.as_ref());
    let write =
        |name: &str, text: &str| -> anyhow::Result<()> { write_file(&out.join(name), text) };
    write("tables.md", &md)?;
    write("tables.tex", &tex)?;
    write(
        "aggregates.csv",
        &grid::aggregates_csv(&aggregates, paper.as_ref()),
    )?;
    write("cells.csv", &grid::cells_csv(&results))?;
    write(
        "report.json",
        &serde_json::to_string_pretty(&serde_json::json!({
            "experiment": exp.file.experiment.name, "cells": results, "aggregates": aggregates,
            "missing": missing,
        }))?,
    )?;
    if !aggregates.is_empty() {
        let spec = &exp.file.experiment;
        let mut iqm = Vec::new();
        let mut hist = Vec::new();
        for reward in &spec.rewards {
            for dataset in &spec.datasets {
                let groups: Vec<&grid::Aggregate> = aggregates
                    .iter()
                    .filter(|g| &g.reward == reward && &g.dataset == dataset)
                    .collect();
                if groups.is_empty() {
                    continue;
                }
                let title = format!("{reward} / {dataset}");
                iqm.push(lodac_eval::plot::Panel {
                    title: title.clone(),
                    rows: groups
                        .iter()
                        .map(|g| {
                            (
                                g.algo.clone(),
                                (g.mean.estimate, g.mean.lower, g.mean.upper),
                            )
                        })
                        .collect(),
                });
                hist.push(lodac_eval::plot::Panel {
                    title,
                    rows: spec
                        .algos
                        .iter()
                        .map(|a| {
                            let pooled = results
                                .iter()
                                .filter(|c| {
                                    &c.reward == reward && &c.dataset == dataset && &c.algo == a
                                })
                                .flat_map(|c| c.returns.iter().copied())
                                .collect();
                            (a.clone(), pooled)
                        })
                        .collect(),
                });
            }
        }
        let label = if aggregates.iter().all(|g| g.normalized) {
            "IQM of the normalized mean return (95% CI)"
        } else {
            "IQM of the mean return (95% CI)"
        };
        lodac_eval::plot::intervals_png(&out.join("iqm.png"), label, &iqm)?;
        lodac_eval::plot::histograms_png(
            &out.join("returns.png"),
            "return (pooled over seeds)",
            &hist,
            30,
        )?;
    }
    out!("{md}");
    outln!(
        "\nreport: {} (tables.md, tables.tex, aggregates.csv, cells.csv, report.json{})",
        out.display(),
        if aggregates.is_empty() {
            ""
        } else {
            ", iqm.png, returns.png"
        }
    );
    Ok(())
}

/// Quote `s` for a POSIX shell.
fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// `lodac experiment submit --slurm`: one sbatch array per stage kind that has stages, each task
/// running `lodac experiment run FILE --stage KIND --index $SLURM_ARRAY_TASK_ID`, each array after the
/// one before (`afterany`: a failed task fails only the cells that need it, which the next stage's
/// tasks then report). Tasks are requeueable; a requeued task resumes from its stage's checkpoint.
fn submit(args: &SubmitArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.slurm,
        "experiment submit needs a scheduler: --slurm (the only one so far)"
    );
    let exp = Experiment::load(&args.file)?;
    let slurm = &exp.file.slurm;
    let exe = std::env::current_exe().context("finding the lodac binary")?;
    let file = std::fs::canonicalize(&exp.path)
        .with_context(|| format!("resolving {}", exp.path.display()))?;
    let cwd = std::env::current_dir().context("reading the working directory")?;
    let script_dir = exp.dir.join("slurm");
    let partition = args.partition.clone().or(slurm.partition.clone());
    let time = args.time.clone().or(slurm.time.clone());
    let cpus = args.cpus.or(slurm.cpus_per_task);
    let gpus = args.gpus.or(slurm.gpus);
    let mut scripts = Vec::new();
    for kind in StageKind::ALL {
        let n = exp.stages(kind).len();
        if n == 0 {
            continue;
        }
        let name = kind.name();
        let mut s = format!(
            "#!/bin/bash\n#SBATCH --job-name=lodac-{}-{name}\n#SBATCH --array=0-{}\n#SBATCH --requeue\n#SBATCH --open-mode=append\n#SBATCH --output={}/%x-%a.out\n",
            exp.file.experiment.name,
            n - 1,
            script_dir.join("logs").display()
        );
        if let Some(p) = &partition {
            s += &format!("#SBATCH --partition={p}\n");
        }
        if let Some(t) = &time {
            s += &format!("#SBATCH --time={t}\n");
        }
        if let Some(c) = cpus {
            s += &format!("#SBATCH --cpus-per-task={c}\n");
        }
        if let Some(g) = gpus.filter(|&g| g > 0) {
            s += &format!("#SBATCH --gres=gpu:{g}\n");
        }
        for line in &slurm.extra {
            s += line;
            s += "\n";
        }
        s += &format!(
            "set -euo pipefail\ncd {}\nexec {} experiment run {} --stage {name} --index \"$SLURM_ARRAY_TASK_ID\"\n",
            shell_quote(&cwd.to_string_lossy()),
            shell_quote(&exe.to_string_lossy()),
            shell_quote(&file.to_string_lossy()),
        );
        scripts.push((kind, format!("{name}.sbatch"), s));
    }
    if args.dry_run {
        for (_, name, s) in &scripts {
            outln!("# {}\n{s}", script_dir.join(name).display());
        }
        return Ok(());
    }
    std::fs::create_dir_all(script_dir.join("logs"))
        .with_context(|| format!("creating {}", script_dir.display()))?;
    let mut previous: Option<String> = None;
    for (kind, name, s) in &scripts {
        let path = script_dir.join(name);
        write_file(&path, s)?;
        let mut cmd = std::process::Command::new("sbatch");
        cmd.arg("--parsable");
        if let Some(id) = &previous {
            cmd.arg(format!("--dependency=afterany:{id}"));
        }
        cmd.arg(&path);
        let output = cmd
            .output()
            .context("running sbatch (is Slurm installed and on PATH?)")?;
        anyhow::ensure!(
            output.status.success(),
            "sbatch {}: {}",
            path.display(),
            String::from_utf8_lossy(&output.stderr).trim()
        );
        let id = String::from_utf8_lossy(&output.stdout)
            .trim()
            .split(';')
            .next()
            .unwrap_or_default()
            .to_string();
        outln!(
            "submitted {} stages: job {id} ({})",
            kind.name(),
            path.display()
        );
        previous = Some(id);
    }
    outln!(
        "follow with `lodac experiment status {}`; report with `lodac experiment report {}`",
        exp.path.display(),
        exp.path.display()
    );
    Ok(())
}
