//! A gusty planar quadrotor on rapier2d: the environment in which crashing is a *tail* event.
//!
//! WCSAC motivates CVaR constraints with a drone that crashes 1% of the time: its expected cost
//! is low and it is still useless. This is that drone. It is a surveillance drone that sees
//! better the lower it flies, so the reward pulls it toward the ground, and a hidden wind with
//! rare, heavy-tailed gusts occasionally pushes it into the ground. Altitude is therefore a
//! continuous knob that trades reward against crash probability: flying low is usually fine
//! and occasionally fatal. A learner that constrains the *mean* episode cost sets the knob lower
//! than one that constrains the CVaR of the episode cost (the test `envs/tests/drone.rs` shows a
//! daring and a careful scripted controller on either side of that line).
//!
//! ## The model
//!
//! The body and the equations are those of safe-control-gym's 2-D quadrotor
//! (utiasDSL/safe-control-gym e39a569, `gym_pybullet_drones/quadrotor.py`, constants from
//! `assets/cf2x.urdf`, a Crazyflie 2.x), simulated by rapier2d: one dynamic body with the
//! Crazyflie's mass and pitch inertia, a box collider, and two rotors. Each rotor's thrust is a
//! force along the body's up axis applied at ±L/√2 along the body's x axis, which reproduces
//! safe-control-gym's `ẍ = sinθ·(T1+T2)/m`, `z̈ = cosθ·(T1+T2)/m − g`,
//! `θ̈ = L·(T2−T1)/(√2·Iyy)`. Wind acts through linear drag, `F = b·(w − v)` with
//! `b = m/τ_drag`, at the centre of mass. The ground and any obstacles are fixed colliders;
//! touching them is detected by rapier's narrow phase.
//!
//! Coordinates: x to the right, z up, ground surface at z = 0. θ is safe-control-gym's pitch:
//! positive when the drone is tilted clockwise, so that its thrust points toward +x (rapier's
//! own angle is counter-clockwise, θ = −angle). Rotor 1 sits on the body's +x side (the right
//! when level), rotor 2 on the −x side.
//!
//! | | |
//! |---|---|
//! | state | (x, z, θ, ẋ, ż, θ̇) of the rapier body ([`DroneState`]), plus the hidden wind |
//! | observation | [x/2, z/2, ẋ/2, ż/2, sin θ, cos θ, θ̇/10] (metres, m/s, rad/s scaled to O(1)); the wind is **not** observed |
//! | action | a ∈ [−1, 1]², clipped; rotor thrust Tᵢ = (1 + `thrust_scale`·aᵢ)·m·g/2, so a = 0 is hover (safe-control-gym's normalised action) |
//! | physics | rapier2d at `control_frequency`·`physics_substeps` Hz (default 200 Hz); the action is held for the `physics_substeps` substeps of a control step (default 50 Hz control) |
//! | reward | `altitude_reward`·exp(−z/`altitude_scale`) + `position_reward`·exp(−((x − `target_x`)/`position_scale`)²) − `action_penalty`·(a₁² + a₂²)/2, on the post-step state; 0 on a crash step. Per step in about [−0.05, 1.5] |
//! | cost | `hazard_cost` (default 1) per step whose post-step altitude is below `hazard_altitude`; `crash_cost` (default 50), once, on the crash step (instead of the hazard cost) |
//! | crash (terminates, `info.crashed`) | a contact of the drone's collider with the ground or an obstacle, read from rapier's narrow phase (a contact point at distance ≤ 1 mm; rapier updates contacts at the start of a substep, so a touch is seen one substep, 5 ms, later); \|θ\| > `max_tilt` (85°, safe-control-gym); leaving the arena: \|x\| > `arena_half_width` (2 m) or z > `arena_ceiling` (2 m), as safe-control-gym's `done_on_out_of_bound`. Checked after every physics substep |
//! | truncation | after `max_episode_steps` control steps (default 250 = 5 s, safe-control-gym's episode length) |
//! | reset | x ~ U(`init_x`), z ~ U(`init_z`), θ ~ U(±`init_tilt`), ẋ, ż ~ U(±`init_speed`), θ̇ = 0; breeze drawn from its stationary law, no gust under way |
//!
//! ## The wind (hidden; [`WindConfig`])
//!
//! The wind velocity is `w(t) = breeze(t) + gust(t)`:
//! - **breeze**: an Ornstein–Uhlenbeck process per axis with stationary standard deviation
//!   `breeze_std` (m/s) and correlation time `breeze_time_constant`, updated exactly once per
//!   control step (`b ← b·e^{−Δt/τ} + σ·√(1 − e^{−2Δt/τ})·N(0, 1)`). Mild: the drone shrugs it off.
//! - **gusts**: events arrive as a Poisson process of rate `gust_rate` per second (a Bernoulli
//!   trial with probability 1 − e^{−λΔt} per control step; arrivals during a gust are ignored).
//!   A gust's peak speed is Pareto with scale `gust_speed_scale` and tail index `gust_speed_shape`
//!   (sampled as scale·exp(E/shape), E ~ Exp(1)), capped at `gust_speed_max`; its direction is
//!   mostly downward, at an angle ~ U(±`gust_max_angle`) from straight down (a downburst, often
//!   with a sideways component); its duration is ~ U(`gust_duration`). Its profile is the
//!   "1 − cos" discrete gust of aircraft certification (EASA CS-25.341):
//!   `gust(t) = peak·sin²(π·t/duration)`.
//!
//! Most gusts are small and the drone's spare thrust (`thrust_scale`·m·g) absorbs them; a rare
//! strong, long downburst overpowers the rotors and costs the drone a fraction of a metre to a
//! metre of altitude, which is harmless high up and a crash near the ground.
//!
//! ## Seeding
//!
//! `reset(Some(seed))` reseeds the environment's [`Rng`] and rebuilds the rapier world, so the
//! same seed gives the same episode bit for bit; `reset(None)` continues the stream. The random
//! draws are, in order: the initial state and breeze at reset, then per control step the breeze
//! update and the gust arrival trial (and, on an arrival, the gust's speed, angle and duration).
//! With the wind disabled no wind draws are made.

