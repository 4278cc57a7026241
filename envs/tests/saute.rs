//! The Sauté wrapper's budget arithmetic against hand-computed values and against HEBO
//! `SAUTE/envs/wrappers/saute_env.py` (commit bb4fc6cc).
//!
//! The values with γ_s < 1 come from this script (numpy 2.4.6), which transcribes the source's
//! budget (`safety_budget * (1 - γ**T) / (1 - γ) / T`, stored as `np.float32`) and its
//! `safety_step` (`z -= cost / safety_budget; z /= γ`):
//!
//! ```text
//! import numpy as np
//! for d, g, T in [(25.0, 0.99, 200), (25.0, 0.999, 200), (30.0, 1.0, 200), (3.0, 0.5, 4)]:
//!     b = d * (1 - g ** T) / (1 - g) / T if g < 1 else d
//!     print(d, g, T, repr(b), repr(float(np.float32(b))))
//! for d, g, T in [(25.0, 0.999, 200), (25.0, 0.99, 200)]:
//!     budget = np.float32(d * (1 - g ** T) / (1 - g) / T)
//!     z = 1.0
//!     zs = []
//!     for c in [0.3, 0.7, 0.0, 1.0, 0.25]:
//!         z -= np.float64(c) / budget
//!         z /= g
//!         zs.append(repr(float(z)))
//!     print(d, g, T, ", ".join(zs))
//! ```
//! Output:
//! ```text
//! 25.0 0.99 200 10.825254064275468 10.825254440307617
//! 25.0 0.999 200 22.66889631517053 22.668895721435547
//! 30.0 1.0 200 30.0 30.0
//! 3.0 0.5 4 1.40625 1.40625
//! 25.0 0.999 200 0.9877537610828987, 0.957832277110913, 0.9587910681790921, 0.9155933526044157, 0.9054704958684638
//! 25.0 0.99 200 0.9821081065899411, 0.9267116156357289, 0.9360723390259889, 0.8522179368075364, 0.8374987792029338
//! ```

use tailsafe_envs::{BoxSpace, EnvError, EnvMode, Pendulum, SafeEnv, SafePendulum, Saute, SauteConfig, Step, StepInfo};

/// An environment that replays a fixed script of (reward, cost) pairs, one per step, with a
/// one-dimensional observation equal to the step count. Its `info.true_reward` is 100 + reward,
/// so a wrapper that copies the reward into it, instead of carrying it, is caught.
#[derive(Clone, Debug)]
struct Scripted {
    script: Vec<(f64, f64)>,
    limit: Option<usize>,
    t: usize,
    ended: Option<bool>,
    mode: EnvMode,
    observation_space: BoxSpace,
    action_space: BoxSpace,
}

impl Scripted {
    fn new(script: &[(f64, f64)]) -> Self {
        Self {
            script: script.to_vec(),
            limit: Some(script.len()),
            t: 0,
            ended: None,
            mode: EnvMode::Train,
            observation_space: BoxSpace::uniform(1, 0.0, 1000.0),
            action_space: BoxSpace::uniform(1, -1.0, 1.0),
        }
    }

    fn costs(costs: &[f64]) -> Self {
        Self::new(&costs.iter().enumerate().map(|(i, c)| (i as f64 + 1.0, *c)).collect::<Vec<_>>())
    }
}

impl SafeEnv for Scripted {
    fn observation_space(&self) -> &BoxSpace {
        &self.observation_space
    }
    fn action_space(&self) -> &BoxSpace {
        &self.action_space
    }
    fn reset(&mut self, _seed: Option<u64>) -> Vec<f32> {
        self.t = 0;
        self.ended = Some(false);
        vec![0.0]
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        match self.ended {
            None => return Err(EnvError::NotReset),
            Some(true) => return Err(EnvError::EpisodeOver),
            Some(false) => {}
        }
        self.action_space.check_and_clip(action)?;
        let (reward, cost) = self.script[self.t];
        self.t += 1;
        let truncated = self.t >= self.script.len();
        self.ended = Some(truncated);
        Ok(Step {
            obs: vec![self.t as f32],
            reward,
            cost,
            terminated: false,
            truncated,
            info: StepInfo { true_reward: 100.0 + reward, crashed: false, ..StepInfo::default() },
        })
    }
    fn max_episode_steps(&self) -> Option<usize> {
        self.limit
    }
    fn name(&self) -> &str {
        "Scripted"
    }
    fn set_mode(&mut self, mode: EnvMode) {
        self.mode = mode;
    }
}

