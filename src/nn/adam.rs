//! Adam over a flat parameter buffer: one fused, allocation-free pass per step.
//!
//! candle-nn's `AdamW` runs about a dozen allocating tensor ops per parameter tensor and keeps
//! its moments private (so they cannot be checkpointed); a fused loop over the flat buffer does
//! none of that, and its state is plain data ([`AdamState`]).
//!
//! The update is PyTorch's `torch.optim.Adam` (and candle-nn `AdamW` with weight decay 0),
//! Kingma & Ba (2015) Algorithm 1:
//! m ← β₁m + (1−β₁)g; v ← β₂v + (1−β₂)g²; θ ← θ − lr·(m/(1−β₁ᵗ)) / (√(v/(1−β₂ᵗ)) + ε).

use super::{Parallel, kernels};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// Adam hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// β₁ (PyTorch default 0.9).
    pub beta1: f64,
    /// β₂ (PyTorch default 0.999).
    pub beta2: f64,
    /// ε (PyTorch default 1e-8).
    pub eps: f64,
}

impl AdamConfig {
    /// PyTorch's defaults with learning rate `lr`.
    pub fn with_lr(lr: f64) -> Self {
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }

    /// Check the values (errors name the bad one).
    pub fn validate(&self, name: &str) -> Result<()> {
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(Error::InvalidConfig(format!("{name}: learning rate {} must be positive and finite", self.lr)));
        }
        for (field, b) in [("beta1", self.beta1), ("beta2", self.beta2)] {
            if !(0.0..1.0).contains(&b) {
                return Err(Error::InvalidConfig(format!("{name}: {field} = {b} must be in [0, 1)")));
            }
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(Error::InvalidConfig(format!("{name}: eps = {} must be positive", self.eps)));
        }
        Ok(())
    }
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self::with_lr(3e-4)
    }
}

/// The most steps an [`Adam`] takes: its bias corrections raise β to the power t as an `i32`.
pub const MAX_STEPS: u64 = i32::MAX as u64;

/// The optimiser's state: the moments and the step count (checkpointed, so a resumed run
/// continues exactly).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamState {
    /// First moments, one per parameter.
    pub m: Vec<f32>,
    /// Second moments, one per parameter.
    pub v: Vec<f32>,
    /// Steps taken.
    pub t: u64,
}

/// Adam over one flat parameter buffer.
///
/// ```
/// use tailsafe::nn::{Adam, AdamConfig};
/// let mut params = vec![1.0f32, -1.0];
/// let mut adam = Adam::new(AdamConfig::with_lr(0.1), params.len());
/// for _ in 0..100 {
///     let grads: Vec<f32> = params.iter().map(|p| 2.0 * p).collect(); // d/dp of p²
///     adam.step(&mut params, &grads)?;
/// }
/// assert!(params.iter().all(|p| p.abs() < 0.1));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    config: AdamConfig,
    state: AdamState,
}

impl Adam {
    /// Fresh state for `n` parameters.
    pub fn new(config: AdamConfig, n: usize) -> Self {
        Self { config, state: AdamState { m: vec![0.0; n], v: vec![0.0; n], t: 0 } }
    }

    /// The hyperparameters.
    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// The state (for checkpoints).
    pub fn state(&self) -> &AdamState {
        &self.state
    }

    /// Replace the state (from a checkpoint); its length must match.
    pub fn set_state(&mut self, state: AdamState) -> Result<()> {
        let n = self.state.m.len();
        if state.m.len() != n || state.v.len() != n {
            return Err(Error::Checkpoint(format!(
                "Adam state has {} / {} moments, expected {n}",
                state.m.len(),
                state.v.len()
            )));
        }
        if state.m.iter().chain(&state.v).any(|x| !x.is_finite()) || state.v.iter().any(|x| *x < 0.0) {
            return Err(Error::Checkpoint("Adam state has non-finite or negative second moments".into()));
        }
        if state.t > MAX_STEPS {
            return Err(Error::Checkpoint(format!("Adam step count t = {} exceeds {MAX_STEPS}", state.t)));
        }
        self.state = state;
        Ok(())
    }

