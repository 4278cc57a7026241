//! The safety layer of Dalal et al. 2018, "Safe Exploration in Continuous Action Spaces"
//! (arXiv:1801.08757), as a wrapper that works around any continuous learner.
//!
//! An environment exposes per-step constraint signals c_i(s), each safe while ≤ 0
//! ([`crate::envs::SafeEnv::constraint_signals`]; the drone's altitude and tilt margins, the
//! SafePendulum's angle margin). Before the learner starts, a linear model of each signal's next
//! value, c_i(s′) ≈ c_i(s) + w_i(s)ᵀa, is pretrained on random actions ([`model`]). At every
//! step the layer then replaces the learner's action a by the closest action whose predicted
//! signals stay ≤ C_i ([`projection`]): for one active constraint
//!
//! ```text
//! a* = a − λ*·w_i(s),   λ* = max(0, (c_i(s) + w_i(s)ᵀa − C_i) / (w_i(s)ᵀw_i(s)))
//! ```
//!
//! and, with several signals, the paper's rule corrects along the one with the largest λ
//! ([`ProjectionRule::MostViolated`]) or the whole quadratic program is solved
//! ([`ProjectionRule::Exact`]).
//!
//! [`SafetyLayer`] is an environment wrapper: the learner acts and learns as usual, and the
//! environment it sees executes the projected action. Every step says whether the layer
//! intervened ([`crate::envs::StepInfo::intervened`]); the trainer counts the interventions
//! (`train/interventions`) and evaluation reports them per episode. The layer applies wherever
//! the wrapped environment is used, in training and in evaluation. One difference from the
//! paper: there the layer sits on top of DDPG's actor and the policy gradient flows through the
//! projection; here the learner stores its own action and the projection is part of the
//! environment's dynamics, which is what lets one wrapper serve every learner (SAC, PPO, CPO…).
//!
//! ```
//! use std::sync::Arc;
//! use tailsafe::algos::safety_layer::{ConstraintModel, ModelConfig, SafetyLayer, SafetyLayerConfig};
//! use tailsafe::envs::{SafeEnv, SafePendulum};
//! let cfg = SafetyLayerConfig { model: ModelConfig { samples: 500, epochs: 2, ..ModelConfig::default() }, ..Default::default() };
//! let model = ConstraintModel::pretrain(&mut SafePendulum::new(), &cfg.model, 0)?;
//! let mut env = SafetyLayer::new(SafePendulum::new(), Arc::new(model), &cfg)?;
//! env.reset(Some(1));
//! let step = env.step(&[1.0])?;
//! assert_eq!(step.info.constraint_values.len(), 1);
//! # Ok::<(), tailsafe::Error>(())
//! ```

pub mod model;
pub mod projection;

pub use model::{ConstraintModel, ModelConfig, SignalFit};
pub use projection::{HalfSpace, Projection, ProjectionRule, project};

use crate::envs::{BoxSpace, ConstraintSignal, EnvError, EnvMode, SafeEnv, Step};
use crate::nn::Tape;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// The safety layer: its model, its projection rule and its thresholds (the `[safety_layer]`
/// section of a configuration file).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyLayerConfig {
    /// The linear constraint model and its pretraining.
    pub model: ModelConfig,
    /// How several signals are resolved. Default: the paper's most-violated rule.
    pub rule: ProjectionRule,
    /// C_i: keep each signal's predicted value ≤ C_i (one per signal; empty: 0 for every signal,
    /// the signals' own bound). A negative C_i keeps a margin.
    pub thresholds: Vec<f64>,
}

impl SafetyLayerConfig {
    /// Check every field; errors name it.
    pub fn validate(&self) -> Result<()> {
        self.model.validate()?;
        if let Some((i, t)) = self.thresholds.iter().enumerate().find(|(_, t)| !t.is_finite()) {
            return Err(Error::InvalidConfig(format!("safety_layer.thresholds[{i}] = {t} must be finite")));
        }
        Ok(())
    }
}

