//! Constrained Policy Optimization (Achiam, Held, Tamar & Abbeel 2017, "Constrained Policy
//! Optimization", ICML, arXiv:1705.10528), faithful to the reference implementation
//! openai/safety-starter-agents (commit 4151a28, `safe_rl/pg/`).
//!
//! CPO is on-policy: each epoch collects `steps_per_epoch` steps with a diagonal Gaussian
//! policy, estimates reward and cost advantages with GAE ([`crate::buffer::rollout`]), and takes
//! one trust-region step that maximises the surrogate reward subject to a linearised cost
//! constraint and a KL bound, solved in closed form through its dual.
//!
//! | module | what |
//! |---|---|
//! | [`CpoConfig`] | hyperparameters; `Default` = the reference's defaults, with sources |
//! | [`GaussianPolicy`], [`fisher`], [`value`] | shared with the rest of the on-policy family ([`crate::algos::on_policy`]): the policy (tanh-MLP mean, state-independent log-std, init −0.5), the exact Fisher-vector product and conjugate gradient, the value fit |
//! | [`solve_dual`] | the case selection (0–4) and the dual solution λ*, ν*: a pure function of scalars |
//! | [`Cpo`] | the learner: the update of the paper, step by step |
//!
//! It trains in the crate's one loop, [`crate::train::Trainer`], in its on-policy regime.
//!
//! ## Sign convention
//! g is the gradient of the policy *loss* −mean(ratio·Â) (descent form), as in the reference and
//! in jachiam/cpo; the step is θ ← θ − x. OmniSafe forms the ascent gradient but keeps the
//! min-form formulas, which flips the sign of r; this module follows the reference.
//!
//! ## Differences from the reference
//! - The Fisher-vector product is the closed form of the KL Hessian (see [`fisher`]), equal to
//!   the reference's double back-propagation at θ_old up to the reference's ε = 1e-8 in the
//!   variance; the line search's KL keeps the ε.
//! - Conjugate gradient and the scalars q, r, s, λ, ν are computed in `f64` (the reference:
//!   float32 arrays in numpy); network passes are `f32`.
//! - The value loss is minimised by separate Adam instances per network with PyTorch's ε
//!   placement; the reference sums both losses into one TensorFlow Adam, which is the same
//!   per-parameter update except for where ε enters.
//! - Every tanh layer uses the vectorised rational tanh of [`crate::nn::kernels::tanh`]
//!   (absolute error < 4e-7), because libm's scalar `tanhf` took three quarters of the run time.
//! - Where the reference divides by zero (c = 0 with r = 0; s = 0), [`solve_dual`] uses limits
//!   instead of producing NaN.

mod case;
mod config;
mod learner;

pub use crate::algos::on_policy::{GaussianPolicy, fisher, glorot_uniform, value};

pub use case::{
    CpoCase, DualInputs, DualSolution, EPS, LineSearchPoint, is_zero_cost_gradient, line_search_accepts, solve_dual,
    step_direction,
};
pub use config::CpoConfig;
pub use learner::{Cpo, CpoState};
