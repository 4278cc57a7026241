//! The drone's configuration ([`DroneConfig`], [`Obstacle`]) and its validation.

use super::wind::WindConfig;
use crate::EnvError;
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_1_SQRT_2, PI};

/// The most physics substeps per control step a [`DroneConfig`] may ask for (the default is 4;
/// 10^15 would make one control step run for days).
pub const MAX_PHYSICS_SUBSTEPS: usize = 1000;

/// A fixed rectangular obstacle (an axis-aligned box collider); touching it is a crash.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// Centre (x, z) of the box (m).
    pub center: [f64; 2],
    /// Half extents (half width, half height) of the box (m).
    pub half_extents: [f64; 2],
}

/// Configuration of the [`Drone`](super::Drone). Every field has a unit; the defaults are safe-control-gym's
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
    /// The true dynamics relative to the nominal ones above (all 1: the nominal drone): a
    /// shifted drone for robustness evaluations, such as a heavier one (`mass = 1.2`).
    pub dynamics: DynamicsFactors,
    /// Domain randomisation: each episode's dynamics factors drawn from ranges (off by default).
    pub randomization: Option<DynamicsRandomization>,
}

/// Multipliers of the drone's true dynamics relative to its nominal configuration. The rotors'
/// thrust and the hover controller keep the nominal values, so a factor other than 1 is a
/// mismatch between the drone and its model, as sim-to-real transfer meets it.
///
/// ```
/// use tailsafe_envs::drone::{DroneConfig, DynamicsFactors};
/// let heavy = DroneConfig { dynamics: DynamicsFactors { mass: 1.2, ..DynamicsFactors::default() }, ..DroneConfig::default() };
/// assert!(heavy.validate().is_ok());
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicsFactors {
    /// True mass (and pitch inertia: a uniformly heavier body) over `mass`; thrust stays
    /// (1 + thrust_scale·a)·m·g/2 with the nominal m, so above 1 the hover action sinks.
    pub mass: f64,
    /// True rotor thrust over the nominal (1 + thrust_scale·a)·m·g/2 (weaker or stronger motors).
    pub thrust: f64,
    /// True drag coefficient over the nominal m/τ_drag.
    pub drag: f64,
    /// True gust arrival rate over `wind.gust_rate`.
    pub gust_rate: f64,
    /// True gust strength: the Pareto law's scale `wind.gust_speed_scale` and its cap
    /// `wind.gust_speed_max` are both multiplied by it.
    pub gust_strength: f64,
}

impl Default for DynamicsFactors {
    fn default() -> Self {
        Self { mass: 1.0, thrust: 1.0, drag: 1.0, gust_rate: 1.0, gust_strength: 1.0 }
    }
}

impl DynamicsFactors {
    /// The factors as (name, value), in the order of the fields.
    pub fn named(&self) -> [(&'static str, f64); 5] {
        [
            ("mass", self.mass),
            ("thrust", self.thrust),
            ("drag", self.drag),
            ("gust_rate", self.gust_rate),
            ("gust_strength", self.gust_strength),
        ]
    }

    /// The element-wise product of two sets of factors.
    pub fn times(&self, other: &DynamicsFactors) -> DynamicsFactors {
        DynamicsFactors {
            mass: self.mass * other.mass,
            thrust: self.thrust * other.thrust,
            drag: self.drag * other.drag,
            gust_rate: self.gust_rate * other.gust_rate,
            gust_strength: self.gust_strength * other.gust_strength,
        }
    }
}

/// Domain randomisation of the drone (Tobin et al. 2017; Peng et al. 2018): at every training
/// reset each factor is drawn uniformly from its range [low, high] and multiplies
/// [`DroneConfig::dynamics`]. The draws come from the environment's own generator, after the
/// initial state and the breeze, in the order mass, thrust, drag, gust_rate, gust_strength, so
/// a seed still fixes the episode. Evaluation resets ([`crate::EnvMode::Test`]) keep the
/// configured dynamics unless `in_evaluation` is set: a randomised policy is judged on the drone
/// it will fly. With `samples = K` the episodes fly one of K drones drawn once instead
/// (one index draw per reset instead of five factor draws).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicsRandomization {
    /// Range of the mass factor. Default [1, 1] (not randomised).
    pub mass: [f64; 2],
    /// Range of the thrust factor. Default [1, 1].
    pub thrust: [f64; 2],
    /// Range of the drag factor. Default [1, 1].
    pub drag: [f64; 2],
    /// Range of the gust-rate factor. Default [1, 1].
    pub gust_rate: [f64; 2],
    /// Range of the gust-strength factor. Default [1, 1].
    pub gust_strength: [f64; 2],
    /// Randomise evaluation resets too. Default false.
    pub in_evaluation: bool,
    /// K: draw K sets of factors once, from `samples_seed`, and let each training episode fly
    /// one of them, chosen uniformly by the environment's generator; every step reports its
    /// index in [`crate::StepInfo::dynamics`], so a robust constraint can judge the worst of the K
    /// (Iyengar 2005; Nilim & El Ghaoui 2005: the robust MDP over a finite uncertainty set).
    /// `None` (the default): fresh factors every episode.
    pub samples: Option<usize>,
    /// The seed of the K fixed samples (the same K drones in every environment and run).
    /// Default 0.
    pub samples_seed: u64,
}

