//! The Fisher-vector product of the mean KL, exactly, and the conjugate-gradient solver.
//!
//! The reference forms H·v as the Hessian of the mean KL by double back-propagation
//! (openai/safety-starter-agents 4151a28, `safe_rl/pg/trust_region.py`,
//! `hessian_vector_product`, plus `damping_coeff·v` in `run_agent.py` l. 195). candle detaches
//! its gradients (no second derivatives), so this module uses the closed form instead: for a
//! diagonal Gaussian with a state-independent log-std ρ, the Hessian of
//! KL(π_θ ‖ π_θold) at θ = θ_old is the Fisher matrix, block-diagonal with no cross terms,
//!
//! F·v = E_s[J_μ(s)ᵀ Σ⁻¹ J_μ(s) v_μ] ⊕ 2·v_ρ,
//!
//! where J_μ(s) is the Jacobian of the mean network's output with respect to its parameters
//! and Σ = diag(σ²). The derivation: KL(N(μ, σ²) ‖ N(μ₀, σ₀²)) per dimension is
//! ½((μ − μ₀)² + σ²)/σ₀² − ½ + ρ₀ − ρ; at (μ, ρ) = (μ₀, ρ₀) its second derivatives are 1/σ₀²
//! in μ, 2 in ρ and 0 across.
//!
//! - J_μ v is one forward-mode (tangent) pass through the network ([`jvp`]): for a layer
//!   y = Wx + b the tangent is dy = dW·x + db + W·dx, and through tanh dh = (1 − h²)·dz.
//! - J_μᵀ u is one reverse pass, `Mlp::backward` of sum(μ ⊙ u).
//!
//! So a product costs one tangent pass and one backward pass over the epoch's states, with the
//! activations at θ_old computed once per update ([`FisherVectorProduct::new`]).

use super::policy::GaussianPolicy;
use crate::nn::gemm::gemm;
use crate::nn::{Activation, Mlp, Tape, kernels};

/// The Jacobian-vector product J_μ·t of the network at the activations `hidden` (from
/// [`Tape::hidden`] after a forward pass on the same `x`): the derivative of the output in the
/// parameter direction `tangent`, written into `out`. Exact forward-mode differentiation: per layer
/// dz = x·dWᵀ + db + dx·Wᵀ, then dh = (1 − h²)·dz (tanh) or 𝟙(h > 0)·dz (ReLU).
///
/// # Shapes
/// `x`: `[batch, input]`; `tangent`: `[num_params]` (the network's layout); `out`: `[batch, output]`.
pub fn jvp(net: &Mlp, x: &[f32], batch: usize, hidden: &[Vec<f32>], tangent: &[f32], out: &mut Vec<f32>) {
    debug_assert_eq!(tangent.len(), net.num_params(), "jvp: tangent length");
    debug_assert_eq!(x.len(), batch * net.input_dim(), "jvp: input length");
    let layers = net.layers();
    let p = net.params();
    let n_hidden = layers.len() - 1;
    let mut prev: Vec<f32> = Vec::new();
    for (l, layer) in layers.iter().enumerate() {
        let input: &[f32] = if l == 0 { x } else { &hidden[l - 1] };
        let mut dz = if l == n_hidden { std::mem::take(out) } else { Vec::new() };
        dz.resize(batch * layer.output, 0.0);
        // dW·x (the input does not depend on this layer's parameters)
        gemm(batch, layer.output, layer.input, input, false, &tangent[layer.weight..layer.bias], true, &mut dz, false);
        // + W·dx (the first layer's input is the observation: dx = 0)
        if l > 0 {
            gemm(batch, layer.output, layer.input, &prev, false, &p[layer.weight..layer.bias], true, &mut dz, true);
        }
        // + db
        kernels::bias_activation(&mut dz, &tangent[layer.bias..layer.bias + layer.output], None);
        if l == n_hidden {
            *out = dz;
        } else {
            match net.spec().activation {
                Activation::Tanh => kernels::tanh_mask(&mut dz, &hidden[l]),
                Activation::Relu => kernels::relu_mask(&mut dz, &hidden[l]),
            }
            prev = dz;
        }
    }
}

/// F·v + damping·v for a [`GaussianPolicy`] on a batch of states, with the network's
/// activations at the current parameters computed once (see the module documentation).
#[derive(Debug)]
pub struct FisherVectorProduct<'a> {
    policy: &'a GaussianPolicy,
    obs: &'a [f32],
    batch: usize,
    damping: f64,
    tape: Tape,
    inv_var: Vec<f64>,
    tangent: Vec<f32>,
    jv: Vec<f32>,
    u: Vec<f32>,
    grads: Vec<f32>,
}

impl<'a> FisherVectorProduct<'a> {
    /// The product at the policy's current parameters, averaged over `batch` states `obs`.
    ///
    /// # Shapes
    /// `obs`: `[batch, obs_dim]`.
    pub fn new(policy: &'a GaussianPolicy, obs: &'a [f32], batch: usize, damping: f64) -> Self {
        let mut tape = Tape::default();
        policy.mean.forward(obs, batch, &mut tape);
        let inv_var = policy.log_std.iter().map(|ls| (-2.0 * f64::from(*ls)).exp()).collect();
        Self {
            policy,
            obs,
            batch,
            damping,
            tape,
            inv_var,
            tangent: Vec::new(),
            jv: Vec::new(),
            u: Vec::new(),
            grads: vec![0.0; policy.mean.num_params()],
        }
    }

