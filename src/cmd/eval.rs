//! `lodac eval`: the paper's evaluation protocol (section 5.2) for a trained agent: episodes in the real
//! environment from pixels (encoder + posterior filter online, the actor's deterministic action), on
//! the deterministic and on the stochastic reward, with per-episode seeds.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use lodac_algos::offline::{EvalEpisode, agent_checkpoint, evaluate_protocol, render_episode};
use lodac_core::SeedTree;
use lodac_data::{Histogram, Manifest};
use lodac_envs::EnvConfig;
use lodac_eval::plot::{Marker, histogram_png};
use lodac_eval::report::{ReturnSummary, summarize};
use serde::{Deserialize, Serialize};

use lodac_algos::LatentAgent;

use crate::cmd::agent::{AgentInputs, build_agent, dataset_env, read_inputs};
use crate::cmd::world_model::TrainedWorldModel;
use crate::config::LodacConfig;

/// Arguments of `lodac eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The agent run directory (`lodac agent train`).
    #[arg(long)]
    pub run: PathBuf,
    /// Episodes per reward (the paper: 100).
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Seed of the evaluation episodes (reset states, stochastic penalties, posterior noise); the
    /// training-time evaluations use other streams.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Skip the GIFs of the best and worst episodes.
    #[arg(long)]
    pub no_gif: bool,
}

/// One reward setting's results.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RewardEval {
    /// `deterministic` or `stochastic`.
    pub reward: String,
    /// The statistics.
    pub summary: ReturnSummary,
    /// Every episode's return, in seed order.
    pub returns: Vec<f64>,
    /// Every episode's clean (deterministic) return.
    pub clean_returns: Vec<f64>,
    /// Every episode's steps exposed to the task's own risk (e.g. inside `point_mass_risky`'s red disk);
    /// all zero on tasks without one.
    #[serde(default)]
    pub risk_steps: Vec<u32>,
    /// Reset seeds.
    pub seeds: Vec<u64>,
}

/// `eval/report.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalReport {
    /// The algorithm.
    pub algo: String,
    /// Task.
    pub task: String,
    /// Reference returns used for the normalized scores: (random, expert).
    pub reference: Option<(f64, f64)>,
    /// Deterministic, then stochastic reward.
    pub results: Vec<RewardEval>,
}

impl RewardEval {
    /// Mean steps per episode exposed to `task`'s own risk; `None` on tasks without a risk region (their
    /// counts are all zero by construction, not by the policy's choice) and without episodes.
    pub fn mean_risk_steps(&self, task: &str) -> Option<f64> {
        if !has_risk_region(task) || self.risk_steps.is_empty() {
            return None;
        }
        let total: f64 = self.risk_steps.iter().map(|&s| f64::from(s)).sum();
        Some(total / self.risk_steps.len() as f64)
    }
}

/// Whether `task` has a region where its own random penalty can strike, whose steps the evaluation
/// counts (`StepInfo::risk_steps`): only point_mass_risky's red disk.
pub fn has_risk_region(task: &str) -> bool {
    task == lodac_envs::point_mass_risky::NAME
}

/// A table cell: one decimal, or `-` for a missing value.
pub fn cell(x: Option<f64>) -> String {
    x.map_or("-".to_string(), |v| format!("{v:.1}"))
}

/// A trained agent with everything it was trained on.
pub struct LoadedAgent {
    /// Its `inputs.json`.
    pub inputs: AgentInputs,
    /// Its resolved configuration.
    pub config: LodacConfig,
    /// Its world model.
    pub trained: TrainedWorldModel,
    /// Its dataset's manifest (checked against the task revision), if the dataset has one.
    pub manifest: Option<Manifest>,
    /// The agent, loaded from `checkpoints/agent.safetensors`.
    pub agent: Box<dyn LatentAgent>,
    /// The device of its `run.device`, where the agent and its world model were loaded.
    pub device: lodac_nn::Device,
}

