//! The quantile safety critic of WCSAC-IQN (Yang et al. 2023, "Safety-constrained reinforcement
//! learning with a distributional safety critic", Machine Learning 112:859–887), as a reusable
//! component: an implicit quantile network (Dabney et al. 2018, "Implicit Quantile Networks for
//! Distributional Reinforcement Learning") Z(s, a, τ) of the discounted cumulative cost, with a
//! Polyak target copy. Reference code: AlgTUDelft/WCSAC `wc_sac/sac/wcsac-iqn.py`, added in
//! commit e37d73c and deleted in 3584f73.
//!
//! Where [`super::GaussianSafetyCritic`] fits a mean and a variance and reads the CVaR off a
//! Gaussian, this critic learns the quantile function itself, so its CVaR is right for the
//! bimodal crash / no-crash cost-to-go of an environment that terminates on a crash, where the
//! Gaussian CVaR is off by 13–37% (a crash of cost 57 with probability 0.05–0.1, α = 0.1): on the
//! chain of `tests/suite/quantile_critic_chain.rs` this critic's CVaR is within 4% of the exact value and
//! the Gaussian critic's 30% below it.
//!
//! Every update draws N fractions per transition three times, as the reference's `get_tau`:
//! u_i ~ U(0, 1), w_i = (u_i + 0.1)/Σ_j(u_j + 0.1) (the `presum`; the 0.1 keeps fractions apart),
//! τ_i = Σ_{j≤i} w_j and the midpoints τ̂_i = (τ_{i−1} + τ_i)/2. With a′ ~ π(·|s′), d the
//! `terminated` flag and α the tail fraction:
//!
//! | quantity | formula (targets under stop-gradient) |
//! |---|---|
//! | training pass | Z_i = Z(s, a, τ̂_i), fractions of a first draw |
//! | targets | T_j = clip(c + γ(1 − d)·Z′(s′, a′, τ̂′_j), 1e-8, 1e8), Z′ the target network, fractions (τ̂′, w′) of a second draw |
//! | loss (quantile Huber, κ = 1) | (1/(nN))·Σ_b Σ_i Σ_j w′_j·\|τ̂_i − 1{Z_i > T_j}\|·H_κ(Z_i − T_j), H_κ(u) = ½u² for \|u\| ≤ κ, else κ(\|u\| − ½κ) |
//! | tail fractions | τ ← 1 − α + α·τ (the upper tail), fractions (τ, w) of a third draw |
//! | CVaR at tail fraction α | Γ_α(s, a) = Σ_i w_i·clip(Z(s, a, τ_i), 1e-8, 1e8) |
//!
//! Γ_α replaces the Gaussian Γ in the actor's loss and in the multiplier's (see
//! `crate::algos::wcsac`). The clips are the reference's (`qzt_pred`, `qz_target` in
//! `wcsac-iqn.py`): they assume costs ≥ 0, as in Safety Gym. H_κ is `tf.losses.huber_loss`'s (the
//! IQN paper also divides by κ; with κ = 1 they agree). The indicator is ½ where Z_i = T_j
//! (`sign(·)/2 + ½` in the reference).
//!
//! ## The network: τ concatenated, not multiplied
//! The reference embeds τ as sigmoid(W·[cos(π·i·τ)]_{i=1..512}) and multiplies it elementwise
//! into a 512-wide ReLU embedding of (s, a), then a 512-wide ReLU layer and a linear output
//! (`dist_critic`, hidden (512, 512)). Here Z is one ReLU [`Mlp`] over rows
//! `[s, a, cos(π·1·τ), …, cos(π·K·τ)]`, K = [`QuantileSettings::cosines`] (32 by default), with the
//! hidden widths of the other critics. Concatenation keeps the network a plain MLP, so it runs on
//! the hand-written backward pass and the GEMM fast path of every critic here (one row per
//! (transition, τ) pair: N·batch rows through each layer), and it costs ~(s + a + K)·h + h² per
//! row instead of the reference's 2·512² (one 512×512 product for the τ embedding and one for the
//! merge). The cosines are computed by the Chebyshev recurrence cos(kθ) = 2cos θ·cos((k−1)θ) −
//! cos((k−2)θ) in f64, one `cos` per row. K = 32 resolves quantile features ~1/32 wide in τ:
//! the crash step of `tests/suite/quantile_critic_chain.rs` is learnt to within a few percent of
//! its CVaR.
//!
//! ## N and thin tails
//! The training and target passes read Z only at the midpoints τ̂, the last of which is
//! τ̂_N = 1 − w_N/2, about 1 − 1/(2N) (at most 0.998 for N = 20): quantiles above it are
//! neither fitted nor backed up, so a tail of mass p ≲ 1/(2N) that a state sees only through the
//! bootstrap is lost (N = 8 loses a crash of probability 0.05 at the state before it: −16 to −23
//! of a CVaR of 27.5 in `tests/suite/quantile_critic_chain.rs`). Keep N ≳ 1/(2p); the reference's N = 20
//! is the default. The fractions' density also dips just below 1 − 1/N (between the ranges of the
//! last two midpoints), so a jump of the quantile function at about 1 − 1/N is learnt slightly
//! early and its CVaR read high (+0.8 to +3.5 of 29.4 for a crash of probability 0.05 = 1/N,
//! against −1.8 to +0.3 of 46 at 0.08).
//!
//! ## What it costs
//! A pass is N·batch rows (5,120 at N = 20, batch 256), so one update (target, tail and training
//! passes and a backward pass; inside SAC also a pass and an input-gradient pass at (s, ã)) costs
//! about N/2 times a Gaussian critic's (whose two networks see batch rows). The rows are split in
//! two fixed halves by transition that run on the two lanes of a [`Parallel`] (and serially on
//! one; results do not depend on it). `cargo bench --bench updates` (batch 256, 256 × 256, a
//! 2-core AMD EPYC shared with other builds): the update alone 61 ms on one lane against 3.8 ms
//! for the Gaussian critic, 20 ms at N = 8; SAC's whole update with it 93 ms against WCSAC's
//! 14 ms, each within 1–7% of its GEMMs alone.
//!
//! ## Deviations, each optional
//! - The CVaR is read at the right ends τ_i, as the reference reads `qzt_pred` at `tau` (the
//!   cumulative sums, so τ_N = 1 is always one of the points): a right Riemann sum of the tail's
//!   quantile function, which overestimates Γ by up to one fraction's share of the tail's spread.
//!   [`CvarPoints::Midpoints`] reads it at τ̂_i instead (the midpoint rule; DSAC, Ma et al. 2020,
//!   reads its risk measures there).
//! - [`QuantileSafetyCritic::cvar_values`] and [`QuantileSafetyCritic::cvar`] (evaluation, not
//!   training) read the tail at the midpoints of M = [`QuantileSettings::readout`] equal
//!   fractions, (1/M)·Σ_k Z(s, a, 1 − α + α(k − ½)/M), instead of at random fractions:
//!   deterministic, and the midpoint rule for the integral (1/α)∫_{1−α}^1 Z(s, a, τ) dτ of the
//!   learnt quantile function whatever [`CvarPoints`] the training reads. M is finer than N
//!   because a grid of N points reads a jump of the quantile function to within one point's
//!   mass: for the mean (α = 1) of a 57-cost crash of probability 0.08, N = 20 midpoints read
//!   0.1 of crash mass (+1.1), and a right-end point 1 − α + αk/N on the jump reads it mid-step.

// The fast-path hooks of the critics are used by the SAC family, which the light build leaves out.
#![cfg_attr(not(feature = "training"), allow(dead_code))]

use super::critic::CriticNet;
use super::safety_critic::CostBatch;
use super::{AdamConfig, Mlp, Parallel, Tape};
use crate::envs::Rng;
use crate::risk::RiskMeasure;
use crate::{Error, Result};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::ops::Range;
use std::sync::Arc;

