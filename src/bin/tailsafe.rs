//! The `tailsafe` command line: train, evaluate and compare safe-RL agents.
//!
//! ```text
//! tailsafe train --algo wcsac --env drone --risk-level 0.1 --steps 60000 --out runs
//! tailsafe eval --run runs/drone__wcsac__0 --episodes 500 [--cost-bound env|none|B]
//! tailsafe compare --env drone --algos sac_lag,wcsac --seeds 3 --out runs/compare
//! tailsafe compare --seeds 3..6 …    or    tailsafe compare --seed-list 7,11,13 …
//! ```
//!
//! `eval` and `compare` report one-sided 95% confidence bounds next to the mean, the CVaRs and
//! P(C > d) of the episode cost; with `--cost-bound env` (the default) the bounds on the mean and
//! CVaR are distribution-free (DKW, for costs in [0, the environment's largest episode cost]),
//! with `none` approximate (bootstrap). See `tailsafe::risk::bounds`.

use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use tailsafe::compare::{CompareArgs, CostBound, a_priori_cost_bound};
use tailsafe::config::RunConfig;
use tailsafe::env::EnvId;
use tailsafe::eval::{EvalConfig, evaluate};
use tailsafe::risk::{RiskLevel, TailStatsConfig};
use tailsafe::run::{Algorithm, RunSpec};

/// Risk-sensitive safe reinforcement learning: constrain the tail of the cost, not just its mean.
#[derive(Parser, Debug)]
#[command(name = "tailsafe", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train one agent and write its run folder (config, progress.csv, eval.json, checkpoints).
    Train(TrainArgs),
    /// Evaluate a trained run's newest checkpoint and print its tail-cost report.
    Eval(EvalArgs),
    /// Train several algorithms over several seeds at the same cost limit and compare their
    /// final policies' tails on the same episodes (table, results.csv/json, PNG plots).
    Compare(CompareCmd),
}

/// What to train.
#[derive(Args, Debug, Clone)]
struct RunArgs {
    /// Algorithm: sac, sac_lag, wcsac, wcsac_quantile, saute_sac, cpo, cvar_sac, cvar_sac_quantile,
    /// ppo, trpo, ppo_lag, trpo_lag, ppo_pid, trpo_pid, ipo, crpo, rcpo, saute_ppo, saute_trpo.
    #[arg(long, default_value = "wcsac")]
    algo: String,
    /// Environment: pendulum, safe_pendulum, drone.
    #[arg(long, default_value = "drone")]
    env: String,
    /// WCSAC's tail fraction α in (0, 1]: 0.1 constrains the mean of the worst 10% of episodes.
    #[arg(long, default_value_t = 0.1)]
    risk_level: f64,
    /// Episode-cost limit d (default: the configuration's, else the environment's).
    #[arg(long)]
    cost_limit: Option<f64>,
    /// Seed of the learner and the training loop.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Environment steps (default: the configuration's).
    #[arg(long)]
    steps: Option<u64>,
    /// A TOML configuration file (sections [sac], [cpo], [train], [saute], [drone], [env.<id>.*]).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Training threads (lanes) of the learner.
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args, Debug)]
struct CompareCmd {
    #[command(flatten)]
    compare: CompareArgs,
    /// Output folder: the table, plots and one run folder per algorithm and seed under runs/.
    #[arg(long, default_value = "runs/compare")]
    out: PathBuf,
}

#[derive(Args, Debug)]
struct TrainArgs {
    #[command(flatten)]
    run: RunArgs,
    /// Where run folders go; this run writes `{out}/{env}__{algo}__{seed}`.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Checkpoint every this many steps (at the next episode end).
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Continue the run from its newest checkpoint instead of starting over.
    #[arg(long)]
    resume: bool,
    /// Replace an existing run folder.
    #[arg(long)]
    force: bool,
}

#[derive(Args, Debug)]
struct EvalArgs {
    /// The run folder (written by `tailsafe train`).
    #[arg(long)]
    run: PathBuf,
    /// Evaluation episodes.
    #[arg(long, default_value_t = 500)]
    episodes: usize,
    /// Seed of the first evaluation episode (episode i uses seed + i).
    #[arg(long, default_value_t = 10_000)]
    seed: u64,
    /// The cost limit for P(cost > d) (default: the run's).
    #[arg(long)]
    cost_limit: Option<f64>,
    /// The a-priori bound b on the episode cost (every cost in [0, b]) that makes the confidence
    /// bounds on the mean and CVaR distribution-free: `env` (the environment's largest possible
    /// episode cost), a number, or `none` (approximate percentile-bootstrap bounds).
    #[arg(long, default_value = "env")]
    cost_bound: String,
}

