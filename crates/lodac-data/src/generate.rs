//! Dataset generation: roll a behaviour policy out in an environment and record V-D4RL-style episodes.
//!
//! Each episode `i` resets with `seeds.index(i).seed_u64()` and drives its own policy made by
//! `make_policy(i)`, so an episode is a pure function of its index: episodes are generated in parallel
//! (rayon, in batches) and collected in index order, and the result does not depend on the number of
//! threads. Every row stores the observation image, the low-dimensional state and the physics state
//! (so pixels can be re-rendered later, e.g. at another resolution), in Dreamer's alignment (see
//! [`Episode`]). Rewards are the environment's own (`reward_clean` = `reward`); the stochastic
//! reward of App. B is applied afterwards, offline, by [`crate::relabel()`], so that the Bernoulli draws are
//! recorded once per transition.

use lodac_core::SeedTree;
use lodac_core::env::{Env, EnvError, Observation};
use rayon::prelude::*;

use crate::episode::Episode;
use crate::error::DataError;

/// A stateful policy: observation in, action in `[-1, 1]^A` out.
pub type Policy = Box<dyn FnMut(&Observation) -> Vec<f32> + Send>;

/// Roll out episodes until `transitions` transitions are recorded; the last episode is cut to make the
/// count exact (its last row is marked `is_last`, not terminal).
///
/// `make_env` builds a fresh environment (with its time limit) per episode; `make_policy(i)` the policy of
/// episode `i`.
pub fn collect_episodes<E, P>(
    make_env: E,
    make_policy: P,
    transitions: usize,
    seeds: &SeedTree,
) -> Result<Vec<Episode>, DataError>
where
    E: Fn() -> Result<Box<dyn Env>, EnvError> + Sync,
    P: Fn(u64) -> Policy + Sync,
{
    if transitions == 0 {
        return Err(DataError::InvalidArgument(
            "a dataset needs at least one transition".into(),
        ));
    }
    let batch = (rayon::current_num_threads() * 2).max(2) as u64;
    let mut episodes = Vec::new();
    let mut total = 0usize;
    let mut next = 0u64;
    while total < transitions {
        let results: Vec<Result<Episode, DataError>> = (next..next + batch)
            .into_par_iter()
            .map(|i| rollout(&make_env, make_policy(i), seeds.index(i).seed_u64()))
            .collect();
        next += batch;
        for result in results {
            let mut episode = result?;
            if total >= transitions {
                break;
            }
            let room = transitions - total;
            if episode.transitions() > room {
                episode.truncate(room + 1);
            }
            total += episode.transitions();
            episodes.push(episode);
        }
    }
    Ok(episodes)
}

/// One episode from `reset(seed)` to the end (terminal or truncated).
fn rollout<E>(make_env: &E, mut policy: Policy, seed: u64) -> Result<Episode, DataError>
where
    E: Fn() -> Result<Box<dyn Env>, EnvError>,
{
    let env_error = |e: EnvError| DataError::InvalidArgument(format!("environment: {e}"));
    let mut env = make_env().map_err(env_error)?;
    let spec = env.observation_spec();
    let action_dim = env.action_spec().dim;
    let mut obs = env.reset(seed).map_err(env_error)?;
    let physics = env.physics_state();
    let mut episode = Episode::start(
        spec.height,
        spec.width,
        action_dim,
        &obs.image,
        Some(&obs.state),
        Some(&physics),
    );
    loop {
        let action = policy(&obs);
        let step = env.step(&action).map_err(env_error)?;
        let physics = env.physics_state();
        // The stored action is the one the environment executed (clipped to the box).
        let executed: Vec<f32> = action.iter().map(|a| a.clamp(-1.0, 1.0)).collect();
        episode.push(
            &executed,
            step.reward,
            &step.obs.image,
            Some(&step.obs.state),
            Some(&physics),
            step.terminated,
            step.truncated,
        );
        if step.done() {
            return Ok(episode);
        }
        obs = step.obs;
    }
}

