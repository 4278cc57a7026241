//! The elementwise and small-matrix kernels of the hot path, compiled three times: for the
//! baseline x86-64 target, for AVX2 and for AVX-512, chosen at run time (the crate is built for
//! a generic target, so without this its own loops would use 4-wide SSE2 while the GEMMs use
//! 8- or 16-wide kernels).
//!
//! Every kernel computes each output element by the same sequence of operations whatever the
//! vector width: no kernel reduces across lanes (the column sums add row by row into each
//! column), the compiler never reassociates floating-point arithmetic, and Rust never fuses a
//! multiply and an add on its own. So the three builds give bit-identical results, and a seeded
//! run is the same on an AVX2 and an AVX-512 CPU as far as these kernels go (the GEMM kernels
//! are another matter: see the crate's docs on determinism).

/// Run `$body` (an expression using only inlined code) in a function compiled with AVX-512F
/// when the CPU has it, with AVX2 when it has that, and in the baseline build otherwise. Both
/// vector builds also enable FMA, so that an explicit `mul_add` (in [`super::fdlibm::expf`]) is
/// one instruction rather than a call; the compiler never fuses a multiply and an add itself.
macro_rules! dispatch {
    ($name:ident ( $($arg:ident : $ty:ty),* ) $body:block) => {
        dispatch!($name ( $($arg : $ty),* ) -> () $body)
    };
    ($name:ident ( $($arg:ident : $ty:ty),* ) -> $ret:ty $body:block) => {{
        #[inline(always)]
        fn body($($arg: $ty),*) -> $ret $body
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f,fma")]
            unsafe fn avx512($($arg: $ty),*) -> $ret { body($($arg),*) }
            let fma = std::arch::is_x86_feature_detected!("fma");
            if fma && std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F and FMA (checked just above).
                return unsafe { avx512($($arg),*) };
            }
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2($($arg: $ty),*) -> $ret { body($($arg),*) }
            if fma && std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                return unsafe { avx2($($arg),*) };
            }
        }
        body($($arg),*)
    }};
}

/// `out[i, j] = act(out[i, j] + bias[j])` for each row of `out` (width `bias.len()`), with
/// `relu` (max(0, ·)), `tanh`, or the identity.
pub fn bias_activation(out: &mut [f32], bias: &[f32], activation: Option<super::Activation>) {
    match activation {
        Some(super::Activation::Relu) => bias_relu(out, bias),
        Some(super::Activation::Tanh) => bias_tanh(out, bias),
        None => bias_add(out, bias),
    }
}

fn bias_relu(out: &mut [f32], bias: &[f32]) {
    dispatch!(bias_relu(out: &mut [f32], bias: &[f32]) {
        for row in out.chunks_exact_mut(bias.len()) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v = (*v + b).max(0.0);
            }
        }
    });
}

fn bias_tanh(out: &mut [f32], bias: &[f32]) {
    dispatch!(bias_tanh(out: &mut [f32], bias: &[f32]) {
        for row in out.chunks_exact_mut(bias.len()) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v = tanh(*v + b);
            }
        }
    });
}

/// tanh(x) as the odd rational function x·P(x²)/Q(x²) of degrees 13/6 on x clamped to
/// ±7.90531: Eigen's `generic_fast_tanh_float` (whose coefficients these are). Absolute error
/// below 4e-7 against the exact tanh on all of ℝ (tested); multiplications, additions, one
/// division and a clamp, so it vectorises, where libm's scalar `tanhf` took three quarters of a
/// CPO run (measured with `perf`).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A: [f32; 7] =
        [4.893_524_6e-3, 6.372_619_3e-4, 1.485_722_4e-5, 5.122_297e-8, -8.604_672e-11, 2.000_188e-13, -2.760_768_5e-16];
    const B: [f32; 4] = [4.893_525e-3, 2.268_434_6e-3, 1.185_347_1e-4, 1.198_258_4e-6];
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let p = ((((((A[6] * x2 + A[5]) * x2 + A[4]) * x2 + A[3]) * x2 + A[2]) * x2 + A[1]) * x2 + A[0]) * x;
    let q = ((B[3] * x2 + B[2]) * x2 + B[1]) * x2 + B[0];
    p / q
}

/// `x ← tanh x` for each element, rounded as the C library's `tanhf`
/// ([`super::fdlibm::tanhf`]; not the faster [`tanh`] of the hidden layers).
pub fn tanh_in_place(xs: &mut [f32]) {
    dispatch!(tanh_in_place(xs: &mut [f32]) {
        for x in xs.iter_mut() {
            *x = super::fdlibm::tanhf(*x);
        }
    });
}

