//! The Gaussian safety critic of WCSAC (Yang et al. 2021, AAAI, "WCSAC: Worst-Case Soft
//! Actor Critic for Safety-Constrained Reinforcement Learning"), as a reusable component.
//!
//! The discounted cumulative cost from (s, a) is modelled as C(s, a) ~ N(Q_c(s, a), V_c(s, a)):
//! one network for the mean Q_c and one for the variance V_c = clip(softplus(·), 1e-8, 1e8),
//! each with a Polyak target copy. With a' ~ π(·|s′) and d the `terminated` flag:
//!
//! | quantity | formula (all targets under stop-gradient) |
//! |---|---|
//! | mean target | Q_c^T = c + γ(1 − d)·Q_c′(s′, a′) |
//! | variance target (paper Eq. 8) | V_c^T = clip(c² + (1 − d)(2γc·Q_c′ + γ²V_c′ + γ²Q_c′²) − Q_c(s, a)², 1e-8, 1e8) |
//! | loss (squared 2-Wasserstein) | ½·mean((Q_c − Q_c^T)²) + ½·mean(V_c + V_c^T − 2√(V_c V_c^T)) ([`VarianceLoss`]) |
//! | CVaR at tail fraction α (Eq. 9) | Γ_α = Q_c + k_α√V_c, k_α = φ(Φ⁻¹(α))/α |
//!
//! Q_c(s, a) in the variance target is the *online* critic at the buffer action (using
//! (Q_c^T)² instead collapses the target to γ²V_c′). The (1 − d) mask is ours: the reference
//! code (AlgTUDelft/WCSAC `wc_sac/sac/wcsac.py`) omits it, which is harmless in Safety Gym
//! (no terminals) and wrong for an environment that terminates on a crash, where the target
//! must be the terminal cost's variance, zero.
//!
//! With [`RiskMeasure::Expectation`] the critic is a plain expected-cost critic (no variance
//! network is built or trained): SAC-Lagrangian's critic.

use super::critic::{CriticNet, concat_rows};
use super::{AdamConfig, Parallel};
use crate::envs::Rng;
use crate::risk::RiskMeasure;
use crate::{Error, Result};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Lower clip of the variance (WCSAC).
pub const VARIANCE_MIN: f32 = 1e-8;
/// Upper clip of the variance (WCSAC).
pub const VARIANCE_MAX: f32 = 1e8;

/// The loss that fits the variance network to its targets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VarianceLoss {
    /// The reference's squared 2-Wasserstein distance ½(V_c + V_c^T − 2√(V_c·V_c^T)), with the
    /// target clipped to [1e-8, 1e8] (WCSAC `wc_sac/sac/wcsac.py`). Its minimiser over a
    /// state's sampled targets is (E√V^T)², which is below E[V^T] when the target varies
    /// between samples of one state, and the clip makes negative per-sample targets (common:
    /// the target is an unbiased but noisy estimate of a variance) count as 1e-8: on stochastic
    /// transitions the learned variance can be far from the true one (up to −75% on the chain
    /// of `tests/safety_critic_chain.rs`).
    #[default]
    Wasserstein,
    /// ½(V_c − V_c^T)² with the target unclipped, whose fixed point is E[V^T], the true
    /// variance (given the mean critic). Not in the paper; offered because it is unbiased.
    Mse,
}

/// Shape and optimiser of a [`GaussianSafetyCritic`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyCriticConfig {
    /// Hidden widths of each network (WCSAC: 256 × 256).
    pub hidden: Vec<usize>,
    /// Adam for both networks (WCSAC: lr 1e-3).
    pub adam: AdamConfig,
    /// Discount γ of the cost (WCSAC: 0.99).
    pub gamma: f64,
    /// The risk measure the critic estimates: `Cvar { alpha }` trains the variance network,
    /// `Expectation` only the mean.
    pub risk: RiskMeasure,
    /// How the variance network is fitted (default: the reference's W2 loss).
    #[serde(default)]
    pub variance_loss: VarianceLoss,
}

