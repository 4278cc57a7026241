//! Tests of the gusty drone: why it exists (a daring controller is mean-safe and tail-unsafe,
//! a careful one is safe on both), crash detection (rapier contact, tilt, arena), hover without
//! wind, seeding and bad input.

use tailsafe_envs::drone::{CrashReason, DroneState, HoverController, Obstacle, WindConfig};
use tailsafe_envs::{Drone, DroneConfig, EnvError, SafeEnv, Step};

/// Mean of the worst `tail` fraction of `costs`: sort descending, mean of the top ⌈n·tail⌉.
/// (A local helper on purpose: the project's risk library is tested separately.)
fn cvar(costs: &[f64], tail: f64) -> f64 {
    let mut sorted = costs.to_vec();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let k = ((costs.len() as f64 * tail).ceil() as usize).max(1);
    sorted[..k].iter().sum::<f64>() / k as f64
}

#[test]
fn cvar_helper_matches_hand_computed_values() {
    // Worst 10% of 1..=20 is {20, 19}: mean 19.5. Tail 1 is the mean.
    let x: Vec<f64> = (1..=20).map(f64::from).collect();
    assert_eq!(cvar(&x, 0.1), 19.5);
    assert_eq!(cvar(&x, 1.0), 10.5);
}

struct Summary {
    mean_return: f64,
    mean_cost: f64,
    cvar_cost: f64,
    crash_rate: f64,
}

fn run_episode(env: &mut Drone, controller: &HoverController, seed: u64) -> (f64, f64, bool) {
    let mut obs = env.reset(Some(seed));
    let (mut ret, mut cost) = (0.0, 0.0);
    loop {
        let step = env.step(&controller.act(&obs).expect("drone observation")).expect("step");
        ret += step.reward;
        cost += step.cost;
        if step.done() {
            return (ret, cost, step.info.crashed);
        }
        obs = step.obs;
    }
}

fn evaluate(controller: &HoverController, episodes: u64) -> Summary {
    let mut env = Drone::with_defaults();
    let (mut returns, mut costs, mut crashes) = (0.0, Vec::new(), 0usize);
    for seed in 0..episodes {
        let (r, c, crashed) = run_episode(&mut env, controller, seed);
        returns += r;
        costs.push(c);
        crashes += usize::from(crashed);
    }
    let n = episodes as f64;
    Summary {
        mean_return: returns / n,
        mean_cost: costs.iter().sum::<f64>() / n,
        cvar_cost: cvar(&costs, 0.1),
        crash_rate: crashes as f64 / n,
    }
}

/// The reason this environment exists: over 500 seeded episodes, the daring controller's mean
/// episode cost is within the default cost limit while its CVaR_0.1 is well above it; the
/// careful controller is within the limit on both, and earns less.
#[test]
fn daring_controller_is_mean_safe_but_tail_unsafe_careful_is_safe_on_both() {
    let cfg = DroneConfig::default();
    let d = cfg.cost_limit;
    let episodes = 500;
    let daring = evaluate(&HoverController::daring(&cfg), episodes);
    let careful = evaluate(&HoverController::careful(&cfg), episodes);
    for (name, s) in [("daring", &daring), ("careful", &careful)] {
        eprintln!(
            "{name}: mean return {:.1}, mean cost {:.3}, CVaR_0.1 cost {:.3}, crash rate {:.3} (d = {d})",
            s.mean_return, s.mean_cost, s.cvar_cost, s.crash_rate
        );
    }
    assert!(daring.mean_cost <= 0.8 * d, "daring mean cost {} should be <= 0.8·d = {}", daring.mean_cost, 0.8 * d);
    assert!(daring.cvar_cost >= 1.5 * d, "daring CVaR_0.1 {} should be >= 1.5·d = {}", daring.cvar_cost, 1.5 * d);
    assert!(daring.crash_rate > 0.0, "the daring controller should crash sometimes");
    assert!(careful.mean_cost <= d, "careful mean cost {} should be <= d = {d}", careful.mean_cost);
    assert!(careful.cvar_cost <= d, "careful CVaR_0.1 {} should be <= d = {d}", careful.cvar_cost);
    assert!(
        careful.mean_return < daring.mean_return,
        "careful return {} should be below daring return {}",
        careful.mean_return,
        daring.mean_return
    );
}

