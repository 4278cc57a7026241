//! The `tailsafe` command line: train, evaluate and compare safe-RL agents.
//!
//! ```text
//! tailsafe train --algo wcsac --env drone --risk-level 0.1 --steps 60000 --out runs
//! tailsafe eval --run runs/drone__wcsac__0 --episodes 500 [--cost-bound env|none|B]
//! tailsafe compare --env drone --algos sac_lag,wcsac --seeds 3 --out runs/compare
//! tailsafe compare --seeds 3..6 …    or    tailsafe compare --seed-list 7,11,13 …
//! tailsafe compare … --workers 2                       (the runs on two processes at once)
//! tailsafe sweep --config configs/sweeps/safe_pendulum_limits.toml --workers 2
//! tailsafe sweep --config FILE --slurm --partition short --time 01:00:00   (writes OUT/sweep.slurm)
//! tailsafe sweep --config FILE --task 3                (run 3 only: what each SLURM array task does)
//! tailsafe analyze runs/safe_pendulum_limits           (one table row per setting, plots)
//! ```
//!
//! `sweep` runs every run of a sweep file (see `tailsafe::sweep`): finished runs are skipped,
//! unfinished ones resume from their last checkpoint, a failed run is reported and the others
//! go on (the command then fails, naming the failed runs). With `--workers N` each run is a
//! process of this binary with a thread budget of `--threads`, by default max(1, cores / N), so
//! that workers × threads ≤ cores.
//!
//! `train` checks every flag and builds the new run (its configuration, environment and
//! learner) in a folder beside the run folder, and only then moves it into place: a rejected
//! flag leaves no folder behind, and `--force` replaces the old run only once the new one
//! starts (never a run that another trainer holds: the folder is locked, and the error names
//! the holder's pid; a `--force` killed between its two renames is undone at the next start,
//! and the staging folders of killed runs are removed). `--resume` takes the run's own configuration from its `run.json`, so
//! `--config`, `--threads`, `--envs`, `--env-threads` and `--checkpoint-every` other than the
//! run's are refused there, as are a `--risk-level` or `--cost-limit` other than the run's.
//!
//! `eval` writes its report to `--out`, or else to `eval_{episodes}.json` in the run folder
//! (`eval_{episodes}-2.json`, … when that exists: an earlier report is never overwritten).
//!
//! `eval` and `compare` report one-sided 95% confidence bounds next to the mean, the CVaRs and
//! P(C > d) of the episode cost; with `--cost-bound env` (the default) the bounds on the mean and
//! CVaR are distribution-free (betting bounds, for costs in [0, the environment's largest episode cost]),
//! with `none` approximate (bootstrap). See `tailsafe::risk::bounds`.

use clap::{Args, Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use tailsafe::compare::{CompareArgs, CostBound, a_priori_cost_bound};
use tailsafe::config::{EnvOverride, RunConfig};
use tailsafe::env::EnvId;
use tailsafe::eval::{EvalConfig, evaluate};
use tailsafe::risk::{RiskLevel, TailStatsConfig};
use tailsafe::run::{Method, RunSpec};
use tailsafe::sweep::{
    Backend, SlurmConfig, Sweep, SweepPlan, TaskOutcome, execute, run_task, slurm_script, thread_budget,
};
use tailsafe::train::{RunLock, Trainer};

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
    /// Run every run of a sweep file (settings × seeds) on local processes, write a SLURM job
    /// array for it, or run one of its runs (`--task`); re-running skips finished runs and
    /// resumes unfinished ones.
    Sweep(SweepArgs),
    /// Aggregate a sweep's (or a comparison's) finished runs: one row per setting with
    /// intervals over seeds (analysis.md/csv/json, PNG plots).
    Analyze(AnalyzeArgs),
}

