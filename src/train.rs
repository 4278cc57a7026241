//! The one training loop, [`Trainer`], over any [`Learner`]: collect → update → evaluate, with
//! a progress bar, a run folder, checkpoints and exact resume.
//!
//! ## The two collection regimes
//! - **Off-policy** ([`Regime::OffPolicy`]: SAC, SAC-Lagrangian, WCSAC, Sauté SAC). Each
//!   environment step: act (uniform-random stored actions in [−1, 1] during `learning_starts`,
//!   then [`Learner::explore`]), step the environment, store the transition (the true next
//!   observation, `terminated` kept apart from `truncated`), and every `train_every` steps run
//!   `gradient_steps` updates on batches sampled from the replay buffer.
//! - **On-policy** ([`Regime::OnPolicy`]: CPO). Each epoch collects `steps_per_epoch` steps with
//!   [`Learner::explore`] (stored as sampled, mapped by [`Learner::env_action`] for the
//!   environment), as the reference's `run_polopt_agent` does (openai/safety-starter-agents
//!   4151a28, `safe_rl/pg/run_agent.py` l. 365–412): a trajectory ends when the episode
//!   terminates (no bootstrap), is truncated (bootstrap from V(s_T) and V_c(s_T)) or is cut by
//!   the end of the epoch (bootstrap too); the epoch's last, cut episode is not counted in the
//!   episode statistics (nor passed to [`Learner::end_episode`]; its rows' episode cost is the
//!   cost so far plus V_c(s_T), [`RolloutBuffer::finish_cut_path`]), and every epoch starts
//!   with a fresh episode, so no trajectory spans two epochs. Then one update runs on
//!   the epoch with the mean cost and length of the episodes that ended in it; at least one must
//!   end, so `steps_per_epoch` must cover an episode. With [`TrainConfig::envs`] = N the epoch
//!   comes from N environments at once, `steps_per_epoch / N` steps each
//!   ([`Trainer::collect_epoch`]).
//!
//! Every `eval_every` steps (on-policy: at the end of the first epoch after), and at the end, the
//! policy is evaluated deterministically ([`crate::eval`]) on the second environment and a row
//! is appended to `progress.csv`. With [`TrainConfig::select`], candidates for the run's policy
//! are validated on their own schedule and the run's policy is the chosen one
//! ([`crate::select`]). Training episode `k` resets with [`episode_seed`]`(seed, k)`,
//! so a run is a function of its seeds.
//!
//! ## The run folder
//! | file | contents |
//! |---|---|
//! | `config.json` | the environment's name, the algorithm's kind, the learner's and the loop's configuration |
//! | `progress.csv` | one row per evaluation; columns in the table below |
//! | `eval.json` | the final evaluation of the run's policy (the last one, or with `select` the chosen snapshot): per-episode returns, costs, lengths and crashes, and its statistics |
//! | `selection.json` | with `select`: every candidate's validation (step, mean return, CVaR_α, mean cost, crashes, whether it qualified), the chosen one, the level and α ([`crate::select`]) |
//! | `checkpoint/` | the newest checkpoints ([`crate::checkpoint`]) |
//! | `.lock` | locked by the trainer writing the folder; holds its process id ([`RunLock`]) |
//!
//! | column | meaning |
//! |---|---|
//! | `steps`, `episodes`, `updates` | counters at the evaluation (on-policy `episodes` counts episodes begun) |
//! | `metrics/ep_ret`, `metrics/ep_cost`, `metrics/ep_cost_cvar10`, … | the evaluation ([`EvalReport::metrics`]) |
//! | `train/ep_ret`, `train/ep_cost` | mean return and cost of the training episodes since the last row |
//! | `train/critic_loss`, `train/lambda`, `train/alpha`, … | means of the update metrics since the last row |
//! | `train/cost_rate`, `train/crashes` | training-time safety as Safety Gym reports it (Ray et al. 2019): the total cost of every training step so far divided by the steps, and the crashes so far |
//! | `train/interventions` | training steps so far whose action the safety layer changed ([`crate::algos::safety_layer`]; 0 without it) |
//! | `select/validation_crashes`, `select/chosen_step` | with `select`: the validation episodes that crashed so far, and the step of the snapshot chosen so far (empty before the first candidate) |
//! | `time/sps`, `time/update_share` | environment steps per second since the last row, and the share of that time spent in updates (these two vary from machine to machine; every other column is a function of the seed) |
//!
//! ## Checkpoints and resuming
//! With `checkpoint_every`, the loop checkpoints at the first episode end (on-policy: epoch
//! end) after every `checkpoint_every` steps; with a run folder, [`Trainer::run`] always
//! checkpoints at its end, so every finished run can be evaluated and resumed. A checkpoint
//! holds the learner ([`Learner::state_json`], [`Learner::tensors`]), the replay buffer
//! (off-policy; the rollout buffer is empty at an epoch end), and the loop's counters,
//! generator, unlogged averages and rows, and with `select` the candidates and the chosen
//! candidate's learner (tensors prefixed `selected.`). The environment needs no saving: at an episode end
//! its next state is its seeded reset, and a checkpoint taken mid-episode (the end of a run
//! that stopped there) holds the episode's actions so far, which resuming replays from the
//! episode's seeded reset (environments are deterministic given the seed and the actions;
//! the replayed observation is checked bit for bit against the saved one). A row that was
//! logged only because the run ended (not on the `eval_every` schedule) is left out of the
//! checkpoint, with the averages it consumed, and so is a candidate validated only because the
//! run ended. So [`Trainer::resume`] continues from the newest
//! checkpoint exactly as the uninterrupted run would have, from any step: the same rows
//! (except `time/*`) and the same weights, bit for bit.
//!
//! ## The run folder's lock
//! A trainer with a run folder holds an exclusive lock on its `.lock` file ([`RunLock`]) for its
//! whole life: a second trainer into the same folder (or `tailsafe train --force` over a
//! training run) fails at once with an error naming the holder's process id, before it writes
//! anything. Holding the lock, the trainer removes the temporary files a killed writer left.
//!
//! ## Divergence
//! A NaN or infinite loss or gradient stops training with [`Error::NonFinite`] naming the step
//! and the quantity; no checkpoint is written after it, so the folder keeps the last good one.
//!
//! ## Process-wide settings
//! The loop sets flush-to-zero on its own thread (and the learner's lanes have it), see
//! [`crate::nn::parallel`].

use crate::agent::Metrics;
use crate::buffer::rollout::Rollout;
use crate::buffer::rollout::RolloutBuffer;
use crate::buffer::{Batch, ReplayBuffer, Transition};
use crate::checkpoint;
use crate::envs::{Rng, SafeEnv, Step, VecEnv};
use crate::eval::{EvalConfig, EvalReport, evaluate};
use crate::learner::{Experience, Learner, OffPolicySchedule, Regime};
use crate::risk::RiskLevel;
use crate::select::{Candidate, PolicyChoice, SelectConfig, Selection, Snapshot};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// An exclusive lock on a run folder's `.lock` file, held while a trainer writes the folder
/// (released when dropped, and by the operating system when the process dies, so a killed
/// trainer never leaves a stale lock). The file holds the holder's process id.
#[derive(Debug)]
pub struct RunLock {
    file: std::fs::File,
    path: PathBuf,
}

impl RunLock {
    /// The name of the lock file in a run folder.
    pub const FILE: &'static str = ".lock";

