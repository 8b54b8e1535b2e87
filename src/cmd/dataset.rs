//! `lodac dataset make | inspect | validate`: generate an offline dataset, look at it, check it.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{ArgGroup, Args, Subcommand};
use lodac_data::{Dataset, Inspection, inspect, validate};
use lodac_eval::plot::{Marker, histogram_png, write_png};

use crate::cli::ConfigArgs;
use crate::config::resolve_args;
use lodac_algos::datasets::{
    Behaviour, DatasetSummary, GeneratorPolicy, MakeDatasetOptions, ReplayPart, SacKind, kind_name,
    make_dataset,
};
use lodac_log::Progress;

/// `lodac dataset ...`
#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Generate a dataset: V-D4RL-style npz episodes (images, actions, rewards, flags, states, physics
    /// states) and manifest.json with return statistics and the reference returns of normalized scores.
    /// The behaviour is a policy (--policy random|scripted) or a SAC behaviour run (--kind ... --from
    /// RUN_DIR, see --kind). With --stochastic, the rewards are relabelled offline with App. B's
    /// `r - lambda * 1{r > r_bar} * Bernoulli(p0)`, `r_bar` calibrated so that about half of the
    /// transitions exceed it, the draws recorded by seed.
    Make(MakeArgs),
    /// Summarise a dataset folder (ours or a V-D4RL 64 px folder): counts, return statistics (mean,
    /// CVaR_0.7, min, max), fraction of rewards above r_bar, and PNG histograms and a contact sheet.
    Inspect {
        /// The dataset folder (npz episodes, optionally manifest.json).
        dir: PathBuf,
        /// Where to write `reward_histogram.png`, `return_histogram.png` and `frames.png`
        /// (default: `<dir>-inspect` next to the dataset, so the dataset itself is never modified).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Histogram bins.
        #[arg(long, default_value_t = 40)]
        bins: usize,
        /// Threshold of the stochastic reward to report the fraction above (default: the manifest's).
        #[arg(long)]
        r_bar: Option<f32>,
    },
    /// Run every check on a dataset folder (keys, dtypes, shapes, lengths, flags, finite values, the
    /// manifest's counts and penalties); exits non-zero naming the first problem.
    Validate {
        /// The dataset folder.
        dir: PathBuf,
    },
}

