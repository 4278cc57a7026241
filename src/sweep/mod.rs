//! Sweeps: many runs from one file, on every core of a machine or as a SLURM job array, and
//! their analysis over seeds.
//!
//! A sweep file ([`SweepFile`], TOML; unknown keys are errors that name them) gives a base run
//! (environment, algorithm, risk level, cost limit, a run configuration), the values to vary and
//! the seeds:
//!
//! ```toml
//! env = "safe_pendulum"
//! algorithm = "sac_lag"
//! seeds = 3                        # seeds 0, 1, 2; or "5..8", or [7, 11, 13]
//! risk_level = 0.1
//! base_config = "../ci/smoke.toml" # optional: a run configuration file, relative to this file
//!
//! [config.train]                   # the run configuration's sections, over base_config
//! total_steps = 3000
//! checkpoint_every = 1000          # so that an interrupted run resumes from its last checkpoint
//!
//! [final_eval]                     # the final evaluation of every run (as `tailsafe compare`)
//! episodes = 100
//!
//! [vary]                           # every combination of these values is one setting
//! algorithm = ["sac_lag", "wcsac"]
//! cost_limit = [20.0, 30.0]
//! "sac.hidden" = [[32, 32], [64, 64]]   # any key of the run configuration, as a dotted path
//! ```
//!
//! [`Sweep::plan`] expands it into a [`SweepPlan`]: the settings (every combination of the
//! varied values; the axes `env`, `algorithm`, `cost_limit`, `risk_level` first, then the
//! configuration keys in sorted order, the last axis varying fastest) times the seeds (fastest
//! of all). Run `i` of the plan is always the same run, and its folder name is stable and
//! readable: `{env}__{algorithm}__{key=value}…__{seed}` with one `key=value` per varied axis other
//! than the environment and the algorithm (`safe_pendulum__wcsac__cost_limit=20__1`). Every value
//! is checked when the plan is made, each varied key on its own first, so that an unknown key
//! or a bad value is an error naming it (`vary.sac.batch_sise`, `vary.sac.batch_size = 0`).
//! A varied configuration value replaces the configuration's, per-environment overrides
//! (`[config.env.<id>.*]`) included; a varied or given `cost_limit` is the run's explicit limit,
//! which wins over the configuration's (as `tailsafe train --cost-limit`).
//!
//! The output folder holds `sweep.json` (the plan), `runs/{name}/` (ordinary run folders with
//! `run.json`, `progress.csv`, checkpoints and `final_eval.json`), `logs/{name}.log` (each run's
//! output under the process backend) and, after [`analyze`], `analysis/`.
//!
//! ## Idempotent
//! [`run_task`] runs one run of the plan: a run with `final_eval.json` is finished and skipped; a
//! run with a checkpoint resumes from it through the trainer's exact resume
//! ([`crate::train::Trainer::resume`]); anything else starts afresh. An interrupted sweep re-run
//! therefore ends with the same results as an uninterrupted one, bit for bit (the trainer's
//! resume is exact; `time/*` columns of `progress.csv` aside). A run folder whose `run.json`
//! is another run than the plan's (the sweep file changed) is an error naming it, never
//! overwritten.
//!
//! ## Backends
//! - [`Backend::InProcess`]: one run after another in this process (the library's default).
//! - [`Backend::Processes`]: `workers` processes of the `tailsafe` binary at a time, each
//!   `tailsafe sweep --plan OUT/sweep.json --task i --threads t`. A failed run is reported and
//!   the others go on. [`thread_budget`] gives each run t = max(1, cores / workers) threads
//!   unless told otherwise, so that workers × threads ≤ cores: t sets `RAYON_NUM_THREADS` (the
//!   threads of candle's matrix products) and the SAC family's lanes (`sac.threads` = min(t, 2)).
//!   Results do not depend on t (the lanes are bit-identical whatever their number).
//! - SLURM: [`slurm_script`] writes a job-array script whose task `i` runs
//!   `tailsafe sweep --config FILE --task i` on the shared output folder.
//!
//! A comparison ([`crate::compare`]) is a small sweep, one setting per algorithm
//! ([`Setting::of_comparison`]): [`run_comparison`] runs it on any backend (`tailsafe compare
//! --workers N`), with the same results and table as [`crate::compare::run`].

mod analyze;
mod comparison;
mod exec;
mod slurm;

