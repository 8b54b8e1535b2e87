//! A vectorised episode runner: many episodes in parallel with rayon, reproducibly.
//!
//! Each episode builds its own environment from the config and is reset with its own seed, and the
//! results come back in the order of the seeds. Episodes share nothing mutable, so the results are
//! identical to a serial run and independent of the number of threads.

use lodac_core::SeedTree;
use lodac_core::env::{Env, EnvError, Observation};
use rand::RngExt;
use rayon::prelude::*;

use crate::config::EnvConfig;
use crate::registry::make;

/// What to keep of each episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RunOptions {
    /// Keep the full trajectory (observations with images, actions, rewards, physics states).
    pub record: bool,
    /// Stop an episode after this many agent steps even if the env did not end it (0: no cap; the
    /// envs of [`make`] always have a time limit).
    pub max_steps: usize,
}

/// A recorded episode.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    /// `T + 1` observations: after the reset, then after each step.
    pub observations: Vec<Observation>,
    /// `T + 1` physics states, aligned with `observations`.
    pub physics_states: Vec<Vec<f64>>,
    /// `T` actions, as the policy returned them (before clipping).
    pub actions: Vec<Vec<f32>>,
    /// `T` rewards.
    pub rewards: Vec<f32>,
    /// `T` clean rewards (`info.reward_clean`).
    pub rewards_clean: Vec<f32>,
}

/// The result of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeResult {
    /// The reset seed.
    pub seed: u64,
    /// Sum of the rewards.
    pub ret: f64,
    /// Sum of the clean rewards.
    pub ret_clean: f64,
    /// Number of agent steps.
    pub length: usize,
    /// Number of stochastic penalties applied.
    pub penalties: u32,
    /// Whether the episode ended in a terminal state (rather than by truncation).
    pub terminated: bool,
    /// The trajectory, if [`RunOptions::record`].
    pub trajectory: Option<Trajectory>,
}

/// The reset seeds of `n` episodes under a seed tree node: `tree.index(i).seed_u64()`.
/// Pass e.g. `SeedTree::new(master).child("env")`.
pub fn episode_seeds(tree: &SeedTree, n: usize) -> Vec<u64> {
    (0..n as u64).map(|i| tree.index(i).seed_u64()).collect()
}

/// Runs one episode of `env` from `seed` with `policy`.
pub fn run_episode(
    env: &mut dyn Env,
    seed: u64,
    policy: &mut dyn FnMut(&Observation) -> Vec<f32>,
    options: RunOptions,
) -> Result<EpisodeResult, EnvError> {
    let mut obs = env.reset(seed)?;
    let mut traj = options.record.then(Trajectory::default);
    if let Some(t) = traj.as_mut() {
        t.observations.push(obs.clone());
        t.physics_states.push(env.physics_state());
    }
    let mut result = EpisodeResult {
        seed,
        ret: 0.0,
        ret_clean: 0.0,
        length: 0,
        penalties: 0,
        terminated: false,
        trajectory: None,
    };
    loop {
        let action = policy(&obs);
        let step = env.step(&action)?;
        result.ret += step.reward as f64;
        result.ret_clean += step.info.reward_clean as f64;
        result.penalties += step.info.penalties;
        result.length += 1;
        result.terminated = step.terminated;
        let done = step.done() || (options.max_steps > 0 && result.length >= options.max_steps);
        if let Some(t) = traj.as_mut() {
            t.actions.push(action);
            t.rewards.push(step.reward);
            t.rewards_clean.push(step.info.reward_clean);
            t.physics_states.push(env.physics_state());
            t.observations.push(step.obs.clone());
        }
        obs = step.obs;
        if done {
            break;
        }
    }
    result.trajectory = traj;
    Ok(result)
}

/// Runs one episode per seed in parallel with a stateless policy (see the module docs for
/// reproducibility). Results are in the order of `seeds`.
pub fn run_episodes<P>(
    config: &EnvConfig,
    seeds: &[u64],
    policy: &P,
    options: RunOptions,
) -> Result<Vec<EpisodeResult>, EnvError>
where
    P: Fn(&Observation) -> Vec<f32> + Sync,
{
    run_episodes_with(config, seeds, |_| policy, options)
}

/// Runs one episode per seed in parallel, with a per-episode policy built by `make_policy(seed)` (e.g. a
/// random policy with its own generator). Results are in the order of `seeds`.
pub fn run_episodes_with<F, Q>(
    config: &EnvConfig,
    seeds: &[u64],
    make_policy: F,
    options: RunOptions,
) -> Result<Vec<EpisodeResult>, EnvError>
where
    F: Fn(u64) -> Q + Sync,
    Q: FnMut(&Observation) -> Vec<f32>,
{
    seeds
        .par_iter()
        .map(|&seed| {
            let mut env = make(&config.task, config)?;
            let mut policy = make_policy(seed);
            run_episode(env.as_mut(), seed, &mut policy, options)
        })
        .collect()
}

