//! The single-precision `tanh`, `expm1`, `log1p` and `exp` of the actor's sampling, written
//! without branches so that a loop over a slice vectorises, and bit-identical to the C library
//! they replace.
//!
//! `f32::tanh`, `f32::exp` and `f32::ln_1p` call the platform's libm one element at a time,
//! which at the main job's shapes cost about a tenth of a SAC update. These ports compute the
//! same algorithms, operation for operation, with every branch evaluated and the result chosen
//! by a select, so a loop over a batch compiles to 8- or 16-wide vector code:
//!
//! - [`tanhf`], [`expm1f`] and [`log1pf`] are the fdlibm algorithms (Sun Microsystems 1993, the
//!   float versions by Ian Lance Taylor), as glibc shipped them in `sysdeps/ieee754/flt-32`
//!   until it replaced them with CORE-MATH's correctly rounded ones;
//! - [`expf`] is Szabolcs Nagy's table method (ARM optimized-routines, glibc ≥ 2.27's
//!   `e_expf.c`: 2^(k/32) from a table and a cubic), with the fused multiply-adds of the build
//!   glibc selects on x86-64 CPUs with FMA.
//!
//! On glibc 2.36 with an FMA CPU each function returns the same bits as the C library for every
//! one of the 2³² inputs (NaNs: a NaN), which an ignored test checks exhaustively (a sampled
//! version runs with the suite there). So swapping them in left every seeded run as it was, and
//! it makes those runs independent of the C library: a newer glibc or musl rounds `tanhf`
//! differently, these do not.
//!
//! The float-to-integer conversion is clamped first and the shifts are masked, so lanes whose
//! branch is not taken compute harmless garbage and never panic. They pay off in loops compiled
//! for AVX2 or AVX-512 with FMA (the kernels `tanh_in_place`, `exp_in_place` and
//! `softplus_in_place`): one at a time they compute every branch, and in a baseline x86-64 build
//! `expf`'s `mul_add` is a call to the C library's `fma`.

/// `if c { a } else { b }` on values, which the vectoriser turns into a blend.
#[inline(always)]
fn pick(c: bool, a: f32, b: f32) -> f32 {
    if c { a } else { b }
}

const LN2_HI: f32 = f32::from_bits(0x3f31_7180); // 6.9313812256e-01
const LN2_LO: f32 = f32::from_bits(0x3717_f7d1); // 9.0580006145e-06

/// eˣ − 1 by fdlibm's `s_expm1f.c`: x = k·ln 2 + r, a rational approximation on r, then 2ᵏ.
#[inline(always)]
pub fn expm1f(x: f32) -> f32 {
    const INVLN2: f32 = f32::from_bits(0x3fb8_aa3b); // 1.4426950216
    const O_THRESHOLD: f32 = f32::from_bits(0x42b1_7180); // 88.721679688
    const Q: [f32; 5] = [
        f32::from_bits(0xbd08_8889),
        f32::from_bits(0x3ad0_0d01),
        f32::from_bits(0xb8a6_70cd),
        f32::from_bits(0x3686_7e54),
        f32::from_bits(0xb457_edbb),
    ];
    let bits = x.to_bits();
    let neg = bits >> 31 != 0;
    let hx = bits & 0x7fff_ffff;

    // Argument reduction: x = hi − lo + k·ln 2 (k = ±1 for 0.5 ln 2 < |x| < 1.5 ln 2).
    let reduce = hx > 0x3eb1_7218;
    let near = hx < 0x3f85_1592;
    // Truncation toward zero, as C's conversion. The clamp (which also maps NaN to −200) keeps
    // the conversion defined in lanes that take another branch; where k_far is used, |k_far| < 129.
    let k_far = INVLN2 * x + pick(neg, -0.5, 0.5);
    // Not `clamp`, which keeps a NaN. SAFETY: the operand is finite and within ±200 after the
    // max/min, so the conversion is defined.
    #[allow(clippy::manual_clamp)]
    let k_far: i32 = unsafe { k_far.max(-200.0).min(200.0).to_int_unchecked() };
    let t_far = k_far as f32;
    let k_near: i32 = if neg { -1 } else { 1 };
    let k = if reduce { if near { k_near } else { k_far } } else { 0 };
    let hi = pick(near, pick(neg, x + LN2_HI, x - LN2_HI), x - t_far * LN2_HI);
    let lo = pick(near, pick(neg, -LN2_LO, LN2_LO), t_far * LN2_LO);
    let xr = pick(reduce, hi - lo, x);
    let c = (hi - xr) - lo;

    // The primary range.
    let hfx = 0.5 * xr;
    let hxs = xr * hfx;
    let r1 = 1.0 + hxs * (Q[0] + hxs * (Q[1] + hxs * (Q[2] + hxs * (Q[3] + hxs * Q[4]))));
    let t = 3.0 - r1 * hfx;
    let e = hxs * ((r1 - t) / (6.0 - xr * t));
    let y_k0 = xr - (xr * e - hxs);
    let e = (xr * (e - c) - c) - hxs;
    let y_km1 = 0.5 * (xr - e) - 0.5;
    let y_k1 = pick(xr < -0.25, -2.0 * (e - (xr + 0.5)), 1.0 + 2.0 * (xr - e));
    let scale = |y: f32| f32::from_bits(y.to_bits().wrapping_add((k as u32).wrapping_shl(23)));
    let y_far = scale(1.0 - (e - xr)) - 1.0;
    let t_mid = f32::from_bits(0x3f80_0000 - (0x0100_0000u32 >> (k.clamp(0, 31) as u32)));
    let y_mid = scale(t_mid - (e - xr));
    let t_high = f32::from_bits((0x7f_u32.wrapping_sub(k as u32)).wrapping_shl(23));
    let y_high = scale((xr - (e + t_high)) + 1.0);
    let y = if k == 0 {
        y_k0
    } else if k == -1 {
        y_km1
    } else if k == 1 {
        y_k1
    } else if k <= -2 || k > 56 {
        y_far
    } else if k < 23 {
        y_mid
    } else {
        y_high
    };

    // The special cases, in fdlibm's order.
    let y = pick(!reduce && hx < 0x3300_0000, x, y);
    let y = pick(hx >= 0x4195_b844 && neg, -1.0, y);
    let y = pick(hx >= 0x42b1_7218 && !neg && x > O_THRESHOLD, f32::INFINITY, y);
    let y = pick(hx == 0x7f80_0000, pick(neg, -1.0, x), y);
    pick(hx > 0x7f80_0000, x + x, y)
}

