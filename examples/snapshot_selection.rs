//! What choosing the run's policy among its snapshots does: the selected policy against the
//! last one, both on the final evaluation's episodes.
//!
//! ```bash
//! cargo run --release --example snapshot_selection -- --algos cvar_sac --seed-list 0,1,2,3,4 \
//!     --episodes 1000 --config configs/drone_hover_setpoint_pid.toml
//! ```
//!
//! The configuration must have a `[train.select]` section (`tailsafe::select`). Each seed
//! trains as in `mean_vs_cvar` with it, and this example makes the trainer's choice itself, in
//! chunks (training in chunks gives the same run): at every candidate step it validates the
//! policy with [`Candidate::of`] and [`Selection::consider`], the trainer's own rule, on the
//! section's validation episodes. It also evaluates every snapshot on the final evaluation's
//! episodes, which the choice never sees. The selected snapshot is then the policy
//! `mean_vs_cvar` reports for the same configuration, and the summary sets it against the last
//! snapshot, on the same episodes, against the scripted hover frontier.
//!
//! The validation episodes are flights, and their crashes count against training-time safety
//! as much as the training episodes' do. The summary prints their count.

use clap::Parser;
use std::path::Path;
use std::time::Instant;
use tailsafe::algos::cvar_sac::EstimateSource;
use tailsafe::compare::{self, CompareArgs};
use tailsafe::eval::{EvalReport, evaluate};
use tailsafe::risk::TailStats;
use tailsafe::select::{Candidate, Selection};

/// The selected snapshot against the last one (see the module documentation).
#[derive(Parser, Debug)]
#[command(name = "snapshot_selection")]
struct Args {
    #[command(flatten)]
    compare: CompareArgs,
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
    let cfg = args.compare.comparison(Some(Path::new(CONFIG)))?;
    if cfg.config.train.select.is_none() {
        return Err("the configuration has no [train.select] section: nothing to select".into());
    }
    if cfg.config.sac.episode_constraint.as_ref().is_some_and(|e| e.estimate_from == EstimateSource::Validation) {
        return Err("episode_constraint.estimate_from = \"validation\": the multiplier follows the trainer's own \
                    validations, which this example replaces with its own; run mean_vs_cvar instead"
            .into());
    }
    let alpha = cfg.risk_level.get();
    let limit = cfg.cost_limit()?;
    let test_cfg = cfg.final_eval()?;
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
        let mut below = f64::NAN;
        for &seed in &cfg.seeds {
            // The run's selection, as the trainer would resolve it; the trainer itself trains
            // without it, and the candidates are taken here on the same schedule.
            let mut spec = cfg.spec(method, seed);
            let train = spec.train_config();
            let (select, (level, risk)) = match (&train.select, train.selection_level()?) {
                (Some(select), Some(level)) => (select.clone(), level),
                _ => return Err("no selection to make".into()),
            };
            below = level;
            let validation_cfg = select.validation_eval(&train.eval);
            spec.config.train.select = None;
            let mut env = spec.make_env()?;
            let mut trainer = spec.trainer(None)?;
            let total = spec.config.train.total_steps;
            let mut snapshots: Vec<Snapshot> = Vec::new();
            let mut selection = Selection::new(select.from);
            let mut chosen = None;
            let mut step = select.from.min(total);
            loop {
                trainer.run_until(step)?;
                let validation = evaluate(env.as_mut(), trainer.learner_mut(), &validation_cfg)?;
                let test = evaluate(env.as_mut(), trainer.learner_mut(), &test_cfg)?;
                validation_crashes += validation.crashed.iter().filter(|c| **c).count();
                if selection.consider(Candidate::of(step, &validation, risk, level)?) {
                    chosen = Some(snapshots.len());
                }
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
                step = step.saturating_add(select.every).min(total);
            }
            let chosen = chosen.and_then(|i| snapshots.get(i)).ok_or("no snapshots")?;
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