/// Load the agent of a `lodac agent train` run directory, its world model and its dataset's manifest,
/// on the device its configuration names.
pub fn load_agent(run: &Path) -> anyhow::Result<LoadedAgent> {
    let inputs = read_inputs(run)?;
    let config = crate::config::load_run_config(run)?;
    let device = crate::config::device_of(&config)?;
    let trained = crate::cmd::world_model::load_trained(&inputs.world_model, &device)?;
    let manifest_path = inputs.dataset.join("manifest.json");
    let manifest = if manifest_path.is_file() {
        let manifest = Manifest::read(&manifest_path)?;
        lodac_algos::datasets::check_task_revision(&manifest, &inputs.dataset)?;
        Some(manifest)
    } else {
        None
    };
    let model = &trained.model;
    let feat_dim = model.rssm.deter_size() + model.rssm.stoch_size();
    let action_dim = model.rssm.action_size();
    let seeds = SeedTree::new(config.run.seed).child("agent");
    let (mut agent, _) = build_agent(inputs.algo, &config, feat_dim, action_dim, &seeds, &device)?;
    let reader = lodac_nn::CheckpointReader::open(agent_checkpoint(run))
        .with_context(|| format!("{}: no trained agent", run.display()))?;
    agent.load_from_checkpoint(&reader)?;
    Ok(LoadedAgent {
        inputs,
        config,
        trained,
        manifest,
        agent,
        device,
    })
}

/// Run `lodac eval`.
pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let report = evaluate(&args)?;
    print_report(&report, &args.run);
    Ok(())
}