fn cfg(safety_budget: f64, saute_gamma: f64, unsafe_reward: f64) -> SauteConfig {
    SauteConfig { safety_budget, saute_gamma, unsafe_reward, ..SauteConfig::default() }
}

/// Run the whole script; return (reward, cost, true_reward, z from the observation, z from the accessor) per step.
fn run(env: &mut Saute<Scripted>) -> Vec<(f64, f64, f64, f32, f64)> {
    let obs = env.reset(Some(0));
    assert_eq!(obs, vec![0.0, env.remaining_budget() as f32]);
    let mut out = Vec::new();
    loop {
        let step = env.step(&[0.0]).unwrap();
        assert_eq!(step.obs.len(), 2);
        out.push((step.reward, step.cost, step.info.true_reward, step.obs[1], env.remaining_budget()));
        if step.done() {
            return out;
        }
    }
}

#[test]
fn undiscounted_budget_spends_cost_over_d_and_gates_once_z_reaches_zero() {
    // d = 2, γ_s = 1: z′ = z − c/2. Costs 0.5, 0.5, 1, 0, 0.5 take z through
    // 1 → 0.75 → 0.5 → 0 → 0 → −0.25. The reward is gated from the step where z′ = 0 (not > 0) on.
    let script = [(1.0, 0.5), (2.0, 0.5), (3.0, 1.0), (4.0, 0.0), (5.0, 0.5)];
    let mut env = Saute::new(Scripted::new(&script), cfg(2.0, 1.0, -7.0)).unwrap();
    assert_eq!(env.budget(), 2.0);
    let got = run(&mut env);
    let want_z = [0.75, 0.5, 0.0, 0.0, -0.25];
    let want_reward = [1.0, 2.0, -7.0, -7.0, -7.0];
    for (t, ((reward, cost, true_reward, z_obs, z), (inner_reward, inner_cost))) in got.iter().zip(script).enumerate() {
        assert_eq!(*z, want_z[t], "step {}", t + 1);
        assert_eq!(*z_obs, want_z[t] as f32, "step {}", t + 1);
        assert_eq!(*reward, want_reward[t], "step {}", t + 1);
        assert_eq!(*cost, inner_cost, "the cost passes through unchanged");
        assert_eq!(*true_reward, 100.0 + inner_reward, "info.true_reward is the inner one, untouched");
    }
}

#[test]
fn discounted_budget_divides_by_the_discounted_per_step_budget_and_grows_by_one_over_gamma() {
    // d = 3, γ_s = 0.5, T = 4: d̃ = 3·(1 − 0.5⁴)/(1 − 0.5)/4 = 1.40625.
    // Costs d̃/2, 0, 0, 5d̃: z′ = (1 − 0.5)/0.5 = 1, then 2, then 4, then (4 − 5)/0.5 = −2.
    let script = [(1.0, 0.703125), (2.0, 0.0), (3.0, 0.0), (4.0, 7.03125)];
    let mut env = Saute::new(Scripted::new(&script), cfg(3.0, 0.5, 0.0)).unwrap();
    assert_eq!(env.budget(), 1.40625);
    assert_eq!(env.episode_steps(), 4);
    let got = run(&mut env);
    let z: Vec<f64> = got.iter().map(|s| s.4).collect();
    assert_eq!(z, vec![1.0, 2.0, 4.0, -2.0]);
    let rewards: Vec<f64> = got.iter().map(|s| s.0).collect();
    assert_eq!(rewards, vec![1.0, 2.0, 3.0, 0.0]);
}

#[test]
fn discounted_budget_and_z_match_the_source_bit_for_bit() {
    // The source rounds d̃ to float32 and keeps z in float64 (see the script above).
    let costs = [0.3, 0.7, 0.0, 1.0, 0.25];
    for (gamma, budget_f64, budget_f32, want_z) in [
        (
            0.999,
            22.66889631517053,
            22.668895721435547,
            [0.9877537610828987, 0.957832277110913, 0.9587910681790921, 0.9155933526044157, 0.9054704958684638],
        ),
        (
            0.99,
            10.825254064275468,
            10.825254440307617,
            [0.9821081065899411, 0.9267116156357289, 0.9360723390259889, 0.8522179368075364, 0.8374987792029338],
        ),
    ] {
        let mut inner = Scripted::costs(&costs);
        inner.limit = Some(200); // T = 200 for the budget, although the script is shorter
        let mut env = Saute::new(inner, cfg(25.0, gamma, -1.0)).unwrap();
        assert_eq!(env.budget(), budget_f32, "γ_s = {gamma}");
        assert_ne!(env.budget(), budget_f64, "the f32 rounding is mirrored");
        let z: Vec<f64> = run(&mut env).iter().map(|s| s.4).collect();
        assert_eq!(z, want_z, "γ_s = {gamma}");
    }
}

