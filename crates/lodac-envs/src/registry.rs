//! The task registry: names, one-line descriptions, defaults, and [`make`].

use lodac_core::env::{Env, EnvError};

use crate::config::EnvConfig;
use crate::wrappers::{ActionRepeat, StochasticReward, StochasticRewardParams, TimeLimit};
use crate::{cartpole_swingup, point_mass_risky};

/// What the registry knows about a task.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskInfo {
    /// Registered name.
    pub name: &'static str,
    /// One-line description.
    pub description: &'static str,
    /// Episode length in environment steps when the config gives none.
    pub default_episode_steps: u32,
    /// Action repeat when the config gives none.
    pub default_action_repeat: u32,
    /// Default `r_bar` of the stochastic reward per environment step (multiplied by the action repeat),
    /// a placeholder until a dataset calibrates it (`lodac_data::calibrate_r_bar`, App. B).
    pub default_r_bar: f32,
    /// Action dimension.
    pub action_dim: usize,
    /// Low-dimensional state dimension.
    pub state_dim: usize,
    /// Whether this build can make it.
    pub available: bool,
    /// Version of the task's dynamics, reward and rendering: bumped whenever a change alters the
    /// episodes a policy produces, so that `lodac pipeline` does not reuse a dataset (and what was
    /// trained on it) made by an older version. The first version of every task is 1.
    pub revision: u32,
    /// Longer documentation, for `lodac envs info`.
    pub details: &'static str,
}

/// The name of the MuJoCo walker, registered in every build so that asking for it without the `mujoco`
/// feature explains how to get it.
pub const WALKER_WALK: &str = "walker_walk";

/// DMC's walker episode: 25 s at a control timestep of 0.025 s.
const WALKER_EPISODE_STEPS: u32 = 1000;

const TASKS: &[TaskInfo] = &[
    TaskInfo {
        name: point_mass_risky::NAME,
        description: "2-D point mass to a goal past a visible risky region (rare large penalty); built in, fast",
        default_episode_steps: point_mass_risky::DEFAULT_EPISODE_STEPS,
        default_action_repeat: 1,
        // Per-step rewards of the scripted policies lie in [0.3, 1], about half of them above 0.9.
        default_r_bar: 0.9,
        action_dim: 2,
        state_dim: 4,
        available: true,
        // 2: strong damping, the disk of 0.4, the penalty of 10 at 5% (session 4).
        revision: 2,
        details: "Dynamics: unit mass, force = action * 8, damping 6 (the mass stops about 3 steps after the \
                  force), dt 0.05, semi-implicit Euler, walls at |x|, |y| = 1. Start (-0.7, 0) +- 0.05, goal \
                  (0.7, 0). Reward 1 - min(|p - goal| / 2, 1), minus 10 with probability 0.05 per step inside \
                  the red disk of radius 0.4 at the origin. State \
                  [x, y, vx, vy]. Scripted policies: straight (risky, higher mean return) and detour (safe, \
                  higher CVaR_0.7).",
    },
    TaskInfo {
        name: cartpole_swingup::NAME,
        description: "DMC cartpole swing-up: DMC's MJCF constants and smooth reward, RK4 at 0.01 s, tiny-skia view",
        default_episode_steps: cartpole_swingup::DEFAULT_EPISODE_STEPS,
        default_action_repeat: 2,
        default_r_bar: 0.5,
        action_dim: 1,
        state_dim: 5,
        available: true,
        revision: 1,
        details: "Cart mass 1, pole mass 0.1, pole length 1 (capsule radius 0.045), gear 10, gravity 9.81, \
                  damping 5e-4 (slider) / 2e-6 (hinge), slider range +-1.8, dt 0.01 (RK4), 1000 steps. The pole \
                  starts down. Reward upright * centered * small_control * small_velocity (DMC tolerances). \
                  State [x, cos, sin, x', theta']. Scripted policy: energy-pumping swing-up plus balance.",
    },
    TaskInfo {
        name: WALKER_WALK,
        description: if cfg!(feature = "mujoco") {
            "DMC walker walk on MuJoCo 3.17.0: DMC's model, reward and random initial state; tiny-skia tracking view"
        } else {
            "DMC walker walk (needs the `mujoco` feature; run `cargo xtask setup-mujoco`)"
        },
        default_episode_steps: WALKER_EPISODE_STEPS,
        default_action_repeat: 2,
        default_r_bar: 0.5,
        action_dim: 6,
        state_dim: 24,
        available: cfg!(feature = "mujoco"),
        revision: 1,
        details: "The DMC planar walker (dm_control suite/walker.xml) in MuJoCo 3.17.0: timestep 0.0025, 10 \
                  physics steps per env step (0.025 s), 1000 env steps, action repeat 2 (500 agent steps). \
                  Reward stand * (5 move + 1) / 6 with stand = (3 tolerance(height, 1.2, margin 0.6) + \
                  (1 + upright) / 2) / 4 and move = tolerance(speed, 1, margin 0.5, linear). Initial state: \
                  rooty uniform in [-pi, pi], leg joints uniform in their limits. State: 14 body orientations, \
                  torso height, 9 joint velocities. Physics state: qpos, qvel, qacc_warmstart (27). Pixels: \
                  camera 0 (side, trackcom) drawn in pure Rust. Build with `--features mujoco` after \
                  `cargo xtask setup-mujoco`.",
    },
];