/// `x ← eˣ` for each element, rounded as the C library's `expf` ([`super::fdlibm::expf`]).
pub fn exp_in_place(xs: &mut [f32]) {
    dispatch!(exp_in_place(xs: &mut [f32]) {
        for x in xs.iter_mut() {
            *x = super::fdlibm::expf(*x);
        }
    });
}

/// `x ← softplus(x) = log(1 + eˣ)` for each element, computed without overflow as
/// max(x, 0) + log1p(e^−|x|) by [`super::fdlibm::softplus`].
pub fn softplus_in_place(xs: &mut [f32]) {
    dispatch!(softplus_in_place(xs: &mut [f32]) {
        for x in xs.iter_mut() {
            *x = super::fdlibm::softplus(*x);
        }
    });
}

fn bias_add(out: &mut [f32], bias: &[f32]) {
    dispatch!(bias_add(out: &mut [f32], bias: &[f32]) {
        for row in out.chunks_exact_mut(bias.len()) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
            }
        }
    });
}

/// `d = h > 0 ? d : 0` (the ReLU derivative through the post-activation `h`), without a branch
/// (the mask is ~50% random: a branch would mispredict).
///
/// On x86-64 with AVX2 it is written with intrinsics: a compare, an AND and a full store. LLVM
/// turns the portable select (and its bit-mask form) into `vmaskmovps`, which stores only the
/// zeros, and AMD's Zen cores run masked stores slowly: on the 2-vCPU EPYC of this release the
/// select took 12 µs over a 256 × 64 batch against 3.4 µs with the full store (copy included), and
/// 5.6% of a 64×64 SAC training run. With AVX-512F it is a compare into a mask register, a
/// zero-masking move and a full store, 16 lanes at a time. All forms give the same bits.
pub fn relu_mask(d: &mut [f32], h: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F (checked just above).
            unsafe { relu_mask_avx512(d, h) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { relu_mask_avx2(d, h) };
            return;
        }
    }
    relu_mask_scalar(d, h);
}

/// [`relu_mask`] as the portable select: the fallback, and the tail of the AVX2 and AVX-512 forms.
fn relu_mask_scalar(d: &mut [f32], h: &[f32]) {
    for (d, &hv) in d.iter_mut().zip(h) {
        *d = if hv > 0.0 { *d } else { 0.0 };
    }
}

/// [`relu_mask`] with AVX2 intrinsics, 8 lanes at a time, the tail in scalar code.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn relu_mask_avx2(d: &mut [f32], h: &[f32]) {
    use std::arch::x86_64::{
        _CMP_GT_OQ, _mm256_and_ps, _mm256_cmp_ps, _mm256_loadu_ps, _mm256_setzero_ps, _mm256_storeu_ps,
    };
    let n = d.len().min(h.len());
    let full = n - n % 8;
    let zero = _mm256_setzero_ps();
    for i in (0..full).step_by(8) {
        // SAFETY: i + 8 ≤ full ≤ n, the length of both slices; unaligned loads and stores.
        unsafe {
            let keep = _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_loadu_ps(h.as_ptr().add(i)), zero);
            let masked = _mm256_and_ps(_mm256_loadu_ps(d.as_ptr().add(i)), keep);
            _mm256_storeu_ps(d.as_mut_ptr().add(i), masked);
        }
    }
    relu_mask_scalar(&mut d[full..n], &h[full..n]);
}

/// [`relu_mask`] with AVX-512F intrinsics, 16 lanes at a time, the tail in scalar code.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn relu_mask_avx512(d: &mut [f32], h: &[f32]) {
    use std::arch::x86_64::{
        _CMP_GT_OQ, _mm512_cmp_ps_mask, _mm512_loadu_ps, _mm512_maskz_mov_ps, _mm512_setzero_ps, _mm512_storeu_ps,
    };
    let n = d.len().min(h.len());
    let full = n - n % 16;
    let zero = _mm512_setzero_ps();
    for i in (0..full).step_by(16) {
        // SAFETY: i + 16 ≤ full ≤ n, the length of both slices; unaligned loads and stores.
        unsafe {
            let keep = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(_mm512_loadu_ps(h.as_ptr().add(i)), zero);
            let masked = _mm512_maskz_mov_ps(keep, _mm512_loadu_ps(d.as_ptr().add(i)));
            _mm512_storeu_ps(d.as_mut_ptr().add(i), masked);
        }
    }
    relu_mask_scalar(&mut d[full..n], &h[full..n]);
}

