#![cfg(feature = "training")]
//! `tailsafe sweep` and `tailsafe analyze` end to end (issue 16), on tiny runs: an interrupted
//! sweep (the whole process group killed midway) re-run ends with the same analysis as an
//! uninterrupted one, SLURM array tasks run locally (the emitted script, with
//! `SLURM_ARRAY_TASK_ID` set) give bit-identical results to the local process backend, and
//! failures are reported by name while the other runs go on.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const SMOKE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ci/smoke.toml");

fn tailsafe() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tailsafe"));
    c.env_remove("SLURM_ARRAY_TASK_ID").env_remove("SLURM_CPUS_PER_TASK");
    c
}

fn run(args: &[&str]) -> Output {
    tailsafe().args(args).output().expect("the binary runs")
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

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Two algorithms (one off-policy, one on-policy) × two seeds on the safe pendulum, a few hundred
/// steps each, checkpointing often so that a kill leaves checkpoints to resume from.
fn sweep_file(dir: &Path) -> PathBuf {
    let text = format!(
        r#"
name = "tiny"
env = "safe_pendulum"
algorithm = "sac_lag"
seeds = 2
base_config = "{SMOKE}"
[config.sac]
hidden = [16, 16]
learning_starts = 200
[config.on_policy]
hidden = [16]
steps_per_epoch = 400
[config.train]
total_steps = {STEPS}
eval_every = 400
checkpoint_every = 200
[config.train.eval]
episodes = 3
[final_eval]
episodes = 10
[vary]
algorithm = ["sac_lag", "ppo_lag"]
"#
    );
    let path = dir.join("tiny.toml");
    std::fs::write(&path, text).expect("write the sweep file");
    path
}

/// Steps per run of the sweep.
const STEPS: u64 = 1200;

const RUNS: [&str; 4] = [
    "safe_pendulum__sac_lag__0",
    "safe_pendulum__sac_lag__1",
    "safe_pendulum__ppo_lag__0",
    "safe_pendulum__ppo_lag__1",
];

/// progress.csv without the `time/*` columns (wall-clock measurements).
fn rows(run: &Path) -> Vec<Vec<String>> {
    let csv = std::fs::read_to_string(run.join("progress.csv")).expect("progress.csv");
    let table: Vec<Vec<String>> = csv.lines().map(|l| l.split(',').map(String::from).collect()).collect();
    let keep: Vec<usize> = (0..table[0].len()).filter(|&i| !table[0][i].starts_with("time/")).collect();
    table.iter().map(|r| keep.iter().map(|&i| r[i].clone()).collect()).collect()
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every run of `a` and `b` has the same run.json and final evaluation, byte for byte, and the
/// same progress rows (`time/*` aside).
fn same_results(a: &Path, b: &Path, what: &str) {
    for name in RUNS {
        let (ra, rb) = (a.join("runs").join(name), b.join("runs").join(name));
        for f in ["run.json", "final_eval.json", "eval.json"] {
            assert!(read(&ra.join(f)) == read(&rb.join(f)), "{what}: {name}/{f} differs");
        }
        assert_eq!(rows(&ra), rows(&rb), "{what}: {name}/progress.csv differs");
    }
}

/// `tailsafe analyze DIR`; returns analysis.csv.
fn analyze(dir: &Path) -> String {
    let o = run(&["analyze", s(dir)]);
    assert!(o.status.success(), "analyze {}:\n{}", dir.display(), text(&o));
    for f in ["analysis.md", "analysis.json", "return_vs_cvar.png", "learning_curves.png"] {
        assert!(dir.join("analysis").join(f).metadata().is_ok_and(|m| m.len() > 0), "{f} missing or empty");
    }
    String::from_utf8(read(&dir.join("analysis/analysis.csv"))).expect("utf-8")
}

/// Kill `child`'s whole process group (the sweep and its workers).
fn kill_group(child: &mut std::process::Child) {
    let status = Command::new("kill").args(["-KILL", "--", &format!("-{}", child.id())]).status().expect("kill runs");
    assert!(status.success(), "kill failed");
    let _ = child.wait();
}

/// Whether the run `name` under `runs` has finished (its final evaluation is written).
fn finished(runs: &Path, name: &str) -> bool {
    runs.join(name).join("final_eval.json").exists()
}

/// Whether the run `name` under `runs` is unfinished with a checkpoint before the last step
/// (latest.json names `state-{step:010}.json`).
fn midway(runs: &Path, name: &str) -> bool {
    let latest = std::fs::read_to_string(runs.join(name).join("checkpoint/latest.json")).unwrap_or_default();
    let step = latest.split("state-").nth(1).and_then(|t| t.get(..10)).and_then(|t| t.parse::<u64>().ok());
    !finished(runs, name) && step.is_some_and(|step| step < STEPS)
}

#[test]
fn an_interrupted_sweep_resumes_to_the_same_analysis_and_slurm_tasks_match_the_local_backend() {
    let dir = scratch("sweep_tiny");
    let file = sweep_file(&dir);
    let started = Instant::now();

    // The plan: four runs, stable names.
    let o = run(&["sweep", "--config", s(&file), "--list"]);
    assert!(o.status.success(), "{}", text(&o));
    let listed: Vec<String> = String::from_utf8_lossy(&o.stdout).lines().map(|l| l.trim().to_string()).collect();
    let expected: Vec<String> = RUNS.iter().enumerate().map(|(i, n)| format!("{i}  {n}")).collect();
    assert_eq!(listed, expected);

    // Uninterrupted, two workers.
    let full = dir.join("full");
    let o = run(&["sweep", "--config", s(&file), "--out", s(&full), "--workers", "2", "--threads", "1"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("[4/4 done, 0 running, 0 failed"), "{}", text(&o));
    let reference = analyze(&full);
    assert_eq!(reference.lines().count(), 1 + 2, "a header and one row per setting:\n{reference}");
    assert!(reference.lines().nth(1).is_some_and(|l| l.starts_with("safe_pendulum__sac_lag,")), "{reference}");
    // Re-running a finished sweep trains nothing.
    let o = run(&["sweep", "--config", s(&file), "--out", s(&full), "--workers", "2", "--threads", "1"]);
    assert!(o.status.success() && text(&o).matches("had finished: skipped").count() == 4, "{}", text(&o));

    // Killed midway (the sweep and its workers, once a run has finished or checkpointed).
    // The state is read again after the kill: a run seen midway may finish before the kill lands,
    // and such an attempt cannot test a resume, so it is tried again (at most three times).
    let mut attempt = 0;
    let (killed, runs, resumed) = loop {
        let killed = dir.join(format!("killed{attempt}"));
        let runs = killed.join("runs");
        let mut child = tailsafe()
            .args(["sweep", "--config", s(&file), "--out", s(&killed), "--workers", "2", "--threads", "1"])
            .process_group(0)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("the sweep starts");
        let deadline = Instant::now() + Duration::from_secs(60);
        while !(RUNS.iter().any(|n| finished(&runs, n)) && RUNS.iter().any(|n| midway(&runs, n)))
            && Instant::now() < deadline
            && child.try_wait().expect("wait").is_none()
        {
            std::thread::sleep(Duration::from_millis(5));
        }
        let interrupted = child.try_wait().expect("wait").is_none();
        kill_group(&mut child);
        assert!(interrupted, "the sweep finished before it could be killed: make its runs longer");
        let resumed: Vec<&str> = RUNS.iter().copied().filter(|n| midway(&runs, n)).collect();
        attempt += 1;
        if (!resumed.is_empty() && RUNS.iter().any(|n| finished(&runs, n))) || attempt == 3 {
            break (killed, runs, resumed);
        }
    };
    assert!(
        !resumed.is_empty() && RUNS.iter().any(|n| finished(&runs, n)),
        "killed too early or too late ({attempt} attempts)"
    );
    // A run killed between its last checkpoint and its final evaluation: only the evaluation is left.
    let evaluated = RUNS.iter().copied().find(|n| finished(&runs, n)).expect("a finished run");
    std::fs::remove_file(runs.join(evaluated).join("final_eval.json")).expect("remove final_eval.json");
    let o = run(&["sweep", "--config", s(&file), "--out", s(&killed), "--workers", "2", "--threads", "1"]);
    assert!(o.status.success(), "{}", text(&o));
    same_results(&full, &killed, "killed and re-run");
    let log = |name: &str| std::fs::read_to_string(killed.join("logs").join(format!("{name}.log"))).expect("log");
    for name in &resumed {
        assert!(log(name).contains(&format!("{name}: resumed from step")), "{name}:\n{}", log(name));
    }
    assert!(log(evaluated).contains(&format!("{evaluated}: evaluated")), "{evaluated}:\n{}", log(evaluated));
    assert_eq!(analyze(&killed), reference, "the analysis of the interrupted sweep differs");

    // SLURM: the script passes `bash -n`, and its array tasks, run here, match the local backend.
    let slurm = dir.join("slurm");
    let o = run(&["sweep", "--config", s(&file), "--out", s(&slurm), "--slurm", "--time", "00:10:00", "--mem", "1G"]);
    assert!(o.status.success(), "{}", text(&o));
    let script = slurm.join("sweep.slurm");
    let body = String::from_utf8(read(&script)).expect("utf-8");
    for line in
        ["#SBATCH --array=0-3\n", "#SBATCH --time=00:10:00\n", "#SBATCH --mem=1G\n", "#SBATCH --cpus-per-task=1\n"]
    {
        assert!(body.contains(line), "{line:?} missing:\n{body}");
    }
    let check = Command::new("bash").arg("-n").arg(&script).output().expect("bash runs");
    assert!(check.status.success(), "bash -n: {}", text(&check));
    for task in 0..RUNS.len() {
        let o = Command::new("bash")
            .arg(&script)
            .env("SLURM_ARRAY_TASK_ID", task.to_string())
            .env_remove("SLURM_CPUS_PER_TASK")
            .output()
            .expect("bash runs");
        assert!(o.status.success(), "array task {task}:\n{}", text(&o));
    }
    same_results(&full, &slurm, "SLURM array tasks");
    assert_eq!(analyze(&slurm), reference, "the analysis of the SLURM tasks differs");
    // A task index past the end is named.
    let o =
        tailsafe().args(["sweep", "--config", s(&file), "--out", s(&slurm)]).env("SLURM_ARRAY_TASK_ID", "4").output();
    let o = o.expect("the binary runs");
    assert!(!o.status.success() && text(&o).contains("task 4 is out of range"), "{}", text(&o));
    eprintln!("sweep test: {:.1} s", started.elapsed().as_secs_f64());
}

#[test]
fn a_failed_run_is_named_and_the_others_finish() {
    let dir = scratch("sweep_failure");
    let file = sweep_file(&dir);
    let text_of =
        std::fs::read_to_string(&file).expect("read").replace(&format!("total_steps = {STEPS}"), "total_steps = 400");
    std::fs::write(&file, text_of.replace("checkpoint_every = 200", "checkpoint_every = 400")).expect("write");
    let out = dir.join("out");
    // Another run in one of the sweep's folders: that run fails, naming it; the others finish.
    let foreign = out.join("runs").join(RUNS[1]);
    std::fs::create_dir_all(&foreign).expect("mkdir");
    let spec = tailsafe::run::RunSpec::new(tailsafe::run::Algorithm::Wcsac, tailsafe::env::EnvId::Drone, 9);
    spec.save(&foreign).expect("run.json");
    let o = run(&["sweep", "--config", s(&file), "--out", s(&out), "--workers", "2", "--threads", "1"]);
    assert!(!o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("1 of 4 runs failed") && t.contains(&format!("{} (task 1)", RUNS[1])), "{t}");
    assert!(t.contains("is another run than the sweep's"), "{t}");
    for (i, name) in RUNS.iter().enumerate() {
        assert_eq!(out.join("runs").join(name).join("final_eval.json").exists(), i != 1, "{name}");
    }
    // analyze reports the missing run and aggregates the rest.
    let o = run(&["analyze", s(&out)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains(&format!("Not finished, left out: {}", RUNS[1])), "{}", text(&o));
    assert!(text(&o).contains("| 1 of 2 |"), "{}", text(&o));
    // Errors in the sweep file name the key or value.
    let bad = dir.join("bad.toml");
    let base = std::fs::read_to_string(&file).expect("read");
    for (from, to, needle) in [
        ("[vary]", "[vary]\n\"sac.batch_sise\" = [32]", "batch_sise"),
        ("[vary]", "[vary]\n\"sac.batch_size\" = [0]", "vary.sac.batch_size = 0"),
        ("seeds = 2", "seeds = 2\nworkers = 3", "workers"),
    ] {
        std::fs::write(&bad, base.replace(from, to)).expect("write");
        let o = run(&["sweep", "--config", s(&bad), "--list"]);
        assert!(!o.status.success() && text(&o).contains(needle), "{needle}: {}", text(&o));
    }
}

#[test]
fn compare_with_workers_gives_the_same_table() {
    let dir = scratch("sweep_compare");
    let args = |out: &Path, workers: &str| -> Vec<String> {
        [
            "compare",
            "--env",
            "safe_pendulum",
            "--algos",
            "sac_lag,wcsac",
            "--seeds",
            "1",
            "--steps",
            "600",
            "--episodes",
            "10",
            "--eval-episodes",
            "3",
            "--threads",
            "1",
            "--config",
            SMOKE,
            "--workers",
            workers,
            "--out",
            s(out),
        ]
        .map(String::from)
        .to_vec()
    };
    let (one, two) = (dir.join("one"), dir.join("two"));
    let o = tailsafe().args(args(&one, "1")).output().expect("runs");
    assert!(o.status.success(), "{}", text(&o));
    let o = tailsafe().args(args(&two, "2")).output().expect("runs");
    assert!(o.status.success(), "{}", text(&o));
    assert!(read(&one.join("results.csv")) == read(&two.join("results.csv")), "results.csv differs with --workers 2");
    // A comparison is a sweep: analyze reads it.
    let o = run(&["analyze", s(&two)]);
    assert!(o.status.success() && text(&o).contains("safe_pendulum__wcsac"), "{}", text(&o));
}
