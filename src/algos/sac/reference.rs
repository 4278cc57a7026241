//! The SAC / SAC-Lagrangian / WCSAC update in plain candle-nn with autograd: the readable
//! specification of [`Sac::update`] and its test oracle. `tests/suite/fast_path_numerics.rs` runs both
//! from the same initial weights, batches and reparameterisation noise and compares every
//! parameter after k updates; `benches/updates.rs` times it as the "before". It is not used for
//! training.

use super::{Entropy, Sac};
use crate::buffer::Batch;
use crate::lagrange::Multiplier;
use crate::nn::reference::{CandleCritic, CandleMlp, adam, softplus, variance};
use crate::nn::safety_critic::{VARIANCE_MAX, VARIANCE_MIN};
use crate::nn::{LogStdBounds, VarianceLoss};
use crate::{Error, Result};
use candle_core::{D, DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer};

/// The complete SAC / SAC-Lagrangian / WCSAC update of [`Sac::update`] in plain candle-nn with
/// autograd, started from a [`Sac`]'s current weights and driven by the same batches and
/// reparameterisation noise.
pub struct CandleSac {
    actor: CandleMlp,
    actor_opt: AdamW,
    q1: CandleCritic,
    q2: CandleCritic,
    cost_mean: Option<CandleCritic>,
    cost_var: Option<CandleCritic>,
    coefficient: f64,
    variance_mse: bool,
    log_alpha: Var,
    alpha_opt: Option<AdamW>,
    target_entropy: f64,
    lambda_raw: Option<Var>,
    lambda_opt: Option<AdamW>,
    cost_target: f64,
    damping: f64,
    gamma: f64,
    cost_gamma: f64,
    tau: f64,
    act_dim: usize,
    log_std: LogStdBounds,
}

impl CandleSac {
    /// A copy of `sac`'s networks, temperature and multiplier as candle `Var`s with fresh AdamW
    /// optimisers (so build it from a learner that has not been updated yet to compare them).
    pub fn from_sac(sac: &Sac) -> Result<Self> {
        let cfg = sac.config();
        let actor = CandleMlp::from_mlp(&sac.actor.net)?;
        let actor_opt = adam(actor.vars(), cfg.actor_lr)?;
        let q1 = CandleCritic::new(&sac.critic.q1, cfg.critic_lr)?;
        let q2 = CandleCritic::new(&sac.critic.q2, cfg.critic_lr)?;
        let log_alpha = Var::new(&[sac.alpha().ln() as f32], &Device::Cpu)?;
        let (alpha_opt, target_entropy) = match cfg.entropy {
            Entropy::Auto { lr, target, .. } => {
                (Some(adam(vec![log_alpha.clone()], lr)?), target.unwrap_or(-(sac.act_dim() as f64)))
            }
            Entropy::Fixed { .. } => (None, 0.0),
        };
        let (mut cost_mean, mut cost_var, mut lambda_raw, mut lambda_opt) = (None, None, None, None);
        let (mut coefficient, mut cost_target, mut damping, mut cost_gamma) = (0.0, 0.0, 0.0, 0.99);
        let mut variance_mse = false;
        if let (Some(super::CostTerm::Critic(c)), Some(ccfg)) = (&sac.constraint, &cfg.constraint) {
            let lr = ccfg.lr.unwrap_or(cfg.critic_lr);
            let critic = c.gaussian().ok_or_else(|| {
                Error::InvalidConfig("the candle reference implements the Gaussian safety critic".into())
            })?;
            cost_mean = Some(CandleCritic::new(&critic.mean, lr)?);
            cost_var = critic.variance.as_ref().map(|v| CandleCritic::new(v, lr)).transpose()?;
            coefficient = f64::from(critic.coefficient());
            if ccfg.lagrange.multiplier != Multiplier::Softplus {
                return Err(Error::InvalidConfig("the candle reference implements the softplus multiplier".into()));
            }
            let raw = c.lagrange.state().raw;
            let var = Var::new(&[raw], &Device::Cpu)?;
            lambda_opt = Some(adam(vec![var.clone()], ccfg.lagrange.lr)?);
            lambda_raw = Some(var);
            cost_target = c.target;
            damping = c.damping;
            cost_gamma = ccfg.cost_gamma;
            variance_mse = ccfg.variance_loss == VarianceLoss::Mse;
        }
        Ok(Self {
            actor,
            actor_opt,
            q1,
            q2,
            cost_mean,
            cost_var,
            coefficient,
            variance_mse,
            log_alpha,
            alpha_opt,
            target_entropy,
            lambda_raw,
            lambda_opt,
            cost_target,
            damping,
            gamma: cfg.gamma,
            cost_gamma,
            tau: cfg.tau,
            act_dim: sac.act_dim(),
            log_std: cfg.log_std,
        })
    }