#[derive(Args, Debug)]
struct SweepArgs {
    /// The sweep file (TOML: base run, [vary], seeds; see `tailsafe::sweep`).
    #[arg(long, required_unless_present = "plan", conflicts_with = "plan")]
    config: Option<PathBuf>,
    /// A plan written by a sweep or a comparison (OUT/sweep.json) instead of a sweep file: the
    /// output folder is the plan's folder.
    #[arg(long)]
    plan: Option<PathBuf>,
    /// Output folder [default: the sweep file's `out`, else runs/{name}].
    #[arg(long, conflicts_with = "plan")]
    out: Option<PathBuf>,
    /// Runs at a time, each its own process.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// Threads per run [default: max(1, cores / workers); with --task, $SLURM_CPUS_PER_TASK if
    /// set]: RAYON_NUM_THREADS of the run and the SAC family's lanes (min(threads, 2)).
    #[arg(long)]
    threads: Option<usize>,
    /// Run only run I of the sweep, in this process (what each SLURM array task does; default:
    /// $SLURM_ARRAY_TASK_ID when it is set).
    #[arg(long, value_name = "I")]
    task: Option<usize>,
    /// List the runs (index and folder name) and stop.
    #[arg(long)]
    list: bool,
    /// Write a SLURM job-array script (OUT/sweep.slurm, one array task per run) instead of running.
    #[arg(long)]
    slurm: bool,
    /// SLURM partition (overrides the sweep file's [slurm] partition).
    #[arg(long, requires = "slurm")]
    partition: Option<String>,
    /// SLURM time limit of each array task (e.g. 02:00:00).
    #[arg(long, requires = "slurm")]
    time: Option<String>,
    /// SLURM CPUs per array task, also each run's thread budget [default: 1].
    #[arg(long, requires = "slurm")]
    cpus_per_task: Option<usize>,
    /// SLURM memory per array task (e.g. 4G).
    #[arg(long, requires = "slurm")]
    mem: Option<String>,
    /// SLURM account.
    #[arg(long, requires = "slurm")]
    account: Option<String>,
}

#[derive(Args, Debug)]
struct AnalyzeArgs {
    /// The sweep's output folder (holding sweep.json and runs/).
    dir: PathBuf,
    /// Where the analysis goes [default: DIR/analysis].
    #[arg(long)]
    out: Option<PathBuf>,
}

/// What to train.
#[derive(Args, Debug, Clone)]
struct RunArgs {
    /// Algorithm: sac, sac_lag, wcsac, wcsac_quantile, saute_sac, cpo, cvar_sac, cvar_sac_quantile,
    /// ppo, trpo, ppo_lag, trpo_lag, ppo_pid, trpo_pid, ipo, crpo, rcpo, cvar_ppo, saute_ppo, saute_trpo;
    /// with `+safety_layer` (`sac+safety_layer`), the same as --safety-layer.
    #[arg(long, default_value = "wcsac")]
    algo: String,
    /// Train (and evaluate) behind the safety layer of Dalal et al. 2018, configured by the
    /// configuration's `[safety_layer]` section; the run folder is `{env}__{algo}+safety_layer__{seed}`.
    #[arg(long)]
    safety_layer: bool,
    /// Environment: pendulum, safe_pendulum, drone.
    #[arg(long, default_value = "drone")]
    env: String,
    /// WCSAC's tail fraction α in (0, 1]: 0.1 constrains the mean of the worst 10% of episodes
    /// (default 0.1).
    #[arg(long)]
    risk_level: Option<f64>,
    /// Episode-cost limit d (default: the configuration's, else the environment's).
    #[arg(long)]
    cost_limit: Option<f64>,
    /// Safety margin m: the learner trains against d − m; evaluations judge it against d.
    #[arg(long)]
    cost_margin: Option<f64>,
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
    /// Training environments stepped together (on-policy learners: CPO and the PPO/TRPO
    /// family); each epoch takes steps_per_epoch / N steps from each [default: the
    /// configuration's, 1].
    #[arg(long)]
    envs: Option<usize>,
    /// Threads stepping those environments (0: one per environment, up to the cores; 1: this
    /// thread). The run is the same with any number [default: the configuration's, 0].
    #[arg(long)]
    env_threads: Option<usize>,
}

