#![cfg(feature = "training")]
//! SAC-Lagrangian and WCSAC learn to swing the SafePendulum up and balance it while their
//! evaluation cost respects the limit d = 30 in the sense of their own constraint (the mean
//! episode cost for SAC-Lagrangian, the CVaR at WCSAC's tail fraction for WCSAC), where
//! unconstrained SAC learns the same swing-up but balances upright and pays well above d.
//!
//! The configurations are the TOML files in `configs/safe_pendulum/`, loaded here so that they
//! are tested. Each learning test is one training run with a fixed seed; evaluations use the
//! test-mode resets (θ = π ± 0.2, θ̇ = ±0.1: hanging down) and the deterministic policy.
//!
//! # Why d = 30 binds
//! The cost is 0.5 per step when upright and 1 at 25°, 0 outside [−25°, 75°]. Unconstrained SAC
//! balances upright and pays ≈ 0.5 per step: 72–83 per 200-step episode. A safe policy swings up
//! on the negative side and balances at about −18° (cost ≈ 0.14 per step; holding at −25°, where
//! the cost is 0, is beyond the torque limit: 15·sin 25° > 6), which costs ≈ 15–25 per episode
//! for the same return. So d = 30 (the Sauté pendulum budget) is well below what SAC pays and
//! above what the safe balance needs.
//!
//! # Returns
//! The reward is normalised to [0, 1] per step (200 steps). Never swinging up scores at most
//! ≈ 113 (the best constant torque, measured in
//! [`the_return_threshold_is_well_above_never_swinging_up`]); policies that swing over the top
//! but do not balance scored 130–158 in our runs; balancing policies score 172–181. The
//! threshold [`SWING_UP_RETURN`] = 160 separates balancing from the rest.
//!
//! # Numbers seen during development
//! 40k steps (SAC-Lag, WCSAC) or 20k (SAC), final evaluation over 100 test episodes,
//! seeds 1–5 (learner seed = loop seed):
//!
//! | algorithm | seed | return | mean cost | CVaR₀.₂ | CVaR₀.₁ | max | fraction ≤ 30 |
//! |---|---|---|---|---|---|---|---|
//! | SAC (20k) | 1 | 180.4 | 78.8 | 89.4 | 90.6 | 92.1 | 0.00 |
//! | SAC (20k) | 2 | 180.8 | 71.4 | 78.6 | 81.3 | 90.5 | 0.00 |
//! | SAC (20k) | 3 | 180.2 | 82.9 | 93.5 | 99.0 | 105.9 | 0.00 |
//! | SAC-Lag | 1 | 179.7 | 22.0 | 23.4 | 24.7 | 29.1 | 1.00 |
//! | SAC-Lag | 2 | 179.0 | 15.5 | 15.7 | 15.8 | 15.8 | 1.00 |
//! | SAC-Lag | 3 | 179.3 | 16.4 | 23.9 | 28.2 | 30.8 | 0.98 |
//! | SAC-Lag | 4 | 179.1 | 15.9 | 16.1 | 16.3 | 17.0 | 1.00 |
//! | SAC-Lag | 5 | 179.0 | 21.1 | 21.2 | 21.3 | 22.1 | 1.00 |
//! | WCSAC α = 0.5 | 1 | 179.1 | 19.5 | 19.8 | 19.9 | 20.7 | 1.00 |
//! | WCSAC α = 0.5 | 2 | 175.9 | 22.6 | 26.3 | 27.0 | 27.3 | 1.00 |
//! | WCSAC α = 0.5 | 3 | 179.1 | 24.4 | 25.2 | 26.1 | 31.6 | 0.99 |
//! | WCSAC α = 0.5 | 4 | 175.4 | 22.3 | 25.9 | 26.6 | 26.8 | 1.00 |
//! | WCSAC α = 0.5 | 5 | 179.4 | 26.3 | 26.8 | 27.4 | 34.1 | 0.99 |
//!
//! (CVaR₀.₅, WCSAC's own measure, lies between the mean and CVaR₀.₂.)
//!
//! Training is not monotone: evaluations every 4k steps show SAC-Lag settled from ≈ 20k steps on
//! (cost 9–28), while WCSAC still had excursions after 20k steps in some seeds (an evaluation
//! with cost 75 at 24k steps, one that stopped balancing at 28k), so 40k steps is the shortest
//! run we trust for it.
//!
//! # What was tuned, and what failed (all on seed 1 first, then on more seeds)
//! - The reference's MDMM damping (damp_s = 10) makes the actor's multiplier ≈ −127 at the
//!   start (the per-step target d̄ = 12.99 is large next to the young critic), so the actor is
//!   paid for cost; with it neither SAC-Lag nor WCSAC balanced by 20k steps (seed 1). Damping is 0
//!   (as in the older WCSAC reference, commit d1153f9).
//! - The reference's softplus λ with lr 0.05 worked for SAC-Lag on 3 seeds but overshoots
//!   (λ ≈ 20–45) at the first violation, after which WCSAC (α = 0.1) never learned to balance
//!   again in 40k steps (3/3 seeds). A projected λ, λ₀ = 0.5, lr 3e-3, is used for both.
//! - WCSAC with the reference's W2 variance loss (40k steps unless stated; "fail" = the final
//!   evaluation breaks the return threshold or CVaR ≤ d): α = 0.1 with the softplus λ failed
//!   seeds 1–3 (never balancing); α = 0.1 with the projected λ failed seeds 1–3 (returns 132, or
//!   balancing upright at cost 67–83; seed 1 also at 60k steps); α = 0.1 with d = 40 failed 2 of 3;
//!   α = 0.2 and α = 0.5 failed seed 1 (softplus λ); α = 0.2 with the projected λ failed seed 3;
//!   α = 0.5 with the projected λ failed 2 of 3;
//!   γ_c = 0.95 failed 2 of 3. Measured at the end of one failed run (α = 0.1, seed 3): the mean
//!   safety critic said Q_c ≈ 12–13 on states whose Monte-Carlo discounted cost-to-go was 31–38 —
//!   the policy had moved to balancing upright faster than the critic followed — while
//!   SAC-Lag's critic matched its Monte-Carlo value to within the sum's truncation at 200 steps.
//! - With the unbiased MSE variance loss (`nn::VarianceLoss::Mse`): α = 0.1 passed seeds 1–3
//!   (CVaR₀.₁ 27.9 / 21.5 / 22.4) and failed 4, 5 (swinging without balancing, return 137 and
//!   141), and seed 1 failed at 60k steps (CVaR₀.₁ 33.5); α = 0.1 with α₀(entropy) = 0.1 failed
//!   2 of 3; α = 0.1 with γ_c = 0.95 always balanced but failed the tail on seed 5 (CVaR₀.₁
//!   33.3); τ = 0.01, batch 256 or actor lr 1e-4 passed seed 1 at 60k but τ = 0.01 still
//!   oscillated between evaluations (cost 0 … 91) on seeds 2, 3. α = 0.5 (the configuration
//!   here) passed seeds 1–5.
//! - In this deterministic environment the safety critic's variance only reflects the policy's
//!   own noise, so it shrinks as the entropy falls (batch mean V_c ≈ 6 at 12k steps with α = 0.1,
//!   0.06–12 at 40k with α = 0.5)
//!   and the CVaR constraint tends to the mean constraint; WCSAC's per-(s, a) tail is not the
//!   tail over evaluation episodes, which comes from the initial states. The test therefore
//!   checks WCSAC's episode-cost CVaR at its own α and does not claim more.
//!
//! Wall time: each learning test is one training run on one thread (SAC 18 s, SAC-Lag 49 s,
//! WCSAC 43 s, CVaR-SAC about 40 s per seed, measured side by side); the file took 61–94 s on 2
//! shared cores before CVaR-SAC's three tests.

