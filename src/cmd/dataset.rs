//! `lodac dataset make | inspect | validate`: generate an offline dataset, look at it, check it.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use lodac_core::SeedTree;
use lodac_data::{
    Dataset, DatasetKind, DatasetWriter, Inspection, Manifest, PenaltySeed, Policy,
    ReferenceReturns, Seeds, StochasticReward, StochasticRewardInfo, calibrate_r_bar,
    clean_rewards, collect_episodes, inspect, mean_return, relabel, validate,
};
use lodac_eval::plot::{Marker, histogram_png, write_png};

use crate::cli::ConfigArgs;
use crate::config::resolve_args;

/// `lodac dataset ...`
#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Generate a dataset by rolling out a policy in a task: V-D4RL-style npz episodes (images, actions,
    /// rewards, flags, states, physics states) and manifest.json with return statistics and the reference
    /// returns of normalized scores. With --stochastic, the rewards are relabelled offline with App. B's
    /// `r - lambda * 1{r > r_bar} * Bernoulli(p0)`, `r_bar` calibrated so that about half of the
    /// transitions exceed it, the draws recorded by seed. (SAC behaviour policies, i.e. the
    /// expert / medium / expert_replay kinds, are not available yet.)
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

/// Which policy generates `dataset make`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum GeneratorPolicy {
    /// Uniform random actions.
    Random,
    /// The task's scripted policy (point_mass_risky: the safe detour; cartpole_swingup: swing up;
    /// walker_walk: stand).
    Scripted,
}

/// Arguments of `lodac dataset make`.
#[derive(Debug, Args)]
pub struct MakeArgs {
    /// Task name (default: the configuration's `env.task`).
    #[arg(long)]
    pub task: Option<String>,
    /// The behaviour policy.
    #[arg(long, value_enum)]
    pub policy: GeneratorPolicy,
    /// Number of transitions (the last episode is cut to make it exact).
    #[arg(long, default_value_t = 100_000)]
    pub transitions: usize,
    /// Relabel rewards with the stochastic reward of App. B (lambda and p0 from `env.stochastic_reward`,
    /// r_bar from `env.stochastic_reward.r_bar` or calibrated on this dataset).
    #[arg(long)]
    pub stochastic: bool,
    /// Episodes for each reference return (random policy and scripted policy), on the deterministic task.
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
            print!("{}", describe(&dir, &summary));
            let out = out.unwrap_or_else(|| sibling(&dir, "inspect"));
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            draw(&dataset, &summary, &out)?;
            println!("plots: {}", out.display());
        }
        DatasetCommand::Validate { dir } => {
            let v = validate(&dir)?;
            println!(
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

fn make(args: MakeArgs) -> anyhow::Result<()> {
    let config = resolve_args(&args.config)?.value;
    let task = args.task.unwrap_or_else(|| config.env.task.clone());
    let mut env_config = config.env.clone();
    // Generation records the task's own rewards; App. B is applied offline below, once per transition.
    env_config.stochastic_reward.enabled = false;
    let make_env = || lodac_envs::make(&task, &env_config);
    let action_dim = make_env()?.action_spec().dim;
    let scripted = lodac_envs::scripted_policy(&task);
    let random_policy =
        |seed: u64| -> Policy { Box::new(lodac_envs::random_policy(action_dim, seed)) };
    let seeds = SeedTree::new(config.run.seed);
    let data_seeds = seeds.child("dataset");
    let started = std::time::Instant::now();
    let mut episodes = match args.policy {
        GeneratorPolicy::Random => collect_episodes(
            make_env,
            |i| random_policy(data_seeds.child("policy").index(i).seed_u64()),
            args.transitions,
            &data_seeds,
        )?,
        GeneratorPolicy::Scripted => {
            let policy =
                scripted.with_context(|| format!("task `{task}` has no scripted policy"))?;
            collect_episodes(
                make_env,
                |_| Box::new(policy),
                args.transitions,
                &data_seeds,
            )?
        }
    };
    tracing::info!(
        "{task}: {} episodes, {} transitions in {:.1} s",
        episodes.len(),
        args.transitions,
        started.elapsed().as_secs_f64()
    );

    let reference = seeds.child("reference");
    let random_return = mean_return(
        make_env,
        |i| random_policy(reference.child("random_policy").index(i).seed_u64()),
        args.reference_episodes,
        &reference.child("random"),
    )?;
    let expert_return = match scripted {
        Some(policy) => Some(mean_return(
            make_env,
            |_| Box::new(policy),
            args.reference_episodes,
            &reference.child("scripted"),
        )?),
        None => None,
    };

    let mut stochastic = StochasticRewardInfo {
        lambda: config.env.stochastic_reward.lambda,
        p0: config.env.stochastic_reward.p0,
        ..StochasticRewardInfo::default()
    };
    if args.stochastic {
        let clean = clean_rewards(&episodes);
        let (r_bar, calibrated) = match config.env.stochastic_reward.r_bar {
            Some(r_bar) => (r_bar, false),
            None => (calibrate_r_bar(&clean)?.r_bar, true),
        };
        let params = StochasticReward {
            lambda: stochastic.lambda,
            p0: stochastic.p0,
            r_bar,
        };
        let penalty = data_seeds.child("penalty");
        let stats = relabel(&mut episodes, &params, &mut penalty.rng())?;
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
        stochastic.enabled = true;
        stochastic.r_bar = Some(r_bar);
        stochastic.penalty_seed = Some(PenaltySeed {
            master: config.run.seed,
            path: penalty.path().to_string(),
        });
        stochastic.fraction_above = Some(stats.fraction_above);
        stochastic.penalised = Some(stats.penalised);
    }

    let mut writer = DatasetWriter::create(&args.out)?;
    for episode in &episodes {
        writer.push(episode)?;
    }
    let seeds_record = Seeds {
        master: config.run.seed,
        streams: seeds.used_streams(),
    };
    let mut manifest = Manifest::describe(&task, DatasetKind::Other, seeds_record, &episodes)?;
    manifest.stochastic_reward = stochastic;
    manifest.reference_returns = ReferenceReturns {
        random: Some(random_return),
        expert: expert_return,
    };
    let dest = writer.finish(&manifest)?;
    println!(
        "{}: {} episodes, {} transitions; return mean {:.3}, CVaR_0.7 {:.3}; reference returns: random {:.3}, scripted {}",
        dest.display(),
        manifest.episodes,
        manifest.transitions,
        manifest.returns.mean,
        manifest.returns.cvar_0_7,
        random_return,
        expert_return.map_or("n/a".to_string(), |r| format!("{r:.3}"))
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
