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
use lodac_core::checkpoint_history::History;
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
    /// Evaluate a trained world model on held-out sequences: reconstruction error, reward RMSE and
    /// correlation, and the open-loop image and reward error at every horizon step (posterior on the
    /// first `--context` frames, then the prior with the recorded actions). Writes
    /// `eval/held_out.json` and an open-loop grid `eval/open_loop.png` in the run directory.
    Eval(EvalArgs),
}

/// Arguments of `lodac world-model eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The world-model run directory (`lodac world-model train`).
    #[arg(long)]
    pub run: PathBuf,
    /// Held-out episodes: a dataset folder the model was not trained on (e.g. `lodac dataset make` with
    /// another `--set run.seed=...`). Default: the training dataset, which measures the fit, not the
    /// generalisation.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Sequences to evaluate.
    #[arg(long, default_value_t = 64)]
    pub sequences: usize,
    /// Frames given to the posterior before the open loop (Dreamer and LOMPO: 5).
    #[arg(long, default_value_t = 5)]
    pub context: usize,
    /// Open-loop horizon `L` (each sequence is `context + L` frames).
    #[arg(long, default_value_t = 10)]
    pub horizon: usize,
    /// Seed of the sequence sampling and the posterior and prior noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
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
    /// Resume from the checkpoint of this step, one of the older ones kept in
    /// `checkpoints/history/` (implies `--resume`): for a run that went bad before its last good
    /// checkpoint, such as one resumed at a learning rate that wrecked the weights. The later
    /// checkpoints are dropped.
    #[arg(long, value_name = "STEP", conflicts_with = "force")]
    pub resume_from: Option<u64>,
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
        WorldModelCommand::Eval(args) => eval(args),
    }
}

/// A trained world model loaded from its run directory, with the run's configuration and the dataset
/// it was trained on.
pub struct TrainedWorldModel {
    /// The networks.
    pub model: lodac_nn::WorldModel,
    /// The training dataset's folder (from `dataset.txt`).
    pub dataset: PathBuf,
    /// SHA-256 of the checkpoint file.
    pub checkpoint_sha256: String,
}

/// Load the model of a `world-model train` run directory.
pub fn load_trained(
    run_dir: &Path,
    device: &lodac_nn::Device,
) -> anyhow::Result<TrainedWorldModel> {
    let config = crate::config::load_run_config(run_dir)?;
    let dataset_file = run_dir.join("dataset.txt");
    let dataset = PathBuf::from(
        std::fs::read_to_string(&dataset_file)
            .with_context(|| format!("{}: not a world-model run directory", run_dir.display()))?
            .trim(),
    );
    let checkpoint = checkpoint_path(run_dir);
    anyhow::ensure!(
        checkpoint.is_file(),
        "{}: no checkpoint (was `lodac world-model train` run to its first checkpoint?)",
        checkpoint.display()
    );
    let action_dim = lodac_nn::CheckpointReader::open(&checkpoint)?
        .meta()
        .config
        .get("action_dim")
        .and_then(serde_json::Value::as_u64)
        .with_context(|| format!("{}: no action_dim in its metadata", checkpoint.display()))?
        as usize;
    let mut learner = lodac_nn::seeded(device, 0, || {
        WorldModelLearner::new(config.world_model.clone(), action_dim, device)
    })?;
    learner
        .load(&checkpoint)
        .with_context(|| format!("loading {}", checkpoint.display()))?;
    let bytes = std::fs::read(&checkpoint)?;
    Ok(TrainedWorldModel {
        model: learner.model().clone(),
        dataset,
        checkpoint_sha256: lodac_core::fs::sha256_hex(&bytes),
    })
}

/// The model of a world-model run and a dataset to measure it on: `dataset`, or the one it was trained
/// on (checked against the task revision and the model's action size). Returns the folder used too.
pub fn load_with_dataset(
    run_dir: &Path,
    dataset: Option<&Path>,
    device: &lodac_nn::Device,
) -> anyhow::Result<(TrainedWorldModel, lodac_data::Dataset, PathBuf)> {
    let trained = load_trained(run_dir, device)?;
    let folder = dataset.map_or_else(|| trained.dataset.clone(), Path::to_path_buf);
    let data = lodac_algos::datasets::load_dataset(&folder)?;
    anyhow::ensure!(
        data.action_dim() == trained.model.rssm.action_size(),
        "{}: actions of size {}, the world model {} takes {}",
        folder.display(),
        data.action_dim(),
        run_dir.display(),
        trained.model.rssm.action_size()
    );
    Ok((trained, data, folder))
}

fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let device = crate::config::run_device(&args.run)?;
    let (trained, dataset, folder) =
        load_with_dataset(&args.run, args.dataset.as_deref(), &device)?;
    anyhow::ensure!(
        args.context >= 1 && args.horizon >= 1,
        "--context and --horizon must be >= 1"
    );
    let seq_len = args.context + args.horizon;
    let seeds = SeedTree::new(args.seed).child("world_model_eval");
    let mut rng = seeds.child("sample").rng();
    let per_batch = 16.min(args.sequences.max(1));
    let mut batches = Vec::new();
    let mut left = args.sequences;
    while left > 0 {
        let n = per_batch.min(left);
        let sample = dataset.sample_sequences(&mut rng, n, seq_len)?;
        batches.push(WmBatch::from(&sample));
        left -= n;
    }
    let mut noise = seeds.child("noise").rng();
    let errors = lodac_algos::world_model::held_out_errors(
        &trained.model,
        &batches,
        args.context,
        &mut noise,
        &device,
    );
    let out = args.run.join("eval");
    std::fs::create_dir_all(&out)?;
    let report = serde_json::json!({
        "dataset": std::fs::canonicalize(&folder)?.display().to_string(),
        "held_out": args.dataset.is_some(),
        "seed": args.seed,
        "seq_len": seq_len,
        "errors": errors,
    });
    lodac_core::fs::atomic_write(
        out.join("held_out.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    if let Some(first) = batches.first() {
        let shown = WmBatch {
            batch: first.batch.min(4),
            ..first.clone()
        };
        let frames = shown.batch * seq_len;
        let frame = shown.height * shown.width * 3;
        let shown = WmBatch {
            image: shown.image[..frames * frame].to_vec(),
            action: shown.action[..frames * shown.action_dim].to_vec(),
            reward: shown.reward[..frames].to_vec(),
            is_first: shown.is_first[..frames].to_vec(),
            ..shown
        };
        let grid = open_loop(&trained.model, &shown, args.context, &mut noise, &device);
        let (rgb, h, w) = grid.grid();
        lodac_eval::plot::write_png(&out.join("open_loop.png"), w as u32, h as u32, &rgb)?;
    }
    outln!(
        "world model {} on {} ({}): {} sequences of {} frames",
        args.run.display(),
        folder.display(),
        if args.dataset.is_some() {
            "held out"
        } else {
            "training data"
        },
        errors.sequences,
        seq_len
    );
    outln!(
        "  reconstruction image MSE {:.5}; reward RMSE {:.4}, correlation {:.3}",
        errors.recon_image_mse,
        errors.recon_reward_rmse,
        errors.recon_reward_corr
    );
    outln!("  open loop after {} frames:", args.context);
    outln!(
        "  {:>4} {:>12} {:>12} {:>12} {:>12}",
        "step",
        "image MSE",
        "last frame",
        "mean image",
        "reward RMSE"
    );
    for h in 0..errors.open_loop_image_mse.len() {
        outln!(
            "  {:>4} {:>12.5} {:>12.5} {:>12.5} {:>12.4}",
            h + 1,
            errors.open_loop_image_mse[h],
            errors.open_loop_last_frame_mse[h],
            errors.open_loop_mean_image_mse[h],
            errors.open_loop_reward_rmse[h]
        );
    }
    outln!("  (baselines on the same frames: the last context frame repeated, and the mean image)");
    outln!("  report {}", out.join("held_out.json").display());
    Ok(())
}

/// The checkpoint of a world-model run directory.
pub fn checkpoint_path(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints").join("world_model.safetensors")
}