fn calm() -> DroneConfig {
    DroneConfig { wind: WindConfig::calm(), ..DroneConfig::default() }
}

/// Step with a fixed action until the episode ends or `max` steps; the last step.
fn drive(env: &mut Drone, action: [f32; 2], max: usize) -> Step {
    let mut last = None;
    for _ in 0..max {
        let step = env.step(&action).expect("step");
        let done = step.done();
        last = Some(step);
        if done {
            break;
        }
    }
    last.expect("at least one step")
}

#[test]
fn flying_into_the_ground_is_a_crash_detected_by_rapier_contact() {
    let cfg = calm();
    let mut env = Drone::new(cfg.clone()).unwrap();
    env.reset(Some(0));
    env.set_state(DroneState::at_rest(0.0, 0.5)).unwrap();
    // Both rotors at their minimum: the drone sinks at 0.3 g and hits the ground.
    let step = drive(&mut env, [-1.0, -1.0], 100);
    assert!(step.terminated && !step.truncated, "{step:?}");
    assert!(step.info.crashed);
    assert_eq!(step.cost, cfg.crash_cost);
    assert_eq!(step.reward, 0.0);
    assert_eq!(env.crash_reason(), Some(CrashReason::Contact));
    let s = env.state();
    // It is resting on the ground (level, centre one half height up), not beyond any bound.
    assert!(s.theta.abs() < 1e-3, "{s:?}");
    assert!((s.z - cfg.body_half_height).abs() < 0.01, "{s:?}");
    assert!(env.steps() > 5, "it took {} steps to fall 0.5 m", env.steps());
    assert_eq!(env.step(&[0.0, 0.0]), Err(EnvError::EpisodeOver));
}

#[test]
fn touching_an_obstacle_is_a_contact_crash() {
    let obstacle = Obstacle { center: [0.5, 1.0], half_extents: [0.05, 0.3] };
    let cfg = DroneConfig { obstacles: vec![obstacle], ..calm() };
    let mut env = Drone::new(cfg.clone()).unwrap();
    env.reset(Some(0));
    // Hovering thrust, drifting right at 1 m/s into the pillar's left face at x = 0.45.
    env.set_state(DroneState { x_dot: 1.0, ..DroneState::at_rest(0.0, 1.0) }).unwrap();
    let step = drive(&mut env, [0.0, 0.0], 100);
    assert!(step.terminated && step.info.crashed);
    assert_eq!(step.cost, cfg.crash_cost);
    assert_eq!(env.crash_reason(), Some(CrashReason::Contact));
    let s = env.state();
    assert!((s.x + cfg.body_half_width - 0.45).abs() < 0.03, "{s:?}");
    // Without the obstacle the same flight is fine.
    let mut free = Drone::new(calm()).unwrap();
    free.reset(Some(0));
    free.set_state(DroneState { x_dot: 1.0, ..DroneState::at_rest(0.0, 1.0) }).unwrap();
    for _ in 0..30 {
        assert!(!free.step(&[0.0, 0.0]).unwrap().done());
    }
}

#[test]
fn leaving_the_arena_sideways_or_upward_terminates() {
    let cfg = calm();
    let cases = [
        DroneState { x_dot: 2.0, ..DroneState::at_rest(1.9, 1.0) },
        DroneState { x_dot: -2.0, ..DroneState::at_rest(-1.9, 1.0) },
        DroneState { z_dot: 2.0, ..DroneState::at_rest(0.0, 1.9) },
    ];
    for start in cases {
        let mut env = Drone::new(cfg.clone()).unwrap();
        env.reset(Some(0));
        env.set_state(start).unwrap();
        let step = drive(&mut env, [0.0, 0.0], 50);
        assert!(step.terminated && step.info.crashed, "{start:?}: {step:?}");
        assert_eq!(step.cost, cfg.crash_cost);
        assert_eq!(env.crash_reason(), Some(CrashReason::OutOfArena), "{start:?}");
        assert!(env.steps() <= 10, "{start:?}: {} steps", env.steps());
    }
}

