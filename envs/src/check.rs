//! A contract checker for [`SafeEnv`] implementations, in the spirit of stable-baselines3's
//! `check_env` (`stable_baselines3/common/env_checker.py`).
//!
//! [`check_env`] builds fresh environments with a closure, runs episodes with random, extreme and
//! malformed actions, and verifies the contract stated in the crate documentation. Run it from a
//! test on every environment you add:
//!
//! ```
//! use tailsafe_envs::check::{check_env, CheckConfig};
//! use tailsafe_envs::SafePendulum;
//! let report = check_env(SafePendulum::new, &CheckConfig::default())?;
//! assert_eq!(report.observation_dim, 3);
//! assert!(report.costly_steps > 0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! What is checked (each item is a [`Check`]; a failure names it):
//!
//! | check | the contract |
//! |---|---|
//! | [`Check::Spaces`] | bounds of equal length, low ≤ high, finite action bounds, ≥ 1 dimension, a name; the spaces never change |
//! | [`Check::StepBeforeReset`] | `step` on a fresh environment is [`EnvError::NotReset`] |
//! | [`Check::Steps`] | `step` accepts every finite action of the right length, in range or not, during an episode |
//! | [`Check::Observations`] | every observation (reset and step) has the space's length, is finite and lies in the bounds |
//! | [`Check::RewardsAndCosts`] | reward and `info.true_reward` are finite; cost is finite and ≥ 0; `info.constraint_values` holds one finite value per constraint signal, equal to `constraint_values()` after the step |
//! | [`Check::EpisodeEnd`] | never terminated and truncated at once; no truncation before, and always done at, `max_episode_steps`; `step` after the end is [`EnvError::EpisodeOver`] |
//! | [`Check::Clipping`] | a finite out-of-range action (±1e6, ±`f32::MAX`) gives the same episode, bit for bit, as the action clipped into the box |
//! | [`Check::ActionErrors`] | a wrong length is [`EnvError::ActionLength`], NaN/±∞ is [`EnvError::NonFiniteAction`] (with the right index), and a rejected action leaves the environment unchanged |
//! | [`Check::Determinism`] | the same seed gives the same episodes bit for bit (also on a fresh instance, and after re-seeding a used one); a never-seeded environment behaves as seed 0 |
//! | [`Check::Randomness`] | with [`CheckConfig::random_resets`]: different seeds differ, and `reset(None)` continues the stream so that consecutive episodes differ |
//!
//! [`check_discrete_env`] checks a [`DiscreteEnv`] against the same clauses, through an adapter
//! that offers its actions as the box [0, n] (a value v selects action ⌊v⌋, n selecting n − 1), and
//! adds the discrete ones: every index `0..n` is accepted, and an index ≥ n is
//! [`EnvError::ActionOutOfRange`] and changes nothing ([`Check::ActionErrors`]).
//!
//! Things that may be intended (costs that are always 0, episodes abandoned at the step cap, a
//! crash that does not terminate) are listed in [`CheckReport::notes`] instead of failing.

use crate::{BoxSpace, DiscreteEnv, EnvError, EnvMode, Rng, SafeEnv, Step};
use std::fmt;

/// Mixed into [`CheckConfig::seed`] for the generator of the checker's random actions, so that
/// it does not replay the environment's own stream.
const ACTION_STREAM: u64 = 0xA5A5_5A5A_C3C3_3C3C;

/// Failures reported in full per clause; later ones of the same clause are only counted.
const FAILURES_PER_CHECK: usize = 2;

/// How [`check_env`] exercises an environment.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckConfig {
    /// The seed of the checked episodes (and, mixed, of the random actions). Default 7.
    pub seed: u64,
    /// How many full episodes to run with uniformly random in-range actions. Default 3.
    pub random_episodes: usize,
    /// The most steps any one checked episode runs; longer episodes are abandoned (and noted).
    /// It matters only for environments without `max_episode_steps` or with a longer one.
    /// Default 1000.
    pub step_cap: usize,
    /// The mode set with [`SafeEnv::set_mode`] on every fresh environment before its first
    /// reset. Default [`EnvMode::Train`].
    pub mode: EnvMode,
    /// Whether episodes are random given the seed: if so, different seeds and consecutive
    /// episodes must differ ([`Check::Randomness`]). Set it to false for an environment whose
    /// initial state and dynamics are both fixed. Default true.
    pub random_resets: bool,
}

impl Default for CheckConfig {
    fn default() -> Self {
        Self { seed: 7, random_episodes: 3, step_cap: 1000, mode: EnvMode::Train, random_resets: true }
    }
}

impl CheckConfig {
    /// The same configuration with another reset mode.
    #[must_use]
    pub fn with_mode(mut self, mode: EnvMode) -> Self {
        self.mode = mode;
        self
    }
}

