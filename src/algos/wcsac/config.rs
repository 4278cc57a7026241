//! Configuration of the cost constraint that turns SAC into WCSAC, WCSAC-IQN or SAC-Lagrangian.

use crate::lagrange::LagrangeConfig;
use crate::nn::{QuantileSettings, VarianceLoss};
use crate::risk::RiskMeasure;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// The safety critic that estimates Γ(s, a).
///
/// The serde form is internally tagged, like [`RiskMeasure`]: (TOML) `critic = { kind = "gaussian" }`
/// or `critic = { kind = "quantile", quantiles = 20, cosines = 32 }` (unset settings take their
/// defaults).
///
/// ```
/// use tailsafe::algos::wcsac::SafetyCriticKind;
/// use tailsafe::nn::QuantileSettings;
/// let kind: SafetyCriticKind = serde_json::from_str(r#"{"kind": "quantile", "quantiles": 8}"#)?;
/// assert_eq!(kind, SafetyCriticKind::Quantile(QuantileSettings { quantiles: 8, ..Default::default() }));
/// assert_eq!(serde_json::from_str::<SafetyCriticKind>(r#"{"kind": "gaussian"}"#)?, SafetyCriticKind::Gaussian);
/// assert!(serde_json::from_str::<SafetyCriticKind>(r#"{"kind": "quantile", "quantile": 8}"#).is_err());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SafetyCriticKind {
    /// WCSAC's Gaussian critic C(s, a) ~ N(Q_c, V_c), Γ = Q_c + k_α√V_c (Yang et al. 2021;
    /// [`crate::nn::GaussianSafetyCritic`]), its variance fitted by `variance_loss`.
    #[default]
    Gaussian,
    /// WCSAC-IQN's quantile critic Z(s, a, τ), Γ = the mean of its tail quantiles (Yang et al.
    /// 2023; [`crate::nn::QuantileSafetyCritic`]).
    Quantile(QuantileSettings),
}

/// The cost constraint of WCSAC (`risk = Cvar { alpha }`) or SAC-Lagrangian
/// (`risk = Expectation`), with a Gaussian (WCSAC) or a quantile (WCSAC-IQN) safety critic.
/// `Default` holds the WCSAC reference's tuned values (AlgTUDelft/WCSAC `wc_sac/sac/wcsac.py`
/// `__main__`, at commit e37d73c).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConstraintConfig {
    /// What is constrained: the CVaR at tail fraction α (α = 0.1: the worst 10%), or the
    /// expectation. Reference default `--cl 0.5`.
    pub risk: RiskMeasure,
    /// d, the limit on the episode cost; `None` takes the environment's default limit when a run
    /// is built by name ([`crate::run::RunSpec`]), and is an error for a learner built directly.
    /// (The reference has no default; Safety-Gymnasium's tasks use 25.)
    pub cost_limit: Option<f64>,
    /// γ_c, the discount of the safety critic (0.99).
    pub cost_gamma: f64,
    /// T, the episode length used to turn d into a per-step target d̄; `None` takes the
    /// environment's `max_episode_steps` (the reference uses `max_ep_len` = 1000).
    pub episode_length: Option<usize>,
    /// Hidden widths of the safety critic's networks; `None` uses SAC's `hidden`.
    pub hidden: Option<Vec<usize>>,
    /// Learning rate of the safety critic; `None` uses SAC's `critic_lr`.
    pub lr: Option<f64>,
    /// The safety critic: Gaussian (WCSAC, the default) or quantile (WCSAC-IQN, with its N, K, κ).
    pub critic: SafetyCriticKind,
    /// How the Gaussian critic's variance network is fitted: the reference's W2 loss (default) or
    /// an unbiased MSE (see [`crate::nn::VarianceLoss`]).
    pub variance_loss: VarianceLoss,
    /// The Lagrange multiplier (reference: λ = softplus(ρ), ρ₀ = 0, Adam lr 0.05).
    pub lagrange: LagrangeConfig,
    /// `damp_s`: the actor uses the multiplier λ + damping·(Γ̄ − d̄), the modified differential
    /// method of multipliers of Platt & Barr (1988), per the maintainer in AlgTUDelft/WCSAC#2.
    /// 0 disables it. Reference: 10.
    pub damping: f64,
    /// `None` (the reference): λ steps every update on Γ̄ − d̄, the critic's own per-step
    /// estimate. `Some`: λ steps once per deterministic probe episode on the
    /// Rockafellar–Uryasev CVaR_α (the mean for `risk = Expectation`) of the last probes'
    /// **episode** costs against d − margin, the quantity evaluations report (see
    /// [`EpisodeMultiplier`]); the critic's damping term still acts on every update.
    pub episode_multiplier: Option<EpisodeMultiplier>,
}

