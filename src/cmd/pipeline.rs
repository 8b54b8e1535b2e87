//! `lodac pipeline` and `lodac quickstart`: behaviour policy -> dataset -> world model -> agent ->
//! evaluation in one command.
//!
//! Every stage's run directory is named by a content address: the SHA-256 of the configuration that
//! stage reads plus the address of the stage before it (`{runs_dir}/pipeline/{stage}-{hash12}`). A
//! finished stage (marked by `done.json`, or the dataset's `manifest.json`) is reused by any later
//! pipeline that needs the same thing; an interrupted one is resumed from its last checkpoint. So
//! `lodac pipeline --algo lompo` after `--algo lodac` trains only the new agent.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use lodac_log::run_dir::RunDirError;
use serde::Serialize;

use crate::cli::{ConfigArgs, RunArgs};
use crate::cmd::agent::Algo;
use crate::cmd::eval::{EvalArgs, EvalReport, cell};
use crate::config::{LodacConfig, resolve_args};
use lodac_algos::datasets::{Behaviour, GeneratorPolicy, MakeDatasetOptions, ReplayPart, SacKind};

/// Which dataset the pipeline makes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
pub enum PipelineDataset {
    /// The final SAC policy's episodes.
    Expert,
    /// The SAC checkpoint at about half the expert's return.
    Medium,
    /// The SAC run's training episodes, re-rendered.
    #[value(name = "expert_replay")]
    ExpertReplay,
    /// A uniformly random policy (no behaviour training).
    Random,
    /// The task's scripted policy (no behaviour training).
    Scripted,
    /// The task's scripted variants with action noise, e.g. point_mass_risky's risky and safe paths
    /// (no behaviour training).
    Mixed,
}

impl PipelineDataset {
    fn name(self) -> &'static str {
        match self {
            PipelineDataset::Expert => "expert",
            PipelineDataset::Medium => "medium",
            PipelineDataset::ExpertReplay => "expert_replay",
            PipelineDataset::Random => "random",
            PipelineDataset::Scripted => "scripted",
            PipelineDataset::Mixed => "mixed",
        }
    }

    fn needs_behaviour(self) -> bool {
        !matches!(
            self,
            PipelineDataset::Random | PipelineDataset::Scripted | PipelineDataset::Mixed
        )
    }
}

/// Arguments of `lodac pipeline`.
#[derive(Debug, Args)]
pub struct PipelineArgs {
    /// Task (see `lodac env list`).
    #[arg(long)]
    pub task: String,
    /// Which dataset.
    #[arg(long, value_enum, default_value_t = PipelineDataset::Expert)]
    pub dataset: PipelineDataset,
    /// Which algorithms (repeatable or comma-separated); all share the stages before the agent.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "lodac")]
    pub algo: Vec<Algo>,
    /// Use the deterministic reward in the dataset (default: the stochastic reward of App. B, as the
    /// paper's stochastic experiments).
    #[arg(long)]
    pub deterministic: bool,
    /// SAC datasets (expert, medium): act with the behaviour policy's deterministic tanh(mean) instead
    /// of sampling its actions (the default; see `lodac dataset make --deterministic-actions`).
    #[arg(long)]
    pub deterministic_actions: bool,
    /// Use this finished SAC run (`lodac behaviour train`) as the behaviour policy instead of training
    /// one; the later stages are addressed by its `checkpoints/policies.json`. Only with the SAC
    /// datasets (expert, medium, expert_replay).
    #[arg(long, value_name = "SAC_RUN_DIR", conflicts_with = "dataset_dir")]
    pub behaviour_run: Option<PathBuf>,
    /// Use this existing dataset folder (`lodac dataset make`, or a V-D4RL folder) instead of making
    /// one: no behaviour or dataset stage. The world model and agents are addressed by the folder's
    /// episode files (their bytes), so the same data reuses the same stages wherever it lies.
    #[arg(long, value_name = "DIR")]
    pub dataset_dir: Option<PathBuf>,
    /// Stop after this stage (e.g. `world-model`, to probe the model before training agents in it); a
    /// later run without it continues from there.
    #[arg(long, value_enum, value_name = "STAGE")]
    pub until: Option<UntilStage>,
    /// Also write the stage table and the evaluation reports to this JSON file (for scripts: which
    /// folder each stage is in).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Print every stage's folder and whether it is finished, then stop: nothing runs and no folder
    /// is made.
    #[arg(long)]
    pub plan: bool,
    /// Configuration layers (every section; `[pipeline]` sets the stage sizes).
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// The last stage `lodac pipeline --until` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum UntilStage {
    /// The behaviour policy.
    Behaviour,
    /// The dataset.
    Dataset,
    /// The world model.
    WorldModel,
}

/// One stage's run directory and whether this invocation reused it.
#[derive(Clone, Debug, Serialize)]
pub struct StageRecord {
    /// `behaviour`, `dataset`, `world_model`, `agent:{algo}`, `eval:{algo}`.
    pub stage: String,
    /// Its folder.
    pub dir: PathBuf,
    /// Finished before this invocation.
    pub reused: bool,
    /// Seconds this invocation spent on it.
    pub secs: f64,
}