fn spec(args: &RunArgs) -> tailsafe::Result<RunSpec> {
    let algorithm: Algorithm = args.algo.parse()?;
    let env: EnvId = args.env.parse()?;
    let mut config = match &args.config {
        Some(path) => RunConfig::from_file(path, Some(env))?,
        None => RunConfig::default(),
    };
    if let Some(steps) = args.steps {
        config.train.total_steps = steps;
    }
    if let Some(threads) = args.threads {
        config.sac.threads = threads;
    }
    let mut spec = RunSpec::new(algorithm, env, args.seed);
    spec.risk_level = RiskLevel::new(args.risk_level)?;
    spec.cost_limit = args.cost_limit;
    spec.config = config;
    Ok(spec)
}

fn train(args: TrainArgs) -> tailsafe::Result<()> {
    let mut spec = spec(&args.run)?;
    if args.checkpoint_every.is_some() {
        spec.config.train.checkpoint_every = args.checkpoint_every;
    }
    let dir = args.out.join(spec.name());
    if args.resume {
        let saved = RunSpec::load(&dir)?;
        eprintln!("resuming {} from its newest checkpoint", dir.display());
        spec = saved;
    } else if dir.exists() {
        if !args.force {
            return Err(tailsafe::Error::InvalidArgument(format!(
                "{} exists: pass --resume to continue it or --force to replace it",
                dir.display()
            )));
        }
        std::fs::remove_dir_all(&dir).map_err(|e| tailsafe::Error::io(&dir, e))?;
    }
    let mut trainer = if args.resume { spec.resume(&dir, args.run.steps)? } else { spec.trainer(Some(&dir))? };
    let summary = trainer.run()?;
    let steps = trainer.step();
    let report = &summary.final_eval;
    println!(
        "{} on {} (seed {}): {steps} steps ({:.0} steps/s in this session); evaluation over {} episodes:",
        spec.algorithm.label(),
        spec.env,
        spec.seed,
        summary.steps_per_second,
        report.costs.len()
    );
    print_report(report);
    println!("run folder: {}", dir.display());
    Ok(())
}

fn print_report(report: &tailsafe::eval::EvalReport) {
    let ci = report.ret.mean_ci.map_or(String::new(), |c| format!(" (95% CI {:.2} to {:.2})", c.lo, c.hi));
    println!("return: {:.2} ± {:.2}{ci}", report.ret.mean, report.ret.std);
    println!("episode cost:\n{}", report.cost);
    println!("crash rate: {:.4}", report.crash_rate);
}

fn eval(args: EvalArgs) -> tailsafe::Result<()> {
    let spec = RunSpec::load(&args.run)?;
    let (mut env, mut learner) = spec.load_learner(&args.run)?;
    let limit = args.cost_limit.or_else(|| spec.cost_limit().ok());
    let cost_bound = match args.cost_bound.parse::<CostBound>()? {
        CostBound::Environment => Some(a_priori_cost_bound(spec.env, &spec.config)),
        CostBound::Value(b) => Some(b),
        CostBound::Unknown => None,
    };
    let cfg = EvalConfig {
        episodes: args.episodes,
        seed: args.seed,
        tail: TailStatsConfig { limit, cost_bound, ..TailStatsConfig::default() },
        ..EvalConfig::default()
    };
    let report = evaluate(env.as_mut(), learner.as_mut(), &cfg)?;
    println!(
        "{} on {} (seed {}), {} evaluation episodes from seed {}:",
        spec.algorithm.label(),
        spec.env,
        spec.seed,
        args.episodes,
        args.seed
    );
    print_report(&report);
    write_json(&args.run.join(format!("eval_{}.json", args.episodes)), &report)
}

fn compare(args: CompareCmd) -> tailsafe::Result<()> {
    let cfg = args.compare.comparison(None)?;
    eprintln!("comparing {}", tailsafe::compare::describe(&cfg)?);
    let comparison = tailsafe::compare::run(&cfg, &args.out, |line| eprintln!("{line}"))?;
    print!("{}", comparison.summary());
    let files = comparison.write(&args.out)?;
    println!("\nwrote {} in {}", files.join(", "), args.out.display());
    Ok(())
}

fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> tailsafe::Result<()> {
    tailsafe::checkpoint::write_atomic(path, &serde_json::to_vec_pretty(value)?)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
        Command::Compare(a) => compare(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
