//! Two-lane parallelism for small networks, and flush-to-zero for the threads that train.
//!
//! Small-network updates gain little from splitting one GEMM across threads: measured on a
//! 2-core machine with candle 0.11.1, candle's default two-thread setup made a twin-Q update
//! (two 4→256→256→1 MLPs, batch 256) *slower*, 10.6 ms against 7.5 ms on one thread, its
//! spinning element-wise worker pool fighting gemm's rayon threads for the cores. They gain a
//! lot from running *independent networks* side by side: the two Q networks of SAC, the two
//! halves of the safety critic. [`Parallel::join`] runs two closures on two lanes, the calling
//! thread and one worker thread; every network is touched by exactly one lane, so results are
//! bit-identical whatever the thread count.
//!
//! Denormals: Adam moments of dead ReLU units decay into the subnormal range, which makes
//! arithmetic on them ~80× slower (measured: a plain Adam loop over 134k parameters took 66 µs
//! on ordinary values and 5.1 ms with g² ≈ 1e-40). With two threads, the worker runs with
//! flush-to-zero and denormals-are-zero set, and [`Parallel::install`] sets them on the calling
//! thread while an update runs; call [`flush_denormals`] on any other thread that trains (the
//! training loop does it for its own thread).
//!
//! [`Parallel::join`] also tells the GEMM recorder of [`super::gemm`] which lane and phase each
//! product runs in. The dependency goes one way only: the recorder keeps its own state, and
//! [`super::gemm::GemmReplay`] replays on any [`super::gemm::Lanes`], which [`Parallel`]
//! implements.

use super::gemm::{self as recorder, Lanes};
use crate::{Error, Result};

/// The flush-to-zero (bit 15) and denormals-are-zero (bit 6) bits of MXCSR.
const FTZ_DAZ: u32 = 0x8040;

/// The calling thread's MXCSR.
#[cfg(target_arch = "x86_64")]
fn mxcsr() -> u32 {
    let mut csr: u32 = 0;
    // SAFETY: stores the calling thread's MXCSR into a local.
    unsafe { core::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack)) };
    csr
}

/// Set the calling thread's FTZ and DAZ bits to those of `bits` (other bits of `bits` are
/// ignored) and return their previous value. No effect, and 0, on non-x86_64 targets.
fn swap_flush_bits(bits: u32) -> u32 {
    #[cfg(target_arch = "x86_64")]
    {
        let csr = mxcsr();
        let new = (csr & !FTZ_DAZ) | (bits & FTZ_DAZ);
        // SAFETY: writes the calling thread's MXCSR only, with the value just read and at most
        // bits 15 and 6 changed, which is always valid and changes no memory.
        unsafe { core::arch::asm!("ldmxcsr [{}]", in(reg) &new, options(nostack, readonly)) };
        csr & FTZ_DAZ
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = bits;
        0
    }
}

/// Set flush-to-zero (FTZ) and denormals-are-zero (DAZ) for the calling thread's SSE/AVX unit.
/// Subnormal results become 0 (relative effect below 1e-38). No effect on non-x86_64 targets.
pub fn flush_denormals() {
    swap_flush_bits(FTZ_DAZ);
}

/// Whether flush-to-zero is on for the calling thread.
pub fn denormals_flushed() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        mxcsr() & FTZ_DAZ == FTZ_DAZ
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// One or two lanes on which independent networks update side by side.
///
/// With two threads, lane 0 is the calling thread and lane 1 a dedicated worker thread that the
/// lanes own. A [`Parallel::join`] hands the worker its closure through one atomic slot and runs
/// the other closure itself; the worker spins for a while after each job before it parks, so
/// the next join of the same update finds it awake. If the worker has not started its closure
/// when the caller's is done (it was parked, or its core was busy), the caller takes it back and
/// runs it, as a work-stealing join does, so a join never waits for a thread that is not running.
///
/// A rayon pool, which this replaces, puts an idle worker to sleep after 33 `sched_yield`s
/// (rayon-core 1.13, `sleep/mod.rs`), and an update's serial steps between its joins (the actor's
/// sampling, the losses) are longer than that: a join then paid a futex wake-up, and the
/// `install` of each update two more. In a `perf` profile of the 2-thread SAC update at the main
/// job's shapes, the scheduler, the yields and the futex waits and wake-ups took about a quarter
/// of the samples.
pub struct Parallel {
    worker: Option<Worker>,
    threads: usize,
}

