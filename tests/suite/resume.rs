#![cfg(feature = "training")]
//! Exact resume from any step (issue 13, defect 3): a run stopped at an odd step (in the middle
//! of an episode) and resumed reproduces the uninterrupted run bit for bit (its progress rows
//! without the wall-clock `time/*` columns, its final weights, optimiser state and replay
//! buffer, and its final evaluation), on every environment, with and without wrappers.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tailsafe::algos::sac::SacConfig;
use tailsafe::env::EnvId;
use tailsafe::eval::EvalConfig;
use tailsafe::risk::TailStatsConfig;
use tailsafe::run::{Algorithm, RunSpec};
use tailsafe::train::TrainConfig;

fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("resume-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn spec(algorithm: Algorithm, env: EnvId, total_steps: u64) -> RunSpec {
    let mut spec = RunSpec::new(algorithm, env, 4);
    spec.config.sac = SacConfig {
        hidden: vec![16, 16],
        batch_size: 32,
        buffer_size: 5_000,
        learning_starts: 150,
        train_every: 2,
        threads: 1,
        ..SacConfig::default()
    };
    spec.config.cpo.hidden = vec![16, 16];
    spec.config.cpo.steps_per_epoch = 250;
    spec.config.cpo.vf_iters = 5;
    spec.config.train = TrainConfig {
        total_steps,
        eval_every: 300,
        eval: EvalConfig {
            episodes: 2,
            tail: TailStatsConfig { bootstrap_resamples: 20, ..TailStatsConfig::default() },
            ..EvalConfig::default()
        },
        progress_bar: false,
        ..TrainConfig::default()
    };
    spec
}

/// progress.csv without the `time/*` columns.
pub(crate) fn rows(dir: &Path) -> Vec<Vec<String>> {
    let csv = std::fs::read_to_string(dir.join("progress.csv")).expect("progress.csv");
    let table: Vec<Vec<String>> = csv.lines().map(|l| l.split(',').map(String::from).collect()).collect();
    let keep: Vec<usize> = (0..table[0].len()).filter(|&i| !table[0][i].starts_with("time/")).collect();
    table.iter().map(|r| keep.iter().map(|&i| r[i].clone()).collect()).collect()
}

/// Every tensor of the newest checkpoint, as raw bytes.
fn tensors(dir: &Path, kind: &str) -> HashMap<String, Vec<u8>> {
    let (t, _) =
        tailsafe::checkpoint::load::<serde_json::Value>(&dir.join("checkpoint"), kind).expect("newest checkpoint");
    t.into_iter()
        .map(|(k, v)| {
            let bytes = match v.dtype() {
                candle_core::DType::I64 => v
                    .flatten_all()
                    .and_then(|f| f.to_vec1::<i64>())
                    .expect("i64")
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
                _ => v
                    .flatten_all()
                    .and_then(|f| f.to_vec1::<f32>())
                    .expect("f32")
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
            };
            (k, bytes)
        })
        .collect()
}

fn kind(algorithm: Algorithm) -> &'static str {
    if algorithm == Algorithm::Cpo { "cpo" } else { "sac" }
}

/// Train `algorithm` on `env` for `total` steps uninterrupted, and again stopped at each of
/// `stops` and resumed; every resumed run must equal the uninterrupted one.
fn resume_is_exact(algorithm: Algorithm, env: EnvId, total: u64, stops: &[u64]) {
    resume_is_exact_with(algorithm, env, total, stops, "", |_| {});
}

/// [`resume_is_exact`] with `tweak` applied to every run's spec (`label` names the runs).
fn resume_is_exact_with(
    algorithm: Algorithm,
    env: EnvId,
    total: u64,
    stops: &[u64],
    label: &str,
    tweak: fn(&mut RunSpec),
) {
    let spec = |total| {
        let mut s = spec(algorithm, env, total);
        tweak(&mut s);
        s
    };
    let name = format!("{env}-{algorithm}{label}");
    let whole = scratch(&format!("{name}-whole"));
    spec(total).trainer(Some(&whole)).and_then(|mut t| t.run()).expect("uninterrupted run");
    let (want_rows, want_tensors) = (rows(&whole), tensors(&whole, kind(algorithm)));
    let want_eval = std::fs::read(whole.join("eval.json")).expect("eval.json");
    for &stop in stops {
        let split = scratch(&format!("{name}-{stop}"));
        let first = spec(stop);
        first.trainer(Some(&split)).and_then(|mut t| t.run()).expect("first part");
        let mut rest = first.resume(&split, Some(total)).expect("resume");
        rest.run().expect("second part");
        drop(rest);
        assert_eq!(rows(&split), want_rows, "{name}: progress rows after stopping at {stop}");
        let got = tensors(&split, kind(algorithm));
        let mut names: Vec<&String> = want_tensors.keys().collect();
        names.sort();
        assert_eq!(got.len(), want_tensors.len(), "{name}: tensors after stopping at {stop}");
        for n in names {
            assert!(got.get(n) == want_tensors.get(n), "{name}: tensor {n} differs after stopping at {stop}");
        }
        assert_eq!(std::fs::read(split.join("eval.json")).expect("eval.json"), want_eval, "{name}: eval.json");
        let _ = std::fs::remove_dir_all(&split);
    }
    let _ = std::fs::remove_dir_all(&whole);
}

#[test]
fn resume_mid_episode_is_exact_on_pendulum() {
    resume_is_exact(Algorithm::Sac, EnvId::Pendulum, 700, &[333, 517]);
}

#[test]
fn resume_mid_episode_is_exact_on_safe_pendulum_wcsac() {
    resume_is_exact(Algorithm::Wcsac, EnvId::SafePendulum, 700, &[251, 401]);
}

#[test]
fn resume_mid_episode_is_exact_on_the_drone() {
    resume_is_exact(Algorithm::SacLag, EnvId::Drone, 600, &[271, 433]);
}

#[test]
fn resume_mid_episode_is_exact_through_the_saute_and_episode_cost_wrappers() {
    resume_is_exact(Algorithm::SauteSac, EnvId::Drone, 500, &[317]);
    resume_is_exact(Algorithm::CvarSac, EnvId::SafePendulum, 500, &[317]);
}

#[test]
fn resume_of_an_on_policy_run_from_an_odd_step_is_exact() {
    resume_is_exact(Algorithm::Cpo, EnvId::SafePendulum, 1000, &[200, 333]);
}

#[test]
fn resume_mid_episode_is_exact_with_the_quantile_critic_and_the_episode_multiplier() {
    // The quantile critic's generator of fractions, and the probe window that drives
    // CVaR-SAC-quantile's λ (a probe episode ends at step 200, before the stop).
    resume_is_exact(Algorithm::WcsacQuantile, EnvId::SafePendulum, 500, &[317]);
    resume_is_exact(Algorithm::CvarSacQuantile, EnvId::SafePendulum, 500, &[317]);
}

#[test]
fn resume_mid_episode_is_exact_with_an_averaged_policy() {
    // CVaR-SAC's probe episodes and the evaluations act with the averaged policy, so a resume
    // that lost it (the checkpoint's `actor_average.*`) would change the run after the stop.
    resume_is_exact_with(Algorithm::CvarSac, EnvId::SafePendulum, 500, &[317], "-averaged", |s| {
        s.config.sac.policy_average = Some(0.05);
    });
}