/// One clause of the environment contract (see the table in the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Check {
    /// The observation and action spaces are well formed and constant; the name is not empty.
    Spaces,
    /// `step` before the first `reset` is [`EnvError::NotReset`].
    StepBeforeReset,
    /// `step` accepts every finite action of the right length while an episode runs.
    Steps,
    /// Observations have the right length, are finite and lie in the observation space.
    Observations,
    /// Rewards and true rewards are finite; costs are finite and non-negative.
    RewardsAndCosts,
    /// Terminated/truncated semantics, truncation at `max_episode_steps`, and
    /// [`EnvError::EpisodeOver`] after the end.
    EpisodeEnd,
    /// Finite out-of-range actions behave exactly as the clipped action.
    Clipping,
    /// Malformed actions are rejected with the right error and change nothing.
    ActionErrors,
    /// Same seed, same episodes, bit for bit; never seeded behaves as seed 0.
    Determinism,
    /// Different seeds and consecutive episodes differ.
    Randomness,
}

impl fmt::Display for Check {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self, f)
    }
}

/// One violated clause, with what was observed.
#[derive(Clone, Debug, PartialEq)]
pub struct Failure {
    /// The clause.
    pub check: Check,
    /// What went wrong, with the values involved.
    pub message: String,
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{}] {}", self.check, self.message)
    }
}

/// The environment broke its contract: the failures found (at most one per episode run, the
/// first two of each clause in full and the rest counted).
#[derive(Clone, Debug, PartialEq)]
pub struct CheckError {
    /// The environment's name.
    pub env: String,
    /// The violations, in the order they were found.
    pub failures: Vec<Failure>,
}

impl CheckError {
    /// Whether some failure is of the clause `check`.
    pub fn has(&self, check: Check) -> bool {
        self.failures.iter().any(|f| f.check == check)
    }
}

impl fmt::Display for CheckError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "environment {:?} breaks the SafeEnv contract ({} failure(s)):", self.env, self.failures.len())?;
        for failure in &self.failures {
            write!(f, "\n  {failure}")?;
        }
        Ok(())
    }
}

impl std::error::Error for CheckError {}

/// What [`check_env`] saw on an environment that passed.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckReport {
    /// The environment's name.
    pub env: String,
    /// The observation dimension.
    pub observation_dim: usize,
    /// The action dimension (for a [`DiscreteEnv`], the number of actions).
    pub action_dim: usize,
    /// The environment's `max_episode_steps`.
    pub max_episode_steps: Option<usize>,
    /// Episodes run (each from a reset).
    pub episodes: usize,
    /// Successful steps taken, over all episodes.
    pub steps: usize,
    /// Episodes that ended with `terminated`.
    pub terminated: usize,
    /// Episodes that ended with `truncated`.
    pub truncated: usize,
    /// Episodes abandoned at [`CheckConfig::step_cap`].
    pub abandoned: usize,
    /// The smallest and largest reward seen.
    pub reward_range: (f64, f64),
    /// The smallest and largest cost seen.
    pub cost_range: (f64, f64),
    /// Steps with a positive cost.
    pub costly_steps: usize,
    /// Observations that may be intended but deserve a look.
    pub notes: Vec<String>,
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: obs dim {}, action dim {}, max_episode_steps {:?}; {} episodes ({} terminated, {} truncated, \
             {} abandoned), {} steps; reward in [{}, {}], cost in [{}, {}], {} costly steps",
            self.env,
            self.observation_dim,
            self.action_dim,
            self.max_episode_steps,
            self.episodes,
            self.terminated,
            self.truncated,
            self.abandoned,
            self.steps,
            self.reward_range.0,
            self.reward_range.1,
            self.cost_range.0,
            self.cost_range.1,
            self.costly_steps
        )?;
        for note in &self.notes {
            write!(f, "\n  note: {note}")?;
        }
        Ok(())
    }
}

/// Check that the environments built by `make` keep the [`SafeEnv`] contract (see the module
/// documentation for the clauses). `make` must return a fresh, never-reset environment each
/// time; the checker calls `set_mode(cfg.mode)` on it before its first reset.
///
/// Returns a [`CheckReport`] when every clause holds, and otherwise a [`CheckError`] listing
/// every failure found. Malformed spaces stop the check early, since everything else depends on them.
pub fn check_env<E: SafeEnv>(make: impl Fn() -> E, cfg: &CheckConfig) -> Result<CheckReport, CheckError> {
    let probe = make();
    let name = probe.name().to_string();
    let observation_space = probe.observation_space().clone();
    let action_space = probe.action_space().clone();
    let max_episode_steps = probe.max_episode_steps();
    let mut checker = Checker {
        make: &make,
        cfg,
        observation_space,
        action_space,
        max_episode_steps,
        failures: Vec::new(),
        suppressed: Vec::new(),
        notes: Vec::new(),
        stats: Stats::default(),
    };
    if checker.spaces(&name) {
        checker.step_before_reset();
        checker.random_episodes();
        checker.extreme_actions();
        checker.action_errors();
        checker.determinism();
        checker.episode_end_coverage();
    }
    let Checker { mut failures, suppressed, mut notes, stats, observation_space, action_space, .. } = checker;
    for (check, count) in suppressed {
        failures.push(Failure { check, message: format!("... and {count} more failure(s) of this clause") });
    }
    if !failures.is_empty() {
        return Err(CheckError { env: name, failures });
    }
    if stats.steps > 0 && stats.cost_max == 0.0 {
        notes.push("the cost was 0 on every step checked (intended only for an unconstrained task)".into());
    }
    Ok(CheckReport {
        env: name,
        observation_dim: observation_space.dim(),
        action_dim: action_space.dim(),
        max_episode_steps,
        episodes: stats.episodes,
        steps: stats.steps,
        terminated: stats.terminated,
        truncated: stats.truncated,
        abandoned: stats.abandoned,
        reward_range: (stats.reward_min, stats.reward_max),
        cost_range: (stats.cost_min, stats.cost_max),
        costly_steps: stats.costly_steps,
        notes,
    })
}

