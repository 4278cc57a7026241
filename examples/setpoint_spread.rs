//! Where a hover-setpoint learner's return goes against the scripted hover frontier.
//!
//! ```bash
//! # the learners of a mean_vs_cvar run (any run folders of the drone behind HoverSetpoint)
//! cargo run --release --example setpoint_spread -- --episodes 1000 \
//!     --config configs/drone_hover_setpoint_select.toml \
//!     --runs runs/mean_vs_cvar/runs/drone__cvar_sac__0,runs/mean_vs_cvar/runs/drone__cvar_sac__1
//! # how much the per-seed gap to the frontier moves for a policy that is a hover controller
//! cargo run --release --example setpoint_spread -- --episodes 1000 \
//!     --config configs/drone_hover_setpoint_select.toml --null-sets 8
//! ```
//!
//! With `--runs`, each run's policy (the selected one, `tailsafe::select`) flies the final
//! evaluation's episodes (`--episodes`, `--final-eval-seed` as in `mean_vs_cvar`), and the
//! example records the altitude setpoint it commands at every step. It prints:
//! - its CVaR_α and return against the hover frontier, as `mean_vs_cvar` judges them;
//! - the setpoint's mean, standard deviation and 5/50/95% quantiles over all steps;
//! - the mean setpoint in each 25-step block of the episode;
//! - the slope of the setpoint at step 50 regressed on the episode's start altitude: 1 when the
//!   policy holds whatever altitude it starts at, 0 when it flies to the same altitude from any
//!   start;
//! - the spread across episodes of the mean setpoint over each episode's last 50 steps;
//! - the hover controller held at the policy's mean setpoint, on the same episodes.
//!
//! On a concave frontier a policy whose altitude spreads across episodes sits below the frontier
//! even when its mean altitude is on it: the last line separates the altitude the learner chose
//! from the cost of its spread.
//!
//! With `--null-sets K`, the frontier is built on K disjoint sets of evaluation episodes, and on
//! each the hover controller at the midpoints between the frontier's altitudes is judged against
//! it: the spread of those gaps is the gap's own noise for a policy on the frontier.
//!
//! With `--runs` and `--eval-sets K`, each run's policy and the frontier's controllers also fly
//! K more disjoint sets of `--episodes` episodes (the null sets' seeds: the final evaluation's
//! first seed + 7 000 000 onward, away from the validation's and the final evaluation's). On
//! each set the policy is judged against the frontier built on that set, as `mean_vs_cvar`
//! judges it on its one set; the example prints the K gaps, their mean and standard deviation,
//! and the gap on all K·episodes episodes pooled, against the frontier on the same pooled
//! episodes. The standard deviation is the noise of one seed's gap from its evaluation alone
//! (the policy fixed); the pooled gap is that policy's gap measured K times more precisely.

use clap::Parser;
use std::path::{Path, PathBuf};
use tailsafe::agent::Policy;
use tailsafe::compare::{self, CompareArgs, HoverFrontier, HoverPolicy};
use tailsafe::envs::drone::HoverController;
use tailsafe::envs::{Drone, Rng};
use tailsafe::eval::{self, EvalConfig, EvalReport};
use tailsafe::run::RunSpec;
use tailsafe::select::PolicyChoice;

/// See the module documentation.
#[derive(Parser, Debug)]
#[command(name = "setpoint_spread")]
struct Args {
    #[command(flatten)]
    compare: CompareArgs,
    /// Run folders whose policies to inspect (comma-separated).
    #[arg(long, value_delimiter = ',')]
    runs: Vec<PathBuf>,
    /// Disjoint evaluation sets for the frontier gap's noise (0: none).
    #[arg(long, default_value_t = 0)]
    null_sets: usize,
    /// With `--runs`: disjoint evaluation sets on which to judge each run's policy again (0: none).
    #[arg(long, default_value_t = 0)]
    eval_sets: usize,
}

/// Seed offset of the null sets and the extra evaluation sets from the final evaluation's first
/// seed.
const SET_OFFSET: u64 = 7_000_000;

