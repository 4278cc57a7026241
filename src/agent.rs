//! What every trained agent offers: acting ([`Policy`]) and metrics ([`Metrics`]).

use crate::Result;
use crate::envs::{BoxSpace, Rng};
use serde::{Deserialize, Serialize};

/// A policy that can act in an environment.
pub trait Policy {
    /// The action for `obs`, in the environment's action space. `deterministic` selects the
    /// policy's mode (the mean action for Gaussian policies), as evaluation does; otherwise the
    /// action is sampled with `rng`.
    fn act(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Result<Vec<f32>>;
}

/// Named scalar metrics of an update, with keys from the fixed scheme of the crate
/// (`train/critic_loss`, `train/lambda`, ...; see the README's metrics table).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Metrics(pub Vec<(String, f64)>);

impl Metrics {
    /// Add a metric.
    pub fn push(&mut self, key: &str, value: f64) {
        self.0.push((key.to_string(), value));
    }

    /// The value of `key`, if present.
    pub fn get(&self, key: &str) -> Option<f64> {
        self.0.iter().find(|(k, _)| k == key).map(|(_, v)| *v)
    }

    /// The first non-finite metric, if any.
    pub fn first_non_finite(&self) -> Option<(&str, f64)> {
        self.0.iter().find(|(_, v)| !v.is_finite()).map(|(k, v)| (k.as_str(), *v))
    }
}

/// The affine map between a policy's [−1, 1] actions and an environment's box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionScale {
    low: Vec<f32>,
    high: Vec<f32>,
}

impl ActionScale {
    /// The map onto `space`; every bound must be finite.
    pub fn new(space: &BoxSpace) -> Result<Self> {
        if let Some(i) = (0..space.dim()).find(|&i| !(space.low[i].is_finite() && space.high[i].is_finite())) {
            return Err(crate::Error::InvalidConfig(format!(
                "action dimension {i} has bounds [{}, {}]; squashed policies need finite bounds",
                space.low[i], space.high[i]
            )));
        }
        Ok(Self { low: space.low.clone(), high: space.high.clone() })
    }

    /// low + (a + 1)/2·(high − low), for a in [−1, 1].
    pub fn to_env(&self, a: &[f32]) -> Vec<f32> {
        a.iter().zip(&self.low).zip(&self.high).map(|((a, l), h)| l + 0.5 * (a + 1.0) * (h - l)).collect()
    }

    /// The inverse map, clipped to [−1, 1].
    pub fn from_env(&self, a: &[f32]) -> Vec<f32> {
        a.iter()
            .zip(&self.low)
            .zip(&self.high)
            .map(|((a, l), h)| (2.0 * (a - l) / (h - l) - 1.0).clamp(-1.0, 1.0))
            .collect()
    }
}
