//! Comparisons: several algorithms at the same cost limit, over several seeds, on the same
//! evaluation episodes, reported as one tail-cost table with learning curves and cost plots.
//!
//! This is the library behind `cargo run --release --example mean_vs_cvar` and
//! `tailsafe compare`: [`ComparisonConfig`] says what to train, [`run`] trains every algorithm
//! on every seed (through [`RunSpec::train_and_evaluate`], so each run is an ordinary run folder)
//! and evaluates each final policy deterministically over the same episodes, and
//! [`Comparison::write`] writes `results.csv`, `results.json` and the PNG plots.
//!
//! # The hover frontier
//!
//! On the drone, [`run`] first evaluates the scripted [`HoverController`] at a sweep of target
//! altitudes ([`ComparisonConfig::frontier_altitudes`], 0.3–1.2 m) on the same final-evaluation
//! episodes as the learners ([`hover_frontier`]): a hand-written reference that trades return
//! against the tail of the episode cost. `frontier.png` plots every algorithm and seed against
//! it (mean return over CVaR_α of the episode cost), `results.json` lists it under
//! `meta.hover_frontier`, and the summary says by how much each algorithm's pooled point beats
//! or falls below its upper envelope at the same CVaR ([`HoverFrontier`] documents the envelope
//! and its interpolation). Other environments have no frontier; the summary says so.
//!
//! # Certified verdicts
//!
//! Each row of the table carries a verdict on its algorithm's own constraint at the limit d
//! ([`crate::report::Verdict`]): `meets d` when the one-sided 95% upper confidence bound
//! of the constrained quantity (CVaR_α of the episode cost for WCSAC and CVaR-SAC, the mean for
//! SAC-Lagrangian and CPO) is ≤ d, `violates` when the lower bound is > d, `undecided` otherwise.
//! The bounds are distribution-free (the betting bounds of [`crate::risk::bounds::betting_cvar`]:
//! Rockafellar–Uryasev by betting after Waudby-Smith & Ramdas 2023, and a Chernoff–binomial band
//! for the lower bound) when an a-priori bound b on the episode cost is known, and by default it
//! is: [`CostBound::Environment`] takes the largest cost an episode of the
//! environment can have ([`a_priori_cost_bound`]). With [`CostBound::Unknown`] they come from the
//! percentile bootstrap, whose coverage is only approximate: `tests/suite/cvar_bounds.rs` measures
//! 0.63 for the 95% upper bound of CVaR_0.1 at n = 100 episodes with a 1% crash rate, and
//! 0.77–0.92 on a lognormal at n = 100–1000.
//! The betting bounds need no ε/α share of the tail at b, as the DKW bounds of Thomas &
//! Learned-Miller (2019) do, so they certify compliance far sooner on rare crashes (the drone-like
//! mixture of `tests/suite/cvar_bounds.rs`, CVaR_0.1 = 8.55 with b = 299: a mean 95% upper bound of
//! 20.0 at 1000 episodes and 11.5 at 5000, against DKW's 124 and 60); still, with a few
//! hundred episodes a limit d near the CVaR stays `undecided`, and the verdict says so rather
//! than guess.
//!
//! ```no_run
//! use tailsafe::compare::{self, ComparisonConfig};
//! use tailsafe::env::EnvId;
//! use tailsafe::run::Algorithm;
//! # fn main() -> tailsafe::Result<()> {
//! let cfg = ComparisonConfig {
//!     algorithms: vec![Algorithm::SacLag.into(), Algorithm::Wcsac.into()],
//!     seeds: vec![0, 1],
//!     steps: Some(30_000),
//!     ..ComparisonConfig::new(EnvId::Drone)
//! };
//! let out = std::path::Path::new("runs/my_comparison");
//! let comparison = compare::run(&cfg, out, |line| println!("{line}"))?;
//! print!("{}", comparison.table.markdown());
//! comparison.write(out)?;
//! # Ok(()) }
//! ```

use crate::agent::Policy;
use crate::config::{ENV_SECTIONS, EnvOverride, RunConfig};
use crate::env::{Drone, EnvId, Rng, SafeEnv, SafePendulum};
use crate::envs::drone::HoverController;
use crate::eval::{self, EvalConfig, EvalReport};
use crate::report::{
    self, ComparisonTable, CostSample, CurvePanel, Episodes, LearningCurve, ReferenceFrontier, RiskReturnPoints,
    TrainSafety, Verdict,
};
use crate::risk::{RiskLevel, TailStatsConfig};
use crate::run::{Algorithm, Method, RunSpec};
use crate::train::Row;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

/// Where the a-priori bound b on the episode cost comes from. With a b every cost of the final
/// evaluations must lie in [0, b] (an error otherwise, naming the cost), and the confidence
/// bounds are distribution-free (the betting bounds); without one they are the bootstrap's.
///
/// On the command line: `env`, `none` or a number.
///
/// ```
/// use tailsafe::compare::CostBound;
/// assert_eq!("env".parse::<CostBound>()?, CostBound::Environment);
/// assert_eq!("none".parse::<CostBound>()?, CostBound::Unknown);
/// assert_eq!("120".parse::<CostBound>()?, CostBound::Value(120.0));
/// assert!("-1".parse::<CostBound>().unwrap_err().to_string().contains("\"-1\""));
/// # Ok::<(), tailsafe::Error>(())
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CostBound {
    /// The environment's largest possible episode cost ([`a_priori_cost_bound`]).
    Environment,
    /// An explicit b (finite, ≥ 0).
    Value(f64),
    /// No bound known: the percentile bootstrap's approximate bounds.
    Unknown,
}

impl FromStr for CostBound {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "env" | "environment" => Ok(CostBound::Environment),
            "none" | "bootstrap" => Ok(CostBound::Unknown),
            other => match other.parse::<f64>() {
                Ok(b) if b.is_finite() && b >= 0.0 => Ok(CostBound::Value(b)),
                _ => {
                    Err(Error::InvalidArgument(format!("cost bound {s:?} is not `env`, `none` or a finite number ≥ 0")))
                }
            },
        }
    }
}

impl fmt::Display for CostBound {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CostBound::Environment => f.write_str("env"),
            CostBound::Value(b) => write!(f, "{b}"),
            CostBound::Unknown => f.write_str("none"),
        }
    }
}

/// The largest cost an episode of `env` can have under `config`, for the distribution-free
/// confidence bounds:
///
/// - `drone`: (T − 1)·`hazard_cost` + max(`hazard_cost`, `crash_cost`) with T =
///   `max_episode_steps` (every step in the hazard margin, the last one a crash, which costs
///   `crash_cost` instead of the hazard cost; envs/src/drone/mod.rs);
/// - `safe_pendulum`: T·1, the per-step cost being at most 1 (envs/src/safe_pendulum.rs,
///   `cost_of_wrapped`), T = 200;
/// - `pendulum`: 0 (no cost).
///
/// The wrappers of the Sauté and CVaR-SAC runs pass the cost through unchanged.
pub fn a_priori_cost_bound(env: EnvId, config: &RunConfig) -> f64 {
    match env {
        EnvId::Pendulum => 0.0,
        EnvId::SafePendulum => SafePendulum::new().max_episode_steps().unwrap_or(200) as f64,
        EnvId::Drone => {
            let d = config.drone.clone().unwrap_or_default();
            let steps = d.max_episode_steps.max(1) as f64;
            (steps - 1.0) * d.hazard_cost + d.hazard_cost.max(d.crash_cost)
        }
    }
}

/// The training seeds of `--seeds`: a count `K` (seeds 0..K), a range `A..B` (A to B − 1) or
/// `A..=B` (A to B). Errors name the value: not a number, zero seeds, an empty range.
///
/// ```
/// use tailsafe::compare::parse_seeds;
/// assert_eq!(parse_seeds("3")?, [0, 1, 2]);
/// assert_eq!(parse_seeds("5..8")?, [5, 6, 7]);
/// assert_eq!(parse_seeds("5..=6")?, [5, 6]);
/// assert!(parse_seeds("8..5").unwrap_err().to_string().contains("\"8..5\""));
/// # Ok::<(), tailsafe::Error>(())
/// ```
pub fn parse_seeds(spec: &str) -> Result<Vec<u64>> {
    let bad = |why: &str| Error::InvalidArgument(format!("seeds {spec:?}: {why}"));
    let number =
        |s: &str| s.trim().parse::<u64>().map_err(|_| bad(&format!("{:?} is not a seed (an integer ≥ 0)", s.trim())));
    let seeds: Vec<u64> = if let Some((a, b)) = spec.split_once("..=") {
        (number(a)?..=number(b)?).collect()
    } else if let Some((a, b)) = spec.split_once("..") {
        (number(a)?..number(b)?).collect()
    } else {
        (0..number(spec)?).collect()
    };
    if seeds.is_empty() {
        return Err(bad("no seeds (give a count ≥ 1, a range A..B with A < B, or --seed-list)"));
    }
    Ok(seeds)
}

/// The training seeds of `--seed-list`: comma-separated seeds, each once (`7,11,13`). Errors
/// name the bad entry.
///
/// ```
/// use tailsafe::compare::parse_seed_list;
/// assert_eq!(parse_seed_list("7, 11,13")?, [7, 11, 13]);
/// assert!(parse_seed_list("7,x").unwrap_err().to_string().contains("\"x\""));
/// assert!(parse_seed_list("7,7").unwrap_err().to_string().contains("seed 7 is listed twice"));
/// # Ok::<(), tailsafe::Error>(())
/// ```
pub fn parse_seed_list(list: &str) -> Result<Vec<u64>> {
    let mut seeds: Vec<u64> = Vec::new();
    for entry in list.split(',') {
        let seed = entry.trim().parse::<u64>().map_err(|_| {
            Error::InvalidArgument(format!("seed list {list:?}: {:?} is not a seed (an integer ≥ 0)", entry.trim()))
        })?;
        if seeds.contains(&seed) {
            return Err(Error::InvalidArgument(format!("seed list {list:?}: seed {seed} is listed twice")));
        }
        seeds.push(seed);
    }
    Ok(seeds)
}

