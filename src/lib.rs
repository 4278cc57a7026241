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
//! | [`algos`] | SAC, SAC-Lagrangian and WCSAC ([`algos::sac`], [`algos::wcsac`]), Sauté SAC (SAC on [`envs::Saute`]), CPO ([`algos::cpo`]), the tabular Lyapunov methods SPI/SVI with their baselines and a shield ([`algos::lyapunov`]) |
//! | [`train`], [`eval`], [`checkpoint`] | the training loop, deterministic evaluation with tail statistics, atomic checkpoints with exact resume |
//! | [`select`] | choosing a run's policy among its snapshots on validation episodes (`[train.select]`) |
//! | [`env`], [`envs`] | the environment registry; the environments crate (Pendulum, SafePendulum, the gusty drone, wrappers) |
//! | [`config`] | TOML configuration files with per-environment overrides |
//! | [`run`], [`compare`], [`report`] | runs by name, multi-seed comparisons of algorithms at one cost limit, tables and PNG plots |
//! | [`sweep`] | many runs from one file on every core or a SLURM job array, resumable, analysed over seeds |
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
//! let mut trainer = Trainer::new(env, Drone::with_defaults(), Box::new(sac), train, None)?;
//! let summary = trainer.run()?;
//! println!("{}", summary.final_eval.cost); // mean, VaR/CVaR, max, P(cost > d) of episode cost
//! # Ok::<(), tailsafe::Error>(())
//! ```
//!
//! ## Features
//! The default feature `training` brings the environments (the drone on rapier2d), the
//! algorithms, the trainer, plots and the `tailsafe` command line. Without it
//! (`default-features = false`) the crate is the CVaR library [`risk`] and the networks and
//! safety critics of [`nn`] on candle alone.
//!
//! ## Conventions
//! - Risk level α is the **tail fraction**: α = 0.1 is the worst 10% of episodes; α = 1 is the mean.
//! - Costs are losses (larger is worse); the constraint is on the episode cost, `limit` d.
//! - Everything fallible returns [`Result`] with an [`Error`] that names the bad value.
//! - Same seed, same result: training and evaluation are deterministic given their seeds (and the
//!   same machine: the GEMM kernels are chosen by CPU features; the actor's `tanh`, `exp` and
//!   `log1p` are the crate's own, [`nn::fdlibm`], and do not depend on the C library).

pub mod error;
pub mod memory;
pub mod nn;

#[cfg(feature = "training")]
pub mod agent;
#[cfg(feature = "training")]
pub mod algos;
#[cfg(feature = "training")]
pub mod buffer;
#[cfg(feature = "training")]
pub mod checkpoint;
#[cfg(feature = "training")]
pub mod compare;
#[cfg(feature = "training")]
pub mod config;
#[cfg(feature = "training")]
pub mod env;
#[cfg(feature = "training")]
pub mod eval;
#[cfg(feature = "training")]
pub mod lagrange;
#[cfg(feature = "training")]
pub mod learner;
#[cfg(feature = "training")]
pub mod report;
#[cfg(feature = "training")]
pub mod run;
#[cfg(feature = "training")]
pub mod select;
#[cfg(feature = "training")]
pub mod sweep;
#[cfg(feature = "training")]
pub mod train;

pub use error::{Error, Result};
pub use tailsafe_envs as envs;
pub use tailsafe_risk as risk;

/// The names most programs need: every algorithm and its configuration, the safety critics,
/// the risk library, the environments, the trainer and evaluation.
pub mod prelude {
    pub use crate::nn::{CostBatch, GaussianSafetyCritic, SafetyCriticConfig, VarianceLoss};
    pub use crate::risk::{RiskLevel, RiskMeasure, TailStats, TailStatsConfig};
    pub use crate::{Error, Result};
    #[cfg(feature = "training")]
    pub use crate::{
        agent::{Metrics, Policy},
        algos::cpo::{Cpo, CpoConfig},
        algos::sac::{Entropy, Sac, SacConfig},
        algos::wcsac::{ConstraintConfig, CostConstraint},
        env::{Drone, DroneConfig, EnvId, Pendulum, SafeEnv, SafePendulum, Saute, SauteConfig},
        eval::{EvalConfig, EvalReport, evaluate},
        learner::Learner,
        run::{Algorithm, RunSpec},
        train::{TrainConfig, Trainer},
    };
}

/// The README's code examples, compiled and run as doctests.
#[cfg(all(doctest, feature = "training"))]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