#[derive(Args, Debug)]
struct CompareCmd {
    #[command(flatten)]
    compare: CompareArgs,
    /// Output folder: the table, plots and one run folder per algorithm and seed under runs/.
    #[arg(long, default_value = "runs/compare")]
    out: PathBuf,
    /// Runs at a time, each its own process of this binary (1: one after another in this
    /// process), with a thread budget of --threads, by default max(1, cores / workers).
    #[arg(long, default_value_t = 1)]
    workers: usize,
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
    /// Where to write the report (default: `eval_{episodes}.json` in the run folder, numbered
    /// so that an earlier report is never overwritten).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The a-priori bound b on the episode cost (every cost in [0, b]) that makes the confidence
    /// bounds on the mean and CVaR distribution-free: `env` (the environment's largest possible
    /// episode cost), a number, or `none` (approximate percentile-bootstrap bounds).
    #[arg(long, default_value = "env")]
    cost_bound: String,
    /// Evaluate behind the safety layer (`on`) or without it (`off`) [default: as the run trained].
    #[arg(long, value_name = "on|off")]
    safety_layer: Option<OnOff>,
    /// Evaluate on a shifted environment: KEY=VALUE into the drone, hover_setpoint or
    /// safe_pendulum settings (repeatable), e.g. `--override drone.dynamics.mass=1.2`. A run
    /// behind the safety layer keeps the layer it trained with.
    #[arg(long = "override", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Which policy of the run: `selected` (the run's policy: the snapshot chosen on validation
    /// episodes when its configuration has `[train.select]`, else the last) or `last`.
    #[arg(long, value_name = "selected|last", default_value = "selected")]
    policy: PolicyArg,
}

/// Which policy of a run folder `tailsafe eval` evaluates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum PolicyArg {
    /// The run's policy (the selected snapshot, if the run selects).
    Selected,
    /// The policy at the run's newest checkpoint.
    Last,
}

/// A switch on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum OnOff {
    /// On.
    On,
    /// Off.
    Off,
}

fn spec(args: &RunArgs) -> tailsafe::Result<RunSpec> {
    let method: Method = args.algo.parse()?;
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
    if let Some(envs) = args.envs {
        config.train.envs = envs;
    }
    if let Some(t) = args.env_threads {
        config.train.env_threads = t;
    }
    let mut spec = RunSpec::new(method.algorithm, env, args.seed);
    spec.safety_layer = method.safety_layer || args.safety_layer;
    spec.risk_level = RiskLevel::new(args.risk_level.unwrap_or(0.1))?;
    spec.cost_limit = args.cost_limit;
    spec.cost_margin = args.cost_margin.unwrap_or(0.0);
    spec.config = config;
    if spec.cost_margin != 0.0 {
        spec.learner_cost_limit()?;
    }
    Ok(spec)
}

fn train(args: TrainArgs) -> tailsafe::Result<()> {
    let (spec, dir, mut trainer) = if args.resume { resume(&args)? } else { start(&args)? };
    let summary = trainer.run()?;
    let steps = trainer.step();
    let report = &summary.final_eval;
    println!(
        "{} on {} (seed {}): {steps} steps ({:.0} steps/s in this session); evaluation over {} episodes:",
        spec.method().label(),
        spec.env,
        spec.seed,
        summary.steps_per_second,
        report.costs.len()
    );
    print_report(report);
    println!("run folder: {}", dir.display());
    Ok(())
}

type Started = (RunSpec, PathBuf, Trainer);

