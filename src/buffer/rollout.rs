//! On-policy rollouts with GAE (placeholder).
