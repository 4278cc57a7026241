//! WCSAC (Yang et al. 2021), WCSAC-IQN (Yang et al. 2023) and SAC-Lagrangian: SAC with a cost
//! constraint.
//!
//! There is no separate learner: [`crate::algos::sac::Sac`] with a [`ConstraintConfig`] adds
//! a safety critic and a [`crate::lagrange::Lagrange`] multiplier, and the actor minimises
//! `α log π − min Q + λ_eff·Γ(s, ã)` where Γ is the CVaR of the cost-to-go at tail fraction α
//! (`RiskMeasure::Cvar`) or its mean (`RiskMeasure::Expectation`, which is SAC-Lagrangian). λ rises
//! while the mean Γ at buffer actions exceeds the per-step target d̄ ([`per_step_cost_target`]).
//!
//! | constraint | [`ConstraintConfig`] | safety critic | Γ |
//! |---|---|---|---|
//! | WCSAC (AAAI 2021) | [`ConstraintConfig::wcsac`] | [`crate::nn::GaussianSafetyCritic`] | Q_c + k_α√V_c |
//! | WCSAC-IQN (Machine Learning 2023) | [`ConstraintConfig::wcsac_iqn`] (`critic = { kind = "quantile" }`) | [`crate::nn::QuantileSafetyCritic`] | mean of the tail quantiles of Z(s, a, τ) |
//! | SAC-Lagrangian | [`ConstraintConfig::lagrangian`] | either, at α = 1 | the mean |

mod config;
mod constraint;

pub use config::{ConstraintConfig, EpisodeMultiplier, SafetyCriticKind, per_step_cost_target};
pub use constraint::{CostConstraint, SafetyCritic};
