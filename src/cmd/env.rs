//! `lodac env list | info | render | replay`: what the tasks are, what an agent sees, and a task's
//! trajectory under given actions from a given physics state (for parity checks against dm_control).

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use lodac_envs::{FramePolicy, render_frames, write_frames};
use npyz::WriterBuilder;

use crate::cli::ConfigArgs;
use crate::config::resolve_args;

/// `lodac env ...`
#[derive(Debug, Subcommand)]
pub enum EnvCommand {
    /// List the tasks of this build, with one line each.
    List,
    /// Describe a task: dynamics, reward, spaces, defaults.
    Info {
        /// Task name (see `lodac env list`).
        task: String,
    },
    /// Roll out a policy and write what the agent sees: PNG frames and a contact sheet.
    Render(RenderArgs),
    /// Replay an action sequence from a physics state and write the trajectory as .npz.
    Replay(ReplayArgs),
}

/// Which policy drives `env render`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum PolicyArg {
    /// Uniform random actions.
    Random,
    /// The task's scripted policy (point_mass_risky: the safe detour; cartpole_swingup: swing up;
    /// walker_walk: hold the legs straight).
    Scripted,
}

/// Arguments of `lodac env render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Task name; defaults to the configuration's `env.task`.
    pub task: Option<String>,
    /// Agent steps to roll out (fewer frames if the episode ends first).
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    /// Output folder for `frame_NNNN.png` and `contact_sheet.png`.
    #[arg(long, default_value = "runs/frames")]
    pub out: PathBuf,
    /// Policy that drives the rollout.
    #[arg(long, value_enum, default_value_t = PolicyArg::Scripted)]
    pub policy: PolicyArg,
    /// Reset seed of the episode.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Configuration layers (`[env]` sets image size, action repeat, episode length, stochastic reward).
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// Arguments of `lodac env replay`.
///
/// Output `.npz` (T = agent steps replayed): for MuJoCo tasks `qpos` (T+1, nq) and `qvel` (T+1, nv) `<f8`,
/// row 0 the initial state; for the built-in tasks `state` (T+1, n) `<f8`, the physics state; `reward` (T,)
/// `<f4`, each summed over the action repeat; `pixels` (N, H, W, 3) `|u1`, the frames of states 0, K, 2K, ...
/// (K = `--frame-stride`), with their state indices in `pixel_steps` (N,) `<i8`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Task name (see `lodac env list`).
    pub task: String,
    /// Initial physics state, .npz: `qpos` and `qvel` (MuJoCo tasks, as dm_control's `physics.data`; the
    /// solver warm start starts at 0 as after a reset) or `state` (built-in tasks: their physics state).
    #[arg(long, value_name = "STATE.npz")]
    pub init: PathBuf,
    /// Actions, .npy of shape (T, action_dim), float32 or float64, one row per agent step.
    #[arg(long, value_name = "ACTIONS.npy")]
    pub actions: PathBuf,
    /// Where to write the trajectory (.npz).
    #[arg(long, value_name = "OUT.npz")]
    pub out: PathBuf,
    /// Keep every K-th frame (K = 1: all; 0: none).
    #[arg(long, default_value_t = 1, value_name = "K")]
    pub frame_stride: usize,
    /// Environment steps per action; defaults to the configuration's `env.action_repeat`, else the task's.
    #[arg(long, value_name = "N")]
    pub action_repeat: Option<u32>,
    /// Configuration layers (`[env]`: image size, action repeat, episode length).
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// Run an `env` subcommand.
pub fn run(command: EnvCommand) -> anyhow::Result<()> {
    match command {
        EnvCommand::List => {
            for task in lodac_envs::tasks() {
                let note = if task.available {
                    ""
                } else {
                    "  [not in this build]"
                };
                outln!("{:<18} {}{note}", task.name, task.description);
            }
        }
        EnvCommand::Info { task } => out!("{}", lodac_envs::info(&task)?),
        EnvCommand::Render(args) => render(args)?,
        EnvCommand::Replay(args) => replay(args)?,
    }
    Ok(())
}

