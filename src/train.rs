//! The training loop of the off-policy family (SAC, SAC-Lagrangian, WCSAC, Sauté SAC):
//! collect → store → update → evaluate, with a progress bar, a run folder and checkpoints.
//!
//! ## The loop
//! Each environment step: act (uniform-random actions during `learning_starts`, then a sample
//! from the policy), step the environment, store the transition (the true next observation,
//! `terminated` kept apart from `truncated`), and every `train_every` steps run
//! `gradient_steps` updates on batches from the replay buffer. Every `eval_every` steps the
//! policy is evaluated deterministically ([`crate::eval`]) and a row is appended to
//! `progress.csv`. Training episode `k` resets with a seed derived from the run's seed and `k`,
//! so a run is a function of its seed.
//!
//! ## The run folder
//! | file | contents |
//! |---|---|
//! | `config.json` | the learner's and the loop's configuration, the environment's name |
//! | `progress.csv` | one row per evaluation; columns in the table below |
//! | `eval.json` | the last evaluation's per-episode returns, costs, lengths and crashes, and its statistics |
//! | `checkpoint/` | the newest checkpoints ([`crate::checkpoint`]) |
//!
//! | column | meaning |
//! |---|---|
//! | `steps`, `episodes`, `updates` | counters at the evaluation |
//! | `metrics/ep_ret`, `metrics/ep_cost`, `metrics/ep_cost_cvar10`, … | the evaluation ([`EvalReport::metrics`]) |
//! | `train/ep_ret`, `train/ep_cost` | mean return and cost of the training episodes since the last row |
//! | `train/critic_loss`, `train/lambda`, `train/alpha`, … | means of the update metrics since the last row |
//! | `time/sps`, `time/update_share` | environment steps per second since the last row, and the share of that time spent in updates (these two vary from machine to machine; every other column is a function of the seed) |
//!
//! ## Checkpoints and resuming
//! With `checkpoint_every`, the loop checkpoints at the first episode end after every
//! `checkpoint_every` steps (at an episode end, the environment's next state is its seeded reset,
//! so nothing of the environment needs saving): the learner, its optimisers, the replay buffer,
//! the loop's counters, generators and unlogged averages. [`OffPolicyTrainer::resume`] continues
//! from the newest checkpoint exactly as the uninterrupted run would have.
//!
//! ## Divergence
//! A NaN or infinite loss or gradient stops training with [`Error::NonFinite`] naming the step
//! and the quantity; no checkpoint is written after it, so the folder keeps the last good one.
//!
//! ## Process-wide settings
//! The loop sets flush-to-zero on its own thread (and the learner's lanes have it), see
//! [`crate::nn::parallel`].

use crate::agent::Metrics;
use crate::algos::sac::{Sac, SacState};
use crate::buffer::{Batch, ReplayBuffer, Transition};
use crate::checkpoint;
use crate::envs::{Rng, SafeEnv};
use crate::eval::{EvalConfig, EvalReport, evaluate};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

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
        }
    }
}

impl TrainConfig {
    /// Check the values; errors name the field.
    pub fn validate(&self) -> Result<()> {
        if self.total_steps == 0 {
            return Err(Error::InvalidConfig("total_steps = 0 must be at least 1".into()));
        }
        if self.checkpoint_every == Some(0) {
            return Err(Error::InvalidConfig("checkpoint_every = 0 must be at least 1".into()));
        }
        if self.eval.episodes == 0 {
            return Err(Error::InvalidConfig("eval.episodes = 0 must be at least 1".into()));
        }
        self.eval.tail.validate()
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

/// Running means of the update metrics and of the training episodes between two rows.
/// Shared by the off-policy and the CPO loop.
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
/// buffers). Shared by the off-policy and the CPO loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct LoopState {
    pub(crate) step: u64,
    pub(crate) episode: u64,
    pub(crate) rng: Rng,
    pub(crate) averages: Averages,
    pub(crate) next_eval: u64,
    pub(crate) next_checkpoint: Option<u64>,
    pub(crate) rows: Vec<Row>,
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
        }
    }

    /// Log an evaluation row at step `self.step`: the counters, `report`'s metrics, the running
    /// means since the last row and the throughput since `interval` (its start time, step and
    /// update seconds), which is then restarted. Writes `progress.csv` if there is a log.
    pub(crate) fn log_row(
        &mut self,
        episodes: u64,
        updates: u64,
        report: &EvalReport,
        interval: &mut (Instant, u64, f64),
        update_secs: f64,
        log: Option<&RunLog>,
    ) -> Result<()> {
        let n = self.step;
        let (t0, s0, u0) = *interval;
        let secs = t0.elapsed().as_secs_f64().max(1e-9);
        let mut row: Row =
            vec![("steps".into(), n as f64), ("episodes".into(), episodes as f64), ("updates".into(), updates as f64)];
        row.extend(report.metrics());
        row.extend(self.averages.take());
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
                self.next_checkpoint = Some(self.step + every);
                true
            }
            _ => false,
        }
    }
}