    /// One step: `params -= lr · m̂ / (√v̂ + ε)`.
    ///
    /// If any gradient is NaN or infinite, nothing is changed (neither the parameters nor the
    /// moments) and an error is returned, so a diverging loss never poisons the weights.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) -> Result<()> {
        self.step_on(params, grads, None)
    }

    /// [`Adam::step`] with the two halves of the buffer updated on the two lanes of
    /// `parallel` (the update is elementwise, so the result is identical).
    pub fn step_parallel(&mut self, params: &mut [f32], grads: &[f32], parallel: &Parallel) -> Result<()> {
        self.step_on(params, grads, Some(parallel))
    }

    fn step_on(&mut self, params: &mut [f32], grads: &[f32], parallel: Option<&Parallel>) -> Result<()> {
        let n = self.state.m.len();
        if params.len() != n || grads.len() != n {
            return Err(Error::Shape(format!(
                "Adam over {n} parameters got {} parameters and {} gradients",
                params.len(),
                grads.len()
            )));
        }
        if !kernels::all_finite(grads) {
            let index = grads.iter().position(|g| !g.is_finite()).unwrap_or(0);
            return Err(Error::NonFinite {
                step: None,
                what: format!(
                    "gradient {index} is {} (Adam step {})",
                    grads.get(index).copied().unwrap_or(f32::NAN),
                    self.state.t + 1
                ),
            });
        }
        if self.state.t >= MAX_STEPS {
            return Err(Error::InvalidArgument(format!(
                "Adam step count t = {} cannot grow past {MAX_STEPS}",
                self.state.t
            )));
        }
        self.state.t += 1;
        let c = &self.config;
        let t = self.state.t as i32;
        let bias1 = 1.0 - c.beta1.powi(t);
        let bias2 = 1.0 - c.beta2.powi(t);
        // θ −= lr/bias1 · m / (√v/√bias2 + ε)
        let k = kernels::AdamStep {
            b1: c.beta1 as f32,
            b2: c.beta2 as f32,
            step_size: (c.lr / bias1) as f32,
            inv_sqrt_bias2: (1.0 / bias2.sqrt()) as f32,
            eps: c.eps as f32,
        };
        let AdamState { m, v, .. } = &mut self.state;
        match parallel {
            Some(p) if n >= 2 => {
                let half = n / 2;
                let (p0, p1) = params.split_at_mut(half);
                let (g0, g1) = grads.split_at(half);
                let (m0, m1) = m.split_at_mut(half);
                let (v0, v1) = v.split_at_mut(half);
                p.join(|| kernels::adam(k, p0, g0, m0, v0), || kernels::adam(k, p1, g1, m1, v1));
            }
            _ => kernels::adam(k, params, grads, m, v),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_adam_step_count_near_u64_max_is_an_error_not_an_overflow() {
        let mut adam = Adam::new(AdamConfig::with_lr(0.01), 1);
        let huge = AdamState { m: vec![0.0], v: vec![0.0], t: u64::MAX };
        let err = adam.set_state(huge).expect_err("t = u64::MAX");
        assert!(err.to_string().contains("18446744073709551615"), "{err}");
        adam.set_state(AdamState { m: vec![0.0], v: vec![0.0], t: MAX_STEPS }).expect("the bound itself");
        let err = adam.step(&mut [0.5], &[1.0]).expect_err("past the bound");
        assert!(err.to_string().contains("cannot grow"), "{err}");
    }

    #[test]
    fn matches_the_textbook_formula_in_f64() {
        let cfg = AdamConfig::with_lr(0.01);
        let mut adam = Adam::new(cfg, 1);
        let mut p = [0.5f32];
        let (mut m, mut v, mut q) = (0.0f64, 0.0f64, 0.5f64);
        for t in 1..=20 {
            let g = 2.0 * q - 0.3 + 0.1 * (t as f64).sin();
            adam.step(&mut p, &[g as f32]).expect("step");
            m = 0.9 * m + 0.1 * g;
            v = 0.999 * v + 0.001 * g * g;
            let mh = m / (1.0 - 0.9f64.powi(t));
            let vh = v / (1.0 - 0.999f64.powi(t));
            q -= 0.01 * mh / (vh.sqrt() + 1e-8);
        }
        assert!((p[0] as f64 - q).abs() < 1e-5, "{} vs {q}", p[0]);
    }

    #[test]
    fn a_nan_gradient_changes_nothing_and_is_reported() {
        let mut adam = Adam::new(AdamConfig::default(), 3);
        let mut p = [1.0f32, 2.0, 3.0];
        adam.step(&mut p, &[0.1, 0.1, 0.1]).expect("finite");
        let (before, state) = (p, adam.state().clone());
        let err = adam.step(&mut p, &[0.1, f32::NAN, 0.1]).expect_err("nan");
        assert!(err.to_string().contains("gradient 1 is NaN"), "{err}");
        assert_eq!(p, before);
        assert_eq!(adam.state(), &state);
        assert!(adam.step(&mut p, &[0.1, f32::INFINITY, 0.1]).is_err());
    }
}