fn render(args: RenderArgs) -> anyhow::Result<()> {
    let config = resolve_args(&args.config)?.value;
    let task = args.task.unwrap_or_else(|| config.env.task.clone());
    let policy = match args.policy {
        PolicyArg::Random => FramePolicy::Random,
        PolicyArg::Scripted => FramePolicy::Scripted,
    };
    let frames = render_frames(&task, &config.env, args.steps, args.seed, policy)?;
    let written = write_frames(&frames, &args.out)
        .with_context(|| format!("writing frames to {}", args.out.display()))?;
    let total: f32 = frames.rewards.iter().sum();
    outln!(
        "{task}: {} steps, return {total:.3}; wrote {} frames and {}",
        frames.rewards.len(),
        written.frames.len(),
        written.contact_sheet.display()
    );
    Ok(())
}

/// A float array of an .npy / .npz entry as f64, with its shape (`<f4` or `<f8`).
fn read_floats<R: std::io::Read>(
    npy: npyz::NpyFile<R>,
    what: &str,
) -> anyhow::Result<(Vec<u64>, Vec<f64>)> {
    let shape = npy.shape().to_vec();
    let type_str = match npy.dtype() {
        npyz::DType::Plain(t) => t.to_string(),
        other => bail!(
            "{what}: dtype {}, expected float32 or float64",
            other.descr()
        ),
    };
    let values = match type_str.as_str() {
        "<f8" => npy.into_vec::<f64>()?,
        "<f4" => npy.into_vec::<f32>()?.into_iter().map(f64::from).collect(),
        other => bail!("{what}: dtype {other}, expected float32 or float64 (<f4 / <f8)"),
    };
    Ok((shape, values))
}

fn npz_floats(path: &Path, key: &str) -> anyhow::Result<Option<Vec<f64>>> {
    let mut archive =
        npyz::npz::NpzArchive::open(path).with_context(|| format!("opening {}", path.display()))?;
    match archive.by_name(key)? {
        Some(npy) => Ok(Some(
            read_floats(npy, &format!("{}: {key}", path.display()))?.1,
        )),
        None => Ok(None),
    }
}

/// The physics state of `task` from an init .npz (see [`ReplayArgs::init`]).
fn initial_state(task: &str, path: &Path) -> anyhow::Result<Vec<f64>> {
    if let Some((nq, nv)) = lodac_envs::mujoco_layout(task) {
        let qpos = npz_floats(path, "qpos")?.with_context(|| {
            format!(
                "{}: no `qpos` array ({task} is a MuJoCo task)",
                path.display()
            )
        })?;
        let qvel = npz_floats(path, "qvel")?.with_context(|| {
            format!(
                "{}: no `qvel` array ({task} is a MuJoCo task)",
                path.display()
            )
        })?;
        if qpos.len() != nq || qvel.len() != nv {
            bail!(
                "{}: qpos has {} and qvel {} entries, {task} needs {nq} and {nv}",
                path.display(),
                qpos.len(),
                qvel.len()
            );
        }
        Ok([qpos, qvel, vec![0.0; nv]].concat())
    } else {
        npz_floats(path, "state")?.with_context(|| {
            format!(
                "{}: no `state` array (the physics state of {task})",
                path.display()
            )
        })
    }
}

fn write_f64<W: std::io::Write + std::io::Seek>(
    npz: &mut npyz::npz::NpzWriter<W>,
    key: &str,
    shape: &[u64],
    values: impl IntoIterator<Item = f64>,
) -> anyhow::Result<()> {
    let mut w = npz
        .array::<f64>(key, Default::default())?
        .default_dtype()
        .shape(shape)
        .begin_nd()?;
    w.extend(values)?;
    w.finish()?;
    Ok(())
}