/// The checks every training loop makes of its inputs: a valid `cfg`, the same environment
/// for training and evaluation, and a run folder if checkpoints are asked for.
pub(crate) fn check_setup<E: SafeEnv>(cfg: &TrainConfig, env: &E, eval_env: &E, run_dir: Option<&Path>) -> Result<()> {
    cfg.validate()?;
    if env.name() != eval_env.name() {
        return Err(Error::InvalidConfig(format!("training on {} but evaluating on {}", env.name(), eval_env.name())));
    }
    if cfg.checkpoint_every.is_some() && run_dir.is_none() {
        return Err(Error::InvalidConfig("checkpoint_every needs a run folder".into()));
    }
    Ok(())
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

/// What a checkpoint of the off-policy loop holds besides tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainerState {
    /// The learner's state.
    pub learner: SacState,
    /// The loop configuration.
    pub train: TrainConfig,
    /// The environment's name (resuming on another environment is an error).
    pub env: String,
    #[serde(rename = "loop")]
    loop_state: LoopStateWire,
}

/// Serialised [`LoopState`] (kept private: its fields are the loop's business).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct LoopStateWire(pub(crate) LoopState);

/// The result of a training run.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// The last evaluation (at `total_steps`).
    pub final_eval: EvalReport,
    /// Every logged row.
    pub rows: Vec<Row>,
    /// Environment steps per second over the whole run (wall clock).
    pub steps_per_second: f64,
    /// Share of the run's wall-clock time spent in updates.
    pub update_share: f64,
}

/// The seed of training episode `k` of a run seeded `seed` (SplitMix-style mixing, so runs
/// with nearby seeds do not share episodes, and training never replays the evaluation seeds).
pub fn episode_seed(seed: u64, k: u64) -> u64 {
    Rng::seed_from(seed ^ 0x7261_696e_5f65_7073).next_u64().wrapping_add(k.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// The off-policy training loop. See the module documentation.
pub struct OffPolicyTrainer<E: SafeEnv> {
    cfg: TrainConfig,
    env: E,
    eval_env: E,
    learner: Sac,
    buffer: ReplayBuffer,
    state: LoopState,
    log: Option<RunLog>,
    obs: Vec<f32>,
    ep_ret: f64,
    ep_cost: f64,
    batch: Batch,
    last_eval: Option<EvalReport>,
    update_secs: f64,
}

impl<E: SafeEnv> std::fmt::Debug for OffPolicyTrainer<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OffPolicyTrainer").field("step", &self.state.step).field("env", &self.env.name()).finish()
    }
}

impl<E: SafeEnv> OffPolicyTrainer<E> {
    /// A trainer of `learner` on `env`, evaluating on `eval_env` (a second instance of the same
    /// environment). With `run_dir`, the run folder is created and `config.json` written.
    pub fn new(env: E, eval_env: E, learner: Sac, cfg: TrainConfig, run_dir: Option<&Path>) -> Result<Self> {
        check_setup(&cfg, &env, &eval_env, run_dir)?;
        let lc = learner.config();
        let buffer = ReplayBuffer::new(lc.buffer_size, learner.obs_dim(), learner.act_dim())?;
        let log = match run_dir {
            Some(dir) => {
                Some(RunLog::create(dir, &serde_json::json!({ "env": env.name(), "learner": lc, "train": &cfg }))?)
            }
            None => None,
        };
        let state = LoopState::new(&cfg, if cfg.eval_every == 0 { u64::MAX } else { cfg.eval_every });
        Ok(Self::assemble(cfg, env, eval_env, learner, buffer, state, log))
    }

    /// A trainer from its parts, between episodes (the next `run_until` starts one).
    fn assemble(
        cfg: TrainConfig,
        env: E,
        eval_env: E,
        learner: Sac,
        buffer: ReplayBuffer,
        state: LoopState,
        log: Option<RunLog>,
    ) -> Self {
        Self {
            cfg,
            env,
            eval_env,
            learner,
            buffer,
            state,
            log,
            obs: Vec::new(),
            ep_ret: 0.0,
            ep_cost: 0.0,
            batch: Batch::default(),
            last_eval: None,
            update_secs: 0.0,
        }
    }

