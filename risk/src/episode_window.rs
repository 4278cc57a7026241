//! The episode-level Rockafellar–Uryasev estimate from finished episodes: the window of recent
//! episode costs, ν (their empirical VaR_α, capped at the target) and R̂ = ν + mean((C_i − ν)⁺)/α,
//! with the schedule of deterministic probe episodes. Written once, for every learner whose
//! multiplier follows the CVaR of whole episodes: CVaR-SAC (`algos::cvar_sac`), WCSAC's critic
//! with an episode-driven multiplier (`algos::wcsac::EpisodeMultiplier`) and CVaR-PPO
//! (`algos::cvar_ppo`, which also penalises each episode's excess (C − ν)⁺ over this ν).

use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// The window of recent episode costs and the RU estimate it gives. See the module docs.
#[derive(Clone, Debug)]
pub struct EpisodeWindow {
    alpha: f64,
    /// d − m, the target of the estimate (ν is capped at it).
    target: f64,
    window: usize,
    costs: VecDeque<f64>,
    /// ν: the empirical VaR_α of the window capped at the target (0 before the first episode).
    nu: f64,
    /// R̂ = ν + mean((C_i − ν)⁺)/α over the window.
    estimate: f64,
    probe_every: usize,
    /// Training episodes ended so far.
    episodes: u64,
}

/// Everything of an [`EpisodeWindow`] that changes, for checkpoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeWindowState {
    /// The window's episode costs, oldest first.
    pub costs: Vec<f64>,
    /// Training episodes ended so far (which ones are probes follows from it).
    pub episodes: u64,
}

impl EpisodeWindow {
    /// A window of `window` episodes for CVaR_`alpha` against `target`, with a probe every
    /// `probe_every` episodes (0: every episode counts). `window` must hold ⌈1/α⌉ episodes.
    pub fn new(alpha: f64, target: f64, window: usize, probe_every: usize) -> Result<Self> {
        let alpha = crate::RiskLevel::new(alpha)?.get();
        let min_window = (1.0 / alpha).ceil() as usize;
        if window < min_window {
            return Err(Error::InvalidConfig(format!(
                "window = {window} must be at least ⌈1/α⌉ = {min_window} episodes"
            )));
        }
        if !target.is_finite() {
            return Err(Error::InvalidConfig(format!("the window's target {target} must be finite")));
        }
        Ok(Self {
            alpha,
            target,
            window,
            costs: VecDeque::with_capacity(window),
            nu: 0.0,
            estimate: 0.0,
            probe_every,
            episodes: 0,
        })
    }

    /// ν, the empirical VaR_α of the window, capped at the target.
    pub fn nu(&self) -> f64 {
        self.nu
    }

    /// R̂ = ν + mean((C_i − ν)⁺)/α: the window's plug-in CVaR_α when its VaR_α is at most the
    /// target, an upper bound of it otherwise.
    pub fn estimate(&self) -> f64 {
        self.estimate
    }

    /// Episode costs in the window.
    pub fn len(&self) -> usize {
        self.costs.len()
    }

    /// Whether no episode has entered the window yet.
    pub fn is_empty(&self) -> bool {
        self.costs.is_empty()
    }

    /// d − m, what the estimate is held to.
    pub fn target(&self) -> f64 {
        self.target
    }

    /// Whether the current training episode is a probe (its cost enters the window). Without
    /// probes every episode counts.
    pub fn probing(&self) -> bool {
        self.probe_every == 0 || self.episodes.is_multiple_of(self.probe_every as u64)
    }

    /// Whether the policy should act deterministically (as evaluation does) in the current
    /// training episode: in probes, when there are probes.
    pub fn deterministic_now(&self) -> bool {
        self.probe_every > 0 && self.probing()
    }

    /// A training episode ended with cost `cost`. Returns whether it entered the window (it was
    /// a probe), after which ν and R̂ are those of the new window.
    pub fn end_episode(&mut self, cost: f64) -> Result<bool> {
        if !(cost.is_finite() && cost >= 0.0) {
            return Err(Error::InvalidArgument(format!("episode cost {cost} must be finite and ≥ 0")));
        }
        let probed = self.probing();
        self.episodes += 1;
        if !probed {
            return Ok(false);
        }
        if self.costs.len() == self.window {
            self.costs.pop_front();
        }
        self.costs.push_back(cost);
        self.refresh()?;
        Ok(true)
    }

