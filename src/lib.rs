//! # tailsafe
//!
//! Risk-sensitive safe reinforcement learning on candle. Most safe-RL libraries constrain the
//! *expected* cost of a policy; a drone that crashes 1% of the time meets such a limit and is still
//! useless. tailsafe constrains the **tail**: WCSAC learns the distribution of the cumulative cost
//! with a Gaussian safety critic and constrains its CVaR, and every evaluation reports tail-cost
//! statistics (VaR and CVaR at several levels, the maximum, P(cost > limit), the crash rate) next to
//! the expected cost.
//!
//! | module | what |
//! |---|---|
//! | [`risk`] | CVaR in closed form and from samples (exact Rockafellar–Uryasev), a differentiable RU objective, [`risk::TailStats`] |
//! | [`nn`] | networks and the training hot path; [`nn::GaussianSafetyCritic`], the CVaR critic as a component |
//! | [`algos`] | SAC, SAC-Lagrangian and WCSAC ([`algos::sac`], [`algos::wcsac`]), Sauté SAC (SAC on [`envs::Saute`]), CPO ([`algos::cpo`]) |
//! | [`train`], [`eval`], [`checkpoint`] | the training loop, deterministic evaluation with tail statistics, atomic checkpoints with exact resume |
//! | [`env`], [`envs`] | the environment registry; the environments crate (Pendulum, SafePendulum, the gusty drone, wrappers) |
//! | [`config`] | TOML configuration files with per-environment overrides |
//! | [`run`], [`compare`], [`report`] | runs by name, multi-seed comparisons of algorithms at one cost limit, tables and PNG plots |
//!
//! ## A first run
//! ```no_run
//! use tailsafe::prelude::*;
//!
//! // WCSAC at tail fraction 0.1 on the drone, with the drone's default cost limit.
//! let env = Drone::with_defaults();
//! let limit = DroneConfig::default().cost_limit;
//! let cfg = SacConfig { constraint: Some(ConstraintConfig::wcsac(0.1, limit)?), ..SacConfig::default() };
//! let sac = Sac::new(cfg, env.observation_space(), env.action_space(), env.max_episode_steps(), 0)?;
//! let train = TrainConfig { total_steps: 50_000, ..TrainConfig::default() };
//! let mut trainer = OffPolicyTrainer::new(env, Drone::with_defaults(), sac, train, None)?;
//! let summary = trainer.run()?;
//! println!("{}", summary.final_eval.cost); // mean, VaR/CVaR, max, P(cost > d) of episode cost
//! # Ok::<(), tailsafe::Error>(())
//! ```
//!
//! ## Conventions
//! - Risk level α is the **tail fraction**: α = 0.1 is the worst 10% of episodes; α = 1 is the mean.
//! - Costs are losses (larger is worse); the constraint is on the episode cost, `limit` d.
//! - Everything fallible returns [`Result`] with an [`Error`] that names the bad value.
//! - Same seed, same result: training and evaluation are deterministic given their seeds (and the
//!   same machine: the GEMM kernels are chosen by CPU features).

pub mod agent;
pub mod algos;
pub mod buffer;
pub mod checkpoint;
pub mod compare;
pub mod config;
pub mod env;
pub mod error;
pub mod eval;
pub mod lagrange;
pub mod nn;
pub mod report;
pub mod risk;
pub mod run;
pub mod train;

pub use error::{Error, Result};
pub use tailsafe_envs as envs;

/// The names most programs need.
pub mod prelude {
    pub use crate::agent::{Metrics, Policy};
    pub use crate::algos::sac::{Entropy, Sac, SacConfig};
    pub use crate::algos::wcsac::ConstraintConfig;
    pub use crate::env::{Drone, DroneConfig, EnvId, Pendulum, SafeEnv, SafePendulum, Saute, SauteConfig};
    pub use crate::eval::{EvalConfig, EvalReport, evaluate};
    pub use crate::risk::{RiskLevel, RiskMeasure, TailStats, TailStatsConfig};
    pub use crate::train::{OffPolicyTrainer, TrainConfig};
    pub use crate::{Error, Result};
}

/// The README's code examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
