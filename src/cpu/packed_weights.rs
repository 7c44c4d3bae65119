//! A model's weights packed once for its products, found again by the address and shape of
//! the f32 weights the forward passes (so the forward's code is one for every packing):
//! - for [`Precision::Bf16`](crate::Precision), every large product's `W` rounded to bf16 and
//!   packed for the bf16 GEMM when the model is made;
//! - in f32, `W` packed for the CPU's f32 packed kernel on the first product that runs it (a
//!   batch's; batch-1 products read `W` as it is, so a model used at batch 1 never holds a
//!   second copy of its weights).
//!
//! Products with fewer than [`MIN_SIDE`] inputs or outputs (the 2- and 6-wide action and pose
//! embeddings and heads) are left as they are: they are a sliver of the work.

use std::collections::HashMap;
use std::sync::OnceLock;

use crate::cpu::gemm::{PackedBf16, PackedF32};
use crate::model::weights::{Attention, Linear, Weights};

/// Products narrower than this in `k` or `n` are not packed ahead.
const MIN_SIDE: usize = 16;

/// A product's `W` by (address of its first weight, `n`, `k`).
type Key = (usize, usize, usize);

fn key(w: &[f32], n: usize, k: usize) -> Key {
    (w.as_ptr() as usize, n, k)
}

/// Every large product of `w` (`W`, `n`, `k`): each Linear, and each attention's `in_proj`
/// whole and as its query and key-value parts (the forward computes them apart).
fn products(w: &Weights) -> Vec<(&[f32], usize, usize)> {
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
    products.retain(|&(_, n, k)| n >= MIN_SIDE && k >= MIN_SIDE);
    products
}

/// The bf16 products of one model (empty for f32).
#[derive(Debug, Clone, Default)]
pub(crate) struct Bf16Weights {
    packed: HashMap<Key, PackedBf16>,
}

impl Bf16Weights {
    /// Packs every large product of `w` ([`products`]). `None` when the CPU lacks the bf16
    /// kernel. The caller keeps `w` alive and unmoved (the keys are its addresses).
    pub(crate) fn of(w: &Weights) -> Option<Bf16Weights> {
        let mut packed = HashMap::new();
        for (wt, n, k) in products(w) {
            packed.insert(key(wt, n, k), PackedBf16::new(wt, n, k)?);
        }
        Some(Bf16Weights { packed })
    }

    /// The packed form of `w` (`n` rows of `k`), if this model runs it in bf16.
    pub(crate) fn get(&self, w: &[f32], n: usize, k: usize) -> Option<&PackedBf16> {
        self.packed.get(&key(w, n, k))
    }
}

/// The f32 packings of one model's large products, each made on its first use.
#[derive(Debug, Clone, Default)]
pub(crate) struct F32Panels {
    packed: HashMap<Key, OnceLock<Option<PackedF32>>>,
}

impl F32Panels {
    /// A slot for every large product of `w` ([`products`]), none packed yet. The caller keeps
    /// `w` alive and unmoved (the keys are its addresses).
    pub(crate) fn of(w: &Weights) -> F32Panels {
        let packed = products(w)
            .into_iter()
            .map(|(wt, n, k)| (key(wt, n, k), OnceLock::new()))
            .collect();
        F32Panels { packed }
    }

    /// The packing of `w` (`n` rows of `k`) for the CPU's f32 packed kernel, made now if this
    /// is its first use; `None` for products without a slot or CPUs without such a kernel.
    pub(crate) fn get(&self, w: &[f32], n: usize, k: usize) -> Option<&PackedF32> {
        self.packed
            .get(&key(w, n, k))?
            .get_or_init(|| PackedF32::new(w, n, k))
            .as_ref()
    }
}