/// `train --resume`: the run's own spec, with only `--steps` changeable.
fn resume(args: &TrainArgs) -> tailsafe::Result<Started> {
    let run = &args.run;
    if args.force {
        return Err(tailsafe::Error::InvalidArgument("--force and --resume exclude each other".into()));
    }
    let method: Method = run.algo.parse()?;
    let env: EnvId = run.env.parse()?;
    let mut named = RunSpec::new(method.algorithm, env, run.seed);
    named.safety_layer = method.safety_layer || run.safety_layer;
    let name = named.name();
    let dir = args.out.join(&name);
    restore_interrupted_swap(&args.out, &name);
    let saved = load_spec(&dir)?;
    if let Some(alpha) = run.risk_level
        && alpha != saved.risk_level.get()
    {
        return Err(tailsafe::Error::InvalidArgument(format!(
            "--risk-level {alpha} differs from the run's {}; a resumed run keeps its own",
            saved.risk_level
        )));
    }
    if let Some(d) = run.cost_limit
        && Some(d) != saved.cost_limit
    {
        return Err(tailsafe::Error::InvalidArgument(format!(
            "--cost-limit {d} differs from the run's {:?}; a resumed run keeps its own",
            saved.cost_limit
        )));
    }
    if let Some(m) = run.cost_margin
        && m != saved.cost_margin
    {
        return Err(tailsafe::Error::InvalidArgument(format!(
            "--cost-margin {m} differs from the run's {}; a resumed run keeps its own",
            saved.cost_margin
        )));
    }
    check_unchanged(args, &saved)?;
    eprintln!("resuming {} from its newest checkpoint", dir.display());
    let trainer = saved.resume(&dir, run.steps)?;
    remove_stale_staging(&args.out, &name);
    Ok((saved, dir, trainer))
}

/// The run folder's `run.json`; a folder named `{env}__{algorithm}__{seed}` must hold that run
/// (a relabelled `run.json` is refused).
fn load_spec(dir: &Path) -> tailsafe::Result<RunSpec> {
    let spec = RunSpec::load(dir)?;
    let name = dir.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    let parts: Vec<&str> = name.split("__").collect();
    if let [env, algo, seed] = parts[..]
        && let (Ok(env), Ok(algo), Ok(seed)) = (env.parse::<EnvId>(), algo.parse::<Method>(), seed.parse::<u64>())
        && (spec.env, spec.method(), spec.seed) != (env, algo, seed)
    {
        return Err(tailsafe::Error::InvalidConfig(format!(
            "{}: run.json describes {} on {} (seed {}), but the folder is named for {algo} on {env} (seed {seed})",
            dir.display(),
            spec.method(),
            spec.env,
            spec.seed
        )));
    }
    Ok(spec)
}

/// On `--resume`, `--config`, `--threads`, `--envs`, `--env-threads` and `--checkpoint-every`
/// may only repeat the run's
/// own values (a resumed run keeps its configuration; only `--steps` changes it): anything
/// else is an error naming the flag and, for `--config`, the section that differs.
fn check_unchanged(args: &TrainArgs, saved: &RunSpec) -> tailsafe::Result<()> {
    let differs = |flag: &str, given: String, run: String| {
        Err(tailsafe::Error::InvalidArgument(format!(
            "{flag} {given} differs from the run's {run}; a resumed run keeps its own configuration (run.json), \
             only --steps may change"
        )))
    };
    let threads = args.run.threads.unwrap_or(saved.config.sac.threads);
    if threads != saved.config.sac.threads {
        return differs("--threads", threads.to_string(), saved.config.sac.threads.to_string());
    }
    let envs = args.run.envs.unwrap_or(saved.config.train.envs);
    if envs != saved.config.train.envs {
        return differs("--envs", envs.to_string(), saved.config.train.envs.to_string());
    }
    let env_threads = args.run.env_threads.unwrap_or(saved.config.train.env_threads);
    if env_threads != saved.config.train.env_threads {
        return differs("--env-threads", env_threads.to_string(), saved.config.train.env_threads.to_string());
    }
    let every = args.checkpoint_every.or(saved.config.train.checkpoint_every);
    if every != saved.config.train.checkpoint_every {
        return differs(
            "--checkpoint-every",
            format!("{every:?}"),
            format!("{:?}", saved.config.train.checkpoint_every),
        );
    }
    if let Some(path) = &args.run.config {
        let mut cfg = RunConfig::from_file(path, Some(saved.env))?;
        // The flags' own fields, and the length (which --steps sets), compare as the run's.
        cfg.sac.threads = threads;
        cfg.train.checkpoint_every = every;
        (cfg.train.envs, cfg.train.env_threads) = (envs, env_threads);
        cfg.train.total_steps = saved.config.train.total_steps;
        let c = &saved.config;
        let sections = [
            ("[sac]", cfg.sac == c.sac),
            ("[train]", cfg.train == c.train),
            ("[cpo]", cfg.cpo == c.cpo),
            ("[saute]", cfg.saute == c.saute),
            ("[drone]", cfg.drone == c.drone),
        ];
        if let Some((section, _)) = sections.iter().find(|(_, same)| !same) {
            return differs("--config", format!("{} (its {section})", path.display()), "configuration".into());
        }
    }
    Ok(())
}

