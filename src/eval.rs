//! Deterministic evaluation: N test-mode episodes → an [`EvalReport`] with the tail statistics
//! of episode cost next to the return and the crash rate.
//!
//! Every evaluation reports, for the episode cost: the mean, VaR and CVaR at several levels, the
//! maximum and P(cost > limit) ([`TailStats`]), each next to its one-sided lower and upper
//! confidence bound ([`crate::risk::bounds`]), and beside them the return (mean with a bootstrap
//! interval), the crash rate and the episode length.
//!
//! # Confidence bounds
//!
//! The bounds on P(cost > d) are exact Clopper–Pearson bounds (with a limit d). The bounds on the
//! mean and each CVaR_α of the cost are distribution-free when `tail.cost_bound` gives an
//! a-priori bound b on the episode cost: by default the betting bounds
//! ([`betting_cvar`](crate::risk::bounds::betting_cvar): Rockafellar–Uryasev by betting, after
//! Waudby-Smith & Ramdas 2023), or the DKW bounds of Thomas & Learned-Miller (2019, ICML) with
//! `tail.distribution_free = "dkw"` (coverage ≥ the confidence for every n either way, but an
//! episode costing more than b is an error),
//! and the one-sided percentile bootstrap otherwise (approximate: it undercovers rare crashes at
//! small n). [`TailStats::bound_method`] of [`EvalReport::cost`] says which. The return's
//! statistics never use the cost bound. Episode `i` resets with seed `seed + i` in
//! [`EnvMode::Test`], so two evaluations of the same policy see the same episodes.
//! Returns are sums of [`StepInfo::true_reward`](crate::envs::StepInfo), the task's reward, so a
//! Sauté-wrapped environment is scored on its true reward, not the gated one.

use crate::agent::Policy;
use crate::envs::{EnvMode, Rng, SafeEnv};
use crate::risk::{TailStats, TailStatsConfig};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// How to evaluate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Episodes per evaluation (≥ 1). The WCSAC reference uses 10 during training; reports want
    /// ≥ 100 (algorithms.md §4).
    pub episodes: usize,
    /// Episode `i` resets with seed `seed + i` (10 000 by default, away from training seeds).
    pub seed: u64,
    /// Act with the policy's mode (the mean action), as the WCSAC reference and
    /// stable-baselines3 evaluate; `false` samples actions (seeded by `seed`).
    pub deterministic: bool,
    /// Tail statistics of the episode cost: levels, the cost limit for P(cost > d), bootstrap,
    /// and the cost bound b that selects the distribution-free bounds.
    pub tail: TailStatsConfig,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self { episodes: 10, seed: 10_000, deterministic: true, tail: TailStatsConfig::default() }
    }
}

/// The outcome of an evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// The return (sum of the task's true reward) of each episode.
    pub returns: Vec<f64>,
    /// The cost of each episode.
    pub costs: Vec<f64>,
    /// The length of each episode.
    pub lengths: Vec<usize>,
    /// Whether each episode ended in a crash.
    pub crashed: Vec<bool>,
    /// Tail statistics of the episode cost.
    pub cost: TailStats,
    /// Statistics of the episode return (its mean and bootstrap interval matter most).
    pub ret: TailStats,
    /// Fraction of episodes that ended in a crash.
    pub crash_rate: f64,
    /// The steps of each episode whose action a safety filter (the safety layer) changed.
    /// Absent in reports written before it existed: empty.
    #[serde(default)]
    pub interventions: Vec<u64>,
}

impl EvalReport {
    /// The safety layer's mean interventions per episode (0 when none were recorded).
    pub fn interventions_per_episode(&self) -> f64 {
        self.interventions.iter().sum::<u64>() as f64 / self.interventions.len().max(1) as f64
    }

