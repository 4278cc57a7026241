//! The SAC learner, with an optional cost constraint (WCSAC / SAC-Lagrangian).

use super::SacConfig;
use super::temperature::{Temperature, TemperatureState};
use crate::agent::{ActionScale, Metrics, Policy};
use crate::algos::wcsac::CostConstraint;
use crate::buffer::Batch;
use crate::envs::{BoxSpace, Rng};
use crate::nn::{
    ActorSample, AdamConfig, CriticNet, Parallel, SquashedGaussianActor, Tape, TwinQ, concat_rows, mse_grad,
    soft_bellman_target,
};
use crate::{Error, Result};
use rand_distr::{Distribution, StandardNormal};

/// Soft actor-critic (Haarnoja et al. 2018) over a replay batch, with an optional cost
/// constraint: SAC-Lagrangian or WCSAC (see [`crate::algos::wcsac`]).
///
/// One [`Sac::update`] is, in order (stable-baselines3's order):
/// 1. sample a′ ~ π(·|s′) for the targets and ã ~ π(·|s) for the actor loss;
/// 2. critic forward passes at (s, a) and target passes at (s′, a′);
/// 3. targets: y = r + γ(1 − d)(min Q′ − α log π(a′|s′)), and the safety critic's;
/// 4. critic Adam steps (0.5·MSE; the safety critic's W2 loss);
/// 5. actor loss α log π(ã|s) − min Q(s, ã) + λ_eff·Γ(s, ã) with the updated critics; its step;
/// 6. Polyak averaging of every target network; 7. α; 8. λ.
///
/// Independent networks run on two lanes ([`Parallel`]): Q₁ and the cost mean on one, Q₂ and the
/// cost variance on the other; results do not depend on the thread count.
#[derive(Debug)]
pub struct Sac {
    config: SacConfig,
    obs_dim: usize,
    act_dim: usize,
    /// The policy.
    pub actor: SquashedGaussianActor,
    /// The reward critics.
    pub critic: TwinQ,
    temperature: Temperature,
    /// The cost constraint (WCSAC, SAC-Lagrangian), if any.
    pub constraint: Option<CostConstraint>,
    scale: ActionScale,
    parallel: Parallel,
    rng: Rng,
    updates: u64,
    s: Scratch,
}

#[derive(Debug, Default)]
struct Scratch {
    noise_next: Vec<f32>,
    noise_cur: Vec<f32>,
    tape_next: Tape,
    tape_cur: Tape,
    tape_act: Tape,
    next: ActorSample,
    cur: ActorSample,
    x: Vec<f32>,
    x_next: Vec<f32>,
    x_pi: Vec<f32>,
    y: Vec<f32>,
    d1: Vec<f32>,
    d2: Vec<f32>,
    dc_mean: Vec<f32>,
    dc_var: Vec<f32>,
    dx1: Vec<f32>,
    dx2: Vec<f32>,
    dx_mean: Vec<f32>,
    dx_var: Vec<f32>,
    d_action: Vec<f32>,
    d_log_prob: Vec<f32>,
    action: Vec<f32>,
}

/// Everything of a [`Sac`] that is not a tensor, for a checkpoint's sidecar (the weights and
/// the optimiser moments go into safetensors: [`Sac::checkpoint_tensors`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SacState {
    /// The configuration the learner was built with.
    pub config: SacConfig,
    /// Observation and action widths.
    pub dims: (usize, usize),
    /// Updates done.
    pub updates: u64,
    /// The learner's noise generator.
    pub rng: Rng,
    /// The entropy temperature.
    pub temperature: TemperatureState,
    /// Adam step counts by network (`actor`, `q1`, `q2`, `cost_mean`, `cost_variance`).
    pub adam_steps: Vec<(String, u64)>,
    /// The multiplier, with a constraint.
    pub lagrange: Option<crate::lagrange::LagrangeState>,
    /// The per-step cost target d̄, with a constraint.
    pub cost_target: Option<f64>,
}

