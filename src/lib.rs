//! # tailsafe
//!
//! Risk-sensitive safe reinforcement learning (crate docs being written).

pub mod error;
pub mod risk;

pub use error::{Error, Result};
pub use tailsafe_envs as envs;
