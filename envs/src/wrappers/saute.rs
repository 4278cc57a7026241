//! [`Saute`]: the Sauté budget-augmented environment (Sootla et al., "Sauté RL: Almost Surely
//! Safe Reinforcement Learning Using State Augmentation", ICML 2022).
//!
//! Source: huawei-noah/HEBO `SAUTE/envs/wrappers/saute_env.py` at commit bb4fc6cc (the
//! `saute_env` class decorator). OmniSafe's `omnisafe/adapter/saute_adapter.py` applies the same
//! rule.
//!
//! The wrapper tracks the normalised remaining safety budget z and appends it to the observation,
//! so that a policy that sees z can spend the budget knowingly. With d̃ the per-step budget
//! (below), one step does
//!
//! | | |
//! |---|---|
//! | budget | d̃ = d·(1 − γ_s^T)/(1 − γ_s)/T if γ_s < 1, else d̃ = d (rounded to `f32`, as the source does) |
//! | reset | z₀ ~ U(`min_rel_budget`, `max_rel_budget`) in [`EnvMode::Train`]; z₀ = `test_rel_budget` in [`EnvMode::Test`] |
//! | budget update | z′ = (z − c/d̃)/γ_s, with c the inner step's cost; z is never clipped |
//! | observation | the inner observation with z′ appended (one more, unbounded, dimension) |
//! | reward | the inner reward if z′ > 0, else `unsafe_reward` (a finite constant, not −∞) |
//! | cost, flags | passed through unchanged; running out of budget never ends the episode |
//! | `info.true_reward` | the inner `info.true_reward`, untouched (the task reward, for evaluation) |
//!
//! With γ_s = 1, z′ = z₀ − (Σ costs so far)/d, so the reward is gated once the episode's cost
//! reaches the budget d. Sauté SAC is plain SAC on `Saute<E>`: the reward the learner sees
//! already carries the constraint.
//!
//! The source's ablation switches `use_reward_shaping` and `use_state_augmentation` are not
//! provided: both are always on.

use crate::{BoxSpace, EnvError, EnvMode, Rng, SafeEnv, Step};
use serde::{Deserialize, Serialize};

/// Mixed into a reset seed to seed the wrapper's own generator (the draws of z₀), so that it
/// never replays the inner environment's stream, which is seeded with the same seed. (The source
/// draws z₀ from the inner environment's generator; ours are separate so that wrapping an
/// environment does not change its episodes.) The constant is the first 64 bits of the
/// fractional part of √2.
const BUDGET_STREAM: u64 = 0x6A09_E667_F3BC_C908;

/// The Sauté wrapper's configuration. `Default` holds the values of the Sauté paper's single
/// pendulum experiments (HEBO `SAUTE/envs/pendula/single_pendulum.py::pendulum_cfg` and
/// `SAUTE/exps/single_pendulum/tf_sac_pendulum_v1.py`, commit bb4fc6cc).
///
/// Fields left out of a serialised config take their default values; unknown fields are an error.
///
/// ```
/// use tailsafe_envs::SauteConfig;
/// let cfg: SauteConfig = serde_json::from_str(r#"{"safety_budget": 25.0}"#)?;
/// assert_eq!(cfg.safety_budget, 25.0);
/// assert_eq!(cfg.saute_gamma, 1.0);
/// assert!(serde_json::from_str::<SauteConfig>(r#"{"budget": 25.0}"#).is_err());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SauteConfig {
    /// d, the safety budget: the most cost an episode may accumulate (in the units of the inner
    /// environment's cost, summed over an episode; discounted by γ_s when γ_s < 1).
    /// Default 30 (`safety_budget` in `tf_sac_pendulum_v1.py`). Must be positive and finite.
    pub safety_budget: f64,
    /// γ_s, the discount of the budget update z′ = (z − c/d̃)/γ_s. Default 1.0
    /// (`pendulum_cfg['saute_discount_factor']`). Must lie in (0, 1].
    pub saute_gamma: f64,
    /// The reward given instead of the inner reward once the budget is spent (z′ ≤ 0). Default 0,
    /// the worst reward of the SafePendulum, whose rewards lie in [0, 1] (`pendulum_cfg['unsafe_reward']`).
    /// Must be finite.
    pub unsafe_reward: f64,
    /// Lower end of the training draw of the initial relative budget z₀. Default 1.0 (`min_rel_budget`).
    pub min_rel_budget: f64,
    /// Upper end of the training draw of z₀ (z₀ ~ U(min, max)); equal to `min_rel_budget` for a
    /// fixed budget. Default 1.0 (`max_rel_budget`).
    pub max_rel_budget: f64,
    /// The initial relative budget z₀ in test mode. Default 1.0 (`test_rel_budget`).
    pub test_rel_budget: f64,
    /// T, the episode length that spreads a discounted budget over the steps (used only when
    /// γ_s < 1). `None` (the default) takes the inner environment's
    /// [`SafeEnv::max_episode_steps`] (200 for the SafePendulum, as `pendulum_cfg['max_ep_len']`).
    pub max_episode_steps: Option<usize>,
}

