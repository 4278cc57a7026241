//! Reward Constrained Policy Optimization (Tessler, Mankowitz & Mannor, ICLR 2019, "Reward
//! Constrained Policy Optimization", arXiv:1805.11074): the policy climbs the penalised reward
//! r − λ·c, whose value is learned by the critic, and λ ≥ 0 follows the constraint's violation,
//! on three timescales (the paper's Assumption 3 and Theorem 2):
//!
//! 1. the critic, fastest: V of the penalised reward;
//! 2. the actor: the policy step on its advantage;
//! 3. λ, slowest: λ ← max(0, λ + η_λ·(Ĵ_C − d)), with Ĵ_C the epoch's mean episode cost.
//!
//! The convergence argument needs η_λ = o(η_actor) and η_actor = o(η_critic): each level sees
//! the faster ones as converged. With constant step sizes that becomes an order of the per-epoch
//! moves, which [`RcpoConfig::check_timescales`] enforces. Adam moves a parameter by at most about
//! its learning rate per step, so the per-epoch moves are bounded by `vf_iters · vf_lr` (critic),
//! `ppo.epochs · ppo.pi_lr` (actor) and `lagrange.lr` (λ, one step per epoch); with the defaults
//! 80 · 1e-3 = 0.08 > 80 · 3e-4 = 0.024 > 0.01.
//!
//! ## The critic of the penalised reward
//! The value of r − λc is V_R − λV_C (the Bellman equation is linear in the reward, with the same
//! γ), and its GAE advantage is Â_R − λÂ_C (with the same γ and GAE λ), so the two value networks
//! of [`crate::algos::on_policy::ActorCritic`] serve as RCPO's critic and the step climbs
//! Â_R − λÂ_C — not divided by 1 + λ, unlike the Lagrangian methods of
//! [`crate::algos::lagrangian`]. The crate's Â_R is standardised and Â_C only centred, so λ is in
//! units of the reward advantage's standard deviation. The multiplier is the shared
//! [`crate::lagrange::Lagrange`] (by default projected, λ₀ = 0), whose Adam step on one scalar is
//! about ±`lr` per epoch (the paper uses plain projected gradient steps).
//!
//! The defaults of η_λ and λ₀ are this crate's choice for the epoch lengths here (the paper tunes
//! its step sizes per domain); the policy step is PPO's (the paper's MuJoCo experiments build on
//! PPO).

use crate::lagrange::{LagrangeConfig, Multiplier};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// RCPO's multiplier.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RcpoConfig {
    /// The multiplier λ: projected, λ₀ = 0, lr 0.01 (the slowest of the three timescales).
    pub lagrange: LagrangeConfig,
}

impl Default for RcpoConfig {
    fn default() -> Self {
        Self {
            lagrange: LagrangeConfig {
                initial: 0.0,
                lr: 0.01,
                multiplier: Multiplier::Projected,
                ..LagrangeConfig::default()
            },
        }
    }
}

impl RcpoConfig {
    /// The three timescales' order: the per-epoch moves `critic` (vf_iters · vf_lr) >
    /// `actor` (policy steps · pi_lr) > λ's lr. An error names the three values.
    pub fn check_timescales(&self, critic: f64, actor: f64) -> Result<()> {
        let lambda = self.lagrange.lr;
        if critic > actor && actor > lambda {
            Ok(())
        } else {
            Err(Error::InvalidConfig(format!(
                "RCPO needs the critic faster than the actor faster than λ (Tessler et al. 2019, Assumption 3): per-epoch \
                 moves critic vf_iters·vf_lr = {critic}, actor ppo.epochs·ppo.pi_lr = {actor}, λ rcpo.lagrange.lr = {lambda}"
            )))
        }
    }
}

/// The advantage of the penalised reward r − λc: Â_R − λ·Â_C, into `out`.
///
/// # Shapes
/// `advantage`, `cost_advantage`, `out`: `[n]`.
///
/// ```
/// use tailsafe::algos::rcpo::penalised_reward_advantage;
/// let mut out = Vec::new();
/// penalised_reward_advantage(&[1.0, -1.0], &[2.0, 0.5], 0.5, &mut out);
/// assert_eq!(out, vec![0.0, -1.25]);
/// ```
pub fn penalised_reward_advantage(advantage: &[f32], cost_advantage: &[f32], lambda: f64, out: &mut Vec<f32>) {
    debug_assert_eq!(advantage.len(), cost_advantage.len(), "RCPO advantage: columns");
    out.clear();
    out.extend(advantage.iter().zip(cost_advantage).map(|(a, c)| (f64::from(*a) - lambda * f64::from(*c)) as f32));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::buffer::rollout::gae;

    /// The defaults respect the order; each inversion is rejected, naming the values.
    #[test]
    fn the_timescales_are_ordered_critic_actor_lambda() {
        let cfg = RcpoConfig::default();
        // The on-policy defaults: vf_iters 80 × vf_lr 1e-3, ppo.epochs 80 × pi_lr 3e-4.
        let (critic, actor) = (80.0 * 1e-3, 80.0 * 3e-4);
        cfg.check_timescales(critic, actor).expect("the defaults are ordered");
        let err = cfg.check_timescales(actor, critic).expect_err("actor faster than the critic");
        assert!(err.to_string().contains("critic vf_iters·vf_lr = 0.0239"), "{err}");
        let slow_actor = RcpoConfig { lagrange: LagrangeConfig { lr: 0.05, ..cfg.lagrange } };
        let err = slow_actor.check_timescales(critic, actor).expect_err("λ faster than the actor");
        assert!(err.to_string().contains("λ rcpo.lagrange.lr = 0.05"), "{err}");
        assert!(cfg.check_timescales(critic, critic).is_err(), "equal rates are not an order");
    }

    /// Â_R − λÂ_C is the GAE advantage of the penalised reward r − λc under the critic
    /// V_R − λV_C, for raw (unstandardised) advantages: the linearity RCPO's critic relies on.
    #[test]
    fn the_penalised_advantage_is_the_gae_of_the_penalised_reward() {
        let (r, c) = ([1.0f32, 0.5, -0.2, 0.8], [0.0f32, 1.0, 1.0, 0.0]);
        let (v, vc) = ([0.3f32, 0.1, -0.4, 0.2], [0.5f32, 0.9, 0.6, 0.1]);
        let (gamma, lam, lambda) = (0.9, 0.8, 0.7);
        let (mut ar, mut ac, mut ret) = ([0.0f32; 4], [0.0f32; 4], [0.0f32; 4]);
        gae(&r, &v, 0.25, gamma, lam, &mut ar, &mut ret);
        gae(&c, &vc, 0.5, gamma, lam, &mut ac, &mut ret);
        let pr: Vec<f32> = r.iter().zip(&c).map(|(r, c)| r - lambda as f32 * c).collect();
        let pv: Vec<f32> = v.iter().zip(&vc).map(|(v, vc)| v - lambda as f32 * vc).collect();
        let mut ap = [0.0f32; 4];
        gae(&pr, &pv, 0.25 - lambda as f32 * 0.5, gamma, lam, &mut ap, &mut ret);
        let mut out = Vec::new();
        penalised_reward_advantage(&ar, &ac, lambda, &mut out);
        for i in 0..4 {
            assert!((out[i] - ap[i]).abs() < 1e-5, "{i}: {} vs {}", out[i], ap[i]);
        }
    }
}
