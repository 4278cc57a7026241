//! The integration tests, one module per subject, built as one test binary.
//!
//! One binary links the crate once instead of once per file, and lets the harness run the slow
//! learning tests of different files side by side on every core (`cargo test` runs test binaries
//! one after another). Run one file's tests with a filter on its module, e.g.
//! `cargo test --test suite cvar_bounds:: -- --nocapture`.

mod cli;
mod cpo;
mod cvar_bounds;
mod cvar_ppo_learning;
mod fast_path_numerics;
mod features;
mod kill;
mod lyapunov;
mod module_graph;
mod on_policy_learning;
mod properties;
mod quantile_critic_chain;
mod resume;
mod risk_reference;
mod robustness;
mod sac_pendulum;
mod safe_dqn;
mod safe_pendulum_learning;
mod safety_critic_chain;
mod safety_layer;
mod saute_sac;
mod select;
mod sweep;
mod vec_env;