impl Default for SafetyCriticConfig {
    /// WCSAC's defaults (`wc_sac/sac/wcsac.py` `__main__`): 256×256, lr 1e-3, γ 0.99, and the
    /// reference's default risk level `--cl 0.5`.
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            adam: AdamConfig::with_lr(1e-3),
            gamma: 0.99,
            risk: RiskMeasure::cvar(0.5).unwrap_or(RiskMeasure::Expectation),
            variance_loss: VarianceLoss::Wasserstein,
        }
    }
}

/// The losses of one safety-critic update.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SafetyCriticLosses {
    /// ½·mean((Q_c − Q_c^T)²).
    pub mean_loss: f64,
    /// ½·mean(V_c + V_c^T − 2√(V_c V_c^T)) (0 without a variance network).
    pub variance_loss: f64,
    /// mean Q_c(s, a) over the batch.
    pub mean_cost_value: f64,
    /// mean V_c(s, a) over the batch.
    pub mean_variance: f64,
}

/// A network and the loss gradient of its output.
pub type NetAndGrad<'a> = (&'a mut CriticNet, &'a [f32]);

/// The Gaussian safety critic. See the module documentation.
///
/// ```
/// use tailsafe::nn::{GaussianSafetyCritic, SafetyCriticConfig};
/// use tailsafe::risk::RiskMeasure;
/// use tailsafe::envs::Rng;
/// use candle_core::{Device, Tensor, Var};
///
/// let cfg = SafetyCriticConfig { hidden: vec![32, 32], risk: RiskMeasure::cvar(0.1)?, ..Default::default() };
/// let critic = GaussianSafetyCritic::new(3, 1, &cfg, &mut Rng::seed_from(0))?;
/// let obs = Tensor::zeros((4, 3), candle_core::DType::F32, &Device::Cpu)?;
/// let act = Var::zeros((4, 1), candle_core::DType::F32, &Device::Cpu)?;
/// let cvar = critic.cvar(&obs, act.as_tensor())?; // [4, 1]
/// let grads = cvar.sum_all()?.backward()?;
/// assert!(grads.get(act.as_tensor()).is_some()); // differentiable with respect to the action
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug)]
pub struct GaussianSafetyCritic {
    /// The mean network Q_c.
    pub mean: CriticNet,
    /// The variance network (pre-softplus); `None` for [`RiskMeasure::Expectation`].
    pub variance: Option<CriticNet>,
    risk: RiskMeasure,
    variance_loss: VarianceLoss,
    coefficient: f32,
    gamma: f32,
    obs_dim: usize,
    act_dim: usize,
    scratch: Scratch,
}

#[derive(Clone, Debug, Default)]
struct Scratch {
    mean_target: Vec<f32>,
    var_target: Vec<f32>,
    d_mean: Vec<f32>,
    d_var: Vec<f32>,
    x: Vec<f32>,
    x_next: Vec<f32>,
}

#[inline]
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

#[inline]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// V_c = clip(softplus(raw)) and ∂V_c/∂raw (zero where the clip is active).
#[inline]
fn variance_and_slope(raw: f32) -> (f32, f32) {
    let sp = softplus(raw);
    if sp <= VARIANCE_MIN {
        (VARIANCE_MIN, 0.0)
    } else if sp >= VARIANCE_MAX {
        (VARIANCE_MAX, 0.0)
    } else {
        (sp, sigmoid(raw))
    }
}