/// What a [`SafetyLayer`] did since it was built.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LayerStats {
    /// Steps taken through the layer.
    pub steps: u64,
    /// Steps whose action the layer changed.
    pub interventions: u64,
    /// Steps where the exact rule found no feasible action and fell back to the paper's rule.
    pub infeasible: u64,
    /// Steps where a signal predicted a violation that the action could not move.
    pub uncontrollable: u64,
}

/// An environment seen through a safety layer (see the module documentation).
pub struct SafetyLayer<E> {
    inner: E,
    model: Arc<ConstraintModel>,
    rule: ProjectionRule,
    thresholds: Vec<f64>,
    low: Vec<f64>,
    high: Vec<f64>,
    /// The observation of the current state (None before the first reset).
    obs: Option<Vec<f32>>,
    tape: Tape,
    stats: LayerStats,
}

impl<E: SafeEnv> SafetyLayer<E> {
    /// `inner` behind the layer of `model` (pretrained on an environment like `inner`) with the
    /// rule and thresholds of `cfg`. Errors when the shapes or the signals do not match.
    pub fn new(inner: E, model: Arc<ConstraintModel>, cfg: &SafetyLayerConfig) -> Result<Self> {
        cfg.validate()?;
        let signals = inner.constraint_signals().len();
        let dims = (inner.observation_space().dim(), inner.action_space().dim());
        if model.dims() != dims || model.signals() != signals {
            return Err(Error::InvalidConfig(format!(
                "the safety layer's model has (observation, action) widths {:?} and {} signals; {} has {dims:?} and \
                 {signals}",
                model.dims(),
                model.signals(),
                inner.name()
            )));
        }
        let thresholds = match cfg.thresholds.len() {
            0 => vec![0.0; signals],
            n if n == signals => cfg.thresholds.clone(),
            n => {
                return Err(Error::InvalidConfig(format!(
                    "safety_layer.thresholds has {n} values; {} has {signals} constraint signals ({})",
                    inner.name(),
                    inner.constraint_signals().iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
                )));
            }
        };
        let space = inner.action_space();
        let low = space.low.iter().map(|v| f64::from(*v)).collect();
        let high = space.high.iter().map(|v| f64::from(*v)).collect();
        Ok(Self {
            inner,
            model,
            rule: cfg.rule,
            thresholds,
            low,
            high,
            obs: None,
            tape: Tape::default(),
            stats: LayerStats::default(),
        })
    }

    /// The projection of `action` in the current state: the action the layer would execute.
    /// Errors before the first reset, and on an action of the wrong length or with a NaN.
    pub fn safe_action(&mut self, action: &[f32]) -> Result<Projection> {
        let clipped = self.inner.action_space().check_and_clip(action)?;
        let obs = self.obs.as_ref().ok_or(EnvError::NotReset)?;
        let values = self.inner.constraint_values();
        let lines = self.model.linearise(obs, &values, &mut self.tape)?;
        let constraints: Vec<HalfSpace> = lines
            .into_iter()
            .zip(&self.thresholds)
            .map(|((normal, at_zero), c)| HalfSpace { normal, bound: c - at_zero })
            .collect();
        let a: Vec<f64> = clipped.iter().map(|v| f64::from(*v)).collect();
        project(&a, &constraints, &self.low, &self.high, self.rule)
    }

    /// What the layer did so far.
    pub fn stats(&self) -> LayerStats {
        self.stats
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }
}

impl<E: SafeEnv> SafeEnv for SafetyLayer<E> {
    fn observation_space(&self) -> &BoxSpace {
        self.inner.observation_space()
    }

    fn action_space(&self) -> &BoxSpace {
        self.inner.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        let obs = self.inner.reset(seed);
        self.obs = Some(obs.clone());
        obs
    }

