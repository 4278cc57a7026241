//! CVaR-SAC: SAC under an **episode-level** CVaR constraint, CVaR_α(C) ≤ d with C = Σ_t c_t the
//! undiscounted cost of a whole episode — exactly the quantity every evaluation reports.
//!
//! WCSAC ([`crate::algos::wcsac`]) constrains something else: the batch mean over replay states
//! of a Gaussian estimate of the CVaR of the *discounted* cost-to-go, against a per-step target.
//! Both the Gaussian shape (wrong in sign-changing ways for crash/no-crash costs) and the
//! per-state, discounted quantity make it miss the episode limit. CVaR-SAC constrains the
//! episode cost itself, by the Rockafellar–Uryasev representation (Rockafellar & Uryasev 2000,
//! "Optimization of Conditional Value-at-Risk", J. Risk 2(3)):
//!
//! ```text
//! CVaR_α(C) = min_ν  ν + E[(C − ν)⁺]/α,   minimised at ν* = VaR_α(C).
//! ```
//!
//! ## What is optimised
//! max_π E[Σ_t γ^t r_t]  subject to  ν + E_π[(C − ν)⁺]/α ≤ d − m, with the Lagrangian
//! E[R] − λ·(ν + E[(C − ν)⁺]/α − (d − m)). `m` is an optional safety margin (train against d − m,
//! report against d). ν and λ are scalars set from completed training episodes, as CPPO sets them
//! from its epochs (Ying et al. 2022, "Towards Safe Reinforcement Learning via Constraining
//! Conditional Value-at-Risk", IJCAI; yingchengyang/CPPO; its cost form in rllab-snu/SRCPO
//! `algos/cppo/agent.py`):
//! - ν is the empirical VaR_α of the last `window` training episode costs (exact, not a
//!   stochastic quantile step), **capped at d − m**. The RU expression is an upper bound of the
//!   CVaR for *every* ν, so constraining it at any fixed ν is conservative, and it equals the
//!   CVaR at ν = VaR_α. The cap matters when VaR_α > d, as early in training when most episodes
//!   crash: no ν > d can certify the constraint, and at ν = VaR_α the crash cost itself sits at
//!   the VaR, so (C − ν)⁺ hardly changes when crashes become rarer (the CVaR of a crash/no-crash
//!   cost is flat in the crash probability while it exceeds α) and the actor gets no signal. With
//!   ν ≤ d − m every crash pays its excess over the target;
//! - λ takes one Adam step per finished episode on the loss λ·((d − m) − R̂), with
//!   R̂ = ν + mean((C_i − ν)⁺)/α over the window: the plug-in CVaR of the recent episodes.
//!
//! ## A Markov signal for (C − ν)⁺
//! The actor can only be steered by a per-step signal. With C_t = Σ_{k<t} c_k the cost paid
//! before step t (C_0 = 0), the shaped step cost
//!
//! ```text
//! s_t = (C_t + c_t − ν)⁺ − (C_t − ν)⁺
//! ```
//!
//! telescopes: Σ_{t<T} s_t = (C_T − ν)⁺ − (C_0 − ν)⁺ = (C_T − ν)⁺ for ν ≥ 0 (ν, a VaR of costs
//! ≥ 0, is ≥ 0). s_t depends on C_t, which is not in the environment's state, so the observation
//! is augmented with C_t and the time left (T − t)/T ([`crate::envs::EpisodeCost`]); then s_t is
//! a function of (observation, cost) and the problem is Markov in the augmented state.
//!
//! **Relabelling.** C_t is part of the stored observation, so the shaped cost is recomputed at
//! every update with the *current* ν from the stored (C_t, c_t): old transitions are relabelled
//! as ν moves. This assumes only that the buffer's C_t are the true accumulated costs of their
//! episodes, which the wrapper guarantees.
//!
//! ## The cost critic
//! Q_s(s, a) estimates E[Σ_{k≥t} s_k | s_t = s, a_t = a] = E[(C_T − ν)⁺ − (C_t − ν)⁺ | s, a],
//! the expected future increase of the RU excess. It is learned **undiscounted** by default
//! (`cost_gamma = 1`): the constraint is on the undiscounted episode cost, and the horizon is
//! finite and observed (the time-left feature), so the undiscounted value is well defined.
//! Its target is y = s_t + γ_c·(1 − end)·Q̄_s(s′, a′), where *end* is a termination **or** the
//! time limit: at truncation the episode — and so the constrained quantity — is complete, so the
//! cost critic does not bootstrap there (the reward critics still do, as SAC always has:
//! truncation is not termination for the reward). The time limit is read from the time-left
//! feature of s′ (0 after the last step).
//!
//! ## The actor
//! The actor minimises α_H log π(ã|s) − min Q(s, ã) + (λ/α)·Q_s(s, ã): the Lagrangian's
//! gradient in the policy, since ν is a constant there. With λ = 0 it is plain SAC.
//!
//! ## What λ's estimate comes from
//! By default R̂ is computed over the window of recent training episodes, or of deterministic
//! *probe* episodes (`probe_every`), which measure the deployed policy. At a crash rate near 1%
//! a window of 50 probes holds no crash most of the time, and it spans the last
//! `window · probe_every` episodes: λ can sit at 0 while the policy crashes too often. With
//! [`EstimateSource::Validation`] (`estimate_from = "validation"`) and the trainer's policy
//! selection ([`crate::select`]), R̂ is instead that of the latest validation, `episodes`
//! deterministic episodes (1 000 in the drone files) of a policy at most `every` steps old, with
//! ν capped at d − m as the window's; λ still steps at every probe, on that R̂, until the next
//! validation replaces it. Before the first validation the window drives it.
//!
//! There is no separate learner: [`crate::algos::sac::Sac`] with an
//! [`EpisodeCvarConfig`] (its `episode_constraint`) on an [`crate::envs::EpisodeCost`]-wrapped
//! environment is CVaR-SAC; `tailsafe train --algo cvar_sac` builds both.

mod config;
mod constraint;

/// The window of episode costs, shared with CVaR-PPO; it lives in [`crate::risk`].
pub use crate::risk::{EpisodeWindow, EpisodeWindowState};
pub use config::{ActorSignal, EpisodeCvarConfig, EstimateSource};
pub use constraint::{EpisodeCvar, EpisodeCvarState};
