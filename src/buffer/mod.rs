//! Experience storage: the columnar replay buffer of the off-policy algorithms and the
//! on-policy rollout buffer with GAE for reward and cost.

pub mod replay;
pub mod rollout;

pub use replay::{Batch, ReplayBuffer, Transition};
