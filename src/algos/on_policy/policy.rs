//! CPO's policy: a diagonal Gaussian π(a|s) = N(μ(s), diag(σ²)) with a tanh-MLP mean μ and a
//! state-independent log-std ρ = log σ, initialised to −0.5 (openai/safety-starter-agents
//! 4151a28, `safe_rl/pg/network.py`, `mlp_gaussian_policy` l. 97–113).
//!
//! Actions are not squashed: the policy samples a = μ + σ·ε in the environment's own units and
//! the action sent to the environment is clipped to its box (the stored action, whose
//! likelihood the update uses, is the unclipped sample, as in the reference).
//!
//! The flat parameter vector θ of the trust-region step is the mean network's parameters
//! followed by ρ (the reference's `get_vars('pi')` order: the dense layers, then `log_std`).

use crate::envs::Rng;
use crate::nn::{Activation, Mlp, MlpSpec, Tape};
use crate::{Error, Result};
use rand_distr::{Distribution, StandardNormal};
use std::f64::consts::PI;

/// Re-initialise `net` as TensorFlow's `tf.layers.dense` does by default, which is what the
/// reference trains with: weights ~ U(−l, l) with l = √(6/(fan_in + fan_out)) (Glorot & Bengio
/// 2010, `glorot_uniform_initializer`), biases 0.
pub fn glorot_uniform(net: &mut Mlp, rng: &mut Rng) {
    let layers = net.layers().to_vec();
    let params = net.params_mut();
    for l in layers {
        let limit = (6.0 / (l.input + l.output) as f64).sqrt();
        for w in &mut params[l.weight..l.bias] {
            *w = rng.uniform_range(-limit, limit) as f32;
        }
        params[l.bias..l.bias + l.output].fill(0.0);
    }
}

/// The diagonal Gaussian policy; see the module documentation.
///
/// ```
/// use tailsafe::algos::cpo::GaussianPolicy;
/// use tailsafe::envs::Rng;
/// let policy = GaussianPolicy::new(3, 1, &[16, 16], -0.5, &mut Rng::seed_from(0))?;
/// assert_eq!(policy.log_std, vec![-0.5]);
/// assert_eq!(policy.num_params(), policy.mean.num_params() + 1);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct GaussianPolicy {
    /// The mean network μ(s): tanh hidden layers, a linear output of `act_dim` values.
    pub mean: Mlp,
    /// The log-std ρ, one per action dimension.
    pub log_std: Vec<f32>,
}

