//! A comparison as a small sweep: `tailsafe compare` on any backend.

use super::{Backend, Setting, SweepPlan, execute, run_task};
use crate::compare::{self, AlgorithmRuns, Comparison, ComparisonConfig, SeedRun};
use crate::run::Method;
use crate::{Error, Result};
use std::path::Path;
use std::time::Instant;

/// [`compare::run`] on a sweep backend (the same runs, results and table): the comparison is a
/// small sweep of one setting
/// per algorithm, each with every seed, whose plan goes to `out/sweep.json` (so that
/// `tailsafe analyze out` reads it too). Every run starts afresh (an old run folder of the same
/// name is removed first). With [`Backend::Processes`] the runs go on several processes at
/// once; a failed run fails the comparison, naming every failed run, after the others ended.
pub fn run_comparison(
    cfg: &ComparisonConfig,
    out: &Path,
    backend: &Backend,
    mut log: impl FnMut(&str),
) -> Result<Comparison> {
    cfg.validate()?;
    let frontier = compare::hover_frontier(cfg, &mut log)?;
    let plan = SweepPlan::new("compare", Setting::of_comparison(cfg)?)?;
    for run in &plan.runs {
        let dir = SweepPlan::run_dir(out, run);
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        }
    }
    let alpha = cfg.risk_level.get();
    let describe = |algorithm: Method, s: &SeedRun| {
        format!(
            "  {:<15} seed {}: {:>5.0} s; return {:.1}, mean cost {:.2}, CVaR_{alpha} {:.2}, crash rate {:.3}",
            algorithm.label(),
            s.seed,
            s.seconds,
            s.report.ret.mean,
            s.report.cost.mean,
            s.report.cost.cvar(alpha).unwrap_or(f64::NAN),
            s.report.crash_rate
        )
    };
    let mut finished: Vec<SeedRun> = Vec::new();
    match backend {
        Backend::InProcess { threads } => {
            plan.write(out)?;
            for (i, run) in plan.runs.iter().enumerate() {
                let started = Instant::now();
                run_task(&plan, out, i, *threads)?;
                let s = SeedRun::load(&SweepPlan::run_dir(out, run), run.seed, started.elapsed().as_secs_f64())?;
                log(&describe(plan.settings[run.setting].method(), &s));
                finished.push(s);
            }
        }
        Backend::Processes { .. } => {
            let outcome = execute(&plan, out, backend, &mut log)?;
            outcome.check()?;
            for (i, run) in plan.runs.iter().enumerate() {
                let seconds = outcome.runs.iter().find(|r| r.index == i).map_or(0.0, |r| r.seconds);
                let s = SeedRun::load(&SweepPlan::run_dir(out, run), run.seed, seconds)?;
                log(&describe(plan.settings[run.setting].method(), &s));
                finished.push(s);
            }
        }
    }
    let mut runs = Vec::new();
    let mut finished = finished.into_iter();
    for &algorithm in &cfg.algorithms {
        runs.push(AlgorithmRuns::new(algorithm, finished.by_ref().take(cfg.seeds.len()).collect()));
    }
    let mut comparison = Comparison::new(cfg, runs, frontier)?;
    comparison.evaluate_shifts(out, &mut log)?;
    Ok(comparison)
}
