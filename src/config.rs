//! Configuration files: TOML with defaults and per-environment overrides.
//!
//! A file holds the sections of a run (every key optional; missing keys keep the `Default`
//! of their struct, which cites its source) and, under `[env.<id>]`, the same sections again for
//! one environment, merged over the base when that environment is chosen:
//!
//! ```toml
//! [sac]                     # algos::sac::SacConfig
//! hidden = [256, 256]
//! [sac.constraint]          # algos::wcsac::ConstraintConfig (WCSAC / SAC-Lagrangian)
//! risk = { kind = "cvar", alpha = 0.1 }
//! cost_limit = 25.0
//! [train]                   # train::TrainConfig
//! total_steps = 100000
//!
//! [hover_setpoint]          # envs::drone::HoverSetpointConfig: fly the drone through its
//! altitude = [0.25, 1.25]   # hover controller, the learner commanding the altitude setpoint
//!
//! [safe_pendulum]           # envs::SafePendulumConfig
//! action = "hebo"           # the Sauté paper's action box [−2, 2] (default "unit": [−1, 1])
//!
//! [env.drone.sac]           # only when training on the drone
//! hidden = [128, 128]
//! [env.drone.sac.constraint]
//! cost_limit = 10.0
//!
//! [on_policy]               # algos::on_policy::OnPolicyConfig (PPO, TRPO, PPO-Lag, IPO, CRPO, …)
//! steps_per_epoch = 2000
//! [on_policy.ppo]           # algos::ppo::PpoConfig
//! clip_ratio = 0.2
//! [on_policy.lagrange]      # lagrange::LagrangeConfig (multiplier = "Pid" for PID-Lagrangian)
//! lr = 0.05
//!
//! [safety_layer]            # algos::safety_layer::SafetyLayerConfig, for runs behind the layer
//! rule = "exact"            # or "most_violated" (Dalal et al.'s rule, the default)
//! [safety_layer.model]      # algos::safety_layer::ModelConfig
//! horizon = 5
//! ```
//!
//! Unknown keys are errors that name the key (every struct is `deny_unknown_fields`), and the
//! values are validated.

use crate::algos::cpo::CpoConfig;
use crate::algos::on_policy::OnPolicyConfig;
use crate::algos::sac::SacConfig;
use crate::algos::safety_layer::SafetyLayerConfig;
use crate::env::{DroneConfig, EnvId, HoverSetpointConfig, SafePendulumConfig, SauteConfig};
use crate::train::TrainConfig;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Everything a run can configure; each algorithm reads its own section.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// The SAC learner (with `[sac.constraint]`, SAC-Lagrangian or WCSAC).
    pub sac: SacConfig,
    /// The training loop and its evaluation.
    pub train: TrainConfig,
    /// The Sauté wrapper, for Sauté SAC (`None`: the environment's preset).
    pub saute: Option<SauteConfig>,
    /// The drone's configuration (`None`: its calibrated default).
    pub drone: Option<DroneConfig>,
    /// Fly the drone through its hover controller, the learner commanding the altitude setpoint
    /// ([`crate::env::HoverSetpoint`]); `None`: the learner commands the rotors. Drone only.
    pub hover_setpoint: Option<HoverSetpointConfig>,
    /// The SafePendulum's action interface (`None`: its default, a ∈ [−1, 1]; `action = "hebo"`:
    /// the Sauté paper's declared box [−2, 2]). SafePendulum only.
    pub safe_pendulum: Option<SafePendulumConfig>,
    /// CPO. (`null`, as run folders written before this section was typed hold it, reads as
    /// the defaults.)
    #[serde(deserialize_with = "null_as_default")]
    pub cpo: CpoConfig,
    /// PPO, TRPO and their constrained and Sauté variants (`ppo`, `trpo`, `ppo_lag`, `trpo_lag`,
    /// `ppo_pid`, `trpo_pid`, `ipo`, `crpo`, `rcpo`, `cvar_ppo`, `saute_ppo`, `saute_trpo`); `step` and `objective`
    /// are set by the algorithm. Absent in run folders written before it existed: the defaults.
    pub on_policy: OnPolicyConfig,
    /// The safety layer's model and projection, used by runs behind it (`tailsafe train
    /// --safety-layer`, `compare --algos sac+safety_layer`). Absent: the defaults.
    pub safety_layer: SafetyLayerConfig,
}