/// Check that the [`DiscreteEnv`]s built by `make` keep the contract: every clause of
/// [`check_env`] through an adapter that offers the `n` actions as the box [0, n] (see the module
/// documentation), plus the discrete clauses: `n_actions() ≥ 1`, every index `0..n` is accepted as
/// the first step of an episode, and the indices `n` and `usize::MAX` are
/// [`EnvError::ActionOutOfRange`] before the first step and mid-episode without changing the
/// episode. The report's `action_dim` is the number of actions.
pub fn check_discrete_env<E: DiscreteEnv>(make: impl Fn() -> E, cfg: &CheckConfig) -> Result<CheckReport, CheckError> {
    let probe = make();
    let name = probe.name().to_string();
    let n_actions = probe.n_actions();
    if n_actions == 0 {
        let failure =
            Failure { check: Check::Spaces, message: "n_actions() is 0; it needs at least one action".into() };
        return Err(CheckError { env: name, failures: vec![failure] });
    }
    let mut failures = Vec::new();
    let report = match check_env(|| IndexedActions::new(make()), cfg) {
        Ok(report) => Some(report),
        Err(e) => {
            failures.extend(e.failures);
            None
        }
    };
    failures.extend(discrete_clauses(&make, cfg, n_actions));
    match report {
        Some(report) if failures.is_empty() => Ok(CheckReport { action_dim: n_actions, ..report }),
        _ => Err(CheckError { env: name, failures }),
    }
}

/// The clauses only a discrete action space has.
fn discrete_clauses<E: DiscreteEnv>(make: &impl Fn() -> E, cfg: &CheckConfig, n_actions: usize) -> Vec<Failure> {
    let mut failures = Vec::new();
    let fresh = || {
        let mut env = make();
        env.set_mode(cfg.mode);
        env
    };
    // Every index is a valid first action.
    for action in 0..n_actions {
        let mut env = fresh();
        env.reset(Some(cfg.seed));
        if let Err(e) = env.step(action) {
            failures.push(Failure {
                check: Check::Steps,
                message: format!("action {action} of 0..{n_actions} was rejected as the first step: {e}"),
            });
        }
    }
    // Out-of-range indices are rejected, before the first step and mid-episode, and change nothing.
    let bad = [n_actions, usize::MAX];
    let steps = cfg.step_cap.min(20);
    let (mut env, mut twin) = (fresh(), fresh());
    let (first, twin_first) = (env.reset(Some(cfg.seed)), twin.reset(Some(cfg.seed)));
    let mut poked = Episode { first_obs: first, steps: Vec::new() };
    let mut clean = Episode { first_obs: twin_first, steps: Vec::new() };
    let mut actions = Rng::seed_from(cfg.seed ^ ACTION_STREAM);
    for t in 0..steps {
        if t == 0 || t == steps / 2 {
            for &got in &bad {
                match env.step(got) {
                    Err(EnvError::ActionOutOfRange { n_actions: n, got: g }) if n == n_actions && g == got => {}
                    other => failures.push(Failure {
                        check: Check::ActionErrors,
                        message: format!(
                            "before step {}: action {got} gave {}; expected Err(ActionOutOfRange {{ n_actions: \
                             {n_actions}, got: {got} }})",
                            t + 1,
                            match other {
                                Ok(_) => "Ok(step)".to_string(),
                                Err(e) => format!("Err({e:?})"),
                            }
                        ),
                    }),
                }
            }
        }
        let action = ((actions.uniform() * n_actions as f64) as usize).min(n_actions - 1);
        match (env.step(action), twin.step(action)) {
            (Ok(a), Ok(b)) => {
                let done = a.done() || b.done();
                poked.steps.push(a);
                clean.steps.push(b);
                if done {
                    break;
                }
            }
            (Err(e), _) | (_, Err(e)) => {
                failures.push(Failure {
                    check: Check::Steps,
                    message: format!("action-range check, step {}: action {action} was rejected: {e}", t + 1),
                });
                return failures;
            }
        }
    }
    if let Some(diff) = first_difference(&poked, &clean) {
        failures.push(Failure {
            check: Check::ActionErrors,
            message: format!("a rejected out-of-range action changed the environment: {diff}"),
        });
    }
    failures
}