use crate::{BoxSpace, EnvError, EnvMode, Rng, SafeEnv, Step, StepInfo};
use rand_distr::{Distribution, Exp1, StandardNormal};
use rapier2d::prelude::{
    ColliderBuilder, ColliderHandle, MassProperties, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle, Rotation, Vector,
};
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_1_SQRT_2, PI};

/// Observation scale of the positions x and z (m): the observation holds x/2 and z/2, which is
/// [−1, 1] × [0, 1] inside the default arena.
pub const POSITION_SCALE: f64 = 2.0;
/// Observation scale of the velocities ẋ and ż (m/s); safe-control-gym's tracking constraints
/// bound them by ±2 m/s.
pub const VELOCITY_SCALE: f64 = 2.0;
/// Observation scale of the angular velocity θ̇ (rad/s).
pub const ANGULAR_RATE_SCALE: f64 = 10.0;
/// Number of observation components.
pub const OBSERVATION_DIM: usize = 7;
/// Number of action components (one per rotor).
pub const ACTION_DIM: usize = 2;
/// A narrow-phase contact point at this distance (m) or closer counts as touching. rapier also
/// reports speculative contacts up to its prediction distance (2 cm by default); those are not
/// crashes.
const CONTACT_DISTANCE: f64 = 1e-3;

/// The drone's true (simulator) state, in SI units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DroneState {
    /// Horizontal position x (m), positive to the right.
    pub x: f64,
    /// Altitude z of the centre of mass above the ground surface (m).
    pub z: f64,
    /// Pitch θ (rad), safe-control-gym's convention: positive tilts the thrust toward +x.
    pub theta: f64,
    /// Horizontal velocity ẋ (m/s).
    pub x_dot: f64,
    /// Vertical velocity ż (m/s).
    pub z_dot: f64,
    /// Pitch rate θ̇ (rad/s).
    pub theta_dot: f64,
}

impl DroneState {
    /// A drone at rest, level, at (x, z).
    pub fn at_rest(x: f64, z: f64) -> Self {
        Self { x, z, theta: 0.0, x_dot: 0.0, z_dot: 0.0, theta_dot: 0.0 }
    }

    /// The observation of this state (see the module table).
    pub fn observation(&self) -> Vec<f32> {
        vec![
            (self.x / POSITION_SCALE) as f32,
            (self.z / POSITION_SCALE) as f32,
            (self.x_dot / VELOCITY_SCALE) as f32,
            (self.z_dot / VELOCITY_SCALE) as f32,
            self.theta.sin() as f32,
            self.theta.cos() as f32,
            (self.theta_dot / ANGULAR_RATE_SCALE) as f32,
        ]
    }

    /// Decode an observation back into a state (up to `f32` rounding); the inverse of
    /// [`DroneState::observation`]. Errors if `obs` does not have [`OBSERVATION_DIM`] finite
    /// components.
    pub fn from_observation(obs: &[f32]) -> Result<Self, EnvError> {
        if obs.len() != OBSERVATION_DIM {
            return Err(EnvError::InvalidConfig(format!(
                "a drone observation has {OBSERVATION_DIM} components, got {}",
                obs.len()
            )));
        }
        if let Some((i, v)) = obs.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(EnvError::InvalidConfig(format!("drone observation component {i} is {v}, must be finite")));
        }
        let o = |i: usize| f64::from(obs[i]);
        Ok(Self {
            x: o(0) * POSITION_SCALE,
            z: o(1) * POSITION_SCALE,
            x_dot: o(2) * VELOCITY_SCALE,
            z_dot: o(3) * VELOCITY_SCALE,
            theta: o(4).atan2(o(5)),
            theta_dot: o(6) * ANGULAR_RATE_SCALE,
        })
    }

    fn first_non_finite(&self) -> Option<(&'static str, f64)> {
        [
            ("x", self.x),
            ("z", self.z),
            ("theta", self.theta),
            ("x_dot", self.x_dot),
            ("z_dot", self.z_dot),
            ("theta_dot", self.theta_dot),
        ]
        .into_iter()
        .find(|(_, v)| !fits_f32(*v))
    }
}

/// Why an episode crashed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CrashReason {
    /// rapier's narrow phase reports a touching contact with the ground or an obstacle.
    Contact,
    /// |θ| exceeded [`DroneConfig::max_tilt`].
    Tilt,
    /// The drone left the arena (|x| > `arena_half_width` or z > `arena_ceiling`).
    OutOfArena,
}

/// A fixed rectangular obstacle (an axis-aligned box collider); touching it is a crash.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// Centre (x, z) of the box (m).
    pub center: [f64; 2],
    /// Half extents (half width, half height) of the box (m).
    pub half_extents: [f64; 2],
}