/// λ driven by the CVaR of whole probe episodes (the window of
/// [`crate::algos::cvar_sac::EpisodeWindow`], as CVaR-SAC's): an outer loop on the constrained
/// quantity itself, which removes the bias of the critic's per-step, discounted estimate.
/// `Default`: a window of 50 probes, a probe every second episode, no margin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeMultiplier {
    /// Probe episodes whose costs give the estimate (at least ⌈1/α⌉).
    pub window: usize,
    /// Every this many training episodes, one is a probe: the policy acts deterministically, as
    /// evaluation does, and only probes enter the window. 0: every episode counts.
    pub probe_every: usize,
    /// m ≥ 0: λ is driven against d − m (a margin for the estimation error of a finite
    /// evaluation), and the result reported against d.
    pub margin: f64,
}

impl Default for EpisodeMultiplier {
    fn default() -> Self {
        Self { window: 50, probe_every: 2, margin: 0.0 }
    }
}

impl Default for ConstraintConfig {
    fn default() -> Self {
        Self {
            risk: RiskMeasure::Cvar { alpha: crate::risk::RiskLevel::HALF },
            cost_limit: None,
            cost_gamma: 0.99,
            episode_length: None,
            hidden: None,
            lr: None,
            critic: SafetyCriticKind::Gaussian,
            variance_loss: VarianceLoss::Wasserstein,
            lagrange: LagrangeConfig::default(),
            damping: 10.0,
            episode_multiplier: None,
        }
    }
}

impl ConstraintConfig {
    /// WCSAC at tail fraction `alpha` with episode-cost limit `cost_limit`, other values default.
    pub fn wcsac(alpha: f64, cost_limit: f64) -> Result<Self> {
        Ok(Self { risk: RiskMeasure::cvar(alpha)?, cost_limit: Some(cost_limit), ..Self::default() })
    }

    /// SAC-Lagrangian (an expected-cost constraint) with limit `cost_limit`, other values default.
    pub fn lagrangian(cost_limit: f64) -> Self {
        Self { risk: RiskMeasure::Expectation, cost_limit: Some(cost_limit), ..Self::default() }
    }

    /// WCSAC-IQN at tail fraction `alpha` with episode-cost limit `cost_limit`: the quantile critic
    /// with the reference's settings (N = 20, κ = 1) and the reference's multiplier rate, Adam lr
    /// 1e-3 × `--lr_s 20` = 0.02 (AlgTUDelft/WCSAC `wc_sac/sac/wcsac-iqn.py` `__main__`, commit
    /// e37d73c; `--damp_s 10` is WCSAC's damping too); other values default. (The reference's own
    /// defaults are `--rl 0.5` and `--cost_lim 25`.)
    ///
    /// ```
    /// use tailsafe::algos::wcsac::{ConstraintConfig, SafetyCriticKind};
    /// let cfg = ConstraintConfig::wcsac_iqn(0.1, 25.0)?;
    /// assert!(matches!(cfg.critic, SafetyCriticKind::Quantile(_)));
    /// assert_eq!(cfg.lagrange.lr, 0.02);
    /// assert!(ConstraintConfig::wcsac_iqn(1.5, 25.0).unwrap_err().to_string().contains("1.5"));
    /// # Ok::<(), tailsafe::Error>(())
    /// ```
    pub fn wcsac_iqn(alpha: f64, cost_limit: f64) -> Result<Self> {
        let wcsac = Self::wcsac(alpha, cost_limit)?;
        Ok(Self {
            critic: SafetyCriticKind::Quantile(QuantileSettings::default()),
            lagrange: LagrangeConfig { lr: 0.02, ..wcsac.lagrange },
            ..wcsac
        })
    }