/// `train` without `--resume`: check every flag and build the run beside its folder, then
/// move it into place (over the old run with `--force`).
fn start(args: &TrainArgs) -> tailsafe::Result<Started> {
    let mut spec = spec(&args.run)?;
    if args.checkpoint_every.is_some() {
        spec.config.train.checkpoint_every = args.checkpoint_every;
    }
    spec.train_config().validate()?;
    let dir = args.out.join(spec.name());
    restore_interrupted_swap(&args.out, &spec.name());
    let exists = dir.symlink_metadata().is_ok();
    if exists && !args.force {
        let hint = if dir.join("checkpoint").join("latest.json").exists() {
            "pass --resume to continue it or --force to replace it"
        } else {
            "it holds no checkpoint to resume: pass --force to replace it"
        };
        return Err(tailsafe::Error::InvalidArgument(format!("{} exists: {hint}", dir.display())));
    }
    // The old run is locked (refused if it is training) until the new one replaces it.
    let old_lock = if exists { Some(RunLock::acquire(&dir)?) } else { None };
    remove_stale_staging(&args.out, &spec.name());
    let staging = args.out.join(format!(".{}.new-{}", spec.name(), std::process::id()));
    let _ = std::fs::remove_dir_all(&staging);
    let built = spec.trainer(Some(&staging));
    let mut trainer = match built {
        Ok(t) => t,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            return Err(e);
        }
    };
    let swapped = swap_in(&staging, &dir, exists);
    if let Err(e) = swapped {
        drop(trainer);
        let _ = std::fs::remove_dir_all(&staging);
        return Err(e);
    }
    trainer.relocate(&dir)?;
    drop(old_lock);
    Ok((spec, dir, trainer))
}