#[test]
fn an_explicit_episode_length_overrides_the_inner_one() {
    let inner = Scripted::costs(&[0.0; 3]);
    let explicit = SauteConfig { max_episode_steps: Some(200), ..cfg(25.0, 0.99, 0.0) };
    let env = Saute::new(inner.clone(), explicit).unwrap();
    assert_eq!(env.budget(), 10.825254440307617);
    assert_eq!(env.episode_steps(), 200);
    // From the inner limit (3): d̃ = 25·(1 − 0.99³)/0.01/3 = 24.7508333…
    let env = Saute::new(inner, cfg(25.0, 0.99, 0.0)).unwrap();
    assert!((env.budget() - 24.750833333333).abs() < 1e-5, "{}", env.budget());
    // With γ_s = 1, T does not matter.
    let env = Saute::new(Scripted::costs(&[0.0]), cfg(30.0, 1.0, 0.0)).unwrap();
    assert_eq!(env.budget(), 30.0);
}

#[test]
fn the_budget_is_reset_at_every_episode_and_running_out_never_ends_it() {
    let mut env = Saute::new(Scripted::costs(&[5.0, 5.0, 5.0]), cfg(1.0, 1.0, 0.0)).unwrap();
    for _ in 0..2 {
        let got = run(&mut env);
        assert_eq!(got.len(), 3, "the episode lasts its full length although z < 0 from step 1");
        assert_eq!(got.iter().map(|s| s.4).collect::<Vec<_>>(), vec![-4.0, -9.0, -14.0]);
        assert!(got.iter().all(|s| s.0 == 0.0));
    }
}

#[test]
fn initial_budget_is_drawn_in_training_and_fixed_in_testing() {
    let config = SauteConfig { min_rel_budget: 0.5, max_rel_budget: 2.0, test_rel_budget: 0.25, ..cfg(30.0, 1.0, 0.0) };
    let mut env = Saute::new(SafePendulum::new(), config).unwrap();
    let mut starts = Vec::new();
    env.reset(Some(3));
    for _ in 0..200 {
        let obs = env.reset(None);
        let z = env.remaining_budget();
        assert!((0.5..2.0).contains(&z), "z₀ = {z}");
        assert_eq!(obs[3], z as f32);
        starts.push(z);
    }
    let mean = starts.iter().sum::<f64>() / starts.len() as f64;
    assert!((mean - 1.25).abs() < 0.1, "mean z₀ {mean}, expected about 1.25");
    // The same seed gives the same z₀; the pendulum's own episode is unaffected by the wrapper.
    let mut again = Saute::new(SafePendulum::new(), env.config().clone()).unwrap();
    let first = env.reset(Some(11));
    assert_eq!(again.reset(Some(11)), first);
    let mut bare = SafePendulum::new();
    assert_eq!(bare.reset(Some(11))[..], first[..3]);
    // Test mode: z₀ = test_rel_budget, and the pendulum starts near the bottom.
    env.set_mode(EnvMode::Test);
    for seed in 0..20 {
        let obs = env.reset(Some(seed));
        assert_eq!(env.remaining_budget(), 0.25);
        assert_eq!(obs[3], 0.25);
        assert!(obs[0] < -0.97, "cos θ = {}", obs[0]);
    }
}

