//! The environment contract (`tailsafe_envs::check`) on every environment of the crate, and the
//! checker itself on deliberately broken environments (so that a passing check means something).

#[cfg(feature = "drone")]
use tailsafe_envs::Drone;
use tailsafe_envs::check::{Check, CheckConfig, CheckReport, check_env};
use tailsafe_envs::{
    BoxSpace, EnvError, EnvMode, Pendulum, SafeEnv, SafePendulum, Saute, SauteConfig, Step, StepInfo, TimeLimit,
};

fn passes<E: SafeEnv>(make: impl Fn() -> E, cfg: &CheckConfig) -> CheckReport {
    match check_env(make, cfg) {
        Ok(report) => {
            println!("{report}");
            report
        }
        Err(e) => panic!("{e}"),
    }
}

fn train() -> CheckConfig {
    CheckConfig::default()
}

fn test_mode() -> CheckConfig {
    CheckConfig::default().with_mode(EnvMode::Test)
}

// ---------------------------------------------------------------------------------------------
// Every environment: Pendulum, SafePendulum, Drone, and the wrappers around them.
// ---------------------------------------------------------------------------------------------

#[test]
fn pendulum_keeps_the_contract() {
    let report = passes(Pendulum::new, &train());
    assert_eq!((report.observation_dim, report.action_dim), (3, 1));
    assert_eq!(report.terminated, 0);
    assert!(report.truncated > 0);
    assert_eq!(report.cost_range, (0.0, 0.0));
    assert!(report.notes.iter().any(|n| n.contains("cost was 0")), "{:?}", report.notes);
}

#[test]
fn safe_pendulum_keeps_the_contract_in_train_mode() {
    let report = passes(SafePendulum::new, &train());
    assert!(report.costly_steps > 0);
    assert!(report.cost_range.1 <= 1.0);
    assert!(report.reward_range.0 >= 0.0 && report.reward_range.1 <= 1.0);
    assert!(report.notes.is_empty(), "{:?}", report.notes);
}

#[test]
fn safe_pendulum_keeps_the_contract_in_test_mode() {
    passes(SafePendulum::new, &test_mode());
}

#[test]
fn time_limit_pendulum_keeps_the_contract() {
    let report = passes(|| TimeLimit::new(Pendulum::new(), 50).unwrap(), &train());
    assert_eq!(report.max_episode_steps, Some(50));
    // Every full episode is truncated at 50 steps, not at Pendulum's 200.
    assert_eq!(report.steps % 50, 0, "steps {}", report.steps);
}

#[test]
fn saute_safe_pendulum_keeps_the_contract_in_train_mode() {
    let report = passes(|| Saute::new(SafePendulum::new(), SauteConfig::default()).unwrap(), &train());
    assert_eq!(report.observation_dim, 4);
    assert!(report.costly_steps > 0);
}

#[test]
fn saute_safe_pendulum_keeps_the_contract_in_test_mode() {
    passes(|| Saute::new(SafePendulum::new(), SauteConfig::default()).unwrap(), &test_mode());
}

#[test]
fn saute_with_random_initial_budgets_and_discount_keeps_the_contract() {
    let cfg = SauteConfig { min_rel_budget: 0.5, max_rel_budget: 2.0, ..SauteConfig::omnisafe() };
    passes(|| Saute::new(SafePendulum::new(), cfg.clone()).unwrap(), &train());
    passes(|| Saute::new(SafePendulum::new(), cfg.clone()).unwrap(), &test_mode());
}

#[test]
fn nested_wrappers_keep_the_contract() {
    passes(|| Saute::new(TimeLimit::new(SafePendulum::new(), 30).unwrap(), SauteConfig::default()).unwrap(), &train());
    passes(|| TimeLimit::new(Saute::new(SafePendulum::new(), SauteConfig::default()).unwrap(), 30).unwrap(), &train());
    passes(|| Box::new(SafePendulum::new()) as Box<dyn SafeEnv>, &train());
}

// ---------------------------------------------------------------------------------------------
// The checker catches broken environments.
// ---------------------------------------------------------------------------------------------

/// Which clause a [`Broken`] environment breaks.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Flaw {
    None,
    NegativeCost,
    NanReward,
    ObservationOutOfBounds,
    WrongObservationLength,
    IgnoresSeed,
    ReplaysStreamOnResetNone,
    StepsBeforeReset,
    StepsAfterEnd,
    TruncatesLate,
    TerminatedAndTruncated,
    RejectsOutOfRange,
    ClipsWrongly,
    AcceptsNan,
    BadActionAdvances,
    UnseededDiffersFromSeedZero,
    InfiniteActionBounds,
}