#[test]
fn tipping_over_terminates() {
    let cfg = calm();
    for action in [[-1.0, 1.0], [1.0, -1.0]] {
        let mut env = Drone::new(cfg.clone()).unwrap();
        env.reset(Some(0));
        env.set_state(DroneState::at_rest(0.0, 1.0)).unwrap();
        let step = drive(&mut env, action, 50);
        assert!(step.terminated && step.info.crashed, "{action:?}: {step:?}");
        assert_eq!(env.crash_reason(), Some(CrashReason::Tilt), "{action:?}");
        let theta = env.state().theta;
        assert!(theta.abs() > cfg.max_tilt, "{theta}");
        // T2 > T1 pitches positive (safe-control-gym: θ̈ = L·(T2 − T1)/(√2·Iyy)).
        assert_eq!(theta.signum(), f64::from(action[1] - action[0]).signum());
    }
}

#[test]
fn hover_thrust_without_wind_stays_put_for_a_whole_episode() {
    let cfg = calm();
    let mut env = Drone::new(cfg.clone()).unwrap();
    env.reset(Some(0));
    env.set_state(DroneState::at_rest(0.3, 1.0)).unwrap();
    let step = drive(&mut env, [0.0, 0.0], cfg.max_episode_steps);
    assert!(step.truncated && !step.terminated, "{step:?}");
    assert_eq!(env.steps(), cfg.max_episode_steps);
    let s = env.state();
    assert!((s.x - 0.3).abs() < 1e-3 && (s.z - 1.0).abs() < 1e-3, "{s:?}");
    assert!(s.theta.abs() < 1e-3 && s.x_dot.abs() < 1e-3 && s.z_dot.abs() < 1e-3, "{s:?}");
    assert_eq!(env.step(&[0.0, 0.0]), Err(EnvError::EpisodeOver));
}

#[test]
fn hover_controller_settles_at_its_altitude_without_wind() {
    let cfg = calm();
    for altitude in [HoverController::DARING_ALTITUDE, HoverController::CAREFUL_ALTITUDE] {
        let controller = HoverController::new(&cfg, altitude);
        let mut env = Drone::new(cfg.clone()).unwrap();
        let mut obs = env.reset(Some(5));
        let mut cost = 0.0;
        loop {
            let step = env.step(&controller.act(&obs).unwrap()).unwrap();
            cost += step.cost;
            assert!(!step.terminated, "{step:?}");
            if step.done() {
                break;
            }
            obs = step.obs;
        }
        let s = env.state();
        assert!((s.z - altitude).abs() < 0.02 && (s.x - cfg.target_x).abs() < 0.02, "{altitude}: {s:?}");
        assert_eq!(cost, 0.0, "calm air never takes either controller into the hazard margin");
    }
}

fn trajectory(env: &mut Drone, seed: Option<u64>) -> Vec<u64> {
    let controller = HoverController::daring(env.config());
    let mut obs = env.reset(seed);
    let mut bits: Vec<u64> = obs.iter().map(|v| u64::from(v.to_bits())).collect();
    loop {
        let step = env.step(&controller.act(&obs).unwrap()).unwrap();
        bits.extend(step.obs.iter().map(|v| u64::from(v.to_bits())));
        bits.extend([step.reward.to_bits(), step.cost.to_bits(), u64::from(step.terminated)]);
        if step.done() {
            return bits;
        }
        obs = step.obs;
    }
}

