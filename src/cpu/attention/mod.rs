//! Multi-head scaled dot-product attention over short sequences on the CPU (SPEC §2): the
//! encoder's full attention per candidate, the decoder's causal attention, keys and values
//! possibly shared by all candidates (a broadcast context).

#[cfg(target_arch = "x86_64")]
mod avx512;

use rayon::prelude::*;

use crate::cpu::ops::{LANES, ROWS_PER_TASK, dot, exp_neg};

/// Shapes of one batched attention call.
#[derive(Debug, Clone, Copy)]
pub(crate) struct AttnShape {
    /// Key/value tokens per candidate.
    pub keys: usize,
    /// Model width (all heads).
    pub d_model: usize,
    /// Number of heads.
    pub heads: usize,
    /// Query `i` sees keys `j ≤ i` only. Query 0 then sees key 0 alone, so its output is value
    /// 0 exactly and its query row is never read (callers may leave it uncomputed).
    pub causal: bool,
}

/// An operand stored as rows of `stride` floats: token `t` of candidate `b` is row
/// `b * cand_step + t * tok_step`, starting at column `offset`. `cand_step = 0` shares one
/// candidate's rows with all candidates (a broadcast context).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rows<'a> {
    /// Backing data.
    pub data: &'a [f32],
    /// Distance between row starts.
    pub stride: usize,
    /// Column where this operand starts within a row.
    pub offset: usize,
    /// Row distance between candidates.
    pub cand_step: usize,
    /// Row distance between tokens.
    pub tok_step: usize,
}

impl<'a> Rows<'a> {
    /// Candidate-major rows: `per` tokens of each candidate in a row.
    pub(crate) fn candidate_major(
        data: &'a [f32],
        stride: usize,
        offset: usize,
        per: usize,
    ) -> Self {
        Rows {
            data,
            stride,
            offset,
            cand_step: per,
            tok_step: 1,
        }
    }

    /// Token-major rows: token `t` of all `batch` candidates in a block.
    pub(crate) fn token_major(data: &'a [f32], stride: usize, offset: usize, batch: usize) -> Self {
        Rows {
            data,
            stride,
            offset,
            cand_step: 1,
            tok_step: batch,
        }
    }

    #[inline]
    fn get(&self, b: usize, t: usize) -> &'a [f32] {
        let r = b * self.cand_step + t * self.tok_step;
        &self.data[r * self.stride + self.offset..]
    }
}

/// How output rows map to (candidate, query token).
#[derive(Debug, Clone, Copy)]
pub(crate) enum Layout {
    /// Row `r` is token `r % per` of candidate `r / per`.
    CandidateMajor {
        /// Query tokens per candidate.
        per: usize,
    },
    /// Row `r` is token `r / batch` of candidate `r % batch`.
    TokenMajor {
        /// Candidates.
        batch: usize,
    },
}

impl Layout {
    #[inline]
    fn locate(self, r: usize) -> (usize, usize) {
        match self {
            Layout::CandidateMajor { per } => (r / per, r % per),
            Layout::TokenMajor { batch } => (r % batch, r / batch),
        }
    }
}

/// Multi-head scaled dot-product attention: writes `out.len() / d_model` rows of width
/// `d_model`; `out` row `r` is the output of the query that `layout` assigns to row
/// `first_row + r` (so a caller can compute a contiguous subset of the rows).
///
/// The full attention of whole candidates (the encoder's) runs per candidate and head with
/// the candidate's queries in the vector lanes where that is faster ([`lane_wise`]); the rest
/// goes row by row ([`attend_rows`]).
pub(crate) fn attention(
    s: AttnShape,
    layout: Layout,
    first_row: usize,
    q: Rows<'_>,
    k: Rows<'_>,
    v: Rows<'_>,
    out: &mut [f32],
) {
    let d = s.d_model;
    let job = Job { s, layout, q, k, v };
    let parallel = out.len() >= 2 * ROWS_PER_TASK * d && crate::cpu::threads() > 1;
    match lane_wise(&s, layout, first_row) {
        Some(per) => {
            let per_task = (ROWS_PER_TASK / per).max(1) * per;
            let first = first_row / per;
            let block = |(n, chunk): (usize, &mut [f32])| {
                candidates(job, first + n * per_task / per, chunk);
            };
            if parallel {
                out.par_chunks_mut(per_task * d).enumerate().for_each(block);
            } else {
                out.chunks_mut(per_task * d).enumerate().for_each(block);
            }
        }
        None => {
            let block = |(n, chunk): (usize, &mut [f32])| {
                attend_rows(job, first_row + n * ROWS_PER_TASK, chunk);
            };
            if parallel {
                out.par_chunks_mut(ROWS_PER_TASK * d)
                    .enumerate()
                    .for_each(block);
            } else {
                out.chunks_mut(ROWS_PER_TASK * d)
                    .enumerate()
                    .for_each(block);
            }
        }
    }
}

