//! Coverage of the reports' one-sided confidence bounds, by simulation on distributions whose
//! true mean, CVaR_α and P(C > d) are known in closed form.
//!
//! For each distribution and each number of evaluation episodes n ∈ {100, 500, 1000}, 2000
//! simulated evaluations draw n i.i.d. episode costs and compute [`TailStats`] the way an
//! evaluation does; the coverage of a bound is the fraction of evaluations in which it lies on the
//! correct side of the true value (upper ≥ true, lower ≤ true). A 95% bound must cover at least
//! 95% of the time; with 2000 trials the Monte-Carlo standard error is 0.5%, and the test asserts
//! an empirical coverage ≥ 0.94 for every bound the reports rely on as certified: the
//! Clopper–Pearson bounds of P(C > d), and both distribution-free bounds of the mean and the CVaR,
//! the betting bounds (the default with a cost bound) and DKW's (Thomas & Learned-Miller 2019).
//! The percentile bootstrap is measured and printed, not asserted: it is the fallback when no
//! cost bound is known, and its shortfall on rare crashes is asserted instead, so that the
//! documentation stays true. Next to the coverage the test prints the mean lower and upper
//! bounds of each method, and asserts that the betting upper bound of CVaR_0.1 on the drone-like
//! mixture is far below DKW's (the reason it exists).
//!
//! The distributions:
//!
//! - **crash mixtures**: cost 0 with probability 1 − p, else a crash costing U(52, 62)
//!   (57 ± 5). With p ≤ α the worst α-tail holds every crash and zeros, so
//!   CVaR_α = p·57/α; with p > α it is the worst α/p of the crash costs, U(62 − 10α/p, 62), so
//!   CVaR_α = 62 − 5α/p. The mean is 57p and P(C > 10) = p. Costs lie in [0, 62]: p = 0.05 and
//!   p = 0.01 use b = 62, and the **drone-like** p = 0.015 uses the drone's a-priori bound
//!   b = 299 (249 hazard steps and a crash), far above every cost, as in the reports.
//! - **lognormal**(μ = 0, σ = 1): CVaR_α = e^{μ+σ²/2}·Φ(σ − z_{1−α})/α, the mean e^{μ+σ²/2},
//!   P(C > d) = 1 − Φ((ln d − μ)/σ). Unbounded, so only the bootstrap applies; the same
//!   lognormal clipped at b = 30 (min(X, b), whose CVaR is computed below) checks DKW (and only
//!   DKW, to keep the test short).
//!
//! Run it with `cargo test --test suite cvar_bounds:: -- --nocapture` to see the coverage table and the
//! wall time (in the test profile about 39 s of CPU time, 20 s of it for the betting bounds and
//! the drone-like case; on 2 busy cores it ran in 83 s against 52 s without them). The bootstrap uses 200 resamples here (the reports use 1000): the coverage of a
//! percentile bound depends on the resampling distribution, not on the resample count, once the
//! count resolves its 5% quantile.

use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use statrs::distribution::{ContinuousCDF, Normal};
use std::time::Instant;
use tailsafe::envs::Rng;
use tailsafe::risk::{BoundMethod, Bounds, DistributionFree, RiskLevel, RiskMeasure, TailStats, TailStatsConfig};

const TRIALS: usize = 2000;
const SIZES: [usize; 3] = [100, 500, 1000];
const LEVELS: [f64; 2] = [0.1, 0.01];
const CONFIDENCE: f64 = 0.95;
const RESAMPLES: usize = 200;
/// The least empirical coverage accepted for a certified 95% bound (2 Monte-Carlo standard errors
/// below 0.95 at 2000 trials).
const MIN_COVERAGE: f64 = 0.94;
/// The pooled size of the drone's reports (5 seeds × 1000 episodes), where only the widths of the
/// drone-like case are measured, over `POOLED_TRIALS` trials.
const POOLED_N: usize = 5000;
const POOLED_TRIALS: usize = 200;