impl GaussianSafetyCritic {
    /// A critic of `(obs, act)` pairs; the networks are initialised from `rng` (mean first).
    pub fn new(obs_dim: usize, act_dim: usize, cfg: &SafetyCriticConfig, rng: &mut Rng) -> Result<Self> {
        if !(cfg.gamma > 0.0 && cfg.gamma <= 1.0) {
            return Err(Error::InvalidConfig(format!("safety critic gamma = {} must be in (0, 1]", cfg.gamma)));
        }
        cfg.adam.validate("safety critic adam")?;
        let input = obs_dim + act_dim;
        let mean = CriticNet::new(input, &cfg.hidden, cfg.adam, rng)?;
        let variance = match cfg.risk {
            RiskMeasure::Expectation => None,
            RiskMeasure::Cvar { .. } => Some(CriticNet::new(input, &cfg.hidden, cfg.adam, rng)?),
        };
        Ok(Self {
            mean,
            variance,
            risk: cfg.risk,
            variance_loss: cfg.variance_loss,
            coefficient: cfg.risk.gaussian_coefficient() as f32,
            gamma: cfg.gamma as f32,
            obs_dim,
            act_dim,
            scratch: Scratch::default(),
        })
    }

    /// The risk measure.
    pub fn risk(&self) -> RiskMeasure {
        self.risk
    }

    /// k_α = φ(Φ⁻¹(α))/α (0 for the expectation).
    pub fn coefficient(&self) -> f32 {
        self.coefficient
    }

    /// Compute the targets from the last forward passes: the online mean at (s, a) and both
    /// target networks at (s′, a′). Then the loss gradients ∂L/∂Q_c and ∂L/∂raw V_c.
    /// Returns the losses.
    ///
    /// # Shapes
    /// `cost`, `terminated`: `[batch]`.
    pub fn targets_and_loss_grads(&mut self, cost: &[f32], terminated: &[f32]) -> SafetyCriticLosses {
        let batch = cost.len();
        let g = self.gamma;
        let s = &mut self.scratch;
        s.mean_target.resize(batch, 0.0);
        s.d_mean.resize(batch, 0.0);
        let q = self.mean.output();
        let q_next = self.mean.target_output();
        debug_assert!(q.len() == batch && q_next.len() == batch && terminated.len() == batch);
        let mut losses = SafetyCriticLosses::default();
        // Q_c^T = c + γ(1 − d)·Q_c′ and the mean loss.
        for i in 0..batch {
            s.mean_target[i] = cost[i] + g * (1.0 - terminated[i]) * q_next[i];
            let e = q[i] - s.mean_target[i];
            losses.mean_loss += f64::from(e * e);
            losses.mean_cost_value += f64::from(q[i]);
            s.d_mean[i] = e / batch as f32;
        }
        losses.mean_loss *= 0.5 / batch as f64;
        losses.mean_cost_value /= batch as f64;
        if let Some(var_net) = &self.variance {
            s.var_target.resize(batch, 0.0);
            s.d_var.resize(batch, 0.0);
            let raw = var_net.output();
            let raw_next = var_net.target_output();
            for i in 0..batch {
                let (c, mask) = (cost[i], 1.0 - terminated[i]);
                let v_next = variance_and_slope(raw_next[i]).0;
                // V_c^T = c² + (1 − d)(2γc·Q_c′ + γ²V_c′ + γ²Q_c′²) − Q_c(s, a)²  (paper Eq. 8)
                let vt = c * c + mask * (2.0 * g * c * q_next[i] + g * g * v_next + g * g * q_next[i] * q_next[i])
                    - q[i] * q[i];
                let (v, slope) = variance_and_slope(raw[i]);
                losses.mean_variance += f64::from(v);
                match self.variance_loss {
                    VarianceLoss::Wasserstein => {
                        let vt = vt.clamp(VARIANCE_MIN, VARIANCE_MAX);
                        s.var_target[i] = vt;
                        let root = (v * vt).sqrt();
                        losses.variance_loss += f64::from(v + vt - 2.0 * root);
                        // ∂/∂V of ½(V + V^T − 2√(V·V^T)) = ½(1 − √(V^T/V))
                        s.d_var[i] = 0.5 * (1.0 - (vt / v).sqrt()) * slope / batch as f32;
                    }
                    VarianceLoss::Mse => {
                        let vt = vt.clamp(-VARIANCE_MAX, VARIANCE_MAX);
                        s.var_target[i] = vt;
                        let e = v - vt;
                        losses.variance_loss += f64::from(e * e);
                        s.d_var[i] = e * slope / batch as f32;
                    }
                }
            }
            losses.variance_loss *= 0.5 / batch as f64;
            losses.mean_variance /= batch as f64;
        }
        losses
    }

