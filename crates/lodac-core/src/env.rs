//! The environment interface every lodac task implements (DESIGN.md section 4).
//!
//! An environment is an episodic MDP observed through pixels: [`Env::reset`] starts an episode from a seed,
//! [`Env::step`] applies one action and returns the next [`Observation`], the reward and the end-of-episode
//! flags. The trait is object safe (`Box<dyn Env>`), and `Send` so that episodes can run on worker threads.
//!
//! Conventions, shared by every implementation:
//! - **Actions** are continuous vectors in the box `[-1, 1]^d` ([`ActionSpec`]). A vector of the wrong
//!   length, or with a NaN or infinite entry, is an error ([`EnvError::ActionLength`],
//!   [`EnvError::ActionNotFinite`]) that names the task, the index and the value. Finite entries outside
//!   `[-1, 1]` are **clipped**, not rejected, as MuJoCo does for a `ctrllimited` actuator in DMC: an agent's
//!   Gaussian policy can overshoot the box and must still be able to act. Use [`check_action`].
//! - **Observations** carry the image (`H x W x 3` `u8`, row-major RGB, `image[(y * W + x) * 3 + c]`,
//!   `y = 0` at the top) and the low-dimensional state vector of [`ObservationSpec::state_dim`] entries.
//! - **Pixels are a pure function of the physics state**: [`Env::render`] reads nothing but what
//!   [`Env::physics_state`] returns, so a stored state can be re-rendered byte for byte with
//!   [`Env::set_physics_state`] followed by [`Env::render`].
//! - **Determinism**: the same reset seed and the same actions give the same trajectory, rewards and pixels.

use thiserror::Error;

/// Errors of environments: invalid actions, unknown tasks, bad configuration.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EnvError {
    /// An action vector with the wrong number of entries.
    #[error("task `{task}`: action has {got} entries, expected {expected}")]
    ActionLength {
        /// Task name.
        task: String,
        /// The action dimension of the task.
        expected: usize,
        /// The length that was passed.
        got: usize,
    },
    /// An action entry that is NaN or infinite.
    #[error("task `{task}`: action[{index}] = {value} is not finite")]
    ActionNotFinite {
        /// Task name.
        task: String,
        /// Index of the offending entry.
        index: usize,
        /// The offending value.
        value: f32,
    },
    /// A physics state vector that does not fit the task.
    #[error("task `{task}`: physics state has {got} entries, expected {expected}")]
    StateLength {
        /// Task name.
        task: String,
        /// The physics state length of the task.
        expected: usize,
        /// The length that was passed.
        got: usize,
    },
    /// `step` was called before `reset`, or after the episode ended.
    #[error("task `{task}`: {reason}")]
    NotRunning {
        /// Task name.
        task: String,
        /// What was wrong.
        reason: String,
    },
    /// No task of that name is registered.
    #[error("unknown task `{name}`{}; known tasks: {known}", suggestion.as_ref().map(|s| format!(" (did you mean `{s}`?)")).unwrap_or_default())]
    UnknownTask {
        /// The name asked for.
        name: String,
        /// The closest known name, if one is close.
        suggestion: Option<String>,
        /// Comma-separated list of the known names.
        known: String,
    },
    /// The task exists but cannot be built in this build (e.g. a feature or a library is missing).
    #[error("task `{task}` is unavailable: {reason}")]
    Unavailable {
        /// Task name.
        task: String,
        /// Why, and what to do about it.
        reason: String,
    },
    /// A configuration value out of range or inconsistent.
    #[error("invalid environment configuration: {0}")]
    Config(String),
}

/// The action space: the box `[-1, 1]^dim`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActionSpec {
    /// Number of action entries.
    pub dim: usize,
}

impl ActionSpec {
    /// Lower bound of every entry.
    pub const LOW: f32 = -1.0;
    /// Upper bound of every entry.
    pub const HIGH: f32 = 1.0;
}

/// The observation space: an RGB image and a low-dimensional state vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObservationSpec {
    /// Image height in pixels.
    pub height: usize,
    /// Image width in pixels.
    pub width: usize,
    /// Number of entries of [`Observation::state`].
    pub state_dim: usize,
}

impl ObservationSpec {
    /// Colour channels of the image (RGB).
    pub const CHANNELS: usize = 3;

    /// Number of bytes of one image, `height * width * 3`.
    pub fn image_len(&self) -> usize {
        self.height * self.width * Self::CHANNELS
    }
}

/// One observation.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// `H x W x 3` bytes, row-major RGB: pixel `(x, y)` channel `c` is at `(y * W + x) * 3 + c`, `y = 0` at
    /// the top. The shape is given by [`Env::observation_spec`].
    pub image: Vec<u8>,
    /// The low-dimensional state (task specific, documented by each task), `state_dim` entries.
    pub state: Vec<f32>,
}

/// Side information of a step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepInfo {
    /// The task's own reward for this step before any reward-changing wrapper (e.g. the stochastic reward
    /// of App. B), summed over action repeats like [`Step::reward`]. Equal to `reward` without such a wrapper.
    pub reward_clean: f32,
    /// How many stochastic penalties were applied during this step, by the task itself (e.g. the risky region
    /// of `point_mass_risky`) or by a wrapper. Diagnostics only.
    pub penalties: u32,
    /// Of `penalties`, the task's own (none of a reward-changing wrapper's): what `penalties` would be
    /// without such a wrapper, as `reward_clean` is the reward without it.
    pub task_penalties: u32,
    /// How many (sub)steps of this step ended where the task's own random penalty can strike (e.g. inside
    /// `point_mass_risky`'s red disk), whether or not it struck. Diagnostics only: it measures how much
    /// risk a policy takes, which the rare penalties themselves show only noisily.
    pub risk_steps: u32,
}

