//! `walker_walk`: the DeepMind Control Suite planar walker, walk task, on MuJoCo 3.17.0 (feature `mujoco`).
//!
//! # Task (as dm_control 1.0.50, `suite/walker.py`)
//! - **Model**: `assets/walker.xml`, DMC's `suite/walker.xml` with the visual-only includes left out (see
//!   the file's header): a torso on three root joints (`rootz`, `rootx` slides, `rooty` hinge) and two legs of
//!   hip, knee and ankle hinges; 6 motors with gears 100 / 50 / 20; timestep [`PHYSICS_TIMESTEP`] = 0.0025 s,
//!   Euler integrator.
//! - **Control step** ([`Env::step`]): `ctrl = a` (MuJoCo clamps to `ctrlrange = [-1, 1]`), [`N_SUB_STEPS`]
//!   = 10 physics steps (DMC's control timestep 0.025 s) exactly as dm_control's legacy step does them:
//!   `mj_step2` (the state's position/velocity stages are already up to date), `mj_step` x 9, `mj_step1`,
//!   so that positions, `xmat` and the sensor are those of the new state. This is `10 x mj_step` followed
//!   by `mj_forward` with the redundant stages left out; the parity script checks it against dm_control.
//! - **Reward** (`PlanarWalker.get_reward` with `move_speed = 1`): `standing = tolerance(torso height,
//!   (1.2, inf), margin 0.6)` (Gaussian, 0.1 at the margin), `upright = (1 + xmat[torso].zz) / 2`,
//!   `stand = (3 standing + upright) / 4`, `move = tolerance(subtreelinvel[torso].x, (1, inf), margin 0.5,
//!   value_at_margin 0.5, linear)`, `reward = stand (5 move + 1) / 6`, in `[0, 1]`. See [`reward`].
//! - **Initial state** (`PlanarWalker.initialize_episode` inside `Physics.reset_context`): `mj_resetData`,
//!   then dm_control's `randomize_limited_and_rotational_joints`: the unlimited hinge `rooty` uniform in
//!   `[-pi, pi]`, each limited hinge uniform in its range, the unlimited slides at 0, velocities 0; then
//!   `mj_forward` (`after_reset`). No settling: the walker may start in the air or touching the floor.
//!   The draws come from the reset seed (`SeedTree::new(seed).child("walker_walk").child("init")`), not
//!   from numpy, so a given seed does not give DMC's state; `lodac env replay --init` starts from one.
//! - **Episode**: 1000 control steps (25 s, DMC's time limit), action repeat 2 by default (500 agent steps).
//! - **State vector** (24 floats, `get_observation` in DMC's order): `orientations` = `xmat[b].xx, xmat[b].xz`
//!   for the 7 bodies after the world (14), `height` = torso z (1), `velocity` = `qvel` (9).
//! - **Physics state** ([`Env::physics_state`], 27 floats): `qpos` (9), `qvel` (9) and `qacc_warmstart` (9),
//!   the constraint solver's warm start, so that a restored state steps exactly as the original.
//!   [`WalkerWalk::set_qpos_qvel`] restores a DMC state (warm start 0, as after DMC's reset).
//! - **Pixels** ([`Env::render`]): a pure-Rust view from camera 0 (`side`, tracking the centre of mass, as DMC
//!   renders walker), with MuJoCo's camera position and orientation and `fovy`: the floor and sky are ray-cast
//!   per pixel (plane `z = 0`, `|y| <= 0.8`, checker of 1 m squares in DMC's grid colours; a vertical sky
//!   gradient), the capsules are projected through the pinhole camera and drawn with tiny-skia far to near.
//!   No lighting, shadows or reflection, so DMC's images and these differ in shading only (see
//!   docs/environments.md for the measured difference).

use std::sync::{Arc, OnceLock};

use lodac_core::SeedTree;
use lodac_core::env::{
    ActionSpec, Env, EnvError, Observation, ObservationSpec, Step, check_action, check_state_len,
};
use mujoco_rs::prelude::{MjData, MjModel, MjtGeomBase, MjtJoint, MjtObjBase};
use rand::RngExt;

use crate::render::{Canvas, Rgb};
use crate::tolerance::{DEFAULT_VALUE_AT_MARGIN, Sigmoid, tolerance};