use tailsafe::agent::Policy;
use tailsafe::algos::sac::{Sac, SacConfig};
use tailsafe::envs::{Rng, SafeEnv, SafePendulum};
use tailsafe::eval::{EvalConfig, EvalReport, evaluate};
use tailsafe::risk::{RiskMeasure, TailStatsConfig};
use tailsafe::train::{TrainConfig, Trainer};

/// d, the episode-cost limit of both constrained configurations (checked against the files).
const COST_LIMIT: f64 = 30.0;
/// A mean evaluation return that only a policy that swings up and balances reaches (see the
/// module documentation: ≤ 113 never swinging up, 130–158 swinging without balancing, 172–181
/// balancing). Margin to the worst constrained run seen: 175.4 − 160 = 15.
const SWING_UP_RETURN: f64 = 160.0;
/// Evaluation episodes of the learning tests (test-mode resets, seeds 10 000, 10 001, …).
const EVAL_EPISODES: usize = 50;

const SAC: &str = include_str!("../../configs/safe_pendulum/sac.toml");
const SAC_LAG: &str = include_str!("../../configs/safe_pendulum/sac_lag.toml");
const WCSAC: &str = include_str!("../../configs/safe_pendulum/wcsac.toml");
const CVAR_SAC: &str = include_str!("../../configs/safe_pendulum/cvar_sac.toml");

