//! Choosing a run's policy among its training snapshots, on validation episodes.
//!
//! A constrained learner's last policy is one draw from a noisy process. The multiplier follows
//! the crash rate with a lag, so the policy at the last step can crash more often than the
//! constraint allows although policies a few thousand steps earlier kept it, or keep it at a
//! lower return than an earlier one. With [`SelectConfig`] in
//! [`TrainConfig::select`](crate::train::TrainConfig::select), the trainer:
//!
//! 1. evaluates the policy every `every` steps from `from` on, and at the run's last step, on
//!    `episodes` **validation** episodes: deterministic, test-mode resets from `seed`, apart
//!    from the seeds of every evaluation the run is reported on;
//! 2. keeps, as the run's policy, the candidate with the highest mean validation return among
//!    those whose validation CVaR_α of episode cost is at most d − `margin` (d: the run's cost
//!    limit, `eval.tail.limit`); when none qualifies, the candidate with the lowest validation
//!    CVaR_α.
//!
//! This is the candidate-selection step of Seldonian algorithms (Thomas et al. 2019,
//! "Preventing undesirable behavior of intelligent machines", Science 366): the choice sees only
//! the validation episodes, and the safety test is the final evaluation's upper confidence
//! bound ([`crate::risk::TailStats`]) on episodes the choice never saw. Taking the best of K
//! candidates on the same episodes biases the chosen one's validation CVaR low (the winner's
//! curse); `margin` absorbs some of it, and the final evaluation, not the validation, is what a
//! report may claim.
//!
//! What it costs: every validation episode is a flight. Their crashes are counted beside the
//! training crashes (`select/validation_crashes` in `progress.csv`), and a run that validates
//! 7 candidates on 1 000 episodes flies far more validation episodes than training ones.
//!
//! The trainer checkpoints the selection with the run (the candidates, and the chosen
//! candidate's learner state under tensor names prefixed `selected.`), so resuming continues it
//! exactly. After [`Trainer::run`](crate::train::Trainer::run) the trainer's learner is the
//! chosen policy, and [`load_learner`](crate::train::load_learner) loads it from the run
//! folder ([`PolicyChoice::Last`] loads the last one).

use crate::eval::EvalReport;
use crate::learner::Learner;
use crate::risk::RiskLevel;
use crate::{Error, Result};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// How a run chooses its policy among its snapshots (see the module documentation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelectConfig {
    /// The first candidate's step (on-policy: the first epoch end at or after it).
    pub from: u64,
    /// Steps between candidates (≥ 1); the run's last step is a candidate as well.
    pub every: u64,
    /// Validation episodes per candidate (the final evaluation's count is a good default: the
    /// selection's CVaR is then as precise as the report's).
    pub episodes: usize,
    /// Validation episode `i` resets with seed `seed + i`; the range must not overlap the
    /// run's evaluation seeds (checked against `eval`, and by `compare` against its final
    /// evaluation).
    pub seed: u64,
    /// The tail fraction α of the validation CVaR. `None`: the run's risk level, which
    /// [`RunSpec`](crate::run::RunSpec) fills in; a trainer built directly needs it set.
    pub risk_level: Option<RiskLevel>,
    /// A candidate qualifies at validation CVaR_α ≤ d − `margin` (≥ 0), d being the run's cost
    /// limit (`eval.tail.limit`, which [`RunSpec`](crate::run::RunSpec) fills in).
    pub margin: f64,
}

impl Default for SelectConfig {
    /// From step 0, every 10 000 steps, 1 000 validation episodes from seed 3 000 000 (apart from
    /// the trainer's evaluations at 10 000 and `compare`'s final evaluation at 1 000 000), no
    /// margin.
    fn default() -> Self {
        Self { from: 0, every: 10_000, episodes: 1000, seed: 3_000_000, risk_level: None, margin: 0.0 }
    }
}