    /// Lock the run folder `dir` (created if needed), or fail at once naming the process that
    /// holds it.
    pub fn acquire(dir: &Path) -> Result<Self> {
        use std::io::{Read, Seek, Write};
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join(Self::FILE);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                let who = if holder.is_empty() {
                    "another process".to_string()
                } else {
                    format!("pid {}", crate::error::clip(holder))
                };
                return Err(Error::InvalidArgument(format!(
                    "{} is in use by {who} (it holds {}); wait for it to finish or stop it",
                    dir.display(),
                    path.display()
                )));
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(&path, e)),
        }
        let written = file
            .set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| writeln!(file, "{}", std::process::id()))
            .and_then(|()| file.flush());
        written.map_err(|e| Error::io(&path, e))?;
        Ok(Self { file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The lock file's new path after its folder was renamed (the lock itself follows the
    /// open file).
    pub fn moved_to(&mut self, dir: &Path) {
        self.path = dir.join(Self::FILE);
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = self.file.unlock();
    }
}

/// Remove the temporary files a killed writer left in `run_dir` and its `checkpoint/` (call it
/// holding the folder's [`RunLock`]).
fn remove_temp_files(run_dir: &Path) -> Result<()> {
    checkpoint::remove_temp_files(run_dir)?;
    checkpoint::remove_temp_files(&run_dir.join("checkpoint"))?;
    Ok(())
}

/// How long to train and how often to evaluate and checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Environment steps to train for.
    pub total_steps: u64,
    /// Evaluate (and log a row) every this many steps; 0 evaluates only at the end.
    pub eval_every: u64,
    /// The evaluation.
    pub eval: EvalConfig,
    /// Checkpoint at the first episode end after every this many steps (needs a run folder).
    pub checkpoint_every: Option<u64>,
    /// Seed of the loop: training resets and exploration; the learner has its own.
    pub seed: u64,
    /// Show a progress bar on a terminal (never in CI or when stderr is not a terminal).
    pub progress_bar: bool,
    /// Training environments N stepped together (on-policy learners only; off-policy ones
    /// step one). Each epoch gives every environment `steps_per_epoch / N` steps, so N must
    /// divide it; the policy acts on all N at once, and the run is a function of the seed and
    /// N (not of `env_threads`).
    pub envs: usize,
    /// Threads stepping the N environments (see [`crate::envs::VecEnv`]); 0: one per
    /// environment, at most the machine's cores. 1 steps them on the trainer's thread, which is
    /// faster for environments as cheap as the pendulums.
    pub env_threads: usize,
    /// The episode cost an on-policy learner's constraint sees each epoch
    /// ([`ConstraintEstimate`]). Default: the mean over the epoch's episodes.
    pub constraint_estimate: ConstraintEstimate,
    /// Choose the run's policy among snapshots on validation episodes ([`crate::select`]);
    /// `None` (the default): the run's policy is the last one.
    pub select: Option<SelectConfig>,
}

/// How an epoch's episode costs become the cost estimate Ĵ_C of the on-policy learners'
/// constraints ([`crate::learner::Experience::Epoch`]'s `mean_episode_cost`: PPO/TRPO-Lagrangian,
/// PID, IPO, CRPO, RCPO, CPO).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConstraintEstimate {
    /// The mean episode cost of the epoch (the expected-cost CMDP).
    #[default]
    Mean,
    /// The robust constraint over a finite set of dynamics (the robust CMDP: Iyengar 2005,
    /// Russel et al. 2020): the episodes are grouped by the dynamics sample they flew
    /// ([`crate::envs::StepInfo::dynamics`], the drone's `randomization.samples = K`) and the
    /// constraint sees the largest group mean, max_k Ĵ_C(π; dynamics k). Only the constraint is
    /// robust: the return objective stays the average over the samples. Every episode must
    /// report its sample; with K ≥ 2 an epoch should hold several episodes of each.
    ///
    /// Read dually, a CVaR_α constraint over episodes of randomised dynamics is itself a worst
    /// case: CVaR_α(C) = sup { E_Q[C] : dQ/dP ≤ 1/α } (Artzner et al. 1999; Chow et al. 2015),
    /// the worst expected cost over every reweighting of the episodes (and so of the dynamics
    /// they flew) by at most 1/α.
    WorstDynamics,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            total_steps: 20_000,
            eval_every: 5_000,
            eval: EvalConfig::default(),
            checkpoint_every: None,
            seed: 0,
            progress_bar: true,
            envs: 1,
            env_threads: 0,
            constraint_estimate: ConstraintEstimate::Mean,
            select: None,
        }
    }
}

impl TrainConfig {
    /// The threads that step the training environments: `env_threads`, or with 0 one per
    /// environment up to the machine's cores.
    pub fn env_threads(&self) -> usize {
        match self.env_threads {
            0 => self.envs.min(std::thread::available_parallelism().map_or(1, usize::from)).max(1),
            t => t,
        }
    }

    /// Check the values; errors name the field.
    pub fn validate(&self) -> Result<()> {
        if self.total_steps == 0 {
            return Err(Error::InvalidConfig("total_steps = 0 must be at least 1".into()));
        }
        if self.checkpoint_every == Some(0) {
            return Err(Error::InvalidConfig("checkpoint_every = 0 must be at least 1".into()));
        }
        if self.envs == 0 {
            return Err(Error::InvalidConfig("envs = 0 must be at least 1".into()));
        }
        if self.eval.episodes == 0 {
            return Err(Error::InvalidConfig("eval.episodes = 0 must be at least 1".into()));
        }
        crate::eval::check_episodes(self.eval.episodes)?;
        self.eval.tail.validate()?;
        match &self.select {
            Some(select) => select.validate(self.eval.seed, self.eval.episodes),
            None => Ok(()),
        }
    }

    /// With `select`: the level a candidate's validation CVaR must not exceed and its tail
    /// fraction ([`SelectConfig::resolve`] against `eval`).
    pub fn selection_level(&self) -> Result<Option<(f64, RiskLevel)>> {
        self.select.as_ref().map(|s| s.resolve(self.eval.seed, self.eval.episodes, self.eval.tail.limit)).transpose()
    }
}

/// One `progress.csv` row: (column, value) pairs.
pub type Row = Vec<(String, f64)>;

/// `config.json`, `progress.csv` and `eval.json` of a run folder.
#[derive(Clone, Debug)]
pub struct RunLog {
    dir: PathBuf,
}

impl RunLog {
    /// A log in `dir` (created if needed), writing `config` to `config.json`.
    pub fn create<C: Serialize>(dir: &Path, config: &C) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        checkpoint::write_atomic(&dir.join("config.json"), &serde_json::to_vec_pretty(config)?)?;
        Ok(Self { dir: dir.to_path_buf() })
    }

    /// A log continuing in an existing run folder.
    pub fn open(dir: &Path) -> Self {
        Self { dir: dir.to_path_buf() }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Rewrite `progress.csv` (atomically) from `rows`. Columns are the union of every row's keys
    /// in order of first appearance; a row without a column leaves its cell empty.
    pub fn write_progress(&self, rows: &[Row]) -> Result<()> {
        let mut columns: Vec<&str> = Vec::new();
        for row in rows {
            for (k, _) in row {
                if !columns.contains(&k.as_str()) {
                    columns.push(k);
                }
            }
        }
        let mut csv = columns.join(",");
        csv.push('\n');
        for row in rows {
            let cells: Vec<String> = columns
                .iter()
                .map(|c| row.iter().find(|(k, _)| k == c).map_or(String::new(), |(_, v)| format!("{v}")))
                .collect();
            csv.push_str(&cells.join(","));
            csv.push('\n');
        }
        checkpoint::write_atomic(&self.dir.join("progress.csv"), csv.as_bytes())
    }

    /// Write an evaluation report to `name` (such as `eval.json`).
    pub fn write_report(&self, name: &str, report: &EvalReport) -> Result<()> {
        checkpoint::write_atomic(&self.dir.join(name), &serde_json::to_vec_pretty(report)?)
    }
}