    /// Flat metrics: `metrics/ep_ret` (+ `_std`, `_mean_ci_lo/hi`), the tail statistics of cost
    /// and their confidence bounds under `metrics/ep_cost*` (keys in [`crate::risk::stats`], e.g.
    /// `metrics/ep_cost_cvar10_ub95`, `metrics/ep_cost_p_exceed_ub95`), `metrics/crash_rate`,
    /// `metrics/interventions` (the safety layer's, per episode) and `metrics/ep_len`.
    pub fn metrics(&self) -> Vec<(String, f64)> {
        let mut out =
            vec![("metrics/ep_ret".to_string(), self.ret.mean), ("metrics/ep_ret_std".to_string(), self.ret.std)];
        if let Some(ci) = self.ret.mean_ci {
            out.push(("metrics/ep_ret_mean_ci_lo".into(), ci.lo));
            out.push(("metrics/ep_ret_mean_ci_hi".into(), ci.hi));
        }
        out.extend(self.cost.metrics("metrics/ep_cost"));
        out.push(("metrics/crash_rate".into(), self.crash_rate));
        out.push(("metrics/interventions".into(), self.interventions_per_episode()));
        let mean_len = self.lengths.iter().sum::<usize>() as f64 / self.lengths.len().max(1) as f64;
        out.push(("metrics/ep_len".into(), mean_len));
        out
    }
}

/// The most episodes one evaluation may run (each keeps its return, cost, length and crash,
/// and each bootstrap resample redraws them all).
pub const MAX_EPISODES: usize = 10_000_000;

/// Check an evaluation's episode count: 1 to [`MAX_EPISODES`].
pub fn check_episodes(episodes: usize) -> Result<()> {
    if episodes == 0 {
        return Err(Error::InvalidConfig("evaluation episodes = 0 must be at least 1".into()));
    }
    if episodes > MAX_EPISODES {
        return Err(Error::InvalidConfig(format!("evaluation episodes = {episodes} exceeds {MAX_EPISODES}")));
    }
    Ok(())
}

/// Run `cfg.episodes` test-mode episodes of `policy` in `env` and report.
///
/// The environment is switched to [`EnvMode::Test`] for the evaluation and back to
/// [`EnvMode::Train`] afterwards.
pub fn evaluate<E: SafeEnv + ?Sized, P: Policy + ?Sized>(
    env: &mut E,
    policy: &mut P,
    cfg: &EvalConfig,
) -> Result<EvalReport> {
    check_episodes(cfg.episodes)?;
    cfg.tail.validate()?;
    env.set_mode(EnvMode::Test);
    let result = run_episodes(env, policy, cfg);
    env.set_mode(EnvMode::Train);
    let (returns, costs, lengths, crashed, interventions) = result?;
    let ret_cfg = return_config(&cfg.tail);
    let crash_rate = crashed.iter().filter(|c| **c).count() as f64 / crashed.len() as f64;
    Ok(EvalReport {
        cost: TailStats::compute(&costs, &cfg.tail)?,
        ret: TailStats::compute(&returns, &ret_cfg)?,
        returns,
        costs,
        lengths,
        crashed,
        crash_rate,
        interventions,
    })
}

/// The statistics of the return: the cost's levels, bootstrap and confidence, with no limit and
/// no cost bound (returns are not costs in [0, b]).
pub fn return_config(cost: &TailStatsConfig) -> TailStatsConfig {
    TailStatsConfig { limit: None, cost_bound: None, ..cost.clone() }
}

type Episodes = (Vec<f64>, Vec<f64>, Vec<usize>, Vec<bool>, Vec<u64>);

