//! A row-blocked product with AVX-512F and FMA, for the small products of an MLP layer, with the
//! layer's element-wise pass (bias and ReLU, bias alone, or the ReLU mask of the backward pass)
//! applied to each tile in registers before it is stored. At the main job's shapes (batch 256,
//! 64×64 layers) that pass, run over the output after the product, took about 6% of the
//! layer's time; the tanh passes still run afterwards, on each block of six rows.
//!
//! # Same bits as the `gemm` crate
//! Each element is one chain of fused multiply-adds over the contracted index, in ascending
//! order, from +0: `acc = fma(a[i][p], b[p][j], acc)` for p = 0, 1, …, k − 1. That is what the
//! `gemm` crate (0.19, the kernel candle uses) computes on the shapes [`usable`] admits: its
//! microkernels start every accumulator at zero and add one `mul_add` per step of k; it blocks
//! k only beyond 512; it writes `1·acc`; and its other paths (k ≤ 2, a single column, a single
//! row with B transposed, fewer than 256 outputs over several rows) are excluded here. A single
//! row with B untransposed takes the crate's vector-times-matrix path, which computes the same
//! chains. So a seeded run gives the same bits whichever of
//! the two computes a product (tested against the crate on every shape class).
//!
//! B is read as k×n rows. A transposed B (the forward pass's `x·Wᵀ`) is first transposed into
//! a per-thread buffer, 16×16 blocks at a time.
//!
//! [`product_transposed_a`] is the weight gradient `dZᵀ·X` of a layer with few inputs (a
//! first layer): the same chains, with the vectors along C's rows, which are the long side.

use super::Epilogue;
use std::arch::x86_64::{
    __m512, __mmask16, _CMP_GT_OQ, _mm512_add_ps, _mm512_castpd_ps, _mm512_castps_pd, _mm512_fmadd_ps, _mm512_loadu_ps,
    _mm512_mask_cmp_ps_mask, _mm512_mask_storeu_ps, _mm512_maskz_loadu_ps, _mm512_maskz_mov_ps, _mm512_max_ps,
    _mm512_set1_ps, _mm512_setzero_ps, _mm512_shuffle_f32x4, _mm512_storeu_ps, _mm512_unpackhi_pd, _mm512_unpackhi_ps,
    _mm512_unpacklo_pd, _mm512_unpacklo_ps,
};
use std::cell::RefCell;

/// How a tile is stored: the epilogues done in registers.
const PLAIN: u8 = 0;
const BIAS: u8 = 1;
const BIAS_RELU: u8 = 2;
const RELU_MASK: u8 = 3;

/// Rows of C per block.
const ROWS: usize = 6;
/// Columns of C per tile (four 16-lane registers per row: 24 accumulators).
const COLS: usize = 64;