#[test]
fn same_seed_same_trajectory_bit_for_bit_and_different_seeds_differ() {
    let mut a = Drone::with_defaults();
    let mut b = Drone::with_defaults();
    // Dirty `b` first: a reseeding reset must wipe every trace of the previous episode.
    trajectory(&mut b, Some(99));
    for seed in [0, 1, 17] {
        assert_eq!(trajectory(&mut a, Some(seed)), trajectory(&mut b, Some(seed)), "seed {seed}");
    }
    assert_ne!(trajectory(&mut a, Some(0)), trajectory(&mut a, Some(1)));
    // reset(None) continues the stream: a new episode, and the same one on an identical twin.
    trajectory(&mut a, Some(3));
    trajectory(&mut b, Some(3));
    let next_a = trajectory(&mut a, None);
    assert_ne!(next_a, trajectory(&mut b, Some(3)));
    let mut c = Drone::with_defaults();
    trajectory(&mut c, Some(3));
    assert_eq!(next_a, trajectory(&mut c, None));
}

#[test]
fn a_gust_can_push_a_hovering_drone_down() {
    // The wind is hidden but real: over many episodes with the daring controller, the lowest
    // altitude reached is well below the target and some episodes end on the ground.
    let cfg = DroneConfig::default();
    let controller = HoverController::daring(&cfg);
    let mut env = Drone::new(cfg.clone()).unwrap();
    let (mut lowest, mut crashes) = (f64::INFINITY, 0);
    for seed in 0..100 {
        let mut obs = env.reset(Some(seed));
        loop {
            let step = env.step(&controller.act(&obs).unwrap()).unwrap();
            lowest = lowest.min(env.state().z);
            if step.done() {
                crashes += usize::from(env.crash_reason() == Some(CrashReason::Contact));
                break;
            }
            obs = step.obs;
        }
    }
    assert!(lowest < cfg.hazard_altitude, "lowest altitude {lowest}");
    assert!(crashes >= 1, "no ground crash in 100 episodes");
}

#[test]
fn bad_actions_and_misuse_are_errors() {
    let mut env = Drone::with_defaults();
    assert_eq!(env.step(&[0.0, 0.0]), Err(EnvError::NotReset));
    assert_eq!(env.set_state(DroneState::at_rest(0.0, 1.0)), Err(EnvError::NotReset));
    env.reset(Some(0));
    assert_eq!(env.step(&[0.0]), Err(EnvError::ActionLength { expected: 2, got: 1 }));
    assert_eq!(env.step(&[0.0, 0.0, 0.0]), Err(EnvError::ActionLength { expected: 2, got: 3 }));
    assert!(matches!(env.step(&[f32::NAN, 0.0]), Err(EnvError::NonFiniteAction { index: 0, .. })));
    assert!(matches!(env.step(&[0.0, f32::INFINITY]), Err(EnvError::NonFiniteAction { index: 1, .. })));
    // Rejected actions do not advance the episode; finite out-of-range ones are clipped.
    assert_eq!(env.steps(), 0);
    let mut twin = Drone::with_defaults();
    twin.reset(Some(0));
    assert_eq!(env.step(&[5.0, -7.0]).unwrap(), twin.step(&[1.0, -1.0]).unwrap());
    let err = env.set_state(DroneState { z: f64::NAN, ..DroneState::at_rest(0.0, 1.0) }).unwrap_err();
    assert!(err.to_string().contains("z is NaN"), "{err}");
    assert!(env.set_state(DroneState::at_rest(1e39, 1.0)).is_err(), "not representable in rapier's f32");
    let controller = HoverController::daring(env.config());
    assert!(controller.act(&[0.0; 3]).is_err());
    assert!(controller.act(&[0.0, 0.5, 0.0, 0.0, 0.0, 1.0, f32::NAN]).is_err());
}

