//! Making offline datasets (DESIGN.md section 5, paper App. B; docs/datasets.md): the logic behind
//! `lodac dataset make`, callable without the command line through [`make_dataset`] (the pipeline does).
//!
//! # Behaviour data
//!
//! - `random`, `scripted`: a uniformly random policy, or the task's scripted policy, rolled out.
//! - `expert`: the final policy of a SAC behaviour run (the last entry of `checkpoints/policies.json`),
//!   rolled out.
//! - `medium`: the run's saved checkpoint whose evaluation return is closest to half the expert's
//!   ([`crate::sac::run::select_medium`]; App. B: "training stopped when it achieves
//!   about the half performance of the expert"), rolled out.
//! - `expert_replay`: episodes of the expert's training run itself (App. B: "sampled from the expert
//!   policy during the training"), i.e. the recorded training episodes `episodes/train-*.json`,
//!   re-rendered from their physics states. [`select_replay`](crate::sac::run::select_replay) picks
//!   which: by default episodes spread evenly over the whole run, which is what a uniform draw from
//!   the run's replay buffer (capacity 1M >= the 500K steps of the paper's SAC, so it holds every
//!   transition) sees.
//!
//! Rolled-out policies **sample** their actions from the tanh-Gaussian by default (noise from the
//! recorded `dataset/policy/{i}` stream), as SAC acts while it collects data. With the deterministic
//! `tanh(mean)` every action is a function of the state, so the data cannot show a world model what an
//! action changes: on walker_walk, a model trained on such data predicted the same rewards whatever the
//! actions (docs/walker.md), and every agent trained in it fell. `deterministic_actions` keeps the
//! deterministic choice (the action whose return `policies.json` records); the manifest says which
//! (`behaviour.actions`).
//!
//! The environment of the SAC kinds is the behaviour run's (`env` of its final policy checkpoint:
//! task, action repeat, episode length), rendered at this configuration's `env.image_size`, without
//! the online stochastic reward (App. B is applied offline, once per transition, by
//! [`lodac_data::relabel`]). Stored rewards are the task's own (`rewards_clean` of a recorded episode).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail, ensure};
use lodac_core::SeedTree;
use lodac_data::{
    BehaviourSource, DatasetKind, DatasetWriter, Episode, Manifest, PenaltySeed, Policy,
    ReferenceReturns, Seeds, StochasticReward, StochasticRewardInfo, calibrate_r_bar,
    clean_rewards, collect_episodes_with_progress, mean_return, relabel, rerender_episodes,
};
use lodac_envs::{EnvConfig, StochasticRewardConfig};
use lodac_nn::{Device, HostTensor, TanhGaussianActor, Tensor, TensorData, normal_tensor};

pub use crate::sac::run::ReplayPart;
use crate::sac::run::{SacRun, replay_recordings, select_expert, select_medium};
use crate::sac::{load_policy, policy_action};

/// A scripted or random behaviour policy (no SAC run needed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum GeneratorPolicy {
    /// Uniform random actions.
    Random,
    /// The task's scripted policy (point_mass_risky: the safe detour; cartpole_swingup: swing up;
    /// walker_walk: stand).
    Scripted,
    /// The task's scripted variants in turn, one per episode, with temporally correlated action noise
    /// (AR(1), correlation 0.9, std about 0.35) for coverage (point_mass_risky: the risky straight path and the safe detour, so
    /// an offline agent has both to choose from; see `lodac_envs::scripted_variants`).
    Mixed,
}

/// A dataset kind made from a SAC behaviour run (paper App. B).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum SacKind {
    /// Episodes of the run's final policy (the last entry of `checkpoints/policies.json`).
    Expert,
    /// Episodes of the saved checkpoint whose evaluation return is closest to half the expert's.
    Medium,
    /// The run's recorded training episodes (`episodes/train-*.json`), re-rendered from their physics
    /// states.
    #[cfg_attr(feature = "clap", value(name = "expert_replay"))]
    ExpertReplay,
}

impl SacKind {
    fn dataset_kind(self) -> DatasetKind {
        match self {
            SacKind::Expert => DatasetKind::Expert,
            SacKind::Medium => DatasetKind::Medium,
            SacKind::ExpertReplay => DatasetKind::ExpertReplay,
        }
    }
}

/// Where the behaviour data comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Behaviour {
    /// A random or scripted policy.
    Policy(GeneratorPolicy),
    /// A SAC behaviour run (`lodac behaviour train`'s run directory).
    Sac {
        /// Which dataset.
        kind: SacKind,
        /// The run directory.
        run_dir: PathBuf,
    },
}