/// tanh x by fdlibm's `s_tanhf.c`: 1 − 2/(e^{2|x|} + 1) through [`expm1f`], with the sign of x.
#[inline(always)]
pub fn tanhf(x: f32) -> f32 {
    let bits = x.to_bits();
    let neg = bits >> 31 != 0;
    let ix = bits & 0x7fff_ffff;
    let ax = f32::from_bits(ix);
    let big = ix >= 0x3f80_0000;
    let t = expm1f(pick(big, ax + ax, -2.0 * ax));
    // 1 − 2/(t + 2) for |x| ≥ 1, −t/(t + 2) below: one division, its numerator chosen.
    let q = pick(big, 2.0, -t) / (t + 2.0);
    let z = pick(big, 1.0 - q, q);
    let z = pick(ix < 0x41b0_0000, z, 1.0);
    let y = pick(neg, -z, z);
    let y = pick(ix < 0x2400_0000, x * (1.0 + x), y);
    let y = pick(ix == 0, x, y);
    pick(ix >= 0x7f80_0000, pick(neg, 1.0 / x - 1.0, 1.0 / x + 1.0), y)
}

/// log(1 + x) by fdlibm's `s_log1pf.c`: 1 + x = 2ᵏ(1 + f) with a correction term, then
/// log(1 + f) = 2s + 2s³/3 + … with s = f/(2 + f).
#[inline(always)]
pub fn log1pf(x: f32) -> f32 {
    const LP: [f32; 7] = [
        f32::from_bits(0x3f2a_aaab),
        f32::from_bits(0x3ecc_cccd),
        f32::from_bits(0x3e92_4925),
        f32::from_bits(0x3e63_8e29),
        f32::from_bits(0x3e3a_3325),
        f32::from_bits(0x3e1c_d04f),
        f32::from_bits(0x3e17_8897),
    ];
    let hx = x.to_bits() as i32;
    let ax = hx & 0x7fff_ffff;

    // k = 0 (−0.2929 < x < 0.41422): f = x. Otherwise 1 + x = 2ᵏ·u with √2/2 ≤ u < √2.
    let small = hx < 0x3ed4_13d7 && (hx > 0 || hx <= 0xbe95_f61f_u32 as i32);
    let exact = hx < 0x5a00_0000;
    let u = pick(exact, 1.0 + x, x);
    let hu = u.to_bits() as i32;
    let k_u = (hu >> 23) - 127;
    let c = pick(exact, pick(k_u > 0, 1.0 - (u - x), x - (u - 1.0)) / u, 0.0);
    let m = hu & 0x007f_ffff;
    let low = m < 0x0035_04f7;
    let k_big = pick_i(low, k_u, k_u + 1);
    let u = f32::from_bits(pick_u(low, (m | 0x3f80_0000) as u32, (m | 0x3f00_0000) as u32));
    let m = pick_i(low, m, (0x0080_0000 - m) >> 2);
    let k = pick_i(small, 0, k_big);
    let hu = pick_i(small, 1, m);
    let f = pick(small, x, u - 1.0);
    let c = pick(small, 0.0, c);
    let kf = k as f32;

    let hfsq = 0.5 * f * f;
    // |f| < 2⁻²⁰.
    let r_tiny = hfsq * (1.0 - f32::from_bits(0x3f2a_aaab) * f); // (float)0.66666666666666666
    let y_tiny = pick(k == 0, f - r_tiny, kf * LN2_HI - ((r_tiny - (kf * LN2_LO + c)) - f));
    let y_zero = pick(k == 0, 0.0, kf * LN2_HI + (c + kf * LN2_LO));
    let y_tiny = pick(f == 0.0, y_zero, y_tiny);
    let s = f / (2.0 + f);
    let z = s * s;
    let r = z * (LP[0] + z * (LP[1] + z * (LP[2] + z * (LP[3] + z * (LP[4] + z * (LP[5] + z * LP[6]))))));
    let y =
        pick(k == 0, f - (hfsq - s * (hfsq + r)), kf * LN2_HI - ((hfsq - (s * (hfsq + r) + (kf * LN2_LO + c))) - f));
    let y = pick(hu == 0, y_tiny, y);

    // The special cases, in fdlibm's order.
    let y = pick(hx >= 0x7f80_0000, x + x, y);
    let first = hx < 0x3ed4_13d7;
    let y = pick(first && ax < 0x3100_0000, pick(ax < 0x2480_0000, x, x - x * x * 0.5), y);
    pick(first && ax >= 0x3f80_0000, pick(x == -1.0, f32::NEG_INFINITY, f32::NAN), y)
}

