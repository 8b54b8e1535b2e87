//! Wrappers: action repeat, time limit, and the stochastic reward of the paper's App. B.
//!
//! [`crate::make`] stacks them as `StochasticReward(TimeLimit(ActionRepeat(task)))`: the time limit counts
//! agent steps, and the stochastic reward acts on agent-step rewards, i.e. on the transitions a dataset
//! stores, which is where the paper applies it.

use lodac_core::SeedTree;
use lodac_core::env::{ActionSpec, Env, EnvError, Observation, ObservationSpec, Step};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;

/// Repeats each action `repeat` times and sums the rewards (DMC's `action_repeat` / V-D4RL convention).
/// Stops early if the inner episode ends. The observation is the one after the last repeat.
pub struct ActionRepeat<E> {
    inner: E,
    repeat: u32,
}

impl<E: Env> ActionRepeat<E> {
    /// Wraps `inner`; `repeat` is at least 1.
    pub fn new(inner: E, repeat: u32) -> Self {
        Self {
            inner,
            repeat: repeat.max(1),
        }
    }
}

macro_rules! delegate_env {
    () => {
        fn name(&self) -> &str {
            self.inner.name()
        }
        fn action_spec(&self) -> ActionSpec {
            self.inner.action_spec()
        }
        fn observation_spec(&self) -> ObservationSpec {
            self.inner.observation_spec()
        }
        fn physics_state(&self) -> Vec<f64> {
            self.inner.physics_state()
        }
        fn set_physics_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
            self.inner.set_physics_state(state)
        }
        fn render(&self) -> Vec<u8> {
            self.inner.render()
        }
        fn state_vector(&self) -> Vec<f32> {
            self.inner.state_vector()
        }
    };
}

impl<E: Env> Env for ActionRepeat<E> {
    delegate_env!();

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let mut step = self.inner.step(action)?;
        for _ in 1..self.repeat {
            if step.done() {
                break;
            }
            let next = self.inner.step(action)?;
            step.reward += next.reward;
            step.info.reward_clean += next.info.reward_clean;
            step.info.penalties += next.info.penalties;
            step.info.task_penalties += next.info.task_penalties;
            step.info.risk_steps += next.info.risk_steps;
            step.obs = next.obs;
            step.terminated = next.terminated;
            step.truncated = next.truncated;
        }
        Ok(step)
    }
}

/// Truncates episodes after `max_steps` steps (of whatever it wraps: agent steps above an action repeat).
/// Stepping past the limit without a reset is an error.
pub struct TimeLimit<E> {
    inner: E,
    max_steps: u64,
    t: u64,
    running: bool,
}

impl<E: Env> TimeLimit<E> {
    /// Wraps `inner`.
    pub fn new(inner: E, max_steps: u64) -> Self {
        Self {
            inner,
            max_steps,
            t: 0,
            running: false,
        }
    }
}

impl<E: Env> Env for TimeLimit<E> {
    delegate_env!();

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        self.t = 0;
        self.running = true;
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        if !self.running {
            return Err(EnvError::NotRunning {
                task: self.inner.name().to_string(),
                reason: "step called before reset or after the episode ended".into(),
            });
        }
        let mut step = self.inner.step(action)?;
        self.t += 1;
        if self.t >= self.max_steps && !step.terminated {
            step.truncated = true;
        }
        if step.done() {
            self.running = false;
        }
        Ok(step)
    }
}

/// Parameters of [`StochasticReward`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StochasticRewardParams {
    /// Penalty size `lambda` (paper: 8).
    pub lambda: f32,
    /// Penalty probability `p0` on steps above the threshold (paper: 0.1).
    pub p0: f32,
    /// Threshold `r_bar`: only steps with `r > r_bar` can be penalised.
    pub r_bar: f32,
}

/// The stochastic reward of the paper's App. B: `r_t = r(s_t, a_t) - lambda * 1{r(s_t, a_t) > r_bar} * B(p0)`,
/// where `r` is the wrapped env's reward and `B(p0)` an independent Bernoulli draw per step.
///
/// Seeding: the penalty stream of an episode is `SeedTree::new(seed).child("stochastic_reward")
/// .index(reset_seed)`, so the same (wrapper seed, reset seed) gives the same penalties, and different
/// episodes (reset seeds from the caller) get independent ones. One uniform is drawn every step, above
/// the threshold or not, so the draw of step `t` does not depend on earlier rewards.
///
/// `info.reward_clean` and `info.task_penalties` are passed through untouched (the task's reward and
/// its own penalties), and `info.penalties` counts this penalty too.
pub struct StochasticReward<E> {
    inner: E,
    params: StochasticRewardParams,
    seed: u64,
    rng: ChaCha8Rng,
}

impl<E: Env> StochasticReward<E> {
    /// Wraps `inner` with the given parameters and stream seed.
    pub fn new(inner: E, params: StochasticRewardParams, seed: u64) -> Self {
        Self {
            inner,
            params,
            seed,
            rng: Self::stream(seed, 0),
        }
    }

    fn stream(seed: u64, reset_seed: u64) -> ChaCha8Rng {
        SeedTree::new(seed)
            .child("stochastic_reward")
            .index(reset_seed)
            .rng()
    }

    /// The parameters.
    pub fn params(&self) -> StochasticRewardParams {
        self.params
    }
}