/// Lower clip of the quantiles read for the CVaR and of the targets (WCSAC-IQN).
pub const QUANTILE_MIN: f32 = 1e-8;
/// Upper clip of the quantiles read for the CVaR and of the targets (WCSAC-IQN).
pub const QUANTILE_MAX: f32 = 1e8;

/// Where Γ_α reads the tail's quantiles: at the fractions' right ends τ_i or their midpoints τ̂_i.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CvarPoints {
    /// Γ_α = Σ_i w_i·Z(s, a, 1 − α + ατ_i), τ_i = Σ_{j≤i} w_j (WCSAC-IQN `wcsac-iqn.py`: `qc` sums
    /// `presum_tau · qzt_pred`, read at `tau`): a right Riemann sum, biased upwards.
    #[default]
    RightEnds,
    /// Γ_α = Σ_i w_i·Z(s, a, 1 − α + ατ̂_i) at the midpoints τ̂_i: the midpoint rule (as DSAC, Ma et
    /// al. 2020). Not in WCSAC-IQN.
    Midpoints,
}

/// The settings of a [`QuantileSafetyCritic`] that a Gaussian critic does not have.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuantileSettings {
    /// N, the fractions τ drawn per transition for each pass (WCSAC-IQN `--nq 20`). Keep
    /// N ≳ 1/(2p) for a tail of mass p (see the module documentation); the cost is linear in N.
    pub quantiles: usize,
    /// K, the cosine features cos(π·i·τ), i = 1..K, appended to each input row (ours: the
    /// reference embeds 512 through a sigmoid layer; see the module documentation).
    pub cosines: usize,
    /// κ, the threshold of the quantile Huber loss H_κ (WCSAC-IQN: 1, `tf.losses.huber_loss`'s
    /// default `delta`).
    pub huber: f64,
    /// Where Γ_α reads the tail in training (reference: the right ends).
    pub cvar_points: CvarPoints,
    /// M, the equal fractions of the tail whose midpoints the deterministic read-out
    /// ([`QuantileSafetyCritic::cvar_values`], [`QuantileSafetyCritic::cvar`]; evaluation, not
    /// training) reads: the midpoint rule for (1/α)∫Z dτ, off by at most J/(2M) of a jump J of
    /// the quantile function (ours: 100).
    pub readout: usize,
}

impl Default for QuantileSettings {
    /// WCSAC-IQN's N = 20, κ = 1 and right-end CVaR (`wcsac-iqn.py` `__main__` and
    /// `_quantile_regression_loss`); K = 32 cosines and M = 100 read-out points (ours).
    fn default() -> Self {
        Self { quantiles: 20, cosines: 32, huber: 1.0, cvar_points: CvarPoints::RightEnds, readout: 100 }
    }
}

impl QuantileSettings {
    /// Check every value; errors name the field and value.
    pub fn validate(&self) -> Result<()> {
        if self.quantiles == 0 {
            return Err(Error::InvalidConfig("quantiles = 0: the quantile critic needs N ≥ 1 fractions".into()));
        }
        if self.cosines == 0 {
            return Err(Error::InvalidConfig("cosines = 0: the quantile critic needs K ≥ 1 cosine features".into()));
        }
        if !(self.huber.is_finite() && self.huber > 0.0) {
            return Err(Error::InvalidConfig(format!("huber = {} must be positive and finite", self.huber)));
        }
        if self.readout == 0 {
            return Err(Error::InvalidConfig("readout = 0: the CVaR read-out needs M ≥ 1 points".into()));
        }
        Ok(())
    }
}

/// Shape, optimiser and fractions of a [`QuantileSafetyCritic`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuantileCriticConfig {
    /// Hidden widths of the network (ours: WCSAC's critics' 256 × 256; the reference's quantile
    /// network is 512 wide, see the module documentation).
    pub hidden: Vec<usize>,
    /// Adam (WCSAC-IQN: lr 1e-3).
    pub adam: AdamConfig,
    /// Discount γ of the cost (0.99).
    pub gamma: f64,
    /// The risk measure Γ estimates: `Cvar { alpha }`, or `Expectation` (α = 1, the mean).
    pub risk: RiskMeasure,
    /// N, K, κ and the CVaR's points.
    #[serde(default)]
    pub quantile: QuantileSettings,
}

impl Default for QuantileCriticConfig {
    /// WCSAC-IQN's defaults (`wcsac-iqn.py` `__main__`): lr 1e-3, γ 0.99, `--rl 0.5`, N = 20;
    /// 256 × 256 hidden.
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            adam: AdamConfig::with_lr(1e-3),
            gamma: 0.99,
            risk: RiskMeasure::Cvar { alpha: crate::risk::RiskLevel::HALF },
            quantile: QuantileSettings::default(),
        }
    }
}

/// The losses and estimates of one quantile-critic update.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct QuantileCriticLosses {
    /// The quantile Huber loss (1/(nN))·Σ Σ_i Σ_j w′_j·|τ̂_i − 1{Z_i > T_j}|·H_κ(Z_i − T_j).
    pub quantile_loss: f64,
    /// The batch mean of Σ_i w_i·Z(s, a, τ̂_i), the critic's expected cost-to-go.
    pub mean_cost_value: f64,
    /// Γ̄, the batch mean of Γ_α(s, a) at the buffer actions (before the step).
    pub mean_risk: f64,
}

/// What an update's engine sampled, for a critic that builds its own input rows: a′ ~ π(·|s′)
/// for the targets, ã ~ π(·|s) for the actor loss, and the lanes to run on.
///
/// # Shapes
/// `next_actions`, `actions`: `[batch, act_dim]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Sampled<'a> {
    /// a′ ~ π(·|s′).
    pub(crate) next_actions: &'a [f32],
    /// ã ~ π(·|s).
    pub(crate) actions: &'a [f32],
    /// The update's lanes.
    pub(crate) lanes: &'a Parallel,
}

/// The quantile safety critic. See the module documentation.
///
/// ```
/// use tailsafe::nn::{CostBatch, QuantileCriticConfig, QuantileSafetyCritic};
/// use tailsafe::risk::RiskMeasure;
/// use tailsafe::envs::Rng;
/// use candle_core::{Device, Tensor, Var};
///
/// let cfg = QuantileCriticConfig { hidden: vec![32, 32], risk: RiskMeasure::cvar(0.1)?, ..Default::default() };
/// let mut critic = QuantileSafetyCritic::new(3, 1, &cfg, &mut Rng::seed_from(0))?;
/// // One update on a batch of two transitions (a′ = 0).
/// let batch = CostBatch {
///     obs: &[0.0, 0.1, 0.2, 0.3, 0.4, 0.5],
///     act: &[0.5, -0.5],
///     cost: &[1.0, 0.0],
///     next_obs: &[0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
///     terminated: &[0.0, 1.0],
/// };
/// let losses = critic.update(&batch, &[0.0, 0.0])?;
/// assert!(losses.quantile_loss.is_finite());
/// critic.soft_update(0.005);
/// // Γ_α per row, and the same as a candle graph, differentiable with respect to the action.
/// let values = critic.cvar_values(batch.obs, batch.act)?;
/// let obs = Tensor::from_slice(batch.obs, (2, 3), &Device::Cpu)?;
/// let act = Var::from_slice(batch.act, (2, 1), &Device::Cpu)?;
/// let cvar = critic.cvar(&obs, act.as_tensor())?; // [2, 1]
/// assert!((cvar.flatten_all()?.to_vec1::<f32>()?[0] - values[0]).abs() < 1e-4);
/// assert!(cvar.sum_all()?.backward()?.get(act.as_tensor()).is_some());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug)]
pub struct QuantileSafetyCritic {
    /// The network Z(s, a, τ) over rows `[s, a, cos(π·1·τ), …, cos(π·K·τ)]`, with its target.
    pub(crate) net: CriticNet,
    risk: RiskMeasure,
    settings: QuantileSettings,
    alpha: f64,
    gamma: f32,
    obs_dim: usize,
    act_dim: usize,
    /// The generator of the fractions τ (checkpointed: [`Self::rng`]).
    rng: Rng,
    /// The lanes of the standalone [`QuantileSafetyCritic::update`] (serial by default).
    parallel: Arc<Parallel>,
    /// Takes the online network's place while Adam steps it (the step needs the network and its
    /// optimiser at once; see [`QuantileSafetyCritic::adam_step`]).
    spare: Mlp,
    /// Boxed: it holds two halves' rows and tapes, and keeps [`crate::nn`]'s critics of similar size.
    scratch: Box<Scratch>,
}

