//! Row-major matrix products on candle's own GEMM engine (the `gemm` crate), called directly.
//!
//! candle-core's CPU `matmul` is this same kernel behind a tensor graph; calling it directly
//! over preallocated buffers removes the graph's per-op allocations, its gradient store (which
//! fills every gradient with zeros and then adds into it, huggingface/candle PR #3822) and its
//! bias gradients by a first-axis reduction; the GEMMs themselves are identical. Measured with
//! candle 0.11.1 on one core, a twin-Q update of two 4→256→256→1 MLPs at batch 256 took 7.5 ms
//! through candle's graph against 2.2 ms for its 14 GEMMs alone. Transposes are free: they are
//! strides.
//!
//! [`gemm_then`] is a layer's product followed by its element-wise pass ([`Epilogue`]: bias and
//! activation, or the activation's derivative). On AVX-512 CPUs it runs the shapes of an MLP
//! layer on a row-blocked kernel of the crate's own that applies the pass to each tile in
//! registers, with the gemm crate's bits; elsewhere it is the gemm crate and then the pass.
//! [`gemm()`] takes the same kernel for a product that overwrites C with A untransposed (or with
//! a single row), an outer product for k = 1, and a second kernel of the crate's for the weight
//! gradient of a layer with few inputs.
//!
//! A recorder can log every product (shape, transposes, lane and phase) so that a bench can
//! replay exactly the same GEMMs alone: the "GEMM-only" reference of an update. Its state (the
//! on/off switch, the phase counter, the log and each thread's lane) lives here; the scheduler
//! ([`crate::nn::Parallel`]) reports lanes and phases through `set_lane` and `next_phase`,
//! and a [`GemmReplay`] runs on any [`Lanes`], so this module does not depend on the scheduler.

use std::cell::Cell;
#[cfg(target_arch = "x86_64")]
mod rows;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Mutex, RwLock};

/// One recorded matrix product `C (m×n) = op(A) (m×k) · op(B) (k×n)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GemmCall {
    /// Rows of C.
    pub m: usize,
    /// Columns of C.
    pub n: usize,
    /// The contracted dimension.
    pub k: usize,
    /// A is stored k×m (transposed).
    pub a_trans: bool,
    /// B is stored n×k (transposed).
    pub b_trans: bool,
    /// C was accumulated into (C += A·B) rather than overwritten.
    pub accumulate: bool,
    /// The parallel lane (thread) that ran it.
    pub lane: usize,
    /// The parallel phase (incremented at every join) in which it ran.
    pub phase: usize,
    /// Addresses of the operands (A, B, C), so a replay can reproduce which products share a
    /// buffer (and so the update's cache behaviour), not just their shapes.
    pub buffers: [usize; 3],
    /// The product ran on one of the crate's own kernels ([`gemm()`] or [`gemm_then`]) rather than
    /// the `gemm` crate's: a replay runs it there too (without the pass that followed each block).
    pub row_blocked: bool,
}

impl GemmCall {
    /// Floating-point operations of the product (2·m·n·k).
    pub fn flops(&self) -> f64 {
        2.0 * (self.m * self.n * self.k) as f64
    }
}

static RECORDING: AtomicBool = AtomicBool::new(false);
static PHASE: AtomicUsize = AtomicUsize::new(0);
static RECORD: Mutex<Vec<GemmCall>> = Mutex::new(Vec::new());

thread_local! {
    static LANE: Cell<usize> = const { Cell::new(0) };
}

/// Start recording every product made by this module (process-wide), clearing the log.
pub fn start_recording() {
    if let Ok(mut log) = RECORD.lock() {
        log.clear();
    }
    PHASE.store(0, Ordering::SeqCst);
    RECORDING.store(true, Ordering::SeqCst);
}

/// Stop recording and return the log.
pub fn stop_recording() -> Vec<GemmCall> {
    RECORDING.store(false, Ordering::SeqCst);
    RECORD.lock().map(|mut log| std::mem::take(&mut *log)).unwrap_or_default()
}

/// Whether the recorder is on (process-wide).
pub(crate) fn recording() -> bool {
    RECORDING.load(Ordering::Relaxed)
}

/// Mark the start of a new parallel phase (called by the scheduler, [`crate::nn::Parallel::join`],
/// before and after each join).
pub(crate) fn next_phase() {
    PHASE.fetch_add(1, Ordering::Relaxed);
}