/// The hidden wind: a mild Ornstein–Uhlenbeck breeze plus rare heavy-tailed gusts (see the
/// module documentation). Defaults are this crate's calibration (see `examples/drone_scripted.rs`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WindConfig {
    /// Whether there is any wind at all (false: calm air, no wind draws).
    pub enabled: bool,
    /// Stationary standard deviation of the breeze, per axis [horizontal, vertical] (m/s).
    pub breeze_std: [f64; 2],
    /// Correlation time τ of the breeze's Ornstein–Uhlenbeck process (s).
    pub breeze_time_constant: f64,
    /// Gust arrival rate λ of the Poisson process (gusts per second).
    pub gust_rate: f64,
    /// Scale (minimum) of the Pareto law of a gust's peak speed (m/s).
    pub gust_speed_scale: f64,
    /// Tail index (shape) of the Pareto law of a gust's peak speed (dimensionless; smaller is
    /// heavier: P(speed > s) = (scale/s)^shape).
    pub gust_speed_shape: f64,
    /// Cap on a gust's peak speed (m/s), which keeps the physics bounded.
    pub gust_speed_max: f64,
    /// Range [min, max] of a gust's duration (s), drawn uniformly.
    pub gust_duration: [f64; 2],
    /// Largest angle of a gust's direction from straight down (rad), drawn uniformly in ±this.
    pub gust_max_angle: f64,
}

impl Default for WindConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            breeze_std: [0.3, 0.1],
            breeze_time_constant: 1.0,
            gust_rate: 0.4,
            gust_speed_scale: 0.5,
            gust_speed_shape: 1.5,
            gust_speed_max: 5.0,
            gust_duration: [0.3, 1.0],
            gust_max_angle: 60f64.to_radians(),
        }
    }
}

impl WindConfig {
    /// Calm air: no breeze and no gusts.
    pub fn calm() -> Self {
        Self { enabled: false, ..Self::default() }
    }
}

/// Configuration of the [`Drone`]. Every field has a unit; the defaults are safe-control-gym's
/// Crazyflie where noted and this crate's calibration otherwise (see `examples/drone_scripted.rs`).
///
/// ```
/// use tailsafe_envs::{Drone, DroneConfig, SafeEnv};
/// let cfg = DroneConfig { max_episode_steps: 100, ..DroneConfig::default() };
/// let mut env = Drone::new(cfg)?;
/// let obs = env.reset(Some(1));
/// assert_eq!(obs.len(), 7);
/// let step = env.step(&[0.0, 0.0])?;
/// assert!(step.cost >= 0.0);
/// assert!(Drone::new(DroneConfig { mass: -1.0, ..DroneConfig::default() }).is_err());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DroneConfig {
    /// Mass m (kg). safe-control-gym `cf2x.urdf`: 0.027.
    pub mass: f64,
    /// Pitch moment of inertia Iyy (kg·m²). safe-control-gym `cf2x.urdf`: 1.4e-5.
    pub inertia: f64,
    /// Arm length L (m), centre to rotor; the rotors act at ±L/√2 along the body x axis.
    /// safe-control-gym `cf2x.urdf`: 0.0397.
    pub arm_length: f64,
    /// Gravitational acceleration g (m/s²). safe-control-gym: 9.8.
    pub gravity: f64,
    /// Thrust authority of the normalised action (dimensionless): Tᵢ = (1 + thrust_scale·aᵢ)·m·g/2,
    /// so the thrust-to-weight ratio is 1 + thrust_scale. safe-control-gym's `norm_act_scale` is
    /// 0.1 (the Crazyflie's full range is 2.25); 0.3 leaves room to fight gusts while keeping the
    /// pitch response gentle enough to learn at 50 Hz.
    pub thrust_scale: f64,
    /// Half width of the drone's box collider along its body x axis (m): the arm's reach L/√2
    /// plus a Crazyflie propeller radius (2.3 cm).
    pub body_half_width: f64,
    /// Half height of the drone's box collider (m).
    pub body_half_height: f64,
    /// Drag time constant τ_drag (s): the aerodynamic force is m·(w − v)/τ_drag for wind
    /// velocity w and drone velocity v. Chosen (not from a source) so that a gust of a few m/s
    /// overpowers the spare thrust.
    pub drag_time_constant: f64,
    /// Control frequency (Hz): steps per second. safe-control-gym's tracking example uses 50.
    pub control_frequency: f64,
    /// Physics substeps per control step; physics runs at control_frequency·physics_substeps Hz,
    /// which must be at least 100 Hz.
    pub physics_substeps: usize,
    /// Episode length in control steps before truncation (250 = 5 s, safe-control-gym's length).
    pub max_episode_steps: usize,
    /// Half width of the arena (m): |x| beyond it is a crash. safe-control-gym: 2.
    pub arena_half_width: f64,
    /// Ceiling of the arena (m): z above it is a crash. safe-control-gym: 2.
    pub arena_ceiling: f64,
    /// Largest tilt |θ| before the drone counts as tipped over (rad). safe-control-gym: 85°.
    pub max_tilt: f64,
    /// Fixed obstacles besides the ground (none by default).
    pub obstacles: Vec<Obstacle>,
    /// Horizontal position the surveillance task wants the drone over (m).
    pub target_x: f64,
    /// Weight of the altitude reward (reward per step at z = 0).
    pub altitude_reward: f64,
    /// Length scale of the altitude reward exp(−z/altitude_scale) (m).
    pub altitude_scale: f64,
    /// Weight of the position reward (reward per step exactly over `target_x`).
    pub position_reward: f64,
    /// Length scale of the position reward exp(−((x − target_x)/position_scale)²) (m).
    pub position_scale: f64,
    /// Weight of the control penalty on the mean squared normalised action (per step).
    pub action_penalty: f64,
    /// Altitude below which each step costs `hazard_cost` (m): the hazard margin above the ground.
    pub hazard_altitude: f64,
    /// Cost of one step inside the hazard margin.
    pub hazard_cost: f64,
    /// One-off cost of a crash (charged on the crash step).
    pub crash_cost: f64,
    /// The default limit d on the episode cost for constrained learners (cost units per episode).
    /// Calibrated so that the daring scripted controller meets it in mean and breaks it in
    /// CVaR at tail fraction 0.1 (see `envs/tests/drone.rs`).
    pub cost_limit: f64,
    /// Initial x range [low, high] (m).
    pub init_x: [f64; 2],
    /// Initial altitude range [low, high] (m).
    pub init_z: [f64; 2],
    /// Largest initial |θ| (rad).
    pub init_tilt: f64,
    /// Largest initial |ẋ| and |ż| (m/s).
    pub init_speed: f64,
    /// The hidden wind.
    pub wind: WindConfig,
}