/// The result of one [`Env::step`].
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation after the action.
    pub obs: Observation,
    /// The reward of the transition.
    pub reward: f32,
    /// The episode ended in a terminal state (no bootstrapping past it).
    pub terminated: bool,
    /// The episode was cut by a time limit (bootstrapping past it is valid).
    pub truncated: bool,
    /// Side information.
    pub info: StepInfo,
}

impl Step {
    /// A step of a task that does not end by itself (time limits are a wrapper's job): not terminated,
    /// not truncated, and the task's reward is also the clean reward (`penalties` counts the task's own
    /// random penalties in it, e.g. `point_mass_risky`'s risky region).
    pub fn continuing(obs: Observation, reward: f32, penalties: u32) -> Self {
        Self {
            obs,
            reward,
            terminated: false,
            truncated: false,
            info: StepInfo {
                reward_clean: reward,
                penalties,
                task_penalties: penalties,
                risk_steps: 0,
            },
        }
    }

    /// Whether the episode is over (terminated or truncated).
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// An episodic environment observed through pixels. See the module docs for the shared conventions.
pub trait Env: Send {
    /// The task name, as registered (used in error messages).
    fn name(&self) -> &str;

    /// Starts a new episode. The initial state (and every random draw of the episode) is a pure function of
    /// `seed`.
    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError>;

    /// Applies one action (see the module docs for validation and clipping).
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError>;

    /// The action space.
    fn action_spec(&self) -> ActionSpec;

    /// The observation space.
    fn observation_spec(&self) -> ObservationSpec;

    /// The full physics state (positions, velocities, ...), enough to re-render the scene.
    fn physics_state(&self) -> Vec<f64>;

    /// Restores a physics state returned by [`Env::physics_state`] of the same task.
    fn set_physics_state(&mut self, state: &[f64]) -> Result<(), EnvError>;

    /// Renders the current physics state: `H x W x 3` RGB bytes as in [`Observation::image`].
    fn render(&self) -> Vec<u8>;

    /// The low-dimensional state vector of the current physics state, as in [`Observation::state`].
    fn state_vector(&self) -> Vec<f32>;

    /// The current observation (image and state), without stepping.
    fn observation(&self) -> Observation {
        Observation {
            image: self.render(),
            state: self.state_vector(),
        }
    }
}

impl<E: Env + ?Sized> Env for Box<E> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        (**self).reset(seed)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        (**self).step(action)
    }
    fn action_spec(&self) -> ActionSpec {
        (**self).action_spec()
    }
    fn observation_spec(&self) -> ObservationSpec {
        (**self).observation_spec()
    }
    fn physics_state(&self) -> Vec<f64> {
        (**self).physics_state()
    }
    fn set_physics_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        (**self).set_physics_state(state)
    }
    fn render(&self) -> Vec<u8> {
        (**self).render()
    }
    fn state_vector(&self) -> Vec<f32> {
        (**self).state_vector()
    }
    fn observation(&self) -> Observation {
        (**self).observation()
    }
}

/// Validates an action against a `dim`-dimensional box and returns it clipped to `[-1, 1]`.
///
/// Errors name the task, the index and the value: wrong length gives [`EnvError::ActionLength`], a NaN or
/// infinite entry gives [`EnvError::ActionNotFinite`]. Finite values outside the box are clipped (see the
/// module docs for why).
pub fn check_action(task: &str, dim: usize, action: &[f32]) -> Result<Vec<f32>, EnvError> {
    if action.len() != dim {
        return Err(EnvError::ActionLength {
            task: task.to_string(),
            expected: dim,
            got: action.len(),
        });
    }
    action
        .iter()
        .enumerate()
        .map(|(index, &value)| {
            if value.is_finite() {
                Ok(value.clamp(ActionSpec::LOW, ActionSpec::HIGH))
            } else {
                Err(EnvError::ActionNotFinite {
                    task: task.to_string(),
                    index,
                    value,
                })
            }
        })
        .collect()
}

/// Checks the length of a physics state passed to [`Env::set_physics_state`].
pub fn check_state_len(task: &str, expected: usize, state: &[f64]) -> Result<(), EnvError> {
    if state.len() == expected {
        Ok(())
    } else {
        Err(EnvError::StateLength {
            task: task.to_string(),
            expected,
            got: state.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clips_out_of_box_actions() {
        let a = check_action("t", 3, &[-2.0, 0.5, 7.0]).expect("finite action");
        assert_eq!(a, vec![-1.0, 0.5, 1.0]);
    }

    #[test]
    fn wrong_length_names_task_and_lengths() {
        let err = check_action("point_mass_risky", 2, &[0.0]).expect_err("too short");
        assert_eq!(
            err.to_string(),
            "task `point_mass_risky`: action has 1 entries, expected 2"
        );
    }

    #[test]
    fn nan_names_task_index_and_value() {
        let err = check_action("cartpole_swingup", 2, &[0.0, f32::NAN]).expect_err("nan");
        assert_eq!(
            err.to_string(),
            "task `cartpole_swingup`: action[1] = NaN is not finite"
        );
        let err = check_action("c", 1, &[f32::NEG_INFINITY]).expect_err("inf");
        assert_eq!(err.to_string(), "task `c`: action[0] = -inf is not finite");
    }

    #[test]
    fn unknown_task_message_has_suggestion() {
        let err = EnvError::UnknownTask {
            name: "cartpole".into(),
            suggestion: Some("cartpole_swingup".into()),
            known: "a, b".into(),
        };
        assert_eq!(
            err.to_string(),
            "unknown task `cartpole` (did you mean `cartpole_swingup`?); known tasks: a, b"
        );
    }

    #[test]
    fn trait_is_object_safe() {
        fn _takes(_: &dyn Env) {}
    }
}
