//! `lodac world-model train`: fit the latent world model of eq. 7 to an offline dataset (Alg. 1, line 3).
//!
//! Every update draws its batch and noise from the seed-tree stream `world_model/step/{n}`, a pure
//! function of the update number, so a run resumed from a checkpoint continues with exactly the batches
//! and noise of an uninterrupted run (the checkpoint holds the model and Adam's moments).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand};
use lodac_algos::world_model::{WmBatch, WmMetrics, WorldModelLearner, num_params, open_loop};
use lodac_core::SeedTree;
use lodac_data::Dataset;
use lodac_log::run_dir::RunDir;
use lodac_log::{Metrics, Progress};

use crate::cli::{ConfigArgs, RunArgs};
use crate::config::resolve_args;

/// `lodac world-model ...`
#[derive(Debug, Subcommand)]
pub enum WorldModelCommand {
    /// Train the world model (CNN encoder, RSSM with K prior heads, reward head, decoder) on a dataset
    /// with the ELBO of eq. 7. Writes metrics (each loss term, KL, gradient norm, steps/s), open-loop
    /// prediction grids (`images/`) and atomic checkpoints (`checkpoints/world_model.safetensors`).
    Train(TrainArgs),
}

/// Arguments of `lodac world-model train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The dataset folder (ours, or a V-D4RL 64 px folder).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Stop after this many updates in this invocation, with a checkpoint; `--resume` continues (for
    /// time-sliced jobs).
    #[arg(long, value_name = "N")]
    pub stop_after: Option<u64>,
    /// Run directory options.
    #[command(flatten)]
    pub run: RunArgs,
    /// Configuration layers (`[world_model]`, `[run]`).
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// Run a `world-model` subcommand.
pub fn run(command: WorldModelCommand) -> anyhow::Result<()> {
    match command {
        WorldModelCommand::Train(args) => train(args),
    }
}

/// The checkpoint of a world-model run directory.
pub fn checkpoint_path(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints").join("world_model.safetensors")
}

fn train(args: TrainArgs) -> anyhow::Result<()> {
    let resolved = resolve_args(&args.config)?;
    let config = resolved.value.clone();
    let wm = config.world_model.clone();
    let dataset = Dataset::load(&args.dataset)?;
    let default_name = format!(
        "world-model-{}-seed{}",
        args.dataset
            .file_name()
            .map_or("dataset".into(), |n| n.to_string_lossy().into_owned()),
        config.run.seed
    );
    let dir = args.run.dir(&config.run.runs_dir, &default_name);
    let command_line = std::env::args().collect::<Vec<_>>().join(" ");
    let run_dir = RunDir::open(
        &dir,
        args.run.reuse(),
        &resolved.to_toml(),
        &command_line,
        &crate::version::build_info(),
    )?;
    run_dir.write(
        "dataset.txt",
        format!("{}\n", std::fs::canonicalize(&args.dataset)?.display()),
    )?;
    let (h, w) = dataset.image_size();
    anyhow::ensure!(
        (h, w) == (64, 64),
        "{}: the world model's encoder and decoder take 64x64 images, the dataset has {h}x{w}",
        args.dataset.display()
    );

    let seeds = SeedTree::new(config.run.seed);
    let wm_seeds = seeds.child("world_model");
    let device = lodac_nn::default_device();
    let mut learner = lodac_nn::seeded(&device, wm_seeds.child("init").seed_u64(), || {
        WorldModelLearner::new(wm.clone(), dataset.action_dim(), &device)
    })?;
    let checkpoint = checkpoint_path(run_dir.path());
    let metrics = if run_dir.resumed() && checkpoint.is_file() {
        learner
            .load(&checkpoint)
            .with_context(|| format!("resuming from {}", checkpoint.display()))?;
        Metrics::resume(run_dir.path(), learner.step)?
    } else {
        Metrics::create(run_dir.path())?
    };
    let mut metrics = metrics;
    tracing::info!(
        "world model: {} parameters; dataset {} episodes, {} transitions; {} updates of {} x {}",
        num_params(learner.model()),
        dataset.num_episodes(),
        dataset.num_transitions(),
        wm.steps,
        wm.batch,
        wm.seq_len
    );
    let mut progress = Progress::new(wm.steps, "world model");
    progress.set_position(learner.step);
    let started = std::time::Instant::now();
    let first_step = learner.step;
    let step_seeds = wm_seeds.child("step");
    while learner.step < wm.steps {
        let mut rng = step_seeds.index(learner.step).rng();
        let sample = dataset.sample_sequences(&mut rng, wm.batch, wm.seq_len)?;
        let batch = WmBatch::from(&sample);
        let m = learner.train_step(&batch, &mut rng).map_err(|e| {
            anyhow::anyhow!("{e}; the last good checkpoint is {}", checkpoint.display())
        })?;
        let step = learner.step;
        let rate = (step - first_step) as f64 / started.elapsed().as_secs_f64().max(1e-9);
        log_metrics(&mut metrics, step, &m, rate)?;
        progress.set_position(step);
        progress.set_message(format!("loss {:.1} kl {:.2}", m.loss, m.kl));
        if step % wm.image_every == 0 || step == wm.steps {
            let context = 5.min(wm.seq_len - 1);
            let mut rng = wm_seeds.child("open_loop").index(step).rng();
            let prediction = open_loop(learner.model(), &batch, context, &mut rng, &device);
            let (rgb, height, width) = prediction.grid();
            metrics.image("open_loop", step, width as u32, height as u32, &rgb)?;
        }
        let stopping = args.stop_after.is_some_and(|n| step - first_step >= n);
        if step % wm.checkpoint_every == 0 || step == wm.steps || stopping {
            metrics.flush()?;
            learner.save(&checkpoint)?;
            run_dir.write_seeds(&seeds)?;
        }
        if stopping {
            break;
        }
    }
    progress.finish();
    metrics.flush()?;
    println!(
        "world model: {} updates ({} this run) in {:.0} s; checkpoint {}",
        learner.step,
        learner.step - first_step,
        started.elapsed().as_secs_f64(),
        checkpoint.display()
    );
    Ok(())
}

fn log_metrics(metrics: &mut Metrics, step: u64, m: &WmMetrics, rate: f64) -> anyhow::Result<()> {
    metrics.scalars(
        step,
        &[
            ("world_model/loss", f64::from(m.loss)),
            ("world_model/image_ll", f64::from(m.image_ll)),
            ("world_model/reward_ll", f64::from(m.reward_ll)),
            ("world_model/kl", f64::from(m.kl)),
            ("world_model/kl_loss", f64::from(m.kl_loss)),
            ("world_model/grad_norm", f64::from(m.grad_norm)),
            ("charts/steps_per_sec", rate),
        ],
    )?;
    Ok(())
}
