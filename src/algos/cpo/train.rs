//! The on-policy training loop of CPO: collect an epoch → update → evaluate, with the run
//! folder, row scheme, checkpoints and divergence guard of the off-policy loop
//! ([`crate::train`]).
//!
//! ## The loop
//! Each epoch collects `steps_per_epoch` environment steps with actions sampled from the policy
//! (clipped to the action box for the environment, stored unclipped), as the reference's
//! `run_polopt_agent` does (openai/safety-starter-agents 4151a28, `safe_rl/pg/run_agent.py`
//! l. 365–412): a trajectory ends when the episode terminates (no bootstrap), is truncated
//! (bootstrap from V(s_T) and V_c(s_T)) or is cut by the end of the epoch (bootstrap too); an
//! epoch's last, cut episode is not counted in the episode statistics, and every epoch starts
//! with a fresh episode. Training episode `k` resets with [`episode_seed`]`(seed, k)`, so a run is
//! a function of its seeds. Then [`Cpo::update`] runs with the mean cost and length of the
//! episodes that ended in the epoch; at least one must end, so `steps_per_epoch` must cover an
//! episode.
//!
//! The run lasts ⌈total_steps/steps_per_epoch⌉ epochs. At the end of the first epoch after every
//! `eval_every` steps, and at the end of the last, the policy is evaluated deterministically on
//! the second environment ([`crate::eval::evaluate`]) and a row is appended to `progress.csv`,
//! with the columns of [`crate::train`]: `steps`, `episodes` (episodes begun), `updates`, the
//! evaluation's `metrics/*`, the means since the last row of `train/ep_ret`, `train/ep_cost`
//! (training episodes) and of the update metrics (`train/cpo_case`, `train/kl`, `train/lambda`,
//! `train/nu`, `train/surrogate_cost`, …; see [`Cpo::update`]), and `time/sps`,
//! `time/update_share`.
//!
//! ## Checkpoints and resuming
//! With `checkpoint_every`, the loop checkpoints at the end of the first epoch after every
//! `checkpoint_every` steps, and at the end of [`CpoTrainer::run`]. An epoch boundary is an
//! episode boundary and the rollout buffer is empty there, so a checkpoint holds only the
//! learner (weights, Adam moments, margin) and the loop (counters, the action-sampling
//! generator, the unlogged averages, the rows): [`CpoTrainer::resume`] continues exactly as the
//! uninterrupted run would have.
//!
//! ## Divergence
//! A non-finite gradient, step, loss or value estimate stops training with
//! [`Error::NonFinite`] naming the step and the quantity; no checkpoint is written after it.

use super::{Cpo, CpoState};
use crate::buffer::rollout::{GaeParams, RolloutBuffer};
use crate::checkpoint;
use crate::envs::SafeEnv;
use crate::eval::{EvalReport, evaluate};
use crate::train::{
    LoopState, LoopStateWire, Row, RunLog, TrainConfig, TrainSummary, check_setup, episode_seed, progress_bar,
};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The checkpoint kind of CPO runs.
const KIND: &str = "cpo";

/// What a CPO checkpoint holds besides tensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CpoTrainerState {
    /// The learner's state.
    pub learner: CpoState,
    /// The loop configuration.
    pub train: TrainConfig,
    /// The environment's name (resuming on another environment is an error).
    pub env: String,
    #[serde(rename = "loop")]
    loop_state: LoopStateWire,
}

