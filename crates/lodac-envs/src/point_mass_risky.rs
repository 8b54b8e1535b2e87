//! `point_mass_risky`: a 2-D point mass must reach a goal; a visible risky region lies on the straight path
//! (after CODAC's RiskyPointMass, Ma et al. 2021, here observed from pixels).
//!
//! # Task
//! - **Arena**: the square `[-1, 1]^2`, seen from above; walls stop the mass (the velocity component into a
//!   wall is zeroed).
//! - **Dynamics**: force-controlled, strongly damped, unit mass, semi-implicit Euler with
//!   `dt = `[`DT`]: `v += dt * (`[`ACCEL`]` * a - `[`DAMPING`]` * v)`, then `p += dt * v`. The action
//!   `a in [-1, 1]^2` is the force; the top speed is `ACCEL / DAMPING = 1.33`, so the straight path
//!   takes about 25 steps. The velocity relaxes to `ACCEL / DAMPING * a` with a time constant of
//!   `1 / DAMPING`, about 3 steps, so the mass stops about 0.2 after the force goes to zero.
//! - **Start**: `(-0.7, 0)` plus a uniform jitter of `±`[`START_JITTER`] per coordinate, at rest.
//!   **Goal**: `(0.7, 0)`. **Risky region**: the disk of radius [`RISK_RADIUS`] at the origin, right
//!   on the straight line between them.
//! - **Reward** (after each step, at the new position `p`):
//!   `r = 1 - min(|p - goal| / 2, 1)`, minus [`RISK_PENALTY`] with probability [`RISK_PROB`] when
//!   `p` lies inside the risky region. So `r <= 1`, and it is 1 only at the goal.
//! - **Episode**: [`DEFAULT_EPISODE_STEPS`] = 100 steps, no terminal state (truncated by the time limit).
//! - **Observation**: 64x64 RGB top-down image (agent yellow, goal green, risky region red, floor dark
//!   blue-grey), and the state `[x, y, vx, vy]`.
//! - **Physics state**: `[x, y, vx, vy]` (`f64`). The random penalty stream is not part of it: it comes from
//!   the reset seed, so pixels depend on positions only.
//!
//! # Why these numbers
//! The penalty is occasional and large, so that the risky shortcut wins on average but loses in the
//! lower tail: a straight episode spends about 15 steps in the disk and is hit 0.76 times on average
//! (about half of them not at all, one in six twice or more), and CVaR_0.7 (the worst 30%) sees the
//! multiple hits. The mean favours the shortcut by 2.6 and CVaR_0.7 the detour by 6.8.
//!
//! The per-step probability is 5% rather than rarer: a quantile critic with `N` fractions places its
//! lowest at about `1 / (2N)` (3% for `N = 16`), so a per-step tail much rarer than that is invisible
//! to it and a CVaR actor cannot avoid what its critic does not see.
//!
//! A first version (damping 1.5, acceleration 2, a disk of radius 0.35, a penalty of 15 with
//! probability 0.02) had a weakly damped mass that coasted about 0.9 after the force stopped.
//! Offline agents trained on its pixels reached the goal region but overshot it, which cost them
//! 10-20 return points, more than the region did, so the CVaR_0.7 of their returns measured braking,
//! not risk (docs/algorithms/lodac.md). With the strong damping the mass goes where the force points
//! and stops when it stops, so a policy that reads positions from pixels can stop at the goal.
//!
//! Measured with the two scripted policies of this module over 1000 episodes each (reset seeds
//! `SeedTree::new(0).child("env").index(i)`, test `scripted_policies_order_mean_and_cvar`):
//!
//! | policy                  | mean return | CVaR_0.7 (mean of worst 30%) | penalties per episode |
//! |-------------------------|-------------|------------------------------|-----------------------|
//! | [`straight_policy`]     | 82.01       | 72.11                        | 0.76 (about 15 steps in the region) |
//! | [`detour_policy`]       | 79.38       | 78.93                        | 0                     |
//!
//! so `mean_straight > mean_detour` and `CVaR_straight < CVaR_detour`: a risk-neutral agent should learn
//! to cut through, a CVaR_0.7 agent to go around.

use lodac_core::SeedTree;
use lodac_core::env::{
    ActionSpec, Env, EnvError, Observation, ObservationSpec, Step, check_action, check_state_len,
};
use rand::RngExt;
use rand::rngs::ChaCha8Rng;

use crate::render::{Canvas, Rgb};

