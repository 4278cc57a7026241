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
}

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
}

impl Default for PidConfig {
    fn default() -> Self {
        Self { kp: 0.1, ki: 0.01, kd: 0.01, d_delay: 10, p_ema: 0.95, d_ema: 0.95, penalty_max: 100.0 }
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
    /// `pid_update`, line by line).
    fn update(&mut self, cfg: &PidConfig, estimate: f64, limit: f64) {
        let delta = estimate - limit;
        self.integral = (self.integral + delta * cfg.ki).max(0.0);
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
}

impl Default for LagrangeConfig {
    /// WCSAC's: λ₀ = ln 2 (softplus of 0), lr 0.05, softplus.
    fn default() -> Self {
        Self { initial: std::f64::consts::LN_2, lr: 0.05, multiplier: Multiplier::Softplus, pid: PidConfig::default() }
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
        let LagrangeConfig { initial, lr, multiplier, pid } = config;
        if !(initial.is_finite() && initial >= 0.0) {
            return Err(Error::InvalidConfig(format!("initial Lagrange multiplier {initial} must be finite and ≥ 0")));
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
        // ∂loss/∂raw = (limit − estimate)·∂λ/∂raw
        let slope = match self.config.multiplier {
            Multiplier::Softplus => 1.0 / (1.0 + (-f64::from(self.raw)).exp()),
            Multiplier::Projected | Multiplier::Pid => 1.0,
        };
        let grad = ((limit - estimate) * slope) as f32;
        let mut raw = [self.raw];
        self.adam.step(&mut raw, &[grad])?;
        self.raw = match self.config.multiplier {
            Multiplier::Projected | Multiplier::Pid => raw[0].max(0.0),
            Multiplier::Softplus => raw[0],
        };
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
        let pid = PidConfig { kp: 0.5, ki: 0.1, kd: 0.2, d_delay: 2, p_ema: 0.5, d_ema: 0.5, penalty_max: 100.0 };
        let cfg = LagrangeConfig { initial: 0.0, lr: 0.05, multiplier: Multiplier::Pid, pid };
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
