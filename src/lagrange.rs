//! The Lagrange multiplier λ ≥ 0 of a cost constraint, as one component shared by every
//! Lagrangian method: SAC-Lagrangian, WCSAC and CVaR-SAC off-policy, PPO- and TRPO-Lagrangian
//! on-policy.
//!
//! The constrained problem max J_R s.t. J_C ≤ d becomes min_λ≥0 max_π J_R − λ(J_C − d): λ rises
//! while the constraint is violated and falls (to 0) while it is satisfied. The update is gradient
//! descent on `loss_λ = λ·(d − Ĵ_C)` with Adam, as in WCSAC (`wc_sac/sac/wcsac.py`: `lr·lr_scale`
//! = 1e-3·50 = 0.05) and OmniSafe (`common/lagrange.py`). Note that Adam on one scalar takes steps
//! of about ±lr whatever the size of the violation (HaozheTian/Torch-PPO-Lagrangian#1), so `lr`
//! is the speed of λ in units per update.
//!
//! PPO- and TRPO-Lagrangian (openai/safety-starter-agents 4151a28, `safe_rl/pg/run_agent.py`
//! l. 137–153, `penalty_param_loss=True`) take the softplus form with λ₀ = 1 and lr 0.05 and
//! descend `−ρ·(Ĵ_C − d)` on ρ itself, without the factor ∂λ/∂ρ = sigmoid(ρ) of this module's
//! gradient; with Adam on one scalar the factor changes the step little (the sign is the same and
//! Adam divides by the gradient's running scale).
//!
//! ## PID-Lagrangian
//! [`Multiplier::Pid`] replaces the gradient step by the PID controller of Stooke, Achiam &
//! Abbeel (ICML 2020, "Responsive Safety in Reinforcement Learning by PID Lagrangian Methods",
//! Algorithm 2), as OmniSafe implements it (`omnisafe/common/pid_lagrange.py`, `pid_update`,
//! commit 15603dd), with the violation e = Ĵ_C − d of each call:
//!
//! - integral I ← max(0, I + K_i·e), starting at `initial`;
//! - proportional P ← α_p·P + (1 − α_p)·e (an exponential moving average of e);
//! - derivative: the EMA of the cost, D ← α_d·D + (1 − α_d)·Ĵ_C, against its value `d_delay`
//!   calls earlier (0 before that many calls), ∂ = max(0, D − D_{−delay});
//! - λ = clip(K_p·P + I + K_d·∂, 0, `penalty_max`); λ = 0 before the first call.
//!
//! OmniSafe clips λ at `penalty_max` but not I, so a long violation winds I up far past the cap,
//! and λ then stays at the cap for as many calls as the integral takes to come back down, however
//! well the constraint is met meanwhile (integral windup). [`PidConfig::anti_windup`] clamps I to
//! [0, `penalty_max`] after each step (the integrator clamping of control practice, e.g. Åström &
//! Hägglund, "Advanced PID Control", 2006, §3.5), so λ leaves the cap as soon as the violation
//! turns negative. It is off by default, as in OmniSafe.
//!
//! The derivative term only ever raises λ (it reacts to a rising cost, never to a falling one),
//! and the integral is the plain Lagrangian's λ with step K_i·e. The gains act per call: on-policy
//! methods call once per epoch with the epoch's mean episode cost (as the paper), the SAC family
//! once per gradient step with its batch estimate, where smaller gains are needed.

