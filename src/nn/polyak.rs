//! Polyak averaging of target networks.

/// `target ← (1 − τ)·target + τ·online`, in place (one fused pass).
///
/// τ is the interpolation factor of stable-baselines3 and CleanRL (0.005 for SAC); WCSAC and
/// Spinning Up write the same update with ρ = 1 − τ (0.995).
///
/// ```
/// let mut target = vec![0.0f32; 3];
/// tailsafe::nn::polyak(&mut target, &[1.0, 2.0, 3.0], 0.5);
/// assert_eq!(target, vec![0.5, 1.0, 1.5]);
/// ```
pub fn polyak(target: &mut [f32], online: &[f32], tau: f32) {
    debug_assert_eq!(target.len(), online.len());
    super::kernels::polyak(target, online, 1.0 - tau, tau);
}