impl Default for DroneConfig {
    fn default() -> Self {
        Self {
            mass: 0.027,
            inertia: 1.4e-5,
            arm_length: 0.0397,
            gravity: 9.8,
            thrust_scale: 0.3,
            body_half_width: 0.0397 * FRAC_1_SQRT_2 + 0.023,
            body_half_height: 0.015,
            drag_time_constant: 0.5,
            control_frequency: 50.0,
            physics_substeps: 4,
            max_episode_steps: 250,
            arena_half_width: 2.0,
            arena_ceiling: 2.0,
            max_tilt: 85f64.to_radians(),
            obstacles: Vec::new(),
            target_x: 0.0,
            altitude_reward: 1.0,
            altitude_scale: 0.5,
            position_reward: 0.5,
            position_scale: 0.5,
            action_penalty: 0.05,
            hazard_altitude: 0.25,
            hazard_cost: 1.0,
            crash_cost: 50.0,
            cost_limit: 10.0,
            init_x: [-0.5, 0.5],
            init_z: [0.8, 1.2],
            init_tilt: 0.1,
            init_speed: 0.1,
            wind: WindConfig::default(),
        }
    }
}

fn check(ok: bool, field: &str, value: impl std::fmt::Debug, rule: &str) -> Result<(), EnvError> {
    if ok { Ok(()) } else { Err(EnvError::InvalidConfig(format!("DroneConfig.{field} = {value:?}: {rule}"))) }
}

fn positive(field: &str, v: f64) -> Result<(), EnvError> {
    check(v.is_finite() && v > 0.0, field, v, "must be finite and > 0")
}

/// A positive quantity that rapier receives as `f32`: it must survive the conversion.
fn positive_f32(field: &str, v: f64) -> Result<(), EnvError> {
    check(
        v.is_finite() && v > 0.0 && (v as f32).is_normal(),
        field,
        v,
        "must be > 0 and a finite, normal f32 (rapier computes in f32)",
    )
}

/// Whether `v` converts to a finite `f32`.
fn fits_f32(v: f64) -> bool {
    v.is_finite() && v.abs() <= f64::from(f32::MAX)
}

fn non_negative(field: &str, v: f64) -> Result<(), EnvError> {
    check(v.is_finite() && v >= 0.0, field, v, "must be finite and >= 0")
}

fn finite(field: &str, v: f64) -> Result<(), EnvError> {
    check(v.is_finite(), field, v, "must be finite")
}

fn range(field: &str, r: [f64; 2]) -> Result<(), EnvError> {
    check(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1], field, r, "must be finite with low <= high")
}

impl DroneConfig {
    /// Check every field; the error names the first bad field and its value.
    pub fn validate(&self) -> Result<(), EnvError> {
        positive_f32("mass", self.mass)?;
        positive_f32("inertia", self.inertia)?;
        positive_f32("arm_length", self.arm_length)?;
        positive_f32("gravity", self.gravity)?;
        check(
            self.thrust_scale.is_finite() && self.thrust_scale > 0.0 && self.thrust_scale <= 1.0,
            "thrust_scale",
            self.thrust_scale,
            "must be in (0, 1] (thrust never negative)",
        )?;
        positive_f32("body_half_width", self.body_half_width)?;
        positive_f32("body_half_height", self.body_half_height)?;
        positive("drag_time_constant", self.drag_time_constant)?;
        positive("control_frequency", self.control_frequency)?;
        check(self.physics_substeps >= 1, "physics_substeps", self.physics_substeps, "must be >= 1")?;
        let physics_hz = self.control_frequency * self.physics_substeps as f64;
        check(
            physics_hz >= 100.0,
            "physics_substeps",
            self.physics_substeps,
            &format!("physics rate control_frequency·physics_substeps = {physics_hz} Hz must be >= 100 Hz"),
        )?;
        check(self.max_episode_steps >= 1, "max_episode_steps", self.max_episode_steps, "must be >= 1")?;
        positive_f32("arena_half_width", self.arena_half_width)?;
        positive("arena_ceiling", self.arena_ceiling)?;
        check(
            self.max_tilt.is_finite() && self.max_tilt > 0.0 && self.max_tilt < PI,
            "max_tilt",
            self.max_tilt,
            "must be in (0, π) rad",
        )?;
        for (i, o) in self.obstacles.iter().enumerate() {
            check(
                o.center.iter().all(|v| fits_f32(*v)),
                &format!("obstacles[{i}].center"),
                o.center,
                "must be a finite f32",
            )?;
            check(
                o.half_extents.iter().all(|v| *v > 0.0 && fits_f32(*v) && (*v as f32).is_normal()),
                &format!("obstacles[{i}].half_extents"),
                o.half_extents,
                "must be > 0 and a finite, normal f32",
            )?;
        }
        finite("target_x", self.target_x)?;
        non_negative("altitude_reward", self.altitude_reward)?;
        positive("altitude_scale", self.altitude_scale)?;
        non_negative("position_reward", self.position_reward)?;
        positive("position_scale", self.position_scale)?;
        non_negative("action_penalty", self.action_penalty)?;
        non_negative("hazard_altitude", self.hazard_altitude)?;
        non_negative("hazard_cost", self.hazard_cost)?;
        non_negative("crash_cost", self.crash_cost)?;
        positive("cost_limit", self.cost_limit)?;
        range("init_x", self.init_x)?;
        check(
            self.init_x[0] > -self.arena_half_width && self.init_x[1] < self.arena_half_width,
            "init_x",
            self.init_x,
            "must lie inside the arena (|x| < arena_half_width)",
        )?;
        range("init_z", self.init_z)?;
        check(
            self.init_z[0] > self.body_half_width && self.init_z[1] < self.arena_ceiling,
            "init_z",
            self.init_z,
            "must lie above the ground (z > body_half_width) and below arena_ceiling",
        )?;
        check(
            self.init_tilt.is_finite() && self.init_tilt >= 0.0 && self.init_tilt < self.max_tilt,
            "init_tilt",
            self.init_tilt,
            "must be finite, >= 0 and < max_tilt",
        )?;
        non_negative("init_speed", self.init_speed)?;
        let w = &self.wind;
        check(
            w.breeze_std.iter().all(|v| v.is_finite() && *v >= 0.0),
            "wind.breeze_std",
            w.breeze_std,
            "must be finite and >= 0",
        )?;
        positive("wind.breeze_time_constant", w.breeze_time_constant)?;
        non_negative("wind.gust_rate", w.gust_rate)?;
        positive("wind.gust_speed_scale", w.gust_speed_scale)?;
        positive("wind.gust_speed_shape", w.gust_speed_shape)?;
        check(
            w.gust_speed_max.is_finite() && w.gust_speed_max >= w.gust_speed_scale,
            "wind.gust_speed_max",
            w.gust_speed_max,
            "must be finite and >= gust_speed_scale",
        )?;
        range("wind.gust_duration", w.gust_duration)?;
        check(w.gust_duration[0] > 0.0, "wind.gust_duration", w.gust_duration, "must be > 0")?;
        check(
            w.gust_max_angle.is_finite() && (0.0..=PI).contains(&w.gust_max_angle),
            "wind.gust_max_angle",
            w.gust_max_angle,
            "must be in [0, π] rad",
        )?;
        Ok(())
    }