/// Registered name.
pub const NAME: &str = "point_mass_risky";
/// Integration step (s).
pub const DT: f64 = 0.05;
/// Acceleration per unit of action (force over mass).
pub const ACCEL: f64 = 8.0;
/// Linear velocity damping (1/s).
pub const DAMPING: f64 = 6.0;
/// Start position, before jitter.
pub const START: [f64; 2] = [-0.7, 0.0];
/// Uniform jitter of the start position, per coordinate.
pub const START_JITTER: f64 = 0.05;
/// Goal position.
pub const GOAL: [f64; 2] = [0.7, 0.0];
/// Drawn radius of the goal.
pub const GOAL_RADIUS: f64 = 0.1;
/// Drawn radius of the agent: about 5 px at 64 px. (A first version drew it at 0.07, about 2 px, and the
/// `quick` world model's posterior collapsed onto the prior: its reconstructions showed the arena and the
/// goal but never the agent, so the agents acted blind; see docs/algorithms/lodac.md.)
pub const AGENT_RADIUS: f64 = 0.15;
/// Centre of the risky region.
pub const RISK_CENTER: [f64; 2] = [0.0, 0.0];
/// Radius of the risky region.
pub const RISK_RADIUS: f64 = 0.4;
/// Probability of the penalty per step spent inside the risky region.
pub const RISK_PROB: f64 = 0.05;
/// Size of the penalty.
pub const RISK_PENALTY: f64 = 10.0;
/// Distance scale of the dense reward: `r = 1 - min(dist / REWARD_DISTANCE_SCALE, 1)`.
pub const REWARD_DISTANCE_SCALE: f64 = 2.0;
/// Episode length in steps.
pub const DEFAULT_EPISODE_STEPS: u32 = 100;

const FLOOR: Rgb = [34, 40, 56];
const GRID: Rgb = [46, 54, 74];
const RISK: Rgb = [200, 48, 48];
const GOAL_COLOR: Rgb = [60, 200, 90];
const AGENT: Rgb = [250, 210, 50];

/// The point-mass task (without time limit; [`crate::make`] adds it).
pub struct PointMassRisky {
    image_size: u32,
    pos: [f64; 2],
    vel: [f64; 2],
    risk_rng: ChaCha8Rng,
}

impl PointMassRisky {
    /// A task rendering `image_size x image_size` images. Call [`Env::reset`] before stepping.
    pub fn new(image_size: u32) -> Self {
        Self {
            image_size,
            pos: START,
            vel: [0.0; 2],
            risk_rng: SeedTree::new(0).child(NAME).child("risk").rng(),
        }
    }

    /// The clean part of the reward at position `p`: `1 - min(|p - goal| / 2, 1)`.
    pub fn distance_reward(p: [f64; 2]) -> f64 {
        let d = ((p[0] - GOAL[0]).powi(2) + (p[1] - GOAL[1]).powi(2)).sqrt();
        1.0 - (d / REWARD_DISTANCE_SCALE).min(1.0)
    }

    /// Whether position `p` lies inside the risky region.
    pub fn in_risky_region(p: [f64; 2]) -> bool {
        (p[0] - RISK_CENTER[0]).powi(2) + (p[1] - RISK_CENTER[1]).powi(2)
            < RISK_RADIUS * RISK_RADIUS
    }

    fn to_px(&self, x: f64, y: f64) -> (f32, f32) {
        let s = self.image_size as f64;
        (((x + 1.0) / 2.0 * s) as f32, ((1.0 - y) / 2.0 * s) as f32)
    }
}