/// Registered name.
pub const NAME: &str = "walker_walk";
/// The model, DMC's walker (see the file's header).
pub const MODEL_XML: &str = include_str!("../assets/walker.xml");
/// MuJoCo timestep (s), DMC's `<option timestep="0.0025"/>`.
pub const PHYSICS_TIMESTEP: f64 = 0.0025;
/// Physics steps per control step: DMC's `_CONTROL_TIMESTEP = .025` over the timestep.
pub const N_SUB_STEPS: usize = 10;
/// Control steps per episode: DMC's `_DEFAULT_TIME_LIMIT = 25` s over 0.025 s.
pub const DEFAULT_EPISODE_STEPS: u32 = 1000;
/// DMC's `_STAND_HEIGHT`: torso height above which `standing` is 1.
pub const STAND_HEIGHT: f64 = 1.2;
/// DMC's `_WALK_SPEED` (m/s): horizontal speed above which `move` is 1.
pub const WALK_SPEED: f64 = 1.0;
/// `qpos` / `qvel` sizes (3 root joints + 6 leg hinges).
pub const NQ: usize = 9;
/// Action dimension (6 motors).
pub const NU: usize = 6;
/// Length of [`Env::physics_state`]: `qpos`, `qvel`, `qacc_warmstart`.
pub const PHYSICS_STATE_LEN: usize = 3 * NQ;
/// Length of the state vector.
pub const STATE_DIM: usize = 24;

/// DMC's grid checker colours (`common/materials.xml`: rgb1 .1 .2 .3, rgb2 .2 .3 .4) as they come out of
/// MuJoCo's lit render (measured on DMC's 64x64 frames).
const FLOOR_DARK: Rgb = [28, 56, 84];
const FLOOR_LIGHT: Rgb = [62, 94, 126];
/// DMC's skybox gradient top colour (.4 .6 .8); see [`sky`].
const SKY_TOP: [f64; 3] = [102.0, 153.0, 204.0];
/// DMC's `self` material (.7 .5 .3) as rendered (median over DMC's frames) for the near (right) limbs and the
/// torso; the far (left) limbs are a little darker so that the two legs stay distinguishable.
const BODY_NEAR: Rgb = [194, 139, 84];
const BODY_FAR: Rgb = [168, 120, 73];
/// Half width of DMC's floor plane across the walking direction (`size="250 .8 .2"`).
const FLOOR_HALF_WIDTH: f64 = 0.8;
/// Side of one checker square (m), and its phase (a dark square at `[0, 1) x [0, 1)`): DMC's 2x2 checker
/// texture with `texrepeat="1 1"`, `texuniform="true"` comes out as 1 m squares in MuJoCo's render (measured
/// on DMC's frames: 1 m squares give half the pixel difference of 0.5 m ones, the other phase twice).
const CHECKER: f64 = 1.0;

/// The compiled model, shared by every walker (MuJoCo models are read-only during simulation).
fn model() -> Result<Arc<MjModel>, EnvError> {
    static MODEL: OnceLock<Result<Arc<MjModel>, String>> = OnceLock::new();
    MODEL
        .get_or_init(|| {
            MjModel::from_xml_string(MODEL_XML)
                .map(Arc::new)
                .map_err(|e| e.to_string())
        })
        .clone()
        .map_err(|reason| EnvError::Unavailable {
            task: NAME.to_string(),
            reason: format!("MuJoCo could not compile assets/walker.xml: {reason}"),
        })
}

/// DMC's walk reward from its three inputs (see the module docs).
pub fn reward(torso_height: f64, torso_upright_zz: f64, horizontal_velocity: f64) -> f64 {
    let standing = tolerance(
        torso_height,
        (STAND_HEIGHT, f64::INFINITY),
        STAND_HEIGHT / 2.0,
        Sigmoid::Gaussian,
        DEFAULT_VALUE_AT_MARGIN,
    );
    let upright = (1.0 + torso_upright_zz) / 2.0;
    let stand = (3.0 * standing + upright) / 4.0;
    let moving = tolerance(
        horizontal_velocity,
        (WALK_SPEED, f64::INFINITY),
        WALK_SPEED / 2.0,
        Sigmoid::Linear,
        0.5,
    );
    stand * (5.0 * moving + 1.0) / 6.0
}

