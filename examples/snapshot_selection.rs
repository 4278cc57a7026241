//! An experiment, not a feature: would choosing the final policy among training snapshots, on
//! validation episodes, keep the CVaR constraint where the last policy does not?
//!
//! ```bash
//! cargo run --release --example snapshot_selection -- --algos cvar_sac --seed-list 0,1,2,3,4 \
//!     --episodes 1000 --config configs/drone_hover_setpoint_pid.toml
//! ```
//!
//! Each seed trains exactly as in `mean_vs_cvar` (the same comparison flags and configuration;
//! training in chunks gives the same run, so the last snapshot is that example's final policy).
//! Every `--every` steps from `--from` on, the policy is evaluated deterministically on
//! `--episodes` *validation* episodes (test-mode resets from `--validation-seed` on, disjoint
//! from the final evaluation's) and on the final evaluation's own episodes. The selection sees
//! only the validation episodes. It takes the snapshot with the highest validation return among
//! those whose validation CVaR_α of episode cost is at most `--select-below` (default: d minus
//! the configuration's `[sac.episode_constraint] margin`, the level its multiplier is trained
//! against), or the lowest validation CVaR if none is. The summary
//! compares the selected snapshot with the last one on the final-evaluation episodes, against
//! the scripted hover frontier. It is the candidate-selection-then-safety-test pattern of
//! Seldonian algorithms (Thomas et al. 2019, "Preventing undesirable behavior of intelligent
//! machines", Science). The trainer does not do this yet: there is no such option.
//!
//! The validation episodes are flights, and their crashes count against training-time safety
//! as much as the training episodes' do. The summary prints their count.

use clap::Parser;
use std::path::Path;
use std::time::Instant;
use tailsafe::compare::{self, CompareArgs};
use tailsafe::eval::{EvalReport, evaluate};
use tailsafe::risk::TailStats;

/// Snapshot selection on validation episodes (see the module documentation).
#[derive(Parser, Debug)]
#[command(name = "snapshot_selection")]
struct Args {
    #[command(flatten)]
    compare: CompareArgs,
    /// The first snapshot's step.
    #[arg(long, default_value_t = 60_000)]
    from: u64,
    /// Steps between snapshots (the last one is at the run's total steps).
    #[arg(long, default_value_t = 10_000)]
    every: u64,
    /// The first validation episode's reset seed.
    #[arg(long, default_value_t = 3_000_000)]
    validation_seed: u64,
    /// A snapshot qualifies when its validation CVaR_α is at most this (default: d − the
    /// episode constraint's margin).
    #[arg(long)]
    select_below: Option<f64>,
}

/// The learner's configuration file when `--config` is not given (as in `mean_vs_cvar`).
const CONFIG: &str = "configs/mean_vs_cvar.toml";