/// For MuJoCo tasks, `(nq, nv)`: their [`Env::physics_state`] is `qpos` (nq), `qvel` (nv) and the solver warm
/// start `qacc_warmstart` (nv), so that a dm_control state (`qpos`, `qvel`) maps to
/// `qpos ++ qvel ++ zeros(nv)` (the warm start after `mj_resetData`). `None` for the built-in tasks.
/// Known in every build, like the registry entries.
pub fn mujoco_layout(name: &str) -> Option<(usize, usize)> {
    (name == WALKER_WALK).then_some((9, 9))
}

/// Every registered task, in a stable order.
pub fn tasks() -> &'static [TaskInfo] {
    TASKS
}

/// The registered names.
pub fn names() -> Vec<&'static str> {
    TASKS.iter().map(|t| t.name).collect()
}

fn unknown(name: &str) -> EnvError {
    let suggestion = TASKS
        .iter()
        .map(|t| (strsim::jaro_winkler(name, t.name), t.name))
        .filter(|(score, _)| *score > 0.7)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, n)| n.to_string());
    EnvError::UnknownTask {
        name: name.to_string(),
        suggestion,
        known: names().join(", "),
    }
}

/// The registry entry of a task, or an error suggesting the closest name.
pub fn task_info(name: &str) -> Result<&'static TaskInfo, EnvError> {
    TASKS
        .iter()
        .find(|t| t.name == name)
        .ok_or_else(|| unknown(name))
}

/// A multi-line description of a task, for `lodac envs info NAME`.
pub fn info(name: &str) -> Result<String, EnvError> {
    let t = task_info(name)?;
    Ok(format!(
        "{name}: {desc}\n  available: {avail}\n  revision: {rev}\n  action: [-1, 1]^{adim} (clipped)\n  observation: image HxWx3 u8 \
         (default 64x64), state of {sdim} floats\n  default episode: {steps} env steps, action repeat {rep}\n  \
         default stochastic-reward r_bar: {rbar} per env step\n  {details}\n",
        name = t.name,
        desc = t.description,
        avail = if t.available {
            "yes"
        } else {
            "no (see the description)"
        },
        rev = t.revision,
        adim = t.action_dim,
        sdim = t.state_dim,
        steps = t.default_episode_steps,
        rep = t.default_action_repeat,
        rbar = t.default_r_bar,
        details = t.details,
    ))
}

/// The resolved wrapper settings of a config for a task.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resolved {
    /// Action repeat.
    pub action_repeat: u32,
    /// Episode length in environment steps.
    pub episode_steps: u32,
    /// Episode length in agent steps: `ceil(episode_steps / action_repeat)`.
    pub agent_steps: u32,
    /// The stochastic reward, if enabled.
    pub stochastic_reward: Option<StochasticRewardParams>,
}

/// Fills the config's omitted values with the task's defaults.
pub fn resolve(name: &str, config: &EnvConfig) -> Result<Resolved, EnvError> {
    config.validate()?;
    let t = task_info(name)?;
    let action_repeat = config.action_repeat.unwrap_or(t.default_action_repeat);
    let episode_steps = config.episode_steps.unwrap_or(t.default_episode_steps);
    let sr = &config.stochastic_reward;
    Ok(Resolved {
        action_repeat,
        episode_steps,
        agent_steps: episode_steps.div_ceil(action_repeat),
        stochastic_reward: sr.enabled.then(|| StochasticRewardParams {
            lambda: sr.lambda,
            p0: sr.p0,
            r_bar: sr.r_bar.unwrap_or(t.default_r_bar * action_repeat as f32),
        }),
    })
}

