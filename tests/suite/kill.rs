#![cfg(feature = "training")]
//! Crash consistency (issue 13): a real `tailsafe train` process is killed (SIGKILL) at random
//! moments, at least [`KILLS`] times (at least [`KILLS_COMPARED`] of them in the run that is
//! compared), and restarted with `--resume` (or afresh when no
//! checkpoint exists yet). After every kill the newest checkpoint loads, and the run finished
//! through all the kills equals the uninterrupted run byte for byte (progress rows without
//! `time/*`, every tensor of the final checkpoint, eval.json).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;
use tailsafe::envs::Rng;
use tailsafe::run::RunSpec;

const SMOKE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ci/smoke.toml");

/// Kills per CI run.
const KILLS: usize = 20;

/// Kills at least in the run that is compared with the uninterrupted one (a run that finishes
/// before it is killed is started over, so the kills go on).
const KILLS_COMPARED: usize = 5;

const STEPS: &str = "12000";

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

fn command(out: &Path, resume: bool) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tailsafe"));
    c.args(["train", "--algo", "sac_lag", "--env", "safe_pendulum", "--steps", STEPS, "--out"]);
    c.arg(out);
    if resume {
        c.arg("--resume");
    } else {
        c.args(["--config", SMOKE, "--checkpoint-every", "100", "--force"]);
    }
    c.stdout(Stdio::null()).stderr(Stdio::piped());
    c
}

/// progress.csv without the `time/*` columns.
fn rows(run: &Path) -> Vec<Vec<String>> {
    let csv = std::fs::read_to_string(run.join("progress.csv")).expect("progress.csv");
    let table: Vec<Vec<String>> = csv.lines().map(|l| l.split(',').map(String::from).collect()).collect();
    let keep: Vec<usize> = (0..table[0].len()).filter(|&i| !table[0][i].starts_with("time/")).collect();
    table.iter().map(|r| keep.iter().map(|&i| r[i].clone()).collect()).collect()
}

/// The newest checkpoint's tensors as sorted (name, bytes), and its step.
fn checkpoint(run: &Path) -> (u64, Vec<(String, Vec<u8>)>) {
    let (tensors, sidecar) = tailsafe::checkpoint::load::<serde_json::Value>(&run.join("checkpoint"), "sac")
        .unwrap_or_else(|e| panic!("the newest checkpoint of {} must load: {e}", run.display()));
    let mut out: Vec<(String, Vec<u8>)> = tensors
        .into_iter()
        .map(|(k, t)| {
            let flat = t.flatten_all().expect("flatten");
            let bytes = match t.dtype() {
                candle_core::DType::I64 => {
                    flat.to_vec1::<i64>().expect("i64").iter().flat_map(|x| x.to_le_bytes()).collect()
                }
                _ => flat.to_vec1::<f32>().expect("f32").iter().flat_map(|x| x.to_le_bytes()).collect(),
            };
            (k, bytes)
        })
        .collect();
    out.sort();
    (sidecar.step, out)
}

#[test]
fn a_training_process_killed_at_random_moments_resumes_to_the_uninterrupted_run() {
    // The uninterrupted run.
    let reference = scratch("kill-reference");
    let o = command(&reference, false).output().expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let want_run = reference.join("safe_pendulum__sac_lag__0");
    let (want_step, want_tensors) = checkpoint(&want_run);
    assert_eq!(want_step, 12_000);

    let out = scratch("kill-killed");
    let run = out.join("safe_pendulum__sac_lag__0");
    let mut rng = Rng::seed_from(13);
    // Kills in all, restarts after a run finished unkilled, and kills since the last restart
    // (the ones the final comparison goes through).
    let (mut kills, mut restarts, mut last_step, mut since_restart) = (0, 0, 0, 0);
    loop {
        let resume = run.join("checkpoint").join("latest.json").exists();
        let mut child = command(&out, resume).spawn().expect("spawn");
        if kills >= KILLS && since_restart >= KILLS_COMPARED {
            // Enough kills: let it finish.
            let o = child.wait_with_output().expect("wait");
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            break;
        }
        std::thread::sleep(Duration::from_millis(10 + rng.next_u64() % 350));
        if let Some(status) = child.try_wait().expect("try_wait") {
            let o = child.wait_with_output().expect("wait");
            assert!(status.success(), "an attempt failed: {}", String::from_utf8_lossy(&o.stderr));
            // It finished before it was killed: start over, so the kills go on.
            restarts += 1;
            assert!(restarts < 50, "the run keeps finishing before it can be killed");
            std::fs::remove_dir_all(&run).expect("remove the finished run");
            last_step = 0;
            since_restart = 0;
            continue;
        }
        child.kill().expect("kill");
        let _ = child.wait();
        kills += 1;
        since_restart += 1;
        if run.join("checkpoint").join("latest.json").exists() {
            let (step, _) = checkpoint(&run);
            assert!(step >= last_step, "kill {kills}: the newest checkpoint went back from {last_step} to {step}");
            last_step = step;
            let spec = RunSpec::load(&run).expect("run.json loads after a kill");
            spec.load_learner(&run).unwrap_or_else(|e| panic!("kill {kills}: the learner loads: {e}"));
        }
    }
    eprintln!("{kills} kills, {restarts} restarts, {since_restart} kills in the run compared");
    assert!(kills >= KILLS);
    assert_eq!(rows(&run), rows(&want_run), "progress rows after {kills} kills");
    let (step, tensors) = checkpoint(&run);
    assert_eq!(step, want_step);
    assert!(tensors == want_tensors, "the final checkpoint's tensors differ after {kills} kills");
    assert_eq!(
        std::fs::read(run.join("eval.json")).expect("eval.json"),
        std::fs::read(want_run.join("eval.json")).expect("eval.json")
    );
    // Nothing a killed writer left is still there.
    let stray: Vec<String> = std::fs::read_dir(&out)
        .expect("out")
        .chain(std::fs::read_dir(run.join("checkpoint")).expect("checkpoint"))
        .map(|e| e.expect("entry").file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".tmp") || n.ends_with(".build") || n.contains(".new-") || n.contains(".old-"))
        .collect();
    assert!(stray.is_empty(), "left behind: {stray:?}");
}