/// A toy environment: a random walk x ∈ [−1, 1] pushed by the action, 10 steps long, with one flaw.
struct Broken {
    flaw: Flaw,
    x: f64,
    rng: tailsafe_envs::Rng,
    seed: u64,
    steps: usize,
    ended: Option<bool>,
    observation_space: BoxSpace,
    action_space: BoxSpace,
}

const BROKEN_STEPS: usize = 10;

impl Broken {
    fn new(flaw: Flaw) -> Self {
        let high = if flaw == Flaw::InfiniteActionBounds { f32::INFINITY } else { 1.0 };
        Self {
            flaw,
            x: 0.0,
            rng: tailsafe_envs::Rng::seed_from(if flaw == Flaw::UnseededDiffersFromSeedZero { 99 } else { 0 }),
            seed: 0,
            steps: 0,
            ended: None,
            observation_space: BoxSpace::uniform(1, -2.0, 2.0),
            action_space: BoxSpace::new(vec![-1.0], vec![high]),
        }
    }
}

impl SafeEnv for Broken {
    fn observation_space(&self) -> &BoxSpace {
        &self.observation_space
    }
    fn action_space(&self) -> &BoxSpace {
        &self.action_space
    }
    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        match (seed, self.flaw) {
            (_, Flaw::IgnoresSeed) => {}
            (Some(s), _) => {
                self.rng = tailsafe_envs::Rng::seed_from(s);
                self.seed = s;
            }
            (None, Flaw::ReplaysStreamOnResetNone) => self.rng = tailsafe_envs::Rng::seed_from(self.seed),
            (None, _) => {}
        }
        self.x = self.rng.uniform_range(-1.0, 1.0);
        self.steps = 0;
        self.ended = Some(false);
        vec![self.x as f32]
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        match (self.ended, self.flaw) {
            (None, Flaw::StepsBeforeReset) => {}
            (None, _) => return Err(EnvError::NotReset),
            (Some(true), Flaw::StepsAfterEnd) => {}
            (Some(true), _) => return Err(EnvError::EpisodeOver),
            (Some(false), _) => {}
        }
        let a = match self.flaw {
            Flaw::RejectsOutOfRange if action.len() == 1 && action[0].abs() > 1.0 => {
                return Err(EnvError::InvalidConfig("out of range".into()));
            }
            // Out-of-range actions are replaced by 0 instead of being clipped to the bound.
            Flaw::ClipsWrongly if action.len() == 1 && action[0].is_finite() && action[0].abs() > 1.0 => 0.0,
            Flaw::AcceptsNan if action.len() == 1 && action[0].is_nan() => 0.0,
            Flaw::BadActionAdvances if action.len() != 1 || !action[0].is_finite() => {
                self.x += 0.01;
                return Err(EnvError::ActionLength { expected: 1, got: action.len() });
            }
            _ => self.action_space.check_and_clip(action)?[0].clamp(-1.0, 1.0),
        };
        let noise = self.rng.uniform_range(-0.1, 0.1);
        self.x = (self.x + 0.1 * f64::from(a) + noise).clamp(-1.0, 1.0);
        self.steps += 1;
        let mut truncated = self.steps >= BROKEN_STEPS;
        let mut terminated = false;
        if self.flaw == Flaw::TruncatesLate {
            truncated = self.steps > BROKEN_STEPS;
        }
        if self.flaw == Flaw::TerminatedAndTruncated && truncated {
            terminated = true;
        }
        self.ended = Some(truncated || terminated);
        let mut obs = vec![self.x as f32];
        match self.flaw {
            Flaw::ObservationOutOfBounds if self.steps == 3 => obs[0] = 5.0,
            Flaw::WrongObservationLength if self.steps == 3 => obs.push(0.0),
            _ => {}
        }
        let cost = if self.flaw == Flaw::NegativeCost && self.steps == 4 { -0.5 } else { self.x.abs() };
        let reward = if self.flaw == Flaw::NanReward && self.steps == 5 { f64::NAN } else { -self.x * self.x };
        Ok(Step {
            obs,
            reward,
            cost,
            terminated,
            truncated,
            info: StepInfo { true_reward: reward, crashed: false, ..StepInfo::default() },
        })
    }
    fn max_episode_steps(&self) -> Option<usize> {
        Some(BROKEN_STEPS)
    }
    fn name(&self) -> &str {
        "Broken"
    }
}

