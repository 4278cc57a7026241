//! WCSAC (Yang et al. 2021) and SAC-Lagrangian: SAC with a cost constraint.
//!
//! There is no separate learner: [`crate::algos::sac::Sac`] with a [`ConstraintConfig`] adds
//! the [`crate::nn::GaussianSafetyCritic`] and a [`crate::lagrange::Lagrange`] multiplier, and the
//! actor minimises `α log π − min Q + λ_eff·Γ(s, ã)` where Γ is the CVaR of the cost-to-go at
//! tail fraction α (`RiskMeasure::Cvar`) or its mean (`RiskMeasure::Expectation`, which is
//! SAC-Lagrangian). λ rises while the mean Γ at buffer actions exceeds the per-step target d̄
//! ([`per_step_cost_target`]).

mod config;
mod constraint;

pub use config::{ConstraintConfig, per_step_cost_target};
pub use constraint::CostConstraint;
