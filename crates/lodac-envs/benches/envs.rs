//! Environment throughput: env steps/s (each step renders its observation) and rendered frames/s per
//! task, single thread, and whole episodes vectorised over rayon's pool vs serially.
//!
//! Run with `cargo bench -p lodac-envs`; `--features mujoco` adds `walker_walk` (agent steps of action repeat
//! 2 with and without rendering, and 64x64 frames).

use divan::Bencher;
use divan::counter::ItemsCount;
use lodac_envs::{EnvConfig, RunOptions, make, random_policy, run_episodes_with};

const TASKS: [&str; 2] = ["point_mass_risky", "cartpole_swingup"];

fn main() {
    divan::main();
}

fn config(task: &str) -> EnvConfig {
    EnvConfig {
        task: task.to_string(),
        // One env step per agent step, so that "steps" mean the same for both tasks.
        action_repeat: Some(1),
        ..EnvConfig::default()
    }
}

/// One agent step (physics + 64x64 render), single thread.
#[divan::bench(args = TASKS)]
fn step(bencher: Bencher, task: &str) {
    let mut env = make(task, &config(task)).expect("make");
    env.reset(0).expect("reset");
    let action = vec![0.3; env.action_spec().dim];
    bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
        let step = env.step(&action).expect("step");
        if step.done() {
            env.reset(1).expect("reset");
        }
        step.reward
    });
}

/// One 64x64 render of the current physics state, single thread.
#[divan::bench(args = TASKS)]
fn render(bencher: Bencher, task: &str) {
    let mut env = make(task, &config(task)).expect("make");
    env.reset(0).expect("reset");
    bencher
        .counter(ItemsCount::new(1usize))
        .bench_local(|| env.render());
}

const EPISODES: usize = 16;
const EPISODE_STEPS: u32 = 100;

fn episodes_config(task: &str) -> EnvConfig {
    EnvConfig {
        episode_steps: Some(EPISODE_STEPS),
        ..config(task)
    }
}

/// 16 episodes of 100 steps with a random policy, over rayon's pool (all cores).
#[divan::bench(args = TASKS, sample_count = 20)]
fn episodes_vectorised(bencher: Bencher, task: &str) {
    episodes(bencher, task, None);
}

/// The same 16 episodes on a one-thread pool: the serial baseline of the parallel runner.
#[divan::bench(args = TASKS, sample_count = 20)]
fn episodes_serial(bencher: Bencher, task: &str) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    episodes(bencher, task, Some(&pool));
}

/// The 16 episodes of [`episodes_vectorised`], in `pool` if one is given.
fn episodes(bencher: Bencher, task: &str, pool: Option<&rayon::ThreadPool>) {
    let config = episodes_config(task);
    let seeds: Vec<u64> = (0..EPISODES as u64).collect();
    let dim = lodac_envs::task_info(task).expect("task").action_dim;
    let run = || {
        run_episodes_with(
            &config,
            &seeds,
            |s| random_policy(dim, s),
            RunOptions::default(),
        )
        .expect("run")
    };
    bencher
        .counter(ItemsCount::new(EPISODES * EPISODE_STEPS as usize))
        .bench(|| pool.map_or_else(run, |p| p.install(run)));
}

/// `walker_walk` (feature `mujoco`): physics-only agent steps (2 control steps of 10 `mj_step`s each),
/// agent steps with the observation (the registry's env: action repeat 2, rendering after each control
/// step), and 64x64 renders.
#[cfg(feature = "mujoco")]
mod walker {
    use super::*;
    use lodac_envs::Env;
    use lodac_envs::walker_walk::WalkerWalk;

    const ACTION: [f32; 6] = [0.3, -0.5, 0.2, -0.4, 0.6, -0.1];

    /// One agent step (action repeat 2), physics only, single thread.
    #[divan::bench]
    fn agent_step_physics(bencher: Bencher) {
        let mut env = WalkerWalk::new(64).expect("walker");
        env.reset(0).expect("reset");
        let mut n = 0u32;
        bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
            n += 1;
            // A fresh episode now and then, so the walker does not settle into a cheap resting state.
            if n.is_multiple_of(500) {
                env.reset(u64::from(n)).expect("reset");
            }
            env.step_physics(&ACTION).expect("step") + env.step_physics(&ACTION).expect("step")
        });
    }

    /// One agent step with the 64x64 observation, through the registry's wrappers, single thread.
    #[divan::bench]
    fn agent_step_rendered(bencher: Bencher) {
        let mut env = make("walker_walk", &EnvConfig::default()).expect("make");
        env.reset(0).expect("reset");
        bencher.counter(ItemsCount::new(1usize)).bench_local(|| {
            let step = env.step(&ACTION).expect("step");
            if step.done() {
                env.reset(1).expect("reset");
            }
            step.reward
        });
    }

    /// One 64x64 frame of the current state.
    #[divan::bench]
    fn render_64(bencher: Bencher) {
        let mut env = WalkerWalk::new(64).expect("walker");
        env.reset(0).expect("reset");
        for _ in 0..20 {
            env.step_physics(&ACTION).expect("step");
        }
        bencher
            .counter(ItemsCount::new(1usize))
            .bench_local(|| env.render());
    }
}