/// Set this thread's lane id for the recorder (called by the scheduler on each lane).
pub(crate) fn set_lane(lane: usize) {
    LANE.with(|l| l.set(lane));
}

/// C (m×n) = op(A)·op(B), or C += op(A)·op(B) when `accumulate`.
///
/// Where the CPU has AVX-512F and the shape allows, an overwriting product runs on the crate's
/// own kernels, with the same bits:
/// - A untransposed, or a single row of C (A is then a vector, the same memory either way): the
///   row-blocked kernel (see [`gemm_then`]);
/// - a k = 1 product: the outer product of two vectors;
/// - a weight gradient `dZᵀ·X` (A transposed, B not) of up to 32 columns, a layer with few
///   inputs: a kernel whose vectors run along C's rows.
///
/// Otherwise it runs on the `gemm` crate: wider weight gradients too, where the crate's packing
/// of A was as fast or faster.
///
/// # Shapes
/// `a` holds op(A) as m×k row-major, or k×m when `a_trans`; `b` holds op(B) as k×n, or n×k when
/// `b_trans`; `c` is m×n row-major. Lengths are checked (a mismatch is an internal bug and panics
/// before any unsafe access).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn gemm(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    a_trans: bool,
    b: &[f32],
    b_trans: bool,
    c: &mut [f32],
    accumulate: bool,
) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "gemm: buffer too small for {m}x{k} · {k}x{n}");
    #[cfg(target_arch = "x86_64")]
    if !accumulate && (!a_trans || m == 1) && rows::usable(m, n, k, b_trans) {
        record(m, n, k, [a, b, &*c], (a_trans, b_trans, accumulate), true);
        // SAFETY: `usable` held (the CPU has AVX-512F and FMA) and the lengths were checked.
        unsafe { rows::product(m, n, k, a, b, b_trans, c, Epilogue::None) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if !accumulate && k == 1 && outer_usable(m, n) {
        record(m, n, k, [a, b, &*c], (a_trans, b_trans, accumulate), true);
        outer_then(m, n, a, b, c, Epilogue::None);
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if !accumulate && a_trans && !b_trans && rows::usable_transposed_a(m, n, k) {
        record(m, n, k, [a, b, &*c], (a_trans, b_trans, accumulate), true);
        // SAFETY: `usable_transposed_a` held (the CPU has AVX-512F and FMA) and the lengths
        // were checked.
        unsafe { rows::product_transposed_a(m, n, k, a, b, c) };
        return;
    }
    crate_gemm(m, n, k, a, a_trans, b, b_trans, c, accumulate);
}

/// [`gemm`] on the `gemm` crate, whatever the CPU and shape.
#[allow(clippy::too_many_arguments)]
#[inline]
fn crate_gemm(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    a_trans: bool,
    b: &[f32],
    b_trans: bool,
    c: &mut [f32],
    accumulate: bool,
) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "gemm: buffer too small for {m}x{k} · {k}x{n}");
    record(m, n, k, [a, b, &*c], (a_trans, b_trans, accumulate), false);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(0.0);
        }
        return;
    }
    // Strides (column stride, row stride) of each operand as a row-major view.
    let (a_cs, a_rs) = if a_trans { (m as isize, 1) } else { (1, k as isize) };
    let (b_cs, b_rs) = if b_trans { (k as isize, 1) } else { (1, n as isize) };
    // SAFETY: the lengths were checked above; the strides address exactly the m×k, k×n and m×n
    // row-major (or transposed) blocks at the start of each slice; `c` does not alias `a` or `b`
    // (it is borrowed mutably).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            1.0f32,
            1.0f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Log the product of `m`, `n`, `k` on `operands` (A, B, C) with `(a_trans, b_trans,
/// accumulate)`, with this thread's lane and the current phase, when the recorder is on.
fn record(m: usize, n: usize, k: usize, operands: [&[f32]; 3], flags: (bool, bool, bool), row_blocked: bool) {
    if recording() {
        let (a_trans, b_trans, accumulate) = flags;
        let call = GemmCall {
            m,
            n,
            k,
            a_trans,
            b_trans,
            accumulate,
            lane: LANE.with(|l| l.get()),
            phase: PHASE.load(Ordering::Relaxed),
            buffers: operands.map(|x| x.as_ptr() as usize),
            row_blocked,
        };
        if let Ok(mut log) = RECORD.lock() {
            log.push(call);
        }
    }
}