/// Read a run's `progress.csv` into rows (an empty cell is a missing column); errors name the
/// file and the line.
pub fn read_progress(path: &Path) -> Result<Vec<Row>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().map(|h| h.split(',').collect()).unwrap_or_default();
    let mut rows = Vec::new();
    for (k, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != header.len() {
            return Err(Error::InvalidConfig(format!(
                "{} line {}: {} cells under {} columns",
                path.display(),
                k + 2,
                cells.len(),
                header.len()
            )));
        }
        let mut row = Row::new();
        for (key, cell) in header.iter().zip(cells) {
            if cell.is_empty() {
                continue;
            }
            let v = cell.parse::<f64>().map_err(|_| {
                Error::InvalidConfig(format!("{} line {}: {key} = {cell:?} is not a number", path.display(), k + 2))
            })?;
            row.push((key.to_string(), v));
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Running means of the update metrics and of the training episodes between two rows.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct Averages {
    sums: BTreeMap<String, (f64, u64)>,
}

impl Averages {
    pub(crate) fn add(&mut self, key: &str, value: f64) {
        let e = self.sums.entry(key.to_string()).or_insert((0.0, 0));
        e.0 += value;
        e.1 += 1;
    }

    pub(crate) fn add_all(&mut self, m: &Metrics) {
        for (k, v) in &m.0 {
            self.add(k, *v);
        }
    }

    pub(crate) fn take(&mut self) -> Row {
        std::mem::take(&mut self.sums).into_iter().map(|(k, (s, n))| (k, s / n as f64)).collect()
    }
}

/// A training loop's own state (everything a checkpoint needs besides the learner and its
/// buffers).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct LoopState {
    pub(crate) step: u64,
    pub(crate) episode: u64,
    pub(crate) rng: Rng,
    pub(crate) averages: Averages,
    pub(crate) next_eval: u64,
    pub(crate) next_checkpoint: Option<u64>,
    pub(crate) rows: Vec<Row>,
    /// Training-time safety (Ray et al. 2019, Safety Gym: the cost rate of training): the total
    /// cost and the number of crashes of every training step so far.
    #[serde(default)]
    pub(crate) safety: TrainingSafety,
    /// The policy selection's candidates ([`crate::select`]; empty without `select`).
    #[serde(default)]
    pub(crate) selection: Selection,
}

/// The largest mean episode cost over the dynamics samples the episodes flew
/// ([`ConstraintEstimate::WorstDynamics`]); an episode without a sample index is an error.
pub fn worst_dynamics_cost(costs: &[f64], dynamics: &[Option<usize>]) -> Result<f64> {
    let mut groups: std::collections::BTreeMap<usize, (f64, usize)> = Default::default();
    for (c, d) in costs.iter().zip(dynamics) {
        let k = d.ok_or_else(|| {
            Error::InvalidConfig(
                "constraint_estimate = \"worst_dynamics\" needs every episode's dynamics sample \
                 (StepInfo::dynamics): give the drone randomization.samples = K"
                    .into(),
            )
        })?;
        let g = groups.entry(k).or_default();
        g.0 += c;
        g.1 += 1;
    }
    groups
        .values()
        .map(|(sum, n)| sum / *n as f64)
        .reduce(f64::max)
        .ok_or_else(|| Error::InvalidConfig("no episodes to take the worst dynamics of".into()))
}

/// The cost paid and the crashes suffered while training.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct TrainingSafety {
    total_cost: f64,
    crashes: u64,
    /// Steps whose action a safety filter (the safety layer) changed.
    #[serde(default)]
    interventions: u64,
}

impl TrainingSafety {
    fn record(&mut self, step: &crate::envs::Step) {
        self.total_cost += step.cost;
        self.crashes += u64::from(step.info.crashed);
        self.interventions += u64::from(step.info.intervened);
    }
}

impl LoopState {
    /// The state of a fresh run of `cfg` whose first evaluation is due at `first_eval`.
    pub(crate) fn new(cfg: &TrainConfig, first_eval: u64) -> Self {
        Self {
            step: 0,
            episode: 0,
            rng: Rng::seed_from(cfg.seed),
            averages: Averages::default(),
            next_eval: first_eval,
            next_checkpoint: cfg.checkpoint_every,
            rows: Vec::new(),
            safety: TrainingSafety::default(),
            selection: Selection::new(cfg.select.as_ref().map_or(u64::MAX, |s| s.from)),
        }
    }

    /// Log an evaluation row at step `self.step`: the counters, `report`'s metrics, the running
    /// means since the last row and the throughput since `interval` (its start time, step and
    /// update seconds), which is then restarted. Writes `progress.csv` if there is a log. With
    /// `selecting`, the selection's columns too.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn log_row(
        &mut self,
        episodes: u64,
        updates: u64,
        report: &EvalReport,
        interval: &mut (Instant, u64, f64),
        update_secs: f64,
        log: Option<&RunLog>,
        selecting: bool,
    ) -> Result<()> {
        let n = self.step;
        let (t0, s0, u0) = *interval;
        let secs = t0.elapsed().as_secs_f64().max(1e-9);
        let mut row: Row =
            vec![("steps".into(), n as f64), ("episodes".into(), episodes as f64), ("updates".into(), updates as f64)];
        row.extend(report.metrics());
        row.extend(self.averages.take());
        row.push(("train/cost_rate".into(), self.safety.total_cost / n.max(1) as f64));
        row.push(("train/crashes".into(), self.safety.crashes as f64));
        row.push(("train/interventions".into(), self.safety.interventions as f64));
        if selecting {
            row.extend(selection_columns(&self.selection));
        }
        row.push(("time/sps".into(), (n - s0) as f64 / secs));
        row.push(("time/update_share".into(), (update_secs - u0) / secs));
        *interval = (Instant::now(), n, update_secs);
        self.rows.push(row);
        match log {
            Some(log) => log.write_progress(&self.rows),
            None => Ok(()),
        }
    }

    /// Whether a checkpoint is due at the current step under `checkpoint_every`; if so, the
    /// next one is scheduled.
    pub(crate) fn checkpoint_due(&mut self, checkpoint_every: Option<u64>) -> bool {
        match (self.next_checkpoint, checkpoint_every) {
            (Some(due), Some(every)) if self.step >= due => {
                self.next_checkpoint = Some(self.step.saturating_add(every));
                true
            }
            _ => false,
        }
    }
}

/// The `select/*` columns of a row: the validation crashes so far and, once there is one, the
/// step of the chosen candidate (no cell before: a checkpoint's rows hold no NaN, which JSON
/// cannot).
fn selection_columns(selection: &Selection) -> Vec<(String, f64)> {
    let mut columns = vec![("select/validation_crashes".to_string(), selection.validation_crashes() as f64)];
    if let Some(chosen) = selection.chosen() {
        columns.push(("select/chosen_step".into(), chosen.step as f64));
    }
    columns
}

/// A progress bar from `position` to `target` labelled `prefix`, or `None` when `cfg` turns it
/// off, under CI, or when standard error is not a terminal.
pub(crate) fn progress_bar(
    cfg: &TrainConfig,
    position: u64,
    target: u64,
    prefix: String,
) -> Option<indicatif::ProgressBar> {
    let enabled = cfg.progress_bar && std::env::var_os("CI").is_none() && std::io::stderr().is_terminal();
    if !enabled {
        return None;
    }
    let bar = indicatif::ProgressBar::new(target);
    bar.set_position(position);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} steps ({per_sec}, eta {eta}) {msg}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix(prefix);
    Some(bar)
}

/// The result of a training run.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// The evaluation of the run's policy at `total_steps`: the last policy, or with `select`
    /// the chosen candidate.
    pub final_eval: EvalReport,
    /// Every logged row.
    pub rows: Vec<Row>,
    /// Environment steps per second over the whole run (wall clock).
    pub steps_per_second: f64,
    /// Share of the run's wall-clock time spent in updates.
    pub update_share: f64,
    /// With `select`, the candidates and the chosen one ([`crate::select`]).
    pub selection: Option<Selection>,
}

/// The seed of training episode `k` of a run seeded `seed` (SplitMix-style mixing, so runs
/// with nearby seeds do not share episodes, and training never replays the evaluation seeds).
pub fn episode_seed(seed: u64, k: u64) -> u64 {
    Rng::seed_from(seed ^ 0x7261_696e_5f65_7073).next_u64().wrapping_add(k.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// What a checkpoint of the trainer holds besides tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrainerState {
    /// The learner's state ([`Learner::state_json`]).
    learner: serde_json::Value,
    /// The loop configuration.
    train: TrainConfig,
    /// The environment's name (resuming on another environment is an error).
    env: String,
    #[serde(rename = "loop")]
    loop_state: LoopState,
    /// The off-policy episode in progress at a mid-episode checkpoint (`None` at an episode
    /// boundary, and in checkpoints written before it was saved).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    episode: Option<EpisodeProgress>,
    /// The chosen candidate's learner state ([`Learner::state_json`]; its tensors are prefixed
    /// `selected.`), with `select` once a candidate is chosen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    selected: Option<serde_json::Value>,
}

/// A training episode cut by a checkpoint: enough to rebuild the environment's state by
/// replaying its actions from the episode's seeded reset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct EpisodeProgress {
    /// The environment actions taken so far, `[steps, act_dim]` row-major.
    actions: Vec<f32>,
    /// The observation after the last of them (checked against the replay).
    obs: Vec<f32>,
    /// The return so far.
    ret: f64,
    /// The cost so far.
    cost: f64,
}