/// The bare task, without wrappers.
pub fn make_task(name: &str, image_size: u32) -> Result<Box<dyn Env>, EnvError> {
    let t = task_info(name)?;
    match t.name {
        point_mass_risky::NAME => Ok(Box::new(point_mass_risky::PointMassRisky::new(image_size))),
        cartpole_swingup::NAME => Ok(Box::new(cartpole_swingup::CartpoleSwingup::new(image_size))),
        #[cfg(feature = "mujoco")]
        WALKER_WALK => Ok(Box::new(crate::walker_walk::WalkerWalk::new(image_size)?)),
        _ => Err(EnvError::Unavailable {
            task: name.to_string(),
            reason: "it needs MuJoCo: run `cargo xtask setup-mujoco`, then build with `--features mujoco`".into(),
        }),
    }
}

/// The task `name` (`config.task` is ignored) with the config's wrappers:
/// `StochasticReward(TimeLimit(ActionRepeat(task)))`, the stochastic reward only if enabled.
pub fn make(name: &str, config: &EnvConfig) -> Result<Box<dyn Env>, EnvError> {
    let r = resolve(name, config)?;
    let task = make_task(name, config.image_size)?;
    let env = TimeLimit::new(
        ActionRepeat::new(task, r.action_repeat),
        r.agent_steps as u64,
    );
    Ok(match r.stochastic_reward {
        Some(params) => Box::new(StochasticReward::new(
            env,
            params,
            config.stochastic_reward.seed,
        )),
        None => Box::new(env),
    })
}

/// [`make`] of `config.task`.
pub fn make_from_config(config: &EnvConfig) -> Result<Box<dyn Env>, EnvError> {
    make(&config.task, config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_name_suggests_closest() {
        let err = make("cartpole_swing", &EnvConfig::default())
            .err()
            .expect("unknown");
        let msg = err.to_string();
        assert!(msg.contains("did you mean `cartpole_swingup`"), "{msg}");
        assert!(msg.contains("point_mass_risky"), "{msg}");
    }

    #[cfg(not(feature = "mujoco"))]
    #[test]
    fn walker_names_the_setup_command() {
        let err = make(WALKER_WALK, &EnvConfig::default())
            .err()
            .expect("unavailable");
        assert!(
            err.to_string().contains("cargo xtask setup-mujoco"),
            "{err}"
        );
        assert!(err.to_string().contains("--features mujoco"), "{err}");
        assert!(!task_info(WALKER_WALK).expect("registered").available);
    }

    #[cfg(feature = "mujoco")]
    #[test]
    fn walker_is_available_with_the_feature() {
        let r = resolve(WALKER_WALK, &EnvConfig::default()).expect("resolve");
        assert_eq!(
            (r.action_repeat, r.episode_steps, r.agent_steps),
            (2, 1000, 500)
        );
        assert_eq!(
            WALKER_EPISODE_STEPS,
            crate::walker_walk::DEFAULT_EPISODE_STEPS
        );
        let env = make(WALKER_WALK, &EnvConfig::default()).expect("make");
        assert_eq!(env.action_spec().dim, 6);
        assert!(task_info(WALKER_WALK).expect("registered").available);
    }

    #[test]
    fn defaults_resolve_per_task() {
        let r = resolve("cartpole_swingup", &EnvConfig::default()).expect("resolve");
        assert_eq!(
            (r.action_repeat, r.episode_steps, r.agent_steps),
            (2, 1000, 500)
        );
        let r = resolve("point_mass_risky", &EnvConfig::default()).expect("resolve");
        assert_eq!((r.action_repeat, r.agent_steps), (1, 100));
        assert!(r.stochastic_reward.is_none());
    }

    #[test]
    fn made_env_truncates_at_the_episode_length() {
        let config = EnvConfig {
            action_repeat: Some(3),
            episode_steps: Some(10),
            ..EnvConfig::default()
        };
        let mut env = make("point_mass_risky", &config).expect("make");
        env.reset(0).expect("reset");
        let mut n = 0;
        loop {
            n += 1;
            if env.step(&[0.0, 0.0]).expect("step").truncated {
                break;
            }
        }
        assert_eq!(n, 4);
    }

    #[test]
    fn info_mentions_the_details() {
        for t in tasks() {
            let text = info(t.name).expect("info");
            assert!(text.starts_with(t.name));
        }
    }
}
