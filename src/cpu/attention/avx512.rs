//! The full attention of whole candidates on AVX-512: per candidate and head, sixteen queries
//! in the vector lanes. A head's query columns are transposed in registers (16×16 blocks), so
//! each key's scores for all sixteen queries are one chain of FMAs over the head's columns,
//! the softmax over the keys is lane-wise, and each query's output is a weighted sum of value
//! vectors. The same function as `attend_candidates_generic`, in fused multiply-adds.

use core::arch::x86_64::*;

use super::{Job, LANES, Layout, softmax_lanes};
use crate::cpu::avx512::transpose16;

/// Keys scored in one pass over a head's columns (independent accumulators).
const KEY_GROUP: usize = 8;
/// Output vectors of a head accumulated in one pass over the keys.
const OUT_GROUP: usize = 4;

/// Whether [`attend_candidates`] takes this job: full attention, heads of whole vectors.
pub(super) fn fits(job: &Job<'_>) -> bool {
    let s = job.s;
    !s.causal && s.heads > 0 && (s.d_model / s.heads).is_multiple_of(LANES) && s.keys > 0
}

/// The attention of candidates `first_cand..` (every query of each; candidate-major rows in
/// `out`).
///
/// # Safety
/// The CPU has AVX-512F; `fits(&job)`; the operands hold every row the job names.
#[target_feature(enable = "avx512f,avx2,fma")]
pub(super) unsafe fn attend_candidates(job: Job<'_>, first_cand: usize, out: &mut [f32]) {
    let Job { s, layout, q, k, v } = job;
    let Layout::CandidateMajor { per } = layout else {
        unreachable!("attend_candidates runs candidate-major layouts only");
    };
    let (d, hd, nk) = (s.d_model, s.d_model / s.heads, s.keys);
    let scale = _mm512_set1_ps(1.0 / (hd as f32).sqrt());
    let mut qt = vec![_mm512_setzero_ps(); hd];
    let mut st = vec![[0f32; LANES]; nk];
    let mut keys: Vec<&[f32]> = vec![&[]; nk];
    let mut values: Vec<&[f32]> = vec![&[]; nk];
    for (n, o) in out.chunks_mut(per * d).enumerate() {
        let b = first_cand + n;
        for j in 0..nk {
            keys[j] = &k.get(b, j)[..d];
            values[j] = &v.get(b, j)[..d];
        }
        let nq = o.len() / d;
        for g in (0..nq).step_by(LANES) {
            let lanes = LANES.min(nq - g);
            // The group's query rows (no allocation per candidate: one array on the stack).
            let rows: [Option<&[f32]>; LANES] =
                std::array::from_fn(|l| (l < lanes).then(|| &q.get(b, g + l)[..d]));
            for h in 0..s.heads {
                let c0 = h * hd;
                for cb in (0..hd).step_by(LANES) {
                    let block = std::array::from_fn(|l| match rows[l] {
                        // SAFETY: c0 + cb + 16 ≤ d, the row's length.
                        Some(r) => unsafe { _mm512_loadu_ps(r[c0 + cb..].as_ptr()) },
                        None => _mm512_setzero_ps(),
                    });
                    qt[cb..cb + LANES].copy_from_slice(&transpose16(block));
                }
                scores(&qt, &keys, c0, scale, &mut st);
                softmax_lanes(&mut st);
                // SAFETY: hd is a multiple of 16 (`fits`); the value rows hold d floats and `o`
                // the candidate's rows.
                unsafe { weighted_sums(&st, &values, (g, lanes), (c0, hd, d), o) };
            }
        }
    }
}

/// `st[j][l] = scale · Σ_c qt[c][l] · keys[j][c0 + c]` for every key `j`, [`KEY_GROUP`] keys
/// at a time (a shorter group for the last few).
#[target_feature(enable = "avx512f,avx2,fma")]
#[inline]
fn scores(qt: &[__m512], keys: &[&[f32]], c0: usize, scale: __m512, st: &mut [[f32; LANES]]) {
    let mut j0 = 0;
    while j0 < keys.len() {
        let rest = &keys[j0..];
        let out = &mut st[j0..];
        j0 += match rest.len() {
            1 => score_group::<1>(qt, rest, c0, scale, out),
            2 => score_group::<2>(qt, rest, c0, scale, out),
            3 => score_group::<3>(qt, rest, c0, scale, out),
            4 => score_group::<4>(qt, rest, c0, scale, out),
            5 | 6 => score_group::<6>(qt, rest, c0, scale, out),
            _ => score_group::<KEY_GROUP>(qt, rest, c0, scale, out),
        };
    }
}