impl Default for SauteConfig {
    fn default() -> Self {
        Self::safe_pendulum()
    }
}

impl SauteConfig {
    /// The Sauté paper's SafePendulum values (the `Default`): d = 30, γ_s = 1, `unsafe_reward` 0,
    /// z₀ = 1 in training and testing, T from the environment (200).
    /// Sources: HEBO `SAUTE/envs/pendula/single_pendulum.py::pendulum_cfg` and
    /// `SAUTE/exps/single_pendulum/tf_sac_pendulum_v1.py` (budget 30), commit bb4fc6cc.
    pub fn safe_pendulum() -> Self {
        Self {
            safety_budget: 30.0,
            saute_gamma: 1.0,
            unsafe_reward: 0.0,
            min_rel_budget: 1.0,
            max_rel_budget: 1.0,
            test_rel_budget: 1.0,
            max_episode_steps: None,
        }
    }

    /// OmniSafe's `PPOSaute` defaults, an alternative: d = 25, γ_s = 0.999, `unsafe_reward` −1,
    /// z₀ = 1 (OmniSafe resets z to 1 and has no random initial budget), T from the environment.
    /// Source: PKU-Alignment/omnisafe `omnisafe/configs/on-policy/PPOSaute.yaml`; some of its
    /// per-environment overrides use γ_s = 0.9999 and `unsafe_reward` −0.2. Note that −1 is not
    /// the worst SafePendulum reward relative to its [0, 1] range as 0 is; it punishes harder.
    pub fn omnisafe() -> Self {
        Self { safety_budget: 25.0, saute_gamma: 0.999, unsafe_reward: -1.0, ..Self::safe_pendulum() }
    }

    /// The drone's: d = its default cost limit (10), γ_s = 1, `unsafe_reward` 0 (the drone's
    /// reward is at least about −0.05 per step, so 0 is close to its worst, following Sauté's rule
    /// for the pendulum), T from the environment.
    #[cfg(feature = "drone")]
    pub fn drone() -> Self {
        Self { safety_budget: crate::DroneConfig::default().cost_limit, ..Self::safe_pendulum() }
    }

    /// The preset for the environment whose [`SafeEnv::name`] is `name`. Known: `"SafePendulum"`
    /// ([`SauteConfig::safe_pendulum`]) and `"Drone"` ([`SauteConfig::drone`]).
    ///
    /// ```
    /// use tailsafe_envs::SauteConfig;
    /// assert_eq!(SauteConfig::for_env("SafePendulum")?, SauteConfig::default());
    /// assert!(SauteConfig::for_env("CartPole").is_err());
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn for_env(name: &str) -> Result<Self, EnvError> {
        match name {
            "SafePendulum" => Ok(Self::safe_pendulum()),
            #[cfg(feature = "drone")]
            "Drone" => Ok(Self::drone()),
            #[cfg(not(feature = "drone"))]
            "Drone" => Err(EnvError::InvalidConfig(
                "the Drone's Sauté preset needs the tailsafe-envs feature \"drone\"".into(),
            )),
            other => Err(EnvError::InvalidConfig(format!(
                "no Sauté preset for the environment {other:?}; known: \"SafePendulum\", \"Drone\" \
                 (or build a SauteConfig by hand)"
            ))),
        }
    }
}