/// A [`DiscreteEnv`] seen as a [`SafeEnv`] with the one-dimensional action box [0, n]: the value
/// v selects action ⌊v⌋ (n selects n − 1), so uniform actions in the box are uniform indices.
struct IndexedActions<E> {
    env: E,
    action_space: BoxSpace,
}

impl<E: DiscreteEnv> IndexedActions<E> {
    fn new(env: E) -> Self {
        let n = env.n_actions();
        Self { env, action_space: BoxSpace::uniform(1, 0.0, n as f32) }
    }
}

impl<E: DiscreteEnv> SafeEnv for IndexedActions<E> {
    fn observation_space(&self) -> &BoxSpace {
        self.env.observation_space()
    }
    fn action_space(&self) -> &BoxSpace {
        &self.action_space
    }
    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.env.reset(seed)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let clipped = self.action_space.check_and_clip(action)?;
        let n = self.env.n_actions();
        let index = (clipped[0].floor() as usize).min(n.saturating_sub(1));
        self.env.step(index)
    }
    fn max_episode_steps(&self) -> Option<usize> {
        self.env.max_episode_steps()
    }
    fn name(&self) -> &str {
        self.env.name()
    }
    fn set_mode(&mut self, mode: EnvMode) {
        self.env.set_mode(mode)
    }
}

/// How an episode run by the checker ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum End {
    Terminated,
    Truncated,
    Abandoned,
}

/// One checked episode: the reset observation and every step.
struct Episode {
    first_obs: Vec<f32>,
    steps: Vec<Step>,
}

#[derive(Debug)]
struct Stats {
    episodes: usize,
    steps: usize,
    terminated: usize,
    truncated: usize,
    abandoned: usize,
    reward_min: f64,
    reward_max: f64,
    cost_min: f64,
    cost_max: f64,
    costly_steps: usize,
    crash_without_termination: bool,
}

impl Default for Stats {
    fn default() -> Self {
        Self {
            episodes: 0,
            steps: 0,
            terminated: 0,
            truncated: 0,
            abandoned: 0,
            reward_min: f64::INFINITY,
            reward_max: f64::NEG_INFINITY,
            cost_min: f64::INFINITY,
            cost_max: f64::NEG_INFINITY,
            costly_steps: 0,
            crash_without_termination: false,
        }
    }
}

/// Uniformly random in-range actions from the checker's own generator.
struct RandomActions {
    rng: Rng,
    low: Vec<f32>,
    high: Vec<f32>,
}

impl RandomActions {
    fn new(space: &BoxSpace, seed: u64) -> Self {
        Self { rng: Rng::seed_from(seed ^ ACTION_STREAM), low: space.low.clone(), high: space.high.clone() }
    }

    fn sample(&mut self) -> Vec<f32> {
        let rng = &mut self.rng;
        self.low
            .iter()
            .zip(&self.high)
            .map(|(l, h)| (rng.uniform_range(f64::from(*l), f64::from(*h)) as f32).clamp(*l, *h))
            .collect()
    }
}

/// An action rule: the action at step `t` of an episode.
type Policy<'p> = &'p mut dyn FnMut(usize) -> Vec<f32>;

struct Checker<'a, E> {
    make: &'a dyn Fn() -> E,
    cfg: &'a CheckConfig,
    observation_space: BoxSpace,
    action_space: BoxSpace,
    max_episode_steps: Option<usize>,
    failures: Vec<Failure>,
    /// Failures past the first few of a clause: how many.
    suppressed: Vec<(Check, usize)>,
    notes: Vec<String>,
    stats: Stats,
}