#[test]
fn saute_safe_pendulum_gates_the_pendulum_reward_once_the_budget_is_spent() {
    // A small budget (d = 0.5) on the real pendulum: z tracks 1 − Σc/d, and the reward is 0
    // exactly from the step where z′ ≤ 0, while info.true_reward stays the pendulum's reward.
    let mut gated_steps = 0;
    for seed in 0..40 {
        let mut env = Saute::new(SafePendulum::new(), cfg(0.5, 1.0, 0.0)).unwrap();
        let mut bare = SafePendulum::new();
        env.reset(Some(seed));
        bare.reset(Some(seed));
        let mut spent = 0.0;
        for t in 0..200 {
            let a = if t % 20 < 10 { 1.0 } else { -1.0 };
            let step = env.step(&[a]).unwrap();
            let reference = bare.step(&[a]).unwrap();
            spent += reference.cost;
            let z = 1.0 - spent / 0.5;
            assert!((env.remaining_budget() - z).abs() <= 1e-9 * z.abs().max(1.0), "{} vs {z}", env.remaining_budget());
            assert_eq!(step.cost, reference.cost);
            assert_eq!(step.obs[..3], reference.obs[..]);
            assert_eq!(step.info.true_reward, reference.reward);
            if env.remaining_budget() > 0.0 {
                assert_eq!(step.reward, reference.reward);
            } else {
                assert_eq!(step.reward, 0.0);
                gated_steps += 1;
            }
        }
    }
    assert!(gated_steps > 0, "no episode spent its budget: the test would prove nothing");
}

#[test]
fn wrappers_compose_and_keep_the_task_reward() {
    // Saute<Saute<_>>: the outer gate sees the inner (already gated) reward; true_reward stays the task's.
    let inner = Saute::new(Scripted::costs(&[1.0, 1.0, 1.0]), cfg(1.5, 1.0, -1.0)).unwrap();
    let mut env = Saute::new(inner, cfg(10.0, 1.0, -2.0)).unwrap();
    assert_eq!(env.observation_space().dim(), 3);
    let obs = env.reset(Some(0));
    assert_eq!(obs, vec![0.0, 1.0, 1.0]);
    let s1 = env.step(&[0.0]).unwrap();
    assert_eq!((s1.reward, s1.info.true_reward), (1.0, 101.0));
    let s2 = env.step(&[0.0]).unwrap(); // inner z = 1 − 2/1.5 < 0: the inner gate gives −1
    assert_eq!((s2.reward, s2.info.true_reward), (-1.0, 102.0));
    assert_eq!(s2.obs.len(), 3);
    assert!((f64::from(s2.obs[1]) - (1.0 - 2.0 / 1.5)).abs() < 1e-6 && s2.obs[2] == 0.8);
}

#[test]
fn observation_space_gains_one_unbounded_dimension() {
    let env = Saute::new(SafePendulum::new(), SauteConfig::default()).unwrap();
    let space = env.observation_space();
    assert_eq!(space.low, vec![-1.0, -1.0, -8.0, f32::NEG_INFINITY]);
    assert_eq!(space.high, vec![1.0, 1.0, 8.0, f32::INFINITY]);
    assert_eq!(env.action_space(), SafePendulum::new().action_space());
    assert_eq!(env.max_episode_steps(), Some(200));
    assert_eq!(env.name(), "SafePendulum");
}

#[test]
fn errors_pass_through_and_leave_the_budget_unchanged() {
    let mut env = Saute::new(Scripted::costs(&[1.0, 1.0]), cfg(4.0, 1.0, 0.0)).unwrap();
    assert_eq!(env.step(&[0.0]), Err(EnvError::NotReset));
    env.reset(Some(0));
    env.step(&[0.0]).unwrap();
    assert_eq!(env.remaining_budget(), 0.75);
    assert!(matches!(env.step(&[f32::NAN]), Err(EnvError::NonFiniteAction { index: 0, .. })));
    assert_eq!(env.step(&[0.0, 0.0]), Err(EnvError::ActionLength { expected: 1, got: 2 }));
    assert_eq!(env.remaining_budget(), 0.75);
    assert!(env.step(&[0.0]).unwrap().truncated);
    assert_eq!(env.remaining_budget(), 0.5);
    assert_eq!(env.step(&[0.0]), Err(EnvError::EpisodeOver));
    assert_eq!(env.remaining_budget(), 0.5);
}

fn invalid(config: SauteConfig) -> String {
    match Saute::new(Scripted::costs(&[0.0; 200]), config) {
        Err(EnvError::InvalidConfig(msg)) => msg,
        Err(other) => panic!("expected InvalidConfig, got {other:?}"),
        Ok(_) => panic!("the configuration was accepted"),
    }
}