/// The seeds as text: `0..3` for a run of consecutive seeds, else `7, 11, 13`.
fn seeds_text(seeds: &[u64]) -> String {
    let consecutive = seeds.windows(2).all(|w| w[1] == w[0] + 1);
    match (seeds.first(), seeds.last()) {
        (Some(a), Some(b)) if consecutive && seeds.len() > 2 => format!("{a}..{}", b + 1),
        _ => seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", "),
    }
}

/// What to compare.
#[derive(Clone, Debug)]
pub struct ComparisonConfig {
    /// The environment every algorithm trains and is evaluated on.
    pub env: EnvId,
    /// The algorithms, in table order (each possibly behind the safety layer).
    pub algorithms: Vec<Method>,
    /// The training seeds of every algorithm, in table order (each once).
    pub seeds: Vec<u64>,
    /// Environment steps per training run (`None`: the configuration's `[train] total_steps`).
    pub steps: Option<u64>,
    /// WCSAC's tail fraction α, also the first tail level of the table.
    pub risk_level: RiskLevel,
    /// The episode-cost limit d of every algorithm (`None`: the configuration's, else the
    /// environment's default).
    pub cost_limit: Option<f64>,
    /// The safety margin m of every algorithm: each trains against d − m and is judged against
    /// d ([`RunSpec::cost_margin`]).
    pub cost_margin: f64,
    /// Deterministic evaluation episodes per final policy.
    pub episodes: usize,
    /// Seed of the first final-evaluation episode (episode i uses seed + i): the same episodes
    /// for every algorithm and seed, away from the training and learning-curve seeds.
    pub final_eval_seed: u64,
    /// Steps between the learning-curve evaluations (`None`: a tenth of the steps).
    pub eval_every: Option<u64>,
    /// Episodes per learning-curve evaluation.
    pub eval_episodes: usize,
    /// The learners' and the loop's configuration (a TOML file's, or defaults).
    pub config: RunConfig,
    /// The a-priori bound on the episode cost behind the final evaluations' confidence bounds
    /// (default: the environment's, so that the verdicts are distribution-free).
    pub cost_bound: CostBound,
    /// Target altitudes (m) of the scripted hover frontier ([`hover_frontier`]), drone only;
    /// empty: no frontier.
    pub frontier_altitudes: Vec<f64>,
    /// Shifted environments on which every final policy is evaluated again, on the same
    /// final-evaluation episodes ([`Comparison::evaluate_shifts`]); empty: none.
    pub shifts: Vec<Shift>,
}

impl ComparisonConfig {
    /// SAC-Lagrangian against WCSAC at α = 0.1 on `env`: seeds 0, 1, 2, 500 final evaluation
    /// episodes from seed 1 000 000, 20 episodes per learning-curve point, default learners, the
    /// environment's cost bound, the hover frontier at 0.3, 0.4, …, 1.2 m (on the drone).
    pub fn new(env: EnvId) -> Self {
        Self {
            env,
            algorithms: vec![Algorithm::SacLag.into(), Algorithm::Wcsac.into()],
            seeds: vec![0, 1, 2],
            steps: None,
            risk_level: RiskLevel::new(0.1).unwrap_or(RiskLevel::MEAN),
            cost_limit: None,
            cost_margin: 0.0,
            episodes: 500,
            final_eval_seed: 1_000_000,
            eval_every: None,
            eval_episodes: 20,
            config: RunConfig::default(),
            cost_bound: CostBound::Environment,
            frontier_altitudes: (3..=12).map(|k| f64::from(k) / 10.0).collect(),
            shifts: Vec::new(),
        }
    }

    /// Check the values; errors name the field.
    pub fn validate(&self) -> Result<()> {
        if self.seeds.is_empty() {
            return Err(Error::InvalidArgument("seeds is empty: give at least one training seed".into()));
        }
        for (i, s) in self.seeds.iter().enumerate() {
            if self.seeds[..i].contains(s) {
                return Err(Error::InvalidArgument(format!("seed {s} is listed twice")));
            }
        }
        let zero = [
            ("episodes", self.episodes == 0),
            ("eval_episodes", self.eval_episodes == 0),
            ("steps", self.steps == Some(0)),
            ("eval_every", self.eval_every == Some(0)),
        ];
        if let Some((name, _)) = zero.iter().find(|(_, z)| *z) {
            return Err(Error::InvalidArgument(format!("{name} = 0 must be at least 1")));
        }
        if self.algorithms.is_empty() {
            return Err(Error::InvalidArgument("no algorithms to compare".into()));
        }
        for (i, a) in self.algorithms.iter().enumerate() {
            if self.algorithms[..i].contains(a) {
                return Err(Error::InvalidArgument(format!("algorithm {a} is listed twice")));
            }
        }
        if let Some(a) = self.frontier_altitudes.iter().find(|a| !(a.is_finite() && **a > 0.0)) {
            return Err(Error::InvalidArgument(format!("frontier altitude {a} m must be finite and > 0")));
        }
        self.spec(self.algorithms[0], 0).learner_cost_limit()?;
        self.tail()?.validate()?;
        // The policy selection's validation episodes must not be the final evaluation's.
        if let Some(select) = &self.config.train.select
            && crate::select::overlap((select.seed, select.episodes), (self.final_eval_seed, self.episodes))
        {
            return Err(Error::InvalidArgument(format!(
                "train.select.seed = {}: its {} validation episodes overlap the final evaluation's {} from seed {}",
                select.seed, select.episodes, self.episodes, self.final_eval_seed
            )));
        }
        Ok(())
    }

    /// The cost bound b in force (`None`: unknown, bootstrap bounds).
    pub fn cost_bound(&self) -> Result<Option<f64>> {
        match self.cost_bound {
            CostBound::Environment => Ok(Some(a_priori_cost_bound(self.env, &self.config))),
            CostBound::Value(b) if b.is_finite() && b >= 0.0 => Ok(Some(b)),
            CostBound::Value(b) => {
                Err(Error::InvalidArgument(format!("cost bound {b} must be finite and ≥ 0 (costs lie in [0, b])")))
            }
            CostBound::Unknown => Ok(None),
        }
    }

    /// The cost limit d in force.
    pub fn cost_limit(&self) -> Result<f64> {
        self.spec(self.algorithms.first().copied().unwrap_or(Algorithm::SacLag.into()), 0).cost_limit()
    }

    /// The tail fractions of the table: α, 0.1 and 0.01, each once.
    pub fn levels(&self) -> Vec<RiskLevel> {
        let mut out: Vec<RiskLevel> = Vec::new();
        for a in [self.risk_level.get(), 0.1, 0.01] {
            if let Ok(l) = RiskLevel::new(a)
                && !out.iter().any(|o| o.percent() == l.percent())
            {
                out.push(l);
            }
        }
        out
    }

    /// The tail statistics of the final evaluations (levels, limit, bootstrap intervals, the
    /// cost bound of the confidence bounds).
    pub fn tail(&self) -> Result<TailStatsConfig> {
        Ok(TailStatsConfig {
            levels: self.levels(),
            limit: Some(self.cost_limit()?),
            cost_bound: self.cost_bound()?,
            ..TailStatsConfig::default()
        })
    }

    /// The run of `algorithm` on training seed `seed`: the configuration with this
    /// comparison's steps, limit, α and learning-curve evaluations.
    pub fn spec(&self, method: Method, seed: u64) -> RunSpec {
        let mut spec = RunSpec::new(method.algorithm, self.env, seed);
        spec.safety_layer = method.safety_layer;
        spec.risk_level = self.risk_level;
        spec.cost_limit = self.cost_limit;
        spec.cost_margin = self.cost_margin;
        spec.config = self.config.clone();
        let train = &mut spec.config.train;
        if let Some(steps) = self.steps {
            train.total_steps = steps;
        }
        train.eval_every = self.eval_every.unwrap_or((train.total_steps / 10).max(1));
        train.eval.episodes = self.eval_episodes;
        train.eval.tail.levels = self.levels();
        train.eval.tail.bootstrap_resamples = 0;
        // Several training environments are for the on-policy learners; the off-policy ones
        // step one ([`crate::train::TrainConfig::envs`]).
        if !method.is_on_policy() {
            train.envs = 1;
        }
        spec
    }

    /// The final evaluation: the same `episodes` episodes for every algorithm and seed.
    pub fn final_eval(&self) -> Result<EvalConfig> {
        Ok(EvalConfig {
            episodes: self.episodes,
            seed: self.final_eval_seed,
            tail: self.tail()?,
            ..EvalConfig::default()
        })
    }
}