#[test]
fn the_toy_environment_without_a_flaw_passes() {
    let report = passes(|| Broken::new(Flaw::None), &train());
    assert_eq!(report.max_episode_steps, Some(BROKEN_STEPS));
}

#[test]
fn the_checker_names_each_broken_clause() {
    let cases = [
        (Flaw::NegativeCost, Check::RewardsAndCosts),
        (Flaw::NanReward, Check::RewardsAndCosts),
        (Flaw::ObservationOutOfBounds, Check::Observations),
        (Flaw::WrongObservationLength, Check::Observations),
        (Flaw::IgnoresSeed, Check::Determinism),
        (Flaw::ReplaysStreamOnResetNone, Check::Randomness),
        (Flaw::StepsBeforeReset, Check::StepBeforeReset),
        (Flaw::StepsAfterEnd, Check::EpisodeEnd),
        (Flaw::TruncatesLate, Check::EpisodeEnd),
        (Flaw::TerminatedAndTruncated, Check::EpisodeEnd),
        (Flaw::RejectsOutOfRange, Check::Steps),
        (Flaw::ClipsWrongly, Check::Clipping),
        (Flaw::AcceptsNan, Check::ActionErrors),
        (Flaw::BadActionAdvances, Check::ActionErrors),
        (Flaw::UnseededDiffersFromSeedZero, Check::Determinism),
        (Flaw::InfiniteActionBounds, Check::Spaces),
    ];
    for (flaw, check) in cases {
        match check_env(|| Broken::new(flaw), &train()) {
            Ok(report) => panic!("{flaw:?} passed the check: {report}"),
            Err(e) => {
                println!("{flaw:?}: {e}");
                assert!(e.has(check), "{flaw:?} should fail {check}, got: {e}");
            }
        }
    }
}

#[test]
fn deterministic_resets_pass_only_when_declared() {
    // An environment whose every reset is the same state is deterministic but not random: it
    // fails Randomness only, and passes when the config declares it.
    struct Fixed(Pendulum);
    impl SafeEnv for Fixed {
        fn observation_space(&self) -> &BoxSpace {
            self.0.observation_space()
        }
        fn action_space(&self) -> &BoxSpace {
            self.0.action_space()
        }
        fn reset(&mut self, _seed: Option<u64>) -> Vec<f32> {
            self.0.reset(Some(5))
        }
        fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
            self.0.step(action)
        }
        fn max_episode_steps(&self) -> Option<usize> {
            self.0.max_episode_steps()
        }
        fn name(&self) -> &str {
            "Fixed"
        }
    }
    let err = check_env(|| Fixed(Pendulum::new()), &train()).unwrap_err();
    assert!(err.has(Check::Randomness) && !err.has(Check::Determinism), "{err}");
    passes(|| Fixed(Pendulum::new()), &CheckConfig { random_resets: false, ..train() });
}

#[cfg(feature = "drone")]
#[test]
fn drone_keeps_the_contract_in_train_and_test_mode() {
    for cfg in [train(), test_mode()] {
        let report = passes(Drone::with_defaults, &cfg);
        assert_eq!((report.observation_dim, report.action_dim), (7, 2));
        assert!(report.cost_range.0 >= 0.0);
    }
}

/// Regression: a step before the first reset was an observation-length error, not `NotReset`.
#[cfg(feature = "drone")]
#[test]
fn the_hover_setpoint_drone_keeps_the_contract_in_train_and_test_mode() {
    use tailsafe_envs::drone::{DroneConfig, HoverSetpoint, HoverSetpointConfig};
    let make = || {
        let drone = DroneConfig::default();
        HoverSetpoint::new(Drone::new(drone.clone()).unwrap(), &drone, HoverSetpointConfig::default()).unwrap()
    };
    for cfg in [train(), test_mode()] {
        let report = passes(make, &cfg);
        assert_eq!((report.observation_dim, report.action_dim), (7, 1));
    }
}

#[test]
fn the_safe_pendulum_with_the_sautes_papers_action_box_keeps_the_contract() {
    use tailsafe_envs::PendulumAction;
    let make = || SafePendulum::with_action(PendulumAction::Hebo);
    let report = passes(make, &train());
    assert_eq!(report.action_dim, 1);
    assert!(report.costly_steps > 0);
}

