//! Configuration of SAC (and of its constrained variants, through [`SacConfig::constraint`]).

use crate::algos::cvar_sac::EpisodeCvarConfig;
use crate::algos::wcsac::ConstraintConfig;
use crate::nn::LogStdBounds;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// The entropy temperature α of SAC.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Entropy {
    /// α fixed.
    Fixed {
        /// The temperature.
        alpha: f64,
    },
    /// α tuned to keep the policy's entropy near a target (Haarnoja et al. 2018b, §5):
    /// loss = −log α·(log π + H̄), as stable-baselines3.
    Auto {
        /// α₀ (stable-baselines3 and CleanRL: 1.0).
        initial: f64,
        /// The target entropy H̄; `None` means −|A| (the paper's heuristic).
        target: Option<f64>,
        /// Adam learning rate of log α (Haarnoja et al. 2018b: 3e-4).
        lr: f64,
    },
}

impl Default for Entropy {
    fn default() -> Self {
        Entropy::Auto { initial: 1.0, target: None, lr: 3e-4 }
    }
}

/// SAC hyperparameters. `Default` holds the values of Haarnoja et al. 2018b ("Soft
/// Actor-Critic Algorithms and Applications", Table 1), which stable-baselines3 uses too.
///
/// Loading from TOML rejects unknown keys with an error naming the key:
/// ```
/// use tailsafe::algos::sac::SacConfig;
/// let cfg = SacConfig::from_toml_str("batch_size = 128\nhidden = [64, 64]")?;
/// assert_eq!(cfg.batch_size, 128);
/// let err = SacConfig::from_toml_str("batch_sise = 128").unwrap_err();
/// assert!(err.to_string().contains("batch_sise"));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    /// Hidden widths of the actor and of each critic (paper: 256 × 256).
    pub hidden: Vec<usize>,
    /// Actor learning rate (paper: 3e-4).
    pub actor_lr: f64,
    /// Critic learning rate (paper: 3e-4; CleanRL uses 1e-3).
    pub critic_lr: f64,
    /// Discount γ (paper: 0.99).
    pub gamma: f64,
    /// Polyak factor τ of the target critics (paper: 0.005).
    pub tau: f64,
    /// Minibatch size (paper: 256).
    pub batch_size: usize,
    /// Replay capacity (paper: 10⁶).
    pub buffer_size: usize,
    /// Environment steps with uniform-random actions before learning starts (Sauté's
    /// `sac_cfg` and the WCSAC reference use 10³ and 500; stable-baselines3 100).
    pub learning_starts: usize,
    /// Run the updates every this many environment steps (paper: 1; WCSAC: 100).
    pub train_every: usize,
    /// Gradient steps per update round (paper: 1; WCSAC: 100, matching `train_every`).
    pub gradient_steps: usize,
    /// The entropy temperature.
    pub entropy: Entropy,
    /// How the actor bounds its log-std.
    pub log_std: LogStdBounds,
    /// Training threads: 2 runs independent networks side by side (see `nn::parallel`).
    pub threads: usize,
    /// A safety-critic cost constraint: `None` is plain SAC; `Some` with
    /// `RiskMeasure::Expectation` is SAC-Lagrangian; `Some` with `RiskMeasure::Cvar` is WCSAC.
    pub constraint: Option<ConstraintConfig>,
    /// CVaR-SAC's episode-level CVaR constraint (on an `envs::EpisodeCost` environment). A
    /// learner takes one of the two constraints (a configuration file may hold both sections for
    /// different algorithms: `RunSpec` keeps the one its algorithm uses).
    pub episode_constraint: Option<EpisodeCvarConfig>,
    /// The Polyak factor τ_π of an **averaged policy**: a copy π̄ of the actor's parameters,
    /// π̄ ← (1 − τ_π)·π̄ + τ_π·π after every actor step, which acts wherever the policy acts
    /// deterministically (evaluations, validations, CVaR-SAC's probes, the run's policy), while
    /// training's sampled actions stay the online actor's. An exponential moving average over
    /// about 1/τ_π updates: Polyak & Juditsky (1992) for stochastic approximation, Nikishin et
    /// al. (2018), "Improving Stability in Deep Reinforcement Learning with Weight Averaging",
    /// for RL policies. `None` (the default): the online actor acts throughout.
    pub policy_average: Option<f64>,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            batch_size: 256,
            buffer_size: 1_000_000,
            learning_starts: 1000,
            train_every: 1,
            gradient_steps: 1,
            entropy: Entropy::default(),
            log_std: LogStdBounds::default(),
            threads: 2,
            constraint: None,
            episode_constraint: None,
            policy_average: None,
        }
    }
}

impl SacConfig {
    /// Parse TOML; unknown keys are errors naming the key. The result is validated.
    pub fn from_toml_str(s: &str) -> Result<Self> {
        let cfg: Self = toml::from_str(s).map_err(|e| Error::InvalidConfig(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Check every value; the error names the field and the value.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::InvalidConfig(msg));
        crate::nn::check_hidden("hidden", &self.hidden)?;
        for (name, lr) in [("actor_lr", self.actor_lr), ("critic_lr", self.critic_lr)] {
            if !(lr.is_finite() && lr > 0.0) {
                return bad(format!("{name} = {lr} must be positive"));
            }
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return bad(format!("gamma = {} must be in (0, 1]", self.gamma));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad(format!("tau = {} must be in (0, 1]", self.tau));
        }
        if let Some(t) = self.policy_average
            && !(t > 0.0 && t <= 1.0)
        {
            return bad(format!("policy_average = {t} must be in (0, 1]"));
        }
        for (name, v) in [
            ("batch_size", self.batch_size),
            ("buffer_size", self.buffer_size),
            ("train_every", self.train_every),
            ("gradient_steps", self.gradient_steps),
            ("threads", self.threads),
        ] {
            if v == 0 {
                return bad(format!("{name} = 0 must be at least 1"));
            }
        }
        match self.entropy {
            Entropy::Fixed { alpha } if !(alpha.is_finite() && alpha >= 0.0) => {
                return bad(format!("entropy alpha = {alpha} must be ≥ 0"));
            }
            Entropy::Auto { initial, lr, target } => {
                if !(initial.is_finite() && initial > 0.0) {
                    return bad(format!("entropy initial = {initial} must be positive"));
                }
                if !(lr.is_finite() && lr > 0.0) {
                    return bad(format!("entropy lr = {lr} must be positive"));
                }
                if let Some(t) = target
                    && !t.is_finite()
                {
                    return bad(format!("entropy target = {t} must be finite"));
                }
            }
            Entropy::Fixed { .. } => {}
        }
        self.log_std.validate()?;
        if let Some(c) = &self.constraint {
            c.validate()?;
        }
        if let Some(e) = &self.episode_constraint {
            e.validate()?;
        }
        Ok(())
    }
}
