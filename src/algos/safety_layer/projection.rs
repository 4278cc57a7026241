//! The safety layer's projection: the action closest to the learner's that the linearised
//! constraints allow.
//!
//! Each constraint signal i gives one half-space of actions, w_iᵀx ≤ b_i, from its linear model
//! c_i(s) + f_i(s) + w_i(s)ᵀx ≤ C_i (so b_i = C_i − c_i(s) − f_i(s); [`super::model`]). The safe
//! action solves the quadratic program
//!
//! ```text
//! a* = argmin_x ½‖x − a‖²   subject to   w_iᵀx ≤ b_i for every signal i
//! ```
//!
//! ([`ProjectionRule`]):
//! - **most violated** (Dalal et al. 2018, eq. 6 and §4's assumption that at most one constraint is
//!   active at a time): λ_i = max(0, (w_iᵀa − b_i)/(w_iᵀw_i)) for every signal, and only the
//!   largest is applied, a* = a − λ_{i*}·w_{i*} with i* = argmax λ_i; then a* is clipped into the
//!   action box. With one active constraint and no active bound this is the exact solution; with
//!   two it corrects the worse one and may leave the other violated (that is how the paper
//!   resolves conflicts, and why it assumes they are rare);
//! - **exact**: the quadratic program itself with the action box's faces as further half-spaces,
//!   solved by enumerating active sets (every set of at most `dim` constraints, smallest first:
//!   the first whose KKT point is feasible with non-negative multipliers is the unique optimum).
//!   When the linearised constraints and the box have no common point, it falls back to the
//!   most-violated rule and says so ([`Projection::infeasible`]).
//!
//! A signal whose action gradient is zero (w_iᵀw_i below 1e-12) cannot be moved by the action; it is
//! left out of the program and reported in [`Projection::uncontrollable`].

use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// How several constraints are resolved (see the module documentation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProjectionRule {
    /// Dalal et al.'s closed form: correct along the most violated constraint only, then clip.
    #[default]
    MostViolated,
    /// The quadratic program over every constraint and the action box, solved exactly.
    Exact,
}

/// The most half-spaces (signals plus twice the action dimension) the exact rule enumerates.
pub const MAX_EXACT_CONSTRAINTS: usize = 24;

/// Below this squared norm an action gradient counts as zero.
const NEGLIGIBLE_GRADIENT: f64 = 1e-12;

/// The outcome of one projection.
#[derive(Clone, Debug, PartialEq)]
pub struct Projection {
    /// The safe action, inside the action box.
    pub action: Vec<f64>,
    /// Whether it differs from the learner's action (clipping a finite out-of-range action into
    /// the box does not count: the environment would clip it too).
    pub intervened: bool,
    /// The signal the most-violated rule corrected along, if it corrected any.
    pub corrected: Option<usize>,
    /// The exact rule found no action satisfying every linearised constraint within the box and
    /// fell back to the most-violated rule.
    pub infeasible: bool,
    /// Signals left out because the action does not move them (w_iᵀw_i ≈ 0) while they predict
    /// a violation.
    pub uncontrollable: Vec<usize>,
}

/// One linearised constraint wᵀx ≤ b.
#[derive(Clone, Debug, PartialEq)]
pub struct HalfSpace {
    /// The action gradient w.
    pub normal: Vec<f64>,
    /// The bound b.
    pub bound: f64,
}