impl SelectConfig {
    /// Check the values against the run's evaluation (`eval_seed` and `eval_episodes`, its
    /// episodes' seeds); errors name the field.
    pub fn validate(&self, eval_seed: u64, eval_episodes: usize) -> Result<()> {
        let bad = |msg: String| Err(Error::InvalidConfig(format!("select.{msg}")));
        if self.every == 0 {
            return bad("every = 0 must be at least 1".into());
        }
        if self.episodes == 0 {
            return bad("episodes = 0 must be at least 1".into());
        }
        crate::eval::check_episodes(self.episodes)?;
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return bad(format!("margin = {} must be finite and ≥ 0", self.margin));
        }
        if overlap((self.seed, self.episodes), (eval_seed, eval_episodes)) {
            return bad(format!(
                "seed = {}: the validation episodes' seeds {}..{} overlap the evaluation's {}..{}",
                self.seed,
                self.seed,
                self.seed.saturating_add(self.episodes as u64),
                eval_seed,
                eval_seed.saturating_add(eval_episodes as u64)
            ));
        }
        Ok(())
    }

    /// [`SelectConfig::validate`], and the level a candidate's validation CVaR must not exceed
    /// (d − `margin` for the run's cost limit d) with the tail fraction α; both must be known.
    pub fn resolve(&self, eval_seed: u64, eval_episodes: usize, cost_limit: Option<f64>) -> Result<(f64, RiskLevel)> {
        self.validate(eval_seed, eval_episodes)?;
        let bad = |msg: String| Err(Error::InvalidConfig(format!("select.{msg}")));
        let Some(alpha) = self.risk_level else {
            return bad("risk_level is not set (a run's spec sets it to the run's risk level)".into());
        };
        let Some(d) = cost_limit else {
            return Err(Error::InvalidConfig(
                "select needs the run's cost limit d (eval.tail.limit; a run's spec sets it)".into(),
            ));
        };
        if self.margin > d {
            return bad(format!("margin = {} exceeds the cost limit d = {d}", self.margin));
        }
        Ok((d - self.margin, alpha))
    }

    /// The validation evaluation of a run evaluated by `eval`: this section's episodes and
    /// seeds, `eval`'s mode and tail statistics without bootstrap (only the point CVaR is used).
    pub fn validation_eval(&self, eval: &crate::eval::EvalConfig) -> crate::eval::EvalConfig {
        crate::eval::EvalConfig {
            episodes: self.episodes,
            seed: self.seed,
            deterministic: eval.deterministic,
            tail: crate::risk::TailStatsConfig { bootstrap_resamples: 0, ..eval.tail.clone() },
        }
    }
}

/// Whether the seed ranges `[a, a + n)` and `[b, b + m)` overlap.
pub fn overlap((a, n): (u64, usize), (b, m): (u64, usize)) -> bool {
    a < b.saturating_add(m as u64) && b < a.saturating_add(n as u64)
}

/// One candidate's validation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Candidate {
    /// The training step of the snapshot.
    pub step: u64,
    /// The mean validation return.
    pub ret: f64,
    /// The validation CVaR_α of episode cost.
    pub cvar: f64,
    /// The mean validation episode cost.
    pub mean_cost: f64,
    /// The validation episodes that crashed.
    pub crashes: u64,
    /// Whether `cvar` is at most the selection's level.
    pub qualified: bool,
}

impl Candidate {
    /// The candidate at `step` from its validation `report`: CVaR at `alpha`, qualified at
    /// CVaR ≤ `level`.
    pub fn of(step: u64, report: &EvalReport, alpha: RiskLevel, level: f64) -> Result<Self> {
        let cvar = crate::risk::cvar(&report.costs, alpha.get())?;
        Ok(Self {
            step,
            ret: report.ret.mean,
            cvar,
            mean_cost: report.cost.mean,
            crashes: report.crashed.iter().filter(|c| **c).count() as u64,
            qualified: cvar <= level,
        })
    }
}

/// The candidates so far and the chosen one (`selection.json` in a run folder).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Selection {
    /// Every candidate, in step order.
    pub candidates: Vec<Candidate>,
    /// The index in `candidates` of the chosen one.
    pub chosen: Option<usize>,
    /// The step at which the next scheduled candidate is due.
    pub next: u64,
}

impl Selection {
    /// A selection with no candidates whose first is due at `from`.
    pub fn new(from: u64) -> Self {
        Self { candidates: Vec::new(), chosen: None, next: from }
    }

    /// The chosen candidate.
    pub fn chosen(&self) -> Option<&Candidate> {
        self.chosen.and_then(|i| self.candidates.get(i))
    }

    /// The validation episodes that crashed, over every candidate.
    pub fn validation_crashes(&self) -> u64 {
        self.candidates.iter().map(|c| c.crashes).sum()
    }

    /// Add `candidate`; returns whether it is now the chosen one: a qualified candidate beats
    /// an unqualified one; between qualified ones the higher mean return wins (the later one at
    /// a tie); between unqualified ones the lower CVaR (the earlier one at a tie).
    pub fn consider(&mut self, candidate: Candidate) -> bool {
        let better = match self.chosen() {
            None => true,
            Some(best) => match (candidate.qualified, best.qualified) {
                (true, false) => true,
                (false, true) => false,
                (true, true) => candidate.ret >= best.ret,
                (false, false) => candidate.cvar < best.cvar,
            },
        };
        self.candidates.push(candidate);
        if better {
            self.chosen = Some(self.candidates.len() - 1);
        }
        better
    }

    /// Check a checkpoint's selection: the chosen index in range and the candidates in step
    /// order up to `step`.
    pub(crate) fn check(&self, step: u64) -> Result<()> {
        let bad = |msg: String| Err(Error::Checkpoint(format!("selection: {msg}")));
        if let Some(i) = self.chosen
            && i >= self.candidates.len()
        {
            return bad(format!("chosen candidate {i} of {}", self.candidates.len()));
        }
        if self.candidates.windows(2).any(|w| w[0].step >= w[1].step) || self.candidates.iter().any(|c| c.step > step) {
            return bad(format!("candidate steps are not increasing up to the step {step}"));
        }
        Ok(())
    }
}