fn replay(args: ReplayArgs) -> anyhow::Result<()> {
    let mut config = resolve_args(&args.config)?.value.env;
    if args.action_repeat.is_some() {
        config.action_repeat = args.action_repeat;
    }
    let task = args.task.as_str();
    let mut env = lodac_envs::make(task, &config)?;
    let dim = env.action_spec().dim;
    let file =
        File::open(&args.actions).with_context(|| format!("opening {}", args.actions.display()))?;
    let (shape, actions) = read_floats(
        npyz::NpyFile::new(BufReader::new(file))?,
        &args.actions.display().to_string(),
    )?;
    if shape.len() != 2 || shape[1] as usize != dim {
        bail!(
            "{}: actions have shape {shape:?}, expected (T, {dim}) for {task}",
            args.actions.display()
        );
    }
    let init = initial_state(task, &args.init)?;
    // reset starts the episode (time limit, stochastic-reward stream); the state then replaces its draw.
    env.reset(0)?;
    env.set_physics_state(&init)?;
    let mut states = vec![env.physics_state()];
    let mut rewards = Vec::new();
    let spec = env.observation_spec();
    let mut pixels = Vec::new();
    let mut pixel_steps = Vec::new();
    let keep = |t: usize| args.frame_stride > 0 && t.is_multiple_of(args.frame_stride);
    if keep(0) {
        pixels.extend(env.render());
        pixel_steps.push(0i64);
    }
    for (t, a) in actions.chunks_exact(dim).enumerate() {
        let a: Vec<f32> = a.iter().map(|&v| v as f32).collect();
        let step = env.step(&a).with_context(|| format!("step {t}"))?;
        rewards.push(step.reward);
        states.push(env.physics_state());
        if keep(t + 1) {
            pixels.extend(&step.obs.image);
            pixel_steps.push(t as i64 + 1);
        }
        if step.done() && t + 1 < actions.len() / dim {
            eprintln!(
                "{task}: the episode ended after {} agent steps; the remaining actions are not replayed",
                t + 1
            );
            break;
        }
    }
    let rows = states.len() as u64;
    let file =
        File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut npz = npyz::npz::NpzWriter::new(std::io::BufWriter::new(file));
    if let Some((nq, nv)) = lodac_envs::mujoco_layout(task) {
        write_f64(
            &mut npz,
            "qpos",
            &[rows, nq as u64],
            states.iter().flat_map(|s| s[..nq].to_vec()),
        )?;
        write_f64(
            &mut npz,
            "qvel",
            &[rows, nv as u64],
            states.iter().flat_map(|s| s[nq..nq + nv].to_vec()),
        )?;
    } else {
        let n = states.first().map_or(0, Vec::len) as u64;
        write_f64(
            &mut npz,
            "state",
            &[rows, n],
            states.iter().flat_map(|s| s.clone()),
        )?;
    }
    let mut w = npz
        .array::<f32>("reward", Default::default())?
        .default_dtype()
        .shape(&[rewards.len() as u64])
        .begin_nd()?;
    w.extend(rewards.iter().copied())?;
    w.finish()?;
    let mut w = npz
        .array::<u8>("pixels", Default::default())?
        .default_dtype()
        .shape(&[
            pixel_steps.len() as u64,
            spec.height as u64,
            spec.width as u64,
            3,
        ])
        .begin_nd()?;
    w.extend(pixels.iter().copied())?;
    w.finish()?;
    let mut w = npz
        .array::<i64>("pixel_steps", Default::default())?
        .default_dtype()
        .shape(&[pixel_steps.len() as u64])
        .begin_nd()?;
    w.extend(pixel_steps.iter().copied())?;
    w.finish()?;
    // Write the zip's central directory now, to see its errors (dropping would ignore them).
    npz.zip_writer()
        .finish()
        .with_context(|| format!("finishing {}", args.out.display()))?;
    let total: f32 = rewards.iter().sum();
    outln!(
        "{task}: replayed {} agent steps (return {total:.4}), {} frames; wrote {}",
        rewards.len(),
        pixel_steps.len(),
        args.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_npy_f64(path: &Path, shape: &[u64], values: &[f64]) {
        let file = File::create(path).expect("create");
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(std::io::BufWriter::new(file))
            .begin_nd()
            .expect("begin");
        w.extend(values.iter().copied()).expect("write");
        w.finish().expect("finish");
    }

    fn replay_args(task: &str, dir: &Path, stride: usize) -> ReplayArgs {
        ReplayArgs {
            task: task.into(),
            init: dir.join("init.npz"),
            actions: dir.join("actions.npy"),
            out: dir.join("out.npz"),
            frame_stride: stride,
            action_repeat: None,
            config: ConfigArgs::default(),
        }
    }

    /// A built-in task replayed from a `state`: the trajectory is the env's own, step by step.
    #[test]
    fn replay_matches_stepping_the_env() {
        let dir = tempfile::tempdir().expect("tempdir");
        let init = [0.2, -0.1, 0.3, 0.0];
        let file = File::create(dir.path().join("init.npz")).expect("create");
        let mut npz = npyz::npz::NpzWriter::new(std::io::BufWriter::new(file));
        write_f64(&mut npz, "state", &[4], init).expect("state");
        npz.zip_writer().finish().expect("finish");
        let actions: Vec<f64> = (0..10).flat_map(|t| [0.1 * t as f64, -0.5]).collect();
        write_npy_f64(&dir.path().join("actions.npy"), &[10, 2], &actions);
        replay(replay_args("point_mass_risky", dir.path(), 3)).expect("replay");

        let mut env = lodac_envs::make("point_mass_risky", &Default::default()).expect("make");
        env.reset(0).expect("reset");
        env.set_physics_state(&init).expect("state");
        let mut states = vec![env.physics_state()];
        let mut rewards = vec![];
        let mut frames = vec![env.render()];
        for (t, a) in actions.chunks(2).enumerate() {
            let step = env.step(&[a[0] as f32, a[1] as f32]).expect("step");
            rewards.push(step.reward);
            states.push(env.physics_state());
            if (t + 1).is_multiple_of(3) {
                frames.push(step.obs.image);
            }
        }
        let mut out = npyz::npz::NpzArchive::open(dir.path().join("out.npz")).expect("open");
        let state = out.by_name("state").expect("read").expect("state");
        assert_eq!(state.shape(), &[11, 4]);
        assert_eq!(state.into_vec::<f64>().expect("f64"), states.concat());
        let reward = out.by_name("reward").expect("read").expect("reward");
        assert_eq!(reward.into_vec::<f32>().expect("f32"), rewards);
        let pixels = out.by_name("pixels").expect("read").expect("pixels");
        assert_eq!(pixels.shape(), &[4, 64, 64, 3]);
        assert_eq!(pixels.into_vec::<u8>().expect("u8"), frames.concat());
        let steps = out.by_name("pixel_steps").expect("read").expect("steps");
        assert_eq!(steps.into_vec::<i64>().expect("i64"), vec![0, 3, 6, 9]);
    }

    #[test]
    fn replay_explains_bad_inputs() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = File::create(dir.path().join("init.npz")).expect("create");
        let mut npz = npyz::npz::NpzWriter::new(std::io::BufWriter::new(file));
        write_f64(&mut npz, "qpos", &[4], [0.0; 4]).expect("qpos");
        npz.zip_writer().finish().expect("finish");
        write_npy_f64(&dir.path().join("actions.npy"), &[2, 3], &[0.0; 6]);
        let err = replay(replay_args("point_mass_risky", dir.path(), 1)).expect_err("shape");
        assert!(err.to_string().contains("expected (T, 2)"), "{err}");
        write_npy_f64(&dir.path().join("actions.npy"), &[2, 2], &[0.0; 4]);
        let err = replay(replay_args("point_mass_risky", dir.path(), 1)).expect_err("no state");
        assert!(err.to_string().contains("no `state` array"), "{err}");
    }
}
