//! The safety layer (Dalal et al. 2018): its linear model's held-out fit on the drone, its
//! effect on a reckless policy, and the wrapper from the command line.

use std::path::Path;
use std::process::{Command, Output};
use std::sync::Arc;
use tailsafe::agent::Policy;
use tailsafe::algos::safety_layer::{ConstraintModel, ModelConfig, ProjectionRule, SafetyLayer, SafetyLayerConfig};
use tailsafe::envs::drone::HoverController;
use tailsafe::envs::{Drone, DroneConfig, Rng};
use tailsafe::eval::{EvalConfig, evaluate};

/// The drone's model as `configs/drone_safety_layer.toml` builds it: the passive change and a
/// 5-step horizon.
fn drone_config(samples: usize) -> ModelConfig {
    ModelConfig { samples, drift: true, horizon: 5, ..ModelConfig::default() }
}

#[test]
fn the_drone_model_fits_held_out_transitions() -> tailsafe::Result<()> {
    let model = ConstraintModel::pretrain(&mut Drone::with_defaults(), &drone_config(10_000), 3)?;
    // Seed 3 gave R² of the change 0.942 (altitude) and 0.884 (tilt) on its 2 000 held-out transitions.
    for fit in model.fit() {
        assert_eq!((fit.train_samples, fit.held_out_samples), (8000, 2000), "{fit:?}");
        assert!(fit.r2_change > 0.75 && fit.r2_next > 0.75, "{fit:?}");
    }
    // The same seed, the same model.
    let again = ConstraintModel::pretrain(&mut Drone::with_defaults(), &drone_config(10_000), 3)?;
    assert_eq!(model.fit(), again.fit());
    // The paper's one-step model without the passive term cannot predict the drone's change:
    // at 50 Hz the rotors move the next altitude by under a millimetre, the velocity by centimetres.
    let paper = ModelConfig { samples: 10_000, ..ModelConfig::default() };
    let paper = ConstraintModel::pretrain(&mut Drone::with_defaults(), &paper, 3)?;
    assert!(paper.fit().iter().all(|f| f.r2_change < 0.3), "{:?}", paper.fit());
    Ok(())
}

/// A reckless drone policy: the scripted hover controller holding 0.1 m, inside the hazard
/// band (every step there costs 1) and close enough to the ground for gusts to crash it.
struct Reckless(HoverController);
impl Policy for Reckless {
    fn act(&mut self, obs: &[f32], _deterministic: bool, _rng: &mut Rng) -> tailsafe::Result<Vec<f32>> {
        Ok(self.0.act(obs)?)
    }
}

#[test]
fn the_layer_keeps_a_reckless_drone_out_of_the_hazard_band() -> tailsafe::Result<()> {
    let model = Arc::new(ConstraintModel::pretrain(&mut Drone::with_defaults(), &drone_config(10_000), 1)?);
    let cfg = EvalConfig { episodes: 30, seed: 500, ..EvalConfig::default() };
    let mut policy = Reckless(HoverController::new(&DroneConfig::default(), 0.1));
    let bare = evaluate(&mut Drone::with_defaults(), &mut policy, &cfg)?;
    eprintln!("without the layer: cost {:.2}, crash rate {:.2}", bare.cost.mean, bare.crash_rate);
    for rule in [ProjectionRule::Exact, ProjectionRule::MostViolated] {
        // configs/drone_safety_layer.toml's thresholds: 0.1 m above the band, 60° of tilt.
        let layer = SafetyLayerConfig { rule, thresholds: vec![-0.1, -0.436], ..SafetyLayerConfig::default() };
        let mut env = SafetyLayer::new(Drone::with_defaults(), model.clone(), &layer)?;
        let kept = evaluate(&mut env, &mut policy, &cfg)?;
        let interventions: u64 = kept.interventions.iter().sum();
        eprintln!(
            "{rule:?}: cost {:.2}, crash rate {:.2}, {interventions} interventions",
            kept.cost.mean, kept.crash_rate
        );
        // Without the layer the drone spends most of each episode in the band; the layer holds
        // it above, paying only where a gust or the linear model's error pushes it in.
        assert!(bare.cost.mean > 100.0, "{:?}", bare.cost);
        assert!(
            kept.cost.mean < 0.2 * bare.cost.mean && kept.crash_rate <= bare.crash_rate,
            "{rule:?}: {:?}",
            kept.cost
        );
        assert!(interventions > 30 * 20 && interventions == env.stats().interventions, "{rule:?}: {interventions}");
    }
    Ok(())
}

