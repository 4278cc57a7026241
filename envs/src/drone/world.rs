//! The drone's state and the rapier2d world that simulates it.

use super::config::{DroneConfig, fits_f32};
use super::{ANGULAR_RATE_SCALE, OBSERVATION_DIM, POSITION_SCALE, VELOCITY_SCALE};
use crate::EnvError;
use rapier2d::prelude::{
    ColliderBuilder, ColliderHandle, MassProperties, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle, Rotation, Vector,
};
use serde::{Deserialize, Serialize};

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

    pub(super) fn first_non_finite(&self) -> Option<(&'static str, f64)> {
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

/// The rapier world of one episode.
pub(super) struct World {
    pub(super) physics: PhysicsWorld,
    body: RigidBodyHandle,
    collider: ColliderHandle,
}

impl World {
    /// The world of `cfg` with the drone in state `s`, its mass and inertia scaled by
    /// `mass_factor` (the true body of a shifted or randomised episode).
    pub(super) fn build(cfg: &DroneConfig, s: &DroneState, mass_factor: f64) -> Self {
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
                .mass_properties(MassProperties::new(
                    Vector::ZERO,
                    (cfg.mass * mass_factor) as f32,
                    (cfg.inertia * mass_factor) as f32,
                ))
                .friction(0.5)
                .restitution(0.0),
        );
        Self { physics, body, collider }
    }

    pub(super) fn state(&self) -> Result<DroneState, EnvError> {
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

    pub(super) fn place(&mut self, s: &DroneState) -> Result<(), EnvError> {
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
    pub(super) fn apply_forces(
        &mut self,
        thrust: [f64; 2],
        wind: [f64; 2],
        drag: f64,
        arm: f64,
    ) -> Result<(), EnvError> {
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
    pub(super) fn touching(&self) -> bool {
        self.physics
            .narrow_phase
            .contact_pairs_with(self.collider)
            .any(|pair| pair.manifolds().iter().any(|m| m.points.iter().any(|p| f64::from(p.dist) <= CONTACT_DISTANCE)))
    }
}