/// Whether [`candidates`] runs a job of `per` queries per candidate faster than the row
/// kernel: full attention of whole candidates with enough queries to fill half the lanes
/// (fewer leave the transposes idle), on a CPU with AVX2 or AVX-512 (the portable build of
/// the lane-wise code is slower than the row kernel). Measured on AMD EPYC (avx2 avx512_bf16
/// avx512f), one thread, 500 candidates, bundled shape (9 tokens, D 128, 4 heads): rows
/// 2.99 ms, candidates 1.65 ms (AVX-512), 4.7 / 3.6 ms (AVX2); 3 queries: rows 0.92, AVX-512
/// candidates 1.02 ms.
fn lane_wise(s: &AttnShape, layout: Layout, first_row: usize) -> Option<usize> {
    match layout {
        Layout::CandidateMajor { per }
            if !s.causal
                && per >= LANES / 2
                && first_row.is_multiple_of(per)
                && crate::cpu::Isa::detected() != crate::cpu::Isa::Portable =>
        {
            Some(per)
        }
        _ => None,
    }
}

/// [`attend_candidates`]: the AVX-512 kernel where the CPU runs it and the shape fits, else the
/// lane-wise code compiled for the CPU's family.
fn candidates(job: Job<'_>, first_cand: usize, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::Isa::detected() == crate::cpu::Isa::Avx512 && avx512::fits(&job) {
        // SAFETY: `detected` reports AVX-512 only where the CPU has it; the job fits.
        return unsafe { avx512::attend_candidates(job, first_cand, out) };
    }
    attend_candidates(job, first_cand, out)
}

/// The operands of one [`attention`] call.
#[derive(Clone, Copy)]
struct Job<'a> {
    s: AttnShape,
    layout: Layout,
    q: Rows<'a>,
    k: Rows<'a>,
    v: Rows<'a>,
}

