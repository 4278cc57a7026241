//! Runs by name: which algorithm, on which environment, with which limit, as the command line
//! and the comparison examples describe them ([`RunSpec`]), and the run folders they write.
//!
//! | [`Algorithm`] | learner | constraint | paper |
//! |---|---|---|---|
//! | `sac` | SAC | none | Haarnoja et al. 2018, arXiv:1812.05905 |
//! | `sac_lag` | SAC + expected-cost Lagrangian | mean episode cost ≤ d | (Ha et al. 2020; Yang et al. 2021 at α = 1) |
//! | `wcsac` | SAC + Gaussian safety critic | CVaR_α of episode cost ≤ d | Yang et al. 2021, AAAI |
//! | `wcsac_quantile` | SAC + quantile (implicit quantile network) safety critic | CVaR_α of episode cost ≤ d | Yang et al. 2023, Machine Learning (WCSAC-IQN) |
//! | `saute_sac` | SAC on the Sauté-augmented environment | remaining budget in the state | Sootla et al. 2022, ICML |
//! | `cpo` | constrained policy optimisation | mean episode cost ≤ d (trust region) | Achiam et al. 2017, ICML |
//! | `cvar_sac_quantile` | SAC + the quantile safety critic's CVaR in the actor, λ from the Rockafellar–Uryasev CVaR of deterministic probe episodes' costs | CVaR_α of episode cost ≤ d | the critic of Yang et al. 2023 with CVaR-SAC's episode multiplier ([`crate::algos::wcsac::EpisodeMultiplier`]) |
//! | `cvar_sac` | SAC + an episode-level Rockafellar–Uryasev constraint on the cost-augmented environment | CVaR_α of episode cost ≤ d | [`crate::algos::cvar_sac`]; Rockafellar & Uryasev 2000; ν/λ as CPPO (Ying et al. 2022) |
//! | `ppo` | PPO (clipped surrogate) | none | Schulman et al. 2017, arXiv:1707.06347 |
//! | `trpo` | TRPO (CPO's trust region without the constraint) | none | Schulman et al. 2015, ICML |
//! | `ppo_lag` | PPO on (Â_R − λÂ_C)/(1 + λ), λ learned | mean episode cost ≤ d | Ray et al. 2019 (Safety Gym) |
//! | `trpo_lag` | TRPO on the same penalised advantage | mean episode cost ≤ d | Ray et al. 2019 (Safety Gym) |
//! | `ppo_pid` | PPO-Lagrangian with the PID multiplier | mean episode cost ≤ d | Stooke et al. 2020, ICML |
//! | `trpo_pid` | TRPO-Lagrangian with the PID multiplier | mean episode cost ≤ d | Stooke et al. 2020, ICML |
//! | `ipo` | PPO with the log barrier log(d − Ĵ_C)/t | mean episode cost ≤ d | Liu et al. 2020, AAAI |
//! | `rcpo` | PPO on the penalised reward r − λc, three timescales | mean episode cost ≤ d | Tessler et al. 2019, ICLR |
//! | `crpo` | TRPO stepping on the reward or on the violated cost | mean episode cost ≤ d + η | Xu et al. 2021, ICML |
//! | `cvar_ppo` | PPO on Â_R − λ·(C_episode − ν)⁺, ν and λ from completed episodes (Rockafellar–Uryasev) | CVaR_α of episode cost ≤ d | Ying et al. 2022, IJCAI (CPPO), cost form as rllab-snu/SRCPO |
//! | `saute_ppo` | PPO on the Sauté-augmented environment | remaining budget in the state | Sootla et al. 2022, ICML |
//! | `saute_trpo` | TRPO on the Sauté-augmented environment | remaining budget in the state | Sootla et al. 2022, ICML |

use crate::algos::cpo::{Cpo, CpoConfig};
use crate::algos::cvar_sac::{ActorSignal, EpisodeCvarConfig, EstimateSource};
use crate::algos::on_policy::{Objective, OnPolicy, OnPolicyConfig, PolicyStep};
use crate::algos::sac::{Sac, SacConfig};
use crate::algos::safety_layer::{ConstraintModel, SafetyLayer};
use crate::algos::wcsac::{ConstraintConfig, EpisodeMultiplier, SafetyCriticKind};
use crate::config::RunConfig;
use crate::env::{EnvId, HoverSetpoint, SafeEnv, SafePendulum, Saute, SauteConfig};
use crate::envs::{EpisodeCost, EpisodeCostConfig};
use crate::eval::{EvalConfig, EvalReport, evaluate};
use crate::learner::Learner;
use crate::risk::RiskLevel;
use crate::train::{Row, TrainConfig, Trainer};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::sync::{Arc, Mutex, OnceLock};

/// A registered algorithm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algorithm {
    /// Unconstrained SAC.
    Sac,
    /// SAC-Lagrangian: the expected-cost constraint (the "mean constraint").
    SacLag,
    /// WCSAC: the CVaR constraint at a tail fraction α, with the Gaussian safety critic.
    Wcsac,
    /// WCSAC-IQN: WCSAC with the quantile safety critic.
    WcsacQuantile,
    /// Sauté SAC: SAC on the budget-augmented environment.
    SauteSac,
    /// CPO.
    Cpo,
    /// CVaR-SAC: the CVaR of the episode cost itself, by Rockafellar–Uryasev.
    CvarSac,
    /// CVaR-SAC with the quantile safety critic: the actor follows the quantile critic's CVaR
    /// of the cost-to-go (with WCSAC's damping), λ the CVaR of probe episodes' costs.
    CvarSacQuantile,
    /// PPO, unconstrained.
    Ppo,
    /// TRPO, unconstrained.
    Trpo,
    /// PPO-Lagrangian.
    PpoLag,
    /// TRPO-Lagrangian.
    TrpoLag,
    /// PPO-Lagrangian with the PID multiplier.
    PpoPid,
    /// TRPO-Lagrangian with the PID multiplier.
    TrpoPid,
    /// IPO: PPO with a log barrier.
    Ipo,
    /// CRPO: TRPO on the reward or the violated cost.
    Crpo,
    /// RCPO: PPO on the penalised reward, on three timescales.
    Rcpo,
    /// CVaR-PPO (CPPO): PPO under the CVaR of the episode cost, by Rockafellar–Uryasev.
    CvarPpo,
    /// Sauté PPO: PPO on the budget-augmented environment.
    SautePpo,
    /// Sauté TRPO: TRPO on the budget-augmented environment.
    SauteTrpo,
}