impl std::fmt::Debug for Parallel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Parallel").field("threads", &self.threads).finish()
    }
}

impl Parallel {
    /// `threads` = 1 runs everything on the calling thread; 2 adds one worker thread, with
    /// flush-to-zero set, for lane 1. More threads are accepted but only two lanes are used.
    pub fn new(threads: usize) -> Result<Self> {
        if threads == 0 {
            return Err(Error::InvalidConfig("threads is 0; it must be at least 1".into()));
        }
        let worker = if threads > 1 {
            Some(
                Worker::start()
                    .map_err(|e| Error::InvalidConfig(format!("could not start {threads} training threads: {e}")))?,
            )
        } else {
            None
        };
        Ok(Self { worker, threads })
    }

    /// The number of threads asked for.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Run `f` with the lanes' floating-point settings: with two threads, flush-to-zero and
    /// denormals-are-zero on the calling thread (lane 0) while `f` runs, restored after it. Wrap a
    /// whole update in one `install`; with one thread it only calls `f`.
    pub fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        match &self.worker {
            Some(_) => {
                let _flush = FlushWhile::start();
                f()
            }
            None => f(),
        }
    }

    /// Run `a` on lane 0 and `b` on lane 1, in parallel when there are two threads.
    ///
    /// A join made while the worker is busy (a join inside one of the closures, or one from
    /// another thread that shares these lanes) runs both closures on the calling thread, `a`
    /// first, as one thread does. A panic in either closure resumes on the caller once both have
    /// finished.
    pub fn join<RA: Send, RB: Send>(&self, a: impl FnOnce() -> RA + Send, b: impl FnOnce() -> RB + Send) -> (RA, RB) {
        let recording = recorder::recording();
        if recording {
            recorder::next_phase();
        }
        let out = match self.worker.as_ref().filter(|w| w.claim()) {
            Some(worker) => worker.join(a, b),
            None => {
                recorder::set_lane(0);
                let ra = a();
                recorder::set_lane(1);
                let rb = b();
                (ra, rb)
            }
        };
        recorder::set_lane(0);
        if recording {
            recorder::next_phase();
        }
        out
    }
}

/// Flush-to-zero on the calling thread until dropped, then the thread's previous FTZ and DAZ bits.
struct FlushWhile {
    saved: u32,
}

impl FlushWhile {
    fn start() -> Self {
        Self { saved: swap_flush_bits(FTZ_DAZ) }
    }
}

impl Drop for FlushWhile {
    fn drop(&mut self) {
        swap_flush_bits(self.saved);
    }
}

/// How a waiting thread holds its core: it spins (the `pause` instruction) for `SPIN`, then
/// yields the core between checks until `SPIN + YIELD`, then goes idle (the worker parks; a
/// caller keeps yielding). Spinning spans the serial steps between the joins of one update (tens
/// of microseconds at the main job's shapes); yielding lets a thread that shares the core run,
/// should the machine have fewer cores than lanes; and a worker that is not needed gives its core
/// back within a fraction of a millisecond, far below a scheduler tick.
const SPIN: std::time::Duration = std::time::Duration::from_micros(50);
/// See [`SPIN`].
const YIELD: std::time::Duration = std::time::Duration::from_micros(150);