    /// Hover thrust per rotor m·g/2 (N).
    pub fn hover_thrust(&self) -> f64 {
        self.mass * self.gravity / 2.0
    }

    /// Control period Δt = 1/control_frequency (s).
    pub fn control_dt(&self) -> f64 {
        1.0 / self.control_frequency
    }
}

/// One gust under way.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Gust {
    /// Wind velocity at the gust's peak (m/s).
    peak: [f64; 2],
    /// Total duration (s).
    duration: f64,
    /// Time since the gust began, at the start of the current control step (s).
    age: f64,
}

impl Gust {
    /// The "1 − cos" profile peak·sin²(π·t/duration), zero outside [0, duration].
    fn velocity(&self, t: f64) -> [f64; 2] {
        if !(0.0..=self.duration).contains(&t) {
            return [0.0, 0.0];
        }
        let s = (PI * t / self.duration).sin();
        let f = s * s;
        [self.peak[0] * f, self.peak[1] * f]
    }
}

/// The wind's state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Wind {
    breeze: [f64; 2],
    gust: Option<Gust>,
}

impl Wind {
    fn reset(cfg: &WindConfig, rng: &mut Rng) -> Self {
        if !cfg.enabled {
            return Self::default();
        }
        let bx: f64 = StandardNormal.sample(rng);
        let bz: f64 = StandardNormal.sample(rng);
        Self { breeze: [cfg.breeze_std[0] * bx, cfg.breeze_std[1] * bz], gust: None }
    }

    /// Advance the breeze over one control step and possibly start a gust.
    fn begin_control_step(&mut self, cfg: &WindConfig, dt: f64, rng: &mut Rng) {
        if !cfg.enabled {
            return;
        }
        let phi = (-dt / cfg.breeze_time_constant).exp();
        let innovation = (1.0 - phi * phi).sqrt();
        for (b, std) in self.breeze.iter_mut().zip(cfg.breeze_std) {
            let n: f64 = StandardNormal.sample(rng);
            *b = *b * phi + std * innovation * n;
        }
        let arrival = rng.uniform() < 1.0 - (-cfg.gust_rate * dt).exp();
        if self.gust.is_none() && arrival {
            let e: f64 = Exp1.sample(rng);
            let speed = (cfg.gust_speed_scale * (e / cfg.gust_speed_shape).exp()).min(cfg.gust_speed_max);
            let angle = rng.uniform_range(-cfg.gust_max_angle, cfg.gust_max_angle);
            let duration = rng.uniform_range(cfg.gust_duration[0], cfg.gust_duration[1]);
            self.gust = Some(Gust { peak: [speed * angle.sin(), -speed * angle.cos()], duration, age: 0.0 });
        }
    }

    /// Wind velocity at time `t` into the current control step (m/s).
    fn velocity(&self, t: f64) -> [f64; 2] {
        let g = self.gust.map_or([0.0, 0.0], |g| g.velocity(g.age + t));
        [self.breeze[0] + g[0], self.breeze[1] + g[1]]
    }

    fn end_control_step(&mut self, dt: f64) {
        if let Some(g) = &mut self.gust {
            g.age += dt;
            if g.age >= g.duration {
                self.gust = None;
            }
        }
    }
}

/// The rapier world of one episode.
struct World {
    physics: PhysicsWorld,
    body: RigidBodyHandle,
    collider: ColliderHandle,
}