/// The t-interval of a mean over seeds, also at its home [`crate::report::SeedInterval`].
pub use crate::report::SeedInterval;
pub use analyze::{Analysis, SettingSummary, analyze};
pub use comparison::run_comparison;
pub use exec::{Backend, RunOutcome, SweepOutcome, TaskOutcome, execute, run_task, thread_budget};
pub use slurm::{SlurmConfig, slurm_script};

use crate::compare::{ComparisonConfig, CostBound, parse_seeds};
use crate::config::{RunConfig, merge, resolve_table};
use crate::env::EnvId;
use crate::eval::EvalConfig;
use crate::risk::RiskLevel;
use crate::run::{Algorithm, Method, RunSpec};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The file name of a sweep's plan in its output folder.
pub const PLAN_FILE: &str = "sweep.json";

/// A sweep file, as written (see the [module documentation](self)).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// The sweep's name (default: the file's stem); the default output folder is `runs/{name}`.
    #[serde(default)]
    pub name: Option<String>,
    /// The output folder, relative to the working directory (default: `runs/{name}`).
    #[serde(default)]
    pub out: Option<PathBuf>,
    /// The environment of every run (unless `env` is varied).
    pub env: EnvId,
    /// The algorithm of every run (unless `algorithm` is varied).
    pub algorithm: Algorithm,
    /// The training seeds of every setting: a count K (seeds 0..K), a range `"A..B"` or
    /// `"A..=B"`, or a list `[7, 11, 13]`.
    pub seeds: toml::Value,
    /// The tail fraction α of the CVaR constraints and of the tables (default 0.1).
    #[serde(default = "default_risk_level")]
    pub risk_level: RiskLevel,
    /// The episode-cost limit d (default: the configuration's, else the environment's).
    #[serde(default)]
    pub cost_limit: Option<f64>,
    /// A run configuration file (as `tailsafe train --config`), relative to the sweep file.
    #[serde(default)]
    pub base_config: Option<PathBuf>,
    /// Run-configuration sections (`[config.sac]`, `[config.train]`, `[config.env.drone.sac]`,
    /// …), merged over `base_config`.
    #[serde(default)]
    pub config: toml::Table,
    /// The final evaluation of every run.
    #[serde(default)]
    pub final_eval: FinalEvalConfig,
    /// The values to vary: `env`, `algorithm`, `cost_limit`, `risk_level`, or any key of the run
    /// configuration as a dotted path (`"sac.actor_lr"`, or a `[vary.sac]` table); each a list.
    #[serde(default)]
    pub vary: toml::Table,
    /// Resources of the SLURM job array (flags of `tailsafe sweep --slurm` override them).
    #[serde(default)]
    pub slurm: SlurmConfig,
}

fn default_risk_level() -> RiskLevel {
    RiskLevel::TENTH
}

/// The final evaluation of every run of a sweep: deterministic episodes from one seed, the same
/// for every run (as [`ComparisonConfig::final_eval`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FinalEvalConfig {
    /// Episodes per final policy (default 500, as `tailsafe compare`).
    pub episodes: usize,
    /// Seed of the first episode (episode i uses seed + i; default 1 000 000).
    pub seed: u64,
    /// The a-priori bound on the episode cost behind the confidence bounds: `env`, `none` or a
    /// number (see [`CostBound`]; default `env`).
    pub cost_bound: String,
}

impl Default for FinalEvalConfig {
    fn default() -> Self {
        Self { episodes: 500, seed: 1_000_000, cost_bound: "env".into() }
    }
}

/// A sweep file read and resolved: its [`SweepFile`], where it is (for `base_config`) and its name.
#[derive(Clone, Debug)]
pub struct Sweep {
    /// The file's contents.
    pub file: SweepFile,
    /// The sweep's name.
    pub name: String,
    /// The folder of the sweep file (`base_config` is relative to it).
    pub dir: PathBuf,
}