    /// Resume from the newest checkpoint in `run_dir/checkpoint`, with fresh instances of the
    /// same environment. `total_steps` may be raised to train longer than first planned.
    pub fn resume(env: E, eval_env: E, run_dir: &Path, total_steps: Option<u64>) -> Result<Self> {
        let (tensors, sidecar) = checkpoint::load::<TrainerState>(&run_dir.join("checkpoint"), "sac")?;
        let TrainerState { learner, mut train, env: env_name, loop_state } = sidecar.state;
        if env_name != env.name() {
            return Err(Error::Checkpoint(format!("the checkpoint was trained on {env_name}, not {}", env.name())));
        }
        if let Some(t) = total_steps {
            train.total_steps = t;
        }
        let sac = Sac::from_checkpoint(
            learner,
            &tensors,
            env.observation_space(),
            env.action_space(),
            env.max_episode_steps(),
        )?;
        let buffer = ReplayBuffer::from_tensors(&tensors, sac.obs_dim(), sac.act_dim())?;
        let t = Self::assemble(train, env, eval_env, sac, buffer, loop_state.0, Some(RunLog::open(run_dir)));
        t.buffer_capacity_check()?;
        Ok(t)
    }

    fn buffer_capacity_check(&self) -> Result<()> {
        if self.buffer.capacity() != self.learner.config().buffer_size {
            return Err(Error::Checkpoint(format!(
                "replay capacity {} differs from the configured buffer_size {}",
                self.buffer.capacity(),
                self.learner.config().buffer_size
            )));
        }
        Ok(())
    }

    /// The learner.
    pub fn learner(&self) -> &Sac {
        &self.learner
    }

    /// The learner, mutably.
    pub fn learner_mut(&mut self) -> &mut Sac {
        &mut self.learner
    }

