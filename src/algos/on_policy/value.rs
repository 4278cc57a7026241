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

/// [`fit`] with the value clipping of PPO implementations (OpenAI baselines `ppo2/model.py`,
/// cleanrl `ppo_continuous_action.py` with `clip_vloss`): the loss is
/// mean(max((V − R)², (V_clip − R)²)) with V_clip = V_old + clip(V − V_old, −ε, ε), so the fit
/// cannot move a state's value further than ε from `old` by making its error larger. The
/// gradient flows through whichever term is the maximum (through V_clip only while
/// |V − V_old| < ε). Returns the loss before the first step.
///
/// # Shapes
/// `obs`: `[n, input]`; `target`, `old`: `[n]`.
pub fn fit_clipped(
    net: &mut Mlp,
    adam: &mut Adam,
    obs: &[f32],
    target: &[f32],
    old: &[f32],
    clip: f64,
    iters: usize,
) -> Result<f64> {
    let n = target.len();
    if obs.len() != n * net.input_dim() || net.output_dim() != 1 || old.len() != n {
        return Err(Error::Shape(format!(
            "clipped value fit: {} observation values and {} old values for {n} targets of a network with input {} \
             and output {}",
            obs.len(),
            old.len(),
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
        for (i, ((y, t), o)) in tape.output().iter().zip(target).zip(old).enumerate() {
            let (y, t, o) = (f64::from(*y), f64::from(*t), f64::from(*o));
            let e = y - t;
            let delta = y - o;
            let e_clip = o + delta.clamp(-clip, clip) - t;
            if e * e >= e_clip * e_clip {
                loss += e * e;
                d_out[i] = (2.0 * e / n as f64) as f32;
            } else {
                loss += e_clip * e_clip;
                let through = if delta.abs() < clip { 1.0 } else { 0.0 };
                d_out[i] = (2.0 * e_clip * through / n as f64) as f32;
            }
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

    /// Within ε of the old values the clipped fit is the plain fit; a state whose value would
    /// leave the ε band by a step that raises its error gets no gradient from the clipped term.
    #[test]
    fn clipped_fit_equals_the_plain_fit_inside_the_band_and_bounds_the_move() -> Result<()> {
        let net0 = Mlp::new(MlpSpec::new(2, &[8], 1, Activation::Tanh)?, &mut Rng::seed_from(6));
        let obs = batch(32, 2, 7);
        let target: Vec<f32> = obs.chunks(2).map(|o| 0.3 * o[0]).collect();
        let mut tape = Tape::default();
        let old = net0.forward(&obs, 32, &mut tape).to_vec();
        // One step from V = V_old: both terms are equal, and the gradient is the plain one.
        let (mut a, mut b) = (net0.clone(), net0.clone());
        let (mut adam_a, mut adam_b) = (
            Adam::new(AdamConfig::with_lr(1e-3), a.num_params()),
            Adam::new(AdamConfig::with_lr(1e-3), b.num_params()),
        );
        let la = fit(&mut a, &mut adam_a, &obs, &target, 1)?;
        let lb = fit_clipped(&mut b, &mut adam_b, &obs, &target, &old, 0.2, 1)?;
        assert_eq!(la, lb);
        assert_eq!(a.params(), b.params());
        // Many large steps with a tiny ε: the values stay near the band where the targets are far.
        let mut c = net0.clone();
        let mut adam_c = Adam::new(AdamConfig::with_lr(1e-2), c.num_params());
        let far: Vec<f32> = target.iter().map(|t| t + 5.0).collect();
        fit_clipped(&mut c, &mut adam_c, &obs, &far, &old, 0.05, 200)?;
        let mut plain = net0.clone();
        let mut adam_p = Adam::new(AdamConfig::with_lr(1e-2), plain.num_params());
        fit(&mut plain, &mut adam_p, &obs, &far, 200)?;
        let moved = |net: &Mlp| -> f64 {
            let mut tape = Tape::default();
            let v = net.forward(&obs, 32, &mut tape);
            v.iter().zip(&old).map(|(v, o)| f64::from((v - o).abs())).sum::<f64>() / 32.0
        };
        // Towards a far target, past the band the clipped error is the larger one and its
        // gradient is 0: the clipped fit stops near the band, the plain fit does not.
        let (mc, mp) = (moved(&c), moved(&plain));
        assert!(mc < 0.25 * mp, "clipped fit moved {mc}, plain {mp}");
        assert!(fit_clipped(&mut c, &mut adam_c, &obs, &far, &old[..3], 0.05, 1).is_err());
        Ok(())
    }
}