/// One setting of a sweep: everything of a run but its seed, with the seeds that run it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Setting {
    /// The setting's name: its runs' folder name without the seed.
    pub label: String,
    /// The environment.
    pub env: EnvId,
    /// The algorithm.
    pub algorithm: Algorithm,
    /// Whether it runs behind the safety layer (absent in plans written before it existed: off).
    #[serde(default)]
    pub safety_layer: bool,
    /// The tail fraction α.
    pub risk_level: RiskLevel,
    /// The explicit cost limit (`None`: the configuration's, else the environment's).
    pub cost_limit: Option<f64>,
    /// The safety margin m (trains against d − m; absent in plans written before it existed: 0).
    #[serde(default)]
    pub cost_margin: f64,
    /// The varied values of this setting, as (key, value) text, in axis order.
    pub varied: Vec<(String, String)>,
    /// The training seeds.
    pub seeds: Vec<u64>,
    /// Final evaluation episodes per run.
    pub episodes: usize,
    /// Seed of the first final-evaluation episode.
    pub final_eval_seed: u64,
    /// The a-priori cost bound of the confidence bounds (`None`: bootstrap bounds).
    pub cost_bound: Option<f64>,
    /// Steps between learning-curve evaluations (`None`: a tenth of the steps).
    pub eval_every: Option<u64>,
    /// Episodes per learning-curve evaluation.
    pub eval_episodes: usize,
    /// The run configuration.
    pub config: RunConfig,
}

impl Setting {
    /// The algorithm, behind the safety layer or not.
    pub fn method(&self) -> Method {
        Method { algorithm: self.algorithm, safety_layer: self.safety_layer }
    }

    /// This setting as a one-algorithm comparison: the runs, the final evaluation and the table
    /// of [`crate::compare`] come from it.
    pub fn comparison(&self) -> ComparisonConfig {
        ComparisonConfig {
            algorithms: vec![self.method()],
            seeds: self.seeds.clone(),
            steps: None,
            risk_level: self.risk_level,
            cost_limit: self.cost_limit,
            cost_margin: self.cost_margin,
            episodes: self.episodes,
            final_eval_seed: self.final_eval_seed,
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
            config: self.config.clone(),
            cost_bound: self.cost_bound.map_or(CostBound::Unknown, CostBound::Value),
            frontier_altitudes: Vec::new(),
            ..ComparisonConfig::new(self.env)
        }
    }

    /// The settings of a comparison: one per algorithm, each with every seed, labelled
    /// `{env}__{algorithm}` (so that the runs keep their `{env}__{algorithm}__{seed}` folders).
    pub fn of_comparison(cfg: &ComparisonConfig) -> Result<Vec<Setting>> {
        let mut config = cfg.config.clone();
        if let Some(steps) = cfg.steps {
            config.train.total_steps = steps;
        }
        let cost_bound = cfg.cost_bound()?;
        Ok(cfg
            .algorithms
            .iter()
            .map(|&method| Setting {
                label: format!("{}__{}", cfg.env, method),
                env: cfg.env,
                algorithm: method.algorithm,
                safety_layer: method.safety_layer,
                risk_level: cfg.risk_level,
                cost_limit: cfg.cost_limit,
                cost_margin: cfg.cost_margin,
                varied: Vec::new(),
                seeds: cfg.seeds.clone(),
                episodes: cfg.episodes,
                final_eval_seed: cfg.final_eval_seed,
                cost_bound,
                eval_every: cfg.eval_every,
                eval_episodes: cfg.eval_episodes,
                config: config.clone(),
            })
            .collect())
    }
}

/// One run of a plan: a setting and a seed, and its folder name.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannedRun {
    /// The run folder's name under `runs/`.
    pub name: String,
    /// The index of its setting in [`SweepPlan::settings`].
    pub setting: usize,
    /// The training seed.
    pub seed: u64,
}

/// A sweep expanded: its settings and its runs, in a fixed order (run `i` is the same run every
/// time the same file is expanded). Written to `OUT/sweep.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepPlan {
    /// The sweep's name.
    pub name: String,
    /// The settings, in order.
    pub settings: Vec<Setting>,
    /// The runs: every setting's seeds, setting by setting.
    pub runs: Vec<PlannedRun>,
}

impl SweepPlan {
    /// The plan of `settings`: each setting's seeds in order, named `{label}__{seed}`.
    pub fn new(name: &str, settings: Vec<Setting>) -> Result<Self> {
        let mut runs = Vec::new();
        for (k, s) in settings.iter().enumerate() {
            for &seed in &s.seeds {
                runs.push(PlannedRun { name: format!("{}__{seed}", s.label), setting: k, seed });
            }
        }
        for (i, r) in runs.iter().enumerate() {
            if runs[..i].iter().any(|o| o.name == r.name) {
                return Err(Error::InvalidConfig(format!("two runs of the sweep are both named {}", r.name)));
            }
        }
        if runs.is_empty() {
            return Err(Error::InvalidConfig("the sweep has no runs".into()));
        }
        Ok(Self { name: name.to_string(), settings, runs })
    }