/// The element-wise pass that follows a layer's product C (m×n), element by element.
#[derive(Clone, Copy, Debug)]
pub enum Epilogue<'a> {
    /// Nothing: C as computed.
    None,
    /// `c[i][j] += bias[j]` (a linear layer).
    Bias(&'a [f32]),
    /// `c[i][j] = max(0, c[i][j] + bias[j])`.
    BiasRelu(&'a [f32]),
    /// `c[i][j] = tanh(c[i][j] + bias[j])`.
    BiasTanh(&'a [f32]),
    /// `c[i][j] = if h[i][j] > 0 { c[i][j] } else { 0 }`: the ReLU's derivative through its
    /// output `h` (m×n).
    ReluMask(&'a [f32]),
    /// `c[i][j] *= 1 − h[i][j]²`: the tanh's derivative through its output `h` (m×n).
    TanhMask(&'a [f32]),
}

impl Epilogue<'_> {
    /// Apply the pass to all of `c` (m×n with n the bias's length, or the first `c.len()`
    /// elements of the mask), with the [`kernels`](super::kernels) passes.
    pub fn apply(self, c: &mut [f32]) {
        use super::{Activation, kernels};
        match self {
            Epilogue::None => {}
            Epilogue::Bias(bias) => kernels::bias_activation(c, bias, None),
            Epilogue::BiasRelu(bias) => kernels::bias_activation(c, bias, Some(Activation::Relu)),
            Epilogue::BiasTanh(bias) => kernels::bias_activation(c, bias, Some(Activation::Tanh)),
            Epilogue::ReluMask(h) => kernels::relu_mask(c, h),
            Epilogue::TanhMask(h) => kernels::tanh_mask(c, h),
        }
    }

    /// The same pass for rows `start..end` of an m×n C: a mask sliced to those rows (a bias,
    /// or nothing, as it is).
    #[cfg(target_arch = "x86_64")]
    fn rows(self, start: usize, end: usize, n: usize) -> Self {
        match self {
            Epilogue::ReluMask(h) => Epilogue::ReluMask(&h[start * n..end * n]),
            Epilogue::TanhMask(h) => Epilogue::TanhMask(&h[start * n..end * n]),
            other => other,
        }
    }

    /// The bias or mask the pass reads (empty for [`Epilogue::None`]).
    fn slice(&self) -> &[f32] {
        match self {
            Epilogue::None => &[],
            Epilogue::Bias(s)
            | Epilogue::BiasRelu(s)
            | Epilogue::BiasTanh(s)
            | Epilogue::ReluMask(s)
            | Epilogue::TanhMask(s) => s,
        }
    }

    /// Whether the slice fits an m×n product: a bias of exactly n elements, a mask of m·n or more.
    fn fits(&self, m: usize, n: usize) -> bool {
        match self {
            Epilogue::None => true,
            Epilogue::Bias(s) | Epilogue::BiasRelu(s) | Epilogue::BiasTanh(s) => s.len() == n,
            Epilogue::ReluMask(s) | Epilogue::TanhMask(s) => s.len() >= m * n,
        }
    }
}

/// C (m×n) = A·op(B), then `epilogue` on C: a layer's product and its element-wise pass.
///
/// Where the CPU has AVX-512F and the shape allows, the product runs on the crate's row-blocked
/// kernel, which applies the bias, the ReLU and the ReLU mask to each tile in registers before
/// storing it (and the tanh passes to each block of six rows right after); a k = 1 product (a
/// one-output layer's backward pass) runs as an outer product, passed block by block.
/// Otherwise the `gemm` crate computes C and [`Epilogue::apply`] runs over it. Both compute
/// every element by the same operations, so the result is the same bits either way (tested).
///
/// # Shapes
/// `a` holds A as m×k row-major; `b` holds op(B) as k×n, or n×k when `b_trans`; `c` is m×n
/// row-major; a bias has n elements (exactly) and a mask m·n. Lengths are checked (a mismatch is
/// an internal bug and panics before any unsafe access).
#[allow(clippy::too_many_arguments)]
pub fn gemm_then(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], b_trans: bool, c: &mut [f32], epilogue: Epilogue) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "gemm: buffer too small for {m}x{k} · {k}x{n}");
    assert!(
        epilogue.fits(m, n),
        "gemm_then: the epilogue's slice has {} elements for a {m}x{n} product",
        epilogue.slice().len()
    );
    #[cfg(target_arch = "x86_64")]
    if k == 1 && outer_usable(m, n) {
        record(m, n, k, [a, b, &*c], (false, b_trans, false), true);
        outer_then(m, n, a, b, c, epilogue);
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if rows::usable(m, n, k, b_trans) {
        record(m, n, k, [a, b, &*c], (false, b_trans, false), true);
        // SAFETY: `usable` held (the CPU has AVX-512F and FMA) and the lengths were checked.
        unsafe { rows::product(m, n, k, a, b, b_trans, c, epilogue) };
        return;
    }
    crate_gemm(m, n, k, a, false, b, b_trans, c, false);
    epilogue.apply(&mut c[..m * n]);
}

/// Rows of C per block of [`outer_then`]: 16 rows of a 64-wide layer are 4 KiB, still in L1
/// when the pass runs over them.
#[cfg(target_arch = "x86_64")]
const OUTER_ROWS: usize = 16;

/// Whether [`outer_then`] takes an m×n product with k = 1: on AVX-512 CPUs, where its bits were
/// checked against the crate, and on the crate's main path (two rows and columns or more, and
/// over 256 outputs; at 3×5 with B transposed the crate's signs of zero differ).
#[cfg(target_arch = "x86_64")]
fn outer_usable(m: usize, n: usize) -> bool {
    m >= 2 && n >= 2 && m * n > 256 && rows::available()
}

/// C (m×n) = a·bᵀ, the product of a k = 1 contraction (whatever the transposes: a and b are
/// vectors either way), then `epilogue` on each block of rows while it is in cache: the
/// backward pass of a critic's one-output layer, `dq·w` and its ReLU mask. Each element is the
/// plain product `a[i]·b[j]`, which is what the `gemm` crate computes for k = 1 on AVX-512 CPUs
/// (checked bit for bit, signed zeros included, for every transpose, in this module's tests).
/// At 256×64 with the ReLU mask: 1.6 µs, where the crate took 1.5 µs and the mask's pass 0.6.
#[cfg(target_arch = "x86_64")]
fn outer_then(m: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32], epilogue: Epilogue) {
    let (a, b) = (&a[..m], &b[..n]);
    for (block, (rows, a_block)) in c[..m * n].chunks_mut(OUTER_ROWS * n).zip(a.chunks(OUTER_ROWS)).enumerate() {
        for (row, &x) in rows.chunks_exact_mut(n).zip(a_block) {
            for (c, &y) in row.iter_mut().zip(b) {
                *c = x * y;
            }
        }
        let first = block * OUTER_ROWS;
        epilogue.rows(first, first + a_block.len(), n).apply(rows);
    }
}

