//! The algorithms.
//!
//! | algorithm | module | constraint |
//! |---|---|---|
//! | SAC (Haarnoja et al. 2018) | [`sac`] | none |
//! | SAC-Lagrangian | [`sac`] + [`wcsac::ConstraintConfig`] with `RiskMeasure::Expectation` | expected cost |
//! | WCSAC (Yang et al. 2021) | [`sac`] + [`wcsac::ConstraintConfig`] with `RiskMeasure::Cvar` | CVaR of cost |
//! | Sauté SAC (Sootla et al. 2022) | [`sac`] on `envs::Saute<E>` | budget in the state |
//! | CPO (Achiam et al. 2017) | [`cpo`] | expected cost, trust region |
//! | PPO, TRPO (Schulman et al. 2017, 2015) | [`on_policy`] with [`ppo`], [`trpo`] | none |
//! | PPO/TRPO-Lagrangian, PID-Lagrangian (Ray et al. 2019; Stooke et al. 2020) | [`on_policy`] + [`lagrangian`] | expected cost |
//! | IPO (Liu et al. 2020) | [`on_policy`] + [`ipo`] | expected cost, log barrier |
//! | CRPO (Xu et al. 2021) | [`on_policy`] + [`crpo`] | expected cost, switching |
//! | RCPO (Tessler et al. 2019) | [`on_policy`] + [`rcpo`] | expected cost, three timescales |
//! | Sauté PPO/TRPO (Sootla et al. 2022) | [`on_policy`] on `envs::Saute<E>` | budget in the state |
//! | CVaR-PPO (CPPO, Ying et al. 2022, cost form) | [`on_policy`] + [`cvar_ppo`] | CVaR of the episode cost (Rockafellar–Uryasev, ν/λ from completed episodes) |
//! | CVaR-SAC | [`sac`] + [`cvar_sac::EpisodeCvarConfig`] on `envs::EpisodeCost<E>` | CVaR of the episode cost (Rockafellar–Uryasev) |
//! | Safety layer (Dalal et al. 2018) around any continuous learner | [`safety_layer`] (an environment wrapper) | per-step constraint signals, linearised |
//! | SPI, SVI (Chow et al. 2018), with their baselines and a shield (Alshiekh et al. 2018) | [`lyapunov`] (tabular, model-based) | expected cost, Lyapunov function |

pub mod cpo;
pub mod crpo;
pub mod cvar_ppo;
pub mod cvar_sac;
pub mod ipo;
pub mod lagrangian;
pub mod lyapunov;
pub mod on_policy;
pub mod ppo;
pub mod rcpo;
pub mod sac;
pub mod safety_layer;
pub mod trpo;
pub mod wcsac;