    /// The run `index`, its spec and its final evaluation; an index past the end is an error
    /// naming it and the number of runs.
    pub fn run(&self, index: usize) -> Result<(&PlannedRun, RunSpec, EvalConfig)> {
        let run = self.runs.get(index).ok_or_else(|| {
            Error::InvalidArgument(format!(
                "task {index} is out of range: the sweep has {} runs (tasks 0 to {})",
                self.runs.len(),
                self.runs.len().saturating_sub(1)
            ))
        })?;
        let setting = self.settings.get(run.setting).ok_or_else(|| {
            Error::InvalidConfig(format!("run {} names setting {}, which the plan lacks", run.name, run.setting))
        })?;
        let cmp = setting.comparison();
        Ok((run, cmp.spec(setting.method(), run.seed), cmp.final_eval()?))
    }

    /// The folder of `run` under the output folder `out`.
    pub fn run_dir(out: &Path, run: &PlannedRun) -> PathBuf {
        out.join("runs").join(&run.name)
    }

    /// Write the plan to `out/sweep.json` (atomically); returns the path.
    pub fn write(&self, out: &Path) -> Result<PathBuf> {
        std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
        let path = out.join(PLAN_FILE);
        crate::checkpoint::write_atomic(&path, &serde_json::to_vec_pretty(self)?)?;
        Ok(path)
    }

    /// Read a plan written by [`SweepPlan::write`].
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        serde_json::from_slice(&bytes).map_err(|e| Error::InvalidConfig(format!("{}: {e}", path.display())))
    }
}

/// What a varied axis sets.
#[derive(Clone, Debug, PartialEq)]
enum AxisKind {
    Env,
    Algorithm,
    CostLimit,
    RiskLevel,
    /// A key of the run configuration, as its path of table names.
    Config(Vec<String>),
}

/// One varied key and its values.
#[derive(Clone, Debug)]
struct Axis {
    key: String,
    kind: AxisKind,
    values: Vec<toml::Value>,
}

/// Every (dotted path, list) leaf of the `[vary]` table: a list is a leaf, a table is walked.
fn leaves(prefix: &str, table: &toml::Table, out: &mut Vec<(String, Vec<toml::Value>)>) -> Result<()> {
    for (key, value) in table {
        let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        match value {
            toml::Value::Array(values) => out.push((path, values.clone())),
            toml::Value::Table(t) => leaves(&path, t, out)?,
            other => {
                return Err(Error::InvalidConfig(format!(
                    "vary.{path} = {other}: give the values to vary as a list, such as [{other}]"
                )));
            }
        }
    }
    Ok(())
}

/// The axes of `[vary]`, in their fixed order (see the module documentation).
fn axes(vary: &toml::Table) -> Result<Vec<Axis>> {
    let mut found = Vec::new();
    leaves("", vary, &mut found)?;
    let mut special = Vec::new();
    let mut config = Vec::new();
    for (key, values) in found {
        if values.is_empty() {
            return Err(Error::InvalidConfig(format!("vary.{key} is empty: give at least one value")));
        }
        for (i, v) in values.iter().enumerate() {
            if values[..i].contains(v) {
                return Err(Error::InvalidConfig(format!("vary.{key} lists {v} twice")));
            }
        }
        let kind = match key.as_str() {
            "env" => AxisKind::Env,
            "algorithm" => AxisKind::Algorithm,
            "cost_limit" => AxisKind::CostLimit,
            "risk_level" => AxisKind::RiskLevel,
            "seed" | "seeds" => {
                return Err(Error::InvalidConfig(format!(
                    "vary.{key}: the seeds are the sweep's own `seeds` key, not a varied value"
                )));
            }
            k if k.starts_with("env.") => {
                return Err(Error::InvalidConfig(format!(
                    "vary.{key}: per-environment overrides are not varied; vary `env`, and put overrides in \
                     [config.env.<id>]"
                )));
            }
            k => AxisKind::Config(k.split('.').map(str::to_string).collect()),
        };
        let axis = Axis { key, kind, values };
        if matches!(axis.kind, AxisKind::Config(_)) { config.push(axis) } else { special.push(axis) }
    }
    for (i, a) in config.iter().enumerate() {
        if config[..i].iter().any(|b| b.key == a.key) {
            return Err(Error::InvalidConfig(format!("vary.{} is given twice", a.key)));
        }
    }
    let rank = |k: &AxisKind| match k {
        AxisKind::Env => 0,
        AxisKind::Algorithm => 1,
        AxisKind::CostLimit => 2,
        AxisKind::RiskLevel => 3,
        AxisKind::Config(_) => 4,
    };
    special.sort_by_key(|a| rank(&a.kind));
    config.sort_by(|a, b| a.key.cmp(&b.key));
    special.extend(config);
    Ok(special)
}

