//! How the CPU forward cuts a batch: the [`Context`] an encode returns and a decode reads, the
//! candidate blocks a batch runs in (sized so that a block's activations stay in the cache; the
//! threads take blocks), each block's views of the inputs and outputs, and the row reorders
//! between candidate-major and token-major layouts.

use std::ops::Range;
use std::sync::{Arc, Mutex};

use rayon::prelude::*;

use crate::model::io::{Futures, History, Prediction};

/// The encoder's output for a batch of histories, ready for any number of decodes.
///
/// A context of batch 1 is broadcast by [`CpuModel::decode`](super::CpuModel::decode) to any
/// batch without copying. Its floats live in one buffer that goes back to its model's
/// spare buffers when the context is dropped, so that the next encode (a planner's next
/// chunk or cycle) reuses it instead of faulting in fresh pages.
#[derive(Debug, Clone)]
pub struct Context {
    batch: usize,
    /// Floats per candidate of one `[B, P, D]` part.
    part: usize,
    /// `[encoded | memory | cross_kv of each decoder layer]`: `encoded` `[B, P, D]` is the
    /// encoder output after its `patch_decoder` (reference: `encoder.encode`); `memory`
    /// `[B, P, D]` the decoder memory `patch_encoder(encoded)` (reference: `context`); each
    /// layer's `[B·P, 2D]` the cross-attention keys and values of the memory, which depend on
    /// the context only and so are computed once per encode.
    data: Vec<f32>,
    spare: Arc<Spare>,
}

impl Context {
    /// A context for `batch` candidates of `p` tokens of width `d`, `layers` decoder layers,
    /// over a buffer from `spare` (its values are stale until the encode writes every one).
    pub(super) fn reusing(
        spare: &Arc<Spare>,
        batch: usize,
        p: usize,
        d: usize,
        layers: usize,
    ) -> Self {
        let part = p * d;
        let len = batch * part * (2 + 2 * layers);
        let mut data = spare.take(len);
        data.resize(len, 0.0);
        Context {
            batch,
            part,
            data,
            spare: Arc::clone(spare),
        }
    }

    /// Floats of the `encoded` and `memory` parts.
    fn part_len(&self) -> usize {
        self.batch * self.part
    }

    /// The context's buffers cut into the candidate blocks `blocks` (consecutive from 0).
    pub(super) fn split_mut(&mut self, blocks: &[Range<usize>]) -> Vec<ContextMut<'_>> {
        let (batch, n) = (self.batch, self.part_len());
        let (encoded, rest) = self.data.split_at_mut(n);
        let (memory, kv) = rest.split_at_mut(n);
        let mut encoded = split_blocks(encoded, batch, blocks).into_iter();
        let mut memory = split_blocks(memory, batch, blocks).into_iter();
        let mut kv: Vec<_> = kv
            .chunks_mut(2 * n)
            .map(|l| split_blocks(l, batch, blocks).into_iter())
            .collect();
        blocks
            .iter()
            .map(|_| ContextMut {
                encoded: encoded.next().expect("one part per block"),
                memory: memory.next().expect("one part per block"),
                cross_kv: kv
                    .iter_mut()
                    .map(|l| l.next().expect("one part per block"))
                    .collect(),
            })
            .collect()
    }

    /// Each decoder layer's memory for the candidates `r` of a decode (all of a shared context).
    pub(super) fn memories(&self, r: &Range<usize>) -> Vec<Memory<'_>> {
        let shared = self.batch == 1;
        let per = 2 * self.part;
        self.data[2 * self.part_len()..]
            .chunks(2 * self.part_len())
            .map(|kv| Memory {
                kv: if shared {
                    kv
                } else {
                    &kv[r.start * per..r.end * per]
                },
                shared,
            })
            .collect()
    }

    /// Number of candidates the context was encoded for.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// `[B, P, D]` encoder output (before the top-level `patch_encoder`).
    pub fn encoded(&self) -> &[f32] {
        &self.data[..self.part_len()]
    }

    /// `[B, P, D]` decoder memory.
    pub fn memory(&self) -> &[f32] {
        &self.data[self.part_len()..2 * self.part_len()]
    }
}

impl Drop for Context {
    fn drop(&mut self) {
        self.spare.give(std::mem::take(&mut self.data));
    }
}

/// Buffers of dropped contexts, kept for the next encodes of the same model (at most
/// [`Spare::KEEP`], so a model holds at most that many contexts' memory beyond the live ones).
#[derive(Default)]
pub(super) struct Spare(Mutex<Vec<Vec<f32>>>);

impl Spare {
    /// Buffers kept: a planner holds one shared and one per-candidate context at a time.
    const KEEP: usize = 2;

    /// The kept buffer that fits `len` floats best (the largest if none fits), or a new one.
    fn take(&self, len: usize) -> Vec<f32> {
        let mut kept = self.0.lock().unwrap_or_else(|e| e.into_inner());
        let fits = |v: &Vec<f32>| v.capacity() >= len;
        let best = (0..kept.len())
            .filter(|&i| fits(&kept[i]))
            .min_by_key(|&i| kept[i].capacity())
            .or_else(|| (0..kept.len()).max_by_key(|&i| kept[i].capacity()));
        best.map(|i| kept.swap_remove(i)).unwrap_or_default()
    }