/// The walker: MuJoCo model and data, and the image size.
pub struct WalkerWalk {
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    image_size: u32,
    torso: usize,
}

impl WalkerWalk {
    /// A walker rendering `image_size x image_size` images, at DMC's reset state before randomisation.
    /// Fails only if the embedded model does not compile (or MuJoCo is the wrong version).
    pub fn new(image_size: u32) -> Result<Self, EnvError> {
        let model = model()?;
        let torso = model
            .name_to_id(MjtObjBase::mjOBJ_BODY, "torso")
            .ok_or_else(|| EnvError::Unavailable {
                task: NAME.to_string(),
                reason: "assets/walker.xml has no body `torso`".into(),
            })?;
        let mut data = MjData::new(Arc::clone(&model));
        data.forward();
        Ok(Self {
            model,
            data,
            image_size,
            torso,
        })
    }

    /// Sets `qpos` and `qvel` (as dm_control's `physics.data`), zeroes the solver warm start (as after
    /// `mj_resetData`), and recomputes the derived quantities (`mj_forward`).
    pub fn set_qpos_qvel(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), EnvError> {
        check_state_len(NAME, NQ, qpos)?;
        check_state_len(NAME, NQ, qvel)?;
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.qacc_warmstart_mut().fill(0.0);
        self.data.forward();
        Ok(())
    }

    /// One control step without rendering: `ctrl = a`, [`N_SUB_STEPS`] physics steps (as dm_control:
    /// `mj_step2`, `mj_step` x 9, `mj_step1`); returns the reward (f64). [`Env::step`] is this plus the observation.
    pub fn step_physics(&mut self, action: &[f32]) -> Result<f64, EnvError> {
        let a = check_action(NAME, NU, action)?;
        for (c, &ai) in self.data.ctrl_mut().iter_mut().zip(&a) {
            *c = ai as f64;
        }
        // dm_control's legacy step (`Physics._step_with_up_to_date_position_velocity`): the position and
        // velocity stages of the current state are already computed (by the previous step's `mj_step1`,
        // or by the `mj_forward` of a reset / restore), so `mj_step2` finishes the first physics step with
        // the new control, then `mj_step` x 9, then `mj_step1` brings positions, `xmat` and the sensor up
        // to date for the reward and the observation. Same states as 10 x `mj_step` + `mj_forward`, less
        // work.
        self.data.step2();
        for _ in 1..N_SUB_STEPS {
            self.data.step();
        }
        self.data.step1();
        Ok(self.current_reward())
    }

    /// Current `qpos`.
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// Current `qvel`.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// Torso height (`xpos[torso].z`, DMC's `torso_height`).
    pub fn torso_height(&self) -> f64 {
        self.data.xpos()[self.torso][2]
    }

    /// `xmat[torso].zz`, DMC's `torso_upright`.
    pub fn torso_upright(&self) -> f64 {
        self.data.xmat()[self.torso][8]
    }

    /// The torso subtree's linear velocity along x (the `torso_subtreelinvel` sensor, DMC's
    /// `horizontal_velocity`).
    pub fn horizontal_velocity(&self) -> f64 {
        self.data.sensordata()[0]
    }

    /// The reward of the current state.
    pub fn current_reward(&self) -> f64 {
        reward(
            self.torso_height(),
            self.torso_upright(),
            self.horizontal_velocity(),
        )
    }

    /// The joint limits of the limited joints, `(qpos index, low, high)` in radians, in joint order.
    pub fn limited_joints(&self) -> Vec<(usize, f64, f64)> {
        let m = &self.model;
        (0..m.jnt_range().len())
            .filter(|&j| m.jnt_limited()[j])
            .map(|j| {
                let [lo, hi] = m.jnt_range()[j];
                (m.jnt_qposadr()[j] as usize, lo, hi)
            })
            .collect()
    }

