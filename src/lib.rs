//! # tailsafe
//!
//! Risk-sensitive safe reinforcement learning (placeholder crate docs; being written).

pub use tailsafe_envs as envs;