/// Where the trainer keeps experience: a replay buffer (off-policy) or the epoch's rollout.
#[derive(Debug)]
enum Store {
    Replay { buffer: ReplayBuffer, batch: Batch },
    Rollout(RolloutBuffer),
}

impl Store {
    fn new(regime: &Regime, (obs_dim, act_dim): (usize, usize)) -> Result<Self> {
        Ok(match regime {
            Regime::OffPolicy(p) => {
                Store::Replay { buffer: ReplayBuffer::new(p.buffer_size, obs_dim, act_dim)?, batch: Batch::default() }
            }
            Regime::OnPolicy(p) => Store::Rollout(RolloutBuffer::new(p.steps_per_epoch, obs_dim, act_dim, p.gae)?),
        })
    }
}

/// One on-policy epoch's experience ([`Trainer::collect_epoch`]).
#[derive(Debug)]
pub struct CollectedEpoch {
    /// The rollout, with advantages and returns for reward and cost.
    pub rollout: Rollout,
    /// The mean undiscounted cost of the episodes that ended in the epoch (the constraint's Ĵ_C).
    pub mean_episode_cost: f64,
    /// Their mean length.
    pub mean_episode_length: f64,
    /// How many ended (the epoch's last, cut trajectories are not counted).
    pub episodes: usize,
}

/// An on-policy trajectory in progress, kept apart until it ends so that it enters the rollout
/// as one contiguous path.
#[derive(Debug, Default)]
struct Trajectory {
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f64>,
    costs: Vec<f64>,
    ret: f64,
    cost: f64,
}

impl Trajectory {
    fn push(&mut self, obs: &[f32], action: &[f32], step: &Step) {
        self.obs.extend_from_slice(obs);
        self.actions.extend_from_slice(action);
        self.rewards.push(step.reward);
        self.costs.push(step.cost);
        self.ret += step.info.true_reward;
        self.cost += step.cost;
    }
}

/// The one element of a one-environment vector's answer.
fn only<T>(v: Vec<T>) -> Result<T> {
    v.into_iter().next().ok_or_else(|| Error::InvalidConfig("the training environment returned nothing".into()))
}

/// The training episode in progress (off-policy; an on-policy epoch keeps its own).
#[derive(Debug, Default)]
struct Episode {
    obs: Vec<f32>,
    ret: f64,
    cost: f64,
    /// The environment actions taken in it, for a mid-episode checkpoint.
    actions: Vec<f32>,
}

/// The training loop over any [`Learner`]. See the module documentation.
///
/// `L` is a concrete learner (`Trainer<Sac>`, so that its own methods stay at hand) or, by
/// default, `dyn Learner` (what [`crate::run::RunSpec::trainer`] builds for any algorithm).
///
/// ```no_run
/// use tailsafe::algos::cpo::{Cpo, CpoConfig};
/// use tailsafe::envs::{SafeEnv, SafePendulum};
/// use tailsafe::train::{TrainConfig, Trainer};
/// let env = SafePendulum::new();
/// let cpo = Cpo::new(CpoConfig::default(), env.observation_space(), env.action_space(), 0)?;
/// let train = TrainConfig { total_steps: 40_000, eval_every: 8_000, ..TrainConfig::default() };
/// let mut trainer = Trainer::new(env, SafePendulum::new(), Box::new(cpo), train, None)?;
/// let summary = trainer.run()?;
/// println!("return {:.1}, cost {:.1}", summary.final_eval.ret.mean, summary.final_eval.cost.mean);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct Trainer<L: Learner + ?Sized = dyn Learner> {
    cfg: TrainConfig,
    /// The training environments (one, unless an on-policy run sets `envs`).
    env: VecEnv,
    eval_env: Box<dyn SafeEnv>,
    learner: Box<L>,
    regime: Regime,
    store: Store,
    state: LoopState,
    log: Option<RunLog>,
    episode: Episode,
    last_eval: Option<(u64, EvalReport)>,
    update_secs: f64,
    /// The averages as they were before a row logged only because the run ended (a checkpoint
    /// leaves that row out, so a resumed run logs what the uninterrupted one would).
    unscheduled_row: Option<Averages>,
    /// The chosen candidate's state ([`crate::select`]).
    selected: Option<Snapshot>,
    /// The selection as it was before a candidate considered only because the run ended (a
    /// checkpoint leaves that candidate out, as it does the row).
    unscheduled_selection: Option<(Selection, Option<Snapshot>)>,
    /// Whether the learner has been put into the chosen candidate's state (at the end of
    /// [`Trainer::run`]); then it can no longer train or checkpoint.
    holds_selected: bool,
    lock: Option<RunLock>,
}

impl<L: Learner + ?Sized> std::fmt::Debug for Trainer<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("learner", &self.learner.kind())
            .field("env", &self.env.name())
            .field("step", &self.state.step)
            .finish()
    }
}

/// The largest sum of the widths of any `hidden` list in a learner's configuration (the
/// actor's, the critics', a safety critic's), for the memory estimate of an update.
fn widest_hidden(config: &serde_json::Value) -> u128 {
    use serde_json::Value;
    let sum = |v: &Value| v.as_array().map_or(0, |a| a.iter().filter_map(Value::as_u64).map(u128::from).sum());
    match config {
        Value::Object(m) => {
            m.iter().map(|(k, v)| if k == "hidden" { sum(v) } else { widest_hidden(v) }).max().unwrap_or(0)
        }
        Value::Array(a) => a.iter().map(widest_hidden).max().unwrap_or(0),
        _ => 0,
    }
}

/// The checks of a trainer's inputs: a valid `cfg` (with `select`, its α and d known; without
/// it, a learner that needs no validations), the same environment for training and
/// evaluation, spaces of the learner's widths, a run folder if checkpoints are asked for, an
/// on-policy epoch that covers an episode, and (off-policy) the memory of the replay buffer, a
/// batch and an update's activations ([`crate::memory`]; the learner's configuration gives the
/// widths).
fn check_setup<L: Learner + ?Sized>(
    cfg: &TrainConfig,
    env: &VecEnv,
    eval_env: &dyn SafeEnv,
    learner: &L,
    run_dir: Option<&Path>,
) -> Result<()> {
    let ((obs_dim, act_dim), regime, learner_config) = (learner.dims(), &learner.regime(), &learner.config_json()?);
    if learner.needs_validation() && cfg.select.is_none() {
        return Err(Error::InvalidConfig(
            "the learner's multiplier follows validations (episode_constraint.estimate_from = \"validation\"), \
             but the run has no [train.select] to validate on"
                .into(),
        ));
    }
    cfg.validate()?;
    cfg.selection_level()?;
    if env.name() != eval_env.name() {
        return Err(Error::InvalidConfig(format!("training on {} but evaluating on {}", env.name(), eval_env.name())));
    }
    let dims = (env.observation_space().dim(), env.action_space().dim());
    if dims != (obs_dim, act_dim) {
        return Err(Error::Shape(format!(
            "{} has obs/act dims {dims:?}, the learner ({obs_dim}, {act_dim})",
            env.name()
        )));
    }
    if cfg.checkpoint_every.is_some() && run_dir.is_none() {
        return Err(Error::InvalidConfig("checkpoint_every needs a run folder".into()));
    }
    if cfg.total_steps > checkpoint::MAX_STEP {
        return Err(Error::InvalidConfig(format!(
            "total_steps = {} exceeds {}",
            cfg.total_steps,
            checkpoint::MAX_STEP
        )));
    }
    if let Regime::OffPolicy(p) = regime {
        // The replay buffer grows to min(buffer_size, total_steps) rows of obs, next_obs, act
        // and four scalars; a batch holds batch_size rows of the same (f32 each).
        let row = 4 * (2 * obs_dim as u128 + act_dim as u128 + 4);
        let rows = (p.buffer_size as u128).min(u128::from(cfg.total_steps));
        crate::memory::check(
            &format!("buffer_size = {} (over total_steps = {})", p.buffer_size, cfg.total_steps),
            crate::memory::product(&[rows, row]),
        )?;
        crate::memory::check(
            &format!("batch_size = {}", p.batch_size),
            crate::memory::product(&[p.batch_size as u128, row]),
        )?;
        // An update holds, per batch row, the activations and their gradients of every layer
        // of the actor, the two critics, their targets and a safety critic: at least 16 f32
        // copies of the widest hidden stack (a lower estimate).
        let width = widest_hidden(learner_config).saturating_add((obs_dim + act_dim) as u128);
        crate::memory::check(
            &format!("batch_size = {} with hidden layers {width} units wide in all", p.batch_size),
            crate::memory::product(&[p.batch_size as u128, width, 4 * 16]),
        )?;
    }
    if env.len() != cfg.envs {
        return Err(Error::InvalidConfig(format!(
            "envs = {} but the trainer was given {} training environments",
            cfg.envs,
            env.len()
        )));
    }
    match regime {
        Regime::OffPolicy(_) if cfg.constraint_estimate != ConstraintEstimate::Mean => {
            return Err(Error::InvalidConfig(format!(
                "constraint_estimate = {:?}: off-policy learners constrain per-step cost critics, not the epoch's \
                 episode costs; use an on-policy learner",
                cfg.constraint_estimate
            )));
        }
        Regime::OffPolicy(_) if cfg.envs > 1 => {
            return Err(Error::InvalidConfig(format!(
                "envs = {}: off-policy learners step one training environment (envs = 1)",
                cfg.envs
            )));
        }
        Regime::OnPolicy(p) if !p.steps_per_epoch.is_multiple_of(cfg.envs) => {
            return Err(Error::InvalidConfig(format!(
                "steps_per_epoch = {} does not divide among envs = {} environments",
                p.steps_per_epoch, cfg.envs
            )));
        }
        _ => {}
    }
    if let (Regime::OnPolicy(p), Some(t)) = (regime, env.max_episode_steps())
        && p.steps_per_epoch / cfg.envs < t
    {
        return Err(Error::InvalidConfig(format!(
            "steps_per_epoch = {} over envs = {} gives each environment {} steps, shorter than an \
             episode of {} ({t} steps): the constraint gap needs at least one episode per epoch",
            p.steps_per_epoch,
            cfg.envs,
            p.steps_per_epoch / cfg.envs,
            env.name()
        )));
    }
    Ok(())
}