    /// dm_control's `randomize_limited_and_rotational_joints` for the walker's joint types (hinges and
    /// slides): limited ones uniform in their range, unlimited hinges uniform in `[-pi, pi]`, unlimited
    /// slides untouched. Draws in joint order.
    fn randomize_joints(&mut self, rng: &mut impl rand::Rng) {
        let m = Arc::clone(&self.model);
        for j in 0..m.jnt_range().len() {
            let adr = m.jnt_qposadr()[j] as usize;
            let hinge_or_slide = matches!(
                m.jnt_type()[j],
                MjtJoint::mjJNT_HINGE | MjtJoint::mjJNT_SLIDE
            );
            if m.jnt_limited()[j] && hinge_or_slide {
                let [lo, hi] = m.jnt_range()[j];
                self.data.qpos_mut()[adr] = rng.random_range(lo..hi);
            } else if !m.jnt_limited()[j] && m.jnt_type()[j] == MjtJoint::mjJNT_HINGE {
                self.data.qpos_mut()[adr] =
                    rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            }
        }
    }

    fn camera(&self) -> Camera {
        let m = &self.model;
        let pos = self.data.cam_xpos()[0];
        let mat = self.data.cam_xmat()[0];
        let s = self.image_size as f64;
        // MuJoCo's (OpenGL) projection: `fovy` spans the image height; square images, so fx = fy.
        let focal = (s / 2.0) / (m.cam_fovy()[0].to_radians() / 2.0).tan();
        Camera {
            pos,
            // xmat is row-major with the frame's axes as columns.
            x: [mat[0], mat[3], mat[6]],
            y: [mat[1], mat[4], mat[7]],
            z: [mat[2], mat[5], mat[8]],
            focal,
            half: s / 2.0,
        }
    }
}

/// A capsule projected to the image: end points and width in pixels, depth of its centre, colour.
struct Projected {
    from: (f32, f32),
    to: (f32, f32),
    width: f32,
    depth: f64,
    color: Rgb,
}

/// The pinhole camera of a render.
struct Camera {
    pos: [f64; 3],
    x: [f64; 3],
    y: [f64; 3],
    z: [f64; 3],
    focal: f64,
    half: f64,
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Camera {
    /// `(u, v, depth)`: pixel coordinates (`v` down) and the distance along the view axis (`-z`).
    fn project(&self, p: [f64; 3]) -> (f64, f64, f64) {
        let d = [p[0] - self.pos[0], p[1] - self.pos[1], p[2] - self.pos[2]];
        let depth = -dot(d, self.z);
        let depth_safe = depth.max(1e-6);
        (
            self.half + self.focal * dot(d, self.x) / depth_safe,
            self.half - self.focal * dot(d, self.y) / depth_safe,
            depth,
        )
    }

    /// The colour of the floor or the sky seen through pixel `(px, py)`.
    fn background(&self, px: u32, py: u32) -> Rgb {
        let a = (px as f64 + 0.5 - self.half) / self.focal;
        let b = (self.half - py as f64 - 0.5) / self.focal;
        let dir = [
            -self.z[0] + a * self.x[0] + b * self.y[0],
            -self.z[1] + a * self.x[1] + b * self.y[1],
            -self.z[2] + a * self.x[2] + b * self.y[2],
        ];
        if dir[2] < 0.0 {
            let t = -self.pos[2] / dir[2];
            let hx = self.pos[0] + t * dir[0];
            let hy = self.pos[1] + t * dir[1];
            if hy.abs() <= FLOOR_HALF_WIDTH && (-2.0..=498.0).contains(&hx) {
                let parity = ((hx / CHECKER).floor() + (hy / CHECKER).floor()) as i64;
                return if parity.rem_euclid(2) == 0 {
                    FLOOR_DARK
                } else {
                    FLOOR_LIGHT
                };
            }
        }
        let norm = dot(dir, dir).sqrt();
        sky(dir[2] / norm)
    }
}

/// DMC's gradient skybox (rgb1 .4 .6 .8 at the zenith to black at the nadir) as MuJoCo renders it, fitted to
/// DMC's frames as a linear function of the view direction's z component.
fn sky(dir_z: f64) -> Rgb {
    let g = (0.494 + 0.417 * dir_z).clamp(0.0, 1.0);
    [
        (SKY_TOP[0] * g).round() as u8,
        (SKY_TOP[1] * g).round() as u8,
        (SKY_TOP[2] * g).round() as u8,
    ]
}

impl Env for WalkerWalk {
    fn name(&self) -> &str {
        NAME
    }

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        let mut rng = SeedTree::new(seed).child(NAME).child("init").rng();
        // Physics.reset_context: mj_resetData (qpos0 = 0, qvel = 0, ctrl = 0, warm start = 0) ...
        self.data.reset();
        // ... PlanarWalker.initialize_episode ...
        self.randomize_joints(&mut rng);
        // ... and after_reset's mj_forward (DMC disables actuation there; ctrl is 0, so it does not matter).
        self.data.forward();
        Ok(self.observation())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let reward = self.step_physics(action)? as f32;
        Ok(Step::continuing(self.observation(), reward, 0))
    }