    /// Backward + Adam step of the mean network after [`Self::targets_and_loss_grads`].
    pub fn step_mean(&mut self, x: &[f32]) -> Result<()> {
        self.mean.backward_step(x, &self.scratch.d_mean, "safety critic mean")
    }

    /// Split into the parts that can run on different lanes: (the mean network, its loss
    /// gradient), (the variance network, its loss gradient).
    pub fn split_for_step(&mut self) -> (NetAndGrad<'_>, Option<NetAndGrad<'_>>) {
        let s = &self.scratch;
        ((&mut self.mean, &s.d_mean), self.variance.as_mut().map(|v| (v, &s.d_var[..])))
    }

    /// Γ = Q_c + k√V_c per row from the last online forward passes of both networks, and
    /// `weight`·∂Γ/∂(network output) for each network into `d_mean` and `d_var` (for an actor
    /// loss `weight·Γ`). Returns the batch mean of Γ.
    ///
    /// # Shapes
    /// all `[batch]`.
    pub fn risk_and_grads(&self, weight: f32, d_mean: &mut Vec<f32>, d_var: &mut Vec<f32>) -> f64 {
        let q = self.mean.output();
        let batch = q.len();
        d_mean.clear();
        d_mean.resize(batch, weight);
        let mut total = 0.0f64;
        match &self.variance {
            None => {
                d_var.clear();
                total = q.iter().map(|v| f64::from(*v)).sum();
            }
            Some(var_net) => {
                d_var.resize(batch, 0.0);
                for (i, &raw) in var_net.output().iter().enumerate() {
                    let (v, slope) = variance_and_slope(raw);
                    let sd = v.sqrt();
                    total += f64::from(q[i] + self.coefficient * sd);
                    // ∂(k√V)/∂raw = k/(2√V)·∂V/∂raw
                    d_var[i] = weight * self.coefficient * 0.5 / sd * slope;
                }
            }
        }
        total / batch.max(1) as f64
    }

