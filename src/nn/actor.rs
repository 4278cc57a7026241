//! The tanh-squashed Gaussian actor of SAC (Haarnoja et al. 2018, appendix C).
//!
//! The network maps an observation to `[μ, ρ]` (2·act_dim outputs); the log standard
//! deviation is `log σ = bound(ρ)`; an action is `a = tanh(u)`, `u = μ + σ·ε`, ε ~ N(0, I)
//! (the reparameterisation trick). Its log-density is the Gaussian's minus the tanh Jacobian,
//! `log π(a|s) = Σ_j [−½ε_j² − log σ_j − ½log 2π − 2(log 2 − u_j − softplus(−2u_j))]`,
//! the numerically stable form of `−log(1 − tanh²u)` used by WCSAC and Spinning Up.
//!
//! Actions live in [−1, 1]^act_dim; mapping them onto an environment's bounds is an affine map
//! outside the density (as stable-baselines3 does), so the entropy target −|A| keeps its meaning.

use super::{Adam, AdamConfig, Mlp, MlpSpec, Parallel, Tape, kernels};
use crate::{Error, Result};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// How the network's raw log-std output ρ becomes log σ.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum LogStdBounds {
    /// log σ = clamp(ρ, min, max); WCSAC, Spinning Up and stable-baselines3 use [−20, 2].
    Clip {
        /// Lower bound of log σ.
        min: f32,
        /// Upper bound of log σ.
        max: f32,
    },
    /// log σ = min + ½(max − min)(tanh ρ + 1); CleanRL uses [−5, 2] (from Denis Yarats' SAC).
    Tanh {
        /// Lower bound of log σ.
        min: f32,
        /// Upper bound of log σ.
        max: f32,
    },
}

impl Default for LogStdBounds {
    /// `Clip { min: −20, max: 2 }` (WCSAC `wc_sac/sac/wcsac.py`, `LOG_STD_MIN/MAX`).
    fn default() -> Self {
        LogStdBounds::Clip { min: -20.0, max: 2.0 }
    }
}

impl LogStdBounds {
    /// log σ = bound(ρ) and ∂log σ/∂ρ for each raw output ρ.
    fn apply(&self, raw: &[f32], log_std: &mut Vec<f32>, slope: &mut Vec<f32>) {
        log_std.clear();
        slope.clear();
        match *self {
            LogStdBounds::Clip { min, max } => {
                log_std.extend(raw.iter().map(|r| r.clamp(min, max)));
                slope.extend(raw.iter().map(|&r| if r > min && r < max { 1.0 } else { 0.0 }));
            }
            LogStdBounds::Tanh { min, max } => {
                log_std.extend_from_slice(raw);
                kernels::tanh_in_place(log_std);
                slope.extend(log_std.iter().map(|t| 0.5 * (max - min) * (1.0 - t * t)));
                for v in log_std.iter_mut() {
                    *v = min + 0.5 * (max - min) * (*v + 1.0);
                }
            }
        }
    }

    /// Check that min < max and both are finite.
    pub fn validate(&self) -> Result<()> {
        let (LogStdBounds::Clip { min, max } | LogStdBounds::Tanh { min, max }) = *self;
        if !(min.is_finite() && max.is_finite() && min < max) {
            return Err(Error::InvalidConfig(format!("log-std bounds [{min}, {max}] must be finite with min < max")));
        }
        Ok(())
    }
}

/// One batch of reparameterised samples from the actor, with what the backward pass needs.
#[derive(Clone, Debug, Default)]
pub struct ActorSample {
    /// The squashed actions a = tanh(u), `[batch, act_dim]`, in [−1, 1].
    pub action: Vec<f32>,
    /// log π(a|s), `[batch]`.
    pub log_prob: Vec<f32>,
    /// The Gaussian noise ε, `[batch, act_dim]`.
    pub noise: Vec<f32>,
    /// σ = exp(log σ), `[batch, act_dim]`.
    pub std: Vec<f32>,
    /// The raw log-std output ρ, `[batch, act_dim]`.
    pub raw_log_std: Vec<f32>,
    /// ∂L/∂[μ, ρ] for the network's backward pass, `[batch, 2·act_dim]`.
    d_out: Vec<f32>,
    /// μ, log σ, ∂log σ/∂ρ, u = μ + σε and softplus(−2u), `[batch, act_dim]` each.
    mu: Vec<f32>,
    log_std: Vec<f32>,
    log_std_slope: Vec<f32>,
    u: Vec<f32>,
    softplus: Vec<f32>,
}

