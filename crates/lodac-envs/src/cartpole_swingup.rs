//! `cartpole_swingup`: DMC's cartpole swing-up (dm_control/suite/cartpole.py, `cartpole.xml`), with its
//! dynamics integrated here in closed form and rendered with tiny-skia.
//!
//! # Model (constants from DMC's `cartpole.xml`)
//! - Cart: mass [`CART_MASS`] = 1 on a slider along x, joint damping [`SLIDER_DAMPING`] = 5e-4, range
//!   `±`[`SLIDER_RANGE`] = 1.8 (a soft limit, `solreflimit=".08 1"`).
//! - Pole: a capsule `fromto="0 0 0 0 0 1"`, radius 0.045, mass [`POLE_MASS`] = 0.1, hinged at the
//!   cart's centre, joint damping [`HINGE_DAMPING`] = 2e-6. Its centre of mass is at
//!   [`POLE_COM`] = 0.5 and its inertia about the centre of mass is MuJoCo's capsule inertia
//!   ([`pole_inertia`]: cylinder plus two hemispheres, mass split by volume, as MuJoCo's `inertiafromgeom`).
//! - Actuator: `motor gear="10" ctrlrange="-1 1"`: force `10 * u` on the slider.
//! - Integrator: RK4 with `timestep = 0.01` ([`DT`]), one physics step per action (DMC's control timestep
//!   equals the physics timestep for cartpole), 1000 steps (DMC's 10 s time limit).
//! - Gravity 9.81.
//!
//! The equations of motion, with `theta = 0` upright and `x` the cart position, are the Lagrangian ones of
//! a cart with a rigid pendulum:
//! `(M + m) x'' + m l cos(theta) theta'' - m l sin(theta) theta'^2 = F - b_x x' + F_limit`,
//! `m l cos(theta) x'' + (I + m l^2) theta'' - m g l sin(theta) = -b_theta theta'`.
//!
//! **Approximation**: MuJoCo solves the slider limit as a soft constraint; here it is a one-sided
//! spring-damper on the cart with MuJoCo's reference acceleration for `solref = (0.08, 1)`
//! (stiffness `1 / 0.08^2`, damping `2 / 0.08`, per unit of mass). It only acts past `±1.8`, which a
//! swing-up policy rarely reaches; everything else follows the MJCF exactly.
//!
//! # Initial state (DMC `Balance.initialize_episode`, `swing_up=True`)
//! `x = 0.01 N(0,1)`, `theta = pi + 0.01 N(0,1)` (pointing down), velocities `0.01 N(0,1)`.
//!
//! # Reward (DMC smooth reward, in `[0, 1]`)
//! `upright * centered * small_control * small_velocity` with
//! `upright = (cos(theta) + 1) / 2`,
//! `centered = (1 + tolerance(x, margin=2)) / 2`,
//! `small_control = (4 + tolerance(u, margin=1, value_at_margin=0, sigmoid=quadratic)) / 5`,
//! `small_velocity = (1 + tolerance(theta', margin=5)) / 2`, see [`reward`].
//!
//! # Observation
//! The state is DMC's: `[x, cos(theta), sin(theta), x', theta']`. The image mimics DMC's `fixed` camera
//! (at `(0, -4, 1)`, looking along +y, `fovy = 45` degrees): skybox, grid floor, rails, cart and pole.
//! The physics state is `[x, theta, x', theta']`.

use lodac_core::SeedTree;
use lodac_core::env::{
    ActionSpec, Env, EnvError, Observation, ObservationSpec, Step, check_action, check_state_len,
};

use crate::render::{Canvas, Rgb};
use crate::tolerance::{DEFAULT_VALUE_AT_MARGIN, Sigmoid, tolerance};