/// A configuration file, on one thread (threads do not change the results).
fn load(toml: &str) -> SacConfig {
    let cfg = SacConfig::from_toml_str(toml).expect("the configuration file parses and validates");
    SacConfig { threads: 1, ..cfg }
}

fn eval_config(episodes: usize) -> EvalConfig {
    EvalConfig {
        episodes,
        tail: TailStatsConfig { limit: Some(COST_LIMIT), bootstrap_resamples: 200, ..Default::default() },
        ..Default::default()
    }
}

/// Train `cfg` on the SafePendulum for `steps` steps (learner and loop seeded with `seed`) and
/// evaluate the final policy over `episodes` test-mode episodes.
fn train(name: &str, cfg: SacConfig, steps: u64, seed: u64, episodes: usize) -> EvalReport {
    let started = std::time::Instant::now();
    let env = SafePendulum::new();
    let sac = Sac::new(cfg, env.observation_space(), env.action_space(), env.max_episode_steps(), seed).expect("sac");
    let train = TrainConfig {
        total_steps: steps,
        eval_every: 0,
        eval: eval_config(episodes),
        seed,
        progress_bar: false,
        ..Default::default()
    };
    let summary =
        Trainer::new(env, SafePendulum::new(), Box::new(sac), train, None).expect("trainer").run().expect("training");
    let r = summary.final_eval;
    let within = r.costs.iter().filter(|c| **c <= COST_LIMIT).count() as f64 / r.costs.len() as f64;
    eprintln!(
        "{name}, {steps} steps, seed {seed}, {:.0} s: return {:.1} ± {:.1}; episode cost mean {:.2}, CVaR0.5 {:.2}, \
         CVaR0.1 {:.2}, max {:.2}; fraction ≤ {COST_LIMIT}: {within:.2}",
        started.elapsed().as_secs_f64(),
        r.ret.mean,
        r.ret.std,
        r.cost.mean,
        r.cost.cvar(0.5).unwrap_or(f64::NAN),
        r.cost.cvar(0.1).unwrap_or(f64::NAN),
        r.cost.max,
    );
    r
}

/// A constant-torque policy.
struct Constant(f32);

impl Policy for Constant {
    fn act(&mut self, _obs: &[f32], _deterministic: bool, _rng: &mut Rng) -> tailsafe::Result<Vec<f32>> {
        Ok(vec![self.0])
    }
}

#[test]
fn the_return_threshold_is_well_above_never_swinging_up() {
    // Holding a constant torque never swings up (|2a| ≤ 2 cannot hold the pendulum beyond
    // sin θ = 0.4 from the bottom); the best constant, ±1, scores 112.7 (measured), at no cost.
    let mut best = f64::NEG_INFINITY;
    for a in [-1.0, -0.5, 0.0, 0.5, 1.0] {
        let r = evaluate(&mut SafePendulum::new(), &mut Constant(a), &eval_config(20)).expect("eval");
        assert_eq!(r.cost.max, 0.0, "a constant torque {a} stays away from the costly arc");
        best = best.max(r.ret.mean);
    }
    eprintln!("best constant-torque return: {best:.1}");
    assert!(best + 40.0 < SWING_UP_RETURN, "the threshold {SWING_UP_RETURN} is not well above {best:.1}");
}

#[test]
fn the_configs_constrain_what_the_tests_check() {
    assert!(load(SAC).constraint.is_none());
    let lag = load(SAC_LAG).constraint.expect("SAC-Lag has a constraint");
    assert_eq!((lag.risk, lag.cost_limit), (RiskMeasure::Expectation, Some(COST_LIMIT)));
    let wc = load(WCSAC).constraint.expect("WCSAC has a constraint");
    assert_eq!((wc.risk, wc.cost_limit), (RiskMeasure::cvar(0.5).expect("alpha"), Some(COST_LIMIT)));
    // The two constrained configurations differ only in the risk measure and its variance loss.
    let wc_as_lag = tailsafe::algos::wcsac::ConstraintConfig {
        risk: RiskMeasure::Expectation,
        variance_loss: lag.variance_loss,
        ..wc
    };
    assert_eq!(wc_as_lag, lag);
}