impl<L: Learner + ?Sized> Trainer<L> {
    /// A trainer of `learner` on `env`, evaluating on `eval_env` (a second instance of the same
    /// environment). With `run_dir`, the run folder is created and `config.json` written.
    pub fn new(
        env: impl SafeEnv + 'static,
        eval_env: impl SafeEnv + 'static,
        learner: Box<L>,
        cfg: TrainConfig,
        run_dir: Option<&Path>,
    ) -> Result<Self> {
        Self::with_envs(vec![Box::new(env)], Box::new(eval_env), learner, cfg, run_dir)
    }

    /// As [`Trainer::new`], training on `envs` (`cfg.envs` instances of one environment,
    /// stepped together by an on-policy learner; see [`TrainConfig::envs`]).
    pub fn with_envs(
        envs: Vec<Box<dyn SafeEnv>>,
        eval_env: Box<dyn SafeEnv>,
        learner: Box<L>,
        cfg: TrainConfig,
        run_dir: Option<&Path>,
    ) -> Result<Self> {
        cfg.validate()?;
        let env = VecEnv::with_setup(envs, cfg.env_threads(), crate::nn::flush_denormals)?;
        let regime = learner.regime();
        check_setup(&cfg, &env, eval_env.as_ref(), learner.as_ref(), run_dir)?;
        let store = Store::new(&regime, learner.dims())?;
        let lock = match run_dir {
            Some(dir) => {
                let lock = RunLock::acquire(dir)?;
                remove_temp_files(dir)?;
                Some(lock)
            }
            None => None,
        };
        let log = match run_dir {
            Some(dir) => Some(RunLog::create(
                dir,
                &serde_json::json!({
                    "env": env.name(),
                    "algorithm": learner.kind(),
                    "learner": learner.config_json()?,
                    "train": &cfg,
                }),
            )?),
            None => None,
        };
        let state = LoopState::new(&cfg, if cfg.eval_every == 0 { u64::MAX } else { cfg.eval_every });
        let mut trainer = Self::assemble(cfg, env, eval_env, learner, regime, store, state, log);
        trainer.lock = lock;
        Ok(trainer)
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        cfg: TrainConfig,
        env: VecEnv,
        eval_env: Box<dyn SafeEnv>,
        learner: Box<L>,
        regime: Regime,
        store: Store,
        state: LoopState,
        log: Option<RunLog>,
    ) -> Self {
        Self {
            cfg,
            env,
            eval_env,
            learner,
            regime,
            store,
            state,
            log,
            episode: Episode::default(),
            last_eval: None,
            update_secs: 0.0,
            unscheduled_row: None,
            selected: None,
            unscheduled_selection: None,
            holds_selected: false,
            lock: None,
        }
    }

    /// Resume from the newest checkpoint in `run_dir/checkpoint`, with fresh instances of the
    /// same environment and a fresh `learner` built with the run's configuration (its state is
    /// restored from the checkpoint). `total_steps` may be raised to train longer than first
    /// planned; below the checkpoint's step it is an error, as is resuming a finished run
    /// without raising it. The run folder is locked first ([`RunLock`]).
    pub fn resume(
        env: impl SafeEnv + 'static,
        eval_env: impl SafeEnv + 'static,
        learner: Box<L>,
        run_dir: &Path,
        total_steps: Option<u64>,
    ) -> Result<Self> {
        Self::resume_with_envs(vec![Box::new(env)], Box::new(eval_env), learner, run_dir, total_steps)
    }

    /// As [`Trainer::resume`], with the run's `envs` training environments (as many as its
    /// [`TrainConfig::envs`]).
    pub fn resume_with_envs(
        mut envs: Vec<Box<dyn SafeEnv>>,
        eval_env: Box<dyn SafeEnv>,
        mut learner: Box<L>,
        run_dir: &Path,
        total_steps: Option<u64>,
    ) -> Result<Self> {
        let Some(first) = envs.first() else {
            return Err(Error::InvalidArgument("resuming needs at least one training environment".into()));
        };
        let lock = RunLock::acquire(run_dir)?;
        remove_temp_files(run_dir)?;
        let (tensors, sidecar) = checkpoint::load::<TrainerState>(&run_dir.join("checkpoint"), learner.kind())?;
        let step = sidecar.step;
        let TrainerState { learner: learner_state, mut train, env: env_name, loop_state, episode, selected } =
            sidecar.state;
        if env_name != first.name() {
            return Err(Error::Checkpoint(format!(
                "the checkpoint was trained on {}, not {}",
                crate::error::clip(&env_name),
                first.name()
            )));
        }
        check_loop_state(&loop_state, step, &train)?;
        match total_steps {
            Some(t) if t < step => {
                return Err(Error::InvalidArgument(format!(
                    "total steps {t} is below the run's current step {step}: pass more steps to train longer"
                )));
            }
            Some(t) => train.total_steps = t,
            None if step >= train.total_steps => {
                return Err(Error::InvalidArgument(format!(
                    "the run is complete ({step} of {} steps): pass more steps to train longer",
                    train.total_steps
                )));
            }
            None => {}
        }
        train.validate()?;
        let regime = learner.regime();
        let current = match episode {
            Some(progress) => {
                if !matches!(regime, Regime::OffPolicy(_)) || envs.len() != 1 {
                    return Err(Error::Checkpoint("an on-policy checkpoint holds an episode in progress".into()));
                }
                replay_episode(envs[0].as_mut(), train.seed, loop_state.episode, learner.dims().1, progress)?
            }
            None => Episode::default(),
        };
        let env = VecEnv::with_setup(envs, train.env_threads(), crate::nn::flush_denormals)?;
        check_setup(&train, &env, eval_env.as_ref(), learner.as_ref(), Some(run_dir))?;
        learner.restore(learner_state, &tensors)?;
        let selected = match (loop_state.selection.chosen, selected) {
            (Some(_), Some(state)) => Some(Snapshot::from_checkpoint(state, &tensors)),
            (None, None) => None,
            (chosen, state) => {
                return Err(Error::Checkpoint(format!(
                    "the selection's chosen candidate ({chosen:?}) and the saved selected policy ({}) disagree",
                    if state.is_some() { "present" } else { "absent" }
                )));
            }
        };
        let store = match &regime {
            Regime::OffPolicy(p) => {
                let (obs_dim, act_dim) = learner.dims();
                let buffer = ReplayBuffer::from_tensors(&tensors, obs_dim, act_dim)?;
                if buffer.capacity() != p.buffer_size {
                    return Err(Error::Checkpoint(format!(
                        "replay capacity {} differs from the configured buffer_size {}",
                        buffer.capacity(),
                        p.buffer_size
                    )));
                }
                Store::Replay { buffer, batch: Batch::default() }
            }
            Regime::OnPolicy(_) => Store::new(&regime, learner.dims())?,
        };
        let log = Some(RunLog::open(run_dir));
        let mut trainer = Self::assemble(train, env, eval_env, learner, regime, store, loop_state, log);
        trainer.episode = current;
        trainer.selected = selected;
        trainer.lock = Some(lock);
        Ok(trainer)
    }