impl Algorithm {
    /// Every registered algorithm.
    pub const ALL: [Algorithm; 20] = [
        Algorithm::Sac,
        Algorithm::SacLag,
        Algorithm::Wcsac,
        Algorithm::WcsacQuantile,
        Algorithm::SauteSac,
        Algorithm::Cpo,
        Algorithm::CvarSac,
        Algorithm::CvarSacQuantile,
        Algorithm::Ppo,
        Algorithm::Trpo,
        Algorithm::PpoLag,
        Algorithm::TrpoLag,
        Algorithm::PpoPid,
        Algorithm::TrpoPid,
        Algorithm::Ipo,
        Algorithm::Crpo,
        Algorithm::Rcpo,
        Algorithm::CvarPpo,
        Algorithm::SautePpo,
        Algorithm::SauteTrpo,
    ];

    /// The identifier on the command line (`sac_lag`).
    pub fn id(self) -> &'static str {
        match self {
            Algorithm::Sac => "sac",
            Algorithm::SacLag => "sac_lag",
            Algorithm::Wcsac => "wcsac",
            Algorithm::WcsacQuantile => "wcsac_quantile",
            Algorithm::SauteSac => "saute_sac",
            Algorithm::Cpo => "cpo",
            Algorithm::CvarSac => "cvar_sac",
            Algorithm::CvarSacQuantile => "cvar_sac_quantile",
            Algorithm::Ppo => "ppo",
            Algorithm::Trpo => "trpo",
            Algorithm::PpoLag => "ppo_lag",
            Algorithm::TrpoLag => "trpo_lag",
            Algorithm::PpoPid => "ppo_pid",
            Algorithm::TrpoPid => "trpo_pid",
            Algorithm::Ipo => "ipo",
            Algorithm::Crpo => "crpo",
            Algorithm::Rcpo => "rcpo",
            Algorithm::CvarPpo => "cvar_ppo",
            Algorithm::SautePpo => "saute_ppo",
            Algorithm::SauteTrpo => "saute_trpo",
        }
    }

    /// The name in tables (`SAC-Lagrangian`).
    pub fn label(self) -> &'static str {
        match self {
            Algorithm::Sac => "SAC",
            Algorithm::SacLag => "SAC-Lagrangian",
            Algorithm::Wcsac => "WCSAC",
            Algorithm::WcsacQuantile => "WCSAC-quantile",
            Algorithm::SauteSac => "Sauté SAC",
            Algorithm::Cpo => "CPO",
            Algorithm::CvarSac => "CVaR-SAC",
            Algorithm::CvarSacQuantile => "CVaR-SAC-quantile",
            Algorithm::Ppo => "PPO",
            Algorithm::Trpo => "TRPO",
            Algorithm::PpoLag => "PPO-Lagrangian",
            Algorithm::TrpoLag => "TRPO-Lagrangian",
            Algorithm::PpoPid => "PPO-PID-Lagrangian",
            Algorithm::TrpoPid => "TRPO-PID-Lagrangian",
            Algorithm::Ipo => "IPO",
            Algorithm::Crpo => "CRPO",
            Algorithm::Rcpo => "RCPO",
            Algorithm::CvarPpo => "CVaR-PPO",
            Algorithm::SautePpo => "Sauté PPO",
            Algorithm::SauteTrpo => "Sauté TRPO",
        }
    }

    /// The constraint in the comparison table's notation, with limit `limit`
    /// (`E[C] ≤ 10`, `CVaR_0.1[C] ≤ 10`).
    pub fn constraint_with_limit(self, alpha: RiskLevel, limit: f64) -> String {
        match self.constrained_measure(alpha) {
            Some(crate::risk::RiskMeasure::Expectation) => format!("E[C] ≤ {limit}"),
            Some(crate::risk::RiskMeasure::Cvar { alpha }) => format!("CVaR_{alpha}[C] ≤ {limit}"),
            None if self.is_saute() => format!("budget C ≤ {limit} in the state"),
            None => "none".into(),
        }
    }
}

impl Algorithm {
    /// What the algorithm constrains, for the comparison's verdict: the mean episode cost for
    /// the expected-cost constraints (SAC-Lagrangian, CPO), its CVaR at α for the CVaR
    /// constraints (WCSAC, CVaR-SAC), and `None` for SAC (no constraint) and Sauté SAC, whose
    /// budget is an almost-sure constraint (C ≤ d in every episode) that no finite sample
    /// certifies.
    pub fn constrained_measure(self, alpha: RiskLevel) -> Option<crate::risk::RiskMeasure> {
        match self {
            Algorithm::Sac
            | Algorithm::SauteSac
            | Algorithm::Ppo
            | Algorithm::Trpo
            | Algorithm::SautePpo
            | Algorithm::SauteTrpo => None,
            Algorithm::SacLag
            | Algorithm::Cpo
            | Algorithm::PpoLag
            | Algorithm::TrpoLag
            | Algorithm::PpoPid
            | Algorithm::TrpoPid
            | Algorithm::Ipo
            | Algorithm::Crpo
            | Algorithm::Rcpo => Some(crate::risk::RiskMeasure::Expectation),
            Algorithm::Wcsac
            | Algorithm::WcsacQuantile
            | Algorithm::CvarSac
            | Algorithm::CvarSacQuantile
            | Algorithm::CvarPpo => Some(crate::risk::RiskMeasure::Cvar { alpha }),
        }
    }

    /// Whether the learner collects on-policy epochs (CPO and the PPO/TRPO family), so that it
    /// can train on several environments at once ([`crate::train::TrainConfig::envs`]).
    pub fn is_on_policy(self) -> bool {
        self == Algorithm::Cpo || self.on_policy_method().is_some()
    }

    /// Whether the learner trains on the Sauté-augmented environment.
    pub fn is_saute(self) -> bool {
        matches!(self, Algorithm::SauteSac | Algorithm::SautePpo | Algorithm::SauteTrpo)
    }

