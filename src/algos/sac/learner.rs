//! The SAC learner, with an optional cost constraint (WCSAC / SAC-Lagrangian / CVaR-SAC).

use super::SacConfig;
use super::cost_term::CostTerm;
use super::engine::Engine;
use super::temperature::{Temperature, TemperatureState};
use crate::agent::{ActionScale, Metrics, Policy};
use crate::algos::cvar_sac::{EpisodeCvar, EpisodeCvarState, EpisodeWindowState};
use crate::algos::wcsac::CostConstraint;
use crate::buffer::Batch;
use crate::envs::{BoxSpace, Rng};
use crate::learner::{Experience, Learner, OffPolicySchedule, Regime};
use crate::nn::critic::Job;
use crate::nn::{AdamConfig, CriticNet, SquashedGaussianActor, TwinQ};
use crate::{Error, Result};
use candle_core::Tensor;
use std::collections::HashMap;

/// Soft actor-critic (Haarnoja et al. 2018) over a replay batch, with an optional cost
/// constraint: SAC-Lagrangian or WCSAC (see [`crate::algos::wcsac`]), or CVaR-SAC's episode-level
/// CVaR constraint (see [`crate::algos::cvar_sac`]).
///
/// [`Sac::update`] is stable-baselines3's order of steps, each one line of the update; the
/// lanes, tapes and buffers behind them are in the private `engine` module, and
/// [`super::reference::CandleSac`] is the same update in plain candle-nn (its specification and
/// test oracle).
#[derive(Debug)]
pub struct Sac {
    config: SacConfig,
    obs_space: BoxSpace,
    act_space: BoxSpace,
    episode_length: Option<usize>,
    /// The policy.
    pub(crate) actor: SquashedGaussianActor,
    /// The averaged policy π̄ ([`SacConfig::policy_average`]), which acts deterministically.
    averaged: Option<SquashedGaussianActor>,
    /// The reward critics.
    pub(crate) critic: TwinQ,
    temperature: Temperature,
    /// The cost constraint (WCSAC, SAC-Lagrangian, CVaR-SAC), if any.
    pub(crate) constraint: Option<CostTerm>,
    scale: ActionScale,
    rng: Rng,
    updates: u64,
    engine: Engine,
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
    /// The per-step cost target d̄, with a safety-critic constraint.
    pub cost_target: Option<f64>,
    /// The episode constraint's multiplier and window, with CVaR-SAC's constraint.
    #[serde(default)]
    pub episode: Option<EpisodeCvarState>,
    /// The quantile safety critic's generator of fractions τ, with WCSAC-IQN's constraint.
    #[serde(default)]
    pub cost_critic_rng: Option<Rng>,
    /// The probe episodes' window of an episode-driven WCSAC multiplier.
    #[serde(default)]
    pub episode_window: Option<EpisodeWindowState>,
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
        let constraint = match (&config.constraint, &config.episode_constraint) {
            (Some(c), _) => Some(CostTerm::Critic(CostConstraint::new(
                c,
                obs_dim,
                act_dim,
                &config.hidden,
                config.critic_lr,
                episode_length,
                &mut init,
            )?)),
            (None, Some(e)) => Some(CostTerm::Episode(EpisodeCvar::new(
                e,
                obs_dim,
                act_dim,
                &config.hidden,
                config.critic_lr,
                &mut init,
            )?)),
            (None, None) => None,
        };
        if config.constraint.is_some() && config.episode_constraint.is_some() {
            return Err(Error::InvalidConfig(
                "constraint and episode_constraint are both set; a learner takes one".into(),
            ));
        }
        let temperature = Temperature::new(&config.entropy, act_dim)?;
        let engine = Engine::new(config.threads, obs_dim, act_dim)?;
        let averaged = config.policy_average.map(|_| actor.clone());
        Ok(Self {
            config,
            obs_space: obs_space.clone(),
            act_space: act_space.clone(),
            episode_length,
            actor,
            averaged,
            critic,
            temperature,
            constraint,
            scale,
            rng,
            updates: 0,
            engine,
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
        self.constraint.as_ref().map_or(0.0, CostTerm::lambda)
    }

    /// The generator of the update noise (a clone of it predicts the noise of the next update:
    /// `batch_size·act_dim` standard normals for a′, then as many for ã).
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Every parameter, flattened per network: `actor`, `q1`, `q1.target`, `q2`, `q2.target`,
    /// then the constraint's networks (`cost_mean`/`cost_variance` or `episode_cost`, each with
    /// its target), then `log_alpha` and, with a constraint, `lambda_raw`.
    pub fn flat_params(&self) -> Vec<(String, Vec<f32>)> {
        let mut out = vec![("actor".to_string(), self.actor.net.params().to_vec())];
        for (name, net) in self.critic_named_nets() {
            out.push((name.to_string(), net.online.params().to_vec()));
            out.push((format!("{name}.target"), net.target.params().to_vec()));
        }
        out.push(("log_alpha".into(), vec![self.temperature.state().log_alpha]));
        if let Some(raw) = self.lagrange_state().map(|l| l.raw) {
            out.push(("lambda_raw".into(), vec![raw]));
        }
        out
    }

    /// The map between the policy's [−1, 1] actions and the environment's.
    pub fn action_scale(&self) -> &ActionScale {
        &self.scale
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_space.dim()
    }

    /// Action width.
    pub fn act_dim(&self) -> usize {
        self.act_space.dim()
    }

    /// The cost constraint (WCSAC, SAC-Lagrangian, CVaR-SAC), if any.
    pub fn constraint(&self) -> Option<&CostTerm> {
        self.constraint.as_ref()
    }

    /// The policy's action for one observation, in [−1, 1]: tanh(μ) if `deterministic` (of the
    /// averaged policy, with [`SacConfig::policy_average`]), else a sample of the online actor
    /// with noise from `rng`.
    pub fn act_normalized(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Result<Vec<f32>> {
        if obs.len() != self.obs_dim() {
            return Err(Error::Shape(format!(
                "observation has {} values, the policy expects {}",
                obs.len(),
                self.obs_dim()
            )));
        }
        if let Some(i) = obs.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!("observation[{i}] is {}", obs[i])));
        }
        let actor = match (&self.averaged, deterministic) {
            (Some(averaged), true) => averaged,
            _ => &self.actor,
        };
        Ok(self.engine.act(actor, obs, deterministic, rng))
    }

    /// The averaged policy's parameters, with [`SacConfig::policy_average`].
    pub fn averaged_params(&self) -> Option<&[f32]> {
        self.averaged.as_ref().map(|a| a.net.params())
    }

    /// Every critic network by checkpoint name: `q1`, `q2`, then the constraint's.
    fn critic_named_nets(&self) -> Vec<(&'static str, &CriticNet)> {
        let mut out = vec![("q1", &self.critic.q1), ("q2", &self.critic.q2)];
        if let Some(c) = &self.constraint {
            out.extend(c.named_nets());
        }
        out
    }

    /// The constraint's multiplier state, if any.
    fn lagrange_state(&self) -> Option<crate::lagrange::LagrangeState> {
        self.constraint.as_ref().map(|c| match c {
            CostTerm::Critic(c) => c.lagrange.state(),
            CostTerm::Episode(e) => e.lagrange.state(),
        })
    }

    /// The learner's networks by checkpoint name, with their Adam optimisers.
    fn named_nets(&self) -> Vec<(&'static str, &crate::nn::Mlp, Option<&crate::nn::Mlp>, &crate::nn::Adam)> {
        let mut out = vec![("actor", &self.actor.net, None, self.actor.adam())];
        for (name, net) in self.critic_named_nets() {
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
        if let Some(averaged) = &self.averaged {
            out.extend(averaged.tensors("actor_average")?);
        }
        Ok(out)
    }

    /// The non-tensor state for a checkpoint's sidecar.
    pub fn state(&self) -> SacState {
        SacState {
            config: self.config.clone(),
            dims: (self.obs_dim(), self.act_dim()),
            updates: self.updates,
            rng: self.rng.clone(),
            temperature: self.temperature.state(),
            adam_steps: self.named_nets().into_iter().map(|(n, _, _, a)| (n.to_string(), a.state().t)).collect(),
            lagrange: match &self.constraint {
                Some(CostTerm::Critic(c)) => Some(c.lagrange.state()),
                _ => None,
            },
            cost_target: match &self.constraint {
                Some(CostTerm::Critic(c)) => Some(c.target),
                _ => None,
            },
            episode: match &self.constraint {
                Some(CostTerm::Episode(e)) => Some(e.state()),
                _ => None,
            },
            cost_critic_rng: self.constraint.as_ref().and_then(CostTerm::critic_rng).cloned(),
            episode_window: match &self.constraint {
                Some(CostTerm::Critic(c)) => c.window_state(),
                _ => None,
            },
        }
    }

    /// Whether every parameter of every network is finite.
    pub fn is_finite(&self) -> bool {
        self.named_nets().iter().all(|(_, o, t, _)| o.is_finite() && t.is_none_or(|t| t.is_finite()))
            && self.averaged.as_ref().is_none_or(|a| a.net.is_finite())
    }

    /// Rebuild a learner from a checkpoint: `state` from the sidecar, `tensors` from
    /// safetensors. Shapes, names and finiteness are checked; any mismatch is an error naming
    /// the tensor, and nothing half-loaded is returned.
    pub fn from_checkpoint(
        state: SacState,
        tensors: &HashMap<String, Tensor>,
        obs_space: &BoxSpace,
        act_space: &BoxSpace,
        episode_length: Option<usize>,
    ) -> Result<Self> {
        crate::checkpoint::check_dims(state.dims, obs_space, act_space)?;
        let mut sac = Self::new(state.config.clone(), obs_space, act_space, episode_length, 0)?;
        sac.load(state, tensors)?;
        Ok(sac)
    }

    /// Load a checkpoint's state and tensors into this freshly built learner.
    fn load(&mut self, state: SacState, tensors: &HashMap<String, Tensor>) -> Result<()> {
        let sac = self;
        let steps: HashMap<String, u64> = state.adam_steps.iter().cloned().collect();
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
        if let Some(averaged) = sac.averaged.as_mut() {
            averaged.load_tensors("actor_average", tensors)?;
        }
        let mut critics: Vec<(&str, &mut CriticNet)> = vec![("q1", &mut sac.critic.q1), ("q2", &mut sac.critic.q2)];
        if let Some(c) = sac.constraint.as_mut() {
            critics.extend(c.named_nets_mut());
        }
        for (name, net) in critics {
            net.load_tensors(name, tensors)?;
            load_adam(net.adam_mut(), name)?;
        }
        sac.temperature.set_state(state.temperature)?;
        match (sac.constraint.as_mut(), state.lagrange, state.episode) {
            (Some(CostTerm::Critic(c)), Some(l), None) => {
                c.lagrange.set_state(l)?;
                c.set_critic_rng(state.cost_critic_rng)?;
                c.set_window_state(state.episode_window)?;
                if let Some(t) = state.cost_target {
                    c.target = t;
                }
            }
            (Some(CostTerm::Episode(e)), None, Some(episode)) => e.set_state(episode)?,
            (None, None, None) => {}
            _ => return Err(Error::Checkpoint("the checkpoint's constraint does not match its configuration".into())),
        }
        sac.rng = state.rng;
        sac.updates = state.updates;
        Ok(())
    }

    /// One gradient step on `batch`. Returns the metrics `train/*`. A non-finite loss or
    /// gradient is an error naming it; the network whose gradient was non-finite is left
    /// unchanged.
    pub fn update(&mut self, batch: &Batch) -> Result<Metrics> {
        self.check_batch(batch)?;
        let (gamma, tau) = (self.config.gamma as f32, self.config.tau as f32);
        let tau_pi = self.config.policy_average.map(|t| t as f32);
        let alpha = self.temperature.alpha();
        let Self { actor, averaged, critic, constraint, engine, rng, temperature, .. } = self;
        let mut metrics = Metrics::default();
        let mean_log_prob = engine.run(|e| -> Result<f64> {
            // 1. Sample a′ ~ π(·|s′) for the targets and ã ~ π(·|s) for the actor loss, from the
            //    pre-update actor.
            e.sample_actions(actor, batch, rng);
            // 2. Every critic at (s, a), and its target copy at (s′, a′).
            e.forward(critic_nets(critic, constraint));
            // 3. Critic targets: the soft Bellman y = r + γ(1 − terminated)(min Q′ − α log π(a′|s′))
            //    with 0.5·MSE gradients; the constraint's targets and Γ̄ at buffer actions.
            let (critic_loss, q_mean) =
                critic.soft_bellman_loss(&batch.reward, &batch.terminated, e.next_log_prob(), alpha, gamma);
            metrics.push("train/critic_loss", critic_loss);
            metrics.push("train/q_mean", q_mean);
            if let Some(c) = constraint.as_mut() {
                c.critic_targets(batch, e.sampled(), &mut metrics)?;
            }
            check_finite(&metrics)?;
            // 4. Critic steps; then every critic at (s, ã) with its new parameters.
            e.step(jobs(critic.training_jobs(), constraint.as_mut().map(CostTerm::training_jobs)))?;
            // 5. Actor loss mean[α log π(ã|s) − w·min Q(s, ã) + λ_eff·Γ(s, ã)] and its gradient
            //    with respect to ã through every critic (w = 1, or 1/(1 + λ) for a constraint that
            //    normalises the objective, whose cost term then carries λ/(1 + λ)).
            let reward_weight = constraint.as_ref().map_or(1.0, CostTerm::reward_weight);
            let mut actor_loss = critic.min_q_actor_grads(reward_weight) + f64::from(alpha) * sum(e.log_prob());
            if let Some(c) = constraint.as_mut() {
                actor_loss += c.actor_term(&mut metrics);
            }
            metrics.push("train/actor_loss", actor_loss / batch.size as f64);
            e.action_grads(jobs(critic.actor_jobs(), constraint.as_mut().map(CostTerm::actor_jobs)))?;
            if let Some(d) = constraint.as_ref().and_then(CostTerm::action_grads) {
                e.add_action_grads(d)?;
            }
            // 6. Actor step (and the averaged policy's step towards it); Polyak averaging of every
            //    target critic.
            e.step_actor(actor, &batch.obs, alpha)?;
            if let (Some(averaged), Some(tau_pi)) = (averaged.as_mut(), tau_pi) {
                crate::nn::polyak(averaged.net.params_mut(), actor.net.params(), tau_pi);
            }
            e.soft_update(target_nets(critic, constraint), tau);
            Ok(mean(e.log_prob()))
        })?;
        // 7. Entropy temperature: loss −log α·(log π(ã|s) + H̄).
        temperature.update(mean_log_prob)?;
        metrics.push("train/entropy", -mean_log_prob);
        metrics.push("train/alpha", f64::from(temperature.alpha()));
        // 8. Multiplier: loss λ·(d̄ − Γ̄), Γ̄ at buffer actions.
        if let Some(c) = constraint.as_mut() {
            c.multiplier_step(&mut metrics)?;
        }
        self.updates += 1;
        check_finite(&metrics)?;
        Ok(metrics)
    }

    /// A valid batch of this learner's widths.
    fn check_batch(&self, batch: &Batch) -> Result<()> {
        batch.validate()?;
        if (batch.obs_dim, batch.act_dim) != (self.obs_dim(), self.act_dim()) {
            return Err(Error::Shape(format!(
                "batch has obs {} / act {}, the learner {} / {}",
                batch.obs_dim,
                batch.act_dim,
                self.obs_dim(),
                self.act_dim()
            )));
        }
        Ok(())
    }
}

