//! `lodac bench`: time one training step at the shapes a configuration trains with, on random data.
//!
//! `cargo xtask bench` runs this beside the PyTorch peers of `bench/peer/steps.py`, which read the
//! same shapes from the SPEC this command writes (`--spec`): one source of truth for both sides.
//! Speed is measured here, never asserted in tests (DESIGN.md section 8).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use lodac_algos::world_model::{WmBatch, WorldModelLearner};
use lodac_algos::{Algo, HostBatch, ReplayBuffer, SacLearner};
use lodac_core::SeedTree;
use rand::RngExt;
use rand::rngs::ChaCha8Rng;
use serde_json::json;

use crate::cli::ConfigArgs;
use crate::config::{LodacConfig, resolve_args};

/// `lodac bench ...`
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// The training step to time: `world-model`, `sac`, or an agent update (`lodac`,
    /// `lodac-neutral`, `lompo`, `combo`, `lodac-o`).
    #[arg(long, required_unless_present = "list_steps")]
    pub step: Option<String>,
    /// Print the steps `--step` knows, one per line, and exit (`cargo xtask bench` reads them).
    #[arg(long)]
    pub list_steps: bool,
    /// The task whose action (and, for `sac`, state) size the step uses.
    #[arg(long, default_value = "walker_walk")]
    pub task: String,
    /// Timed steps; the median is reported.
    #[arg(long, default_value_t = 10)]
    pub reps: usize,
    /// Untimed steps first (the first allocates Adam's moments and the backend's buffers).
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// Write the step's shapes as JSON (the SPEC of `bench/peer/steps.py`) to this file and exit
    /// without timing.
    #[arg(long)]
    pub spec: Option<PathBuf>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// The training steps `lodac bench --step` knows, in `cargo xtask bench`'s order.
pub const STEPS: [&str; 7] = [
    "world-model",
    "lodac",
    "lodac-neutral",
    "lompo",
    "combo",
    "lodac-o",
    "sac",
];

/// One step of the benchmark, ready to run.
enum Step {
    WorldModel {
        learner: Box<WorldModelLearner>,
        batch: Box<WmBatch>,
        rng: Box<ChaCha8Rng>,
    },
    Agent {
        agent: Box<dyn lodac_algos::LatentAgent>,
        real: HostBatch,
        synthetic: HostBatch,
    },
    Sac {
        learner: Box<SacLearner>,
        buffer: ReplayBuffer,
    },
}

impl Step {
    /// One training step, its results read back to the host as training does.
    fn run(&mut self) -> anyhow::Result<()> {
        match self {
            Step::WorldModel {
                learner,
                batch,
                rng,
            } => {
                learner.train_step(batch, rng.as_mut())?;
            }
            Step::Agent {
                agent,
                real,
                synthetic,
            } => {
                agent.update(real, synthetic);
            }
            Step::Sac { learner, buffer } => {
                learner.update(buffer);
            }
        }
        Ok(())
    }
}

