//! The episode-level CVaR constraint as a component of SAC's update: its cost critic's targets,
//! its actor term, and ν and λ from finished episodes. See [`super`] for the derivation.

use super::{ActorSignal, EpisodeCvarConfig, EstimateSource};
use crate::agent::Metrics;
use crate::buffer::Batch;
use crate::lagrange::{Lagrange, LagrangeState};
use crate::nn::critic::Job;
use crate::nn::{AdamConfig, CriticNet};
use crate::risk::{EpisodeWindow, EpisodeWindowState};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// The episode CVaR constraint: the critic Q_s of the shaped cost, the multiplier λ, the
/// RU variable ν and the window of recent episode costs they come from.
#[derive(Clone, Debug)]
pub struct EpisodeCvar {
    /// Q_s(s, a): the expected future increase of (C − ν)⁺.
    pub(crate) critic: CriticNet,
    /// The second cost critic of a pessimistic pair (`twin_cost_critic`): the targets and the
    /// actor read max(Q_s¹, Q_s²).
    pub(crate) twin: Option<CriticNet>,
    pub(crate) lagrange: Lagrange,
    alpha: f64,
    /// The recent episode costs, ν and the CVaR estimate R̂ (against d − m).
    window: EpisodeWindow,
    /// What λ's estimate comes from, and the latest validation's R̂ (with
    /// [`EstimateSource::Validation`], once there is one).
    estimate_from: EstimateSource,
    validation: Option<f64>,
    scale: f32,
    gamma: f32,
    signal: ActorSignal,
    /// Whether the actor's objective is divided by 1 + λ.
    normalize: bool,
    /// Columns of C_t/scale and of the time left in an observation row.
    cost_column: usize,
    time_column: usize,
    obs_dim: usize,
    scratch: Scratch,
}

#[derive(Clone, Debug, Default)]
struct Scratch {
    d_train: Vec<f32>,
    d_actor: Vec<f32>,
    d_train_twin: Vec<f32>,
    d_actor_twin: Vec<f32>,
}

/// Everything of an [`EpisodeCvar`] that is not a tensor, for checkpoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeCvarState {
    /// The multiplier.
    pub lagrange: LagrangeState,
    /// The window of recent training episode costs, oldest first.
    pub costs: Vec<f64>,
    /// Training episodes ended so far (which ones are probes follows from it).
    #[serde(default)]
    pub episodes: u64,
    /// The latest validation's R̂ ([`EstimateSource::Validation`]).
    #[serde(default)]
    pub validation: Option<f64>,
}

impl EpisodeCvar {
    /// Build from `cfg` (with its limit set) for observations of `obs_dim` values whose last two
    /// are C_t/scale and the time left ([`crate::envs::EpisodeCost`]); `sac_hidden` and `sac_lr`
    /// fill the critic's unset shape and learning rate.
    pub fn new<R: rand::Rng + ?Sized>(
        cfg: &EpisodeCvarConfig,
        obs_dim: usize,
        act_dim: usize,
        sac_hidden: &[usize],
        sac_lr: f64,
        rng: &mut R,
    ) -> Result<Self> {
        cfg.validate()?;
        let d = cfg.cost_limit.ok_or_else(|| {
            Error::InvalidConfig("episode_constraint.cost_limit is not set: give the episode-cost limit d".into())
        })?;
        if cfg.actor_signal == ActorSignal::Shaped && obs_dim < 2 {
            return Err(Error::Shape(format!(
                "the episode constraint reads C_t and the time left from the last two of the observation's \
                 values, but it has {obs_dim} (wrap the environment in envs::EpisodeCost)"
            )));
        }
        let hidden = cfg.hidden.clone().unwrap_or_else(|| sac_hidden.to_vec());
        let adam = AdamConfig::with_lr(cfg.lr.unwrap_or(sac_lr));
        let critic = CriticNet::new(obs_dim + act_dim, &hidden, adam, rng)?;
        let twin =
            if cfg.twin_cost_critic { Some(CriticNet::new(obs_dim + act_dim, &hidden, adam, rng)?) } else { None };
        Ok(Self {
            critic,
            twin,
            lagrange: Lagrange::new(cfg.lagrange)?,
            alpha: cfg.alpha.get(),
            window: EpisodeWindow::new(cfg.alpha.get(), d - cfg.margin, cfg.window, cfg.probe_every)?,
            estimate_from: cfg.estimate_from,
            validation: None,
            scale: cfg.observation_scale() as f32,
            gamma: cfg.cost_gamma as f32,
            signal: cfg.actor_signal,
            normalize: cfg.normalize_actor,
            cost_column: obs_dim.saturating_sub(2),
            time_column: obs_dim.saturating_sub(1),
            obs_dim,
            scratch: Scratch::default(),
        })
    }

