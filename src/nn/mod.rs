//! Networks, optimiser and the training hot path.
//!
//! | item | what |
//! |---|---|
//! | [`Mlp`] | a fully connected network over one flat parameter buffer, with an explicit backward pass |
//! | [`SquashedGaussianActor`] | SAC's tanh-squashed Gaussian policy |
//! | [`CriticNet`], [`TwinQ`] | a network with a Polyak target copy; SAC's clipped double Q |
//! | [`GaussianSafetyCritic`] | WCSAC's Gaussian cost critic (mean + variance, W2 loss, CVaR) |
//! | [`QuantileSafetyCritic`] | WCSAC-IQN's quantile cost critic Z(s, a, τ) (quantile Huber loss, CVaR over the tail) |
//! | [`Adam`] | fused Adam over a flat buffer, with checkpointable state |
//! | [`polyak()`] | target-network averaging |
//! | [`Parallel`] | two lanes for independent networks; flush-to-zero for training threads |
//! | [`fdlibm`] | the actor's `tanhf`, `expf`, `log1pf` without branches (they vectorise), bit for bit the C library's |
//! | [`gemm`] | candle's GEMM kernel called directly, a row-blocked AVX-512 kernel that applies a layer's bias, ReLU or ReLU mask in registers (same bits), and a recorder for GEMM-only references |
//!
//! ## Why the hot path does not build a candle graph
//! The networks here are small (256×256) and the batches short (256 rows), so a candle graph
//! spends most of an update outside the matrix products: ~20 allocating tensor ops per layer,
//! gradient accumulation into fresh zeros, bias gradients by a strided reduction, ReLU masks by
//! a comparison op, and an optimiser of a dozen tensor ops per parameter (measured on a 2-core
//! AMD EPYC: 7.5 ms per twin-Q update in candle-nn against 2.2 ms for its 14 GEMMs alone). So the update runs the same GEMM kernel candle uses, over preallocated buffers, with
//! a hand-written backward pass that is checked against candle's autograd in the tests of every
//! module here and end to end in `tests/suite/fast_path_numerics.rs`. Candle remains the interface:
//! every network exports and imports named candle tensors (safetensors checkpoints), runs as a
//! differentiable candle graph ([`Mlp::forward_tensor`], [`GaussianSafetyCritic::cvar`]), and
//! the plain candle-nn implementation of the networks' updates lives in [`mod@reference`] (and
//! SAC's whole update in `crate::algos::sac::reference`).

pub mod actor;
pub mod adam;
pub mod critic;
pub mod fdlibm;
pub mod gemm;
pub mod kernels;
pub mod mlp;
pub mod parallel;
pub mod polyak;
pub mod quantile_critic;
pub mod reference;
pub mod safety_critic;

pub use actor::{ActorSample, LogStdBounds, SquashedGaussianActor};
pub use adam::{Adam, AdamConfig, AdamState};
pub use critic::{CriticNet, TwinQ, concat_rows, mse_grad, soft_bellman_target};
pub use mlp::{Activation, Layer, Mlp, MlpSpec, Tape, check_hidden};
pub use parallel::{Parallel, denormals_flushed, flush_denormals};
pub use polyak::polyak;
pub use quantile_critic::{
    CvarPoints, QuantileCriticConfig, QuantileCriticLosses, QuantileSafetyCritic, QuantileSettings,
};
pub use safety_critic::{CostBatch, GaussianSafetyCritic, SafetyCriticConfig, SafetyCriticLosses, VarianceLoss};