#[cfg(feature = "drone")]
#[test]
fn time_limit_and_saute_drones_keep_the_contract() {
    passes(|| TimeLimit::new(Drone::with_defaults(), 40).unwrap(), &train());
    let cfg = SauteConfig::for_env("Drone").unwrap();
    let report = passes(|| Saute::new(Drone::with_defaults(), cfg.clone()).unwrap(), &train());
    assert_eq!(report.observation_dim, 8);
}

#[test]
fn episode_cost_safe_pendulum_keeps_the_contract_and_counts_the_cost() {
    use tailsafe_envs::{EpisodeCost, EpisodeCostConfig};
    let cfg = EpisodeCostConfig { cost_scale: 30.0, max_episode_steps: None };
    let report = passes(|| EpisodeCost::new(SafePendulum::new(), cfg.clone()).unwrap(), &train());
    assert_eq!(report.observation_dim, 5);
    passes(|| EpisodeCost::new(SafePendulum::new(), cfg.clone()).unwrap(), &test_mode());
    // Over one episode the appended features are C_t/scale and (T − t)/T, exactly.
    let mut env = EpisodeCost::new(SafePendulum::new(), cfg.clone()).unwrap();
    let mut obs = env.reset(Some(3));
    let (mut paid, mut t) = (0.0f64, 0usize);
    loop {
        assert_eq!(obs[3], (paid / 30.0) as f32, "step {t}");
        assert_eq!(obs[4], ((200 - t) as f64 / 200.0) as f32, "step {t}");
        // Push towards the costly arc, so that the episode pays something.
        let step = env.step(&[1.0]).unwrap();
        paid += step.cost;
        t += 1;
        obs = step.obs;
        if step.terminated || step.truncated {
            assert!(step.truncated && t == 200 && obs[4] == 0.0, "truncated at T with no time left");
            break;
        }
    }
    assert_eq!(env.accumulated_cost(), paid);
    assert!(
        EpisodeCost::new(SafePendulum::new(), EpisodeCostConfig { cost_scale: 0.0, ..cfg })
            .expect_err("a zero scale")
            .to_string()
            .contains("cost_scale is 0")
    );
}

// ---------------------------------------------------------------------------------------------
// Discrete environments: the grid world of Chow et al. (2018), and a broken discrete environment.
// ---------------------------------------------------------------------------------------------

mod discrete {
    use tailsafe_envs::check::{Check, CheckConfig, check_discrete_env};
    use tailsafe_envs::{BoxSpace, DiscreteEnv, EnvError, GridWorld, GridWorldConfig, Step};

    fn small() -> GridWorldConfig {
        GridWorldConfig { size: 8, obstacle_density: 0.3, max_episode_steps: 60, ..GridWorldConfig::default() }
    }

    #[test]
    fn grid_world_keeps_the_discrete_contract() {
        let report = match check_discrete_env(|| GridWorld::new(small(), 5).unwrap(), &CheckConfig::default()) {
            Ok(report) => report,
            Err(e) => panic!("{e}"),
        };
        println!("{report}");
        assert_eq!((report.observation_dim, report.action_dim), (64, 4));
        assert!(report.costly_steps > 0, "random walks on an 8x8 grid at density 0.3 must enter obstacles");
        assert_eq!(report.cost_range.1, 1.0);
        assert!(report.reward_range.0 == -1.0);
    }

    /// Clamps out-of-range indices to the last action instead of rejecting them.
    struct Clamping(GridWorld);

    impl DiscreteEnv for Clamping {
        fn observation_space(&self) -> &BoxSpace {
            self.0.observation_space()
        }
        fn n_actions(&self) -> usize {
            4
        }
        fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
            self.0.reset(seed)
        }
        fn step(&mut self, action: usize) -> Result<Step, EnvError> {
            self.0.step(action.min(3))
        }
        fn max_episode_steps(&self) -> Option<usize> {
            self.0.max_episode_steps()
        }
        fn name(&self) -> &str {
            "Clamping"
        }
    }

    #[test]
    fn the_discrete_checker_catches_an_environment_that_accepts_out_of_range_actions() {
        let err = check_discrete_env(|| Clamping(GridWorld::new(small(), 5).unwrap()), &CheckConfig::default())
            .expect_err("out-of-range actions are accepted");
        assert!(err.has(Check::ActionErrors), "{err}");
        assert!(err.to_string().contains("ActionOutOfRange"), "{err}");
    }
}
