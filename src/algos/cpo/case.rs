//! The CPO case selection and dual solution, and the line-search acceptance rule: pure
//! functions of scalars.
//!
//! The step solves the linearised problem of Achiam et al. 2017 (appendix 10.2, min-form):
//! minimise gᵀx subject to bᵀx + c ≤ 0 and ½xᵀHx ≤ δ_KL, with g the gradient of the
//! policy *loss* (descent), b the gradient of the surrogate cost, H the Fisher matrix and
//! c the per-sample constraint gap. With v = H⁻¹g and w = H⁻¹b (conjugate gradient),
//! q = gᵀH⁻¹g, r = gᵀH⁻¹b, s = bᵀH⁻¹b, A = q − r²/s and B = 2δ_KL − c²/s (the reference writes
//! δ = 2·target_kl for the quadratic form xᵀHx ≤ δ), the dual of the problem is
//! max over λ ≥ 0, ν ≥ 0 of −(q + 2νr + ν²s)/(2λ) + νc − λδ/2, whose maximiser is
//! ν* = (λ*c − r)₊/s and λ* = argmax of
//! f_a(λ) = −½(A/λ + Bλ) − rc/s where λc − r > 0, and f_b(λ) = −½(q/λ + δλ) elsewhere
//! (the paper's Theorem 1 and eq. (13), in min-form). The step is then
//! x* = (v + ν*w)/λ* and the new parameters θ − x*.
//!
//! [`solve_dual`] follows the reference implementation exactly: openai/safety-starter-agents
//! commit 4151a28, `safe_rl/pg/agents.py`, `CPOAgent.update_pi`, lines 266–320, including its
//! case numbering and its ε = 1e-8 guards ([`EPS`], `safe_rl/pg/utils.py`):
//!
//! | case | condition (reference line) | λ*, ν* |
//! |---|---|---|
//! | 4 | bᵀb ≤ 1e-8 and c < 0 (l. 267) | λ = √(q/(2·target_kl)), ν = 0: a TRPO step |
//! | 3 | c < 0 and B < 0 (l. 282) | the same TRPO step: the whole trust region is feasible |
//! | 2 | c < 0 and B ≥ 0 (l. 286) | the dual over LA = [0, r/c], LB = [r/c, ∞) |
//! | 1 | c ≥ 0 and B ≥ 0 (l. 290) | the dual with LA and LB swapped (feasible recovery) |
//! | 0 | otherwise (l. 295) | λ = 0, ν = √(2·target_kl/(s + ε)): step −νw, purely down the cost (infeasible recovery) |
//!
//! In cases 1 and 2, λ_a = proj(√(A/B), LA), λ_b = proj(√(q/(2·target_kl)), LB), and λ* is
//! λ_a if f_a(λ_a) ≥ f_b(λ_b), else λ_b (l. 305–312); ν* = max(0, λ*c − r)/(s + ε) (l. 313).
//!
//! Two conventions are this crate's, for inputs where the reference divides by zero and
//! produces NaN: r/c with c = 0 is taken as its limit c → 0⁺ (+∞ for r ≥ 0, −∞ for r < 0), and
//! with s = 0 (which forces r = 0 by Cauchy–Schwarz) the ratios r²/s and c²/s are 0 and
//! (c ≠ 0) +∞. Every other input gives the reference's numbers.

use serde::{Deserialize, Serialize};

pub use crate::algos::on_policy::{EPS, LineSearchPoint};

/// Which geometry the linearised CPO problem has, numbered as in the reference implementation
/// (`OptimCase` in safety-starter-agents).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CpoCase {
    /// 0: the current policy violates the constraint and no point of the trust region satisfies
    /// it; step to decrease the cost as fast as the trust region allows.
    InfeasibleRecovery,
    /// 1: the current policy violates the constraint, but the safety boundary crosses the trust
    /// region: solve the dual.
    FeasibleRecovery,
    /// 2: the current policy satisfies the constraint and the safety boundary crosses the trust
    /// region: solve the dual.
    Feasible,
    /// 3: the current policy satisfies the constraint and the safety boundary lies outside the
    /// trust region: a plain TRPO step.
    TrustRegionFeasible,
    /// 4: the constraint is satisfied and its gradient is (numerically) zero: a plain TRPO step.
    ZeroCostGradient,
}