/// Everything [`make_dataset`] needs.
#[derive(Clone, Debug)]
pub struct MakeDatasetOptions {
    /// The master seed (`run.seed`): the dataset's streams are its `dataset/...` children.
    pub seed: u64,
    /// The environment (task, image size, wrappers; for the SAC kinds only `image_size` and
    /// `stochastic_reward`'s lambda, p0, r_bar are used, the rest is the run's).
    pub env: EnvConfig,
    /// The task; `None`: the SAC run's task, or `env.task` for a random / scripted policy. With
    /// a SAC run it must be the run's.
    pub task: Option<String>,
    /// The behaviour data.
    pub behaviour: Behaviour,
    /// Number of transitions (the last episode is cut to make it exact).
    pub transitions: usize,
    /// Relabel the rewards with App. B's stochastic reward.
    pub stochastic: bool,
    /// SAC kinds `expert` / `medium`: act with the deterministic `tanh(mean)` instead of sampling from the
    /// tanh-Gaussian policy (an error with `expert_replay`, whose actions are the recorded ones).
    pub deterministic_actions: bool,
    /// `expert_replay`: which recorded episodes.
    pub replay_part: ReplayPart,
    /// Episodes of each reference return (random policy; expert = final SAC policy or the scripted
    /// policy), on the deterministic task.
    pub reference_episodes: u64,
    /// The dataset folder to create (must not exist).
    pub out: PathBuf,
}

/// What [`make_dataset`] wrote.
#[derive(Clone, Debug)]
pub struct DatasetSummary {
    /// The dataset folder.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// Seconds spent rolling out or re-rendering the episodes.
    pub collect_secs: f64,
    /// Seconds in total (reference returns, relabelling and writing included).
    pub total_secs: f64,
}