    fn action_spec(&self) -> ActionSpec {
        ActionSpec { dim: NU }
    }

    fn observation_spec(&self) -> ObservationSpec {
        ObservationSpec {
            height: self.image_size as usize,
            width: self.image_size as usize,
            state_dim: STATE_DIM,
        }
    }

    fn physics_state(&self) -> Vec<f64> {
        let mut s = Vec::with_capacity(PHYSICS_STATE_LEN);
        s.extend_from_slice(self.data.qpos());
        s.extend_from_slice(self.data.qvel());
        s.extend_from_slice(self.data.qacc_warmstart());
        s
    }

    fn set_physics_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state_len(NAME, PHYSICS_STATE_LEN, state)?;
        self.data.qpos_mut().copy_from_slice(&state[..NQ]);
        self.data.qvel_mut().copy_from_slice(&state[NQ..2 * NQ]);
        self.data
            .qacc_warmstart_mut()
            .copy_from_slice(&state[2 * NQ..]);
        self.data.forward();
        Ok(())
    }

    fn render(&self) -> Vec<u8> {
        let cam = self.camera();
        let s = self.image_size;
        let mut canvas = Canvas::from_fn(s, s, |x, y| cam.background(x, y));
        let m = &self.model;
        // Capsules (every walker geom but the floor), far to near.
        let mut capsules: Vec<Projected> = Vec::new();
        for g in 0..m.geom_size().len() {
            if m.geom_type()[g] != MjtGeomBase::mjGEOM_CAPSULE {
                continue;
            }
            let [radius, half_len, _] = m.geom_size()[g];
            let c = self.data.geom_xpos()[g];
            let r = self.data.geom_xmat()[g];
            let axis = [r[2], r[5], r[8]];
            let end = |sign: f64| {
                let p = [
                    c[0] + sign * half_len * axis[0],
                    c[1] + sign * half_len * axis[1],
                    c[2] + sign * half_len * axis[2],
                ];
                let (u, v, _) = cam.project(p);
                (u as f32, v as f32)
            };
            let (_, _, depth) = cam.project(c);
            let width = (2.0 * radius * cam.focal / depth.max(1e-6)) as f32;
            // The left leg (y > 0) is the far one from the side camera at y = -2.
            let color = if c[1] > 1e-3 { BODY_FAR } else { BODY_NEAR };
            capsules.push(Projected {
                from: end(-1.0),
                to: end(1.0),
                width,
                depth,
                color,
            });
        }
        capsules.sort_by(|a, b| b.depth.total_cmp(&a.depth));
        for c in capsules {
            canvas.capsule(c.from, c.to, c.width, c.color);
        }
        canvas.to_rgb()
    }

    fn state_vector(&self) -> Vec<f32> {
        let mut v = Vec::with_capacity(STATE_DIM);
        // orientations: xmat[1:, ['xx', 'xz']] (row-major: xx = [0], xz = [2]).
        for mat in &self.data.xmat()[1..] {
            v.push(mat[0] as f32);
            v.push(mat[2] as f32);
        }
        v.push(self.torso_height() as f32);
        v.extend(self.data.qvel().iter().map(|&q| q as f32));
        v
    }
}

/// Proportional gain of [`stand_policy`] (per radian; an action of 1 is a torque of one gear).
pub const STAND_KP: f32 = 3.0;
/// Derivative gain of [`stand_policy`] (per rad/s).
pub const STAND_KD: f32 = 0.15;

