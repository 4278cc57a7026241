//! Configuration of the PPO policy step.

use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// The PPO step's hyperparameters. `Default` holds the Safety Gym reference's
/// (openai/safety-starter-agents 4151a28, `PPOAgent.__init__`, `safe_rl/pg/agents.py` l. 105–109,
/// and `target_kl` of `run_polopt_agent`, `run_agent.py` l. 43).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// ε of the clipped surrogate (reference `clip_ratio`: 0.2; the paper's ε = 0.2).
    pub clip_ratio: f64,
    /// Adam learning rate of the policy (reference `pi_lr`: 3e-4).
    pub pi_lr: f64,
    /// Passes over the epoch (reference `pi_iters`: 80 full-batch steps).
    pub epochs: usize,
    /// Minibatches per pass, shuffled (reference: 1, the whole epoch; cleanrl: 32).
    pub minibatches: usize,
    /// Stop the step once the KL exceeds `kl_margin · target_kl` (reference `target_kl`: 0.01);
    /// `None` never stops early.
    pub target_kl: Option<f64>,
    /// The margin of the early stop (reference `kl_margin`: 1.2).
    pub kl_margin: f64,
    /// Clip each value network's change to ±this around its values at the start of the update
    /// (OpenAI baselines `ppo2` `cliprange_vf`; cleanrl `clip_vloss` with 0.2). `None` (the
    /// reference): unclipped.
    pub value_clip: Option<f64>,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            clip_ratio: 0.2,
            pi_lr: 3e-4,
            epochs: 80,
            minibatches: 1,
            target_kl: Some(0.01),
            kl_margin: 1.2,
            value_clip: None,
        }
    }
}

impl PpoConfig {
    /// Check every value; the error names the field and the value.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::InvalidConfig(msg));
        if !(self.clip_ratio > 0.0 && self.clip_ratio < 1.0) {
            return bad(format!("ppo.clip_ratio = {} must be in (0, 1)", self.clip_ratio));
        }
        if !(self.pi_lr.is_finite() && self.pi_lr > 0.0) {
            return bad(format!("ppo.pi_lr = {} must be positive and finite", self.pi_lr));
        }
        for (name, v) in [("epochs", self.epochs), ("minibatches", self.minibatches)] {
            if v == 0 {
                return bad(format!("ppo.{name} = 0 must be at least 1"));
            }
        }
        if let Some(t) = self.target_kl
            && !(t.is_finite() && t > 0.0)
        {
            return bad(format!("ppo.target_kl = {t} must be positive"));
        }
        if !(self.kl_margin.is_finite() && self.kl_margin > 0.0) {
            return bad(format!("ppo.kl_margin = {} must be positive", self.kl_margin));
        }
        if let Some(c) = self.value_clip
            && !(c.is_finite() && c > 0.0)
        {
            return bad(format!("ppo.value_clip = {c} must be positive"));
        }
        Ok(())
    }
}