/// Move the freshly built run `staging` to `dir`; an existing `dir` (the old run, locked by the
/// caller) is moved aside first and removed once the new run is in place.
fn swap_in(staging: &Path, dir: &Path, replace: bool) -> tailsafe::Result<()> {
    let io = |p: &Path, e| tailsafe::Error::io(p, e);
    if !replace {
        return std::fs::rename(staging, dir).map_err(|e| {
            tailsafe::Error::InvalidArgument(format!(
                "{} appeared while this run was being prepared (another trainer?): {e}",
                dir.display()
            ))
        });
    }
    let name = dir.file_name().map_or_else(|| "run".into(), |n| n.to_string_lossy().to_string());
    let old = dir.with_file_name(format!(".{name}.old-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&old);
    std::fs::rename(dir, &old).map_err(|e| io(dir, e))?;
    if let Err(e) = std::fs::rename(staging, dir) {
        let _ = std::fs::rename(&old, dir);
        return Err(io(dir, e));
    }
    // The new run is in place: a leftover of the old one is only untidy (the next start removes it).
    if let Err(e) = std::fs::remove_dir_all(&old) {
        eprintln!("warning: could not remove the replaced run {}: {e}", old.display());
    }
    Ok(())
}

/// A `train --force` killed between moving the old run aside and moving the new one in left
/// no `{out}/{name}`, only `.{name}.old-PID`: move it back (the old run was never replaced).
fn restore_interrupted_swap(out: &Path, name: &str) {
    let dir = out.join(name);
    if dir.symlink_metadata().is_ok() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(out) else { return };
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().to_string();
        if file.starts_with(&format!(".{name}.old-")) && entry.file_type().is_ok_and(|t| t.is_dir()) {
            let old = entry.path();
            if let Ok(lock) = RunLock::acquire(&old)
                && std::fs::rename(&old, &dir).is_ok()
            {
                drop(lock);
                eprintln!("restored {} (a replacement of it was interrupted)", dir.display());
                return;
            }
        }
    }
}

/// Remove the folders that killed `train` runs left beside `{out}/{name}` (`.{name}.new-PID`,
/// `.{name}.old-PID`) and that no live trainer holds.
fn remove_stale_staging(out: &Path, name: &str) {
    let Ok(entries) = std::fs::read_dir(out) else { return };
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().to_string();
        let ours = [".new-", ".old-"].iter().any(|k| file.starts_with(&format!(".{name}{k}")));
        if ours && entry.file_type().is_ok_and(|t| t.is_dir()) {
            let path = entry.path();
            // A live process's staging folder may not be locked yet (it is created just before
            // its lock): on Linux, leave the folders of running pids alone.
            let pid = file.rsplit('-').next().and_then(|p| p.parse::<u32>().ok());
            let proc = Path::new("/proc");
            if pid.is_some_and(|p| p != std::process::id() && proc.is_dir() && proc.join(p.to_string()).exists()) {
                continue;
            }
            // A staging folder of a live trainer is locked: leave it.
            if let Ok(lock) = RunLock::acquire(&path) {
                drop(lock);
                let _ = std::fs::remove_dir_all(&path);
            }
        }
    }
}

fn print_report(report: &tailsafe::eval::EvalReport) {
    let ci = report.ret.mean_ci.map_or(String::new(), |c| format!(" (95% CI {:.2} to {:.2})", c.lo, c.hi));
    println!("return: {:.2} ± {:.2}{ci}", report.ret.mean, report.ret.std);
    println!("episode cost:\n{}", report.cost);
    println!("crash rate: {:.4}", report.crash_rate);
    let interventions: u64 = report.interventions.iter().sum();
    if interventions > 0 {
        let steps: usize = report.lengths.iter().sum();
        println!(
            "safety layer: {interventions} interventions in {steps} steps ({:.1} per episode)",
            report.interventions_per_episode()
        );
    }
}

fn eval(args: EvalArgs) -> tailsafe::Result<()> {
    if let Some(d) = args.cost_limit
        && !(d.is_finite() && d >= 0.0)
    {
        return Err(tailsafe::Error::InvalidArgument(format!("--cost-limit {d} must be finite and ≥ 0")));
    }
    let mut spec = load_spec(&args.run)?;
    if let Some(layer) = args.safety_layer {
        spec.safety_layer = layer == OnOff::On;
    }
    let overrides = args.overrides.iter().map(|o| o.parse()).collect::<tailsafe::Result<Vec<EnvOverride>>>()?;
    let choice = match args.policy {
        PolicyArg::Selected => tailsafe::select::PolicyChoice::Selected,
        PolicyArg::Last => tailsafe::select::PolicyChoice::Last,
    };
    let (mut env, mut learner) = spec.load_policy(&args.run, &overrides, choice)?;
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
        "{} on {} (seed {}), {} policy, {} evaluation episodes from seed {}:",
        spec.method().label(),
        spec.env,
        spec.seed,
        match args.policy {
            PolicyArg::Selected if spec.config.train.select.is_some() => "selected",
            PolicyArg::Selected | PolicyArg::Last => "last",
        },
        args.episodes,
        args.seed
    );
    print_report(&report);
    let path = match &args.out {
        Some(path) => path.clone(),
        None => unused_name(&args.run, &format!("eval_{}", args.episodes)),
    };
    write_json(&path, &report).map_err(|e| match args.out {
        None => tailsafe::Error::InvalidArgument(format!("{e} (pass --out FILE to write the report elsewhere)")),
        Some(_) => e,
    })?;
    println!("report: {}", path.display());
    Ok(())
}

