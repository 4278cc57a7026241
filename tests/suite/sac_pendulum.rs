#![cfg(feature = "training")]
//! SAC learns Pendulum-v1, and the off-policy loop is deterministic, resumable and guarded.

use tailsafe::algos::sac::{Sac, SacConfig};
use tailsafe::envs::{Pendulum, SafeEnv};
use tailsafe::eval::EvalConfig;
use tailsafe::risk::TailStatsConfig;
use tailsafe::train::{Row, TrainConfig, Trainer};

fn small_sac() -> SacConfig {
    // Small networks keep the test fast; CleanRL's critic learning rate (1e-3) for speed.
    SacConfig {
        hidden: vec![64, 64],
        critic_lr: 1e-3,
        batch_size: 128,
        learning_starts: 1000,
        threads: 1,
        ..Default::default()
    }
}

fn quick_eval(episodes: usize) -> EvalConfig {
    EvalConfig {
        episodes,
        tail: TailStatsConfig { bootstrap_resamples: 100, ..Default::default() },
        ..Default::default()
    }
}

fn learner(cfg: SacConfig) -> Box<Sac> {
    let env = Pendulum::new();
    Box::new(Sac::new(cfg, env.observation_space(), env.action_space(), env.max_episode_steps(), 3).expect("sac"))
}

fn trainer(cfg: SacConfig, train: TrainConfig, dir: Option<&std::path::Path>) -> Trainer<Sac> {
    Trainer::new(Pendulum::new(), Pendulum::new(), learner(cfg), train, dir).expect("trainer")
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("tailsafe-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Rows without the wall-clock columns (`time/*`), which are the only ones allowed to differ.
fn deterministic_part(rows: &[Row]) -> Vec<Row> {
    rows.iter().map(|r| r.iter().filter(|(k, _)| !k.starts_with("time/")).cloned().collect()).collect()
}

#[test]
fn sac_learns_pendulum() {
    // A random policy scores about −1200; swinging up and balancing scores −120 to −200.
    let train =
        TrainConfig { total_steps: 8_000, eval_every: 4_000, eval: quick_eval(10), seed: 1, ..Default::default() };
    let summary = trainer(small_sac(), train, None).run().expect("train");
    let ret = summary.final_eval.ret.mean;
    eprintln!("SAC Pendulum 8k steps: eval return {ret:.1} ± {:.1}", summary.final_eval.ret.std);
    assert!(ret >= -250.0, "mean evaluation return {ret:.1} < −250");
}

#[test]
fn same_seed_same_run() {
    let train = TrainConfig { total_steps: 1_600, eval_every: 400, eval: quick_eval(2), seed: 5, ..Default::default() };
    let cfg = SacConfig { learning_starts: 200, ..small_sac() };
    let mut a = trainer(cfg.clone(), train.clone(), None);
    let mut b = trainer(SacConfig { threads: 2, ..cfg }, train, None);
    let (ra, rb) = (a.run().expect("a"), b.run().expect("b"));
    assert_eq!(ra.rows.len(), 4);
    // Two threads give the same run as one (each network is updated by one lane).
    assert_eq!(deterministic_part(&ra.rows), deterministic_part(&rb.rows));
    assert_eq!(a.learner().flat_params(), b.learner().flat_params());
    assert_eq!(ra.final_eval, rb.final_eval);
}

#[test]
fn resuming_a_checkpoint_continues_exactly() {
    let cfg = SacConfig { learning_starts: 300, ..small_sac() };
    let train = TrainConfig {
        total_steps: 2_000,
        eval_every: 500,
        checkpoint_every: Some(700),
        eval: quick_eval(2),
        seed: 9,
        ..Default::default()
    };
    // The uninterrupted run.
    let dir_a = temp_dir("resume-a");
    let mut a = trainer(cfg.clone(), train.clone(), Some(&dir_a));
    let ra = a.run().expect("a");
    // The same run, killed at step 1300 (its last checkpoint is at the episode end at 800)…
    let dir_b = temp_dir("resume-b");
    let mut b = trainer(cfg.clone(), train, Some(&dir_b));
    b.run_until(1_300).expect("b");
    drop(b);
    // …and resumed from that checkpoint with fresh environments and a fresh learner.
    let mut c = Trainer::resume(Pendulum::new(), Pendulum::new(), learner(cfg), &dir_b, None).expect("resume");
    assert_eq!(c.step(), 800);
    let rc = c.run().expect("c");
    assert_eq!(deterministic_part(&ra.rows), deterministic_part(&rc.rows));
    assert_eq!(a.learner().flat_params(), c.learner().flat_params());
    assert_eq!(ra.final_eval, rc.final_eval);
    let csv = std::fs::read_to_string(dir_b.join("progress.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 1 + 4, "header and one row per evaluation");
    assert!(csv.lines().next().is_some_and(|h| h.contains("metrics/ep_cost_cvar10") && !h.contains("train/lambda")));
    let _ = std::fs::remove_dir_all(&dir_a);
    let _ = std::fs::remove_dir_all(&dir_b);
}

#[test]
fn a_checkpoint_for_another_environment_or_a_corrupt_one_is_refused() {
    let train = TrainConfig {
        total_steps: 400,
        eval_every: 0,
        checkpoint_every: Some(200),
        eval: quick_eval(1),
        ..Default::default()
    };
    let dir = temp_dir("refuse");
    let cfg = SacConfig { learning_starts: 100, ..small_sac() };
    trainer(cfg.clone(), train, Some(&dir)).run().expect("train");
    let other = tailsafe::envs::SafePendulum::new();
    let err = Trainer::resume(other.clone(), other, learner(cfg.clone()), &dir, None).expect_err("other env");
    assert!(err.to_string().contains("Pendulum"), "{err}");
    // Flip one byte of the newest weights file.
    let ckpt = dir.join("checkpoint");
    let newest = std::fs::read_dir(&ckpt)
        .expect("dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .max()
        .expect("weights");
    let mut bytes = std::fs::read(&newest).expect("read");
    bytes[100] ^= 1;
    std::fs::write(&newest, bytes).expect("write");
    let err = Trainer::resume(Pendulum::new(), Pendulum::new(), learner(cfg), &dir, None).expect_err("corrupt");
    assert!(err.to_string().contains("corrupt"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