    /// λ.
    pub fn lambda(&self) -> f64 {
        self.lagrange.value()
    }

    /// ν, the current empirical VaR_α of the recent episode costs, capped at d − m.
    pub fn nu(&self) -> f64 {
        self.window.nu()
    }

    /// R̂ = ν + mean((C_i − ν)⁺)/α over the recent episodes: their plug-in CVaR_α when their
    /// VaR_α is at most d − m, an upper bound of it otherwise.
    pub fn estimate(&self) -> f64 {
        self.window.estimate()
    }

    /// The R̂ that λ is driven by: the window's ([`EpisodeCvar::estimate`]), or with
    /// [`EstimateSource::Validation`] the latest validation's once there is one.
    pub fn multiplier_estimate(&self) -> f64 {
        match (self.estimate_from, self.validation) {
            (EstimateSource::Validation, Some(v)) => v,
            _ => self.window.estimate(),
        }
    }

    /// Whether λ follows the trainer's validations ([`EstimateSource::Validation`]).
    pub fn needs_validation(&self) -> bool {
        self.estimate_from == EstimateSource::Validation
    }

    /// The trainer validated the current policy on episodes with these costs: with
    /// [`EstimateSource::Validation`] their R̂ (ν capped at d − m, as the window's) becomes the
    /// estimate λ steps on from the next probe on; otherwise they are ignored.
    pub(crate) fn validated(&mut self, costs: &[f64]) -> Result<()> {
        if self.needs_validation() {
            self.validation = Some(self.window.estimate_of(costs)?);
        }
        Ok(())
    }

    /// The shaped step cost s = (C + c − ν)⁺ − (C − ν)⁺ for accumulated cost C and step cost c.
    pub fn shaped_cost(accumulated: f64, cost: f64, nu: f64) -> f64 {
        (accumulated + cost - nu).max(0.0) - (accumulated - nu).max(0.0)
    }

    /// Its critic networks, for the engine's passes.
    pub(crate) fn nets(&mut self) -> Vec<&mut CriticNet> {
        std::iter::once(&mut self.critic).chain(self.twin.as_mut()).collect()
    }

    /// Its networks by checkpoint name: `episode_cost` (and `episode_cost_twin`).
    pub(crate) fn named_nets(&self) -> Vec<(&'static str, &CriticNet)> {
        std::iter::once(("episode_cost", &self.critic))
            .chain(self.twin.as_ref().map(|t| ("episode_cost_twin", t)))
            .collect()
    }

    /// Its networks by checkpoint name, mutably.
    pub(crate) fn named_nets_mut(&mut self) -> Vec<(&'static str, &mut CriticNet)> {
        std::iter::once(("episode_cost", &mut self.critic))
            .chain(self.twin.as_mut().map(|t| ("episode_cost_twin", t)))
            .collect()
    }