pub fn train(args: TrainArgs) -> anyhow::Result<()> {
    let resolved = resolve_args(&args.config)?;
    let config = resolved.value.clone();
    // Before the dataset is read or any folder made: a device this build or machine lacks is an error.
    let device = crate::config::device_of(&config)?;
    let wm = config.world_model.clone();
    let dataset = lodac_algos::datasets::load_dataset(&args.dataset)?;
    let default_name = format!(
        "world-model-{}-seed{}",
        args.dataset
            .file_name()
            .map_or("dataset".into(), |n| n.to_string_lossy().into_owned()),
        config.run.seed
    );
    let dir = args.run.dir(&config.run.runs_dir, &default_name);
    // `world_model.steps` may grow on --resume: the loop continues from the checkpoint, and every
    // update draws its batch from its own stream (`step.index(n)`), so the extended run equals one
    // configured with the longer length from the start.
    let mut run_args = args.run.clone();
    run_args.resume |= args.resume_from.is_some();
    let run_dir = crate::cmd::open_run_dir(
        &dir,
        run_args.reuse(),
        &resolved.to_toml(),
        // The learning rate may change too, to continue a run that diverged from its last good
        // checkpoint.
        &["world_model.steps", "world_model.lr"],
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
    let mut learner = lodac_nn::seeded(&device, wm_seeds.child("init").seed_u64(), || {
        WorldModelLearner::new(wm.clone(), dataset.action_dim(), &device)
    })?;
    let checkpoint = checkpoint_path(run_dir.path());
    // A checkpoint is first written as pending and becomes the checkpoint only when its weights give a
    // finite loss at the next update: a run that diverges (its loss is the first to show it, one update
    // after the weights went bad) then never names, or resumes from, the weights that diverged. A
    // pending file left by a killed run was never checked: drop it.
    let pending = checkpoint.with_file_name("world_model.pending.safetensors");
    lodac_core::fs::remove_if_present(&pending)
        .with_context(|| format!("removing {}", pending.display()))?;
    if let Some(step) = args.resume_from {
        crate::cmd::go_back_to_checkpoint(&checkpoint, step)?;
    }
    // The checkpoints before the current one (`--resume-from`), and the steps of the current and
    // the pending one.
    let history = History::new(checkpoint.parent().context("checkpoint folder")?);
    // Interrupted before its first checkpoint, a resumed run starts over, and so do its logs.
    let checkpoint_step = if run_dir.resumed() && checkpoint.is_file() {
        learner
            .load(&checkpoint)
            .with_context(|| format!("resuming from {}", checkpoint.display()))?;
        Some(learner.step)
    } else {
        None
    };
    let mut current_step = checkpoint_step;
    if let Some(step) = checkpoint_step
        && crate::cmd::changes_a_learning_rate(run_dir.changed_keys())
    {
        history
            .pin(step, &[&checkpoint])
            .with_context(|| format!("pinning {} in the history", checkpoint.display()))?;
    }
    let mut pending_step = None;
    let mut metrics = Metrics::for_run(run_dir.path(), run_dir.resumed(), checkpoint_step)?;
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
    progress.resume_at(learner.step);
    let started = std::time::Instant::now();
    let first_step = learner.step;
    let step_seeds = wm_seeds.child("step");
    let inject_nan_at = lodac_algos::offline::injected_nan_update()?;
    while learner.step < wm.steps {
        let mut rng = step_seeds.index(learner.step).rng();
        let mut sample = dataset.sample_sequences(&mut rng, wm.batch, wm.seq_len)?;
        if inject_nan_at == Some(learner.step + 1) {
            sample.reward[0] = f32::NAN;
        }
        let batch = WmBatch::from(&sample);
        let m = learner.train_step(&batch, &mut rng).map_err(|e| {
            if checkpoint.is_file() {
                anyhow::anyhow!(
                    "{e}; the last good checkpoint (its weights gave a sane loss) is {} (step \
                     {}; `--resume` continues from it, e.g. with a lower `world_model.lr`){}",
                    checkpoint.display(),
                    current_step.map_or("?".to_string(), |s| s.to_string()),
                    history.describe().map_or(String::new(), |h| format!("; {h}"))
                )
            } else {
                anyhow::anyhow!(
                    "{e}; no checkpoint has been written yet (the first comes at step {}), so start \
                     again with other settings (`--force`), e.g. a lower `world_model.lr`",
                    if wm.checkpoint_every > 0 { wm.checkpoint_every } else { wm.steps }
                )
            }
        })?;
        if let Some(promoted) = pending_step.take() {
            archive(&history, &checkpoint, current_step)?;
            std::fs::rename(&pending, &checkpoint)
                .with_context(|| format!("promoting {}", pending.display()))?;
            current_step = Some(promoted);
        }
        let step = learner.step;
        let rate = (step - first_step) as f64 / started.elapsed().as_secs_f64().max(1e-9);
        log_metrics(&mut metrics, step, &m, rate)?;
        progress.set_position(step);
        progress.set_message(format!("loss {:.1} kl {:.2}", m.loss, m.kl));
        // 0 means never (`image_every`) and only at the end (`checkpoint_every`).
        if wm.image_every > 0 && (step.is_multiple_of(wm.image_every) || step == wm.steps) {
            let context = 5.min(wm.seq_len - 1);
            let mut rng = wm_seeds.child("open_loop").index(step).rng();
            let prediction = open_loop(learner.model(), &batch, context, &mut rng, &device);
            let (rgb, height, width) = prediction.grid();
            metrics.image("open_loop", step, width as u32, height as u32, &rgb)?;
        }
        let stopping = args.stop_after.is_some_and(|n| step - first_step >= n);
        if (wm.checkpoint_every > 0 && step.is_multiple_of(wm.checkpoint_every))
            || step == wm.steps
            || stopping
        {
            metrics.flush()?;
            // The last update's weights are the run's result: no next update checks them.
            let last = step == wm.steps || stopping;
            if last {
                archive(&history, &checkpoint, current_step)?;
                learner.save(&checkpoint)?;
                current_step = Some(step);
            } else {
                learner.save(&pending)?;
                pending_step = Some(step);
            }
            run_dir.write_seeds(&seeds)?;
        }
        if stopping {
            break;
        }
    }
    progress.finish();
    metrics.flush()?;
    outln!(
        "world model: {} updates ({} this run) in {:.0} s; checkpoint {}",
        learner.step,
        learner.step - first_step,
        started.elapsed().as_secs_f64(),
        checkpoint.display()
    );
    Ok(())
}

/// Keep the current checkpoint (of `step`, if there is one) in the history before a newer one
/// replaces it.
fn archive(history: &History, checkpoint: &Path, step: Option<u64>) -> anyhow::Result<()> {
    if let Some(step) = step.filter(|_| checkpoint.is_file()) {
        history
            .archive(step, &[checkpoint])
            .with_context(|| format!("keeping the checkpoint of step {step} in the history"))?;
    }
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
            ("speed/updates_per_sec", rate),
        ],
    )?;
    Ok(())
}
