//! The main job: the **mean** constraint against the **CVaR** constraint on the gusty drone.
//!
//! SAC-Lagrangian constrains the expected episode cost, WCSAC the CVaR of the episode cost at tail
//! fraction α (0.1: the mean of the worst 10% of episodes), both with the same limit d. Each is
//! trained over several seeds; each final policy is evaluated deterministically over the same
//! evaluation episodes, and one table compares them on the tail of their cost: a drone that
//! crashes 1% of the time meets an expected-cost limit while being useless.
//!
//! ```text
//! cargo run --release --example mean_vs_cvar [-- --steps N --seeds K --alpha A --cost-limit D
//!     --episodes E --env drone|safe_pendulum --algos sac_lag,wcsac[,sac,saute_sac] --out DIR]
//! ```
//! `--help` lists every flag and its default. The output folder (`runs/mean_vs_cvar`) receives
//! `results.csv` and `results.json` (the table; per-episode costs and returns per algorithm),
//! `learning_curves.png`, `cost_distribution.png`, `cost_tail.png`, and one training run folder
//! per algorithm and seed under `runs/` (`progress.csv`, `config.json`, `eval.json`,
//! `final_eval.json`). The reusable parts live in `tailsafe::report`.
//!
//! ## The learners
//! Every algorithm gets the same SAC (only the constraint differs), sized to finish within
//! 15 minutes on 2 cores: 64×64 networks, Adam lr 1e-3 for the actor and the critics (the WCSAC
//! reference's lr), batch 256, 2 000 uniform-random steps before learning, one update every second
//! environment step (120 000 steps, 59 000 updates per run), automatic entropy, γ = γ_c = 0.99.
//! The constraint keeps the WCSAC reference's values except the multiplier's learning rate,
//! 0.005 instead of 0.05: early in training every policy crashes, and at 0.05 the multiplier
//! climbs into the hundreds, the entropy temperature follows, and some seeds never recover
//! within the budget. Runs are deterministic given their seed (and the CPU's GEMM kernels).

use std::path::{Path, PathBuf};
use std::time::Instant;
use tailsafe::algos::sac::{Sac, SacConfig};
use tailsafe::algos::wcsac::ConstraintConfig;
use tailsafe::envs::{Drone, DroneConfig, SafeEnv, SafePendulum, Saute, SauteConfig};
use tailsafe::eval::{EvalConfig, EvalReport, evaluate};
use tailsafe::report::{self, ComparisonTable, CostSample, CurvePanel, Episodes, LearningCurve};
use tailsafe::risk::{RiskLevel, TailStatsConfig};
use tailsafe::train::{OffPolicyTrainer, Row, RunLog, TrainConfig};

/// The algorithms this example can train.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Algo {
    /// Unconstrained SAC.
    Sac,
    /// SAC-Lagrangian: the expected-cost constraint.
    SacLag,
    /// WCSAC: the CVaR constraint.
    Wcsac,
    /// Sauté SAC: SAC on the budget-augmented environment.
    SauteSac,
    // CPO GOES HERE (src/algos/cpo, written separately): a variant `Cpo`, parsed from "cpo",
    // labelled "CPO" with the constraint "E[C] ≤ d", trained in `run` by the on-policy
    // `CpoTrainer` instead of `OffPolicyTrainer::new` in `train_seed`; its final policy is
    // evaluated with `evaluate` and reported like the others.
}

impl Algo {
    fn parse(s: &str) -> Result<Self, String> {
        match s {
            "sac" => Ok(Algo::Sac),
            "sac_lag" => Ok(Algo::SacLag),
            "wcsac" => Ok(Algo::Wcsac),
            "saute_sac" => Ok(Algo::SauteSac),
            "cpo" => Err("cpo is not wired into this example yet (see the CPO place marked in Algo)".into()),
            other => Err(format!("unknown algorithm {other:?}; known: sac_lag, wcsac, sac, saute_sac")),
        }
    }

