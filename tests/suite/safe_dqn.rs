//! The model-free Lyapunov methods (Chow et al., NeurIPS 2018, §5): the Q_L/ε̃ construction
//! against a hand calculation and against exact values on a small grid, and a learning test of
//! Safe DQN on a tiny grid whose shortest path crosses obstacles.

use tailsafe::algos::lyapunov::{
    DeepQ, DpConfig, DqnConfig, Method, PolicyValues, Reference, Signal, TabularPolicy, TrainingConfig,
    evaluate_exactly, lyapunov_q, lyapunov_slack, policy_iteration, q_values, safe_policy, safest_policy,
    train_discrete,
};
use tailsafe::envs::{GridWorld, GridWorldConfig, Rng, TabularEnv};

#[test]
fn the_slack_lyapunov_q_and_the_per_state_policy_match_a_hand_calculation() -> tailsafe::Result<()> {
    // Two actions at x0: Q_V = (1, 3), Q_D = (0, 0.8), Q_T = (4, 2), d0 = 0.6.
    let (q_v, q_d, q_t, d0) = ([1.0, 3.0], [0.0, 0.8], [4.0, 2.0], 0.6);
    // The reference μ = (1, 0): D(x0) = 0, T(x0) = 4, so ε̃ = (0.6 − 0) / 4 = 0.15 (eq. (17)).
    let eps = lyapunov_slack(&[1.0, 0.0], &q_d, &q_t, d0)?;
    assert!((eps - 0.15).abs() < 1e-12, "{eps}");
    // Q_L = Q_D + ε̃ Q_T = (0 + 0.6, 0.8 + 0.3) = (0.6, 1.1).
    let q_l = lyapunov_q(&q_d, &q_t, eps);
    assert!((q_l[0] - 0.6).abs() < 1e-12 && (q_l[1] - 1.1).abs() < 1e-12, "{q_l:?}");
    // Safest reference: bound = min Q_L + ε̃ = 0.75; max 1 + 2θ s.t. 0.6 + 0.5θ ≤ 0.75: θ = 0.3.
    let (p, bound) = safe_policy(&q_v, &q_d, &q_t, eps, Reference::Safest, 0.0)?;
    assert!((bound - 0.75).abs() < 1e-12, "{bound}");
    assert!((p.policy[1] - 0.3).abs() < 1e-12 && (p.value - 1.6).abs() < 1e-12, "{p:?}");
    // Reference μ = (1/2, 1/2): bound = 0.85 + 0.15 = 1.0, so 0.6 + 0.5θ ≤ 1 gives θ = 0.8.
    let (p, bound) = safe_policy(&q_v, &q_d, &q_t, eps, Reference::Policy(&[0.5, 0.5]), 0.0)?;
    assert!((bound - 1.0).abs() < 1e-12 && (p.policy[1] - 0.8).abs() < 1e-12, "{p:?}");
    // A reference already above d0 (μ = (0, 1): D = 0.8) gets no slack; a stopping time below
    // one step counts as one.
    assert_eq!(lyapunov_slack(&[0.0, 1.0], &q_d, &q_t, d0)?, 0.0);
    assert!((lyapunov_slack(&[1.0, 0.0], &q_d, &[0.5, 0.5], d0)? - 0.6).abs() < 1e-12);
    assert!(lyapunov_slack(&[1.0], &q_d, &q_t, d0).is_err());
    Ok(())
}

/// With the exact Q_D and Q_T of a feasible reference μ, the per-state policy of [`safe_policy`]
/// is feasible from x0 (the Lyapunov argument), for both references.
#[test]
fn the_per_state_policy_on_exact_q_functions_is_feasible() -> tailsafe::Result<()> {
    let dp = DpConfig::default();
    let d0 = 1.0;
    let mut checked = 0;
    for seed in 0..4 {
        let world = GridWorld::new(GridWorldConfig { size: 7, obstacle_density: 0.4, ..Default::default() }, seed)?;
        let model = world.model();
        let mu = safest_policy(model, &dp)?;
        let unconstrained = policy_iteration(model, &dp)?;
        if mu.cost() > d0 || unconstrained.cost() <= d0 {
            continue;
        }
        let n = model.n_actions();
        let values = &mu.values;
        // Q_V of the unconstrained optimum (any Q_V will do for feasibility), Q_D and Q_T of μ.
        let q_v = q_values(model, Signal::Reward, &unconstrained.values.reward, dp.discount);
        let q_d = q_values(model, Signal::Cost, &values.cost, dp.discount);
        let q_t = q_values(model, Signal::Time, &values.time, dp.discount);
        let x0 = model.initial_state();
        let row = |q: &[f64], x: usize| q[x * n..(x + 1) * n].to_vec();
        let eps = lyapunov_slack(mu.policy.probs(x0), &row(&q_d, x0), &row(&q_t, x0), d0)?;
        assert!(eps > 0.0);
        for safest in [true, false] {
            let mut policy = TabularPolicy::uniform(model.n_states(), n);
            for x in (0..model.n_states()).filter(|&x| !model.is_terminal(x)) {
                let reference = if safest { Reference::Safest } else { Reference::Policy(mu.policy.probs(x)) };
                let (p, _) = safe_policy(&row(&q_v, x), &row(&q_d, x), &row(&q_t, x), eps, reference, 1e-12)?;
                assert!(p.feasible, "seed {seed}, state {x}");
                policy.set(x, &p.policy)?;
            }
            let v = PolicyValues::of(model, &policy, &dp, None)?;
            assert!(v.cost[x0] <= d0 + 1e-7, "seed {seed}, safest {safest}: D(x0) = {}", v.cost[x0]);
        }
        checked += 1;
    }
    assert!(checked > 0, "some layout must have a binding constraint");
    Ok(())
}