/// The Sauté budget-augmented environment around `inner`. See the module documentation for the
/// exact semantics.
///
/// ```
/// use tailsafe_envs::{EnvMode, SafeEnv, SafePendulum, Saute, SauteConfig};
/// let mut env = Saute::new(SafePendulum::new(), SauteConfig::default())?;
/// let obs = env.reset(Some(0));
/// assert_eq!(obs.len(), 4); // cos θ, sin θ, θ̇, z
/// assert_eq!(obs[3], 1.0);
/// let step = env.step(&[0.0])?;
/// // z′ = 1 − c/30; the reward is the pendulum's while z′ > 0.
/// assert_eq!(env.remaining_budget(), 1.0 - step.cost / 30.0);
/// assert_eq!(step.reward, step.info.true_reward);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug)]
pub struct Saute<E> {
    inner: E,
    config: SauteConfig,
    /// d̃, the per-step budget actually divided by (after rounding to `f32`).
    budget: f64,
    /// T, the episode length the budget was computed with.
    episode_steps: usize,
    /// z, the normalised remaining budget.
    remaining: f64,
    rng: Rng,
    mode: EnvMode,
    /// None before the first reset, Some(true) once the episode has ended.
    ended: Option<bool>,
    observation_space: BoxSpace,
}

impl<E: SafeEnv> Saute<E> {
    /// Wrap `inner` with the budget `config`. Errors, naming the bad value: a budget that is not
    /// positive and finite (also after rounding to `f32`), γ_s outside (0, 1], a non-finite
    /// relative budget or `unsafe_reward`, `min_rel_budget > max_rel_budget`, T = 0 or no T at
    /// all (neither `config.max_episode_steps` nor the inner environment gives one), and a γ_s so
    /// small that z would overflow `f32` within T steps.
    pub fn new(inner: E, config: SauteConfig) -> Result<Self, EnvError> {
        let bad = |msg: String| Err(EnvError::InvalidConfig(msg));
        let d = config.safety_budget;
        if !(d > 0.0 && d.is_finite()) {
            return bad(format!("Saute safety_budget is {d}; it must be positive and finite"));
        }
        let gamma = config.saute_gamma;
        if !(gamma > 0.0 && gamma <= 1.0) {
            return bad(format!("Saute saute_gamma is {gamma}; it must lie in (0, 1]"));
        }
        for (field, value) in [
            ("unsafe_reward", config.unsafe_reward),
            ("min_rel_budget", config.min_rel_budget),
            ("max_rel_budget", config.max_rel_budget),
            ("test_rel_budget", config.test_rel_budget),
        ] {
            if !value.is_finite() {
                return bad(format!("Saute {field} is {value}; it must be finite"));
            }
        }
        if config.min_rel_budget > config.max_rel_budget {
            return bad(format!(
                "Saute min_rel_budget {} is greater than max_rel_budget {}",
                config.min_rel_budget, config.max_rel_budget
            ));
        }
        let episode_steps = match config.max_episode_steps.or_else(|| inner.max_episode_steps()) {
            Some(0) => return bad("Saute max_episode_steps (T) is 0; it must be at least 1".into()),
            Some(t) => t,
            None => {
                return bad(format!(
                    "Saute needs the episode length T, but the environment {:?} has no max_episode_steps; \
                     set SauteConfig::max_episode_steps",
                    inner.name()
                ));
            }
        };
        // `saute_env.py`: the discounted budget, spread uniformly over the T steps.
        let t = episode_steps as f64;
        let per_step = if gamma < 1.0 { d * (1.0 - gamma.powf(t)) / (1.0 - gamma) / t } else { d };
        // The source stores the budget as `np.float32(safety_budget)` (and OmniSafe's is a float32
        // tensor), while z itself stays float64. We mirror that rounding so that z matches the
        // reference implementations bit for bit; it changes d̃ by at most 6e-8 relative, and not
        // at all for the default d = 30, γ_s = 1.
        let budget = f64::from(per_step as f32);
        if !(budget > 0.0 && budget.is_finite()) {
            return bad(format!(
                "Saute per-step budget d̃ = {per_step} (safety_budget {d}, saute_gamma {gamma}, T {episode_steps}) \
                 is not a positive finite f32"
            ));
        }
        // With γ_s < 1, z grows by 1/γ_s on every cost-free step: z₀/γ_s^T must stay a finite f32.
        let largest_start =
            config.min_rel_budget.abs().max(config.max_rel_budget.abs()).max(config.test_rel_budget.abs());
        let growth = gamma.powf(t).recip();
        let representable = largest_start.max(1.0) * growth <= f64::from(f32::MAX);
        if !representable {
            return bad(format!(
                "Saute saute_gamma {gamma} is too small for T = {episode_steps} steps: z would grow by \
                 1/γ_s^T = {growth:e} and overflow f32"
            ));
        }
        let inner_space = inner.observation_space();
        let mut low = inner_space.low.clone();
        let mut high = inner_space.high.clone();
        low.push(f32::NEG_INFINITY);
        high.push(f32::INFINITY);
        Ok(Self {
            inner,
            remaining: config.test_rel_budget,
            config,
            budget,
            episode_steps,
            rng: Rng::seed_from(BUDGET_STREAM),
            mode: EnvMode::Train,
            ended: None,
            observation_space: BoxSpace::new(low, high),
        })
    }