/// The run configuration of an environment with some varied values set (in [`Sweep::plan`]).
type ConfigOf<'a> = dyn Fn(EnvId, &[(&Axis, &toml::Value)]) -> Result<RunConfig> + 'a;

/// Set `path` of `table` to `value`, creating the tables on the way; a non-table on the way is
/// an error naming the key.
fn set_path(table: &mut toml::Table, key: &str, path: &[String], value: toml::Value) -> Result<()> {
    let Some((last, parents)) = path.split_last() else {
        return Err(Error::InvalidConfig(format!("vary.{key}: an empty key")));
    };
    let mut t = table;
    for p in parents {
        let entry = t.entry(p.clone()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = match entry {
            toml::Value::Table(inner) => inner,
            other => {
                return Err(Error::InvalidConfig(format!(
                    "vary.{key}: `{p}` is {other} in the run configuration, not a section"
                )));
            }
        };
    }
    t.insert(last.clone(), value);
    Ok(())
}

/// A number of a varied axis (a TOML float or integer).
fn number(key: &str, v: &toml::Value) -> Result<f64> {
    match v {
        toml::Value::Float(x) => Ok(*x),
        toml::Value::Integer(i) => Ok(*i as f64),
        other => Err(Error::InvalidConfig(format!("vary.{key} = {other}: not a number"))),
    }
}

/// A varied value as text for a folder name: numbers as Rust prints them (`10`, `0.05`), strings
/// as they are, lists joined by `-`; characters other than letters, digits and `._=+-` become
/// `_`, and a value longer than 48 characters is cut to 32 and a hash of the whole.
fn value_text(v: &toml::Value) -> String {
    let raw = match v {
        toml::Value::Float(x) => format!("{x}"),
        toml::Value::Integer(i) => format!("{i}"),
        toml::Value::String(s) => s.clone(),
        toml::Value::Boolean(b) => format!("{b}"),
        toml::Value::Array(a) => a.iter().map(value_text).collect::<Vec<_>>().join("-"),
        other => other.to_string(),
    };
    let clean: String =
        raw.chars().map(|c| if c.is_ascii_alphanumeric() || "._=+-".contains(c) { c } else { '_' }).collect();
    if clean.chars().count() > 48 {
        let head: String = clean.chars().take(32).collect();
        format!("{head}~{:016x}", crate::checkpoint::fnv1a64(raw.as_bytes()))
    } else {
        clean
    }
}

/// The seeds of the `seeds` key.
fn seeds_of(v: &toml::Value) -> Result<Vec<u64>> {
    let bad = |why: String| Error::InvalidConfig(format!("seeds = {v}: {why}"));
    let seeds = match v {
        toml::Value::Integer(k) if *k >= 1 => (0..*k as u64).collect(),
        toml::Value::Integer(_) => return Err(bad("give at least one seed".into())),
        toml::Value::String(s) => parse_seeds(s).map_err(|e| bad(e.to_string()))?,
        toml::Value::Array(list) => {
            let mut seeds: Vec<u64> = Vec::new();
            for s in list {
                let seed = s
                    .as_integer()
                    .and_then(|i| u64::try_from(i).ok())
                    .ok_or_else(|| bad(format!("{s} is not a seed (an integer ≥ 0)")))?;
                if seeds.contains(&seed) {
                    return Err(bad(format!("seed {seed} is listed twice")));
                }
                seeds.push(seed);
            }
            if seeds.is_empty() {
                return Err(bad("give at least one seed".into()));
            }
            seeds
        }
        _ => return Err(bad("give a count, a range \"A..B\" or a list of seeds".into())),
    };
    Ok(seeds)
}

impl Sweep {
    /// Parse the sweep file `text`; `dir` is its folder and `default_name` its stem.
    pub fn from_toml_str(text: &str, dir: &Path, default_name: &str) -> Result<Self> {
        let file: SweepFile = toml::from_str(text).map_err(|e| Error::InvalidConfig(e.to_string()))?;
        let name = file.name.clone().unwrap_or_else(|| default_name.to_string());
        if name.is_empty() || name.contains(['/', '\\', '\n']) {
            return Err(Error::InvalidConfig(format!("name = {name:?}: give a name without slashes")));
        }
        Ok(Self { file, name, dir: dir.to_path_buf() })
    }

    /// Read and parse a sweep file; errors name the file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let dir = path.parent().map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        let stem = path.file_stem().map_or_else(|| "sweep".to_string(), |s| s.to_string_lossy().to_string());
        Self::from_toml_str(&text, &dir, &stem).map_err(|e| Error::InvalidConfig(format!("{}: {e}", path.display())))
    }

    /// The output folder: `out` of the file, else `runs/{name}`.
    pub fn out_dir(&self) -> PathBuf {
        self.file.out.clone().unwrap_or_else(|| Path::new("runs").join(&self.name))
    }

    /// The base run configuration as a table: `base_config` (if any) with `[config]` merged over it.
    fn base_table(&self) -> Result<toml::Table> {
        let mut base = match &self.file.base_config {
            Some(rel) => {
                let path = self.dir.join(rel);
                let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
                toml::from_str(&text).map_err(|e| Error::InvalidConfig(format!("{}: {e}", path.display())))?
            }
            None => toml::Table::new(),
        };
        merge(&mut base, self.file.config.clone());
        Ok(base)
    }

    /// Expand the sweep into its plan (see the module documentation); every key and value is
    /// checked, and errors name the key and value.
    pub fn plan(&self) -> Result<SweepPlan> {
        let f = &self.file;
        let seeds = seeds_of(&f.seeds)?;
        let axes = axes(&f.vary)?;
        let base = self.base_table()?;
        let config_of = |env: EnvId, sets: &[(&Axis, &toml::Value)]| -> Result<RunConfig> {
            let mut table = resolve_table(base.clone(), Some(env))?;
            for (axis, value) in sets {
                if let AxisKind::Config(path) = &axis.kind {
                    set_path(&mut table, &axis.key, path, (*value).clone())?;
                }
            }
            RunConfig::from_table(table)
        };
        let context = |what: String| move |e: Error| Error::InvalidConfig(format!("{what}: {e}"));
        config_of(f.env, &[]).map_err(context(match &f.base_config {
            Some(p) => format!("base_config {} with [config]", p.display()),
            None => "[config]".into(),
        }))?;
        // Each configuration key and value on its own first, so that the error names it.
        for axis in axes.iter().filter(|a| matches!(a.kind, AxisKind::Config(_))) {
            for v in &axis.values {
                config_of(f.env, &[(axis, v)]).map_err(context(format!("vary.{} = {v}", axis.key)))?;
            }
        }
        let final_cost_bound: CostBound = f
            .final_eval
            .cost_bound
            .parse()
            .map_err(|e: Error| Error::InvalidConfig(format!("final_eval.cost_bound: {e}")))?;
        let mut settings = Vec::new();
        let mut pick = vec![0usize; axes.len()];
        loop {
            let sets: Vec<(&Axis, &toml::Value)> = axes.iter().zip(&pick).map(|(a, &i)| (a, &a.values[i])).collect();
            settings.push(self.setting(&sets, &seeds, final_cost_bound, &config_of)?);
            // The last axis fastest.
            let mut k = axes.len();
            loop {
                if k == 0 {
                    return SweepPlan::new(&self.name, settings);
                }
                k -= 1;
                pick[k] += 1;
                if pick[k] < axes[k].values.len() {
                    break;
                }
                pick[k] = 0;
            }
        }
    }

    /// The setting of one combination of varied values.
    fn setting(
        &self,
        sets: &[(&Axis, &toml::Value)],
        seeds: &[u64],
        cost_bound: CostBound,
        config_of: &ConfigOf<'_>,
    ) -> Result<Setting> {
        let f = &self.file;
        let (mut env, mut algorithm, mut risk_level, mut cost_limit) = (f.env, f.algorithm, f.risk_level, f.cost_limit);
        let mut varied = Vec::new();
        for (axis, value) in sets {
            let bad = |e: Error| Error::InvalidConfig(format!("vary.{} = {value}: {e}", axis.key));
            let as_str = || value.as_str().ok_or_else(|| bad(Error::InvalidArgument("not a name".into())));
            match axis.kind {
                AxisKind::Env => env = as_str()?.parse().map_err(bad)?,
                AxisKind::Algorithm => algorithm = as_str()?.parse().map_err(bad)?,
                AxisKind::CostLimit => {
                    let d = number(&axis.key, value)?;
                    if !(d.is_finite() && d >= 0.0) {
                        return Err(bad(Error::InvalidArgument("a cost limit must be finite and ≥ 0".into())));
                    }
                    cost_limit = Some(d);
                }
                AxisKind::RiskLevel => {
                    risk_level = RiskLevel::new(number(&axis.key, value)?).map_err(|e| bad(e.into()))?
                }
                AxisKind::Config(_) => {}
            }
            if !matches!(axis.kind, AxisKind::Env | AxisKind::Algorithm) {
                varied.push((axis.key.clone(), value_text(value)));
            }
        }
        let mut label = format!("{env}__{algorithm}");
        for (k, v) in &varied {
            label.push_str(&format!("__{k}={v}"));
        }
        let in_setting = |e: Error| Error::InvalidConfig(format!("setting {label}: {e}"));
        let config = config_of(env, sets).map_err(in_setting)?;
        let cost_bound = match cost_bound {
            CostBound::Environment => Some(crate::compare::a_priori_cost_bound(env, &config)),
            CostBound::Value(b) => Some(b),
            CostBound::Unknown => None,
        };
        let setting = Setting {
            label: label.clone(),
            env,
            algorithm,
            safety_layer: false,
            risk_level,
            cost_limit,
            cost_margin: 0.0,
            varied,
            seeds: seeds.to_vec(),
            episodes: f.final_eval.episodes,
            final_eval_seed: f.final_eval.seed,
            cost_bound,
            eval_every: Some(config.train.eval_every).filter(|&e| e > 0),
            eval_episodes: config.train.eval.episodes,
            config,
        };
        // The whole run: the comparison's checks, then the learner of its first seed.
        let cmp = setting.comparison();
        cmp.validate().map_err(in_setting)?;
        let spec = cmp.spec(algorithm.into(), seeds[0]);
        spec.train_config().validate().map_err(in_setting)?;
        let probe = spec.make_env().map_err(in_setting)?;
        spec.learner(probe.as_ref()).map_err(in_setting)?;
        Ok(setting)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"
env = "safe_pendulum"
algorithm = "sac_lag"
seeds = 2
[config.sac]
hidden = [8]
[config.train]
total_steps = 600
eval_every = 300
[final_eval]
episodes = 5
[vary]
algorithm = ["sac_lag", "wcsac"]
cost_limit = [20.0, 30]
"sac.actor_lr" = [0.001, 0.0003]
"#;

    fn plan(text: &str) -> Result<SweepPlan> {
        Sweep::from_toml_str(text, Path::new("."), "test")?.plan()
    }

    fn err(text: &str) -> String {
        plan(text).expect_err("an error").to_string()
    }

    #[test]
    fn a_sweep_expands_to_stable_named_runs_in_axis_order() -> Result<()> {
        let p = plan(BASE)?;
        assert_eq!((p.settings.len(), p.runs.len()), (8, 16));
        let names: Vec<&str> = p.runs.iter().map(|r| r.name.as_str()).collect();
        // Values in the order they are listed; the last axis fastest, the seeds fastest of all.
        assert_eq!(names[0], "safe_pendulum__sac_lag__cost_limit=20__sac.actor_lr=0.001__0");
        assert_eq!(names[1], "safe_pendulum__sac_lag__cost_limit=20__sac.actor_lr=0.001__1");
        assert_eq!(names[2], "safe_pendulum__sac_lag__cost_limit=20__sac.actor_lr=0.0003__0");
        assert_eq!(names[15], "safe_pendulum__wcsac__cost_limit=30__sac.actor_lr=0.0003__1");
        // The same file expands to the same plan; the values reach the runs.
        assert_eq!(plan(BASE)?, p);
        let (run, spec, final_eval) = p.run(5)?;
        assert_eq!(run.name, "safe_pendulum__sac_lag__cost_limit=30__sac.actor_lr=0.001__1");
        assert_eq!((spec.seed, spec.cost_limit, spec.config.sac.actor_lr), (1, Some(30.0), 0.001));
        assert_eq!((spec.config.train.total_steps, final_eval.episodes, final_eval.seed), (600, 5, 1_000_000));
        assert_eq!(spec.sac_config()?.constraint.and_then(|c| c.cost_limit), Some(30.0));
        assert!(p.run(16).expect_err("past the end").to_string().contains("task 16 is out of range"));
        // A table under [vary] is the same as a dotted key; seeds as a range or a list.
        let nested = BASE.replace("\"sac.actor_lr\" = [0.001, 0.0003]", "sac = { actor_lr = [0.001, 0.0003] }");
        assert_eq!(plan(&nested)?.runs, p.runs);
        let listed = plan(&BASE.replace("seeds = 2", "seeds = [7, 3]"))?;
        assert_eq!(listed.runs[1].name, "safe_pendulum__sac_lag__cost_limit=20__sac.actor_lr=0.001__3");
        assert_eq!(plan(&BASE.replace("seeds = 2", "seeds = \"4..6\""))?.settings[0].seeds, [4, 5]);
        // No [vary]: one setting.
        let single =
            plan("env = \"safe_pendulum\"\nalgorithm = \"ppo_lag\"\nseeds = 1\n[config.on_policy]\nhidden = [8]")?;
        assert_eq!(single.runs.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(), ["safe_pendulum__ppo_lag__0"]);
        Ok(())
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors_naming_them() {
        let e = err(&format!("sedes = 3\n{BASE}"));
        assert!(e.contains("sedes"), "{e}");
        let e = err(&BASE.replace("\"sac.actor_lr\"", "\"sac.actor_lrr\""));
        assert!(e.contains("vary.sac.actor_lrr") && e.contains("actor_lrr"), "{e}");
        let e = err(&BASE.replace("\"sac.actor_lr\" = [0.001, 0.0003]", "\"sac.batch_size\" = [64, 0]"));
        assert!(e.contains("vary.sac.batch_size = 0") && e.contains("batch_size = 0"), "{e}");
        let e = err(&BASE.replace("[\"sac_lag\", \"wcsac\"]", "[\"sac_lag\", \"wcsacc\"]"));
        assert!(e.contains("vary.algorithm = \"wcsacc\""), "{e}");
        let e = err(&BASE.replace("[20.0, 30]", "[20.0, -1.0]"));
        assert!(e.contains("vary.cost_limit = -1"), "{e}");
        let e = err(&BASE.replace("[20.0, 30]", "25.0"));
        assert!(e.contains("vary.cost_limit = 25.0: give the values to vary as a list"), "{e}");
        let e = err(&BASE.replace("seeds = 2", "seeds = [1, 1]"));
        assert!(e.contains("seed 1 is listed twice"), "{e}");
        let e = err(&BASE.replace("seeds = 2", "seeds = 0"));
        assert!(e.contains("seeds = 0"), "{e}");
        let e = err(&format!("{BASE}risk_level = [0.1, 1.5]"));
        assert!(e.contains("vary.risk_level = 1.5"), "{e}");
        let e = err(&format!("{BASE}seed = [1, 2]"));
        assert!(e.contains("vary.seed"), "{e}");
        let e = err(&BASE.replace("[config.train]", "[config.trian]"));
        assert!(e.contains("trian"), "{e}");
        let e = err(&BASE.replace("[final_eval]", "[final_eval]\nepisodez = 3"));
        assert!(e.contains("episodez"), "{e}");
        // A setting that cannot run: the pendulum has no cost for SAC-Lagrangian's limit.
        let e = err(&format!("{}env = [\"pendulum\"]", BASE.replace("cost_limit = [20.0, 30]", "")));
        assert!(e.contains("setting pendulum__sac_lag__sac.actor_lr=0.001") && e.contains("no cost"), "{e}");
    }

    #[test]
    fn folder_names_are_clean_and_bounded() {
        assert_eq!(value_text(&toml::Value::Float(10.0)), "10");
        assert_eq!(value_text(&toml::Value::Float(0.05)), "0.05");
        let hidden = toml::Value::Array(vec![toml::Value::Integer(64), toml::Value::Integer(64)]);
        assert_eq!(value_text(&hidden), "64-64");
        assert_eq!(value_text(&toml::Value::String("a b/c".into())), "a_b_c");
        let long = value_text(&toml::Value::String("x".repeat(100)));
        assert_eq!(long.len(), 32 + 1 + 16, "{long}");
        assert_ne!(long, value_text(&toml::Value::String("x".repeat(101))), "the hash tells them apart");
    }
}