thread_local! {
    /// Bᵀ for a transposed B, reused between calls on this thread.
    static PACKED: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Whether this CPU runs the kernel (AVX-512F and FMA).
pub(super) fn available() -> bool {
    std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma")
}

/// Whether the kernel takes `C (m×n) = A (m×k) · op(B)`: the shapes on which it gives the `gemm`
/// crate's bits (see the module docs). A transposed B costs a transpose of about n·k element
/// moves first (8.6 µs for a 256×256 B on a Zen 5 core, out of L1), but the crate packs a
/// transposed B too: measured one shape at a time on that core (the fastest of 200 alternating
/// runs), `x·Wᵀ` took 191 µs here against 224 µs on the crate at batch 256 and 256×256 (the
/// forward pass of a Pendulum critic's hidden layer), and 10.7 against 11.4 µs at 64×64.
///
/// A single row of C (m = 1) is taken with B untransposed: a critic's output-layer weight
/// gradient `dqᵀ·H`, whose A is a k-vector, the same memory as its transpose (see
/// [`super::gemm`]). That took 0.36 µs here against 1.47 µs on the crate at 1×64×256.
pub(super) fn usable(m: usize, n: usize, k: usize, b_trans: bool) -> bool {
    let outputs = if m == 1 { !b_trans } else { m * n > 256 };
    outputs && n >= 2 && (3..=512).contains(&k) && available()
}

/// C = A·op(B) (A m×k row-major; B k×n row-major, or n×k when `b_trans`), followed by
/// `epilogue` on every element: the same operations as [`Epilogue::apply`] on all of C, done on
/// each tile in registers (bias, ReLU, ReLU mask) or on each block of six rows just after it is
/// stored (the tanh epilogues).
///
/// # Safety
/// [`usable`] returned true for these dimensions (so the CPU has AVX-512F and FMA), the slices
/// hold at least m·k, k·n and m·n elements, and the epilogue's slice is as long as
/// [`Epilogue::apply`] needs (n for a bias, m·n for a mask).
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn product(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    b: &[f32],
    b_trans: bool,
    c: &mut [f32],
    epilogue: Epilogue,
) {
    debug_assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    if !b_trans {
        // SAFETY: the caller's contract.
        unsafe { blocks(m, n, k, a, b, c, epilogue) };
        return;
    }
    PACKED.with(|packed| {
        let mut packed = packed.borrow_mut();
        // Grow only: layers of different shapes take turns here, and every element used is
        // written by the transpose.
        if packed.len() < k * n {
            packed.resize(k * n, 0.0);
        }
        let packed = &mut packed[..k * n];
        // SAFETY: the caller's contract; `packed` holds k·n elements.
        unsafe {
            transpose(&b[..n * k], n, k, packed);
            blocks(m, n, k, a, packed, c, epilogue);
        }
    });
}

/// The row blocks: for each block of up to six rows, every 64-column tile over the whole of k,
/// stored through the epilogue.
#[target_feature(enable = "avx512f,fma")]
unsafe fn blocks(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], c: &mut [f32], epilogue: Epilogue) {
    let (kind, extra): (u8, &[f32]) = match epilogue {
        Epilogue::Bias(bias) => (BIAS, bias),
        Epilogue::BiasRelu(bias) => (BIAS_RELU, bias),
        Epilogue::ReluMask(h) => (RELU_MASK, h),
        Epilogue::None | Epilogue::BiasTanh(_) | Epilogue::TanhMask(_) => (PLAIN, &[]),
    };
    let mut i = 0;
    while i < m {
        let rows = ROWS.min(m - i);
        let mut j = 0;
        while j < n {
            let cols = COLS.min(n - j);
            // SAFETY: rows i..i+rows of A (k each), columns j..j+cols of B's k rows, of C's rows
            // i..i+rows and of the mask's, and bias[j..j+cols] are in bounds (i + rows ≤ m,
            // j + cols ≤ n, lengths checked by the caller); the tile reads and writes only those.
            unsafe {
                let (ap, bp, cp) = (a.as_ptr().add(i * k), b.as_ptr().add(j), c.as_mut_ptr().add(i * n + j));
                let ep = match kind {
                    BIAS | BIAS_RELU => extra.as_ptr().add(j),
                    RELU_MASK => extra.as_ptr().add(i * n + j),
                    _ => extra.as_ptr(),
                };
                macro_rules! go {
                    ($kind:ident; $($r:literal)*) => {
                        match (rows, cols.div_ceil(16)) {
                            $(($r, 1) => tile::<$r, 1, $kind>(k, ap, bp, n, cp, cols, ep),
                              ($r, 2) => tile::<$r, 2, $kind>(k, ap, bp, n, cp, cols, ep),
                              ($r, 3) => tile::<$r, 3, $kind>(k, ap, bp, n, cp, cols, ep),)*
                            (r, _) => match r {
                                $($r => tile::<$r, 4, $kind>(k, ap, bp, n, cp, cols, ep),)*
                                _ => unreachable!(),
                            },
                        }
                    };
                }
                match kind {
                    BIAS => go!(BIAS; 1 2 3 4 5 6),
                    BIAS_RELU => go!(BIAS_RELU; 1 2 3 4 5 6),
                    RELU_MASK => go!(RELU_MASK; 1 2 3 4 5 6),
                    _ => go!(PLAIN; 1 2 3 4 5 6),
                }
            }
            j += COLS;
        }
        if let Epilogue::BiasTanh(_) | Epilogue::TanhMask(_) = epilogue {
            epilogue.rows(i, i + rows, n).apply(&mut c[i * n..(i + rows) * n]);
        }
        i += rows;
    }
}

/// The masks of V 16-lane vectors over `len` elements: all lanes up to `len`, none past it.
#[inline]
fn lane_masks<const V: usize>(len: usize) -> [__mmask16; V] {
    std::array::from_fn(|v| {
        let left = len.saturating_sub(16 * v).min(16);
        ((1u32 << left) - 1) as u16
    })
}

