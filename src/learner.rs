//! The [`Learner`] trait: what the one [`crate::train::Trainer`] needs from an algorithm.
//!
//! A learner never owns an environment. The trainer collects experience in one of two regimes
//! ([`Regime`]) and hands it over ([`Experience`]):
//!
//! | regime | collection | update | algorithms |
//! |---|---|---|---|
//! | [`Regime::OffPolicy`] | one environment step at a time into a replay buffer; uniform-random actions during warm-up | every `train_every` steps, `gradient_steps` updates on sampled [`Batch`]es | SAC, SAC-Lagrangian, WCSAC, Sauté SAC |
//! | [`Regime::OnPolicy`] | an epoch of `steps_per_epoch` steps, each trajectory closed with GAE | one update on the whole [`Rollout`] with the epoch's episode statistics | CPO, PPO, TRPO and their Lagrangian, PID, IPO, CRPO, RCPO, CVaR (CVaR-PPO) and Sauté variants |
//!
//! Actions come in two forms: the *stored* action (what the buffer keeps and the update sees:
//! SAC's squashed action in [−1, 1], CPO's unclipped Gaussian sample) and the *environment*
//! action ([`Learner::env_action`] maps one to the other).
//!
//! A new algorithm implements this trait, and [`crate::run::Algorithm`] names it; the trainer,
//! the command line and the comparison need no change.

use crate::agent::{Metrics, Policy};
use crate::buffer::Batch;
use crate::buffer::rollout::{GaeParams, Rollout};
use crate::envs::Rng;
use crate::{Error, Result};
use candle_core::Tensor;
use std::collections::HashMap;

/// The off-policy collection schedule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OffPolicySchedule {
    /// Steps with uniform-random stored actions in [−1, 1] before learning starts.
    pub learning_starts: u64,
    /// Run the updates every this many environment steps.
    pub train_every: u64,
    /// Updates per round.
    pub gradient_steps: usize,
    /// Rows per sampled batch.
    pub batch_size: usize,
    /// Replay capacity (transitions).
    pub buffer_size: usize,
}

/// The on-policy collection schedule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OnPolicySchedule {
    /// Environment steps per epoch (one update each).
    pub steps_per_epoch: usize,
    /// Discounts and GAE λs of reward and cost.
    pub gae: GaeParams,
}

/// How a learner's experience is collected.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Regime {
    /// Step by step into a replay buffer.
    OffPolicy(OffPolicySchedule),
    /// Epoch by epoch into a rollout buffer.
    OnPolicy(OnPolicySchedule),
}

/// What one update learns from.
#[derive(Clone, Copy, Debug)]
pub enum Experience<'a> {
    /// A replay batch (off-policy).
    Batch(&'a Batch),
    /// An epoch of trajectories with GAE (on-policy), and the mean cost and length of the
    /// episodes that ended in it.
    Epoch {
        /// The epoch's rows.
        rollout: &'a Rollout,
        /// Mean episode cost of the episodes that ended in the epoch.
        mean_episode_cost: f64,
        /// Their mean length.
        mean_episode_length: f64,
    },
}

/// An algorithm, as the trainer sees it. See the module documentation.
pub trait Learner: Policy {
    /// The algorithm's checkpoint kind (`"sac"`, `"cpo"`): loading a checkpoint into another
    /// kind is an error.
    fn kind(&self) -> &'static str;

    /// Observation and action widths.
    fn dims(&self) -> (usize, usize);

    /// How experience is collected.
    fn regime(&self) -> Regime;

    /// Updates done so far.
    fn updates(&self) -> u64;

    /// A training action for `obs` (the stored form), sampled with `rng`.
    fn explore(&mut self, obs: &[f32], rng: &mut Rng) -> Result<Vec<f32>>;

    /// Training actions for `batch` observations at once (an on-policy trainer's N
    /// environments), drawn row after row with `rng`. The default calls [`Learner::explore`]
    /// on each row; learners may run one batched forward pass instead.
    ///
    /// # Shapes
    /// `obs`: `[batch, obs_dim]`; result: `[batch, act_dim]` (stored form).
    fn explore_batch(&mut self, obs: &[f32], batch: usize, rng: &mut Rng) -> Result<Vec<f32>> {
        if batch == 0 || !obs.len().is_multiple_of(batch) {
            return Err(Error::Shape(format!("{} observation values do not make {batch} rows", obs.len())));
        }
        let mut out = Vec::new();
        for row in obs.chunks(obs.len() / batch) {
            out.extend(self.explore(row, rng)?);
        }
        Ok(out)
    }

    /// The environment's action for a stored action.
    fn env_action(&self, stored: &[f32]) -> Vec<f32>;

    /// One update on `experience`; returns the metrics `train/*`. A non-finite loss or gradient
    /// is an [`Error::NonFinite`] (without a step: the trainer adds it).
    fn update(&mut self, experience: Experience<'_>) -> Result<Metrics>;

    /// The value estimates V(s) and V_c(s) of `batch` observations, for the on-policy regime's
    /// GAE and bootstraps.
    ///
    /// # Shapes
    /// `obs`: `[batch, obs_dim]`; `values`, `cost_values`: `[batch]`.
    fn values(&mut self, obs: &[f32], batch: usize, values: &mut Vec<f32>, cost_values: &mut Vec<f32>) -> Result<()> {
        let _ = (obs, batch, values, cost_values);
        Err(Error::InvalidArgument(format!("{} has no state-value estimates (it is not on-policy)", self.kind())))
    }

    /// The configuration, for the run folder's `config.json`.
    fn config_json(&self) -> Result<serde_json::Value>;

    /// Everything that is not a tensor, for a checkpoint's sidecar.
    fn state_json(&self) -> Result<serde_json::Value>;

    /// Every tensor (weights, optimiser moments), for a checkpoint.
    fn tensors(&self) -> Result<Vec<(String, Tensor)>>;

    /// Load what [`Learner::state_json`] and [`Learner::tensors`] wrote into this learner, which
    /// must have been built with the same configuration. Any mismatch is an error naming it, and
    /// on error the learner is left unchanged.
    fn restore(&mut self, state: serde_json::Value, tensors: &HashMap<String, Tensor>) -> Result<()>;

    /// A training episode ended with undiscounted episode cost `cost` (the trainer calls it for
    /// every training episode that terminated or was truncated, in order; not for an on-policy
    /// epoch's last, cut episode). Learners that constrain the episode cost itself keep their
    /// statistics here; the default ignores it.
    fn end_episode(&mut self, cost: f64) -> Result<()> {
        let _ = cost;
        Ok(())
    }

    /// The trainer validated the current policy for its policy selection ([`crate::select`]):
    /// `costs` are the episode costs of the validation episodes (called at every scheduled
    /// candidate, after the choice, not at an unscheduled last one). Learners whose multiplier
    /// follows validations keep them here; the default ignores them.
    fn validated(&mut self, costs: &[f64]) -> Result<()> {
        let _ = costs;
        Ok(())
    }

    /// Whether this learner needs [`Learner::validated`] (its multiplier follows validations):
    /// a trainer without `select` then refuses it.
    fn needs_validation(&self) -> bool {
        false
    }

    /// Whether every parameter is finite.
    fn is_finite(&self) -> bool;

    /// A short status for the progress bar (`λ 0.12`), empty if there is nothing to say.
    fn status(&self) -> String {
        String::new()
    }
}
