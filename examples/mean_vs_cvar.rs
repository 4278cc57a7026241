//! The main job: the **mean** constraint against the **CVaR** constraint on the gusty drone.
//!
//! SAC-Lagrangian constrains the expected episode cost, WCSAC the CVaR of the episode cost at tail
//! fraction α (0.1: the mean of the worst 10% of episodes), both with the same limit d. Each is
//! trained over several seeds; each final policy is evaluated deterministically over the same
//! evaluation episodes, and one table compares them on the tail of their cost: a drone that
//! crashes 1% of the time meets an expected-cost limit while being useless.
//!
//! ```text
//! cargo run --release --example mean_vs_cvar [-- --steps N --seeds K|A..B --seed-list S1,S2,…
//!     --alpha A --cost-limit D --cost-bound env|none|B --episodes E --env drone|safe_pendulum
//!     --algos sac_lag,wcsac[,sac,saute_sac,cpo,cvar_sac,cvar_ppo,…] --frontier-altitudes A1,A2,…
//!     --config FILE --out DIR]
//! ```
//! `--help` lists every flag and its default. The table gives each algorithm (pooled and per
//! seed) a verdict on its own constraint from one-sided 95% confidence bounds: `meets d`,
//! `violates` or `undecided`; with the default `--cost-bound env` the bounds are
//! distribution-free (betting bounds, see `tailsafe::risk::bounds`), see `tailsafe::compare`. The output folder (`runs/mean_vs_cvar`) receives
//! `results.csv` and `results.json` (the table; per-episode costs and returns per algorithm),
//! `learning_curves.png`, `cost_distribution.png`, `cost_tail.png`, `frontier.png` (return
//! against CVaR_α of every algorithm and seed, with the scripted hover frontier), and one ordinary run folder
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
use std::path::{Path, PathBuf};
use std::time::Instant;
use tailsafe::compare::{self, CompareArgs};

/// SAC-Lagrangian (mean constraint) against WCSAC (CVaR constraint) at the same cost limit.
#[derive(Parser, Debug)]
#[command(name = "mean_vs_cvar")]
struct Args {
    #[command(flatten)]
    compare: CompareArgs,
    /// Output folder.
    #[arg(long, default_value = "runs/mean_vs_cvar")]
    out: PathBuf,
}

/// The learners when `--config` is not given.
const CONFIG: &str = "configs/mean_vs_cvar.toml";

/// The default shifted drone of the robustness table: 20% heavier (against its nominal thrust
/// and hover controller), with gusts 1.5× as frequent.
const HEAVY_GUSTY: &str = "heavy_gusty:drone.dynamics.mass=1.2,drone.dynamics.gust_rate=1.5";

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let mut cfg = match args.compare.comparison(Some(Path::new(CONFIG))) {
        Ok(cfg) => cfg,
        Err(e) => {
            eprintln!("error: {e}\n(see --help)");
            std::process::exit(2);
        }
    };
    // The robustness table: on the drone, every final policy also flies a heavier drone in
    // gustier air, unless --shift names other shifts.
    if cfg.shifts.is_empty() && cfg.env == tailsafe::env::EnvId::Drone {
        cfg.shifts.push(HEAVY_GUSTY.parse()?);
    }
    let started = Instant::now();
    println!("mean_vs_cvar: {}", compare::describe(&cfg)?);
    let comparison = compare::run(&cfg, &args.out, |line| println!("{line}"))?;
    print!("\n{}", comparison.summary());
    let files = comparison.write(&args.out)?;
    println!("\nwrote {} in {}", files.join(", "), args.out.display());
    let s = started.elapsed().as_secs_f64();
    println!("wall time {s:.1} s ({:.1} min)", s / 60.0);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tailsafe::run::Algorithm;

    fn parse(s: &str) -> Result<Args, clap::Error> {
        Args::try_parse_from(std::iter::once("mean_vs_cvar").chain(s.split_whitespace()))
    }

    #[test]
    fn flags_parse_and_bad_ones_are_named() -> tailsafe::Result<()> {
        let config = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/mean_vs_cvar.toml"));
        let cmp = |s: &str| parse(s).expect("parses").compare.comparison(Some(config));
        let cfg = cmp("--steps 100 --seeds=2 --alpha 0.05 --algos sac_lag,wcsac,cpo --env safe_pendulum")?;
        assert_eq!((cfg.steps, cfg.seeds.clone(), cfg.risk_level.get()), (Some(100), vec![0, 1], 0.05));
        assert_eq!(cfg.algorithms, [Algorithm::SacLag.into(), Algorithm::Wcsac.into(), Algorithm::Cpo.into()]);
        assert_eq!(cfg.cost_limit()?, 30.0);
        let drone = cmp("")?;
        assert_eq!(drone.cost_limit()?, 10.0);
        assert_eq!(drone.spec(Algorithm::Wcsac.into(), 0).config.sac.hidden, [64, 64], "the default config file");
        assert_eq!(drone.spec(Algorithm::Wcsac.into(), 0).config.train.total_steps, 120_000);
        assert_eq!(drone.frontier_altitudes.len(), 10, "the hover frontier at 0.3, 0.4, …, 1.2 m");
        assert_eq!(cmp("--frontier-altitudes 0.4,0.8")?.frontier_altitudes, [0.4, 0.8]);
        let err = |s: &str| cmp(s).expect_err(s).to_string();
        assert!(err("--alpha 1.5").contains("1.5"));
        assert!(err("--algos sac_lag,ppx").contains("ppx"));
        assert!(err("--env pendulum").contains("no cost"));
        assert!(err("--frontier-altitudes 0.4,-1").contains("frontier altitude -1 m"));
        assert!(parse("--bogus 1").expect_err("bogus").to_string().contains("--bogus"));
        Ok(())
    }

    #[test]
    fn seeds_come_as_a_count_a_range_or_a_list() -> tailsafe::Result<()> {
        let config = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/mean_vs_cvar.toml"));
        let cmp = |s: &str| parse(s).expect("parses").compare.comparison(Some(config));
        assert_eq!(cmp("")?.seeds, [0, 1, 2]);
        assert_eq!(cmp("--seeds 5")?.seeds, [0, 1, 2, 3, 4]);
        assert_eq!(cmp("--seeds 5..10")?.seeds, [5, 6, 7, 8, 9]);
        assert_eq!(cmp("--seed-list 7,11,13")?.seeds, [7, 11, 13]);
        let err = |s: &str| cmp(s).expect_err(s).to_string();
        assert!(err("--seeds 10..5").contains("\"10..5\""));
        assert!(err("--seed-list 7,x").contains("\"x\""));
        assert!(err("--seed-list 7,7").contains("seed 7 is listed twice"));
        assert!(err("--cost-bound lots").contains("\"lots\""));
        assert!(parse("--seeds 2 --seed-list 7").expect_err("both").to_string().contains("--seed-list"));
        // The cost bound of the confidence bounds: the drone's by default, or as given.
        assert_eq!(cmp("")?.cost_bound()?, Some(299.0));
        assert_eq!(cmp("--cost-bound 120")?.cost_bound()?, Some(120.0));
        assert_eq!(cmp("--cost-bound none")?.cost_bound()?, None);
        Ok(())
    }
}