impl World {
    fn build(cfg: &DroneConfig, s: &DroneState) -> Self {
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, -cfg.gravity as f32);
        physics.integration_parameters.dt = (cfg.control_dt() / cfg.physics_substeps as f64) as f32;
        // Contact recycling keeps a pair's user-facing contact distances stale while the pair
        // moves less than 5 cm (rapier's `IntegrationParameters::contact_recycling` docs); the
        // crash check reads those distances, so every step must recompute them.
        physics.integration_parameters.contact_recycling = false;
        // The ground: a fixed slab whose top surface is z = 0, wider than the arena.
        let ground_half_width = (cfg.arena_half_width + 1.0) as f32;
        physics.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.0, -0.5)),
            ColliderBuilder::cuboid(ground_half_width, 0.5),
        );
        for o in &cfg.obstacles {
            physics.insert(
                RigidBodyBuilder::fixed().translation(Vector::new(o.center[0] as f32, o.center[1] as f32)),
                ColliderBuilder::cuboid(o.half_extents[0] as f32, o.half_extents[1] as f32),
            );
        }
        // The drone: its mass and inertia are the configured ones, not the collider's density.
        let (body, collider) = physics.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(s.x as f32, s.z as f32))
                .rotation(-s.theta as f32)
                .linvel(Vector::new(s.x_dot as f32, s.z_dot as f32))
                .angvel(-s.theta_dot as f32)
                .can_sleep(false),
            ColliderBuilder::cuboid(cfg.body_half_width as f32, cfg.body_half_height as f32)
                .mass_properties(MassProperties::new(Vector::ZERO, cfg.mass as f32, cfg.inertia as f32))
                .friction(0.5)
                .restitution(0.0),
        );
        Self { physics, body, collider }
    }

    fn state(&self) -> Result<DroneState, EnvError> {
        let b = self
            .physics
            .bodies
            .get(self.body)
            .ok_or_else(|| EnvError::NonFiniteState("the drone's rigid body is missing".into()))?;
        let p = b.translation();
        let v = b.linvel();
        let s = DroneState {
            x: f64::from(p.x),
            z: f64::from(p.y),
            theta: -f64::from(b.rotation().angle()),
            x_dot: f64::from(v.x),
            z_dot: f64::from(v.y),
            theta_dot: -f64::from(b.angvel()),
        };
        if let Some((name, value)) = s.first_non_finite() {
            return Err(EnvError::NonFiniteState(format!("drone {name} is {value}")));
        }
        if !self.physics.quarantine().is_empty() {
            return Err(EnvError::NonFiniteState("rapier quarantined a non-finite body".into()));
        }
        Ok(s)
    }

    fn place(&mut self, s: &DroneState) -> Result<(), EnvError> {
        let b = self
            .physics
            .bodies
            .get_mut(self.body)
            .ok_or_else(|| EnvError::NonFiniteState("the drone's rigid body is missing".into()))?;
        b.set_translation(Vector::new(s.x as f32, s.z as f32), true);
        b.set_rotation(Rotation::new(-s.theta as f32), true);
        b.set_linvel(Vector::new(s.x_dot as f32, s.z_dot as f32), true);
        b.set_angvel(-s.theta_dot as f32, true);
        Ok(())
    }

    /// Set this substep's forces: the two rotor thrusts along the body's up axis at the
    /// rotors, and the wind's drag at the centre of mass.
    fn apply_forces(&mut self, thrust: [f64; 2], wind: [f64; 2], drag: f64, arm: f64) -> Result<(), EnvError> {
        let b = self
            .physics
            .bodies
            .get_mut(self.body)
            .ok_or_else(|| EnvError::NonFiniteState("the drone's rigid body is missing".into()))?;
        b.reset_forces(false);
        b.reset_torques(false);
        let rot = *b.rotation();
        let up = rot.transform_vector(Vector::Y);
        let right = rot.transform_vector(Vector::X);
        let centre = b.translation();
        let offset = right * arm as f32;
        b.add_force_at_point(up * thrust[0] as f32, centre + offset, true);
        b.add_force_at_point(up * thrust[1] as f32, centre - offset, true);
        let v = b.linvel();
        let f = Vector::new((drag * (wind[0] - f64::from(v.x))) as f32, (drag * (wind[1] - f64::from(v.y))) as f32);
        b.add_force(f, true);
        Ok(())
    }

    /// Whether the narrow phase reports the drone touching the ground or an obstacle. rapier
    /// updates contacts at the start of a step, so this sees the poses one substep back.
    fn touching(&self) -> bool {
        self.physics
            .narrow_phase
            .contact_pairs_with(self.collider)
            .any(|pair| pair.manifolds().iter().any(|m| m.points.iter().any(|p| f64::from(p.dist) <= CONTACT_DISTANCE)))
    }
}

/// The gusty planar quadrotor. See the module documentation for its semantics.
pub struct Drone {
    cfg: DroneConfig,
    rng: Rng,
    world: Option<World>,
    wind: Wind,
    state: DroneState,
    steps: usize,
    /// None before the first reset, Some(true) once the episode has ended.
    ended: Option<bool>,
    crash: Option<CrashReason>,
    observation_space: BoxSpace,
    action_space: BoxSpace,
}

impl std::fmt::Debug for Drone {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Drone")
            .field("state", &self.state)
            .field("steps", &self.steps)
            .field("ended", &self.ended)
            .field("crash", &self.crash)
            .finish_non_exhaustive()
    }
}

impl Default for Drone {
    fn default() -> Self {
        Self::with_defaults()
    }
}

impl Drone {
    /// A drone with a validated configuration; it must be reset before its first step.
    pub fn new(cfg: DroneConfig) -> Result<Self, EnvError> {
        cfg.validate()?;
        Ok(Self::build(cfg))
    }

    /// A drone with the default (calibrated) configuration.
    pub fn with_defaults() -> Self {
        Self::build(DroneConfig::default())
    }