/// What a pipeline produced.
#[derive(Clone, Debug, Serialize)]
pub struct PipelineResult {
    /// Every stage, in order.
    pub stages: Vec<StageRecord>,
    /// Each algorithm's evaluation.
    pub reports: Vec<EvalReport>,
}

/// Add the task's revision to a dataset stage's key, from its second revision on (left out at 1 so
/// that the addresses of stages made before revisions existed stay valid): a changed task gets new
/// datasets, and so new world models and agents.
fn add_task_revision(key: &mut serde_json::Value, task: &str) -> anyhow::Result<()> {
    let revision = lodac_envs::task_info(task)?.revision;
    if revision > 1 {
        key["task_revision"] = revision.into();
    }
    Ok(())
}

/// `sha256(json(parts))[..12]`.
fn address(parts: &serde_json::Value) -> String {
    lodac_core::fs::sha256_hex(parts.to_string())[..12].to_string()
}

fn run_args(dir: &Path) -> RunArgs {
    RunArgs {
        run_dir: Some(dir.to_path_buf()),
        name: None,
        resume: dir.join("config.toml").is_file(),
        force: false,
    }
}

/// One stage of a plan: the content key it is addressed by (what it reads) and its folder.
#[derive(Clone, Debug)]
pub struct PlannedStage {
    /// The JSON whose SHA-256 names the folder.
    pub key: serde_json::Value,
    /// Its folder.
    pub dir: PathBuf,
}

/// Where a plan's behaviour policy comes from.
#[derive(Clone, Debug)]
pub enum BehaviourSource {
    /// The dataset needs no behaviour policy (random, scripted, mixed), or is given (`--dataset-dir`).
    None,
    /// Given by `--behaviour-run`.
    Given(PlannedStage),
    /// Trained by this pipeline.
    Trained(PlannedStage),
}

/// Every stage of a pipeline, addressed before anything runs or any folder is made: a bad input
/// (an unknown task, a missing `--behaviour-run`, a bad configuration key) fails here. `lodac
/// experiment` plans every cell this way, so that it can run, share and report stages without
/// running the pipeline itself.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The task.
    pub task: String,
    /// The configuration layers as given (without the task).
    pub user_layers: ConfigArgs,
    /// The resolved configuration.
    pub config: LodacConfig,
    /// The behaviour policy.
    pub behaviour: BehaviourSource,
    /// The dataset, and whether it is given (`--dataset-dir`) rather than made.
    pub dataset: PlannedStage,
    /// The dataset is given (`--dataset-dir`): not made here.
    pub dataset_given: bool,
    /// The dataset kind made (ignored when given).
    pub dataset_kind: PipelineDataset,
    /// `--deterministic-actions`.
    pub deterministic_actions: bool,
    /// The stochastic reward of App. B in the dataset.
    pub stochastic: bool,
    /// The world model.
    pub world_model: PlannedStage,
    /// Each agent, in `--algo` order.
    pub agents: Vec<(Algo, PlannedStage)>,
}