/// The scores of the first `min(G, keys.len())` keys (a group past the last key scores it
/// again and drops the copies); returns how many it wrote.
#[target_feature(enable = "avx512f,avx2,fma")]
#[inline]
fn score_group<const G: usize>(
    qt: &[__m512],
    keys: &[&[f32]],
    c0: usize,
    scale: __m512,
    st: &mut [[f32; LANES]],
) -> usize {
    let (hd, n) = (qt.len(), G.min(keys.len()));
    let kg: [*const f32; G] = std::array::from_fn(|u| keys[u.min(n - 1)][c0..c0 + hd].as_ptr());
    let mut acc = [_mm512_setzero_ps(); G];
    for (c, qc) in qt.iter().enumerate() {
        for u in 0..G {
            // SAFETY: c < hd, and each key pointer starts hd floats of its row.
            let kc = unsafe { *kg[u].add(c) };
            acc[u] = _mm512_fmadd_ps(*qc, _mm512_set1_ps(kc), acc[u]);
        }
    }
    for u in 0..n {
        // SAFETY: st[u] holds 16 floats.
        unsafe { _mm512_storeu_ps(st[u].as_mut_ptr(), _mm512_mul_ps(acc[u], scale)) };
    }
    n
}

/// Queries' outputs in [`weighted_sums`]: this many at a time, each with up to
/// [`OUT_GROUP`] vectors of its row (independent accumulators that stay in registers).
const QUERY_GROUP: usize = 4;

/// `o[(g + l)·d + c0 + i] = Σ_j st[j][l] · values[j][c0 + i]` for the `lanes` queries from
/// `g` and the `hd` columns from `c0`.
///
/// # Safety
/// The CPU has AVX-512F; `hd` is a multiple of 16; every value row holds `c0 + hd` floats and
/// `o` the `lanes` rows of width `d` from row `g`.
#[target_feature(enable = "avx512f,avx2,fma")]
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn weighted_sums(
    st: &[[f32; LANES]],
    values: &[&[f32]],
    (g, lanes): (usize, usize),
    (c0, hd, d): (usize, usize, usize),
    o: &mut [f32],
) {
    for l0 in (0..lanes).step_by(QUERY_GROUP) {
        let rows = QUERY_GROUP.min(lanes - l0);
        let dst: [*mut f32; QUERY_GROUP] =
            std::array::from_fn(|q| o[(g + l0 + q.min(rows - 1)) * d + c0..].as_mut_ptr());
        let mut cb = 0;
        while cb < hd {
            let at = (l0, rows, c0 + cb);
            // SAFETY (all four): the vectors summed lie within the value rows and `o`'s rows.
            cb += LANES
                * match (hd - cb) / LANES {
                    1 => unsafe { sum_vectors::<1>(st, values, at, dst.map(|p| p.add(cb))) },
                    2 => unsafe { sum_vectors::<2>(st, values, at, dst.map(|p| p.add(cb))) },
                    3 => unsafe { sum_vectors::<3>(st, values, at, dst.map(|p| p.add(cb))) },
                    _ => unsafe {
                        sum_vectors::<OUT_GROUP>(st, values, at, dst.map(|p| p.add(cb)))
                    },
                };
        }
    }
}

/// `V` vectors from column `col` of [`weighted_sums`] for [`QUERY_GROUP`] queries from lane
/// `l0` (`rows` of them real: the others repeat the last and are not stored); returns `V`.
///
/// # Safety
/// The CPU has AVX-512F; every value row holds `col + 16·V` floats and each of the first
/// `rows` pointers of `dst` `16·V`.
#[target_feature(enable = "avx512f,avx2,fma")]
#[inline]
unsafe fn sum_vectors<const V: usize>(
    st: &[[f32; LANES]],
    values: &[&[f32]],
    (l0, rows, col): (usize, usize, usize),
    dst: [*mut f32; QUERY_GROUP],
) -> usize {
    let lane: [usize; QUERY_GROUP] = std::array::from_fn(|q| l0 + q.min(rows - 1));
    let mut acc = [[_mm512_setzero_ps(); V]; QUERY_GROUP];
    for (w, vj) in st.iter().zip(values) {
        let src = vj[col..col + V * LANES].as_ptr();
        // SAFETY: vector u < V of `src` lies in the value row.
        let vv: [__m512; V] =
            std::array::from_fn(|u| unsafe { _mm512_loadu_ps(src.add(u * LANES)) });
        for (q, a) in acc.iter_mut().enumerate() {
            let p = _mm512_set1_ps(w[lane[q]]);
            for u in 0..V {
                a[u] = _mm512_fmadd_ps(p, vv[u], a[u]);
            }
        }
    }
    for (q, a) in acc.iter().enumerate().take(rows) {
        for (u, v) in a.iter().enumerate() {
            // SAFETY: vector u < V of the query's destination lies in its output row.
            unsafe { _mm512_storeu_ps(dst[q].add(u * LANES), *v) };
        }
    }
    V
}