fn run_episodes<E: SafeEnv + ?Sized, P: Policy + ?Sized>(
    env: &mut E,
    policy: &mut P,
    cfg: &EvalConfig,
) -> Result<Episodes> {
    let mut rng = Rng::seed_from(cfg.seed);
    let (mut returns, mut costs, mut lengths, mut crashed) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut interventions = Vec::new();
    let limit = env.max_episode_steps().unwrap_or(usize::MAX);
    for i in 0..cfg.episodes {
        // Seeds wrap past u64::MAX (`--seed 18446744073709551615` evaluates seeds MAX, 0, 1, …).
        let mut obs = env.reset(Some(cfg.seed.wrapping_add(i as u64)));
        let (mut ret, mut cost, mut len, mut crash, mut corrected) = (0.0, 0.0, 0usize, false, 0u64);
        loop {
            let action = policy.act(&obs, cfg.deterministic, &mut rng)?;
            let step = env.step(&action)?;
            ret += step.info.true_reward;
            cost += step.cost;
            len += 1;
            crash |= step.info.crashed;
            corrected += u64::from(step.info.intervened);
            obs = step.obs;
            if step.terminated || step.truncated {
                break;
            }
            if len > limit {
                return Err(Error::InvalidArgument(format!(
                    "{} did not end its episode within its max_episode_steps = {limit}",
                    env.name()
                )));
            }
        }
        returns.push(ret);
        costs.push(cost);
        lengths.push(len);
        crashed.push(crash);
        interventions.push(corrected);
    }
    Ok((returns, costs, lengths, crashed, interventions))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::{BoxSpace, Pendulum};

    /// A constant-torque policy.
    struct Constant(f32);
    impl Policy for Constant {
        fn act(&mut self, _obs: &[f32], _deterministic: bool, _rng: &mut Rng) -> Result<Vec<f32>> {
            Ok(vec![self.0])
        }
    }

    #[test]
    fn evaluation_is_repeatable_and_reports_returns_and_costs() -> Result<()> {
        let mut env = Pendulum::new();
        let cfg = EvalConfig {
            episodes: 5,
            tail: TailStatsConfig { bootstrap_resamples: 50, ..Default::default() },
            ..Default::default()
        };
        let a = evaluate(&mut env, &mut Constant(0.0), &cfg)?;
        let b = evaluate(&mut env, &mut Constant(0.0), &cfg)?;
        assert_eq!(a, b);
        assert_eq!(a.lengths, vec![200; 5]);
        assert!(a.returns.iter().all(|r| *r < 0.0));
        assert_eq!(a.cost.max, 0.0);
        // Episode 0 is the seed-10 000 episode, reproduced by hand.
        let mut env2 = Pendulum::new();
        env2.reset(Some(10_000));
        let mut ret = 0.0;
        for _ in 0..200 {
            ret += env2.step(&[0.0])?.reward;
        }
        assert_eq!(a.returns[0], ret);
        let m = a.metrics();
        assert!(m.iter().any(|(k, _)| k == "metrics/ep_cost_cvar10"));
        assert_eq!(m[0], ("metrics/ep_ret".into(), a.ret.mean));
        let _ = BoxSpace::uniform(1, -2.0, 2.0);
        Ok(())
    }

    #[test]
    fn an_evaluation_seed_of_u64_max_wraps_instead_of_overflowing() -> Result<()> {
        let cfg = EvalConfig {
            episodes: 2,
            seed: u64::MAX,
            tail: TailStatsConfig { bootstrap_resamples: 10, ..Default::default() },
            ..Default::default()
        };
        let report = evaluate(&mut Pendulum::new(), &mut Constant(0.0), &cfg)?;
        let from_zero = EvalConfig { seed: 0, episodes: 1, ..cfg.clone() };
        let second = evaluate(&mut Pendulum::new(), &mut Constant(0.0), &from_zero)?;
        assert_eq!(report.returns[1], second.returns[0], "episode 1 of seed u64::MAX is seed 0");
        Ok(())
    }

    #[test]
    fn zero_episodes_is_an_error() {
        let cfg = EvalConfig { episodes: 0, ..Default::default() };
        let err = evaluate(&mut Pendulum::new(), &mut Constant(0.0), &cfg).expect_err("0");
        assert!(err.to_string().contains("episodes = 0"));
        let cfg = EvalConfig { episodes: usize::MAX, ..Default::default() };
        let err = evaluate(&mut Pendulum::new(), &mut Constant(0.0), &cfg).expect_err("usize::MAX");
        assert!(err.to_string().contains(&format!("episodes = {}", usize::MAX)), "{err}");
    }
}