use crate::nn::{Adam, AdamConfig, AdamState};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// How λ is learned and kept non-negative.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum Multiplier {
    /// λ = softplus(ρ) with ρ the optimised variable (WCSAC; ρ₀ = 0 gives λ₀ = ln 2).
    #[default]
    Softplus,
    /// λ optimised directly and projected onto [0, ∞) after each step (OmniSafe).
    Projected,
    /// λ from the PID controller of [`PidConfig`] (see the module documentation); `lr` is unused
    /// and `initial` is the integral term's start.
    Pid,
    /// λ = exp(ρ), stepped multiplicatively (exponentiated gradient): ρ ← ρ + lr·(Ĵ − d)/max(d, 1),
    /// then λ clipped to [[`LOG_MULTIPLIER_MIN`], `max`]. A plain step, not Adam: each update
    /// changes λ by the factor e^{lr·(Ĵ − d)/d}, in proportion to the *relative* violation (so
    /// its fixed point is E[Ĵ] = d, unbiased by any clipping of the step), and λ crosses orders of
    /// magnitude in a few hundred updates and comes back as fast. Adam on one
    /// scalar does neither reliably when the violation's scale changes by orders of magnitude
    /// (early crashes, then a small violation): its second moment remembers the large gradients
    /// for ~1/(1 − β₂) = 1000 updates and shrinks every later step. For constraints whose
    /// multiplier must reach tens, such as a rare crash traded against a reward earned every step
    /// (the `Softplus` form at lr 0.01 moves λ by about 0.01 per update). λ₀ must be > 0;
    /// `max` defaults to [`LOG_MULTIPLIER_MAX`].
    Log,
}

/// The smallest λ of [`Multiplier::Log`]: low enough to be no constraint, high enough to climb
/// back to 1 in ln(1000)/lr updates.
pub const LOG_MULTIPLIER_MIN: f64 = 1e-3;
/// The default largest λ of [`Multiplier::Log`] (as OmniSafe's PID `penalty_max`).
pub const LOG_MULTIPLIER_MAX: f64 = 100.0;

/// Gains and filters of the PID-Lagrangian multiplier. `Default` holds OmniSafe's
/// (`omnisafe/configs/on-policy/CPPOPID.yaml`, `lagrange_cfgs`, commit 15603dd).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PidConfig {
    /// K_p, the proportional gain (OmniSafe `pid_kp`: 0.1).
    pub kp: f64,
    /// K_i, the integral gain (OmniSafe `pid_ki`: 0.01).
    pub ki: f64,
    /// K_d, the derivative gain (OmniSafe `pid_kd`: 0.01).
    pub kd: f64,
    /// Calls between the two cost averages of the derivative (OmniSafe `pid_d_delay`: 10).
    pub d_delay: usize,
    /// α_p, the EMA factor of the proportional term (OmniSafe `pid_delta_p_ema_alpha`: 0.95).
    pub p_ema: f64,
    /// α_d, the EMA factor of the cost in the derivative term (OmniSafe `pid_delta_d_ema_alpha`: 0.95).
    pub d_ema: f64,
    /// The largest λ (OmniSafe `penalty_max`: 100, which it applies only without `sum_norm`; here
    /// always).
    pub penalty_max: f64,
    /// Clamp the integral I to [0, `penalty_max`] after each step, so that it cannot wind up
    /// past the cap (see the module documentation). OmniSafe does not: `false`.
    pub anti_windup: bool,
}

impl Default for PidConfig {
    fn default() -> Self {
        Self {
            kp: 0.1,
            ki: 0.01,
            kd: 0.01,
            d_delay: 10,
            p_ema: 0.95,
            d_ema: 0.95,
            penalty_max: 100.0,
            anti_windup: false,
        }
    }
}

impl PidConfig {
    /// Check every value; the error names the field.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [("kp", self.kp), ("ki", self.ki), ("kd", self.kd)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidConfig(format!("pid.{name} = {v} must be finite and ≥ 0")));
            }
        }
        for (name, v) in [("p_ema", self.p_ema), ("d_ema", self.d_ema)] {
            if !(0.0..1.0).contains(&v) {
                return Err(Error::InvalidConfig(format!("pid.{name} = {v} must be in [0, 1)")));
            }
        }
        if self.d_delay == 0 {
            return Err(Error::InvalidConfig("pid.d_delay = 0 must be at least 1".into()));
        }
        if !(self.penalty_max.is_finite() && self.penalty_max > 0.0) {
            return Err(Error::InvalidConfig(format!("pid.penalty_max = {} must be positive", self.penalty_max)));
        }
        Ok(())
    }
}

