//! Proximal Policy Optimization (Schulman, Wolski, Dhariwal, Radford & Klimov 2017, "Proximal
//! Policy Optimization Algorithms", arXiv:1707.06347): the policy step of PPO, PPO-Lagrangian,
//! PID-Lagrangian PPO, IPO and Sauté PPO, as the reference implementation of the Safety Gym
//! benchmark writes it (openai/safety-starter-agents 4151a28, `PPOAgent` in
//! `safe_rl/pg/agents.py` l. 103–137 and the clipped surrogate in `run_agent.py` l. 160–185).
//!
//! The step maximises the clipped surrogate (eq. 7 of the paper)
//!
//! L^CLIP(θ) = mean_i min(r_i(θ)·Â_i, clip(r_i(θ), 1 − ε, 1 + ε)·Â_i), r_i = π_θ(a_i|s_i)/π_θold(a_i|s_i),
//!
//! by Adam on the policy parameters θ (the mean network and the log-std), `epochs` passes over the
//! epoch in `minibatches` shuffled minibatches. The reference takes 80 full-batch steps
//! (`minibatches = 1`) and stops early once the KL of the parameters before a step exceeds
//! `kl_margin · target_kl` (1.2·0.01); the minibatch form is that of OpenAI baselines `ppo2` and
//! cleanrl `ppo_continuous_action.py` (10 epochs of 32 minibatches there). With several
//! minibatches the early-stopping KL is the minibatch's.
//!
//! ## Gradient
//! ∂L^CLIP/∂log π_i = r_i·Â_i where the unclipped term is the minimum, and 0 where the clipped one
//! is (it is constant in θ): [`clipped_surrogate`]. The gradient in θ is then the likelihood
//! gradient weighted by those values ([`crate::algos::on_policy::weighted_log_prob_gradient`]).

mod config;

pub use config::PpoConfig;

use crate::algos::on_policy::{ActorCritic, mean_kl, weighted_log_prob_gradient};
use crate::buffer::rollout::Rollout;
use crate::envs::Rng;
use crate::nn::Adam;
use crate::{Error, Result};

/// One sample's clipped surrogate min(r·Â, clip(r, 1 − ε, 1 + ε)·Â) and its derivative with
/// respect to log π (r·Â where the unclipped term is the smaller, else 0), with ε = `clip`.
/// The reference's form: min(r·Â, (1 + ε)Â if Â > 0 else (1 − ε)Â) (`run_agent.py` l. 165–169).
///
/// ```
/// use tailsafe::algos::ppo::clipped_surrogate;
/// // With ε = 0.25 a positive advantage stops paying past r = 1.25, a negative one below 0.75.
/// assert_eq!(clipped_surrogate(1.5, 2.0, 0.25), (2.5, 0.0));
/// assert_eq!(clipped_surrogate(1.1, 2.0, 0.25), (2.2, 2.2));
/// assert_eq!(clipped_surrogate(0.5, -1.0, 0.25), (-0.75, 0.0));
/// ```
pub fn clipped_surrogate(ratio: f64, advantage: f64, clip: f64) -> (f64, f64) {
    let unclipped = ratio * advantage;
    let bound = if advantage > 0.0 { (1.0 + clip) * advantage } else { (1.0 - clip) * advantage };
    if unclipped < bound { (unclipped, unclipped) } else { (bound, 0.0) }
}

/// What one PPO step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PpoStats {
    /// Adam steps taken (the reference's `StopIter` + 1).
    pub steps: usize,
    /// Whether the KL stopped the step early.
    pub stopped_early: bool,
    /// The KL before the last step.
    pub kl: f64,
    /// −L^CLIP at θ_old on the first minibatch (the reference's `LossPi` for one minibatch).
    pub loss: f64,
    /// The fraction of samples whose term was clipped, over every minibatch pass.
    pub clip_fraction: f64,
}

/// Copy the rows `rows` of a row-major `[n, width]` column into `out`.
fn gather(src: &[f32], width: usize, rows: &[usize], out: &mut Vec<f32>) {
    out.clear();
    for &i in rows {
        out.extend_from_slice(&src[i * width..(i + 1) * width]);
    }
}

