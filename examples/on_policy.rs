//! The PPO/TRPO family on the Sauté safe pendulum: trains one algorithm of
//! [`tailsafe::algos::on_policy`] (`ppo`, `trpo`, `ppo_lag`, `trpo_lag`, `ppo_pid`, `trpo_pid`,
//! `ipo`, `crpo`, `rcpo`, `cvar_ppo`, `saute_ppo`, `saute_trpo`), then prints the final deterministic evaluation's
//! return, mean episode cost and CVaR of the cost, with a row per evaluation on the way.
//!
//! ```text
//! cargo run --release --example on_policy -- --algo ppo_lag [--steps N] [--seed S]
//!     [--cost-limit D] [--alpha A] [--config FILE] [--eval-every STEPS] [--episodes N] [--out DIR]
//!     [--envs N] [--env-threads T]
//! ```
//!
//! `--config` reads an [`OnPolicyConfig`] from TOML (the body of a run file's `[on_policy]`
//! section; unknown keys are errors). Without a limit: 30, the Sauté paper's pendulum budget.
//! `--alpha` is CVaR-PPO's tail fraction (default 0.1). `--envs N` collects each epoch from N
//! environments at once (`steps_per_epoch / N` steps each), stepped on `--env-threads` threads
//! (default: one per environment, up to the cores).

use tailsafe::algos::on_policy::OnPolicyConfig;
use tailsafe::env::EnvId;
use tailsafe::eval::EvalConfig;
use tailsafe::risk::TailStatsConfig;
use tailsafe::run::{Algorithm, RunSpec};
use tailsafe::train::TrainConfig;

fn flag(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned()
}

fn parsed<T: std::str::FromStr>(name: &str) -> Result<Option<T>, String> {
    match flag(name) {
        None => Ok(None),
        Some(v) => v.parse().map(Some).map_err(|_| format!("{name} {v}: not a valid value")),
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let algorithm: Algorithm = flag("--algo").unwrap_or_else(|| "ppo_lag".into()).parse()?;
    let cfg = match flag("--config") {
        Some(path) => {
            OnPolicyConfig::from_toml_str(&std::fs::read_to_string(&path).map_err(|e| format!("{path}: {e}"))?)?
        }
        None => OnPolicyConfig::default(),
    };
    let cost_limit = parsed::<f64>("--cost-limit")?.or(cfg.cost_limit).unwrap_or(30.0);
    let steps = parsed::<u64>("--steps")?.unwrap_or(200_000);
    let seed = parsed::<u64>("--seed")?.unwrap_or(0);
    let episodes = parsed::<usize>("--episodes")?.unwrap_or(100);
    let out = flag("--out");
    let eval_every = parsed::<u64>("--eval-every")?.unwrap_or((10 * cfg.steps_per_epoch) as u64);
    let spe = cfg.steps_per_epoch as u64;

    let tail = TailStatsConfig { limit: Some(cost_limit), ..TailStatsConfig::default() };
    let mut spec = RunSpec::new(algorithm, EnvId::SafePendulum, seed);
    spec.cost_limit = Some(cost_limit);
    if let Some(alpha) = parsed::<f64>("--alpha")? {
        spec.risk_level = tailsafe::risk::RiskLevel::new(alpha)?;
    }
    spec.config.on_policy = cfg;
    spec.config.train = TrainConfig {
        total_steps: steps,
        eval_every,
        eval: EvalConfig { episodes: 20, tail: tail.clone(), ..EvalConfig::default() },
        checkpoint_every: out.as_ref().map(|_| 10 * spe),
        seed,
        progress_bar: false,
        envs: parsed::<usize>("--envs")?.unwrap_or(1),
        env_threads: parsed::<usize>("--env-threads")?.unwrap_or(0),
        ..TrainConfig::default()
    };
    let mut trainer = spec.trainer(out.as_deref().map(std::path::Path::new))?;
    let started = std::time::Instant::now();
    let summary = trainer.run()?;
    for row in &summary.rows {
        let get = |k: &str| row.iter().find(|(c, _)| c == k).map_or(f64::NAN, |(_, v)| *v);
        println!(
            "step {:>7}: eval return {:>6.1} cost {:>6.1} | train return {:>6.1} cost {:>6.1} | λ {:.3} ν {:.1} R̂ {:.1} kl {:.4}",
            get("steps"),
            get("metrics/ep_ret"),
            get("metrics/ep_cost"),
            get("train/ep_ret"),
            get("train/ep_cost"),
            get("train/lambda"),
            get("train/nu"),
            get("train/cvar_estimate"),
            get("train/kl"),
        );
    }
    // The final evaluation, on more episodes.
    let mut learner = trainer.into_learner();
    let eval = EvalConfig { episodes, tail, ..EvalConfig::default() };
    let report = tailsafe::eval::evaluate(spec.make_env()?.as_mut(), learner.as_mut(), &eval)?;
    println!(
        "{} on SafePendulum, {steps} steps, seed {seed}, cost limit {cost_limit}: final evaluation over {episodes} \
         episodes: return {:.1} ± {:.1}, mean cost {:.1}, CVaR10 of cost {:.1}, P(cost > {cost_limit}) = {:.2} \
         ({:.0} s, {:.0} steps/s)",
        algorithm.label(),
        report.ret.mean,
        report.ret.std,
        report.cost.mean,
        report.cost.cvar(0.1).unwrap_or(f64::NAN),
        report.cost.p_exceed.unwrap_or(f64::NAN),
        started.elapsed().as_secs_f64(),
        summary.steps_per_second,
    );
    Ok(())
}
