//! Fitting the value networks: `vf_iters` full-batch Adam steps on the mean squared error
//! against the rewards-to-go (openai/safety-starter-agents 4151a28, `safe_rl/pg/run_agent.py`
//! l. 235–244 and 316–318).
//!
//! The fit is most of CPO's compute (2 networks × 80 forward and backward passes over the
//! epoch per update); it runs on [`Mlp`]'s passes, whose tanh is the vectorised
//! [`kernels::tanh`](crate::nn::kernels::tanh) (libm's scalar `tanhf` took three quarters of the
//! time before).

use crate::nn::{Adam, Mlp, Tape};
use crate::{Error, Result};

/// `iters` full-batch Adam steps of `net` on mean((target − V(s))²); returns the loss before the
/// first step (the reference logs `LossV` before the update). A non-finite gradient is an error
/// and leaves the network as it was before that step.
///
/// # Shapes
/// `obs`: `[n, input]`; `target`: `[n]`.
pub fn fit(net: &mut Mlp, adam: &mut Adam, obs: &[f32], target: &[f32], iters: usize) -> Result<f64> {
    let n = target.len();
    if obs.len() != n * net.input_dim() || net.output_dim() != 1 {
        return Err(Error::Shape(format!(
            "value fit: {} observation values for {n} targets of a network with input {} and output {}",
            obs.len(),
            net.input_dim(),
            net.output_dim()
        )));
    }
    let mut tape = Tape::default();
    let mut d_out = vec![0.0f32; n];
    let mut grads = vec![0.0f32; net.num_params()];
    let mut first_loss = f64::NAN;
    for it in 0..iters {
        net.forward(obs, n, &mut tape);
        let mut loss = 0.0;
        for (i, (y, t)) in tape.output().iter().zip(target).enumerate() {
            let e = f64::from(*y) - f64::from(*t);
            loss += e * e;
            d_out[i] = (2.0 * e / n as f64) as f32;
        }
        if it == 0 {
            first_loss = loss / n as f64;
        }
        net.backward(obs, &mut tape, &d_out, Some(&mut grads), None);
        adam.step(net.params_mut(), &grads)?;
    }
    Ok(first_loss)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::Rng;
    use crate::nn::{Activation, AdamConfig, MlpSpec};

    fn batch(n: usize, d: usize, seed: u64) -> Vec<f32> {
        let mut rng = Rng::seed_from(seed);
        (0..n * d).map(|_| rng.uniform_range(-2.0, 2.0) as f32).collect()
    }

    #[test]
    fn fitting_reduces_the_error() -> Result<()> {
        let mut net = Mlp::new(MlpSpec::new(2, &[16, 16], 1, Activation::Tanh)?, &mut Rng::seed_from(4));
        let obs = batch(64, 2, 5);
        let target: Vec<f32> = obs.chunks(2).map(|o| o[0] - 0.5 * o[1]).collect();
        let mut adam = Adam::new(AdamConfig::with_lr(1e-2), net.num_params());
        let before = fit(&mut net, &mut adam, &obs, &target, 200)?;
        let after = fit(&mut net, &mut adam, &obs, &target, 1)?;
        assert!(after < 0.05 * before, "{before} → {after}");
        assert!(fit(&mut net, &mut adam, &obs[..10], &target, 1).is_err());
        Ok(())
    }
}