/// Registered name.
pub const NAME: &str = "cartpole_swingup";
/// Physics and control timestep (s), DMC `cartpole.xml`.
pub const DT: f64 = 0.01;
/// Cart mass (kg).
pub const CART_MASS: f64 = 1.0;
/// Pole mass (kg).
pub const POLE_MASS: f64 = 0.1;
/// Pole length (m), hinge to tip.
pub const POLE_LENGTH: f64 = 1.0;
/// Pole capsule radius (m).
pub const POLE_RADIUS: f64 = 0.045;
/// Distance from the hinge to the pole's centre of mass (m).
pub const POLE_COM: f64 = 0.5;
/// Gravity (m/s^2).
pub const GRAVITY: f64 = 9.81;
/// Actuator gear: force per unit of control (N).
pub const GEAR: f64 = 10.0;
/// Slider joint damping (N s/m).
pub const SLIDER_DAMPING: f64 = 5e-4;
/// Hinge joint damping (N m s/rad).
pub const HINGE_DAMPING: f64 = 2e-6;
/// Slider range: `|x| <= SLIDER_RANGE`.
pub const SLIDER_RANGE: f64 = 1.8;
/// Time constant of the slider limit (`solreflimit`).
pub const LIMIT_TIMECONST: f64 = 0.08;
/// Episode length in steps (DMC: 10 s at 0.01 s).
pub const DEFAULT_EPISODE_STEPS: u32 = 1000;

const SKY_TOP: Rgb = [102, 153, 204];
const SKY_HORIZON: Rgb = [51, 77, 102];
const FLOOR: Rgb = [26, 51, 77];
const FLOOR_LINE: Rgb = [51, 77, 102];
const RAIL: Rgb = [77, 128, 179];
const SELF: Rgb = [179, 128, 77];
const POLE: Rgb = [204, 153, 102];

/// MuJoCo's inertia of the pole capsule about its centre of mass, perpendicular to its axis: the cylinder
/// `m_c (3 r^2 + h^2) / 12` plus the two hemispheres `m_s (2 r^2 / 5 + h^2 / 4 + 3 h r / 8)`, with the mass
/// split by volume.
pub fn pole_inertia() -> f64 {
    let (r, h) = (POLE_RADIUS, POLE_LENGTH);
    let v_cyl = std::f64::consts::PI * r * r * h;
    let v_sph = 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
    let m_cyl = POLE_MASS * v_cyl / (v_cyl + v_sph);
    let m_sph = POLE_MASS - m_cyl;
    m_cyl * (3.0 * r * r + h * h) / 12.0 + m_sph * (0.4 * r * r + 0.25 * h * h + 0.375 * h * r)
}

/// DMC's smooth swing-up reward at cart position `x`, pole angle `theta` (0 upright), pole angular
/// velocity `theta_dot` and control `u` (the clipped action).
pub fn reward(x: f64, theta: f64, theta_dot: f64, u: f64) -> f64 {
    let upright = (theta.cos() + 1.0) / 2.0;
    let centered =
        (1.0 + tolerance(
            x,
            (0.0, 0.0),
            2.0,
            Sigmoid::Gaussian,
            DEFAULT_VALUE_AT_MARGIN,
        )) / 2.0;
    let small_control = (4.0 + tolerance(u, (0.0, 0.0), 1.0, Sigmoid::Quadratic, 0.0)) / 5.0;
    let small_velocity =
        (1.0 + tolerance(
            theta_dot,
            (0.0, 0.0),
            5.0,
            Sigmoid::Gaussian,
            DEFAULT_VALUE_AT_MARGIN,
        )) / 2.0;
    upright * centered * small_control * small_velocity
}