/// Which policy of a run folder to load.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyChoice {
    /// The run's policy: the selected snapshot when the run selects ([`SelectConfig`]), else
    /// the last one.
    #[default]
    Selected,
    /// The policy at the newest checkpoint's step.
    Last,
}

/// A learner's complete state at one step, kept in memory.
#[derive(Clone, Debug)]
pub(crate) struct Snapshot {
    state: serde_json::Value,
    tensors: Vec<(String, Tensor)>,
}

/// The prefix of a snapshot's tensors in a checkpoint.
const PREFIX: &str = "selected.";

impl Snapshot {
    /// `learner`'s state now (deep copies of its tensors).
    pub(crate) fn of<L: Learner + ?Sized>(learner: &L) -> Result<Self> {
        let tensors = learner.tensors()?.into_iter().map(|(k, t)| Ok((k, t.copy()?))).collect::<Result<Vec<_>>>()?;
        Ok(Self { state: learner.state_json()?, tensors })
    }

    /// Put `learner` into this state.
    pub(crate) fn restore_into<L: Learner + ?Sized>(&self, learner: &mut L) -> Result<()> {
        let map: HashMap<String, Tensor> = self.tensors.iter().cloned().collect();
        learner.restore(self.state.clone(), &map)
    }

    /// The learner state and the tensors under their checkpoint names.
    pub(crate) fn for_checkpoint(&self) -> (serde_json::Value, impl Iterator<Item = (String, Tensor)> + '_) {
        (self.state.clone(), self.tensors.iter().map(|(k, t)| (format!("{PREFIX}{k}"), t.clone())))
    }

    /// The snapshot a checkpoint holds: its learner `state` and the tensors named with the
    /// prefix.
    pub(crate) fn from_checkpoint(state: serde_json::Value, tensors: &HashMap<String, Tensor>) -> Self {
        let tensors = tensors
            .iter()
            .filter_map(|(k, t)| k.strip_prefix(PREFIX).map(|name| (name.to_string(), t.clone())))
            .collect();
        Self { state, tensors }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candidate(step: u64, ret: f64, cvar: f64, level: f64) -> Candidate {
        Candidate { step, ret, cvar, mean_cost: cvar / 10.0, crashes: 0, qualified: cvar <= level }
    }

    #[test]
    fn the_best_qualified_return_wins_else_the_lowest_cvar() {
        let mut s = Selection::new(0);
        assert!(s.consider(candidate(1, 200.0, 12.0, 7.0)), "the first candidate is chosen");
        assert!(s.consider(candidate(2, 150.0, 9.0, 7.0)), "unqualified: a lower CVaR wins");
        assert!(!s.consider(candidate(3, 250.0, 9.5, 7.0)), "unqualified: a higher CVaR loses whatever its return");
        assert!(s.consider(candidate(4, 140.0, 6.9, 7.0)), "the first qualified one beats every unqualified one");
        assert!(!s.consider(candidate(5, 260.0, 8.0, 7.0)), "an unqualified one never beats a qualified one");
        assert!(s.consider(candidate(6, 170.0, 3.0, 7.0)), "qualified: a higher return wins");
        assert!(!s.consider(candidate(7, 160.0, 1.0, 7.0)), "qualified: a lower CVaR does not beat a higher return");
        assert!(s.consider(candidate(8, 170.0, 5.0, 7.0)), "qualified: the later one at a tie");
        assert_eq!(s.chosen().map(|c| c.step), Some(8));
        assert_eq!(s.candidates.len(), 8);
        s.check(8).expect("a consistent selection");
        assert!(s.check(7).is_err(), "a candidate after the checkpoint's step");
    }

    #[test]
    fn resolve_checks_every_field_and_names_it() {
        let ok = SelectConfig { risk_level: Some(RiskLevel::TENTH), margin: 3.0, ..SelectConfig::default() };
        let (level, alpha) = ok.resolve(10_000, 10, Some(10.0)).expect("valid");
        assert_eq!((level, alpha.get()), (7.0, 0.1));
        let err = |c: SelectConfig, limit: Option<f64>| c.resolve(10_000, 10, limit).expect_err("invalid").to_string();
        assert!(err(SelectConfig { every: 0, ..ok.clone() }, Some(10.0)).contains("every = 0"));
        assert!(err(SelectConfig { episodes: 0, ..ok.clone() }, Some(10.0)).contains("episodes = 0"));
        assert!(err(SelectConfig { margin: f64::NAN, ..ok.clone() }, Some(10.0)).contains("margin = NaN"));
        assert!(err(SelectConfig { margin: 11.0, ..ok.clone() }, Some(10.0)).contains("exceeds the cost limit"));
        assert!(err(SelectConfig { seed: 10_005, ..ok.clone() }, Some(10.0)).contains("overlap"));
        assert!(err(SelectConfig { risk_level: None, ..ok.clone() }, Some(10.0)).contains("risk_level"));
        assert!(err(ok.clone(), None).contains("cost limit"));
        assert!(!overlap((0, 10), (10, 5)) && overlap((0, 11), (10, 5)) && overlap((12, 1), (10, 5)));
    }
}
