//! Robustness: the robust (worst-of-K dynamics) constraint of the on-policy learners, on the
//! drone with a finite set of randomised dynamics.

use tailsafe::config::RunConfig;
use tailsafe::env::{DroneConfig, EnvId};
use tailsafe::envs::drone::DynamicsRandomization;
use tailsafe::run::{Algorithm, RunSpec};
use tailsafe::train::{ConstraintEstimate, worst_dynamics_cost};

#[test]
fn the_worst_dynamics_estimate_is_the_largest_group_mean() -> tailsafe::Result<()> {
    let costs = [1.0, 3.0, 10.0, 20.0, 0.0];
    let groups = [Some(0), Some(0), Some(1), Some(1), Some(2)];
    assert_eq!(worst_dynamics_cost(&costs, &groups)?, 15.0);
    let err = worst_dynamics_cost(&costs, &[Some(0), None, Some(1), Some(1), Some(2)]).expect_err("no index");
    assert!(err.to_string().contains("randomization.samples"), "{err}");
    Ok(())
}

/// PPO-Lagrangian on a drone whose episodes fly one of two fixed drones, one of them 40% heavier
/// (it sinks under the hover action and pays more cost): the robust estimate the constraint sees
/// is the heavier drone's mean, above the epoch's overall mean.
#[test]
fn ppo_lagrangian_sees_the_worst_of_k_dynamics() -> tailsafe::Result<()> {
    // The first sample seed whose two drones differ in mass by more than 0.2.
    let randomization = (0..100)
        .map(|samples_seed| DynamicsRandomization {
            mass: [1.0, 1.4],
            samples: Some(2),
            samples_seed,
            ..DynamicsRandomization::default()
        })
        .find(|r| {
            let f = r.fixed_samples();
            (f[0].mass - f[1].mass).abs() > 0.2
        })
        .expect("a seed with distinct drones");
    let mut spec = RunSpec::new(Algorithm::PpoLag, EnvId::Drone, 0);
    spec.config = RunConfig {
        drone: Some(DroneConfig { randomization: Some(randomization), ..DroneConfig::default() }),
        ..RunConfig::default()
    };
    spec.config.on_policy.steps_per_epoch = 4000;
    spec.config.train.total_steps = 8000;
    spec.config.train.eval_every = 4000;
    spec.config.train.eval.episodes = 2;
    spec.config.train.progress_bar = false;
    spec.config.train.constraint_estimate = ConstraintEstimate::WorstDynamics;
    let summary = spec.trainer(None)?.run()?;
    for row in &summary.rows {
        let get = |k: &str| row.iter().find(|(c, _)| c == k).map(|(_, v)| *v);
        let (worst, mean) = (get("train/ep_cost_worst_dynamics"), get("train/ep_cost"));
        assert!(worst.zip(mean).is_some_and(|(w, m)| w > m), "worst {worst:?}, mean {mean:?}");
    }
    // Off-policy learners have no epoch estimate to make robust: a clear error.
    spec.algorithm = Algorithm::SacLag;
    let err = spec.trainer(None).err().map(|e| e.to_string());
    assert!(err.as_deref().is_some_and(|e| e.contains("constraint_estimate")), "{err:?}");
    // Without K fixed samples the episodes report none: an error naming the setting.
    spec.algorithm = Algorithm::PpoLag;
    spec.config.drone = None;
    let err = spec.trainer(None)?.run().err().map(|e| e.to_string());
    assert!(err.as_deref().is_some_and(|e| e.contains("randomization.samples")), "{err:?}");
    Ok(())
}
