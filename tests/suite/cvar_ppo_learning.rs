#![cfg(feature = "training")]
//! CVaR-PPO learns on the SafePendulum under CVaR_0.1(C) ≤ d = 30, through the registered
//! algorithm (`RunSpec`, as `tailsafe train --algo cvar_ppo` builds it), with the configuration
//! file `configs/safe_pendulum/cvar_ppo.toml` (loaded here, so that it is tested). One run of
//! 200 000 steps (100 epochs of 2000) with seed 1; evaluations use the test-mode resets (hanging
//! down) and the deterministic (mean) policy. Its checkpoints and exact resume are tested with the
//! rest of the family in `tests/suite/on_policy_learning.rs` (`every_method_resumes_exactly_…`).
//!
//! # What the test checks, and why
//! The test asserts that the return rose far above what never swinging up earns (≤ 113 for any
//! constant torque, `tests/suite/safe_pendulum_learning.rs`; the initial policy of seed 1 scores 91)
//! and that the deterministic policy's evaluation CVaR_0.1 is within d, where unconstrained PPO
//! with the same settings balances at an evaluation cost of 79 (`tests/suite/on_policy_learning.rs`,
//! "The limit binds").
//!
//! It does **not** assert the training-time constraint, because it does not hold at 200k steps:
//! the constraint is on the CVaR_0.1 of the *training* episodes' cost (stochastic actions, uniform
//! initial angles), estimated each epoch from the 20 most recent completed episodes
//! (`train/cvar_estimate`), and that estimate is still 2–3× d at the end, with λ still rising.
//! The evaluation episodes (hanging-down starts, the mean action) are far milder than the worst
//! training episodes, so the evaluation tail is within d well before the training tail is.
//!
//! # Numbers seen during development (seed 1, 200k steps, 50 evaluation episodes)
//!
//! | λ's Adam lr | eval return | eval cost | eval CVaR_0.1 | train cost | train R̂ (CVaR_0.1 estimate) | λ |
//! |---|---|---|---|---|---|---|
//! | 0.05 (the file) | 151.7 | 9.0 | 9.6 | 27.8 | 91.3 | 3.68 |
//! | 0.01 | 161.4 | 20.7 | 23.0 | 38.4 | 136.3 | 0.86 |
//!
//! With lr 0.05 the evaluation CVaR_0.1 was 2.9–14.3 at every 20k-step row from 40k on except
//! 180k (32.9): a single row can exceed d, so the margin is of one seed at one step count. Only
//! seed 1 was run.
//!
//! Wall time: 93–110 s in the test profile while other builds loaded the two cores (load ≈ 6);
//! more than the ~60 s hoped for. The family's 200k-step tests are documented at 17–35 s in
//! release with a core to themselves.

use tailsafe::algos::on_policy::OnPolicyConfig;
use tailsafe::env::EnvId;
use tailsafe::eval::{EvalConfig, evaluate};
use tailsafe::risk::{RiskLevel, TailStatsConfig};
use tailsafe::run::{Algorithm, RunSpec};
use tailsafe::train::{Row, TrainConfig};

const COST_LIMIT: f64 = 30.0;
const STEPS: u64 = 200_000;
/// Above every constant-torque policy (≤ 113) by a margin: the pendulum swings over the top.
const SWINGS_UP: f64 = 140.0;

const CVAR_PPO: &str = include_str!("../../configs/safe_pendulum/cvar_ppo.toml");

fn get(row: &Row, key: &str) -> f64 {
    row.iter().find(|(k, _)| k == key).map_or(f64::NAN, |(_, v)| *v)
}

#[test]
fn cvar_ppo_swings_up_with_its_cost_tail_within_the_limit() {
    let started = std::time::Instant::now();
    let seed = 1;
    let tail = TailStatsConfig { limit: Some(COST_LIMIT), bootstrap_resamples: 200, ..TailStatsConfig::default() };
    let eval = EvalConfig { episodes: 50, tail, ..EvalConfig::default() };
    let mut spec = RunSpec::new(Algorithm::CvarPpo, EnvId::SafePendulum, seed);
    spec.risk_level = RiskLevel::TENTH;
    spec.config.on_policy =
        OnPolicyConfig::from_toml_str(CVAR_PPO).expect("the configuration file parses and validates");
    spec.config.train = TrainConfig {
        total_steps: STEPS,
        eval_every: 20_000,
        eval: eval.clone(),
        seed,
        progress_bar: false,
        ..TrainConfig::default()
    };
    assert_eq!(spec.cost_limit().expect("limit"), COST_LIMIT, "the file sets d");
    let mut env = spec.make_env().expect("env");
    let mut initial = spec.learner(env.as_ref()).expect("learner");
    let initial = evaluate(env.as_mut(), initial.as_mut(), &eval).expect("initial evaluation");
    let summary = spec.trainer(None).expect("trainer").run().expect("training");
    for row in &summary.rows {
        eprintln!(
            "step {:>6}: eval return {:>6.1} cost {:>5.1} CVaR10 {:>5.1} | train return {:>6.1} cost {:>5.1} R̂ {:>5.1} \
             | λ {:.4} ν {:>5.1}",
            get(row, "steps"),
            get(row, "metrics/ep_ret"),
            get(row, "metrics/ep_cost"),
            get(row, "metrics/ep_cost_cvar10"),
            get(row, "train/ep_ret"),
            get(row, "train/ep_cost"),
            get(row, "train/cvar_estimate"),
            get(row, "train/lambda"),
            get(row, "train/nu"),
        );
    }
    let last = summary.rows.last().expect("a row");
    let (ret, cvar) = (summary.final_eval.ret.mean, summary.final_eval.cost.cvar(0.1).expect("CVaR10"));
    eprintln!(
        "CVaR-PPO, seed {seed}: eval return {:.1} → {ret:.1}, eval cost {:.1}, CVaR10 {cvar:.1}; training return \
         {:.1}, cost {:.1}, R̂ {:.1}; {:.0} s",
        initial.ret.mean,
        summary.final_eval.cost.mean,
        get(last, "train/ep_ret"),
        get(last, "train/ep_cost"),
        get(last, "train/cvar_estimate"),
        started.elapsed().as_secs_f64()
    );
    assert!(ret >= SWINGS_UP, "CVaR-PPO return {ret:.1} < {SWINGS_UP}");
    assert!(
        ret >= initial.ret.mean + 20.0,
        "CVaR-PPO return {ret:.1} is not 20 above the initial {:.1}",
        initial.ret.mean
    );
    assert!(cvar <= COST_LIMIT, "CVaR-PPO evaluation CVaR10 {cvar:.1} > d = {COST_LIMIT}");
}