/// Arguments of `lodac dataset make`.
#[derive(Debug, Args)]
#[command(group(ArgGroup::new("behaviour").required(true).args(["policy", "kind"])))]
pub struct MakeArgs {
    /// Task name (default: the SAC run's task with --from, else the configuration's `env.task`). With
    /// --from it must be the run's task.
    #[arg(long)]
    pub task: Option<String>,
    /// A policy to roll out (not with --kind).
    #[arg(long, value_enum)]
    pub policy: Option<GeneratorPolicy>,
    /// A dataset from the SAC behaviour run given by --from (not with --policy). expert: the run's final
    /// policy, i.e. the last entry of checkpoints/policies.json, rolled out; medium: the saved checkpoint
    /// whose evaluation return is closest to half the expert's, rolled out; expert_replay: the run's
    /// recorded training episodes (episodes/train-*.json, see --replay-part), re-rendered from their
    /// physics states.
    #[arg(long, value_enum, requires = "from")]
    pub kind: Option<SacKind>,
    /// The SAC behaviour run directory (`lodac behaviour train --run-dir`) for --kind.
    #[arg(long, value_name = "SAC_RUN_DIR", requires = "kind")]
    pub from: Option<PathBuf>,
    /// Number of transitions (the last episode is cut to make it exact). expert_replay: an error if the
    /// run recorded fewer.
    #[arg(long, default_value_t = 100_000)]
    pub transitions: usize,
    /// Relabel rewards with the stochastic reward of App. B (lambda and p0 from `env.stochastic_reward`,
    /// r_bar from `env.stochastic_reward.r_bar` or calibrated on this dataset).
    #[arg(long)]
    pub stochastic: bool,
    /// expert / medium: act with the SAC policy's deterministic tanh(mean) (the action its evaluations
    /// used) instead of sampling from its tanh-Gaussian (the default, as SAC collects data). Deterministic
    /// actions are a function of the state, so such data cannot teach a world model what actions do.
    #[arg(long)]
    pub deterministic_actions: bool,
    /// Sampled actions are the default now; this flag is accepted for old scripts and does nothing.
    #[arg(long, hide = true, conflicts_with = "deterministic_actions")]
    pub sample_actions: bool,
    /// expert_replay: which recorded training episodes to take (spread: evenly over the whole run, as a
    /// uniform sample of a replay buffer holding the whole run; first; last).
    #[arg(long, value_enum, default_value = "spread")]
    pub replay_part: ReplayPart,
    /// Episodes for each reference return (random policy; expert: the final SAC policy with --from, else
    /// the scripted policy), on the deterministic task.
    #[arg(long, default_value_t = 20)]
    pub reference_episodes: u64,
    /// The dataset folder to create (it must not exist; written to a temporary folder and renamed when
    /// complete).
    #[arg(long)]
    pub out: PathBuf,
    /// Configuration layers (`run.seed`, `[env]`).
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// Run a `dataset` subcommand.
pub fn run(command: DatasetCommand) -> anyhow::Result<()> {
    match command {
        DatasetCommand::Make(args) => make(args)?,
        DatasetCommand::Inspect {
            dir,
            out,
            bins,
            r_bar,
        } => {
            let dataset = Dataset::load(&dir)?;
            let summary = inspect(&dataset, bins, r_bar)?;
            out!("{}", describe(&dir, &summary));
            // Inspecting old data is fine; training on it is refused (`load_dataset`).
            if let Some(manifest) = dataset.manifest()
                && let Err(e) = lodac_algos::datasets::check_task_revision(manifest, &dir)
            {
                outln!("  warning: {e:#}");
            }
            let out = out.unwrap_or_else(|| sibling(&dir, "inspect"));
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            draw(&dataset, &summary, &out)?;
            outln!("plots: {}", out.display());
        }
        DatasetCommand::Validate { dir } => {
            let v = validate(&dir)?;
            outln!(
                "{}: ok ({} episodes, {} transitions, manifest {}, {} other entries ignored)",
                dir.display(),
                v.episodes,
                v.transitions,
                if v.manifest { "checked" } else { "absent" },
                v.ignored
            );
        }
    }
    Ok(())
}

/// [`make_dataset`] with a progress bar on stderr over the collected transitions. The caller holds
/// the claim on `opts.out` ([`super::claim_dir`]: `lodac dataset make` takes it, the pipeline's
/// dataset stage runs under it), so the `.partial-` folders that killed generations left beside it
/// are stale and removed first.
pub fn make_dataset_with_progress(opts: &MakeDatasetOptions) -> anyhow::Result<DatasetSummary> {
    for stale in lodac_data::remove_stale_partials(&opts.out)? {
        tracing::info!(
            "removed {}: the unfinished folder of a killed generation",
            stale.display()
        );
    }
    let total = opts.transitions as u64;
    let mut bar: Option<Progress> = None;
    let summary = make_dataset(opts, &mut |label, n| {
        let bar = bar.get_or_insert_with(|| Progress::new(total, label));
        bar.set_position(n);
        if n >= total {
            bar.finish();
        }
    });
    if let Some(bar) = bar.as_mut() {
        bar.finish();
    }
    summary
}

fn make(args: MakeArgs) -> anyhow::Result<()> {
    let config = resolve_args(&args.config)?.value;
    let behaviour = match (args.policy, args.kind, args.from) {
        (Some(policy), None, None) => Behaviour::Policy(policy),
        (None, Some(kind), Some(run_dir)) => Behaviour::Sac { kind, run_dir },
        // clap enforces exactly one of --policy and --kind, and --kind with --from.
        _ => anyhow::bail!("give either --policy, or --kind with --from"),
    };
    // Two processes making one folder would each collect it whole and the second would fail at the
    // end; the claim makes the second refuse at once, naming the first (as the pipeline's stages do).
    let claim = super::claim_dir(&args.out);
    let _claim = match lodac_log::run_dir::lock_folder(&claim) {
        Ok(claim) => claim,
        Err(lodac_log::run_dir::RunDirError::Locked(_, pid)) => anyhow::bail!(
            "{} is being made by another lodac process{} (its claim {}/.lock); wait for it to finish, or stop it and run this again",
            args.out.display(),
            pid.map_or(String::new(), |pid| format!(", pid {pid}")),
            claim.display()
        ),
        Err(e) => return Err(e.into()),
    };
    let summary = make_dataset_with_progress(&MakeDatasetOptions {
        seed: config.run.seed,
        env: config.env,
        task: args.task,
        behaviour,
        transitions: args.transitions,
        stochastic: args.stochastic,
        deterministic_actions: args.deterministic_actions,
        replay_part: args.replay_part,
        reference_episodes: args.reference_episodes,
        out: args.out,
    })?;
    let m = &summary.manifest;
    let r = m.reference_returns;
    let show = |v: Option<f64>| v.map_or("n/a".to_string(), |r| format!("{r:.3}"));
    outln!(
        "{}: {} {}, {} episodes, {} transitions in {:.1} s ({:.1} s collecting); return mean {:.3}, CVaR_0.7 {:.3}; reference returns: random {}, expert {}",
        summary.dir.display(),
        m.task,
        kind_name(m.kind),
        m.episodes,
        m.transitions,
        summary.total_secs,
        summary.collect_secs,
        m.returns.mean,
        m.returns.cvar_0_7,
        show(r.random),
        show(r.expert)
    );
    Ok(())
}

fn sibling(dir: &Path, suffix: &str) -> PathBuf {
    let name = dir
        .file_name()
        .map_or("dataset".into(), |n| n.to_string_lossy().into_owned());
    dir.with_file_name(format!("{name}-{suffix}"))
}

fn describe(dir: &Path, s: &Inspection) -> String {
    let mut out = format!(
        "{}\n  episodes {}  transitions {}  episode rows {}..{}\n  return  mean {:.3}  CVaR_0.7 {:.3}  min {:.3}  max {:.3}  std {:.3}\n",
        dir.display(),
        s.episodes,
        s.transitions,
        s.min_len,
        s.max_len,
        s.returns.mean,
        s.returns.cvar_0_7,
        s.returns.min,
        s.returns.max,
        s.returns.std
    );
    if let Some(c) = &s.returns_clean {
        out.push_str(&format!(
            "  clean return  mean {:.3}  CVaR_0.7 {:.3}\n",
            c.mean, c.cvar_0_7
        ));
    }
    if let (Some(r_bar), Some(f)) = (s.r_bar, s.fraction_above_r_bar) {
        out.push_str(&format!(
            "  r_bar {r_bar:.4}: {:.1}% of transitions above\n",
            100.0 * f
        ));
    }
    if let Some(p) = s.fraction_penalised {
        out.push_str(&format!("  penalised transitions {:.2}%\n", 100.0 * p));
    }
    out
}

fn draw(dataset: &Dataset, s: &Inspection, out: &Path) -> anyhow::Result<()> {
    let mut reward_markers = Vec::new();
    if let Some(r_bar) = s.r_bar {
        reward_markers.push(Marker {
            label: "r_bar".into(),
            x: f64::from(r_bar),
        });
    }
    let h = &s.reward_histogram;
    histogram_png(
        &out.join("reward_histogram.png"),
        "per-transition reward",
        "reward",
        &h.edges,
        &h.counts,
        &reward_markers,
    )?;
    let h = &s.return_histogram;
    let markers = [
        Marker {
            label: "mean".into(),
            x: s.returns.mean,
        },
        Marker {
            label: "CVaR_0.7".into(),
            x: s.returns.cvar_0_7,
        },
    ];
    histogram_png(
        &out.join("return_histogram.png"),
        "episode return",
        "return",
        &h.edges,
        &h.counts,
        &markers,
    )?;
    // A contact sheet: 10 frames evenly spaced over each of the first 4 episodes, one row per episode.
    let (height, width) = dataset.image_size();
    let rows: Vec<_> = dataset.episodes().iter().take(4).collect();
    let cols = 10;
    let (sheet_w, sheet_h) = (cols * width, rows.len() * height);
    let mut sheet = vec![255u8; sheet_w * sheet_h * 3];
    for (r, episode) in rows.iter().enumerate() {
        for c in 0..cols {
            let t = c * (episode.len() - 1) / (cols - 1).max(1);
            let frame = episode.frame(t);
            for y in 0..height {
                let src = &frame[y * width * 3..(y + 1) * width * 3];
                let dst = ((r * height + y) * sheet_w + c * width) * 3;
                sheet[dst..dst + width * 3].copy_from_slice(src);
            }
        }
    }
    write_png(
        &out.join("frames.png"),
        sheet_w as u32,
        sheet_h as u32,
        &sheet,
    )?;
    Ok(())
}