impl GaussianPolicy {
    /// A policy with Glorot-uniform mean weights (zero biases) and ρ = `log_std_init`.
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], log_std_init: f64, rng: &mut Rng) -> Result<Self> {
        let spec = MlpSpec::new(obs_dim, hidden, act_dim, Activation::Tanh)?;
        let mut mean = Mlp::new(spec, rng);
        glorot_uniform(&mut mean, rng);
        Ok(Self { mean, log_std: vec![log_std_init as f32; act_dim] })
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.mean.input_dim()
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.mean.output_dim()
    }

    /// Length of θ: the mean network's parameters plus one log-std per action dimension.
    pub fn num_params(&self) -> usize {
        self.mean.num_params() + self.log_std.len()
    }

    /// θ, flat: the mean network's parameters, then ρ.
    pub fn flat_params(&self) -> Vec<f32> {
        let mut p = self.mean.params().to_vec();
        p.extend_from_slice(&self.log_std);
        p
    }

    /// Set θ from a flat vector (the layout of [`GaussianPolicy::flat_params`]).
    ///
    /// # Shapes
    /// `theta`: `[num_params]`.
    pub fn set_flat_params(&mut self, theta: &[f32]) -> Result<()> {
        if theta.len() != self.num_params() {
            return Err(Error::Shape(format!("θ has {} values, the policy has {}", theta.len(), self.num_params())));
        }
        let n = self.mean.num_params();
        self.mean.params_mut().copy_from_slice(&theta[..n]);
        self.log_std.copy_from_slice(&theta[n..]);
        Ok(())
    }

    /// Whether every parameter is finite.
    pub fn is_finite(&self) -> bool {
        self.mean.is_finite() && self.log_std.iter().all(|v| v.is_finite())
    }

    /// The mean action of `batch` observations, recorded on `tape`.
    ///
    /// # Shapes
    /// `obs`: `[batch, obs_dim]`; result: `[batch, act_dim]`.
    pub fn mean_action<'t>(&self, obs: &[f32], batch: usize, tape: &'t mut Tape) -> &'t [f32] {
        self.mean.forward(obs, batch, tape)
    }

    /// A sample a = μ + σ·ε, ε ~ N(0, I) drawn from `rng`, written into `out`.
    ///
    /// # Shapes
    /// `mean`, `out`: `[act_dim]`.
    pub fn sample_into(&self, mean: &[f32], rng: &mut Rng, out: &mut Vec<f32>) {
        out.clear();
        out.extend(mean.iter().zip(&self.log_std).map(|(m, ls)| {
            let eps: f32 = StandardNormal.sample(rng);
            m + ls.exp() * eps
        }));
    }

    /// log π(a|s) of each row: Σ_j −½((a_j − μ_j)/σ_j)² − ρ_j − ½log 2π (the reference's
    /// `gaussian_likelihood`, `network.py` l. 43–45, without its ε in the denominator), in `f64`.
    ///
    /// # Shapes
    /// `mean`, `act`: `[batch, act_dim]`; `out`: `[batch]`.
    pub fn log_prob(&self, mean: &[f32], act: &[f32], out: &mut [f64]) {
        let d = self.act_dim();
        debug_assert_eq!(mean.len(), act.len(), "log_prob: mean and act");
        debug_assert_eq!(mean.len(), out.len() * d, "log_prob: out");
        let log_norm: f64 = self.log_std.iter().map(|ls| f64::from(*ls) + 0.5 * (2.0 * PI).ln()).sum();
        let inv_std: Vec<f64> = self.log_std.iter().map(|ls| (-f64::from(*ls)).exp()).collect();
        for (i, o) in out.iter_mut().enumerate() {
            let mut sq = 0.0;
            for j in 0..d {
                let z = (f64::from(act[i * d + j]) - f64::from(mean[i * d + j])) * inv_std[j];
                sq += z * z;
            }
            *o = -0.5 * sq - log_norm;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glorot_initialisation_bounds_and_zero_biases() {
        let p = GaussianPolicy::new(3, 1, &[64, 64], -0.5, &mut Rng::seed_from(2)).expect("policy");
        for &l in p.mean.layers() {
            let limit = (6.0 / (l.input + l.output) as f64).sqrt() as f32;
            let w = &p.mean.params()[l.weight..l.bias];
            assert!(w.iter().all(|x| x.abs() <= limit));
            assert!(w.iter().any(|x| x.abs() > 0.9 * limit), "uses the whole range");
            assert!(p.mean.params()[l.bias..l.bias + l.output].iter().all(|b| *b == 0.0));
        }
    }

    #[test]
    fn log_prob_is_the_diagonal_gaussian_density() {
        let mut p = GaussianPolicy::new(2, 2, &[3], -0.5, &mut Rng::seed_from(1)).expect("policy");
        p.log_std = vec![0.0, (2.0f32).ln()];
        let mean = [0.0f32, 1.0, 0.5, -1.0];
        let act = [1.0f32, 1.0, 0.5, 1.0];
        let mut out = [0.0; 2];
        p.log_prob(&mean, &act, &mut out);
        // Row 0: N(1; 0, 1)·N(1; 1, 4): −½ − ½log2π + (−log 2 − ½log 2π).
        let c = 0.5 * (2.0 * PI).ln();
        assert!((out[0] - (-0.5 - c - 2f64.ln() - c)).abs() < 1e-6, "{}", out[0]);
        // Row 1: N(0.5; 0.5, 1)·N(1; −1, 4): −c + (−½·(2/2)² − log 2 − c).
        assert!((out[1] - (-c - 0.5 - 2f64.ln() - c)).abs() < 1e-6, "{}", out[1]);
    }

    #[test]
    fn flat_params_round_trip_and_samples_follow_the_std() -> Result<()> {
        let mut p = GaussianPolicy::new(2, 1, &[4], -0.5, &mut Rng::seed_from(3))?;
        let mut theta = p.flat_params();
        *theta.last_mut().expect("log-std") = 0.25;
        theta[0] = 7.0;
        p.set_flat_params(&theta)?;
        assert_eq!((p.log_std[0], p.mean.params()[0]), (0.25, 7.0));
        assert!(p.set_flat_params(&theta[1..]).is_err());
        let mut rng = Rng::seed_from(4);
        let mut a = Vec::new();
        let (mut sum, mut sq, n) = (0.0f64, 0.0f64, 20_000);
        for _ in 0..n {
            p.sample_into(&[1.0], &mut rng, &mut a);
            sum += f64::from(a[0]);
            sq += f64::from(a[0]).powi(2);
        }
        let (m, var) = (sum / n as f64, sq / n as f64 - (sum / n as f64).powi(2));
        assert!((m - 1.0).abs() < 0.03 && (var.sqrt() - 0.25f64.exp()).abs() < 0.03, "{m} {var}");
        Ok(())
    }
}