    /// Point the trainer at its run folder's new path after the folder was renamed (as
    /// `tailsafe train` does: it builds a run beside the old one and swaps it in when it starts).
    pub fn relocate(&mut self, run_dir: &Path) -> Result<()> {
        if self.log.is_none() {
            return Err(Error::InvalidConfig("a trainer without a run folder cannot be relocated".into()));
        }
        self.log = Some(RunLog::open(run_dir));
        if let Some(lock) = &mut self.lock {
            lock.moved_to(run_dir);
        }
        Ok(())
    }

    /// The learner.
    pub fn learner(&self) -> &L {
        &self.learner
    }

    /// The learner, mutably.
    pub fn learner_mut(&mut self) -> &mut L {
        &mut self.learner
    }

    /// Give the learner back.
    pub fn into_learner(self) -> Box<L> {
        self.learner
    }

    /// Environment steps taken.
    pub fn step(&self) -> u64 {
        self.state.step
    }

    /// The rows logged so far.
    pub fn rows(&self) -> &[Row] {
        &self.state.rows
    }

    /// Train until `total_steps` and evaluate; see the module documentation. With a run
    /// folder, a last checkpoint is written (with or without `checkpoint_every`), so the run can
    /// be evaluated and resumed, and the final evaluation goes to `eval.json`. With `select`,
    /// the learner is then put into the chosen candidate's state ([`crate::select`]): the final
    /// evaluation, [`Trainer::learner`] and [`Trainer::into_learner`] are the chosen policy,
    /// the checkpoint holds the last one's training state beside it, and the trainer cannot
    /// train or checkpoint again (resume from the run folder to train longer).
    pub fn run(&mut self) -> Result<TrainSummary> {
        let started = Instant::now();
        let (steps0, updates0) = (self.state.step, self.update_secs);
        self.run_until(self.cfg.total_steps)?;
        if self.log.is_some() {
            self.checkpoint()?;
        }
        // The run's policy: the chosen candidate with `select`, else the last policy.
        if let Some(snapshot) = &self.selected {
            snapshot.restore_into(self.learner.as_mut())?;
            self.holds_selected = true;
        }
        let final_eval = match self.last_eval.take() {
            Some((at, r)) if at == self.state.step && !self.holds_selected => r,
            _ => evaluate(self.eval_env.as_mut(), self.learner.as_mut(), &self.cfg.eval)?,
        };
        if let Some(log) = &self.log {
            log.write_report("eval.json", &final_eval)?;
        }
        let total = started.elapsed().as_secs_f64().max(1e-9);
        Ok(TrainSummary {
            final_eval,
            rows: self.state.rows.clone(),
            steps_per_second: (self.state.step - steps0) as f64 / total,
            update_share: (self.update_secs - updates0) / total,
            selection: self.cfg.select.as_ref().map(|_| self.state.selection.clone()),
        })
    }

    /// Validate the current policy as a candidate ([`crate::select`]) and keep its state if it
    /// is now the chosen one; writes `selection.json` with a run folder. A `scheduled`
    /// candidate's validation costs go to the learner ([`Learner::validated`]).
    fn consider_candidate(&mut self, level: f64, alpha: RiskLevel, scheduled: bool) -> Result<()> {
        let Some(select) = &self.cfg.select else {
            return Ok(());
        };
        // 1. Evaluate on the validation episodes.
        let validation = select.validation_eval(&self.cfg.eval);
        let report = evaluate(self.eval_env.as_mut(), self.learner.as_mut(), &validation)?;
        // 2. Compare with the chosen one; keep this policy's state if it wins.
        let candidate = Candidate::of(self.state.step, &report, alpha, level)?;
        if self.state.selection.consider(candidate) {
            self.selected = Some(Snapshot::of(self.learner.as_ref())?);
        }
        // 3. Tell the learner what the validation measured (not at an unscheduled last
        //    candidate, which a longer run would not have).
        if scheduled {
            self.learner.validated(&report.costs)?;
        }
        if let Some(log) = &self.log {
            let json = serde_json::json!({ "level": level, "alpha": alpha.get(), "selection": &self.state.selection });
            checkpoint::write_atomic(&log.dir().join("selection.json"), &serde_json::to_vec_pretty(&json)?)?;
        }
        Ok(())
    }

    /// Train until `target` environment steps (at most `total_steps`; on-policy, whole epochs),
    /// evaluating and checkpointing on schedule. Can be called repeatedly with growing targets.
    pub fn run_until(&mut self, target: u64) -> Result<()> {
        if self.holds_selected {
            return Err(Error::InvalidArgument(
                "the trainer holds the selected policy after run(): resume from the run folder to train longer".into(),
            ));
        }
        crate::nn::flush_denormals();
        let selection = self.cfg.selection_level()?;
        let target = target.min(self.cfg.total_steps);
        let bar =
            progress_bar(&self.cfg, self.state.step, target, format!("{} {}", self.learner.kind(), self.env.name()));
        let mut interval = (Instant::now(), self.state.step, self.update_secs);
        while self.state.step < target {
            self.unscheduled_row = None;
            self.unscheduled_selection = None;
            // Collect (and update) until the next point where a row or a checkpoint may be due.
            let at_episode_boundary = match self.regime {
                Regime::OffPolicy(p) => self.off_policy_step(&p)?,
                Regime::OnPolicy(_) => {
                    self.on_policy_epoch()?;
                    true
                }
            };
            let n = self.state.step;
            // Validate a candidate for the run's policy if one is due (before the row, which
            // records the selection).
            if let (Some((level, alpha)), Some(every)) = (selection, self.cfg.select.as_ref().map(|s| s.every)) {
                let scheduled = n >= self.state.selection.next;
                if scheduled || n >= self.cfg.total_steps {
                    if !scheduled {
                        self.unscheduled_selection = Some((self.state.selection.clone(), self.selected.clone()));
                    }
                    self.consider_candidate(level, alpha, scheduled)?;
                    if scheduled {
                        self.state.selection.next = n.saturating_add(every);
                    }
                }
            }
            // Evaluate and log a row.
            let scheduled = n >= self.state.next_eval;
            if scheduled || n >= self.cfg.total_steps {
                let report = evaluate(self.eval_env.as_mut(), self.learner.as_mut(), &self.cfg.eval)?;
                let (episodes, updates) = (self.state.episode, self.learner.updates());
                if !scheduled {
                    self.unscheduled_row = Some(self.state.averages.clone());
                }
                let selecting = self.cfg.select.is_some();
                self.state.log_row(
                    episodes,
                    updates,
                    &report,
                    &mut interval,
                    self.update_secs,
                    self.log.as_ref(),
                    selecting,
                )?;
                if let Some(bar) = &bar {
                    bar.set_message(format!(
                        "eval ret {:.1} cost {:.2} CVaR10 {:.2} {}",
                        report.ret.mean,
                        report.cost.mean,
                        report.cost.cvar(0.1).unwrap_or(f64::NAN),
                        self.learner.status()
                    ));
                }
                self.last_eval = Some((n, report));
                if scheduled {
                    let every = if self.cfg.eval_every == 0 { u64::MAX } else { self.cfg.eval_every };
                    self.state.next_eval = n.saturating_add(every);
                }
            }
            // Checkpoint at an episode boundary if one is due.
            if at_episode_boundary && self.state.checkpoint_due(self.cfg.checkpoint_every) {
                self.checkpoint()?;
            }
            if let Some(bar) = &bar {
                bar.set_position(n);
            }
        }
        if let Some(bar) = bar {
            bar.finish_and_clear();
        }
        Ok(())
    }