/// A distribution of episode cost with its true statistics.
struct Case {
    name: &'static str,
    sample: Box<dyn Fn(&mut Rng) -> f64 + Sync>,
    mean: f64,
    /// (alpha, CVaR_alpha) per `LEVELS`.
    cvar: [f64; 2],
    limit: f64,
    p_exceed: f64,
    /// The a-priori bound b of the distribution-free bounds, for bounded costs.
    cost_bound: Option<f64>,
    /// Whether to measure the bootstrap too (not for the clipped lognormal: the lognormal has it).
    bootstrap: bool,
}

fn crash_mixture(p: f64, cost_bound: f64) -> Case {
    let cvar = LEVELS.map(|a| if p <= a { p * 57.0 / a } else { 62.0 - 5.0 * a / p });
    Case {
        name: match p {
            0.05 => "crash p = 0.05",
            0.01 => "crash p = 0.01",
            _ => "drone p = 0.015",
        },
        sample: Box::new(move |rng: &mut Rng| if rng.uniform() < p { rng.uniform_range(52.0, 62.0) } else { 0.0 }),
        mean: 57.0 * p,
        cvar,
        limit: 10.0,
        p_exceed: p,
        cost_bound: Some(cost_bound),
        bootstrap: true,
    }
}

fn std_normal() -> Normal {
    Normal::new(0.0, 1.0).expect("the standard normal")
}

/// Lognormal(0, 1), optionally clipped at `clip`: min(X, clip).
fn lognormal(clip: Option<f64>) -> Case {
    let phi = std_normal();
    let (mu, sigma) = (0.0_f64, 1.0_f64);
    let scale = (mu + sigma * sigma / 2.0).exp();
    // E[X; X > t] = scale·Φ((μ + σ² − ln t)/σ) (the lognormal's partial expectation).
    let partial = |t: f64| scale * phi.cdf((mu + sigma * sigma - t.ln()) / sigma);
    let survival = |t: f64| 1.0 - phi.cdf((t.ln() - mu) / sigma);
    let (mean, cvar) = match clip {
        None => (scale, LEVELS.map(|a| scale * phi.cdf(sigma - phi.inverse_cdf(1.0 - a)) / a)),
        Some(b) => {
            // min(X, b): E = E[X; X ≤ b] + b·P(X > b); its α-tail (b above VaR_α) holds
            // X ∈ (VaR_α, b] and the clipped mass at b.
            let mean = scale - partial(b) + b * survival(b);
            let cvar = LEVELS.map(|a| {
                let var = (mu + sigma * phi.inverse_cdf(1.0 - a)).exp();
                assert!(var < b, "the clip must lie above VaR_{a}");
                (partial(var) - partial(b) + b * survival(b)) / a
            });
            (mean, cvar)
        }
    };
    Case {
        name: if clip.is_some() { "lognormal ∧ 30" } else { "lognormal" },
        sample: Box::new(move |rng: &mut Rng| {
            let z: f64 = StandardNormal.sample(rng);
            let x = (mu + sigma * z).exp();
            clip.map_or(x, |b| x.min(b))
        }),
        mean,
        cvar,
        limit: 5.0,
        p_exceed: survival(5.0),
        cost_bound: clip,
        bootstrap: clip.is_none(),
    }
}

/// The methods measured: the two distribution-free ones (bounded cases) and the bootstrap.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Method {
    Betting,
    Dkw,
    Bootstrap,
}

impl Method {
    fn name(self) -> &'static str {
        match self {
            Method::Betting => "betting",
            Method::Dkw => "DKW",
            Method::Bootstrap => "bootstrap",
        }
    }

    /// The methods that apply to `case`.
    fn of(case: &Case) -> Vec<Method> {
        let mut m = Vec::new();
        if case.cost_bound.is_some() {
            m.extend([Method::Betting, Method::Dkw]);
        }
        if case.bootstrap {
            m.push(Method::Bootstrap);
        }
        m
    }
}

/// Coverage counts of one method: upper and lower bounds of the mean, each level's CVaR, and
/// P(C > d); and the sums of the bounds (for their means).
#[derive(Clone, Copy, Default)]
struct Coverage {
    mean: [usize; 2],
    cvar: [[usize; 2]; 2],
    p_exceed: [usize; 2],
    /// Σ (upper, lower) of the mean and of each level's CVaR.
    sums: [[f64; 2]; 3],
    trials: usize,
}

