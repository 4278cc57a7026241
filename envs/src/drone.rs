//! A planar quadrotor on rapier2d (placeholder: being implemented).

/// The drone (placeholder).
#[derive(Debug, Default)]
pub struct Drone;

/// The drone's configuration (placeholder).
#[derive(Clone, Debug, Default)]
pub struct DroneConfig;