/// One R×(16·V) tile of C, columns past `cols` masked off, stored through the epilogue `E`.
///
/// # Safety
/// AVX-512F and FMA; `a` points at R rows of k elements (stride k), `b` at k rows of at least
/// `cols` elements (stride n), `c` at R rows of at least `cols` elements (stride n); `e` at
/// `cols` bias elements (BIAS, BIAS_RELU) or R rows of `cols` mask elements (RELU_MASK, stride n).
#[target_feature(enable = "avx512f,fma")]
#[inline]
unsafe fn tile<const R: usize, const V: usize, const E: u8>(
    k: usize,
    a: *const f32,
    b: *const f32,
    n: usize,
    c: *mut f32,
    cols: usize,
    e: *const f32,
) {
    let masks = lane_masks::<V>(cols);
    let mut acc = [[_mm512_setzero_ps(); V]; R];
    for p in 0..k {
        // SAFETY: p < k rows of B, lanes beyond `cols` masked; a[r·k + p] with r < R, p < k.
        unsafe {
            let row = b.add(p * n);
            let bv: [__m512; V] = std::array::from_fn(|v| _mm512_maskz_loadu_ps(masks[v], row.add(16 * v)));
            for (r, acc_r) in acc.iter_mut().enumerate() {
                let x = _mm512_set1_ps(*a.add(r * k + p));
                for (acc_rv, &bv) in acc_r.iter_mut().zip(&bv) {
                    *acc_rv = _mm512_fmadd_ps(x, bv, *acc_rv);
                }
            }
        }
    }
    let zero = _mm512_setzero_ps();
    // SAFETY: `cols` bias elements, lanes beyond masked.
    let bias: [__m512; V] = std::array::from_fn(|v| match E {
        BIAS | BIAS_RELU => unsafe { _mm512_maskz_loadu_ps(masks[v], e.add(16 * v)) },
        _ => zero,
    });
    for (r, acc_r) in acc.iter().enumerate() {
        for (v, &value) in acc_r.iter().enumerate() {
            // The same operations as the passes in `kernels`: `(v + b).max(0.0)` compiles to
            // vaddps then vmaxps with zero as the second operand (NaN → 0); the mask keeps a lane
            // where h > 0 (ordered, so NaN → 0) and stores +0 elsewhere.
            let out = match E {
                BIAS => _mm512_add_ps(value, bias[v]),
                BIAS_RELU => _mm512_max_ps(_mm512_add_ps(value, bias[v]), zero),
                RELU_MASK => {
                    // SAFETY: row r of the mask, lanes beyond `cols` masked.
                    let h = unsafe { _mm512_maskz_loadu_ps(masks[v], e.add(r * n + 16 * v)) };
                    _mm512_maskz_mov_ps(_mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(masks[v], h, zero), value)
                }
                _ => value,
            };
            // SAFETY: row r < R of C, lanes beyond `cols` masked off.
            unsafe { _mm512_mask_storeu_ps(c.add(r * n + 16 * v), masks[v], out) };
        }
    }
}

/// The widest C that [`product_transposed_a`] takes. Measured on a Zen 5 core at k = 256 (the
/// fastest of 2 000 calls, crate against this kernel): 64×24 4.4 against 6.2 µs, 64×32 6.1
/// against 6.8, 256×24 18.0 against 23.0; at 256×64 the crate is ahead (42.1 against 46.2).
const SKINNY: usize = 32;

/// Whether [`product_transposed_a`] takes `C (m×n) = Aᵀ·B` (A stored k×m): a weight gradient
/// `dZᵀ·X` of a layer with few inputs (n ≤ 32), on the shapes where the crate's bits are known
/// (see [`usable`]). The crate vectorises along C's columns, so a first layer's weight gradient
/// ran at 25–53 GFLOP/s there, measured on a Zen 5 core at batch 256: 5.8 µs at 64×7 (the
/// drone's actor in the main job), 5.6 at 64×9 (its critics), 21.2 at 256×4 (Pendulum's
/// critics); on this kernel 1.7, 1.8 and 3.3 µs. A single row of C goes to [`product`]
/// instead (see [`usable`]).
pub(super) fn usable_transposed_a(m: usize, n: usize, k: usize) -> bool {
    m >= 2 && n <= SKINNY && usable(m, n, k, false)
}