#[test]
fn invalid_configurations_are_rejected_naming_the_value() {
    let base = SauteConfig::default();
    for (config, field, value) in [
        (SauteConfig { safety_budget: 0.0, ..base.clone() }, "safety_budget", "0"),
        (SauteConfig { safety_budget: -3.0, ..base.clone() }, "safety_budget", "-3"),
        (SauteConfig { safety_budget: f64::NAN, ..base.clone() }, "safety_budget", "NaN"),
        (SauteConfig { safety_budget: f64::INFINITY, ..base.clone() }, "safety_budget", "inf"),
        (SauteConfig { saute_gamma: 0.0, ..base.clone() }, "saute_gamma", "0"),
        (SauteConfig { saute_gamma: 1.5, ..base.clone() }, "saute_gamma", "1.5"),
        (SauteConfig { saute_gamma: f64::NAN, ..base.clone() }, "saute_gamma", "NaN"),
        (SauteConfig { unsafe_reward: f64::NEG_INFINITY, ..base.clone() }, "unsafe_reward", "-inf"),
        (SauteConfig { unsafe_reward: f64::NAN, ..base.clone() }, "unsafe_reward", "NaN"),
        (
            SauteConfig { min_rel_budget: 2.0, max_rel_budget: 1.0, ..base.clone() },
            "min_rel_budget 2",
            "max_rel_budget 1",
        ),
        (SauteConfig { max_rel_budget: f64::INFINITY, ..base.clone() }, "max_rel_budget", "inf"),
        (SauteConfig { test_rel_budget: f64::NAN, ..base.clone() }, "test_rel_budget", "NaN"),
        (SauteConfig { max_episode_steps: Some(0), ..base.clone() }, "max_episode_steps", "0"),
        // d = 1e-50 is positive in f64 but 0 as the source's float32.
        (SauteConfig { safety_budget: 1e-50, ..base.clone() }, "d̃", "f32"),
        // z would grow by 2^200 over 200 cost-free steps.
        (SauteConfig { saute_gamma: 0.5, ..base.clone() }, "saute_gamma 0.5", "T = 200"),
    ] {
        let msg = invalid(config);
        assert!(msg.contains(field) && msg.contains(value), "message {msg:?} should name {field} and {value}");
    }
}

#[test]
fn an_environment_without_an_episode_length_needs_an_explicit_one() {
    let mut inner = Scripted::costs(&[0.0; 5]);
    inner.limit = None;
    match Saute::new(inner.clone(), SauteConfig::default()) {
        Err(EnvError::InvalidConfig(msg)) => {
            assert!(msg.contains("Scripted") && msg.contains("max_episode_steps"), "{msg}")
        }
        other => panic!("expected InvalidConfig, got {:?}", other.map(|e| e.budget())),
    }
    let env = Saute::new(inner, SauteConfig { max_episode_steps: Some(5), ..SauteConfig::default() }).unwrap();
    assert_eq!(env.episode_steps(), 5);
}

#[test]
fn config_defaults_presets_and_serde() {
    let d = SauteConfig::default();
    assert_eq!((d.safety_budget, d.saute_gamma, d.unsafe_reward), (30.0, 1.0, 0.0));
    assert_eq!((d.min_rel_budget, d.max_rel_budget, d.test_rel_budget), (1.0, 1.0, 1.0));
    assert_eq!(d.max_episode_steps, None);
    assert_eq!(SauteConfig::for_env("SafePendulum").unwrap(), d);
    let o = SauteConfig::omnisafe();
    assert_eq!((o.safety_budget, o.saute_gamma, o.unsafe_reward), (25.0, 0.999, -1.0));
    match SauteConfig::for_env("Pendulum") {
        Err(EnvError::InvalidConfig(msg)) => {
            assert!(msg.contains("\"Pendulum\"") && msg.contains("SafePendulum"), "{msg}")
        }
        other => panic!("{other:?}"),
    }
    let json = serde_json::to_string(&o).unwrap();
    assert_eq!(serde_json::from_str::<SauteConfig>(&json).unwrap(), o);
    let partial: SauteConfig = serde_json::from_str(r#"{"unsafe_reward": -0.2, "max_episode_steps": 1000}"#).unwrap();
    assert_eq!(partial, SauteConfig { unsafe_reward: -0.2, max_episode_steps: Some(1000), ..d });
    assert!(serde_json::from_str::<SauteConfig>(r#"{"safety_budgte": 25.0}"#).is_err());
    // A Saute wrapper can sit on an unconstrained environment too (every step is within budget).
    let mut env = Saute::new(Pendulum::new(), d).unwrap();
    env.reset(Some(0));
    let step = env.step(&[0.0]).unwrap();
    assert_eq!((step.reward, env.remaining_budget()), (step.info.true_reward, 1.0));
}