/// The tanh-squashed Gaussian policy with its optimiser. See the module documentation.
#[derive(Clone, Debug)]
pub struct SquashedGaussianActor {
    /// The network `s ↦ [μ, ρ]`.
    pub net: Mlp,
    act_dim: usize,
    bounds: LogStdBounds,
    grads: Vec<f32>,
    adam: Adam,
}

const HALF_LOG_2PI: f32 = 0.918_938_5;
const LN_2: f32 = std::f32::consts::LN_2;

impl SquashedGaussianActor {
    /// An actor for `obs_dim` observations and `act_dim` actions with ReLU hidden layers.
    pub fn new<R: rand::Rng + ?Sized>(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        bounds: LogStdBounds,
        adam: AdamConfig,
        rng: &mut R,
    ) -> Result<Self> {
        bounds.validate()?;
        let net = Mlp::new(MlpSpec::new(obs_dim, hidden, 2 * act_dim, super::Activation::Relu)?, rng);
        let n = net.num_params();
        Ok(Self { net, act_dim, bounds, grads: vec![0.0; n], adam: Adam::new(adam, n) })
    }

    /// Action dimensions.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Observation dimensions.
    pub fn obs_dim(&self) -> usize {
        self.net.input_dim()
    }

    /// Draw a = tanh(μ + σε) for `batch` observations with the given noise ε, recording the
    /// forward pass on `tape` for [`SquashedGaussianActor::backward_step`].
    ///
    /// # Shapes
    /// `obs`: `[batch, obs_dim]`; `noise`: `[batch, act_dim]`.
    pub fn sample(&self, obs: &[f32], batch: usize, noise: &[f32], tape: &mut Tape, out: &mut ActorSample) {
        let d = self.act_dim;
        debug_assert_eq!(noise.len(), batch * d);
        let y = self.net.forward(obs, batch, tape);
        out.mu.clear();
        out.raw_log_std.clear();
        for row in y.chunks_exact(2 * d).take(batch) {
            out.mu.extend_from_slice(&row[..d]);
            out.raw_log_std.extend_from_slice(&row[d..]);
        }
        out.noise.clear();
        out.noise.extend_from_slice(noise);
        // log σ = bound(ρ), σ = exp(log σ), u = μ + σε, a = tanh u: each a pass over the batch
        // (tanh, exp and softplus are vectorised, with the C library's rounding).
        self.bounds.apply(&out.raw_log_std, &mut out.log_std, &mut out.log_std_slope);
        out.std.clone_from(&out.log_std);
        kernels::exp_in_place(&mut out.std);
        out.u.clear();
        out.u.extend(out.mu.iter().zip(&out.std).zip(noise).map(|((mu, std), eps)| mu + std * eps));
        out.action.clone_from(&out.u);
        kernels::tanh_in_place(&mut out.action);
        out.softplus.clear();
        out.softplus.extend(out.u.iter().map(|u| -2.0 * u));
        kernels::softplus_in_place(&mut out.softplus);
        // log π(a|s) = Σ_j [−½ε_j² − log σ_j − ½log 2π − 2(log 2 − u_j − softplus(−2u_j))].
        out.log_prob.clear();
        let rows = noise.chunks_exact(d).zip(out.log_std.chunks_exact(d)).zip(out.u.chunks_exact(d));
        out.log_prob.extend(rows.zip(out.softplus.chunks_exact(d)).map(|(((eps, log_std), u), sp)| {
            let terms = eps.iter().zip(log_std).zip(u).zip(sp);
            terms.fold(0.0f32, |logp, (((eps, log_std), u), sp)| {
                logp + (-0.5 * eps * eps - log_std - HALF_LOG_2PI - 2.0 * (LN_2 - u - sp))
            })
        }));
    }

    /// The deterministic action tanh(μ) for `batch` observations (evaluation).
    pub fn deterministic(&self, obs: &[f32], batch: usize, tape: &mut Tape, action: &mut Vec<f32>) {
        let d = self.act_dim;
        let y = self.net.forward(obs, batch, tape);
        action.clear();
        for row in y.chunks_exact(2 * d).take(batch) {
            action.extend_from_slice(&row[..d]);
        }
        kernels::tanh_in_place(action);
    }