    /// ν and R̂ from the window.
    fn refresh(&mut self) -> Result<()> {
        let costs: Vec<f64> = self.costs.iter().copied().collect();
        (self.nu, self.estimate) = if costs.is_empty() { (0.0, 0.0) } else { self.nu_and_estimate(&costs)? };
        Ok(())
    }

    /// R̂ = ν + mean((C_i − ν)⁺)/α of another sample of episode costs (a validation's), with ν
    /// their empirical VaR_α capped at the target, as the window's own. Each cost must be finite
    /// and ≥ 0, and the sample must not be empty ([`crate::tail`] refuses that).
    pub fn estimate_of(&self, costs: &[f64]) -> Result<f64> {
        if let Some(c) = costs.iter().find(|c| !(c.is_finite() && **c >= 0.0)) {
            return Err(Error::InvalidArgument(format!("episode cost {c} must be finite and ≥ 0")));
        }
        Ok(self.nu_and_estimate(costs)?.1)
    }

    /// ν (VaR_α of `costs` capped at the target) and R̂ of a non-empty sample.
    fn nu_and_estimate(&self, costs: &[f64]) -> Result<(f64, f64)> {
        let tail = crate::tail(costs, self.alpha)?;
        let nu = tail.var.clamp(0.0, self.target.max(0.0));
        let excess = costs.iter().map(|c| (c - nu).max(0.0)).sum::<f64>() / costs.len() as f64;
        Ok((nu, nu + excess / self.alpha))
    }

    /// The state, for checkpoints.
    pub fn state(&self) -> EpisodeWindowState {
        EpisodeWindowState { costs: self.costs.iter().copied().collect(), episodes: self.episodes }
    }

    /// Restore [`EpisodeWindow::state`]; a window longer than its size or a cost that is not
    /// finite and ≥ 0 is refused by value.
    pub fn set_state(&mut self, state: EpisodeWindowState) -> Result<()> {
        if state.costs.len() > self.window {
            return Err(Error::Checkpoint(format!(
                "the episode window holds {} costs, more than its size {}",
                state.costs.len(),
                self.window
            )));
        }
        if let Some(c) = state.costs.iter().find(|c| !(c.is_finite() && **c >= 0.0)) {
            return Err(Error::Checkpoint(format!("episode cost {c} in the window is not finite and ≥ 0")));
        }
        self.costs = state.costs.into();
        self.episodes = state.episodes;
        self.refresh()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probes_alone_enter_the_window_and_alpha_one_gives_the_mean() -> Result<()> {
        let mut w = EpisodeWindow::new(1.0, 100.0, 4, 2)?;
        let mut entered = Vec::new();
        for cost in [1.0, 99.0, 3.0, 99.0, 5.0, 99.0, 7.0] {
            assert_eq!(w.deterministic_now(), w.probing());
            entered.push(w.end_episode(cost)?);
        }
        assert_eq!(entered, [true, false, true, false, true, false, true]);
        // CVaR_1 is the mean of the probes 1, 3, 5, 7.
        assert_eq!(w.estimate(), 4.0);
        assert!(EpisodeWindow::new(0.1, 10.0, 9, 0).expect_err("short").to_string().contains("window = 9"));
        assert!(w.end_episode(f64::INFINITY).expect_err("inf").to_string().contains("inf"));
        Ok(())
    }

    #[test]
    fn another_sample_is_estimated_as_the_window_would_be() -> Result<()> {
        // 18 safe episodes and two crashes of 60 at α = 0.1: VaR_0.1 = 60 and CVaR_0.1 = 60.
        let mut costs = vec![1.0; 18];
        costs.extend([60.0, 60.0]);
        // Against a target of 100, ν is the VaR itself and R̂ the plug-in CVaR.
        let w = EpisodeWindow::new(0.1, 100.0, 20, 0)?;
        assert!((w.estimate_of(&costs)? - 60.0).abs() < 1e-12);
        // Against 7, ν is capped at 7 and R̂ = 7 + (2·53)/20/0.1 = 60 as well: above the target
        // the capped estimate is an upper bound of the CVaR, equal here.
        let mut w = EpisodeWindow::new(0.1, 7.0, 20, 0)?;
        let estimate = w.estimate_of(&costs)?;
        assert!((estimate - 60.0).abs() < 1e-12, "{estimate}");
        // The same costs through the window give the same R̂.
        for c in &costs {
            w.end_episode(*c)?;
        }
        assert_eq!(w.estimate(), estimate);
        assert!(w.estimate_of(&[1.0, f64::NAN]).expect_err("NaN").to_string().contains("NaN"));
        assert!(w.estimate_of(&[]).is_err());
        Ok(())
    }
}