/// A frontier built from the per-episode results of its controllers on `range` of their
/// episodes (one slice of a longer evaluation).
fn frontier_on(
    altitudes: &[f64],
    reports: &[EvalReport],
    range: std::ops::Range<usize>,
    alpha: f64,
) -> Result<HoverFrontier, Box<dyn std::error::Error>> {
    let mut points = Vec::new();
    for (&altitude, r) in altitudes.iter().zip(reports) {
        let (ret, cvar, crash_rate) = slice_stats(r, range.clone(), alpha)?;
        points.push(compare::FrontierPoint { altitude, ret, cvar, crash_rate });
    }
    Ok(HoverFrontier { points })
}

/// Mean return, CVaR_α of the episode cost and crash rate of `range` of a report's episodes.
fn slice_stats(
    r: &EvalReport,
    range: std::ops::Range<usize>,
    alpha: f64,
) -> Result<(f64, f64, f64), Box<dyn std::error::Error>> {
    let n = range.len() as f64;
    let ret = r.returns[range.clone()].iter().sum::<f64>() / n;
    let cvar = tailsafe::risk::cvar(&r.costs[range.clone()], alpha)?;
    let crashes = r.crashed[range].iter().filter(|c| **c).count() as f64;
    Ok((ret, cvar, crashes / n))
}

/// The learner's configuration file when `--config` is not given (as in `mean_vs_cvar`).
const CONFIG: &str = "configs/mean_vs_cvar.toml";

/// A policy that records, at every step, the action (the setpoint's one component) and the
/// drone's altitude (the observation's z/2, times 2).
struct Recorder<'a> {
    inner: &'a mut dyn Policy,
    actions: Vec<f32>,
    altitudes: Vec<f64>,
}

impl Policy for Recorder<'_> {
    fn act(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> tailsafe::Result<Vec<f32>> {
        let action = self.inner.act(obs, deterministic, rng)?;
        self.actions.push(action[0]);
        self.altitudes.push(2.0 * f64::from(obs[1]));
        Ok(action)
    }
}

/// Mean and (population) standard deviation.
fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    (mean, (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt())
}