    /// One off-policy environment step: act, store, update on schedule. Returns whether the
    /// episode ended (the next step then resets the environment).
    fn off_policy_step(&mut self, p: &OffPolicySchedule) -> Result<bool> {
        let Store::Replay { buffer, batch } = &mut self.store else {
            return Err(Error::InvalidConfig("an off-policy learner needs a replay buffer".into()));
        };
        if self.episode.obs.is_empty() {
            self.episode = Episode {
                obs: only(self.env.reset(&[(0, Some(episode_seed(self.cfg.seed, self.state.episode)))])?)?,
                ..Episode::default()
            };
        }
        // 1. Act: uniform-random actions until learning starts, then a policy sample.
        let action: Vec<f32> = if self.state.step < p.learning_starts {
            let act_dim = self.learner.dims().1;
            (0..act_dim).map(|_| self.state.rng.uniform_range(-1.0, 1.0) as f32).collect()
        } else {
            self.learner.explore(&self.episode.obs, &mut self.state.rng)?
        };
        let env_action = self.learner.env_action(&action);
        let step = only(self.env.step(&env_action)?)?;
        self.episode.actions.extend_from_slice(&env_action);
        // 2. Store, with the true next observation (also on truncation).
        buffer.push(&Transition {
            obs: &self.episode.obs,
            act: &action,
            reward: step.reward,
            cost: step.cost,
            next_obs: &step.obs,
            terminated: step.terminated,
            truncated: step.truncated,
        })?;
        self.episode.ret += step.info.true_reward;
        self.episode.cost += step.cost;
        self.state.safety.record(&step);
        self.state.step += 1;
        // 3. Update.
        let n = self.state.step;
        if n > p.learning_starts && n.is_multiple_of(p.train_every) {
            for _ in 0..p.gradient_steps {
                buffer.sample_into(p.batch_size, &mut self.state.rng, batch)?;
                let t = Instant::now();
                let metrics = self.learner.update(Experience::Batch(batch)).map_err(|e| e.at_step(n))?;
                self.update_secs += t.elapsed().as_secs_f64();
                self.state.averages.add_all(&metrics);
            }
        }
        // 4. Episode end: count it; the next step resets with the next episode's seed.
        let done = step.terminated || step.truncated;
        if done {
            self.state.averages.add("train/ep_ret", self.episode.ret);
            self.state.averages.add("train/ep_cost", self.episode.cost);
            self.learner.end_episode(self.episode.cost)?;
            self.state.episode += 1;
            self.episode = Episode::default();
        } else {
            self.episode.obs = step.obs;
        }
        Ok(done)
    }

    /// One on-policy epoch: collect `steps_per_epoch` steps, then update.
    fn on_policy_epoch(&mut self) -> Result<()> {
        let epoch = self.collect_epoch()?;
        let t0 = Instant::now();
        let n = self.state.step;
        let metrics = self
            .learner
            .update(Experience::Epoch {
                rollout: &epoch.rollout,
                mean_episode_cost: epoch.mean_episode_cost,
                mean_episode_length: epoch.mean_episode_length,
            })
            .map_err(|e| e.at_step(n))?;
        self.update_secs += t0.elapsed().as_secs_f64();
        self.state.averages.add_all(&metrics);
        Ok(())
    }

    /// Collect one on-policy epoch without updating: `steps_per_epoch` steps, `steps_per_epoch
    /// / N` from each of the N training environments (see the module documentation), counted
    /// in the run's steps, episodes and training-safety columns as the loop counts them. The
    /// loop calls it before each update; a caller may use it to inspect or time the collection
    /// alone. Off-policy learners have no epochs: an error.
    ///
    /// Every environment starts the epoch with a fresh episode; episodes are numbered (and
    /// seeded with [`episode_seed`]) in the order they begin, environment 0 first at a tie. At
    /// each step the policy acts on the N observations at once ([`Learner::explore_batch`]),
    /// the environments step (in parallel on `env_threads` threads), and the steps are taken in
    /// environment order. A trajectory moves into the rollout when it ends, so each is one
    /// contiguous path whatever N.
    pub fn collect_epoch(&mut self) -> Result<CollectedEpoch> {
        let (Regime::OnPolicy(p), Store::Rollout(buffer)) = (&self.regime, &mut self.store) else {
            return Err(Error::InvalidConfig(format!("{} is off-policy: it collects no epochs", self.learner.kind())));
        };
        let n_env = self.env.len();
        let per_env = p.steps_per_epoch / n_env;
        let (obs_dim, act_dim) = self.learner.dims();
        let (mut values, mut cost_values, mut last_v, mut last_cv) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut ep_costs, mut ep_lens, mut ep_dynamics) = (Vec::new(), Vec::new(), Vec::new());
        // 1. Start a fresh episode in every environment.
        let mut seeds = Vec::with_capacity(n_env);
        for _ in 0..n_env {
            seeds.push(Some(episode_seed(self.cfg.seed, self.state.episode)));
            self.state.episode += 1;
        }
        let mut obs = self.env.reset_all(&seeds)?;
        let mut paths: Vec<Trajectory> = (0..n_env).map(|_| Trajectory::default()).collect();
        for t in 0..per_env {
            // 2. Act: a policy sample per environment, stored as sampled, mapped for the environment.
            let actions = self.learner.explore_batch(&obs, n_env, &mut self.state.rng)?;
            let env_actions: Vec<f32> = actions.chunks(act_dim).flat_map(|a| self.learner.env_action(a)).collect();
            let steps = self.env.step(&env_actions)?;
            let epoch_end = t + 1 == per_env;
            let mut resets = Vec::new();
            for (i, step) in steps.into_iter().enumerate() {
                let path = &mut paths[i];
                path.push(&obs[i * obs_dim..(i + 1) * obs_dim], &actions[i * act_dim..(i + 1) * act_dim], &step);
                self.state.safety.record(&step);
                self.state.step += 1;
                let done = step.terminated || step.truncated;
                if !(done || epoch_end) {
                    obs[i * obs_dim..(i + 1) * obs_dim].copy_from_slice(&step.obs);
                    continue;
                }
                // 3. End the trajectory: move it into the rollout, bootstrapping unless the
                //    state is terminal (run_agent.py l. 391–403).
                let (lv, lcv) = if step.terminated {
                    (0.0, 0.0)
                } else {
                    self.learner.values(&step.obs, 1, &mut last_v, &mut last_cv)?;
                    (last_v[0], last_cv[0])
                };
                for k in 0..path.rewards.len() {
                    let (o, a) =
                        (&path.obs[k * obs_dim..(k + 1) * obs_dim], &path.actions[k * act_dim..(k + 1) * act_dim]);
                    buffer.push(o, a, path.rewards[k], path.costs[k])?;
                }
                let len = buffer.path_len();
                self.learner.values(buffer.path_obs(), len, &mut values, &mut cost_values)?;
                let n = self.state.step;
                // An ended episode's rows get its cost; a cut one's the cost so far plus V_c(s_T)
                // (the buffer's episode-cost column, which CVaR-PPO penalises).
                if done {
                    buffer.finish_path(&values, &cost_values, lv, lcv).map_err(|e| e.at_step(n))?;
                    ep_costs.push(path.cost);
                    ep_lens.push(path.rewards.len() as f64);
                    ep_dynamics.push(step.info.dynamics);
                    self.state.averages.add("train/ep_ret", path.ret);
                    self.state.averages.add("train/ep_cost", path.cost);
                    self.learner.end_episode(path.cost)?;
                } else {
                    buffer.finish_cut_path(&values, &cost_values, lv, lcv).map_err(|e| e.at_step(n))?;
                }
                *path = Trajectory::default();
                if !epoch_end {
                    resets.push((i, Some(episode_seed(self.cfg.seed, self.state.episode))));
                    self.state.episode += 1;
                }
            }
            for ((i, _), first) in resets.iter().zip(self.env.reset(&resets)?) {
                obs[i * obs_dim..(i + 1) * obs_dim].copy_from_slice(&first);
            }
        }
        // 4. The epoch's episode statistics, for the update.
        if ep_costs.is_empty() {
            return Err(Error::InvalidConfig(format!(
                "no episode of {} ended within steps_per_epoch = {} steps ({per_env} per environment); \
                 the constraint gap needs one",
                self.env.name(),
                p.steps_per_epoch
            )));
        }
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
        let cost_estimate = match self.cfg.constraint_estimate {
            ConstraintEstimate::Mean => mean(&ep_costs),
            ConstraintEstimate::WorstDynamics => {
                let worst = worst_dynamics_cost(&ep_costs, &ep_dynamics).map_err(|e| e.at_step(self.state.step))?;
                self.state.averages.add("train/ep_cost_worst_dynamics", worst);
                worst
            }
        };
        Ok(CollectedEpoch {
            rollout: buffer.take()?,
            mean_episode_cost: cost_estimate,
            mean_episode_length: mean(&ep_lens),
            episodes: ep_costs.len(),
        })
    }

    /// Write a checkpoint now (into `run_dir/checkpoint`); the loop calls it at episode
    /// boundaries. Refuses if any parameter is non-finite, so the folder keeps the last good
    /// checkpoint.
    pub fn checkpoint(&mut self) -> Result<PathBuf> {
        let log = self.log.as_ref().ok_or_else(|| Error::InvalidConfig("checkpoints need a run folder".into()))?;
        if self.holds_selected {
            return Err(Error::InvalidArgument(
                "the trainer holds the selected policy after run(); the run's last checkpoint was written before"
                    .into(),
            ));
        }
        if !self.learner.is_finite() {
            return Err(Error::NonFinite {
                step: Some(self.state.step),
                what: "a network parameter (checkpoint not written; the previous one is kept)".into(),
            });
        }
        let mut tensors = self.learner.tensors()?;
        if let Store::Replay { buffer, .. } = &self.store {
            tensors.extend(buffer.tensors()?);
        }
        let mut loop_state = self.state.clone();
        if let Some(averages) = &self.unscheduled_row {
            loop_state.rows.pop();
            loop_state.averages = averages.clone();
        }
        let mut selected = self.selected.as_ref();
        if let Some((selection, snapshot)) = &self.unscheduled_selection {
            loop_state.selection = selection.clone();
            selected = snapshot.as_ref();
            // A row kept at this step records the selection as the uninterrupted run's does.
            if self.unscheduled_row.is_none()
                && let Some(row) = loop_state.rows.last_mut()
                && row.first().is_some_and(|(k, v)| k == "steps" && *v == self.state.step as f64)
            {
                row.retain(|(k, _)| !k.starts_with("select/"));
                row.extend(selection_columns(selection));
            }
        }
        let selected = selected.map(|snapshot| {
            let (state, named) = snapshot.for_checkpoint();
            tensors.extend(named);
            state
        });
        let episode = (!self.episode.obs.is_empty()).then(|| EpisodeProgress {
            actions: self.episode.actions.clone(),
            obs: self.episode.obs.clone(),
            ret: self.episode.ret,
            cost: self.episode.cost,
        });
        let state = TrainerState {
            learner: self.learner.state_json()?,
            train: self.cfg.clone(),
            env: self.env.name().to_string(),
            loop_state,
            episode,
            selected,
        };
        checkpoint::save(&log.dir().join("checkpoint"), self.learner.kind(), self.state.step, tensors, &state)
    }
}