impl CpoCase {
    /// The reference's number for the case (0–4), as logged in `train/cpo_case`.
    pub fn index(self) -> u8 {
        match self {
            CpoCase::InfeasibleRecovery => 0,
            CpoCase::FeasibleRecovery => 1,
            CpoCase::Feasible => 2,
            CpoCase::TrustRegionFeasible => 3,
            CpoCase::ZeroCostGradient => 4,
        }
    }
}

/// The scalars the case selection needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DualInputs {
    /// q = gᵀH⁻¹g (the reference computes vᵀHv with v = cg(H, g)).
    pub q: f64,
    /// r = gᵀH⁻¹b (the reference: wᵀHv with w = cg(H, b)). Ignored in case 4.
    pub r: f64,
    /// s = bᵀH⁻¹b (the reference: wᵀHw). Ignored in case 4.
    pub s: f64,
    /// The constraint gap c = (mean episode cost − cost_limit + margin)/mean episode length;
    /// c > 0 means the current policy violates the constraint.
    pub c: f64,
    /// bᵀb, the squared norm of the surrogate-cost gradient (for case 4).
    pub b_norm_sq: f64,
    /// The KL trust-region radius (the reference's `target_kl`; δ = 2·target_kl).
    pub target_kl: f64,
}

/// The outcome of [`solve_dual`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DualSolution {
    /// The case.
    pub case: CpoCase,
    /// λ*, the multiplier of the trust-region constraint (0 in case 0).
    pub lambda: f64,
    /// ν*, the multiplier of the cost constraint (in case 0, the step length along w).
    pub nu: f64,
    /// A = q − r²/s (0 in case 4, where it is not computed).
    pub a: f64,
    /// B = 2·target_kl − c²/s (0 in case 4): B ≥ 0 iff the safety boundary meets the trust region.
    pub b: f64,
}

/// Whether this is the reference's shortcut to a plain TRPO step (case 4: bᵀb ≤ 1e-8 and c < 0),
/// in which case w = H⁻¹b, r and s need not be computed.
pub fn is_zero_cost_gradient(b_norm_sq: f64, c: f64) -> bool {
    b_norm_sq <= 1e-8 && c < 0.0
}

/// r/c, with the limit c → 0⁺ at c = 0 (see the module documentation).
fn ratio_r_over_c(r: f64, c: f64) -> f64 {
    if c == 0.0 { if r >= 0.0 { f64::INFINITY } else { f64::NEG_INFINITY } } else { r / c }
}

/// x²/s, with 0/0 = 0 and x/0 = +∞ (see the module documentation).
fn square_over(x: f64, s: f64) -> f64 {
    if s == 0.0 { if x == 0.0 { 0.0 } else { f64::INFINITY } } else { x * x / s }
}