impl Default for DynamicsRandomization {
    fn default() -> Self {
        Self {
            mass: [1.0, 1.0],
            thrust: [1.0, 1.0],
            drag: [1.0, 1.0],
            gust_rate: [1.0, 1.0],
            gust_strength: [1.0, 1.0],
            in_evaluation: false,
            samples: None,
            samples_seed: 0,
        }
    }
}

impl DynamicsRandomization {
    /// One set of factors drawn from the ranges with `rng`, in the order of [`Self::named`].
    pub fn draw(&self, rng: &mut crate::Rng) -> DynamicsFactors {
        let mut draw = |[lo, hi]: [f64; 2]| rng.uniform_range(lo, hi);
        DynamicsFactors {
            mass: draw(self.mass),
            thrust: draw(self.thrust),
            drag: draw(self.drag),
            gust_rate: draw(self.gust_rate),
            gust_strength: draw(self.gust_strength),
        }
    }

    /// The K fixed samples of `samples` (empty without), drawn from `samples_seed`.
    pub fn fixed_samples(&self) -> Vec<DynamicsFactors> {
        let mut rng = crate::Rng::seed_from(self.samples_seed);
        (0..self.samples.unwrap_or(0)).map(|_| self.draw(&mut rng)).collect()
    }

    /// The ranges as (name, range), in the order of the draws.
    pub fn named(&self) -> [(&'static str, [f64; 2]); 5] {
        [
            ("mass", self.mass),
            ("thrust", self.thrust),
            ("drag", self.drag),
            ("gust_rate", self.gust_rate),
            ("gust_strength", self.gust_strength),
        ]
    }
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
            dynamics: DynamicsFactors::default(),
            randomization: None,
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
pub(super) fn fits_f32(v: f64) -> bool {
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
        check(
            (1..=MAX_PHYSICS_SUBSTEPS).contains(&self.physics_substeps),
            "physics_substeps",
            self.physics_substeps,
            &format!("must be in 1..={MAX_PHYSICS_SUBSTEPS} (each control step runs that many physics steps)"),
        )?;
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
        for (name, f) in self.dynamics.named() {
            check(f.is_finite() && f > 0.0, &format!("dynamics.{name}"), f, "must be finite and > 0")?;
        }
        if let Some(r) = &self.randomization {
            for (name, [lo, hi]) in r.named() {
                check(
                    lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi,
                    &format!("randomization.{name}"),
                    [lo, hi],
                    "must be finite with 0 < low <= high",
                )?;
            }
        }
        if let Some(r) = &self.randomization
            && r.samples.is_some_and(|k| !(1..=10_000).contains(&k))
        {
            check(false, "randomization.samples", r.samples, "must be in 1..=10000")?;
        }
        // The extreme true mass must survive rapier's f32.
        let heaviest = self.randomization.as_ref().map_or(1.0, |r| r.mass[1]) * self.dynamics.mass;
        positive_f32("dynamics.mass × randomization.mass", self.mass * heaviest)?;
        positive_f32("dynamics.mass × randomization.mass", self.inertia * heaviest)?;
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