impl Coverage {
    fn add(mut self, other: Coverage) -> Coverage {
        for k in 0..2 {
            self.mean[k] += other.mean[k];
            self.p_exceed[k] += other.p_exceed[k];
            for l in 0..2 {
                self.cvar[l][k] += other.cvar[l][k];
            }
            for q in 0..3 {
                self.sums[q][k] += other.sums[q][k];
            }
        }
        self.trials += other.trials;
        self
    }

    fn rate(&self, c: usize) -> f64 {
        c as f64 / self.trials as f64
    }

    /// The mean (upper, lower) bound of quantity `q` (0: mean, 1: CVaR_0.1, 2: CVaR_0.01).
    fn mean_bounds(&self, q: usize) -> [f64; 2] {
        self.sums[q].map(|s| s / self.trials as f64)
    }
}

/// [upper covers, lower covers] as counts.
fn covers(b: Bounds, truth: f64) -> [usize; 2] {
    [usize::from(b.upper >= truth), usize::from(b.lower <= truth)]
}

fn count(s: &TailStats, case: &Case) -> Coverage {
    let mean = s.bounds_of(RiskMeasure::Expectation).expect("bounds on the mean");
    let cvar = [0, 1].map(|l| s.levels[l].cvar_bounds.expect("bounds on the CVaR"));
    Coverage {
        mean: covers(mean, case.mean),
        cvar: [0, 1].map(|l| covers(cvar[l], case.cvar[l])),
        p_exceed: covers(s.p_exceed_bounds.expect("Clopper–Pearson bounds"), case.p_exceed),
        sums: [[mean.upper, mean.lower], [cvar[0].upper, cvar[0].lower], [cvar[1].upper, cvar[1].lower]],
        trials: 1,
    }
}

/// The statistics of `costs` under `method`, asserting that the method is the one in force.
fn stats(costs: &[f64], case: &Case, method: Method, trial: usize) -> TailStats {
    let levels: Vec<RiskLevel> = LEVELS.iter().map(|&a| RiskLevel::new(a).expect("a valid level")).collect();
    let base = TailStatsConfig {
        levels,
        limit: Some(case.limit),
        confidence: CONFIDENCE,
        bootstrap_resamples: 0,
        ..TailStatsConfig::default()
    };
    let (cfg, expected) = match (method, case.cost_bound) {
        (Method::Betting, Some(b)) => {
            (TailStatsConfig { cost_bound: Some(b), ..base }, BoundMethod::Betting { cost_bound: b })
        }
        (Method::Dkw, Some(b)) => (
            TailStatsConfig { cost_bound: Some(b), distribution_free: DistributionFree::Dkw, ..base },
            BoundMethod::Dkw { cost_bound: b },
        ),
        _ => (
            TailStatsConfig { bootstrap_resamples: RESAMPLES, seed: trial as u64, ..base },
            BoundMethod::Bootstrap { resamples: RESAMPLES },
        ),
    };
    let s = TailStats::compute(costs, &cfg).expect("statistics");
    assert_eq!(s.bound_method, Some(expected));
    s
}

/// The coverage of each method of `case` over `trials` evaluations of n episodes.
fn simulate(case: &Case, case_index: u64, n: usize, trials: usize) -> Vec<(Method, Coverage)> {
    let methods = Method::of(case);
    let empty = vec![Coverage::default(); methods.len()];
    let totals = (0..trials)
        .into_par_iter()
        .map(|trial| {
            let mut rng = Rng::seed_from(((case_index * 10 + n as u64) << 32) + trial as u64);
            let costs: Vec<f64> = (0..n).map(|_| (case.sample)(&mut rng)).collect();
            methods.iter().map(|&m| count(&stats(&costs, case, m, trial), case)).collect::<Vec<_>>()
        })
        .reduce(|| empty.clone(), |a, b| a.into_iter().zip(b).map(|(x, y)| x.add(y)).collect());
    methods.into_iter().zip(totals).collect()
}

