#![cfg(feature = "training")]
//! The `tailsafe` binary end to end: train, eval, compare and resume on tiny budgets
//! (`configs/ci/smoke.toml`), and clear errors for bad flags and files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const SMOKE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ci/smoke.toml");

fn tailsafe(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tailsafe")).args(args).output().expect("the binary runs")
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// A failing command whose message names `needle`.
fn fails_naming(args: &[&str], needle: &str) {
    let o = tailsafe(args);
    assert!(!o.status.success(), "{args:?} should fail:\n{}", text(&o));
    assert!(text(&o).contains(needle), "{args:?}: the error should name {needle:?}:\n{}", text(&o));
}

#[test]
fn train_eval_and_resume_a_run() {
    let out = scratch("cli_train");
    let out_s = out.to_str().expect("utf-8 path");
    let train = |extra: &[&str]| {
        let mut args = vec!["train", "--algo", "wcsac", "--env", "safe_pendulum", "--config", SMOKE, "--out", out_s];
        args.extend_from_slice(extra);
        tailsafe(&args)
    };
    let o = train(&["--steps", "2000", "--checkpoint-every", "1000"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("WCSAC on safe_pendulum (seed 0): 2000 steps"), "{}", text(&o));
    let run = out.join("safe_pendulum__wcsac__0");
    for f in ["run.json", "config.json", "progress.csv", "eval.json", "checkpoint"] {
        assert!(run.join(f).exists(), "{f} missing from the run folder");
    }
    let rows = std::fs::read_to_string(run.join("progress.csv")).expect("progress.csv");
    assert!(rows.lines().next().is_some_and(|h| h.contains("metrics/ep_cost_cvar10")), "{rows}");
    assert_eq!(rows.lines().count(), 3, "a header and the evaluations at 1000 and 2000 steps:\n{rows}");

    // A second `train` into the same folder must not silently overwrite it.
    fails_naming(
        &["train", "--algo", "wcsac", "--env", "safe_pendulum", "--config", SMOKE, "--out", out_s],
        "--resume",
    );
    // Resume to 3000 steps: one more evaluation row.
    let o = train(&["--steps", "3000", "--resume"]);
    assert!(o.status.success(), "{}", text(&o));
    let rows = std::fs::read_to_string(run.join("progress.csv")).expect("progress.csv");
    assert_eq!(rows.lines().count(), 4, "{rows}");

    let run_s = run.to_str().expect("utf-8 path");
    let o = tailsafe(&["eval", "--run", run_s, "--episodes", "12"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("CVaR10") && text(&o).contains("crash rate"), "{}", text(&o));
    assert!(run.join("eval_12.json").exists());
}

#[test]
fn compare_writes_the_table_and_plots() {
    let out = scratch("cli_compare");
    let o = tailsafe(&[
        "compare",
        "--env",
        "safe_pendulum",
        "--algos",
        "sac_lag,wcsac,cpo",
        "--seeds",
        "1",
        "--steps",
        "1500",
        "--episodes",
        "20",
        "--config",
        SMOKE,
        "--out",
        out.to_str().expect("utf-8 path"),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    for label in ["| SAC-Lagrangian | E[C] ≤ 30", "| WCSAC          | CVaR_0.1[C] ≤ 30", "| CPO "] {
        assert!(stdout.contains(label), "{label:?} missing:\n{stdout}");
    }
    for f in ["results.csv", "results.json", "learning_curves.png", "cost_distribution.png", "cost_tail.png"] {
        assert!(out.join(f).metadata().is_ok_and(|m| m.len() > 0), "{f} missing or empty");
    }
    let csv = std::fs::read_to_string(out.join("results.csv")).expect("results.csv");
    assert_eq!(csv.lines().count(), 1 + 3 * 2, "a header, then a pooled and a seed row per algorithm:\n{csv}");
    assert!(out.join("runs/safe_pendulum__cpo__0/final_eval.json").exists());
}

#[test]
fn bad_flags_and_files_are_named() {
    let out = scratch("cli_bad");
    let out_s = out.to_str().expect("utf-8 path");
    let base = ["train", "--env", "safe_pendulum", "--out", out_s];
    fails_naming(&[&base[..], &["--algo", "ppo_lagg"]].concat(), "\"ppo_lagg\"");
    fails_naming(&["train", "--env", "cartpole", "--out", out_s], "\"cartpole\"");
    fails_naming(&[&base[..], &["--risk-level", "1.5"]].concat(), "1.5");
    fails_naming(&[&base[..], &["--cost-limit", "-3"]].concat(), "-3");
    fails_naming(&[&base[..], &["--steps", "many"]].concat(), "many");
    fails_naming(&[&base[..], &["--config", "/no/such/file.toml"]].concat(), "/no/such/file.toml");
    let bad = out.join("bad.toml");
    std::fs::write(&bad, "[sac]\nhiden = [64, 64]\n").expect("write");
    fails_naming(&[&base[..], &["--config", bad.to_str().expect("utf-8")]].concat(), "hiden");
    fails_naming(&["eval", "--run", out.join("missing").to_str().expect("utf-8")], "run.json");
    fails_naming(&["compare", "--env", "pendulum", "--out", out_s], "no cost");
    fails_naming(&["compare", "--algos", "wcsac,wcsac", "--out", out_s], "listed twice");
}