/// Project `action` onto the half-spaces `constraints` within the box [`low`, `high`] with `rule`.
/// A finite action outside the box is first clipped into it, as the environment would clip it:
/// the projection starts from the action the environment would have taken.
///
/// ```
/// use tailsafe::algos::safety_layer::{HalfSpace, ProjectionRule, project};
/// // One constraint x₀ + x₁ ≤ 0 and the action (0.5, 0.5): the closest safe action is (0, 0).
/// let c = [HalfSpace { normal: vec![1.0, 1.0], bound: 0.0 }];
/// let p = project(&[0.5, 0.5], &c, &[-1.0, -1.0], &[1.0, 1.0], ProjectionRule::MostViolated)?;
/// assert!(p.intervened && p.action.iter().all(|v| v.abs() < 1e-12));
/// # Ok::<(), tailsafe::Error>(())
/// ```
pub fn project(
    action: &[f64],
    constraints: &[HalfSpace],
    low: &[f64],
    high: &[f64],
    rule: ProjectionRule,
) -> Result<Projection> {
    let n = action.len();
    if low.len() != n || high.len() != n {
        return Err(Error::Shape(format!(
            "projection: action of length {n} with bounds of lengths {} and {}",
            low.len(),
            high.len()
        )));
    }
    if let Some(i) = (0..n).find(|&i| !(action[i].is_finite() && low[i].is_finite() && high[i].is_finite())) {
        return Err(Error::InvalidArgument(format!(
            "projection: action component {i} is {} with bounds [{}, {}]; all must be finite",
            action[i], low[i], high[i]
        )));
    }
    for (i, c) in constraints.iter().enumerate() {
        if c.normal.len() != n {
            return Err(Error::Shape(format!(
                "projection: constraint {i} has a gradient of length {} for an action of length {n}",
                c.normal.len()
            )));
        }
        if !(c.bound.is_finite() && c.normal.iter().all(|w| w.is_finite())) {
            return Err(Error::InvalidArgument(format!(
                "projection: constraint {i} is not finite (gradient {:?}, bound {})",
                c.normal, c.bound
            )));
        }
    }
    let clipped: Vec<f64> = (0..n).map(|i| action[i].clamp(low[i], high[i])).collect();
    let mut uncontrollable = Vec::new();
    let mut active = Vec::new();
    for (i, c) in constraints.iter().enumerate() {
        if dot(&c.normal, &c.normal) < NEGLIGIBLE_GRADIENT {
            if dot(&c.normal, &clipped) > c.bound {
                uncontrollable.push(i);
            }
        } else {
            active.push(i);
        }
    }
    let controllable: Vec<&HalfSpace> = active.iter().map(|&i| &constraints[i]).collect();
    let (safe, corrected, infeasible) = match rule {
        ProjectionRule::MostViolated => {
            let (x, k) = most_violated(&clipped, &controllable, low, high);
            (x, k.map(|k| active[k]), false)
        }
        ProjectionRule::Exact => match exact(&clipped, &controllable, low, high)? {
            Some(x) => (x, None, false),
            None => {
                let (x, k) = most_violated(&clipped, &controllable, low, high);
                (x, k.map(|k| active[k]), true)
            }
        },
    };
    let intervened = safe.iter().zip(&clipped).any(|(a, b)| a != b);
    Ok(Projection { action: safe, intervened, corrected, infeasible, uncontrollable })
}

/// Dalal et al.'s rule on `a` (already in the box): the correction along the constraint with the
/// largest multiplier, then clipped into the box; also returns that constraint's index.
fn most_violated(a: &[f64], constraints: &[&HalfSpace], low: &[f64], high: &[f64]) -> (Vec<f64>, Option<usize>) {
    let mut best: Option<(usize, f64)> = None;
    for (i, c) in constraints.iter().enumerate() {
        let lambda = ((dot(&c.normal, a) - c.bound) / dot(&c.normal, &c.normal)).max(0.0);
        if lambda > 0.0 && best.is_none_or(|(_, l)| lambda > l) {
            best = Some((i, lambda));
        }
    }
    match best {
        None => (a.to_vec(), None),
        Some((i, lambda)) => {
            let w = &constraints[i].normal;
            let x = (0..a.len()).map(|j| (a[j] - lambda * w[j]).clamp(low[j], high[j])).collect();
            (x, Some(i))
        }
    }
}

