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
use lodac_core::env::{Env, EnvError, Observation, ObservationSpec};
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
    collect_episodes_with_progress(make_env, make_policy, transitions, seeds, &mut |_| {})
}

/// [`collect_episodes`], calling `progress(transitions_so_far)` after each parallel batch of episodes
/// (for a progress bar; the result is the same).
pub fn collect_episodes_with_progress<E, P>(
    make_env: E,
    make_policy: P,
    transitions: usize,
    seeds: &SeedTree,
    progress: &mut dyn FnMut(usize),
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
        total = keep_within(&mut episodes, results, total, transitions)?;
        progress(total);
    }
    Ok(episodes)
}

/// Append `results` in order to `episodes`, which hold `total` transitions, until they hold
/// `transitions`: the episode that crosses the budget is truncated to fit, the ones after it are
/// dropped. Every result is checked, so an error is never hidden by the budget. Returns the new total.
fn keep_within(
    episodes: &mut Vec<Episode>,
    results: Vec<Result<Episode, DataError>>,
    mut total: usize,
    transitions: usize,
) -> Result<usize, DataError> {
    for result in results {
        let mut episode = result?;
        if total >= transitions {
            continue;
        }
        let room = transitions - total;
        if episode.transitions() > room {
            episode.truncate(room + 1);
        }
        total += episode.transitions();
        episodes.push(episode);
    }
    Ok(total)
}

/// A recorded trajectory to turn into an [`Episode`] by re-rendering (the training episodes of a SAC
/// behaviour run, for `expert_replay`). `T` = `actions.len()` steps.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedEpisode {
    /// Where it was read from (named in errors), e.g. `run/episodes/train-000003.json`.
    pub source: String,
    /// `T + 1` physics states ([`Env::physics_state`]): after the reset, then after each step.
    pub physics_states: Vec<Vec<f64>>,
    /// `T + 1` low-dimensional states recorded with them; the re-rendered states must match.
    pub states: Vec<Vec<f32>>,
    /// `T` executed actions.
    pub actions: Vec<Vec<f32>>,
    /// `T` rewards to store (the task's own rewards; App. B is applied later by [`crate::relabel()`]).
    pub rewards: Vec<f32>,
    /// Whether the last step ended in a terminal state (else the episode was truncated by its time limit).
    pub terminated: bool,
}

impl RecordedEpisode {
    /// Number of transitions, `T`.
    pub fn transitions(&self) -> usize {
        self.actions.len()
    }
}

/// Largest accepted difference between a recorded state and the state of the restored physics,
/// relative to `1 + |recorded|`. Both come from the same f64 physics through the same code, so they
/// agree to the last bit in practice; the slack only absorbs f32 rounding should a task compute the
/// state vector differently after a restore.
const STATE_TOLERANCE: f32 = 1e-5;

/// Re-render a recorded trajectory as an [`Episode`]: for each physics state, restore it in `env`
/// ([`Env::set_physics_state`]), render the frame and read the state vector, which must equal the
/// recorded state (within `STATE_TOLERANCE`; a mismatch means the environment is not the one that
/// recorded the trajectory: other task, other version, other physics layout). Rows are in Dreamer's
/// alignment, like [`collect_episodes`]'s; the frame size is `env`'s.
pub fn rerender_episode(env: &mut dyn Env, rec: &RecordedEpisode) -> Result<Episode, DataError> {
    let bad = |message: String| DataError::InvalidArgument(format!("{}: {message}", rec.source));
    let t = rec.actions.len();
    if t == 0 {
        return Err(bad("the episode has no steps".into()));
    }
    if rec.physics_states.len() != t + 1 || rec.states.len() != t + 1 || rec.rewards.len() != t {
        return Err(bad(format!(
            "{t} actions need {} physics states, {} states and {t} rewards; found {}, {} and {}",
            t + 1,
            t + 1,
            rec.physics_states.len(),
            rec.states.len(),
            rec.rewards.len()
        )));
    }
    let spec = env.observation_spec();
    let action_dim = env.action_spec().dim;
    let env_name = env.name().to_string();
    let mut restore = |row: usize| -> Result<Observation, DataError> {
        env.set_physics_state(&rec.physics_states[row])
            .map_err(|e| bad(format!("row {row}: {e}")))?;
        let obs = env.observation();
        let recorded = &rec.states[row];
        if recorded.len() != obs.state.len() {
            return Err(bad(format!(
                "row {row}: recorded state has {} entries, `{env_name}` has {}",
                recorded.len(),
                obs.state.len()
            )));
        }
        if let Some((i, (a, b))) = obs
            .state
            .iter()
            .zip(recorded)
            .enumerate()
            .find(|(_, (a, b))| (*a - *b).abs() > STATE_TOLERANCE * (1.0 + b.abs()))
        {
            return Err(bad(format!(
                "row {row}: state[{i}] of the restored physics is {a}, the recorded one {b}: the \
                 environment `{env_name}` does not reproduce this recording"
            )));
        }
        Ok(obs)
    };
    let obs = restore(0)?;
    let mut episode = start_episode(&spec, action_dim, &obs, &rec.physics_states[0]);
    for (k, action) in rec.actions.iter().enumerate() {
        if action.len() != action_dim {
            return Err(bad(format!(
                "action {k} has {} entries, `{env_name}` takes {action_dim}",
                action.len()
            )));
        }
        let row = k + 1;
        let obs = restore(row)?;
        let last = row == t;
        episode.push(
            action,
            rec.rewards[k],
            &obs.image,
            Some(&obs.state),
            Some(&rec.physics_states[row]),
            last && rec.terminated,
            last,
        );
    }
    Ok(episode)
}