/// `sha256:{hex}` of a file's bytes (the manifest's `behaviour_checkpoint`).
fn prefixed_sha256_file(path: &Path) -> anyhow::Result<String> {
    let hex =
        lodac_core::fs::sha256_file(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(format!("sha256:{hex}"))
}

/// The environment a behaviour policy acted in, from its checkpoint's metadata, rendered at
/// `image_size` and without the online stochastic reward. Explicit `action_repeat` / `episode_steps`
/// in `ours` that differ from the run's are refused (the dataset would not be the run's MDP).
fn run_env(meta: &serde_json::Value, ours: &EnvConfig, what: &str) -> anyhow::Result<EnvConfig> {
    let mut env: EnvConfig = serde_json::from_value(
        meta.get("env")
            .cloned()
            .with_context(|| format!("{what}: no `env` in the checkpoint metadata"))?,
    )
    .with_context(|| format!("{what}: `env` in the checkpoint metadata"))?;
    for (key, ours, run) in [
        ("env.action_repeat", ours.action_repeat, env.action_repeat),
        ("env.episode_steps", ours.episode_steps, env.episode_steps),
    ] {
        if let Some(v) = ours
            && Some(v) != run
        {
            bail!(
                "{key} = {v} differs from the behaviour run's ({run:?}); datasets of a SAC run use \
                 the run's environment: drop the override"
            );
        }
    }
    env.image_size = ours.image_size;
    env.stochastic_reward.enabled = false;
    env.validate()?;
    Ok(env)
}

/// Lag-one correlation of the action noise of `mixed` datasets: an AR(1) process
/// `n_t = c n_{t-1} + k u_t`, `u_t ~ U[-1, 1]`, per action dimension, starting at 0.
///
/// Why correlated: on a strongly damped task (point_mass_risky) independent noise averages out within the
/// velocity's time constant, so the episodes stay within a few pixels of the two scripted paths and the
/// world model never sees the states next to them. Offline agents then drove into those unseen states
/// (the arena's corners), where the model's rewards are guesses. With a correlation time of about 10
/// steps the paths spread over a band about 0.2 wide.
const MIXED_NOISE_CORRELATION: f32 = 0.9;
/// Innovation scale `k` of the AR(1) noise: stationary std `k sqrt(1/3) / sqrt(1 - c^2)`, about 0.35
/// (the same std as the `U[-0.6, 0.6]` draw of one step).
const MIXED_NOISE_INNOVATION: f32 = 0.26;

/// Uniform random policies, episode `i`'s drawing from `seeds.index(i)`.
fn random_policies(action_dim: usize, seeds: SeedTree) -> impl Fn(u64) -> Policy + Sync {
    move |i| {
        Box::new(lodac_envs::random_policy(
            action_dim,
            seeds.index(i).seed_u64(),
        ))
    }
}

/// One action of `actor` for `obs`, sampled from the tanh-Gaussian with host-side `noise` (`[1, A]`).
fn sampled_action(
    actor: &TanhGaussianActor,
    obs: &[f32],
    noise: Tensor<2>,
    device: &Device,
) -> Vec<f32> {
    let x = Tensor::<2>::from_data(TensorData::new(obs.to_vec(), [1, obs.len()]), device);
    HostTensor::from_tensor(actor.sample(x, noise).0).data
}

/// Make a dataset: roll the behaviour out (or re-render the recorded training episodes), measure the
/// reference returns, relabel with App. B if asked, and write the folder and `manifest.json`
/// atomically. See the module docs for the behaviour kinds and the environment used. `progress` is
/// called with a label (`"medium walker_walk"`) and the transitions collected so far (of
/// `opts.transitions`).
pub fn make_dataset(
    opts: &MakeDatasetOptions,
    progress: &mut dyn FnMut(&str, u64),
) -> anyhow::Result<DatasetSummary> {
    let started = Instant::now();
    ensure!(opts.transitions > 0, "--transitions must be at least 1");
    ensure!(
        opts.reference_episodes > 0,
        "--reference-episodes must be at least 1"
    );
    let seeds = SeedTree::new(opts.seed);
    let data_seeds = seeds.child("dataset");
    let reference = seeds.child("reference");
    let device = lodac_nn::default_device();

    // The environment, the behaviour's episodes and what the manifest says about the behaviour.
    let task: String;
    let env_config: EnvConfig;
    let mut behaviour_checkpoint = None;
    let mut source = None;
    let kind;
    let mut expert_actor: Option<TanhGaussianActor> = None;
    let collect_started = Instant::now();
    let mut episodes: Vec<Episode> = match &opts.behaviour {
        Behaviour::Policy(policy) => {
            kind = DatasetKind::Other;
            task = opts.task.clone().unwrap_or_else(|| opts.env.task.clone());
            let mut env = opts.env.clone();
            env.task = task.clone();
            // Generation records the task's own rewards; App. B is applied offline below.
            env.stochastic_reward.enabled = false;
            env_config = env;
            let make_env = || lodac_envs::make(&task, &env_config);
            let action_dim = make_env()?.action_spec().dim;
            let label = format!("dataset {task}");
            match policy {
                GeneratorPolicy::Random => collect_episodes_with_progress(
                    make_env,
                    random_policies(action_dim, data_seeds.child("policy")),
                    opts.transitions,
                    &data_seeds,
                    &mut |n| progress(&label, n as u64),
                )?,
                GeneratorPolicy::Mixed => {
                    let variants = lodac_envs::scripted_variants(&task);
                    anyhow::ensure!(!variants.is_empty(), "task `{task}` has no scripted policy");
                    collect_episodes_with_progress(
                        make_env,
                        |i| -> Policy {
                            let (_, variant) = variants[(i as usize) % variants.len()];
                            let mut rng = data_seeds.child("policy").index(i).rng();
                            let mut noise = vec![0.0f32; action_dim];
                            Box::new(move |obs: &lodac_envs::Observation| {
                                for n in noise.iter_mut() {
                                    *n = MIXED_NOISE_CORRELATION * *n
                                        + MIXED_NOISE_INNOVATION
                                            * rand::RngExt::random_range(&mut rng, -1.0f32..=1.0);
                                }
                                variant(obs)
                                    .into_iter()
                                    .zip(&noise)
                                    .map(|(a, n)| (a + n).clamp(-1.0, 1.0))
                                    .collect()
                            })
                        },
                        opts.transitions,
                        &data_seeds,
                        &mut |n| progress(&label, n as u64),
                    )?
                }
                GeneratorPolicy::Scripted => {
                    let scripted = lodac_envs::scripted_policy(&task)
                        .with_context(|| format!("task `{task}` has no scripted policy"))?;
                    collect_episodes_with_progress(
                        make_env,
                        |_| Box::new(scripted),
                        opts.transitions,
                        &data_seeds,
                        &mut |n| progress(&label, n as u64),
                    )?
                }
            }
        }
        Behaviour::Sac {
            kind: sac_kind,
            run_dir,
        } => {
            kind = sac_kind.dataset_kind();
            ensure!(
                !(opts.deterministic_actions && *sac_kind == SacKind::ExpertReplay),
                "--deterministic-actions is for expert and medium: expert_replay keeps the recorded actions"
            );
            let run = SacRun::open(run_dir)?;
            task = match &opts.task {
                Some(t) if *t != run.index.task => bail!(
                    "--task {t} does not match the SAC run {}, trained on `{}`",
                    run_dir.display(),
                    run.index.task
                ),
                _ => run.index.task.clone(),
            };
            let expert = select_expert(&run.index)?;
            let acting = match sac_kind {
                SacKind::Medium => select_medium(&run.index)?,
                SacKind::Expert | SacKind::ExpertReplay => expert,
            };
            let expert_path = run.policy_path(expert);
            let (actor, meta) = load_policy(&expert_path, &device)
                .with_context(|| format!("loading the expert policy {}", expert_path.display()))?;
            let what = expert_path.display().to_string();
            env_config = run_env(&meta, &opts.env, &what)?;
            ensure!(
                env_config.task == task,
                "{what}: trained on task `{}`, but the run's policies.json says `{task}`",
                env_config.task
            );
            let acting_path = run.policy_path(acting);
            behaviour_checkpoint = Some(prefixed_sha256_file(&acting_path)?);
            let make_env = || lodac_envs::make(&task, &env_config);
            let action_dim = make_env()?.action_spec().dim;
            let mut info = BehaviourSource {
                // Absolute, so the manifest still names the run when read from elsewhere.
                run_dir: std::fs::canonicalize(run_dir)
                    .unwrap_or_else(|_| run_dir.clone())
                    .display()
                    .to_string(),
                policy_file: acting.file.clone(),
                policy_step: acting.step,
                policy_eval_return: acting.eval_return_mean,
                expert_eval_return: expert.eval_return_mean,
                actions: if opts.deterministic_actions {
                    "deterministic"
                } else {
                    "sampled"
                }
                .into(),
                replay_part: None,
                episodes_available: None,
                episode_files: Vec::new(),
                episodes_sha256: None,
            };
            let label = format!("{} {task}", kind_name(kind));
            let episodes = match sac_kind {
                SacKind::Expert | SacKind::Medium => {
                    let acting_actor = if *sac_kind == SacKind::Medium {
                        load_policy(&acting_path, &device)
                            .with_context(|| {
                                format!("loading the medium policy {}", acting_path.display())
                            })?
                            .0
                    } else {
                        actor.clone()
                    };
                    tracing::info!(
                        "{}: {} (step {}, evaluation return {:.2}; expert {:.2})",
                        kind_name(kind),
                        acting_path.display(),
                        acting.step,
                        acting.eval_return_mean,
                        expert.eval_return_mean
                    );
                    let sample = !opts.deterministic_actions;
                    let policy_seeds = data_seeds.child("policy");
                    collect_episodes_with_progress(
                        make_env,
                        |i| -> Policy {
                            let actor = acting_actor.clone();
                            if sample {
                                let mut rng = policy_seeds.index(i).rng();
                                let device = device.clone();
                                Box::new(move |obs| {
                                    let noise = normal_tensor(&mut rng, 1, action_dim, &device);
                                    sampled_action(&actor, &obs.state, noise, &device)
                                })
                            } else {
                                Box::new(move |obs| policy_action(&actor, &obs.state))
                            }
                        },
                        opts.transitions,
                        &data_seeds,
                        &mut |n| progress(&label, n as u64),
                    )?
                }
                SacKind::ExpertReplay => {
                    let recorded = replay_recordings(
                        &run,
                        &task,
                        opts.transitions,
                        opts.replay_part,
                        &mut info,
                    )?;
                    rerender_episodes(make_env, &recorded, opts.transitions, &mut |n| {
                        progress(&label, n as u64)
                    })?
                }
            };
            source = Some(info);
            expert_actor = Some(actor);
            episodes
        }
    };
    let collect_secs = collect_started.elapsed().as_secs_f64();
    tracing::info!(
        "{task}: {} episodes, {} transitions in {collect_secs:.1} s",
        episodes.len(),
        opts.transitions
    );

    // Reference returns (the 0 and 100 of normalized scores), on the deterministic task.
    let make_env = || lodac_envs::make(&task, &env_config);
    let action_dim = make_env()?.action_spec().dim;
    let random_return = mean_return(
        make_env,
        random_policies(action_dim, reference.child("random_policy")),
        opts.reference_episodes,
        &reference.child("random"),
    )?;
    let expert_return = match (&expert_actor, lodac_envs::scripted_policy(&task)) {
        (Some(actor), _) => Some(mean_return(
            make_env,
            |_| -> Policy {
                let actor = actor.clone();
                Box::new(move |obs| policy_action(&actor, &obs.state))
            },
            opts.reference_episodes,
            &reference.child("expert"),
        )?),
        (None, Some(scripted)) => Some(mean_return(
            make_env,
            |_| Box::new(scripted),
            opts.reference_episodes,
            &reference.child("scripted"),
        )?),
        (None, None) => None,
    };

    let stochastic = if opts.stochastic {
        relabel_app_b(
            &mut episodes,
            &opts.env.stochastic_reward,
            opts.seed,
            &data_seeds,
        )?
    } else {
        StochasticRewardInfo {
            lambda: opts.env.stochastic_reward.lambda,
            p0: opts.env.stochastic_reward.p0,
            ..StochasticRewardInfo::default()
        }
    };

    let mut writer = DatasetWriter::create(&opts.out)?;
    for episode in &episodes {
        writer.push(episode)?;
    }
    let seeds_record = Seeds {
        master: opts.seed,
        streams: seeds.used_streams(),
    };
    let mut manifest = Manifest::describe(&task, kind, seeds_record, &episodes)?;
    manifest.task_revision = lodac_envs::task_info(&task)?.revision;
    manifest.stochastic_reward = stochastic;
    manifest.reference_returns = ReferenceReturns {
        random: Some(random_return),
        expert: expert_return,
    };
    manifest.behaviour_checkpoint = behaviour_checkpoint;
    manifest.behaviour = source;
    let dir = writer.finish(&manifest)?;
    Ok(DatasetSummary {
        dir,
        manifest,
        collect_secs,
        total_secs: started.elapsed().as_secs_f64(),
    })
}

/// Load the dataset folder `dir` ([`Dataset::load`](lodac_data::Dataset::load)) and refuse it if its manifest records another
/// revision of its task than this build's ([`check_task_revision`]).
pub fn load_dataset(dir: &Path) -> anyhow::Result<lodac_data::Dataset> {
    let dataset = lodac_data::Dataset::load(dir)?;
    if let Some(manifest) = dataset.manifest() {
        check_task_revision(manifest, dir)?;
    }
    Ok(dataset)
}

/// `Err` if `manifest` (of the dataset folder `dir`) names a built-in task whose current revision is not
/// the one the data was made with: its dynamics, reward or rendering changed since, so a world model or
/// agent trained on it would be evaluated in another environment. A task this build does not know (an
/// imported or hand-made dataset) has no revision to compare, and passes.
pub fn check_task_revision(manifest: &Manifest, dir: &Path) -> anyhow::Result<()> {
    let Ok(info) = lodac_envs::task_info(&manifest.task) else {
        return Ok(());
    };
    ensure!(
        manifest.task_revision == info.revision,
        "{}: the data was made with {} revision {}, but this build's {} is revision {} \
         (`lodac env info {}`); make the dataset again",
        dir.display(),
        manifest.task,
        manifest.task_revision,
        manifest.task,
        info.revision,
        manifest.task
    );
    Ok(())
}

/// App. B's offline relabelling with `lambda`, `p0` from the config and `r_bar` from the config or
/// calibrated on these episodes; the draws come from the `dataset/penalty` stream.
fn relabel_app_b(
    episodes: &mut [Episode],
    sr: &StochasticRewardConfig,
    master_seed: u64,
    data_seeds: &SeedTree,
) -> anyhow::Result<StochasticRewardInfo> {
    let (r_bar, calibrated) = match sr.r_bar {
        Some(r_bar) => (r_bar, false),
        None => (calibrate_r_bar(&clean_rewards(episodes))?.r_bar, true),
    };
    let params = StochasticReward {
        lambda: sr.lambda,
        p0: sr.p0,
        r_bar,
    };
    let penalty = data_seeds.child("penalty");
    let stats = relabel(episodes, &params, &mut penalty.rng())?;
    tracing::info!(
        "App. B reward: r_bar {r_bar:.4} ({}), {:.1}% of transitions above, {} penalised",
        if calibrated {
            "calibrated"
        } else {
            "from the config"
        },
        100.0 * stats.fraction_above,
        stats.penalised
    );
    Ok(StochasticRewardInfo {
        enabled: true,
        r_bar: Some(r_bar),
        lambda: sr.lambda,
        p0: sr.p0,
        penalty_seed: Some(PenaltySeed {
            master: master_seed,
            path: penalty.path().to_string(),
        }),
        fraction_above: Some(stats.fraction_above),
        penalised: Some(stats.penalised),
    })
}

/// The manifest name of a kind.
pub fn kind_name(kind: DatasetKind) -> &'static str {
    match kind {
        DatasetKind::Expert => "expert",
        DatasetKind::Medium => "medium",
        DatasetKind::ExpertReplay => "expert_replay",
        DatasetKind::Other => "other",
    }
}