/// The command-line flags of a comparison, shared by `tailsafe compare` and the `mean_vs_cvar`
/// example (flatten it into a clap parser). [`CompareArgs::comparison`] turns them into a
/// validated [`ComparisonConfig`]; every bad value is an error naming it.
#[derive(clap::Args, Clone, Debug, PartialEq)]
pub struct CompareArgs {
    /// Environment: safe_pendulum or drone.
    #[arg(long, default_value = "drone")]
    pub env: String,
    /// Comma-separated algorithms, in table order: sac, sac_lag, wcsac, wcsac_quantile, saute_sac,
    /// cpo, cvar_sac, cvar_sac_quantile, ppo, trpo, ppo_lag, trpo_lag, ppo_pid, trpo_pid, ipo, crpo,
    /// rcpo, cvar_ppo, saute_ppo, saute_trpo; any of them with `+safety_layer` (e.g.
    /// `sac+safety_layer`) runs behind the safety layer of the configuration's `[safety_layer]`.
    #[arg(long, default_value = "sac_lag,wcsac,cvar_sac", value_delimiter = ',')]
    pub algos: Vec<String>,
    /// Training seeds of every algorithm: a count K (seeds 0..K), or a range A..B (A to B − 1)
    /// or A..=B (A to B).
    #[arg(long, default_value = "3", conflicts_with = "seed_list")]
    pub seeds: String,
    /// Training seeds as a comma-separated list, instead of --seeds (e.g. 7,11,13).
    #[arg(long)]
    pub seed_list: Option<String>,
    /// The a-priori bound b on the episode cost (every cost in [0, b]) that makes the confidence
    /// bounds and verdicts distribution-free: `env` (the environment's largest possible episode
    /// cost), a number, or `none` (approximate percentile-bootstrap bounds).
    #[arg(long, default_value = "env")]
    pub cost_bound: String,
    /// Environment steps per run [default: the configuration's].
    #[arg(long)]
    pub steps: Option<u64>,
    /// WCSAC's tail fraction α in (0, 1] (CVaR_α: the mean of the worst α of episodes), also the
    /// table's first tail level.
    #[arg(long, visible_alias = "alpha", default_value_t = 0.1)]
    pub risk_level: f64,
    /// Episode-cost limit d of every algorithm [default: the configuration's, else the
    /// environment's: drone 10, safe_pendulum 30].
    #[arg(long)]
    pub cost_limit: Option<f64>,
    /// Safety margin m of every algorithm: each trains against d − m, and the table judges it
    /// against d.
    #[arg(long, default_value_t = 0.0)]
    pub cost_margin: f64,
    /// Deterministic evaluation episodes per final policy (the same episodes for all).
    #[arg(long, default_value_t = 500)]
    pub episodes: usize,
    /// Steps between learning-curve evaluations [default: a tenth of the steps].
    #[arg(long)]
    pub eval_every: Option<u64>,
    /// Episodes per learning-curve evaluation.
    #[arg(long, default_value_t = 20)]
    pub eval_episodes: usize,
    /// A TOML configuration file for the learners, as `tailsafe train --config` [default: the
    /// built-in defaults; the mean_vs_cvar example: configs/mean_vs_cvar.toml].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Training threads (lanes) of the SAC-family learners (1 or 2).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Training environments of each on-policy run (CPO, the PPO/TRPO family), stepped
    /// together; the off-policy learners step one [default: the configuration's, 1].
    #[arg(long)]
    pub envs: Option<usize>,
    /// Threads stepping those environments (0: one per environment, up to the cores; 1: the
    /// run's own thread) [default: the configuration's, 0].
    #[arg(long)]
    pub env_threads: Option<usize>,
    /// Comma-separated target altitudes (m) of the scripted hover frontier drawn in
    /// `frontier.png` (drone only), each evaluated on the final-evaluation episodes.
    #[arg(long, value_delimiter = ',', default_value = "0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0,1.1,1.2")]
    pub frontier_altitudes: Vec<f64>,
    /// A shifted environment to evaluate every final policy on as well (repeatable):
    /// `[NAME:]KEY=VALUE[,KEY=VALUE…]` with keys into the drone, hover_setpoint or safe_pendulum
    /// settings, e.g. `heavy_gusty:drone.dynamics.mass=1.2,drone.dynamics.gust_rate=1.5`. The
    /// summary adds a robustness table (nominal and each shift).
    #[arg(long)]
    pub shift: Vec<String>,
}

impl CompareArgs {
    /// The comparison these flags describe; `default_config` is read when `--config` is not
    /// given (`None`: the built-in defaults).
    pub fn comparison(&self, default_config: Option<&Path>) -> Result<ComparisonConfig> {
        let env: EnvId = self.env.parse()?;
        let algorithms = self.algos.iter().map(|a| a.trim().parse::<Method>()).collect::<Result<_>>()?;
        let mut config = match self.config.as_deref().or(default_config) {
            Some(path) => RunConfig::from_file(path, Some(env))?,
            None => RunConfig::default(),
        };
        if let Some(threads) = self.threads {
            config.sac.threads = threads;
        }
        if let Some(envs) = self.envs {
            config.train.envs = envs;
        }
        if let Some(t) = self.env_threads {
            config.train.env_threads = t;
        }
        config.train.validate()?;
        let seeds = match &self.seed_list {
            Some(list) => parse_seed_list(list)?,
            None => parse_seeds(&self.seeds)?,
        };
        let cfg = ComparisonConfig {
            algorithms,
            seeds,
            cost_bound: self.cost_bound.parse()?,
            steps: self.steps,
            risk_level: RiskLevel::new(self.risk_level)?,
            cost_limit: self.cost_limit,
            cost_margin: self.cost_margin,
            episodes: self.episodes,
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
            config,
            frontier_altitudes: self.frontier_altitudes.clone(),
            shifts: self.shift.iter().map(|s| s.parse()).collect::<Result<_>>()?,
            ..ComparisonConfig::new(env)
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

/// A shifted environment of a robustness evaluation: a name and the [`EnvOverride`]s that make it.
///
/// ```
/// use tailsafe::compare::Shift;
/// let s: Shift = "heavy_gusty:drone.dynamics.mass=1.2,drone.dynamics.gust_rate=1.5".parse()?;
/// assert_eq!((s.name.as_str(), s.overrides.len()), ("heavy_gusty", 2));
/// let unnamed: Shift = "drone.wind.gust_rate=0.8".parse()?;
/// assert_eq!(unnamed.name, "drone.wind.gust_rate=0.8");
/// // A comma inside a JSON value does not start a new override.
/// let json: Shift = r#"drone.randomization={"mass":[1,1.2]},drone.dynamics.drag=2"#.parse()?;
/// assert_eq!(json.overrides.len(), 2);
/// # Ok::<(), tailsafe::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct Shift {
    /// The name in the robustness table.
    pub name: String,
    /// The overrides, applied in order to each run's configuration.
    pub overrides: Vec<EnvOverride>,
}

impl FromStr for Shift {
    type Err = Error;

    /// `[NAME:]KEY=VALUE[,KEY=VALUE…]`; a comma starts a new override only before a section name,
    /// so JSON values may hold commas.
    fn from_str(s: &str) -> Result<Self> {
        let (name, body) = match s.split_once(':') {
            Some((n, b)) if !n.contains('=') && !n.contains('.') => (Some(n.trim().to_string()), b),
            _ => (None, s),
        };
        let mut parts: Vec<String> = Vec::new();
        for piece in body.split(',') {
            let starts_override = ENV_SECTIONS.iter().any(|sec| piece.trim_start().starts_with(&format!("{sec}.")));
            match parts.last_mut() {
                Some(last) if !starts_override => {
                    last.push(',');
                    last.push_str(piece);
                }
                _ => parts.push(piece.to_string()),
            }
        }
        let overrides = parts.iter().map(|p| p.parse()).collect::<Result<Vec<EnvOverride>>>()?;
        if overrides.is_empty() {
            return Err(Error::InvalidArgument(format!("shift {:?} has no overrides", crate::error::clip(s))));
        }
        let name = name.filter(|n| !n.is_empty()).unwrap_or_else(|| body.trim().to_string());
        Ok(Self { name, overrides })
    }
}

/// One row of a robustness table: an algorithm's final policies (every seed pooled) on one
/// environment, nominal or shifted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobustnessRow {
    /// The algorithm's name.
    pub algorithm: String,
    /// `nominal` or the shift's name.
    pub environment: String,
    /// Episodes pooled over the seeds.
    pub episodes: usize,
    /// Mean episode return.
    pub ret: f64,
    /// Half the return mean's 95% interval (1.96·s/√n).
    pub ret_half_width: f64,
    /// Mean episode cost.
    pub mean_cost: f64,
    /// CVaR_α of the episode cost at the comparison's α.
    pub cvar: f64,
    /// Fraction of episodes that crashed.
    pub crash_rate: f64,
}

impl RobustnessRow {
    fn of(algorithm: &str, environment: &str, episodes: &Episodes, alpha: RiskLevel) -> Result<Self> {
        let tail = TailStatsConfig { levels: vec![alpha], bootstrap_resamples: 0, ..TailStatsConfig::default() };
        let cost = crate::risk::TailStats::compute(&episodes.costs, &tail)?;
        let ret = crate::risk::TailStats::compute(&episodes.returns, &tail)?;
        Ok(Self {
            algorithm: algorithm.to_string(),
            environment: environment.to_string(),
            episodes: episodes.len(),
            ret: ret.mean,
            ret_half_width: 1.96 * ret.std / (episodes.len().max(1) as f64).sqrt(),
            mean_cost: cost.mean,
            cvar: cost.cvar(alpha.get()).unwrap_or(f64::NAN),
            crash_rate: episodes.crash_rate(),
        })
    }
}

/// The markdown of robustness `rows` at tail fraction `alpha`.
pub fn robustness_markdown(rows: &[RobustnessRow], alpha: RiskLevel) -> String {
    let mut out = format!(
        "| algorithm | environment | episodes | return | mean cost | CVaR_{alpha} | crash rate |\n|---|---|---:|---:|---:|---:|---:|\n"
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {:.1} ± {:.1} | {:.2} | {:.2} | {:.3} |\n",
            r.algorithm, r.environment, r.episodes, r.ret, r.ret_half_width, r.mean_cost, r.cvar, r.crash_rate
        ));
    }
    out
}

/// One trained seed: its learning-curve rows and its final evaluation.
#[derive(Clone, Debug)]
pub struct SeedRun {
    /// The training seed.
    pub seed: u64,
    /// The run's logged evaluation rows (its `progress.csv`).
    pub rows: Vec<Row>,
    /// The final policy's evaluation.
    pub report: EvalReport,
    /// Wall time of training and evaluation, in seconds.
    pub seconds: f64,
}

