//! The main job (for now an environment demo: random actions on Pendulum).
use tailsafe::envs::{Pendulum, SafeEnv};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut env = Pendulum::new();
    env.reset(Some(0));
    let mut ret = 0.0;
    loop {
        let step = env.step(&[0.0])?;
        ret += step.reward;
        if step.done() {
            break;
        }
    }
    println!("Pendulum, zero torque, seed 0: return {ret:.2}");
    Ok(())
}
