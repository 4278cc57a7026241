//! # tailsafe
//!
//! Risk-sensitive safe reinforcement learning (crate docs being written).

pub mod agent;
pub mod algos;
pub mod buffer;
pub mod checkpoint;
pub mod config;
pub mod env;
pub mod error;
pub mod eval;
pub mod lagrange;
pub mod nn;
pub mod risk;
pub mod train;

pub use error::{Error, Result};
pub use tailsafe_envs as envs;
