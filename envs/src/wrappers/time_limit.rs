//! [`TimeLimit`]: truncate episodes after a fixed number of steps.

use crate::{BoxSpace, EnvError, EnvMode, SafeEnv, Step};

/// Truncates an episode after `max_steps` steps: the last step has `truncated = true` and
/// keeps its true next observation, so learners still bootstrap from it (a time limit is not a
/// terminal state of the MDP). An inner limit that comes first still applies.
///
/// ```
/// use tailsafe_envs::{Pendulum, SafeEnv, TimeLimit};
/// let mut env = TimeLimit::new(Pendulum::new(), 3)?;
/// env.reset(Some(0));
/// assert!(!env.step(&[0.0])?.truncated);
/// assert!(!env.step(&[0.0])?.truncated);
/// let last = env.step(&[0.0])?;
/// assert!(last.truncated && !last.terminated);
/// assert!(env.step(&[0.0]).is_err());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug)]
pub struct TimeLimit<E> {
    inner: E,
    max_steps: usize,
    steps: usize,
    ended: Option<bool>,
}

impl<E: SafeEnv> TimeLimit<E> {
    /// Wrap `inner`, truncating after `max_steps` steps (which must be at least 1).
    pub fn new(inner: E, max_steps: usize) -> Result<Self, EnvError> {
        if max_steps == 0 {
            return Err(EnvError::InvalidConfig("TimeLimit max_steps is 0; it must be at least 1".into()));
        }
        Ok(Self { inner, max_steps, steps: 0, ended: None })
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    /// The wrapped environment, mutably.
    pub fn inner_mut(&mut self) -> &mut E {
        &mut self.inner
    }
}

impl<E: SafeEnv> SafeEnv for TimeLimit<E> {
    fn observation_space(&self) -> &BoxSpace {
        self.inner.observation_space()
    }

    fn action_space(&self) -> &BoxSpace {
        self.inner.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.steps = 0;
        self.ended = Some(false);
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        crate::check_running(self.ended)?;
        let mut step = self.inner.step(action)?;
        self.steps += 1;
        if self.steps >= self.max_steps && !step.terminated {
            step.truncated = true;
        }
        self.ended = Some(step.done());
        Ok(step)
    }

    fn max_episode_steps(&self) -> Option<usize> {
        Some(self.inner.max_episode_steps().map_or(self.max_steps, |m| m.min(self.max_steps)))
    }

    fn name(&self) -> &str {
        self.inner.name()
    }

    fn set_mode(&mut self, mode: EnvMode) {
        self.inner.set_mode(mode)
    }

    fn constraint_signals(&self) -> &[crate::ConstraintSignal] {
        self.inner.constraint_signals()
    }
    fn constraint_values(&self) -> Vec<f64> {
        self.inner.constraint_values()
    }
}