    /// The policy step and objective of an on-policy algorithm of the PPO/TRPO family
    /// ([`crate::algos::on_policy`]), with whether its multiplier is the PID controller; `None`
    /// for the SAC family and CPO.
    pub fn on_policy_method(self) -> Option<(PolicyStep, Objective, bool)> {
        Some(match self {
            Algorithm::Ppo | Algorithm::SautePpo => (PolicyStep::Ppo, Objective::Reward, false),
            Algorithm::Trpo | Algorithm::SauteTrpo => (PolicyStep::Trpo, Objective::Reward, false),
            Algorithm::PpoLag => (PolicyStep::Ppo, Objective::Lagrangian, false),
            Algorithm::TrpoLag => (PolicyStep::Trpo, Objective::Lagrangian, false),
            Algorithm::PpoPid => (PolicyStep::Ppo, Objective::Lagrangian, true),
            Algorithm::TrpoPid => (PolicyStep::Trpo, Objective::Lagrangian, true),
            Algorithm::Ipo => (PolicyStep::Ppo, Objective::Ipo, false),
            Algorithm::Crpo => (PolicyStep::Trpo, Objective::Crpo, false),
            Algorithm::Rcpo => (PolicyStep::Ppo, Objective::Rcpo, false),
            Algorithm::CvarPpo => (PolicyStep::Ppo, Objective::Cvar, false),
            _ => return None,
        })
    }
}

impl fmt::Display for Algorithm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.id())
    }
}

impl FromStr for Algorithm {
    type Err = Error;

    /// Accepts the identifier with `-` or `_` (`sac-lag`), and `saclag`, `sac_lagrangian`.
    fn from_str(s: &str) -> Result<Self> {
        let key = s.to_ascii_lowercase().replace('-', "_");
        let alias = match key.as_str() {
            "saclag" | "sac_lagrangian" => "sac_lag",
            "saute" | "sautesac" => "saute_sac",
            "cvarsac" | "cvar" => "cvar_sac",
            "wcsac_iqn" | "wcsaciqn" | "wcsac_q" => "wcsac_quantile",
            "ppolag" | "ppo_lagrangian" => "ppo_lag",
            "trpolag" | "trpo_lagrangian" => "trpo_lag",
            "ppo_pid_lag" | "cppo_pid" | "ppopid" => "ppo_pid",
            "trpo_pid_lag" | "trpopid" => "trpo_pid",
            "sauteppo" => "saute_ppo",
            "sautetrpo" => "saute_trpo",
            "cppo" | "cvarppo" | "cvar_ppo_lag" => "cvar_ppo",
            other => other,
        };
        Algorithm::ALL.into_iter().find(|a| a.id() == alias).ok_or_else(|| {
            Error::InvalidArgument(format!(
                "unknown algorithm {s:?}; known: {}",
                Algorithm::ALL.map(|a| a.id()).join(", ")
            ))
        })
    }
}

/// An algorithm, possibly behind the safety layer ([`crate::algos::safety_layer`]): what a
/// comparison lists and a run folder is named for. Written `sac` or `sac+safety_layer` (also
/// `sac+layer`).
///
/// ```
/// use tailsafe::run::{Algorithm, Method};
/// let m: Method = "sac+safety_layer".parse()?;
/// assert_eq!((m.algorithm, m.safety_layer), (Algorithm::Sac, true));
/// assert_eq!((m.id(), m.label()), ("sac+safety_layer".to_string(), "SAC + safety layer".to_string()));
/// assert_eq!("sac_lag".parse::<Method>()?, Method::from(Algorithm::SacLag));
/// assert!("sac+shield".parse::<Method>().is_err());
/// # Ok::<(), tailsafe::Error>(())
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Method {
    /// The learner.
    pub algorithm: Algorithm,
    /// Whether its environment is seen through the safety layer.
    pub safety_layer: bool,
}

impl From<Algorithm> for Method {
    fn from(algorithm: Algorithm) -> Self {
        Self { algorithm, safety_layer: false }
    }
}

impl Method {
    /// The suffix of an algorithm behind the safety layer.
    pub const SAFETY_LAYER_SUFFIX: &'static str = "+safety_layer";

    /// The identifier (`sac+safety_layer`), as in folder names.
    pub fn id(self) -> String {
        let suffix = if self.safety_layer { Self::SAFETY_LAYER_SUFFIX } else { "" };
        format!("{}{suffix}", self.algorithm.id())
    }

    /// The name in tables (`SAC + safety layer`).
    pub fn label(self) -> String {
        let suffix = if self.safety_layer { " + safety layer" } else { "" };
        format!("{}{suffix}", self.algorithm.label())
    }

    /// The algorithm's constrained quantity ([`Algorithm::constrained_measure`]); the layer
    /// changes how the constraint is pursued, not what is judged.
    pub fn constrained_measure(self, alpha: RiskLevel) -> Option<crate::risk::RiskMeasure> {
        self.algorithm.constrained_measure(alpha)
    }

    /// The constraint in the table's notation ([`Algorithm::constraint_with_limit`]).
    pub fn constraint_with_limit(self, alpha: RiskLevel, limit: f64) -> String {
        self.algorithm.constraint_with_limit(alpha, limit)
    }

    /// Whether the learner is on-policy ([`Algorithm::is_on_policy`]).
    pub fn is_on_policy(self) -> bool {
        self.algorithm.is_on_policy()
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.id())
    }
}

impl FromStr for Method {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s.split_once('+') {
            None => Ok(Self::from(s.parse::<Algorithm>()?)),
            Some((algo, wrapper)) => {
                let key = wrapper.trim().to_ascii_lowercase().replace('-', "_");
                if !matches!(key.as_str(), "safety_layer" | "layer" | "sl") {
                    return Err(Error::InvalidArgument(format!(
                        "unknown wrapper {:?} in {:?}; known: +safety_layer",
                        crate::error::clip(wrapper),
                        crate::error::clip(s)
                    )));
                }
                Ok(Self { algorithm: algo.trim().parse()?, safety_layer: true })
            }
        }
    }
}

/// One training run, by name. (`run.json` with a field it does not know is refused.)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    /// The algorithm.
    pub algorithm: Algorithm,
    /// The environment.
    pub env: EnvId,
    /// The learner's and the loop's seed.
    pub seed: u64,
    /// The tail fraction α of WCSAC, CVaR-SAC and CVaR-PPO (the other algorithms ignore it).
    pub risk_level: RiskLevel,
    /// The episode-cost limit d (`None`: the environment's default).
    pub cost_limit: Option<f64>,
    /// The configuration (from a file, or defaults).
    pub config: RunConfig,
    /// See the environment through the safety layer of `config.safety_layer`, in training and in
    /// evaluation. Absent in run folders written before it existed: off.
    #[serde(default)]
    pub safety_layer: bool,
    /// A safety margin m ≥ 0: the learner trains against the limit d − m, while evaluations,
    /// verdicts and reports judge it against d ([`RunSpec::learner_cost_limit`]). Absent in run
    /// folders written before it existed: 0.
    #[serde(default)]
    pub cost_margin: f64,
}

