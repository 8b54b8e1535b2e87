//! Environments for lodac (DESIGN.md section 4): the built-in pure-Rust pixel tasks, the wrappers, the
//! registry, a vectorised runner and frame rendering.
//!
//! - Tasks: [`point_mass_risky`] (the default, embedded task: risky shortcut vs safe detour),
//!   [`cartpole_swingup`] (DMC's dynamics and reward), and with the `mujoco` feature `walker_walk` (DMC's
//!   walker on MuJoCo 3.17.0; `cargo xtask setup-mujoco` installs the library). All implement
//!   [`lodac_core::Env`].
//! - Wrappers ([`wrappers`]): action repeat (rewards summed), time limit (truncation), and the stochastic
//!   reward of the paper's App. B, `r - lambda * 1{r > r_bar} * B(p0)`.
//! - [`make`]`(name, &EnvConfig)` builds a task with its wrappers; [`tasks`] lists the names with one-line
//!   descriptions, [`info`] gives a task's details.
//! - [`run_episodes`] steps many episodes in parallel (rayon), each from its own seed, with results
//!   identical to a serial run.
//! - [`render_frames`] / [`write_frames`] produce PNG frames and a contact sheet.
//! - [`tolerance()`] is DMC's soft indicator, shared by the DMC-style rewards.

pub mod cartpole_swingup;
pub mod config;
pub mod frames;
pub mod point_mass_risky;
pub mod registry;
pub mod render;
pub mod rng;
pub mod runner;
pub mod tolerance;
#[cfg(feature = "mujoco")]
pub mod walker_walk;
pub mod wrappers;

pub use config::{EnvConfig, StochasticRewardConfig};
pub use frames::{
    FramePolicy, Frames, FramesError, ScriptedPolicy, WrittenFrames, contact_sheet, render_frames,
    scripted_policy, scripted_variants, write_frames,
};
pub use lodac_core::env::{
    ActionSpec, Env, EnvError, Observation, ObservationSpec, Step, StepInfo,
};
pub use registry::{
    Resolved, TaskInfo, info, make, make_from_config, make_task, mujoco_layout, names, resolve,
    task_info, tasks,
};
pub use runner::{
    EpisodeResult, RunOptions, Trajectory, episode_seeds, random_policy, run_episode, run_episodes,
    run_episodes_with,
};
pub use tolerance::{Sigmoid, tolerance};
pub use wrappers::{ActionRepeat, StochasticReward, StochasticRewardParams, TimeLimit};

#[cfg(test)]
mod tests {
    use super::*;

    /// The tasks of this build: the shared Env-contract tests below run on each.
    #[cfg(not(feature = "mujoco"))]
    const BUILT_IN: [&str; 2] = ["point_mass_risky", "cartpole_swingup"];
    #[cfg(feature = "mujoco")]
    const BUILT_IN: [&str; 3] = ["point_mass_risky", "cartpole_swingup", "walker_walk"];

    fn rollout(task: &str, seed: u64) -> (Vec<Vec<u8>>, Vec<f32>, Vec<Vec<f64>>) {
        let config = EnvConfig {
            episode_steps: Some(40),
            stochastic_reward: StochasticRewardConfig {
                enabled: true,
                ..Default::default()
            },
            ..EnvConfig::default()
        };
        let mut env = make(task, &config).expect("make");
        let mut policy = random_policy(env.action_spec().dim, seed);
        let mut obs = env.reset(seed).expect("reset");
        let (mut images, mut rewards, mut states) =
            (vec![obs.image.clone()], vec![], vec![env.physics_state()]);
        loop {
            let step = env.step(&policy(&obs)).expect("step");
            images.push(step.obs.image.clone());
            rewards.push(step.reward);
            states.push(env.physics_state());
            let done = step.done();
            obs = step.obs;
            if done {
                break;
            }
        }
        (images, rewards, states)
    }

    #[test]
    fn same_seed_same_trajectory_and_pixels() {
        for task in BUILT_IN {
            let a = rollout(task, 17);
            let b = rollout(task, 17);
            assert_eq!(a, b, "{task}");
            let c = rollout(task, 18);
            assert_ne!(a.2, c.2, "{task}: different seeds gave the same states");
        }
    }

    #[test]
    fn rerendering_a_stored_state_gives_the_same_bytes() {
        for task in BUILT_IN {
            let (images, _, states) = rollout(task, 4);
            // A fresh env, never reset: pixels depend on the physics state only.
            let mut env = make_task(task, 64).expect("make");
            for (img, s) in images.iter().zip(&states) {
                env.set_physics_state(s).expect("state");
                assert_eq!(&env.render(), img, "{task}");
            }
            let err = env.set_physics_state(&[0.0]).expect_err("short state");
            assert!(err.to_string().contains(task), "{err}");
        }
    }

    #[test]
    fn invalid_actions_give_clear_errors() {
        for task in BUILT_IN {
            let mut env = make(task, &EnvConfig::default()).expect("make");
            env.reset(0).expect("reset");
            let dim = env.action_spec().dim;
            let err = env.step(&vec![0.0; dim + 1]).expect_err("long");
            assert_eq!(
                err.to_string(),
                format!(
                    "task `{task}`: action has {} entries, expected {dim}",
                    dim + 1
                )
            );
            let mut a = vec![0.0; dim];
            a[dim - 1] = f32::NAN;
            let err = env.step(&a).expect_err("nan");
            assert_eq!(
                err.to_string(),
                format!("task `{task}`: action[{}] = NaN is not finite", dim - 1)
            );
            a[dim - 1] = f32::INFINITY;
            assert!(env.step(&a).is_err());
            // Out of the box is clipped: same as the bound.
            let s = env.physics_state();
            let big = env.step(&vec![5.0; dim]).expect("clipped");
            env.set_physics_state(&s).expect("state");
            let one = env.step(&vec![1.0; dim]).expect("bound");
            assert_eq!(big.obs, one.obs, "{task}");
        }
    }

    #[test]
    fn specs_match_observations() {
        for task in BUILT_IN {
            let config = EnvConfig {
                image_size: 48,
                ..EnvConfig::default()
            };
            let mut env = make(task, &config).expect("make");
            let obs = env.reset(1).expect("reset");
            let spec = env.observation_spec();
            assert_eq!((spec.height, spec.width), (48, 48));
            assert_eq!(obs.image.len(), spec.image_len());
            assert_eq!(obs.state.len(), spec.state_dim);
            assert_eq!(task_info(task).expect("info").state_dim, spec.state_dim);
            assert_eq!(
                task_info(task).expect("info").action_dim,
                env.action_spec().dim
            );
        }
    }
}