#[inline(always)]
fn pick_i(c: bool, a: i32, b: i32) -> i32 {
    if c { a } else { b }
}

#[inline(always)]
fn pick_u(c: bool, a: u32, b: u32) -> u32 {
    if c { a } else { b }
}

/// 2^(i/32) − (i << 47) as bits, i = 0..32: 2^(k/32) = the double with bits
/// `TABLE[k % 32] + (k << 47)` (ARM optimized-routines' `exp2f_data`).
const EXP2F_TABLE: [u64; 32] = [
    0x3ff0000000000000,
    0x3fefd9b0d3158574,
    0x3fefb5586cf9890f,
    0x3fef9301d0125b51,
    0x3fef72b83c7d517b,
    0x3fef54873168b9aa,
    0x3fef387a6e756238,
    0x3fef1e9df51fdee1,
    0x3fef06fe0a31b715,
    0x3feef1a7373aa9cb,
    0x3feedea64c123422,
    0x3feece086061892d,
    0x3feebfdad5362a27,
    0x3feeb42b569d4f82,
    0x3feeab07dd485429,
    0x3feea47eb03a5585,
    0x3feea09e667f3bcd,
    0x3fee9f75e8ec5f74,
    0x3feea11473eb0187,
    0x3feea589994cce13,
    0x3feeace5422aa0db,
    0x3feeb737b0cdc5e5,
    0x3feec49182a3f090,
    0x3feed503b23e255d,
    0x3feee89f995ad3ad,
    0x3feeff76f2fb5e47,
    0x3fef199bdd85529c,
    0x3fef3720dcef9069,
    0x3fef5818dcfba487,
    0x3fef7c97337b9b5f,
    0x3fefa4afa2a490da,
    0x3fefd0765b6e4540,
];