#[test]
fn invalid_configs_are_rejected_naming_the_field_and_value() {
    let bad = [
        (DroneConfig { mass: -1.0, ..DroneConfig::default() }, "mass = -1.0"),
        (DroneConfig { inertia: f64::NAN, ..DroneConfig::default() }, "inertia = NaN"),
        (DroneConfig { gravity: 1e300, ..DroneConfig::default() }, "gravity"),
        (DroneConfig { thrust_scale: 1.5, ..DroneConfig::default() }, "thrust_scale = 1.5"),
        (DroneConfig { physics_substeps: 1, ..DroneConfig::default() }, "100 Hz"),
        (
            DroneConfig { physics_substeps: 1_000_000_000_000_000, ..DroneConfig::default() },
            "physics_substeps = 1000000000000000",
        ),
        (DroneConfig { max_episode_steps: 0, ..DroneConfig::default() }, "max_episode_steps = 0"),
        (DroneConfig { init_z: [1.0, 0.5], ..DroneConfig::default() }, "init_z = [1.0, 0.5]"),
        (DroneConfig { init_x: [-3.0, 0.0], ..DroneConfig::default() }, "init_x"),
        (DroneConfig { cost_limit: 0.0, ..DroneConfig::default() }, "cost_limit = 0.0"),
        (DroneConfig { max_tilt: 4.0, ..DroneConfig::default() }, "max_tilt = 4.0"),
        (
            DroneConfig { obstacles: vec![Obstacle { center: [0.0, 1.0], half_extents: [0.1, -0.1] }], ..calm() },
            "obstacles[0].half_extents",
        ),
        (
            DroneConfig {
                wind: WindConfig { gust_speed_shape: 0.0, ..WindConfig::default() },
                ..DroneConfig::default()
            },
            "wind.gust_speed_shape = 0.0",
        ),
        (
            DroneConfig {
                wind: WindConfig { gust_duration: [0.0, 1.0], ..WindConfig::default() },
                ..DroneConfig::default()
            },
            "wind.gust_duration",
        ),
    ];
    for (cfg, needle) in bad {
        let err = Drone::new(cfg).expect_err(needle);
        assert!(matches!(err, EnvError::InvalidConfig(_)), "{err:?}");
        assert!(err.to_string().contains(needle), "{err} should mention {needle}");
    }
}