/// C (m×n) = Aᵀ·B for A stored k×m and B k×n, both row-major, C overwritten; n small (see
/// [`usable_transposed_a`]). It computes Cᵀ = Bᵀ·A in tiles of up to six columns of C by 64
/// rows: each step p of k loads 64 elements of A's row p and broadcasts six of B's row p, so
/// the vectors run along C's long side. Each element is the chain
/// `acc = fma(a[p][i], b[p][j], acc)` over p ascending from +0, as in [`product`].
///
/// # Safety
/// [`usable_transposed_a`] returned true for these dimensions, and the slices hold at least k·m,
/// k·n and m·n elements.
#[target_feature(enable = "avx512f,fma")]
pub(super) unsafe fn product_transposed_a(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    debug_assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    let mut j = 0;
    while j < n {
        let cols = ROWS.min(n - j);
        let mut i = 0;
        while i < m {
            let rows = COLS.min(m - i);
            // SAFETY: columns i..i+rows of A's k rows (stride m), columns j..j+cols of B's k rows
            // (stride n) and the block of C at rows i..i+rows, columns j..j+cols are in bounds
            // (i + rows ≤ m, j + cols ≤ n; lengths checked by the caller).
            unsafe {
                let (ap, bp, cp) = (a.as_ptr().add(i), b.as_ptr().add(j), c.as_mut_ptr().add(i * n + j));
                macro_rules! go {
                    ($($c:literal)*) => {
                        match (cols, rows.div_ceil(16)) {
                            $(($c, 1) => tile_transposed::<$c, 1>(k, ap, m, bp, n, cp, rows),
                              ($c, 2) => tile_transposed::<$c, 2>(k, ap, m, bp, n, cp, rows),
                              ($c, 3) => tile_transposed::<$c, 3>(k, ap, m, bp, n, cp, rows),
                              ($c, _) => tile_transposed::<$c, 4>(k, ap, m, bp, n, cp, rows),)*
                            _ => unreachable!(),
                        }
                    };
                }
                go!(1 2 3 4 5 6);
            }
            i += COLS;
        }
        j += ROWS;
    }
}

/// One block of C = Aᵀ·B: `rows` ≤ 16·V rows by C columns, stored element by element.
///
/// # Safety
/// AVX-512F and FMA; `a` points at k rows of at least `rows` elements (stride `lda`), `b` at k
/// rows of at least C elements (stride `ldb`), `c` at `rows` rows of at least C elements
/// (stride `ldb`, C's row length n).
#[target_feature(enable = "avx512f,fma")]
#[inline]
unsafe fn tile_transposed<const C: usize, const V: usize>(
    k: usize,
    a: *const f32,
    lda: usize,
    b: *const f32,
    ldb: usize,
    c: *mut f32,
    rows: usize,
) {
    let masks = lane_masks::<V>(rows);
    let mut acc = [[_mm512_setzero_ps(); V]; C];
    for p in 0..k {
        // SAFETY: row p < k of A, lanes beyond `rows` masked; b[p·ldb + j] with j < C.
        unsafe {
            let row = a.add(p * lda);
            let av: [__m512; V] = std::array::from_fn(|v| _mm512_maskz_loadu_ps(masks[v], row.add(16 * v)));
            for (j, acc_j) in acc.iter_mut().enumerate() {
                let x = _mm512_set1_ps(*b.add(p * ldb + j));
                for (acc_jv, &av) in acc_j.iter_mut().zip(&av) {
                    *acc_jv = _mm512_fmadd_ps(av, x, *acc_jv);
                }
            }
        }
    }
    // Cᵀ's rows in registers become C's columns: through a buffer on the stack.
    let mut out = [[[0.0f32; 16]; V]; C];
    for (acc_j, out_j) in acc.iter().zip(&mut out) {
        for (&value, out_jv) in acc_j.iter().zip(out_j.iter_mut()) {
            // SAFETY: 16 elements of the buffer.
            unsafe { _mm512_storeu_ps(out_jv.as_mut_ptr(), value) };
        }
    }
    for i in 0..rows {
        for (j, out_j) in out.iter().enumerate() {
            // SAFETY: row i < rows of C, column j < C (the caller's contract).
            unsafe { *c.add(i * ldb + j) = out_j[i / 16][i % 16] };
        }
    }
}