/// A value, or its `Default` for an explicit `null`.
fn null_as_default<'de, D: serde::Deserializer<'de>, T: Default + Deserialize<'de>>(
    d: D,
) -> std::result::Result<T, D::Error> {
    Ok(Option::<T>::deserialize(d)?.unwrap_or_default())
}

/// Merge `over` into `base`: tables recursively, any other value replaced.
pub fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

/// Parse `text` and apply the `[env.<id>]` overrides of `env` (if any), returning the merged
/// table without the `env` section. Overrides for an unknown environment are an error.
pub fn resolve(text: &str, env: Option<EnvId>) -> Result<toml::Table> {
    let table: toml::Table = toml::from_str(text).map_err(|e| Error::InvalidConfig(e.to_string()))?;
    resolve_table(table, env)
}

/// [`resolve`] on a parsed table: apply the `[env.<id>]` overrides of `env` (if any) and drop
/// the `env` section. Overrides for an unknown environment are an error.
pub fn resolve_table(mut table: toml::Table, env: Option<EnvId>) -> Result<toml::Table> {
    let overrides = match table.remove("env") {
        None => toml::Table::new(),
        Some(toml::Value::Table(t)) => t,
        Some(other) => {
            return Err(Error::InvalidConfig(format!(
                "`env` must be a table of per-environment overrides, not {other}"
            )));
        }
    };
    for (key, value) in overrides {
        let id: EnvId = key.parse().map_err(|_| {
            Error::InvalidConfig(format!(
                "[env.{key}]: unknown environment; known: {}",
                EnvId::ALL.map(|e| e.id()).join(", ")
            ))
        })?;
        let toml::Value::Table(section) = value else {
            return Err(Error::InvalidConfig(format!("[env.{key}] must be a table")));
        };
        if Some(id) == env {
            merge(&mut table, section);
        }
    }
    Ok(table)
}

impl RunConfig {
    /// Parse a configuration for `env` (see the module documentation); validated.
    pub fn from_toml_str(text: &str, env: Option<EnvId>) -> Result<Self> {
        Self::from_table(resolve(text, env)?)
    }

    /// A configuration from a resolved table (the sections of a run, without `[env.<id>]`
    /// overrides: see [`resolve_table`]); unknown keys are errors naming them, and the values
    /// are validated.
    pub fn from_table(table: toml::Table) -> Result<Self> {
        let cfg: Self =
            toml::Value::Table(table).try_into().map_err(|e: toml::de::Error| Error::InvalidConfig(e.to_string()))?;
        cfg.sac.validate()?;
        cfg.cpo.validate()?;
        cfg.on_policy.validate()?;
        cfg.train.validate()?;
        cfg.safety_layer.validate()?;
        if let Some(d) = &cfg.drone {
            d.validate()?;
        }
        if let Some(h) = &cfg.hover_setpoint {
            h.validate(&cfg.drone.clone().unwrap_or_default())?;
        }
        Ok(cfg)
    }

    /// Read and parse a configuration file for `env`; errors name the file.
    pub fn from_file(path: &Path, env: Option<EnvId>) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml_str(&text, env).map_err(|e| Error::InvalidConfig(format!("{}: {e}", path.display())))
    }
}

/// An override of one environment setting, `section.path.to.key=value`, applied to a run's
/// configuration for evaluation under shifted dynamics (`tailsafe eval --override`,
/// `tailsafe compare --shift`). The section is `drone`, `hover_setpoint` or `safe_pendulum`; the
/// value is JSON (a number, `true`, `[0.5, 1.0]`, `{"mass": [1, 1.2]}`) or else a string.
///
/// ```
/// use tailsafe::config::{EnvOverride, RunConfig};
/// let heavy: EnvOverride = "drone.dynamics.mass=1.2".parse()?;
/// let gusty: EnvOverride = "drone.wind.gust_rate=0.6".parse()?;
/// let cfg = RunConfig::default().with_overrides(&[heavy, gusty])?;
/// let drone = cfg.drone.expect("drone section");
/// assert_eq!((drone.dynamics.mass, drone.wind.gust_rate), (1.2, 0.6));
/// let typo = RunConfig::default().with_overrides(&["drone.dynamics.mas=1.2".parse()?]);
/// assert!(typo.unwrap_err().to_string().contains("drone.dynamics.mas"));
/// # Ok::<(), tailsafe::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct EnvOverride {
    /// The dotted key, section first (`drone.dynamics.mass`).
    pub key: String,
    /// The value.
    pub value: serde_json::Value,
}