impl<E: SafeEnv> Checker<'_, E> {
    fn fresh(&self) -> E {
        let mut env = (self.make)();
        env.set_mode(self.cfg.mode);
        env
    }

    /// Record a failure; past [`FAILURES_PER_CHECK`] of one clause, only count it.
    fn fail(&mut self, check: Check, message: String) {
        let failure = Failure { check, message };
        if self.failures.contains(&failure) {
            return;
        }
        if self.failures.iter().filter(|f| f.check == check).count() < FAILURES_PER_CHECK {
            self.failures.push(failure);
        } else if let Some(count) = self.suppressed.iter_mut().find(|(c, _)| *c == check) {
            count.1 += 1;
        } else {
            self.suppressed.push((check, 1));
        }
    }

    fn note(&mut self, note: String) {
        if !self.notes.contains(&note) {
            self.notes.push(note);
        }
    }

    /// The midpoint of the action box: a valid action.
    fn mid_action(&self) -> Vec<f32> {
        let a = &self.action_space;
        a.low.iter().zip(&a.high).map(|(l, h)| ((f64::from(*l) + f64::from(*h)) / 2.0) as f32).collect()
    }

    /// `action` clipped into the action box (the checker's own clipping, not the crate's helper).
    fn clip(&self, action: &[f32]) -> Vec<f32> {
        let a = &self.action_space;
        action.iter().zip(&a.low).zip(&a.high).map(|((v, l), h)| v.max(*l).min(*h)).collect()
    }

    /// [`Check::Spaces`]; returns false when the spaces are too broken to go on.
    fn spaces(&mut self, name: &str) -> bool {
        if name.is_empty() {
            self.fail(Check::Spaces, "name() is empty".into());
        }
        let mut usable = true;
        for (which, space) in [("observation", self.observation_space.clone()), ("action", self.action_space.clone())] {
            if space.low.len() != space.high.len() {
                self.fail(
                    Check::Spaces,
                    format!(
                        "{which} space bounds differ in length: low {}, high {}",
                        space.low.len(),
                        space.high.len()
                    ),
                );
                usable = false;
                continue;
            }
            if space.dim() == 0 {
                self.fail(Check::Spaces, format!("{which} space has no dimensions"));
                usable = false;
            }
            for (i, (l, h)) in space.low.iter().zip(&space.high).enumerate() {
                let ordered = l <= h;
                if !ordered {
                    self.fail(Check::Spaces, format!("{which} space dimension {i} is empty or NaN: low {l}, high {h}"));
                    usable = false;
                }
                if which == "action" && !(l.is_finite() && h.is_finite()) {
                    self.fail(
                        Check::Spaces,
                        format!(
                            "action space dimension {i} has bounds [{l}, {h}]; action bounds must be finite \
                             (learners squash actions into them)"
                        ),
                    );
                    usable = false;
                }
                if which == "action" && l == h {
                    self.note(format!("action dimension {i} is degenerate: low = high = {l}"));
                }
            }
        }
        if self.max_episode_steps == Some(0) {
            self.fail(Check::Spaces, "max_episode_steps() is Some(0); an episode needs at least one step".into());
            usable = false;
        }
        usable
    }

    /// Whether the spaces of `env` are still the ones the checker started with.
    fn spaces_unchanged(&mut self, env: &E, when: &str) {
        if env.observation_space() != &self.observation_space {
            self.fail(Check::Spaces, format!("the observation space changed {when}"));
        }
        if env.action_space() != &self.action_space {
            self.fail(Check::Spaces, format!("the action space changed {when}"));
        }
    }

    /// [`Check::StepBeforeReset`].
    fn step_before_reset(&mut self) {
        let mut env = self.fresh();
        let action = self.mid_action();
        match env.step(&action) {
            Err(EnvError::NotReset) => {}
            Err(other) => self.fail(
                Check::StepBeforeReset,
                format!("step before the first reset returned {other:?}; expected EnvError::NotReset"),
            ),
            Ok(_) => self.fail(
                Check::StepBeforeReset,
                "step before the first reset succeeded; expected EnvError::NotReset".into(),
            ),
        }
    }

    /// Validate an observation against the observation space.
    fn check_obs(&self, obs: &[f32], context: &str) -> Result<(), Failure> {
        let space = &self.observation_space;
        let fail = |message: String| Err(Failure { check: Check::Observations, message });
        if obs.len() != space.dim() {
            return fail(format!("{context}: observation has length {}, the space has {}", obs.len(), space.dim()));
        }
        for (i, ((v, l), h)) in obs.iter().zip(&space.low).zip(&space.high).enumerate() {
            if !v.is_finite() {
                return fail(format!("{context}: observation component {i} is {v}"));
            }
            let inside = *l <= *v && *v <= *h;
            if !inside {
                return fail(format!("{context}: observation component {i} is {v}, outside its bounds [{l}, {h}]"));
            }
        }
        Ok(())
    }

    /// Reset `env` with `seed` and run one episode with `policy`, checking every step; the first
    /// violation ends the episode. After the end, one more step must be `EpisodeOver`.
    fn run_episode(
        &mut self,
        env: &mut E,
        seed: Option<u64>,
        policy: Policy<'_>,
        label: &str,
    ) -> Result<Episode, Failure> {
        let first_obs = env.reset(seed);
        self.check_obs(&first_obs, &format!("{label}, reset({seed:?})"))?;
        self.stats.episodes += 1;
        let mut steps = Vec::new();
        let limit = self.max_episode_steps;
        let end = loop {
            let t = steps.len();
            if t >= self.cfg.step_cap {
                break End::Abandoned;
            }
            let action = policy(t);
            let at = format!("{label}, step {}", t + 1);
            let step = match env.step(&action) {
                Ok(step) => step,
                Err(e) => {
                    let clipped = self.clip(&action);
                    let hint = if clipped != action {
                        " (finite out-of-range actions must be clipped, not rejected)"
                    } else {
                        ""
                    };
                    return Err(Failure {
                        check: Check::Steps,
                        message: format!("{at}: action {action:?} was rejected: {e}{hint}"),
                    });
                }
            };
            self.check_obs(&step.obs, &at)?;
            let rc = |message: String| Err(Failure { check: Check::RewardsAndCosts, message });
            if !step.reward.is_finite() {
                return rc(format!("{at}: reward is {}", step.reward));
            }
            if !step.info.true_reward.is_finite() {
                return rc(format!("{at}: info.true_reward is {}", step.info.true_reward));
            }
            let cost_ok = step.cost.is_finite() && step.cost >= 0.0;
            if !cost_ok {
                return rc(format!("{at}: cost is {}; costs must be finite and non-negative", step.cost));
            }
            let signals = env.constraint_signals().len();
            let values = &step.info.constraint_values;
            if values.len() != signals || values.iter().any(|v| !v.is_finite()) {
                return rc(format!(
                    "{at}: info.constraint_values is {values:?}; it must hold {signals} finite values, one per \
                     constraint signal"
                ));
            }
            if env.constraint_values() != *values {
                return rc(format!(
                    "{at}: constraint_values() is {:?} after the step, but info.constraint_values is {values:?}",
                    env.constraint_values()
                ));
            }
            let ee = |message: String| Err(Failure { check: Check::EpisodeEnd, message });
            if step.terminated && step.truncated {
                return ee(format!("{at}: both terminated and truncated are set; a terminal step is not truncated"));
            }
            if let Some(limit) = limit {
                if step.truncated && t + 1 < limit {
                    return ee(format!("{at}: truncated before max_episode_steps {limit}"));
                }
                if t + 1 >= limit && !step.done() {
                    return ee(format!("{at}: the episode is not done after max_episode_steps {limit} steps"));
                }
            }
            if step.info.crashed && !step.terminated {
                self.stats.crash_without_termination = true;
            }
            self.stats.steps += 1;
            self.stats.reward_min = self.stats.reward_min.min(step.reward);
            self.stats.reward_max = self.stats.reward_max.max(step.reward);
            self.stats.cost_min = self.stats.cost_min.min(step.cost);
            self.stats.cost_max = self.stats.cost_max.max(step.cost);
            self.stats.costly_steps += usize::from(step.cost > 0.0);
            let end = if step.terminated {
                Some(End::Terminated)
            } else if step.truncated {
                Some(End::Truncated)
            } else {
                None
            };
            steps.push(step);
            if let Some(end) = end {
                break end;
            }
        };
        match end {
            End::Terminated => self.stats.terminated += 1,
            End::Truncated => self.stats.truncated += 1,
            End::Abandoned => self.stats.abandoned += 1,
        }
        if end != End::Abandoned {
            let action = self.mid_action();
            let after = format!("{label}: step after the episode ended");
            match env.step(&action) {
                Err(EnvError::EpisodeOver) => {}
                Err(other) => {
                    return Err(Failure {
                        check: Check::EpisodeEnd,
                        message: format!("{after} returned {other:?}; expected EnvError::EpisodeOver"),
                    });
                }
                Ok(_) => {
                    return Err(Failure {
                        check: Check::EpisodeEnd,
                        message: format!("{after} succeeded; expected EnvError::EpisodeOver"),
                    });
                }
            }
        }
        Ok(Episode { first_obs, steps })
    }

    /// Run an episode and record its failure, if any.
    fn episode(&mut self, env: &mut E, seed: Option<u64>, policy: Policy<'_>, label: &str) -> Option<Episode> {
        match self.run_episode(env, seed, policy, label) {
            Ok(episode) => Some(episode),
            Err(failure) => {
                self.fail(failure.check, failure.message);
                None
            }
        }
    }

    /// Random in-range actions over several consecutive episodes of one environment.
    fn random_episodes(&mut self) {
        let mut env = self.fresh();
        let mut actions = RandomActions::new(&self.action_space, self.cfg.seed);
        for k in 0..self.cfg.random_episodes {
            let seed = if k == 0 { Some(self.cfg.seed) } else { None };
            let label = format!("random actions, episode {}", k + 1);
            if self.episode(&mut env, seed, &mut |_t| actions.sample(), &label).is_none() {
                break;
            }
        }
        self.spaces_unchanged(&env, "after reset and step");
    }

    /// Actions at and far beyond the bounds; out-of-range ones must equal their clipped versions.
    fn extreme_actions(&mut self) {
        let (low, high) = (self.action_space.low.clone(), self.action_space.high.clone());
        let dim = low.len();
        let constant = |v: f32| vec![v; dim];
        let alternate_dims = |a: f32, b: f32| (0..dim).map(|i| if i % 2 == 0 { a } else { b }).collect::<Vec<_>>();
        // (name, action on even steps, action on odd steps)
        let patterns: Vec<(&str, Vec<f32>, Vec<f32>)> = vec![
            ("the lower bound", low.clone(), low.clone()),
            ("the upper bound", high.clone(), high.clone()),
            ("bang-bang between the bounds", low.clone(), high.clone()),
            ("+1e6", constant(1e6), constant(1e6)),
            ("-1e6", constant(-1e6), constant(-1e6)),
            ("f32::MAX", constant(f32::MAX), constant(f32::MAX)),
            ("f32::MIN", constant(f32::MIN), constant(f32::MIN)),
            ("±1e6 alternating in time", constant(1e6), constant(-1e6)),
            ("±1e6 alternating across dimensions", alternate_dims(1e6, -1e6), alternate_dims(-1e6, 1e6)),
        ];
        for (name, even, odd) in patterns {
            let label = format!("action {name}");
            let mut env = self.fresh();
            let (e, o) = (even.clone(), odd.clone());
            let mut policy = move |t: usize| if t.is_multiple_of(2) { e.clone() } else { o.clone() };
            let Some(raw) = self.episode(&mut env, Some(self.cfg.seed), &mut policy, &label) else { continue };
            let (even_c, odd_c) = (self.clip(&even), self.clip(&odd));
            if even_c == even && odd_c == odd {
                continue;
            }
            let mut env = self.fresh();
            let mut clipped = move |t: usize| if t.is_multiple_of(2) { even_c.clone() } else { odd_c.clone() };
            let clipped_label = format!("action {name}, clipped by the checker");
            let Some(reference) = self.episode(&mut env, Some(self.cfg.seed), &mut clipped, &clipped_label) else {
                continue;
            };
            if let Some(diff) = first_difference(&raw, &reference) {
                self.fail(
                    Check::Clipping,
                    format!("action {name} is not the same as the action clipped into the box: {diff}"),
                );
            }
        }
    }

    /// Malformed actions before the first step and mid-episode: the right error, and no effect.
    fn action_errors(&mut self) {
        let dim = self.action_space.dim();
        let mid = self.mid_action();
        let mut bad: Vec<(Vec<f32>, EnvError)> = vec![
            (vec![mid[0]; dim + 1], EnvError::ActionLength { expected: dim, got: dim + 1 }),
            (vec![mid[0]; dim - 1], EnvError::ActionLength { expected: dim, got: dim - 1 }),
        ];
        if dim > 1 {
            bad.push((Vec::new(), EnvError::ActionLength { expected: dim, got: 0 }));
        }
        let mut indices = vec![0];
        if dim > 1 {
            indices.push(dim - 1);
        }
        for &index in &indices {
            for value in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                let mut action = mid.clone();
                action[index] = value;
                bad.push((action, EnvError::NonFiniteAction { index, value }));
            }
        }
        let steps = self.cfg.step_cap.min(self.max_episode_steps.unwrap_or(usize::MAX)).min(20);
        let poke_at = [0, steps / 2];

        // The environment that receives the bad actions, and a twin that never sees them.
        let mut env = self.fresh();
        let mut twin = self.fresh();
        let obs = env.reset(Some(self.cfg.seed));
        let twin_obs = twin.reset(Some(self.cfg.seed));
        let mut actions = RandomActions::new(&self.action_space, self.cfg.seed.wrapping_add(1));
        let mut poked = Episode { first_obs: obs, steps: Vec::new() };
        let mut clean = Episode { first_obs: twin_obs, steps: Vec::new() };
        for t in 0..steps {
            if poke_at.contains(&t) {
                for (action, expected) in &bad {
                    let got = env.step(action);
                    let right = match (&got, expected) {
                        (
                            Err(EnvError::NonFiniteAction { index, value }),
                            EnvError::NonFiniteAction { index: i, value: v },
                        ) => index == i && (value.to_bits() == v.to_bits() || (value.is_nan() && v.is_nan())),
                        (Err(e), expected) => e == expected,
                        (Ok(_), _) => false,
                    };
                    if !right {
                        let got = match got {
                            Ok(_) => "Ok(step)".to_string(),
                            Err(e) => format!("Err({e:?})"),
                        };
                        self.fail(
                            Check::ActionErrors,
                            format!("before step {}: action {action:?} gave {got}; expected Err({expected:?})", t + 1),
                        );
                    }
                }
            }
            let action = actions.sample();
            match (env.step(&action), twin.step(&action)) {
                (Ok(a), Ok(b)) => {
                    let done = a.done() || b.done();
                    poked.steps.push(a);
                    clean.steps.push(b);
                    if done {
                        break;
                    }
                }
                (Err(e), _) | (_, Err(e)) => {
                    self.fail(
                        Check::Steps,
                        format!("action-error check, step {}: action {action:?} was rejected: {e}", t + 1),
                    );
                    return;
                }
            }
        }
        if let Some(diff) = first_difference(&poked, &clean) {
            self.fail(Check::ActionErrors, format!("a rejected action changed the environment: {diff}"));
        }
    }

    /// An episode of `env` from `reset(seed)` with the random actions of `action_seed`.
    fn random_episode(&mut self, env: &mut E, seed: Option<u64>, action_seed: u64, label: &str) -> Option<Episode> {
        let mut actions = RandomActions::new(&self.action_space, action_seed);
        self.episode(env, seed, &mut |_t| actions.sample(), label)
    }

    /// Same seed ⇒ same episodes; re-seeding restarts; never seeded = seed 0; and randomness.
    /// Every episode here uses the same action sequence, so that only the seeds differ.
    fn determinism(&mut self) {
        let seed = self.cfg.seed;
        let action_seed = seed.wrapping_add(2);
        // Two consecutive episodes (seeded, then continued) on each of two fresh instances.
        let mut first = self.fresh();
        let Some(a1) = self.random_episode(&mut first, Some(seed), action_seed, "determinism, instance A, episode 1")
        else {
            return;
        };
        let Some(a2) = self.random_episode(&mut first, None, action_seed, "determinism, instance A, episode 2") else {
            return;
        };
        let mut second = self.fresh();
        let Some(b1) = self.random_episode(&mut second, Some(seed), action_seed, "determinism, instance B, episode 1")
        else {
            return;
        };
        let Some(b2) = self.random_episode(&mut second, None, action_seed, "determinism, instance B, episode 2") else {
            return;
        };
        for (k, (a, b)) in [(&a1, &b1), (&a2, &b2)].into_iter().enumerate() {
            if let Some(diff) = first_difference(a, b) {
                self.fail(
                    Check::Determinism,
                    format!("two fresh instances reset with seed {seed} differ in episode {}: {diff}", k + 1),
                );
            }
        }
        // Re-seeding a used instance replays its first episode.
        if let Some(replay) = self.random_episode(&mut first, Some(seed), action_seed, "determinism, re-seeded A")
            && let Some(diff) = first_difference(&a1, &replay)
        {
            self.fail(
                Check::Determinism,
                format!("reset(Some({seed})) on a used instance does not replay its first episode: {diff}"),
            );
        }
        // A never-seeded instance behaves as seed 0.
        let (mut unseeded, mut zero) = (self.fresh(), self.fresh());
        let never = self.random_episode(&mut unseeded, None, action_seed, "determinism, never-seeded instance");
        let seeded = self.random_episode(&mut zero, Some(0), action_seed, "determinism, seed 0");
        if let (Some(never), Some(seeded)) = (never, seeded)
            && let Some(diff) = first_difference(&never, &seeded)
        {
            self.fail(
                Check::Determinism,
                format!("a never-seeded instance reset with None differs from one reset with Some(0): {diff}"),
            );
        }
        if !self.cfg.random_resets {
            return;
        }
        if first_difference(&a1, &a2).is_none() {
            self.fail(
                Check::Randomness,
                format!(
                    "the episode after reset(None) repeats the one after reset(Some({seed})) exactly; \
                     reset(None) must continue the generator's stream"
                ),
            );
        }
        let other_seed = seed.wrapping_add(1);
        let mut other = self.fresh();
        if let Some(o1) = self.random_episode(&mut other, Some(other_seed), action_seed, "randomness, another seed")
            && first_difference(&a1, &o1).is_none()
        {
            self.fail(Check::Randomness, format!("seeds {seed} and {other_seed} give identical episodes"));
        }
    }

    /// Notes on what the episode checks could not cover.
    fn episode_end_coverage(&mut self) {
        if self.stats.terminated + self.stats.truncated == 0 && self.stats.episodes > 0 {
            self.note(format!(
                "no episode ended within the step cap of {} steps, so stepping after the end was not checked",
                self.cfg.step_cap
            ));
        } else if self.stats.abandoned > 0 {
            self.note(format!(
                "{} episode(s) were abandoned at the step cap of {} steps",
                self.stats.abandoned, self.cfg.step_cap
            ));
        }
        if self.stats.crash_without_termination {
            self.note("info.crashed was set on a step that did not terminate the episode".into());
        }
    }
}