/// eˣ by the table method of ARM optimized-routines (glibc's `e_expf.c`): x·32/ln 2 = k + r,
/// eˣ = 2^(k/32)·2^(r/32) with 2^(k/32) from a 32-entry table and 2^(r/32) a cubic in r, in
/// double precision with fused multiply-adds where glibc's FMA build has them.
#[inline(always)]
pub fn expf(x: f32) -> f32 {
    let inv_ln2_n = f64::from_bits(0x4047_1547_652b_82fe); // 32/ln 2
    let shift = f64::from_bits(0x4338_0000_0000_0000); // 1.5·2⁵²
    let c0 = f64::from_bits(0x3ebc_6af8_4b91_2394);
    let c1 = f64::from_bits(0x3f2e_bfce_50fa_c4f3);
    let c2 = f64::from_bits(0x3f96_2e42_ff0c_52d6);
    let xd = f64::from(x);
    let kd = inv_ln2_n.mul_add(xd, shift);
    let ki = kd.to_bits();
    let kd = kd - shift;
    let r = inv_ln2_n.mul_add(xd, -kd);
    let s = f64::from_bits(EXP2F_TABLE[(ki % 32) as usize].wrapping_add(ki.wrapping_shl(47)));
    let z = r.mul_add(c0, c1);
    let r2 = r * r;
    let y = r.mul_add(c2, 1.0);
    let y = (z.mul_add(r2, y) * s) as f32;

    // |x| ≥ 88 or NaN: glibc's special cases (errno aside).
    let bits = x.to_bits();
    let special = ((bits >> 20) & 0x7ff) >= 0x42b;
    let z = pick(x < f32::from_bits(0xc2ce_8ecf), f32::from_bits(1), y); // may underflow: 0x1.4p-75²
    let z = pick(x < f32::from_bits(0xc2cf_f1b4), 0.0, z);
    let z = pick(x > f32::from_bits(0x42b1_7217), f32::INFINITY, z);
    let z = pick(((bits >> 20) & 0x7ff) >= 0x7f8, x + x, z);
    let z = pick(bits == 0xff80_0000, 0.0, z);
    pick(special, z, y)
}

