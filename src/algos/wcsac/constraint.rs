//! The cost-constraint component: a safety critic, a multiplier and the per-step target.

use super::{ConstraintConfig, per_step_cost_target};
use crate::envs::Rng;
use crate::lagrange::Lagrange;
use crate::nn::{AdamConfig, GaussianSafetyCritic, SafetyCriticConfig};
use crate::{Error, Result};

/// What SAC needs to honour a cost constraint: the [`GaussianSafetyCritic`] that estimates
/// Γ(s, a) (CVaR or mean of the discounted cost-to-go), the multiplier λ, and the per-step
/// target d̄ derived from the episode limit.
#[derive(Clone, Debug)]
pub struct CostConstraint {
    /// The safety critic.
    pub critic: GaussianSafetyCritic,
    /// The multiplier λ.
    pub lagrange: Lagrange,
    /// d̄, the target for Γ̄ (mean Γ over buffer states and actions).
    pub target: f64,
    /// The damping scale of the actor's multiplier.
    pub damping: f64,
}

impl CostConstraint {
    /// Build from `cfg`; `sac_hidden` and `sac_lr` fill the critic's unset shape and learning
    /// rate; `env_episode_length` is T when the config leaves it unset.
    pub fn new(
        cfg: &ConstraintConfig,
        obs_dim: usize,
        act_dim: usize,
        sac_hidden: &[usize],
        sac_lr: f64,
        env_episode_length: Option<usize>,
        rng: &mut Rng,
    ) -> Result<Self> {
        cfg.validate()?;
        let t = cfg.episode_length.or(env_episode_length).ok_or_else(|| {
            Error::InvalidConfig(
                "the cost constraint needs an episode length T (set constraint.episode_length: the environment has no limit)"
                    .into(),
            )
        })?;
        let critic_cfg = SafetyCriticConfig {
            hidden: cfg.hidden.clone().unwrap_or_else(|| sac_hidden.to_vec()),
            adam: AdamConfig::with_lr(cfg.lr.unwrap_or(sac_lr)),
            gamma: cfg.cost_gamma,
            risk: cfg.risk,
            variance_loss: cfg.variance_loss,
        };
        Ok(Self {
            critic: GaussianSafetyCritic::new(obs_dim, act_dim, &critic_cfg, rng)?,
            lagrange: Lagrange::new(cfg.lagrange)?,
            target: per_step_cost_target(cfg.cost_limit, cfg.cost_gamma, t),
            damping: cfg.damping,
        })
    }

    /// The multiplier the actor uses, λ + damping·(Γ̄ − d̄) (not clipped at 0, as in the
    /// reference), given the batch mean Γ̄ at buffer actions.
    pub fn actor_multiplier(&self, risk_at_buffer: f64) -> f64 {
        self.lagrange.value() + self.damping * (risk_at_buffer - self.target)
    }
}