/// Two lanes on which a [`GemmReplay`] runs its phases, as the update ran them: implemented by
/// [`crate::nn::Parallel`]. A trait so that the recorder does not depend on the scheduler that
/// feeds it lanes and phases.
pub trait Lanes: Sync {
    /// Run `f` inside the lanes' pool (the joins it makes are then cheap).
    fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R;
    /// Run `a` on lane 0 and `b` on lane 1, in parallel when there are two threads.
    fn join<RA: Send, RB: Send>(&self, a: impl FnOnce() -> RA + Send, b: impl FnOnce() -> RB + Send) -> (RA, RB);
}

/// A recorded product and the indices of its A, B and C buffers in a replay.
type BufferedCall = (GemmCall, [usize; 3]);

/// Replay recorded products alone: the "GEMM-only" time of an update.
///
/// Each product runs with its recorded shape and transposes, on buffers that reproduce the
/// update's sharing (two products that read the same matrix in the update read the same buffer
/// here), so the replay has the update's cache footprint and only the non-GEMM work is missing.
/// Phases run in order; within a phase, lane 0 and lane 1 run in parallel on the
/// given [`Lanes`] (a [`crate::nn::Parallel`]), as they did in the update.
pub struct GemmReplay {
    /// Per phase, per lane: (call, index of its A, B and C buffers).
    phases: Vec<[Vec<BufferedCall>; 2]>,
    buffers: Vec<RwLock<Vec<f32>>>,
}