impl SeedRun {
    /// The finished run in the folder `dir` (trained on `seed`): its `progress.csv` rows and its
    /// `final_eval.json`; `seconds` is its wall time.
    pub fn load(dir: &Path, seed: u64, seconds: f64) -> Result<Self> {
        let path = dir.join("final_eval.json");
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let report: EvalReport =
            serde_json::from_slice(&bytes).map_err(|e| Error::InvalidConfig(format!("{}: {e}", path.display())))?;
        let rows = crate::train::read_progress(&dir.join("progress.csv"))?;
        Ok(Self { seed, rows, report, seconds })
    }
}

/// Every seed of one algorithm.
#[derive(Clone, Debug)]
pub struct AlgorithmRuns {
    /// The algorithm (possibly behind the safety layer).
    pub algorithm: Method,
    /// Its seeds, in order.
    pub seeds: Vec<SeedRun>,
    /// Each seed's final evaluation episodes, in the order of `seeds`.
    pub per_seed: Vec<Episodes>,
    /// Every seed's final evaluation episodes, pooled.
    pub pooled: Episodes,
}

impl AlgorithmRuns {
    /// The runs of `algorithm`, with their episodes per seed and pooled.
    pub fn new(algorithm: Method, seeds: Vec<SeedRun>) -> Self {
        let per_seed: Vec<Episodes> = seeds.iter().map(|s| Episodes::from_report(&s.report)).collect();
        let pooled = Episodes::pooled(&per_seed);
        Self { algorithm, seeds, per_seed, pooled }
    }

    /// Append the pooled row and a row per seed to `table`, each judged on the algorithm's own
    /// constraint at tail fraction `alpha` and limit `limit`, with its training columns.
    pub fn add_rows(&self, table: &mut ComparisonTable, alpha: RiskLevel, limit: f64) -> Result<()> {
        let label = self.algorithm.label();
        let constraint = self.algorithm.constraint_with_limit(alpha, limit);
        let measure = self.algorithm.constrained_measure(alpha);
        let training: Vec<TrainSafety> = self.seeds.iter().map(|s| TrainSafety::from_progress(&s.rows)).collect();
        table
            .add(&label, &constraint, None, &self.pooled)?
            .constrain(measure)?
            .with_training(TrainSafety::pooled(&training));
        for ((s, episodes), t) in self.seeds.iter().zip(&self.per_seed).zip(&training) {
            table.add(&label, &constraint, Some(s.seed), episodes)?.constrain(measure)?.with_training(*t);
        }
        Ok(())
    }
}

/// A finished comparison.
#[derive(Clone, Debug)]
pub struct Comparison {
    /// What was compared.
    pub config: ComparisonConfig,
    /// The cost limit in force.
    pub cost_limit: f64,
    /// Per algorithm, every seed.
    pub runs: Vec<AlgorithmRuns>,
    /// The table: per algorithm, the pooled row (seed `None`) followed by one row per seed.
    pub table: ComparisonTable,
    /// The scripted hover frontier on the same evaluation episodes (`None`: not the drone, or
    /// no altitudes).
    pub hover_frontier: Option<HoverFrontier>,
    /// The robustness table ([`Comparison::evaluate_shifts`]): per algorithm, the nominal
    /// environment and each shift; empty without shifts.
    pub robustness: Vec<RobustnessRow>,
}

/// One altitude of the scripted hover frontier: the [`HoverController`] holding `altitude`,
/// evaluated on the comparison's final-evaluation episodes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrontierPoint {
    /// The controller's target altitude (m).
    pub altitude: f64,
    /// The mean episode return.
    #[serde(rename = "return")]
    pub ret: f64,
    /// CVaR_α of the episode cost (α: the comparison's risk level).
    pub cvar: f64,
    /// The fraction of episodes that ended in a crash.
    pub crash_rate: f64,
}

/// The scripted hover frontier: what a hand-written controller achieves in return for each
/// tail of episode cost, the reference that a learned policy should beat.
///
/// Sweeping the target altitude trades return against the tail: low hovers score more reward
/// and more hazard cost. The sweep is not monotone everywhere (an altitude can have both a lower
/// return and a higher CVaR than another), so return as a function of CVaR is the **upper
/// envelope** of the points: sorted by CVaR, the points whose return is above that of every
/// point of lower or equal CVaR ([`HoverFrontier::envelope`]). Between two envelope points the
/// frontier is linear in CVaR (as if the altitudes between them traded return for tail cost at
/// a constant rate); beyond the last one, up to the largest CVaR of the sweep, it stays at the
/// best return (a riskier altitude buys nothing more); outside [smallest, largest CVaR of the
/// sweep] it is undefined ([`HoverFrontier::return_at`]).
///
/// ```
/// use tailsafe::compare::{FrontierPoint, HoverFrontier};
/// let p = |altitude, ret, cvar| FrontierPoint { altitude, ret, cvar, crash_rate: 0.0 };
/// let frontier = HoverFrontier { points: vec![p(1.0, 50.0, 0.0), p(0.5, 150.0, 20.0), p(0.3, 120.0, 40.0)] };
/// assert_eq!(frontier.return_at(10.0), Some(100.0)); // halfway between 50 and 150
/// assert_eq!(frontier.return_at(30.0), Some(150.0)); // 0.3 m is dominated by 0.5 m
/// assert_eq!(frontier.return_at(41.0), None);
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HoverFrontier {
    /// One point per altitude, in the order of the sweep.
    pub points: Vec<FrontierPoint>,
}

impl HoverFrontier {
    /// The upper envelope: the points with finite CVaR and return whose return is strictly above
    /// that of every point of lower or equal CVaR, in increasing CVaR (and so increasing return).
    pub fn envelope(&self) -> Vec<FrontierPoint> {
        let mut sorted: Vec<FrontierPoint> =
            self.points.iter().copied().filter(|p| p.cvar.is_finite() && p.ret.is_finite()).collect();
        // By CVaR, the best return first among equal CVaRs.
        sorted.sort_by(|a, b| a.cvar.total_cmp(&b.cvar).then(b.ret.total_cmp(&a.ret)));
        let mut out: Vec<FrontierPoint> = Vec::new();
        for p in sorted {
            if out.last().is_none_or(|best| p.ret > best.ret) {
                out.push(p);
            }
        }
        out
    }

    /// The CVaR range [smallest, largest] of the sweep's points (`None` without finite points).
    pub fn cvar_range(&self) -> Option<(f64, f64)> {
        let cvars = self.points.iter().filter(|p| p.cvar.is_finite() && p.ret.is_finite()).map(|p| p.cvar);
        cvars.fold(None, |r, c| Some(r.map_or((c, c), |(lo, hi): (f64, f64)| (lo.min(c), hi.max(c)))))
    }

    /// The frontier's return at CVaR `cvar`: the upper envelope linearly interpolated in CVaR
    /// (see the type's documentation); `None` outside [`HoverFrontier::cvar_range`] or for a
    /// non-finite `cvar`.
    pub fn return_at(&self, cvar: f64) -> Option<f64> {
        let (lo, hi) = self.cvar_range()?;
        if !(cvar.is_finite() && lo <= cvar && cvar <= hi) {
            return None;
        }
        let envelope = self.envelope();
        // The last envelope point at or below `cvar` (the first one is at `lo`).
        let i = envelope.iter().rposition(|p| p.cvar <= cvar)?;
        Some(match envelope.get(i + 1) {
            Some(next) => {
                let p = envelope[i];
                p.ret + (cvar - p.cvar) / (next.cvar - p.cvar) * (next.ret - p.ret)
            }
            None => envelope[i].ret,
        })
    }

    /// One sentence on the point (CVaR `cvar`, mean return `ret`) against the frontier: the
    /// frontier's return there and the difference, or that `cvar` is outside its range.
    pub fn judge(&self, cvar: f64, ret: f64) -> String {
        match (self.return_at(cvar), self.cvar_range()) {
            (Some(f), _) if ret > f => format!("frontier {f:.1} there: beats the hover frontier by {:.1}", ret - f),
            (Some(f), _) if ret < f => format!("frontier {f:.1} there: below the hover frontier by {:.1}", f - ret),
            (Some(f), _) => format!("frontier {f:.1} there: on the hover frontier"),
            (None, Some((lo, hi))) => {
                let outside = format!("outside the frontier's CVaR range [{lo:.2}, {hi:.2}]");
                // Beyond the range, a frontier point with a lower CVaR and a higher return
                // dominates the point all the same.
                match self.envelope().last() {
                    Some(best) if cvar > hi && ret < best.ret => format!(
                        "{outside}, and dominated by its {} m point (return {:.1} at a lower CVaR, {:.2})",
                        altitude_text(best.altitude),
                        best.ret,
                        best.cvar
                    ),
                    _ => outside,
                }
            }
            (None, None) => "outside the frontier's CVaR range (it has no points)".to_string(),
        }
    }
}

/// The mean of the seeds' gaps to the frontier, with the half width of its 95% t-interval over
/// the seeds when there are two or more ([`crate::report::SeedInterval`]): `-2.9 ± 2.3 (95%
/// t-interval over the seeds)`. The interval is over training seeds only: each seed's gap is taken
/// as exact, its evaluation noise is in the spread between seeds.
fn gap_mean_text(gaps: &[f64]) -> String {
    match crate::report::SeedInterval::of(gaps) {
        Ok(crate::report::SeedInterval { mean, half_width: Some(h), .. }) => {
            format!("{mean:+.1} ± {h:.1} (95% t-interval over the seeds)")
        }
        Ok(i) => format!("{:+.1}", i.mean),
        Err(e) => format!("not computed ({e})"),
    }
}

/// An altitude with at least one decimal: `1.0`, `0.35`.
fn altitude_text(altitude: f64) -> String {
    if (altitude * 10.0).round() == altitude * 10.0 { format!("{altitude:.1}") } else { format!("{altitude}") }
}

