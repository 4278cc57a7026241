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

// The fast-path hooks of the critics are used by the SAC family, which the light build leaves out.
#![cfg_attr(not(feature = "training"), allow(dead_code))]

use super::critic::{CriticNet, Job, concat_rows, on_lanes};
use super::{AdamConfig, Parallel, kernels};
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
    /// of `tests/suite/safety_critic_chain.rs`).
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
            risk: RiskMeasure::Cvar { alpha: crate::risk::RiskLevel::HALF },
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

/// A batch of transitions for a safety critic's standalone [`GaussianSafetyCritic::update`],
/// by name, so that `obs` and `next_obs` cannot be swapped silently.
///
/// # Shapes
/// `obs`, `next_obs`: `[batch, obs_dim]`; `act`: `[batch, act_dim]`; `cost`, `terminated`:
/// `[batch]` (`terminated` is 1.0 where the episode ended in a terminal state, else 0.0).
#[derive(Clone, Copy, Debug)]
pub struct CostBatch<'a> {
    /// Observations s.
    pub obs: &'a [f32],
    /// Actions a taken in s.
    pub act: &'a [f32],
    /// Costs c(s, a).
    pub cost: &'a [f32],
    /// Next observations s′.
    pub next_obs: &'a [f32],
    /// Terminal flags of s′ (truncation is not termination).
    pub terminated: &'a [f32],
}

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
    pub(crate) mean: CriticNet,
    /// The variance network (pre-softplus); `None` for [`RiskMeasure::Expectation`].
    pub(crate) variance: Option<CriticNet>,
    risk: RiskMeasure,
    variance_loss: VarianceLoss,
    coefficient: f32,
    gamma: f32,
    obs_dim: usize,
    act_dim: usize,
    /// The lanes of the standalone [`GaussianSafetyCritic::update`] (serial by default).
    parallel: std::sync::Arc<Parallel>,
    /// Per-update buffers, boxed to keep the critic small (SAC holds it in an enum of cost terms).
    scratch: Box<Scratch>,
}

#[derive(Clone, Debug, Default)]
struct Scratch {
    mean_target: Vec<f32>,
    var_target: Vec<f32>,
    /// ∂(critic loss)/∂Q_c and ∂/∂raw V_c.
    d_mean: Vec<f32>,
    d_var: Vec<f32>,
    /// ∂(actor loss)/∂Q_c and ∂/∂raw V_c.
    actor_d_mean: Vec<f32>,
    actor_d_var: Vec<f32>,
    x: Vec<f32>,
    x_next: Vec<f32>,
    /// V_c and ∂V_c/∂raw at (s, a), and V_c′ at (s′, a′).
    var: Vec<f32>,
    var_slope: Vec<f32>,
    var_next: Vec<f32>,
}

/// V_c = clip(softplus(raw), 1e-8, 1e8) for each raw output, with the C library's rounding in a
/// vectorised pass (softplus as max(r, 0) + log1p(e^−|r|); see [`super::fdlibm`]).
fn variances(raw: &[f32], var: &mut Vec<f32>) {
    var.clear();
    var.extend_from_slice(raw);
    kernels::softplus_in_place(var);
    for v in var.iter_mut() {
        *v = v.clamp(VARIANCE_MIN, VARIANCE_MAX);
    }
}

/// [`variances`] and ∂V_c/∂raw = sigmoid(raw) = 1/(1 + e^−raw), zero where the clip is active
/// (where V_c sits on a bound).
fn variances_and_slopes(raw: &[f32], var: &mut Vec<f32>, slope: &mut Vec<f32>) {
    variances(raw, var);
    slope.clear();
    slope.extend(raw.iter().map(|r| -r));
    kernels::exp_in_place(slope);
    for (v, s) in var.iter().zip(slope.iter_mut()) {
        *s = if *v == VARIANCE_MIN || *v == VARIANCE_MAX { 0.0 } else { 1.0 / (1.0 + *s) };
    }
}