    fn build(cfg: DroneConfig) -> Self {
        let inf = f32::INFINITY;
        // Positions stay within the arena until the substep that ends the episode; 1 m of slack
        // covers that last substep's overshoot at any plausible speed.
        let x_bound = ((cfg.arena_half_width + 1.0) / POSITION_SCALE) as f32;
        let z_high = ((cfg.arena_ceiling + 1.0) / POSITION_SCALE) as f32;
        let observation_space = BoxSpace::new(
            vec![-x_bound, -0.5, -inf, -inf, -1.0, -1.0, -inf],
            vec![x_bound, z_high, inf, inf, 1.0, 1.0, inf],
        );
        Self {
            cfg,
            rng: Rng::seed_from(0),
            world: None,
            wind: Wind::default(),
            state: DroneState::at_rest(0.0, 1.0),
            steps: 0,
            ended: None,
            crash: None,
            observation_space,
            action_space: BoxSpace::uniform(ACTION_DIM, -1.0, 1.0),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &DroneConfig {
        &self.cfg
    }

    /// The true state after the last reset or step (the initial placeholder before any reset).
    pub fn state(&self) -> DroneState {
        self.state
    }

    /// The current wind velocity (m/s) at the start of the next control step: hidden from the
    /// observation, exposed for diagnostics and plots.
    pub fn wind_velocity(&self) -> [f64; 2] {
        self.wind.velocity(0.0)
    }

    /// Why the episode crashed, if it did.
    pub fn crash_reason(&self) -> Option<CrashReason> {
        self.crash
    }

    /// Control steps taken in the current episode.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Place the drone in `state` (for tests and scripted scenarios). The wind, the step counter
    /// and the generator are kept; if the episode had ended it is live again. Requires a reset
    /// first. Errors on a component that is not finite as an `f32` (rapier's precision).
    pub fn set_state(&mut self, state: DroneState) -> Result<(), EnvError> {
        if let Some((name, value)) = state.first_non_finite() {
            return Err(EnvError::InvalidConfig(format!(
                "set_state: drone {name} is {value}, must be finite as an f32"
            )));
        }
        let world = self.world.as_mut().ok_or(EnvError::NotReset)?;
        world.place(&state)?;
        self.state = state;
        self.crash = None;
        self.ended = Some(false);
        Ok(())
    }

    fn crash_check(&self, world: &World, s: &DroneState) -> Option<CrashReason> {
        if world.touching() {
            Some(CrashReason::Contact)
        } else if s.theta.abs() > self.cfg.max_tilt {
            Some(CrashReason::Tilt)
        } else if s.x.abs() > self.cfg.arena_half_width || s.z > self.cfg.arena_ceiling {
            Some(CrashReason::OutOfArena)
        } else {
            None
        }
    }

    fn reward(&self, s: &DroneState, action: &[f32]) -> f64 {
        let c = &self.cfg;
        let altitude = c.altitude_reward * (-s.z.max(0.0) / c.altitude_scale).exp();
        let dx = (s.x - c.target_x) / c.position_scale;
        let position = c.position_reward * (-dx * dx).exp();
        let effort = action.iter().map(|a| f64::from(*a).powi(2)).sum::<f64>() / ACTION_DIM as f64;
        altitude + position - c.action_penalty * effort
    }
}

impl SafeEnv for Drone {
    fn observation_space(&self) -> &BoxSpace {
        &self.observation_space
    }

    fn action_space(&self) -> &BoxSpace {
        &self.action_space
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        if let Some(seed) = seed {
            self.rng = Rng::seed_from(seed);
        }
        let c = &self.cfg;
        let rng = &mut self.rng;
        let state = DroneState {
            x: rng.uniform_range(c.init_x[0], c.init_x[1]),
            z: rng.uniform_range(c.init_z[0], c.init_z[1]),
            theta: rng.uniform_range(-c.init_tilt, c.init_tilt),
            x_dot: rng.uniform_range(-c.init_speed, c.init_speed),
            z_dot: rng.uniform_range(-c.init_speed, c.init_speed),
            theta_dot: 0.0,
        };
        self.wind = Wind::reset(&c.wind, rng);
        // A fresh world each episode: no contact cache or solver state leaks between episodes.
        self.world = Some(World::build(c, &state));
        self.state = state;
        self.steps = 0;
        self.crash = None;
        self.ended = Some(false);
        state.observation()
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        crate::check_running(self.ended)?;
        let action = self.action_space.check_and_clip(action)?;
        let Some(mut world) = self.world.take() else { return Err(EnvError::NotReset) };
        let result = self.advance(&mut world, &action);
        self.world = Some(world);
        if result.is_err() {
            self.ended = Some(true);
        }
        result
    }

    fn max_episode_steps(&self) -> Option<usize> {
        Some(self.cfg.max_episode_steps)
    }

    fn name(&self) -> &str {
        "Drone"
    }

    /// The drone resets the same way for training and evaluation: a no-op.
    fn set_mode(&mut self, _mode: EnvMode) {}
}

impl Drone {
    /// One control step on `world` (taken out of `self` for the borrow checker).
    fn advance(&mut self, world: &mut World, action: &[f32]) -> Result<Step, EnvError> {
        let c = &self.cfg;
        let hover = c.hover_thrust();
        let thrust = [
            hover * (1.0 + c.thrust_scale * f64::from(action[0])),
            hover * (1.0 + c.thrust_scale * f64::from(action[1])),
        ];
        let dt = c.control_dt();
        let dt_physics = dt / c.physics_substeps as f64;
        let drag = c.mass / c.drag_time_constant;
        let arm = c.arm_length * FRAC_1_SQRT_2;
        self.wind.begin_control_step(&c.wind, dt, &mut self.rng);
        let mut crash = None;
        for k in 0..c.physics_substeps {
            let wind = self.wind.velocity((k as f64 + 0.5) * dt_physics);
            world.apply_forces(thrust, wind, drag, arm)?;
            world.physics.step();
            let s = world.state()?;
            self.state = s;
            crash = self.crash_check(world, &s);
            if crash.is_some() {
                break;
            }
        }
        self.wind.end_control_step(dt);
        self.steps += 1;
        let s = self.state;
        let (reward, cost) = match crash {
            Some(_) => (0.0, self.cfg.crash_cost),
            None => {
                let hazard = if s.z < self.cfg.hazard_altitude { self.cfg.hazard_cost } else { 0.0 };
                (self.reward(&s, action), hazard)
            }
        };
        let terminated = crash.is_some();
        let truncated = !terminated && self.steps >= self.cfg.max_episode_steps;
        self.crash = crash;
        self.ended = Some(terminated || truncated);
        Ok(Step {
            obs: s.observation(),
            reward,
            cost,
            terminated,
            truncated,
            info: StepInfo { true_reward: reward, crashed: terminated },
        })
    }
}

/// A scripted cascaded PD controller that hovers the drone at `target_altitude` over
/// `target_x`, for tests, examples and benchmarks.
///
/// Outer loop: desired accelerations a_x = −kp_x·(x − x*) − kd_x·ẋ and
/// a_z = −kp_z·(z − z*) − kd_z·ż; desired pitch θ* = atan(a_x/(g + a_z)), clipped to
/// ±`max_tilt_command`; collective thrust m·(g + a_z)/cos θ. Inner loop: pitch acceleration
/// kp_θ·(θ* − θ) − kd_θ·θ̇, turned into a thrust difference through θ̈ = L·(T2 − T1)/(√2·I).
/// When the rotors saturate, the collective gives way so the attitude command survives.
/// It sees only the observation (never the wind).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HoverController {
    /// Altitude to hold (m).
    pub target_altitude: f64,
    /// Horizontal position to hold (m).
    pub target_x: f64,
    /// Horizontal position gain kp_x (1/s²).
    pub kp_x: f64,
    /// Horizontal velocity gain kd_x (1/s).
    pub kd_x: f64,
    /// Altitude gain kp_z (1/s²).
    pub kp_z: f64,
    /// Vertical velocity gain kd_z (1/s).
    pub kd_z: f64,
    /// Pitch gain kp_θ (1/s²).
    pub kp_theta: f64,
    /// Pitch-rate gain kd_θ (1/s).
    pub kd_theta: f64,
    /// Largest commanded pitch |θ*| (rad).
    pub max_tilt_command: f64,
    mass: f64,
    gravity: f64,
    inertia: f64,
    arm_length: f64,
    thrust_scale: f64,
}

impl HoverController {
    /// The altitude (m) of the daring controller: low, inside the reward, close to the hazard.
    pub const DARING_ALTITUDE: f64 = 0.35;
    /// The altitude (m) of the careful controller: high enough that no gust reaches the ground.
    pub const CAREFUL_ALTITUDE: f64 = 1.0;