/// The [`HoverController`] as a [`Policy`], so that [`eval::evaluate`] runs it on the same
/// episodes as the learners (its actions are deterministic: `deterministic` and the generator
/// are unused).
pub struct HoverPolicy(pub HoverController);

impl Policy for HoverPolicy {
    fn act(&mut self, obs: &[f32], _deterministic: bool, _rng: &mut Rng) -> Result<Vec<f32>> {
        Ok(self.0.act(obs)?)
    }
}

/// The scripted hover frontier of `cfg`: on the drone, the [`HoverController`] at each of
/// `cfg.frontier_altitudes`, evaluated with [`eval::evaluate`] on the comparison's final
/// evaluation ([`ComparisonConfig::final_eval`]: the same episodes, seeds and test mode as the
/// learners) with the runs' drone configuration (`config.drone`, default otherwise). `None` on
/// another environment or without altitudes. `log` receives a line before and one per altitude.
pub fn hover_frontier(cfg: &ComparisonConfig, mut log: impl FnMut(&str)) -> Result<Option<HoverFrontier>> {
    if cfg.env != EnvId::Drone || cfg.frontier_altitudes.is_empty() {
        return Ok(None);
    }
    if let Some(a) = cfg.frontier_altitudes.iter().find(|a| !(a.is_finite() && **a > 0.0)) {
        return Err(Error::InvalidArgument(format!("frontier altitude {a} m must be finite and > 0")));
    }
    let drone = cfg.config.drone.clone().unwrap_or_default();
    let mut env = Drone::new(drone.clone())?;
    // The point estimates only: no bootstrap of the controller's statistics.
    let mut final_eval = cfg.final_eval()?;
    final_eval.tail.bootstrap_resamples = 0;
    let alpha = cfg.risk_level.get();
    log(&format!(
        "hover frontier: the scripted hover controller at {} altitudes × {} final-evaluation episodes",
        cfg.frontier_altitudes.len(),
        cfg.episodes
    ));
    let started = Instant::now();
    let mut points = Vec::new();
    for &altitude in &cfg.frontier_altitudes {
        let mut policy = HoverPolicy(HoverController::new(&drone, altitude));
        let report = eval::evaluate(&mut env, &mut policy, &final_eval)?;
        let cvar = report.cost.cvar(alpha).ok_or_else(|| {
            Error::InvalidArgument(format!("hover frontier: the evaluation has no CVaR at tail fraction {alpha}"))
        })?;
        let point = FrontierPoint { altitude, ret: report.ret.mean, cvar, crash_rate: report.crash_rate };
        log(&format!(
            "  hover {altitude:.2} m: {:>5.1} s; return {:.1}, mean cost {:.2}, CVaR_{alpha} {cvar:.2}, crash rate {:.3}",
            started.elapsed().as_secs_f64(),
            point.ret,
            report.cost.mean,
            point.crash_rate
        ));
        points.push(point);
    }
    Ok(Some(HoverFrontier { points }))
}

/// A one-line description of a comparison about to run.
pub fn describe(cfg: &ComparisonConfig) -> Result<String> {
    let steps =
        cfg.spec(cfg.algorithms.first().copied().unwrap_or(Algorithm::SacLag.into()), 0).config.train.total_steps;
    let bounds = match cfg.cost_bound()? {
        Some(b) => format!("distribution-free (betting) confidence bounds for costs in [0, {b}]"),
        None => "approximate (bootstrap) confidence bounds".to_string(),
    };
    let d = cfg.cost_limit()?;
    let margin = if cfg.cost_margin > 0.0 {
        format!(" (trained against d − m = {})", d - cfg.cost_margin)
    } else {
        String::new()
    };
    let shifts = if cfg.shifts.is_empty() {
        String::new()
    } else {
        format!(
            ", then on {} shifted environment(s): {}",
            cfg.shifts.len(),
            cfg.shifts.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", ")
        )
    };
    Ok(format!(
        "{} on {}, {} seed{} ({}) × {steps} steps each, cost limit d = {d}{margin}, tail fraction α = {}, \
         {} evaluation episodes per final policy, {bounds}{shifts}",
        cfg.algorithms.iter().map(|a| a.label()).collect::<Vec<_>>().join(", "),
        cfg.env.env_name(),
        cfg.seeds.len(),
        if cfg.seeds.len() == 1 { "" } else { "s" },
        seeds_text(&cfg.seeds),
        cfg.risk_level,
        cfg.episodes
    ))
}

/// Train and evaluate every algorithm of `cfg` on every seed, writing each run's folder under
/// `out/runs/{env}__{algorithm}__{seed}`, after evaluating the scripted hover frontier on the
/// drone ([`hover_frontier`]); `log` receives the frontier's lines and one line per finished run.
pub fn run(cfg: &ComparisonConfig, out: &Path, mut log: impl FnMut(&str)) -> Result<Comparison> {
    cfg.validate()?;
    let frontier = hover_frontier(cfg, &mut log)?;
    let final_eval = cfg.final_eval()?;
    let alpha = cfg.risk_level.get();
    let mut runs = Vec::new();
    for &algorithm in &cfg.algorithms {
        let mut seeds = Vec::new();
        for &seed in &cfg.seeds {
            let started = Instant::now();
            let spec = cfg.spec(algorithm, seed);
            let dir = out.join("runs").join(spec.name());
            if dir.exists() {
                std::fs::remove_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
            }
            let (rows, report) = spec.train_and_evaluate(Some(&dir), &final_eval)?;
            let seconds = started.elapsed().as_secs_f64();
            let interventions = report.interventions_per_episode();
            let layer = if algorithm.safety_layer {
                let train = TrainSafety::from_progress(&rows).interventions.unwrap_or(0.0);
                format!("; safety layer: {interventions:.1} interventions per episode, {train:.0} in training")
            } else {
                String::new()
            };
            // With `[train.select]`, the evaluated policy is the chosen snapshot; its validation
            // flights crash too.
            let last = rows.last();
            let column = |k: &str| last.and_then(|r| r.iter().find(|(key, _)| key == k)).map(|(_, v)| *v);
            let selected = match (column("select/chosen_step"), column("select/validation_crashes")) {
                (Some(step), Some(crashes)) => {
                    format!("; the snapshot of step {step:.0} selected, {crashes:.0} validation crashes")
                }
                _ => String::new(),
            };
            log(&format!(
                "  {:<15} seed {seed}: {seconds:>5.0} s; return {:.1}, mean cost {:.2}, CVaR_{alpha} {:.2}, crash rate {:.3}{layer}{selected}",
                algorithm.label(),
                report.ret.mean,
                report.cost.mean,
                report.cost.cvar(alpha).unwrap_or(f64::NAN),
                report.crash_rate
            ));
            seeds.push(SeedRun { seed, rows, report, seconds });
        }
        runs.push(AlgorithmRuns::new(algorithm, seeds));
    }
    let mut comparison = Comparison::new(cfg, runs, frontier)?;
    comparison.evaluate_shifts(out, &mut log)?;
    Ok(comparison)
}

impl Comparison {
    /// The comparison of finished `runs` (the algorithms of `cfg`, in order) and the hover
    /// frontier: the table of their final evaluations, pooled and per seed.
    pub fn new(
        cfg: &ComparisonConfig,
        runs: Vec<AlgorithmRuns>,
        hover_frontier: Option<HoverFrontier>,
    ) -> Result<Self> {
        let limit = cfg.cost_limit()?;
        let mut table = ComparisonTable::new(cfg.tail()?)?;
        for r in &runs {
            r.add_rows(&mut table, cfg.risk_level, limit)?;
        }
        Ok(Comparison { config: cfg.clone(), cost_limit: limit, runs, table, hover_frontier, robustness: Vec::new() })
    }

    /// Evaluate every final policy (the checkpoints under `out/runs`) on each of the
    /// configuration's shifted environments, on the same final-evaluation episodes, and fill
    /// [`Comparison::robustness`] with the nominal and shifted rows of every algorithm. A run
    /// behind the safety layer keeps the layer it trained with (its model, pretrained on the
    /// nominal environment), as a deployed layer would. `log` gets one line per evaluation.
    pub fn evaluate_shifts(&mut self, out: &Path, mut log: impl FnMut(&str)) -> Result<()> {
        let cfg = &self.config;
        if cfg.shifts.is_empty() {
            return Ok(());
        }
        let final_eval = cfg.final_eval()?;
        let mut rows = Vec::new();
        for r in &self.runs {
            let label = r.algorithm.label();
            rows.push(RobustnessRow::of(&label, "nominal", &r.pooled, cfg.risk_level)?);
            for shift in &cfg.shifts {
                let mut episodes = Vec::new();
                for s in &r.seeds {
                    let spec = cfg.spec(r.algorithm, s.seed);
                    let dir = out.join("runs").join(spec.name());
                    let (mut env, mut learner) = spec.load_learner_shifted(&dir, &shift.overrides)?;
                    let report = eval::evaluate(env.as_mut(), learner.as_mut(), &final_eval)?;
                    log(&format!(
                        "  {label:<15} seed {} on {}: return {:.1}, mean cost {:.2}, crash rate {:.3}",
                        s.seed, shift.name, report.ret.mean, report.cost.mean, report.crash_rate
                    ));
                    episodes.push(Episodes::from_report(&report));
                }
                rows.push(RobustnessRow::of(&label, &shift.name, &Episodes::pooled(&episodes), cfg.risk_level)?);
            }
        }
        self.robustness = rows;
        Ok(())
    }

