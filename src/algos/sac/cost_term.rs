//! The cost term of SAC's update: nothing (SAC), a safety-critic constraint (WCSAC,
//! SAC-Lagrangian: [`CostConstraint`]) or the episode-level CVaR constraint (CVaR-SAC:
//! [`EpisodeCvar`]). Each owns its critic targets, its actor term and its multiplier; this enum
//! only routes SAC's named steps to the one configured.

use crate::Result;
use crate::agent::Metrics;
use crate::algos::cvar_sac::EpisodeCvar;
use crate::algos::wcsac::CostConstraint;
use crate::buffer::Batch;
use crate::envs::Rng;
use crate::nn::CriticNet;
use crate::nn::critic::Job;
use crate::nn::quantile_critic::Sampled;

/// A cost constraint of SAC.
#[derive(Clone, Debug)]
pub enum CostTerm {
    /// A safety critic of the discounted cost-to-go against a per-step target (WCSAC, SAC-Lag).
    Critic(CostConstraint),
    /// CVaR of the undiscounted episode cost by Rockafellar–Uryasev (CVaR-SAC).
    Episode(EpisodeCvar),
}

impl CostTerm {
    /// The weight of −min Q in the actor's loss: 1/(1 + λ) for an episode constraint that
    /// normalises the actor's objective, else 1.
    pub(crate) fn reward_weight(&self) -> f32 {
        match self {
            CostTerm::Critic(_) => 1.0,
            CostTerm::Episode(e) => e.reward_weight(),
        }
    }

    /// Its networks (for the engine's passes).
    pub(crate) fn nets(&mut self) -> Vec<&mut CriticNet> {
        match self {
            CostTerm::Critic(c) => c.nets(),
            CostTerm::Episode(e) => e.nets(),
        }
    }

    /// Its networks with a target copy (for the Polyak averaging).
    pub(crate) fn target_nets(&mut self) -> Vec<&mut CriticNet> {
        match self {
            CostTerm::Critic(c) => c.target_nets(),
            CostTerm::Episode(e) => e.nets(),
        }
    }

    /// Its networks by checkpoint name.
    pub(crate) fn named_nets(&self) -> Vec<(&'static str, &CriticNet)> {
        match self {
            CostTerm::Critic(c) => c.named_nets(),
            CostTerm::Episode(e) => e.named_nets(),
        }
    }

    /// Its networks by checkpoint name, mutably.
    pub(crate) fn named_nets_mut(&mut self) -> Vec<(&'static str, &mut CriticNet)> {
        match self {
            CostTerm::Critic(c) => c.named_nets_mut(),
            CostTerm::Episode(e) => e.named_nets_mut(),
        }
    }

    /// The quantile safety critic's generator of fractions, if any (for checkpoints).
    pub(crate) fn critic_rng(&self) -> Option<&Rng> {
        match self {
            CostTerm::Critic(c) => c.critic_rng(),
            CostTerm::Episode(_) => None,
        }
    }

    /// Targets and loss gradients of its critic from the last passes (a critic with its own input
    /// rows makes its passes, and its step, from `sampled`).
    pub(crate) fn critic_targets(&mut self, batch: &Batch, sampled: Sampled<'_>, metrics: &mut Metrics) -> Result<()> {
        match self {
            CostTerm::Critic(c) => c.critic_targets(batch, sampled, metrics),
            CostTerm::Episode(e) => {
                e.critic_targets(batch, metrics);
                Ok(())
            }
        }
    }

    /// Its networks with their critic-loss gradients.
    pub(crate) fn training_jobs(&mut self) -> Vec<Job<'_>> {
        match self {
            CostTerm::Critic(c) => c.training_jobs(),
            CostTerm::Episode(e) => e.training_jobs(),
        }
    }

    /// Its term of the actor loss (summed over the batch) and its gradients.
    pub(crate) fn actor_term(&mut self, metrics: &mut Metrics) -> f64 {
        match self {
            CostTerm::Critic(c) => c.actor_term(metrics),
            CostTerm::Episode(e) => e.actor_term(metrics),
        }
    }

    /// Its networks with their actor-loss gradients.
    pub(crate) fn actor_jobs(&mut self) -> Vec<Job<'_>> {
        match self {
            CostTerm::Critic(c) => c.actor_jobs(),
            CostTerm::Episode(e) => e.actor_jobs(),
        }
    }

    /// Its actor-loss gradient with respect to ã from networks that do not read the engine's
    /// rows (the quantile critic's), for the engine to add.
    pub(crate) fn action_grads(&self) -> Option<&[f32]> {
        match self {
            CostTerm::Critic(c) => c.action_grads(),
            CostTerm::Episode(_) => None,
        }
    }

    /// The multiplier's per-update step (the episode constraint steps at episode ends instead).
    pub(crate) fn multiplier_step(&mut self, metrics: &mut Metrics) -> Result<()> {
        match self {
            CostTerm::Critic(c) => c.multiplier_step(metrics),
            CostTerm::Episode(e) => {
                e.multiplier_metrics(metrics);
                Ok(())
            }
        }
    }

    /// A training episode ended with cost `cost`.
    pub(crate) fn end_episode(&mut self, cost: f64) -> Result<()> {
        match self {
            CostTerm::Critic(c) => c.end_episode(cost),
            CostTerm::Episode(e) => e.end_episode(cost),
        }
    }

    /// The trainer validated the current policy on episodes with these costs.
    pub(crate) fn validated(&mut self, costs: &[f64]) -> Result<()> {
        match self {
            CostTerm::Critic(_) => Ok(()),
            CostTerm::Episode(e) => e.validated(costs),
        }
    }

    /// Whether the multiplier follows the trainer's validations.
    pub(crate) fn needs_validation(&self) -> bool {
        match self {
            CostTerm::Critic(_) => false,
            CostTerm::Episode(e) => e.needs_validation(),
        }
    }

    /// Whether the policy acts deterministically in the current training episode (a probe of
    /// an episode-driven multiplier).
    pub(crate) fn deterministic_now(&self) -> bool {
        match self {
            CostTerm::Critic(c) => c.deterministic_now(),
            CostTerm::Episode(e) => e.deterministic_now(),
        }
    }

    /// λ.
    pub fn lambda(&self) -> f64 {
        match self {
            CostTerm::Critic(c) => c.lambda(),
            CostTerm::Episode(e) => e.lambda(),
        }
    }
}
