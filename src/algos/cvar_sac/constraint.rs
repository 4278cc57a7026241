//! The episode-level CVaR constraint as a component of SAC's update: its cost critic's targets,
//! its actor term, and ν and λ from finished episodes. See [`super`] for the derivation.

use super::window::{EpisodeWindow, EpisodeWindowState};
use super::{ActorSignal, EpisodeCvarConfig};
use crate::agent::Metrics;
use crate::buffer::Batch;
use crate::lagrange::{Lagrange, LagrangeState};
use crate::nn::critic::Job;
use crate::nn::{AdamConfig, CriticNet};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};

/// The episode CVaR constraint: the critic Q_s of the shaped cost, the multiplier λ, the
/// RU variable ν and the window of recent episode costs they come from.
#[derive(Clone, Debug)]
pub struct EpisodeCvar {
    /// Q_s(s, a): the expected future increase of (C − ν)⁺.
    pub(crate) critic: CriticNet,
    pub(crate) lagrange: Lagrange,
    alpha: f64,
    /// The recent episode costs, ν and the CVaR estimate R̂ (against d − m).
    window: EpisodeWindow,
    scale: f32,
    gamma: f32,
    signal: ActorSignal,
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
        Ok(Self {
            critic: CriticNet::new(obs_dim + act_dim, &hidden, adam, rng)?,
            lagrange: Lagrange::new(cfg.lagrange)?,
            alpha: cfg.alpha.get(),
            window: EpisodeWindow::new(cfg.alpha.get(), d - cfg.margin, cfg.window, cfg.probe_every)?,
            scale: cfg.observation_scale() as f32,
            gamma: cfg.cost_gamma as f32,
            signal: cfg.actor_signal,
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

    /// R̂ = ν + mean((C_i − ν)⁺)/α over the recent episodes (what λ is driven by): their plug-in
    /// CVaR_α when their VaR_α is at most d − m, an upper bound of it otherwise.
    pub fn estimate(&self) -> f64 {
        self.window.estimate()
    }

    /// The shaped step cost s = (C + c − ν)⁺ − (C − ν)⁺ for accumulated cost C and step cost c.
    pub fn shaped_cost(accumulated: f64, cost: f64, nu: f64) -> f64 {
        (accumulated + cost - nu).max(0.0) - (accumulated - nu).max(0.0)
    }

    /// Its critic network, for the engine's passes.
    pub(crate) fn nets(&mut self) -> Vec<&mut CriticNet> {
        vec![&mut self.critic]
    }

    /// The critic's targets y = s + γ_c(1 − end)·Q̄_s(s′, a′) from its last passes (online at
    /// (s, a), target at (s′, a′)), with s recomputed for the current ν from the stored C_t, and
    /// the 0.5·MSE gradient.
    pub(crate) fn critic_targets(&mut self, batch: &Batch, metrics: &mut Metrics) {
        let n = batch.size;
        let (q, q_next) = (self.critic.output(), self.critic.target_output());
        debug_assert!(q.len() == n && q_next.len() == n && batch.obs_dim == self.obs_dim);
        let d = &mut self.scratch.d_train;
        d.resize(n, 0.0);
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
            let y = s + if end { 0.0 } else { self.gamma * q_next[i] };
            let e = q[i] - y;
            loss += f64::from(e * e);
            shaped_mean += f64::from(s);
            d[i] = e / n as f32;
        }
        metrics.push("train/cost_critic_loss", 0.5 * loss / n as f64);
        metrics.push("train/cost_value", q.iter().map(|v| f64::from(*v)).sum::<f64>() / n as f64);
        metrics.push("train/shaped_cost", shaped_mean / n as f64);
    }

    /// The critic with its critic-loss gradient.
    pub(crate) fn training_jobs(&mut self) -> Vec<Job<'_>> {
        vec![(&mut self.critic, &self.scratch.d_train, "episode cost critic")]
    }

    /// The actor's term mean[(λ/α)·Q_s(s, ã)] from the critic's pass at (s, ã), and its gradient.
    /// Returns the term summed over the batch.
    pub(crate) fn actor_term(&mut self, metrics: &mut Metrics) -> f64 {
        let weight = match self.signal {
            ActorSignal::Shaped => self.lagrange.value() / self.alpha,
            ActorSignal::Cost => self.lagrange.value(),
        };
        let q = self.critic.output();
        let n = q.len().max(1);
        let d = &mut self.scratch.d_actor;
        d.clear();
        d.resize(q.len(), weight as f32 * (1.0 / n as f32));
        let total: f64 = q.iter().map(|v| f64::from(*v)).sum();
        metrics.push("train/actor_multiplier", weight);
        metrics.push("train/cost_risk_pi", total / n as f64);
        weight * total
    }

    /// The critic with its actor-loss gradient.
    pub(crate) fn actor_jobs(&mut self) -> Vec<Job<'_>> {
        vec![(&mut self.critic, &self.scratch.d_actor, "episode cost critic")]
    }

    /// The per-update metrics of ν and λ (they move only at episode ends).
    pub(crate) fn multiplier_metrics(&self, metrics: &mut Metrics) {
        metrics.push("train/lambda", self.lagrange.value());
        metrics.push("train/nu", self.window.nu());
        metrics.push("train/episode_cvar", self.window.estimate());
        metrics.push("train/cost_target", self.window.target());
    }

    /// A training episode ended with cost `cost`: a probe enters the window, ν becomes its
    /// empirical VaR_α (capped at d − m), and λ steps on λ·((d − m) − R̂).
    pub(crate) fn end_episode(&mut self, cost: f64) -> Result<()> {
        if self.window.end_episode(cost)? {
            self.lagrange.update(self.window.estimate(), self.window.target())?;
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
        EpisodeCvarState { lagrange: self.lagrange.state(), costs, episodes }
    }

    /// Restore [`EpisodeCvar::state`].
    pub(crate) fn set_state(&mut self, state: EpisodeCvarState) -> Result<()> {
        self.window.set_state(EpisodeWindowState { costs: state.costs, episodes: state.episodes })?;
        self.lagrange.set_state(state.lagrange)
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
}