/// Time derivative of `[x, theta, x', theta']` under force `force` on the cart.
fn derivative(s: [f64; 4], force: f64, inertia: f64) -> [f64; 4] {
    let [x, th, xd, thd] = s;
    let (m, l) = (POLE_MASS, POLE_COM);
    let (sin, cos) = th.sin_cos();
    let mut f_limit = 0.0;
    let total = CART_MASS + POLE_MASS;
    // One-sided spring-damper past the slider range (see the module docs).
    let k = 1.0 / (LIMIT_TIMECONST * LIMIT_TIMECONST);
    let b = 2.0 / LIMIT_TIMECONST;
    if x > SLIDER_RANGE {
        f_limit = (-total * (k * (x - SLIDER_RANGE) + b * xd)).min(0.0);
    } else if x < -SLIDER_RANGE {
        f_limit = (-total * (k * (x + SLIDER_RANGE) + b * xd)).max(0.0);
    }
    let m11 = total;
    let m12 = m * l * cos;
    let m22 = inertia + m * l * l;
    let f1 = force + m * l * sin * thd * thd - SLIDER_DAMPING * xd + f_limit;
    let f2 = m * GRAVITY * l * sin - HINGE_DAMPING * thd;
    let det = m11 * m22 - m12 * m12;
    let xdd = (f1 * m22 - m12 * f2) / det;
    let thdd = (m11 * f2 - m12 * f1) / det;
    [xd, thd, xdd, thdd]
}

/// One RK4 step of length `DT` (DMC's cartpole integrator).
fn rk4(s: [f64; 4], force: f64, inertia: f64) -> [f64; 4] {
    let add = |a: [f64; 4], k: [f64; 4], h: f64| {
        [
            a[0] + h * k[0],
            a[1] + h * k[1],
            a[2] + h * k[2],
            a[3] + h * k[3],
        ]
    };
    let k1 = derivative(s, force, inertia);
    let k2 = derivative(add(s, k1, DT / 2.0), force, inertia);
    let k3 = derivative(add(s, k2, DT / 2.0), force, inertia);
    let k4 = derivative(add(s, k3, DT), force, inertia);
    let mut out = s;
    for i in 0..4 {
        out[i] += DT / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    out
}

/// The cartpole swing-up task (without time limit; [`crate::make`] adds it).
pub struct CartpoleSwingup {
    image_size: u32,
    state: [f64; 4],
    inertia: f64,
}

impl CartpoleSwingup {
    /// A task rendering `image_size x image_size` images. Call [`Env::reset`] before stepping.
    pub fn new(image_size: u32) -> Self {
        Self {
            image_size,
            state: [0.0, std::f64::consts::PI, 0.0, 0.0],
            inertia: pole_inertia(),
        }
    }
}

impl Env for CartpoleSwingup {
    fn name(&self) -> &str {
        NAME
    }

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        let mut rng = SeedTree::new(seed).child(NAME).child("init").rng();
        let mut n = || crate::rng::standard_normal(&mut rng);
        self.state = [
            0.01 * n(),
            std::f64::consts::PI + 0.01 * n(),
            0.01 * n(),
            0.01 * n(),
        ];
        Ok(self.observation())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let a = check_action(NAME, 1, action)?;
        let u = a[0] as f64;
        self.state = rk4(self.state, GEAR * u, self.inertia);
        let [x, th, _, thd] = self.state;
        let reward = reward(x, th, thd, u) as f32;
        Ok(Step::continuing(self.observation(), reward, 0))
    }

    fn action_spec(&self) -> ActionSpec {
        ActionSpec { dim: 1 }
    }

    fn observation_spec(&self) -> ObservationSpec {
        ObservationSpec {
            height: self.image_size as usize,
            width: self.image_size as usize,
            state_dim: 5,
        }
    }

    fn physics_state(&self) -> Vec<f64> {
        self.state.to_vec()
    }

    fn set_physics_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state_len(NAME, 4, state)?;
        self.state = [state[0], state[1], state[2], state[3]];
        Ok(())
    }

    fn render(&self) -> Vec<u8> {
        let s = self.image_size as f32;
        let half = s / 2.0;
        // Pinhole camera of DMC's `fixed` camera: focal length in pixels for fovy = 45 degrees.
        let focal = half / (22.5f32).to_radians().tan();
        let cam_y = -4.0f32;
        let cam_z = 1.0f32;
        // World (x, y, z) -> pixel.
        let project = |x: f32, y: f32, z: f32| {
            let depth = y - cam_y;
            (half + x * focal / depth, half - (z - cam_z) * focal / depth)
        };
        let mut c = Canvas::new(self.image_size, self.image_size, SKY_HORIZON);
        // Floor plane z = -0.05 extends to y = 4: its far edge is the visible horizon.
        let (_, horizon) = project(0.0, 4.0, -0.05);
        c.vertical_gradient(0.0, 0.0, s, horizon, SKY_TOP, SKY_HORIZON);
        c.rect(0.0, horizon, s, s, FLOOR);
        // Grid lines every metre on the floor (DMC's `grid` material).
        for k in -1..=4 {
            let (_, v) = project(0.0, k as f32, -0.05);
            if v < s {
                c.line((0.0, v), (s, v), 0.5, FLOOR_LINE);
            }
        }
        for k in -4..=4 {
            let (u0, v0) = project(k as f32, 4.0, -0.05);
            let (u1, v1) = project(k as f32, -1.5, -0.05);
            c.line((u0, v0), (u1, v1), 0.5, FLOOR_LINE);
        }
        let px_per_m = focal / 4.0;
        // Rails: capsules of radius 0.02 along x at z = 1, half-length 2.
        let (r0x, r0y) = project(-2.0, 0.0, 1.0);
        let (r1x, r1y) = project(2.0, 0.0, 1.0);
        c.capsule((r0x, r0y), (r1x, r1y), (0.04 * px_per_m).max(0.5), RAIL);
        let [x, th, _, _] = self.state;
        let (x, th) = (x as f32, th as f32);
        let (px, pz) = (
            x + POLE_LENGTH as f32 * th.sin(),
            1.0 + POLE_LENGTH as f32 * th.cos(),
        );
        let (h0x, h0y) = project(x, 0.0, 1.0);
        let (tipx, tipy) = project(px, 0.0, pz);
        // The pole hangs behind the cart's front face, so it is drawn first.
        c.capsule(
            (h0x, h0y),
            (tipx, tipy),
            (2.0 * POLE_RADIUS as f32 * px_per_m).max(1.0),
            POLE,
        );
        let (c0x, c0y) = project(x - 0.2, 0.0, 1.1);
        let (c1x, c1y) = project(x + 0.2, 0.0, 0.9);
        c.rect(c0x, c0y, c1x, c1y, SELF);
        c.to_rgb()
    }

    fn state_vector(&self) -> Vec<f32> {
        let [x, th, xd, thd] = self.state;
        vec![
            x as f32,
            th.cos() as f32,
            th.sin() as f32,
            xd as f32,
            thd as f32,
        ]
    }
}