/// The fractions of one draw: weights w (the `presum`) and the levels τ where Z is read.
#[derive(Clone, Debug, Default)]
struct Fractions {
    /// `[batch, N]`.
    weight: Vec<f32>,
    /// `[batch, N]`.
    level: Vec<f32>,
    /// One row of draws, in f64.
    row: Vec<f64>,
}

/// One half of the batch (a range of transitions): its input rows, tapes and gradients.
#[derive(Clone, Debug, Default)]
struct Part {
    transitions: Range<usize>,
    /// Rows at (s, a, τ̂) (training), (s′, a′, τ̂′) (targets), (s, a, τ) and (s, ã, τ) (the tail).
    x: Vec<f32>,
    x_next: Vec<f32>,
    x_tail: Vec<f32>,
    x_pi: Vec<f32>,
    /// The training pass, then the pass at (s, ã).
    tape: Tape,
    /// The target and tail passes.
    aux: Tape,
    targets: Vec<f32>,
    /// ∂L/∂Z of the rows (critic loss, then actor loss).
    d: Vec<f32>,
    grads: Vec<f32>,
    dx: Vec<f32>,
    /// ∂Γ/∂ã summed over each transition's rows, `[transitions, act_dim]`.
    action_grad: Vec<f32>,
    loss: f64,
    value: f64,
    risk: f64,
    risk_pi: f64,
}

#[derive(Clone, Debug, Default)]
struct Scratch {
    train: Fractions,
    next: Fractions,
    tail: Fractions,
    parts: [Part; 2],
    grads: Vec<f32>,
    /// ∂(Σ_rows Γ_α(s, ã)/n)/∂ã from the last [`QuantileSafetyCritic::targets_and_step`], then
    /// scaled by [`QuantileSafetyCritic::actor_grads`].
    unit_action_grad: Vec<f32>,
    action_grad: Vec<f32>,
    /// Γ_α(s, ã) summed over the batch.
    risk_pi: f64,
    /// The batch size of the rows at (s, ã), if built.
    policy_rows: Option<usize>,
}

/// cos(π·k·τ) for k = 1..out.len(), by the Chebyshev recurrence in f64.
#[inline]
fn cosine_features(tau: f32, out: &mut [f32]) {
    let c1 = (std::f64::consts::PI * f64::from(tau)).cos();
    let (mut prev, mut cur) = (1.0f64, c1);
    for o in out {
        *o = cur as f32;
        let next = 2.0 * c1 * cur - prev;
        prev = cur;
        cur = next;
    }
}

/// H_κ(u) and its derivative.
#[inline]
fn huber(u: f32, kappa: f32) -> (f32, f32) {
    let a = u.abs();
    if a <= kappa { (0.5 * u * u, u) } else { (kappa * (a - 0.5 * kappa), kappa * u.signum()) }
}

/// Rows `[s_b, a_b, cos(π·1·τ_bi), …, cos(π·K·τ_bi)]` for the transitions `range` and their N
/// levels each (`levels`: `[batch, N]`), written into `out` (resized).
#[allow(clippy::too_many_arguments)]
fn fill_rows(
    obs: &[f32],
    obs_dim: usize,
    act: &[f32],
    act_dim: usize,
    levels: &[f32],
    quantiles: usize,
    cosines: usize,
    range: Range<usize>,
    out: &mut Vec<f32>,
) {
    let width = obs_dim + act_dim + cosines;
    out.resize(range.len() * quantiles * width, 0.0);
    for (local, b) in range.enumerate() {
        let s = &obs[b * obs_dim..(b + 1) * obs_dim];
        let a = &act[b * act_dim..(b + 1) * act_dim];
        let rows = &mut out[local * quantiles * width..(local + 1) * quantiles * width];
        for (row, &tau) in rows.chunks_exact_mut(width).zip(&levels[b * quantiles..(b + 1) * quantiles]) {
            row[..obs_dim].copy_from_slice(s);
            row[obs_dim..obs_dim + act_dim].copy_from_slice(a);
            cosine_features(tau, &mut row[obs_dim + act_dim..]);
        }
    }
}

impl Fractions {
    /// Draw N fractions for each of `batch` transitions as WCSAC-IQN's `get_tau(…, 'iqn')`
    /// (N·batch uniforms from `rng`, row by row): w_i = (u_i + 0.1)/Σ(u_j + 0.1), τ_i = Σ_{j≤i} w_j,
    /// τ̂_i = (τ_{i−1} + τ_i)/2; the levels are 1 − α + α·τ_i (`right_ends`) or 1 − α + α·τ̂_i.
    fn sample(&mut self, rng: &mut Rng, batch: usize, quantiles: usize, alpha: f64, right_ends: bool) {
        self.weight.resize(batch * quantiles, 0.0);
        self.level.resize(batch * quantiles, 0.0);
        self.row.resize(quantiles, 0.0);
        for b in 0..batch {
            let mut total = 0.0;
            for u in &mut self.row {
                *u = rng.uniform() + 0.1;
                total += *u;
            }
            let (weights, levels) = (
                &mut self.weight[b * quantiles..(b + 1) * quantiles],
                &mut self.level[b * quantiles..(b + 1) * quantiles],
            );
            let mut tau = 0.0f64;
            for ((u, w), level) in self.row.iter().zip(weights).zip(levels) {
                let presum = u / total;
                let point = if right_ends { tau + presum } else { tau + 0.5 * presum };
                tau += presum;
                *w = presum as f32;
                *level = (1.0 - alpha + alpha * point.min(1.0)) as f32;
            }
        }
    }
}

impl QuantileSafetyCritic {
    /// A critic of `(obs, act)` pairs; the network is initialised from `rng`, then the fractions'
    /// generator is seeded from one draw of it. Its standalone [`QuantileSafetyCritic::update`] runs
    /// serially; see [`QuantileSafetyCritic::with_threads`].
    pub fn new<R: rand::Rng + ?Sized>(
        obs_dim: usize,
        act_dim: usize,
        cfg: &QuantileCriticConfig,
        rng: &mut R,
    ) -> Result<Self> {
        if !(cfg.gamma > 0.0 && cfg.gamma <= 1.0) {
            return Err(Error::InvalidConfig(format!("quantile critic gamma = {} must be in (0, 1]", cfg.gamma)));
        }
        cfg.adam.validate("quantile critic adam")?;
        cfg.quantile.validate()?;
        let input = obs_dim + act_dim + cfg.quantile.cosines;
        let net = CriticNet::new(input, &cfg.hidden, cfg.adam, rng)?;
        let tau_rng = Rng::seed_from(rng.next_u64());
        Ok(Self {
            spare: net.online.clone(),
            net,
            risk: cfg.risk,
            settings: cfg.quantile.clone(),
            alpha: cfg.risk.level().get(),
            gamma: cfg.gamma as f32,
            obs_dim,
            act_dim,
            rng: tau_rng,
            parallel: Arc::new(Parallel::new(1)?),
            scratch: Box::default(),
        })
    }