/// The PPO policy step on the epoch `r` with the advantages `advantage` (the reward advantages
/// for PPO, the penalised ones for its constrained variants); see the module documentation.
/// `adam` is over the policy's flat parameters, `rng` shuffles the minibatches. A non-finite
/// gradient leaves the policy at its last finite parameters and is an error.
///
/// # Shapes
/// `advantage`: `[r.size]`.
pub fn ppo_step(
    ac: &mut ActorCritic,
    adam: &mut Adam,
    rng: &mut Rng,
    r: &Rollout,
    advantage: &[f32],
    cfg: &PpoConfig,
) -> Result<PpoStats> {
    let (n, d, o) = (r.size, ac.act_dim(), ac.obs_dim());
    if advantage.len() != n {
        return Err(Error::Shape(format!("{} advantages for a rollout of {n} steps", advantage.len())));
    }
    // 1. The old policy on the epoch's states, fixed during the step.
    let old = ac.old_policy(r);
    let size = n.div_ceil(cfg.minibatches.min(n));
    let mut order: Vec<usize> = (0..n).collect();
    let (mut obs, mut act, mut old_mean) = (Vec::new(), Vec::new(), Vec::new());
    let mut stats = PpoStats { steps: 0, stopped_early: false, kl: 0.0, loss: f64::NAN, clip_fraction: 0.0 };
    let (mut clipped, mut seen) = (0usize, 0usize);
    'epochs: for _ in 0..cfg.epochs {
        // 2. Shuffle the epoch into minibatches (one minibatch: the whole epoch, in order).
        if cfg.minibatches > 1 {
            for i in (1..n).rev() {
                let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                order.swap(i, j);
            }
        }
        for rows in order.chunks(size) {
            let m = rows.len();
            gather(&r.obs, o, rows, &mut obs);
            gather(&r.act, d, rows, &mut act);
            gather(&old.mean, d, rows, &mut old_mean);
            // 3. The ratios at θ and the clipped surrogate's weights ∂L/∂log π_i.
            let mean = ac.policy.mean.forward(&obs, m, &mut ac.tape).to_vec();
            let mut log_prob = vec![0.0; m];
            ac.policy.log_prob(&mean, &act, &mut log_prob);
            let mut coef = vec![0.0f64; m];
            let mut loss = 0.0;
            for (k, &i) in rows.iter().enumerate() {
                let ratio = (log_prob[k] - old.log_prob[i]).exp();
                let (value, slope) = clipped_surrogate(ratio, f64::from(advantage[i]), cfg.clip_ratio);
                loss -= value;
                coef[k] = -slope / m as f64;
                if slope == 0.0 && advantage[i] != 0.0 {
                    clipped += 1;
                }
            }
            seen += m;
            let kl = mean_kl(&ac.policy.log_std, &mean, &old.log_std, &old_mean, m);
            if stats.steps == 0 {
                stats.loss = loss / m as f64;
            }
            // 4. The gradient of the loss −L^CLIP and one Adam step on θ.
            let log_std = ac.policy.log_std.clone();
            let grad = weighted_log_prob_gradient(&ac.policy, &mut ac.tape, &obs, &act, &mean, &log_std, &coef);
            if let Some(i) = grad.iter().position(|g| !g.is_finite()) {
                return Err(Error::NonFinite { step: None, what: format!("PPO policy gradient component {i}") });
            }
            let grad: Vec<f32> = grad.iter().map(|g| *g as f32).collect();
            let mut theta = ac.policy.flat_params();
            adam.step(&mut theta, &grad)?;
            ac.policy.set_flat_params(&theta)?;
            stats.steps += 1;
            stats.kl = kl;
            // 5. Early stopping on the KL of the parameters before this step (the reference
            //    fetches it in the same `sess.run` as the step).
            if let Some(target) = cfg.target_kl
                && kl > cfg.kl_margin * target
            {
                stats.stopped_early = true;
                break 'epochs;
            }
        }
    }
    stats.clip_fraction = if seen == 0 { 0.0 } else { clipped as f64 / seen as f64 };
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The clip rule against the textbook min(r·Â, clip(r, 1 − ε, 1 + ε)·Â), over a grid of
    /// ratios and advantages, and its slope against a central difference in log r.
    #[test]
    fn the_clip_is_the_papers_min_and_its_slope_is_the_derivative_in_log_pi() {
        let eps = 0.2;
        for &a in &[-2.0, -0.5, 0.0, 0.3, 1.7] {
            for k in 0..=40 {
                let ratio = 0.5 + 0.025 * f64::from(k);
                let (value, slope) = clipped_surrogate(ratio, a, eps);
                let textbook = (ratio * a).min(ratio.clamp(1.0 - eps, 1.0 + eps) * a);
                assert!((value - textbook).abs() < 1e-12, "r {ratio} A {a}: {value} vs {textbook}");
                // d/d(log r) of the textbook objective, away from the kinks.
                if ((ratio - (1.0 + eps)).abs() > 1e-3) && ((ratio - (1.0 - eps)).abs() > 1e-3) {
                    let h = 1e-6;
                    let f = |lr: f64| {
                        let r = lr.exp();
                        (r * a).min(r.clamp(1.0 - eps, 1.0 + eps) * a)
                    };
                    let fd = (f(ratio.ln() + h) - f(ratio.ln() - h)) / (2.0 * h);
                    assert!((fd - slope).abs() < 1e-6, "r {ratio} A {a}: slope {slope} vs {fd}");
                }
            }
        }
        // Inside the band the objective is r·Â with slope r·Â.
        assert_eq!(clipped_surrogate(1.0, 3.0, eps), (3.0, 3.0));
        // Past the band in the advantage's direction it is flat.
        assert_eq!(clipped_surrogate(1.3, 1.0, eps).1, 0.0);
        assert_eq!(clipped_surrogate(0.7, -1.0, eps).1, 0.0);
        // Against the advantage's direction it is not clipped (the pessimistic bound).
        assert_eq!(clipped_surrogate(0.5, 1.0, eps), (0.5, 0.5));
        assert_eq!(clipped_surrogate(1.5, -1.0, eps), (-1.5, -1.5));
    }
}