/// Evaluate an agent run and write `eval/` in it; returns the report.
pub fn evaluate(args: &EvalArgs) -> anyhow::Result<EvalReport> {
    anyhow::ensure!(args.episodes >= 1, "--episodes must be >= 1");
    let loaded = load_agent(&args.run)?;
    let (config, manifest, device) = (&loaded.config, loaded.manifest.as_ref(), &loaded.device);
    let model = &loaded.trained.model;
    let reference = manifest.and_then(|m| m.reference_returns.pair());
    let out = args.run.join("eval");
    // One evaluator per agent at a time; the lock also clears what a killed one left half-written.
    let _lock = lodac_log::run_dir::lock_folder(&out)?;
    let eval_seeds = SeedTree::new(args.seed).child("eval");
    let env = |stochastic: bool| {
        let mut env = dataset_env(config, manifest, stochastic);
        env.stochastic_reward.seed = eval_seeds.child("penalty").seed_u64();
        env
    };
    let (deterministic, stochastic) = (env(false), env(true));
    let mut policy = |feat: &[f32], n: usize| loaded.agent.mean_action(feat, n);
    // One pass serves both rewards: App. B's reward changes nothing the policy sees, so the
    // deterministic reward's episodes are this pass's with the task's own reward
    // (`EvalEpisode::without_reward_wrapper`, equal to a pass of their own: tested).
    let (reset, episodes) = evaluate_protocol(
        model,
        &stochastic,
        &eval_seeds,
        args.episodes,
        &mut policy,
        device,
    )?;
    let clean: Vec<EvalEpisode> = episodes
        .iter()
        .map(EvalEpisode::without_reward_wrapper)
        .collect();
    let mut results = Vec::new();
    for (name, env, episodes) in [
        ("deterministic", &deterministic, &clean),
        ("stochastic", &stochastic, &episodes),
    ] {
        let returns: Vec<f64> = episodes.iter().map(|e| e.ret).collect();
        let summary = summarize(&returns, reference)?;
        write_outputs(&out.join(name), env, episodes, &summary, !args.no_gif)?;
        results.push(RewardEval {
            reward: name.into(),
            summary,
            clean_returns: episodes.iter().map(|e| e.ret_clean).collect(),
            risk_steps: episodes.iter().map(|e| e.risk_steps).collect(),
            returns,
            seeds: reset.clone(),
        });
    }
    let report = EvalReport {
        algo: loaded.inputs.algo.name().into(),
        task: manifest.map_or(config.env.task.clone(), |m| m.task.clone()),
        reference,
        results,
    };
    lodac_core::fs::atomic_write(
        out.join("report.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    Ok(report)
}

fn write_outputs(
    dir: &Path,
    env: &EnvConfig,
    episodes: &[EvalEpisode],
    summary: &ReturnSummary,
    gifs: bool,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut csv = String::from("episode,seed,return,clean_return,length,penalties,risk_steps\n");
    for (i, e) in episodes.iter().enumerate() {
        csv += &format!(
            "{i},{},{},{},{},{},{}\n",
            e.seed, e.ret, e.ret_clean, e.length, e.penalties, e.risk_steps
        );
    }
    lodac_core::fs::atomic_write(dir.join("returns.csv"), csv)?;
    let returns: Vec<f64> = episodes.iter().map(|e| e.ret).collect();
    let h = Histogram::new(&returns, 30);
    histogram_png(
        &dir.join("return_histogram.png"),
        "Evaluation returns",
        "episode return",
        &h.edges,
        &h.counts,
        &[
            Marker {
                label: format!("mean {:.1}", summary.mean),
                x: summary.mean,
            },
            Marker {
                label: format!("CVaR_0.7 {:.1}", summary.cvar_0_7),
                x: summary.cvar_0_7,
            },
        ],
    )?;
    if env.task == lodac_envs::point_mass_risky::NAME {
        point_mass_paths(&dir.join("paths.png"), episodes)?;
    }
    if gifs {
        let order = |a: &&EvalEpisode, b: &&EvalEpisode| a.ret.total_cmp(&b.ret);
        let best = episodes.iter().max_by(order);
        let worst = episodes.iter().min_by(order);
        for (name, episode) in [("best", best), ("worst", worst)] {
            let Some(episode) = episode else { continue };
            let frames = render_episode(env, episode)?;
            let side = env.image_size as usize;
            lodac_eval::gif::write_gif(
                &dir.join(format!("{name}.gif")),
                &frames,
                side,
                side,
                25,
                3,
            )?;
        }
    }
    Ok(())
}

/// `point_mass_risky`: the first 30 episodes' positions over the risky disk and the goal, the quickest
/// way to see whether a policy cuts through the risk or goes around it.
fn point_mass_paths(path: &Path, episodes: &[EvalEpisode]) -> anyhow::Result<()> {
    use lodac_envs::point_mass_risky::{GOAL, GOAL_RADIUS, RISK_CENTER, RISK_RADIUS};
    let paths: Vec<Vec<(f64, f64)>> = episodes
        .iter()
        .take(30)
        .map(|e| {
            e.physics
                .iter()
                .filter(|s| s.len() >= 2)
                .map(|s| (s[0], s[1]))
                .collect()
        })
        .collect();
    let disks = [
        lodac_eval::plot::Disk {
            label: "risky region".into(),
            center: (RISK_CENTER[0], RISK_CENTER[1]),
            radius: RISK_RADIUS,
            rgb: [220, 40, 40],
        },
        lodac_eval::plot::Disk {
            label: "goal".into(),
            center: (GOAL[0], GOAL[1]),
            radius: GOAL_RADIUS,
            rgb: [40, 180, 60],
        },
    ];
    let title = format!("positions, {} episodes", paths.len());
    lodac_eval::plot::paths_png(path, &title, &paths, &disks, (-1.0, 1.0))?;
    Ok(())
}

fn print_report(report: &EvalReport, run: &Path) {
    outln!("{} on {} ({}):", report.algo, report.task, run.display());
    outln!(
        "  {:<14} {:>9} {:>10} {:>9} {:>9} {:>12} {:>14} {:>11}",
        "reward",
        "episodes",
        "mean",
        "CVaR_0.7",
        "min",
        "normalized",
        "norm. CVaR_0.7",
        "risk steps"
    );
    for r in &report.results {
        let s = &r.summary;
        outln!(
            "  {:<14} {:>9} {:>10.2} {:>9.2} {:>9.2} {:>12} {:>14} {:>11}",
            r.reward,
            s.episodes,
            s.mean,
            s.cvar_0_7,
            s.min,
            cell(s.normalized_mean),
            cell(s.normalized_cvar_0_7),
            cell(r.mean_risk_steps(&report.task))
        );
    }
    outln!("  report {}", run.join("eval/report.json").display());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn risk_steps_are_averaged_on_the_risky_task_and_absent_elsewhere() {
        let returns = vec![1.0, 2.0, 3.0, 4.0];
        let eval = RewardEval {
            reward: "deterministic".into(),
            summary: summarize(&returns, None).expect("summary"),
            clean_returns: returns.clone(),
            returns,
            risk_steps: vec![0, 2, 4, 6],
            seeds: vec![0, 1, 2, 3],
        };
        assert_eq!(eval.mean_risk_steps("point_mass_risky"), Some(3.0));
        assert_eq!(eval.mean_risk_steps("walker_walk"), None);
        assert_eq!(cell(eval.mean_risk_steps("walker_walk")), "-");
        assert_eq!(cell(Some(1.04)), "1.0");
    }
}