    /// Run the standalone [`QuantileSafetyCritic::update`] on `threads` lanes (2: the two halves of
    /// the batch side by side; results do not depend on it).
    pub fn with_threads(mut self, threads: usize) -> Result<Self> {
        self.parallel = Arc::new(Parallel::new(threads)?);
        Ok(self)
    }

    /// The risk measure.
    pub fn risk(&self) -> RiskMeasure {
        self.risk
    }

    /// N, K, κ and the CVaR's points.
    pub fn settings(&self) -> &QuantileSettings {
        &self.settings
    }

    /// The generator of the fractions τ: a checkpoint saves it ([`Self::set_rng`] restores it), so
    /// that a resumed run draws the same fractions.
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Replace the fractions' generator (from a checkpoint).
    pub fn set_rng(&mut self, rng: Rng) {
        self.rng = rng;
    }

    /// The network and its target.
    pub fn net(&self) -> &CriticNet {
        &self.net
    }

    fn width(&self) -> usize {
        self.obs_dim + self.act_dim + self.settings.cosines
    }

    fn check_rows(&self, obs: &[f32], act: &[f32], batch: usize, what: &str) -> Result<()> {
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

    fn check_batch(&self, batch: &CostBatch<'_>, next_actions: &[f32]) -> Result<usize> {
        let n = batch.cost.len();
        if n == 0 {
            return Err(Error::InvalidArgument("the quantile critic's batch is empty".into()));
        }
        self.check_rows(batch.obs, batch.act, n, "obs/act")?;
        self.check_rows(batch.next_obs, next_actions, n, "next_obs/next_actions")?;
        if batch.terminated.len() != n {
            return Err(Error::Shape(format!("terminated has {} rows, cost has {n}", batch.terminated.len())));
        }
        for (name, column) in [("cost", batch.cost), ("terminated", batch.terminated)] {
            if let Some(i) = column.iter().position(|c| !c.is_finite()) {
                return Err(Error::InvalidArgument(format!("{name}[{i}] is {}, it must be finite", column[i])));
            }
        }
        Ok(n)
    }

    /// One complete update on a batch of transitions, for standalone use (WCSAC-IQN interleaves
    /// the same steps with its reward critics): three draws of fractions, the target, tail and
    /// training passes, the quantile Huber loss of the module documentation and one Adam step.
    /// `next_actions` are actions a′ ~ π(·|s′) from the policy being evaluated. The target network
    /// is not averaged: call [`Self::soft_update`].
    ///
    /// # Shapes
    /// See [`CostBatch`]; `next_actions`: `[batch, act_dim]`.
    pub fn update(&mut self, batch: &CostBatch<'_>, next_actions: &[f32]) -> Result<QuantileCriticLosses> {
        self.check_batch(batch, next_actions)?;
        let parallel = Arc::clone(&self.parallel);
        parallel.install(|| self.step(batch, next_actions, None, &parallel))
    }

    /// SAC's step 3–4 for this critic (its rows are not the engine's `[s, a]`): the update of
    /// [`Self::update`] on `batch` with the engine's a′, then, with the new parameters, the pass at
    /// (s, ã, τ) of the tail fractions and ∂(Σ Γ_α(s, ã)/n)/∂ã, kept for [`Self::actor_grads`].
    pub(crate) fn targets_and_step(
        &mut self,
        batch: &CostBatch<'_>,
        sampled: Sampled<'_>,
    ) -> Result<QuantileCriticLosses> {
        let n = self.check_batch(batch, sampled.next_actions)?;
        self.check_rows(batch.obs, sampled.actions, n, "obs/actions")?;
        let losses = self.step(batch, sampled.next_actions, Some(sampled.actions), sampled.lanes)?;
        self.policy_pass(sampled.lanes)?;
        Ok(losses)
    }

    /// The draws, passes, loss and Adam step of one update; with `actions`, also the rows at
    /// (s, ã) for [`Self::policy_pass`].
    fn step(
        &mut self,
        batch: &CostBatch<'_>,
        next_actions: &[f32],
        actions: Option<&[f32]>,
        lanes: &Parallel,
    ) -> Result<QuantileCriticLosses> {
        let n = batch.cost.len();
        let (nq, k) = (self.settings.quantiles, self.settings.cosines);
        let (od, ad, width) = (self.obs_dim, self.act_dim, self.width());
        let (gamma, kappa) = (self.gamma, self.settings.huber as f32);
        let right_ends = self.settings.cvar_points == CvarPoints::RightEnds;
        // 1. Three draws of fractions: training (τ̂, w), targets (τ̂′, w′) and the tail (τ, w).
        let s = &mut self.scratch;
        s.train.sample(&mut self.rng, n, nq, 1.0, false);
        s.next.sample(&mut self.rng, n, nq, 1.0, false);
        s.tail.sample(&mut self.rng, n, nq, self.alpha, right_ends);
        s.policy_rows = actions.map(|_| n);
        let half = n.div_ceil(2);
        s.parts[0].transitions = 0..half;
        s.parts[1].transitions = half..n;
        let (train, next, tail) = (&s.train, &s.next, &s.tail);
        let net = &self.net;
        let inv_rows = 1.0 / (n * nq) as f32;
        // 2. On each half: the rows, Z′ at (s′, a′, τ̂′) and the targets, Γ at (s, a, τ), Z at
        //    (s, a, τ̂), the loss and its gradient, and the parameter gradient.
        let work = |p: &mut Part| {
            let range = p.transitions.clone();
            let rows = range.len() * nq;
            p.loss = 0.0;
            p.value = 0.0;
            p.risk = 0.0;
            if rows == 0 {
                return;
            }
            fill_rows(batch.obs, od, batch.act, ad, &train.level, nq, k, range.clone(), &mut p.x);
            fill_rows(batch.next_obs, od, next_actions, ad, &next.level, nq, k, range.clone(), &mut p.x_next);
            fill_rows(batch.obs, od, batch.act, ad, &tail.level, nq, k, range.clone(), &mut p.x_tail);
            if let Some(pa) = actions {
                p.x_pi.clone_from(&p.x_tail);
                for (row, b) in
                    p.x_pi.chunks_exact_mut(width).zip(range.clone().flat_map(|b| std::iter::repeat_n(b, nq)))
                {
                    row[od..od + ad].copy_from_slice(&pa[b * ad..(b + 1) * ad]);
                }
            }
            // T_j = clip(c + γ(1 − d)·Z′(s′, a′, τ̂′_j))
            let z_next = net.target.forward(&p.x_next, rows, &mut p.aux);
            p.targets.resize(rows, 0.0);
            for (local, b) in range.clone().enumerate() {
                let mask = gamma * (1.0 - batch.terminated[b]);
                for j in 0..nq {
                    let r = local * nq + j;
                    p.targets[r] = (batch.cost[b] + mask * z_next[r]).clamp(QUANTILE_MIN, QUANTILE_MAX);
                }
            }
            // Γ_α(s, a) = Σ_i w_i·clip(Z(s, a, τ_i))
            let z_tail = net.online.forward(&p.x_tail, rows, &mut p.aux);
            let w_tail = &tail.weight[range.start * nq..range.end * nq];
            p.risk = z_tail.iter().zip(w_tail).map(|(z, w)| f64::from(w * z.clamp(QUANTILE_MIN, QUANTILE_MAX))).sum();
            // The quantile Huber loss and ∂L/∂Z_i = (1/(nN))·Σ_j w′_j|τ̂_i − 1{Z_i > T_j}|·H′_κ(Z_i − T_j)
            let z = net.online.forward(&p.x, rows, &mut p.tape);
            p.d.resize(rows, 0.0);
            for (local, b) in range.clone().enumerate() {
                let targets = &p.targets[local * nq..(local + 1) * nq];
                let w_next = &next.weight[b * nq..(b + 1) * nq];
                for i in 0..nq {
                    let r = local * nq + i;
                    let (zi, tau_hat) = (z[r], train.level[b * nq + i]);
                    p.value += f64::from(train.weight[b * nq + i] * zi);
                    let (mut loss, mut grad) = (0.0f32, 0.0f32);
                    for (t, w) in targets.iter().zip(w_next) {
                        let u = zi - t;
                        let below = if u > 0.0 {
                            1.0
                        } else if u < 0.0 {
                            0.0
                        } else {
                            0.5
                        };
                        let weight = w * (tau_hat - below).abs();
                        let (h, dh) = huber(u, kappa);
                        loss += weight * h;
                        grad += weight * dh;
                    }
                    p.loss += f64::from(loss);
                    p.d[r] = grad * inv_rows;
                }
            }
            p.grads.resize(net.online.num_params(), 0.0);
            net.online.backward(&p.x, &mut p.tape, &p.d, Some(&mut p.grads), None);
        };
        let [p0, p1] = &mut s.parts;
        lanes.join(|| work(p0), || work(p1));
        // 3. One Adam step on the summed gradient.
        s.grads.clone_from(&s.parts[0].grads);
        if !s.parts[1].transitions.is_empty() {
            for (g, h) in s.grads.iter_mut().zip(&s.parts[1].grads) {
                *g += h;
            }
        }
        let [p0, p1] = &s.parts;
        let losses = QuantileCriticLosses {
            quantile_loss: (p0.loss + p1.loss) / (n * nq) as f64,
            mean_cost_value: (p0.value + p1.value) / n as f64,
            mean_risk: (p0.risk + p1.risk) / n as f64,
        };
        self.adam_step(lanes)?;
        Ok(losses)
    }

    /// One Adam step of the online network on `scratch.grads`. [`CriticNet`] steps only on the
    /// gradient of its own tape, and its network and optimiser cannot be borrowed apart from
    /// outside, so the network is swapped out for the step (pointers only; no copy).
    fn adam_step(&mut self, lanes: &Parallel) -> Result<()> {
        std::mem::swap(&mut self.net.online, &mut self.spare);
        let result = self.net.adam_mut().step_parallel(self.spare.params_mut(), &self.scratch.grads, lanes);
        std::mem::swap(&mut self.net.online, &mut self.spare);
        result.map_err(|e| match e {
            Error::NonFinite { what, .. } => {
                Error::NonFinite { step: None, what: format!("cost quantile critic: {what}") }
            }
            other => other,
        })
    }

    /// The pass at (s, ã, τ) with the current parameters and ∂(Σ_b Γ_α(s_b, ã_b)/n)/∂ã into
    /// `scratch.unit_action_grad` (the clip passes no gradient); Γ_α(s, ã) summed into
    /// `scratch.risk_pi`.
    fn policy_pass(&mut self, lanes: &Parallel) -> Result<()> {
        let n = self.scratch.policy_rows.ok_or_else(|| {
            Error::InvalidArgument("the quantile critic's actor pass needs the rows of a step with actions".into())
        })?;
        let (nq, od, ad, width) = (self.settings.quantiles, self.obs_dim, self.act_dim, self.width());
        let s = &mut self.scratch;
        let (net, tail) = (&self.net, &s.tail);
        let unit = 1.0 / n as f32;
        let work = |p: &mut Part| {
            let range = p.transitions.clone();
            let rows = range.len() * nq;
            p.risk_pi = 0.0;
            p.action_grad.clear();
            if rows == 0 {
                return;
            }
            let z = net.online.forward(&p.x_pi, rows, &mut p.tape);
            let w_tail = &tail.weight[range.start * nq..range.end * nq];
            p.d.resize(rows, 0.0);
            for ((d, z), w) in p.d.iter_mut().zip(z).zip(w_tail) {
                p.risk_pi += f64::from(w * z.clamp(QUANTILE_MIN, QUANTILE_MAX));
                *d = if *z > QUANTILE_MIN && *z < QUANTILE_MAX { w * unit } else { 0.0 };
            }
            p.dx.resize(rows * width, 0.0);
            net.online.backward(&p.x_pi, &mut p.tape, &p.d, None, Some(&mut p.dx));
            p.action_grad.resize(range.len() * ad, 0.0);
            for (g, rows) in p.action_grad.chunks_exact_mut(ad).zip(p.dx.chunks_exact(nq * width)) {
                g.fill(0.0);
                for row in rows.chunks_exact(width) {
                    for (g, x) in g.iter_mut().zip(&row[od..od + ad]) {
                        *g += x;
                    }
                }
            }
        };
        let [p0, p1] = &mut s.parts;
        lanes.join(|| work(p0), || work(p1));
        s.risk_pi = s.parts[0].risk_pi + s.parts[1].risk_pi;
        s.unit_action_grad.clear();
        s.unit_action_grad.extend(s.parts[0].action_grad.iter().chain(&s.parts[1].action_grad));
        Ok(())
    }

    /// The gradient of an actor loss `weight·Σ_b Γ_α(s_b, ã_b)` with respect to ã, from the pass
    /// of the last [`Self::targets_and_step`] ([`Self::action_grads`] reads it). Returns the batch
    /// mean of Γ_α(s, ã).
    pub(crate) fn actor_grads(&mut self, weight: f32) -> f64 {
        let s = &mut self.scratch;
        let n = s.policy_rows.unwrap_or(0);
        // the pass kept ∂(ΣΓ/n)/∂ã
        let scale = weight * n as f32;
        s.action_grad.clear();
        s.action_grad.extend(s.unit_action_grad.iter().map(|g| scale * g));
        s.risk_pi / n.max(1) as f64
    }

    /// The batch size of the last pass at (s, ã) (0 before any).
    pub(crate) fn policy_rows(&self) -> usize {
        self.scratch.policy_rows.unwrap_or(0)
    }

    /// ∂(actor loss)/∂ã `[batch, act_dim]` after [`Self::actor_grads`].
    pub(crate) fn action_grads(&self) -> &[f32] {
        &self.scratch.action_grad
    }

    /// Polyak-average the target network: `target ← (1 − τ)·target + τ·online`.
    pub fn soft_update(&mut self, tau: f32) {
        self.net.soft_update(tau);
    }

    /// The tail levels of the deterministic read-out at risk level `alpha`: the midpoints
    /// 1 − α + α·(k − ½)/M, k = 1..M, of M equal fractions, weight 1/M each.
    fn grid(&self, alpha: f64) -> Vec<f32> {
        let m = self.settings.readout;
        (1..=m).map(|k| (1.0 - alpha + alpha * (k as f64 - 0.5) / m as f64) as f32).collect()
    }

    /// Z(s, a, τ) of the online network for every row of (obs, act) and every level in `levels`:
    /// `[batch, levels.len()]` row-major. Levels must be in [0, 1].
    ///
    /// # Shapes
    /// `obs`: `[batch, obs_dim]`, `act`: `[batch, act_dim]`.
    pub fn quantiles(&self, obs: &[f32], act: &[f32], levels: &[f32]) -> Result<Vec<f32>> {
        let batch = obs.len() / self.obs_dim.max(1);
        self.check_rows(obs, act, batch, "obs/act")?;
        if let Some(t) = levels.iter().find(|t| !(0.0..=1.0).contains(*t)) {
            return Err(Error::InvalidArgument(format!("quantile level τ = {t} is outside [0, 1]")));
        }
        let all: Vec<f32> = (0..batch).flat_map(|_| levels.iter().copied()).collect();
        let mut x = Vec::new();
        fill_rows(obs, self.obs_dim, act, self.act_dim, &all, levels.len(), self.settings.cosines, 0..batch, &mut x);
        let mut tape = Tape::default();
        Ok(self.net.online.forward(&x, batch * levels.len(), &mut tape).to_vec())
    }

    /// Γ_α(s, a) at the critic's risk level for every row of (obs, act), read at the midpoints of
    /// M equal fractions of the tail (see the module documentation), with the quantiles clipped to
    /// [1e-8, 1e8].
    ///
    /// # Shapes
    /// `obs`: `[batch, obs_dim]`, `act`: `[batch, act_dim]` → `[batch]`.
    pub fn cvar_values(&self, obs: &[f32], act: &[f32]) -> Result<Vec<f32>> {
        self.cvar_values_at(obs, act, self.risk)
    }

    /// [`Self::cvar_values`] at another risk measure (the quantile function does not depend on it).
    pub fn cvar_values_at(&self, obs: &[f32], act: &[f32], risk: RiskMeasure) -> Result<Vec<f32>> {
        let levels = self.grid(risk.level().get());
        let z = self.quantiles(obs, act, &levels)?;
        let nq = levels.len() as f32;
        Ok(z.chunks_exact(levels.len())
            .map(|row| row.iter().map(|z| z.clamp(QUANTILE_MIN, QUANTILE_MAX)).sum::<f32>() / nq)
            .collect())
    }

    /// Γ_α(s, a) as a candle tensor `[batch, 1]`, the same read-out as [`Self::cvar_values`],
    /// differentiable with respect to `act` (and `obs`): an actor written in candle can minimise it
    /// directly.
    ///
    /// # Shapes
    /// `obs`: `[batch, obs_dim]`, `act`: `[batch, act_dim]` → `[batch, 1]`.
    pub fn cvar(&self, obs: &Tensor, act: &Tensor) -> Result<Tensor> {
        let (batch, od) = obs.dims2()?;
        let ad = act.dims2()?.1;
        if od != self.obs_dim || ad != self.act_dim || act.dims2()?.0 != batch {
            return Err(Error::Shape(format!(
                "obs {:?} and act {:?} are not [batch, {}] and [batch, {}]",
                obs.dims(),
                act.dims(),
                self.obs_dim,
                self.act_dim
            )));
        }
        let levels = self.grid(self.risk.level().get());
        let (m, k) = (levels.len(), self.settings.cosines);
        let mut features = vec![0.0f32; m * k];
        for (row, &tau) in features.chunks_exact_mut(k).zip(&levels) {
            cosine_features(tau, row);
        }
        let features = Tensor::from_slice(&features, (1, m, k), obs.device())?.broadcast_as((batch, m, k))?;
        let sa = Tensor::cat(&[obs, act], 1)?.unsqueeze(1)?.broadcast_as((batch, m, od + ad))?;
        let x = Tensor::cat(&[&sa, &features], 2)?.reshape((batch * m, od + ad + k))?;
        let z = self.net.online.forward_tensor(&x)?.reshape((batch, m))?;
        Ok(z.clamp(QUANTILE_MIN, QUANTILE_MAX)?.mean_keepdim(1)?)
    }

    /// Named tensors of the network: `{prefix}.online.*` and `{prefix}.target.*`.
    pub fn tensors(&self, prefix: &str) -> Result<Vec<(String, Tensor)>> {
        self.net.tensors(prefix)
    }

    /// Load what [`Self::tensors`] wrote.
    pub fn load_tensors(&mut self, prefix: &str, tensors: &HashMap<String, Tensor>) -> Result<()> {
        self.net.load_tensors(prefix, tensors)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::reference::{CandleMlp, adam};
    use candle_core::{DType, Device, Var};
    use candle_nn::Optimizer;

    const OBS: usize = 3;
    const ACT: usize = 2;

    fn config(points: CvarPoints) -> QuantileCriticConfig {
        QuantileCriticConfig {
            hidden: vec![16, 12],
            adam: AdamConfig::with_lr(1e-2),
            gamma: 0.9,
            risk: RiskMeasure::cvar(0.25).expect("alpha"),
            quantile: QuantileSettings { quantiles: 5, cosines: 6, huber: 1.0, cvar_points: points, readout: 5 },
        }
    }

    struct Data {
        obs: Vec<f32>,
        act: Vec<f32>,
        cost: Vec<f32>,
        next_obs: Vec<f32>,
        terminated: Vec<f32>,
        next_act: Vec<f32>,
        pi_act: Vec<f32>,
    }

    impl Data {
        fn new(n: usize, seed: u64) -> Self {
            let mut rng = Rng::seed_from(seed);
            let mut v =
                |len: usize, s: f64| -> Vec<f32> { (0..len).map(|_| rng.uniform_range(-s, s) as f32).collect() };
            let obs = v(n * OBS, 1.0);
            let act = v(n * ACT, 1.0);
            // costs around the clip and across the Huber threshold
            let cost = v(n, 3.0).into_iter().map(|c| c.abs()).collect();
            let next_obs = v(n * OBS, 1.0);
            let next_act = v(n * ACT, 1.0);
            let pi_act = v(n * ACT, 1.0);
            let terminated = (0..n).map(|i| if i % 3 == 0 { 1.0 } else { 0.0 }).collect();
            Self { obs, act, cost, next_obs, terminated, next_act, pi_act }
        }

        fn batch(&self) -> CostBatch<'_> {
            CostBatch {
                obs: &self.obs,
                act: &self.act,
                cost: &self.cost,
                next_obs: &self.next_obs,
                terminated: &self.terminated,
            }
        }
    }

    #[test]
    fn cosine_features_match_cos() {
        let mut out = [0.0f32; 64];
        for tau in [0.0f32, 1e-6, 0.013, 0.37, 0.5, 0.91, 0.999_99, 1.0] {
            cosine_features(tau, &mut out);
            for (k, v) in out.iter().enumerate() {
                let exact = (std::f64::consts::PI * (k + 1) as f64 * f64::from(tau)).cos();
                assert!((f64::from(*v) - exact).abs() < 1e-6, "τ {tau}, k {}: {v} vs {exact}", k + 1);
            }
        }
    }

    #[test]
    fn fractions_follow_the_reference_draw() {
        // get_tau of wcsac-iqn.py: presum = (u + 0.1)/Σ(u + 0.1), tau = cumsum, tau_hat = midpoints,
        // then 1 − α + α·tau; checked against the same arithmetic on the same draws.
        let (n, nq, alpha) = (4, 7, 0.3);
        for right_ends in [true, false] {
            let mut f = Fractions::default();
            let mut rng = Rng::seed_from(5);
            f.sample(&mut rng, n, nq, alpha, right_ends);
            let mut replay = Rng::seed_from(5);
            for b in 0..n {
                let u: Vec<f64> = (0..nq).map(|_| replay.uniform() + 0.1).collect();
                let total: f64 = u.iter().sum();
                let mut tau = 0.0;
                for (i, u) in u.iter().enumerate() {
                    let presum = u / total;
                    let point = if right_ends { tau + presum } else { tau + presum / 2.0 };
                    tau += presum;
                    assert!((f64::from(f.weight[b * nq + i]) - presum).abs() < 1e-7);
                    let level = 1.0 - alpha + alpha * point;
                    assert!((f64::from(f.level[b * nq + i]) - level).abs() < 1e-6);
                    assert!(f.level[b * nq + i] >= (1.0 - alpha) as f32 && f.level[b * nq + i] <= 1.0);
                }
                let sum: f32 = f.weight[b * nq..(b + 1) * nq].iter().sum();
                assert!((sum - 1.0).abs() < 1e-6);
                if right_ends {
                    assert_eq!(f.level[b * nq + nq - 1], 1.0, "the last right end is τ = 1");
                }
                // every weight is at least 0.1/(1.1·N) and at most 1.1/(0.1·N) of the mean
                assert!(f.weight[b * nq..(b + 1) * nq].iter().all(|w| *w > 0.1 / 1.1 / nq as f32));
            }
            assert_eq!(rng, replay, "N·batch draws");
        }
    }

    /// The network in candle: online `Var`s and target, the rows of `levels` at (obs, act).
    fn candle_rows(levels: &[f32], obs: &Tensor, act: &Tensor, nq: usize, k: usize) -> Tensor {
        let n = obs.dims()[0];
        let mut features = vec![0.0f32; n * nq * k];
        for (row, &tau) in features.chunks_exact_mut(k).zip(levels) {
            cosine_features(tau, row);
        }
        let features = Tensor::from_slice(&features, (n, nq, k), obs.device()).expect("features");
        let sa = Tensor::cat(&[obs, act], 1).expect("sa").unsqueeze(1).expect("sa");
        let sa = sa.broadcast_as((n, nq, OBS + ACT)).expect("sa");
        Tensor::cat(&[&sa, &features], 2).expect("x").reshape((n * nq, OBS + ACT + k)).expect("x")
    }

    /// The same updates in candle autograd: the network as candle-nn `Linear` layers over `Var`s,
    /// the loss from tensor ops on the same rows and fractions (replayed from a clone of the
    /// critic's generator), and candle-nn's AdamW (weight decay 0, which is Adam). Returns the
    /// online parameters after `k` updates and each update's loss.
    fn candle_updates(critic: &QuantileSafetyCritic, data: &Data, k: usize) -> (Vec<f32>, Vec<f64>) {
        let dev = Device::Cpu;
        let cfg = config(critic.settings.cvar_points);
        let (nq, kc) = (cfg.quantile.quantiles, cfg.quantile.cosines);
        let n = data.cost.len();
        let online = CandleMlp::from_mlp(&critic.net.online).expect("online");
        let target = CandleMlp::from_mlp(&critic.net.target).expect("target");
        let mut opt = adam(online.vars(), cfg.adam.lr).expect("adam");
        let mut rng = critic.rng.clone();
        let mut losses = Vec::new();
        let (mut train, mut next, mut tail) = (Fractions::default(), Fractions::default(), Fractions::default());
        let t = |v: &[f32], shape: (usize, usize)| Tensor::from_slice(v, shape, &dev).expect("tensor");
        let (obs, act) = (t(&data.obs, (n, OBS)), t(&data.act, (n, ACT)));
        let (next_obs, next_act) = (t(&data.next_obs, (n, OBS)), t(&data.next_act, (n, ACT)));
        let cost = t(&data.cost, (n, 1));
        let not_done = (1.0 - t(&data.terminated, (n, 1))).expect("1 - d");
        for _ in 0..k {
            train.sample(&mut rng, n, nq, 1.0, false);
            next.sample(&mut rng, n, nq, 1.0, false);
            tail.sample(&mut rng, n, nq, 0.25, critic.settings.cvar_points == CvarPoints::RightEnds);
            let z = online.forward(&candle_rows(&train.level, &obs, &act, nq, kc)).expect("z");
            let z_next = target.forward(&candle_rows(&next.level, &next_obs, &next_act, nq, kc)).expect("z'");
            let (z, z_next) = (z.reshape((n, nq)).expect("z"), z_next.reshape((n, nq)).expect("z'"));
            // T_j = clip(c + γ(1 − d)·Z′_j), no gradient
            let target_values = (not_done.broadcast_mul(&z_next).expect("mask") * 0.9).expect("γ");
            let targets =
                cost.broadcast_add(&target_values).expect("T").clamp(QUANTILE_MIN, QUANTILE_MAX).expect("clip");
            let targets = targets.detach();
            // u_ij = Z_i − T_j: [n, i, j]
            let u = z.unsqueeze(2).expect("u").broadcast_sub(&targets.unsqueeze(1).expect("T")).expect("u");
            let above = u.gt(0.0).expect("gt").to_dtype(DType::F32).expect("f32").detach();
            let tau_hat = Tensor::from_slice(&train.level, (n, nq, 1), &dev).expect("τ̂");
            let w_next = Tensor::from_slice(&next.weight, (n, 1, nq), &dev).expect("w′");
            let weight =
                tau_hat.broadcast_sub(&above).expect("-").abs().expect("|·|").broadcast_mul(&w_next).expect("w");
            // H_1(u) = ½·min(|u|, 1)² + (|u| − min(|u|, 1))
            let a = u.abs().expect("|u|");
            let small = a.minimum(1.0).expect("min");
            let h = ((small.sqr().expect("sq") * 0.5).expect("½") + (&a - &small).expect("lin")).expect("H");
            let loss = (weight * h).expect("ρ").sum(2).expect("Σ_j").mean_all().expect("mean");
            losses.push(f64::from(loss.to_scalar::<f32>().expect("loss")));
            opt.backward_step(&loss).expect("step");
        }
        (online.flat().expect("flat"), losses)
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn updates_match_candle_autograd() {
        for points in [CvarPoints::RightEnds, CvarPoints::Midpoints] {
            let data = Data::new(9, 1);
            let mut critic =
                QuantileSafetyCritic::new(OBS, ACT, &config(points), &mut Rng::seed_from(2)).expect("critic");
            let target_before = critic.net.target.params().to_vec();
            let (reference, ref_losses) = candle_updates(&critic, &data, 6);
            let mut losses = Vec::new();
            for _ in 0..6 {
                losses.push(critic.update(&data.batch(), &data.next_act).expect("update").quantile_loss);
            }
            for (a, b) in losses.iter().zip(&ref_losses) {
                assert!((a - b).abs() < 1e-5 * b.abs().max(1.0), "loss {a} vs candle {b}");
            }
            // lr 1e-2 for 6 steps: equal steps leave float32 rounding only
            let diff = max_diff(critic.net.online.params(), &reference);
            assert!(diff < 2e-5, "{points:?}: max |Δθ| = {diff}");
            assert_eq!(critic.net.target.params(), &target_before[..], "update does not average the target");
        }
    }

    #[test]
    fn actor_gradient_matches_candle_autograd() {
        for points in [CvarPoints::RightEnds, CvarPoints::Midpoints] {
            let data = Data::new(7, 3);
            let cfg = config(points);
            let (nq, k, n) = (cfg.quantile.quantiles, cfg.quantile.cosines, data.cost.len());
            let mut critic = QuantileSafetyCritic::new(OBS, ACT, &cfg, &mut Rng::seed_from(4)).expect("critic");
            // the tail fractions of the next update, replayed
            let mut replay = critic.rng.clone();
            let mut tail = Fractions::default();
            for alpha in [1.0, 1.0, 0.25] {
                tail.sample(&mut replay, n, nq, alpha, alpha < 1.0 && points == CvarPoints::RightEnds);
            }
            let lanes = Parallel::new(1).expect("lanes");
            let sampled = Sampled { next_actions: &data.next_act, actions: &data.pi_act, lanes: &lanes };
            critic.targets_and_step(&data.batch(), sampled).expect("step");
            let weight = 0.37;
            let risk_pi = critic.actor_grads(weight);
            // candle: weight·Σ_b Σ_i w_bi·clip(Z(s_b, ã_b, τ_bi)) with the stepped network
            let dev = Device::Cpu;
            let online = CandleMlp::from_mlp(&critic.net.online).expect("online");
            let obs = Tensor::from_slice(&data.obs, (n, OBS), &dev).expect("obs");
            let act = Var::from_slice(&data.pi_act, (n, ACT), &dev).expect("ã");
            let z = online.forward(&candle_rows(&tail.level, &obs, act.as_tensor(), nq, k)).expect("z");
            let z = z.reshape((n, nq)).expect("z").clamp(QUANTILE_MIN, QUANTILE_MAX).expect("clip");
            let w = Tensor::from_slice(&tail.weight, (n, nq), &dev).expect("w");
            let gamma = (z * w).expect("wz").sum(1).expect("Γ");
            let mean = f64::from(gamma.mean_all().expect("mean").to_scalar::<f32>().expect("Γ̄"));
            assert!((risk_pi - mean).abs() < 1e-5 * mean.abs().max(1.0), "Γ(s, ã) {risk_pi} vs candle {mean}");
            let grads = (gamma.sum_all().expect("Σ") * f64::from(weight)).expect("λ").backward().expect("backward");
            let expected =
                grads.get(act.as_tensor()).expect("dã").flatten_all().expect("flat").to_vec1::<f32>().expect("v");
            let diff = max_diff(critic.action_grads(), &expected);
            assert!(diff < 1e-5, "{points:?}: max |Δ ∂/∂ã| = {diff}: {:?} vs {expected:?}", critic.action_grads());
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let data = Data::new(11, 8);
        let cfg = config(CvarPoints::RightEnds);
        let mut one = QuantileSafetyCritic::new(OBS, ACT, &cfg, &mut Rng::seed_from(9)).expect("critic");
        let mut two = one.clone().with_threads(2).expect("lanes");
        for _ in 0..4 {
            let a = one.update(&data.batch(), &data.next_act).expect("1 lane");
            let b = two.update(&data.batch(), &data.next_act).expect("2 lanes");
            assert_eq!(a, b);
            one.soft_update(0.1);
            two.soft_update(0.1);
        }
        assert_eq!(one.net.online.params(), two.net.online.params());
        assert_eq!(one.net.target.params(), two.net.target.params());
    }

    #[test]
    fn read_outs_agree() -> Result<()> {
        let data = Data::new(5, 12);
        let mut critic = QuantileSafetyCritic::new(OBS, ACT, &config(CvarPoints::Midpoints), &mut Rng::seed_from(1))?;
        critic.update(&data.batch(), &data.next_act)?;
        let values = critic.cvar_values(&data.obs, &data.act)?;
        let dev = Device::Cpu;
        let obs = Tensor::from_slice(&data.obs, (5, OBS), &dev)?;
        let act = Tensor::from_slice(&data.act, (5, ACT), &dev)?;
        let tensor = critic.cvar(&obs, &act)?;
        assert_eq!(tensor.dims(), &[5, 1]);
        assert!(max_diff(&values, &tensor.flatten_all()?.to_vec1::<f32>()?) < 1e-5);
        // the read-out of α = 0.25 with M = 5 midpoints is 0.775, 0.825, …, 0.975
        let levels = [0.775f32, 0.825, 0.875, 0.925, 0.975];
        let z = critic.quantiles(&data.obs, &data.act, &levels)?;
        assert_eq!(z.len(), 5 * 5);
        let by_hand: Vec<f32> = z
            .chunks_exact(5)
            .map(|r| r.iter().map(|z| z.clamp(QUANTILE_MIN, QUANTILE_MAX)).sum::<f32>() / 5.0)
            .collect();
        assert!(max_diff(&values, &by_hand) < 1e-6);
        // α = 1 reads the whole distribution: the mean
        let mean = critic.cvar_values_at(&data.obs, &data.act, RiskMeasure::Expectation)?;
        let full = critic.quantiles(&data.obs, &data.act, &[0.1, 0.3, 0.5, 0.7, 0.9])?;
        let by_hand: Vec<f32> = full
            .chunks_exact(5)
            .map(|r| r.iter().map(|z| z.clamp(QUANTILE_MIN, QUANTILE_MAX)).sum::<f32>() / 5.0)
            .collect();
        assert!(max_diff(&mean, &by_hand) < 1e-6);
        let err = critic.quantiles(&data.obs, &data.act, &[0.5, 1.5]).expect_err("level");
        assert!(err.to_string().contains("τ = 1.5"), "{err}");
        Ok(())
    }

    #[test]
    fn checkpoints_restore_the_next_update() -> Result<()> {
        let data = Data::new(6, 21);
        let cfg = config(CvarPoints::RightEnds);
        let mut a = QuantileSafetyCritic::new(OBS, ACT, &cfg, &mut Rng::seed_from(3))?;
        a.update(&data.batch(), &data.next_act)?;
        a.soft_update(0.5);
        let tensors: HashMap<_, _> = a.tensors("cost_quantile")?.into_iter().collect();
        assert!(
            tensors.contains_key("cost_quantile.online.0.weight")
                && tensors.contains_key("cost_quantile.target.2.bias")
        );
        let mut b = QuantileSafetyCritic::new(OBS, ACT, &cfg, &mut Rng::seed_from(77))?;
        b.load_tensors("cost_quantile", &tensors)?;
        b.set_rng(a.rng().clone());
        b.net.adam_mut().set_state(a.net.adam().state().clone())?;
        assert_eq!(a.update(&data.batch(), &data.next_act)?, b.update(&data.batch(), &data.next_act)?);
        assert_eq!(a.net.online.params(), b.net.online.params());
        Ok(())
    }

    #[test]
    fn errors_name_the_bad_value() {
        let data = Data::new(4, 2);
        let cfg = config(CvarPoints::RightEnds);
        let mut critic = QuantileSafetyCritic::new(OBS, ACT, &cfg, &mut Rng::seed_from(0)).expect("critic");
        let mut cost = data.cost.clone();
        cost[2] = f32::NAN;
        let batch = CostBatch { cost: &cost, ..data.batch() };
        let err = critic.update(&batch, &data.next_act).expect_err("nan");
        assert!(err.to_string().contains("cost[2] is NaN"), "{err}");
        let err = critic.update(&data.batch(), &data.next_act[1..]).expect_err("shape");
        assert!(err.to_string().contains("next_obs/next_actions"), "{err}");
        let empty = CostBatch { obs: &[], act: &[], cost: &[], next_obs: &[], terminated: &[] };
        assert!(critic.update(&empty, &[]).is_err());
        for (settings, needle) in [
            (QuantileSettings { quantiles: 0, ..Default::default() }, "quantiles = 0"),
            (QuantileSettings { cosines: 0, ..Default::default() }, "cosines = 0"),
            (QuantileSettings { huber: -1.0, ..Default::default() }, "huber = -1"),
            (QuantileSettings { huber: f64::NAN, ..Default::default() }, "huber = NaN"),
            (QuantileSettings { readout: 0, ..Default::default() }, "readout = 0"),
        ] {
            let cfg = QuantileCriticConfig { quantile: settings, ..config(CvarPoints::RightEnds) };
            let err = QuantileSafetyCritic::new(OBS, ACT, &cfg, &mut Rng::seed_from(0)).expect_err(needle);
            assert!(err.to_string().contains(needle), "{err}");
        }
        let cfg = QuantileCriticConfig { gamma: 1.5, ..config(CvarPoints::RightEnds) };
        let err = QuantileSafetyCritic::new(OBS, ACT, &cfg, &mut Rng::seed_from(0)).expect_err("gamma");
        assert!(err.to_string().contains("gamma = 1.5"), "{err}");
        // α outside (0, 1] cannot reach the critic: the config rejects it, naming it
        let json = r#"{"hidden":[8],"adam":{"lr":0.001,"beta1":0.9,"beta2":0.999,"eps":1e-8},"gamma":0.99,"risk":{"kind":"cvar","alpha":1.5}}"#;
        let err = serde_json::from_str::<QuantileCriticConfig>(json).expect_err("alpha");
        assert!(err.to_string().contains("1.5"), "{err}");
        let json = r#"{"hidden":[8],"adam":{"lr":0.001,"beta1":0.9,"beta2":0.999,"eps":1e-8},"gamma":0.99,"risk":{"kind":"cvar","alpha":0.1},"quantile":{"quantiles":8}}"#;
        let cfg: QuantileCriticConfig = serde_json::from_str(json).expect("partial settings take defaults");
        assert_eq!(cfg.quantile, QuantileSettings { quantiles: 8, ..Default::default() });
        let actor = critic.actor_grads(1.0);
        assert_eq!(actor, 0.0, "no actor pass without a step with actions");
    }
}