/// The CPO training loop. See the module documentation.
///
/// ```no_run
/// use tailsafe::algos::cpo::{Cpo, CpoConfig, CpoTrainer};
/// use tailsafe::envs::{SafeEnv, SafePendulum};
/// use tailsafe::train::TrainConfig;
/// let env = SafePendulum::new();
/// let cpo = Cpo::new(CpoConfig::default(), env.observation_space(), env.action_space(), 0)?;
/// let train = TrainConfig { total_steps: 40_000, eval_every: 8_000, ..TrainConfig::default() };
/// let mut trainer = CpoTrainer::new(env, SafePendulum::new(), cpo, train, None)?;
/// let summary = trainer.run()?;
/// println!("return {:.1}, cost {:.1}", summary.final_eval.ret.mean, summary.final_eval.cost.mean);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct CpoTrainer<E: SafeEnv> {
    cfg: TrainConfig,
    env: E,
    eval_env: E,
    learner: Cpo,
    buffer: RolloutBuffer,
    state: LoopState,
    log: Option<RunLog>,
    last_eval: Option<(u64, EvalReport)>,
    update_secs: f64,
}

impl<E: SafeEnv> std::fmt::Debug for CpoTrainer<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CpoTrainer").field("step", &self.state.step).field("env", &self.env.name()).finish()
    }
}

fn rollout_buffer(learner: &Cpo) -> Result<RolloutBuffer> {
    let c = learner.config();
    let params = GaeParams { gamma: c.gamma, lam: c.lam, cost_gamma: c.cost_gamma, cost_lam: c.cost_lam };
    RolloutBuffer::new(c.steps_per_epoch, learner.obs_dim(), learner.act_dim(), params)
}

impl<E: SafeEnv> CpoTrainer<E> {
    /// A trainer of `learner` on `env`, evaluating on `eval_env` (a second instance of the same
    /// environment). With `run_dir`, the run folder is created and `config.json` written.
    pub fn new(env: E, eval_env: E, learner: Cpo, cfg: TrainConfig, run_dir: Option<&Path>) -> Result<Self> {
        check_setup(&cfg, &env, &eval_env, run_dir)?;
        let spe = learner.config().steps_per_epoch;
        if let Some(t) = env.max_episode_steps()
            && spe < t
        {
            return Err(Error::InvalidConfig(format!(
                "steps_per_epoch = {spe} is shorter than an episode of {} ({t} steps): \
                 the constraint gap needs at least one episode per epoch",
                env.name()
            )));
        }
        if env.observation_space().dim() != learner.obs_dim() || env.action_space().dim() != learner.act_dim() {
            return Err(Error::Shape(format!(
                "{} has obs/act dims ({}, {}), the learner ({}, {})",
                env.name(),
                env.observation_space().dim(),
                env.action_space().dim(),
                learner.obs_dim(),
                learner.act_dim()
            )));
        }
        let buffer = rollout_buffer(&learner)?;
        let log = match run_dir {
            Some(dir) => Some(RunLog::create(
                dir,
                &serde_json::json!({ "env": env.name(), "algorithm": "cpo", "learner": learner.config(), "train": &cfg }),
            )?),
            None => None,
        };
        let state = LoopState::new(
            &cfg,
            if cfg.eval_every == 0 { cfg.total_steps } else { cfg.eval_every.min(cfg.total_steps) },
        );
        Ok(Self { cfg, env, eval_env, learner, buffer, state, log, last_eval: None, update_secs: 0.0 })
    }

    /// Resume from the newest checkpoint in `run_dir/checkpoint`, with fresh instances of the
    /// same environment. `total_steps` may be raised to train longer than first planned.
    pub fn resume(env: E, eval_env: E, run_dir: &Path, total_steps: Option<u64>) -> Result<Self> {
        let (tensors, sidecar) = checkpoint::load::<CpoTrainerState>(&run_dir.join("checkpoint"), KIND)?;
        let CpoTrainerState { learner, mut train, env: env_name, loop_state } = sidecar.state;
        if env_name != env.name() {
            return Err(Error::Checkpoint(format!("the checkpoint was trained on {env_name}, not {}", env.name())));
        }
        if let Some(t) = total_steps {
            train.total_steps = t;
        }
        let cpo = Cpo::from_checkpoint(learner, &tensors, env.observation_space(), env.action_space())?;
        let buffer = rollout_buffer(&cpo)?;
        let mut state = loop_state.0;
        if train.eval_every == 0 || state.next_eval > train.total_steps {
            state.next_eval = train.total_steps;
        }
        Ok(Self {
            cfg: train,
            env,
            eval_env,
            learner: cpo,
            buffer,
            state,
            log: Some(RunLog::open(run_dir)),
            last_eval: None,
            update_secs: 0.0,
        })
    }