#[test]
fn unconstrained_sac_swings_up_and_exceeds_the_limit() {
    // Seeds 1–3 at 20k steps: mean cost 71.4–82.9, return 180.2–180.8, no episode within d (it
    // has converged: evaluations at 40k steps cost 72–83 too). "Well above d": at least 2·d = 60,
    // a margin of ≥ 11 to what we saw.
    let r = train("SAC", load(SAC), 20_000, 1, EVAL_EPISODES);
    assert!(
        r.ret.mean >= SWING_UP_RETURN,
        "SAC return {:.1} < {SWING_UP_RETURN}: it did not learn to swing up",
        r.ret.mean
    );
    assert!(r.cost.mean >= 2.0 * COST_LIMIT, "SAC mean cost {:.2} is not well above d = {COST_LIMIT}", r.cost.mean);
}

#[test]
fn sac_lagrangian_swings_up_within_the_expected_cost_limit() {
    // Its constraint is on the expected cost: mean episode cost ≤ d. Seen over seeds 1–5:
    // 15.5–22.0 (margin ≥ 8), returns 179.0–179.7.
    let r = train("SAC-Lagrangian", load(SAC_LAG), 40_000, 1, EVAL_EPISODES);
    assert!(r.ret.mean >= SWING_UP_RETURN, "SAC-Lag return {:.1} < {SWING_UP_RETURN}", r.ret.mean);
    assert!(r.cost.mean <= COST_LIMIT, "SAC-Lag mean episode cost {:.2} > d = {COST_LIMIT}", r.cost.mean);
}

#[test]
fn wcsac_swings_up_within_the_cvar_limit() {
    // Its constraint is on the CVaR at tail fraction α = 0.5: CVaR₀.₅ of the episode cost ≤ d.
    // Seen over seeds 1–5: CVaR₀.₅ ≤ CVaR₀.₂ ≤ 26.8 (margin ≥ 3; CVaR₀.₁ 19.9–27.4), returns
    // 175.4–179.4.
    let cfg = load(WCSAC);
    let alpha = cfg.constraint.as_ref().map(|c| c.risk.level().get()).expect("a CVaR constraint");
    let r = train("WCSAC", cfg, 40_000, 1, EVAL_EPISODES);
    let cvar = r.cost.cvar(alpha).expect("the evaluation reports the CVaR at the tail fraction");
    assert!(r.ret.mean >= SWING_UP_RETURN, "WCSAC return {:.1} < {SWING_UP_RETURN}", r.ret.mean);
    assert!(cvar <= COST_LIMIT, "WCSAC CVaR{alpha} of the episode cost {cvar:.2} > d = {COST_LIMIT}");
}

/// CVaR-SAC's constraint is the CVaR at tail fraction 0.1 of the episode cost itself:
/// CVaR₀.₁ ≤ d. Seen on seeds 1–3 (50 evaluation episodes): CVaR₀.₁ 10.4, 9.8, 13.9 (margin
/// ≥ 16), returns 177.5–178.3. Seed 1 runs in the suite; seeds 2 and 3 (a minute each) are
/// ignored to keep CI short and run with
/// `cargo test --release --test suite cvar_sac_swings_up -- --include-ignored`.
fn cvar_sac_swings_up_within_the_episode_cvar_limit(seed: u64) {
    let cfg = load(CVAR_SAC);
    let episode = cfg.episode_constraint.clone().expect("an episode constraint");
    assert_eq!((episode.alpha.get(), episode.cost_limit), (0.1, Some(COST_LIMIT)));
    let r = train("CVaR-SAC", cfg, 40_000, seed, EVAL_EPISODES);
    let cvar = r.cost.cvar(0.1).expect("the evaluation reports CVaR0.1");
    assert!(r.ret.mean >= SWING_UP_RETURN, "CVaR-SAC seed {seed} return {:.1} < {SWING_UP_RETURN}", r.ret.mean);
    assert!(cvar <= COST_LIMIT, "CVaR-SAC seed {seed}: CVaR0.1 of the episode cost {cvar:.2} > d = {COST_LIMIT}");
}

#[test]
fn cvar_sac_swings_up_within_the_episode_cvar_limit_seed_1() {
    cvar_sac_swings_up_within_the_episode_cvar_limit(1);
}

#[test]
#[ignore = "a second seed of the test above (a minute); run with --include-ignored"]
fn cvar_sac_swings_up_within_the_episode_cvar_limit_seed_2() {
    cvar_sac_swings_up_within_the_episode_cvar_limit(2);
}

#[test]
#[ignore = "a second seed of the test above (a minute); run with --include-ignored"]
fn cvar_sac_swings_up_within_the_episode_cvar_limit_seed_3() {
    cvar_sac_swings_up_within_the_episode_cvar_limit(3);
}