    /// Check every value; errors name the field and value.
    pub fn validate(&self) -> Result<()> {
        if let Some(d) = self.cost_limit
            && !(d.is_finite() && d >= 0.0)
        {
            return Err(Error::InvalidConfig(format!("cost_limit = {d} must be finite and ≥ 0")));
        }
        if !(self.cost_gamma > 0.0 && self.cost_gamma <= 1.0) {
            return Err(Error::InvalidConfig(format!("cost_gamma = {} must be in (0, 1]", self.cost_gamma)));
        }
        if self.episode_length == Some(0) {
            return Err(Error::InvalidConfig("episode_length = 0 must be at least 1".into()));
        }
        if let Some(h) = &self.hidden {
            crate::nn::check_hidden("constraint hidden", h)?;
        }
        if let Some(lr) = self.lr
            && !(lr.is_finite() && lr > 0.0)
        {
            return Err(Error::InvalidConfig(format!("constraint lr = {lr} must be positive")));
        }
        if !(self.damping.is_finite() && self.damping >= 0.0) {
            return Err(Error::InvalidConfig(format!("damping = {} must be finite and ≥ 0", self.damping)));
        }
        if let Some(e) = &self.episode_multiplier {
            if !(e.margin.is_finite() && e.margin >= 0.0) {
                return Err(Error::InvalidConfig(format!(
                    "episode_multiplier.margin = {} must be finite and ≥ 0",
                    e.margin
                )));
            }
            let alpha = self.risk.level().get();
            let min_window = (1.0 / alpha).ceil() as usize;
            if e.window < min_window {
                return Err(Error::InvalidConfig(format!(
                    "episode_multiplier.window = {} must be at least ⌈1/α⌉ = {min_window} episodes",
                    e.window
                )));
            }
        }
        if let SafetyCriticKind::Quantile(q) = &self.critic {
            q.validate()?;
            if self.variance_loss != VarianceLoss::Wasserstein {
                return Err(Error::InvalidConfig(format!(
                    "variance_loss = {:?} applies to the Gaussian critic; the quantile critic has no variance",
                    self.variance_loss
                )));
            }
        }
        Ok(())
    }
}

/// The per-step target d̄ of the safety critic: the discounted value of spreading the episode
/// limit d uniformly over T steps (d/T per step), d̄ = d·(1 − γ^T)/(1 − γ)/T, which is d itself
/// when γ = 1. WCSAC `cost_constraint`; with γ = 0.99, T = 1000: d = 15 → 1.49994.
///
/// ```
/// let target = tailsafe::algos::wcsac::per_step_cost_target(15.0, 0.99, 1000);
/// assert!((target - 1.49994).abs() < 1e-5);
/// ```
pub fn per_step_cost_target(cost_limit: f64, gamma: f64, episode_length: usize) -> f64 {
    let t = episode_length.max(1) as f64;
    if gamma >= 1.0 { cost_limit } else { cost_limit * (1.0 - gamma.powf(t)) / (1.0 - gamma) / t }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_safety_critic_is_chosen_by_name_and_checked() {
        let toml = r#"
            risk = { kind = "cvar", alpha = 0.1 }
            cost_limit = 25.0
            [critic]
            kind = "quantile"
            quantiles = 16
        "#;
        let cfg: ConstraintConfig = toml::from_str(toml).expect("toml");
        assert_eq!(cfg.critic, SafetyCriticKind::Quantile(QuantileSettings { quantiles: 16, ..Default::default() }));
        cfg.validate().expect("valid");
        // Unset, it is the Gaussian critic, as before the choice existed.
        let cfg: ConstraintConfig = toml::from_str("cost_limit = 25.0").expect("toml");
        assert_eq!(cfg.critic, SafetyCriticKind::Gaussian);
        // A variance loss other than the default is the Gaussian critic's only.
        let cfg = ConstraintConfig {
            variance_loss: VarianceLoss::Mse,
            ..ConstraintConfig::wcsac_iqn(0.1, 25.0).expect("cfg")
        };
        let err = cfg.validate().expect_err("variance loss");
        assert!(err.to_string().contains("variance_loss = Mse"), "{err}");
        let bad = QuantileSettings { quantiles: 0, ..Default::default() };
        let cfg = ConstraintConfig { critic: SafetyCriticKind::Quantile(bad), ..ConstraintConfig::default() };
        assert!(cfg.validate().expect_err("N = 0").to_string().contains("quantiles = 0"));
        let err = toml::from_str::<ConstraintConfig>("[critic]\nkind = \"quantile\"\nquantile = 16").expect_err("typo");
        assert!(err.to_string().contains("quantile"), "{err}");
    }
}