    /// The learner.
    pub fn learner(&self) -> &Cpo {
        &self.learner
    }

    /// The learner, mutably.
    pub fn learner_mut(&mut self) -> &mut Cpo {
        &mut self.learner
    }

    /// Give the learner back.
    pub fn into_learner(self) -> Cpo {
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

    /// Train for ⌈total_steps/steps_per_epoch⌉ epochs and evaluate; see the module
    /// documentation. With a run folder, the final evaluation goes to `eval.json` and, with
    /// `checkpoint_every`, a last checkpoint is written.
    pub fn run(&mut self) -> Result<TrainSummary> {
        let started = Instant::now();
        let (steps0, updates0) = (self.state.step, self.update_secs);
        self.run_until(self.cfg.total_steps)?;
        let final_eval = match self.last_eval.take() {
            Some((at, r)) if at == self.state.step => r,
            _ => evaluate(&mut self.eval_env, &mut self.learner, &self.cfg.eval)?,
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

    /// Train whole epochs until at least `target` environment steps (capped at the last epoch of
    /// the run), evaluating and checkpointing on schedule. Can be called repeatedly with growing
    /// targets.
    pub fn run_until(&mut self, target: u64) -> Result<()> {
        crate::nn::flush_denormals();
        let target = target.min(self.cfg.total_steps);
        let bar = self.progress_bar(target);
        let mut interval = (Instant::now(), self.state.step, self.update_secs);
        while self.state.step < target {
            self.run_epoch()?;
            let n = self.state.step;
            // Evaluate and log a row.
            if n >= self.state.next_eval || n >= self.cfg.total_steps {
                let report = evaluate(&mut self.eval_env, &mut self.learner, &self.cfg.eval)?;
                let (episodes, updates) = (self.state.episode, self.learner.updates());
                self.state.log_row(episodes, updates, &report, &mut interval, self.update_secs, self.log.as_ref())?;
                if let Some(bar) = &bar {
                    bar.set_message(format!(
                        "eval ret {:.1} cost {:.2} CVaR10 {:.2}",
                        report.ret.mean,
                        report.cost.mean,
                        report.cost.cvar(0.1).unwrap_or(f64::NAN),
                    ));
                }
                self.last_eval = Some((n, report));
                let every = if self.cfg.eval_every == 0 { u64::MAX } else { self.cfg.eval_every };
                self.state.next_eval = n.saturating_add(every).min(self.cfg.total_steps.max(n + 1));
            }
            // Checkpoint at the epoch boundary if one is due.
            if self.state.checkpoint_due(self.cfg.checkpoint_every) {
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

    /// One epoch: collect `steps_per_epoch` steps, then update.
    fn run_epoch(&mut self) -> Result<()> {
        let spe = self.learner.config().steps_per_epoch;
        let (mut values, mut cost_values, mut last_v, mut last_cv) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut ep_costs, mut ep_lens) = (Vec::new(), Vec::new());
        let mut obs = self.env.reset(Some(episode_seed(self.cfg.seed, self.state.episode)));
        self.state.episode += 1;
        let (mut ep_ret, mut ep_cost, mut ep_len) = (0.0f64, 0.0f64, 0usize);
        for t in 0..spe {
            // 1. Act: a policy sample, stored as sampled, clipped for the environment.
            let action = self.learner.sample_action(&obs, &mut self.state.rng)?;
            let step = self.env.step(&self.learner.clip(&action))?;
            self.buffer.push(&obs, &action, step.reward, step.cost)?;
            ep_ret += step.info.true_reward;
            ep_cost += step.cost;
            ep_len += 1;
            self.state.step += 1;
            let done = step.terminated || step.truncated;
            let epoch_end = t + 1 == spe;
            if !(done || epoch_end) {
                obs = step.obs;
                continue;
            }
            // 2. End the trajectory: bootstrap unless the state is terminal (run_agent.py l. 391–403).
            let (lv, lcv) = if step.terminated {
                (0.0, 0.0)
            } else {
                self.learner.values(&step.obs, 1, &mut last_v, &mut last_cv);
                (last_v[0], last_cv[0])
            };
            let len = self.buffer.path_len();
            self.learner.values(self.buffer.path_obs(), len, &mut values, &mut cost_values);
            self.buffer.finish_path(&values, &cost_values, lv, lcv).map_err(|e| self.at_step(e))?;
            if done {
                ep_costs.push(ep_cost);
                ep_lens.push(ep_len as f64);
                self.state.averages.add("train/ep_ret", ep_ret);
                self.state.averages.add("train/ep_cost", ep_cost);
            }
            if !epoch_end {
                obs = self.env.reset(Some(episode_seed(self.cfg.seed, self.state.episode)));
                self.state.episode += 1;
                (ep_ret, ep_cost, ep_len) = (0.0, 0.0, 0);
            }
        }
        // 3. Update with the epoch's episode statistics.
        if ep_costs.is_empty() {
            return Err(Error::InvalidConfig(format!(
                "no episode of {} ended within steps_per_epoch = {spe} steps; the constraint gap needs one",
                self.env.name()
            )));
        }
        let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
        let rollout = self.buffer.take()?;
        let t0 = Instant::now();
        let metrics = self.learner.update(&rollout, mean(&ep_costs), mean(&ep_lens)).map_err(|e| self.at_step(e))?;
        self.update_secs += t0.elapsed().as_secs_f64();
        self.state.averages.add_all(&metrics);
        Ok(())
    }

    /// An [`Error::NonFinite`] stamped with the current step.
    fn at_step(&self, e: Error) -> Error {
        match e {
            Error::NonFinite { what, .. } => Error::NonFinite { step: self.state.step, what },
            other => other,
        }
    }

    /// Write a checkpoint now (into `run_dir/checkpoint`); call it only at an epoch boundary
    /// (which is where the loop stops). Refuses if any parameter is non-finite, so the folder
    /// keeps the last good checkpoint.
    pub fn checkpoint(&mut self) -> Result<PathBuf> {
        let log = self.log.as_ref().ok_or_else(|| Error::InvalidConfig("checkpoints need a run folder".into()))?;
        if !self.learner.is_finite() {
            return Err(Error::NonFinite {
                step: self.state.step,
                what: "a network parameter (checkpoint not written; the previous one is kept)".into(),
            });
        }
        let state = CpoTrainerState {
            learner: self.learner.state(),
            train: self.cfg.clone(),
            env: self.env.name().to_string(),
            loop_state: LoopStateWire(self.state.clone()),
        };
        checkpoint::save(
            &log.dir().join("checkpoint"),
            KIND,
            self.state.step,
            self.learner.checkpoint_tensors()?,
            &state,
        )
    }

    fn progress_bar(&self, target: u64) -> Option<indicatif::ProgressBar> {
        progress_bar(&self.cfg, self.state.step, target, format!("CPO {}", self.env.name()))
    }
}

/// Load the policy of the newest CPO checkpoint in `run_dir/checkpoint` (for evaluation), for
/// an environment with `env`'s spaces.
pub fn load_learner<E: SafeEnv + ?Sized>(run_dir: &Path, env: &E) -> Result<Cpo> {
    let (tensors, sidecar) = checkpoint::load::<CpoTrainerState>(&run_dir.join("checkpoint"), KIND)?;
    if sidecar.state.env != env.name() {
        return Err(Error::Checkpoint(format!(
            "the checkpoint was trained on {}, not {}",
            sidecar.state.env,
            env.name()
        )));
    }
    Cpo::from_checkpoint(sidecar.state.learner, &tensors, env.observation_space(), env.action_space())
}