    /// `out = F·v + damping·v`.
    ///
    /// # Shapes
    /// `v`, `out`: `[num_params]` (the policy's flat layout: mean parameters, then ρ).
    pub fn apply(&mut self, v: &[f64], out: &mut [f64]) {
        let net = &self.policy.mean;
        let n_mean = net.num_params();
        let d = self.policy.act_dim();
        debug_assert_eq!(v.len(), n_mean + d, "fvp: v length");
        debug_assert_eq!(out.len(), v.len(), "fvp: out length");
        self.tangent.clear();
        self.tangent.extend(v[..n_mean].iter().map(|x| *x as f32));
        // J_μ v, then u = Σ⁻¹ J_μ v / batch (the mean over states), then J_μᵀ u.
        jvp(net, self.obs, self.batch, self.tape.hidden(), &self.tangent, &mut self.jv);
        let scale = 1.0 / self.batch as f64;
        self.u.clear();
        self.u.extend(self.jv.iter().enumerate().map(|(i, x)| (f64::from(*x) * self.inv_var[i % d] * scale) as f32));
        net.backward(self.obs, &mut self.tape, &self.u, Some(&mut self.grads), None);
        for i in 0..n_mean {
            out[i] = f64::from(self.grads[i]) + self.damping * v[i];
        }
        for j in 0..d {
            out[n_mean + j] = (2.0 + self.damping) * v[n_mean + j];
        }
    }
}