impl GemmReplay {
    /// Prepare a replay of `calls` (from [`stop_recording`]).
    pub fn new(calls: &[GemmCall]) -> Self {
        use std::collections::BTreeMap;
        // Distinct operand addresses → buffer index and the largest extent used.
        let mut index_of: BTreeMap<usize, usize> = BTreeMap::new();
        let mut sizes: Vec<usize> = Vec::new();
        let mut phase_index: BTreeMap<usize, usize> = BTreeMap::new();
        let mut phases: Vec<[Vec<BufferedCall>; 2]> = Vec::new();
        for call in calls {
            let extents = [call.m * call.k, call.k * call.n, call.m * call.n];
            let mut ids = [0; 3];
            for (slot, (&addr, &len)) in call.buffers.iter().zip(&extents).enumerate() {
                let next = index_of.len();
                let id = *index_of.entry(addr).or_insert(next);
                if id == sizes.len() {
                    sizes.push(0);
                }
                sizes[id] = sizes[id].max(len);
                ids[slot] = id;
            }
            let next = phase_index.len();
            let p = *phase_index.entry(call.phase).or_insert(next);
            if p == phases.len() {
                phases.push([Vec::new(), Vec::new()]);
            }
            phases[p][call.lane.min(1)].push((*call, ids));
        }
        // Ordinary non-zero contents (no denormal or NaN paths in the kernels).
        let buffers = sizes
            .iter()
            .map(|&len| RwLock::new((0..len).map(|i| 0.1 * (((i * 7919) % 1000) as f32 / 1000.0 - 0.5)).collect()))
            .collect();
        Self { phases, buffers }
    }

    /// Total floating-point operations of one replay.
    pub fn flops(&self) -> f64 {
        self.phases.iter().flat_map(|p| p.iter().flatten()).map(|(c, _)| c.flops()).sum()
    }

    /// Number of products in one replay.
    pub fn len(&self) -> usize {
        self.phases.iter().map(|p| p[0].len() + p[1].len()).sum()
    }

    /// Whether there is nothing to replay.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Run every recorded product once.
    pub fn run(&mut self, parallel: &impl Lanes) {
        let (buffers, phases) = (&self.buffers, &self.phases);
        parallel.install(|| {
            for [lane0, lane1] in phases {
                if lane1.is_empty() {
                    run_calls(lane0, buffers);
                } else {
                    parallel.join(|| run_calls(lane0, buffers), || run_calls(lane1, buffers));
                }
            }
        });
    }
}