/// One printed line: upper/lower coverage of the mean, each CVaR and P(C > d), then the mean
/// [lower, upper] bounds of the mean and each CVaR.
fn line(case: &str, method: Method, n: usize, c: &Coverage) -> String {
    let pair = |x: [usize; 2]| format!("{:.3}/{:.3}", c.rate(x[0]), c.rate(x[1]));
    let bounds = |q: usize| {
        let [u, l] = c.mean_bounds(q);
        format!("[{l:.2}, {u:.2}]")
    };
    format!(
        "{case:<16} {:<9} n = {n:>4}: mean {}  CVaR0.1 {}  CVaR0.01 {}  P(C>d) {} | mean {}  CVaR0.1 {}  CVaR0.01 {}",
        method.name(),
        pair(c.mean),
        pair(c.cvar[0]),
        pair(c.cvar[1]),
        pair(c.p_exceed),
        bounds(0),
        bounds(1),
        bounds(2)
    )
}

#[test]
fn confidence_bounds_cover_their_true_values() {
    let started = Instant::now();
    let cases = [
        crash_mixture(0.05, 62.0),
        crash_mixture(0.01, 62.0),
        crash_mixture(0.015, 299.0),
        lognormal(None),
        lognormal(Some(30.0)),
    ];
    println!(
        "coverage (upper/lower) of one-sided {CONFIDENCE} bounds over {TRIALS} trials each | mean [lower, upper] bounds:"
    );
    let mut failures = Vec::new();
    let mut bootstrap_shortfall = None;
    let mut drone_cvar10_upper = Vec::new();
    for (i, case) in cases.iter().enumerate() {
        println!("{}: mean {:.3}, CVaR0.1 {:.3}, CVaR0.01 {:.3}", case.name, case.mean, case.cvar[0], case.cvar[1]);
        for n in SIZES {
            let measured = simulate(case, i as u64, n, TRIALS);
            for (method, c) in &measured {
                println!("{}", line(case.name, *method, n, c));
                if *method == Method::Bootstrap && case.name == "crash p = 0.01" && n == 100 {
                    bootstrap_shortfall = Some(c.rate(c.cvar[0][0]));
                }
                if case.name == "drone p = 0.015" && n == 1000 {
                    drone_cvar10_upper.push((*method, c.mean_bounds(1)[0]));
                }
                // Clopper–Pearson is the P(C > d) bound of every method.
                let mut certified = vec![("Clopper–Pearson P(C > d)", c.p_exceed)];
                if *method != Method::Bootstrap {
                    certified.extend([("mean", c.mean), ("CVaR0.1", c.cvar[0]), ("CVaR0.01", c.cvar[1])]);
                }
                for (what, k) in certified {
                    for (j, side) in ["upper", "lower"].iter().enumerate() {
                        if c.rate(k[j]) < MIN_COVERAGE {
                            failures.push(format!(
                                "{}, n = {n}: {} {side} bound of {what}: {}",
                                case.name,
                                method.name(),
                                c.rate(k[j])
                            ));
                        }
                    }
                }
            }
        }
    }
    // The drone-like mixture at the pooled size of the reports: widths only (fewer trials).
    let drone = &cases[2];
    for (method, c) in simulate(drone, 2, POOLED_N, POOLED_TRIALS) {
        println!("{} ({POOLED_TRIALS} trials)", line(drone.name, method, POOLED_N, &c));
    }
    let seconds = started.elapsed().as_secs_f64();
    println!("wall time {seconds:.1} s");
    assert!(failures.is_empty(), "bounds below {MIN_COVERAGE} coverage:\n{}", failures.join("\n"));
    // The bootstrap cannot cover a 1% crash rate at n = 100: with probability 0.99^100 = 0.37 no
    // crash is seen and every resample is 0. The module docs say so; keep them true.
    let shortfall = bootstrap_shortfall.expect("the p = 0.01 case ran");
    assert!(shortfall < 0.9, "bootstrap upper bound of CVaR0.1 at p = 0.01, n = 100 covers {shortfall}");
    // The betting upper bound of CVaR_0.1 on the drone-like mixture (8.55) at n = 1000 is a
    // fraction of DKW's, which moves an ε/α share of the tail to b = 299.
    let upper = |m: Method| drone_cvar10_upper.iter().find(|(x, _)| *x == m).map(|&(_, u)| u).expect("measured");
    let (bet, dkw) = (upper(Method::Betting), upper(Method::Dkw));
    assert!(bet < 0.25 * dkw, "mean upper bounds of CVaR0.1 at n = 1000: betting {bet}, DKW {dkw}");
}