/// [`rerender_episode`] for many recordings in parallel (each on its own `make_env()`), keeping the
/// order; the last episode is cut so that the total is exactly `transitions` (it must not exceed what
/// `recorded` holds). `progress(transitions_so_far)` is called after each parallel batch.
pub fn rerender_episodes<E>(
    make_env: E,
    recorded: &[RecordedEpisode],
    transitions: usize,
    progress: &mut dyn FnMut(usize),
) -> Result<Vec<Episode>, DataError>
where
    E: Fn() -> Result<Box<dyn Env>, EnvError> + Sync,
{
    let available: usize = recorded.iter().map(RecordedEpisode::transitions).sum();
    if transitions == 0 || transitions > available {
        return Err(DataError::InvalidArgument(format!(
            "asked for {transitions} transitions from recordings that hold {available}"
        )));
    }
    let batch = (rayon::current_num_threads() * 2).max(2);
    let mut episodes = Vec::new();
    let mut total = 0usize;
    for chunk in recorded.chunks(batch) {
        let results: Vec<Result<Episode, DataError>> = chunk
            .par_iter()
            .map(|rec| {
                let mut env = make_env().map_err(|e| {
                    DataError::InvalidArgument(format!("{}: environment: {e}", rec.source))
                })?;
                rerender_episode(env.as_mut(), rec)
            })
            .collect();
        total = keep_within(&mut episodes, results, total, transitions)?;
        progress(total);
        if total >= transitions {
            break;
        }
    }
    Ok(episodes)
}

/// An episode whose first row is `obs`, with its state and the physics state `physics`: both the
/// rollouts and the re-rendered recordings store them.
fn start_episode(
    spec: &ObservationSpec,
    action_dim: usize,
    obs: &Observation,
    physics: &[f64],
) -> Episode {
    let (image, state) = (&obs.image, Some(obs.state.as_slice()));
    Episode::start(
        spec.height,
        spec.width,
        action_dim,
        image,
        state,
        Some(physics),
    )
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
    let mut episode = start_episode(&spec, action_dim, &obs, &physics);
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
                    task_penalties: 0,
                    risk_steps: 0,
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
        let on_threads = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool")
                .install(|| collect_episodes(make, policy, 23, &seeds))
                .expect("episodes")
        };
        assert_eq!(on_threads(1), on_threads(3));
        let mean = mean_return(make, policy, 4, &seeds).expect("mean");
        // Episode i earns 5 * 0.1 i; mean over i = 0..4 is 0.75.
        assert!((mean - 0.75).abs() < 1e-6, "{mean}");
    }

    /// Record episode `i` of [`collect_episodes`] the way a SAC run does (physics, states, actions,
    /// rewards), from an episode collected with physics.
    fn record(e: &Episode, source: &str) -> RecordedEpisode {
        let physics = e.physics.as_ref().expect("physics");
        let state = e.state.as_ref().expect("state");
        RecordedEpisode {
            source: source.into(),
            physics_states: physics.chunks(e.physics_dim).map(<[f64]>::to_vec).collect(),
            states: state.chunks(e.state_dim).map(<[f32]>::to_vec).collect(),
            actions: (1..e.len()).map(|t| e.action_at(t).to_vec()).collect(),
            rewards: e.reward[1..].to_vec(),
            terminated: e.is_terminal.last().copied().unwrap_or(false),
        }
    }

    #[test]
    fn rerendering_a_recording_reproduces_the_episode() {
        let seeds = SeedTree::new(3);
        let episodes = collect_episodes(make, policy, 10, &seeds).expect("collect");
        let recorded: Vec<RecordedEpisode> = episodes
            .iter()
            .enumerate()
            .map(|(i, e)| record(e, &format!("rec-{i}")))
            .collect();
        let mut seen = Vec::new();
        let again = rerender_episodes(make, &recorded, 10, &mut |n| seen.push(n)).expect("again");
        assert_eq!(again, episodes);
        assert_eq!(seen.last(), Some(&10));
        // An exact cut of the last episode, as in collect_episodes.
        let cut = rerender_episodes(make, &recorded, 7, &mut |_| {}).expect("cut");
        let lens: Vec<usize> = cut.iter().map(Episode::transitions).collect();
        assert_eq!(lens, vec![5, 2]);
        assert_eq!(cut[1].is_last, vec![false, false, true]);
        let err = rerender_episodes(make, &recorded, 11, &mut |_| {}).expect_err("too many");
        assert!(err.to_string().contains("hold 10"), "{err}");
    }

    #[test]
    fn a_recording_the_environment_does_not_reproduce_is_refused() {
        let seeds = SeedTree::new(3);
        let episodes = collect_episodes(make, policy, 5, &seeds).expect("collect");
        let mut rec = record(&episodes[0], "rec-0");
        rec.states[3][0] += 1.0;
        let mut env = make().expect("env");
        let err = rerender_episode(env.as_mut(), &rec).expect_err("mismatch");
        let msg = err.to_string();
        assert!(msg.contains("rec-0: row 3: state[0]"), "{msg}");
        rec.states.pop();
        let err = rerender_episode(env.as_mut(), &rec).expect_err("short");
        assert!(err.to_string().contains("6 states"), "{err}");
    }

    #[test]
    fn zero_transitions_is_an_error() {
        assert!(collect_episodes(make, policy, 0, &SeedTree::new(0)).is_err());
    }
}