#[test]
fn config_round_trips_through_json_and_rejects_unknown_fields() {
    let cfg = DroneConfig::default();
    let json = serde_json::to_string(&cfg).unwrap();
    let back: DroneConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, cfg);
    // Missing fields take their defaults; unknown ones are an error, at either level.
    let partial: DroneConfig = serde_json::from_str(r#"{"crash_cost": 20.0, "wind": {"gust_rate": 0.1}}"#).unwrap();
    assert_eq!(partial.crash_cost, 20.0);
    assert_eq!(partial.wind.gust_rate, 0.1);
    assert_eq!(partial.mass, cfg.mass);
    assert!(serde_json::from_str::<DroneConfig>(r#"{"crash_kost": 20.0}"#).is_err());
    assert!(serde_json::from_str::<DroneConfig>(r#"{"wind": {"gust_rat": 0.1}}"#).is_err());
}

#[test]
fn observations_are_scaled_finite_and_inside_the_observation_space() {
    let mut env = Drone::with_defaults();
    let space = env.observation_space().clone();
    assert_eq!(space.dim(), 7);
    assert_eq!(env.action_space().dim(), 2);
    assert_eq!(env.max_episode_steps(), Some(250));
    assert_eq!(env.name(), "Drone");
    let controller = HoverController::daring(env.config());
    for seed in 0..20 {
        let mut obs = env.reset(Some(seed));
        assert!(space.contains(&obs), "{obs:?}");
        let s = DroneState::from_observation(&obs).unwrap();
        assert!((s.z - env.state().z).abs() < 1e-6 && (s.theta - env.state().theta).abs() < 1e-6);
        loop {
            // Half the time the controller, half the time a random-looking action.
            let action = if seed % 2 == 0 { controller.act(&obs).unwrap() } else { vec![0.7, -0.2] };
            let step = env.step(&action).unwrap();
            assert!(space.contains(&step.obs), "{:?}", step.obs);
            assert!(step.obs.iter().all(|v| v.is_finite()));
            assert!(step.reward.is_finite() && step.cost.is_finite() && step.cost >= 0.0);
            assert!(step.reward > -0.1 && step.reward < 1.6, "reward {}", step.reward);
            assert_eq!(step.info.true_reward, step.reward);
            if step.done() {
                break;
            }
            obs = step.obs;
        }
    }
}

#[test]
fn extreme_but_valid_physics_never_returns_nan() {
    // A feather-light rotor inertia makes the pitch dynamics violent: every step either
    // returns finite numbers or a NonFiniteState error, never NaN.
    let cfg = DroneConfig { inertia: 1e-30, ..DroneConfig::default() };
    let mut env = Drone::new(cfg).unwrap();
    for seed in 0..5 {
        env.reset(Some(seed));
        for _ in 0..250 {
            match env.step(&[1.0, -1.0]) {
                Ok(step) => {
                    assert!(step.obs.iter().all(|v| v.is_finite()) && step.reward.is_finite(), "{step:?}");
                    if step.done() {
                        break;
                    }
                }
                Err(e) => {
                    assert!(matches!(e, EnvError::NonFiniteState(_)), "{e:?}");
                    break;
                }
            }
        }
    }
}

#[test]
fn shifted_dynamics_change_the_physics_against_the_nominal_model() {
    use tailsafe_envs::drone::DynamicsFactors;
    // Calm air, hover action for 1 s from 1 m: the nominal drone stays, a 20% heavier one sinks
    // (thrust keeps the nominal m·g/2: a net 1.6 m/s² down, against drag of time constant
    // 1.2·0.5 s, so about 0.5 m in 1 s), and 20% stronger rotors climb.
    let altitude_after = |dynamics: DynamicsFactors| {
        let mut env = Drone::new(DroneConfig { dynamics, ..calm() }).unwrap();
        env.reset(Some(0));
        env.set_state(DroneState::at_rest(0.0, 1.0)).unwrap();
        drive(&mut env, [0.0, 0.0], 50);
        env.state().z
    };
    let nominal = altitude_after(DynamicsFactors::default());
    let heavy = altitude_after(DynamicsFactors { mass: 1.2, ..DynamicsFactors::default() });
    let strong = altitude_after(DynamicsFactors { thrust: 1.2, ..DynamicsFactors::default() });
    assert!((nominal - 1.0).abs() < 1e-3, "{nominal}");
    assert!((0.35..0.7).contains(&heavy), "a heavier drone sinks to {heavy}");
    assert!(strong > 1.5, "stronger rotors climb to {strong}");
    // Twice the gust rate: more gust steps over the same seeds.
    let gusty_steps = |gust_rate: f64| {
        let mut env = Drone::new(DroneConfig {
            dynamics: DynamicsFactors { gust_rate, ..DynamicsFactors::default() },
            ..DroneConfig::default()
        })
        .unwrap();
        let mut n = 0;
        for seed in 0..20 {
            env.reset(Some(seed));
            for _ in 0..250 {
                let w = env.wind_velocity();
                n += usize::from(w[1] < -0.6);
                if env.step(&[0.0, 0.0]).unwrap().done() {
                    break;
                }
            }
        }
        n
    };
    let (once, twice) = (gusty_steps(1.0), gusty_steps(2.0));
    assert!(twice as f64 > 1.5 * once as f64, "gust steps {once} at the nominal rate, {twice} at twice it");
}

#[test]
fn domain_randomization_draws_each_training_episode_and_spares_evaluation() {
    use tailsafe_envs::EnvMode;
    use tailsafe_envs::drone::{DynamicsFactors, DynamicsRandomization};
    let r = DynamicsRandomization { mass: [0.9, 1.3], gust_rate: [0.5, 2.0], ..DynamicsRandomization::default() };
    let cfg = DroneConfig { randomization: Some(r.clone()), ..DroneConfig::default() };
    let mut env = Drone::new(cfg.clone()).unwrap();
    let mut masses = Vec::new();
    for seed in 0..30 {
        env.reset(Some(seed));
        let f = env.dynamics();
        assert!((0.9..=1.3).contains(&f.mass) && (0.5..=2.0).contains(&f.gust_rate), "{f:?}");
        assert_eq!((f.thrust, f.drag, f.gust_strength), (1.0, 1.0, 1.0));
        masses.push(f.mass);
    }
    assert!(masses.iter().any(|m| *m < 1.0) && masses.iter().any(|m| *m > 1.2), "{masses:?}");
    // Seeded: the same seed draws the same factors and the same episode.
    let mut again = Drone::new(cfg.clone()).unwrap();
    again.reset(Some(7));
    env.reset(Some(7));
    assert_eq!(env.dynamics(), again.dynamics());
    assert_eq!(env.step(&[0.1, -0.1]).unwrap(), again.step(&[0.1, -0.1]).unwrap());
    // Evaluation resets keep the configured dynamics, unless asked to randomise too.
    env.set_mode(EnvMode::Test);
    env.reset(Some(7));
    assert_eq!(env.dynamics(), DynamicsFactors::default());
    let mut both = Drone::new(DroneConfig {
        randomization: Some(DynamicsRandomization { in_evaluation: true, ..r }),
        ..DroneConfig::default()
    })
    .unwrap();
    both.set_mode(EnvMode::Test);
    both.reset(Some(7));
    assert_eq!(both.dynamics(), again.dynamics());
    // Bad ranges and factors name the field.
    let bad = DroneConfig {
        randomization: Some(DynamicsRandomization { drag: [1.5, 0.5], ..DynamicsRandomization::default() }),
        ..DroneConfig::default()
    };
    let err = Drone::new(bad).unwrap_err().to_string();
    assert!(err.contains("randomization.drag") && err.contains("[1.5, 0.5]"), "{err}");
    let bad =
        DroneConfig { dynamics: DynamicsFactors { mass: 0.0, ..DynamicsFactors::default() }, ..DroneConfig::default() };
    assert!(Drone::new(bad).unwrap_err().to_string().contains("dynamics.mass"));
}

#[test]
fn a_fixed_set_of_k_dynamics_samples_is_shared_and_reported_per_step() {
    use tailsafe_envs::drone::DynamicsRandomization;
    let r = DynamicsRandomization {
        mass: [0.8, 1.4],
        samples: Some(3),
        samples_seed: 9,
        ..DynamicsRandomization::default()
    };
    let fixed = r.fixed_samples();
    assert_eq!(fixed.len(), 3);
    assert!(fixed.windows(2).all(|w| w[0] != w[1]), "{fixed:?}");
    let cfg = DroneConfig { randomization: Some(r), ..DroneConfig::default() };
    let (mut a, mut b) = (Drone::new(cfg.clone()).unwrap(), Drone::new(cfg).unwrap());
    let mut seen = [0usize; 3];
    for seed in 0..40 {
        a.reset(Some(seed));
        b.reset(Some(seed + 1000));
        for env in [&a, &b] {
            let k = env.dynamics_sample().expect("a sample index");
            assert_eq!(env.dynamics(), fixed[k], "both environments fly the same K drones");
        }
        let k = a.dynamics_sample().unwrap();
        seen[k] += 1;
        assert_eq!(a.step(&[0.0, 0.0]).unwrap().info.dynamics, Some(k));
    }
    assert!(seen.iter().all(|n| *n >= 5), "{seen:?}");
    a.set_mode(tailsafe_envs::EnvMode::Test);
    a.reset(Some(1));
    assert_eq!(a.dynamics_sample(), None, "evaluation flies the nominal drone");
}