/// Every critic network: Q₁, Q₂, then the constraint's.
fn critic_nets<'a>(critic: &'a mut TwinQ, constraint: &'a mut Option<CostTerm>) -> Vec<&'a mut CriticNet> {
    let mut nets = Vec::from(critic.nets());
    if let Some(c) = constraint {
        nets.extend(c.nets());
    }
    nets
}

/// Every critic network with a target copy: Q₁, Q₂, then the constraint's.
fn target_nets<'a>(critic: &'a mut TwinQ, constraint: &'a mut Option<CostTerm>) -> Vec<&'a mut CriticNet> {
    let mut nets = Vec::from(critic.nets());
    if let Some(c) = constraint {
        nets.extend(c.target_nets());
    }
    nets
}

/// The reward critics' jobs, then the constraint's.
fn jobs<'a>(reward: [Job<'a>; 2], cost: Option<Vec<Job<'a>>>) -> Vec<Job<'a>> {
    let mut all = Vec::from(reward);
    all.extend(cost.into_iter().flatten());
    all
}

fn sum(v: &[f32]) -> f64 {
    v.iter().map(|x| f64::from(*x)).sum()
}

fn mean(v: &[f32]) -> f64 {
    sum(v) / v.len().max(1) as f64
}

fn check_finite(metrics: &Metrics) -> Result<()> {
    match metrics.first_non_finite() {
        Some((key, value)) => Err(Error::NonFinite { step: None, what: format!("{key} is {value}") }),
        None => Ok(()),
    }
}