/// `n` uniform values in `[-1, 1)`.
fn uniform(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// `n` random latent transitions of `feat` features and `act` actions (never terminal).
fn host_batch(rng: &mut ChaCha8Rng, feat: usize, act: usize, n: usize) -> HostBatch {
    HostBatch {
        obs: uniform(rng, n * feat),
        actions: uniform(rng, n * act),
        rewards: uniform(rng, n),
        next_obs: uniform(rng, n * feat),
        terminals: vec![0.0; n],
    }
}

/// The SPEC of `step` (its configuration section and sizes) and the step itself.
fn build(
    step: &str,
    config: &LodacConfig,
    table: &toml::Table,
    task: &lodac_envs::TaskInfo,
) -> anyhow::Result<(serde_json::Value, Step)> {
    let device = crate::config::device_of(config)?;
    let seeds = SeedTree::new(0);
    let mut rng = seeds.child("bench-data").rng();
    let act = task.action_dim;
    let section = |name: &str| -> anyhow::Result<serde_json::Value> {
        let value = table
            .get(name)
            .with_context(|| format!("the configuration has no [{name}] section"))?;
        Ok(serde_json::to_value(value)?)
    };
    let wm = &config.world_model;
    let feat = wm.deter + wm.stoch;
    match step {
        "world-model" => {
            lodac_nn::seed(&device, 0);
            let learner = WorldModelLearner::new(wm.clone(), act, &device)?;
            let (b, t) = (wm.batch, wm.seq_len);
            let batch = WmBatch {
                batch: b,
                seq_len: t,
                height: 64,
                width: 64,
                action_dim: act,
                image: (0..b * t * 64 * 64 * 3)
                    .map(|_| rng.random::<u8>())
                    .collect(),
                action: uniform(&mut rng, b * t * act),
                reward: uniform(&mut rng, b * t),
                is_first: (0..b * t).map(|i| i % t == 0).collect(),
            };
            let spec = json!({"step": step, "action_dim": act, "config": section("world_model")?});
            let step = Step::WorldModel {
                learner: Box::new(learner),
                batch: Box::new(batch),
                rng: Box::new(seeds.child("bench-noise").rng()),
            };
            Ok((spec, step))
        }
        "sac" => {
            let obs = task.state_dim;
            let learner = SacLearner::new(&config.sac, obs, act, &seeds, &device);
            let mut buffer = ReplayBuffer::new(obs, act, 10_000);
            for _ in 0..10_000 {
                let (o, a, o2) = (
                    uniform(&mut rng, obs),
                    uniform(&mut rng, act),
                    uniform(&mut rng, obs),
                );
                buffer.push(&o, &a, 0.5, &o2, false);
            }
            let spec =
                json!({"step": step, "obs_dim": obs, "action_dim": act, "config": section("sac")?});
            Ok((
                spec,
                Step::Sac {
                    learner: Box::new(learner),
                    buffer,
                },
            ))
        }
        name => {
            let algo = Algo::ALL
                .into_iter()
                .find(|a| a.name() == name)
                .with_context(|| {
                    format!("unknown step `{name}`; the steps are: {}", STEPS.join(", "))
                })?;
            let configs = crate::cmd::agent::algo_configs(config);
            // The settings the agent trains with (for LODAC-neutral: `[lodac]` with the neutral risk).
            let settings = configs.settings_json(algo)?;
            let (agent, _) = configs
                .build(algo, (feat, act), &seeds, &device)
                .map_err(anyhow::Error::msg)?;
            let (nr, ns) = agent.batch_sizes();
            let real = host_batch(&mut rng, feat, act, nr);
            let synthetic = host_batch(&mut rng, feat, act, ns);
            let spec =
                json!({"step": step, "feat_dim": feat, "action_dim": act, "config": settings});
            Ok((
                spec,
                Step::Agent {
                    agent,
                    real,
                    synthetic,
                },
            ))
        }
    }
}

/// Run `lodac bench`.
pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    if args.list_steps {
        for step in STEPS {
            println!("{step}");
        }
        return Ok(());
    }
    let Some(step_name) = args.step.as_deref() else {
        anyhow::bail!("--step is required (see --list-steps)");
    };
    if args.reps == 0 {
        anyhow::bail!("--reps must be at least 1");
    }
    let resolved = resolve_args(&args.config)?;
    let task = lodac_envs::task_info(&args.task).map_err(|e| anyhow::anyhow!("--task: {e}"))?;
    let (mut spec, mut step) = build(step_name, &resolved.value, &resolved.table, task)?;
    if let Some(preset) = &args.config.preset {
        spec["preset"] = json!(preset);
    }
    if let Some(path) = &args.spec {
        let text = serde_json::to_string_pretty(&spec)?;
        lodac_core::fs::atomic_write(path, text.as_bytes())
            .with_context(|| format!("writing the SPEC {}", path.display()))?;
        return Ok(());
    }
    for _ in 0..args.warmup {
        step.run()?;
    }
    let mut ms = Vec::with_capacity(args.reps);
    for _ in 0..args.reps {
        let t0 = Instant::now();
        step.run()?;
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let mut sorted = ms.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    eprintln!(
        "lodac {step_name}: median {median:.1} ms over {} steps (min {:.1}, max {:.1})",
        ms.len(),
        sorted[0],
        sorted[sorted.len() - 1]
    );
    println!(
        "{}",
        json!({"step": step_name, "median_ms": median, "ms": ms, "threads": rayon::current_num_threads()})
    );
    Ok(())
}