impl Env for PointMassRisky {
    fn name(&self) -> &str {
        NAME
    }

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        let tree = SeedTree::new(seed).child(NAME);
        let mut init = tree.child("init").rng();
        self.pos = [
            START[0] + init.random_range(-START_JITTER..START_JITTER),
            START[1] + init.random_range(-START_JITTER..START_JITTER),
        ];
        self.vel = [0.0; 2];
        self.risk_rng = tree.child("risk").rng();
        Ok(self.observation())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let a = check_action(NAME, 2, action)?;
        for (i, &ai) in a.iter().enumerate() {
            // Semi-implicit Euler: velocity first, then position with the new velocity.
            self.vel[i] += DT * (ACCEL * ai as f64 - DAMPING * self.vel[i]);
            self.pos[i] += DT * self.vel[i];
            if self.pos[i].abs() > 1.0 {
                self.pos[i] = self.pos[i].clamp(-1.0, 1.0);
                self.vel[i] = 0.0;
            }
        }
        let mut reward = Self::distance_reward(self.pos);
        // One uniform draw per step, inside the region or not, so that the penalty stream is aligned with
        // time whatever the policy does (common random numbers across policies).
        let u: f64 = self.risk_rng.random();
        let mut penalties = 0;
        let exposed = Self::in_risky_region(self.pos);
        if exposed && u < RISK_PROB {
            reward -= RISK_PENALTY;
            penalties = 1;
        }
        let reward = reward as f32;
        let mut step = Step::continuing(self.observation(), reward, penalties);
        step.info.risk_steps = u32::from(exposed);
        Ok(step)
    }

    fn action_spec(&self) -> ActionSpec {
        ActionSpec { dim: 2 }
    }

    fn observation_spec(&self) -> ObservationSpec {
        ObservationSpec {
            height: self.image_size as usize,
            width: self.image_size as usize,
            state_dim: 4,
        }
    }

    fn physics_state(&self) -> Vec<f64> {
        vec![self.pos[0], self.pos[1], self.vel[0], self.vel[1]]
    }

    fn set_physics_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state_len(NAME, 4, state)?;
        self.pos = [state[0], state[1]];
        self.vel = [state[2], state[3]];
        Ok(())
    }

    fn render(&self) -> Vec<u8> {
        let s = self.image_size as f32;
        let scale = s / 2.0;
        let mut c = Canvas::new(self.image_size, self.image_size, FLOOR);
        // A faint grid every 0.5 units gives the encoder a sense of position and speed.
        for k in 1..4 {
            // +0.5: a 1-px line centred on a pixel centre covers exactly one column (no anti-aliasing blur).
            let t = (k as f32 * s / 4.0).floor() + 0.5;
            c.line((t, 0.0), (t, s), 1.0, GRID);
            c.line((0.0, t), (s, t), 1.0, GRID);
        }
        let (rx, ry) = self.to_px(RISK_CENTER[0], RISK_CENTER[1]);
        c.circle(rx, ry, RISK_RADIUS as f32 * scale, RISK);
        let (gx, gy) = self.to_px(GOAL[0], GOAL[1]);
        c.circle(gx, gy, GOAL_RADIUS as f32 * scale, GOAL_COLOR);
        let (ax, ay) = self.to_px(self.pos[0], self.pos[1]);
        c.circle(ax, ay, AGENT_RADIUS as f32 * scale, AGENT);
        c.to_rgb()
    }

    fn state_vector(&self) -> Vec<f32> {
        self.physics_state().iter().map(|&v| v as f32).collect()
    }
}

/// PD controller towards `target`, clipped to the action box.
fn pd(state: &[f32], target: [f64; 2], kp: f64, kd: f64) -> Vec<f32> {
    (0..2)
        .map(|i| {
            (kp * (target[i] - state[i] as f64) - kd * state[2 + i] as f64).clamp(-1.0, 1.0) as f32
        })
        .collect()
}

/// Risk-neutral scripted policy: a PD controller straight at the goal, through the risky region.
/// Reads `obs.state = [x, y, vx, vy]`.
pub fn straight_policy(obs: &Observation) -> Vec<f32> {
    if obs.state.len() < 4 {
        return vec![0.0; 2];
    }
    pd(&obs.state, GOAL, 3.0, 1.0)
}

/// Clearance kept by [`detour_policy`] around the risky region.
pub const DETOUR_MARGIN: f64 = 0.12;

/// How far past the region's centre (in x) [`detour_policy`]'s waypoint lies: from there the straight
/// segment to the goal clears the region by [`DETOUR_MARGIN`], so the policy turns for the goal without
/// relying on momentum (with the strong damping, the mass stops where the controller aims it).
pub const DETOUR_WAYPOINT_AHEAD: f64 = 0.6 * RISK_RADIUS;

