//! The CPU path: plain Rust over a tuned GEMM. It is the fallback when no GPU adapter exists
//! and the oracle the GPU path is tested against. Its kernels run with the instruction-set
//! family the CPU reports ([`isa`]).
//!
//! Only the model ([`CpuModel`], [`Context`], [`Trace`]) is public. The GEMM (`gemm`) and the
//! row-wise operations (`ops`: norms, exact GELU and erf, attention) are the crate's: the GPU
//! kernels are tested against them, and the benches reach the GEMM and GELU through the hidden
//! `bench_support` module.

#[macro_use]
pub mod isa;
pub(crate) mod attention;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod forward;
pub(crate) mod gemm;
pub(crate) mod ops;
mod packed_weights;

pub use forward::{Context, CpuModel, Trace};
pub use isa::Isa;

/// Threads a kernel called here may spread its work over: all of rayon's pool, or one on a
/// pool worker (an outer parallel loop, such as the forward's candidate blocks, already keeps
/// every thread busy; splitting inside it again only adds hand-offs).
pub(crate) fn threads() -> usize {
    if rayon::current_thread_index().is_some() {
        1
    } else {
        rayon::current_num_threads()
    }
}
