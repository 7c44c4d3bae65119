//! A model's weights for [`Precision::Bf16`](crate::Precision): every large product's `W`
//! rounded to bf16 and packed once for the bf16 GEMM, found again by the address and shape of
//! the f32 weights the forward passes (so the forward's code is one for both precisions).
//! Products with fewer than [`MIN_SIDE`] inputs or outputs (the 2- and 6-wide action and pose
//! embeddings and heads) stay f32: they are a sliver of the work.

use std::collections::HashMap;

use crate::cpu::gemm::PackedBf16;
use crate::model::weights::{Attention, Linear, Weights};

/// Products narrower than this in `k` or `n` stay f32.
const MIN_SIDE: usize = 16;

/// The bf16 products of one model (empty for f32).
#[derive(Debug, Clone, Default)]
pub(crate) struct Bf16Weights {
    /// By (address of the first f32 weight, `n`).
    packed: HashMap<(usize, usize), PackedBf16>,
}

impl Bf16Weights {
    /// Packs every large product of `w`: each Linear, and each attention's query and key-value
    /// parts of `in_proj` apart (the forward computes them apart). `None` when the CPU lacks
    /// the bf16 kernel. The caller keeps `w` alive and unmoved (the keys are its addresses).
    pub(crate) fn of(w: &Weights) -> Option<Bf16Weights> {
        let d = w.config.d_model;
        let mut products: Vec<(&[f32], usize, usize)> = Vec::new();
        fn linear<'a>(l: &'a Linear, v: &mut Vec<(&'a [f32], usize, usize)>) {
            v.push((&l.weight, l.out_features, l.in_features));
        }
        fn attention<'a>(a: &'a Attention, d: usize, v: &mut Vec<(&'a [f32], usize, usize)>) {
            let wq = &a.in_proj.weight;
            v.push((&wq[..], 3 * d, d));
            v.push((&wq[..d * d], d, d));
            v.push((&wq[d * d..], 2 * d, d));
        }
        let e = &w.encoder;
        for l in [&e.img_encoder, &e.patch_encoder, &e.patch_decoder] {
            linear(l, &mut products);
        }
        for l in &e.layers {
            attention(&l.self_attn, d, &mut products);
            for l in [&l.self_attn.out_proj, &l.linear1, &l.linear2] {
                linear(l, &mut products);
            }
        }
        for l in &w.decoder_layers {
            attention(&l.self_attn, d, &mut products);
            attention(&l.cross_attn, d, &mut products);
            for l in [
                &l.self_attn.out_proj,
                &l.cross_attn.out_proj,
                &l.linear1,
                &l.linear2,
            ] {
                linear(l, &mut products);
            }
        }
        for l in [&w.patch_encoder, &w.patch_decoder] {
            linear(l, &mut products);
        }
        let mut packed = HashMap::new();
        for (wt, n, k) in products {
            if n < MIN_SIDE || k < MIN_SIDE {
                continue;
            }
            packed.insert((wt.as_ptr() as usize, n), PackedBf16::new(wt, n, k)?);
        }
        Some(Bf16Weights { packed })
    }

    /// The packed form of `w` (`n` rows of `k`), if this model runs it in bf16.
    pub(crate) fn get(&self, w: &[f32], n: usize, k: usize) -> Option<&PackedBf16> {
        self.packed
            .get(&(w.as_ptr() as usize, n))
            .filter(|p| p.k() == k)
    }
}