/// A scripted policy for frames and smoke tests: a PD controller holding every leg joint at 0 (legs
/// straight, the standing pose of `qpos0`). It reads the joint angles from the state vector's orientations
/// (body angle `atan2(xz, xx)`; the leg joints turn about `-y`, so joint angle = parent angle - child
/// angle) and the joint velocities from its `qvel` part. It does not balance: the walker ends up lying down
/// with straight legs, or upright if it started so.
pub fn stand_policy(obs: &Observation) -> Vec<f32> {
    if obs.state.len() < STATE_DIM {
        return vec![0.0; NU];
    }
    let angle = |b: usize| obs.state[2 * b + 1].atan2(obs.state[2 * b]);
    let wrap = |a: f32| {
        (a + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU) - std::f32::consts::PI
    };
    // (body, parent) of each actuated joint, in actuator order: right hip, knee, ankle, left hip, knee, ankle.
    let chain = [(1, 0), (2, 1), (3, 2), (4, 0), (5, 4), (6, 5)];
    chain
        .iter()
        .enumerate()
        .map(|(i, &(body, parent))| {
            let q = wrap(angle(parent) - angle(body));
            let qdot = obs.state[15 + 3 + i];
            (-STAND_KP * q - STAND_KD * qdot).clamp(-1.0, 1.0)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn walker() -> WalkerWalk {
        WalkerWalk::new(64).expect("model compiles")
    }

    #[test]
    fn model_matches_dmc() {
        let w = walker();
        let m = &w.model;
        assert_eq!(m.opt().timestep, PHYSICS_TIMESTEP);
        assert_eq!((w.qpos().len(), w.qvel().len()), (NQ, NQ));
        assert_eq!(w.data.ctrl().len(), NU);
        assert_eq!(m.cam_fovy()[0], 45.0);
        // DMC's ranges in degrees: hips [-20, 100], knees [-150, 0], ankles [-45, 45].
        let deg: Vec<(f64, f64)> = w
            .limited_joints()
            .iter()
            .map(|&(_, lo, hi)| (lo.to_degrees(), hi.to_degrees()))
            .collect();
        let want = [(-20.0, 100.0), (-150.0, 0.0), (-45.0, 45.0)];
        for (got, want) in deg.iter().zip(want.iter().chain(want.iter())) {
            assert!((got.0 - want.0).abs() < 1e-9 && (got.1 - want.1).abs() < 1e-9);
        }
        assert_eq!(deg.len(), 6);
        let gears: Vec<f64> = m.actuator_gear().iter().map(|g| g[0]).collect();
        assert_eq!(gears, vec![100.0, 50.0, 20.0, 100.0, 50.0, 20.0]);
    }

    #[test]
    fn reward_formula_hand_computed() {
        // Standing tall, upright, at speed: every term is 1.
        assert!((reward(1.3, 1.0, 1.5) - 1.0).abs() < 1e-12);
        // Height at the margin (1.2 - 0.6 = 0.6): standing = 0.1; upright 0 (lying, zz = -1 gives 0;
        // zz = 0 gives 1/2); speed 0.75: linear with 0.5 at the margin 0.5 -> 1 - 0.25 * 0.5 / 0.5 * 0.5.
        let standing: f64 = 0.1;
        let upright = 0.5;
        let stand = (3.0 * standing + upright) / 4.0;
        let moving = 1.0 - (0.25 / 0.5) * 0.5;
        assert!((reward(0.6, 0.0, 0.75) - stand * (5.0 * moving + 1.0) / 6.0).abs() < 1e-12);
        // Standing still: move = 0 beyond twice the margin below (speed <= 0), reward = stand / 6.
        assert!((reward(1.3, 1.0, 0.0) - 1.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn reward_at_a_chosen_state() {
        let mut w = walker();
        // qpos0 (torso at 1.3, legs straight, upright), moving forward at 0.8 m/s: all the subtree moves with
        // rootx, so subtreelinvel.x = 0.8.
        let mut qvel = [0.0; NQ];
        qvel[1] = 0.8;
        w.set_qpos_qvel(&[0.0; NQ], &qvel).expect("state");
        assert!((w.torso_height() - 1.3).abs() < 1e-12);
        assert!((w.torso_upright() - 1.0).abs() < 1e-12);
        assert!((w.horizontal_velocity() - 0.8).abs() < 1e-12);
        let moving = 1.0 - 0.2 / 0.5 * 0.5;
        assert!((w.current_reward() - (5.0 * moving + 1.0) / 6.0).abs() < 1e-12);
        // Lowered by 0.5 (rootz = -0.5, torso at 0.8: 0.4 below the bound, margin 0.6) and tilted by 90
        // degrees (rooty = pi/2: zz = 0): standing = 0.1^((0.4/0.6)^2), upright = 1/2, still.
        let mut qpos = [0.0; NQ];
        qpos[0] = -0.5;
        qpos[2] = std::f64::consts::FRAC_PI_2;
        w.set_qpos_qvel(&qpos, &[0.0; NQ]).expect("state");
        assert!((w.torso_height() - 0.8).abs() < 1e-12);
        assert!(w.torso_upright().abs() < 1e-12);
        let standing = 0.1f64.powf((0.4f64 / 0.6).powi(2));
        let want = (3.0 * standing + 0.5) / 4.0 / 6.0;
        assert!((w.current_reward() - want).abs() < 1e-12);
        // The state vector: 14 orientations, height, 9 velocities.
        let v = w.state_vector();
        assert_eq!(v.len(), STATE_DIM);
        assert!((v[14] - 0.8).abs() < 1e-6);
        // Torso rotated by +90 degrees about +y: its x axis points to -z, so xx = 0, xz = 1.
        assert!(
            v[0].abs() < 1e-6 && (v[1].abs() - 1.0).abs() < 1e-6,
            "{v:?}"
        );
    }

    #[test]
    fn initial_states_lie_within_the_limits() {
        let mut w = walker();
        let limits = w.limited_joints();
        let mut rooty = Vec::new();
        for seed in 0..200 {
            w.reset(seed).expect("reset");
            let q = w.qpos().to_vec();
            assert_eq!((q[0], q[1]), (0.0, 0.0), "slides are not randomised");
            assert!(q[2].abs() <= std::f64::consts::PI);
            rooty.push(q[2]);
            for &(adr, lo, hi) in &limits {
                assert!(lo <= q[adr] && q[adr] <= hi, "joint {adr}: {}", q[adr]);
            }
            assert!(w.qvel().iter().all(|&v| v == 0.0));
        }
        // Spread over the whole circle.
        let lo = rooty.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = rooty.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(lo < -2.8 && hi > 2.8, "{lo} {hi}");
    }

    #[test]
    fn stand_policy_reads_joint_angles_from_the_state() {
        let mut w = walker();
        // Right knee bent by -60 degrees, left hip by +30: the policy pushes both back towards 0.
        let mut qpos = [0.0; NQ];
        qpos[4] = -60f64.to_radians();
        qpos[6] = 30f64.to_radians();
        w.set_qpos_qvel(&qpos, &[0.0; NQ]).expect("state");
        let a = stand_policy(&w.observation());
        let want = [
            0.0,
            (STAND_KP * 60f32.to_radians()).min(1.0),
            0.0,
            -(STAND_KP * 30f32.to_radians()).min(1.0),
            0.0,
            0.0,
        ];
        for (got, want) in a.iter().zip(want) {
            assert!((got - want).abs() < 1e-4, "{a:?}");
        }
    }

    #[test]
    fn restored_state_steps_identically() {
        let mut w = walker();
        w.reset(3).expect("reset");
        for _ in 0..5 {
            w.step(&[0.3, -0.2, 0.1, 0.5, -0.7, 0.2]).expect("step");
        }
        let s = w.physics_state();
        let a = w.step(&[0.1; NU]).expect("step");
        let mut v = walker();
        v.set_physics_state(&s).expect("state");
        let b = v.step(&[0.1; NU]).expect("step");
        assert_eq!(a, b);
        assert_eq!(w.physics_state(), v.physics_state());
    }

    #[test]
    fn frames_show_the_walker_on_the_floor() {
        let mut w = walker();
        w.set_qpos_qvel(&[0.0; NQ], &[0.0; NQ]).expect("state");
        let img = w.render();
        assert_eq!(img.len(), 64 * 64 * 3);
        let at = |x: usize, y: usize| {
            [
                img[(y * 64 + x) * 3],
                img[(y * 64 + x) * 3 + 1],
                img[(y * 64 + x) * 3 + 2],
            ]
        };
        // Standing straight at the image centre column: the body colour somewhere in the middle column,
        // the floor at the bottom corners, the sky at the top corners.
        assert!((0..64).any(|y| at(32, y) == BODY_NEAR));
        assert!([FLOOR_DARK, FLOOR_LIGHT].contains(&at(1, 62)));
        assert_eq!(at(1, 1)[0], at(62, 1)[0]);
        assert!(at(1, 1)[2] > at(1, 1)[0]);
    }
}