impl RunSpec {
    /// A run of `algorithm` on `env` with default configuration, α = 0.1 and the environment's
    /// cost limit.
    pub fn new(algorithm: Algorithm, env: EnvId, seed: u64) -> Self {
        Self {
            algorithm,
            env,
            seed,
            risk_level: RiskLevel::TENTH,
            cost_limit: None,
            config: RunConfig::default(),
            safety_layer: false,
            cost_margin: 0.0,
        }
    }

    /// The cost limit d in force: the explicit one (the command line's), else the one the
    /// algorithm's section of the configuration sets (`[sac.constraint]` or `[cpo]`), else the
    /// environment's default.
    pub fn cost_limit(&self) -> Result<f64> {
        let configured = match self.algorithm {
            Algorithm::Cpo => self.config.cpo.cost_limit,
            a if a.on_policy_method().is_some() => self.config.on_policy.cost_limit,
            Algorithm::CvarSac | Algorithm::CvarSacQuantile => {
                self.config.sac.episode_constraint.as_ref().and_then(|c| c.cost_limit)
            }
            _ => self.config.sac.constraint.as_ref().and_then(|c| c.cost_limit),
        };
        let d = match self.cost_limit.or(configured) {
            Some(d) => d,
            None => self.env.default_cost_limit().ok_or_else(|| {
                Error::InvalidArgument(format!("{} has no cost; give a cost limit explicitly", self.env))
            })?,
        };
        if !(d.is_finite() && d >= 0.0) {
            return Err(Error::InvalidArgument(format!("cost limit {d} must be finite and ≥ 0")));
        }
        Ok(d)
    }

    /// The limit the learner trains against: d − m for the cost limit d in force
    /// ([`RunSpec::cost_limit`], which reports keep) and the safety margin m
    /// ([`RunSpec::cost_margin`]). Errors name a margin that is negative, not finite, or larger
    /// than d.
    pub fn learner_cost_limit(&self) -> Result<f64> {
        let (d, m) = (self.cost_limit()?, self.cost_margin);
        if !(m.is_finite() && m >= 0.0 && m <= d) {
            return Err(Error::InvalidArgument(format!(
                "cost margin {m} must be finite and in [0, d = {d}] (the learner trains against d − m)"
            )));
        }
        Ok(d - m)
    }

    /// The SAC configuration of a SAC-family algorithm: the configured one with the algorithm's
    /// constraint (SAC-Lag: expectation; WCSAC: CVaR at α) and the limit in force. Values of a
    /// `[sac.constraint]` section other than the risk measure and the limit are kept.
    pub fn sac_config(&self) -> Result<SacConfig> {
        let mut cfg = self.config.sac.clone();
        let base = cfg.constraint.clone().unwrap_or_default();
        let episode = cfg.episode_constraint.take().unwrap_or_default();
        let risk = match self.algorithm {
            Algorithm::CvarSac => {
                cfg.constraint = None;
                let d = self.learner_cost_limit()?;
                cfg.episode_constraint =
                    Some(EpisodeCvarConfig { alpha: self.risk_level, cost_limit: Some(d), ..episode });
                cfg.validate()?;
                return Ok(cfg);
            }
            Algorithm::CvarSacQuantile => {
                // The critic from [sac.constraint] (the quantile one, with its settings if they
                // are configured), the episode machinery and its multiplier from
                // [sac.episode_constraint], as CVaR-SAC's.
                let critic = match base.critic {
                    SafetyCriticKind::Quantile(q) => SafetyCriticKind::Quantile(q),
                    SafetyCriticKind::Gaussian => SafetyCriticKind::Quantile(Default::default()),
                };
                if episode.estimate_from == EstimateSource::Validation {
                    return Err(Error::InvalidConfig(format!(
                        "episode_constraint.estimate_from = \"validation\": {} drives λ from the window of probe \
                         episodes only (validation-driven multipliers are CVaR-SAC's)",
                        self.algorithm.label()
                    )));
                }
                let episode_multiplier = EpisodeMultiplier {
                    window: episode.window,
                    probe_every: episode.probe_every,
                    margin: episode.margin,
                };
                cfg.constraint = Some(ConstraintConfig {
                    risk: crate::risk::RiskMeasure::Cvar { alpha: self.risk_level },
                    cost_limit: Some(self.learner_cost_limit()?),
                    critic,
                    lagrange: episode.lagrange,
                    episode_multiplier: Some(episode_multiplier),
                    ..base
                });
                cfg.validate()?;
                return Ok(cfg);
            }
            Algorithm::Sac | Algorithm::SauteSac => None,
            Algorithm::SacLag => Some(crate::risk::RiskMeasure::Expectation),
            Algorithm::Wcsac | Algorithm::WcsacQuantile => {
                Some(crate::risk::RiskMeasure::Cvar { alpha: self.risk_level })
            }
            other => {
                return Err(Error::InvalidArgument(format!("{} is not a SAC variant", other.label())));
            }
        };
        // WCSAC-quantile keeps a configured quantile critic's settings, and takes the defaults
        // when the section names the Gaussian one (or none); WCSAC is the Gaussian critic's name.
        let critic = match (self.algorithm, &base.critic) {
            (Algorithm::WcsacQuantile, SafetyCriticKind::Gaussian) => SafetyCriticKind::Quantile(Default::default()),
            (Algorithm::Wcsac, SafetyCriticKind::Quantile(_)) => {
                return Err(Error::InvalidArgument(
                    "[sac.constraint] critic = { kind = \"quantile\" } with the algorithm wcsac (the Gaussian \
                     critic): use the algorithm wcsac_quantile"
                        .into(),
                ));
            }
            _ => base.critic.clone(),
        };
        cfg.constraint = match risk {
            Some(risk) => Some(ConstraintConfig { risk, critic, cost_limit: Some(self.learner_cost_limit()?), ..base }),
            None => None,
        };
        cfg.validate()?;
        Ok(cfg)
    }

