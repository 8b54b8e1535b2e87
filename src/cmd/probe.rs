//! `lodac probe ...`: diagnostics of a trained world model (and of an agent in it) on a dataset, each
//! printing a table and writing JSON (docs/walker.md says what they showed on walker_walk). The
//! measurements are `lodac_algos::probe`'s; the open-loop baselines are in `lodac world-model eval`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand};
use lodac_algos::offline::{evaluate_protocol, latent_buffer};
use lodac_algos::probe::{
    BcConfig, ProbeActions, action_sensitivity, behaviour_cloning, position_errors, reward_means,
};
use lodac_algos::world_model::{PairMoments, imagine};
use lodac_core::SeedTree;
use lodac_data::Dataset;
use lodac_eval::report::summarize;
use lodac_nn::{Tensor, TensorData};
use serde::Serialize;

use crate::cmd::agent::{dataset_env, dataset_is_stochastic};
use crate::cmd::eval::load_agent;
use crate::cmd::world_model::{TrainedWorldModel, load_with_dataset};

/// `lodac probe ...`
#[derive(Debug, Subcommand)]
pub enum ProbeCommand {
    /// Does the world model use its actions? From posterior states of dataset episodes (filtered as
    /// B_latent), imagine k = 1..H steps with the recorded actions, uniform random actions and the
    /// negated recorded actions; print the predicted rewards and the distance of the imagined features to
    /// the posterior at t + k and to the recorded-action rollout. Writes `probe/actions.json` in the
    /// world-model run.
    Actions(ActionsArgs),
    /// Reconstruction and reward errors by position in the episode (t = 0..T, in bins), from whole
    /// episodes filtered as B_latent: does filtering past the training window degrade the features?
    /// Writes `probe/position.json`.
    Position(PositionArgs),
    /// Latent behaviour cloning: fit tanh(MLP(z)) to the dataset's actions on B_latent and evaluate it
    /// from pixels through the same filter as every agent (deterministic reward). The return the
    /// features allow an imitating policy. Writes `probe/bc.json`.
    Bc(BcArgs),
    /// The world model's reward against the true reward along an agent's evaluation episodes
    /// (deterministic reward): the reward head at the posterior features, and H-step imagined rollouts
    /// with the agent's own policy from those states. Writes `probe/agent_reward.json` in the agent run.
    AgentReward(AgentRewardArgs),
}

/// The world model and dataset every world-model probe reads.
#[derive(Debug, Args)]
pub struct ModelArgs {
    /// The world-model run directory (`lodac world-model train`, or a pipeline's `world-model-*`).
    #[arg(long, value_name = "DIR")]
    pub world_model: PathBuf,
    /// The dataset folder. Default: the one the model was trained on.
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Seed of the probe's draws (posterior noise, start states, random actions).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Arguments of `lodac probe actions`.
#[derive(Debug, Args)]
pub struct ActionsArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Episodes to filter (the dataset's first ones long enough).
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    /// Start states, drawn uniformly from those episodes' rows.
    #[arg(long, default_value_t = 512)]
    pub starts: usize,
    /// Imagined steps H.
    #[arg(long, default_value_t = 5)]
    pub horizon: usize,
}

/// Arguments of `lodac probe position`.
#[derive(Debug, Args)]
pub struct PositionArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Episodes to filter (the dataset's first ones).
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Rows per bin.
    #[arg(long, default_value_t = 50)]
    pub bin: usize,
}

/// Arguments of `lodac probe bc`.
#[derive(Debug, Args)]
pub struct BcArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// Adam updates of the imitating MLP.
    #[arg(long, default_value_t = 5000)]
    pub updates: usize,
    /// Rows per update.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Hidden widths of the MLP (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "256,256")]
    pub hidden: Vec<usize>,
    /// Evaluation episodes from pixels.
    #[arg(long, default_value_t = 20)]
    pub eval_episodes: usize,
}

