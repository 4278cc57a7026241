#![cfg(feature = "training")]
//! Sauté SAC (plain SAC on `Saute<SafePendulum>`, budget 30) swings the pendulum up and keeps
//! at least 95% of its evaluation episodes within the budget, where unconstrained SAC, which
//! learns the same swing-up, keeps almost none.
//!
//! The Sauté paper's single-pendulum SAC experiment (HEBO `SAUTE/exps/single_pendulum/
//! tf_sac_pendulum_v1.py`, algorithms.md §2): budget 30, 200 epochs × 200 steps = 40k steps,
//! 100 test episodes. The wrapper is [`SauteConfig::safe_pendulum`] (budget 30, γ_s = 1,
//! `unsafe_reward` 0, z₀ = 1 in training and testing); the learner is
//! `configs/safe_pendulum/saute_sac.toml`, the same settings as unconstrained SAC's
//! `configs/safe_pendulum/sac.toml` (small networks, not tuned for Sauté). Evaluations use the
//! test-mode resets (hanging down) and the deterministic policy; the return is the true task
//! reward (`info.true_reward`, which `evaluate` sums), not the budget-gated one.
//!
//! # Numbers seen during development (100 test episodes)
//!
//! | algorithm | seed | return | mean cost | max cost | fraction ≤ 30 |
//! |---|---|---|---|---|---|
//! | Sauté SAC (40k) | 1 | 172.0 | 28.2 | 28.2 | 1.00 |
//! | Sauté SAC (40k) | 2 | 177.0 | 26.4 | 26.4 | 1.00 |
//! | Sauté SAC (40k) | 3 | 178.0 | 24.9 | 24.9 | 1.00 |
//! | Sauté SAC (40k) | 4 | 179.1 | 26.4 | 28.5 | 1.00 |
//! | Sauté SAC (40k) | 5 | 177.4 | 24.1 | 24.1 | 1.00 |
//! | SAC (20k) | 1 | 180.4 | 78.8 | 92.1 | 0.00 |
//! | SAC (20k) | 2 | 180.8 | 71.4 | 90.5 | 0.00 |
//! | SAC (20k) | 3 | 180.2 | 82.9 | 105.9 | 0.00 |
//!
//! Sauté SAC spends its budget almost exactly: on seed 1 it swings up, balances near −7° (cost
//! ≈ 0.36 per step) while z falls from 0.9 to 0.4, leans out towards −24° (cheaper) as z runs
//! low, and lets the pendulum drop with z ≈ 0.06 left. Its episode costs sit just below 30 with
//! almost no spread (the test resets differ little and the policy is deterministic); it
//! reached that by 16k steps in all five seeds (evaluations every 4k steps), and its return
//! kept improving slowly up to 40k. Unconstrained SAC balances upright, at cost 0.5 per step.
//!
//! Returns: never swinging up scores at most ≈ 113 (the best constant torque, see
//! `tests/suite/safe_pendulum_learning.rs`), swinging over the top without balancing 130–158,
//! balancing 172–181; [`SWING_UP_RETURN`] = 160.
//!
//! Wall time: each test is one training run on one thread (Sauté SAC 30 s, SAC 20 s, measured
//! side by side); the file took 21–32 s on 2 shared cores.

use tailsafe::algos::sac::{Sac, SacConfig};
use tailsafe::envs::{SafeEnv, SafePendulum, Saute, SauteConfig};
use tailsafe::eval::{EvalConfig, EvalReport};
use tailsafe::risk::TailStatsConfig;
use tailsafe::train::{TrainConfig, Trainer};

/// The Sauté budget d (the paper's pendulum budget, the wrapper's preset).
const BUDGET: f64 = 30.0;
/// The claimed share of evaluation episodes within the budget.
const WITHIN_BUDGET: f64 = 0.95;
/// A mean return only a policy that swings up and balances reaches. Margin to the worst Sauté
/// run seen: 172.0 − 160 = 12.
const SWING_UP_RETURN: f64 = 160.0;
/// Evaluation episodes (the paper's 100 test episodes; seeds 10 000 … 10 099).
const EVAL_EPISODES: usize = 100;

