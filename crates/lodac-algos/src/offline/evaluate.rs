//! A latent policy acting on pixels: the world model's posterior filters each episode online (encoder,
//! then one RSSM posterior step per observation, as the agent's `B_latent` features were made), and the
//! policy acts on the feature `[deter, stoch]` (paper section 5.1; LOMPO's evaluation, ANCHORS.md
//! section 1.6).

use lodac_core::SeedTree;
use lodac_envs::{Env, EnvConfig, EnvError};
use lodac_nn::{Device, Module, Tensor, TensorData, WorldModel, images_to_tensor, standard_normal};
use rand::rngs::ChaCha8Rng;
use rayon::prelude::*;

/// The posterior filter over `N` parallel episodes.
pub struct LatentFilter {
    model: WorldModel,
    device: Device,
    deter: Tensor<2>,
    stoch: Tensor<2>,
}

impl LatentFilter {
    /// A filter for `n` episodes (state zero until their first observation).
    pub fn new(model: &WorldModel, n: usize, device: &Device) -> Self {
        let model = model.clone().no_grad();
        let (d, s) = (model.rssm.deter_size(), model.rssm.stoch_size());
        Self {
            deter: Tensor::zeros([n, d], device),
            stoch: Tensor::zeros([n, s], device),
            model,
            device: device.clone(),
        }
    }

    /// One posterior step for every episode: `image[i]` observed after `action[i]` (ignored, as is the
    /// previous state, where `is_first[i]`, the reset observation). Returns the features.
    ///
    /// # Shapes
    /// - `images`: `u8` `[N, H, W, 3]`; `actions`: `[N, A]`; `is_first`: `N`; `noise`: `[N, S]`
    /// - returns: `[N, D + S]` row-major
    pub fn observe(
        &mut self,
        images: &[u8],
        actions: &[f32],
        is_first: &[bool],
        noise: Vec<f32>,
        image_size: (usize, usize),
    ) -> Vec<f32> {
        let n = is_first.len();
        let (h, w) = image_size;
        let rssm = &self.model.rssm;
        let (s, a) = (rssm.stoch_size(), rssm.action_size());
        let embed = self
            .model
            .encoder
            .forward(images_to_tensor(images, n, h, w, &self.device));
        let e = embed.dims()[1];
        let action =
            Tensor::<3>::from_data(TensorData::new(actions.to_vec(), [n, 1, a]), &self.device);
        let noise = Tensor::<3>::from_data(TensorData::new(noise, [n, 1, s]), &self.device);
        let post = rssm.observe(
            embed.reshape([n, 1, e]),
            action,
            is_first,
            noise,
            Some((self.deter.clone(), self.stoch.clone())),
        );
        let d = rssm.deter_size();
        self.deter = post.deter.clone().reshape([n, d]);
        self.stoch = post.stoch.clone().reshape([n, s]);
        post.feature()
            .reshape([n, d + s])
            .into_data()
            .try_into_vec::<f32>()
            .unwrap_or_default()
    }
}

/// One evaluation episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalEpisode {
    /// Reset seed.
    pub seed: u64,
    /// Return (the environment's reward: stochastic if its config says so).
    pub ret: f64,
    /// Return of the clean (deterministic) reward.
    pub ret_clean: f64,
    /// Agent steps.
    pub length: usize,
    /// The clean (deterministic) reward of every step, `length` of them.
    pub rewards_clean: Vec<f32>,
    /// Stochastic penalties applied.
    pub penalties: u32,
    /// Of `penalties`, the task's own ([`lodac_core::env::StepInfo::task_penalties`]).
    pub task_penalties: u32,
    /// Steps that ended exposed to the task's own risk ([`lodac_core::env::StepInfo::risk_steps`]).
    pub risk_steps: u32,
    /// Physics states after the reset and after every step (to re-render the episode).
    pub physics: Vec<Vec<f64>>,
}

impl EvalEpisode {
    /// This episode as its environment without App. B's reward reports it: the return and the
    /// penalties of the task's own reward. The policy never sees a reward, and the reward's draws have
    /// their own stream, so an evaluation with the stochastic reward visits the same states as one
    /// without it, and this equals that evaluation's episode exactly (tested), at half the cost of
    /// running it.
    pub fn without_reward_wrapper(&self) -> EvalEpisode {
        EvalEpisode {
            ret: self.ret_clean,
            penalties: self.task_penalties,
            ..self.clone()
        }
    }
}