impl std::str::FromStr for EnvOverride {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        let Some((key, value)) = s.split_once('=') else {
            return Err(Error::InvalidArgument(format!(
                "override {:?} is not KEY=VALUE (e.g. drone.dynamics.mass=1.2)",
                crate::error::clip(s)
            )));
        };
        let key = key.trim().to_string();
        let section = key.split('.').next().unwrap_or_default();
        if !ENV_SECTIONS.contains(&section) || key.split('.').count() < 2 || key.split('.').any(str::is_empty) {
            return Err(Error::InvalidArgument(format!(
                "override key {:?} must be a dotted path into one of the sections {}",
                crate::error::clip(&key),
                ENV_SECTIONS.join(", ")
            )));
        }
        let value = value.trim();
        let value = serde_json::from_str(value).unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
        Ok(Self { key, value })
    }
}

impl std::fmt::Display for EnvOverride {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}={}", self.key, self.value)
    }
}

/// The configuration sections an [`EnvOverride`] may change.
pub const ENV_SECTIONS: [&str; 3] = ["drone", "hover_setpoint", "safe_pendulum"];

impl RunConfig {
    /// This configuration with `overrides` applied in order (an absent section starts from its
    /// defaults), validated. A key that names no setting is an error naming it.
    pub fn with_overrides(&self, overrides: &[EnvOverride]) -> Result<Self> {
        let mut cfg = self.clone();
        for o in overrides {
            let (section, path) = o.key.split_once('.').unwrap_or((o.key.as_str(), ""));
            match section {
                "drone" => {
                    let base = cfg.drone.clone().unwrap_or_default();
                    cfg.drone = Some(overridden(&base, path, o)?);
                }
                "hover_setpoint" => {
                    let base = cfg.hover_setpoint.clone().unwrap_or_default();
                    cfg.hover_setpoint = Some(overridden(&base, path, o)?);
                }
                "safe_pendulum" => {
                    let base = cfg.safe_pendulum.clone().unwrap_or_default();
                    cfg.safe_pendulum = Some(overridden(&base, path, o)?);
                }
                other => {
                    return Err(Error::InvalidArgument(format!(
                        "override section {other:?} is not one of {}",
                        ENV_SECTIONS.join(", ")
                    )));
                }
            }
        }
        if let Some(d) = &cfg.drone {
            d.validate().map_err(|e| Error::InvalidArgument(format!("after the overrides: {e}")))?;
        }
        if let Some(h) = &cfg.hover_setpoint {
            h.validate(&cfg.drone.clone().unwrap_or_default())?;
        }
        Ok(cfg)
    }
}

