//! [`HoverSetpoint`]: the drone flown through its hover controller, the learner commanding the
//! altitude to hold.
//!
//! Learning rotor commands from scratch means learning attitude control, altitude control and
//! gust rejection from a few hundred episodes. Drone RL usually does not: the learner sits on
//! top of a stabilising low-level controller and commands its setpoints (the cascaded design of
//! the flight stacks; in RL, the residual and setpoint policies of Johannink et al. 2019,
//! "Residual Reinforcement Learning for Robot Control", ICRA, and Silver et al. 2018, "Residual
//! Policy Learning"). This wrapper gives the learner that interface on the same drone: the same
//! physics, wind, reward, cost, crashes and episode, with the action replaced.
//!
//! | | |
//! |---|---|
//! | action | a ∈ [−1, 1] (one component), clipped; the altitude setpoint z* = lo + (a + 1)/2·(hi − lo), `altitude` = [lo, hi] |
//! | each step | the [`HoverController`] at z* (over the drone's `target_x`) turns the *current* observation into rotor commands, and the drone steps with them |
//! | observation, reward, cost, termination | the wrapped drone's, unchanged (the reward's action penalty is on the rotor commands the controller sends) |
//!
//! The controller sees only the observation, as the learner does, so the composition is a
//! policy of the plain drone: its episodes can be compared with any other drone policy's, the
//! scripted hover frontier included (a constant a is exactly the hover controller at one
//! altitude). What the learner can add is a setpoint that depends on the state: climbing when
//! the drone is sinking, flying lower when it is steady.

use super::config::DroneConfig;
use super::controller::HoverController;
use super::world::DroneState;
use super::{ACTION_DIM, OBSERVATION_DIM};
use crate::{BoxSpace, EnvError, EnvMode, SafeEnv, Step};
use serde::{Deserialize, Serialize};

/// The setpoint interface of [`HoverSetpoint`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HoverSetpointConfig {
    /// [lo, hi], the altitudes (m) that the actions −1 and +1 command. Default [0.25, 1.25]: from
    /// the edge of the hazard band (`hazard_altitude` 0.25 m) to well above the reach of gusts.
    pub altitude: [f64; 2],
}

impl Default for HoverSetpointConfig {
    fn default() -> Self {
        Self { altitude: [0.25, 1.25] }
    }
}

impl HoverSetpointConfig {
    /// Check the values against the drone of `drone`; errors name the field and the value.
    pub fn validate(&self, drone: &DroneConfig) -> Result<(), EnvError> {
        let [lo, hi] = self.altitude;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi && hi < drone.arena_ceiling) {
            return Err(EnvError::InvalidConfig(format!(
                "HoverSetpointConfig.altitude = [{lo}, {hi}]: must satisfy 0 < lo < hi < the arena ceiling {}",
                drone.arena_ceiling
            )));
        }
        Ok(())
    }

    /// The altitude setpoint (m) that action `a` ∈ [−1, 1] commands.
    pub fn altitude_of(&self, a: f32) -> f64 {
        let [lo, hi] = self.altitude;
        lo + (f64::from(a) + 1.0) / 2.0 * (hi - lo)
    }
}

/// A drone (any [`SafeEnv`] with the drone's observation and action) whose action is the hover
/// controller's altitude setpoint. See the module documentation.
///
/// ```
/// use tailsafe_envs::drone::{HoverSetpoint, HoverSetpointConfig};
/// use tailsafe_envs::{Drone, DroneConfig, SafeEnv};
/// let cfg = DroneConfig::default();
/// let mut env = HoverSetpoint::new(Drone::new(cfg.clone())?, &cfg, HoverSetpointConfig::default())?;
/// assert_eq!(env.action_space().dim(), 1);
/// env.reset(Some(3));
/// let step = env.step(&[0.0])?; // hold 0.75 m
/// assert_eq!(step.obs.len(), 7);
/// assert!(env.step(&[0.0, 0.0]).is_err()); // one component, not two
/// # Ok::<(), tailsafe_envs::EnvError>(())
/// ```
pub struct HoverSetpoint<E> {
    inner: E,
    config: HoverSetpointConfig,
    controller: HoverController,
    action_space: BoxSpace,
    /// The inner environment's latest observation, which the controller acts on.
    obs: Vec<f32>,
}