/// Wait until `ready` returns a value: spin, then yield, then call `idle` between checks (see
/// [`SPIN`]).
fn wait_for<T>(ready: impl Fn() -> Option<T>, idle: impl Fn()) -> T {
    let start = std::time::Instant::now();
    let (mut checks, mut waited) = (0u32, std::time::Duration::ZERO);
    loop {
        if let Some(value) = ready() {
            return value;
        }
        checks = checks.wrapping_add(1);
        if waited < SPIN {
            // The clock is read every 64 checks while spinning.
            if checks % 64 == 0 {
                waited = start.elapsed();
            }
            std::hint::spin_loop();
        } else {
            waited = start.elapsed();
            if waited < SPIN + YIELD {
                std::thread::yield_now();
            } else {
                idle();
            }
        }
    }
}

/// The slot's states.
const IDLE: u8 = 0;
const POSTED: u8 = 1;
const RUNNING: u8 = 2;
const DONE: u8 = 3;
const EXIT: u8 = 4;

/// A type-erased job: the function that runs the closure behind the pointer.
#[derive(Clone, Copy)]
struct Job {
    run: unsafe fn(*mut ()),
    data: *mut (),
}

/// What the caller and the worker share: the slot's state, the job, and who holds the worker.
struct Slot {
    state: std::sync::atomic::AtomicU8,
    busy: std::sync::atomic::AtomicBool,
    job: std::cell::UnsafeCell<Option<Job>>,
}

impl Slot {
    /// No job, and no join holding the worker.
    fn idle() -> Self {
        use std::sync::atomic::{AtomicBool, AtomicU8};
        Self { state: AtomicU8::new(IDLE), busy: AtomicBool::new(false), job: std::cell::UnsafeCell::new(None) }
    }
}

// SAFETY: `job` is written only by the caller that holds `busy` while the state is IDLE, and read
// only by the worker after it has moved the state from POSTED to RUNNING (Release/Acquire on
// `state`); the pointer in it is used only before the worker stores DONE, while the caller waits
// for that store. A caller that takes the job back (POSTED to IDLE) runs it itself, and the
// worker then never reads it.
unsafe impl Sync for Slot {}
// SAFETY: as above; the raw pointer is only dereferenced under that protocol.
unsafe impl Send for Slot {}

/// Lane 1's thread.
struct Worker {
    slot: std::sync::Arc<Slot>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// A closure and its result, on the caller's stack while the worker runs it.
struct Pending<F, R> {
    f: Option<F>,
    out: Option<std::thread::Result<R>>,
}

/// Run the closure of a [`Pending`] and store its result (or its panic).
///
/// # Safety
/// `data` points to a live `Pending<F, R>` that nothing else touches until this returns.
unsafe fn run_pending<F: FnOnce() -> R, R>(data: *mut ()) {
    // SAFETY: the caller's contract.
    let pending = unsafe { &mut *data.cast::<Pending<F, R>>() };
    if let Some(f) = pending.f.take() {
        pending.out = Some(std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)));
    }
}

impl Worker {
    fn start() -> std::io::Result<Self> {
        let slot = std::sync::Arc::new(Slot::idle());
        let shared = std::sync::Arc::clone(&slot);
        let thread = std::thread::Builder::new().name("tailsafe-lane-1".into()).spawn(move || serve(&shared))?;
        Ok(Self { slot, thread: Some(thread) })
    }

