//! The model's arithmetic facts both backends implement: what a Linear layer does after its
//! product ([`Epilogue`]) and the norms' epsilons ([`RMS_EPS`], [`LN_EPS`]).

/// RMSNorm epsilon: PyTorch's `nn.RMSNorm(eps=None)` uses the f32 machine epsilon.
pub const RMS_EPS: f32 = f32::EPSILON;
/// LayerNorm epsilon (PyTorch default).
pub const LN_EPS: f32 = 1e-5;

/// What happens to `X·Wᵀ + b` before it lands in `Y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Epilogue {
    /// `Y = X·Wᵀ + b`.
    Store,
    /// `Y = GELU(X·Wᵀ + b)` (exact erf form).
    Gelu,
    /// `Y += X·Wᵀ + b` (residual connection).
    Accumulate,
}