crate::cpu::isa::isa_dispatch!(
    /// [`attention`] for one run of rows on this thread, compiled for the CPU's family (the
    /// dot products and weighted sums are the attention's whole cost).
    fn attend_rows(job: Job<'_>, first_row: usize, out: &mut [f32]) => attend_rows_generic
);

/// `out[i] = Σ_j p_j · rows_j[col + i]`, accumulated [`LANES`] columns at a time in
/// registers (one store per chunk).
#[inline(always)]
fn weighted_sum(p: &[f32], rows: &[&[f32]], col: usize, out: &mut [f32]) {
    let w = out.len();
    let whole = w - w % LANES;
    for c in (0..whole).step_by(LANES) {
        let mut acc = [0f32; LANES];
        for (pj, r) in p.iter().zip(rows) {
            let r = &r[col + c..col + c + LANES];
            for l in 0..LANES {
                acc[l] += pj * r[l];
            }
        }
        out[c..c + LANES].copy_from_slice(&acc);
    }
    for c in whole..w {
        out[c] = p
            .iter()
            .zip(rows)
            .fold(0.0, |a, (pj, r)| a + pj * r[col + c]);
    }
}

/// `v = exp(v − max v) / Σ exp(v − max v)` in place (NaN propagates to every value); up to
/// [`LANES`] values in one vector.
#[inline(always)]
fn softmax(v: &mut [f32]) {
    let n = v.len();
    if n <= LANES {
        let mut x = [f32::NEG_INFINITY; LANES];
        x[..n].copy_from_slice(v);
        let max = x.iter().fold(f32::NEG_INFINITY, |m, a| m.max(*a));
        let mut e = [0f32; LANES];
        for l in 0..LANES {
            e[l] = if l < n {
                exp_neg_clamped(max - x[l])
            } else {
                0.0
            };
        }
        let inv = 1.0 / e.iter().sum::<f32>();
        for (o, e) in v.iter_mut().zip(e) {
            *o = e * inv;
        }
    } else {
        let max = v.iter().fold(f32::NEG_INFINITY, |m, a| m.max(*a));
        v.iter_mut().for_each(|a| *a = exp_neg_clamped(max - *a));
        let inv = 1.0 / v.iter().sum::<f32>();
        v.iter_mut().for_each(|a| *a *= inv);
    }
}

/// `exp(−x)` for `x ≥ 0`; past 87 (where `exp(−x)` < 1.7e-38, nothing next to the softmax's
/// largest term, which is 1) it is `exp(−87)`. NaN stays NaN.
#[inline(always)]
fn exp_neg_clamped(x: f32) -> f32 {
    exp_neg(if x > 87.0 { 87.0 } else { x })
}

#[inline(always)]
fn attend_rows_generic(job: Job<'_>, first_row: usize, out: &mut [f32]) {
    let Job { s, layout, q, k, v } = job;
    let (d, hd) = (s.d_model, s.d_model / s.heads);
    let scale = 1.0 / (hd as f32).sqrt();
    let mut scores = vec![0f32; s.keys];
    let mut keys: Vec<&[f32]> = vec![&[]; s.keys];
    let mut values: Vec<&[f32]> = vec![&[]; s.keys];
    for (r, o) in out.chunks_mut(d).enumerate() {
        let (b, i) = layout.locate(first_row + r);
        if s.causal && i == 0 {
            o.copy_from_slice(&v.get(b, 0)[..d]);
            continue;
        }
        let nk = if s.causal {
            (i + 1).min(s.keys)
        } else {
            s.keys
        };
        for j in 0..nk {
            keys[j] = &k.get(b, j)[..d];
            values[j] = &v.get(b, j)[..d];
        }
        let qi = &q.get(b, i)[..d];
        for h in 0..s.heads {
            let c = h * hd;
            let qh = &qi[c..c + hd];
            for (sc, kj) in scores.iter_mut().zip(&keys[..nk]) {
                *sc = dot(qh, &kj[c..c + hd]) * scale;
            }
            softmax(&mut scores[..nk]);
            weighted_sum(&scores[..nk], &values[..nk], c, &mut o[c..c + hd]);
        }
    }
}
crate::cpu::isa::isa_dispatch!(
    /// The full attention of whole candidates from `first_cand` on, compiled for the CPU's
    /// family.
    fn attend_candidates(job: Job<'_>, first_cand: usize, out: &mut [f32]) => attend_candidates_generic
);

/// Key tokens scored together (their sums are independent, so their chains overlap).
const KEY_GROUP: usize = 4;

/// The non-causal attention of candidates `first_cand..` (every query of each, candidate-major
/// rows in `out`). Per candidate, [`LANES`] queries at a time sit in the vector lanes (their
/// rows transposed once for all heads): per head, each key's scores for all of them are one
/// vector sum over the head's columns, the softmax over the keys is a lane-wise maximum, sum
/// and scale (no horizontal reductions), and each query's output is the weighted sum of the
/// value rows.
#[inline(always)]
fn attend_candidates_generic(job: Job<'_>, first_cand: usize, out: &mut [f32]) {
    let Job { s, layout, q, k, v } = job;
    let Layout::CandidateMajor { per } = layout else {
        unreachable!("attend_candidates runs candidate-major layouts only");
    };
    let (d, hd, nk) = (s.d_model, s.d_model / s.heads, s.keys);
    let scale = 1.0 / (hd as f32).sqrt();
    // qt[c][l]: column c of query l of the current lane group.
    let mut qt = vec![[0f32; LANES]; d];
    // st[j][l]: key j's score, then weight, for query l.
    let mut st = vec![[0f32; LANES]; nk.next_multiple_of(KEY_GROUP)];
    let mut keys: Vec<&[f32]> = vec![&[]; nk];
    let mut values: Vec<&[f32]> = vec![&[]; nk];
    let mut p = vec![0f32; nk];
    for (n, o) in out.chunks_mut(per * d).enumerate() {
        let b = first_cand + n;
        for j in 0..nk {
            keys[j] = &k.get(b, j)[..d];
            values[j] = &v.get(b, j)[..d];
        }
        for g in (0..o.len() / d).step_by(LANES) {
            let lanes = LANES.min(o.len() / d - g);
            for (l, row) in (g..g + lanes).map(|i| &q.get(b, i)[..d]).enumerate() {
                for (c, x) in row.iter().enumerate() {
                    qt[c][l] = *x;
                }
            }
            for h in 0..s.heads {
                let cols = h * hd..(h + 1) * hd;
                let qh = &qt[cols.clone()][..hd];
                for j0 in (0..nk).step_by(KEY_GROUP) {
                    // Past the last key, the group scores it again (and drops the copies).
                    let kg: [&[f32]; KEY_GROUP] =
                        std::array::from_fn(|u| &keys[(j0 + u).min(nk - 1)][cols.clone()][..hd]);
                    let mut acc = [[0f32; LANES]; KEY_GROUP];
                    for c in 0..hd {
                        let qc = qh[c];
                        for u in 0..KEY_GROUP {
                            let kc = kg[u][c];
                            for l in 0..LANES {
                                acc[u][l] += qc[l] * kc;
                            }
                        }
                    }
                    for (u, a) in acc.iter().enumerate() {
                        for l in 0..LANES {
                            st[j0 + u][l] = a[l] * scale;
                        }
                    }
                }
                softmax_lanes(&mut st[..nk]);
                for l in 0..lanes {
                    p.iter_mut().zip(&st).for_each(|(p, s)| *p = s[l]);
                    let row = &mut o[(g + l) * d..];
                    weighted_sum(&p, &values, cols.start, &mut row[cols.clone()]);
                }
            }
        }
    }
}

/// The softmax over `st`'s rows for each of the [`LANES`] lanes, in place (NaN propagates to
/// every value of its lane).
#[inline(always)]
pub(super) fn softmax_lanes(st: &mut [[f32; LANES]]) {
    let mut max = [f32::NEG_INFINITY; LANES];
    for r in st.iter() {
        for l in 0..LANES {
            max[l] = max[l].max(r[l]);
        }
    }
    let mut sum = [0f32; LANES];
    for r in st.iter_mut() {
        for l in 0..LANES {
            r[l] = exp_neg_clamped(max[l] - r[l]);
            sum[l] += r[l];
        }
    }
    let inv = sum.map(|s| 1.0 / s);
    for r in st.iter_mut() {
        for l in 0..LANES {
            r[l] *= inv[l];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::ops::tests::{bits, values};

    /// Candidate-major `[q | k | v]` rows of `batch` candidates of `keys` tokens (values ±4)
    /// and the job over them.
    fn job_over(qkv: &[f32], keys: usize, d: usize, heads: usize, causal: bool) -> Job<'_> {
        let rows = |offset| Rows::candidate_major(qkv, 3 * d, offset, keys);
        Job {
            s: AttnShape {
                keys,
                d_model: d,
                heads,
                causal,
            },
            layout: Layout::CandidateMajor { per: keys },
            q: rows(0),
            k: rows(d),
            v: rows(2 * d),
        }
    }

    /// Shapes with one and two lane groups of queries, key counts off the key group, and
    /// head widths of 8 to 32.
    const SHAPES: [(usize, usize, usize); 4] = [(9, 64, 4), (24, 128, 4), (13, 48, 3), (17, 64, 8)];

    #[test]
    fn dispatched_attention_equals_the_portable_code_bit_for_bit() {
        let batch = 3;
        for (keys, d, heads) in SHAPES {
            for causal in [false, true] {
                let qkv = values(batch * keys * 3 * d, 7);
                let job = job_over(&qkv, keys, d, heads, causal);
                let n = batch * keys * d;
                let (mut got, mut want) = (vec![0.0; n], vec![0.0; n]);
                attend_rows(job, 0, &mut got);
                attend_rows_generic(job, 0, &mut want);
                assert_eq!(bits(&got), bits(&want), "rows: keys {keys} d {d}");
                if !causal {
                    attend_candidates(job, 0, &mut got);
                    attend_candidates_generic(job, 0, &mut want);
                    assert_eq!(bits(&got), bits(&want), "candidates: keys {keys} d {d}");
                }
            }
        }
    }

    #[test]
    fn the_candidate_kernel_computes_what_the_row_kernel_computes() {
        // Two summation orders of one function. A score sums hd products of at most 4·4 in
        // f32 and is scaled by 1/√hd: its error is at most hd·ε·16/√hd; a softmax weight moves
        // by at most that much relative, so an output (a convex mix of values of at most 4)
        // by at most 2·4 times it.
        let batch = 5;
        for (keys, d, heads) in SHAPES {
            let hd = d / heads;
            let bound = 2.0 * 4.0 * (hd as f32) * f32::EPSILON * 16.0 / (hd as f32).sqrt();
            let qkv = values(batch * keys * 3 * d, 11);
            let job = job_over(&qkv, keys, d, heads, false);
            let n = batch * keys * d;
            let mut want = vec![f32::NAN; n];
            attend_rows(job, 0, &mut want);
            // The lane-wise code for this CPU's family, then the kernel `attention` runs (the
            // AVX-512 one where the CPU has it and the heads are whole vectors).
            for (what, kernel) in [
                (
                    "lane-wise",
                    attend_candidates as fn(Job<'_>, usize, &mut [f32]),
                ),
                ("dispatched", candidates),
            ] {
                let mut got = vec![f32::NAN; n];
                kernel(job, 0, &mut got);
                let err = got
                    .iter()
                    .zip(&want)
                    .map(|(a, b)| (a - b).abs())
                    .fold(
                        0f32,
                        |m, e| if e.is_nan() { f32::INFINITY } else { m.max(e) },
                    );
                assert!(
                    err <= bound,
                    "{what}: keys {keys} d {d}: max error {err:e} > {bound:e}"
                );
            }
        }
    }

    #[test]
    fn causal_attention_first_query_copies_first_value() {
        // With a causal mask, query 0 sees key 0 only: its output is value 0 exactly.
        let (d, heads, n) = (4, 2, 3);
        let qkv: Vec<f32> = (0..n * 3 * d).map(|i| (i as f32 * 0.7).cos()).collect();
        let shape = AttnShape {
            keys: n,
            d_model: d,
            heads,
            causal: true,
        };
        let layout = Layout::CandidateMajor { per: n };
        let run = |qkv: &[f32]| {
            let r = |offset| Rows::candidate_major(qkv, 3 * d, offset, n);
            let mut out = vec![0f32; n * d];
            attention(shape, layout, 0, r(0), r(d), r(2 * d), &mut out);
            out
        };
        let out = run(&qkv);
        assert_eq!(&out[..d], &qkv[2 * d..3 * d]);
        // Query 1 mixes values 0 and 1 only: changing value 2 leaves it unchanged.
        let mut qkv2 = qkv.clone();
        qkv2[2 * 3 * d + 2 * d] += 10.0;
        let out2 = run(&qkv2);
        assert_eq!(&out[..2 * d], &out2[..2 * d]);
        assert_ne!(out[2 * d], out2[2 * d]);
    }

    #[test]
    fn token_major_and_candidate_major_layouts_agree() {
        // Two candidates, three tokens: the same numbers stored both ways give the same rows.
        let (d, heads, n, b) = (4, 2, 3, 2);
        let cm: Vec<f32> = (0..b * n * 3 * d)
            .map(|i| (i as f32 * 0.31).sin())
            .collect();
        let mut tm = vec![0f32; cm.len()];
        for c in 0..b {
            for t in 0..n {
                let (src, dst) = ((c * n + t) * 3 * d, (t * b + c) * 3 * d);
                tm[dst..dst + 3 * d].copy_from_slice(&cm[src..src + 3 * d]);
            }
        }
        for causal in [false, true] {
            let shape = AttnShape {
                keys: n,
                d_model: d,
                heads,
                causal,
            };
            let mut out_cm = vec![0f32; b * n * d];
            let r = |o| Rows::candidate_major(&cm, 3 * d, o, n);
            attention(
                shape,
                Layout::CandidateMajor { per: n },
                0,
                r(0),
                r(d),
                r(2 * d),
                &mut out_cm,
            );
            let mut out_tm = vec![0f32; b * n * d];
            let r = |o| Rows::token_major(&tm, 3 * d, o, b);
            attention(
                shape,
                Layout::TokenMajor { batch: b },
                0,
                r(0),
                r(d),
                r(2 * d),
                &mut out_tm,
            );
            for c in 0..b {
                for t in 0..n {
                    assert_eq!(
                        out_cm[(c * n + t) * d..][..d],
                        out_tm[(t * b + c) * d..][..d]
                    );
                }
            }
        }
    }
}
