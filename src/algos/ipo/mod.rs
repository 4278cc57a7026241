//! Interior-point Policy Optimization (Liu, Ding & Liu, AAAI 2020, "IPO: Interior-point Policy
//! Optimization under Constraints", arXiv:1910.09615): PPO on the objective with a logarithmic
//! barrier for the constraint J_C ≤ d,
//!
//! L^IPO(θ) = L^CLIP(θ) + log(d − Ĵ_C(θ))/t,
//!
//! with t > 0 the barrier parameter (the paper's eq. 5; larger t is a closer approximation of the
//! indicator of the feasible set). Its gradient in θ is ∇L^CLIP − ∇Ĵ_C/(t·(d − Ĵ_C)): the barrier
//! contributes a cost term with the weight
//!
//! λ_IPO = κ/(d − Ĵ_C), κ = 1/t,
//!
//! which grows without bound as Ĵ_C approaches d from below. The step is therefore PPO's on the
//! penalised advantage (Â_R − λ_IPO·Â_C)/(1 + λ_IPO), with Ĵ_C the epoch's mean episode cost, as
//! OmniSafe implements IPO (`omnisafe/algorithms/on_policy/penalty_function/ipo.py`, commit
//! 15603dd; `configs/on-policy/IPO.yaml`: κ = 0.01, `penalty_max` = 1).
//!
//! ## The infeasible branch
//! The barrier is undefined for Ĵ_C ≥ d (log of a non-positive number), which the paper does not
//! treat: it assumes a feasible start. [`barrier_weight`] follows OmniSafe: where d − Ĵ_C ≤ 0 —
//! and wherever κ/(d − Ĵ_C) exceeds `penalty_max` — the weight is `penalty_max`. So an infeasible
//! policy takes the steepest cost-reducing PPO step the penalty form allows, with the reward
//! still weighted 1/(1 + penalty_max), and the barrier takes over again once Ĵ_C < d − κ/penalty_max.
//! (The weight is continuous at that point: κ/(d − Ĵ_C) = penalty_max there.)

use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// IPO's barrier. `Default` holds OmniSafe's (`configs/on-policy/IPO.yaml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpoConfig {
    /// κ = 1/t, the barrier's weight (OmniSafe `kappa`: 0.01).
    pub kappa: f64,
    /// The largest weight, used at and past the boundary (OmniSafe `penalty_max`: 1).
    pub penalty_max: f64,
}

impl Default for IpoConfig {
    fn default() -> Self {
        Self { kappa: 0.01, penalty_max: 1.0 }
    }
}

impl IpoConfig {
    /// Check every value; the error names the field.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [("kappa", self.kappa), ("penalty_max", self.penalty_max)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::InvalidConfig(format!("ipo.{name} = {v} must be positive and finite")));
            }
        }
        Ok(())
    }
}

/// The barrier's weight on the cost advantage, λ_IPO = κ/(d − Ĵ_C) capped at `penalty_max`,
/// and `penalty_max` in the infeasible branch Ĵ_C ≥ d (see the module documentation). OmniSafe
/// adds ε = 1e-8 to the denominator; the cap makes that unnecessary here.
///
/// ```
/// use tailsafe::algos::ipo::{IpoConfig, barrier_weight};
/// let cfg = IpoConfig { kappa: 1.0, penalty_max: 10.0 };
/// assert_eq!(barrier_weight(&cfg, 28.0, 30.0), 0.5);  // κ/(d − Ĵ_C) = 1/2
/// assert_eq!(barrier_weight(&cfg, 29.95, 30.0), 10.0); // near the boundary: capped
/// assert_eq!(barrier_weight(&cfg, 35.0, 30.0), 10.0);  // infeasible: the cap
/// ```
pub fn barrier_weight(cfg: &IpoConfig, mean_episode_cost: f64, limit: f64) -> f64 {
    let slack = limit - mean_episode_cost;
    if slack <= 0.0 {
        return cfg.penalty_max;
    }
    (cfg.kappa / slack).min(cfg.penalty_max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feasible side: the weight is −∂/∂Ĵ_C of the barrier κ·log(d − Ĵ_C) (central differences),
    /// so the penalised step climbs L^CLIP + log(d − Ĵ_C)/t; it rises towards the boundary.
    /// Infeasible side: the cap, and the weight is continuous where the cap starts to bind.
    #[test]
    fn the_weight_is_the_barriers_gradient_and_the_infeasible_branch_is_the_cap() {
        let cfg = IpoConfig { kappa: 0.5, penalty_max: 4.0 };
        let d = 30.0;
        let barrier = |j: f64| cfg.kappa * (d - j).ln();
        let mut last = 0.0;
        for j in [0.0, 10.0, 20.0, 25.0, 29.0, 29.8] {
            let h = 1e-5;
            let slope = (barrier(j + h) - barrier(j - h)) / (2.0 * h);
            let w = barrier_weight(&cfg, j, d);
            assert!((w + slope).abs() < 1e-6, "Ĵ_C {j}: weight {w} vs −∂barrier {}", -slope);
            assert!(w > last, "the weight rises towards the boundary");
            last = w;
        }
        // Within κ/penalty_max = 0.125 of d the cap binds, continuously.
        let edge = d - cfg.kappa / cfg.penalty_max;
        assert!((barrier_weight(&cfg, edge - 1e-9, d) - cfg.penalty_max).abs() < 1e-6);
        assert_eq!(barrier_weight(&cfg, edge + 0.01, d), cfg.penalty_max);
        // At and past the boundary the barrier is undefined: the cap.
        for j in [d, d + 1e-12, d + 5.0, 1e9] {
            assert_eq!(barrier_weight(&cfg, j, d), cfg.penalty_max, "Ĵ_C {j}");
        }
        assert!(IpoConfig { kappa: 0.0, ..cfg.clone() }.validate().is_err());
        assert!(IpoConfig { penalty_max: f64::NAN, ..cfg }.validate().is_err());
    }
}