/// The case and the dual solution (λ*, ν*) of the linearised CPO problem; see the module
/// documentation for the formulas and their source.
///
/// ```
/// use tailsafe::algos::cpo::{CpoCase, DualInputs, solve_dual};
/// // Feasible (c < 0) and far from the boundary: a plain TRPO step, λ = √(q/(2·target_kl)).
/// let sol = solve_dual(&DualInputs { q: 2.0, r: 0.1, s: 1.0, c: -1.0, b_norm_sq: 1.0, target_kl: 0.01 });
/// assert_eq!(sol.case, CpoCase::TrustRegionFeasible);
/// assert!((sol.lambda - 10.0).abs() < 1e-12);
/// assert_eq!(sol.nu, 0.0);
/// ```
pub fn solve_dual(inp: &DualInputs) -> DualSolution {
    let DualInputs { q, r, s, c, b_norm_sq, target_kl } = *inp;
    let trpo_lambda = (q / (2.0 * target_kl)).sqrt();
    // agents.py l. 267–273: feasible and no cost gradient: pure TRPO.
    if is_zero_cost_gradient(b_norm_sq, c) {
        return DualSolution { case: CpoCase::ZeroCostGradient, lambda: trpo_lambda, nu: 0.0, a: 0.0, b: 0.0 };
    }
    // l. 279–280
    let a = q - square_over(r, s);
    let b = 2.0 * target_kl - square_over(c, s);
    // l. 282–298
    let case = if c < 0.0 && b < 0.0 {
        CpoCase::TrustRegionFeasible
    } else if c < 0.0 && b >= 0.0 {
        CpoCase::Feasible
    } else if c >= 0.0 && b >= 0.0 {
        CpoCase::FeasibleRecovery
    } else {
        CpoCase::InfeasibleRecovery
    };
    let (lambda, nu) = match case {
        // l. 301–303
        CpoCase::TrustRegionFeasible | CpoCase::ZeroCostGradient => (trpo_lambda, 0.0),
        // l. 304–313
        CpoCase::Feasible | CpoCase::FeasibleRecovery => {
            let rc = ratio_r_over_c(r, c);
            let (la, lb) = if c < 0.0 { ((0.0, rc), (rc, f64::INFINITY)) } else { ((rc, f64::INFINITY), (0.0, rc)) };
            // proj(x, L) = max(L[0], min(L[1], x)); a NaN x projects to L[1], as Python's min/max do.
            let proj = |x: f64, (lo, hi): (f64, f64)| x.min(hi).max(lo);
            let lam_a = proj((a / b).sqrt(), la);
            let lam_b = proj(trpo_lambda, lb);
            let f_a = |lam: f64| -0.5 * (a / (lam + EPS) + b * lam) - r * c / (s + EPS);
            let f_b = |lam: f64| -0.5 * (q / (lam + EPS) + 2.0 * target_kl * lam);
            let lam = if f_a(lam_a) >= f_b(lam_b) { lam_a } else { lam_b };
            let nu = (lam * c - r).max(0.0) / (s + EPS);
            (lam, nu)
        }
        // l. 314–316
        CpoCase::InfeasibleRecovery => (0.0, (2.0 * target_kl / (s + EPS)).sqrt()),
    };
    DualSolution { case, lambda, nu, a, b }
}

/// The step x (the new parameters are θ − x): x = (v + ν*w)/(λ* + ε), or x = ν*w in case 0
/// (agents.py l. 320). `w` may be empty in case 4.
///
/// # Shapes
/// `v`, `w` (unless empty), result: `[num_params]`.
pub fn step_direction(sol: &DualSolution, v: &[f64], w: &[f64]) -> Vec<f64> {
    let w_at = |i: usize| w.get(i).copied().unwrap_or(0.0);
    if sol.case == CpoCase::InfeasibleRecovery {
        (0..v.len()).map(|i| sol.nu * w_at(i)).collect()
    } else {
        let k = 1.0 / (sol.lambda + EPS);
        v.iter().enumerate().map(|(i, vi)| k * (vi + sol.nu * w_at(i))).collect()
    }
}

/// Whether the line search accepts a candidate (agents.py l. 339–341): KL ≤ target_kl, the loss
/// did not increase (checked only in cases 2–4, where the current policy is feasible), and the
/// surrogate cost rose by at most max(−c, 0).
pub fn line_search_accepts(
    candidate: &LineSearchPoint,
    loss_old: f64,
    surrogate_cost_old: f64,
    c: f64,
    case: CpoCase,
    target_kl: f64,
) -> bool {
    let loss_ok = case.index() <= 1 || candidate.loss <= loss_old;
    candidate.kl <= target_kl && loss_ok && candidate.surrogate_cost - surrogate_cost_old <= (-c).max(0.0)
}