/// The PID controller's memory, for checkpoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PidState {
    /// I, the integral term.
    pub integral: f64,
    /// P, the EMA of the violation.
    pub proportional: f64,
    /// D, the EMA of the cost.
    pub cost_ema: f64,
    /// The last `d_delay` values of D, oldest first (starts as `[0]`).
    pub history: Vec<f64>,
    /// λ, the controller's output.
    pub penalty: f64,
}

impl PidState {
    fn new(initial: f64) -> Self {
        Self { integral: initial, proportional: 0.0, cost_ema: 0.0, history: vec![0.0], penalty: 0.0 }
    }

    /// One controller step on the cost estimate `estimate` against `limit` (OmniSafe's
    /// `pid_update`, line by line, with the integral clamped at `penalty_max` under
    /// `anti_windup`).
    fn update(&mut self, cfg: &PidConfig, estimate: f64, limit: f64) {
        let delta = estimate - limit;
        self.integral = (self.integral + delta * cfg.ki).max(0.0);
        if cfg.anti_windup {
            self.integral = self.integral.min(cfg.penalty_max);
        }
        self.proportional = cfg.p_ema * self.proportional + (1.0 - cfg.p_ema) * delta;
        self.cost_ema = cfg.d_ema * self.cost_ema + (1.0 - cfg.d_ema) * estimate;
        let derivative = (self.cost_ema - self.history[0]).max(0.0);
        let output = cfg.kp * self.proportional + self.integral + cfg.kd * derivative;
        self.penalty = output.max(0.0).min(cfg.penalty_max);
        self.history.push(self.cost_ema);
        if self.history.len() > cfg.d_delay {
            self.history.remove(0);
        }
    }
}

/// Configuration of a [`Lagrange`] multiplier.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LagrangeConfig {
    /// λ₀, the initial multiplier (≥ 0; > 0 for `Softplus`). WCSAC: softplus(0) = ln 2.
    pub initial: f64,
    /// Adam learning rate of the multiplier (WCSAC: 1e-3 × `lr_s` 50 = 0.05).
    pub lr: f64,
    /// Parameterisation.
    pub multiplier: Multiplier,
    /// The controller of [`Multiplier::Pid`] (ignored otherwise).
    pub pid: PidConfig,
    /// The largest λ, if any: λ is clipped to it after every update (`Pid` has its own
    /// `pid.penalty_max`; `Log` uses [`LOG_MULTIPLIER_MAX`] when this is `None`).
    pub max: Option<f64>,
}

impl Default for LagrangeConfig {
    /// WCSAC's: λ₀ = ln 2 (softplus of 0), lr 0.05, softplus.
    fn default() -> Self {
        Self {
            initial: std::f64::consts::LN_2,
            lr: 0.05,
            multiplier: Multiplier::Softplus,
            pid: PidConfig::default(),
            max: None,
        }
    }
}

/// A Lagrange multiplier. See the module documentation.
///
/// ```
/// use tailsafe::lagrange::{Lagrange, LagrangeConfig};
/// let mut lambda = Lagrange::new(LagrangeConfig::default())?;
/// let before = lambda.value();
/// lambda.update(5.0, 2.0)?; // the constraint estimate 5 exceeds its limit 2
/// assert!(lambda.value() > before);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct Lagrange {
    config: LagrangeConfig,
    /// The optimised variable: ρ for `Softplus`, λ for `Projected` (`initial` for `Pid`, unused).
    raw: f32,
    adam: Adam,
    /// The controller of `Pid`.
    pid: Option<PidState>,
}

/// Checkpointable state of a [`Lagrange`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LagrangeState {
    /// The optimised variable.
    pub raw: f32,
    /// Its Adam state.
    pub adam: AdamState,
    /// The PID controller's memory (`Pid` only; absent in checkpoints written before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pid: Option<PidState>,
}

fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