/// A uniform random policy on `[-1, 1]^dim` with its own stream
/// `SeedTree::new(seed).child("random_policy")`.
pub fn random_policy(dim: usize, seed: u64) -> impl FnMut(&Observation) -> Vec<f32> + Send {
    let mut rng = SeedTree::new(seed).child("random_policy").rng();
    move |_obs| (0..dim).map(|_| rng.random_range(-1.0f32..=1.0)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::point_mass_risky::{detour_policy, straight_policy};

    fn mean(v: &[f64]) -> f64 {
        v.iter().sum::<f64>() / v.len() as f64
    }

    #[test]
    fn vectorised_equals_serial_and_is_thread_count_independent() {
        let config = EnvConfig {
            task: "cartpole_swingup".into(),
            episode_steps: Some(60),
            image_size: 32,
            stochastic_reward: crate::StochasticRewardConfig {
                enabled: true,
                r_bar: Some(0.0),
                p0: 0.3,
                ..Default::default()
            },
            ..EnvConfig::default()
        };
        let seeds = episode_seeds(&SeedTree::new(11).child("env"), 8);
        let options = RunOptions {
            record: true,
            max_steps: 0,
        };
        // The serial reference reuses one environment, so a reset that forgets state shows here.
        let mut env = make(&config.task, &config).expect("env");
        let serial: Vec<EpisodeResult> = seeds
            .iter()
            .map(|&s| run_episode(env.as_mut(), s, &mut random_policy(1, s), options))
            .collect::<Result<_, _>>()
            .expect("serial");
        let parallel =
            run_episodes_with(&config, &seeds, |s| random_policy(1, s), options).expect("parallel");
        assert_eq!(serial, parallel);
        let one_thread = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool")
            .install(|| run_episodes_with(&config, &seeds, |s| random_policy(1, s), options))
            .expect("one thread");
        let three = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .expect("pool")
            .install(|| run_episodes_with(&config, &seeds, |s| random_policy(1, s), options))
            .expect("three threads");
        assert_eq!(serial, one_thread);
        assert_eq!(serial, three);
        assert!(serial.iter().all(|r| r.length == 30));
        assert!(serial.iter().any(|r| r.penalties > 0));
        assert_ne!(serial[0].ret, serial[1].ret);
    }

    #[test]
    fn trajectory_states_rerender_to_the_same_pixels() {
        let config = EnvConfig::default();
        let seeds = [5];
        let options = RunOptions {
            record: true,
            max_steps: 0,
        };
        let r = run_episodes(&config, &seeds, &straight_policy, options).expect("run");
        let t = r[0].trajectory.as_ref().expect("recorded");
        assert_eq!(t.observations.len(), 101);
        let mut env = make("point_mass_risky", &config).expect("make");
        for (obs, state) in t.observations.iter().zip(&t.physics_states) {
            env.set_physics_state(state).expect("state");
            assert_eq!(env.render(), obs.image);
        }
    }

    /// The scripted-policy ordering of `point_mass_risky` (the numbers in its module docs come from here;
    /// run with `--nocapture` to print them).
    #[test]
    fn scripted_policies_order_mean_and_cvar() {
        let config = EnvConfig {
            image_size: 16,
            ..EnvConfig::default()
        };
        let seeds = episode_seeds(&SeedTree::new(0).child("env"), 1000);
        let options = RunOptions::default();
        let straight = run_episodes(&config, &seeds, &straight_policy, options).expect("straight");
        let detour = run_episodes(&config, &seeds, &detour_policy, options).expect("detour");
        let rs: Vec<f64> = straight.iter().map(|r| r.ret).collect();
        let rd: Vec<f64> = detour.iter().map(|r| r.ret).collect();
        let (ms, md) = (mean(&rs), mean(&rd));
        let cvar = |r: &[f64]| lodac_core::risk::cvar(r, 0.7).expect("cvar");
        let (cs, cd) = (cvar(&rs), cvar(&rd));
        let pen_s = straight.iter().map(|r| r.penalties as f64).sum::<f64>() / 1000.0;
        let pen_d = detour.iter().map(|r| r.penalties as f64).sum::<f64>() / 1000.0;
        println!("straight: mean {ms:.2} cvar0.7 {cs:.2} penalties/episode {pen_s:.3}");
        println!("detour:   mean {md:.2} cvar0.7 {cd:.2} penalties/episode {pen_d:.3}");
        assert!(ms > md, "mean straight {ms} <= detour {md}");
        assert!(cs < cd, "cvar straight {cs} >= detour {cd}");
        assert_eq!(pen_d, 0.0, "the detour never enters the region");
    }

    #[test]
    fn invalid_policy_action_surfaces_the_error() {
        let config = EnvConfig::default();
        let err = run_episodes(
            &config,
            &[1],
            &|_: &Observation| vec![0.0, f32::NAN],
            RunOptions::default(),
        )
        .expect_err("nan");
        assert_eq!(
            err.to_string(),
            "task `point_mass_risky`: action[1] = NaN is not finite"
        );
        let err = run_episodes(
            &config,
            &[1],
            &|_: &Observation| vec![0.0],
            RunOptions::default(),
        )
        .expect_err("length");
        assert_eq!(
            err.to_string(),
            "task `point_mass_risky`: action has 1 entries, expected 2"
        );
    }
}
