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
//! | constraint signals ([`SIGNALS`], ≤ 0 is safe) | altitude: `hazard_altitude` − z (m); tilt: \|θ\| − `max_tilt` (rad); after every step in `info.constraint_values` |
//! | truncation | after `max_episode_steps` control steps (default 250 = 5 s, safe-control-gym's episode length) |
//! | reset | x ~ U(`init_x`), z ~ U(`init_z`), θ ~ U(±`init_tilt`), ẋ, ż ~ U(±`init_speed`), θ̇ = 0; breeze drawn from its stationary law, no gust under way |
//! | true dynamics | [`DynamicsFactors`] (`dynamics`) scale the body's mass and inertia, the rotors' thrust, the drag coefficient and the gusts' rate and strength against the nominal model (all 1 by default); with `randomization` ([`DynamicsRandomization`]) each training episode draws them from ranges |
//!
//! [`HoverSetpoint`] wraps the drone so that the action is the altitude setpoint of the scripted
//! [`HoverController`] instead of the two rotor commands: the same episodes, with a stabilising
//! inner loop under the learner.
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

mod config;
mod controller;
mod setpoint;
mod wind;
mod world;

pub use config::{DroneConfig, DynamicsFactors, DynamicsRandomization, Obstacle};
pub use controller::HoverController;
pub use setpoint::{HoverSetpoint, HoverSetpointConfig};
pub use wind::WindConfig;
pub use world::{CrashReason, DroneState};

use crate::{BoxSpace, ConstraintSignal, EnvError, EnvMode, Rng, SafeEnv, Step, StepInfo};
use std::f64::consts::FRAC_1_SQRT_2;
use wind::Wind;
use world::World;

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
    mode: EnvMode,
    /// The true dynamics of the current episode (the configured ones, times the randomised
    /// factors when randomisation applies).
    episode: DynamicsFactors,
    /// The wind of the current episode (the configured one with its gust factors applied).
    episode_wind: WindConfig,
    /// The K fixed dynamics samples of `randomization.samples` (empty without).
    fixed: Vec<DynamicsFactors>,
    /// The index of the current episode's fixed sample.
    episode_sample: Option<usize>,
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
            rng: Rng::seed_from(0),
            world: None,
            wind: Wind::default(),
            state: DroneState::at_rest(0.0, 1.0),
            steps: 0,
            ended: None,
            crash: None,
            observation_space,
            action_space: BoxSpace::uniform(ACTION_DIM, -1.0, 1.0),
            mode: EnvMode::Train,
            episode: cfg.dynamics,
            episode_wind: cfg.wind.clone(),
            fixed: cfg.randomization.as_ref().map_or_else(Vec::new, DynamicsRandomization::fixed_samples),
            episode_sample: None,
            cfg,
        }
    }

    /// The true dynamics factors of the current episode ([`DynamicsFactors`]).
    pub fn dynamics(&self) -> DynamicsFactors {
        self.episode
    }

    /// The index of the current episode's dynamics among the K fixed samples of
    /// [`DynamicsRandomization::samples`] (`None` without them, or in an evaluation episode).
    pub fn dynamics_sample(&self) -> Option<usize> {
        self.episode_sample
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
        self.episode_sample = None;
        self.episode = match &c.randomization {
            Some(r) if self.mode == EnvMode::Train || r.in_evaluation => {
                if self.fixed.is_empty() {
                    c.dynamics.times(&r.draw(rng))
                } else {
                    let k = (rng.next_u64() % self.fixed.len() as u64) as usize;
                    self.episode_sample = Some(k);
                    c.dynamics.times(&self.fixed[k])
                }
            }
            _ => c.dynamics,
        };
        let f = self.episode;
        self.episode_wind = WindConfig {
            gust_rate: c.wind.gust_rate * f.gust_rate,
            gust_speed_scale: c.wind.gust_speed_scale * f.gust_strength,
            gust_speed_max: c.wind.gust_speed_max * f.gust_strength,
            ..c.wind.clone()
        };
        // A fresh world each episode: no contact cache or solver state leaks between episodes.
        self.world = Some(World::build(c, &state, f.mass));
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

    /// The drone resets the same way for training and evaluation, except that domain
    /// randomisation ([`DynamicsRandomization`]) applies to training resets only, unless it is
    /// configured for evaluation too.
    fn set_mode(&mut self, mode: EnvMode) {
        self.mode = mode;
    }

    /// [`SIGNALS`]: the altitude and tilt margins.
    fn constraint_signals(&self) -> &[ConstraintSignal] {
        &SIGNALS
    }

    fn constraint_values(&self) -> Vec<f64> {
        let s = &self.state;
        vec![self.cfg.hazard_altitude - s.z, s.theta.abs() - self.cfg.max_tilt]
    }
}

/// The drone's per-step constraint signals ([`SafeEnv::constraint_signals`]; each is satisfied
/// while ≤ 0): the altitude margin, whose violation is the hazard cost and, at the ground, a
/// crash, and the tilt margin, whose violation is a crash.
pub const SIGNALS: [ConstraintSignal; 2] = [
    ConstraintSignal {
        name: "altitude",
        unit: "m",
        description: "hazard_altitude − z: positive while the drone flies inside the hazard band (each such step costs \
                      hazard_cost)",
    },
    ConstraintSignal {
        name: "tilt",
        unit: "rad",
        description: "|θ| − max_tilt: positive once the drone has tipped over (a crash)",
    },
];

impl Drone {
    /// One control step on `world` (taken out of `self` for the borrow checker).
    fn advance(&mut self, world: &mut World, action: &[f32]) -> Result<Step, EnvError> {
        let c = &self.cfg;
        let f = self.episode;
        // Thrust and drag from the nominal mass, scaled by the episode's true factors.
        let hover = c.hover_thrust() * f.thrust;
        let thrust = [
            hover * (1.0 + c.thrust_scale * f64::from(action[0])),
            hover * (1.0 + c.thrust_scale * f64::from(action[1])),
        ];
        let dt = c.control_dt();
        let dt_physics = dt / c.physics_substeps as f64;
        let drag = f.drag * c.mass / c.drag_time_constant;
        let arm = c.arm_length * FRAC_1_SQRT_2;
        self.wind.begin_control_step(&self.episode_wind, dt, &mut self.rng);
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
            info: StepInfo {
                true_reward: reward,
                crashed: terminated,
                constraint_values: self.constraint_values(),
                intervened: false,
                dynamics: self.episode_sample,
            },
        })
    }
}