/// `bt` (k×n) = `b`ᵀ for `b` n×k row-major: 16×16 blocks in registers, the edges element by element.
///
/// # Safety
/// AVX-512F; `b` holds n·k elements and `bt` at least k·n.
#[target_feature(enable = "avx512f")]
unsafe fn transpose(b: &[f32], n: usize, k: usize, bt: &mut [f32]) {
    let (n16, k16) = (n - n % 16, k - k % 16);
    for j in (0..n16).step_by(16) {
        for p in (0..k16).step_by(16) {
            // SAFETY: rows j..j+16 of b from column p, and rows p..p+16 of bt from column j, are
            // in bounds (j + 16 ≤ n, p + 16 ≤ k).
            unsafe { transpose_16(b.as_ptr().add(j * k + p), k, bt.as_mut_ptr().add(p * n + j), n) };
        }
    }
    for p in 0..k {
        let start = if p < k16 { n16 } else { 0 };
        for j in start..n {
            bt[p * n + j] = b[j * k + p];
        }
    }
}

/// Transpose one 16×16 block: row i of `src` (stride `ss`) becomes column i of `dst` (stride `ds`).
///
/// # Safety
/// AVX-512F; 16 rows of 16 elements at `src` and at `dst`.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn transpose_16(src: *const f32, ss: usize, dst: *mut f32, ds: usize) {
    // SAFETY: the caller's contract.
    let r: [__m512; 16] = std::array::from_fn(|i| unsafe { _mm512_loadu_ps(src.add(i * ss)) });
    // 32-bit interleaves of row pairs, then 64-bit interleaves of pair pairs: u[4i + q] holds,
    // in 128-bit lane l, element 4l + q of rows 4i..4i+4.
    let mut t = [_mm512_setzero_ps(); 16];
    for i in 0..8 {
        t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
        t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
    }
    let mut u = [_mm512_setzero_ps(); 16];
    for i in 0..4 {
        let pd = |x: __m512| _mm512_castps_pd(x);
        let (a0, a1, b0, b1) = (pd(t[4 * i]), pd(t[4 * i + 1]), pd(t[4 * i + 2]), pd(t[4 * i + 3]));
        u[4 * i] = _mm512_castpd_ps(_mm512_unpacklo_pd(a0, b0));
        u[4 * i + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(a0, b0));
        u[4 * i + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(a1, b1));
        u[4 * i + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(a1, b1));
    }
    // Then the 128-bit lanes: column 4l + q gathers lane l of u[q], u[4 + q], u[8 + q], u[12 + q].
    let mut v = [_mm512_setzero_ps(); 16];
    for q in 0..4 {
        let (a, b, c, d) = (u[q], u[4 + q], u[8 + q], u[12 + q]);
        let ab_even = _mm512_shuffle_f32x4::<0b10_00_10_00>(a, b);
        let ab_odd = _mm512_shuffle_f32x4::<0b11_01_11_01>(a, b);
        let cd_even = _mm512_shuffle_f32x4::<0b10_00_10_00>(c, d);
        let cd_odd = _mm512_shuffle_f32x4::<0b11_01_11_01>(c, d);
        v[q] = _mm512_shuffle_f32x4::<0b10_00_10_00>(ab_even, cd_even);
        v[8 + q] = _mm512_shuffle_f32x4::<0b11_01_11_01>(ab_even, cd_even);
        v[4 + q] = _mm512_shuffle_f32x4::<0b10_00_10_00>(ab_odd, cd_odd);
        v[12 + q] = _mm512_shuffle_f32x4::<0b11_01_11_01>(ab_odd, cd_odd);
    }
    for (i, &row) in v.iter().enumerate() {
        // SAFETY: the caller's contract.
        unsafe { _mm512_storeu_ps(dst.add(i * ds), row) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(len: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            })
            .collect()
    }

    /// The gemm crate's product.
    fn crate_product(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], b_trans: bool) -> Vec<f32> {
        let mut c = vec![f32::NAN; m * n];
        super::super::crate_gemm(m, n, k, a, false, b, b_trans, &mut c, false);
        c
    }

    #[test]
    fn gives_the_bits_of_the_gemm_crate_and_the_passes_after_it() {
        if !available() {
            eprintln!("skipped: this CPU has no AVX-512F with FMA");
            return;
        }
        // Main-job shapes, column and row edges, k at both ends of the admitted range.
        let shapes = [
            (256, 64, 64),
            (256, 64, 7),
            (256, 4, 64),
            (256, 256, 4),
            (256, 256, 128),
            (37, 85, 3),
            (300, 130, 150),
            (1030, 17, 512),
            (256, 256, 256),
            (256, 2, 256),
            (1, 64, 256),
            (1, 1000, 512),
            (1, 2, 3),
        ];
        let mut checked = 0;
        for (m, n, k) in shapes {
            for b_trans in [false, true] {
                if !usable(m, n, k, b_trans) {
                    continue;
                }
                let (a, b) = (values(m * k, 1), values(k * n, 2));
                // A bias, and a mask with zeros, NaN and both signs (the post-activation of a
                // ReLU or a tanh would not be negative or NaN, but the passes define them).
                let bias = values(n, 3);
                let mut h = values(m * n, 4);
                for (i, x) in h.iter_mut().enumerate() {
                    match i % 11 {
                        0 => *x = 0.0,
                        1 => *x = -0.0,
                        2 => *x = f32::NAN,
                        _ => {}
                    }
                }
                let plain = crate_product(m, n, k, &a, &b, b_trans);
                for epilogue in [
                    Epilogue::None,
                    Epilogue::Bias(&bias),
                    Epilogue::BiasRelu(&bias),
                    Epilogue::BiasTanh(&bias),
                    Epilogue::ReluMask(&h),
                    Epilogue::TanhMask(&h),
                ] {
                    let mut want = plain.clone();
                    epilogue.apply(&mut want);
                    let mut c = vec![f32::NAN; m * n];
                    // SAFETY: usable() held; the buffers have the sizes the contract asks.
                    unsafe { product(m, n, k, &a, &b, b_trans, &mut c, epilogue) };
                    let differ = c.iter().zip(&want).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
                    let name = format!("{epilogue:?}");
                    let name = name.split('(').next().unwrap_or_default();
                    assert_eq!(differ, 0, "{m}x{n}x{k} b_trans={b_trans} {name}: {differ} elements differ");
                    checked += 1;
                }
            }
        }
        assert!(checked >= 128, "only {checked} cases ran");
        assert!(!usable(1, 64, 256, true) && !usable(1, 1, 256, false) && !usable(1, 64, 2, false));
    }

    /// A weight gradient `Aᵀ·B` on the skinny kernel gives the crate's bits, on the main job's
    /// and Pendulum's first-layer shapes and on edges of m (not a multiple of 16 or of 64), of n
    /// (two columns, whole and partial tiles of six, up to the limit of 32) and of k.
    #[test]
    fn the_transposed_a_kernel_gives_the_bits_of_the_gemm_crate() {
        if !available() {
            eprintln!("skipped: this CPU has no AVX-512F with FMA");
            return;
        }
        let shapes = [
            (64, 7, 256),
            (64, 9, 256),
            (256, 4, 256),
            (256, 3, 256),
            (37, 11, 3),
            (130, 2, 17),
            (300, 12, 150),
            (1030, 5, 512),
            (85, 6, 64),
            (64, 24, 256),
            (256, 32, 256),
            (70, 31, 100),
        ];
        for (m, n, k) in shapes {
            assert!(usable_transposed_a(m, n, k), "{m}x{n}x{k} is not taken");
            let (a, b) = (values(k * m, 6), values(k * n, 7));
            let mut want = vec![f32::NAN; m * n];
            super::super::crate_gemm(m, n, k, &a, true, &b, false, &mut want, false);
            let mut c = vec![f32::NAN; m * n];
            // SAFETY: usable_transposed_a() held; the buffers have the sizes the contract asks.
            unsafe { product_transposed_a(m, n, k, &a, &b, &mut c) };
            let differ = c.iter().zip(&want).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
            assert_eq!(differ, 0, "{m}x{n}x{k}: {differ} of {} elements differ", m * n);
        }
        assert!(!usable_transposed_a(64, 33, 256) && !usable_transposed_a(8, 8, 8));
        assert!(!usable_transposed_a(1, 64, 256), "a single row goes to the row kernel");
    }

    #[test]
    fn transposes_every_element() {
        if !available() {
            eprintln!("skipped: this CPU has no AVX-512F with FMA");
            return;
        }
        for (n, k) in [(16, 16), (64, 64), (33, 47), (5, 80), (64, 7)] {
            let b = values(n * k, 5);
            let mut bt = vec![0.0; n * k];
            // SAFETY: AVX-512F checked; the sizes match.
            unsafe { transpose(&b, n, k, &mut bt) };
            for j in 0..n {
                for p in 0..k {
                    assert_eq!(bt[p * n + j], b[j * k + p], "{n}x{k} at ({j}, {p})");
                }
            }
        }
    }
}