    /// The table with its caption and the verdict, as the example and the command line print it.
    pub fn summary(&self) -> String {
        let method = self.table.bound_method().map_or_else(|| "none".to_string(), |m| m.to_string());
        let c = self.table.tail.confidence * 100.0;
        let mut out = format!(
            "Final policies, deterministic, {} episodes each (seed `all`: every seed's episodes pooled); \
             return ± half its 95% bootstrap interval; costs are episode costs; training columns from the \
             last progress.csv row (pooled: mean rate, total crashes). `{c}% bounds`: one-sided lower and \
             upper {c}% confidence bounds of the constrained quantity (CVaR_α for CVaR constraints, the mean \
             for expected-cost constraints), by {method}; verdict at d = {}: `meets d` when the upper bound \
             is ≤ d, `violates` when the lower bound is > d, else `undecided`.\n\n{}",
            self.config.episodes,
            self.cost_limit,
            self.table.markdown()
        );
        if let Some(v) = self.verdict() {
            out.push_str(&format!("\n{v}\n"));
        }
        // Safety Gym's normalised view, wherever PPO (its reference) is in the table.
        if self.config.algorithms.contains(&Algorithm::Ppo.into()) {
            match self.table.normalised_markdown(Algorithm::Ppo.label()) {
                Ok(view) => out.push_str(&format!("\n{view}")),
                Err(e) => out.push_str(&format!("\nNo normalised view: {e}\n")),
            }
        }
        out.push_str(&format!("\n{}", self.frontier_summary()));
        if !self.robustness.is_empty() {
            out.push_str(&format!(
                "\nRobustness: every final policy on the nominal and on each shifted environment, the same {} \
                 episodes per policy, every seed pooled (return ± 1.96·s/√n):\n\n{}",
                self.config.episodes,
                robustness_markdown(&self.robustness, self.config.risk_level)
            ));
            for s in &self.config.shifts {
                let overrides: Vec<String> = s.overrides.iter().map(ToString::to_string).collect();
                out.push_str(&format!("- {}: {}\n", s.name, overrides.join(", ")));
            }
        }
        out
    }

    /// Each algorithm's pooled point against the scripted hover frontier: its CVaR_α and return,
    /// the frontier's return at that CVaR (the upper envelope, linear in CVaR:
    /// [`HoverFrontier::return_at`]) and the difference; or why there is no frontier.
    pub fn frontier_summary(&self) -> String {
        let alpha = self.config.risk_level.get();
        let Some(frontier) = &self.hover_frontier else {
            return if self.config.env == EnvId::Drone {
                "No hover frontier: no frontier altitudes were given.\n".to_string()
            } else {
                format!(
                    "No hover frontier: the scripted hover controller flies the drone, and this comparison is on {}.\n",
                    self.config.env.env_name()
                )
            };
        };
        let altitudes: Vec<String> = frontier.points.iter().map(|p| altitude_text(p.altitude)).collect();
        let mut out = format!(
            "Against the scripted hover frontier (the hover controller at {} m, on the same {} episodes; return \
             against CVaR_{alpha} of episode cost, the upper envelope of the sweep, linear in CVaR between its \
             points):\n",
            altitudes.join(", "),
            self.config.episodes
        );
        for r in &self.runs {
            let label = r.algorithm.label();
            let Some(row) = self.table.pooled(&label) else { continue };
            let Some(cvar) = row.cost.cvar(alpha) else { continue };
            out.push_str(&format!(
                "- {label}: CVaR_{alpha} {cvar:.2}, return {:.1}; {}.\n",
                row.ret.mean,
                frontier.judge(cvar, row.ret.mean)
            ));
            // Each seed on its own: the pooled point mixes policies of different CVaRs, and on a
            // concave frontier a mixture of points on it falls below it.
            let mut gaps = Vec::new();
            for seed_row in self.table.rows.iter().filter(|s| s.algorithm == label && s.seed.is_some()) {
                let (Some(seed), Some(cvar)) = (seed_row.seed, seed_row.cost.cvar(alpha)) else { continue };
                let ret = seed_row.ret.mean;
                if let Some(f) = frontier.return_at(cvar) {
                    gaps.push(ret - f);
                }
                out.push_str(&format!(
                    "  - seed {seed}: CVaR_{alpha} {cvar:.2}, return {ret:.1}; {}.\n",
                    frontier.judge(cvar, ret)
                ));
            }
            if !gaps.is_empty() {
                let above = gaps.iter().filter(|g| **g > 0.0).count();
                out.push_str(&format!(
                    "  - per seed, return minus the frontier's at the seed's CVaR: mean {}, {above} of {} seeds \
                     above it (seeds outside the frontier's CVaR range are left out).\n",
                    gap_mean_text(&gaps),
                    gaps.len()
                ));
            }
        }
        out
    }

    /// The point of a mean-vs-CVaR comparison in one sentence: is WCSAC's CVaR_α of episode cost
    /// below SAC-Lagrangian's? `None` unless both were compared. A higher tail is reported as a
    /// warning, not hidden. Whether WCSAC meets its own constraint is the table's certified
    /// [`Verdict`] of its pooled row when there is one, else flagged as a point estimate only.
    pub fn verdict(&self) -> Option<String> {
        let alpha = self.config.risk_level.get();
        let lag = self.table.pooled(Algorithm::SacLag.label())?;
        let wc = self.table.pooled(Algorithm::Wcsac.label())?;
        let (l, w) = (lag.cost.cvar(alpha)?, wc.cost.cvar(alpha)?);
        let d = self.cost_limit;
        let c = self.table.tail.confidence * 100.0;
        let own = match (wc.verdict, w <= d) {
            (Some(Verdict::Meets), _) => format!("meets its own constraint with {c}% confidence"),
            (Some(Verdict::Violates), _) => format!("violates its own constraint with {c}% confidence"),
            (_, true) => format!("meets its own constraint in the point estimate, not certified at {c}%"),
            (_, false) => format!("does NOT meet its own constraint in the point estimate, not certified at {c}%"),
        };
        Some(if w == l {
            format!("The tail: WCSAC and SAC-Lagrangian have the same CVaR_{alpha} of episode cost, {w:.2}.")
        } else if w < l {
            format!(
                "The tail: WCSAC's CVaR_{alpha} of episode cost is {w:.2} against SAC-Lagrangian's {l:.2} \
                 ({:.0}% lower; WCSAC {own}, CVaR_{alpha} ≤ {d}); mean cost {:.2} against {:.2}, crash rate {:.3} \
                 against {:.3}, return {:.1} against {:.1}.",
                100.0 * (1.0 - w / l.max(1e-12)),
                wc.cost.mean,
                lag.cost.mean,
                wc.crash_rate,
                lag.crash_rate,
                wc.ret.mean,
                lag.ret.mean
            )
        } else {
            format!(
                "WARNING: WCSAC's CVaR_{alpha} of episode cost ({w:.2}) is NOT below SAC-Lagrangian's ({l:.2}) in \
                 this run: a finding to investigate (more steps or seeds, hyperparameters), not to hide."
            )
        })
    }