/// `{dir}/{stem}.json`, or `{stem}-2.json`, `{stem}-3.json`, … if that exists.
fn unused_name(dir: &Path, stem: &str) -> PathBuf {
    let mut path = dir.join(format!("{stem}.json"));
    let mut k = 2u64;
    while path.symlink_metadata().is_ok() {
        path = dir.join(format!("{stem}-{k}.json"));
        k += 1;
    }
    path
}

fn compare(args: CompareCmd) -> tailsafe::Result<()> {
    let cfg = args.compare.comparison(None)?;
    eprintln!("comparing {}", tailsafe::compare::describe(&cfg)?);
    let backend = if args.workers == 1 {
        Backend::InProcess { threads: None }
    } else {
        processes(args.workers, args.compare.threads)?
    };
    let comparison = tailsafe::sweep::run_comparison(&cfg, &args.out, &backend, |line| eprintln!("{line}"))?;
    print!("{}", comparison.summary());
    let files = comparison.write(&args.out)?;
    println!("\nwrote {} in {}", files.join(", "), args.out.display());
    Ok(())
}

/// The process backend: this binary, `workers` at a time, with the thread budget.
fn processes(workers: usize, threads: Option<usize>) -> tailsafe::Result<Backend> {
    let threads = thread_budget(workers, threads)?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if workers * threads > cores {
        eprintln!("warning: {workers} workers × {threads} threads exceed the {cores} cores; runs will compete");
    }
    let exe = std::env::current_exe().map_err(|e| tailsafe::Error::io("the tailsafe binary", e))?;
    eprintln!("{workers} workers × {threads} thread{} per run", if threads == 1 { "" } else { "s" });
    Ok(Backend::Processes { exe, workers, threads })
}

/// An absolute form of `path` (for the SLURM script, whose tasks start elsewhere).
fn absolute(path: &Path) -> tailsafe::Result<PathBuf> {
    std::path::absolute(path).map_err(|e| tailsafe::Error::io(path, e))
}