/// A scripted swing-up controller on `obs.state = [x, cos, sin, x', theta']`: energy pumping (Astrom and
/// Furuta) with a weak pull to the centre far from upright, an LQR balance controller near it.
pub fn swingup_policy(obs: &Observation) -> Vec<f32> {
    let [x, cos, sin, xd, thd] = match obs.state[..] {
        [a, b, c, d, e] => [a as f64, b as f64, c as f64, d as f64, e as f64],
        _ => return vec![0.0],
    };
    let theta = sin.atan2(cos);
    let j = pole_inertia() + POLE_MASS * POLE_COM * POLE_COM;
    let u = if cos > 0.8 {
        // Balance: discrete LQR of the model linearised upright (Q = diag(1, 10, 0.5, 0.5), R = 1, dt 0.01).
        0.906 * x + 8.79 * theta + 1.36 * xd + 2.28 * thd
    } else {
        // Energy relative to resting upright; pumping raises it towards 0 (dE/dt ~ -m l cos theta' x'').
        let energy = 0.5 * j * thd * thd + POLE_MASS * GRAVITY * POLE_COM * (cos - 1.0);
        let pump = 8.0 * energy * (thd * cos).signum();
        pump - 0.2 * x - 0.5 * xd
    };
    vec![u.clamp(-1.0, 1.0) as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pole_inertia_matches_hand_computation() {
        // r = 0.045, h = 1: V_sph / V_cyl = (4/3) r / h = 0.06, so m_cyl = 0.1 / 1.06 = 0.0943396 and
        // m_sph = 0.0056604. I = 0.0943396 * 1.006075 / 12 + 0.0056604 * (0.00081 + 0.25 + 0.016875)
        // = 0.0079094 + 0.0015152 = 0.0094246 (a thin rod would give 0.1 / 12 = 0.0083333).
        assert!(
            (pole_inertia() - 0.0094246).abs() < 2e-7,
            "{}",
            pole_inertia()
        );
    }

    #[test]
    fn reward_hand_computed() {
        // Upright, centred, still, no control: every factor is 1.
        assert!((reward(0.0, 0.0, 0.0, 0.0) - 1.0).abs() < 1e-12);
        // Hanging down: upright = 0.
        assert!(reward(0.0, std::f64::consts::PI, 0.0, 0.0).abs() < 1e-12);
        // Horizontal pole (upright 0.5), cart at the margin x = 2 (centered (1 + 0.1)/2 = 0.55),
        // u = 0.5 (small_control (4 + 0.75)/5 = 0.95), angular velocity 5 (small_velocity 0.55).
        let r = reward(2.0, std::f64::consts::FRAC_PI_2, 5.0, 0.5);
        let expected = 0.5 * 0.55 * 0.95 * 0.55;
        assert!((r - expected).abs() < 1e-12, "{r} vs {expected}");
    }

    #[test]
    fn step_reward_matches_state_after_step() {
        let mut env = CartpoleSwingup::new(32);
        env.reset(5).expect("reset");
        env.set_physics_state(&[0.3, 0.2, 0.0, 0.1]).expect("state");
        let step = env.step(&[0.4]).expect("step");
        let s = env.physics_state();
        let expected = reward(s[0], s[1], s[3], 0.4) as f32;
        assert_eq!(step.reward, expected);
        assert_eq!(step.obs.state.len(), 5);
        assert!((step.obs.state[1] - s[1].cos() as f32).abs() < 1e-6);
    }

    #[test]
    fn free_pendulum_conserves_energy_and_falls_the_right_way() {
        let mut env = CartpoleSwingup::new(16);
        env.reset(0).expect("reset");
        env.set_physics_state(&[0.0, 0.1, 0.0, 0.0]).expect("state");
        for _ in 0..10 {
            env.step(&[0.0]).expect("step");
        }
        let s = env.physics_state();
        // Tilted right, it falls further right, and the cart recoils left.
        assert!(s[1] > 0.1 && s[0] < 0.0, "{s:?}");
        // Momentum along x is conserved without force (damping is tiny): (M+m) x' + m l cos(th) th' = 0.
        let p = (CART_MASS + POLE_MASS) * s[2] + POLE_MASS * POLE_COM * s[1].cos() * s[3];
        assert!(p.abs() < 1e-5, "momentum {p}");
    }

    #[test]
    fn reset_starts_hanging_down() {
        let mut env = CartpoleSwingup::new(16);
        let obs = env.reset(9).expect("reset");
        assert!(obs.state[1] < -0.99, "cos {}", obs.state[1]);
        assert!(obs.state[0].abs() < 0.05);
    }

    #[test]
    fn scripted_swingup_gets_the_pole_up() {
        let mut env = CartpoleSwingup::new(16);
        let mut obs = env.reset(1).expect("reset");
        let mut total = 0.0;
        for _ in 0..DEFAULT_EPISODE_STEPS {
            let step = env.step(&swingup_policy(&obs)).expect("step");
            total += step.reward as f64;
            obs = step.obs;
        }
        // A zero policy collects about 0 (the pole stays down); the scripted one swings up within about
        // 2 s and balances (about 850 with DMC's 1000 steps).
        assert!(total > 700.0, "return {total}");
    }
}
