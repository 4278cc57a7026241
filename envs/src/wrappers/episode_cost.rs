//! [`EpisodeCost`]: the observation augmented with the cost accumulated so far and the time left,
//! so that a constraint on the *episode* cost is a Markov problem.
//!
//! A constraint on a function of the whole episode's cost C_T = Σ_t c_t, such as its CVaR, is not
//! Markov in the inner environment's state: whether one more unit of cost matters depends on how
//! much the episode has already paid. With the accumulated cost C_t = Σ_{k<t} c_k and the time
//! left in the observation it is (the state augmentation of Bäuerle & Ott 2011, "Markov Decision
//! Processes with Average-Value-at-Risk criteria", and of Sauté RL, Sootla et al. 2022, whose
//! wrapper [`crate::Saute`] also reshapes the reward; this one does not).
//!
//! | | |
//! |---|---|
//! | observation | the inner observation, then C_t/`cost_scale`, then (T − t)/T |
//! | reset | C_0 = 0, t = 0 |
//! | step | C_{t+1} = C_t + c_t with c_t the inner cost; t + 1 |
//! | reward, cost, flags, info | passed through unchanged |
//!
//! So the observation after the last step of an episode shows the whole episode's cost C_T and a
//! time left of 0 (truncation at T) or more (termination).

use crate::{BoxSpace, EnvError, EnvMode, SafeEnv, Step};
use serde::{Deserialize, Serialize};

/// The wrapper's configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodeCostConfig {
    /// The accumulated cost is divided by this before it is observed (the episode-cost limit d is
    /// a natural choice: the feature is then 1 at the limit). Positive and finite.
    pub cost_scale: f64,
    /// T, the episode length of the time-left feature; `None` takes the inner environment's
    /// `max_episode_steps`.
    pub max_episode_steps: Option<usize>,
}

impl Default for EpisodeCostConfig {
    fn default() -> Self {
        Self { cost_scale: 1.0, max_episode_steps: None }
    }
}

/// The inner environment with the accumulated cost and the time left appended to every
/// observation. See the module documentation.
///
/// ```
/// use tailsafe_envs::{EpisodeCost, EpisodeCostConfig, SafeEnv, SafePendulum};
/// let mut env = EpisodeCost::new(SafePendulum::new(), EpisodeCostConfig { cost_scale: 30.0, ..Default::default() })?;
/// let obs = env.reset(Some(0));
/// assert_eq!(obs.len(), 3 + 2);
/// assert_eq!(&obs[3..], &[0.0, 1.0]); // no cost yet, all the time left
/// let step = env.step(&[0.0])?;
/// assert_eq!(step.obs[4], 1.0 - 1.0 / 200.0);
/// # Ok::<(), tailsafe_envs::EnvError>(())
/// ```
#[derive(Debug)]
pub struct EpisodeCost<E> {
    inner: E,
    config: EpisodeCostConfig,
    episode_steps: usize,
    accumulated: f64,
    steps: usize,
    observation_space: BoxSpace,
}

impl<E: SafeEnv> EpisodeCost<E> {
    /// Wrap `inner`. Errors, naming the bad value: a `cost_scale` that is not positive and finite,
    /// T = 0, or no T at all.
    pub fn new(inner: E, config: EpisodeCostConfig) -> Result<Self, EnvError> {
        let scale = config.cost_scale;
        if !(scale > 0.0 && scale.is_finite()) {
            return Err(EnvError::InvalidConfig(format!(
                "EpisodeCost cost_scale is {scale}; it must be positive and finite"
            )));
        }
        let episode_steps = match config.max_episode_steps.or_else(|| inner.max_episode_steps()) {
            Some(0) => return Err(EnvError::InvalidConfig("EpisodeCost max_episode_steps (T) is 0".into())),
            Some(t) => t,
            None => {
                return Err(EnvError::InvalidConfig(format!(
                    "EpisodeCost needs the episode length T, but {:?} has no max_episode_steps; set \
                     EpisodeCostConfig::max_episode_steps",
                    inner.name()
                )));
            }
        };
        let inner_space = inner.observation_space();
        let mut low = inner_space.low.clone();
        let mut high = inner_space.high.clone();
        low.extend([0.0, 0.0]);
        high.extend([f32::INFINITY, 1.0]);
        Ok(Self {
            inner,
            config,
            episode_steps,
            accumulated: 0.0,
            steps: 0,
            observation_space: BoxSpace::new(low, high),
        })
    }

    /// C_t, the cost accumulated in the episode so far.
    pub fn accumulated_cost(&self) -> f64 {
        self.accumulated
    }

    /// The configuration.
    pub fn config(&self) -> &EpisodeCostConfig {
        &self.config
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    fn augment(&self, mut obs: Vec<f32>) -> Vec<f32> {
        let left = self.episode_steps.saturating_sub(self.steps) as f64 / self.episode_steps as f64;
        obs.push((self.accumulated / self.config.cost_scale) as f32);
        obs.push(left as f32);
        obs
    }
}

impl<E: SafeEnv> SafeEnv for EpisodeCost<E> {
    fn observation_space(&self) -> &BoxSpace {
        &self.observation_space
    }

    fn action_space(&self) -> &BoxSpace {
        self.inner.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        let obs = self.inner.reset(seed);
        self.accumulated = 0.0;
        self.steps = 0;
        self.augment(obs)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let mut step = self.inner.step(action)?;
        self.accumulated += step.cost;
        self.steps += 1;
        step.obs = self.augment(std::mem::take(&mut step.obs));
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

    fn constraint_signals(&self) -> &[crate::ConstraintSignal] {
        self.inner.constraint_signals()
    }
    fn constraint_values(&self) -> Vec<f64> {
        self.inner.constraint_values()
    }
}