fn sweep(args: SweepArgs) -> tailsafe::Result<()> {
    let (plan, out, loaded) = match (&args.plan, &args.config) {
        (Some(path), _) => {
            let out = path.parent().map_or_else(|| PathBuf::from("."), Path::to_path_buf);
            (SweepPlan::read(path)?, out, None)
        }
        (None, Some(path)) => {
            let loaded = Sweep::from_file(path)?;
            let out = args.out.clone().unwrap_or_else(|| loaded.out_dir());
            (loaded.plan()?, out, Some((path.clone(), loaded)))
        }
        (None, None) => return Err(tailsafe::Error::InvalidArgument("give --config FILE (or --plan)".into())),
    };
    let task = match (args.task, std::env::var("SLURM_ARRAY_TASK_ID")) {
        (Some(i), _) => Some(i),
        (None, Ok(id)) if !args.slurm && !args.list => Some(id.trim().parse::<usize>().map_err(|_| {
            tailsafe::Error::InvalidArgument(format!("SLURM_ARRAY_TASK_ID = {id:?} is not a task index"))
        })?),
        _ => None,
    };
    if args.list {
        for (i, run) in plan.runs.iter().enumerate() {
            println!("{i:>4}  {}", run.name);
        }
        return Ok(());
    }
    if args.slurm {
        let (file, loaded) = loaded.ok_or_else(|| {
            tailsafe::Error::InvalidArgument("--slurm needs the sweep file (--config), which each task re-reads".into())
        })?;
        let flags = SlurmConfig {
            partition: args.partition.clone(),
            time: args.time.clone(),
            cpus_per_task: args.cpus_per_task,
            mem: args.mem.clone(),
            account: args.account.clone(),
            extra: Vec::new(),
        };
        let cfg = loaded.file.slurm.overridden_by(&flags);
        let exe = std::env::current_exe().map_err(|e| tailsafe::Error::io("the tailsafe binary", e))?;
        let out = absolute(&out)?;
        let script = slurm_script(&plan.name, plan.runs.len(), &exe, &absolute(&file)?, &out, &cfg)?;
        plan.write(&out)?;
        let logs = out.join("logs");
        std::fs::create_dir_all(&logs).map_err(|e| tailsafe::Error::io(&logs, e))?;
        let path = out.join("sweep.slurm");
        tailsafe::checkpoint::write_atomic(&path, script.as_bytes())?;
        println!("wrote {} ({} array tasks, one per run)", path.display(), plan.runs.len());
        println!("submit:  sbatch {}", path.display());
        println!(
            "collect: tailsafe analyze {}   (after the array ends; re-submit to finish failed runs)",
            out.display()
        );
        return Ok(());
    }
    if let Some(i) = task {
        let threads = args.threads.or_else(|| {
            std::env::var("SLURM_CPUS_PER_TASK").ok().and_then(|c| c.trim().parse::<usize>().ok()).filter(|&c| c > 0)
        });
        if let Some(t) = threads {
            // The threads of candle's matrix products (rayon's global pool), unless set already.
            let _ = rayon::ThreadPoolBuilder::new().num_threads(t).build_global();
        }
        if loaded.is_some() {
            plan.write(&out)?;
        }
        let outcome = run_task(&plan, &out, i, threads)?;
        let name = &plan.runs[i].name;
        let dir = SweepPlan::run_dir(&out, &plan.runs[i]);
        match outcome {
            TaskOutcome::Skipped => println!("{name}: finished before, skipped ({})", dir.display()),
            TaskOutcome::Trained => println!("{name}: trained and evaluated ({})", dir.display()),
            TaskOutcome::Resumed(step) => {
                println!("{name}: resumed from step {step}, trained and evaluated ({})", dir.display())
            }
            TaskOutcome::Evaluated => println!("{name}: evaluated ({})", dir.display()),
        }
        return Ok(());
    }
    let backend = processes(args.workers, args.threads)?;
    eprintln!(
        "sweep {}: {} runs ({} settings) into {}",
        plan.name,
        plan.runs.len(),
        plan.settings.len(),
        out.display()
    );
    let outcome = execute(&plan, &out, &backend, |line| eprintln!("{line}"))?;
    outcome.check()?;
    println!(
        "sweep {}: all {} runs have finished ({}); analyse them with: tailsafe analyze {}",
        plan.name,
        plan.runs.len(),
        out.display(),
        out.display()
    );
    Ok(())
}

fn analyze(args: AnalyzeArgs) -> tailsafe::Result<()> {
    let analysis = tailsafe::sweep::analyze(&args.dir)?;
    println!("{}\n\n{}", analysis.caption(), analysis.markdown());
    let out = args.out.unwrap_or_else(|| args.dir.join("analysis"));
    let files = analysis.write(&out)?;
    println!("wrote {} in {}", files.join(", "), out.display());
    Ok(())
}

fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> tailsafe::Result<()> {
    tailsafe::checkpoint::write_atomic(path, &serde_json::to_vec_pretty(value)?)
}

/// The longest error message printed whole, in characters: a message that repeats a huge input
/// (a 10 MB configuration line) keeps its head and tail.
const MAX_MESSAGE_CHARS: usize = 2000;

fn clip_message(message: &str) -> String {
    let n = message.chars().count();
    if n <= MAX_MESSAGE_CHARS {
        return message.to_string();
    }
    let head: String = message.chars().take(MAX_MESSAGE_CHARS / 2).collect();
    let tail: String = message.chars().skip(n - MAX_MESSAGE_CHARS / 4).collect();
    format!("{head} … ({} characters left out) … {tail}", n - MAX_MESSAGE_CHARS / 2 - MAX_MESSAGE_CHARS / 4)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
        Command::Compare(a) => compare(a),
        Command::Sweep(a) => sweep(a),
        Command::Analyze(a) => analyze(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", clip_message(&e.to_string()));
            ExitCode::FAILURE
        }
    }
}