impl Policy for Sac {
    fn act(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Result<Vec<f32>> {
        let a = self.act_normalized(obs, deterministic, rng)?;
        Ok(self.scale.to_env(&a))
    }
}

impl Learner for Sac {
    fn kind(&self) -> &'static str {
        "sac"
    }

    fn dims(&self) -> (usize, usize) {
        (self.obs_dim(), self.act_dim())
    }

    fn regime(&self) -> Regime {
        let c = &self.config;
        Regime::OffPolicy(OffPolicySchedule {
            learning_starts: c.learning_starts as u64,
            train_every: c.train_every as u64,
            gradient_steps: c.gradient_steps,
            batch_size: c.batch_size,
            buffer_size: c.buffer_size,
        })
    }

    fn updates(&self) -> u64 {
        self.updates
    }

    /// A policy sample in [−1, 1] (what the replay buffer stores); the mode in probe episodes
    /// (CVaR-SAC's, and those of an episode-driven multiplier), which act as evaluation does.
    fn explore(&mut self, obs: &[f32], rng: &mut Rng) -> Result<Vec<f32>> {
        let deterministic = self.constraint.as_ref().is_some_and(CostTerm::deterministic_now);
        self.act_normalized(obs, deterministic, rng)
    }

    /// The [−1, 1] action mapped onto the environment's box.
    fn env_action(&self, stored: &[f32]) -> Vec<f32> {
        self.scale.to_env(stored)
    }