/// `d *= 1 − h²` (the tanh derivative through the post-activation `h`).
pub fn tanh_mask(d: &mut [f32], h: &[f32]) {
    dispatch!(tanh_mask(d: &mut [f32], h: &[f32]) {
        for (d, &hv) in d.iter_mut().zip(h) {
            *d *= 1.0 - hv * hv;
        }
    });
}

/// `sums[j] = Σ_i rows[i, j]` (column sums; the bias gradient).
///
/// Blocks of 64, 16, 4 and 1 columns each keep their running sums in registers over all rows,
/// so the loop waits on the adds rather than on storing and reloading the sums every row. Each
/// column is still summed row by row from 0, so the bits are those of the plain loop.
pub fn column_sums(rows: &[f32], sums: &mut [f32]) {
    dispatch!(column_sums(rows: &[f32], sums: &mut [f32]) {
        let width = sums.len();
        let mut start = 0;
        while width - start >= 64 {
            sum_columns::<64>(rows, width, start, &mut sums[start..start + 64]);
            start += 64;
        }
        while width - start >= 16 {
            sum_columns::<16>(rows, width, start, &mut sums[start..start + 16]);
            start += 16;
        }
        while width - start >= 4 {
            sum_columns::<4>(rows, width, start, &mut sums[start..start + 4]);
            start += 4;
        }
        while start < width {
            sum_columns::<1>(rows, width, start, &mut sums[start..start + 1]);
            start += 1;
        }
    });
}

/// `out[j] = Σ_i rows[i, start + j]` for the `W` columns from `start` (rows of `width`).
#[inline(always)]
fn sum_columns<const W: usize>(rows: &[f32], width: usize, start: usize, out: &mut [f32]) {
    let mut acc = [0.0f32; W];
    for row in rows.chunks_exact(width) {
        for (a, v) in acc.iter_mut().zip(&row[start..start + W]) {
            *a += v;
        }
    }
    out.copy_from_slice(&acc);
}

/// Whether every value is finite: an integer OR over the exponent bits, which vectorises (a
/// float sum would be a serial chain of ~4 cycles per element).
pub fn all_finite(values: &[f32]) -> bool {
    dispatch!(all_finite(values: &[f32]) -> bool {
        const EXPONENT: u32 = 0x7f80_0000;
        values.iter().fold(0u32, |acc, v| acc | u32::from(v.to_bits() & EXPONENT == EXPONENT)) == 0
    })
}

/// The Adam step's constants.
#[derive(Clone, Copy, Debug)]
pub struct AdamStep {
    /// β₁.
    pub b1: f32,
    /// β₂.
    pub b2: f32,
    /// lr/(1 − β₁ᵗ).
    pub step_size: f32,
    /// 1/√(1 − β₂ᵗ).
    pub inv_sqrt_bias2: f32,
    /// ε.
    pub eps: f32,
}

/// One Adam step over aligned slices: m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g²,
/// p ← p − step_size·m/(√v·inv_sqrt_bias2 + ε).
pub fn adam(k: AdamStep, params: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32]) {
    dispatch!(adam(k: AdamStep, params: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32]) {
        let AdamStep { b1, b2, step_size, inv_sqrt_bias2, eps } = k;
        for (((p, g), m), v) in params.iter_mut().zip(grads).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= step_size * *m / (v.sqrt() * inv_sqrt_bias2 + eps);
        }
    });
}