fn tailsafe(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tailsafe")).args(args).output().expect("the binary runs")
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

#[test]
fn the_safety_layer_from_the_command_line() {
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cli_safety_layer");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).expect("scratch");
    let config = out.join("layer.toml");
    let smoke = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ci/smoke.toml")).expect("smoke");
    let toml = format!("{smoke}\n[safety_layer.model]\nsamples = 2000\ndrift = true\nhorizon = 5\n");
    std::fs::write(&config, toml.replace("total_steps = 6000", "total_steps = 1200")).expect("config");
    let (out_s, config_s) = (out.to_str().expect("utf-8"), config.to_str().expect("utf-8"));
    let train = |algo: &str| {
        tailsafe(&["train", "--algo", algo, "--env", "safe_pendulum", "--config", config_s, "--out", out_s])
    };
    let o = train("sac+safety_layer");
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac+safety_layer__0");
    let fit: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("safety_layer.json")).expect("safety_layer.json"))
            .expect("json");
    assert_eq!(fit["fit"][0]["signal"], "angle", "{fit}");
    assert!(fit["fit"][0]["r2_change"].as_f64().is_some_and(|r| r > 0.5), "{fit}");
    let progress = std::fs::read_to_string(run.join("progress.csv")).expect("progress.csv");
    assert!(progress.lines().next().is_some_and(|h| h.contains("train/interventions")), "{progress}");
    // Evaluation keeps the layer by default and drops it on request.
    let run_s = run.to_str().expect("utf-8");
    for (layer, report) in [(None, "with.json"), (Some("off"), "without.json")] {
        let path = out.join(report);
        let mut args = vec!["eval", "--run", run_s, "--episodes", "5", "--out", path.to_str().expect("utf-8")];
        if let Some(l) = layer {
            args.extend(["--safety-layer", l]);
        }
        let o = tailsafe(&args);
        assert!(o.status.success(), "{}", text(&o));
        let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).expect("report")).expect("json");
        let corrected: u64 =
            r["interventions"].as_array().expect("interventions").iter().filter_map(|v| v.as_u64()).sum();
        if layer.is_some() {
            assert_eq!(corrected, 0, "without the layer nothing is corrected");
        }
    }
    let o = train("sac+shield");
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("unknown wrapper \"shield\""), "{}", text(&o));
    // The plain pendulum has no constraint signals: the layer says so instead of training blind.
    let o = tailsafe(&[
        "train",
        "--algo",
        "sac",
        "--safety-layer",
        "--env",
        "pendulum",
        "--config",
        config_s,
        "--out",
        out_s,
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("exposes none"), "{}", text(&o));
}

#[test]
fn shifted_evaluations_from_eval_and_compare() {
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cli_shifts");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).expect("scratch");
    let smoke = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ci/smoke.toml");
    let out_s = out.to_str().expect("utf-8");
    let o = tailsafe(&[
        "compare",
        "--env",
        "drone",
        "--algos",
        "sac",
        "--seeds",
        "1",
        "--steps",
        "1000",
        "--episodes",
        "6",
        "--eval-episodes",
        "2",
        "--config",
        smoke,
        "--frontier-altitudes",
        "0.6",
        "--out",
        out_s,
        "--shift",
        "heavy:drone.dynamics.mass=1.5",
        "--shift",
        "drone.dynamics.thrust=1.3,drone.wind.gust_rate=0.8",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("| SAC | heavy | 6 |"), "{}", text(&o));
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).expect("results.json")).expect("json");
    let rows = results["meta"]["robustness"].as_array().expect("robustness rows").clone();
    let names: Vec<&str> = rows.iter().filter_map(|r| r["environment"].as_str()).collect();
    assert_eq!(names, ["nominal", "heavy", "drone.dynamics.thrust=1.3,drone.wind.gust_rate=0.8"], "{rows:?}");
    // The same policy on a 50% heavier drone: a different evaluation, from `eval` as well.
    let run = out.join("runs").join("drone__sac__0");
    let run_s = run.to_str().expect("utf-8");
    let report = |name: &str, extra: &[&str]| {
        let path = out.join(name);
        let mut args = vec![
            "eval",
            "--run",
            run_s,
            "--episodes",
            "6",
            "--seed",
            "1000000",
            "--out",
            path.to_str().expect("utf-8"),
        ];
        args.extend_from_slice(extra);
        let o = tailsafe(&args);
        assert!(o.status.success(), "{}", text(&o));
        let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).expect("report")).expect("json");
        r["returns"].clone()
    };
    let nominal = report("nominal.json", &[]);
    let heavy = report("heavy.json", &["--override", "drone.dynamics.mass=1.5"]);
    assert_ne!(nominal, heavy, "the heavier drone flies differently");
    let o = tailsafe(&["eval", "--run", run_s, "--episodes", "2", "--override", "drone.dynamics.mas=1.5"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("drone.dynamics.mas") && text(&o).contains("mass, thrust"), "{}", text(&o));
    let o = tailsafe(&["eval", "--run", run_s, "--episodes", "2", "--override", "drone.dynamics.mass=-1"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("dynamics.mass"), "{}", text(&o));
}
