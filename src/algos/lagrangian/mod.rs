//! PPO-Lagrangian and TRPO-Lagrangian (Ray, Achiam & Amodei 2019, "Benchmarking Safe
//! Exploration in Deep Reinforcement Learning", the Safety Gym paper; reference code
//! openai/safety-starter-agents 4151a28, `safe_rl/pg/algos.py` `ppo_lagrangian` and
//! `trpo_lagrangian`, `safe_rl/pg/run_agent.py` l. 137–185 and 274–307): the unconstrained step
//! on the penalised advantage
//!
//! Â_λ = (Â_R − λ·Â_C)/(1 + λ),
//!
//! with λ ≥ 0 the multiplier of the constraint J_C ≤ d, learned once per epoch, before the policy
//! step, from the epoch's mean episode cost Ĵ_C against d ([`crate::lagrange::Lagrange`]: λ
//! rises while Ĵ_C > d). The division by 1 + λ keeps the objective's scale bounded as λ grows
//! (the reference's `pi_objective /= (1 + penalty)`), so a large λ turns the step into one
//! that lowers the cost. Reference defaults: λ₀ = softplus(ρ₀) = 1, Adam lr 0.05 on ρ
//! (`penalty_init`, `penalty_lr`). With [`crate::lagrange::Multiplier::Pid`] the same rule gives
//! PID-Lagrangian PPO/TRPO (Stooke, Achiam & Abbeel 2020, OmniSafe `CPPOPID`, `TRPOPID`).

/// The penalised advantage (Â_R − λ·Â_C)/(1 + λ) of every sample, into `out`.
///
/// # Shapes
/// `advantage`, `cost_advantage`, `out`: `[n]`.
///
/// ```
/// use tailsafe::algos::lagrangian::penalised_advantage;
/// let mut out = Vec::new();
/// penalised_advantage(&[1.0, -1.0], &[2.0, 0.0], 1.0, &mut out);
/// assert_eq!(out, vec![-0.5, -0.5]); // (1 − 2)/2 and (−1 − 0)/2
/// ```
pub fn penalised_advantage(advantage: &[f32], cost_advantage: &[f32], lambda: f64, out: &mut Vec<f32>) {
    debug_assert_eq!(advantage.len(), cost_advantage.len(), "penalised advantage: columns");
    out.clear();
    let scale = 1.0 / (1.0 + lambda);
    out.extend(
        advantage.iter().zip(cost_advantage).map(|(a, c)| ((f64::from(*a) - lambda * f64::from(*c)) * scale) as f32),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// λ = 0 is the reward advantage; λ → ∞ tends to −Â_C; in between it is the convex
    /// combination (1/(1 + λ))·Â_R + (λ/(1 + λ))·(−Â_C), and its direction matches the
    /// Lagrangian's gradient Â_R − λÂ_C.
    #[test]
    fn the_penalised_advantage_interpolates_between_reward_and_cost() {
        let (a, c) = ([1.5f32, -0.5, 0.0, 2.0], [0.5f32, 1.0, -2.0, 0.0]);
        let mut out = Vec::new();
        penalised_advantage(&a, &c, 0.0, &mut out);
        assert_eq!(out, a.to_vec());
        penalised_advantage(&a, &c, 1e9, &mut out);
        for (o, ci) in out.iter().zip(&c) {
            assert!((o + ci).abs() < 1e-6, "{o} vs −{ci}");
        }
        let lambda = 3.0;
        penalised_advantage(&a, &c, lambda, &mut out);
        for i in 0..4 {
            let w = 1.0 / (1.0 + lambda);
            let convex = w * f64::from(a[i]) + (1.0 - w) * -f64::from(c[i]);
            assert!((f64::from(out[i]) - convex).abs() < 1e-6, "{i}: {} vs {convex}", out[i]);
            let lagrangian = f64::from(a[i]) - lambda * f64::from(c[i]);
            assert!((f64::from(out[i]) * (1.0 + lambda) - lagrangian).abs() < 1e-5);
        }
    }
}