impl<E: Env> Env for StochasticReward<E> {
    delegate_env!();

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        self.rng = Self::stream(self.seed, seed);
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let mut step = self.inner.step(action)?;
        let u: f32 = self.rng.random();
        if step.reward > self.params.r_bar && u < self.params.p0 {
            step.reward -= self.params.lambda;
            step.info.penalties += 1;
        }
        Ok(step)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A test env whose reward at step t is `rewards[t % len]`.
    struct Scripted {
        rewards: Vec<f32>,
        t: usize,
    }

    impl Env for Scripted {
        fn name(&self) -> &str {
            "scripted"
        }
        fn reset(&mut self, _seed: u64) -> Result<Observation, EnvError> {
            self.t = 0;
            Ok(self.observation())
        }
        fn step(&mut self, _action: &[f32]) -> Result<Step, EnvError> {
            let reward = self.rewards[self.t % self.rewards.len()];
            self.t += 1;
            let mut step = Step::continuing(self.observation(), reward, 0);
            // Every step exposed to risk, so that wrappers' sums of `risk_steps` are visible.
            step.info.risk_steps = 1;
            Ok(step)
        }
        fn action_spec(&self) -> ActionSpec {
            ActionSpec { dim: 1 }
        }
        fn observation_spec(&self) -> ObservationSpec {
            ObservationSpec {
                height: 1,
                width: 1,
                state_dim: 1,
            }
        }
        fn physics_state(&self) -> Vec<f64> {
            vec![self.t as f64]
        }
        fn set_physics_state(&mut self, s: &[f64]) -> Result<(), EnvError> {
            self.t = s[0] as usize;
            Ok(())
        }
        fn render(&self) -> Vec<u8> {
            vec![0; 3]
        }
        fn state_vector(&self) -> Vec<f32> {
            vec![self.t as f32]
        }
    }

    fn scripted(rewards: &[f32]) -> Scripted {
        Scripted {
            rewards: rewards.to_vec(),
            t: 0,
        }
    }

    #[test]
    fn action_repeat_sums_rewards() {
        let mut env = ActionRepeat::new(scripted(&[1.0, 2.0, 3.0, 4.0, 5.0]), 3);
        env.reset(0).expect("reset");
        let s = env.step(&[0.0]).expect("step");
        assert_eq!(s.reward, 6.0);
        assert_eq!(s.info.reward_clean, 6.0);
        assert_eq!(s.info.risk_steps, 3, "one per repeated step");
        assert_eq!(s.obs.state, vec![3.0]);
        let s = env.step(&[0.0]).expect("step");
        assert_eq!(s.reward, 4.0 + 5.0 + 1.0);
    }

    #[test]
    fn action_repeat_stops_at_time_limit_of_inner() {
        let mut env = ActionRepeat::new(TimeLimit::new(scripted(&[1.0]), 4), 3);
        env.reset(0).expect("reset");
        assert_eq!(env.step(&[0.0]).expect("step").reward, 3.0);
        let s = env.step(&[0.0]).expect("step");
        assert_eq!(s.reward, 1.0);
        assert!(s.truncated && !s.terminated);
    }

    #[test]
    fn time_limit_truncates_and_refuses_further_steps() {
        let mut env = TimeLimit::new(scripted(&[1.0]), 2);
        assert!(env.step(&[0.0]).is_err(), "step before reset");
        env.reset(0).expect("reset");
        assert!(!env.step(&[0.0]).expect("step").truncated);
        assert!(env.step(&[0.0]).expect("step").truncated);
        let err = env.step(&[0.0]).expect_err("past the limit");
        assert!(err.to_string().contains("scripted"), "{err}");
        env.reset(1).expect("reset");
        assert!(!env.step(&[0.0]).expect("step").truncated);
    }

    /// Penalties hit about a fraction p0 of the steps above r_bar (binomial tolerance of 5 standard
    /// deviations), never a step at or below r_bar, and subtract exactly lambda.
    #[test]
    fn stochastic_reward_statistics() {
        let params = StochasticRewardParams {
            lambda: 8.0,
            p0: 0.1,
            r_bar: 0.5,
        };
        // Alternating rewards below, at and above the threshold.
        let mut env = StochasticReward::new(scripted(&[0.2, 0.5, 0.9, 1.0]), params, 7);
        let (mut above, mut hits) = (0u64, 0u64);
        for episode in 0..50 {
            env.reset(episode).expect("reset");
            for _ in 0..400 {
                let s = env.step(&[0.0]).expect("step");
                let clean = s.info.reward_clean;
                if clean > 0.5 {
                    above += 1;
                    if s.info.penalties == 1 {
                        hits += 1;
                        assert_eq!(s.reward, clean - 8.0);
                    } else {
                        assert_eq!(s.reward, clean);
                    }
                } else {
                    assert_eq!(s.reward, clean, "penalised at or below r_bar");
                    assert_eq!(s.info.penalties, 0);
                }
            }
        }
        let p = hits as f64 / above as f64;
        let sd = (0.1 * 0.9 / above as f64).sqrt();
        assert!(
            (p - 0.1).abs() < 5.0 * sd,
            "frequency {p} over {above} steps"
        );
    }

    #[test]
    fn stochastic_reward_is_seeded_per_episode() {
        let params = StochasticRewardParams {
            lambda: 8.0,
            p0: 0.5,
            r_bar: 0.0,
        };
        let run = |wrapper_seed: u64, reset_seed: u64| {
            let mut env = StochasticReward::new(scripted(&[1.0]), params, wrapper_seed);
            env.reset(reset_seed).expect("reset");
            (0..64)
                .map(|_| env.step(&[0.0]).expect("step").reward)
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1, 2), run(1, 2));
        assert_ne!(run(1, 2), run(1, 3));
        assert_ne!(run(1, 2), run(2, 2));
    }
}
