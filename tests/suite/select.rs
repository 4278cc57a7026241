#![cfg(feature = "training")]
//! Choosing a run's policy among its snapshots on validation episodes (`[train.select]`,
//! `tailsafe::select`): the chosen policy is the candidate the rule names and behaves as it
//! did when it was validated; the run folder loads it (or the last policy on request); resuming
//! continues the selection exactly; bad settings are errors that name them.

use std::path::{Path, PathBuf};
use tailsafe::algos::cvar_sac::{EpisodeCvarConfig, EstimateSource};
use tailsafe::algos::sac::{Entropy, SacConfig};
use tailsafe::config::RunConfig;
use tailsafe::env::EnvId;
use tailsafe::eval::{EvalConfig, evaluate};
use tailsafe::risk::{EpisodeWindow, RiskLevel, TailStatsConfig};
use tailsafe::run::{Algorithm, RunSpec};
use tailsafe::select::{Candidate, PolicyChoice, SelectConfig, Selection};
use tailsafe::train::TrainConfig;

fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("select-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// The validation episodes of the runs below.
fn select(margin: f64) -> SelectConfig {
    SelectConfig { from: 500, every: 300, episodes: 4, seed: 3_000_000, risk_level: None, margin }
}

/// A small SAC-Lagrangian run on the SafePendulum (d = 30) that selects among its snapshots.
fn spec(total_steps: u64, margin: f64) -> RunSpec {
    let mut spec = RunSpec::new(Algorithm::SacLag, EnvId::SafePendulum, 3);
    spec.config.sac = SacConfig {
        hidden: vec![16, 16],
        batch_size: 32,
        buffer_size: 5_000,
        learning_starts: 150,
        train_every: 2,
        threads: 1,
        ..SacConfig::default()
    };
    spec.config.train = TrainConfig {
        total_steps,
        eval_every: 400,
        eval: EvalConfig {
            episodes: 2,
            tail: TailStatsConfig { bootstrap_resamples: 0, ..TailStatsConfig::default() },
            ..EvalConfig::default()
        },
        progress_bar: false,
        select: Some(select(margin)),
        ..TrainConfig::default()
    };
    spec
}

/// The candidate the rule names, derived here from the candidates alone: the highest mean
/// return among the qualified ones (the later at a tie), else the lowest CVaR (the earlier).
fn rule(candidates: &[Candidate]) -> usize {
    let qualified: Vec<usize> = (0..candidates.len()).filter(|&i| candidates[i].qualified).collect();
    if qualified.is_empty() {
        (0..candidates.len()).rev().min_by(|&a, &b| candidates[a].cvar.total_cmp(&candidates[b].cvar)).expect("one")
    } else {
        qualified.into_iter().max_by(|&a, &b| candidates[a].ret.total_cmp(&candidates[b].ret)).expect("one")
    }
}

/// The episodes of `select`'s validations, written out here rather than taken from
/// `SelectConfig::validation_eval`, so that the tests check the trainer's use of them.
fn validation_episodes() -> EvalConfig {
    EvalConfig {
        episodes: 4,
        seed: 3_000_000,
        tail: TailStatsConfig { bootstrap_resamples: 0, ..TailStatsConfig::default() },
        ..EvalConfig::default()
    }
}

/// The validation evaluation of `choice` from `dir`: (mean return, CVaR_0.1).
fn validate(spec: &RunSpec, dir: &Path, choice: PolicyChoice) -> (f64, f64) {
    let (mut env, mut learner) = spec.load_policy(dir, &[], choice).expect("load the policy");
    let report = evaluate(env.as_mut(), learner.as_mut(), &validation_episodes()).expect("evaluate");
    (report.ret.mean, tailsafe::risk::cvar(&report.costs, 0.1).expect("cvar"))
}

#[test]
fn the_run_keeps_the_candidate_the_rule_names_and_it_flies_as_validated() {
    for margin in [0.0, 30.0] {
        let dir = scratch(&format!("rule-{margin}"));
        let s = spec(1_350, margin);
        let mut trainer = s.trainer(Some(&dir)).expect("trainer");
        let summary = trainer.run().expect("run");
        let selection = summary.selection.expect("a selection");
        let steps: Vec<u64> = selection.candidates.iter().map(|c| c.step).collect();
        assert_eq!(steps, [500, 800, 1_100, 1_350], "every 300 steps from 500, and the last step");
        let level = 30.0 - margin;
        for c in &selection.candidates {
            assert_eq!(c.qualified, c.cvar <= level, "candidate at {}: CVaR {} against {level}", c.step, c.cvar);
        }
        let chosen = selection.chosen.expect("a chosen candidate");
        eprintln!("margin {margin}: chose step {} of {:?}", selection.candidates[chosen].step, selection.candidates);
        assert_eq!(chosen, rule(&selection.candidates), "margin {margin}: {:?}", selection.candidates);
        // The chosen policy, loaded from the run folder, flies the validation episodes exactly as
        // it did when it was chosen; the last policy flies them as the last candidate did.
        let c = &selection.candidates[chosen];
        assert_eq!(validate(&s, &dir, PolicyChoice::Selected), (c.ret, c.cvar), "the selected policy");
        let last = selection.candidates.last().expect("a last candidate");
        assert_eq!(validate(&s, &dir, PolicyChoice::Last), (last.ret, last.cvar), "the last policy");
        // The run's final evaluation (eval.json) is the chosen policy's, and the trainer now holds it.
        let (mut env, mut learner) = s.load_learner(&dir).expect("load");
        let again = evaluate(env.as_mut(), learner.as_mut(), &s.train_config().eval).expect("evaluate");
        assert_eq!(again, summary.final_eval, "eval.json is the selected policy's");
        let held = evaluate(env.as_mut(), trainer.learner_mut(), &s.train_config().eval).expect("evaluate");
        assert_eq!(held, summary.final_eval, "the trainer holds the selected policy");
        // The run folder records it.
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("selection.json")).expect("selection.json")).expect("json");
        assert_eq!(json["level"], serde_json::json!(level));
        let recorded: Selection = serde_json::from_value(json["selection"].clone()).expect("a selection");
        assert_eq!(recorded.candidates, selection.candidates);
        let rows = tailsafe::train::read_progress(&dir.join("progress.csv")).expect("progress.csv");
        let last_row = rows.last().expect("a row");
        let column = |k: &str| last_row.iter().find(|(key, _)| key == k).map(|(_, v)| *v);
        let crashes: u64 = selection.candidates.iter().map(|c| c.crashes).sum();
        assert_eq!(column("select/validation_crashes"), Some(crashes as f64));
        assert_eq!(column("select/chosen_step"), Some(c.step as f64));
        // A finished trainer that holds the selected policy neither trains nor checkpoints.
        let err = trainer.checkpoint().expect_err("no checkpoint").to_string();
        assert!(err.contains("selected policy"), "{err}");
        let err = trainer.run_until(2_000).expect_err("no training").to_string();
        assert!(err.contains("resume"), "{err}");
        drop(trainer);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// `first` run to its end in a folder `name`, then resumed to 1 350 steps, equals the
/// uninterrupted run in `whole`: candidates, chosen policy, rows and final evaluation.
fn assert_resumes_as(whole: &Path, first: &RunSpec, name: &str) {
    let split = scratch(name);
    first.trainer(Some(&split)).and_then(|mut t| t.run()).expect("first part");
    first.resume(&split, Some(1_350)).and_then(|mut t| t.run()).expect("second part");
    for file in ["selection.json", "eval.json"] {
        let read = |d: &Path| std::fs::read(d.join(file)).expect("file");
        assert!(read(&split) == read(whole), "{file} of {name}");
    }
    let rows = crate::resume::rows;
    assert_eq!(rows(&split), rows(whole), "progress rows of {name}");
    let _ = std::fs::remove_dir_all(&split);
}

#[test]
fn resuming_continues_the_selection_exactly() {
    // Rows every 400 steps, candidates at 500, 800, 1100 (the row at 400 has no chosen step).
    // Stopped at a step off the candidates' schedule (mid-episode at 733; at 1200, on the rows'
    // schedule: the final candidate must be left out of the checkpoint, and out of the kept
    // row's select/* cells) or on it (1100), and resumed to the end, the run equals the
    // uninterrupted one: candidates, chosen policy, rows and final evaluation.
    let whole = scratch("whole");
    spec(1_350, 0.0).trainer(Some(&whole)).and_then(|mut t| t.run()).expect("uninterrupted run");
    for stop in [733, 1_100, 1_200] {
        assert_resumes_as(&whole, &spec(stop, 0.0), &format!("split-{stop}"));
    }
    let _ = std::fs::remove_dir_all(&whole);
}

#[test]
fn bad_selection_settings_are_errors_that_name_them() {
    let err = |s: RunSpec| s.trainer(None).expect_err("invalid").to_string();
    let mut s = spec(600, 0.0);
    s.config.train.select = Some(SelectConfig { seed: 10_001, ..select(0.0) });
    assert!(err(s).contains("overlap the evaluation's"), "validation episodes that are evaluation episodes");
    let mut s = spec(600, 0.0);
    s.config.train.select = Some(SelectConfig { every: 0, ..select(0.0) });
    assert!(err(s).contains("select.every = 0"));
    let s = spec(600, 31.0);
    assert!(err(s).contains("select.margin = 31 exceeds the cost limit d = 30"));
    // A trainer built without a run spec must be told α and d.
    let s = spec(600, 0.0);
    let env = s.make_env().expect("env");
    let learner = s.learner(env.as_ref()).expect("learner");
    let train = TrainConfig { select: Some(select(0.0)), ..TrainConfig::default() };
    let e = tailsafe::train::Trainer::new(
        tailsafe::env::SafePendulum::new(),
        tailsafe::env::SafePendulum::new(),
        learner,
        train.clone(),
        None,
    )
    .expect_err("no α")
    .to_string();
    assert!(e.contains("risk_level is not set"), "{e}");
    let learner = s.learner(env.as_ref()).expect("learner");
    let with_alpha = TrainConfig {
        select: Some(SelectConfig { risk_level: Some(RiskLevel::TENTH), ..select(0.0) }),
        ..TrainConfig::default()
    };
    let e = tailsafe::train::Trainer::new(
        tailsafe::env::SafePendulum::new(),
        tailsafe::env::SafePendulum::new(),
        learner,
        with_alpha,
        None,
    )
    .expect_err("no d")
    .to_string();
    assert!(e.contains("cost limit d"), "{e}");
    // An unknown key in the section is refused, naming it.
    let e = RunConfig::from_toml_str("[train.select]\nfrom = 10\nevery_steps = 5\n", None).expect_err("unknown key");
    assert!(e.to_string().contains("every_steps"), "{e}");
    // The comparison refuses validation episodes that are its final evaluation's.
    let mut cfg = tailsafe::compare::ComparisonConfig::new(EnvId::SafePendulum);
    cfg.config.train.select = Some(SelectConfig { seed: 1_000_400, ..select(0.0) });
    let e = cfg.validate().expect_err("overlap").to_string();
    assert!(e.contains("overlap the final evaluation"), "{e}");
}

/// `spec`'s run as CVaR-SAC whose multiplier follows the validations
/// (`[sac.episode_constraint] estimate_from = "validation"`).
fn validated_spec(total_steps: u64) -> RunSpec {
    let mut s = spec(total_steps, 0.0);
    s.algorithm = Algorithm::CvarSac;
    s.config.sac.episode_constraint = Some(EpisodeCvarConfig {
        window: 10,
        probe_every: 2,
        estimate_from: EstimateSource::Validation,
        ..EpisodeCvarConfig::default()
    });
    s
}

#[test]
fn a_multiplier_that_follows_validations_holds_the_latest_one_and_resumes_exactly() {
    // Candidates at 500, 800 and 1100, all on schedule: after 1100 steps the learner's estimate
    // is the R̂ of the policy's own validation at 1100 (ν capped at d = 30).
    let dir = scratch("validated");
    let s = validated_spec(1_100);
    let mut trainer = s.trainer(Some(&dir)).expect("trainer");
    trainer.run_until(1_100).expect("train");
    let state = trainer.learner().state_json().expect("state");
    let held = state["episode"]["validation"].as_f64().expect("a validation estimate in the state");
    let mut env = s.make_env().expect("env");
    let costs = evaluate(env.as_mut(), trainer.learner_mut(), &validation_episodes()).expect("evaluate").costs;
    let want = EpisodeWindow::new(0.1, 30.0, 10, 0).and_then(|w| w.estimate_of(&costs)).expect("R̂");
    assert_eq!(held, want, "the estimate of the validation at 1100 (costs {costs:?})");
    // The probe window reads otherwise here, so what λ follows decides the run below.
    let probes: Vec<f64> = serde_json::from_value(state["episode"]["costs"].clone()).expect("the window's costs");
    let window = EpisodeWindow::new(0.1, 30.0, 10, 0).and_then(|w| w.estimate_of(&probes)).expect("R̂");
    assert!((window - held).abs() > 1.0, "window {window} against validation {held}");
    drop(trainer);
    // Stopped between candidates and resumed, the run equals the uninterrupted one.
    let whole = scratch("validated-whole");
    validated_spec(1_350).trainer(Some(&whole)).and_then(|mut t| t.run()).expect("uninterrupted run");
    assert_resumes_as(&whole, &validated_spec(733), "validated-split");
    let header = &crate::resume::rows(&whole)[0];
    assert!(header.iter().any(|k| k == "train/multiplier_cvar"), "{header:?}");
    // Without [train.select] there is nothing to follow: refused, naming the setting; and the
    // quantile critic's episode multiplier does not support it.
    let mut s = validated_spec(600);
    s.config.train.select = None;
    let e = s.trainer(None).expect_err("no select").to_string();
    assert!(e.contains("estimate_from") && e.contains("[train.select]"), "{e}");
    let mut s = validated_spec(600);
    s.algorithm = Algorithm::CvarSacQuantile;
    let e = s.trainer(None).expect_err("quantile").to_string();
    assert!(e.contains("estimate_from = \"validation\"") && e.contains("CVaR-SAC-quantile"), "{e}");
    for d in [dir, whole] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

/// Two files of `configs/`, each loaded for the drone and for the SafePendulum (whose
/// `[env.safe_pendulum]` overrides apply): `(env, base, variant)` per environment.
fn config_pairs(base: &str, variant: &str) -> Vec<(EnvId, RunConfig, RunConfig)> {
    let load = |name: &str, env| {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs").join(name);
        RunConfig::from_file(&path, Some(env)).unwrap_or_else(|e| panic!("{name}: {e}"))
    };
    [EnvId::Drone, EnvId::SafePendulum].into_iter().map(|env| (env, load(base, env), load(variant, env))).collect()
}

#[test]
fn the_select_hover_config_is_the_pid_one_with_its_two_changes() {
    // configs/drone_hover_setpoint_select.toml repeats the PID file's values without their
    // comments; it must not drift from them.
    for (env, pid, mut with) in config_pairs("drone_hover_setpoint_pid.toml", "drone_hover_setpoint_select.toml") {
        let episode = with.sac.episode_constraint.as_mut().expect("an episode constraint");
        assert_eq!(episode.cost_gamma, 0.995);
        episode.cost_gamma = pid.sac.episode_constraint.as_ref().expect("an episode constraint").cost_gamma;
        let select = with.train.select.take().expect("a [train.select] section");
        let want = SelectConfig {
            from: 60_000,
            every: 10_000,
            episodes: 1000,
            seed: 3_000_000,
            risk_level: None,
            margin: 3.0,
        };
        assert_eq!(select, want);
        assert_eq!(with, pid, "{env}: every other value as in the PID config");
    }
}

#[test]
fn the_validated_hover_config_is_the_explore_one_with_its_one_change() {
    // configs/drone_hover_setpoint_validated.toml repeats the explore file's values with λ
    // following the validations; it must not drift from them otherwise.
    for (env, explore, mut with) in
        config_pairs("drone_hover_setpoint_explore.toml", "drone_hover_setpoint_validated.toml")
    {
        let episode = with.sac.episode_constraint.as_mut().expect("an episode constraint");
        assert_eq!(episode.estimate_from, EstimateSource::Validation);
        episode.estimate_from = EstimateSource::Window;
        assert_eq!(with, explore, "{env}: every other value as in the explore config");
    }
}

#[test]
fn the_averaged_hover_config_is_the_validated_one_with_its_two_changes() {
    // configs/drone_hover_setpoint_averaged.toml repeats the validated file's values with an
    // averaged policy and earlier, denser validations; it must not drift from them otherwise.
    for (env, validated, mut with) in
        config_pairs("drone_hover_setpoint_validated.toml", "drone_hover_setpoint_averaged.toml")
    {
        assert_eq!((validated.sac.policy_average, with.sac.policy_average), (None, Some(0.001)));
        with.sac.policy_average = None;
        let (v, w) = (validated.train.select.as_ref().expect("select"), with.train.select.as_mut().expect("select"));
        assert_eq!(((v.from, v.every), (w.from, w.every)), ((60_000, 10_000), (30_000, 5_000)));
        (w.from, w.every) = (v.from, v.every);
        assert_eq!(with, validated, "{env}: every other value as in the validated config");
    }
}

#[test]
fn the_explore_hover_config_is_the_select_one_with_its_two_changes() {
    // configs/drone_hover_setpoint_explore.toml repeats the select file's values with a longer
    // reward horizon and a wider exploration target; it must not drift from them otherwise.
    for (env, select, mut with) in config_pairs("drone_hover_setpoint_select.toml", "drone_hover_setpoint_explore.toml")
    {
        assert_eq!((select.sac.gamma, with.sac.gamma), (0.99, 0.995));
        with.sac.gamma = select.sac.gamma;
        assert_eq!(select.sac.entropy, Entropy::default());
        assert_eq!(with.sac.entropy, Entropy::Auto { initial: 1.0, target: Some(0.5), lr: 3e-4 });
        with.sac.entropy = select.sac.entropy;
        assert_eq!(with, select, "{env}: every other value as in the select config");
    }
}