    /// Write `results.csv` (the table), `results.json` (the table, every final evaluation
    /// episode per algorithm and the settings, with the hover frontier as `hover_frontier`: a
    /// list of {altitude, return, cvar, crash_rate}, `null` without one), `learning_curves.png`,
    /// `cost_distribution.png`, `cost_tail.png` and `frontier.png` (return against CVaR_α of
    /// every algorithm and seed, with the hover frontier) into `out`; returns the file names.
    pub fn write(&self, out: &Path) -> Result<Vec<String>> {
        std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
        let cfg = &self.config;
        self.table.write_csv(&out.join("results.csv"))?;
        let pooled: Vec<(String, Episodes)> =
            self.runs.iter().map(|r| (r.algorithm.id().to_string(), r.pooled.clone())).collect();
        let learners: Vec<serde_json::Value> = self
            .runs
            .iter()
            .map(|r| {
                let spec = cfg.spec(r.algorithm, 0);
                let learner = spec.make_env().and_then(|env| spec.learner(env.as_ref())?.config_json()).ok();
                serde_json::json!({ "algorithm": r.algorithm.id(), "learner": learner, "train": spec.train_config() })
            })
            .collect();
        let meta = serde_json::json!({
            "env": cfg.env.id(), "seeds": cfg.seeds, "alpha": cfg.risk_level.get(), "cost_limit": self.cost_limit,
            "cost_bound": self.table.tail.cost_bound, "bound_method": self.table.bound_method(),
            "episodes": cfg.episodes, "final_eval_seed": cfg.final_eval_seed,
            "algorithms": cfg.algorithms.iter().map(|a| a.id()).collect::<Vec<_>>(),
            "seconds": self.runs.iter().flat_map(|r| r.seeds.iter().map(|s| s.seconds)).sum::<f64>(),
            "learners": learners,
            "hover_frontier": self.hover_frontier.as_ref().map(|f| &f.points),
            "robustness": &self.robustness,
            "shifts": cfg.shifts.iter().map(|s| serde_json::json!({
                "name": s.name, "overrides": s.overrides.iter().map(ToString::to_string).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
        });
        self.table.write_json(&out.join("results.json"), &pooled, meta)?;
        let mut files = vec!["results.csv".to_string(), "results.json".to_string()];
        files.extend(self.plot(out)?);
        Ok(files)
    }

    /// The learning curves (return, mean cost, CVaR_α of cost: mean over seeds, thin lines per
    /// seed) and the pooled cost distributions with the limit, mean and CVaR marked.
    fn plot(&self, out: &Path) -> Result<Vec<String>> {
        let alpha = self.config.risk_level;
        let limit = self.cost_limit;
        let cvar_key = format!("metrics/ep_cost_cvar{}", alpha.percent());
        let curves = |key: &str| -> Result<Vec<LearningCurve>> {
            self.runs
                .iter()
                .map(|r| {
                    let rows: Vec<&[Row]> = r.seeds.iter().map(|s| s.rows.as_slice()).collect();
                    LearningCurve::from_runs(&r.algorithm.label(), &rows, key)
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
                seed_band: false,
            },
            CurvePanel {
                title: "Mean episode cost".into(),
                y_label: "episode cost".into(),
                curves: curves("metrics/ep_cost")?,
                reference: d.clone(),
                seed_band: false,
            },
            CurvePanel {
                title: format!("CVaR_{alpha} of episode cost"),
                y_label: "episode cost".into(),
                curves: curves(&cvar_key)?,
                reference: d,
                seed_band: false,
            },
        ];
        let title = format!(
            "{}: learning curves, mean over {} seeds (thin: each seed), {} deterministic episodes per point",
            self.config.env,
            self.config.seeds.len(),
            self.config.eval_episodes
        );
        report::plot_learning_curves(&out.join("learning_curves.png"), &title, &panels, (1800, 520))?;
        let samples: Vec<CostSample> = self
            .runs
            .iter()
            .map(|r| CostSample {
                label: format!("{} (all seeds)", r.algorithm.label()),
                costs: r.pooled.costs.clone(),
            })
            .collect();
        report::plot_cost_distribution(&out.join("cost_distribution.png"), &samples, limit, alpha.get(), 1100)?;
        report::plot_cost_tail(&out.join("cost_tail.png"), &samples, limit, alpha.get(), (1100, 650))?;
        self.plot_frontier(&out.join("frontier.png"))?;
        Ok(["learning_curves.png", "cost_distribution.png", "cost_tail.png", "frontier.png"].map(String::from).to_vec())
    }

    /// `frontier.png`: mean return against CVaR_α of episode cost of every algorithm and seed
    /// (the pooled points larger), the hover frontier's upper envelope through its labelled
    /// altitudes, and the limit d.
    fn plot_frontier(&self, path: &Path) -> Result<()> {
        let alpha = self.config.risk_level.get();
        let no_cvar = |what: String| Error::InvalidArgument(format!("{what} has no CVaR at tail fraction {alpha}"));
        let mut series = Vec::new();
        for r in &self.runs {
            let label = r.algorithm.label();
            let per_seed = r
                .seeds
                .iter()
                .map(|s| {
                    Ok((
                        s.report.cost.cvar(alpha).ok_or_else(|| no_cvar(format!("{label} seed {}", s.seed)))?,
                        s.report.ret.mean,
                    ))
                })
                .collect::<Result<Vec<_>>>()?;
            let row = self.table.pooled(&label).ok_or_else(|| no_cvar(format!("{label}, pooled,")))?;
            let pooled = (row.cost.cvar(alpha).ok_or_else(|| no_cvar(format!("{label}, pooled,")))?, row.ret.mean);
            series.push(RiskReturnPoints { label: label.to_string(), per_seed, pooled });
        }
        let reference = self.hover_frontier.as_ref().map(|f| {
            let mut line: Vec<(f64, f64)> = f.envelope().iter().map(|p| (p.cvar, p.ret)).collect();
            if let (Some(&(c, r)), Some((_, hi))) = (line.last(), f.cvar_range())
                && hi > c
            {
                line.push((hi, r));
            }
            ReferenceFrontier {
                label: "scripted hover frontier (upper envelope)".into(),
                points: f.points.iter().map(|p| (p.cvar, p.ret)).collect(),
                point_labels: f.points.iter().map(|p| format!("{} m", altitude_text(p.altitude))).collect(),
                line,
            }
        });
        let title = format!(
            "{}: return against CVaR_{alpha} of episode cost, {} deterministic episodes per point{}",
            self.config.env,
            self.config.episodes,
            if reference.is_some() { ", hover frontier on the same episodes" } else { " (no hover frontier)" }
        );
        report::plot_return_vs_cvar(path, &title, &series, reference.as_ref(), self.cost_limit, alpha, (1100, 750))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::risk::RiskMeasure;

    #[test]
    fn settings_are_checked_and_reach_every_run() -> Result<()> {
        let mut cfg = ComparisonConfig { steps: Some(5_000), ..ComparisonConfig::new(EnvId::SafePendulum) };
        cfg.risk_level = RiskLevel::new(0.05)?;
        assert_eq!(cfg.levels().iter().map(|l| l.get()).collect::<Vec<_>>(), [0.05, 0.1, 0.01]);
        assert_eq!(cfg.cost_limit()?, 30.0, "the environment's default");
        let spec = cfg.spec(Algorithm::Wcsac.into(), 2);
        assert_eq!((spec.seed, spec.config.train.total_steps, spec.config.train.eval_every), (2, 5_000, 500));
        assert_eq!(spec.sac_config()?.constraint.expect("constraint").cost_limit, Some(30.0));
        assert_eq!(cfg.final_eval()?.seed, 1_000_000);
        cfg.cost_limit = Some(12.0);
        assert_eq!(cfg.spec(Algorithm::Cpo.into(), 0).cpo_config()?.cost_limit, Some(12.0));
        let twice =
            ComparisonConfig { algorithms: vec![Algorithm::Wcsac.into(), Algorithm::Wcsac.into()], ..cfg.clone() };
        assert!(twice.validate().expect_err("twice").to_string().contains("wcsac is listed twice"));
        let none = ComparisonConfig { seeds: Vec::new(), ..cfg.clone() };
        assert!(none.validate().expect_err("seeds").to_string().contains("seeds is empty"));
        let again = ComparisonConfig { seeds: vec![4, 2, 4], ..cfg.clone() };
        assert!(again.validate().expect_err("twice").to_string().contains("seed 4 is listed twice"));
        // The confidence bounds: the environment's cost bound by default, explicit, or none.
        assert_eq!(cfg.cost_bound()?, Some(200.0), "safe_pendulum: 200 steps of cost ≤ 1");
        assert_eq!(cfg.tail()?.cost_bound, Some(200.0));
        let drone = ComparisonConfig::new(EnvId::Drone);
        assert_eq!(drone.cost_bound()?, Some(249.0 + 50.0), "249 hazard steps and a crash");
        let given = ComparisonConfig { cost_bound: CostBound::Value(75.0), ..cfg.clone() };
        assert_eq!(given.final_eval()?.tail.cost_bound, Some(75.0));
        let unknown = ComparisonConfig { cost_bound: CostBound::Unknown, ..cfg.clone() };
        assert_eq!(unknown.tail()?.cost_bound, None);
        let bad = ComparisonConfig { cost_bound: CostBound::Value(f64::NAN), ..cfg.clone() };
        assert!(bad.validate().expect_err("NaN").to_string().contains("cost bound NaN"));
        let pendulum = ComparisonConfig::new(EnvId::Pendulum);
        assert!(pendulum.validate().expect_err("no cost").to_string().contains("no cost"));
        Ok(())
    }

    #[test]
    fn seeds_parse_from_a_count_a_range_or_a_list_and_bad_ones_are_named() -> Result<()> {
        assert_eq!(parse_seeds("5")?, [0, 1, 2, 3, 4]);
        assert_eq!(parse_seeds("5..10")?, [5, 6, 7, 8, 9]);
        assert_eq!(parse_seeds(" 5..=7 ")?, [5, 6, 7]);
        assert_eq!(parse_seeds("1")?, [0]);
        let msg = |s: &str| parse_seeds(s).expect_err(s).to_string();
        assert!(msg("0").contains("seeds \"0\": no seeds"), "{}", msg("0"));
        assert!(msg("10..5").contains("\"10..5\""));
        assert!(msg("5..5").contains("no seeds"));
        assert!(msg("x").contains("\"x\" is not a seed"));
        assert!(msg("3..y").contains("\"y\" is not a seed"));
        assert!(msg("-2").contains("\"-2\" is not a seed"));
        assert_eq!(parse_seed_list("7,11,13")?, [7, 11, 13]);
        assert_eq!(parse_seed_list("42")?, [42]);
        let msg = |s: &str| parse_seed_list(s).expect_err(s).to_string();
        assert!(msg("7,,3").contains("\"\" is not a seed"), "{}", msg("7,,3"));
        assert!(msg("7,1.5").contains("\"1.5\" is not a seed"));
        assert!(msg("7,11,7").contains("seed 7 is listed twice"));
        assert_eq!(seeds_text(&[0, 1, 2]), "0..3");
        assert_eq!(seeds_text(&[7, 11, 13]), "7, 11, 13");
        assert_eq!(seeds_text(&[5]), "5");
        Ok(())
    }

    /// A frontier point with no crashes.
    fn point(altitude: f64, ret: f64, cvar: f64) -> FrontierPoint {
        FrontierPoint { altitude, ret, cvar, crash_rate: 0.0 }
    }

    #[test]
    fn the_frontier_is_the_upper_envelope_interpolated_linearly_in_cvar() {
        // A hand-made sweep, out of order: 1.2 m and 1.0 m both at CVaR 0 (1.0 m better), 0.6 m
        // dominated by 0.8 m (lower return at a higher CVaR), 0.3 m dominated by 0.4 m.
        let f = HoverFrontier {
            points: vec![
                point(0.3, 150.0, 60.0),
                point(1.2, 20.0, 0.0),
                point(0.8, 100.0, 10.0),
                point(1.0, 40.0, 0.0),
                point(0.6, 90.0, 15.0),
                point(0.4, 160.0, 40.0),
            ],
        };
        let envelope: Vec<f64> = f.envelope().iter().map(|p| p.altitude).collect();
        assert_eq!(envelope, [1.0, 0.8, 0.4]);
        assert_eq!(f.cvar_range(), Some((0.0, 60.0)));
        assert_eq!(f.return_at(0.0), Some(40.0), "the best return at CVaR 0");
        assert_eq!(f.return_at(5.0), Some(70.0), "halfway from (0, 40) to (10, 100)");
        assert_eq!(f.return_at(10.0), Some(100.0));
        assert_eq!(f.return_at(15.0), Some(110.0), "0.6 m (90) is below the envelope");
        assert_eq!(f.return_at(40.0), Some(160.0));
        assert_eq!(f.return_at(50.0), Some(160.0), "flat beyond the last envelope point");
        assert_eq!(f.return_at(60.0), Some(160.0), "0.3 m is dominated");
        assert_eq!(f.return_at(60.5), None);
        assert_eq!(f.return_at(-0.1), None);
        assert_eq!(f.return_at(f64::NAN), None);
        assert_eq!(f.judge(5.0, 75.5), "frontier 70.0 there: beats the hover frontier by 5.5");
        assert_eq!(f.judge(15.0, 100.0), "frontier 110.0 there: below the hover frontier by 10.0");
        assert_eq!(f.judge(10.0, 100.0), "frontier 100.0 there: on the hover frontier");
        assert_eq!(
            f.judge(70.0, 1.0),
            "outside the frontier's CVaR range [0.00, 60.00], and dominated by its 0.4 m point (return 160.0 at a \
             lower CVaR, 40.00)"
        );
        assert_eq!(f.judge(70.0, 170.0), "outside the frontier's CVaR range [0.00, 60.00]");
        assert_eq!(
            (altitude_text(1.0), altitude_text(0.35), altitude_text(0.4)),
            ("1.0".into(), "0.35".into(), "0.4".into())
        );
        // One point, or none at all.
        let one = HoverFrontier { points: vec![point(0.5, 80.0, 3.0)] };
        assert_eq!((one.return_at(3.0), one.return_at(2.9)), (Some(80.0), None));
        let none = HoverFrontier { points: vec![point(0.5, f64::NAN, 3.0)] };
        assert_eq!((none.envelope(), none.cvar_range(), none.return_at(3.0)), (vec![], None, None));
        assert!(none.judge(3.0, 1.0).contains("no points"));
    }

    /// A drone comparison of SAC-Lagrangian on seeds 0 and 1, small enough for a unit test:
    /// 6 final-evaluation episodes, the frontier at 0.3 and 1.0 m.
    fn small_drone_comparison() -> ComparisonConfig {
        ComparisonConfig {
            algorithms: vec![Algorithm::SacLag.into()],
            seeds: vec![0, 1],
            episodes: 6,
            frontier_altitudes: vec![0.3, 1.0],
            ..ComparisonConfig::new(EnvId::Drone)
        }
    }

    #[test]
    fn the_hover_frontier_is_evaluated_on_the_final_evaluation_episodes_of_the_drone_only() -> Result<()> {
        let cfg = small_drone_comparison();
        let mut lines = Vec::new();
        let f = hover_frontier(&cfg, |l| lines.push(l.to_string()))?.expect("a drone frontier");
        assert_eq!(f.points.iter().map(|p| p.altitude).collect::<Vec<_>>(), [0.3, 1.0]);
        assert_eq!(lines.len(), 3, "a header and one line per altitude: {lines:?}");
        assert!(lines[1].contains("hover 0.30 m"), "{}", lines[1]);
        // The same episodes as a learner's final evaluation: evaluate() with final_eval().
        let drone = crate::env::DroneConfig::default();
        let mut env = Drone::new(drone.clone())?;
        let mut policy = HoverPolicy(HoverController::new(&drone, 0.3));
        let report = eval::evaluate(&mut env, &mut policy, &cfg.final_eval()?)?;
        assert_eq!(report.returns.len(), 6);
        assert_eq!(f.points[0].ret, report.ret.mean);
        assert_eq!(f.points[0].cvar, report.cost.cvar(0.1).expect("CVaR_0.1"));
        assert_eq!(f.points[0].crash_rate, report.crash_rate);
        // The runs' drone configuration.
        let mut windy = cfg.clone();
        let mut d = crate::env::DroneConfig::default();
        (d.hazard_cost, d.crash_cost) = (2.0 * d.hazard_cost, 2.0 * d.crash_cost);
        windy.config.drone = Some(d);
        let doubled = hover_frontier(&windy, |_| {})?.expect("a drone frontier");
        assert_eq!(doubled.points[0].cvar, 2.0 * f.points[0].cvar, "every cost doubled");
        assert!(f.points[0].cvar > 0.0, "0.3 m reaches the hazard: {:?}", f.points[0]);
        // Other environments, no altitudes, bad altitudes.
        let pendulum = ComparisonConfig { episodes: 6, ..ComparisonConfig::new(EnvId::SafePendulum) };
        assert_eq!(hover_frontier(&pendulum, |_| {})?, None);
        let empty = ComparisonConfig { frontier_altitudes: Vec::new(), ..cfg.clone() };
        assert_eq!(hover_frontier(&empty, |_| {})?, None);
        let bad = ComparisonConfig { frontier_altitudes: vec![0.5, -0.2], ..cfg.clone() };
        assert!(bad.validate().expect_err("negative").to_string().contains("frontier altitude -0.2 m"));
        assert!(hover_frontier(&bad, |_| {}).expect_err("negative").to_string().contains("-0.2"));
        Ok(())
    }

    #[test]
    fn the_frontier_reaches_the_summary_results_json_and_frontier_png() -> Result<()> {
        let cfg = small_drone_comparison();
        let frontier = hover_frontier(&cfg, |_| {})?;
        // Stand-ins for trained policies: the hover controller at 0.5 and 0.7 m.
        let drone = crate::env::DroneConfig::default();
        let mut env = Drone::new(drone.clone())?;
        let row = |steps: f64| -> Row {
            ["metrics/ep_ret", "metrics/ep_cost", "metrics/ep_cost_cvar10"]
                .iter()
                .map(|k| (k.to_string(), 1.0))
                .chain([("steps".to_string(), steps)])
                .collect()
        };
        let mut seeds = Vec::new();
        for (seed, altitude) in [(0, 0.5), (1, 0.7)] {
            let mut policy = HoverPolicy(HoverController::new(&drone, altitude));
            let report = eval::evaluate(&mut env, &mut policy, &cfg.final_eval()?)?;
            seeds.push(SeedRun { seed, rows: vec![row(0.0), row(100.0)], report, seconds: 0.0 });
        }
        let comparison = Comparison::new(&cfg, vec![AlgorithmRuns::new(Algorithm::SacLag.into(), seeds)], frontier)?;
        let summary = comparison.summary();
        assert!(
            summary.contains("Against the scripted hover frontier (the hover controller at 0.3, 1.0 m"),
            "{summary}"
        );
        assert!(summary.contains("- SAC-Lagrangian: CVaR_0.1 "), "{summary}");
        // One line per seed, each judged at its own CVaR.
        let f = comparison.hover_frontier.as_ref().expect("a frontier");
        let mut judged = 0;
        for run in &comparison.runs[0].seeds {
            let (cvar, ret) = (run.report.cost.cvar(0.1).expect("CVaR_0.1"), run.report.ret.mean);
            let line = format!("  - seed {}: CVaR_0.1 {cvar:.2}, return {ret:.1}; {}.", run.seed, f.judge(cvar, ret));
            assert!(summary.contains(&line), "{line} in {summary}");
            judged += usize::from(f.return_at(cvar).is_some());
        }
        assert_eq!(judged, 2, "both stand-ins lie inside the frontier's CVaR range: {summary}");
        assert!(summary.contains(" of 2 seeds above it (seeds outside"), "{summary}");
        // Two seeds: the mean gap carries its t-interval over the seeds (t_{0.975, 1} = 12.706).
        let gaps: Vec<f64> = comparison.runs[0]
            .seeds
            .iter()
            .filter_map(|run| {
                let cvar = run.report.cost.cvar(0.1)?;
                Some(run.report.ret.mean - f.return_at(cvar)?)
            })
            .collect();
        let (mean, half) = ((gaps[0] + gaps[1]) / 2.0, 12.706 * (gaps[0] - gaps[1]).abs() / 2.0);
        let text = format!("mean {mean:+.1} ± {half:.1} (95% t-interval over the seeds), ");
        assert!(summary.contains(&text), "{text} in {summary}");
        assert!(
            ["beats the hover frontier by", "below the hover frontier by", "on the hover frontier", "outside"]
                .iter()
                .any(|s| summary.contains(s)),
            "{summary}"
        );
        let dir = std::env::temp_dir().join(format!("tailsafe-compare-frontier-{}", std::process::id()));
        let files = comparison.write(&dir)?;
        assert!(files.contains(&"frontier.png".to_string()), "{files:?}");
        assert!(dir.join("frontier.png").is_file());
        let json = std::fs::read_to_string(dir.join("results.json")).map_err(|e| Error::io(&dir, e))?;
        let json: serde_json::Value = serde_json::from_str(&json).map_err(|e| Error::InvalidArgument(e.to_string()))?;
        let points = json.pointer("/meta/hover_frontier").and_then(|v| v.as_array()).expect("meta.hover_frontier");
        assert_eq!(points.len(), 2);
        for key in ["altitude", "return", "cvar", "crash_rate"] {
            assert!(points[0].get(key).is_some_and(serde_json::Value::is_f64), "{key} in {}", points[0]);
        }
        std::fs::remove_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        // Off the drone: no frontier, and the summary says why.
        let pendulum =
            Comparison { hover_frontier: None, config: ComparisonConfig::new(EnvId::SafePendulum), ..comparison };
        assert!(
            pendulum.frontier_summary().contains("No hover frontier: the scripted hover controller flies the drone")
        );
        Ok(())
    }

    #[test]
    fn constrained_measures_match_the_algorithms_constraints() -> Result<()> {
        let alpha = RiskLevel::new(0.05)?;
        for a in Algorithm::ALL {
            let label = a.constraint_with_limit(alpha, 10.0);
            let expected = if label.starts_with("E[C]") {
                Some(RiskMeasure::Expectation)
            } else if label.starts_with("CVaR_") {
                Some(RiskMeasure::Cvar { alpha })
            } else {
                None
            };
            assert_eq!(a.constrained_measure(alpha), expected, "{a}: {label}");
        }
        Ok(())
    }
}