/// The exact projection of `a` onto the constraints and the box, or `None` when they have no
/// common point.
fn exact(a: &[f64], constraints: &[&HalfSpace], low: &[f64], high: &[f64]) -> Result<Option<Vec<f64>>> {
    let n = a.len();
    // Every half-space as (normal, bound): the signals', then xⱼ ≤ highⱼ and −xⱼ ≤ −lowⱼ.
    let mut rows: Vec<(Vec<f64>, f64)> = constraints.iter().map(|c| (c.normal.clone(), c.bound)).collect();
    for j in 0..n {
        let mut e = vec![0.0; n];
        e[j] = 1.0;
        rows.push((e.clone(), high[j]));
        e[j] = -1.0;
        rows.push((e, -low[j]));
    }
    let m = rows.len();
    if m > MAX_EXACT_CONSTRAINTS {
        return Err(Error::InvalidConfig(format!(
            "the exact projection enumerates active sets of at most {MAX_EXACT_CONSTRAINTS} half-spaces; this one has \
             {m} ({} signals, {n} action dimensions): use the most-violated rule",
            constraints.len()
        )));
    }
    let scale =
        1.0 + rows.iter().map(|(w, b)| b.abs().max(w.iter().fold(0.0f64, |s, v| s.max(v.abs())))).fold(0.0, f64::max);
    let tol = 1e-9 * scale;
    let feasible = |x: &[f64]| rows.iter().all(|(w, b)| dot(w, x) <= b + tol);
    if feasible(a) {
        return Ok(Some(a.to_vec()));
    }
    for size in 1..=n.min(m) {
        let mut subset: Vec<usize> = (0..size).collect();
        loop {
            if let Some(x) = kkt_point(a, &rows, &subset, tol)
                && feasible(&x)
            {
                return Ok(Some(x.iter().enumerate().map(|(j, v)| v.clamp(low[j], high[j])).collect()));
            }
            if !next_subset(&mut subset, m) {
                break;
            }
        }
    }
    Ok(None)
}

/// The point a − A_Sᵀμ with A_S·x = b_S on the active set `subset`, if the system is regular and
/// every multiplier μ is non-negative.
fn kkt_point(a: &[f64], rows: &[(Vec<f64>, f64)], subset: &[usize], tol: f64) -> Option<Vec<f64>> {
    let k = subset.len();
    // G μ = A_S a − b_S with G = A_S A_Sᵀ.
    let mut g = vec![0.0; k * k];
    let mut r = vec![0.0; k];
    for (p, &i) in subset.iter().enumerate() {
        for (q, &j) in subset.iter().enumerate() {
            g[p * k + q] = dot(&rows[i].0, &rows[j].0);
        }
        r[p] = dot(&rows[i].0, a) - rows[i].1;
    }
    let mu = solve(&mut g, &mut r, k)?;
    if mu.iter().any(|m| *m < -tol) {
        return None;
    }
    let mut x = a.to_vec();
    for (p, &i) in subset.iter().enumerate() {
        for (xj, wj) in x.iter_mut().zip(&rows[i].0) {
            *xj -= mu[p] * wj;
        }
    }
    Some(x)
}

/// Gaussian elimination with partial pivoting on the `k`×`k` system `g`·μ = `r`; `None` when it is
/// (numerically) singular.
fn solve(g: &mut [f64], r: &mut [f64], k: usize) -> Option<Vec<f64>> {
    let norm = g.iter().fold(0.0f64, |s, v| s.max(v.abs())).max(1e-300);
    for col in 0..k {
        let pivot = (col..k).max_by(|&x, &y| g[x * k + col].abs().total_cmp(&g[y * k + col].abs()))?;
        if g[pivot * k + col].abs() < 1e-10 * norm {
            return None;
        }
        if pivot != col {
            for c in 0..k {
                g.swap(pivot * k + c, col * k + c);
            }
            r.swap(pivot, col);
        }
        for row in col + 1..k {
            let f = g[row * k + col] / g[col * k + col];
            for c in col..k {
                g[row * k + c] -= f * g[col * k + c];
            }
            r[row] -= f * r[col];
        }
    }
    let mut mu = vec![0.0; k];
    for row in (0..k).rev() {
        let tail: f64 = (row + 1..k).map(|c| g[row * k + c] * mu[c]).sum();
        mu[row] = (r[row] - tail) / g[row * k + row];
    }
    mu.iter().all(|v| v.is_finite()).then_some(mu)
}