    /// One complete update on a batch of transitions, for standalone use (WCSAC interleaves the
    /// same steps with its reward critics). `next_act` are actions a′ ~ π(·|s′) from the policy
    /// being evaluated. Runs the two networks on two lanes of `parallel`.
    ///
    /// # Shapes
    /// `obs`, `next_obs`: `[batch, obs_dim]`; `act`, `next_act`: `[batch, act_dim]`;
    /// `cost`, `terminated`: `[batch]`.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &mut self,
        obs: &[f32],
        act: &[f32],
        cost: &[f32],
        next_obs: &[f32],
        next_act: &[f32],
        terminated: &[f32],
        parallel: &Parallel,
    ) -> Result<SafetyCriticLosses> {
        let batch = cost.len();
        self.check_batch(obs, act, batch, "obs/act")?;
        self.check_batch(next_obs, next_act, batch, "next_obs/next_act")?;
        if terminated.len() != batch {
            return Err(Error::Shape(format!("terminated has {} rows, cost has {batch}", terminated.len())));
        }
        if let Some(i) = cost.iter().position(|c| !c.is_finite()) {
            return Err(Error::InvalidArgument(format!("cost[{i}] is {}, costs must be finite", cost[i])));
        }
        let mut x = std::mem::take(&mut self.scratch.x);
        let mut x_next = std::mem::take(&mut self.scratch.x_next);
        concat_rows(obs, self.obs_dim, act, self.act_dim, &mut x);
        concat_rows(next_obs, self.obs_dim, next_act, self.act_dim, &mut x_next);
        let result = parallel.install(|| {
            let (mean, variance) = (&mut self.mean, &mut self.variance);
            parallel.join(
                || {
                    mean.forward_target(&x_next, batch);
                    mean.forward(&x, batch);
                },
                || {
                    if let Some(v) = variance {
                        v.forward_target(&x_next, batch);
                        v.forward(&x, batch);
                    }
                },
            );
            let losses = self.targets_and_loss_grads(cost, terminated);
            let ((mean, d_mean), variance) = self.split_for_step();
            let (a, b) = parallel.join(
                || mean.backward_step(&x, d_mean, "safety critic mean"),
                || variance.map_or(Ok(()), |(v, d)| v.backward_step(&x, d, "safety critic variance")),
            );
            a.and(b).map(|_| losses)
        });
        self.scratch.x = x;
        self.scratch.x_next = x_next;
        result
    }

    /// Polyak-average both target networks: `target ← (1 − τ)·target + τ·online`.
    pub fn soft_update(&mut self, tau: f32) {
        self.mean.soft_update(tau);
        if let Some(v) = &mut self.variance {
            v.soft_update(tau);
        }
    }

    /// The mean Q_c and variance V_c at `batch` rows of (obs, act) (V_c = 0 without a variance
    /// network), from the online networks.
    pub fn moments(&mut self, obs: &[f32], act: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        let batch = obs.len() / self.obs_dim.max(1);
        self.check_batch(obs, act, batch, "obs/act")?;
        let mut x = std::mem::take(&mut self.scratch.x);
        concat_rows(obs, self.obs_dim, act, self.act_dim, &mut x);
        let mean = self.mean.forward(&x, batch).to_vec();
        let var = match &mut self.variance {
            Some(v) => v.forward(&x, batch).iter().map(|r| variance_and_slope(*r).0).collect(),
            None => vec![0.0; batch],
        };
        self.scratch.x = x;
        Ok((mean, var))
    }

    /// Γ_α(s, a) = Q_c + k_α√V_c as a candle tensor `[batch, 1]`, differentiable with respect to
    /// `act` (and `obs`): an actor written in candle can minimise it directly.
    ///
    /// # Shapes
    /// `obs`: `[batch, obs_dim]`, `act`: `[batch, act_dim]` → `[batch, 1]`.
    pub fn cvar(&self, obs: &Tensor, act: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[obs, act], 1)?;
        let mean = self.mean.online.forward_tensor(&x)?;
        match &self.variance {
            None => Ok(mean),
            Some(v) => {
                let raw = v.online.forward_tensor(&x)?;
                // softplus(r) = log(1 + e^r), stable: max(r, 0) + log(1 + e^{−|r|})
                let sp = (raw.relu()? + (raw.abs()?.neg()?.exp()? + 1.0)?.log()?)?;
                let var = sp.clamp(VARIANCE_MIN, VARIANCE_MAX)?;
                Ok((mean + (var.sqrt()? * f64::from(self.coefficient))?)?)
            }
        }
    }

    fn check_batch(&self, obs: &[f32], act: &[f32], batch: usize, what: &str) -> Result<()> {
        if obs.len() != batch * self.obs_dim || act.len() != batch * self.act_dim {
            return Err(Error::Shape(format!(
                "{what}: {} and {} values do not make {batch} rows of {} observations and {} actions",
                obs.len(),
                act.len(),
                self.obs_dim,
                self.act_dim
            )));
        }
        Ok(())
    }

    /// Named tensors: `{prefix}.mean.*` and `{prefix}.variance.*`.
    pub fn tensors(&self, prefix: &str) -> Result<Vec<(String, Tensor)>> {
        let mut t = self.mean.tensors(&format!("{prefix}.mean"))?;
        if let Some(v) = &self.variance {
            t.extend(v.tensors(&format!("{prefix}.variance"))?);
        }
        Ok(t)
    }

    /// Load what [`Self::tensors`] wrote.
    pub fn load_tensors(&mut self, prefix: &str, tensors: &HashMap<String, Tensor>) -> Result<()> {
        self.mean.load_tensors(&format!("{prefix}.mean"), tensors)?;
        if let Some(v) = &mut self.variance {
            v.load_tensors(&format!("{prefix}.variance"), tensors)?;
        }
        Ok(())
    }
}