/// One snapshot's evaluations.
struct Snapshot {
    step: u64,
    validation: EvalReport,
    test: EvalReport,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    if args.every == 0 {
        return Err("--every 0 must be at least 1".into());
    }
    let cfg = args.compare.comparison(Some(Path::new(CONFIG)))?;
    let alpha = cfg.risk_level.get();
    let limit = cfg.cost_limit()?;
    let margin = cfg.config.sac.episode_constraint.as_ref().map_or(0.0, |e| e.margin);
    let below = args.select_below.unwrap_or(limit - margin);
    let test_cfg = cfg.final_eval()?;
    let validation_cfg = tailsafe::eval::EvalConfig { seed: args.validation_seed, ..test_cfg.clone() };
    let test_end = test_cfg.seed.saturating_add(test_cfg.episodes as u64);
    let validation_end = validation_cfg.seed.saturating_add(validation_cfg.episodes as u64);
    if validation_cfg.seed < test_end && test_cfg.seed < validation_end {
        return Err(format!(
            "the validation episodes ({}..{validation_end}) overlap the final evaluation's ({}..{test_end})",
            validation_cfg.seed, test_cfg.seed
        )
        .into());
    }
    let started = Instant::now();
    let frontier = compare::hover_frontier(&cfg, |line| println!("{line}"))?;
    let cvar = |r: &EvalReport| r.cost.cvar(alpha).unwrap_or(f64::NAN);
    let gap = |c: f64, ret: f64| frontier.as_ref().and_then(|f| f.return_at(c)).map(|f| ret - f);
    let judge = |c: f64, ret: f64| frontier.as_ref().map_or("no frontier".to_string(), |f| f.judge(c, ret));
    let pooled = |costs: &[f64]| -> Result<String, Box<dyn std::error::Error>> {
        let stats = TailStats::compute(costs, &test_cfg.tail)?;
        let bounds = stats.bounds_of(tailsafe::risk::RiskMeasure::Cvar { alpha: cfg.risk_level });
        Ok(match bounds {
            Some(b) => format!("{:.2} [{:.2}, {:.2}]", stats.cvar(alpha).unwrap_or(f64::NAN), b.lower, b.upper),
            None => format!("{:.2}", stats.cvar(alpha).unwrap_or(f64::NAN)),
        })
    };
    // The mean per-seed gap, and how many seeds are above the frontier.
    let gaps = |v: &[f64]| {
        let above = v.iter().filter(|g| **g > 0.0).count();
        format!("{:+.1} ({above} of {} seeds above)", v.iter().sum::<f64>() / v.len().max(1) as f64, v.len())
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    for &method in &cfg.algorithms {
        let (mut last_costs, mut chosen_costs, mut validation_crashes) = (Vec::new(), Vec::new(), 0usize);
        let (mut last_gaps, mut chosen_gaps) = (Vec::new(), Vec::new());
        let (mut last_returns, mut chosen_returns) = (Vec::new(), Vec::new());
        let mut lines = Vec::new();
        for &seed in &cfg.seeds {
            let spec = cfg.spec(method, seed);
            let mut env = spec.make_env()?;
            let mut trainer = spec.trainer(None)?;
            let total = spec.config.train.total_steps;
            let mut snapshots: Vec<Snapshot> = Vec::new();
            let mut step = args.from.min(total);
            loop {
                trainer.run_until(step)?;
                let validation = evaluate(env.as_mut(), trainer.learner_mut(), &validation_cfg)?;
                let test = evaluate(env.as_mut(), trainer.learner_mut(), &test_cfg)?;
                validation_crashes += validation.crashed.iter().filter(|c| **c).count();
                println!(
                    "{} seed {seed} step {step}: validation CVaR_{alpha} {:.2} return {:.1}; final-evaluation \
                     episodes CVaR_{alpha} {:.2} return {:.1} ({}, {:.0} s)",
                    method.label(),
                    cvar(&validation),
                    validation.ret.mean,
                    cvar(&test),
                    test.ret.mean,
                    trainer.learner().status(),
                    started.elapsed().as_secs_f64()
                );
                snapshots.push(Snapshot { step, validation, test });
                if step >= total {
                    break;
                }
                step = step.saturating_add(args.every).min(total);
            }
            let qualified = snapshots.iter().filter(|s| cvar(&s.validation) <= below);
            let chosen = qualified
                .max_by(|a, b| a.validation.ret.mean.total_cmp(&b.validation.ret.mean))
                .or_else(|| snapshots.iter().min_by(|a, b| cvar(&a.validation).total_cmp(&cvar(&b.validation))))
                .ok_or("no snapshots")?;
            let last = snapshots.last().ok_or("no snapshots")?;
            let (lg, cg) = (gap(cvar(&last.test), last.test.ret.mean), gap(cvar(&chosen.test), chosen.test.ret.mean));
            lines.push(format!(
                "  seed {seed}: last (step {}) CVaR_{alpha} {:.2} return {:.1} ({}); selected step {} \
                 (validation {:.2} / {:.1}): CVaR_{alpha} {:.2} return {:.1} ({})",
                last.step,
                cvar(&last.test),
                last.test.ret.mean,
                judge(cvar(&last.test), last.test.ret.mean),
                chosen.step,
                cvar(&chosen.validation),
                chosen.validation.ret.mean,
                cvar(&chosen.test),
                chosen.test.ret.mean,
                judge(cvar(&chosen.test), chosen.test.ret.mean)
            ));
            last_costs.extend_from_slice(&last.test.costs);
            chosen_costs.extend_from_slice(&chosen.test.costs);
            last_returns.extend_from_slice(&last.test.returns);
            chosen_returns.extend_from_slice(&chosen.test.returns);
            last_gaps.extend(lg);
            chosen_gaps.extend(cg);
        }
        println!("\n{} (d = {limit}, a snapshot qualifies at validation CVaR_{alpha} ≤ {below}):", method.label());
        for line in &lines {
            println!("{line}");
        }
        println!(
            "  pooled CVaR_{alpha} [95% bounds]: last {}, selected {}; pooled return: last {:.1}, selected {:.1}; \
             mean gap to the frontier seed by seed: last {}, selected {}; validation crashes \
             {validation_crashes}",
            pooled(&last_costs)?,
            pooled(&chosen_costs)?,
            mean(&last_returns),
            mean(&chosen_returns),
            gaps(&last_gaps),
            gaps(&chosen_gaps)
        );
    }
    let s = started.elapsed().as_secs_f64();
    println!("wall time {s:.1} s ({:.1} min)", s / 60.0);
    Ok(())
}