    /// Backward pass of a loss `L(a, log π)` through a sample made by
    /// [`SquashedGaussianActor::sample`] on `tape`, given ∂L/∂a and ∂L/∂log π per row, then one
    /// Adam step.
    ///
    /// With u = μ + σε, a = tanh u: ∂log π/∂u = 2·tanh u and ∂log π/∂log σ = −1 (ε is fixed by
    /// the reparameterisation), so ∂L/∂μ = ∂L/∂u = ∂L/∂a·(1 − a²) + ∂L/∂log π·2a and
    /// ∂L/∂log σ = ∂L/∂u·σε − ∂L/∂log π.
    ///
    /// The backward pass and the Adam step use both lanes of `parallel`.
    ///
    /// # Shapes
    /// `obs`: `[batch, obs_dim]`; `d_action`: `[batch, act_dim]`; `d_log_prob`: `[batch]`.
    pub fn backward_step(
        &mut self,
        obs: &[f32],
        tape: &mut Tape,
        sample: &mut ActorSample,
        d_action: &[f32],
        d_log_prob: &[f32],
        parallel: &Parallel,
    ) -> Result<()> {
        let d = self.act_dim;
        let batch = sample.log_prob.len();
        debug_assert_eq!(d_action.len(), batch * d);
        sample.d_out.resize(batch * 2 * d, 0.0);
        for (i, &d_logp) in d_log_prob.iter().enumerate().take(batch) {
            for j in 0..d {
                let k = i * d + j;
                let a = sample.action[k];
                let du = d_action[k] * (1.0 - a * a) + d_logp * 2.0 * a;
                let d_log_std = du * sample.std[k] * sample.noise[k] - d_logp;
                sample.d_out[i * 2 * d + j] = du;
                sample.d_out[i * 2 * d + d + j] = d_log_std * sample.log_std_slope[k];
            }
        }
        self.net.backward_parallel(obs, tape, &sample.d_out, Some(&mut self.grads), None, parallel);
        self.adam.step_parallel(self.net.params_mut(), &self.grads, parallel).map_err(|e| match e {
            Error::NonFinite { what, .. } => Error::NonFinite { step: None, what: format!("actor: {what}") },
            other => other,
        })
    }

    /// The optimiser (for checkpoints).
    pub fn adam(&self) -> &Adam {
        &self.adam
    }

    /// The optimiser, mutably (for restoring checkpoints).
    pub fn adam_mut(&mut self) -> &mut Adam {
        &mut self.adam
    }

    /// Named tensors `{prefix}.*` of the network.
    pub fn tensors(&self, prefix: &str) -> Result<Vec<(String, Tensor)>> {
        self.net.tensors(prefix)
    }

    /// Load what [`SquashedGaussianActor::tensors`] wrote.
    pub fn load_tensors(&mut self, prefix: &str, tensors: &HashMap<String, Tensor>) -> Result<()> {
        self.net.load_tensors(prefix, tensors)
    }

