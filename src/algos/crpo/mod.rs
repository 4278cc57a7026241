//! Constraint-Rectified Policy Optimization (Xu, Liang & Lan, ICML 2021, "CRPO: A New Approach
//! for Safe Reinforcement Learning with Convergence Guarantee", arXiv:2011.05869, Algorithm 1): a
//! primal method with no multiplier. Each update checks the constraint estimates: if every
//! Ĵ_{C_i} ≤ d_i + η (η the tolerance), it takes a step that raises the reward; otherwise a step
//! that lowers the cost of one violated constraint. With one constraint the advantage the step
//! climbs is Â_R or −Â_C.
//!
//! The step is TRPO's, with Ĵ_C the epoch's mean episode cost, as OmniSafe implements CRPO
//! (`omnisafe/algorithms/on_policy/primal/crpo.py`, `OnCRPO(TRPO)`, commit 15603dd; its
//! `configs/on-policy/OnCRPO.yaml`: η = `distance` = 2 at d = 25).

use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// CRPO's switch. `Default` holds OmniSafe's tolerance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CrpoConfig {
    /// η, the tolerance: the reward is stepped on while Ĵ_C ≤ d + η (OmniSafe `distance`: 2).
    pub tolerance: f64,
}

impl Default for CrpoConfig {
    fn default() -> Self {
        Self { tolerance: 2.0 }
    }
}

impl CrpoConfig {
    /// Check the value; the error names the field.
    pub fn validate(&self) -> Result<()> {
        if !self.tolerance.is_finite() {
            return Err(Error::InvalidConfig(format!("crpo.tolerance = {} must be finite", self.tolerance)));
        }
        Ok(())
    }
}

/// Which objective a CRPO update steps on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CrpoTarget {
    /// Every constraint holds within the tolerance: raise the reward (advantage Â_R).
    Reward,
    /// The constraint is violated by more than η: lower the cost (advantage −Â_C).
    Cost,
}

/// The switching rule: [`CrpoTarget::Reward`] if Ĵ_C ≤ d + η, else [`CrpoTarget::Cost`].
///
/// ```
/// use tailsafe::algos::crpo::{CrpoConfig, CrpoTarget, step_target};
/// let cfg = CrpoConfig { tolerance: 2.0 };
/// assert_eq!(step_target(&cfg, 31.5, 30.0), CrpoTarget::Reward); // within d + η
/// assert_eq!(step_target(&cfg, 32.5, 30.0), CrpoTarget::Cost);
/// ```
pub fn step_target(cfg: &CrpoConfig, mean_episode_cost: f64, limit: f64) -> CrpoTarget {
    if mean_episode_cost <= limit + cfg.tolerance { CrpoTarget::Reward } else { CrpoTarget::Cost }
}

/// The advantage of the step on `target`: Â_R, or −Â_C; into `out`.
///
/// # Shapes
/// `advantage`, `cost_advantage`, `out`: `[n]`.
pub fn step_advantage(target: CrpoTarget, advantage: &[f32], cost_advantage: &[f32], out: &mut Vec<f32>) {
    out.clear();
    match target {
        CrpoTarget::Reward => out.extend_from_slice(advantage),
        CrpoTarget::Cost => out.extend(cost_advantage.iter().map(|c| -c)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The switch on a scripted sequence of epoch costs around d + η, the boundary included on
    /// the reward side, a negative tolerance (a safety margin) and the advantages it selects.
    #[test]
    fn crpo_switches_to_the_cost_exactly_past_the_tolerance() {
        let cfg = CrpoConfig { tolerance: 2.0 };
        let seq = [
            (10.0, CrpoTarget::Reward),
            (32.0, CrpoTarget::Reward),
            (32.000001, CrpoTarget::Cost),
            (80.0, CrpoTarget::Cost),
            (29.0, CrpoTarget::Reward),
        ];
        for (cost, want) in seq {
            assert_eq!(step_target(&cfg, cost, 30.0), want, "Ĵ_C {cost}");
        }
        let margin = CrpoConfig { tolerance: -5.0 };
        assert_eq!(step_target(&margin, 26.0, 30.0), CrpoTarget::Cost, "a negative η switches below d");
        assert_eq!(step_target(&margin, 25.0, 30.0), CrpoTarget::Reward);
        let (a, c) = ([1.0f32, -2.0], [0.5f32, -0.25]);
        let mut out = Vec::new();
        step_advantage(CrpoTarget::Reward, &a, &c, &mut out);
        assert_eq!(out, vec![1.0, -2.0]);
        step_advantage(CrpoTarget::Cost, &a, &c, &mut out);
        assert_eq!(out, vec![-0.5, 0.25]);
        assert!(CrpoConfig { tolerance: f64::INFINITY }.validate().is_err());
    }
}