/// softplus(x) = log(1 + eˣ) as max(x, 0) + log1p(e^−|x|), which never overflows: the same
/// operations as `x.max(0.0) + (-x.abs()).exp().ln_1p()` with the C library.
#[inline(always)]
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + log1pf(expf(-x.abs()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::kernels;

    type Pair = (&'static str, fn(f32) -> f32, fn(f32) -> f32);

    /// Each port with the C library function it replaces.
    const PAIRS: [Pair; 4] = [
        ("tanhf", tanhf, f32::tanh),
        ("expm1f", expm1f, f32::exp_m1),
        ("log1pf", log1pf, f32::ln_1p),
        ("expf", expf, f32::exp),
    ];

    fn same(a: f32, b: f32) -> bool {
        (a.is_nan() && b.is_nan()) || a.to_bits() == b.to_bits()
    }

    /// Every `stride`-th bit pattern (all signs and exponents), then every one in ±[0, 32] at a
    /// finer stride (the actor's range), and the special values.
    fn inputs(stride: u64) -> Vec<f32> {
        let mut xs: Vec<f32> = (0..1u64 << 32).step_by(stride as usize).map(|b| f32::from_bits(b as u32)).collect();
        for sign in [0u32, 0x8000_0000] {
            xs.extend((0..0x4200_0000u32).step_by((stride / 16) as usize + 1).map(|b| f32::from_bits(b | sign)));
        }
        xs.extend([
            0.0,
            -0.0,
            f32::MIN_POSITIVE,
            f32::from_bits(1),
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::MAX,
            -1.0,
            1.0,
            22.0,
            88.72,
            -103.5,
            -104.0,
            f32::from_bits(0x3eb1_7218),
            f32::from_bits(0x3f85_1592),
            f32::from_bits(0x3ed4_13d7),
            f32::from_bits(0xbe95_f61f),
        ]);
        xs
    }

    /// The glibc version, where the C library is glibc.
    fn glibc_version() -> Option<(u32, u32)> {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        {
            unsafe extern "C" {
                fn gnu_get_libc_version() -> *const std::ffi::c_char;
            }
            // SAFETY: glibc returns a static NUL-terminated string.
            let v = unsafe { std::ffi::CStr::from_ptr(gnu_get_libc_version()) }.to_str().ok()?;
            let mut parts = v.split('.').map(|p| p.parse::<u32>().ok());
            return Some((parts.next()??, parts.next()??));
        }
        #[allow(unreachable_code)]
        None
    }

    /// Whether the C library is the one these ports were checked against, exhaustively: glibc
    /// 2.36 on an x86-64 CPU with FMA (glibc's FMA build of `expf`).
    fn libm_is_ported() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            let fma = std::arch::is_x86_feature_detected!("fma") && std::arch::is_x86_feature_detected!("avx2");
            return fma && glibc_version() == Some((2, 36));
        }
        #[allow(unreachable_code)]
        false
    }

    fn mismatches(port: fn(f32) -> f32, libm: fn(f32) -> f32, xs: impl Iterator<Item = f32>) -> (u64, Option<f32>) {
        let mut bad = 0;
        let mut first = None;
        for x in xs {
            if !same(port(x), libm(x)) {
                bad += 1;
                first.get_or_insert(x);
            }
        }
        (bad, first)
    }

    #[test]
    fn every_port_gives_the_c_librarys_bits_where_it_ports_it() {
        if !libm_is_ported() {
            eprintln!(
                "skipped: the C library here is not glibc 2.36 on an x86-64 CPU with FMA ({:?})",
                glibc_version()
            );
            return;
        }
        let xs = inputs(4093);
        for (name, port, libm) in PAIRS {
            let (bad, first) = mismatches(port, libm, xs.iter().copied());
            assert_eq!(bad, 0, "{name}: {bad} of {} inputs differ from libm, the first {first:?}", xs.len());
        }
    }

    /// All 2³² inputs of each function against the C library: about a minute on two cores
    /// (`cargo test --release --lib fdlibm -- --ignored`).
    #[test]
    #[ignore = "exhaustive: 4 × 2³² evaluations"]
    fn every_port_gives_the_c_librarys_bits_on_every_input() {
        assert!(libm_is_ported(), "the C library here is not glibc 2.36 on an x86-64 CPU with FMA");
        for (name, port, libm) in PAIRS {
            let halves: Vec<_> = (0..2u64)
                .map(|h| {
                    std::thread::spawn(move || {
                        mismatches(port, libm, (h << 31..(h + 1) << 31).map(|b| f32::from_bits(b as u32)))
                    })
                })
                .collect();
            let results: Vec<_> = halves.into_iter().map(|h| h.join().expect("thread")).collect();
            let bad: u64 = results.iter().map(|r| r.0).sum();
            assert_eq!(
                bad,
                0,
                "{name}: {bad} of 2^32 inputs differ from libm, e.g. {:?}",
                results.iter().find_map(|r| r.1)
            );
            eprintln!("{name}: all 2^32 inputs give libm's bits");
        }
    }

    /// Within 2.5 units in the last place of the f64 function on the sampled inputs (fdlibm's
    /// `tanhf` is off by up to ~2.1 there; the others by about 1), where near 0 an ulp is at least
    /// the smallest subnormal.
    #[test]
    fn every_port_is_within_two_and_a_half_ulps_of_the_exact_function() {
        type Exact = (&'static str, fn(f32) -> f32, fn(f64) -> f64);
        let exact: [Exact; 5] = [
            ("tanhf", tanhf, f64::tanh),
            ("expm1f", expm1f, f64::exp_m1),
            ("log1pf", log1pf, f64::ln_1p),
            ("expf", expf, f64::exp),
            ("softplus", softplus, |x| x.max(0.0) + (-x.abs()).exp().ln_1p()),
        ];
        for (name, port, reference) in exact {
            let mut worst = (0.0f64, 0.0f32);
            for x in inputs(4093) {
                let (got, want) = (port(x), reference(f64::from(x)));
                if want.is_nan() || x.is_nan() {
                    assert!(got.is_nan(), "{name}({x:e}) = {got:e}, want NaN");
                    continue;
                }
                let want32 = want as f32;
                if want32.is_infinite() {
                    assert_eq!(got, want32, "{name}({x:e})");
                    continue;
                }
                let ulp = f64::from(f32::from_bits(want32.abs().to_bits() + 1) - want32.abs())
                    .max(f64::from(f32::from_bits(1)));
                let err = (f64::from(got) - want).abs() / ulp;
                if err > worst.0 {
                    worst = (err, x);
                }
            }
            eprintln!("{name}: at most {:.2} ulp (x = {:e})", worst.0, worst.1);
            assert!(worst.0 <= 2.5, "{name}: {:.2} ulp at x = {:e}", worst.0, worst.1);
        }
    }

    /// The slice kernels (AVX-512 or AVX2 with FMA where the CPU has them) give the bits of the
    /// scalar functions (the baseline build) on every input.
    #[test]
    fn the_vectorised_kernels_give_the_scalar_bits() {
        type Kernel = (&'static str, fn(&mut [f32]), fn(f32) -> f32);
        let kernels: [Kernel; 3] = [
            ("tanh_in_place", kernels::tanh_in_place, tanhf),
            ("exp_in_place", kernels::exp_in_place, expf),
            ("softplus_in_place", kernels::softplus_in_place, softplus),
        ];
        let xs = inputs(4093);
        for (name, kernel, scalar) in kernels {
            let mut got = xs.clone();
            kernel(&mut got);
            for (x, g) in xs.iter().zip(&got) {
                assert!(same(*g, scalar(*x)), "{name}({x:e}) = {g:e}, the scalar function {:e}", scalar(*x));
            }
        }
    }
}