impl GaussianSafetyCritic {
    /// A critic of `(obs, act)` pairs; the networks are initialised from `rng` (mean first).
    /// Its standalone [`GaussianSafetyCritic::update`] runs serially; see
    /// [`GaussianSafetyCritic::with_threads`].
    pub fn new<R: rand::Rng + ?Sized>(
        obs_dim: usize,
        act_dim: usize,
        cfg: &SafetyCriticConfig,
        rng: &mut R,
    ) -> Result<Self> {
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
            parallel: std::sync::Arc::new(Parallel::new(1)?),
            scratch: Box::default(),
        })
    }

    /// Run the standalone [`GaussianSafetyCritic::update`] on `threads` lanes (2: the mean and
    /// the variance network side by side; results do not depend on it).
    pub fn with_threads(mut self, threads: usize) -> Result<Self> {
        self.parallel = std::sync::Arc::new(Parallel::new(threads)?);
        Ok(self)
    }

    /// Its networks, the mean first.
    pub(crate) fn nets(&mut self) -> Vec<&mut CriticNet> {
        std::iter::once(&mut self.mean).chain(self.variance.as_mut()).collect()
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
    pub(crate) fn targets_and_loss_grads(&mut self, cost: &[f32], terminated: &[f32]) -> SafetyCriticLosses {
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
            variances_and_slopes(var_net.output(), &mut s.var, &mut s.var_slope);
            variances(var_net.target_output(), &mut s.var_next);
            for i in 0..batch {
                let (c, mask) = (cost[i], 1.0 - terminated[i]);
                let v_next = s.var_next[i];
                // V_c^T = c² + (1 − d)(2γc·Q_c′ + γ²V_c′ + γ²Q_c′²) − Q_c(s, a)²  (paper Eq. 8)
                let vt = c * c + mask * (2.0 * g * c * q_next[i] + g * g * v_next + g * g * q_next[i] * q_next[i])
                    - q[i] * q[i];
                let (v, slope) = (s.var[i], s.var_slope[i]);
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

    /// Each network with its critic-loss gradient (after [`Self::targets_and_loss_grads`]).
    pub(crate) fn training_jobs(&mut self) -> Vec<Job<'_>> {
        let s = &self.scratch;
        let mean: Job<'_> = (&mut self.mean, &s.d_mean, "cost mean critic");
        std::iter::once(mean).chain(self.variance.as_mut().map(|v| (v, &s.d_var[..], "cost variance critic"))).collect()
    }

    /// The batch mean of Γ = Q_c + k√V_c from the last online passes of both networks, with
    /// V_c as the last [`Self::targets_and_loss_grads`] or [`Self::actor_grads`] computed it
    /// from the variance network's last online pass (each computes it first thing).
    pub(crate) fn mean_risk(&self) -> f64 {
        let q = self.mean.output();
        let total: f64 = match &self.variance {
            None => q.iter().map(|v| f64::from(*v)).sum(),
            Some(_) => q.iter().zip(&self.scratch.var).map(|(q, v)| f64::from(q + self.coefficient * v.sqrt())).sum(),
        };
        total / q.len().max(1) as f64
    }

    /// The gradient of an actor loss `weight·ΣΓ` with respect to each network's last online
    /// output, kept for [`Self::actor_jobs`]. Returns the batch mean of Γ.
    pub(crate) fn actor_grads(&mut self, weight: f32) -> f64 {
        let s = &mut self.scratch;
        let batch = self.mean.output().len();
        s.actor_d_mean.clear();
        s.actor_d_mean.resize(batch, weight);
        s.actor_d_var.clear();
        if let Some(var_net) = &self.variance {
            variances_and_slopes(var_net.output(), &mut s.var, &mut s.var_slope);
            // ∂(k√V)/∂raw = k/(2√V)·∂V/∂raw
            let k = self.coefficient;
            s.actor_d_var.extend(s.var.iter().zip(&s.var_slope).map(|(v, slope)| weight * k * 0.5 / v.sqrt() * slope));
        }
        self.mean_risk()
    }

    /// Each network with its actor-loss gradient (after [`Self::actor_grads`]).
    pub(crate) fn actor_jobs(&mut self) -> Vec<Job<'_>> {
        let s = &self.scratch;
        let mean: Job<'_> = (&mut self.mean, &s.actor_d_mean, "cost mean critic");
        std::iter::once(mean)
            .chain(self.variance.as_mut().map(|v| (v, &s.actor_d_var[..], "cost variance critic")))
            .collect()
    }

    /// One complete update on a batch of transitions, for standalone use (WCSAC interleaves the
    /// same steps with its reward critics): forward passes, the targets of the module
    /// documentation, and one Adam step of each network. `next_actions` are actions
    /// a′ ~ π(·|s′) from the policy being evaluated. The target networks are not averaged: call
    /// [`Self::soft_update`].
    ///
    /// # Shapes
    /// See [`CostBatch`]; `next_actions`: `[batch, act_dim]`.
    pub fn update(&mut self, batch: &CostBatch<'_>, next_actions: &[f32]) -> Result<SafetyCriticLosses> {
        let n = batch.cost.len();
        self.check_batch(batch.obs, batch.act, n, "obs/act")?;
        self.check_batch(batch.next_obs, next_actions, n, "next_obs/next_actions")?;
        if batch.terminated.len() != n {
            return Err(Error::Shape(format!("terminated has {} rows, cost has {n}", batch.terminated.len())));
        }
        for (name, column) in [("cost", batch.cost), ("terminated", batch.terminated)] {
            if let Some(i) = column.iter().position(|c| !c.is_finite()) {
                return Err(Error::InvalidArgument(format!("{name}[{i}] is {}, it must be finite", column[i])));
            }
        }
        let mut x = std::mem::take(&mut self.scratch.x);
        let mut x_next = std::mem::take(&mut self.scratch.x_next);
        concat_rows(batch.obs, self.obs_dim, batch.act, self.act_dim, &mut x);
        concat_rows(batch.next_obs, self.obs_dim, next_actions, self.act_dim, &mut x_next);
        let parallel = std::sync::Arc::clone(&self.parallel);
        let result = parallel.install(|| {
            // 1. Each network at (s, a), its target at (s′, a′).
            on_lanes(&parallel, self.nets(), |_, net| {
                net.forward_target(&x_next, n);
                net.forward(&x, n);
                Ok(())
            })?;
            // 2. The targets and the losses' gradients.
            let losses = self.targets_and_loss_grads(batch.cost, batch.terminated);
            // 3. One Adam step of each network.
            on_lanes(&parallel, self.training_jobs(), |_, (net, d, name)| net.backward_step(&x, d, name))?;
            Ok(losses)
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
            Some(v) => {
                let mut var = Vec::new();
                variances(v.forward(&x, batch), &mut var);
                var
            }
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
