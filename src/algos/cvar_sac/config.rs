//! Configuration of the episode-level CVaR constraint.

use crate::lagrange::LagrangeConfig;
use crate::risk::RiskLevel;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// What the actor's cost term follows. Either way λ is driven by the episode-level CVaR.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorSignal {
    /// The Rockafellar–Uryasev shaped cost (C_t + c_t − ν)⁺ − (C_t − ν)⁺ on the cost-augmented
    /// observation: the gradient of the CVaR itself (weight λ/α).
    #[default]
    Shaped,
    /// The expected discounted cost-to-go of the step cost (SAC-Lagrangian's critic, weight λ):
    /// a denser signal that pushes the same way (every crash costs), with λ set by the episode
    /// CVaR. No observation augmentation.
    Cost,
}

/// What the multiplier's CVaR estimate R̂ is computed from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimateSource {
    /// The window of recent training episodes (the probes, with `probe_every`).
    #[default]
    Window,
    /// The latest validation of the trainer's policy selection (`[train.select]`,
    /// [`crate::select`]): its `episodes` deterministic episodes of a policy at most its `every`
    /// steps old, where the window holds `window` probes of the last `window · probe_every`
    /// episodes. Until the first validation, the window. A trainer without `select` refuses it.
    Validation,
}

/// CVaR-SAC's constraint CVaR_α(episode cost) ≤ d − margin. See [`super`] for the method.
///
/// `Default`: α = 0.1, an undiscounted cost critic, a window of 100 episodes for ν and the
/// multiplier's estimate, and the multiplier of [`LagrangeConfig`] with Adam lr 0.05 (WCSAC's),
/// stepped once per episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeCvarConfig {
    /// α, the tail fraction: 0.1 constrains the mean of the worst 10% of episodes.
    pub alpha: RiskLevel,
    /// d, the limit on CVaR_α of the episode cost; `None` takes the environment's default when a
    /// run is built by name ([`crate::run::RunSpec`]), and is an error for a learner built directly.
    pub cost_limit: Option<f64>,
    /// m ≥ 0: the constraint is trained against d − m (a safety margin for the estimation error
    /// of a finite evaluation) and reported against d.
    pub margin: f64,
    /// The accumulated cost is observed divided by this ([`crate::envs::EpisodeCostConfig`]);
    /// `None` uses d. The learner reads C_t back from the observation with the same scale.
    pub cost_scale: Option<f64>,
    /// Completed training episodes that set ν (their empirical VaR_α) and the multiplier's CVaR
    /// estimate. At least ⌈1/α⌉, so that the tail holds one episode.
    pub window: usize,
    /// γ_c, the discount of the cost critic (1: undiscounted, as the constraint is).
    pub cost_gamma: f64,
    /// Hidden widths of the cost critic; `None` uses SAC's `hidden`.
    pub hidden: Option<Vec<usize>>,
    /// Learning rate of the cost critic; `None` uses SAC's `critic_lr`.
    pub lr: Option<f64>,
    /// The multiplier λ, stepped once per finished training episode.
    pub lagrange: LagrangeConfig,
    /// What λ's CVaR estimate R̂ comes from (ν always comes from the window).
    pub estimate_from: EstimateSource,
    /// What the actor's cost term follows.
    pub actor_signal: ActorSignal,
    /// Every this many training episodes, one is a *probe*: the policy acts deterministically
    /// (as evaluation does) and only probes' costs enter the window. The constraint is on the
    /// deployed, deterministic policy, whose crashes are rarer than those of the exploring one;
    /// probes measure that policy. 0 = no probes: every training episode counts.
    pub probe_every: usize,
    /// Two cost critics, with the targets and the actor reading the larger value (a pessimistic
    /// pair, the cost-side mirror of SAC's min over twin reward critics; Wu et al. 2024,
    /// "Off-Policy Primal-Dual Safe Reinforcement Learning", ICLR, show that off-policy
    /// Lagrangian methods violate their constraint through the cost critic's underestimation
    /// and correct it with an upper confidence bound over a critic ensemble).
    pub twin_cost_critic: bool,
    /// Divide the actor's reward and cost terms by 1 + λ, as PPO-Lagrangian's penalised
    /// advantage (A_r − λA_c)/(1 + λ) (Ray et al. 2019, safety-starter-agents): the objective's
    /// scale then stays that of one critic whatever λ is, so SAC's entropy temperature, tuned
    /// against that scale, need not chase λ (unnormalised, a λ of 100 makes the cost term 100×
    /// the reward's and the temperature climbs to match; when λ falls it is left far too high).
    pub normalize_actor: bool,
}

impl Default for EpisodeCvarConfig {
    fn default() -> Self {
        Self {
            alpha: RiskLevel::TENTH,
            cost_limit: None,
            margin: 0.0,
            cost_scale: None,
            window: 100,
            cost_gamma: 1.0,
            hidden: None,
            lr: None,
            lagrange: LagrangeConfig::default(),
            estimate_from: EstimateSource::Window,
            actor_signal: ActorSignal::Shaped,
            probe_every: 0,
            twin_cost_critic: false,
            normalize_actor: false,
        }
    }
}

impl EpisodeCvarConfig {
    /// CVaR_α of the episode cost ≤ `cost_limit`, other values default.
    pub fn new(alpha: f64, cost_limit: f64) -> Result<Self> {
        Ok(Self { alpha: RiskLevel::new(alpha)?, cost_limit: Some(cost_limit), ..Self::default() })
    }

    /// The scale the accumulated cost is observed with: `cost_scale`, else d, else 1.
    pub fn observation_scale(&self) -> f64 {
        self.cost_scale.or(self.cost_limit).filter(|s| *s > 0.0).unwrap_or(1.0)
    }

    /// Check every value; errors name the field and value.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::InvalidConfig(msg));
        if let Some(d) = self.cost_limit
            && !(d.is_finite() && d >= 0.0)
        {
            return bad(format!("episode_constraint.cost_limit = {d} must be finite and ≥ 0"));
        }
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return bad(format!("episode_constraint.margin = {} must be finite and ≥ 0", self.margin));
        }
        if let Some(s) = self.cost_scale
            && !(s.is_finite() && s > 0.0)
        {
            return bad(format!("episode_constraint.cost_scale = {s} must be positive"));
        }
        let min_window = (1.0 / self.alpha.get()).ceil() as usize;
        if self.window < min_window {
            return bad(format!(
                "episode_constraint.window = {} must be at least ⌈1/α⌉ = {min_window} episodes",
                self.window
            ));
        }
        if !(self.cost_gamma > 0.0 && self.cost_gamma <= 1.0) {
            return bad(format!("episode_constraint.cost_gamma = {} must be in (0, 1]", self.cost_gamma));
        }
        if let Some(h) = &self.hidden {
            crate::nn::check_hidden("episode_constraint.hidden", h)?;
        }
        if let Some(lr) = self.lr
            && !(lr.is_finite() && lr > 0.0)
        {
            return bad(format!("episode_constraint.lr = {lr} must be positive"));
        }
        Ok(())
    }
}