/// Mean return of `episodes` episodes of a policy (the reference returns of normalized scores: a random
/// policy is 0, the expert 100), with reset seeds `seeds.index(i)`.
pub fn mean_return<E, P>(
    make_env: E,
    make_policy: P,
    episodes: u64,
    seeds: &SeedTree,
) -> Result<f64, DataError>
where
    E: Fn() -> Result<Box<dyn Env>, EnvError> + Sync,
    P: Fn(u64) -> Policy + Sync,
{
    let returns: Vec<Result<f64, DataError>> = (0..episodes)
        .into_par_iter()
        .map(|i| {
            rollout(&make_env, make_policy(i), seeds.index(i).seed_u64())
                .map(|e| e.episode_return())
        })
        .collect();
    let returns = returns.into_iter().collect::<Result<Vec<f64>, _>>()?;
    Ok(returns.iter().sum::<f64>() / returns.len().max(1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lodac_core::env::{ActionSpec, ObservationSpec, Step, StepInfo};

    /// A 1-D counter env: state = step count, reward = action, 5 steps then truncated.
    struct Counter {
        t: u32,
        seed: u64,
    }

    impl Env for Counter {
        fn name(&self) -> &str {
            "counter"
        }
        fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
            self.t = 0;
            self.seed = seed;
            Ok(self.observation())
        }
        fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
            self.t += 1;
            Ok(Step {
                obs: self.observation(),
                reward: action[0],
                terminated: false,
                truncated: self.t == 5,
                info: StepInfo {
                    reward_clean: action[0],
                    penalties: 0,
                },
            })
        }
        fn action_spec(&self) -> ActionSpec {
            ActionSpec { dim: 1 }
        }
        fn observation_spec(&self) -> ObservationSpec {
            ObservationSpec {
                height: 2,
                width: 2,
                state_dim: 1,
            }
        }
        fn physics_state(&self) -> Vec<f64> {
            vec![f64::from(self.t), self.seed as f64]
        }
        fn set_physics_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
            self.t = state[0] as u32;
            Ok(())
        }
        fn render(&self) -> Vec<u8> {
            vec![self.t as u8; 12]
        }
        fn state_vector(&self) -> Vec<f32> {
            vec![self.t as f32]
        }
    }

    fn make() -> Result<Box<dyn Env>, EnvError> {
        Ok(Box::new(Counter { t: 0, seed: 0 }))
    }

    fn policy(i: u64) -> Policy {
        Box::new(move |_obs| vec![i as f32 * 0.1])
    }

    #[test]
    fn exact_transition_count_alignment_and_order() {
        let seeds = SeedTree::new(1).child("dataset");
        let episodes = collect_episodes(make, policy, 12, &seeds).expect("collect");
        // 5 + 5 + 2 transitions; the last episode is cut and marked is_last, not terminal.
        let lens: Vec<usize> = episodes.iter().map(Episode::transitions).collect();
        assert_eq!(lens, vec![5, 5, 2]);
        let last = episodes.last().expect("last");
        assert_eq!(last.is_last, vec![false, false, true]);
        assert!(last.is_terminal.iter().all(|t| !t));
        // Dreamer alignment: row 0 is the reset with placeholders, rows 1.. the action that led there.
        let e1 = &episodes[1];
        assert_eq!(e1.reward[0], 0.0);
        assert!(
            (e1.reward[1] - 0.1).abs() < 1e-6,
            "episode 1's policy acts 0.1"
        );
        assert_eq!(e1.frame(3), &[3u8; 12]);
        let physics = e1.physics.as_ref().expect("physics");
        assert_eq!(
            physics[1],
            seeds.index(1).seed_u64() as f64,
            "reset with the episode's seed"
        );
        for e in &episodes {
            e.check(std::path::Path::new("generated"))
                .expect("valid episode");
        }
    }

    #[test]
    fn independent_of_thread_count() {
        let seeds = SeedTree::new(2);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool");
        let a = one
            .install(|| collect_episodes(make, policy, 23, &seeds))
            .expect("a");
        let three = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .expect("pool");
        let b = three
            .install(|| collect_episodes(make, policy, 23, &seeds))
            .expect("b");
        assert_eq!(a, b);
        let mean = mean_return(make, policy, 4, &seeds).expect("mean");
        // Episode i earns 5 * 0.1 i; mean over i = 0..4 is 0.75.
        assert!((mean - 0.75).abs() < 1e-6, "{mean}");
    }

    #[test]
    fn zero_transitions_is_an_error() {
        assert!(collect_episodes(make, policy, 0, &SeedTree::new(0)).is_err());
    }
}