    /// Take the worker for one join; false if another join holds it.
    fn claim(&self) -> bool {
        use std::sync::atomic::Ordering;
        self.slot.busy.compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed).is_ok()
    }

    /// Run `b` on the worker and `a` here; the worker must have been claimed.
    fn join<RA, RB: Send, B: FnOnce() -> RB + Send>(&self, a: impl FnOnce() -> RA, b: B) -> (RA, RB) {
        use std::sync::atomic::Ordering;
        let mut pending = Pending { f: Some(b), out: None };
        let job = Job { run: run_pending::<B, RB>, data: (&raw mut pending).cast() };
        // SAFETY: this caller holds `busy` and the state is IDLE, so the worker does not read the
        // slot until the POSTED store below.
        unsafe { *self.slot.job.get() = Some(job) };
        self.slot.state.store(POSTED, Ordering::Release);
        if let Some(thread) = &self.thread {
            thread.thread().unpark();
        }
        recorder::set_lane(0);
        let ra = std::panic::catch_unwind(std::panic::AssertUnwindSafe(a));
        // A worker that has not started `b` (parked, or its core taken by another thread) loses
        // it to this thread, as a work-stealing join would: the join never waits for a thread
        // that is not running.
        let taken_back = self.slot.state.compare_exchange(POSTED, IDLE, Ordering::Acquire, Ordering::Acquire).is_ok();
        if taken_back {
            // Unless `a` panicked: then `b` is dropped unrun, and the panic resumes below.
            if ra.is_ok() {
                recorder::set_lane(1);
                // SAFETY: `pending` is this frame's, of the type `job.run` expects, and the
                // worker no longer reads the job.
                unsafe { (job.run)(job.data) };
            }
        } else {
            // Wait for the worker before anything leaves this frame: `pending` lives here.
            wait_for(|| (self.slot.state.load(Ordering::Acquire) == DONE).then_some(()), std::thread::yield_now);
            self.slot.state.store(IDLE, Ordering::Relaxed);
        }
        self.slot.busy.store(false, Ordering::Release);
        let rb = pending.out.take();
        match (ra, rb) {
            (Ok(ra), Some(Ok(rb))) => (ra, rb),
            (Err(panic), _) | (_, Some(Err(panic))) => std::panic::resume_unwind(panic),
            // Lane 1 stores a result before DONE, and a job taken back runs unless `a` panicked.
            (Ok(_), None) => std::panic::resume_unwind(Box::new("lane 1 finished without a result")),
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        use std::sync::atomic::Ordering;
        // No join is in flight: joins borrow the lanes.
        self.slot.state.store(EXIT, Ordering::Release);
        if let Some(thread) = self.thread.take() {
            thread.thread().unpark();
            let _ = thread.join();
        }
    }
}

/// The worker's loop: wait for a job (see [`SPIN`]; parked once idle), run it on lane 1, store
/// DONE; return on EXIT. A job its caller took back before the worker started it is skipped.
fn serve(slot: &Slot) {
    use std::sync::atomic::Ordering;
    flush_denormals();
    loop {
        let posted = |state: u8| (state == POSTED || state == EXIT).then_some(state);
        // Parked, it is woken by the unpark that follows every POSTED and EXIT store (a token
        // left by an earlier unpark returns at once; the loop checks again either way).
        let state = wait_for(|| posted(slot.state.load(Ordering::Acquire)), std::thread::park);
        if state == EXIT {
            return;
        }
        if slot.state.compare_exchange(POSTED, RUNNING, Ordering::Acquire, Ordering::Relaxed).is_err() {
            continue; // taken back by the caller
        }
        // SAFETY: POSTED was stored (Release) after the job, and this thread now holds it
        // (RUNNING); the caller waits for DONE before it touches the slot or the job's data.
        if let Some(job) = unsafe { *slot.job.get() } {
            recorder::set_lane(1);
            // SAFETY: `job.data` is the caller's live `Pending` of the type `job.run` expects.
            unsafe { (job.run)(job.data) };
        }
        slot.state.store(DONE, Ordering::Release);
    }
}