/// `base` with the setting at the dotted `path` replaced by `o.value`.
fn overridden<T: Serialize + serde::de::DeserializeOwned>(base: &T, path: &str, o: &EnvOverride) -> Result<T> {
    let mut root = serde_json::to_value(base)?;
    let mut node = &mut root;
    let parts: Vec<&str> = path.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        if node.is_null() {
            // An unset optional section (`drone.randomization`): its keys are checked below.
            *node = serde_json::Value::Object(Default::default());
        }
        let serde_json::Value::Object(map) = node else {
            return Err(Error::InvalidArgument(format!(
                "override {}: {} is not a table of settings",
                o.key,
                parts[..i].join(".")
            )));
        };
        if !map.contains_key(*part) && !map.is_empty() {
            let known: Vec<&str> = map.keys().map(String::as_str).collect();
            return Err(Error::InvalidArgument(format!(
                "override {}: no setting {part:?} here; known: {}",
                o.key,
                known.join(", ")
            )));
        }
        node = map.entry(part.to_string()).or_insert(serde_json::Value::Null);
    }
    *node = o.value.clone();
    serde_json::from_value(root).map_err(|e| Error::InvalidArgument(format!("override {}: {e}", o.key)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::risk::RiskMeasure;

    const FILE: &str = r#"
[sac]
hidden = [256, 256]
[sac.constraint]
risk = { kind = "cvar", alpha = 0.1 }
cost_limit = 25.0
[train]
total_steps = 1000
[env.drone.sac]
hidden = [64, 64]
[env.drone.sac.constraint]
cost_limit = 10.0
"#;

    #[test]
    fn overrides_apply_only_to_their_environment() -> Result<()> {
        let base = RunConfig::from_toml_str(FILE, Some(EnvId::SafePendulum))?;
        assert_eq!(base.sac.hidden, vec![256, 256]);
        let c = base.sac.constraint.as_ref().expect("constraint");
        assert_eq!((c.cost_limit, c.risk), (Some(25.0), RiskMeasure::cvar(0.1)?));
        let drone = RunConfig::from_toml_str(FILE, Some(EnvId::Drone))?;
        assert_eq!(drone.sac.hidden, vec![64, 64]);
        let c = drone.sac.constraint.as_ref().expect("constraint");
        assert_eq!((c.cost_limit, c.risk), (Some(10.0), RiskMeasure::cvar(0.1)?), "the override keeps the base's risk");
        assert_eq!(drone.train.total_steps, 1000);
        let implicit = RunConfig::from_toml_str("[sac.constraint]\ndamping = 0.0\n[cpo]\nhidden = [8]", None)?;
        assert_eq!(implicit.sac.constraint.as_ref().and_then(|c| c.cost_limit), None);
        assert_eq!((implicit.cpo.cost_limit, implicit.cpo.hidden.clone()), (None, vec![8]));
        Ok(())
    }

    #[test]
    fn run_json_written_before_the_typed_cpo_section_still_reads() -> Result<()> {
        // run.json of an earlier release: `cpo` was an optional raw table, written as null.
        let old: RunConfig = serde_json::from_str(r#"{"cpo": null, "train": {"total_steps": 7}}"#)?;
        assert_eq!((old.cpo, old.train.total_steps), (CpoConfig::default(), 7));
        let limit: RunConfig = serde_json::from_str(r#"{"sac": {"constraint": {"cost_limit": 10.0}}}"#)?;
        assert_eq!(limit.sac.constraint.and_then(|c| c.cost_limit), Some(10.0));
        Ok(())
    }

    #[test]
    fn unknown_keys_values_and_environments_are_named() {
        let err = RunConfig::from_toml_str("[sac]\nbatch_sise = 3", None).expect_err("key");
        assert!(err.to_string().contains("batch_sise"), "{err}");
        let err = RunConfig::from_toml_str("[trian]\ntotal_steps = 3", None).expect_err("section");
        assert!(err.to_string().contains("trian"), "{err}");
        let err = RunConfig::from_toml_str("[sac]\nbatch_size = 0", None).expect_err("value");
        assert!(err.to_string().contains("batch_size = 0"), "{err}");
        let err = RunConfig::from_toml_str("[env.cartpole.sac]\nbatch_size = 3", None).expect_err("env");
        assert!(err.to_string().contains("cartpole"), "{err}");
        let err = RunConfig::from_toml_str("[sac.constraint]\nrisk = { kind = \"cvar\", alpha = 1.5 }", None)
            .expect_err("alpha");
        assert!(err.to_string().contains("1.5"), "{err}");
        let err = RunConfig::from_toml_str("[sac.constraint]\ncost_limit = -1.0", None).expect_err("limit");
        assert!(err.to_string().contains("cost_limit = -1"), "{err}");
        let err = RunConfig::from_toml_str("[cpo]\ntarget_kll = 0.1", None).expect_err("cpo key");
        assert!(err.to_string().contains("target_kll"), "{err}");
        let err = RunConfig::from_toml_str("[on_policy.ppo]\nclip = 0.1", None).expect_err("ppo key");
        assert!(err.to_string().contains("clip"), "{err}");
        let err = RunConfig::from_toml_str("[on_policy.ipo]\nkappa = -1.0", None).expect_err("ipo value");
        assert!(err.to_string().contains("ipo.kappa = -1"), "{err}");
        let ok = RunConfig::from_toml_str(
            "[on_policy]\nsteps_per_epoch = 800\n[env.drone.on_policy.crpo]\ntolerance = 0.5",
            Some(EnvId::Drone),
        );
        assert_eq!(ok.map(|c| (c.on_policy.steps_per_epoch, c.on_policy.crpo.tolerance)).ok(), Some((800, 0.5)));
    }
}
