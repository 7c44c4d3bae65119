//! The arithmetic a model runs in: `f32` everywhere; `bf16` products (weights stored and
//! activations rounded to bfloat16 at the matrix products' inputs, accumulated in f32; norms,
//! softmax and GELU stay f32) where the CPU has bf16 dot-product instructions; or, on the GPU
//! backend where the adapter has `shader-f16`, `f16` weights (stored in half precision, read
//! into f32 arithmetic: half the weights' bytes, activations and accumulation f32).

use crate::named::Named;

/// The arithmetic of the matrix products.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// f32 throughout: the reference arithmetic, the oracle of the parity tests.
    #[default]
    F32,
    /// bf16 operands with f32 accumulation in the large products (CPU backend, AVX512-BF16).
    Bf16,
    /// f16 weights read into f32 arithmetic (GPU backend, an adapter with `shader-f16`).
    F16,
}

impl Named for Precision {
    const WHAT: &'static str = "precisions";
    const ALL: &'static [Precision] = &[Precision::F32, Precision::Bf16, Precision::F16];
    fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
            Precision::F16 => "f16",
        }
    }
}

crate::named!(Precision);