/// The evaluation protocol of every command (`eval`, the probes): `episodes` episodes whose reset
/// seeds are `seeds.child("reset")`'s first `episodes` indices and whose posterior noise is
/// `seeds.child("posterior")`'s, through [`evaluate_policy`]. Returns the reset seeds with the
/// episodes.
pub fn evaluate_protocol(
    model: &WorldModel,
    env: &EnvConfig,
    seeds: &SeedTree,
    episodes: usize,
    policy: &mut dyn FnMut(&[f32], usize) -> Vec<f32>,
    device: &Device,
) -> Result<(Vec<u64>, Vec<EvalEpisode>), EnvError> {
    let reset = lodac_envs::episode_seeds(&seeds.child("reset"), episodes);
    let episodes = evaluate_policy(
        model,
        env,
        &reset,
        &seeds.child("posterior"),
        policy,
        device,
    )?;
    Ok((reset, episodes))
}

/// Run one episode per reset seed in `seeds`, all in lockstep: the filter and the policy see the batch
/// of running episodes at once. Each episode's posterior noise has its own stream,
/// `noise_seeds.index(i)`, so an episode's numbers do not depend on which others run with it.
/// `policy(feat [N, F], N) -> actions [N, A]` must act deterministically for a reproducible evaluation.
pub fn evaluate_policy(
    model: &WorldModel,
    env: &EnvConfig,
    seeds: &[u64],
    noise_seeds: &SeedTree,
    policy: &mut dyn FnMut(&[f32], usize) -> Vec<f32>,
    device: &Device,
) -> Result<Vec<EvalEpisode>, EnvError> {
    let n = seeds.len();
    let mut envs: Vec<Box<dyn Env>> = (0..n)
        .map(|_| lodac_envs::make(&env.task, env))
        .collect::<Result<_, _>>()?;
    let spec = envs.first().map(|e| e.observation_spec());
    let Some(spec) = spec else {
        return Ok(Vec::new());
    };
    let a = envs[0].action_spec().dim;
    let s = model.rssm.stoch_size();
    let mut rngs: Vec<ChaCha8Rng> = (0..n).map(|i| noise_seeds.index(i as u64).rng()).collect();
    let mut images = Vec::with_capacity(n * spec.image_len());
    let mut episodes = Vec::with_capacity(n);
    for (e, &seed) in envs.iter_mut().zip(seeds) {
        images.extend(e.reset(seed)?.image);
        episodes.push(EvalEpisode {
            seed,
            ret: 0.0,
            ret_clean: 0.0,
            length: 0,
            rewards_clean: Vec::new(),
            penalties: 0,
            task_penalties: 0,
            risk_steps: 0,
            physics: vec![e.physics_state()],
        });
    }
    let mut filter = LatentFilter::new(model, n, device);
    let mut actions = vec![0.0f32; n * a];
    let mut first = vec![true; n];
    let mut running = vec![true; n];
    while running.iter().any(|&r| r) {
        let noise: Vec<f32> = rngs
            .iter_mut()
            .flat_map(|r| standard_normal(r, s))
            .collect();
        let feat = filter.observe(&images, &actions, &first, noise, (spec.height, spec.width));
        actions = policy(&feat, n);
        first.fill(false);
        // The environments step (physics and rendering, about a third of an evaluation) on every core;
        // each touches only its own episode and image, so the result does not depend on the threads.
        let len = spec.image_len();
        envs.par_iter_mut()
            .zip(episodes.par_iter_mut())
            .zip(images.par_chunks_mut(len))
            .zip(running.par_iter_mut())
            .zip(actions.par_chunks(a))
            .map(|((((env, ep), image), running), action)| {
                if !*running {
                    return Ok(());
                }
                let step = env.step(action)?;
                ep.ret += f64::from(step.reward);
                ep.ret_clean += f64::from(step.info.reward_clean);
                ep.length += 1;
                ep.rewards_clean.push(step.info.reward_clean);
                ep.penalties += step.info.penalties;
                ep.task_penalties += step.info.task_penalties;
                ep.risk_steps += step.info.risk_steps;
                ep.physics.push(env.physics_state());
                image.copy_from_slice(&step.obs.image);
                *running = !step.done();
                Ok(())
            })
            // Collected in episode order, so that an error names the first failing episode, as the
            // serial loop did (rayon's own `Result` collect returns whichever error comes first).
            .collect::<Vec<Result<(), EnvError>>>()
            .into_iter()
            .collect::<Result<(), EnvError>>()?;
    }
    Ok(episodes)
}

/// Re-render an evaluated episode's frames from its physics states.
///
/// # Shapes
/// - returns: `u8` `[T + 1, H, W, 3]`
pub fn render_episode(env: &EnvConfig, episode: &EvalEpisode) -> Result<Vec<u8>, EnvError> {
    let mut e = lodac_envs::make(&env.task, env)?;
    e.reset(episode.seed)?;
    let mut frames = Vec::new();
    for state in &episode.physics {
        e.set_physics_state(state)?;
        frames.extend(e.render());
    }
    Ok(frames)
}