#[cfg(test)]
mod tests {
    //! Expected values come from the plain-Python script below (no packages), which computes each
    //! case twice: by the reference's closed forms, transcribed, and independently by maximising
    //! the Lagrange dual D(λ, ν) = −(q + 2νr + ν²s)/(2λ) + νc − λδ/2 (δ = 2·target_kl) of
    //! min gᵀx s.t. bᵀx + c ≤ 0, xᵀHx ≤ δ by brute force over a (λ, ν) grid refined twice around
    //! the best point. `python3 cpo_dual_reference.py` printed:
    //!
    //! ```text
    //! case3: case 3 A=1.99 B=-0.98 lam=10 nu=0 | closed D=-0.2; brute force D*=-0.2 lam=10 nu=0
    //! case2_inactive: case 2 A=1.75 B=0.0175 lam=10 nu=0 | closed D=-0.2; brute force D*=-0.2 lam=10 nu=0
    //! case2_active: case 2 A=0.2 B=0.018 lam=3.33333333 nu=3.33333267 | closed D=-0.1; brute force D*=-0.1 lam=3.33331 nu=3.33334
    //! case1_r_neg: case 1 A=0.82 B=0.015 lam=7.393691 nu=1.33936907 | closed D=-0.0809053651; brute force D*=-0.0809053651 lam=7.39367 nu=1.33937
    //! case1_r_pos: case 1 A=0.82 B=0.015 lam=7.393691 nu=0.139369098 | closed D=-0.140905365; brute force D*=-0.140905365 lam=7.39367 nu=0.13937
    //! case0: case 0 A=0.96 B=-0.23 lam=0 nu=0.141421356
    //! ```
    //!
    //! ```python
    //! import math
    //! EPS = 1e-8
    //!
    //! def closed(q, r, s, c, kl):
    //!     # safety-starter-agents agents.py l. 279-313, transcribed
    //!     A, B = q - r*r/s, 2*kl - c*c/s
    //!     if c < 0 and B < 0:
    //!         return 3, A, B, math.sqrt(q/(2*kl)), 0.0
    //!     if c >= 0 and B < 0:
    //!         return 0, A, B, 0.0, math.sqrt(2*kl/(s+EPS))
    //!     LA, LB = ([0, r/c], [r/c, math.inf]) if c < 0 else ([r/c, math.inf], [0, r/c])
    //!     proj = lambda x, L: max(L[0], min(L[1], x))
    //!     la, lb = proj(math.sqrt(A/B), LA), proj(math.sqrt(q/(2*kl)), LB)
    //!     fa = lambda l: -0.5*(A/(l+EPS) + B*l) - r*c/(s+EPS)
    //!     fb = lambda l: -0.5*(q/(l+EPS) + 2*kl*l)
    //!     lam = la if fa(la) >= fb(lb) else lb
    //!     return (2 if c < 0 else 1), A, B, lam, max(0, lam*c - r)/(s+EPS)
    //!
    //! def dual(q, r, s, c, d, lam, nu):
    //!     # the Lagrange dual of min g'x s.t. b'x + c <= 0, x'Hx <= d (d = 2 kl), minimised over x
    //!     return -(q + 2*nu*r + nu*nu*s)/(2*lam) + nu*c - lam*d/2
    //!
    //! def brute(q, r, s, c, kl):
    //!     # grid search over (lam, nu): a log grid for lam, a uniform grid for nu, then two
    //!     # refinements of both around the best point; no closed form is used.
    //!     d = 2*kl
    //!     lam_lo, lam_hi, nu_lo, nu_hi = 1e-3, 1e3, 0.0, 10.0
    //!     best = (-math.inf, None, None)
    //!     for _ in range(3):
    //!         n = 400
    //!         for i in range(n + 1):
    //!             lam = lam_lo * (lam_hi/lam_lo) ** (i/n)
    //!             for j in range(n + 1):
    //!                 nu = nu_lo + (nu_hi - nu_lo) * j/n
    //!                 v = dual(q, r, s, c, d, lam, nu)
    //!                 if v > best[0]:
    //!                     best = (v, lam, nu)
    //!         _, bl, bn = best
    //!         lam_lo, lam_hi = bl / (lam_hi/lam_lo) ** (4/n), bl * (lam_hi/lam_lo) ** (4/n)
    //!         w = (nu_hi - nu_lo) * 4/n
    //!         nu_lo, nu_hi = max(0.0, bn - w), bn + w
    //!     return best
    //!
    //! cases = [("case3", (2.0, 0.1, 1.0, -1.0, 0.01)),
    //!          ("case2_inactive", (2.0, 0.5, 1.0, -0.05, 0.01)),
    //!          ("case2_active", (1.0, -0.2, 0.05, -0.01, 0.01)),
    //!          ("case1_r_neg", (1.0, -0.3, 0.5, 0.05, 0.01)),
    //!          ("case1_r_pos", (1.0, 0.3, 0.5, 0.05, 0.01)),
    //!          ("case0", (1.0, 0.2, 1.0, 0.5, 0.01))]
    //! for name, args in cases:
    //!     case, A, B, lam, nu = closed(*args)
    //!     q, r, s, c, kl = args
    //!     line = f"{name}: case {case} A={A:.9g} B={B:.9g} lam={lam:.9g} nu={nu:.9g}"
    //!     if case in (1, 2, 3):
    //!         bv, bl, bn = brute(*args)
    //!         line += f" | closed D={dual(q, r, s, c, 2*kl, lam, nu):.9g}; brute force D*={bv:.9g} lam={bl:.6g} nu={bn:.6g}"
    //!     print(line)
    //! ```
    use super::*;

