//! Trust Region Policy Optimization (Schulman, Levine, Moritz, Jordan & Abbeel 2015, "Trust
//! Region Policy Optimization", ICML, arXiv:1502.05477): the policy step of TRPO,
//! TRPO-Lagrangian, PID-Lagrangian TRPO, CRPO and Sauté TRPO, as the Safety Gym reference writes
//! it (openai/safety-starter-agents 4151a28, `TRPOAgent.update_pi`, `safe_rl/pg/agents.py`
//! l. 154–203) — CPO's trust region ([`crate::algos::cpo`]) without the cost constraint:
//!
//! 1. g = ∇_θ of the loss −mean(ratio·Â) at θ_old;
//! 2. x = cg(F, g) with the damped Fisher-vector product F ([`crate::algos::on_policy::fisher`]);
//! 3. the step size α = √(2·target_kl/(xᵀFx + ε)), the largest step along x whose quadratic
//!    KL model is target_kl;
//! 4. backtracking: θ_old − 0.8^j·α·x for j = 0..`backtrack_iters`, the first candidate with
//!    KL ≤ target_kl and a loss no higher than at θ_old; none: θ_old is kept.

use crate::algos::on_policy::fisher::{FisherVectorProduct, conjugate_gradient};
use crate::algos::on_policy::{ActorCritic, EPS};
use crate::buffer::rollout::Rollout;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// The TRPO step's hyperparameters. `Default` holds the reference's
/// (`TrustRegionAgent.__init__`, `agents.py` l. 143–145; `target_kl` of `run_polopt_agent`,
/// `run_agent.py` l. 43; `tro.cg`'s 10 iterations), which are CPO's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrpoConfig {
    /// The KL trust-region radius δ_KL (reference `target_kl`: 0.01).
    pub target_kl: f64,
    /// Damping added to the Fisher-vector product (reference `damping_coeff`: 0.1).
    pub damping: f64,
    /// Conjugate-gradient iterations from x₀ = 0 (reference: 10).
    pub cg_iters: usize,
    /// Line-search shrink factor (reference `backtrack_coeff`: 0.8).
    pub backtrack_coeff: f64,
    /// Line-search steps (reference `backtrack_iters`: 10).
    pub backtrack_iters: usize,
}

impl Default for TrpoConfig {
    fn default() -> Self {
        Self { target_kl: 0.01, damping: 0.1, cg_iters: 10, backtrack_coeff: 0.8, backtrack_iters: 10 }
    }
}

impl TrpoConfig {
    /// Check every value; the error names the field and the value.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::InvalidConfig(msg));
        if !(self.target_kl.is_finite() && self.target_kl > 0.0) {
            return bad(format!("trpo.target_kl = {} must be positive and finite", self.target_kl));
        }
        if !(self.damping.is_finite() && self.damping >= 0.0) {
            return bad(format!("trpo.damping = {} must be finite and ≥ 0", self.damping));
        }
        for (name, v) in [("cg_iters", self.cg_iters), ("backtrack_iters", self.backtrack_iters)] {
            if v == 0 {
                return bad(format!("trpo.{name} = 0 must be at least 1"));
            }
        }
        if !(self.backtrack_coeff > 0.0 && self.backtrack_coeff < 1.0) {
            return bad(format!("trpo.backtrack_coeff = {} must be in (0, 1)", self.backtrack_coeff));
        }
        Ok(())
    }
}

/// What one TRPO step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrpoStats {
    /// The full step's scale α (the reference's `Alpha`).
    pub alpha: f64,
    /// The accepted line-search index j, if any.
    pub accepted: Option<usize>,
    /// KL at the accepted candidate (0 if none).
    pub kl: f64,
    /// The loss at θ_old.
    pub loss: f64,
    /// The loss change of the step (0 if none was accepted).
    pub loss_delta: f64,
}

/// The TRPO policy step on the epoch `r` with advantages `advantage`; see the module
/// documentation. A non-finite gradient or step is an error with the policy left at θ_old.
///
/// # Shapes
/// `advantage`: `[r.size]`.
pub fn trpo_step(ac: &mut ActorCritic, r: &Rollout, advantage: &[f32], cfg: &TrpoConfig) -> Result<TrpoStats> {
    let n = r.size;
    if advantage.len() != n {
        return Err(Error::Shape(format!("{} advantages for a rollout of {n} steps", advantage.len())));
    }
    // 1. The old policy and the loss at θ_old; g = ∇(−mean(ratio·Â)).
    let theta_old = ac.policy.flat_params();
    let old = ac.old_policy(r);
    let before = ac.evaluate(r, &old, advantage);
    let g = ac.surrogate_gradient(r, &old, advantage, -1.0);
    if let Some(i) = g.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite { step: None, what: format!("TRPO policy gradient component {i}") });
    }
    // 2. x = F⁻¹g by conjugate gradient, and xᵀFx.
    let (x, xfx) = {
        let mut fvp = FisherVectorProduct::new(&ac.policy, &r.obs, n, cfg.damping);
        let x = conjugate_gradient(|v, out| fvp.apply(v, out), &g, cfg.cg_iters);
        let mut fx = vec![0.0; x.len()];
        fvp.apply(&x, &mut fx);
        let xfx: f64 = x.iter().zip(&fx).map(|(a, b)| a * b).sum();
        (x, xfx)
    };
    // 3. The step size of the KL model.
    let alpha = (2.0 * cfg.target_kl / (xfx + EPS)).sqrt();
    if !alpha.is_finite() || x.iter().any(|v| !v.is_finite()) {
        return Err(Error::NonFinite { step: None, what: format!("TRPO step (α {alpha}, xᵀFx {xfx})") });
    }
    // 4. Backtracking line search; revert if nothing is accepted.
    let mut stats = TrpoStats { alpha, accepted: None, kl: 0.0, loss: before.loss, loss_delta: 0.0 };
    let mut theta = vec![0.0f32; theta_old.len()];
    for j in 0..cfg.backtrack_iters {
        let step = alpha * cfg.backtrack_coeff.powi(j as i32);
        for ((t, o), xi) in theta.iter_mut().zip(&theta_old).zip(&x) {
            *t = (f64::from(*o) - step * xi) as f32;
        }
        ac.policy.set_flat_params(&theta)?;
        let point = ac.evaluate(r, &old, advantage);
        if point.kl <= cfg.target_kl && point.loss <= before.loss {
            stats = TrpoStats { accepted: Some(j), kl: point.kl, loss_delta: point.loss - before.loss, ..stats };
            break;
        }
    }
    if stats.accepted.is_none() || !ac.policy.is_finite() {
        ac.policy.set_flat_params(&theta_old)?;
    }
    Ok(stats)
}
