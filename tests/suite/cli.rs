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

// ---- Issue 13: reliability. Each test is named after the defect it guards against. ----

/// `train … --out {out}` with the smoke configuration and `extra` flags.
fn train_into(out: &Path, extra: &[&str]) -> Output {
    let out_s = out.to_str().expect("utf-8 path");
    let mut args = vec!["train", "--algo", "sac_lag", "--env", "safe_pendulum", "--config", SMOKE, "--out", out_s];
    args.extend_from_slice(extra);
    tailsafe(&args)
}

/// Every file under `dir` with its bytes (the lock file left out).
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("read_dir") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n != ".lock") {
                files.push((p.clone(), std::fs::read(&p).expect("read")));
            }
        }
    }
    files.sort();
    files
}

/// A command that fails with a message naming `needle`, and neither panics nor aborts.
fn fails_cleanly(o: &Output, needle: &str) {
    assert!(!o.status.success(), "should fail:\n{}", text(o));
    assert_eq!(o.status.code(), Some(1), "an error, not a panic (101) or an abort (a signal):\n{}", text(o));
    assert!(text(o).contains(needle), "the error should name {needle:?}:\n{}", text(o));
}

#[test]
fn force_with_a_rejected_flag_keeps_the_old_run() {
    let out = scratch("cli_force_rejected");
    let o = train_into(&out, &["--steps", "600"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac_lag__0");
    let before = snapshot(&run);
    assert!(before.iter().any(|(p, _)| p.ends_with("run.json")));
    for (flags, needle) in [
        (&["--threads", "0"][..], "threads = 0"),
        (&["--steps", "0"][..], "total_steps = 0"),
        (&["--checkpoint-every", "0"][..], "checkpoint_every = 0"),
        (&["--risk-level", "7"][..], "7"),
    ] {
        let o = train_into(&out, &[flags, &["--force"]].concat());
        fails_cleanly(&o, needle);
        assert_eq!(snapshot(&run), before, "--force with {flags:?} must leave the old run as it was");
    }
    // Nothing is left beside the run either.
    let names: Vec<String> = std::fs::read_dir(&out)
        .expect("out")
        .map(|e| e.expect("entry").file_name().to_string_lossy().to_string())
        .collect();
    assert_eq!(names, vec!["safe_pendulum__sac_lag__0".to_string()]);
    // A valid --force replaces it.
    let o = train_into(&out, &["--steps", "500", "--force"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("500 steps"), "{}", text(&o));
}

#[test]
fn a_rejected_flag_leaves_no_run_folder_that_blocks_the_rerun() {
    let out = scratch("cli_rejected_leaves_nothing");
    fails_cleanly(&train_into(&out, &["--threads", "0"]), "threads = 0");
    assert!(!out.join("safe_pendulum__sac_lag__0").exists(), "a rejected run leaves no folder");
    // Rejected by the trainer's own checks, after the learner was built (run.json used to be
    // written by then, and the folder blocked the rerun).
    let short = out.join("short_epoch.toml");
    std::fs::write(&short, "[cpo]\nsteps_per_epoch = 50\n[train]\nprogress_bar = false\n").expect("write");
    let cpo = |cfg: &Path| {
        tailsafe(
            &["train", "--algo", "cpo", "--env", "safe_pendulum", "--steps", "400", "--out"]
                .iter()
                .copied()
                .chain([out.to_str().expect("utf-8"), "--config", cfg.to_str().expect("utf-8")])
                .collect::<Vec<_>>(),
        )
    };
    fails_cleanly(&cpo(&short), "steps_per_epoch = 50");
    assert!(!out.join("safe_pendulum__cpo__0").exists(), "a run rejected by the trainer leaves no folder");
    let fixed = out.join("fixed_epoch.toml");
    std::fs::write(
        &fixed,
        "[cpo]\nsteps_per_epoch = 200\nhidden = [8]\n[train]\nprogress_bar = false\n[train.eval]\nepisodes = 2\n",
    )
    .expect("write");
    let o = cpo(&fixed);
    assert!(o.status.success(), "the corrected rerun is not blocked:\n{}", text(&o));
    let fresh = out.join("not-yet");
    fails_cleanly(&train_into(&fresh, &["--steps", "18446744073709551615"]), "total_steps = 18446744073709551615");
    assert!(!fresh.exists(), "nor its --out folder");
    let o = train_into(&out, &["--steps", "500"]);
    assert!(o.status.success(), "the rerun is not blocked:\n{}", text(&o));
}

#[test]
fn a_second_trainer_into_a_locked_run_folder_fails_naming_the_pid() {
    let out = scratch("cli_locked");
    let out_s = out.to_str().expect("utf-8 path").to_string();
    let mut first = Command::new(env!("CARGO_BIN_EXE_tailsafe"))
        .args(["train", "--algo", "sac_lag", "--env", "safe_pendulum", "--config", SMOKE, "--steps", "10000000"])
        .args(["--out", &out_s])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn");
    let run = out.join("safe_pendulum__sac_lag__0");
    let start = std::time::Instant::now();
    while !run.join("run.json").exists() {
        assert!(start.elapsed().as_secs() < 60, "the first trainer did not start");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let pid = first.id().to_string();
    let before = std::fs::read(run.join("run.json")).expect("run.json");
    // Another configuration into the same folder, with --force or --resume: refused, naming the pid.
    let other = out.join("other.toml");
    std::fs::write(&other, "[sac]\nhidden = [64, 64]\nthreads = 1\n[train]\nprogress_bar = false\n").expect("write");
    let o = tailsafe(&[
        "train",
        "--algo",
        "sac_lag",
        "--env",
        "safe_pendulum",
        "--config",
        other.to_str().expect("utf-8"),
        "--out",
        &out_s,
        "--force",
    ]);
    let _ = first.kill();
    let _ = first.wait();
    fails_cleanly(&o, &format!("in use by pid {pid}"));
    assert_eq!(
        std::fs::read(run.join("run.json")).expect("run.json"),
        before,
        "the running trainer's run.json is untouched"
    );
    // Once the holder is gone, the folder can be replaced.
    let o = train_into(&out, &["--steps", "500", "--force"]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn resume_into_a_locked_run_folder_fails_naming_the_pid() {
    let out = scratch("cli_locked_resume");
    let o = train_into(&out, &["--steps", "500"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac_lag__0");
    let lock = tailsafe::train::RunLock::acquire(&run).expect("lock");
    fails_cleanly(
        &train_into(&out, &["--steps", "1000", "--resume"]),
        &format!("in use by pid {}", std::process::id()),
    );
    drop(lock);
    let o = train_into(&out, &["--steps", "1000", "--resume"]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn ordinary_input_never_panics_aborts_or_hangs() {
    let out = scratch("cli_huge_values");
    let o = train_into(&out, &["--steps", "500"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac_lag__0");
    let run_s = run.to_str().expect("utf-8");
    // eval --seed u64::MAX overflowed in eval.rs.
    let o = tailsafe(&["eval", "--run", run_s, "--episodes", "3", "--seed", "18446744073709551615"]);
    assert!(o.status.success(), "{}", text(&o));
    // buffer_size = i64::MAX overflowed in replay.rs; a large buffer over a long run needs
    // more memory than the machine has.
    let path = out.join("buffer.toml");
    std::fs::write(&path, "[sac]\nbuffer_size = 1000000000000\n").expect("write");
    let o = tailsafe(&[
        "train",
        "--algo",
        "sac",
        "--env",
        "pendulum",
        "--config",
        path.to_str().expect("utf-8"),
        "--steps",
        "9000000000000000",
        "--out",
        out.to_str().expect("utf-8"),
        "--force",
    ]);
    fails_cleanly(&o, "buffer_size = 1000000000000");
    fails_cleanly(&o, "of memory");
    for (toml, needle) in [
        ("[sac]\nbuffer_size = 9223372036854775807\n", "9223372036854775807"),
        ("[sac]\nbatch_size = 1000000000000\n", "batch_size = 1000000000000"),
        ("[sac]\nhidden = [1000000000000]\n", "hidden = [1000000000000]"),
        ("[sac]\nhidden = [4000000000, 4000000000]\n", "memory"),
        // Within the memory of the columns, but not of the activations of an update.
        ("[sac]\nbatch_size = 100000000\nhidden = [100000]\n", "hidden layers 100004 units wide"),
        ("[train.eval.tail]\nbootstrap_resamples = 1000000000000\n", "bootstrap_resamples = 1000000000000"),
        ("[drone]\nphysics_substeps = 1000000000000000\n", "physics_substeps = 1000000000000000"),
        ("[cpo]\nsteps_per_epoch = 1000000000000\n", "steps_per_epoch = 1000000000000"),
    ] {
        let path = out.join("huge.toml");
        std::fs::write(&path, toml).expect("write");
        let env = if toml.contains("drone") { "drone" } else { "safe_pendulum" };
        let algo = if toml.contains("cpo") { "cpo" } else { "sac_lag" };
        let o = tailsafe(&[
            "train",
            "--algo",
            algo,
            "--env",
            env,
            "--config",
            path.to_str().expect("utf-8"),
            "--steps",
            "100000",
            "--out",
            out.to_str().expect("utf-8"),
            "--force",
        ]);
        fails_cleanly(&o, needle);
    }
}

/// Edit the newest sidecar of `run`'s checkpoint with `edit`, updating its state hash as a
/// careful editor would (so the field's own check is what must refuse it).
fn edit_sidecar(run: &Path, edit: impl Fn(&mut serde_json::Value)) {
    let ckpt = run.join("checkpoint");
    let latest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ckpt.join("latest.json")).expect("latest")).expect("json");
    let path = ckpt.join(latest["sidecar"].as_str().expect("name"));
    let mut side: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).expect("sidecar")).expect("json");
    edit(&mut side["state"]);
    let hash = tailsafe::checkpoint::fnv1a64(&serde_json::to_vec(&side["state"]).expect("json"));
    side["state_hash"] = format!("{hash:016x}").into();
    std::fs::write(&path, serde_json::to_vec_pretty(&side).expect("json")).expect("write");
}

#[test]
fn a_checkpoint_sidecar_with_bad_fields_is_refused() {
    let out = scratch("cli_sidecar");
    let o = train_into(&out, &["--steps", "500"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac_lag__0");
    let pristine = snapshot(&run);
    let restore = || {
        for (p, bytes) in &pristine {
            std::fs::write(p, bytes).expect("restore");
        }
    };
    type Edit = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, Edit)> = vec![
        // An all-zero generator made resume loop forever.
        ("[0, 0, 0, 0]", Box::new(|s| s["loop"]["rng"]["state"] = serde_json::json!([0, 0, 0, 0]))),
        ("[0, 0, 0, 0]", Box::new(|s| s["learner"]["rng"]["state"] = serde_json::json!([0, 0, 0, 0]))),
        // A step near u64::MAX overflowed.
        ("18446744073709551615", Box::new(|s| s["loop"]["step"] = u64::MAX.into())),
        ("out of range", Box::new(|s| s["loop"]["safety"]["crashes"] = u64::MAX.into())),
        ("exceeds", Box::new(|s| s["loop"]["episode"] = (u64::MAX - 1).into())),
    ];
    for (needle, edit) in cases {
        edit_sidecar(&run, edit);
        let o = train_into(&out, &["--steps", "1000", "--resume"]);
        fails_cleanly(&o, needle);
        restore();
    }
    // Adam's step count near u64::MAX (in the learner's state).
    edit_sidecar(&run, |s| {
        let steps = s["learner"]["adam_steps"].as_array_mut().expect("adam_steps");
        steps[0][1] = u64::MAX.into();
    });
    fails_cleanly(&train_into(&out, &["--steps", "1000", "--resume"]), "18446744073709551615");
    restore();
    let o = train_into(&out, &["--steps", "1000", "--resume"]);
    assert!(o.status.success(), "the restored checkpoint resumes:\n{}", text(&o));
}

#[test]
fn a_default_run_without_checkpoint_every_can_be_evaluated_and_resumed() {
    let out = scratch("cli_default_run_eval");
    let o = train_into(&out, &["--steps", "500"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac_lag__0");
    let o = tailsafe(&["eval", "--run", run.to_str().expect("utf-8"), "--episodes", "3"]);
    assert!(o.status.success(), "{}", text(&o));
    let o = train_into(&out, &["--steps", "700", "--resume"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("700 steps"), "{}", text(&o));
}

#[test]
fn inputs_that_were_accepted_silently_are_errors() {
    let out = scratch("cli_silent_inputs");
    let o = train_into(&out, &["--steps", "600"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac_lag__0");
    let run_s = run.to_str().expect("utf-8");
    // Flags a resumed run cannot honour.
    fails_cleanly(&train_into(&out, &["--resume", "--steps", "900", "--threads", "2"]), "--threads");
    fails_cleanly(
        &train_into(&out, &["--resume", "--steps", "900", "--checkpoint-every", "100"]),
        "--checkpoint-every",
    );
    let other = out.join("other.toml");
    std::fs::write(&other, std::fs::read_to_string(SMOKE).expect("smoke").replace("[32, 32]", "[16, 16]"))
        .expect("write");
    fails_cleanly(
        &tailsafe(&[
            "train",
            "--algo",
            "sac_lag",
            "--env",
            "safe_pendulum",
            "--config",
            other.to_str().expect("utf-8"),
            "--out",
            out.to_str().expect("utf-8"),
            "--resume",
            "--steps",
            "900",
        ]),
        "--config",
    );
    fails_cleanly(&train_into(&out, &["--resume", "--steps", "900", "--force"]), "exclude each other");
    fails_cleanly(&train_into(&out, &["--resume", "--steps", "900", "--cost-limit", "5"]), "--cost-limit 5");
    // --steps below the current step, and a finished run resumed without more steps.
    fails_cleanly(&train_into(&out, &["--resume", "--steps", "300"]), "below the run's current step 600");
    let resume_same = tailsafe(&[
        "train",
        "--algo",
        "sac_lag",
        "--env",
        "safe_pendulum",
        "--out",
        out.to_str().expect("utf-8"),
        "--resume",
    ]);
    fails_cleanly(&resume_same, "complete");
    // A negative cost limit in eval (train rejects it).
    fails_cleanly(&tailsafe(&["eval", "--run", run_s, "--episodes", "2", "--cost-limit=-1"]), "--cost-limit -1");
    // Unknown [cpo] keys in a SAC-family run.
    let cpo = out.join("cpo.toml");
    std::fs::write(&cpo, "[cpo]\ntarget_kll = 0.1\n").expect("write");
    fails_cleanly(
        &tailsafe(&[
            "train",
            "--algo",
            "sac_lag",
            "--env",
            "safe_pendulum",
            "--config",
            cpo.to_str().expect("utf-8"),
            "--out",
            out.to_str().expect("utf-8"),
            "--force",
        ]),
        "target_kll",
    );
    // An extra field, and a relabelled algorithm, in run.json.
    let json = run.join("run.json");
    let original = std::fs::read_to_string(&json).expect("run.json");
    let mut spec: serde_json::Value = serde_json::from_str(&original).expect("json");
    spec["extra"] = 1.into();
    std::fs::write(&json, serde_json::to_vec(&spec).expect("json")).expect("write");
    fails_cleanly(&tailsafe(&["eval", "--run", run_s, "--episodes", "2"]), "extra");
    let mut spec: serde_json::Value = serde_json::from_str(&original).expect("json");
    spec["algorithm"] = "wcsac".into();
    std::fs::write(&json, serde_json::to_vec(&spec).expect("json")).expect("write");
    fails_cleanly(&tailsafe(&["eval", "--run", run_s, "--episodes", "2"]), "run.json describes wcsac");
    fails_cleanly(&train_into(&out, &["--resume", "--steps", "900"]), "run.json describes wcsac");
    std::fs::write(&json, original).expect("write");
}

#[test]
fn eval_never_overwrites_a_report_and_writes_elsewhere_with_out() {
    let out = scratch("cli_eval_reports");
    let o = train_into(&out, &["--steps", "500"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac_lag__0");
    let run_s = run.to_str().expect("utf-8");
    for _ in 0..2 {
        let o = tailsafe(&["eval", "--run", run_s, "--episodes", "2"]);
        assert!(o.status.success(), "{}", text(&o));
    }
    let o = tailsafe(&["eval", "--run", run_s, "--episodes", "2", "--seed", "5"]);
    assert!(o.status.success(), "{}", text(&o));
    for f in ["eval_2.json", "eval_2-2.json", "eval_2-3.json"] {
        assert!(run.join(f).exists(), "{f} missing: an earlier report was overwritten");
    }
    assert_ne!(std::fs::read(run.join("eval_2.json")).ok(), std::fs::read(run.join("eval_2-3.json")).ok());
    let elsewhere = out.join("report.json");
    let o = tailsafe(&["eval", "--run", run_s, "--episodes", "2", "--out", elsewhere.to_str().expect("utf-8")]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(elsewhere.exists());
}

#[test]
fn error_messages_truncate_echoed_input() {
    let out = scratch("cli_long_input");
    let huge = "x".repeat(100_000);
    let o = tailsafe(&["train", "--algo", &huge, "--env", "safe_pendulum", "--out", out.to_str().expect("utf-8")]);
    fails_cleanly(&o, "unknown algorithm");
    assert!(o.stderr.len() < 5_000, "{} bytes on stderr", o.stderr.len());
    let o = tailsafe(&["train", "--algo", "sac", "--env", &huge, "--out", out.to_str().expect("utf-8")]);
    fails_cleanly(&o, "unknown environment");
    assert!(o.stderr.len() < 5_000, "{} bytes on stderr", o.stderr.len());
    // A 10 MB line in a configuration file.
    let cfg = out.join("long.toml");
    std::fs::write(&cfg, format!("[sac]\nhidden = \"{}\"\n", "y".repeat(10_000_000))).expect("write");
    let o = tailsafe(&[
        "train",
        "--algo",
        "sac",
        "--env",
        "safe_pendulum",
        "--config",
        cfg.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    fails_cleanly(&o, "hidden");
    assert!(o.stderr.len() < 5_000, "{} bytes on stderr", o.stderr.len());
}

#[test]
fn two_trainers_started_at_once_never_leave_a_mixed_folder() {
    let out = scratch("cli_two_at_once");
    let out_s = out.to_str().expect("utf-8 path").to_string();
    let spawn = |hidden: &str| {
        let cfg = out.join(format!("h{hidden}.toml"));
        std::fs::write(
            &cfg,
            format!("[sac]\nhidden = [{hidden}, {hidden}]\nthreads = 1\n[train]\nprogress_bar = false\n"),
        )
        .expect("write");
        Command::new(env!("CARGO_BIN_EXE_tailsafe"))
            .args(["train", "--algo", "sac_lag", "--env", "safe_pendulum", "--steps", "10000000", "--out", &out_s])
            .arg("--config")
            .arg(&cfg)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn")
    };
    let mut children = [spawn("32"), spawn("64")];
    let start = std::time::Instant::now();
    let loser = loop {
        if let Some(i) = (0..2).find(|&i| children[i].try_wait().ok().flatten().is_some()) {
            break i;
        }
        assert!(start.elapsed().as_secs() < 60, "neither trainer gave way");
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let survivor = 1 - loser;
    // The survivor has written its run.json and config.json by now (or soon).
    let run = out.join("safe_pendulum__sac_lag__0");
    while !(run.join("run.json").exists() && run.join("config.json").exists()) {
        assert!(start.elapsed().as_secs() < 60, "the survivor did not start");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let read = |f: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(run.join(f)).expect("read")).expect("json")
    };
    let (spec, config) = (read("run.json"), read("config.json"));
    let _ = children[survivor].kill();
    let _ = children[survivor].wait();
    let lost = finish(&mut children[loser]);
    assert_eq!(lost.0, Some(1), "the second trainer fails with an error: {}", lost.1);
    assert!(
        ["in use by pid", "exists", "appeared while"].iter().any(|n| lost.1.contains(n)),
        "its error says why: {}",
        lost.1
    );
    assert_eq!(spec["config"]["sac"]["hidden"], config["learner"]["hidden"], "run.json and config.json are one run's");
}

/// The exit code and standard error of a child that has exited.
fn finish(child: &mut std::process::Child) -> (Option<i32>, String) {
    use std::io::Read;
    let status = child.wait().expect("wait");
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    (status.code(), err)
}

#[test]
fn leftover_temp_files_are_removed_when_a_trainer_starts() {
    let out = scratch("cli_leftover_temp");
    let o = train_into(&out, &["--steps", "500"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac_lag__0");
    let left = [run.join(".run.json.999-0.tmp"), run.join("checkpoint").join(".latest.json.999-3.tmp")];
    for f in &left {
        std::fs::write(f, b"{").expect("write");
    }
    let o = train_into(&out, &["--steps", "700", "--resume"]);
    assert!(o.status.success(), "{}", text(&o));
    for f in &left {
        assert!(!f.exists(), "{} was left", f.display());
    }
}

#[test]
fn a_force_killed_between_the_two_renames_leaves_the_old_run_recoverable() {
    let out = scratch("cli_interrupted_swap");
    let o = train_into(&out, &["--steps", "500"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac_lag__0");
    let before = snapshot(&run);
    // What a `--force` killed after moving the old run aside leaves: its .old folder and the
    // new run's staging folder, of a pid that no longer runs (above Linux's largest pid_max, 2²²;
    // a live pid's staging folder is left alone).
    std::fs::rename(&run, out.join(".safe_pendulum__sac_lag__0.old-4194305")).expect("rename");
    std::fs::create_dir_all(out.join(".safe_pendulum__sac_lag__0.new-4194305")).expect("staging");
    let o = train_into(&out, &["--steps", "700"]);
    fails_cleanly(&o, "exists");
    assert!(text(&o).contains("restored"), "{}", text(&o));
    assert_eq!(snapshot(&run), before, "the old run is back as it was");
    let o = train_into(&out, &["--steps", "700", "--resume"]);
    assert!(o.status.success(), "{}", text(&o));
    let names: Vec<String> = std::fs::read_dir(&out)
        .expect("out")
        .map(|e| e.expect("entry").file_name().to_string_lossy().to_string())
        .collect();
    assert_eq!(names, vec!["safe_pendulum__sac_lag__0".to_string()], "stale staging folders are removed");
}

#[test]
fn several_training_environments_from_the_command_line() {
    let out = scratch("cli_envs");
    let out_s = out.to_str().expect("utf-8");
    let train = |algo: &str, extra: &[&str]| {
        let mut args = vec!["train", "--algo", algo, "--env", "safe_pendulum", "--config", SMOKE, "--out", out_s];
        args.extend_from_slice(extra);
        tailsafe(&args)
    };
    // PPO-Lagrangian's default epoch of 4000 steps, 1000 from each of 4 environments.
    let o = train("ppo_lag", &["--steps", "4000", "--envs", "4", "--env-threads", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__ppo_lag__0");
    let spec: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("run.json")).expect("run.json")).expect("json");
    assert_eq!(spec["config"]["train"]["envs"], 4, "{spec}");
    // A resumed run keeps its environments.
    fails_cleanly(&train("ppo_lag", &["--resume", "--steps", "8000", "--envs", "2"]), "--envs 2");
    let o = train("ppo_lag", &["--resume", "--steps", "8000", "--envs", "4", "--env-threads", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    // Off-policy learners step one environment; an epoch must split evenly.
    fails_cleanly(&train("sac", &["--steps", "600", "--envs", "2"]), "off-policy");
    assert!(!out.join("safe_pendulum__sac__0").exists(), "a rejected run leaves no folder");
    fails_cleanly(&train("ppo", &["--steps", "4000", "--envs", "3"]), "does not divide among envs = 3");
    fails_cleanly(&train("ppo", &["--steps", "4000", "--envs", "0"]), "envs = 0");
}

#[test]
fn eval_takes_the_selected_policy_by_default_and_the_last_on_request() {
    let out = scratch("cli_select");
    let config = out.join("select.toml");
    let smoke = std::fs::read_to_string(SMOKE).expect("smoke.toml");
    let section = "\n[train.select]\nfrom = 500\nevery = 500\nepisodes = 3\nmargin = 25.0\n";
    std::fs::write(&config, smoke + section).expect("config");
    let out_s = out.to_str().expect("utf-8 path");
    let config_s = config.to_str().expect("utf-8 path");
    let args = ["train", "--algo", "sac_lag", "--env", "safe_pendulum", "--config", config_s, "--out", out_s];
    let o = tailsafe(&[&args[..], &["--steps", "1500"]].concat());
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("safe_pendulum__sac_lag__0");
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("selection.json")).expect("selection.json")).expect("json");
    assert_eq!(json["level"], serde_json::json!(5.0), "d − margin = 30 − 25");
    assert_eq!(json["selection"]["candidates"].as_array().map(Vec::len), Some(3), "at 500, 1000 and 1500 steps");
    let run_s = run.to_str().expect("utf-8 path");
    let o = tailsafe(&["eval", "--run", run_s, "--episodes", "3", "--seed", "3000000"]);
    assert!(o.status.success() && text(&o).contains("selected policy"), "{}", text(&o));
    let o = tailsafe(&["eval", "--run", run_s, "--episodes", "3", "--seed", "3000000", "--policy", "last"]);
    assert!(o.status.success() && text(&o).contains("last policy"), "{}", text(&o));
    // Both reports reproduce their candidates' validation: the chosen one's and the last one's.
    let report = |name: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(run.join(name)).expect("report")).expect("json")
    };
    let chosen = json["selection"]["chosen"].as_u64().expect("a chosen candidate") as usize;
    let candidates = &json["selection"]["candidates"];
    let mean = |r: &serde_json::Value| {
        let returns = r["returns"].as_array().expect("returns");
        returns.iter().filter_map(serde_json::Value::as_f64).sum::<f64>() / returns.len() as f64
    };
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
    assert!(close(mean(&report("eval_3.json")), candidates[chosen]["ret"].as_f64().expect("ret")));
    assert!(close(mean(&report("eval_3-2.json")), candidates[2]["ret"].as_f64().expect("ret")));
    fails_naming(&["eval", "--run", run_s, "--policy", "best"], "best");
}