/// Risk-averse scripted policy: heads for a waypoint above the risky region's centre, then for one
/// [`DETOUR_WAYPOINT_AHEAD`] past it, until the straight segment to the goal clears the region by
/// [`DETOUR_MARGIN`], then for the goal. Reads `obs.state = [x, y, vx, vy]`.
pub fn detour_policy(obs: &Observation) -> Vec<f32> {
    if obs.state.len() < 4 {
        return vec![0.0; 2];
    }
    let p = [obs.state[0] as f64, obs.state[1] as f64];
    // Distance from the region centre to the segment p -> goal.
    let d = [GOAL[0] - p[0], GOAL[1] - p[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let t = if len2 > 0.0 {
        (((RISK_CENTER[0] - p[0]) * d[0] + (RISK_CENTER[1] - p[1]) * d[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [p[0] + t * d[0], p[1] + t * d[1]];
    let clear = ((RISK_CENTER[0] - q[0]).powi(2) + (RISK_CENTER[1] - q[1]).powi(2)).sqrt()
        > RISK_RADIUS + DETOUR_MARGIN;
    if clear {
        pd(&obs.state, GOAL, 3.0, 1.0)
    } else {
        // Two waypoints above the region: over its centre, then (once level with it) ahead of it.
        let ahead = if p[0] < RISK_CENTER[0] - 0.05 {
            0.0
        } else {
            DETOUR_WAYPOINT_AHEAD
        };
        let waypoint = [
            RISK_CENTER[0] + ahead,
            RISK_CENTER[1] + RISK_RADIUS + DETOUR_MARGIN + 0.05,
        ];
        pd(&obs.state, waypoint, 3.0, 0.5)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reward_hand_computed() {
        // At the goal: 1. At (-0.7, 0): distance 1.4, r = 1 - 0.7 = 0.3. Far corner (-1, 1): distance
        // sqrt(1.7^2 + 1) = 1.972..., r = 1 - 0.986...; beyond scale 2 it saturates at 0.
        assert!((PointMassRisky::distance_reward(GOAL) - 1.0).abs() < 1e-12);
        assert!((PointMassRisky::distance_reward([-0.7, 0.0]) - 0.3).abs() < 1e-12);
        let d = (1.7f64 * 1.7 + 1.0).sqrt();
        assert!((PointMassRisky::distance_reward([-1.0, 1.0]) - (1.0 - d / 2.0)).abs() < 1e-12);
        assert!(PointMassRisky::in_risky_region([0.2, 0.2]));
        assert!(!PointMassRisky::in_risky_region([0.3, 0.3]));
    }

    #[test]
    fn step_reward_at_chosen_state() {
        let mut env = PointMassRisky::new(64);
        env.reset(1).expect("reset");
        // Put the mass at rest at (0.5, 0.5), outside the region: one zero-action step keeps it there.
        env.set_physics_state(&[0.5, 0.5, 0.0, 0.0]).expect("state");
        let step = env.step(&[0.0, 0.0]).expect("step");
        let d = (0.2f64 * 0.2 + 0.5 * 0.5).sqrt();
        assert!((step.reward as f64 - (1.0 - d / 2.0)).abs() < 1e-6);
        assert_eq!(step.info.penalties, 0);
        assert_eq!(step.info.risk_steps, 0, "outside the region");
        // One step of full force from rest: v = dt * accel = 0.4, p += dt * v = 0.02.
        env.set_physics_state(&[0.5, 0.5, 0.0, 0.0]).expect("state");
        env.step(&[1.0, -1.0]).expect("step");
        let s = env.physics_state();
        assert!((s[0] - 0.52).abs() < 1e-12 && (s[1] - 0.48).abs() < 1e-12);
        assert!((s[2] - 0.4).abs() < 1e-12 && (s[3] + 0.4).abs() < 1e-12);
        // Then coasting: v shrinks by 1 - dt * damping = 0.7 per step.
        env.step(&[0.0, 0.0]).expect("step");
        let s = env.physics_state();
        assert!((s[2] - 0.28).abs() < 1e-12 && (s[0] - 0.534).abs() < 1e-12);
    }

    #[test]
    fn penalty_frequency_inside_region() {
        let mut env = PointMassRisky::new(16);
        env.reset(3).expect("reset");
        let n = 20_000;
        let mut hits = 0;
        for _ in 0..n {
            env.set_physics_state(&[0.0, 0.0, 0.0, 0.0]).expect("state");
            let step = env.step(&[0.0, 0.0]).expect("step");
            // Every step inside counts as exposed, struck or not.
            assert_eq!(step.info.risk_steps, 1);
            if step.info.penalties == 1 {
                hits += 1;
                assert!(
                    (step.reward as f64
                        - (PointMassRisky::distance_reward([0.0, 0.0]) - RISK_PENALTY))
                        .abs()
                        < 1e-5
                );
            }
        }
        let p = hits as f64 / n as f64;
        let sd = (RISK_PROB * (1.0 - RISK_PROB) / n as f64).sqrt();
        assert!((p - RISK_PROB).abs() < 5.0 * sd, "penalty frequency {p}");
    }

    #[test]
    fn walls_stop_the_mass() {
        let mut env = PointMassRisky::new(16);
        env.reset(0).expect("reset");
        env.set_physics_state(&[0.999, 0.0, 1.0, 0.0])
            .expect("state");
        env.step(&[1.0, 0.0]).expect("step");
        let s = env.physics_state();
        assert_eq!(s[0], 1.0);
        assert_eq!(s[2], 0.0);
    }

    #[test]
    fn colours_are_distinct_and_visible() {
        let mut env = PointMassRisky::new(64);
        env.reset(0).expect("reset");
        env.set_physics_state(&[-0.7, 0.6, 0.0, 0.0])
            .expect("state");
        let img = env.render();
        let at = |x: f64, y: f64| {
            let px = ((x + 1.0) / 2.0 * 64.0) as usize;
            let py = ((1.0 - y) / 2.0 * 64.0) as usize;
            [
                img[(py * 64 + px) * 3],
                img[(py * 64 + px) * 3 + 1],
                img[(py * 64 + px) * 3 + 2],
            ]
        };
        assert_eq!(at(0.0, 0.05), RISK);
        assert_eq!(at(0.7, 0.02), GOAL_COLOR);
        assert_eq!(at(-0.7, 0.6), AGENT);
        assert_eq!(at(-0.85, -0.85), FLOOR);
    }
}