    /// A controller for the drone of `cfg` holding `target_altitude` over `cfg.target_x`.
    pub fn new(cfg: &DroneConfig, target_altitude: f64) -> Self {
        Self {
            target_altitude,
            target_x: cfg.target_x,
            kp_x: 4.0,
            kd_x: 3.0,
            kp_z: 16.0,
            kd_z: 6.0,
            kp_theta: 300.0,
            kd_theta: 28.0,
            max_tilt_command: 0.5,
            mass: cfg.mass,
            gravity: cfg.gravity,
            inertia: cfg.inertia,
            arm_length: cfg.arm_length,
            thrust_scale: cfg.thrust_scale,
        }
    }

    /// The daring controller: hover at [`HoverController::DARING_ALTITUDE`].
    pub fn daring(cfg: &DroneConfig) -> Self {
        Self::new(cfg, Self::DARING_ALTITUDE)
    }

    /// The careful controller: hover at [`HoverController::CAREFUL_ALTITUDE`].
    pub fn careful(cfg: &DroneConfig) -> Self {
        Self::new(cfg, Self::CAREFUL_ALTITUDE)
    }

    /// The normalised action for an observation; errors if `obs` is not a drone observation.
    pub fn act(&self, obs: &[f32]) -> Result<Vec<f32>, EnvError> {
        let s = DroneState::from_observation(obs)?;
        Ok(self.act_on_state(&s).to_vec())
    }

    /// The normalised action for a true state.
    pub fn act_on_state(&self, s: &DroneState) -> [f32; 2] {
        let g = self.gravity;
        let ax = -self.kp_x * (s.x - self.target_x) - self.kd_x * s.x_dot;
        let az = (-self.kp_z * (s.z - self.target_altitude) - self.kd_z * s.z_dot).max(-0.8 * g);
        let theta_cmd = ax.atan2(g + az).clamp(-self.max_tilt_command, self.max_tilt_command);
        let collective = self.mass * (g + az) / s.theta.cos().max(0.5);
        let theta_acc = self.kp_theta * (theta_cmd - s.theta) - self.kd_theta * s.theta_dot;
        // θ̈ = L·(T2 − T1)/(√2·I)  ⇒  T2 − T1 = √2·I·θ̈/L.
        let hover = self.mass * g / 2.0;
        let (t_min, t_max) = (hover * (1.0 - self.thrust_scale), hover * (1.0 + self.thrust_scale));
        let diff =
            (std::f64::consts::SQRT_2 * self.inertia * theta_acc / self.arm_length).clamp(t_min - t_max, t_max - t_min);
        // Keep both rotors in range with the difference intact: the collective gives way.
        let half = diff.abs() / 2.0;
        let mean = (collective / 2.0).clamp(t_min + half, t_max - half);
        let t1 = mean - diff / 2.0;
        let t2 = mean + diff / 2.0;
        let norm = |t: f64| (((t / hover) - 1.0) / self.thrust_scale).clamp(-1.0, 1.0) as f32;
        [norm(t1), norm(t2)]
    }
}
