//! The CPU path: plain Rust over a tuned GEMM. It is the fallback when no GPU adapter exists
//! and the oracle the GPU path is tested against. Its kernels run with the instruction-set
//! family the CPU reports ([`isa`]).
//!
//! Only the model ([`CpuModel`], [`Context`], [`Trace`]) is public. The GEMM (`gemm`) and the
//! row-wise operations (`ops`: norms; `gelu`: exact GELU and erf; `attention`) are the crate's: the GPU
//! kernels are tested against them, and the benches reach the GEMM and GELU through the hidden
//! `bench_support` module.

#[macro_use]
pub mod isa;
pub(crate) mod attention;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod forward;
pub(crate) mod gelu;
pub(crate) mod gemm;
pub(crate) mod ops;
mod packed_weights;

pub use forward::{Context, CpuModel, Trace};
pub use isa::Isa;

thread_local! {
    /// Set while this pool worker runs a forward's own work ([`on_pool`]): its kernels may
    /// split over the pool even though they run on a worker.
    static ROOT: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Threads a kernel called here may spread its work over: all of rayon's pool off the pool
/// or at the root of a forward ([`on_pool`]), else one (on a worker of an outer parallel loop,
/// such as the forward's candidate blocks or a sweep's episodes, every thread is already busy:
/// splitting inside it again only adds hand-offs).
pub(crate) fn threads() -> usize {
    if rayon::current_thread_index().is_none() || ROOT.get() {
        rayon::current_num_threads()
    } else {
        1
    }
}

/// Runs `f` (a forward's encode or decode) on a pool worker as the root of its kernels'
/// parallel work, so that each kernel's tasks fork and join among the workers instead of the
/// calling thread handing every kernel to the pool and sleeping until it is done (at batch 1,
/// some sixty hand-offs per forward). On a worker already (an outer parallel loop), runs `f`
/// there as it is.
pub(crate) fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        return f();
    }
    rayon::scope(|_| with_root(true, f))
}

/// Runs `f` as one task of an outer parallel loop: its kernels stay on this thread.
pub(crate) fn as_task<R>(f: impl FnOnce() -> R) -> R {
    with_root(false, f)
}

/// Runs `f` with [`ROOT`] set to `root`, restoring it afterwards (on unwinding too).
fn with_root<R>(root: bool, f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            ROOT.set(self.0);
        }
    }
    let _restore = Restore(ROOT.replace(root));
    f()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn a_forwards_root_splits_its_kernels_and_its_tasks_do_not() {
        let pool = rayon::current_num_threads();
        // Off the pool: every thread.
        assert_eq!(threads(), pool);
        on_pool(|| {
            assert!(rayon::current_thread_index().is_some(), "runs on a worker");
            assert_eq!(threads(), pool, "the root's kernels split");
            as_task(|| assert_eq!(threads(), 1, "a task's kernels stay on its thread"));
            assert_eq!(threads(), pool, "restored after the task");
            // Nested on the pool already: runs in place, still the root.
            on_pool(|| assert_eq!(threads(), pool));
        });
        // A worker of someone else's parallel loop is not a root (a pool of its own: a worker
        // of the global pool waiting inside another test's forward may steal these tasks).
        let other = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        other.install(|| {
            (0..4)
                .into_par_iter()
                .for_each(|_| assert_eq!(threads(), 1))
        });
        // The flag comes back after a panic inside a task.
        on_pool(|| {
            let caught = std::panic::catch_unwind(|| as_task(|| panic!("in a task")));
            assert!(caught.is_err());
            assert_eq!(threads(), pool, "restored on unwinding");
        });
    }
}