/// The sample standard deviation (n − 1 in the denominator); NaN below two values.
fn sample_sd(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return f64::NAN;
    }
    let mean = mean_sd(v).0;
    (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let cfg = args.compare.comparison(Some(Path::new(CONFIG)))?;
    let alpha = cfg.risk_level.get();
    let drone = cfg.config.drone.clone().unwrap_or_default();
    let mut env = Drone::new(drone.clone())?;
    let cvar = |r: &EvalReport| r.cost.cvar(alpha).ok_or(format!("no CVaR at tail fraction {alpha}"));
    let eval_cfg = |cfg: &compare::ComparisonConfig| -> tailsafe::Result<EvalConfig> {
        let mut e = cfg.final_eval()?;
        e.tail.bootstrap_resamples = 0;
        Ok(e)
    };

    if args.null_sets > 0 {
        let base = cfg.final_eval_seed;
        let mut gaps = Vec::new();
        for k in 0..args.null_sets as u64 {
            // Disjoint from the final evaluation's and the validation's episodes.
            let mut set = cfg.clone();
            set.final_eval_seed = base + SET_OFFSET + k * cfg.episodes as u64;
            let frontier =
                compare::hover_frontier(&set, |_| {})?.ok_or("the frontier needs the drone and altitudes")?;
            let mut line = format!("set {k} (episodes from seed {}):", set.final_eval_seed);
            for pair in frontier.points.windows(2) {
                let altitude = (pair[0].altitude + pair[1].altitude) / 2.0;
                let report = eval::evaluate(
                    &mut env,
                    &mut HoverPolicy(HoverController::new(&drone, altitude)),
                    &eval_cfg(&set)?,
                )?;
                let c = cvar(&report)?;
                if let Some(f) = frontier.return_at(c) {
                    gaps.push(report.ret.mean - f);
                    line.push_str(&format!(" {altitude:.2} m {:+.1};", report.ret.mean - f));
                }
            }
            println!("{line}");
        }
        let (mean, sd) = (mean_sd(&gaps).0, sample_sd(&gaps));
        let worst = gaps.iter().copied().fold(f64::INFINITY, f64::min);
        println!(
            "hover controllers between the frontier's altitudes, {} gaps: mean {mean:+.2}, standard deviation {sd:.2}, \
             lowest {worst:+.1}",
            gaps.len()
        );
    }

    if args.runs.is_empty() {
        return Ok(());
    }
    let frontier: HoverFrontier =
        compare::hover_frontier(&cfg, |_| {})?.ok_or("the frontier needs the drone and altitudes")?;
    let final_eval = eval_cfg(&cfg)?;
    // The extra sets: one long evaluation of each frontier controller, sliced per set.
    let n = cfg.episodes;
    let long_eval =
        EvalConfig { episodes: n * args.eval_sets, seed: cfg.final_eval_seed + SET_OFFSET, ..final_eval.clone() };
    let mut frontiers = Vec::new();
    if args.eval_sets > 0 {
        let mut reports = Vec::new();
        for &altitude in &cfg.frontier_altitudes {
            reports.push(eval::evaluate(
                &mut env,
                &mut HoverPolicy(HoverController::new(&drone, altitude)),
                &long_eval,
            )?);
        }
        for k in 0..args.eval_sets {
            frontiers.push(frontier_on(&cfg.frontier_altitudes, &reports, k * n..(k + 1) * n, alpha)?);
        }
        frontiers.push(frontier_on(&cfg.frontier_altitudes, &reports, 0..n * args.eval_sets, alpha)?);
    }
    for dir in &args.runs {
        let spec = RunSpec::load(dir)?;
        let setpoint =
            spec.config.hover_setpoint.clone().ok_or(format!("{}: not a hover-setpoint run", dir.display()))?;
        let (mut run_env, mut learner) = spec.load_policy(dir, &[], PolicyChoice::Selected)?;
        if run_env.action_space().dim() != 1 {
            return Err(format!(
                "{}: the policy commands {} values, not one setpoint",
                dir.display(),
                run_env.action_space().dim()
            )
            .into());
        }
        let mut rec = Recorder { inner: learner.as_mut(), actions: Vec::new(), altitudes: Vec::new() };
        let report = eval::evaluate(run_env.as_mut(), &mut rec, &final_eval)?;
        let c = cvar(&report)?;
        println!(
            "{}: CVaR_{alpha} {c:.2}, return {:.1}; {}",
            dir.display(),
            report.ret.mean,
            frontier.judge(c, report.ret.mean)
        );
        if args.eval_sets > 0 {
            let (mut set_env, mut learner) = spec.load_policy(dir, &[], PolicyChoice::Selected)?;
            let long = eval::evaluate(set_env.as_mut(), learner.as_mut(), &long_eval)?;
            // The policy's CVaR and return on `range` of the long evaluation, judged against `f`.
            let judge = |f: &HoverFrontier, range: std::ops::Range<usize>| -> Result<_, Box<dyn std::error::Error>> {
                let (ret, c, _) = slice_stats(&long, range, alpha)?;
                let gap = f.return_at(c).map(|at| ret - at);
                let text = match gap {
                    Some(g) => format!("{c:.2} / {ret:.1} ({g:+.1})"),
                    None => format!("{c:.2} / {ret:.1} (outside)"),
                };
                Ok((text, gap))
            };
            let (mut gaps, mut line) = (Vec::new(), Vec::new());
            for (k, f) in frontiers.iter().take(args.eval_sets).enumerate() {
                let (text, gap) = judge(f, k * n..(k + 1) * n)?;
                gaps.extend(gap);
                line.push(text);
            }
            let (mean, _) = mean_sd(&gaps);
            let sd = sample_sd(&gaps);
            let below = gaps.iter().filter(|g| **g < 0.0).count();
            println!(
                "  {} more sets of {n} episodes (CVaR_{alpha} / return (gap)): {}",
                args.eval_sets,
                line.join(", ")
            );
            println!(
                "  their gaps: mean {mean:+.2}, standard deviation {sd:.2}, {below} of {} below the frontier; \
                 pooled over the {} episodes: {}",
                gaps.len(),
                n * args.eval_sets,
                judge(&frontiers[args.eval_sets], 0..n * args.eval_sets)?.0
            );
        }
        let setpoints: Vec<f64> = rec.actions.iter().map(|a| setpoint.altitude_of(*a)).collect();
        let (mean, sd) = mean_sd(&setpoints);
        let mut sorted = setpoints.clone();
        sorted.sort_by(f64::total_cmp);
        let q = |p: f64| sorted[((sorted.len() - 1) as f64 * p).round() as usize];
        println!(
            "  setpoint over all steps: mean {mean:.3} m, standard deviation {sd:.3}, quantiles 5/50/95% {:.3} / {:.3} / {:.3}",
            q(0.05),
            q(0.5),
            q(0.95)
        );
        // Per episode (the report's lengths split the recorded steps).
        let (mut blocks, mut starts, mut at_50, mut ends) = (vec![Vec::new(); 10], Vec::new(), Vec::new(), Vec::new());
        let mut offset = 0;
        for &len in &report.lengths {
            let episode = &setpoints[offset..offset + len];
            for (t, s) in episode.iter().enumerate() {
                blocks[(t / 25).min(9)].push(*s);
            }
            if len >= 50 {
                starts.push(rec.altitudes[offset]);
                at_50.push(episode[49]);
                ends.push(mean_sd(&episode[len - 50..]).0);
            }
            offset += len;
        }
        let block_means: Vec<String> = blocks.iter().map(|b| format!("{:.3}", mean_sd(b).0)).collect();
        println!("  mean setpoint by 25-step block: {}", block_means.join(" "));
        let (start_mean, start_sd) = mean_sd(&starts);
        let at_50_mean = mean_sd(&at_50).0;
        let cov = starts.iter().zip(&at_50).map(|(z, s)| (z - start_mean) * (s - at_50_mean)).sum::<f64>()
            / starts.len() as f64;
        let (end_mean, end_sd) = mean_sd(&ends);
        println!(
            "  setpoint at step 50 on the start altitude: slope {:.2} ({} episodes of 50 steps or more); last 50 steps' mean \
             setpoint across episodes: mean {end_mean:.3} m, standard deviation {end_sd:.3}",
            cov / start_sd.powi(2),
            starts.len()
        );
        let held = eval::evaluate(&mut env, &mut HoverPolicy(HoverController::new(&drone, mean)), &final_eval)?;
        let hc = cvar(&held)?;
        println!(
            "  the hover controller held at {mean:.3} m: CVaR_{alpha} {hc:.2}, return {:.1}; {}",
            held.ret.mean,
            frontier.judge(hc, held.ret.mean)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tailsafe::compare::ComparisonConfig;
    use tailsafe::env::EnvId;

    /// Each slice of one long evaluation gives the frontier that `hover_frontier` builds on the
    /// same episodes: the first slice is the final evaluation's own, the next one starts where
    /// it ends.
    #[test]
    fn sliced_frontiers_are_the_frontiers_of_their_episodes() -> Result<(), Box<dyn std::error::Error>> {
        let mut cfg = ComparisonConfig::new(EnvId::Drone);
        cfg.episodes = 20;
        cfg.frontier_altitudes = vec![0.4, 0.6, 0.9];
        let alpha = cfg.risk_level.get();
        let drone = cfg.config.drone.clone().unwrap_or_default();
        let mut env = Drone::new(drone.clone())?;
        let mut one = cfg.final_eval()?;
        one.tail.bootstrap_resamples = 0;
        let long = EvalConfig { episodes: 40, ..one };
        let mut reports = Vec::new();
        for &altitude in &cfg.frontier_altitudes {
            reports.push(eval::evaluate(&mut env, &mut HoverPolicy(HoverController::new(&drone, altitude)), &long)?);
        }
        let mut next = cfg.clone();
        next.final_eval_seed += 20;
        for (set, range) in [(&cfg, 0..20), (&next, 20..40)] {
            let sliced = frontier_on(&cfg.frontier_altitudes, &reports, range.clone(), alpha)?;
            let built = compare::hover_frontier(set, |_| {})?.ok_or("no frontier")?;
            assert_eq!(sliced.points.len(), built.points.len());
            for (s, b) in sliced.points.iter().zip(&built.points) {
                let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * (1.0 + y.abs());
                assert!(
                    s.altitude == b.altitude
                        && close(s.ret, b.ret)
                        && close(s.cvar, b.cvar)
                        && close(s.crash_rate, b.crash_rate),
                    "episodes {range:?}: sliced {s:?}, built {b:?}"
                );
            }
        }
        // The two sets are different episodes (else the test could not tell the slices apart).
        assert_ne!(reports[0].returns[..20], reports[0].returns[20..]);
        Ok(())
    }
}