impl Lagrange {
    /// A multiplier starting at `config.initial`.
    pub fn new(config: LagrangeConfig) -> Result<Self> {
        let LagrangeConfig { initial, lr, multiplier, pid, max } = config;
        if !(initial.is_finite() && initial >= 0.0) {
            return Err(Error::InvalidConfig(format!("initial Lagrange multiplier {initial} must be finite and ≥ 0")));
        }
        if let Some(m) = max
            && !(m.is_finite() && m > 0.0 && m >= initial)
        {
            return Err(Error::InvalidConfig(format!(
                "Lagrange multiplier max = {m} must be finite, positive and ≥ the initial value {initial}"
            )));
        }
        let raw = match multiplier {
            Multiplier::Projected => initial,
            Multiplier::Pid => {
                pid.validate()?;
                initial
            }
            Multiplier::Softplus => {
                if initial <= 0.0 {
                    return Err(Error::InvalidConfig(
                        "a softplus Lagrange multiplier cannot start at 0; use a small positive value".into(),
                    ));
                }
                // inverse softplus: ρ = log(e^λ − 1)
                initial + (-(-initial).exp()).ln_1p()
            }
            Multiplier::Log => {
                if initial <= 0.0 {
                    return Err(Error::InvalidConfig(format!(
                        "a log Lagrange multiplier cannot start at {initial}; use a positive value"
                    )));
                }
                initial.clamp(LOG_MULTIPLIER_MIN, max.unwrap_or(LOG_MULTIPLIER_MAX)).ln()
            }
        };
        let adam = AdamConfig::with_lr(lr);
        adam.validate("Lagrange multiplier")?;
        let pid = (multiplier == Multiplier::Pid).then(|| PidState::new(initial));
        Ok(Self { config, raw: raw as f32, adam: Adam::new(adam, 1), pid })
    }