/// The next `subset.len()`-subset of `0..m` in lexicographic order; false after the last.
fn next_subset(subset: &mut [usize], m: usize) -> bool {
    let k = subset.len();
    let Some(i) = (0..k).rev().find(|&i| subset[i] < m - k + i) else { return false };
    subset[i] += 1;
    for j in i + 1..k {
        subset[j] = subset[j - 1] + 1;
    }
    true
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::Rng;

    /// The QP by brute force in two dimensions: the feasible point of a fine grid over the box
    /// closest to `a`, refined on a finer grid around it. Returns the least squared distance.
    fn brute_force(a: &[f64], cs: &[HalfSpace], low: &[f64], high: &[f64]) -> Option<f64> {
        let ok = |x: &[f64]| cs.iter().all(|c| dot(&c.normal, x) <= c.bound + 1e-12);
        let dist = |x: &[f64]| (x[0] - a[0]).powi(2) + (x[1] - a[1]).powi(2);
        let mut best: Option<(f64, [f64; 2])> = None;
        let (mut lo, mut hi) = ([low[0], low[1]], [high[0], high[1]]);
        for _ in 0..4 {
            let k = 400;
            for i in 0..=k {
                for j in 0..=k {
                    let x =
                        [lo[0] + (hi[0] - lo[0]) * i as f64 / k as f64, lo[1] + (hi[1] - lo[1]) * j as f64 / k as f64];
                    if ok(&x) && best.is_none_or(|(d, _)| dist(&x) < d) {
                        best = Some((dist(&x), x));
                    }
                }
            }
            let (_, x) = best?;
            let span = [(hi[0] - lo[0]) / 20.0, (hi[1] - lo[1]) / 20.0];
            lo = [(x[0] - span[0]).max(low[0]), (x[1] - span[1]).max(low[1])];
            hi = [(x[0] + span[0]).min(high[0]), (x[1] + span[1]).min(high[1])];
        }
        best.map(|(d, _)| d)
    }

    fn random_instance(rng: &mut Rng, signals: usize) -> (Vec<f64>, Vec<HalfSpace>) {
        let a = vec![rng.uniform_range(-1.5, 1.5), rng.uniform_range(-1.5, 1.5)];
        let cs = (0..signals)
            .map(|_| HalfSpace {
                normal: vec![rng.uniform_range(-1.0, 1.0), rng.uniform_range(-1.0, 1.0)],
                bound: rng.uniform_range(-0.5, 0.5),
            })
            .collect();
        (a, cs)
    }

    #[test]
    fn the_exact_rule_matches_a_brute_force_qp_on_random_instances() -> Result<()> {
        let (low, high) = ([-1.0, -1.0], [1.0, 1.0]);
        let mut rng = Rng::seed_from(7);
        let (mut solved, mut infeasible) = (0, 0);
        for t in 0..150 {
            let (raw, cs) = random_instance(&mut rng, 1 + t % 3);
            let p = project(&raw, &cs, &low, &high, ProjectionRule::Exact)?;
            // The QP starts from the action the environment would take: the clipped one.
            let a: Vec<f64> = raw.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
            assert!(p.action.iter().zip(&low).zip(&high).all(|((x, l), h)| x >= l && x <= h), "{p:?}");
            match brute_force(&a, &cs, &low, &high) {
                Some(best) => {
                    assert!(!p.infeasible, "instance {t}: brute force found a point, the projection none");
                    assert!(cs.iter().all(|c| dot(&c.normal, &p.action) <= c.bound + 1e-7), "instance {t}: {p:?}");
                    let d = (p.action[0] - a[0]).powi(2) + (p.action[1] - a[1]).powi(2);
                    assert!(d <= best + 1e-6, "instance {t}: projection at distance² {d}, brute force {best}");
                    assert!(d >= best - 1e-4, "instance {t}: projection {d} beats the grid's {best} by too much");
                    solved += 1;
                }
                None => {
                    assert!(p.infeasible, "instance {t}: no feasible grid point, yet {p:?}");
                    infeasible += 1;
                }
            }
        }
        assert!(solved > 100, "{solved} solved, {infeasible} infeasible");
        Ok(())
    }

    #[test]
    fn the_closed_form_is_the_qp_for_one_constraint_inside_the_box() -> Result<()> {
        // Dalal et al.'s a* = a − λ*w with λ* = max(0, (wᵀa − b)/wᵀw): with one signal and a
        // box wide enough never to bind, it is the brute-force optimum.
        let (low, high) = ([-10.0, -10.0], [10.0, 10.0]);
        let mut rng = Rng::seed_from(3);
        for t in 0..60 {
            let (a, cs) = random_instance(&mut rng, 1);
            let p = project(&a, &cs, &low, &high, ProjectionRule::MostViolated)?;
            let q = project(&a, &cs, &low, &high, ProjectionRule::Exact)?;
            let best = brute_force(&a, &cs, &low, &high).expect("one half-space meets a wide box");
            let d = (p.action[0] - a[0]).powi(2) + (p.action[1] - a[1]).powi(2);
            assert!((d - best).abs() < 1e-4 * (1.0 + best), "instance {t}: closed form {d}, brute force {best}");
            assert!(p.action.iter().zip(&q.action).all(|(x, y)| (x - y).abs() < 1e-9), "instance {t}");
            let violated = dot(&cs[0].normal, &a) > cs[0].bound;
            assert_eq!(p.intervened, violated, "instance {t}");
        }
        Ok(())
    }

    #[test]
    fn the_most_violated_rule_corrects_one_constraint_of_two() -> Result<()> {
        // x₀ ≤ 0 and x₁ ≤ 0 from a = (0.5, 0.2): the paper's rule fixes x₀ (λ 0.5) and leaves x₁.
        let cs = [HalfSpace { normal: vec![1.0, 0.0], bound: 0.0 }, HalfSpace { normal: vec![0.0, 1.0], bound: 0.0 }];
        let (low, high) = ([-1.0, -1.0], [1.0, 1.0]);
        let p = project(&[0.5, 0.2], &cs, &low, &high, ProjectionRule::MostViolated)?;
        assert_eq!((p.corrected, p.action.clone()), (Some(0), vec![0.0, 0.2]));
        let q = project(&[0.5, 0.2], &cs, &low, &high, ProjectionRule::Exact)?;
        assert_eq!(q.action, vec![0.0, 0.0]);
        Ok(())
    }

    #[test]
    fn bad_and_degenerate_inputs_are_named_or_reported() -> Result<()> {
        let cs = [HalfSpace { normal: vec![1.0, 0.0], bound: 0.0 }];
        let err = project(&[f64::NAN, 0.0], &cs, &[-1.0, -1.0], &[1.0, 1.0], ProjectionRule::Exact).expect_err("NaN");
        assert!(err.to_string().contains("component 0 is NaN"), "{err}");
        let err = project(&[0.0], &cs, &[-1.0], &[1.0], ProjectionRule::Exact).expect_err("length");
        assert!(err.to_string().contains("length 2"), "{err}");
        let flat = [HalfSpace { normal: vec![0.0, 0.0], bound: -1.0 }];
        let p = project(&[0.3, 0.3], &flat, &[-1.0, -1.0], &[1.0, 1.0], ProjectionRule::MostViolated)?;
        assert_eq!((p.uncontrollable.clone(), p.intervened), (vec![0], false));
        // x₀ ≤ −2 cannot hold inside [−1, 1]: the exact rule falls back and says so.
        let out = [HalfSpace { normal: vec![1.0, 0.0], bound: -2.0 }];
        let p = project(&[0.5, 0.0], &out, &[-1.0, -1.0], &[1.0, 1.0], ProjectionRule::Exact)?;
        assert!(p.infeasible && p.action == vec![-1.0, 0.0], "{p:?}");
        Ok(())
    }
}