/// Address every stage of `args` (see [`Plan`]).
pub fn plan(args: &PipelineArgs) -> anyhow::Result<Plan> {
    // An unknown `--task` is named as typed, before the configuration (which would name the
    // `env.task` layer added here) and anything else.
    lodac_envs::task_info(&args.task)?;
    let layers = with_task(&args.config, &args.task);
    let config: LodacConfig = resolve_args(&layers)?.value;
    // A device this build or machine lacks is an error before any stage starts.
    crate::config::device_of(&config)?;
    let root = PathBuf::from(&config.run.runs_dir).join("pipeline");
    let p = &config.pipeline;
    let seed = config.run.seed;
    let stochastic = !args.deterministic;

    let (behaviour, dataset, dataset_given) = match &args.dataset_dir {
        Some(dir) => (
            BehaviourSource::None,
            PlannedStage {
                key: given_dataset_key(dir, &args.task)?,
                dir: dir.clone(),
            },
            true,
        ),
        None => {
            // 1. Behaviour policy (SAC on states), trained here or given by --behaviour-run.
            let behaviour = match &args.behaviour_run {
                Some(dir) => {
                    anyhow::ensure!(
                        args.dataset.needs_behaviour(),
                        "--behaviour-run is only for the SAC datasets (expert, medium, expert_replay), not {}",
                        args.dataset.name()
                    );
                    let index = dir.join("checkpoints/policies.json");
                    let hash = lodac_core::fs::sha256_file(&index).with_context(|| {
                        format!(
                            "--behaviour-run {}: no {} (is it a finished `lodac behaviour train` run?)",
                            dir.display(),
                            index.display()
                        )
                    })?;
                    let key = serde_json::json!({
                        "stage": "behaviour", "task": args.task, "policies_json_sha256": hash,
                    });
                    BehaviourSource::Given(PlannedStage {
                        key,
                        dir: dir.clone(),
                    })
                }
                None => {
                    let key = serde_json::json!({
                        "stage": "behaviour", "task": args.task, "env": config.env, "sac": config.sac,
                        "steps": p.behaviour_steps, "seed": seed,
                    });
                    let dir = root.join(format!("behaviour-{}-{}", args.task, address(&key)));
                    let stage = PlannedStage { key, dir };
                    if args.dataset.needs_behaviour() {
                        BehaviourSource::Trained(stage)
                    } else {
                        // Not run, but its key still names the dataset's (as `null`).
                        BehaviourSource::None
                    }
                }
            };
            // 2. Dataset.
            let behaviour_address = match &behaviour {
                BehaviourSource::Given(s) | BehaviourSource::Trained(s) => Some(address(&s.key)),
                BehaviourSource::None => None,
            };
            let mut dataset_key = serde_json::json!({
                "stage": "dataset", "behaviour": behaviour_address,
                "kind": args.dataset.name(), "transitions": p.dataset_transitions, "stochastic": stochastic,
                "reference_episodes": p.reference_episodes, "env": config.env, "seed": seed,
            });
            add_task_revision(&mut dataset_key, &args.task)?;
            // Sampled behaviour actions became the default after the first walker datasets, which
            // acted with tanh(mean): those keep their address (no key), sampled ones get a new one.
            let sampled_actions = matches!(
                args.dataset,
                PipelineDataset::Expert | PipelineDataset::Medium
            ) && !args.deterministic_actions;
            if sampled_actions {
                dataset_key["actions"] = "sampled".into();
            }
            let dir = root.join(format!(
                "dataset-{}-{}{}-{}",
                args.task,
                args.dataset.name(),
                if stochastic { "-stochastic" } else { "" },
                address(&dataset_key)
            ));
            (
                behaviour,
                PlannedStage {
                    key: dataset_key,
                    dir,
                },
                false,
            )
        }
    };

    // 3. World model.
    let wm_key = serde_json::json!({
        "stage": "world_model", "dataset": address(&dataset.key), "world_model": config.world_model,
        "seed": seed,
    });
    let world_model = PlannedStage {
        dir: root.join(format!("world-model-{}", address(&wm_key))),
        key: wm_key,
    };

    // 4. Agents.
    let mut agents = Vec::new();
    for &algo in &args.algo {
        let key = serde_json::json!({
            "stage": "agent", "world_model": address(&world_model.key), "algo": algo.name(),
            "agent": config.agent, "algorithm": crate::cmd::agent::algo_configs(&config).settings_json(algo)?,
            "seed": seed,
        });
        let dir = root.join(format!("agent-{}-{}", algo.name(), address(&key)));
        agents.push((algo, PlannedStage { key, dir }));
    }
    Ok(Plan {
        task: args.task.clone(),
        user_layers: args.config.clone(),
        config,
        behaviour,
        dataset,
        dataset_given,
        dataset_kind: args.dataset,
        deterministic_actions: args.deterministic_actions,
        stochastic,
        world_model,
        agents,
    })
}

/// `layers` with `env.task` set to `task` (last, so it wins).
fn with_task(layers: &ConfigArgs, task: &str) -> ConfigArgs {
    let mut layers = layers.clone();
    layers.set.push(format!("env.task={task}"));
    layers
}

/// How often a pipeline waiting for another process's stage looks again.
const WAIT_POLL: std::time::Duration = std::time::Duration::from_secs(1);

/// The run-directory error behind `error`, if there is one.
fn run_dir_error(error: &anyhow::Error) -> Option<&RunDirError> {
    error.chain().find_map(|c| c.downcast_ref())
}