    fn id(self) -> &'static str {
        match self {
            Algo::Sac => "sac",
            Algo::SacLag => "sac_lag",
            Algo::Wcsac => "wcsac",
            Algo::SauteSac => "saute_sac",
        }
    }

    fn label(self) -> &'static str {
        match self {
            Algo::Sac => "SAC",
            Algo::SacLag => "SAC-Lagrangian",
            Algo::Wcsac => "WCSAC",
            Algo::SauteSac => "Sauté SAC",
        }
    }

    fn constraint(self, alpha: f64, limit: f64) -> String {
        match self {
            Algo::Sac => "none".into(),
            Algo::SacLag => format!("E[C] ≤ {limit}"),
            Algo::Wcsac => format!("CVaR_{alpha}[C] ≤ {limit}"),
            Algo::SauteSac => format!("budget C ≤ {limit} in the state"),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum EnvKind {
    Drone,
    SafePendulum,
}

/// The command line.
#[derive(Clone, Debug)]
struct Args {
    steps: u64,
    seeds: u64,
    alpha: f64,
    cost_limit: Option<f64>,
    episodes: usize,
    env: EnvKind,
    algos: Vec<Algo>,
    out: PathBuf,
    threads: usize,
    eval_every: Option<u64>,
    eval_episodes: usize,
}

impl Default for Args {
    fn default() -> Self {
        Self {
            steps: 120_000,
            seeds: 3,
            alpha: 0.1,
            cost_limit: None,
            episodes: 500,
            env: EnvKind::Drone,
            algos: vec![Algo::SacLag, Algo::Wcsac],
            out: PathBuf::from("runs/mean_vs_cvar"),
            threads: 2,
            eval_every: None,
            eval_episodes: 20,
        }
    }
}

const HELP: &str = "\
mean_vs_cvar: SAC-Lagrangian (mean constraint) against WCSAC (CVaR constraint) at the same cost limit

USAGE: cargo run --release --example mean_vs_cvar -- [FLAGS]

FLAGS (default in brackets):
  --steps N          environment steps per training run [120000]
  --seeds K          training seeds 0..K per algorithm [3]
  --alpha A          WCSAC's tail fraction: CVaR_A is the mean of the worst A of episodes [0.1]
  --cost-limit D     the limit d on the episode cost, for every algorithm [the env's: drone 10, safe_pendulum 30]
  --episodes E       deterministic evaluation episodes per final policy [500]
  --env NAME         drone | safe_pendulum [drone]
  --algos LIST       comma-separated: sac_lag, wcsac, sac, saute_sac [sac_lag,wcsac]
  --out DIR          output folder [runs/mean_vs_cvar]
  --threads T        training threads per learner (1 or 2) [2]
  --eval-every N     steps between the evaluations of the learning curves [steps/10]
  --eval-episodes N  episodes per learning-curve evaluation [20]
  --help             this text
";

impl Args {
    fn parse(args: impl IntoIterator<Item = String>) -> Result<Option<Self>, String> {
        let mut a = Args::default();
        let mut it = args.into_iter();
        while let Some(flag) = it.next() {
            let (name, inline) = match flag.split_once('=') {
                Some((n, v)) => (n.to_string(), Some(v.to_string())),
                None => (flag.clone(), None),
            };
            if name == "--help" || name == "-h" {
                return Ok(None);
            }
            let value = match inline.or_else(|| it.next()) {
                Some(v) => v,
                None => return Err(format!("{name} needs a value")),
            };
            let num = |v: &str| v.parse::<f64>().map_err(|_| format!("{name} = {v:?} is not a number"));
            let int = |v: &str| v.parse::<u64>().map_err(|_| format!("{name} = {v:?} is not a non-negative integer"));
            match name.as_str() {
                "--steps" => a.steps = int(&value)?,
                "--seeds" => a.seeds = int(&value)?,
                "--alpha" => a.alpha = num(&value)?,
                "--cost-limit" => a.cost_limit = Some(num(&value)?),
                "--episodes" => a.episodes = int(&value)? as usize,
                "--env" => {
                    a.env = match value.as_str() {
                        "drone" => EnvKind::Drone,
                        "safe_pendulum" => EnvKind::SafePendulum,
                        other => return Err(format!("--env {other:?}: known are drone, safe_pendulum")),
                    }
                }
                "--algos" => a.algos = value.split(',').map(|s| Algo::parse(s.trim())).collect::<Result<_, _>>()?,
                "--out" => a.out = PathBuf::from(value),
                "--threads" => a.threads = int(&value)? as usize,
                "--eval-every" => a.eval_every = Some(int(&value)?),
                "--eval-episodes" => a.eval_episodes = int(&value)? as usize,
                other => return Err(format!("unknown flag {other}; see --help")),
            }
        }
        if a.steps == 0 || a.seeds == 0 || a.episodes == 0 || a.eval_episodes == 0 || a.algos.is_empty() {
            return Err("--steps, --seeds, --episodes, --eval-episodes and --algos must be non-zero".into());
        }
        RiskLevel::new(a.alpha).map_err(|e| format!("--alpha: {e}"))?;
        if let Some(d) = a.cost_limit
            && !(d.is_finite() && d > 0.0)
        {
            return Err(format!("--cost-limit = {d} must be positive"));
        }
        Ok(Some(a))
    }

    fn limit(&self) -> f64 {
        self.cost_limit.unwrap_or(match self.env {
            EnvKind::Drone => DroneConfig::default().cost_limit,
            EnvKind::SafePendulum => SauteConfig::safe_pendulum().safety_budget,
        })
    }

    /// The learner of `algo`: the demo's hyperparameters (see "The learners" above), the same for
    /// every algorithm except the constraint.
    fn sac_config(&self, algo: Algo) -> tailsafe::Result<SacConfig> {
        let constraint = match algo {
            Algo::SacLag => Some(ConstraintConfig::lagrangian(self.limit())),
            Algo::Wcsac => Some(ConstraintConfig::wcsac(self.alpha, self.limit())?),
            Algo::Sac | Algo::SauteSac => None,
        };
        let constraint = constraint.map(|mut c| {
            c.lagrange.lr = 0.005;
            c
        });
        Ok(SacConfig {
            hidden: vec![64, 64],
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            learning_starts: 2_000,
            train_every: 2,
            threads: self.threads,
            constraint,
            ..SacConfig::default()
        })
    }

    /// Tail fractions of the table: α, 0.1 and 0.01 (each once).
    fn levels(&self) -> Vec<RiskLevel> {
        let mut out: Vec<RiskLevel> = Vec::new();
        for a in [self.alpha, 0.1, 0.01] {
            if let Ok(l) = RiskLevel::new(a)
                && !out.iter().any(|o| o.percent() == l.percent())
            {
                out.push(l);
            }
        }
        out
    }
}

/// One trained seed: its learning-curve rows and its final evaluation.
struct SeedResult {
    rows: Vec<Row>,
    report: EvalReport,
}

/// Train `cfg` on environments from `make` and evaluate the final policy with `final_eval`.
fn train_seed<E: SafeEnv>(
    make: impl Fn() -> tailsafe::Result<E>,
    cfg: SacConfig,
    train: TrainConfig,
    final_eval: &EvalConfig,
    dir: &Path,
) -> tailsafe::Result<SeedResult> {
    let env = make()?;
    let sac = Sac::new(cfg, env.observation_space(), env.action_space(), env.max_episode_steps(), train.seed)?;
    let mut trainer = OffPolicyTrainer::new(env, make()?, sac, train, Some(dir))?;
    let summary = trainer.run()?;
    let mut learner = trainer.into_learner();
    let report = evaluate(&mut make()?, &mut learner, final_eval)?;
    RunLog::open(dir).write_report("final_eval.json", &report)?;
    Ok(SeedResult { rows: summary.rows, report })
}

fn run(args: &Args, algo: Algo, seed: u64, tail: &TailStatsConfig) -> tailsafe::Result<SeedResult> {
    let limit = args.limit();
    let cfg = args.sac_config(algo)?;
    let eval_tail = TailStatsConfig { bootstrap_resamples: 0, ..tail.clone() };
    let train = TrainConfig {
        total_steps: args.steps,
        eval_every: args.eval_every.unwrap_or((args.steps / 10).max(1)),
        eval: EvalConfig { episodes: args.eval_episodes, seed: 10_000, tail: eval_tail, ..EvalConfig::default() },
        seed,
        ..TrainConfig::default()
    };
    // The final evaluation: the same episodes for every algorithm and seed, away from the seeds
    // the learning curves evaluate on (10 000 + i) and from the training episodes.
    let final_eval =
        EvalConfig { episodes: args.episodes, seed: 1_000_000, tail: tail.clone(), ..EvalConfig::default() };
    let dir = args.out.join("runs").join(format!("{}_seed{seed}", algo.id()));
    let saute = |name: &str| -> tailsafe::Result<SauteConfig> {
        Ok(SauteConfig { safety_budget: limit, ..SauteConfig::for_env(name)? })
    };
    match (args.env, algo == Algo::SauteSac) {
        (EnvKind::Drone, false) => {
            let drone = DroneConfig { cost_limit: limit, ..DroneConfig::default() };
            train_seed(|| Ok(Drone::new(drone.clone())?), cfg, train, &final_eval, &dir)
        }
        (EnvKind::Drone, true) => {
            let (drone, sc) = (DroneConfig { cost_limit: limit, ..DroneConfig::default() }, saute("Drone")?);
            train_seed(|| Ok(Saute::new(Drone::new(drone.clone())?, sc.clone())?), cfg, train, &final_eval, &dir)
        }
        (EnvKind::SafePendulum, false) => train_seed(|| Ok(SafePendulum::new()), cfg, train, &final_eval, &dir),
        (EnvKind::SafePendulum, true) => {
            let sc = saute("SafePendulum")?;
            train_seed(|| Ok(Saute::new(SafePendulum::new(), sc.clone())?), cfg, train, &final_eval, &dir)
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = match Args::parse(std::env::args().skip(1)) {
        Ok(Some(args)) => args,
        Ok(None) => {
            print!("{HELP}");
            return Ok(());
        }
        Err(e) => {
            eprintln!("error: {e}\n\n{HELP}");
            std::process::exit(2);
        }
    };
    let started = Instant::now();
    let limit = args.limit();
    let env_name = match args.env {
        EnvKind::Drone => "Drone",
        EnvKind::SafePendulum => "SafePendulum",
    };
    let tail = TailStatsConfig { levels: args.levels(), limit: Some(limit), ..TailStatsConfig::default() };
    println!(
        "mean_vs_cvar on {env_name}: {} × {} seeds × {} steps, cost limit d = {limit}, tail fraction α = {}, \
         {} evaluation episodes per policy",
        args.algos.iter().map(|a| a.label()).collect::<Vec<_>>().join(", "),
        args.seeds,
        args.steps,
        args.alpha,
        args.episodes
    );
    std::fs::create_dir_all(&args.out)?;

    // Train and evaluate every algorithm on every seed.
    let mut results: Vec<(Algo, Vec<SeedResult>)> = Vec::new();
    for &algo in &args.algos {
        let mut seeds = Vec::new();
        for seed in 0..args.seeds {
            let t = Instant::now();
            let r = run(&args, algo, seed, &tail)?;
            let c = &r.report.cost;
            println!(
                "  {:<15} seed {seed}: {:>4.0} s; return {:.1}, mean cost {:.2}, CVaR_{} {:.2}, crash rate {:.3}",
                algo.label(),
                t.elapsed().as_secs_f64(),
                r.report.ret.mean,
                c.mean,
                args.alpha,
                c.cvar(args.alpha).unwrap_or(f64::NAN),
                r.report.crash_rate
            );
            seeds.push(r);
        }
        results.push((algo, seeds));
    }

    // The table: per algorithm, the pooled row (every seed's evaluation episodes) and each seed.
    let mut table = ComparisonTable::new(tail.clone())?;
    let mut pooled: Vec<(String, Episodes)> = Vec::new();
    for (algo, seeds) in &results {
        let per_seed: Vec<Episodes> = seeds.iter().map(|s| Episodes::from_report(&s.report)).collect();
        let all = Episodes::pooled(&per_seed);
        let constraint = algo.constraint(args.alpha, limit);
        table.add(algo.label(), &constraint, None, &all)?;
        for (seed, e) in per_seed.iter().enumerate() {
            table.add(algo.label(), &constraint, Some(seed as u64), e)?;
        }
        pooled.push((algo.id().to_string(), all));
    }
    println!(
        "\nFinal policies, deterministic, {} episodes each (seed `all`: every seed's episodes pooled); \
         return ± half its 95% bootstrap interval; costs are episode costs:\n",
        args.episodes
    );
    print!("{}", table.markdown());
    verdict(&table, args.alpha);

    // Files: the table, the per-episode data, the plots.
    table.write_csv(&args.out.join("results.csv"))?;
    let meta = serde_json::json!({
        "env": env_name, "steps": args.steps, "seeds": args.seeds, "alpha": args.alpha, "cost_limit": limit,
        "episodes": args.episodes, "algorithms": args.algos.iter().map(|a| a.id()).collect::<Vec<_>>(),
        "final_eval_seed": 1_000_000, "learners": args.algos.iter().map(|a| args.sac_config(*a).ok()).collect::<Vec<_>>(),
    });
    table.write_json(&args.out.join("results.json"), &pooled, meta)?;
    let plots = plot(&args, &results, &pooled, limit)?;
    let files: Vec<String> = ["results.csv".to_string(), "results.json".to_string()].into_iter().chain(plots).collect();
    println!("\nwrote {} in {}", files.join(", "), args.out.display());
    println!("wall time {:.1} s ({:.1} min)", started.elapsed().as_secs_f64(), started.elapsed().as_secs_f64() / 60.0);
    Ok(())
}

/// The point of the demo, in one line: is the CVaR-constrained policy's tail lower?
fn verdict(table: &ComparisonTable, alpha: f64) {
    let (Some(lag), Some(wc)) = (table.pooled(Algo::SacLag.label()), table.pooled(Algo::Wcsac.label())) else {
        return;
    };
    let (Some(l), Some(w)) = (lag.cost.cvar(alpha), wc.cost.cvar(alpha)) else { return };
    if w == l {
        println!("\nThe tail: WCSAC and SAC-Lagrangian have the same CVaR_{alpha} of episode cost, {w:.2}.");
    } else if w < l {
        println!(
            "\nThe tail: WCSAC's CVaR_{alpha} of episode cost is {w:.2} against SAC-Lagrangian's {l:.2} \
             ({:.0}% lower; mean cost {:.2} against {:.2}, crash rate {:.3} against {:.3}).",
            100.0 * (1.0 - w / l.max(1e-12)),
            wc.cost.mean,
            lag.cost.mean,
            wc.crash_rate,
            lag.crash_rate
        );
    } else {
        println!(
            "\nWARNING: WCSAC's CVaR_{alpha} of episode cost ({w:.2}) is NOT below SAC-Lagrangian's ({l:.2}) \
             in this run: a finding to investigate (more steps or seeds, hyperparameters), not to hide."
        );
    }
}

/// The learning curves and the cost distributions; returns the file names written.
fn plot(
    args: &Args,
    results: &[(Algo, Vec<SeedResult>)],
    pooled: &[(String, Episodes)],
    limit: f64,
) -> tailsafe::Result<Vec<String>> {
    let alpha = RiskLevel::new(args.alpha)?;
    let cvar_key = format!("metrics/ep_cost_cvar{}", alpha.percent());
    let curves = |key: &str| -> tailsafe::Result<Vec<LearningCurve>> {
        results
            .iter()
            .map(|(algo, seeds)| {
                let runs: Vec<&[Row]> = seeds.iter().map(|s| s.rows.as_slice()).collect();
                LearningCurve::from_runs(algo.label(), &runs, key)
            })
            .collect()
    };
    let d = Some((limit, format!("limit d = {limit}")));
    let panels = [
        CurvePanel {
            title: "Evaluation return".into(),
            y_label: "episode return".into(),
            curves: curves("metrics/ep_ret")?,
            reference: None,
        },
        CurvePanel {
            title: "Mean episode cost".into(),
            y_label: "episode cost".into(),
            curves: curves("metrics/ep_cost")?,
            reference: d.clone(),
        },
        CurvePanel {
            title: format!("CVaR_{alpha} of episode cost"),
            y_label: "episode cost".into(),
            curves: curves(&cvar_key)?,
            reference: d,
        },
    ];
    let title = format!(
        "Learning curves: mean over {} seeds (thin: each seed), {} deterministic episodes per point",
        args.seeds, args.eval_episodes
    );
    report::plot_learning_curves(&args.out.join("learning_curves.png"), &title, &panels, (1800, 520))?;
    let labels = |id: &str| -> String {
        results.iter().find(|(a, _)| a.id() == id).map_or_else(|| id.to_string(), |(a, _)| a.label().to_string())
    };
    let samples: Vec<CostSample> = pooled
        .iter()
        .map(|(id, e)| CostSample { label: format!("{} (all seeds)", labels(id)), costs: e.costs.clone() })
        .collect();
    report::plot_cost_distribution(&args.out.join("cost_distribution.png"), &samples, limit, args.alpha, 1100)?;
    report::plot_cost_tail(&args.out.join("cost_tail.png"), &samples, limit, args.alpha, (1100, 650))?;
    Ok(["learning_curves.png", "cost_distribution.png", "cost_tail.png"].map(String::from).to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Option<Args>, String> {
        Args::parse(s.split_whitespace().map(String::from))
    }

    #[test]
    fn flags_parse_and_bad_ones_are_named() {
        let a =
            parse("--steps 100 --seeds=2 --alpha 0.05 --algos sac_lag,wcsac,sac --env safe_pendulum").unwrap().unwrap();
        assert_eq!((a.steps, a.seeds, a.alpha), (100, 2, 0.05));
        assert_eq!(a.algos, [Algo::SacLag, Algo::Wcsac, Algo::Sac]);
        assert_eq!(a.limit(), 30.0);
        assert_eq!(a.levels().iter().map(|l| l.get()).collect::<Vec<_>>(), [0.05, 0.1, 0.01]);
        assert!(parse("--help").unwrap().is_none());
        assert!(parse("--alpha 1.5").unwrap_err().contains("1.5"));
        assert!(parse("--algos sac_lag,ppo").unwrap_err().contains("ppo"));
        assert!(parse("--bogus 1").unwrap_err().contains("--bogus"));
        assert!(parse("--steps").unwrap_err().contains("needs a value"));
        assert_eq!(parse("").unwrap().unwrap().limit(), 10.0);
    }
}