    /// CPO's configuration: the `[cpo]` section (defaults otherwise) with the limit in force.
    pub fn cpo_config(&self) -> Result<CpoConfig> {
        let cfg = CpoConfig { cost_limit: Some(self.learner_cost_limit()?), ..self.config.cpo.clone() };
        cfg.validate()?;
        Ok(cfg)
    }

    /// The configuration of an algorithm of the PPO/TRPO family: the `[on_policy]` section
    /// (defaults otherwise) with the algorithm's step and objective (and the PID multiplier for
    /// `ppo_pid`, `trpo_pid`) and, for the constrained objectives, the limit in force.
    pub fn on_policy_config(&self) -> Result<OnPolicyConfig> {
        let (step, objective, pid) = self.algorithm.on_policy_method().ok_or_else(|| {
            Error::InvalidArgument(format!("{} is not of the PPO/TRPO family", self.algorithm.label()))
        })?;
        let mut cfg = OnPolicyConfig { step, objective, ..self.config.on_policy.clone() };
        if pid {
            cfg.lagrange.multiplier = crate::lagrange::Multiplier::Pid;
        }
        if objective != Objective::Reward {
            cfg.cost_limit = Some(self.learner_cost_limit()?);
        }
        if objective == Objective::Cvar {
            cfg.cvar.alpha = self.risk_level;
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// The Sauté configuration of a Sauté run: the configured one, else the environment's preset
    /// with the budget set to the cost limit in force.
    pub fn saute_config(&self) -> Result<SauteConfig> {
        match &self.config.saute {
            Some(s) => Ok(s.clone()),
            None => {
                let preset = SauteConfig::for_env(self.env.env_name())?;
                Ok(SauteConfig { safety_budget: self.learner_cost_limit()?, ..preset })
            }
        }
    }

    /// A fresh environment for this run: the registered environment (on the drone, flown
    /// through its hover controller when `hover_setpoint` is configured), behind the safety layer
    /// when [`RunSpec::safety_layer`] is on, Sauté-wrapped for the Sauté learners and
    /// cost-augmented for CVaR-SAC's shaped signal.
    pub fn make_env(&self) -> Result<Box<dyn SafeEnv>> {
        let layer = if self.safety_layer { Some(self.safety_model()?) } else { None };
        self.make_env_behind(layer)
    }

    /// [`RunSpec::make_env`] behind the safety layer of `layer`'s model (`None`: no layer),
    /// whatever [`RunSpec::safety_layer`] says: a policy trained behind a layer, evaluated on a
    /// shifted environment, keeps the model it trained with.
    pub fn make_env_behind(&self, layer: Option<Arc<ConstraintModel>>) -> Result<Box<dyn SafeEnv>> {
        let mut base = self.base_env()?;
        if let Some(model) = layer {
            base = Box::new(SafetyLayer::new(base, model, &self.config.safety_layer)?);
        }
        match self.algorithm {
            Algorithm::SauteSac | Algorithm::SautePpo | Algorithm::SauteTrpo => {
                Ok(Box::new(Saute::new(base, self.saute_config()?)?))
            }
            Algorithm::CvarSac => {
                let episode = self.sac_config()?.episode_constraint.unwrap_or_default();
                if episode.actor_signal != ActorSignal::Shaped {
                    return Ok(base);
                }
                let cfg = EpisodeCostConfig { cost_scale: episode.observation_scale(), max_episode_steps: None };
                Ok(Box::new(EpisodeCost::new(base, cfg)?))
            }
            _ => Ok(base),
        }
    }

    /// The safety layer's constraint model of this run, pretrained on the run's own environment
    /// (without the layer) with the run's seed ([`ConstraintModel::pretrain`]). Pretraining is
    /// deterministic, so a resumed run and `tailsafe eval` rebuild the very same model; within a
    /// process it is pretrained once per configuration and shared by every environment.
    pub fn safety_model(&self) -> Result<Arc<ConstraintModel>> {
        static MODELS: OnceLock<Mutex<HashMap<String, Arc<ConstraintModel>>>> = OnceLock::new();
        let key = serde_json::to_string(&(
            self.env,
            &self.config.drone,
            &self.config.hover_setpoint,
            &self.config.safe_pendulum,
            &self.config.safety_layer.model,
            self.seed,
        ))?;
        let cache = || {
            MODELS.get_or_init(Default::default).lock().map_err(|_| {
                Error::InvalidArgument("the safety model cache is poisoned (a pretraining panicked)".into())
            })
        };
        if let Some(m) = cache()?.get(&key) {
            return Ok(m.clone());
        }
        // Pretrained outside the lock; a concurrent pretraining of the same key gives the same model.
        let mut env = self.base_env()?;
        let model = Arc::new(ConstraintModel::pretrain(env.as_mut(), &self.config.safety_layer.model, self.seed)?);
        Ok(cache()?.entry(key).or_insert(model).clone())
    }

    /// The registered environment with the run's drone and SafePendulum configurations, through
    /// the hover controller when `hover_setpoint` is set. Either section on another environment
    /// is an error.
    fn base_env(&self) -> Result<Box<dyn SafeEnv>> {
        let drone = self.config.drone.as_ref();
        let env = match &self.config.safe_pendulum {
            None => self.env.make(drone)?,
            Some(p) if self.env == EnvId::SafePendulum => Box::new(SafePendulum::with_action(p.action)),
            Some(_) => {
                return Err(Error::InvalidConfig(format!(
                    "[safe_pendulum] configures the SafePendulum; the run's environment is {}",
                    self.env
                )));
            }
        };
        match &self.config.hover_setpoint {
            None => Ok(env),
            Some(h) if self.env == EnvId::Drone => {
                Ok(Box::new(HoverSetpoint::new(env, &drone.cloned().unwrap_or_default(), h.clone())?))
            }
            Some(_) => Err(Error::InvalidConfig(format!(
                "hover_setpoint flies the drone; the run's environment is {}",
                self.env
            ))),
        }
    }

    /// A fresh learner of this run's algorithm for `env` (from [`RunSpec::make_env`]), seeded with
    /// the run's seed. This is the one place where algorithms are named: everything else (the
    /// trainer, the command line, the comparison) works on [`Learner`].
    pub fn learner(&self, env: &dyn SafeEnv) -> Result<Box<dyn Learner>> {
        let (obs, act) = (env.observation_space(), env.action_space());
        Ok(match self.algorithm {
            Algorithm::Sac
            | Algorithm::SacLag
            | Algorithm::Wcsac
            | Algorithm::WcsacQuantile
            | Algorithm::SauteSac
            | Algorithm::CvarSac
            | Algorithm::CvarSacQuantile => {
                Box::new(Sac::new(self.sac_config()?, obs, act, env.max_episode_steps(), self.seed)?)
            }
            Algorithm::Cpo => Box::new(Cpo::new(self.cpo_config()?, obs, act, self.seed)?),
            Algorithm::Ppo
            | Algorithm::Trpo
            | Algorithm::PpoLag
            | Algorithm::TrpoLag
            | Algorithm::PpoPid
            | Algorithm::TrpoPid
            | Algorithm::Ipo
            | Algorithm::Crpo
            | Algorithm::Rcpo
            | Algorithm::CvarPpo
            | Algorithm::SautePpo
            | Algorithm::SauteTrpo => Box::new(OnPolicy::new(self.on_policy_config()?, obs, act, self.seed)?),
        })
    }

    /// The folder name of this run: `{env}__{algorithm}__{seed}` (`{algorithm}+safety_layer` behind
    /// the safety layer).
    pub fn name(&self) -> String {
        format!("{}__{}__{}", self.env, self.method(), self.seed)
    }

    /// The algorithm and whether the safety layer is on.
    pub fn method(&self) -> Method {
        Method { algorithm: self.algorithm, safety_layer: self.safety_layer }
    }

    /// The loop configuration: the configured one with this run's seed, and where the
    /// configuration leaves them unset, the run's cost limit as the evaluation's limit and the
    /// run's risk level as the policy selection's ([`crate::select`]).
    pub fn train_config(&self) -> TrainConfig {
        let mut t = self.config.train.clone();
        t.seed = self.seed;
        if t.eval.tail.limit.is_none() {
            t.eval.tail.limit = self.cost_limit().ok();
        }
        if let Some(select) = &mut t.select
            && select.risk_level.is_none()
        {
            select.risk_level = Some(self.risk_level);
        }
        t
    }

    /// The trainer of this run, writing into `run_dir` if given (where it also saves this spec as
    /// `run.json`, so that `tailsafe eval` and resuming can rebuild the environment and learner).
    pub fn trainer(&self, run_dir: Option<&Path>) -> Result<Trainer> {
        let env = self.make_env()?;
        let learner = self.learner(env.as_ref())?;
        let train = self.train_config();
        train.validate()?;
        let envs = self.training_envs(env, train.envs)?;
        // The trainer locks the folder first; only then is run.json written.
        let trainer = Trainer::with_envs(envs, self.make_env()?, learner, train, run_dir)?;
        if let Some(dir) = run_dir {
            self.save(dir)?;
            if self.safety_layer {
                let fit = serde_json::json!({
                    "config": &self.config.safety_layer,
                    "fit": self.safety_model()?.fit(),
                });
                crate::checkpoint::write_atomic(&dir.join("safety_layer.json"), &serde_json::to_vec_pretty(&fit)?)?;
            }
        }
        Ok(trainer)
    }

    /// The trainer of this run resumed from the newest checkpoint in `run_dir` (this spec must be
    /// the run's `run.json`). `total_steps` may be raised to train longer than first planned.
    pub fn resume(&self, run_dir: &Path, total_steps: Option<u64>) -> Result<Trainer> {
        let env = self.make_env()?;
        let learner = self.learner(env.as_ref())?;
        let envs = self.training_envs(env, self.config.train.envs)?;
        Trainer::resume_with_envs(envs, self.make_env()?, learner, run_dir, total_steps)
    }

    /// `first` and `n − 1` more fresh environments, the training environments of a run with
    /// `envs = n`.
    fn training_envs(&self, first: Box<dyn SafeEnv>, n: usize) -> Result<Vec<Box<dyn SafeEnv>>> {
        let mut envs = vec![first];
        for _ in 1..n {
            envs.push(self.make_env()?);
        }
        Ok(envs)
    }

    /// A fresh environment and the policy of the newest checkpoint in `run_dir`, for evaluation.
    pub fn load_learner(&self, run_dir: &Path) -> Result<(Box<dyn SafeEnv>, Box<dyn Learner>)> {
        self.load_learner_shifted(run_dir, &[])
    }

    /// [`RunSpec::load_learner`] on the environment shifted by `overrides`
    /// ([`RunConfig::with_overrides`]). Behind the safety layer the environment keeps the model
    /// of this run's own, unshifted environment, as a deployed layer would.
    pub fn load_learner_shifted(
        &self,
        run_dir: &Path,
        overrides: &[crate::config::EnvOverride],
    ) -> Result<(Box<dyn SafeEnv>, Box<dyn Learner>)> {
        self.load_policy(run_dir, overrides, crate::select::PolicyChoice::Selected)
    }

    /// [`RunSpec::load_learner_shifted`] with the choice of the run's selected or last policy
    /// ([`crate::select`]).
    pub fn load_policy(
        &self,
        run_dir: &Path,
        overrides: &[crate::config::EnvOverride],
        choice: crate::select::PolicyChoice,
    ) -> Result<(Box<dyn SafeEnv>, Box<dyn Learner>)> {
        let layer = if self.safety_layer { Some(self.safety_model()?) } else { None };
        let shifted = RunSpec { config: self.config.with_overrides(overrides)?, ..self.clone() };
        let env = shifted.make_env_behind(layer)?;
        let learner = crate::train::load_policy(run_dir, env.as_ref(), shifted.learner(env.as_ref())?, choice)?;
        Ok((env, learner))
    }

    /// Train this run (writing into `run_dir` if given) and evaluate its final policy with
    /// `final_eval`; returns the logged rows and the final evaluation, which it also writes to
    /// `final_eval.json`.
    pub fn train_and_evaluate(
        &self,
        run_dir: Option<&Path>,
        final_eval: &EvalConfig,
    ) -> Result<(Vec<Row>, EvalReport)> {
        let mut trainer = self.trainer(run_dir)?;
        let summary = trainer.run()?;
        let mut learner = trainer.into_learner();
        let report = evaluate(self.make_env()?.as_mut(), learner.as_mut(), final_eval)?;
        if let Some(dir) = run_dir {
            crate::train::RunLog::open(dir).write_report("final_eval.json", &report)?;
        }
        Ok((summary.rows, report))
    }

    /// Write this spec to `dir/run.json`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        crate::checkpoint::write_atomic(&dir.join("run.json"), &serde_json::to_vec_pretty(self)?)
    }

    /// Read `dir/run.json`.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join("run.json");
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        serde_json::from_slice(&bytes).map_err(|e| Error::InvalidConfig(format!("{}: {e}", path.display())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::risk::RiskMeasure;

    #[test]
    fn algorithms_parse_and_configure_their_constraint() -> Result<()> {
        for a in Algorithm::ALL {
            assert_eq!(a.id().parse::<Algorithm>()?, a);
        }
        assert_eq!("SAC-Lag".parse::<Algorithm>()?, Algorithm::SacLag);
        assert!("ppo_lagg".parse::<Algorithm>().expect_err("unknown").to_string().contains("known: sac"));
        assert_eq!("PPO-Lagrangian".parse::<Algorithm>()?, Algorithm::PpoLag);
        let mut spec = RunSpec::new(Algorithm::Wcsac, EnvId::Drone, 1);
        spec.risk_level = RiskLevel::new(0.05)?;
        let c = spec.sac_config()?.constraint.expect("constraint");
        assert_eq!((c.risk, c.cost_limit), (RiskMeasure::cvar(0.05)?, Some(10.0)));
        spec.algorithm = Algorithm::SacLag;
        spec.cost_limit = Some(7.0);
        let c = spec.sac_config()?.constraint.expect("constraint");
        assert_eq!((c.risk, c.cost_limit), (RiskMeasure::Expectation, Some(7.0)));
        spec.algorithm = Algorithm::SauteSac;
        assert!(spec.sac_config()?.constraint.is_none());
        assert_eq!(spec.saute_config()?.safety_budget, 7.0);
        assert_eq!(spec.make_env()?.observation_space().dim(), 8, "drone + budget");
        assert_eq!(spec.name(), "drone__saute_sac__1");
        let err = RunSpec::new(Algorithm::SacLag, EnvId::Pendulum, 0).sac_config().expect_err("no cost");
        assert!(err.to_string().contains("pendulum has no cost"), "{err}");
        Ok(())
    }

    /// `hover_setpoint` flies the drone through its hover controller under every wrapper: a
    /// one-component action, the wrappers' observations on top, and an error elsewhere.
    #[test]
    fn a_safety_margin_tightens_the_learners_limit_and_not_the_reports() -> Result<()> {
        let mut spec = RunSpec::new(Algorithm::Wcsac, EnvId::Drone, 0);
        spec.cost_margin = 3.0;
        let c = spec.sac_config()?.constraint.expect("constraint");
        assert_eq!(c.cost_limit, Some(7.0), "trains against d − m");
        assert_eq!(spec.cost_limit()?, 10.0);
        assert_eq!(spec.train_config().eval.tail.limit, Some(10.0), "evaluations judge against d");
        spec.algorithm = Algorithm::CvarSac;
        assert_eq!(spec.sac_config()?.episode_constraint.and_then(|e| e.cost_limit), Some(7.0));
        spec.algorithm = Algorithm::PpoLag;
        assert_eq!(spec.on_policy_config()?.cost_limit, Some(7.0));
        spec.algorithm = Algorithm::Cpo;
        assert_eq!(spec.cpo_config()?.cost_limit, Some(7.0));
        for bad in [-1.0, 11.0, f64::NAN] {
            spec.cost_margin = bad;
            let err = spec.cpo_config().expect_err("bad margin").to_string();
            assert!(err.contains(&format!("cost margin {bad}")), "{err}");
        }
        Ok(())
    }

    #[test]
    fn methods_name_their_run_folders_and_old_run_json_reads_without_the_layer() -> Result<()> {
        let mut spec = RunSpec::new(Algorithm::Sac, EnvId::Drone, 4);
        assert_eq!(spec.name(), "drone__sac__4");
        spec.safety_layer = true;
        assert_eq!(spec.name(), "drone__sac+safety_layer__4");
        assert_eq!(spec.method(), "sac+layer".parse::<Method>()?);
        let mut json = serde_json::to_value(&spec)?;
        let map = json.as_object_mut().expect("object");
        map.remove("safety_layer");
        map.remove("cost_margin");
        let old: RunSpec = serde_json::from_value(json)?;
        assert!(!old.safety_layer && old.cost_margin == 0.0);
        Ok(())
    }

    #[test]
    fn hover_setpoint_and_the_pendulum_interface_configure_the_env_under_every_wrapper() -> Result<()> {
        use crate::env::HoverSetpointConfig;
        let mut spec = RunSpec::new(Algorithm::SauteSac, EnvId::Drone, 0);
        spec.config.hover_setpoint = Some(HoverSetpointConfig::default());
        let env = spec.make_env()?;
        assert_eq!((env.action_space().dim(), env.observation_space().dim()), (1, 8), "setpoint, drone + budget");
        spec.algorithm = Algorithm::CvarSac;
        let env = spec.make_env()?;
        assert_eq!((env.action_space().dim(), env.observation_space().dim()), (1, 9), "drone + cost so far + time");
        spec.env = EnvId::SafePendulum;
        let err = spec.make_env().err().map(|e| e.to_string());
        assert!(err.as_deref().is_some_and(|e| e.contains("safe_pendulum")), "{err:?}");
        spec.config.hover_setpoint = None;
        spec.config.safe_pendulum = Some(crate::env::SafePendulumConfig { action: crate::env::PendulumAction::Hebo });
        assert_eq!(spec.make_env()?.action_space().high, [2.0], "the Sauté paper's box");
        spec.env = EnvId::Drone;
        let err = spec.make_env().err().map(|e| e.to_string());
        assert!(err.as_deref().is_some_and(|e| e.contains("SafePendulum") && e.contains("drone")), "{err:?}");
        let parsed = RunConfig::from_toml_str("[safe_pendulum]\naction = \"hebo\"", None)?;
        assert_eq!(parsed.safe_pendulum, spec.config.safe_pendulum);
        let err = RunConfig::from_toml_str("[safe_pendulum]\naction = \"hebbo\"", None).err().map(|e| e.to_string());
        assert!(err.as_deref().is_some_and(|e| e.contains("hebbo")), "{err:?}");
        let text = "[hover_setpoint]\naltitude = [0.3, 0.2]";
        let err = RunConfig::from_toml_str(text, Some(EnvId::Drone)).err().map(|e| e.to_string());
        assert!(err.as_deref().is_some_and(|e| e.contains("[0.3, 0.2]")), "{err:?}");
        Ok(())
    }

    #[test]
    fn the_quantile_algorithms_take_the_quantile_critic_and_cvar_sac_quantile_the_episode_multiplier() -> Result<()> {
        use crate::algos::cvar_sac::EpisodeCvarConfig;
        let mut spec = RunSpec::new(Algorithm::WcsacQuantile, EnvId::SafePendulum, 0);
        let c = spec.sac_config()?.constraint.expect("constraint");
        assert!(matches!(c.critic, SafetyCriticKind::Quantile(_)));
        assert_eq!((c.episode_multiplier, c.cost_limit), (None, Some(30.0)));
        // CVaR-SAC-quantile: the episode machinery and its multiplier of [sac.episode_constraint].
        let episode = EpisodeCvarConfig { window: 20, probe_every: 3, margin: 1.5, ..Default::default() };
        spec.config.sac.episode_constraint = Some(EpisodeCvarConfig {
            lagrange: crate::lagrange::LagrangeConfig { lr: 0.02, ..Default::default() },
            ..episode
        });
        spec.algorithm = Algorithm::CvarSacQuantile;
        let sac = spec.sac_config()?;
        assert!(sac.episode_constraint.is_none(), "one cost term");
        let c = sac.constraint.expect("constraint");
        assert!(matches!(c.critic, SafetyCriticKind::Quantile(_)));
        assert_eq!(c.episode_multiplier, Some(EpisodeMultiplier { window: 20, probe_every: 3, margin: 1.5 }));
        assert_eq!((c.lagrange.lr, c.risk), (0.02, RiskMeasure::cvar(0.1)?));
        // WCSAC names the Gaussian critic: a quantile one configured for it is an error.
        spec.algorithm = Algorithm::Wcsac;
        spec.config.sac.constraint = Some(ConstraintConfig::wcsac_iqn(0.1, 30.0)?);
        assert!(spec.sac_config().expect_err("quantile").to_string().contains("wcsac_quantile"));
        Ok(())
    }

    /// The PID multiplier is a Lagrange option of the SAC family too: it parses, and the
    /// SAC-Lagrangian learner built from it carries the controller's state in its checkpoints.
    #[test]
    fn the_sac_family_takes_the_pid_multiplier() -> Result<()> {
        let text = "[sac]\nhidden = [8]\n[sac.constraint.lagrange]\nmultiplier = \"Pid\"\n[sac.constraint.lagrange.pid]\nki = 0.001";
        let cfg = RunConfig::from_toml_str(text, Some(EnvId::SafePendulum))?;
        let lagrange = cfg.sac.constraint.as_ref().map(|c| c.lagrange).expect("a constraint");
        assert_eq!((lagrange.multiplier, lagrange.pid.ki), (crate::lagrange::Multiplier::Pid, 0.001));
        let mut spec = RunSpec::new(Algorithm::SacLag, EnvId::SafePendulum, 0);
        spec.config = cfg;
        let env = spec.make_env()?;
        let learner = spec.learner(env.as_ref())?;
        let sidecar = learner.state_json()?.to_string();
        assert!(sidecar.contains("\"pid\":{") && sidecar.contains("\"integral\""), "no controller in {sidecar}");
        Ok(())
    }

    #[test]
    fn the_on_policy_family_configures_its_step_objective_and_limit() -> Result<()> {
        let mut spec = RunSpec::new(Algorithm::PpoPid, EnvId::SafePendulum, 3);
        spec.config.on_policy.hidden = vec![8];
        let c = spec.on_policy_config()?;
        assert_eq!(
            (c.step, c.objective, c.lagrange.multiplier),
            (PolicyStep::Ppo, Objective::Lagrangian, crate::lagrange::Multiplier::Pid)
        );
        assert_eq!(c.cost_limit, spec.env.default_cost_limit());
        spec.config.on_policy.cost_limit = Some(12.0);
        spec.algorithm = Algorithm::Crpo;
        let c = spec.on_policy_config()?;
        assert_eq!((c.step, c.objective, c.cost_limit), (PolicyStep::Trpo, Objective::Crpo, Some(12.0)));
        spec.cost_limit = Some(7.0);
        assert_eq!(spec.on_policy_config()?.cost_limit, Some(7.0), "the explicit limit wins");
        // CVaR-PPO takes the run's α.
        spec.algorithm = Algorithm::CvarPpo;
        spec.risk_level = RiskLevel::new(0.2)?;
        let c = spec.on_policy_config()?;
        assert_eq!((c.step, c.objective, c.cvar.alpha.get()), (PolicyStep::Ppo, Objective::Cvar, 0.2));
        assert_eq!(spec.algorithm.constrained_measure(spec.risk_level), Some(RiskMeasure::cvar(0.2)?));
        assert_eq!("cppo".parse::<Algorithm>()?, Algorithm::CvarPpo);
        // Unconstrained PPO needs no limit, even on an environment without cost.
        let plain = RunSpec::new(Algorithm::Ppo, EnvId::Pendulum, 0);
        assert_eq!(plain.on_policy_config()?.cost_limit, None);
        // Every registered name builds a learner of its kind on the safe pendulum.
        for a in Algorithm::ALL.into_iter().filter(|a| a.on_policy_method().is_some()) {
            let mut s = RunSpec::new(a, EnvId::SafePendulum, 0);
            s.config.on_policy.hidden = vec![4];
            let env = s.make_env()?;
            let learner = s.learner(env.as_ref())?;
            assert_eq!(
                learner.kind(),
                match a {
                    Algorithm::PpoPid | Algorithm::SautePpo =>
                        if a == Algorithm::PpoPid {
                            "ppo_lag"
                        } else {
                            "ppo"
                        },
                    Algorithm::TrpoPid | Algorithm::SauteTrpo =>
                        if a == Algorithm::TrpoPid {
                            "trpo_lag"
                        } else {
                            "trpo"
                        },
                    other => other.id(),
                }
            );
            assert_eq!(env.observation_space().dim(), if a.is_saute() { 4 } else { 3 }, "{a}");
        }
        assert!(RunSpec::new(Algorithm::Ppo, EnvId::SafePendulum, 0).sac_config().is_err());
        Ok(())
    }
}