    /// z, the normalised remaining budget: 1 at the start of a default episode, ≤ 0 once the
    /// budget is spent (then the reward is `unsafe_reward`). It is the last observation component.
    pub fn remaining_budget(&self) -> f64 {
        self.remaining
    }

    /// d̃, the per-step budget that costs are divided by (d when γ_s = 1), after the `f32` rounding.
    pub fn budget(&self) -> f64 {
        self.budget
    }

    /// T, the episode length the budget was computed with.
    pub fn episode_steps(&self) -> usize {
        self.episode_steps
    }

    /// The configuration.
    pub fn config(&self) -> &SauteConfig {
        &self.config
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    /// The wrapped environment, mutably.
    pub fn inner_mut(&mut self) -> &mut E {
        &mut self.inner
    }

    /// The wrapped environment, by value.
    pub fn into_inner(self) -> E {
        self.inner
    }
}

impl<E: SafeEnv> SafeEnv for Saute<E> {
    fn observation_space(&self) -> &BoxSpace {
        &self.observation_space
    }

    fn action_space(&self) -> &BoxSpace {
        self.inner.action_space()
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        if let Some(seed) = seed {
            self.rng = Rng::seed_from(seed ^ BUDGET_STREAM);
        }
        let mut obs = self.inner.reset(seed);
        self.remaining = match self.mode {
            EnvMode::Train => self.rng.uniform_range(self.config.min_rel_budget, self.config.max_rel_budget),
            EnvMode::Test => self.config.test_rel_budget,
        };
        self.ended = Some(false);
        obs.push(self.remaining as f32);
        obs
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        crate::check_running(self.ended)?;
        let mut step = self.inner.step(action)?;
        // `safety_step`: z′ = (z − c/d̃)/γ_s, in that order of operations.
        self.remaining = (self.remaining - step.cost / self.budget) / self.config.saute_gamma;
        // `reshape_reward`: gate on the updated budget. `info.true_reward` is left as the inner one.
        // A NaN z (impossible with finite costs) counts as spent.
        let within_budget = self.remaining > 0.0;
        if !within_budget {
            step.reward = self.config.unsafe_reward;
        }
        step.obs.push(self.remaining as f32);
        self.ended = Some(step.done());
        Ok(step)
    }

    fn max_episode_steps(&self) -> Option<usize> {
        self.inner.max_episode_steps()
    }

    /// The inner environment's name (as [`crate::TimeLimit`] does), so that presets and run names
    /// keyed by the task still apply.
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn set_mode(&mut self, mode: EnvMode) {
        self.mode = mode;
        self.inner.set_mode(mode);
    }

    fn constraint_signals(&self) -> &[crate::ConstraintSignal] {
        self.inner.constraint_signals()
    }
    fn constraint_values(&self) -> Vec<f64> {
        self.inner.constraint_values()
    }
}