    /// λ.
    pub fn value(&self) -> f64 {
        match (&self.pid, self.config.multiplier) {
            (Some(pid), _) => pid.penalty,
            (None, Multiplier::Softplus) => softplus(f64::from(self.raw)),
            (None, Multiplier::Log) => f64::from(self.raw).exp(),
            (None, _) => f64::from(self.raw),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &LagrangeConfig {
        &self.config
    }

    /// One step of `loss_λ = λ·(limit − estimate)`: λ rises when `estimate` > `limit` (for
    /// `Pid`, one controller step on the violation `estimate − limit`).
    pub fn update(&mut self, estimate: f64, limit: f64) -> Result<()> {
        if !estimate.is_finite() {
            return Err(Error::NonFinite { step: None, what: format!("the constraint estimate is {estimate}") });
        }
        if let Some(pid) = &mut self.pid {
            pid.update(&self.config.pid, estimate, limit);
            return Ok(());
        }
        if self.config.multiplier == Multiplier::Log {
            let relative = (estimate - limit) / limit.max(1.0);
            let max = self.config.max.unwrap_or(LOG_MULTIPLIER_MAX);
            let raw = f64::from(self.raw) + self.config.lr * relative;
            self.raw = raw.clamp(LOG_MULTIPLIER_MIN.ln(), max.ln()) as f32;
            return Ok(());
        }
        // ∂loss/∂raw = (limit − estimate)·∂λ/∂raw
        let slope = match self.config.multiplier {
            Multiplier::Softplus => 1.0 / (1.0 + (-f64::from(self.raw)).exp()),
            Multiplier::Projected | Multiplier::Pid | Multiplier::Log => 1.0,
        };
        let grad = ((limit - estimate) * slope) as f32;
        let mut raw = [self.raw];
        self.adam.step(&mut raw, &[grad])?;
        self.raw = match self.config.multiplier {
            Multiplier::Projected | Multiplier::Pid | Multiplier::Log => raw[0].max(0.0),
            Multiplier::Softplus => raw[0],
        };
        if let Some(max) = self.config.max
            && self.value() > max
        {
            self.raw = match self.config.multiplier {
                // inverse softplus
                Multiplier::Softplus => (max + (-(-max).exp()).ln_1p()) as f32,
                _ => max as f32,
            };
        }
        Ok(())
    }

    /// The state, for checkpoints.
    pub fn state(&self) -> LagrangeState {
        LagrangeState { raw: self.raw, adam: self.adam.state().clone(), pid: self.pid.clone() }
    }

    /// Restore a state from a checkpoint.
    pub fn set_state(&mut self, state: LagrangeState) -> Result<()> {
        if !state.raw.is_finite() {
            return Err(Error::Checkpoint(format!("Lagrange variable {} is not finite", state.raw)));
        }
        match (&state.pid, self.config.multiplier == Multiplier::Pid) {
            (Some(p), true) => {
                let finite =
                    [p.integral, p.proportional, p.cost_ema, p.penalty].iter().chain(&p.history).all(|v| v.is_finite());
                if !finite || p.history.is_empty() || p.history.len() > self.config.pid.d_delay {
                    return Err(Error::Checkpoint(format!(
                        "PID-Lagrangian state {p:?} is not finite or has a bad history"
                    )));
                }
            }
            (None, false) => {}
            (Some(_), false) => {
                return Err(Error::Checkpoint("a PID-Lagrangian state for a gradient multiplier".into()));
            }
            (None, true) => return Err(Error::Checkpoint("no PID-Lagrangian state for a PID multiplier".into())),
        }
        self.adam.set_state(state.adam)?;
        self.raw = state.raw;
        self.pid = state.pid;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_at_its_initial_value_and_moves_with_the_violation() -> Result<()> {
        for multiplier in [Multiplier::Softplus, Multiplier::Projected] {
            let mut l = Lagrange::new(LagrangeConfig { initial: 0.5, lr: 0.1, multiplier, ..Default::default() })?;
            assert!((l.value() - 0.5).abs() < 1e-6, "{multiplier:?}: {}", l.value());
            for _ in 0..10 {
                l.update(3.0, 1.0)?;
            }
            let high = l.value();
            assert!(high > 1.0, "{multiplier:?}: λ rose to {high}");
            for _ in 0..200 {
                l.update(0.0, 1.0)?;
            }
            assert!(l.value() < 0.05 && l.value() >= 0.0, "{multiplier:?}: λ fell to {}", l.value());
        }
        Ok(())
    }

    /// The log form moves λ by relative steps e^{lr·(Ĵ − d)/d}: from 1, 100 updates at a
    /// violation of 4× the limit at lr 0.05 take it to e^20, clipped at its max 100, where
    /// the softplus form (Adam) gains at most 0.05·100 = 5; it comes back below its start in as
    /// many updates, and a small violation moves it in proportion.
    #[test]
    fn the_log_multiplier_crosses_orders_of_magnitude_both_ways() -> Result<()> {
        let cfg = |multiplier| LagrangeConfig { initial: 1.0, lr: 0.05, multiplier, ..Default::default() };
        let (mut log, mut softplus) = (Lagrange::new(cfg(Multiplier::Log))?, Lagrange::new(cfg(Multiplier::Softplus))?);
        assert!((log.value() - 1.0).abs() < 1e-6);
        for _ in 0..100 {
            log.update(50.0, 10.0)?;
            softplus.update(50.0, 10.0)?;
        }
        assert!((log.value() - LOG_MULTIPLIER_MAX).abs() < 1e-3, "log λ rose to {}", log.value());
        assert!(softplus.value() < 6.1, "softplus λ rose to {}", softplus.value());
        for _ in 0..100 {
            log.update(0.0, 10.0)?;
        }
        assert!((log.value() - 100.0 * (-5.0f64).exp()).abs() < 1e-3, "log λ fell to {}", log.value());
        let before = log.value();
        log.update(11.0, 10.0)?; // 10% over the limit: a 0.5% step
        assert!((log.value() / before - (0.005f64).exp()).abs() < 1e-5, "{} → {}", before, log.value());
        let err = Lagrange::new(LagrangeConfig { initial: 0.0, ..cfg(Multiplier::Log) }).unwrap_err().to_string();
        assert!(err.contains("cannot start at 0"), "{err}");
        let err = Lagrange::new(LagrangeConfig { max: Some(0.5), ..cfg(Multiplier::Log) }).unwrap_err().to_string();
        assert!(err.contains("max = 0.5"), "{err}");
        let mut capped = Lagrange::new(LagrangeConfig { max: Some(2.0), ..cfg(Multiplier::Softplus) })?;
        for _ in 0..100 {
            capped.update(50.0, 10.0)?;
        }
        assert!((capped.value() - 2.0).abs() < 1e-4, "a softplus λ capped at 2 is {}", capped.value());
        Ok(())
    }

    /// The PID terms on a scripted sequence of epoch costs against d = 30, with gains that make
    /// each term visible (K_p 0.5, K_i 0.1, K_d 0.2, delay 2, α_p = α_d = 0.5, I₀ = 0). Expected
    /// values from OmniSafe's `pid_update` transcribed into plain Python (no sum/diff norm):
    ///
    /// ```python
    /// from collections import deque
    /// class PID:
    ///     def __init__(s, kp, ki, kd, delay, ap, ad, pmax, init, limit):
    ///         s.kp, s.ki, s.kd, s.ap, s.ad, s.pmax, s.limit = kp, ki, kd, ap, ad, pmax, limit
    ///         s.i = init; s.ds = deque(maxlen=delay); s.ds.append(0.0); s.dp = 0.0; s.cd = 0.0
    ///     def update(s, c):
    ///         delta = float(c - s.limit)
    ///         s.i = max(0.0, s.i + delta * s.ki)
    ///         s.dp *= s.ap; s.dp += (1 - s.ap) * delta
    ///         s.cd *= s.ad; s.cd += (1 - s.ad) * float(c)
    ///         d = max(0.0, s.cd - s.ds[0])
    ///         s.pen = min(max(0.0, s.kp * s.dp + s.i + s.kd * d), s.pmax)
    ///         s.ds.append(s.cd)
    ///         return (s.i, s.dp, d, s.pen)
    /// p = PID(0.5, 0.1, 0.2, 2, 0.5, 0.5, 100.0, 0.0, 30.0)
    /// for c in [40, 50, 20, 10, 45, 30]: print(c, p.update(c))
    /// ```
    #[test]
    fn pid_terms_follow_a_scripted_violation_sequence() -> Result<()> {
        let pid = PidConfig {
            kp: 0.5,
            ki: 0.1,
            kd: 0.2,
            d_delay: 2,
            p_ema: 0.5,
            d_ema: 0.5,
            penalty_max: 100.0,
            anti_windup: false,
        };
        let cfg = LagrangeConfig { initial: 0.0, lr: 0.05, multiplier: Multiplier::Pid, pid, max: None };
        let mut l = Lagrange::new(cfg)?;
        assert_eq!(l.value(), 0.0, "λ is 0 before the first update");
        // (cost, I, P, ∂, λ)
        let expected = [
            (40.0, 1.0, 5.0, 20.0, 7.5),
            (50.0, 3.0, 12.5, 35.0, 16.25),
            (20.0, 2.0, 1.25, 7.5, 4.125),
            (10.0, 0.0, -9.375, 0.0, 0.0),
            (45.0, 1.5, 2.8125, 4.375, 3.78125),
            (30.0, 1.5, 1.40625, 12.1875, 4.640625),
        ];
        for (cost, i, p, d, lambda) in expected {
            let history_oldest = l.state().pid.expect("pid state").history[0];
            l.update(cost, 30.0)?;
            let st = l.state().pid.expect("pid state");
            let derivative = (st.cost_ema - history_oldest).max(0.0);
            assert!((st.integral - i).abs() < 1e-12, "cost {cost}: I {} vs {i}", st.integral);
            assert!((st.proportional - p).abs() < 1e-12, "cost {cost}: P {} vs {p}", st.proportional);
            assert!((derivative - d).abs() < 1e-12, "cost {cost}: ∂ {derivative} vs {d}");
            assert!((l.value() - lambda).abs() < 1e-12, "cost {cost}: λ {} vs {lambda}", l.value());
            assert!(st.history.len() <= 2);
        }
        // The state round-trips, and a cap holds.
        let mut back = Lagrange::new(cfg)?;
        back.set_state(l.state())?;
        assert_eq!(back, l);
        let mut capped = Lagrange::new(LagrangeConfig { pid: PidConfig { penalty_max: 2.0, ..pid }, ..cfg })?;
        capped.update(50.0, 30.0)?;
        assert_eq!(capped.value(), 2.0);
        // A gradient multiplier refuses a PID state, and the other way round.
        let mut plain = Lagrange::new(LagrangeConfig::default())?;
        assert!(plain.set_state(l.state()).is_err());
        assert!(back.set_state(plain.state()).is_err());
        assert!(Lagrange::new(LagrangeConfig { pid: PidConfig { p_ema: 1.0, ..pid }, ..cfg }).is_err());
        Ok(())
    }

    /// A long violation, then the constraint met: without anti-windup the integral climbs far
    /// past the cap and λ stays at the cap while it comes back down; with it, λ leaves the cap at
    /// the first call with a negative violation and the integral never exceeds the cap.
    #[test]
    fn anti_windup_lets_the_pid_multiplier_leave_its_cap_once_the_constraint_is_met() -> Result<()> {
        let pid = PidConfig { kp: 0.0, ki: 1.0, kd: 0.0, penalty_max: 10.0, ..PidConfig::default() };
        let cfg = LagrangeConfig { initial: 0.0, multiplier: Multiplier::Pid, pid, ..LagrangeConfig::default() };
        let run = |anti_windup: bool| -> Result<Vec<(f64, f64)>> {
            let mut l = Lagrange::new(LagrangeConfig { pid: PidConfig { anti_windup, ..pid }, ..cfg })?;
            // 20 calls 5 above the limit, then 10 calls 2 below it.
            let costs = std::iter::repeat_n(15.0, 20).chain(std::iter::repeat_n(8.0, 10));
            costs
                .map(|c| {
                    l.update(c, 10.0)?;
                    Ok((l.value(), l.state().pid.expect("pid state").integral))
                })
                .collect()
        };
        let (wound, clamped) = (run(false)?, run(true)?);
        // Both sit at the cap while the violation lasts.
        assert!(wound[2..20].iter().all(|(l, _)| *l == 10.0) && clamped[2..20].iter().all(|(l, _)| *l == 10.0));
        // Without anti-windup: I = 100 after the violation, still 80 after ten calls at −2.
        assert_eq!(wound[19].1, 100.0);
        assert_eq!(wound[29], (10.0, 80.0), "λ stuck at the cap");
        // With it: I ≤ 10 throughout, and λ falls by 2 per call once the cost is below d.
        assert!(clamped.iter().all(|(_, i)| *i <= 10.0));
        assert_eq!(clamped[20], (8.0, 8.0));
        assert_eq!(clamped[24], (0.0, 0.0));
        // A TOML config may name it; an old one without it keeps OmniSafe's behaviour.
        let read: PidConfig =
            toml::from_str("kp = 2.0\nanti_windup = true").map_err(|e| Error::InvalidConfig(e.to_string()))?;
        assert!(read.anti_windup && read.kp == 2.0);
        let old: PidConfig = toml::from_str("kp = 2.0").map_err(|e| Error::InvalidConfig(e.to_string()))?;
        assert!(!old.anti_windup);
        Ok(())
    }

    #[test]
    fn bad_configs_name_the_value() {
        let e = Lagrange::new(LagrangeConfig { initial: -1.0, ..Default::default() }).expect_err("neg");
        assert!(e.to_string().contains("-1"), "{e}");
        let e = Lagrange::new(LagrangeConfig { lr: 0.0, ..Default::default() }).expect_err("lr");
        assert!(e.to_string().contains("learning rate 0"), "{e}");
        assert!(Lagrange::new(LagrangeConfig { initial: 0.0, ..Default::default() }).is_err());
        assert!(
            Lagrange::new(LagrangeConfig { initial: 0.0, multiplier: Multiplier::Projected, ..Default::default() })
                .is_ok()
        );
    }
}