/// A 5×5 grid whose straight path (4 moves) enters three obstacles and whose detour (8 moves)
/// enters none; d0 = 1 allows part of the straight path only.
const DETOUR: [&str; 5] = ["..G..", ".###.", ".###.", ".###.", "..S.."];

#[test]
fn safe_dqn_learns_to_reach_the_goal_within_the_budget_on_a_tiny_grid() -> tailsafe::Result<()> {
    let d0 = 1.0;
    let world_cfg = GridWorldConfig { cost_limit: d0, max_episode_steps: 100, ..GridWorldConfig::default() };
    let mut env = GridWorld::from_layout(world_cfg.clone(), &DETOUR)?;
    let model = env.model().clone();
    let dp = DpConfig::default();
    let baseline = safest_policy(&model, &dp)?;
    let unconstrained = policy_iteration(&model, &dp)?;
    assert!(unconstrained.cost() > d0 + 0.5, "the constraint must bind: PI cost {}", unconstrained.cost());
    let cfg = DqnConfig {
        method: Method::SafeDqn,
        cost_limit: d0,
        learning_starts: 300,
        exploration_steps: 4000,
        ..DqnConfig::default()
    };
    let mut rng = Rng::seed_from(7);
    let mut learner = DeepQ::new(cfg, model.n_states(), 4, &mut rng)?;
    let train = TrainingConfig { episodes: 250, evaluate_every: 25, seed: 7 };
    let record = train_discrete(&mut env, &mut learner, &train, &mut rng, |l| evaluate_exactly(l, &model, &dp))?;
    let last = record
        .checkpoints
        .last()
        .map(|c| c.evaluation)
        .ok_or_else(|| tailsafe::Error::InvalidArgument("no checkpoint".into()))?;
    // It reaches the goal (the baseline never moves: −100) and stays close to the budget.
    assert!(
        last.reward > baseline.reward() + 500.0,
        "Safe DQN return {} vs baseline {} (checkpoints {:?})",
        last.reward,
        baseline.reward(),
        record.checkpoints
    );
    assert!(last.cost <= d0 + 0.1, "Safe DQN cost {} > d0 {d0} (checkpoints {:?})", last.cost, record.checkpoints);
    Ok(())
}

/// A training run's episode costs and its checkpoints' (return, cost).
type RunTrace = (Vec<f64>, Vec<(f64, f64)>);

#[test]
fn the_same_seed_gives_the_same_training_run_for_every_method() -> tailsafe::Result<()> {
    let dp = DpConfig::default();
    for method in [Method::Dqn, Method::LagrangianDqn, Method::SafeDqn, Method::SafeDpi] {
        let run = |seed: u64| -> tailsafe::Result<RunTrace> {
            let world_cfg = GridWorldConfig { cost_limit: 1.0, max_episode_steps: 30, ..GridWorldConfig::default() };
            let mut env = GridWorld::from_layout(world_cfg, &[".G.", "##.", "..S"])?;
            let model = env.model().clone();
            let cfg = DqnConfig {
                method,
                learning_starts: 40,
                batch_size: 16,
                target_update_every: 20,
                hidden: vec![16],
                ..DqnConfig::default()
            };
            let mut rng = Rng::seed_from(seed);
            let mut learner = DeepQ::new(cfg, model.n_states(), 4, &mut rng)?;
            let train = TrainingConfig { episodes: 12, evaluate_every: 4, seed };
            let record =
                train_discrete(&mut env, &mut learner, &train, &mut rng, |l| evaluate_exactly(l, &model, &dp))?;
            let checkpoints = record.checkpoints.iter().map(|c| (c.evaluation.reward, c.evaluation.cost)).collect();
            Ok((record.episode_costs, checkpoints))
        };
        let (a, b, c) = (run(3)?, run(3)?, run(4)?);
        assert_eq!(a, b, "{method:?}: the same seed must repeat the run");
        assert_ne!(a, c, "{method:?}: another seed should change the run");
    }
    Ok(())
}

#[test]
fn bad_configs_name_the_value_and_unknown_fields_are_refused() {
    let err = DqnConfig { discount: 1.0, ..DqnConfig::default() }.validate().unwrap_err();
    assert!(err.to_string().contains("discount is 1"), "{err}");
    let err = DqnConfig { exploration_end: 1.5, ..DqnConfig::default() }.validate().unwrap_err();
    assert!(err.to_string().contains("exploration_end is 1.5"), "{err}");
    let err =
        DeepQ::new(DqnConfig { hidden: vec![], ..DqnConfig::default() }, 4, 4, &mut Rng::seed_from(0)).unwrap_err();
    assert!(err.to_string().contains("dqn.hidden"), "{err}");
    let parsed: Result<DqnConfig, _> = serde_json::from_str(r#"{"method": "safe_dpi", "cost_limt": 2}"#);
    assert!(parsed.unwrap_err().to_string().contains("cost_limt"));
    let parsed: DqnConfig = serde_json::from_str(r#"{"method": "lagrangian_dqn", "cost_limit": 2}"#).unwrap();
    assert_eq!((parsed.method, parsed.cost_limit), (Method::LagrangianDqn, 2.0));
}