    /// Keeps `v` for a later [`Spare::take`], in place of the smallest kept buffer when full.
    fn give(&self, v: Vec<f32>) {
        if v.capacity() == 0 {
            return;
        }
        let mut kept = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if kept.len() < Self::KEEP {
            kept.push(v);
        } else if let Some(i) = (0..kept.len()).min_by_key(|&i| kept[i].capacity())
            && kept[i].capacity() < v.capacity()
        {
            kept[i] = v;
        }
    }
}

impl std::fmt::Debug for Spare {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kept = self.0.lock().map(|k| k.len()).unwrap_or(0);
        write!(f, "Spare({kept} buffers)")
    }
}

/// One candidate block's part of a [`Context`] being encoded.
pub(super) struct ContextMut<'a> {
    pub(super) encoded: &'a mut [f32],
    pub(super) memory: &'a mut [f32],
    pub(super) cross_kv: Vec<&'a mut [f32]>,
}

/// Activation floats a candidate block aims at (2 MiB: a block's buffers stay in L2 and L3
/// between the operations of a layer). Bundled model, batch 1000, AMD EPYC (avx2 avx512_bf16
/// avx512f), three interleaved rounds: 83–87 ms at 2 MiB, 97–109 at 4 MiB, 118–157 at 8 MiB.
const BLOCK_FLOATS: usize = 1 << 19;

/// Rows a block keeps at least, however wide its rows: one row block of the packed GEMM
/// (14 × 12), below which each product streams its weights for too few rows (paper size,
/// 2 MiB alone would leave 90 rows per block: 1.43–1.66 s at batch 1000 against 1.35–1.51 s
/// with 4 MiB blocks of 180).
const MIN_BLOCK_ROWS: usize = 168;

/// The candidate blocks of a batch whose candidates each need `floats` floats of activations
/// over `rows` rows: as many as [`BLOCK_FLOATS`] asks for but of at least [`MIN_BLOCK_ROWS`]
/// rows, at least one per thread, of near-equal sizes.
pub(super) fn blocks(batch: usize, floats: usize, rows: usize) -> Vec<Range<usize>> {
    let per = (BLOCK_FLOATS / floats.max(1))
        .max(MIN_BLOCK_ROWS.div_ceil(rows.max(1)))
        .max(1);
    let n = batch
        .div_ceil(per)
        .max(crate::cpu::threads().min(batch))
        .max(1);
    (0..n).map(|i| i * batch / n..(i + 1) * batch / n).collect()
}

/// A candidate-major buffer of `batch` candidates cut into the parts of the consecutive
/// candidate blocks `blocks`.
pub(super) fn split_blocks<'a>(
    v: &'a mut [f32],
    batch: usize,
    blocks: &[Range<usize>],
) -> Vec<&'a mut [f32]> {
    let per = v.len() / batch.max(1);
    let mut rest = v;
    blocks
        .iter()
        .map(|r| {
            let (part, tail) = std::mem::take(&mut rest).split_at_mut(r.len() * per);
            rest = tail;
            part
        })
        .collect()
}

/// Runs `f` on every item: on this thread when there is one (its kernels then use the
/// threads), else spread over the threads (one block each at a time).
pub(super) fn for_each_block<T: Send>(items: Vec<T>, f: impl Fn(T) + Sync + Send) {
    if items.len() == 1 {
        items.into_iter().for_each(f);
    } else {
        items
            .into_par_iter()
            .for_each(|item| crate::cpu::as_task(|| f(item)));
    }
}

/// A zeroed prediction for `batch` candidates of `p` steps.
pub(super) fn zeroed_prediction(batch: usize, p: usize) -> Prediction {
    Prediction {
        batch,
        poses: vec![0.0; batch * p * 6],
        actions: vec![0.0; batch * p * 2],
    }
}

/// The candidates `r` of a history.
pub(super) fn sub_history<'a>(h: &History<'a>, r: &Range<usize>) -> History<'a> {
    let per = |v: &'a [f32]| {
        let n = v.len() / h.batch;
        &v[r.start * n..r.end * n]
    };
    History {
        batch: r.len(),
        patches: per(h.patches),
        actions: per(h.actions),
        poses: per(h.poses),
    }
}

/// The candidates `r` of a batch's futures.
pub(super) fn sub_futures<'a>(f: &Futures<'a>, batch: usize, r: &Range<usize>) -> Futures<'a> {
    let per = |v: &'a [f32]| {
        let n = v.len() / batch;
        &v[r.start * n..r.end * n]
    };
    Futures {
        actions: f.actions.map(per),
        poses: f.poses.map(per),
    }
}

/// One decoder layer's cross-attention keys and values `[B·P, 2D]` (or `[P, 2D]` when shared).
#[derive(Clone, Copy)]
pub(super) struct Memory<'a> {
    pub(super) kv: &'a [f32],
    /// A context of batch 1, broadcast to every candidate.
    pub(super) shared: bool,
}

/// Token-major `[P, B, D]` rows reordered candidate-major `[B, P, D]`.
pub(super) fn to_candidate_major(x: &[f32], batch: usize, p: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0f32; x.len()];
    for i in 0..p {
        for b in 0..batch {
            out[(b * p + i) * d..][..d].copy_from_slice(&x[(i * batch + b) * d..][..d]);
        }
    }
    out
}

/// Rows `range` of every `per`-row candidate block of `x` (width `d`), contiguous, into `out`.
pub(super) fn gather_rows(
    x: &[f32],
    d: usize,
    per: usize,
    range: Range<usize>,
    out: &mut Vec<f32>,
) {
    out.clear();
    for seq in x.chunks(per * d) {
        out.extend_from_slice(&seq[range.start * d..range.end * d]);
    }
}