/// Arguments of `lodac probe agent-reward`.
#[derive(Debug, Args)]
pub struct AgentRewardArgs {
    /// The agent run directory (`lodac agent train`, or a pipeline's `agent-*`).
    #[arg(long)]
    pub run: PathBuf,
    /// Evaluation episodes (deterministic reward; the seeds of `lodac eval --seed`'s stream `probe`).
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Imagined steps H from each posterior state.
    #[arg(long, default_value_t = 5)]
    pub horizon: usize,
    /// Seed of the episodes and the noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Run a `probe` subcommand.
pub fn run(command: ProbeCommand) -> anyhow::Result<()> {
    match command {
        ProbeCommand::Actions(args) => actions(&args),
        ProbeCommand::Position(args) => position(&args),
        ProbeCommand::Bc(args) => bc(&args),
        ProbeCommand::AgentReward(args) => agent_reward(&args),
    }
}

/// The probed model and its dataset (`--dataset`, or the training data), checked.
/// The world model of `args` on the device its run names, with its dataset and the dataset's folder.
fn open(
    args: &ModelArgs,
) -> anyhow::Result<(lodac_nn::Device, TrainedWorldModel, Dataset, PathBuf)> {
    let device = crate::config::run_device(&args.world_model)?;
    let (trained, dataset, folder) =
        load_with_dataset(&args.world_model, args.dataset.as_deref(), &device)?;
    Ok((device, trained, dataset, folder))
}

/// Write `value` as `dir/probe/{name}.json`; returns the path.
fn write_json(dir: &Path, name: &str, value: &impl Serialize) -> anyhow::Result<PathBuf> {
    let out = dir.join("probe");
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join(format!("{name}.json"));
    lodac_core::fs::atomic_write(&path, serde_json::to_string_pretty(value)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// Write a world-model probe's `result` with the model, dataset and seed it was measured on as
/// `probe/{name}.json` in the world-model run; returns the path.
fn write_model_report(
    args: &ModelArgs,
    folder: &Path,
    name: &str,
    result: &impl Serialize,
) -> anyhow::Result<PathBuf> {
    let report = serde_json::json!({
        "world_model": args.world_model, "dataset": folder, "seed": args.seed, "result": result,
    });
    write_json(&args.world_model, name, &report)
}

fn actions(args: &ActionsArgs) -> anyhow::Result<()> {
    let (device, trained, dataset, folder) = open(&args.model)?;
    let seeds = SeedTree::new(args.model.seed).child("probe_actions");
    let result = action_sensitivity(
        &trained.model,
        dataset.episodes(),
        args.episodes,
        args.starts,
        args.horizon,
        &seeds,
        &device,
    )
    .map_err(anyhow::Error::msg)?;
    let path = write_model_report(&args.model, &folder, "actions", &result)?;
    outln!(
        "action sensitivity: {} starts from {} episodes; feature distance scale: random pairs {:.3}, \
         one real step {:.3}",
        result.starts,
        result.episodes,
        result.pair_distance,
        result.step_distance
    );
    outln!(
        "  {:>9} {:>4} {:>11} {:>11} {:>11} {:>10} {:>10} {:>10}",
        "actions",
        "k",
        "reward pred",
        "reward data",
        "reward RMSE",
        "dist post",
        "deter dist",
        "dist rec"
    );
    for r in &result.rows {
        outln!(
            "  {:>9} {:>4} {:>11.4} {:>11.4} {:>11.4} {:>10.3} {:>10.3} {:>10.3}",
            r.actions.name(),
            r.step,
            r.reward_pred,
            r.reward_data,
            r.reward_rmse,
            r.dist_posterior,
            r.dist_posterior_deter,
            r.dist_recorded
        );
    }
    let k = result.horizon;
    if let (Some(rec), Some(rand)) = (
        result.row(ProbeActions::Recorded, k),
        result.row(ProbeActions::Random, k),
    ) {
        outln!(
            "  at k = {k}: random actions move the imagined feature {:.3} from the recorded rollout \
             ({:.0}% of the random-pair scale); predicted reward {:.4} (recorded) vs {:.4} (random)",
            rand.dist_recorded,
            100.0 * rand.dist_recorded / result.pair_distance.max(1e-12),
            rec.reward_pred,
            rand.reward_pred
        );
    }
    outln!("  report {}", path.display());
    Ok(())
}

fn position(args: &PositionArgs) -> anyhow::Result<()> {
    let (device, trained, dataset, folder) = open(&args.model)?;
    let seeds = SeedTree::new(args.model.seed).child("probe_position");
    let result = position_errors(
        &trained.model,
        dataset.episodes(),
        args.episodes,
        args.bin,
        &seeds,
        &device,
    )
    .map_err(anyhow::Error::msg)?;
    let path = write_model_report(&args.model, &folder, "position", &result)?;
    outln!(
        "errors by position: {} whole episodes filtered with the posterior",
        result.episodes
    );
    outln!(
        "  {:>9} {:>6} {:>10} {:>11} {:>11} {:>11}",
        "rows",
        "n",
        "image MSE",
        "reward RMSE",
        "reward bias",
        "reward data"
    );
    for b in &result.bins {
        outln!(
            "  {:>4}-{:<4} {:>6} {:>10.5} {:>11.4} {:>11.4} {:>11.4}",
            b.start,
            b.end,
            b.rows,
            b.image_mse,
            b.reward_rmse,
            b.reward_bias,
            b.reward_data
        );
    }
    outln!("  report {}", path.display());
    Ok(())
}

fn bc(args: &BcArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.updates >= 1 && args.batch >= 1 && args.eval_episodes >= 1,
        "--updates, --batch and --eval-episodes must be >= 1"
    );
    anyhow::ensure!(
        !args.hidden.is_empty() && !args.hidden.contains(&0),
        "--hidden needs at least one width, each >= 1"
    );
    let (device, trained, dataset, folder) = open(&args.model)?;
    let seeds = SeedTree::new(args.model.seed).child("probe_bc");
    let model = &trained.model;
    let mut bar = lodac_log::Progress::new(dataset.num_episodes() as u64, "B_latent");
    let b_latent = latent_buffer(
        model,
        &dataset,
        16,
        &seeds.child("b_latent"),
        &device,
        |n| bar.set_position(n as u64),
    );
    bar.finish();
    anyhow::ensure!(
        b_latent.len() >= 10,
        "behaviour cloning needs at least 10 transitions, the dataset has {}",
        b_latent.len()
    );
    let config = BcConfig {
        hidden: args.hidden.clone(),
        updates: args.updates,
        batch: args.batch,
        ..BcConfig::default()
    };
    let started = std::time::Instant::now();
    let (policy, fit) =
        behaviour_cloning(&b_latent, &config, &mut seeds.child("fit").rng(), &device);
    let fit_secs = started.elapsed().as_secs_f64();
    let manifest = dataset.manifest().cloned();
    let run_config = crate::config::load_run_config(&args.model.world_model)?;
    // Evaluate on the dataset's reward; with App. B's stochastic reward each episode also carries its
    // deterministic return, so both are reported (the penalty does not change the trajectory).
    let stochastic = dataset_is_stochastic(manifest.as_ref());
    let env = dataset_env(&run_config, manifest.as_ref(), stochastic);
    let mut act = |feat: &[f32], n: usize| policy.act(feat, n);
    let (_, episodes) =
        evaluate_protocol(model, &env, &seeds, args.eval_episodes, &mut act, &device)?;
    let returns: Vec<f64> = episodes.iter().map(|e| e.ret_clean).collect();
    let reference = manifest.as_ref().and_then(|m| m.reference_returns.pair());
    let summary = summarize(&returns, reference)?;
    let stochastic_returns: Vec<f64> = episodes.iter().map(|e| e.ret).collect();
    let stochastic_summary = if stochastic {
        Some(summarize(&stochastic_returns, reference)?)
    } else {
        None
    };
    // The dataset's episodes on the same (deterministic) reward as the evaluation: their clean rewards
    // where recorded, else the stored ones.
    let data_returns: Vec<f64> = dataset
        .episodes()
        .iter()
        .map(|e| e.clean_return().unwrap_or_else(|| e.episode_return()))
        .collect();
    let data_summary = summarize(&data_returns, None)?;
    let data_stored = summarize(&dataset.returns(), None)?;
    let report = serde_json::json!({
        "world_model": args.model.world_model, "dataset": folder, "seed": args.model.seed,
        "config": config, "fit": fit, "fit_secs": fit_secs,
        "b_latent_transitions": b_latent.len(), "returns": returns, "summary": summary,
        "dataset_clean_return_mean": data_summary.mean,
        "stochastic_returns": stochastic.then_some(&stochastic_returns),
        "summary_stochastic": stochastic_summary,
        "dataset_stochastic_return_mean": stochastic.then_some(data_stored.mean),
    });
    let path = write_json(&args.model.world_model, "bc", &report)?;
    outln!(
        "latent behaviour cloning: {} updates on {} B_latent transitions in {fit_secs:.0} s",
        args.updates,
        b_latent.len()
    );
    outln!(
        "  action MSE: train {:.4}, held out {:.4}, constant mean action {:.4}",
        fit.train_mse,
        fit.held_out_mse,
        fit.mean_action_mse
    );
    outln!(
        "  from pixels ({} episodes, deterministic reward): mean {:.1}, CVaR_0.7 {:.1}{}; the dataset's \
         episodes on the same reward: mean {:.1}",
        returns.len(),
        summary.mean,
        summary.cvar_0_7,
        summary
            .normalized_mean
            .map_or(String::new(), |n| format!(" (normalized {n:.1})")),
        data_summary.mean
    );
    if let Some(st) = &stochastic_summary {
        outln!(
            "  the same episodes on the dataset's stochastic reward (App. B): mean {:.1}, CVaR_0.7 {:.1}{}; \
             the dataset's episodes: mean {:.1}",
            st.mean,
            st.cvar_0_7,
            st.normalized_mean
                .map_or(String::new(), |n| format!(" (normalized {n:.1})")),
            data_stored.mean
        );
    }
    outln!("  report {}", path.display());
    Ok(())
}

/// One row of the agent-reward table.
#[derive(Clone, Debug, Serialize)]
struct RewardComparison {
    /// `posterior` (the reward head at the filtered feature) or `imagined k`.
    what: String,
    /// Pairs compared.
    pairs: usize,
    /// Mean predicted reward per step.
    pred_mean: f64,
    /// Mean true reward per step.
    true_mean: f64,
    /// RMSE.
    rmse: f64,
    /// Pearson correlation.
    corr: f64,
}

fn agent_reward(args: &AgentRewardArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.episodes >= 1 && args.horizon >= 1,
        "--episodes and --horizon must be >= 1"
    );
    let loaded = load_agent(&args.run)?;
    let (agent, device) = (&loaded.agent, &loaded.device);
    let model = &loaded.trained.model;
    let (d, s) = (model.rssm.deter_size(), model.rssm.stoch_size());
    let (f, a) = (d + s, model.rssm.action_size());
    let probe_seeds = SeedTree::new(args.seed).child("probe");
    let env = dataset_env(&loaded.config, loaded.manifest.as_ref(), false);
    // Every call's features, [N, F] per call: episode i's row t is call t while it runs.
    let mut calls: Vec<Vec<f32>> = Vec::new();
    let mut policy = |feat: &[f32], n: usize| {
        calls.push(feat.to_vec());
        agent.mean_action(feat, n)
    };
    let (_, episodes) = evaluate_protocol(
        model,
        &env,
        &probe_seeds,
        args.episodes,
        &mut policy,
        device,
    )?;
    let n = episodes.len();
    let row = |call: usize, i: usize| &calls[call][i * f..(i + 1) * f];

    // Posterior: the reward head at the feature of observation t + 1 against the reward of step t.
    let mut posterior = PairMoments::default();
    for (i, e) in episodes.iter().enumerate() {
        let steps = e.rewards_clean.len();
        let feats: Vec<f32> = (1..steps.min(calls.len()))
            .flat_map(|c| row(c, i).to_vec())
            .collect();
        if feats.is_empty() {
            continue;
        }
        let pred = reward_means(model, &feats, f, device);
        for (c, p) in pred.iter().enumerate() {
            posterior.add(f64::from(*p), f64::from(e.rewards_clean[c]));
        }
    }
    // Imagined: from the posterior state of observation t, H steps with the agent's mean action; step k
    // against the true reward of step t + k - 1.
    let mut imagined = vec![PairMoments::default(); args.horizon];
    let stride = 10; // every 10th observation of every episode
    let mut starts: Vec<(usize, usize)> = Vec::new();
    for (i, e) in episodes.iter().enumerate() {
        let steps = e.rewards_clean.len();
        let mut t = 0;
        while t + args.horizon <= steps && t < calls.len() {
            starts.push((i, t));
            t += stride;
        }
    }
    for chunk in starts.chunks(256) {
        let m = chunk.len();
        let (mut deter, mut stoch) = (Vec::with_capacity(m * d), Vec::with_capacity(m * s));
        for &(i, t) in chunk {
            let z = row(t, i);
            deter.extend_from_slice(&z[..d]);
            stoch.extend_from_slice(&z[d..]);
        }
        let mut rng = probe_seeds.child("imagine").rng();
        let rollout = imagine(
            model,
            Tensor::from_data(TensorData::new(deter, [m, d]), device),
            Tensor::from_data(TensorData::new(stoch, [m, s]), device),
            args.horizon,
            |_, feat: Tensor<2>| {
                let host = feat.into_data().try_into_vec::<f32>().unwrap_or_default();
                Tensor::from_data(TensorData::new(agent.mean_action(&host, m), [m, a]), device)
            },
            &mut rng,
        );
        for k in 1..=args.horizon {
            let pred = reward_means(model, &rollout.feat[k * m * f..(k + 1) * m * f], f, device);
            for (j, &(i, t)) in chunk.iter().enumerate() {
                imagined[k - 1].add(
                    f64::from(pred[j]),
                    f64::from(episodes[i].rewards_clean[t + k - 1]),
                );
            }
        }
    }
    let mut table = Vec::new();
    let mut add = |what: String, pairs: &PairMoments| {
        table.push(RewardComparison {
            what,
            pairs: pairs.count(),
            pred_mean: pairs.mean_x(),
            true_mean: pairs.mean_y(),
            rmse: pairs.rmse(),
            corr: pairs.corr(),
        });
    };
    add("posterior".into(), &posterior);
    for (k, pairs) in imagined.iter().enumerate() {
        add(format!("imagined k={}", k + 1), pairs);
    }
    let returns: Vec<f64> = episodes.iter().map(|e| e.ret_clean).collect();
    let mean_return = returns.iter().sum::<f64>() / n.max(1) as f64;
    let report = serde_json::json!({
        "run": args.run, "algo": loaded.inputs.algo.name(), "episodes": n, "seed": args.seed,
        "mean_return": mean_return, "returns": returns,
        "lengths": episodes.iter().map(|e| e.length).collect::<Vec<_>>(), "table": table,
    });
    let path = write_json(&args.run, "agent_reward", &report)?;
    outln!(
        "model reward vs true reward along {n} evaluation episodes of {} (deterministic reward, mean \
         return {mean_return:.1})",
        loaded.inputs.algo.name()
    );
    outln!(
        "  {:>12} {:>7} {:>10} {:>10} {:>8} {:>7}",
        "",
        "pairs",
        "pred mean",
        "true mean",
        "RMSE",
        "corr"
    );
    for r in &table {
        outln!(
            "  {:>12} {:>7} {:>10.4} {:>10.4} {:>8.4} {:>7.3}",
            r.what,
            r.pairs,
            r.pred_mean,
            r.true_mean,
            r.rmse,
            r.corr
        );
    }
    outln!("  report {}", path.display());
    Ok(())
}