impl Lanes for Parallel {
    fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        Parallel::install(self, f)
    }

    fn join<RA: Send, RB: Send>(&self, a: impl FnOnce() -> RA + Send, b: impl FnOnce() -> RB + Send) -> (RA, RB) {
        Parallel::join(self, a, b)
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

    /// Clear flush-to-zero and denormals-are-zero on the calling thread (the opposite of
    /// [`flush_denormals`]), so that a test thread starts from the hardware default.
    fn keep_denormals() {
        swap_flush_bits(0);
    }

    /// What a lane saw: the thread's name, whether flush-to-zero was on, whether 1e-30·1e-10
    /// came out subnormal, and the lane's product.
    type LaneView = (Option<String>, bool, bool, f32);

    /// On a fresh thread with denormals kept, join two lanes that each run a 1×1×100 product
    /// through the recorded GEMM; return what each lane saw and the recorded lane of each product.
    /// With two threads lane 0 then waits until lane 1 has started, so that lane 1 runs on the
    /// worker (otherwise the caller may take it back and run it itself).
    fn run_lanes(threads: usize) -> (LaneView, LaneView, Vec<usize>) {
        let handle = std::thread::spawn(move || {
            keep_denormals();
            let x: Vec<f32> = (0..100).map(|i| i as f32).collect();
            let ones = vec![1.0f32; 100];
            let (mut c0, mut c1) = ([0.0f32; 1], [0.0f32; 1]);
            let p = Parallel::new(threads).expect("pool");
            let started = std::sync::atomic::AtomicBool::new(false);
            let lane = |b: &[f32], c: &mut [f32]| -> LaneView {
                use std::hint::black_box;
                let tiny = black_box(black_box(1e-30f32) * 1e-10);
                recorder::gemm(1, 1, 100, &x, false, b, true, c, false);
                (std::thread::current().name().map(String::from), denormals_flushed(), tiny.is_subnormal(), c[0])
            };
            let lane0 = |c: &mut [f32]| {
                let view = lane(&x, c);
                let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
                while threads == 2
                    && !started.load(std::sync::atomic::Ordering::Acquire)
                    && std::time::Instant::now() < deadline
                {
                    std::thread::yield_now();
                }
                view
            };
            let lane1 = |c: &mut [f32]| {
                started.store(true, std::sync::atomic::Ordering::Release);
                lane(&ones, c)
            };
            // The recorder is process-wide and other tests may multiply meanwhile: keep only the
            // products that wrote c0 or c1.
            recorder::start_recording();
            let (a, b) = p.install(|| p.join(|| lane0(&mut c0), || lane1(&mut c1)));
            let log = recorder::stop_recording();
            let mine = [c0.as_ptr() as usize, c1.as_ptr() as usize];
            let lanes = log.iter().filter(|g| mine.contains(&g.buffers[2])).map(|g| g.lane).collect();
            (a, b, lanes)
        });
        handle.join().expect("lane thread")
    }

    #[test]
    fn join_runs_a_on_lane_0_and_b_on_lane_1_with_flush_to_zero_only_in_the_lanes() {
        // Σ i² and Σ i for i < 100, exact in f32 (every partial sum is an integer below 2^24).
        let (sum_sq, sum) = (328_350.0f32, 4_950.0f32);
        let ftz = cfg!(target_arch = "x86_64");
        let (a1, b1, lanes1) = run_lanes(1);
        let (a2, b2, lanes2) = run_lanes(2);
        for (threads, a, b, lanes) in [(1, &a1, &b1, &lanes1), (2, &a2, &b2, &lanes2)] {
            assert_eq!((a.3, b.3), (sum_sq, sum), "{threads} threads: lane results");
            assert_eq!(lanes, &[0, 1], "{threads} threads: recorded lanes");
            // Lane 0 is the caller (an unnamed test thread); lane 1 is the worker with two threads.
            assert_eq!(a.0, None, "{threads} threads: lane 0 ran on {:?}", a.0);
            let worker = b.0.as_deref() == Some("tailsafe-lane-1");
            assert_eq!(worker, threads == 2, "{threads} threads: lane 1 ran on {:?}", b.0);
            for (name, flushed, subnormal, _) in [a, b] {
                // One thread runs the lanes on the caller, whose denormals were kept; with two,
                // both lanes flush them (the caller inside `install`).
                assert_eq!(*flushed, ftz && threads == 2, "{threads} threads: flush-to-zero on {name:?}");
                assert_eq!(*subnormal, !(ftz && threads == 2), "{threads} threads: subnormal product on {name:?}");
            }
        }
    }

    #[test]
    fn install_restores_the_callers_denormals() {
        let handle = std::thread::spawn(|| {
            keep_denormals();
            let p = Parallel::new(2).expect("lanes");
            let inside = p.install(denormals_flushed);
            (inside, denormals_flushed())
        });
        let (inside, after) = handle.join().expect("thread");
        assert_eq!(inside, cfg!(target_arch = "x86_64"), "flush-to-zero inside install");
        assert!(!after, "the caller's MXCSR after install");
    }

    #[test]
    fn nested_and_repeated_joins_give_each_closure_its_result() {
        for threads in [1, 2] {
            let p = Parallel::new(threads).expect("lanes");
            for round in 0..2000u64 {
                if round % 200 == 0 {
                    // Let the worker park: the next join wakes it or takes its closure back.
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
                // A join inside a lane runs both of its closures on that lane's thread.
                let ((x, y), (z, w)) =
                    p.install(|| p.join(|| p.join(|| round, || round + 1), || p.join(|| round * 2, || round * 3)));
                assert_eq!((x, y, z, w), (round, round + 1, round * 2, round * 3), "{threads} threads, round {round}");
            }
        }
    }

    #[test]
    fn joins_from_two_threads_on_shared_lanes_both_complete() {
        let p = std::sync::Arc::new(Parallel::new(2).expect("lanes"));
        let callers: Vec<_> = (0..2u64)
            .map(|t| {
                let p = std::sync::Arc::clone(&p);
                std::thread::spawn(move || {
                    (0..2000u64).map(|i| p.join(|| i + t, || i * t)).map(|(a, b)| a + b).sum::<u64>()
                })
            })
            .collect();
        let sums: Vec<u64> = callers.into_iter().map(|h| h.join().expect("caller")).collect();
        let want = |t: u64| (0..2000u64).map(|i| i + t + i * t).sum::<u64>();
        assert_eq!(sums, vec![want(0), want(1)]);
    }

    #[test]
    fn a_panic_on_either_lane_reaches_the_caller_and_the_lanes_still_work() {
        let p = Parallel::new(2).expect("lanes");
        let on_worker = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            p.join(|| 1, || -> u32 { panic!("lane 1 failed") })
        }));
        let message = on_worker.expect_err("lane 1's panic").downcast::<&str>().map(|m| *m);
        assert_eq!(message.ok(), Some("lane 1 failed"));
        let on_caller = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            p.join(|| -> u32 { panic!("lane 0 failed") }, || 2)
        }));
        assert!(on_caller.is_err());
        assert_eq!(p.join(|| 3, || 4), (3, 4));
    }

    /// Lanes whose worker never runs a job, so that every join takes lane 1's closure back.
    fn unserved() -> Worker {
        Worker { slot: std::sync::Arc::new(Slot::idle()), thread: None }
    }

    #[test]
    fn a_panic_on_lane_0_with_lane_1_taken_back_does_not_wait_forever() {
        // The bug: a join whose lane 0 panicked took lane 1's closure back, did not run it, and
        // then waited for the worker to finish it.
        let worker = unserved();
        assert!(worker.claim());
        assert_eq!(worker.join(|| 1, || 2), (1, 2), "taken back and run here");
        assert!(worker.claim());
        let on_caller = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            worker.join(|| -> u32 { panic!("lane 0 failed") }, || 2)
        }));
        assert!(on_caller.is_err());
        assert!(worker.claim(), "the join released the worker");
        let on_lane_1 = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            worker.join(|| 1, || -> u32 { panic!("lane 1 failed") })
        }));
        assert!(on_lane_1.is_err());
    }

    #[test]
    fn zero_threads_is_an_error() {
        let err = Parallel::new(0).expect_err("0 threads");
        assert!(err.to_string().contains("threads is 0"));
    }
}
