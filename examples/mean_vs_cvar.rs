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
//!     --episodes E --env drone|safe_pendulum --algos sac_lag,wcsac[,sac,saute_sac,cpo]
//!     --config FILE --out DIR]
//! ```
//! `--help` lists every flag and its default. The output folder (`runs/mean_vs_cvar`) receives
//! `results.csv` and `results.json` (the table; per-episode costs and returns per algorithm),
//! `learning_curves.png`, `cost_distribution.png`, `cost_tail.png`, and one ordinary run folder
//! per algorithm and seed under `runs/` (`progress.csv`, `config.json`, `eval.json`,
//! `final_eval.json`, `run.json`; `tailsafe eval --run …` re-evaluates them). The work is done by
//! `tailsafe::compare`; `tailsafe compare` is the same comparison from the command line.
//!
//! ## The learners
//! `configs/mean_vs_cvar.toml` holds them (and documents each choice): every SAC-family
//! algorithm gets the same SAC, only the constraint differs, sized to finish within 15 minutes on
//! 2 cores (64×64 networks, one update every second step, 120 000 steps per run). Runs are
//! deterministic given their seed (and the CPU's GEMM kernels).

use clap::Parser;
use std::path::PathBuf;
use std::time::Instant;
use tailsafe::compare::{self, ComparisonConfig};
use tailsafe::config::RunConfig;
use tailsafe::env::EnvId;
use tailsafe::risk::RiskLevel;
use tailsafe::run::Algorithm;

/// SAC-Lagrangian (mean constraint) against WCSAC (CVaR constraint) at the same cost limit.
#[derive(Parser, Debug)]
#[command(name = "mean_vs_cvar", about, long_about = None)]
struct Args {
    /// Environment: drone or safe_pendulum.
    #[arg(long, default_value = "drone")]
    env: String,
    /// Comma-separated algorithms, in table order: sac_lag, wcsac, sac, saute_sac, cpo.
    #[arg(long, default_value = "sac_lag,wcsac", value_delimiter = ',')]
    algos: Vec<String>,
    /// Environment steps per training run [default: the configuration's, 120000].
    #[arg(long)]
    steps: Option<u64>,
    /// Training seeds 0..K per algorithm.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// WCSAC's tail fraction α: CVaR_α is the mean of the worst α of episodes.
    #[arg(long, default_value_t = 0.1)]
    alpha: f64,
    /// The limit d on the episode cost, for every algorithm [default: the env's: drone 10, safe_pendulum 30].
    #[arg(long)]
    cost_limit: Option<f64>,
    /// Deterministic evaluation episodes per final policy.
    #[arg(long, default_value_t = 500)]
    episodes: usize,
    /// Steps between the evaluations of the learning curves [default: steps/10].
    #[arg(long)]
    eval_every: Option<u64>,
    /// Episodes per learning-curve evaluation.
    #[arg(long, default_value_t = 20)]
    eval_episodes: usize,
    /// The learners' configuration (TOML, as `tailsafe train --config`).
    #[arg(long, default_value = "configs/mean_vs_cvar.toml")]
    config: PathBuf,
    /// Training threads per learner (1 or 2) [default: the configuration's, 2].
    #[arg(long)]
    threads: Option<usize>,
    /// Output folder.
    #[arg(long, default_value = "runs/mean_vs_cvar")]
    out: PathBuf,
}

impl Args {
    fn comparison(&self) -> tailsafe::Result<ComparisonConfig> {
        let env: EnvId = self.env.parse()?;
        let algorithms = self.algos.iter().map(|a| a.trim().parse::<Algorithm>()).collect::<tailsafe::Result<_>>()?;
        let mut config = RunConfig::from_file(&self.config, Some(env))?;
        if let Some(t) = self.threads {
            config.sac.threads = t;
        }
        let cfg = ComparisonConfig {
            algorithms,
            seeds: self.seeds,
            steps: self.steps,
            risk_level: RiskLevel::new(self.alpha)?,
            cost_limit: self.cost_limit,
            episodes: self.episodes,
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
            config,
            ..ComparisonConfig::new(env)
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let cfg = match args.comparison() {
        Ok(cfg) => cfg,
        Err(e) => {
            eprintln!("error: {e}\n(see --help)");
            std::process::exit(2);
        }
    };
    let started = Instant::now();
    let steps = cfg.spec(cfg.algorithms[0], 0).config.train.total_steps;
    println!(
        "mean_vs_cvar on {}: {} × {} seeds × {steps} steps, cost limit d = {}, tail fraction α = {}, \
         {} evaluation episodes per policy",
        cfg.env.env_name(),
        cfg.algorithms.iter().map(|a| a.label()).collect::<Vec<_>>().join(", "),
        cfg.seeds,
        cfg.cost_limit()?,
        cfg.risk_level,
        cfg.episodes
    );
    let comparison = compare::run(&cfg, &args.out, |line| println!("{line}"))?;
    println!(
        "\nFinal policies, deterministic, {} episodes each (seed `all`: every seed's episodes pooled); \
         return ± half its 95% bootstrap interval; costs are episode costs:\n",
        cfg.episodes
    );
    print!("{}", comparison.table.markdown());
    if let Some(v) = comparison.verdict() {
        println!("\n{v}");
    }
    let files = comparison.write(&args.out)?;
    println!("\nwrote {} in {}", files.join(", "), args.out.display());
    let s = started.elapsed().as_secs_f64();
    println!("wall time {s:.1} s ({:.1} min)", s / 60.0);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Args, clap::Error> {
        Args::try_parse_from(std::iter::once("mean_vs_cvar").chain(s.split_whitespace()))
    }

    #[test]
    fn flags_parse_and_bad_ones_are_named() -> tailsafe::Result<()> {
        let config = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/mean_vs_cvar.toml");
        let a = parse(&format!(
            "--steps 100 --seeds=2 --alpha 0.05 --algos sac_lag,wcsac,cpo --env safe_pendulum --config {config}"
        ))
        .expect("parses");
        let cfg = a.comparison()?;
        assert_eq!((cfg.steps, cfg.seeds, cfg.risk_level.get()), (Some(100), 2, 0.05));
        assert_eq!(cfg.algorithms, [Algorithm::SacLag, Algorithm::Wcsac, Algorithm::Cpo]);
        assert_eq!(cfg.cost_limit()?, 30.0);
        let drone = parse(&format!("--config {config}")).expect("parses").comparison()?;
        assert_eq!(drone.cost_limit()?, 10.0);
        assert_eq!(drone.spec(Algorithm::Wcsac, 0).config.train.total_steps, 120_000);
        let err =
            |s: &str| parse(&format!("{s} --config {config}")).expect("parses").comparison().expect_err(s).to_string();
        assert!(err("--alpha 1.5").contains("1.5"));
        assert!(err("--algos sac_lag,ppo").contains("ppo"));
        assert!(err("--env pendulum").contains("no cost"));
        assert!(parse("--bogus 1").expect_err("bogus").to_string().contains("--bogus"));
        Ok(())
    }
}
