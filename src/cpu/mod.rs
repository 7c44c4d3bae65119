//! The CPU path: plain Rust over a tuned GEMM. It is the fallback when no GPU adapter exists
//! and the oracle the GPU path is tested against.

pub mod forward;
pub mod gemm;
pub mod ops;

pub use forward::{Context, CpuModel, Trace};
