//! SAC on Gymnasium Pendulum-v1 with the common settings (256×256 networks, batch 256, one
//! update per environment step, learning starts at 1000), 20k steps: prints the environment
//! steps per second, the share of time in updates, and the final deterministic evaluation over
//! 10 episodes with seeds 10000–10009 — the comparison CleanRL and stable-baselines3 are run with.
//!
//! `cargo run --release --example pendulum_sac [-- --steps N --seed S --threads T]`

use tailsafe::algos::sac::{Sac, SacConfig};
use tailsafe::envs::{Pendulum, SafeEnv};
use tailsafe::eval::EvalConfig;
use tailsafe::train::{OffPolicyTrainer, TrainConfig};

fn arg(name: &str, default: u64) -> u64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (steps, seed, threads) = (arg("--steps", 20_000), arg("--seed", 1), arg("--threads", 2) as usize);
    let env = Pendulum::new();
    let cfg = SacConfig { learning_starts: 1000, threads, ..SacConfig::default() };
    let sac = Sac::new(cfg, env.observation_space(), env.action_space(), env.max_episode_steps(), seed)?;
    let train = TrainConfig {
        total_steps: steps,
        eval_every: 5_000,
        eval: EvalConfig { episodes: 10, seed: 10_000, ..EvalConfig::default() },
        seed,
        ..TrainConfig::default()
    };
    let mut trainer = OffPolicyTrainer::new(env, Pendulum::new(), sac, train, None)?;
    let summary = trainer.run()?;
    for row in &summary.rows {
        let get = |k: &str| row.iter().find(|(c, _)| c == k).map_or(f64::NAN, |(_, v)| *v);
        println!(
            "step {:>6}: eval return {:>8.1}  train return {:>8.1}  sps {:>6.1}  update share {:.2}",
            get("steps"),
            get("metrics/ep_ret"),
            get("train/ep_ret"),
            get("time/sps"),
            get("time/update_share")
        );
    }
    println!(
        "Pendulum SAC, {steps} steps, seed {seed}: {:.1} env steps/s overall ({:.0}% of the time in updates); \
         final evaluation over 10 episodes (seeds 10000-10009): return {:.1} ± {:.1}",
        summary.steps_per_second,
        100.0 * summary.update_share,
        summary.final_eval.ret.mean,
        summary.final_eval.ret.std
    );
    Ok(())
}