impl<E: SafeEnv> HoverSetpoint<E> {
    /// Wrap `inner`, a drone configured by `drone`. Errors if `config` is invalid or `inner` does
    /// not have the drone's observation and action dimensions.
    pub fn new(inner: E, drone: &DroneConfig, config: HoverSetpointConfig) -> Result<Self, EnvError> {
        config.validate(drone)?;
        let (obs_dim, act_dim) = (inner.observation_space().dim(), inner.action_space().dim());
        if obs_dim != OBSERVATION_DIM || act_dim != ACTION_DIM {
            return Err(EnvError::InvalidConfig(format!(
                "HoverSetpoint wraps a drone ({OBSERVATION_DIM} observations, {ACTION_DIM} actions); {} has {obs_dim} and {act_dim}",
                inner.name()
            )));
        }
        let controller = HoverController::new(drone, config.altitude_of(0.0));
        Ok(Self { inner, config, controller, action_space: BoxSpace::uniform(1, -1.0, 1.0), obs: Vec::new() })
    }

    /// The configuration.
    pub fn config(&self) -> &HoverSetpointConfig {
        &self.config
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    /// The altitude setpoint (m) of the latest step.
    pub fn setpoint(&self) -> f64 {
        self.controller.target_altitude
    }
}

impl<E: SafeEnv> SafeEnv for HoverSetpoint<E> {
    fn observation_space(&self) -> &BoxSpace {
        self.inner.observation_space()
    }

    fn action_space(&self) -> &BoxSpace {
        &self.action_space
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.obs = self.inner.reset(seed);
        self.obs.clone()
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        // The controller needs the observation of a reset (the inner drone would say the same,
        // but only after the controller had read an empty state).
        if self.obs.is_empty() {
            return Err(EnvError::NotReset);
        }
        let a = self.action_space.check_and_clip(action)?;
        self.controller.target_altitude = self.config.altitude_of(a[0]);
        let state = DroneState::from_observation(&self.obs)?;
        let rotors = self.controller.act_on_state(&state);
        let step = self.inner.step(&rotors)?;
        self.obs.clone_from(&step.obs);
        Ok(step)
    }

    fn max_episode_steps(&self) -> Option<usize> {
        self.inner.max_episode_steps()
    }

    fn name(&self) -> &str {
        self.inner.name()
    }

    fn set_mode(&mut self, mode: EnvMode) {
        self.inner.set_mode(mode);
    }

    fn constraint_signals(&self) -> &[crate::ConstraintSignal] {
        self.inner.constraint_signals()
    }
    fn constraint_values(&self) -> Vec<f64> {
        self.inner.constraint_values()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Drone;

    /// A constant setpoint is the hover controller at that altitude: the same episode, step for
    /// step, as the controller driving the plain drone.
    #[test]
    fn a_constant_action_is_the_hover_controller_at_its_altitude() -> Result<(), EnvError> {
        let cfg = DroneConfig::default();
        let setpoint = HoverSetpointConfig::default();
        let a = 0.3f32;
        let mut wrapped = HoverSetpoint::new(Drone::new(cfg.clone())?, &cfg, setpoint.clone())?;
        let mut plain = Drone::new(cfg.clone())?;
        let controller = HoverController::new(&cfg, setpoint.altitude_of(a));
        assert!((setpoint.altitude_of(a) - 0.9).abs() < 1e-6);
        for seed in [1, 2] {
            let mut obs = plain.reset(Some(seed));
            assert_eq!(wrapped.reset(Some(seed)), obs);
            loop {
                let expected = plain.step(&controller.act(&obs)?)?;
                let got = wrapped.step(&[a])?;
                assert_eq!(got.obs, expected.obs);
                assert_eq!((got.reward, got.cost), (expected.reward, expected.cost));
                assert_eq!((got.terminated, got.truncated), (expected.terminated, expected.truncated));
                if expected.terminated || expected.truncated {
                    break;
                }
                obs = expected.obs;
            }
        }
        Ok(())
    }

    #[test]
    fn bad_actions_and_configs_are_named() -> Result<(), EnvError> {
        let cfg = DroneConfig::default();
        let mut env = HoverSetpoint::new(Drone::new(cfg.clone())?, &cfg, HoverSetpointConfig::default())?;
        env.reset(Some(0));
        assert!(matches!(env.step(&[0.0, 1.0]), Err(EnvError::ActionLength { expected: 1, got: 2 })));
        assert!(matches!(env.step(&[f32::NAN]), Err(EnvError::NonFiniteAction { index: 0, .. })));
        // Out of range is clipped: +7 holds the top altitude.
        env.step(&[7.0])?;
        assert!((env.setpoint() - 1.25).abs() < 1e-12);
        let bad = HoverSetpointConfig { altitude: [0.8, 0.5] };
        let err = HoverSetpoint::new(Drone::new(cfg.clone())?, &cfg, bad).err().map(|e| e.to_string());
        assert!(err.as_deref().is_some_and(|e| e.contains("[0.8, 0.5]")), "{err:?}");
        Ok(())
    }
}