/// Conjugate gradient for A·x = b from x₀ = 0, `iters` iterations (the reference's `tro.cg`,
/// `safe_rl/pg/trust_region.py` l. 33–47, with its ε = 1e-8 in the step denominator). It stops
/// early only if the residual becomes exactly zero (where the reference would divide 0 by 0).
///
/// # Shapes
/// `b`, result: `[n]`; `apply(v, out)` writes A·v into `out`, both `[n]`.
pub fn conjugate_gradient(mut apply: impl FnMut(&[f64], &mut [f64]), b: &[f64], iters: usize) -> Vec<f64> {
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let n = b.len();
    let mut x = vec![0.0; n];
    let mut r = b.to_vec();
    let mut p = r.clone();
    let mut z = vec![0.0; n];
    let mut r_dot_old = dot(&r, &r);
    for _ in 0..iters {
        if r_dot_old == 0.0 {
            break;
        }
        apply(&p, &mut z);
        let alpha = r_dot_old / (dot(&p, &z) + super::EPS);
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * z[i];
        }
        let r_dot_new = dot(&r, &r);
        let beta = r_dot_new / r_dot_old;
        for i in 0..n {
            p[i] = r[i] + beta * p[i];
        }
        r_dot_old = r_dot_new;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::Rng;
    use crate::nn::MlpSpec;

    fn batch(n: usize, d: usize, seed: u64) -> Vec<f32> {
        let mut rng = Rng::seed_from(seed);
        (0..n * d).map(|_| rng.uniform_range(-1.0, 1.0) as f32).collect()
    }

    #[test]
    fn jvp_matches_central_differences() {
        for act in [Activation::Tanh, Activation::Relu] {
            let net = Mlp::new(MlpSpec::new(3, &[6, 5], 2, act).expect("spec"), &mut Rng::seed_from(3));
            let (n, x) = (4, batch(4, 3, 4));
            let t = batch(net.num_params(), 1, 5);
            let mut tape = Tape::default();
            net.forward(&x, n, &mut tape);
            let mut jv = Vec::new();
            jvp(&net, &x, n, tape.hidden(), &t, &mut jv);
            // (f(θ + εt) − f(θ − εt))/2ε in f64 from f32 forwards; ε small enough for the
            // curvature, large enough for f32 rounding.
            let eps = 1e-3f32;
            let shifted = |sign: f32| {
                let mut m = net.clone();
                for (p, ti) in m.params_mut().iter_mut().zip(&t) {
                    *p += sign * eps * ti;
                }
                let mut tape = Tape::default();
                m.forward(&x, n, &mut tape).to_vec()
            };
            let (plus, minus) = (shifted(1.0), shifted(-1.0));
            for i in 0..jv.len() {
                let fd = (f64::from(plus[i]) - f64::from(minus[i])) / (2.0 * f64::from(eps));
                assert!((fd - f64::from(jv[i])).abs() < 2e-3, "{act:?} output {i}: jvp {} vs fd {fd}", jv[i]);
            }
        }
    }

    /// F·v against the explicit Fisher matrix of a tiny policy: J_s built row by row with
    /// `Mlp::backward` of one-hot output weights (independent of the tangent pass), then
    /// F = (1/B)Σ_s J_sᵀ Σ⁻¹ J_s ⊕ 2I + damping·I, multiplied by v in f64.
    #[test]
    fn fisher_vector_product_equals_the_explicit_fisher_matrix() {
        let mut policy = GaussianPolicy::new(3, 2, &[4, 3], -0.5, &mut Rng::seed_from(6)).expect("policy");
        policy.log_std = vec![-0.3, 0.4];
        // Non-zero biases, so every parameter matters.
        for p in policy.mean.params_mut() {
            *p += 0.1;
        }
        let (b, obs) = (5, batch(5, 3, 7));
        let damping = 0.1;
        let (n_mean, d) = (policy.mean.num_params(), 2);
        let n = n_mean + d;
        // Explicit Jacobian rows: ∂μ_{s,j}/∂θ for every state s and output j.
        let mut tape = Tape::default();
        policy.mean.forward(&obs, b, &mut tape);
        let mut jac = vec![vec![0.0f64; n_mean]; b * d];
        for (row, jrow) in jac.iter_mut().enumerate() {
            let mut onehot = vec![0.0f32; b * d];
            onehot[row] = 1.0;
            let mut g = vec![0.0f32; n_mean];
            policy.mean.backward(&obs, &mut tape, &onehot, Some(&mut g), None);
            for (dst, src) in jrow.iter_mut().zip(&g) {
                *dst = f64::from(*src);
            }
        }
        let inv_var: Vec<f64> = policy.log_std.iter().map(|ls| (-2.0 * f64::from(*ls)).exp()).collect();
        let mut fisher = vec![vec![0.0f64; n]; n];
        for row in 0..b * d {
            let w = inv_var[row % d] / b as f64;
            for p in 0..n_mean {
                for q in 0..n_mean {
                    fisher[p][q] += w * jac[row][p] * jac[row][q];
                }
            }
        }
        for j in 0..d {
            fisher[n_mean + j][n_mean + j] = 2.0;
        }
        for (i, row) in fisher.iter_mut().enumerate() {
            row[i] += damping;
        }
        let mut fvp = FisherVectorProduct::new(&policy, &obs, b, damping);
        for seed in 0..3 {
            let v: Vec<f64> = batch(n, 1, 100 + seed).iter().map(|x| f64::from(*x)).collect();
            let mut got = vec![0.0; n];
            fvp.apply(&v, &mut got);
            for i in 0..n {
                let want: f64 = (0..n).map(|k| fisher[i][k] * v[k]).sum();
                assert!((got[i] - want).abs() < 1e-5 * want.abs().max(1.0), "row {i}: {} vs {want}", got[i]);
            }
        }
        // The explicit matrix is symmetric positive definite, so is the product: vᵀFv > 0.
        let v: Vec<f64> = batch(n, 1, 9).iter().map(|x| f64::from(*x)).collect();
        let mut fv = vec![0.0; n];
        fvp.apply(&v, &mut fv);
        assert!(v.iter().zip(&fv).map(|(a, b)| a * b).sum::<f64>() > 0.0);
    }

    #[test]
    fn conjugate_gradient_solves_a_small_spd_system() {
        // A = MᵀM + I for a fixed M (SPD), b chosen; 10 iterations on a 5×5 system converge.
        let m: Vec<f64> = batch(25, 1, 11).iter().map(|x| f64::from(*x)).collect();
        let mut a = [[0.0f64; 5]; 5];
        for i in 0..5 {
            for j in 0..5 {
                a[i][j] = (0..5).map(|k| m[k * 5 + i] * m[k * 5 + j]).sum::<f64>() + if i == j { 1.0 } else { 0.0 };
            }
        }
        let b = [1.0, -2.0, 0.5, 3.0, 0.0];
        let apply = |v: &[f64], out: &mut [f64]| {
            for i in 0..5 {
                out[i] = (0..5).map(|j| a[i][j] * v[j]).sum();
            }
        };
        let x = conjugate_gradient(apply, &b, 10);
        let mut ax = [0.0; 5];
        apply(&x, &mut ax);
        // Exact CG converges in 5 steps; the reference's ε = 1e-8 in pᵀAp + ε slows the last
        // steps once pᵀAp is that small, which leaves a residual of ~1e-7 here.
        for i in 0..5 {
            assert!((ax[i] - b[i]).abs() < 1e-5, "residual {i}: {} vs {}", ax[i], b[i]);
        }
        // One iteration leaves a large residual, so the check above is not vacuous.
        let x1 = conjugate_gradient(apply, &b, 1);
        apply(&x1, &mut ax);
        assert!((0..5).any(|i| (ax[i] - b[i]).abs() > 1e-2), "one step does not solve it");
        // Hand-checkable: a diagonal system is solved in one step per distinct eigenvalue.
        let diag = |v: &[f64], out: &mut [f64]| {
            out[0] = 2.0 * v[0];
            out[1] = 4.0 * v[1];
        };
        let x = conjugate_gradient(diag, &[2.0, 2.0], 2);
        assert!((x[0] - 1.0).abs() < 1e-7 && (x[1] - 0.5).abs() < 1e-7, "{x:?}");
        // A zero right-hand side gives x = 0 without dividing 0 by 0.
        assert_eq!(conjugate_gradient(diag, &[0.0, 0.0], 10), vec![0.0, 0.0]);
    }
}