    /// Give the learner back.
    pub fn into_learner(self) -> Sac {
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
    /// folder, the final evaluation goes to `eval.json` and, with `checkpoint_every`, a last
    /// checkpoint is written.
    pub fn run(&mut self) -> Result<TrainSummary> {
        let started = Instant::now();
        let (steps0, updates0) = (self.state.step, self.update_secs);
        self.run_until(self.cfg.total_steps)?;
        let final_eval = match self.last_eval.take() {
            Some(r) => r,
            None => evaluate(&mut self.eval_env, &mut self.learner, &self.cfg.eval)?,
        };
        if let Some(log) = &self.log {
            log.write_report("eval.json", &final_eval)?;
            if self.cfg.checkpoint_every.is_some() {
                self.checkpoint()?;
            }
        }
        let total = started.elapsed().as_secs_f64().max(1e-9);
        Ok(TrainSummary {
            final_eval,
            rows: self.state.rows.clone(),
            steps_per_second: (self.state.step - steps0) as f64 / total,
            update_share: (self.update_secs - updates0) / total,
        })
    }

    /// Train until `target` environment steps (at most `total_steps`), evaluating and
    /// checkpointing on schedule. Can be called repeatedly with growing targets.
    pub fn run_until(&mut self, target: u64) -> Result<()> {
        crate::nn::flush_denormals();
        let target = target.min(self.cfg.total_steps);
        let bar = self.progress_bar(target);
        let lc = self.learner.config().clone();
        let scale = self.learner.action_scale().clone();
        let act_dim = self.learner.act_dim();
        let mut interval = (Instant::now(), self.state.step, self.update_secs);
        if self.obs.is_empty() {
            self.obs = self.env.reset(Some(episode_seed(self.cfg.seed, self.state.episode)));
            self.ep_ret = 0.0;
            self.ep_cost = 0.0;
        }
        while self.state.step < target {
            // 1. Act: uniform-random actions until learning starts, then a policy sample.
            let action: Vec<f32> = if self.state.step < lc.learning_starts as u64 {
                (0..act_dim).map(|_| self.state.rng.uniform_range(-1.0, 1.0) as f32).collect()
            } else {
                self.learner.act_normalized(&self.obs, false, &mut self.state.rng)?
            };
            let step = self.env.step(&scale.to_env(&action))?;
            // 2. Store, with the true next observation (also on truncation).
            self.buffer.push(&Transition {
                obs: &self.obs,
                act: &action,
                reward: step.reward,
                cost: step.cost,
                next_obs: &step.obs,
                terminated: step.terminated,
                truncated: step.truncated,
            })?;
            self.ep_ret += step.info.true_reward;
            self.ep_cost += step.cost;
            self.state.step += 1;
            // 3. Update.
            let n = self.state.step;
            if n > lc.learning_starts as u64 && n.is_multiple_of(lc.train_every as u64) {
                for _ in 0..lc.gradient_steps {
                    self.buffer.sample_into(lc.batch_size, &mut self.state.rng, &mut self.batch)?;
                    let t = Instant::now();
                    let metrics = self.learner.update(&self.batch).map_err(|e| match e {
                        Error::NonFinite { what, .. } => Error::NonFinite { step: n, what },
                        other => other,
                    })?;
                    self.update_secs += t.elapsed().as_secs_f64();
                    self.state.averages.add_all(&metrics);
                }
            }
            let done = step.terminated || step.truncated;
            if done {
                self.state.averages.add("train/ep_ret", self.ep_ret);
                self.state.averages.add("train/ep_cost", self.ep_cost);
            }
            // 4. Evaluate and log a row.
            if n >= self.state.next_eval || n == self.cfg.total_steps {
                let report = evaluate(&mut self.eval_env, &mut self.learner, &self.cfg.eval)?;
                let episodes = self.state.episode + u64::from(done);
                let updates = self.learner.updates();
                self.state.log_row(episodes, updates, &report, &mut interval, self.update_secs, self.log.as_ref())?;
                if let Some(bar) = &bar {
                    bar.set_message(format!(
                        "eval ret {:.1} cost {:.2} CVaR10 {:.2} λ {:.3}",
                        report.ret.mean,
                        report.cost.mean,
                        report.cost.cvar(0.1).unwrap_or(f64::NAN),
                        self.learner.lambda()
                    ));
                }
                self.last_eval = Some(report);
                let every = if self.cfg.eval_every == 0 { u64::MAX } else { self.cfg.eval_every };
                self.state.next_eval = n.saturating_add(every);
            }
            // 5. Episode end: reset with the next episode's seed; checkpoint if one is due.
            if done {
                self.state.episode += 1;
                self.obs = self.env.reset(Some(episode_seed(self.cfg.seed, self.state.episode)));
                self.ep_ret = 0.0;
                self.ep_cost = 0.0;
                if self.state.checkpoint_due(self.cfg.checkpoint_every) {
                    self.checkpoint()?;
                }
            } else {
                self.obs = step.obs;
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

    /// Write a checkpoint now (into `run_dir/checkpoint`). Refuses if any parameter is
    /// non-finite, so the folder keeps the last good checkpoint.
    pub fn checkpoint(&mut self) -> Result<PathBuf> {
        let log = self.log.as_ref().ok_or_else(|| Error::InvalidConfig("checkpoints need a run folder".into()))?;
        if !self.learner.is_finite() {
            return Err(Error::NonFinite {
                step: self.state.step,
                what: "a network parameter (checkpoint not written; the previous one is kept)".into(),
            });
        }
        let mut tensors = self.learner.checkpoint_tensors()?;
        tensors.extend(self.buffer.tensors()?);
        let state = TrainerState {
            learner: self.learner.state(),
            train: self.cfg.clone(),
            env: self.env.name().to_string(),
            loop_state: LoopStateWire(self.state.clone()),
        };
        checkpoint::save(&log.dir().join("checkpoint"), "sac", self.state.step, tensors, &state)
    }

    fn progress_bar(&self, target: u64) -> Option<indicatif::ProgressBar> {
        progress_bar(&self.cfg, self.state.step, target, self.env.name().to_string())
    }
}

/// Load the policy of the newest checkpoint in `run_dir/checkpoint` (for evaluation), for an
/// environment with `env`'s spaces.
pub fn load_learner<E: SafeEnv + ?Sized>(run_dir: &Path, env: &E) -> Result<Sac> {
    let (tensors, sidecar) = checkpoint::load::<TrainerState>(&run_dir.join("checkpoint"), "sac")?;
    if sidecar.state.env != env.name() {
        return Err(Error::Checkpoint(format!(
            "the checkpoint was trained on {}, not {}",
            sidecar.state.env,
            env.name()
        )));
    }
    Sac::from_checkpoint(
        sidecar.state.learner,
        &tensors,
        env.observation_space(),
        env.action_space(),
        env.max_episode_steps(),
    )
}