impl Sac {
    /// A learner for observations in `obs_space` and actions in `act_space` (finite bounds).
    /// `episode_length` is the environment's T, for the constraint's per-step target.
    /// All randomness (initial weights, update noise) derives from `seed`.
    pub fn new(
        config: SacConfig,
        obs_space: &BoxSpace,
        act_space: &BoxSpace,
        episode_length: Option<usize>,
        seed: u64,
    ) -> Result<Self> {
        config.validate()?;
        let (obs_dim, act_dim) = (obs_space.dim(), act_space.dim());
        let scale = ActionScale::new(act_space)?;
        let mut rng = Rng::seed_from(seed);
        let mut init = rng.fork();
        let actor = SquashedGaussianActor::new(
            obs_dim,
            act_dim,
            &config.hidden,
            config.log_std,
            AdamConfig::with_lr(config.actor_lr),
            &mut init,
        )?;
        let critic = TwinQ::new(obs_dim + act_dim, &config.hidden, AdamConfig::with_lr(config.critic_lr), &mut init)?;
        let constraint = match &config.constraint {
            Some(c) => Some(CostConstraint::new(
                c,
                obs_dim,
                act_dim,
                &config.hidden,
                config.critic_lr,
                episode_length,
                &mut init,
            )?),
            None => None,
        };
        let temperature = Temperature::new(&config.entropy, act_dim)?;
        let parallel = Parallel::new(config.threads)?;
        Ok(Self {
            config,
            obs_dim,
            act_dim,
            actor,
            critic,
            temperature,
            constraint,
            scale,
            parallel,
            rng,
            updates: 0,
            s: Scratch::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SacConfig {
        &self.config
    }

    /// Updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The entropy temperature α.
    pub fn alpha(&self) -> f64 {
        f64::from(self.temperature.alpha())
    }

    /// The Lagrange multiplier λ (0 without a constraint).
    pub fn lambda(&self) -> f64 {
        self.constraint.as_ref().map_or(0.0, |c| c.lagrange.value())
    }

    /// The generator of the update noise (a clone of it predicts the noise of the next update:
    /// `batch_size·act_dim` standard normals for a′, then as many for ã).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Every parameter, flattened per network: `actor`, `q1`, `q1.target`, `q2`, `q2.target`,
    /// then `cost_mean`/`cost_variance` (each with its target) with a constraint, then
    /// `log_alpha` and, with a constraint, `lambda_raw`.
    pub fn flat_params(&self) -> Vec<(String, Vec<f32>)> {
        let mut out = vec![("actor".to_string(), self.actor.net.params().to_vec())];
        let cost = self.constraint.as_ref();
        let nets = [
            ("q1", Some(&self.critic.q1)),
            ("q2", Some(&self.critic.q2)),
            ("cost_mean", cost.map(|c| &c.critic.mean)),
            ("cost_variance", cost.and_then(|c| c.critic.variance.as_ref())),
        ];
        for (name, net) in nets {
            if let Some(net) = net {
                out.push((name.to_string(), net.online.params().to_vec()));
                out.push((format!("{name}.target"), net.target.params().to_vec()));
            }
        }
        out.push(("log_alpha".into(), vec![self.temperature.state().log_alpha]));
        if let Some(c) = cost {
            out.push(("lambda_raw".into(), vec![c.lagrange.state().raw]));
        }
        out
    }

    /// The map between the policy's [−1, 1] actions and the environment's.
    pub fn action_scale(&self) -> &ActionScale {
        &self.scale
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// The policy's action for one observation, in [−1, 1]: tanh(μ) if `deterministic`, else
    /// a sample with noise from `rng`.
    pub fn act_normalized(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Result<Vec<f32>> {
        if obs.len() != self.obs_dim {
            return Err(Error::Shape(format!(
                "observation has {} values, the policy expects {}",
                obs.len(),
                self.obs_dim
            )));
        }
        if let Some(i) = obs.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!("observation[{i}] is {}", obs[i])));
        }
        let s = &mut self.s;
        if deterministic {
            self.actor.deterministic(obs, 1, &mut s.tape_act, &mut s.action);
        } else {
            s.noise_cur.clear();
            s.noise_cur.extend((0..self.act_dim).map(|_| -> f32 { StandardNormal.sample(rng) }));
            let mut sample = ActorSample::default();
            self.actor.sample(obs, 1, &s.noise_cur, &mut s.tape_act, &mut sample);
            s.action = sample.action;
        }
        Ok(s.action.clone())
    }

    /// The learner's networks by checkpoint name, with their Adam optimisers.
    fn named_nets(&self) -> Vec<(&'static str, &crate::nn::Mlp, Option<&crate::nn::Mlp>, &crate::nn::Adam)> {
        let mut out = vec![("actor", &self.actor.net, None, self.actor.adam())];
        let mut critics = vec![("q1", &self.critic.q1), ("q2", &self.critic.q2)];
        if let Some(c) = &self.constraint {
            critics.push(("cost_mean", &c.critic.mean));
            if let Some(v) = &c.critic.variance {
                critics.push(("cost_variance", v));
            }
        }
        for (name, net) in critics {
            out.push((name, &net.online, Some(&net.target), net.adam()));
        }
        out
    }

    /// Every tensor of the learner for a checkpoint: `actor.*`, `{q1,q2,cost_mean,cost_variance}.{online,target}.*`
    /// and the Adam moments `adam.{net}.m` / `adam.{net}.v`.
    pub fn checkpoint_tensors(&self) -> Result<Vec<(String, candle_core::Tensor)>> {
        let dev = candle_core::Device::Cpu;
        let mut out = Vec::new();
        for (name, online, target, adam) in self.named_nets() {
            match target {
                None => out.extend(online.tensors(name)?),
                Some(t) => {
                    out.extend(online.tensors(&format!("{name}.online"))?);
                    out.extend(t.tensors(&format!("{name}.target"))?);
                }
            }
            let st = adam.state();
            out.push((format!("adam.{name}.m"), candle_core::Tensor::from_slice(&st.m, st.m.len(), &dev)?));
            out.push((format!("adam.{name}.v"), candle_core::Tensor::from_slice(&st.v, st.v.len(), &dev)?));
        }
        Ok(out)
    }

    /// The non-tensor state for a checkpoint's sidecar.
    pub fn state(&self) -> SacState {
        SacState {
            config: self.config.clone(),
            dims: (self.obs_dim, self.act_dim),
            updates: self.updates,
            rng: self.rng.clone(),
            temperature: self.temperature.state(),
            adam_steps: self.named_nets().into_iter().map(|(n, _, _, a)| (n.to_string(), a.state().t)).collect(),
            lagrange: self.constraint.as_ref().map(|c| c.lagrange.state()),
            cost_target: self.constraint.as_ref().map(|c| c.target),
        }
    }

    /// Whether every parameter of every network is finite.
    pub fn is_finite(&self) -> bool {
        self.named_nets().iter().all(|(_, o, t, _)| o.is_finite() && t.is_none_or(|t| t.is_finite()))
    }

    /// Rebuild a learner from a checkpoint: `state` from the sidecar, `tensors` from
    /// safetensors. Shapes, names and finiteness are checked; any mismatch is an error naming
    /// the tensor, and nothing half-loaded is returned.
    pub fn from_checkpoint(
        state: SacState,
        tensors: &std::collections::HashMap<String, candle_core::Tensor>,
        obs_space: &BoxSpace,
        act_space: &BoxSpace,
        episode_length: Option<usize>,
    ) -> Result<Self> {
        crate::checkpoint::check_dims(state.dims, obs_space, act_space)?;
        let mut sac = Self::new(state.config.clone(), obs_space, act_space, episode_length, 0)?;
        let steps: std::collections::HashMap<String, u64> = state.adam_steps.iter().cloned().collect();
        let load_adam = |adam: &mut crate::nn::Adam, name: &str| -> Result<()> {
            let n = adam.state().m.len();
            let t = *steps.get(name).ok_or_else(|| Error::Checkpoint(format!("no Adam step count for {name}")))?;
            adam.set_state(crate::nn::AdamState {
                m: crate::checkpoint::vector(tensors, &format!("adam.{name}.m"), n)?,
                v: crate::checkpoint::vector(tensors, &format!("adam.{name}.v"), n)?,
                t,
            })
        };
        sac.actor.load_tensors("actor", tensors)?;
        load_adam(sac.actor.adam_mut(), "actor")?;
        let c = sac.constraint.as_mut();
        let mut critics: Vec<(&str, &mut CriticNet)> = vec![("q1", &mut sac.critic.q1), ("q2", &mut sac.critic.q2)];
        if let Some(c) = c {
            critics.push(("cost_mean", &mut c.critic.mean));
            if let Some(v) = c.critic.variance.as_mut() {
                critics.push(("cost_variance", v));
            }
        }
        for (name, net) in critics {
            net.load_tensors(name, tensors)?;
            load_adam(net.adam_mut(), name)?;
        }
        sac.temperature.set_state(state.temperature)?;
        match (sac.constraint.as_mut(), state.lagrange) {
            (Some(c), Some(l)) => {
                c.lagrange.set_state(l)?;
                if let Some(t) = state.cost_target {
                    c.target = t;
                }
            }
            (None, None) => {}
            _ => return Err(Error::Checkpoint("the checkpoint's constraint does not match its configuration".into())),
        }
        sac.rng = state.rng;
        sac.updates = state.updates;
        Ok(sac)
    }

    /// One gradient step on `batch` (see the type's documentation for the order).
    /// Returns the metrics `train/*`. A non-finite loss or gradient is an error naming it; the
    /// network whose gradient was non-finite is left unchanged.
    pub fn update(&mut self, batch: &Batch) -> Result<Metrics> {
        batch.validate()?;
        if batch.obs_dim != self.obs_dim || batch.act_dim != self.act_dim {
            return Err(Error::Shape(format!(
                "batch has obs {} / act {}, the learner {} / {}",
                batch.obs_dim, batch.act_dim, self.obs_dim, self.act_dim
            )));
        }
        let n = batch.size;
        let (od, ad) = (self.obs_dim, self.act_dim);
        let (gamma, tau) = (self.config.gamma as f32, self.config.tau as f32);
        let alpha = self.temperature.alpha();
        let Self { actor, critic, constraint, parallel, rng, s, temperature, .. } = self;
        let parallel: &Parallel = parallel;
        // The reparameterisation noise of both samples, drawn in a fixed order.
        for noise in [&mut s.noise_next, &mut s.noise_cur] {
            noise.clear();
            noise.extend((0..n * ad).map(|_| -> f32 { StandardNormal.sample(&mut *rng) }));
        }
        let TwinQ { q1, q2 } = critic;
        let mut metrics = Metrics::default();

        parallel.install(|| -> Result<()> {
            // 1. a′ ~ π(·|s′) for the targets and ã ~ π(·|s) for the actor loss, from the same
            //    (pre-update) actor.
            {
                let a: &SquashedGaussianActor = actor;
                let (tape_next, next, tape_cur, cur) = (&mut s.tape_next, &mut s.next, &mut s.tape_cur, &mut s.cur);
                let (noise_next, noise_cur) = (&s.noise_next, &s.noise_cur);
                parallel.join(
                    || a.sample(&batch.next_obs, n, noise_next, tape_next, next),
                    || a.sample(&batch.obs, n, noise_cur, tape_cur, cur),
                );
            }
            concat_rows(&batch.obs, od, &batch.act, ad, &mut s.x);
            concat_rows(&batch.next_obs, od, &s.next.action, ad, &mut s.x_next);
            concat_rows(&batch.obs, od, &s.cur.action, ad, &mut s.x_pi);

            // 2. Critic passes at (s, a) and target passes at (s′, a′), reward and cost critics.
            {
                let (x, x_next) = (&s.x, &s.x_next);
                let (c0, c1) = cost_lanes(constraint.as_mut());
                parallel.join(
                    || {
                        for net in std::iter::once(&mut *q1).chain(c0) {
                            net.forward_target(x_next, n);
                            net.forward(x, n);
                        }
                    },
                    || {
                        for net in std::iter::once(&mut *q2).chain(c1) {
                            net.forward_target(x_next, n);
                            net.forward(x, n);
                        }
                    },
                );
            }

            // 3. Soft Bellman target y = r + γ(1 − terminated)(min Q′ − α log π(a′|s′)), the
            //    critics' 0.5·MSE gradients, and the safety critic's targets and W2 gradients.
            s.y.resize(n, 0.0);
            s.d1.resize(n, 0.0);
            s.d2.resize(n, 0.0);
            soft_bellman_target(
                q1.target_output(),
                q2.target_output(),
                &batch.reward,
                &batch.terminated,
                &s.next.log_prob,
                alpha,
                gamma,
                &mut s.y,
            );
            let loss1 = mse_grad(q1.output(), &s.y, &mut s.d1);
            let loss2 = mse_grad(q2.output(), &s.y, &mut s.d2);
            metrics.push("train/critic_loss", loss1 + loss2);
            metrics.push("train/q_mean", mean(q1.output()));
            // Γ̄ at buffer actions (pre-update critic), for λ and the damping term.
            let mut risk_at_buffer = 0.0;
            if let Some(c) = constraint.as_mut() {
                let losses = c.critic.targets_and_loss_grads(&batch.cost, &batch.terminated);
                risk_at_buffer = c.critic.risk_and_grads(0.0, &mut s.dc_mean, &mut s.dc_var);
                metrics.push("train/cost_critic_loss", losses.mean_loss);
                metrics.push("train/cost_variance_loss", losses.variance_loss);
                metrics.push("train/cost_value", losses.mean_cost_value);
                metrics.push("train/cost_variance", losses.mean_variance);
                metrics.push("train/cost_risk", risk_at_buffer);
            }
            check_finite(&metrics)?;

            // 4. Critic steps; then each critic at (s, ã) with its new parameters.
            {
                let (x, x_pi, d1, d2) = (&s.x, &s.x_pi, &s.d1, &s.d2);
                let (c0, c1) = cost_lanes_with_grads(constraint.as_mut());
                let (r0, r1) = parallel.join(
                    || -> Result<()> {
                        q1.backward_step(x, d1, "q1")?;
                        q1.forward(x_pi, n);
                        if let Some((net, d, name)) = c0 {
                            net.backward_step(x, d, name)?;
                            net.forward(x_pi, n);
                        }
                        Ok(())
                    },
                    || -> Result<()> {
                        q2.backward_step(x, d2, "q2")?;
                        q2.forward(x_pi, n);
                        if let Some((net, d, name)) = c1 {
                            net.backward_step(x, d, name)?;
                            net.forward(x_pi, n);
                        }
                        Ok(())
                    },
                );
                r0.and(r1)?;
            }

            // 5. Actor loss mean[α log π(ã|s) − min Q(s, ã) + λ_eff·Γ(s, ã)]: its gradient with
            //    respect to ã through each critic (min Q sends it to the smaller one).
            let inv_n = 1.0 / n as f32;
            s.d1.clear();
            s.d2.clear();
            let mut actor_loss = 0.0f64;
            for (&a, &b) in q1.output().iter().zip(q2.output()) {
                s.d1.push(if a <= b { -inv_n } else { 0.0 });
                s.d2.push(if a <= b { 0.0 } else { -inv_n });
                actor_loss -= f64::from(a.min(b));
            }
            actor_loss += f64::from(alpha) * s.cur.log_prob.iter().map(|v| f64::from(*v)).sum::<f64>();
            if let Some(c) = constraint.as_mut() {
                let multiplier = c.actor_multiplier(risk_at_buffer);
                let risk_pi = c.critic.risk_and_grads(multiplier as f32 * inv_n, &mut s.dc_mean, &mut s.dc_var);
                actor_loss += multiplier * risk_pi * n as f64;
                metrics.push("train/actor_multiplier", multiplier);
                metrics.push("train/cost_risk_pi", risk_pi);
            }
            metrics.push("train/actor_loss", actor_loss / n as f64);
            {
                let (x_pi, d1, d2, dc_mean, dc_var) = (&s.x_pi, &s.d1, &s.d2, &s.dc_mean, &s.dc_var);
                let (dx1, dx2, dx_mean, dx_var) = (&mut s.dx1, &mut s.dx2, &mut s.dx_mean, &mut s.dx_var);
                for dx in [&mut *dx1, &mut *dx2, &mut *dx_mean, &mut *dx_var] {
                    dx.resize(n * (od + ad), 0.0);
                }
                let (c0, c1) = cost_lanes_for_actor(constraint.as_mut(), dc_mean, dc_var, dx_mean, dx_var);
                parallel.join(
                    || {
                        q1.backward_input(x_pi, d1, dx1);
                        if let Some((net, d, dx)) = c0 {
                            net.backward_input(x_pi, d, dx);
                        }
                    },
                    || {
                        q2.backward_input(x_pi, d2, dx2);
                        if let Some((net, d, dx)) = c1 {
                            net.backward_input(x_pi, d, dx);
                        }
                    },
                );
            }
            // ∂L/∂ã: the action columns of each critic's input gradient; ∂L/∂log π = α/n.
            s.d_action.clear();
            let has_cost = constraint.is_some();
            let has_var = constraint.as_ref().is_some_and(|c| c.critic.variance.is_some());
            for i in 0..n {
                for j in 0..ad {
                    let k = i * (od + ad) + od + j;
                    let mut d = s.dx1[k] + s.dx2[k];
                    if has_cost {
                        d += s.dx_mean[k];
                    }
                    if has_var {
                        d += s.dx_var[k];
                    }
                    s.d_action.push(d);
                }
            }
            s.d_log_prob.clear();
            s.d_log_prob.resize(n, alpha * inv_n);

            // 6. Actor step (on both lanes), and Polyak averaging of every target network.
            actor.backward_step(&batch.obs, &mut s.tape_cur, &mut s.cur, &s.d_action, &s.d_log_prob, parallel)?;
            let (c0, c1) = cost_lanes(constraint.as_mut());
            parallel.join(
                || {
                    for net in std::iter::once(&mut *q1).chain(c0) {
                        net.soft_update(tau);
                    }
                },
                || {
                    for net in std::iter::once(&mut *q2).chain(c1) {
                        net.soft_update(tau);
                    }
                },
            );
            Ok(())
        })?;

        // 7. Entropy temperature: loss −log α·(log π(ã|s) + H̄).
        let mean_log_prob = mean(&s.cur.log_prob);
        temperature.update(mean_log_prob)?;
        metrics.push("train/entropy", -mean_log_prob);
        metrics.push("train/alpha", f64::from(temperature.alpha()));
        // 8. Multiplier: loss λ·(d̄ − Γ̄), Γ̄ at buffer actions.
        if let Some(c) = constraint.as_mut() {
            let risk = metrics.get("train/cost_risk").unwrap_or(0.0);
            c.lagrange.update(risk, c.target)?;
            metrics.push("train/lambda", c.lagrange.value());
            metrics.push("train/cost_target", c.target);
        }
        self.updates += 1;
        check_finite(&metrics)?;
        Ok(metrics)
    }
}

fn mean(v: &[f32]) -> f64 {
    v.iter().map(|x| f64::from(*x)).sum::<f64>() / v.len().max(1) as f64
}

fn check_finite(metrics: &Metrics) -> Result<()> {
    match metrics.first_non_finite() {
        Some((key, value)) => Err(Error::NonFinite { step: 0, what: format!("{key} is {value}") }),
        None => Ok(()),
    }
}

/// The cost critics assigned to the two lanes: (mean, variance), or (none, mean) when there is
/// no variance network, so that the lanes stay balanced.
fn cost_lanes(c: Option<&mut CostConstraint>) -> (Option<&mut CriticNet>, Option<&mut CriticNet>) {
    match c {
        None => (None, None),
        Some(c) => match c.critic.variance.as_mut() {
            Some(v) => (Some(&mut c.critic.mean), Some(v)),
            None => (None, Some(&mut c.critic.mean)),
        },
    }
}

type Job<'a> = Option<(&'a mut CriticNet, &'a [f32], &'static str)>;

/// As [`cost_lanes`], with each network's training gradient.
fn cost_lanes_with_grads(c: Option<&mut CostConstraint>) -> (Job<'_>, Job<'_>) {
    match c {
        None => (None, None),
        Some(c) => {
            let ((mean, d_mean), var) = c.critic.split_for_step();
            match var {
                Some((v, d_var)) => {
                    (Some((mean, d_mean, "cost mean critic")), Some((v, d_var, "cost variance critic")))
                }
                None => (None, Some((mean, d_mean, "cost mean critic"))),
            }
        }
    }
}

type InputJob<'a> = Option<(&'a mut CriticNet, &'a [f32], &'a mut Vec<f32>)>;

/// As [`cost_lanes`], with each network's actor-loss gradient and input-gradient buffer.
fn cost_lanes_for_actor<'a>(
    c: Option<&'a mut CostConstraint>,
    d_mean: &'a [f32],
    d_var: &'a [f32],
    dx_mean: &'a mut Vec<f32>,
    dx_var: &'a mut Vec<f32>,
) -> (InputJob<'a>, InputJob<'a>) {
    match c {
        None => (None, None),
        Some(c) => match c.critic.variance.as_mut() {
            Some(v) => (Some((&mut c.critic.mean, d_mean, dx_mean)), Some((v, d_var, dx_var))),
            None => (None, Some((&mut c.critic.mean, d_mean, dx_mean))),
        },
    }
}

impl Policy for Sac {
    fn act(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Result<Vec<f32>> {
        let a = self.act_normalized(obs, deterministic, rng)?;
        Ok(self.scale.to_env(&a))
    }
}