    /// The critics' targets y = s + γ_c(1 − end)·max(0, Q̄_s(s′, a′)) from their last passes
    /// (online at (s, a), target at (s′, a′)), with s recomputed for the current ν from the stored
    /// C_t, and each critic's 0.5·MSE gradient. With a twin, Q̄_s is the larger of the two target
    /// critics' values. The cost-to-go of costs ≥ 0 is ≥ 0, so the bootstrap is clipped at 0: an
    /// actor that minimises Q_s drives it toward wherever the critic underestimates, and without
    /// the clip (and the max) that underestimate feeds back into the targets until Q_s is negative
    /// (seen on the drone at large λ, where the actor's cost term dominates).
    pub(crate) fn critic_targets(&mut self, batch: &Batch, metrics: &mut Metrics) {
        let n = batch.size;
        let (q, q_next) = (self.critic.output(), self.critic.target_output());
        let twin = self.twin.as_ref().map(|t| (t.output(), t.target_output()));
        debug_assert!(q.len() == n && q_next.len() == n && batch.obs_dim == self.obs_dim);
        let Scratch { d_train: d, d_train_twin: d_twin, .. } = &mut self.scratch;
        d.resize(n, 0.0);
        d_twin.resize(if twin.is_some() { n } else { 0 }, 0.0);
        let (mut loss, mut shaped_mean) = (0.0f64, 0.0f64);
        let nu = self.window.nu() as f32;
        for i in 0..n {
            let row = &batch.obs[i * self.obs_dim..(i + 1) * self.obs_dim];
            let next = &batch.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim];
            let (s, end) = match self.signal {
                ActorSignal::Shaped => {
                    let accumulated = row[self.cost_column] * self.scale;
                    let s = (accumulated + batch.cost[i] - nu).max(0.0) - (accumulated - nu).max(0.0);
                    // The episode (and the constrained quantity) is complete at a terminal state
                    // and at the time limit (time left 0 in s′).
                    (s, batch.terminated[i] > 0.5 || next[self.time_column] <= 0.0)
                }
                // The discounted cost-to-go bootstraps through truncation, as SAC's critics do.
                ActorSignal::Cost => (batch.cost[i], batch.terminated[i] > 0.5),
            };
            let bootstrap = twin.map_or(q_next[i], |(_, t_next)| q_next[i].max(t_next[i])).max(0.0);
            let y = s + if end { 0.0 } else { self.gamma * bootstrap };
            let e = q[i] - y;
            loss += f64::from(e * e);
            d[i] = e / n as f32;
            if let Some((t, _)) = twin {
                let e = t[i] - y;
                loss += f64::from(e * e);
                d_twin[i] = e / n as f32;
            }
            shaped_mean += f64::from(s);
        }
        let critics = if twin.is_some() { 2.0 } else { 1.0 };
        metrics.push("train/cost_critic_loss", 0.5 * loss / (n as f64 * critics));
        metrics.push("train/cost_value", q.iter().map(|v| f64::from(*v)).sum::<f64>() / n as f64);
        metrics.push("train/shaped_cost", shaped_mean / n as f64);
    }

    /// The critics with their critic-loss gradients.
    pub(crate) fn training_jobs(&mut self) -> Vec<Job<'_>> {
        let Scratch { d_train, d_train_twin, .. } = &self.scratch;
        let mut jobs: Vec<Job<'_>> = vec![(&mut self.critic, d_train, "episode cost critic")];
        if let Some(t) = self.twin.as_mut() {
            jobs.push((t, d_train_twin, "episode cost twin critic"));
        }
        jobs
    }

    /// The actor's term mean[w·Q_s(s, ã)] from the critics' passes at (s, ã), with w = λ/α
    /// (shaped signal) or λ (cost signal) and Q_s the larger of the twins' values, and its
    /// gradient (to whichever twin is larger in each row). Returns the term summed over the batch.
    pub(crate) fn actor_term(&mut self, metrics: &mut Metrics) -> f64 {
        let lambda = self.lagrange.value();
        let weight = match self.signal {
            ActorSignal::Shaped => lambda / self.alpha,
            ActorSignal::Cost => lambda,
        } * f64::from(self.reward_weight());
        let q = self.critic.output();
        let n = q.len().max(1);
        let g = weight as f32 * (1.0 / n as f32);
        let Scratch { d_actor: d, d_actor_twin: d_twin, .. } = &mut self.scratch;
        d.clear();
        d_twin.clear();
        let total: f64 = match self.twin.as_ref().map(CriticNet::output) {
            None => {
                d.resize(q.len(), g);
                q.iter().map(|v| f64::from(*v)).sum()
            }
            Some(t) => {
                let mut total = 0.0;
                for (a, b) in q.iter().zip(t) {
                    let first = a >= b;
                    d.push(if first { g } else { 0.0 });
                    d_twin.push(if first { 0.0 } else { g });
                    total += f64::from(a.max(*b));
                }
                total
            }
        };
        metrics.push("train/actor_multiplier", weight);
        metrics.push("train/cost_risk_pi", total / n as f64);
        weight * total
    }

    /// The weight of SAC's −min Q in the actor's loss: 1/(1 + λ) when the objective is
    /// normalised (the cost term then carries λ/(1 + λ)), else 1.
    pub(crate) fn reward_weight(&self) -> f32 {
        if self.normalize { (1.0 / (1.0 + self.lagrange.value())) as f32 } else { 1.0 }
    }

    /// The critics with their actor-loss gradients.
    pub(crate) fn actor_jobs(&mut self) -> Vec<Job<'_>> {
        let Scratch { d_actor, d_actor_twin, .. } = &self.scratch;
        let mut jobs: Vec<Job<'_>> = vec![(&mut self.critic, d_actor, "episode cost critic")];
        if let Some(t) = self.twin.as_mut() {
            jobs.push((t, d_actor_twin, "episode cost twin critic"));
        }
        jobs
    }

    /// The per-update metrics of ν and λ (they move only at episode ends).
    pub(crate) fn multiplier_metrics(&self, metrics: &mut Metrics) {
        metrics.push("train/lambda", self.lagrange.value());
        metrics.push("train/nu", self.window.nu());
        metrics.push("train/episode_cvar", self.window.estimate());
        metrics.push("train/multiplier_cvar", self.multiplier_estimate());
        metrics.push("train/cost_target", self.window.target());
    }

    /// A training episode ended with cost `cost`: a probe enters the window, ν becomes its
    /// empirical VaR_α (capped at d − m), and λ steps on λ·((d − m) − R̂) with R̂
    /// [`EpisodeCvar::multiplier_estimate`].
    pub(crate) fn end_episode(&mut self, cost: f64) -> Result<()> {
        if self.window.end_episode(cost)? {
            self.lagrange.update(self.multiplier_estimate(), self.window.target())?;
        }
        Ok(())
    }

    /// Whether the current training episode is a probe (acts deterministically; its cost enters
    /// the window). Without probes every episode counts.
    pub fn probing(&self) -> bool {
        self.window.probing()
    }

    /// Whether the policy should act deterministically in the current training episode.
    pub(crate) fn deterministic_now(&self) -> bool {
        self.window.deterministic_now()
    }

    /// The state, for checkpoints.
    pub fn state(&self) -> EpisodeCvarState {
        let EpisodeWindowState { costs, episodes } = self.window.state();
        EpisodeCvarState { lagrange: self.lagrange.state(), costs, episodes, validation: self.validation }
    }

    /// Restore [`EpisodeCvar::state`].
    pub(crate) fn set_state(&mut self, state: EpisodeCvarState) -> Result<()> {
        if let Some(v) = state.validation
            && !(v.is_finite() && v >= 0.0)
        {
            return Err(Error::Checkpoint(format!("the validation's CVaR estimate {v} is not finite and ≥ 0")));
        }
        self.window.set_state(EpisodeWindowState { costs: state.costs, episodes: state.episodes })?;
        self.lagrange.set_state(state.lagrange)?;
        self.validation = state.validation;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shaped_cost_telescopes_to_the_episode_excess() {
        // An episode's step costs; Σ_t s_t = (C_T − ν)⁺ for every ν ≥ 0.
        let costs = [0.0, 1.0, 0.0, 3.0, 0.5, 50.0, 0.0];
        let total: f64 = costs.iter().sum();
        for nu in [0.0, 0.7, 1.0, 4.2, 54.0, 60.0] {
            let mut accumulated = 0.0;
            let mut sum = 0.0;
            for c in costs {
                sum += EpisodeCvar::shaped_cost(accumulated, c, nu);
                accumulated += c;
            }
            assert!((sum - (total - nu).max(0.0)).abs() < 1e-12, "ν = {nu}: Σ s = {sum}, (C − ν)⁺ = {}", total - nu);
        }
    }

    #[test]
    fn nu_and_the_estimate_are_the_empirical_var_and_cvar_of_the_window() -> Result<()> {
        let cfg = EpisodeCvarConfig { window: 10, ..EpisodeCvarConfig::new(0.1, 10.0)? };
        let mut c = EpisodeCvar::new(&cfg, 5, 1, &[8], 1e-3, &mut crate::envs::Rng::seed_from(0))?;
        // Nine safe episodes and one crash: VaR_0.1 = 50 (the worst) is capped at d = 10, and
        // R̂ = 10 + mean((C − 10)⁺)/0.1 = 10 + 4/0.1 = 50 = CVaR_0.1 > d.
        let mut lambdas = Vec::new();
        for cost in [0.0, 1.0, 2.0, 0.0, 50.0, 1.0, 0.0, 3.0, 0.0, 2.0] {
            c.end_episode(cost)?;
            lambdas.push(c.lambda());
        }
        assert_eq!((c.nu(), c.estimate()), (10.0, 50.0));
        assert!(lambdas[3] < lambdas[0], "λ falls while the CVaR estimate is below d: {lambdas:?}");
        assert!(lambdas[5..].windows(2).all(|w| w[1] > w[0]), "λ rises while it exceeds d: {lambdas:?}");
        // Ten more safe episodes push the crash out of the window: CVaR_0.1 = 3 < d.
        for _ in 0..10 {
            c.end_episode(3.0)?;
        }
        assert_eq!((c.nu(), c.estimate()), (3.0, 3.0));
        // The state round-trips, and a bad one is refused by name.
        let state = c.state();
        let mut d = EpisodeCvar::new(&cfg, 5, 1, &[8], 1e-3, &mut crate::envs::Rng::seed_from(1))?;
        d.set_state(state.clone())?;
        assert_eq!((d.nu(), d.estimate(), d.lambda()), (c.nu(), c.estimate(), c.lambda()));
        let bad = EpisodeCvarState { costs: vec![f64::NAN], ..state };
        assert!(d.set_state(bad).expect_err("NaN").to_string().contains("NaN"));
        assert!(c.end_episode(-1.0).is_err());
        Ok(())
    }

    #[test]
    fn with_validation_as_the_source_lambda_follows_the_latest_validation() -> Result<()> {
        let validating = EpisodeCvarConfig {
            window: 10,
            estimate_from: EstimateSource::Validation,
            ..EpisodeCvarConfig::new(0.1, 10.0)?
        };
        let windowed = EpisodeCvarConfig { estimate_from: EstimateSource::Window, ..validating.clone() };
        let build =
            |cfg: &EpisodeCvarConfig| EpisodeCvar::new(cfg, 5, 1, &[8], 1e-3, &mut crate::envs::Rng::seed_from(0));
        let (mut c, mut w) = (build(&validating)?, build(&windowed)?);
        assert!(c.needs_validation() && !w.needs_validation());
        // Until the first validation both follow the window.
        for cost in [0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 1.0, 0.0, 0.0, 3.0] {
            c.end_episode(cost)?;
            w.end_episode(cost)?;
        }
        assert_eq!((c.multiplier_estimate(), c.lambda()), (w.multiplier_estimate(), w.lambda()));
        assert_eq!(c.multiplier_estimate(), 3.0);
        // A validation of 18 safe episodes and two crashes of 60: ν = VaR_0.1 = 60 is capped at
        // d = 10, and R̂ = 10 + (2 · 50)/20/0.1 = 60, while the window still reads 3.
        let mut validation = vec![0.5; 18];
        validation.extend([60.0, 60.0]);
        c.validated(&validation)?;
        w.validated(&validation)?;
        assert!((c.multiplier_estimate() - 60.0).abs() < 1e-12, "{}", c.multiplier_estimate());
        assert_eq!((c.estimate(), w.multiplier_estimate()), (3.0, 3.0), "the window itself is unchanged");
        // λ now rises on the validation's estimate although every new episode is safe; the
        // window-driven one keeps falling.
        let (c0, w0) = (c.lambda(), w.lambda());
        for _ in 0..5 {
            c.end_episode(0.0)?;
            w.end_episode(0.0)?;
        }
        assert!(c.lambda() > c0 && w.lambda() <= w0, "λ {c0} → {}, window-driven {w0} → {}", c.lambda(), w.lambda());
        // The validation's estimate is part of the state, and a bad one is refused.
        let state = c.state();
        assert_eq!(state.validation, Some(c.multiplier_estimate()));
        let mut d = build(&validating)?;
        d.set_state(state.clone())?;
        assert_eq!((d.multiplier_estimate(), d.lambda()), (c.multiplier_estimate(), c.lambda()));
        let bad = EpisodeCvarState { validation: Some(f64::NAN), ..state };
        assert!(d.set_state(bad).expect_err("NaN").to_string().contains("validation"));
        assert!(c.validated(&[1.0, -2.0]).expect_err("negative").to_string().contains("-2"));
        Ok(())
    }

    /// With a twin, each critic regresses on y = c + γ_c·(1 − terminated)·max(0, Q̄¹, Q̄²)(s′, a′)
    /// (the pessimistic pair, clipped at 0 as a cost-to-go is), and the actor's gradient goes to
    /// the larger critic of each row, scaled by λ/(1 + λ) when the objective is normalised.
    #[test]
    fn the_twin_cost_critics_bootstrap_from_the_larger_value_clipped_at_zero() -> Result<()> {
        let cfg = EpisodeCvarConfig {
            actor_signal: ActorSignal::Cost,
            twin_cost_critic: true,
            normalize_actor: true,
            cost_gamma: 0.9,
            ..EpisodeCvarConfig::new(0.1, 10.0)?
        };
        let (obs_dim, act_dim, n) = (3, 1, 16);
        let mut c = EpisodeCvar::new(&cfg, obs_dim, act_dim, &[8], 1e-3, &mut crate::envs::Rng::seed_from(3))?;
        let mut rng = crate::envs::Rng::seed_from(4);
        let mut draw = |k: usize| (0..k).map(|_| rng.uniform_range(-2.0, 2.0) as f32).collect::<Vec<f32>>();
        let (x, x_next) = (draw(n * (obs_dim + act_dim)), draw(n * (obs_dim + act_dim)));
        let batch = Batch {
            size: n,
            obs_dim,
            act_dim,
            obs: draw(n * obs_dim),
            act: draw(n * act_dim),
            reward: vec![0.0; n],
            cost: (0..n).map(|i| (i % 3) as f32).collect(),
            next_obs: draw(n * obs_dim),
            terminated: (0..n).map(|i| if i % 5 == 0 { 1.0 } else { 0.0 }).collect(),
        };
        let mut q = Vec::new();
        let mut q_next = Vec::new();
        for net in c.nets() {
            q.push(net.forward(&x, n).to_vec());
            q_next.push(net.forward_target(&x_next, n).to_vec());
        }
        let mut metrics = Metrics::default();
        c.critic_targets(&batch, &mut metrics);
        let mut negative_bootstraps = 0;
        for i in 0..n {
            let larger = q_next[0][i].max(q_next[1][i]);
            negative_bootstraps += usize::from(larger < 0.0 && batch.terminated[i] == 0.0);
            let y = batch.cost[i] + if batch.terminated[i] > 0.5 { 0.0 } else { 0.9 * larger.max(0.0) };
            assert!((c.scratch.d_train[i] - (q[0][i] - y) / n as f32).abs() < 1e-6, "row {i}");
            assert!((c.scratch.d_train_twin[i] - (q[1][i] - y) / n as f32).abs() < 1e-6, "row {i}");
        }
        assert!(negative_bootstraps > 0, "the random critics should give some negative bootstrap to clip");
        // The actor term reads the larger critic at (s, ã), weighted λ/(1 + λ).
        for net in c.nets() {
            net.forward(&x_next, n);
        }
        let (a, b) = (c.critic.output().to_vec(), c.twin.as_ref().map(|t| t.output().to_vec()).unwrap_or_default());
        let lambda = c.lambda();
        let total = c.actor_term(&mut metrics);
        let expect: f64 = a.iter().zip(&b).map(|(u, v)| f64::from(u.max(*v))).sum::<f64>() * lambda / (1.0 + lambda);
        assert!((total - expect).abs() < 1e-4 * expect.abs().max(1.0), "{total} vs {expect}");
        assert!((f64::from(c.reward_weight()) - 1.0 / (1.0 + lambda)).abs() < 1e-6);
        for i in 0..n {
            let g = (lambda / (1.0 + lambda)) as f32 / n as f32;
            let (ga, gb) = if a[i] >= b[i] { (g, 0.0) } else { (0.0, g) };
            assert!((c.scratch.d_actor[i] - ga).abs() < 1e-7 && (c.scratch.d_actor_twin[i] - gb).abs() < 1e-7);
        }
        Ok(())
    }
}