    /// a = tanh(μ + σε) and log π(a|s) `[batch]` for the observations `obs`.
    fn sample(&self, obs: &Tensor, noise: &Tensor) -> Result<(Tensor, Tensor)> {
        let d = self.act_dim;
        let y = self.actor.forward(obs)?;
        let mu = y.narrow(1, 0, d)?;
        let raw = y.narrow(1, d, d)?;
        let log_std = match self.log_std {
            LogStdBounds::Clip { min, max } => raw.clamp(min, max),
            LogStdBounds::Tanh { min, max } => ((raw.tanh()? + 1.0)? * f64::from(0.5 * (max - min)))? + f64::from(min),
        }?;
        let u = (&mu + (log_std.exp()? * noise)?)?;
        let a = u.tanh()?;
        // log N(u; μ, σ) − Σ 2(log 2 − u − softplus(−2u))
        let gauss = (((noise.sqr()? * -0.5)? - &log_std)? - 0.5 * (2.0 * std::f64::consts::PI).ln())?;
        let squash = (((u.neg()? + std::f64::consts::LN_2)? - softplus(&(&u * -2.0)?)?)? * 2.0)?;
        let logp = (gauss - squash)?.sum(D::Minus1)?;
        Ok((a, logp))
    }

    /// One update on `batch` with the reparameterisation noise of the targets' sample
    /// (`noise_next`) and of the actor loss's sample (`noise_cur`), both `[batch, act_dim]`.
    pub fn update(&mut self, batch: &Batch, noise_next: &[f32], noise_cur: &[f32]) -> Result<()> {
        let dev = Device::Cpu;
        let (n, od, ad) = (batch.size, batch.obs_dim, batch.act_dim);
        let obs = Tensor::from_slice(&batch.obs, (n, od), &dev)?;
        let act = Tensor::from_slice(&batch.act, (n, ad), &dev)?;
        let next_obs = Tensor::from_slice(&batch.next_obs, (n, od), &dev)?;
        let reward = Tensor::from_slice(&batch.reward, (n, 1), &dev)?;
        let cost = Tensor::from_slice(&batch.cost, (n, 1), &dev)?;
        let not_done = (1.0 - Tensor::from_slice(&batch.terminated, (n, 1), &dev)?)?;
        let eps_next = Tensor::from_slice(noise_next, (n, ad), &dev)?;
        let eps_cur = Tensor::from_slice(noise_cur, (n, ad), &dev)?;
        let alpha = self.log_alpha.as_tensor().exp()?.to_vec1::<f32>()?[0] as f64;

        // Critic targets (no gradient).
        let (a_next, logp_next) = self.sample(&next_obs, &eps_next)?;
        let x_next = Tensor::cat(&[&next_obs, &a_next.detach()], 1)?;
        let x = Tensor::cat(&[&obs, &act], 1)?;
        let q_next = self.q1.target.forward(&x_next)?.minimum(&self.q2.target.forward(&x_next)?)?;
        let v_next = (q_next - (logp_next.unsqueeze(1)? * alpha)?)?;
        let y = (&reward + ((&not_done * v_next)? * self.gamma)?)?.detach();
        // Critic losses and steps.
        for q in [&mut self.q1, &mut self.q2] {
            let loss = ((q.online.forward(&x)? - &y)?.sqr()?.mean_all()? * 0.5)?;
            q.opt.backward_step(&loss)?;
        }
        // Safety critic.
        let mut risk_buffer = 0.0;
        if let Some(cm) = &mut self.cost_mean {
            let qc = cm.online.forward(&x)?;
            let qc_next = cm.target.forward(&x_next)?;
            let qc_t = (&cost + ((&not_done * &qc_next)? * self.cost_gamma)?)?.detach();
            let loss = ((&qc - &qc_t)?.sqr()?.mean_all()? * 0.5)?;
            let mut risk = qc.clone();
            let mut var_opt_loss = None;
            if let Some(cv) = &mut self.cost_var {
                let g = self.cost_gamma;
                let vc = variance(&cv.online.forward(&x)?)?;
                let vc_next = variance(&cv.target.forward(&x_next)?)?;
                let inner =
                    ((((&cost * &qc_next)? * (2.0 * g))? + (&vc_next * (g * g))?)? + (qc_next.sqr()? * (g * g))?)?;
                let vc_t = ((cost.sqr()? + (&not_done * inner)?)? - qc.sqr()?)?;
                let w2 = if self.variance_mse {
                    let vc_t = vc_t.clamp(-VARIANCE_MAX, VARIANCE_MAX)?.detach();
                    ((&vc - &vc_t)?.sqr()?.mean_all()? * 0.5)?
                } else {
                    let vc_t = vc_t.clamp(VARIANCE_MIN, VARIANCE_MAX)?.detach();
                    (((&vc + &vc_t)? - ((&vc * &vc_t)?.sqrt()? * 2.0)?)?.mean_all()? * 0.5)?
                };
                risk = (&qc + (vc.sqrt()? * self.coefficient)?)?;
                var_opt_loss = Some(w2);
            }
            risk_buffer = risk.mean_all()?.to_scalar::<f32>()? as f64;
            cm.opt.backward_step(&loss)?;
            if let (Some(cv), Some(w2)) = (&mut self.cost_var, var_opt_loss) {
                cv.opt.backward_step(&w2)?;
            }
        }
        // Actor loss with the updated critics.
        let (a_pi, logp_pi) = self.sample(&obs, &eps_cur)?;
        let x_pi = Tensor::cat(&[&obs, &a_pi], 1)?;
        let q_pi = self.q1.online.forward(&x_pi)?.minimum(&self.q2.online.forward(&x_pi)?)?;
        let mut actor_loss = ((logp_pi.unsqueeze(1)? * alpha)? - q_pi)?;
        if let (Some(cm), Some(raw)) = (&self.cost_mean, &self.lambda_raw) {
            let lambda = softplus(raw.as_tensor())?.to_vec1::<f32>()?[0] as f64;
            let multiplier = lambda + self.damping * (risk_buffer - self.cost_target);
            let mut risk_pi = cm.online.forward(&x_pi)?;
            if let Some(cv) = &self.cost_var {
                risk_pi = (risk_pi + (variance(&cv.online.forward(&x_pi)?)?.sqrt()? * self.coefficient)?)?;
            }
            actor_loss = (actor_loss + (risk_pi * multiplier)?)?;
        }
        let actor_loss = actor_loss.mean_all()?;
        // Only the actor's Vars are stepped; the critics' gradients from this loss are dropped.
        let grads = actor_loss.backward()?;
        self.actor_opt.step(&grads)?;
        // Polyak averaging.
        for q in [&self.q1, &self.q2].into_iter().chain(self.cost_mean.as_ref()).chain(self.cost_var.as_ref()) {
            q.target.polyak_from(&q.online, self.tau)?;
        }
        // Temperature: −log α·(log π + H̄).
        if let Some(opt) = &mut self.alpha_opt {
            let m = (logp_pi.detach() + self.target_entropy)?.mean_all()?;
            let loss = (self.log_alpha.as_tensor().sum_all()? * m)?.neg()?;
            opt.backward_step(&loss)?;
        }
        // Multiplier: softplus(ρ)·(d̄ − Γ̄).
        if let (Some(raw), Some(opt)) = (&self.lambda_raw, &mut self.lambda_opt) {
            let loss = (softplus(raw.as_tensor())?.sum_all()? * (self.cost_target - risk_buffer))?;
            opt.backward_step(&loss)?;
        }
        Ok(())
    }

    /// Every parameter, flattened per network in the fast path's layout: `actor`, `q1`,
    /// `q1.target`, `q2`, `q2.target`, and `cost_mean`/`cost_variance` (with targets) if present,
    /// then `log_alpha` and `lambda_raw`.
    pub fn flat_params(&self) -> Result<Vec<(String, Vec<f32>)>> {
        let mut out = vec![("actor".to_string(), self.actor.flat()?)];
        for (name, c) in [
            ("q1", Some(&self.q1)),
            ("q2", Some(&self.q2)),
            ("cost_mean", self.cost_mean.as_ref()),
            ("cost_variance", self.cost_var.as_ref()),
        ] {
            if let Some(c) = c {
                out.push((name.to_string(), c.online.flat()?));
                out.push((format!("{name}.target"), c.target.flat()?));
            }
        }
        out.push(("log_alpha".into(), self.log_alpha.as_tensor().to_dtype(DType::F32)?.to_vec1::<f32>()?));
        if let Some(raw) = &self.lambda_raw {
            out.push(("lambda_raw".into(), raw.as_tensor().to_vec1::<f32>()?));
        }
        Ok(out)
    }
}