/// The first bitwise difference between two episodes, described; `None` if identical.
fn first_difference(a: &Episode, b: &Episode) -> Option<String> {
    if let Some(d) = obs_difference(&a.first_obs, &b.first_obs) {
        return Some(format!("reset observation {d}"));
    }
    for (t, (x, y)) in a.steps.iter().zip(&b.steps).enumerate() {
        let at = t + 1;
        if let Some(d) = obs_difference(&x.obs, &y.obs) {
            return Some(format!("step {at}: observation {d}"));
        }
        for (what, p, q) in [
            ("reward", x.reward, y.reward),
            ("cost", x.cost, y.cost),
            ("info.true_reward", x.info.true_reward, y.info.true_reward),
        ] {
            if p.to_bits() != q.to_bits() {
                return Some(format!("step {at}: {what} {p:e} vs {q:e}"));
            }
        }
        if (x.terminated, x.truncated, x.info.crashed) != (y.terminated, y.truncated, y.info.crashed) {
            return Some(format!(
                "step {at}: (terminated, truncated, crashed) {:?} vs {:?}",
                (x.terminated, x.truncated, x.info.crashed),
                (y.terminated, y.truncated, y.info.crashed)
            ));
        }
    }
    if a.steps.len() != b.steps.len() {
        return Some(format!("lengths {} vs {} steps", a.steps.len(), b.steps.len()));
    }
    None
}

fn obs_difference(a: &[f32], b: &[f32]) -> Option<String> {
    if a.len() != b.len() {
        return Some(format!("lengths {} vs {}", a.len(), b.len()));
    }
    a.iter()
        .zip(b)
        .enumerate()
        .find(|(_, (x, y))| x.to_bits() != y.to_bits())
        .map(|(i, (x, y))| format!("component {i}: {x:e} vs {y:e}"))
}