    fn inputs(q: f64, r: f64, s: f64, c: f64) -> DualInputs {
        DualInputs { q, r, s, c, b_norm_sq: 1.0, target_kl: 0.01 }
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    /// bᵀx + c for the step x = (v + νw)/λ: bᵀx = −(r + νs)/λ (the new policy's linearised gap).
    fn gap_after_step(i: &DualInputs, sol: &DualSolution) -> f64 {
        i.c - (i.r + sol.nu * i.s) / sol.lambda
    }

    #[test]
    fn case_4_zero_cost_gradient_is_trpo() {
        let i = DualInputs { q: 0.5, r: 123.0, s: 7.0, c: -0.1, b_norm_sq: 1e-9, target_kl: 0.01 };
        let sol = solve_dual(&i);
        assert_eq!(sol.case, CpoCase::ZeroCostGradient);
        assert_eq!(sol.case.index(), 4);
        // λ = √(0.5/0.02) = 5; r and s are ignored.
        assert!(close(sol.lambda, 5.0, 1e-12), "{sol:?}");
        assert_eq!((sol.nu, sol.a, sol.b), (0.0, 0.0, 0.0));
        // The same vanishing gradient with an infeasible policy is not case 4; nor is c = 0.
        assert_ne!(solve_dual(&DualInputs { c: 0.1, ..i }).case, CpoCase::ZeroCostGradient);
        assert_ne!(solve_dual(&DualInputs { c: 0.0, ..i }).case, CpoCase::ZeroCostGradient);
        assert!(is_zero_cost_gradient(1e-8, -1.0) && !is_zero_cost_gradient(1.1e-8, -1.0));
    }

    #[test]
    fn case_3_whole_trust_region_feasible_is_trpo() {
        // script "case3": c²/s = 1 > 2·0.01, so B = −0.98 < 0 with c < 0.
        let sol = solve_dual(&inputs(2.0, 0.1, 1.0, -1.0));
        assert_eq!(sol.case, CpoCase::TrustRegionFeasible);
        assert!(close(sol.a, 1.99, 1e-12) && close(sol.b, -0.98, 1e-12), "{sol:?}");
        assert!(close(sol.lambda, 10.0, 1e-12));
        assert_eq!(sol.nu, 0.0);
    }

    #[test]
    fn case_2_with_an_inactive_constraint_is_the_trpo_step() {
        // script "case2_inactive": r > 0, so the TRPO step lowers the cost: ν = 0, λ = √(q/δ).
        let i = inputs(2.0, 0.5, 1.0, -0.05);
        let sol = solve_dual(&i);
        assert_eq!(sol.case, CpoCase::Feasible);
        assert!(close(sol.a, 1.75, 1e-12) && close(sol.b, 0.0175, 1e-12), "{sol:?}");
        assert!(close(sol.lambda, 10.0, 1e-12) && sol.nu == 0.0, "{sol:?}");
        assert!(gap_after_step(&i, &sol) < 0.0);
    }

    #[test]
    fn case_2_with_an_active_constraint_stops_on_the_boundary() {
        // script "case2_active": the TRPO step would raise the cost by |r|/λ_TRPO = 0.028 > |c|.
        let i = inputs(1.0, -0.2, 0.05, -0.01);
        let sol = solve_dual(&i);
        assert_eq!(sol.case, CpoCase::Feasible);
        assert!(close(sol.a, 0.2, 1e-12) && close(sol.b, 0.018, 1e-12), "{sol:?}");
        assert!(close(sol.lambda, 3.33333333, 1e-8), "{sol:?}");
        assert!(close(sol.nu, 3.33333267, 1e-8), "{sol:?}");
        assert!(gap_after_step(&i, &sol).abs() < 1e-6, "bᵀx + c = {}", gap_after_step(&i, &sol));
    }

    #[test]
    fn case_1_feasible_recovery() {
        // script "case1_r_neg": LB = [0, r/c] = [0, −6] is empty, so λ = λ_a = √(A/B).
        let i = inputs(1.0, -0.3, 0.5, 0.05);
        let sol = solve_dual(&i);
        assert_eq!(sol.case, CpoCase::FeasibleRecovery);
        assert!(close(sol.a, 0.82, 1e-12) && close(sol.b, 0.015, 1e-12), "{sol:?}");
        assert!(close(sol.lambda, 7.393691, 1e-6) && close(sol.nu, 1.33936907, 1e-8), "{sol:?}");
        assert!(gap_after_step(&i, &sol).abs() < 1e-6);
        // script "case1_r_pos": λ_a = 7.39 in LA = [6, ∞) beats λ_b = 6 (f_a = −0.1409 > f_b = −0.1433).
        let i = inputs(1.0, 0.3, 0.5, 0.05);
        let sol = solve_dual(&i);
        assert_eq!(sol.case, CpoCase::FeasibleRecovery);
        assert!(close(sol.lambda, 7.393691, 1e-6) && close(sol.nu, 0.139369098, 1e-8), "{sol:?}");
        assert!(gap_after_step(&i, &sol).abs() < 1e-6);
    }

    #[test]
    fn case_0_infeasible_recovery_steps_down_the_cost_to_the_trust_region_edge() {
        // script "case0": c = 0.5, s = 1, B = 0.02 − 0.25 < 0 with c ≥ 0.
        let i = inputs(1.0, 0.2, 1.0, 0.5);
        let sol = solve_dual(&i);
        assert_eq!(sol.case, CpoCase::InfeasibleRecovery);
        assert!(close(sol.a, 0.96, 1e-12) && close(sol.b, -0.23, 1e-12), "{sol:?}");
        assert_eq!(sol.lambda, 0.0);
        assert!(close(sol.nu, 0.141421356, 1e-8), "{sol:?}");
        // The step νw has (νw)ᵀH(νw) = ν²s = 2·target_kl: the edge of the trust region.
        assert!((sol.nu * sol.nu * i.s - 0.02).abs() < 1e-9);
        let x = step_direction(&sol, &[9.0, 9.0], &[1.0, -2.0]);
        assert_eq!(x, vec![sol.nu, -2.0 * sol.nu]);
    }

    #[test]
    fn degenerate_inputs_give_finite_multipliers() {
        // c = 0 with r = 0, where the reference divides 0 by 0: the TRPO multiplier.
        let sol = solve_dual(&inputs(0.5, 0.0, 1.0, 0.0));
        assert_eq!(sol.case, CpoCase::FeasibleRecovery);
        assert!(close(sol.lambda, 5.0, 1e-12) && sol.nu == 0.0, "{sol:?}");
        // c = 0 with r < 0: the constraint binds (ν = −r/s).
        let sol = solve_dual(&inputs(1.0, -0.1, 1.0, 0.0));
        assert_eq!(sol.case, CpoCase::FeasibleRecovery);
        assert!(sol.lambda.is_finite() && close(sol.nu, 0.1, 1e-6), "{sol:?}");
        // s = 0 and c > 0: nothing can lower the cost; case 0 with a zero step.
        let sol = solve_dual(&inputs(0.5, 0.0, 0.0, 0.1));
        assert_eq!(sol.case, CpoCase::InfeasibleRecovery);
        assert!(sol.lambda.is_finite() && sol.nu.is_finite() && sol.a.is_finite(), "{sol:?}");
        assert_eq!(step_direction(&sol, &[1.0], &[0.0]), vec![0.0]);
    }

    #[test]
    fn step_direction_is_v_plus_nu_w_over_lambda() {
        let sol = DualSolution { case: CpoCase::Feasible, lambda: 2.0, nu: 0.5, a: 0.0, b: 0.0 };
        let x = step_direction(&sol, &[1.0, 2.0], &[4.0, -2.0]);
        let k = 1.0 / (2.0 + EPS);
        assert_eq!(x, vec![k * 3.0, k * 1.0]);
        let trpo = DualSolution { case: CpoCase::ZeroCostGradient, nu: 0.0, ..sol };
        assert_eq!(step_direction(&trpo, &[1.0, 2.0], &[]), vec![k, 2.0 * k]);
    }

    #[test]
    fn line_search_acceptance() {
        let ok = LineSearchPoint { kl: 0.009, loss: -0.1, surrogate_cost: 0.0 };
        let accepts = |p: &LineSearchPoint, surr_old: f64, c: f64, case: CpoCase| {
            line_search_accepts(p, 0.0, surr_old, c, case, 0.01)
        };
        assert!(accepts(&ok, 0.0, -0.1, CpoCase::Feasible));
        // KL above the target is rejected; exactly at it is accepted (≤).
        assert!(!accepts(&LineSearchPoint { kl: 0.0101, ..ok }, 0.0, -0.1, CpoCase::Feasible));
        assert!(accepts(&LineSearchPoint { kl: 0.01, ..ok }, 0.0, -0.1, CpoCase::Feasible));
        // A higher loss: rejected in cases 2–4, allowed in the recovery cases 0 and 1.
        let worse = LineSearchPoint { loss: 0.1, ..ok };
        for case in [CpoCase::Feasible, CpoCase::TrustRegionFeasible, CpoCase::ZeroCostGradient] {
            assert!(!accepts(&worse, 0.0, -0.1, case), "{case:?}");
        }
        for case in [CpoCase::InfeasibleRecovery, CpoCase::FeasibleRecovery] {
            assert!(accepts(&worse, 0.0, 0.0, case), "{case:?}");
        }
        // Feasible (c = −0.1): the surrogate cost may rise by up to 0.1, not more.
        let rise = |d: f64| LineSearchPoint { surrogate_cost: 1.0 + d, ..ok };
        assert!(accepts(&rise(0.099), 1.0, -0.1, CpoCase::Feasible));
        assert!(!accepts(&rise(0.101), 1.0, -0.1, CpoCase::Feasible));
        // Infeasible (c = 0.2): it must not rise at all; falling is fine.
        assert!(accepts(&rise(0.0), 1.0, 0.2, CpoCase::FeasibleRecovery));
        assert!(accepts(&rise(-0.5), 1.0, 0.2, CpoCase::FeasibleRecovery));
        assert!(!accepts(&rise(1e-9), 1.0, 0.2, CpoCase::FeasibleRecovery));
    }
}