    /// Project `action` and step the inner environment with the result. A bad action is the
    /// inner environment's error; a model that produces a non-finite gradient is
    /// [`EnvError::NonFiniteState`], naming the signal.
    fn step(&mut self, action: &[f32]) -> std::result::Result<Step, EnvError> {
        let projection = match self.safe_action(action) {
            Ok(p) => p,
            Err(Error::Env(e)) => return Err(e),
            Err(e) => return Err(EnvError::NonFiniteState(format!("safety layer: {e}"))),
        };
        let safe: Vec<f32> = projection.action.iter().map(|v| *v as f32).collect();
        let mut step = self.inner.step(&safe)?;
        self.stats.steps += 1;
        self.stats.interventions += u64::from(projection.intervened);
        self.stats.infeasible += u64::from(projection.infeasible);
        self.stats.uncontrollable += u64::from(!projection.uncontrollable.is_empty());
        step.info.intervened |= projection.intervened;
        match &mut self.obs {
            Some(obs) => obs.clone_from(&step.obs),
            None => self.obs = Some(step.obs.clone()),
        }
        Ok(step)
    }

    fn max_episode_steps(&self) -> Option<usize> {
        self.inner.max_episode_steps()
    }

    fn name(&self) -> &str {
        self.inner.name()
    }

    fn set_mode(&mut self, mode: EnvMode) {
        self.inner.set_mode(mode);
    }

    fn constraint_signals(&self) -> &[ConstraintSignal] {
        self.inner.constraint_signals()
    }

    fn constraint_values(&self) -> Vec<f64> {
        self.inner.constraint_values()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::{Drone, Rng};

    fn drone_model(samples: usize) -> Result<ConstraintModel> {
        let cfg = ModelConfig { samples, ..ModelConfig::default() };
        ConstraintModel::pretrain(&mut Drone::with_defaults(), &cfg, 11)
    }

    #[test]
    fn the_wrapper_never_emits_an_out_of_bounds_or_nan_action() -> Result<()> {
        let model = Arc::new(drone_model(2000)?);
        for rule in [ProjectionRule::MostViolated, ProjectionRule::Exact] {
            // A margin of 0.3 m above the hazard band makes the layer intervene often.
            let cfg = SafetyLayerConfig { rule, thresholds: vec![-0.3, 0.0], ..Default::default() };
            let mut env = SafetyLayer::new(Drone::with_defaults(), model.clone(), &cfg)?;
            let mut rng = Rng::seed_from(5);
            env.reset(Some(2));
            let mut seen = 0;
            for t in 0..3000 {
                let scale = if t % 7 == 0 { 1e6 } else { 2.0 };
                let a: Vec<f32> = (0..2).map(|_| rng.uniform_range(-scale, scale) as f32).collect();
                let p = env.safe_action(&a)?;
                assert!(p.action.iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)), "{rule:?} {a:?} -> {p:?}");
                let step = env.step(&a)?;
                seen += usize::from(step.info.intervened);
                if step.done() {
                    env.reset(None);
                }
            }
            assert!(seen > 0 && env.stats().interventions == seen as u64, "{rule:?}: {seen} interventions");
            assert!(env.step(&[f32::NAN, 0.0]).is_err() && env.step(&[0.0]).is_err());
        }
        Ok(())
    }

    #[test]
    fn a_model_for_another_environment_is_refused_with_the_widths() -> Result<()> {
        let cfg = ModelConfig { samples: 200, epochs: 1, ..ModelConfig::default() };
        let model = Arc::new(ConstraintModel::pretrain(&mut crate::envs::SafePendulum::new(), &cfg, 0)?);
        let err = SafetyLayer::new(Drone::with_defaults(), model, &SafetyLayerConfig::default()).err();
        assert!(err.is_some_and(|e| e.to_string().contains("(3, 1)")));
        let err = ConstraintModel::pretrain(&mut crate::envs::Pendulum::new(), &cfg, 0).err();
        assert!(err.is_some_and(|e| e.to_string().contains("exposes none")));
        Ok(())
    }
}