/// How a finished stage shows in its folder.
#[derive(Clone, Copy, Debug)]
enum Finished {
    /// `done.json` exists. The folder is addressed by the stage's key, so whatever `done.json` it
    /// holds was written for that key.
    DoneFile,
    /// `done.json` holds the key and this file exists: a folder that is not addressed by the key
    /// (an agent's `eval/`, whose key is the episodes and seed).
    DoneKeyAnd(&'static str),
    /// This file exists: the work's own last atomic write (a dataset's `manifest.json`), no
    /// `done.json`.
    File(&'static str),
}

/// One stage as the pipeline runs it: its name, folder and key, and how it is known to be finished.
/// [`Stage::run`] reuses it when finished, waits while another process makes it, runs the work
/// otherwise, marks it done and returns its record.
struct Stage {
    /// `behaviour`, `dataset`, `world_model`, `agent:NAME`, `eval:NAME`.
    name: String,
    /// Its folder.
    dir: PathBuf,
    /// What its `done.json` records.
    key: serde_json::Value,
    /// How a finished stage is recognised.
    finished: Finished,
}

impl Stage {
    /// The stage is finished.
    fn done(&self) -> bool {
        let done_json = self.dir.join("done.json");
        match self.finished {
            Finished::DoneFile => done_json.is_file(),
            Finished::DoneKeyAnd(file) => {
                self.dir.join(file).is_file()
                    && std::fs::read_to_string(&done_json).is_ok_and(|t| {
                        serde_json::from_str::<serde_json::Value>(&t).is_ok_and(|v| v == self.key)
                    })
            }
            Finished::File(file) => self.dir.join(file).is_file(),
        }
    }

    /// Reuse, wait for, or run the stage (`work`), then mark it done (`done.json` with the key, unless
    /// the work's own file marks it).
    fn run(&self, mut work: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<StageRecord> {
        let (name, dir) = (self.name.as_str(), self.dir.as_path());
        let started = Instant::now();
        let mut said = false;
        let mut wait = |pid: Option<u32>| {
            if !said {
                let by = pid.map_or(String::new(), |p| format!(" (pid {p})"));
                outln!(
                    "[pipeline] {name}: {} is being made by another process{by}; waiting for it",
                    dir.display()
                );
                said = true;
            }
            std::thread::sleep(WAIT_POLL);
        };
        let mut retried = false;
        // The claim: a lock held from before the work until `done.json` is written. The work's own
        // lock (its run directory's, or `eval/`'s) is released when the work returns, before the
        // stage is marked done; a second process that looked in that gap found the stage neither
        // held nor done and ran it again (`tests/it/pipeline.rs` caught it under load, session 19).
        let claim_dir = super::claim_dir(dir);
        let reused = loop {
            if self.done() {
                break true;
            }
            if let Some(pid) = lodac_log::run_dir::held_by(dir) {
                wait(Some(pid));
                continue;
            }
            let _claim = match lodac_log::run_dir::lock_folder(&claim_dir) {
                Ok(claim) => claim,
                Err(RunDirError::Locked(_, pid)) => {
                    wait(pid);
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            // Finished by the process whose claim we waited for.
            if self.done() {
                break true;
            }
            match work().and_then(|()| self.mark_done()) {
                Ok(()) => break false,
                // Taken between our look and our open: wait for that process instead.
                Err(e) if matches!(run_dir_error(&e), Some(RunDirError::Locked(..))) => wait(None),
                // Started by another process between our look and our open (its folder was empty
                // when this attempt chose a fresh run, and held files when it opened): look again,
                // once.
                Err(e)
                    if matches!(run_dir_error(&e), Some(RunDirError::NotEmpty(_))) && !retried =>
                {
                    retried = true;
                    wait(None);
                }
                Err(e) => return Err(e),
            }
        };
        Ok(StageRecord {
            stage: name.into(),
            dir: dir.to_path_buf(),
            reused,
            secs: started.elapsed().as_secs_f64(),
        })
    }

    /// Write `done.json` with the key, unless the work's own file marks the stage.
    fn mark_done(&self) -> anyhow::Result<()> {
        if let Finished::File(_) = self.finished {
            return Ok(());
        }
        let text = serde_json::to_string_pretty(&self.key)?;
        lodac_core::fs::atomic_write(self.dir.join("done.json"), text)
            .with_context(|| format!("marking {} done", self.dir.display()))
    }
}

impl Plan {
    /// The behaviour stage, if this plan trains its behaviour policy.
    fn behaviour_stage(&self) -> Option<Stage> {
        match &self.behaviour {
            BehaviourSource::Trained(s) => Some(Stage {
                name: "behaviour".into(),
                dir: s.dir.clone(),
                key: s.key.clone(),
                finished: Finished::DoneFile,
            }),
            BehaviourSource::None | BehaviourSource::Given(_) => None,
        }
    }

    /// The dataset stage (made here; a given dataset has none).
    fn dataset_stage(&self) -> Stage {
        Stage {
            name: "dataset".into(),
            dir: self.dataset.dir.clone(),
            key: self.dataset.key.clone(),
            finished: Finished::File("manifest.json"),
        }
    }

    fn world_model_stage(&self) -> Stage {
        Stage {
            name: "world_model".into(),
            dir: self.world_model.dir.clone(),
            key: self.world_model.key.clone(),
            finished: Finished::DoneFile,
        }
    }

    fn agent_stage(&self, i: usize) -> Stage {
        let (algo, agent) = &self.agents[i];
        Stage {
            name: format!("agent:{}", algo.name()),
            dir: agent.dir.clone(),
            key: agent.key.clone(),
            finished: Finished::DoneFile,
        }
    }

    /// Agent `i`'s evaluation: `eval/` in its folder, finished when `eval/done.json` records this
    /// plan's episodes and seed.
    fn eval_stage(&self, i: usize) -> Stage {
        let (algo, agent) = &self.agents[i];
        Stage {
            name: format!("eval:{}", algo.name()),
            dir: agent.dir.join("eval"),
            key: serde_json::json!({
                "episodes": self.config.pipeline.eval_episodes,
                "seed": self.config.run.seed,
            }),
            finished: Finished::DoneKeyAnd("report.json"),
        }
    }

    /// The behaviour stage is finished (or given, or not needed).
    pub fn behaviour_done(&self) -> bool {
        self.behaviour_stage().is_none_or(|s| s.done())
    }

    /// The dataset exists (made, or given).
    pub fn dataset_done(&self) -> bool {
        self.dataset_given || self.dataset_stage().done()
    }

    /// The world model is finished.
    pub fn world_model_done(&self) -> bool {
        self.world_model_stage().done()
    }

    /// Agent `i` is trained.
    pub fn agent_done(&self, i: usize) -> bool {
        self.agent_stage(i).done()
    }

    /// Agent `i` is evaluated with this plan's episodes and seed.
    pub fn eval_done(&self, i: usize) -> bool {
        self.eval_stage(i).done()
    }

    /// Stage 1: train the behaviour policy (if this plan trains one); its record, if it has one.
    pub fn run_behaviour(&self) -> anyhow::Result<Option<StageRecord>> {
        if let BehaviourSource::Given(s) = &self.behaviour {
            outln!("[pipeline] behaviour policy: {} (given)", s.dir.display());
            return Ok(Some(StageRecord {
                stage: "behaviour".into(),
                dir: s.dir.clone(),
                reused: true,
                secs: 0.0,
            }));
        }
        let Some(stage) = self.behaviour_stage() else {
            return Ok(None);
        };
        stage
            .run(|| {
                outln!("[pipeline] behaviour policy: {}", stage.dir.display());
                crate::cmd::behaviour::train_command(crate::cmd::behaviour::TrainArgs {
                    task: self.task.clone(),
                    steps: self.config.pipeline.behaviour_steps,
                    run: run_args(&stage.dir),
                    config: self.user_layers.clone(),
                })
            })
            .map(Some)
    }

    /// Stage 2: make the dataset (unless given or made).
    pub fn run_dataset(&self) -> anyhow::Result<StageRecord> {
        if self.dataset_given {
            outln!("[pipeline] dataset: {} (given)", self.dataset.dir.display());
            return Ok(StageRecord {
                stage: "dataset".into(),
                dir: self.dataset.dir.clone(),
                reused: true,
                secs: 0.0,
            });
        }
        let dir = &self.dataset.dir;
        self.dataset_stage().run(|| {
            outln!("[pipeline] dataset: {}", dir.display());
            let behaviour = match (self.dataset_kind, &self.behaviour) {
                (PipelineDataset::Random, _) => Behaviour::Policy(GeneratorPolicy::Random),
                (PipelineDataset::Scripted, _) => Behaviour::Policy(GeneratorPolicy::Scripted),
                (PipelineDataset::Mixed, _) => Behaviour::Policy(GeneratorPolicy::Mixed),
                (kind, BehaviourSource::Given(s) | BehaviourSource::Trained(s)) => Behaviour::Sac {
                    kind: match kind {
                        PipelineDataset::Medium => SacKind::Medium,
                        PipelineDataset::ExpertReplay => SacKind::ExpertReplay,
                        _ => SacKind::Expert,
                    },
                    run_dir: s.dir.clone(),
                },
                (kind, BehaviourSource::None) => {
                    anyhow::bail!("the {} dataset needs a behaviour policy", kind.name())
                }
            };
            let p = &self.config.pipeline;
            let summary = super::dataset::make_dataset_with_progress(&MakeDatasetOptions {
                seed: self.config.run.seed,
                env: self.config.env.clone(),
                task: Some(self.task.clone()),
                behaviour,
                transitions: p.dataset_transitions,
                stochastic: self.stochastic,
                deterministic_actions: self.deterministic_actions,
                replay_part: ReplayPart::default(),
                reference_episodes: p.reference_episodes,
                out: dir.clone(),
            })?;
            outln!(
                "[pipeline]   {} episodes, {} transitions in {:.0} s",
                summary.manifest.episodes,
                summary.manifest.transitions,
                summary.total_secs
            );
            Ok(())
        })
    }

    /// Stage 3: train the world model.
    pub fn run_world_model(&self) -> anyhow::Result<StageRecord> {
        let wm = &self.world_model;
        self.world_model_stage().run(|| {
            outln!("[pipeline] world model: {}", wm.dir.display());
            crate::cmd::world_model::train(crate::cmd::world_model::TrainArgs {
                dataset: self.dataset.dir.clone(),
                stop_after: None,
                resume_from: None,
                run: run_args(&wm.dir),
                config: with_task(&self.user_layers, &self.task),
            })
        })
    }

    /// Stage 4: train agent `i`.
    pub fn run_agent(&self, i: usize) -> anyhow::Result<StageRecord> {
        let (algo, agent) = &self.agents[i];
        self.agent_stage(i).run(|| {
            outln!("[pipeline] agent {}: {}", algo.name(), agent.dir.display());
            crate::cmd::agent::train(&crate::cmd::agent::TrainArgs {
                algo: *algo,
                world_model: self.world_model.dir.clone(),
                dataset: Some(self.dataset.dir.clone()),
                resume_from: None,
                run: run_args(&agent.dir),
                config: with_task(&self.user_layers, &self.task),
            })?;
            Ok(())
        })
    }

    /// Stage 5: evaluate agent `i` (`pipeline.eval_episodes` episodes per reward); its record and report.
    pub fn run_eval(&self, i: usize) -> anyhow::Result<(StageRecord, EvalReport)> {
        let (algo, agent) = &self.agents[i];
        let episodes = self.config.pipeline.eval_episodes;
        let record = self.eval_stage(i).run(|| {
            outln!("[pipeline] evaluation {}: {episodes} episodes", algo.name());
            crate::cmd::eval::evaluate(&EvalArgs {
                run: agent.dir.clone(),
                episodes,
                seed: self.config.run.seed,
                no_gif: false,
            })?;
            Ok(())
        })?;
        Ok((record, self.eval_report(i)?))
    }

    /// Agent `i`'s evaluation report (`eval/report.json`).
    pub fn eval_report(&self, i: usize) -> anyhow::Result<EvalReport> {
        let file = self.agents[i].1.dir.join("eval/report.json");
        let text = std::fs::read_to_string(&file)
            .with_context(|| format!("reading {}", file.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", file.display()))
    }

    /// Stages 4 and 5 for agent `i`.
    fn run_agent_and_eval(&self, i: usize) -> AgentOutcome {
        let train = self.run_agent(i)?;
        let (eval, report) = self.run_eval(i)?;
        Ok((vec![train, eval], report))
    }
}

/// Run the pipeline; prints progress per stage and returns the stages and reports.
pub fn run_pipeline(args: &PipelineArgs) -> anyhow::Result<PipelineResult> {
    let plan = plan(args)?;
    let root = PathBuf::from(&plan.config.run.runs_dir).join("pipeline");
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let mut stages = Vec::new();
    let result = |stages| PipelineResult {
        stages,
        reports: Vec::new(),
    };

    // 1-2. The behaviour policy and the dataset (made, or given).
    if !plan.dataset_given {
        stages.extend(plan.run_behaviour()?);
        if args.until == Some(UntilStage::Behaviour) {
            return Ok(result(stages));
        }
    }
    stages.push(plan.run_dataset()?);
    if matches!(
        args.until,
        Some(UntilStage::Behaviour | UntilStage::Dataset)
    ) {
        return Ok(result(stages));
    }

    // 3. World model.
    stages.push(plan.run_world_model()?);
    if args.until == Some(UntilStage::WorldModel) {
        return Ok(result(stages));
    }

    // 4. Agents and 5. their evaluations, `parallel_agents` at a time; results in `--algo` order.
    let outcomes = in_parallel(
        plan.agents.len(),
        plan.config.pipeline.parallel_agents,
        true,
        |i| {
            // Say it now: with agents side by side, the pipeline's own error comes only after the
            // others have finished, which may be hours later.
            plan.run_agent_and_eval(i).inspect_err(|e| {
                tracing::error!(
                    "agent {} failed (the pipeline fails once the running agents end): {e:#}",
                    plan.agents[i].0.name()
                );
            })
        },
    );
    let mut reports = Vec::new();
    for (outcome, (algo, _)) in outcomes.into_iter().zip(&plan.agents) {
        match outcome {
            Some(Ok((records, report))) => {
                stages.extend(records);
                reports.push(report);
            }
            Some(Err(e)) => return Err(e.context(format!("agent {}", algo.name()))),
            None => anyhow::bail!(
                "agent {}: not run, because another agent of this pipeline failed first",
                algo.name()
            ),
        }
    }
    Ok(PipelineResult { stages, reports })
}

/// Run `job(0..n)` on `workers` threads, handing out indices in order; results by index. With
/// `stop_on_error`, a failed job stops the handing out (running jobs still finish, the rest are `None`).
pub fn in_parallel<T: Send>(
    n: usize,
    workers: usize,
    stop_on_error: bool,
    job: impl Fn(usize) -> anyhow::Result<T> + Sync,
) -> Vec<Option<anyhow::Result<T>>> {
    let workers = workers.clamp(1, n.max(1));
    let mut outcomes: Vec<Option<anyhow::Result<T>>> = (0..n).map(|_| None).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let slots = std::sync::Mutex::new(&mut outcomes);
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    let outcome = job(i);
                    let failed = outcome.is_err();
                    if let Ok(mut slots) = slots.lock() {
                        slots[i] = Some(outcome);
                    }
                    if failed && stop_on_error {
                        next.store(n, std::sync::atomic::Ordering::Relaxed);
                    }
                }
            });
        }
    });
    outcomes
}

/// The stage key of a dataset folder given with `--dataset-dir`: the SHA-256 of its episode files (names
/// and bytes, in name order), so the world model and agents below it are addressed by the data itself,
/// wherever it was made (`lodac dataset make`, a copy, a V-D4RL folder). Its manifest's task, if it has
/// one, must be `task`.
fn given_dataset_key(dir: &Path, task: &str) -> anyhow::Result<serde_json::Value> {
    // Only the manifest and the file bytes are read here: the world model stage loads (and checks) the
    // episodes themselves when it trains.
    let manifest_path = dir.join("manifest.json");
    if manifest_path.is_file() {
        let m = lodac_data::Manifest::read(&manifest_path)?;
        lodac_algos::datasets::check_task_revision(&m, dir)?;
        anyhow::ensure!(
            m.task == task,
            "--dataset-dir {}: a dataset of `{}`, not of --task {task}",
            dir.display(),
            m.task
        );
    }
    let mut digest = String::new();
    for f in lodac_data::Dataset::episode_files(dir)? {
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        digest += &format!("{name}:{}\n", lodac_core::fs::sha256_file(&f)?);
    }
    Ok(serde_json::json!({
        "stage": "dataset", "episodes_sha256": lodac_core::fs::sha256_hex(digest),
    }))
}

/// An agent's stage records (training, evaluation) and its evaluation report.
type AgentOutcome = anyhow::Result<(Vec<StageRecord>, EvalReport)>;

/// The git commit recorded in the `run.json` of the stage in `dir`, if it is not `ours` (the binary's):
/// a stage's address covers its configuration and the task's revision, not the code, so a reused stage
/// may have been made by other code. `None` when either commit is unknown or they agree.
fn built_by_other_commit(dir: &Path, ours: Option<&str>) -> Option<String> {
    let text = std::fs::read_to_string(dir.join("run.json")).ok()?;
    let run: serde_json::Value = serde_json::from_str(&text).ok()?;
    let theirs = run["git_commit"].as_str()?;
    (theirs != ours?).then(|| theirs.to_string())
}

/// Print the stage table and the results table.
pub fn print_result(result: &PipelineResult) {
    outln!("\nstages:");
    let ours = crate::version::build_info().git_commit;
    let mut other_code = 0;
    for s in &result.stages {
        let note = match (s.reused, built_by_other_commit(&s.dir, ours.as_deref())) {
            (false, _) => String::new(),
            (true, None) => "  (reused)".to_string(),
            (true, Some(commit)) => {
                other_code += 1;
                format!("  (reused; made by commit {commit})")
            }
        };
        outln!(
            "  {:<22} {:>8.1} s  {}{note}",
            s.stage,
            s.secs,
            s.dir.display(),
        );
    }
    if other_code > 0 {
        outln!(
            "  {other_code} reused stage(s) were made by another commit than this build ({}); stage \
             addresses cover the configuration, not the code: delete a stage's folder to make it again",
            ours.as_deref().unwrap_or("unknown")
        );
    }
    outln!(
        "\nresults ({} episodes each):",
        result
            .reports
            .first()
            .map_or(0, |r| r.results.first().map_or(0, |x| x.summary.episodes))
    );
    outln!(
        "  {:<14} {:<14} {:>9} {:>9} {:>11} {:>15} {:>11}",
        "algorithm",
        "reward",
        "mean",
        "CVaR_0.7",
        "normalized",
        "norm. CVaR_0.7",
        "risk steps"
    );
    for report in &result.reports {
        for r in &report.results {
            let s = &r.summary;
            outln!(
                "  {:<14} {:<14} {:>9.2} {:>9.2} {:>11} {:>15} {:>11}",
                report.algo,
                r.reward,
                s.mean,
                s.cvar_0_7,
                cell(s.normalized_mean),
                cell(s.normalized_cvar_0_7),
                cell(r.mean_risk_steps(&report.task))
            );
        }
    }
}

/// Print `plan`'s stages, each with `done` or `to run`.
fn print_plan(plan: &Plan) {
    let state = |done: bool| if done { "done" } else { "to run" };
    let mut rows: Vec<(String, &Path, bool)> = Vec::new();
    match &plan.behaviour {
        BehaviourSource::Trained(s) => {
            rows.push(("behaviour".into(), &s.dir, plan.behaviour_done()))
        }
        BehaviourSource::Given(s) => rows.push(("behaviour (given)".into(), &s.dir, true)),
        BehaviourSource::None => {}
    }
    let dataset = if plan.dataset_given {
        "dataset (given)"
    } else {
        "dataset"
    };
    rows.push((dataset.into(), &plan.dataset.dir, plan.dataset_done()));
    rows.push((
        "world_model".into(),
        &plan.world_model.dir,
        plan.world_model_done(),
    ));
    for (i, (algo, agent)) in plan.agents.iter().enumerate() {
        rows.push((
            format!("agent:{}", algo.name()),
            &agent.dir,
            plan.agent_done(i),
        ));
        rows.push((
            format!("eval:{}", algo.name()),
            &agent.dir,
            plan.eval_done(i),
        ));
    }
    for (stage, dir, done) in rows {
        outln!("  {stage:<22} {:<7} {}", state(done), dir.display());
    }
}

/// Run `lodac pipeline`.
pub fn run(args: PipelineArgs) -> anyhow::Result<()> {
    if args.plan {
        print_plan(&plan(&args)?);
        return Ok(());
    }
    let result = run_pipeline(&args)?;
    if let Some(path) = &args.record {
        let previous = std::fs::read_to_string(path)
            .ok()
            .and_then(|text| serde_json::from_str(&text).ok());
        let record = with_made_times(serde_json::to_value(&result)?, previous.as_ref());
        lodac_core::fs::atomic_write(path, serde_json::to_string_pretty(&record)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    print_result(&result);
    Ok(())
}

/// The record of `--record` with each stage's `made_secs`: the seconds it took when it was made, this
/// invocation's `secs` for a stage made now, and for a reused one the `made_secs` of the same stage in
/// the same folder in the `previous` record at that path (absent if none has it), so that rerunning a
/// finished pipeline keeps the stage times in its record.
fn with_made_times(
    mut record: serde_json::Value,
    previous: Option<&serde_json::Value>,
) -> serde_json::Value {
    let previous_stages = previous
        .and_then(|p| p.get("stages"))
        .and_then(|s| s.as_array());
    if let Some(stages) = record.get_mut("stages").and_then(|s| s.as_array_mut()) {
        for stage in stages {
            let made = made_time(stage).or_else(|| {
                previous_stages?
                    .iter()
                    .find(|old| {
                        old.get("stage") == stage.get("stage") && old.get("dir") == stage.get("dir")
                    })
                    .and_then(made_time)
            });
            if let (Some(made), Some(fields)) = (made, stage.as_object_mut()) {
                fields.insert("made_secs".into(), made);
            }
        }
    }
    record
}

/// A stage's time in a `--record`: its `made_secs`, or its `secs` if that invocation made it.
fn made_time(stage: &serde_json::Value) -> Option<serde_json::Value> {
    let made_now = stage.get("reused") == Some(&serde_json::Value::Bool(false));
    stage
        .get("made_secs")
        .or_else(|| stage.get("secs").filter(|_| made_now))
        .cloned()
}

/// Arguments of `lodac quickstart`.
#[derive(Debug, Args)]
pub struct QuickstartArgs {
    /// Configuration layers on top of the `quick` preset (e.g. `--set run.seed=1`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Run `lodac quickstart`: the pipeline on `point_mass_risky` with the `quick` preset, LODAC (CVaR_0.7)
/// against the same agent with the risk-neutral measure, and the paper's three baselines (LOMPO, COMBO,
/// LODAC-O) on the same world model and buffers.
///
/// The dataset mixes the task's risky straight path and its safe detour (with action noise), and the
/// reward is the task's own stochastic reward: a rare penalty of 15 in the red disk on the straight
/// path. App. B's relabelling is off here: it penalises every transition whose reward exceeds `r_bar`,
/// i.e. being near the goal, with an expected cost (0.8) larger than the reward gained, so a
/// risk-neutral and a risk-averse agent would both avoid the goal and the comparison would show
/// nothing. The evaluation still reports both rewards.
pub fn quickstart(args: QuickstartArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let pipeline = PipelineArgs {
        task: "point_mass_risky".into(),
        dataset: PipelineDataset::Mixed,
        behaviour_run: None,
        dataset_dir: None,
        algo: Algo::ALL.to_vec(),
        deterministic: true,
        deterministic_actions: false,
        until: None,
        record: None,
        plan: false,
        config: ConfigArgs {
            preset: Some("quick".into()),
            config: Vec::new(),
            set: args.set,
        },
    };
    let result = run_pipeline(&pipeline)?;
    print_result(&result);
    for report in &result.reports {
        if let Some(stage) = result
            .stages
            .iter()
            .find(|s| s.stage == format!("eval:{}", report.algo))
        {
            outln!(
                "  {} return histogram: {}",
                report.algo,
                stage.dir.join("stochastic/return_histogram.png").display()
            );
        }
    }
    outln!(
        "\nquickstart finished in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rerun_keeps_the_times_of_the_stages_it_reused() {
        let stage = |name: &str, dir: &str, reused: bool, secs: f64| serde_json::json!({"stage": name, "dir": dir, "reused": reused, "secs": secs});
        let first = serde_json::json!({"stages": [
            stage("world_model", "runs/wm-a", false, 1952.0),
            stage("agent:lodac", "runs/agent-a", false, 4262.0),
        ]});
        let first = with_made_times(first, None);
        assert_eq!(first["stages"][0]["made_secs"], 1952.0);
        assert_eq!(first["stages"][1]["made_secs"], 4262.0);
        // All reused: the made times carry over; a stage in another folder gets none; a reused
        // stage without a previous record has none either.
        let second = serde_json::json!({"stages": [
            stage("world_model", "runs/wm-a", true, 0.0),
            stage("agent:lodac", "runs/agent-b", true, 0.0),
        ]});
        let second = with_made_times(second, Some(&first));
        assert_eq!(second["stages"][0]["made_secs"], 1952.0);
        assert!(second["stages"][1].get("made_secs").is_none());
        assert!(
            with_made_times(second.clone(), None)["stages"][1]
                .get("made_secs")
                .is_none()
        );
        // A third rerun still has them (from `made_secs`, the second record's `secs` being 0).
        let third = serde_json::json!({"stages": [stage("world_model", "runs/wm-a", true, 0.0)]});
        assert_eq!(
            with_made_times(third, Some(&second))["stages"][0]["made_secs"],
            1952.0
        );
    }

    #[test]
    fn a_reused_stage_made_by_another_commit_is_named() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path();
        assert_eq!(built_by_other_commit(dir, Some("abc")), None, "no run.json");
        std::fs::write(dir.join("run.json"), r#"{"git_commit": "abc"}"#).expect("write");
        assert_eq!(built_by_other_commit(dir, Some("abc")), None, "same commit");
        assert_eq!(
            built_by_other_commit(dir, None),
            None,
            "this build's commit unknown"
        );
        assert_eq!(
            built_by_other_commit(dir, Some("def")).as_deref(),
            Some("abc")
        );
    }

    #[test]
    fn task_revisions_from_the_second_move_the_dataset_address_and_the_first_does_not() {
        let key = serde_json::json!({"stage": "dataset", "seed": 0});
        // Revision 1 (cartpole_swingup): the key, and so the address, is as before revisions existed.
        let mut first = key.clone();
        add_task_revision(&mut first, "cartpole_swingup").expect("known task");
        assert_eq!(address(&first), address(&key));
        // point_mass_risky changed in its second revision: datasets made before are not reused.
        let mut second = key.clone();
        add_task_revision(&mut second, "point_mass_risky").expect("known task");
        assert_eq!(second["task_revision"], 2);
        assert_ne!(address(&second), address(&key));
        assert!(add_task_revision(&mut second, "no_such_task").is_err());
    }
}
