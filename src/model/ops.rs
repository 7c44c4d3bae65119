//! The model's arithmetic facts both backends implement: what a Linear layer does after its
//! product ([`Epilogue`]), the norms' epsilons ([`RMS_EPS`], [`LN_EPS`]), and the one
//! activation that depends on the weights alone, the context tokens' input
//! ([`context_input`]), computed here once for every backend.

use crate::model::weights::{Linear, Norm, Weights};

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

/// `[P, D]`: `patch_encoder(pre_norm(ctx_token)) + pe[0..P]`, the context tokens' input to the
/// encoder's `mid_norm`. It is the same for every history and candidate, so each backend takes
/// it from here once, at load, instead of computing it per forward.
///
/// Plain scalar f32 with sequential sums, so every backend (and every CPU, whatever its vector
/// units) starts from the same bits.
pub fn context_input(w: &Weights) -> Vec<f32> {
    let (d, p) = (w.config.d_model, w.config.pred_len);
    let e = &w.encoder;
    let mut normed = e.ctx_token[..p * d].to_vec();
    normed
        .chunks_mut(d)
        .for_each(|row| rms_norm_row(row, &e.pre_norm));
    let mut out = linear_rows(&normed, &e.patch_encoder);
    out.iter_mut().zip(&e.pos).for_each(|(x, pe)| *x += pe);
    out
}

/// In-place RMSNorm of one row: `x / sqrt(mean(x²) + RMS_EPS) · weight`.
fn rms_norm_row(row: &mut [f32], norm: &Norm) {
    let ms = row.iter().map(|v| v * v).sum::<f32>() / row.len() as f32;
    let inv = 1.0 / (ms + RMS_EPS).sqrt();
    row.iter_mut()
        .zip(&norm.weight)
        .for_each(|(v, g)| *v = *v * inv * g);
}

/// `x·Wᵀ + b` for the contiguous rows of `x` (width `l.in_features`), each output a sequential
/// sum of products with the bias added last.
fn linear_rows(x: &[f32], l: &Linear) -> Vec<f32> {
    let k = l.in_features.max(1);
    let mut y = Vec::with_capacity(x.len() / k * l.out_features);
    for row in x.chunks(k) {
        for (c, w) in l.weight.chunks(k).take(l.out_features).enumerate() {
            let dot = row.iter().zip(w).map(|(a, b)| a * b).sum::<f32>();
            y.push(dot + l.bias.as_ref().map_or(0.0, |b| b[c]));
        }
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Preset;
    use crate::model::random;

    /// [`context_input`] against the same formula in f64.
    #[test]
    fn context_input_matches_its_formula_in_f64() {
        let w = random::weights(&Preset::Small.config(), 7).unwrap();
        let (d, p) = (w.config.d_model, w.config.pred_len);
        let e = &w.encoder;
        let got = context_input(&w);
        assert_eq!(got.len(), p * d);
        for t in 0..p {
            let row: Vec<f64> = e.ctx_token[t * d..(t + 1) * d]
                .iter()
                .map(|&v| v as f64)
                .collect();
            let ms = row.iter().map(|v| v * v).sum::<f64>() / d as f64;
            let inv = 1.0 / (ms + RMS_EPS as f64).sqrt();
            let normed: Vec<f64> = row
                .iter()
                .zip(&e.pre_norm.weight)
                .map(|(v, &g)| v * inv * g as f64)
                .collect();
            for c in 0..d {
                let wr = &e.patch_encoder.weight[c * d..(c + 1) * d];
                let dot: f64 = normed.iter().zip(wr).map(|(a, &b)| a * b as f64).sum();
                let bias = e.patch_encoder.bias.as_ref().map_or(0.0, |b| b[c] as f64);
                let want = dot + bias + e.pos[t * d + c] as f64;
                let (g, tol) = (got[t * d + c] as f64, 1e-5 * (1.0 + want.abs()));
                assert!(
                    (g - want).abs() <= tol,
                    "token {t}, column {c}: {g} vs {want}"
                );
            }
        }
    }
}
