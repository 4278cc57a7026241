//! Two-lane parallelism for small networks, and flush-to-zero for the threads that train.
//!
//! Small-network updates gain little from splitting one GEMM across threads
//! (`../shared/reference/performance.md` §5.6: candle's default threading made a twin-Q update
//! *slower* on 2 cores). They gain a lot from running *independent networks* side by side: the
//! two Q networks of SAC, the two halves of the safety critic. [`Parallel::join`] runs two
//! closures on the two lanes of a small dedicated rayon pool; every network is touched by exactly
//! one lane, so results are bit-identical whatever the thread count.
//!
//! Denormals: Adam moments of dead ReLU units decay into the subnormal range, which makes
//! arithmetic on them ~80× slower (performance.md §5.2). The pool's threads run with
//! flush-to-zero and denormals-are-zero set; call [`flush_denormals`] on any other thread that
//! trains (the training loop does it for its own thread).

use crate::{Error, Result};

/// Set flush-to-zero (FTZ) and denormals-are-zero (DAZ) for the calling thread's SSE/AVX unit.
/// Subnormal results become 0 (relative effect below 1e-38). No effect on non-x86_64 targets.
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: reads and writes the calling thread's MXCSR register only; setting bits 15 (FTZ)
    // and 6 (DAZ) is always valid and changes no memory.
    unsafe {
        let mut csr: u32 = 0;
        core::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
        csr |= 0x8040;
        core::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, readonly));
    }
}

/// Whether flush-to-zero is on for the calling thread.
pub fn denormals_flushed() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: stores the calling thread's MXCSR into a local.
        unsafe { core::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack)) };
        csr & 0x8040 == 0x8040
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// A pool of one or two lanes on which independent networks update side by side.
pub struct Parallel {
    pool: Option<rayon::ThreadPool>,
    threads: usize,
}

impl std::fmt::Debug for Parallel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Parallel").field("threads", &self.threads).finish()
    }
}

impl Parallel {
    /// `threads` = 1 runs everything on the calling thread; 2 uses a dedicated two-thread pool
    /// with flush-to-zero set. More threads are accepted but only two lanes are used.
    pub fn new(threads: usize) -> Result<Self> {
        if threads == 0 {
            return Err(Error::InvalidConfig("threads is 0; it must be at least 1".into()));
        }
        let pool = if threads > 1 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads.min(2))
                .thread_name(|i| format!("tailsafe-lane-{i}"))
                .start_handler(|_| flush_denormals())
                .build()
                .map_err(|e| Error::InvalidConfig(format!("could not start {threads} training threads: {e}")))?;
            Some(pool)
        } else {
            None
        };
        Ok(Self { pool, threads })
    }

    /// The number of threads asked for.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Run `f` inside the pool, so that the [`Parallel::join`]s it makes are cheap. Wrap a whole
    /// update in one `install`.
    pub fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        match &self.pool {
            Some(pool) => pool.install(|| {
                flush_denormals();
                f()
            }),
            None => f(),
        }
    }

    /// Run `a` on lane 0 and `b` on lane 1, in parallel when the pool has two threads.
    pub fn join<RA: Send, RB: Send>(&self, a: impl FnOnce() -> RA + Send, b: impl FnOnce() -> RB + Send) -> (RA, RB) {
        let recording = super::gemm::recording();
        if recording {
            super::gemm::next_phase();
        }
        let out = match &self.pool {
            Some(_) => rayon::join(
                || {
                    super::gemm::set_lane(0);
                    a()
                },
                || {
                    super::gemm::set_lane(1);
                    b()
                },
            ),
            None => {
                super::gemm::set_lane(0);
                let ra = a();
                super::gemm::set_lane(1);
                let rb = b();
                (ra, rb)
            }
        };
        super::gemm::set_lane(0);
        if recording {
            super::gemm::next_phase();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flush_to_zero_turns_subnormal_products_into_zero() {
        let handle = std::thread::spawn(|| {
            use std::hint::black_box;
            // black_box on both sides keeps the products on their side of the MXCSR write
            // (LLVM may otherwise move pure float ops across the inline asm).
            let before = black_box(black_box(1e-30f32) * 1e-10); // subnormal without FTZ
            flush_denormals();
            let after = black_box(black_box(1e-30f32) * 1e-10);
            (before, after, denormals_flushed())
        });
        let (before, after, flushed) = handle.join().expect("thread");
        assert!(before > 0.0 && before.is_subnormal());
        assert_eq!(after, 0.0);
        assert!(flushed);
    }

    #[test]
    fn join_runs_both_lanes_and_zero_threads_is_an_error() {
        for threads in [1, 2] {
            let p = Parallel::new(threads).expect("pool");
            let (a, b) = p.install(|| p.join(|| 1 + 1, denormals_flushed));
            assert_eq!(a, 2);
            assert_eq!(b, threads == 2 || denormals_flushed());
        }
        let err = Parallel::new(0).expect_err("0 threads");
        assert!(err.to_string().contains("threads is 0"));
    }
}