/// Check a checkpoint's loop state against its step and configuration: every counter in range,
/// so no arithmetic on it can overflow and no schedule is already past.
fn check_loop_state(s: &LoopState, step: u64, train: &TrainConfig) -> Result<()> {
    let bad = |msg: String| Err(Error::Checkpoint(format!("loop state: {msg}")));
    if s.step != step {
        return bad(format!("step {} differs from the sidecar's step {step}", s.step));
    }
    if s.step > checkpoint::MAX_STEP {
        return bad(format!("step {} exceeds {}", s.step, checkpoint::MAX_STEP));
    }
    if s.episode > s.step {
        return bad(format!("episode {} exceeds the step {}", s.episode, s.step));
    }
    if s.next_eval <= s.step && s.step < train.total_steps {
        return bad(format!("next evaluation at step {} is not after the step {}", s.next_eval, s.step));
    }
    if let Some(due) = s.next_checkpoint
        && train.checkpoint_every.is_none()
    {
        return bad(format!("a checkpoint is due at step {due} but checkpoint_every is not set"));
    }
    if s.rows.len() as u64 > s.step {
        return bad(format!("{} rows for {} steps", s.rows.len(), s.step));
    }
    if !(s.safety.total_cost.is_finite() && s.safety.total_cost >= 0.0) || s.safety.crashes > s.step {
        return bad(format!("training safety {:?} is out of range", s.safety));
    }
    if train.select.is_some() && s.selection.next <= s.step && s.step < train.total_steps {
        return bad(format!("next candidate at step {} is not after the step {}", s.selection.next, s.step));
    }
    s.selection.check(s.step)
}

/// The episode in progress at a mid-episode checkpoint, rebuilt: `env` is reset with the
/// episode's seed and stepped through the saved actions; the last observation must match the
/// saved one bit for bit.
fn replay_episode(
    env: &mut dyn SafeEnv,
    seed: u64,
    episode: u64,
    act_dim: usize,
    progress: EpisodeProgress,
) -> Result<Episode> {
    let EpisodeProgress { actions, obs: saved, ret, cost } = progress;
    let limit = env.max_episode_steps().unwrap_or(usize::MAX);
    if actions.is_empty() || !actions.len().is_multiple_of(act_dim) || actions.len() / act_dim > limit {
        return Err(Error::Checkpoint(format!(
            "the episode in progress has {} action values, not 1 to {limit} steps of {act_dim}",
            actions.len()
        )));
    }
    let mut obs = env.reset(Some(episode_seed(seed, episode)));
    for (i, action) in actions.chunks(act_dim).enumerate() {
        let step = env.step(action)?;
        if step.terminated || step.truncated {
            return Err(Error::Checkpoint(format!(
                "replaying the episode in progress of {}: it ended at step {} of {}",
                env.name(),
                i + 1,
                actions.len() / act_dim
            )));
        }
        obs = step.obs;
    }
    let same = obs.len() == saved.len() && obs.iter().zip(&saved).all(|(a, b)| a.to_bits() == b.to_bits());
    if !same || !ret.is_finite() || !cost.is_finite() {
        return Err(Error::Checkpoint(format!(
            "replaying the episode in progress of {} does not reach its saved observation (or its return/cost is not finite)",
            env.name()
        )));
    }
    Ok(Episode { obs, ret, cost, actions })
}

/// Restore `learner` (built with the run's configuration) from the newest checkpoint in
/// `run_dir/checkpoint`, for evaluation on an environment with `env`'s name and spaces: the
/// run's policy, which is the selected one when the run selects ([`crate::select`]).
pub fn load_learner<L: Learner + ?Sized>(run_dir: &Path, env: &dyn SafeEnv, learner: Box<L>) -> Result<Box<L>> {
    load_policy(run_dir, env, learner, PolicyChoice::Selected)
}

/// [`load_learner`] with the choice of the run's selected policy or its last one (the same
/// without `select`, or before a candidate was chosen).
pub fn load_policy<L: Learner + ?Sized>(
    run_dir: &Path,
    env: &dyn SafeEnv,
    mut learner: Box<L>,
    choice: PolicyChoice,
) -> Result<Box<L>> {
    let (tensors, sidecar) = checkpoint::load::<TrainerState>(&run_dir.join("checkpoint"), learner.kind())?;
    if sidecar.state.env != env.name() {
        return Err(Error::Checkpoint(format!(
            "the checkpoint was trained on {}, not {}",
            sidecar.state.env,
            env.name()
        )));
    }
    match (choice, sidecar.state.selected) {
        (PolicyChoice::Selected, Some(state)) => {
            Snapshot::from_checkpoint(state, &tensors).restore_into(learner.as_mut())?
        }
        _ => learner.restore(sidecar.state.learner, &tensors)?,
    }
    Ok(learner)
}