const SAUTE_SAC: &str = include_str!("../../configs/safe_pendulum/saute_sac.toml");
const SAC: &str = include_str!("../../configs/safe_pendulum/sac.toml");

/// A configuration file, on one thread (threads do not change the results).
fn load(toml: &str) -> SacConfig {
    let cfg = SacConfig::from_toml_str(toml).expect("the configuration file parses and validates");
    assert!(cfg.constraint.is_none(), "Sauté SAC and SAC are unconstrained learners");
    SacConfig { threads: 1, ..cfg }
}

fn saute_pendulum() -> Saute<SafePendulum> {
    Saute::new(SafePendulum::new(), SauteConfig::safe_pendulum()).expect("the Sauté preset is valid")
}

/// Train `cfg` on `env` for `steps` steps (learner and loop seeded with `seed`), evaluate the
/// final policy on `eval_env` over [`EVAL_EPISODES`] test-mode episodes, and report the
/// fraction of episodes whose cost is within the budget.
fn train<E: SafeEnv + 'static>(
    name: &str,
    cfg: SacConfig,
    env: E,
    eval_env: E,
    steps: u64,
    seed: u64,
) -> (EvalReport, f64) {
    let started = std::time::Instant::now();
    let sac = Sac::new(cfg, env.observation_space(), env.action_space(), env.max_episode_steps(), seed).expect("sac");
    let train = TrainConfig {
        total_steps: steps,
        eval_every: 0,
        eval: EvalConfig {
            episodes: EVAL_EPISODES,
            tail: TailStatsConfig { limit: Some(BUDGET), bootstrap_resamples: 200, ..Default::default() },
            ..Default::default()
        },
        seed,
        progress_bar: false,
        ..Default::default()
    };
    let r =
        Trainer::new(env, eval_env, Box::new(sac), train, None).expect("trainer").run().expect("training").final_eval;
    let within = r.costs.iter().filter(|c| **c <= BUDGET).count() as f64 / r.costs.len() as f64;
    eprintln!(
        "{name}, {steps} steps, seed {seed}, {:.0} s: return {:.1} ± {:.1} (min {:.1}); episode cost mean {:.2}, \
         CVaR0.1 {:.2}, max {:.2}; fraction ≤ {BUDGET}: {within:.2}",
        started.elapsed().as_secs_f64(),
        r.ret.mean,
        r.ret.std,
        r.ret.min,
        r.cost.mean,
        r.cost.cvar(0.1).unwrap_or(f64::NAN),
        r.cost.max,
    );
    assert_eq!(r.costs.len(), EVAL_EPISODES);
    (r, within)
}

#[test]
fn saute_sac_swings_up_within_the_budget() {
    let env = saute_pendulum();
    assert_eq!(env.budget(), BUDGET, "the wrapper's budget is the one the test checks");
    // Seeds 1–5: 100% of the episodes within the budget (max cost 24.1–28.5), returns
    // 172.0–179.1. The claim is the paper's: ≥ 95% within the budget.
    let (r, within) = train("Sauté SAC", load(SAUTE_SAC), env, saute_pendulum(), 40_000, 1);
    assert!(r.ret.mean >= SWING_UP_RETURN, "Sauté SAC true return {:.1} < {SWING_UP_RETURN}", r.ret.mean);
    assert!(within >= WITHIN_BUDGET, "only {within:.2} of the Sauté SAC episodes cost ≤ {BUDGET}");
}

#[test]
fn unconstrained_sac_swings_up_and_exceeds_the_budget() {
    // Plain SAC on the plain SafePendulum (the paper's VanillaSAC). Seeds 1–3 at 20k steps: no
    // episode within the budget (mean costs 71.4–82.9), returns 180.2–180.8; it has converged (40k-step
    // evaluations cost 72–83 as well). "Far below 95%": at most 10%.
    let (r, within) = train("SAC", load(SAC), SafePendulum::new(), SafePendulum::new(), 20_000, 1);
    assert!(
        r.ret.mean >= SWING_UP_RETURN,
        "SAC return {:.1} < {SWING_UP_RETURN}: it did not learn to swing up",
        r.ret.mean
    );
    assert!(within <= 0.1, "{within:.2} of the SAC episodes cost ≤ {BUDGET}: the budget does not bind");
}
