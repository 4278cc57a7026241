//! The safety layer's linear constraint models (Dalal et al. 2018): how well each fits, on the
//! drone and the SafePendulum, for the paper's one-step model and for its extensions (a learned
//! passive change, `drift`, and a longer `horizon`).
//!
//! ```text
//! cargo run --release --example safety_layer -- [--samples N] [--seed S]
//! ```
//!
//! For every environment and model it pretrains on `--samples` random-action transitions
//! (20 % held out) and prints each signal's held-out R² of the predicted change and of the
//! predicted value, with the time the pretraining took. The learning comparison on the drone
//! (SAC with the layer against SAC and SAC-Lagrangian) is `tailsafe compare --env drone --algos
//! sac,sac+safety_layer,sac_lag --config configs/drone_safety_layer.toml` (see the README).

use std::time::Instant;
use tailsafe::algos::safety_layer::{ConstraintModel, ModelConfig};
use tailsafe::envs::{Drone, SafeEnv, SafePendulum};

fn flag(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let samples: usize = flag("--samples").map(|s| s.parse()).transpose()?.unwrap_or(20_000);
    let seed: u64 = flag("--seed").map(|s| s.parse()).transpose()?.unwrap_or(0);
    let models = [
        ("paper (k = 1)", 1, false),
        ("drift, k = 1", 1, true),
        ("drift, k = 5", 5, true),
        ("drift, k = 10", 10, true),
    ];
    println!(
        "| environment | model | signal | train | held out | held-out loss | R² of the change | R² of the value | seconds |"
    );
    println!("|---|---|---|---:|---:|---:|---:|---:|---:|");
    for env_name in ["drone", "safe_pendulum"] {
        for (label, horizon, drift) in models {
            let mut env: Box<dyn SafeEnv> = match env_name {
                "drone" => Box::new(Drone::with_defaults()),
                _ => Box::new(SafePendulum::new()),
            };
            let cfg = ModelConfig { samples, horizon, drift, ..ModelConfig::default() };
            let started = Instant::now();
            let model = ConstraintModel::pretrain(env.as_mut(), &cfg, seed)?;
            let secs = started.elapsed().as_secs_f64();
            for f in model.fit() {
                println!(
                    "| {env_name} | {label} | {} | {} | {} | {:.3} | {:.3} | {:.4} | {secs:.1} |",
                    f.signal, f.train_samples, f.held_out_samples, f.held_out_loss, f.r2_change, f.r2_next
                );
            }
        }
    }
    Ok(())
}