    /// The log-std bounds.
    pub fn bounds(&self) -> LogStdBounds {
        self.bounds
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::Rng;
    use candle_core::{Device, Var};

    /// The vectorised passes of `sample` and `deterministic` give the bits of the per-element
    /// formula (as the actor computed it before them, with the same tanh, exp and softplus), on
    /// a batch whose length is not a multiple of the vector width, with raw outputs far outside
    /// the log-std bounds.
    #[test]
    fn sample_gives_the_bits_of_the_per_element_formula() -> Result<()> {
        use super::super::fdlibm::{expf, softplus, tanhf};
        for bounds in [LogStdBounds::Clip { min: -20.0, max: 2.0 }, LogStdBounds::Tanh { min: -5.0, max: 2.0 }] {
            let mut rng = Rng::seed_from(9);
            let mut actor = SquashedGaussianActor::new(3, 2, &[8], bounds, AdamConfig::with_lr(1e-3), &mut rng)?;
            for p in actor.net.params_mut() {
                *p *= 40.0;
            }
            let batch = 37;
            let obs: Vec<f32> = (0..batch * 3).map(|i| (i as f32 * 0.37).sin()).collect();
            let noise: Vec<f32> = (0..batch * 2).map(|i| 2.5 * (i as f32 * 0.91).cos()).collect();
            let mut tape = Tape::default();
            let mut s = ActorSample::default();
            actor.sample(&obs, batch, &noise, &mut tape, &mut s);
            let y = actor.net.forward(&obs, batch, &mut Tape::default()).to_vec();
            let mut deterministic = Vec::new();
            actor.deterministic(&obs, batch, &mut Tape::default(), &mut deterministic);
            let mut raw_range = (f32::INFINITY, f32::NEG_INFINITY);
            for i in 0..batch {
                let mut logp = 0.0f32;
                for j in 0..2 {
                    let (mu, raw, eps) = (y[i * 4 + j], y[i * 4 + 2 + j], noise[i * 2 + j]);
                    raw_range = (raw_range.0.min(raw), raw_range.1.max(raw));
                    let log_std = match bounds {
                        LogStdBounds::Clip { min, max } => raw.clamp(min, max),
                        LogStdBounds::Tanh { min, max } => min + 0.5 * (max - min) * (tanhf(raw) + 1.0),
                    };
                    let std = expf(log_std);
                    let u = mu + std * eps;
                    assert_eq!(s.action[i * 2 + j].to_bits(), tanhf(u).to_bits(), "{bounds:?} action[{i}, {j}]");
                    assert_eq!(s.std[i * 2 + j].to_bits(), std.to_bits(), "{bounds:?} std[{i}, {j}]");
                    assert_eq!(deterministic[i * 2 + j].to_bits(), tanhf(mu).to_bits(), "{bounds:?} tanh μ[{i}, {j}]");
                    logp += -0.5 * eps * eps - log_std - HALF_LOG_2PI - 2.0 * (LN_2 - u - softplus(-2.0 * u));
                }
                assert_eq!(s.log_prob[i].to_bits(), logp.to_bits(), "{bounds:?} log π[{i}]");
            }
            assert!(raw_range.0 < -20.0 && raw_range.1 > 2.0, "raw outputs {raw_range:?} should pass both bounds");
        }
        Ok(())
    }

    /// The log-density against candle autograd of the textbook formula
    /// log N(u; μ, σ) − log(1 − tanh²u), and the gradients of a loss through the sample.
    #[test]
    fn log_prob_and_gradients_match_candle_autograd() -> Result<()> {
        for bounds in [LogStdBounds::Clip { min: -20.0, max: 2.0 }, LogStdBounds::Tanh { min: -5.0, max: 2.0 }] {
            let mut rng = Rng::seed_from(5);
            let actor = SquashedGaussianActor::new(3, 2, &[16, 16], bounds, AdamConfig::with_lr(1e-3), &mut rng)?;
            let batch = 4;
            let obs: Vec<f32> = (0..batch * 3).map(|i| (i as f32 * 0.37).sin()).collect();
            let noise: Vec<f32> = (0..batch * 2).map(|i| (i as f32 * 0.91).cos()).collect();
            let mut tape = Tape::default();
            let mut s = ActorSample::default();
            actor.sample(&obs, batch, &noise, &mut tape, &mut s);

            // candle reference of the same function of the network output y = [μ, ρ]
            let dev = Device::Cpu;
            let y = actor.net.forward_tensor(&Tensor::from_slice(&obs, (batch, 3), &dev)?)?;
            let yv = Var::from_tensor(&y)?;
            let mu = yv.as_tensor().narrow(1, 0, 2)?;
            let raw = yv.as_tensor().narrow(1, 2, 2)?;
            let log_std = match bounds {
                LogStdBounds::Clip { min, max } => raw.clamp(min, max),
                LogStdBounds::Tanh { min, max } => ((raw.tanh()? + 1.0)? * (0.5 * (max - min)) as f64)? + min as f64,
            }?;
            let eps = Tensor::from_slice(&noise, (batch, 2), &dev)?;
            let u = (&mu + (log_std.exp()? * &eps)?)?;
            let a = u.tanh()?;
            let gauss = (((eps.sqr()? * -0.5)? - &log_std)? - HALF_LOG_2PI as f64)?.sum(1)?;
            let jac = ((1.0 - a.sqr()?)? + 1e-12)?.log()?.sum(1)?;
            let logp = (gauss - jac)?;
            let got = Tensor::from_slice(&s.log_prob, batch, &dev)?;
            let diff = (logp.clone() - got)?.abs()?.max(0)?.to_scalar::<f32>()?;
            assert!(diff < 1e-3, "{bounds:?}: log-prob differs by {diff}");
            // a loss L = Σ w_a·a + Σ w_l·log π
            let wa: Vec<f32> = (0..batch * 2).map(|i| 0.3 - 0.1 * i as f32).collect();
            let wl: Vec<f32> = (0..batch).map(|i| 0.2 + 0.05 * i as f32).collect();
            let loss = ((a * Tensor::from_slice(&wa, (batch, 2), &dev)?)?.sum_all()?
                + (logp * Tensor::from_slice(&wl, batch, &dev)?)?.sum_all()?)?;
            let grads = loss.backward()?;
            let dy = grads.get(yv.as_tensor()).expect("grad").flatten_all()?.to_vec1::<f32>()?;
            // ours: d_out as computed by backward_step (read before the Adam step changes nothing in it)
            let mut actor2 = actor.clone();
            actor2.backward_step(&obs, &mut tape, &mut s, &wa, &wl, &Parallel::new(1)?)?;
            for (i, (x, y)) in s.d_out.iter().zip(&dy).enumerate() {
                assert!((x - y).abs() < 1e-4 * (1.0 + y.abs()), "{bounds:?} d_out[{i}]: {x} vs {y}");
            }
        }
        Ok(())
    }
}