/// `target ← keep·target + tau·online`.
pub fn polyak(target: &mut [f32], online: &[f32], keep: f32, tau: f32) {
    dispatch!(polyak(target: &mut [f32], online: &[f32], keep: f32, tau: f32) {
        for (t, o) in target.iter_mut().zip(online) {
            *t = keep * *t + tau * o;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bit patterns of `v`, so that a comparison tells −0 from 0 and compares NaNs.
    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn relu_mask_matches_the_scalar_select_bit_for_bit() {
        let mut rng = crate::envs::Rng::seed_from(4);
        // 8- and 16-lane blocks and tails; signed zeros, NaN and infinities among the masks and values.
        let specials = [0.0f32, -0.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MIN_POSITIVE];
        for n in [0, 1, 7, 8, 9, 15, 16, 17, 33, 64, 1000, 1003] {
            let h: Vec<f32> = (0..n)
                .map(|i| if i % 11 == 0 { specials[i % specials.len()] } else { rng.uniform_range(-1.0, 1.0) as f32 })
                .collect();
            let d: Vec<f32> = (0..n)
                .map(|i| {
                    if i % 13 == 0 { specials[(i / 13) % specials.len()] } else { rng.uniform_range(-2.0, 2.0) as f32 }
                })
                .collect();
            let mut fast = d.clone();
            relu_mask(&mut fast, &h);
            let want: Vec<f32> = d.iter().zip(&h).map(|(&d, &h)| if h > 0.0 { d } else { 0.0 }).collect();
            assert_eq!(bits(&fast), bits(&want), "n = {n}");
        }
    }

    /// The dispatched kernels (AVX-512F, AVX2 or the baseline, whichever this CPU picks) against
    /// the same formulas written as plain loops here, bit for bit: a kernel that fused a multiply
    /// and an add, or summed in another order, in any of its builds fails on the CPUs that pick it.
    #[test]
    fn every_kernel_matches_its_plain_loop_bit_for_bit() {
        let mut rng = crate::envs::Rng::seed_from(9);
        for (rows, width) in [(1, 1), (3, 7), (5, 16), (256, 64), (37, 33), (2, 300), (256, 4), (9, 85)] {
            let n = rows * width;
            let mut draw =
                |scale: f64| -> Vec<f32> { (0..n).map(|_| rng.uniform_range(-scale, scale) as f32).collect() };
            let x = draw(3.0);
            let h = draw(1.0);
            let g = draw(0.1);
            let bias: Vec<f32> = x[..width].iter().map(|v| v * 0.5).collect();
            let label = format!("{rows}×{width}");

            for activation in [Some(crate::nn::Activation::Relu), Some(crate::nn::Activation::Tanh), None] {
                let mut fast = x.clone();
                bias_activation(&mut fast, &bias, activation);
                let want: Vec<f32> = (0..n)
                    .map(|i| {
                        let v = x[i] + bias[i % width];
                        match activation {
                            Some(crate::nn::Activation::Relu) => v.max(0.0),
                            Some(crate::nn::Activation::Tanh) => tanh(v),
                            None => v,
                        }
                    })
                    .collect();
                assert_eq!(bits(&fast), bits(&want), "bias + {activation:?}, {label}");
            }

            let mut fast = x.clone();
            tanh_mask(&mut fast, &h);
            let want: Vec<f32> = x.iter().zip(&h).map(|(d, h)| d * (1.0 - h * h)).collect();
            assert_eq!(bits(&fast), bits(&want), "tanh_mask, {label}");

            let mut sums = vec![f32::NAN; width];
            column_sums(&x, &mut sums);
            let mut want = vec![0.0f32; width];
            for i in 0..rows {
                for j in 0..width {
                    want[j] += x[i * width + j];
                }
            }
            assert_eq!(bits(&sums), bits(&want), "column_sums, {label}");

            let k = AdamStep {
                b1: 0.9,
                b2: 0.999,
                step_size: 3e-4 / 0.1,
                inv_sqrt_bias2: 1.0 / 0.001f32.sqrt(),
                eps: 1e-8,
            };
            let (mut p, mut m, mut v) = (x.clone(), h.clone(), h.iter().map(|h| h * h).collect::<Vec<_>>());
            let (mut wp, mut wm, mut wv) = (p.clone(), m.clone(), v.clone());
            adam(k, &mut p, &g, &mut m, &mut v);
            for i in 0..n {
                wm[i] = k.b1 * wm[i] + (1.0 - k.b1) * g[i];
                wv[i] = k.b2 * wv[i] + (1.0 - k.b2) * g[i] * g[i];
                wp[i] -= k.step_size * wm[i] / (wv[i].sqrt() * k.inv_sqrt_bias2 + k.eps);
            }
            assert_eq!((bits(&p), bits(&m), bits(&v)), (bits(&wp), bits(&wm), bits(&wv)), "adam, {label}");

            let mut target = h.clone();
            polyak(&mut target, &x, 0.995, 0.005);
            let want: Vec<f32> = h.iter().zip(&x).map(|(t, o)| 0.995 * t + 0.005 * o).collect();
            assert_eq!(bits(&target), bits(&want), "polyak, {label}");

            assert!(all_finite(&x), "all_finite, {label}");
            let mut bad = x.clone();
            bad[n - 1] = f32::NAN;
            assert!(!all_finite(&bad), "all_finite with a NaN last, {label}");
        }
    }

    #[test]
    fn fast_tanh_is_accurate_everywhere_and_odd() {
        let mut worst = 0.0f64;
        for i in -200_000..=200_000 {
            let x = i as f32 * 1e-4;
            worst = worst.max((f64::from(tanh(x)) - f64::from(x).tanh()).abs());
        }
        assert!(worst < 4e-7, "max error {worst}");
        assert_eq!(tanh(0.0), 0.0);
        assert!(tanh(1e30) <= 1.0 && tanh(-1e30) >= -1.0);
        assert_eq!(tanh(-0.3), -tanh(0.3));
    }
}