/// Run products on the shared buffer table: read locks on A and B, a write lock on C (the update
/// had the two lanes of a phase write disjoint buffers, so the locks never wait).
fn run_calls(calls: &[BufferedCall], buffers: &[RwLock<Vec<f32>>]) {
    for (g, [a, b, c]) in calls {
        if c == a || c == b {
            continue; // never happens: a product does not write what it reads
        }
        let (Ok(a), Ok(b), Ok(mut c)) = (buffers[*a].read(), buffers[*b].read(), buffers[*c].write()) else {
            continue;
        };
        if g.row_blocked {
            gemm(g.m, g.n, g.k, &a, g.a_trans, &b, g.b_trans, &mut c, false);
        } else {
            crate_gemm(g.m, g.n, g.k, &a, g.a_trans, &b, g.b_trans, &mut c, g.accumulate);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, n: usize, k: usize, a: &[f32], at: bool, b: &[f32], bt: bool) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut s = 0.0;
                for p in 0..k {
                    let x = if at { a[p * m + i] } else { a[i * k + p] };
                    let y = if bt { b[j * k + p] } else { b[p * n + j] };
                    s += x * y;
                }
                c[i * n + j] = s;
            }
        }
        c
    }

    #[test]
    fn all_transpose_combinations_match_a_naive_product() {
        for (m, n, k) in [(5, 3, 4), (37, 2, 19), (9, 33, 3), (20, 24, 30), (1, 12, 17)] {
            check_shape(m, n, k);
        }
    }

    /// `gemm_then` against the `gemm` crate's product followed by the pass, bit for bit.
    #[test]
    fn gemm_then_is_the_product_then_the_pass_on_every_shape() {
        // Shapes the row-blocked kernel takes (where the CPU has AVX-512F) and shapes it leaves
        // to the gemm crate: k ≤ 2, one column, few outputs.
        for (m, n, k) in [
            (256, 64, 64),
            (256, 64, 2),
            (256, 1, 64),
            (8, 8, 8),
            (64, 64, 64),
            (256, 4, 7),
            (256, 64, 1),
            (19, 300, 1),
        ] {
            let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.61).cos()).collect();
            let bias: Vec<f32> = (0..n).map(|j| (j as f32 * 0.11).sin()).collect();
            let h: Vec<f32> = (0..m * n).map(|i| (i as f32 * 0.23).sin()).collect();
            for b_trans in [false, true] {
                for epilogue in [Epilogue::BiasRelu(&bias), Epilogue::ReluMask(&h), Epilogue::BiasTanh(&bias)] {
                    let mut want = vec![0.0; m * n];
                    crate_gemm(m, n, k, &a, false, &b, b_trans, &mut want, false);
                    epilogue.apply(&mut want);
                    let mut c = vec![f32::NAN; m * n];
                    gemm_then(m, n, k, &a, &b, b_trans, &mut c, epilogue);
                    assert!(
                        c.iter().zip(&want).all(|(x, y)| x.to_bits() == y.to_bits()),
                        "{m}x{n}x{k} b_trans={b_trans}"
                    );
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "the epilogue's slice has 3 elements for a 4x5 product")]
    fn a_bias_of_the_wrong_length_is_refused() {
        let mut c = vec![0.0; 20];
        gemm_then(4, 5, 3, &[0.0; 12], &[0.0; 15], false, &mut c, Epilogue::Bias(&[0.0; 3]));
    }

    /// A product with k = 1, whatever its transposes, gives the crate's bits: the plain product
    /// of the two vectors, negative zeros included. 3×5 and 1×300 stay on the crate.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn a_k_of_one_gives_the_bits_of_the_gemm_crate() {
        if !rows::available() {
            eprintln!("skipped: this CPU has no AVX-512F with FMA");
            return;
        }
        assert!(!outer_usable(3, 5) && !outer_usable(1, 300));
        for (m, n) in [(256, 64), (1000, 7), (17, 300), (256, 2)] {
            assert!(outer_usable(m, n), "{m}x{n}x1 is not taken");
            let signed = |i: usize, x: f32| match i % 7 {
                0 => 0.0,
                1 => -0.0,
                _ => x,
            };
            let a: Vec<f32> = (0..m).map(|i| signed(i, (i as f32 * 0.37).sin())).collect();
            let b: Vec<f32> = (0..n).map(|j| signed(j + 3, (j as f32 * 0.61).cos())).collect();
            for (at, bt) in [(false, false), (true, false), (false, true), (true, true)] {
                let mut want = vec![f32::NAN; m * n];
                crate_gemm(m, n, 1, &a, at, &b, bt, &mut want, false);
                let mut c = vec![f32::NAN; m * n];
                gemm(m, n, 1, &a, at, &b, bt, &mut c, false);
                let differ = c.iter().zip(&want).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
                assert_eq!(differ, 0, "{m}x{n}x1 at={at} bt={bt}: {differ} elements differ");
            }
        }
    }

    /// A single row of C (a critic's output-layer weight gradient `dqᵀ·H`) gives the crate's
    /// bits with A stored either way: it runs on the row-blocked kernel where the CPU has AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn a_single_row_of_c_gives_the_bits_of_the_gemm_crate_with_a_either_way() {
        if !rows::available() {
            eprintln!("skipped: this CPU has no AVX-512F with FMA");
            return;
        }
        for (n, k) in [(64, 256), (256, 256), (2, 3), (1000, 512), (17, 100)] {
            assert!(rows::usable(1, n, k, false), "1x{n}x{k} is not taken");
            let a: Vec<f32> = (0..k).map(|p| (p as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.61).cos()).collect();
            for a_trans in [false, true] {
                let mut want = vec![f32::NAN; n];
                crate_gemm(1, n, k, &a, a_trans, &b, false, &mut want, false);
                let mut c = vec![f32::NAN; n];
                gemm(1, n, k, &a, a_trans, &b, false, &mut c, false);
                let differ = c.iter().zip(&want).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
                assert_eq!(differ, 0, "1x{n}x{k} a_trans={a_trans}: {differ} of {n} elements differ");
            }
        }
    }

    fn check_shape(m: usize, n: usize, k: usize) {
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.61).cos()).collect();
        for at in [false, true] {
            for bt in [false, true] {
                let mut c = vec![1.0; m * n];
                gemm(m, n, k, &a, at, &b, bt, &mut c, false);
                let want = naive(m, n, k, &a, at, &b, bt);
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - y).abs() < 1e-4, "{m}x{n}x{k} at={at} bt={bt}: {x} vs {y}");
                }
                // accumulate adds onto C
                gemm(m, n, k, &a, at, &b, bt, &mut c, true);
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - 2.0 * y).abs() < 2e-4, "{m}x{n}x{k} at={at} bt={bt} accumulate");
                }
            }
        }
    }
}