    fn update(&mut self, experience: Experience<'_>) -> Result<Metrics> {
        match experience {
            Experience::Batch(batch) => Sac::update(self, batch),
            Experience::Epoch { .. } => {
                Err(Error::InvalidArgument("SAC is off-policy: it learns from replay batches, not epochs".into()))
            }
        }
    }

    fn config_json(&self) -> Result<serde_json::Value> {
        Ok(serde_json::to_value(&self.config)?)
    }

    fn state_json(&self) -> Result<serde_json::Value> {
        Ok(serde_json::to_value(self.state())?)
    }

    fn tensors(&self) -> Result<Vec<(String, Tensor)>> {
        self.checkpoint_tensors()
    }

    fn restore(&mut self, state: serde_json::Value, tensors: &HashMap<String, Tensor>) -> Result<()> {
        let state: SacState =
            serde_json::from_value(state).map_err(|e| Error::Checkpoint(format!("SAC learner state: {e}")))?;
        if state.config != self.config {
            return Err(Error::Checkpoint(
                "the checkpoint's SAC configuration differs from the run's (run.json)".into(),
            ));
        }
        *self = Sac::from_checkpoint(state, tensors, &self.obs_space, &self.act_space, self.episode_length)?;
        Ok(())
    }

    fn end_episode(&mut self, cost: f64) -> Result<()> {
        match &mut self.constraint {
            Some(c) => c.end_episode(cost),
            None => Ok(()),
        }
    }

    fn validated(&mut self, costs: &[f64]) -> Result<()> {
        match &mut self.constraint {
            Some(c) => c.validated(costs),
            None => Ok(()),
        }
    }

    fn needs_validation(&self) -> bool {
        self.constraint.as_ref().is_some_and(CostTerm::needs_validation)
    }

    fn is_finite(&self) -> bool {
        Sac::is_finite(self)
    }

    fn status(&self) -> String {
        match &self.constraint {
            Some(CostTerm::Episode(e)) => format!("λ {:.3} ν {:.1} CVaR {:.1}", e.lambda(), e.nu(), e.estimate()),
            Some(c) => format!("λ {:.3}", c.lambda()),
            None => String::new(),
        }
    }
}
