//! What the two packed GEMMs (`packed`, AVX-512; `packed_avx2`) share: the thread-local packing
//! buffers, the split of a product into tasks of row blocks by column panels, and how one depth
//! pass finishes its tiles. Each kernel supplies its tile sizes, its `W` packing and its block
//! ([`PackedKernel`]).

use std::cell::Cell;
use std::ops::Range;

use rayon::prelude::*;

use super::{Problem, SharedOut};
use crate::model::ops::Epilogue;

/// Products below this many multiply-adds run on the calling thread.
const PARALLEL_WORK: usize = 1 << 20;
/// Tasks per thread that the split along N aims for when there are few row blocks.
const TASKS_PER_THREAD: usize = 3;

thread_local! {
    /// Packed-`W` buffer of the calling thread, kept between calls (taken while in use, so a
    /// nested call on the same thread allocates its own).
    static W_BUF: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
    /// Packed-`X` buffer of each worker.
    pub(super) static X_BUF: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// Runs `f` on a 64-byte aligned slice of `len` floats from the thread-local `buf`.
pub(super) fn with_buf<R>(
    buf: &'static std::thread::LocalKey<Cell<Vec<f32>>>,
    len: usize,
    f: impl FnOnce(&mut [f32]) -> R,
) -> R {
    let mut v = buf.take();
    if v.len() < len + 16 {
        v = vec![0.0; len + 16];
    }
    let off = v.as_ptr().align_offset(64);
    let r = f(&mut v[off..off + len]);
    buf.set(v);
    r
}

/// How one depth pass finishes its tiles.
#[derive(Clone, Copy)]
pub(super) struct Finish<'a> {
    /// Bias of the tile's columns, added by the first pass only.
    pub bias: Option<&'a [f32]>,
    /// Add the value in `y` (later passes, or the `Accumulate` epilogue).
    pub load_y: bool,
    /// Apply GELU (last pass of the `Gelu` epilogue).
    pub gelu: bool,
}

impl<'a> Finish<'a> {
    /// The finish of the pass over depths `k0..k0 + kc` of `p`.
    pub fn of(p: &Problem<'a>, k0: usize, kc: usize) -> Finish<'a> {
        Finish {
            bias: p.bias.filter(|_| k0 == 0),
            load_y: k0 > 0 || p.epilogue == Epilogue::Accumulate,
            gelu: k0 + kc == p.k && p.epilogue == Epilogue::Gelu,
        }
    }
}

/// A packed GEMM kernel: its `W` panel width and how it packs a panel and computes a block.
pub(super) trait PackedKernel {
    /// Columns of a packed `W` panel (the register tile's width).
    const NR: usize;
    /// Rows of `y` per task.
    const MC: usize;

    /// Packs columns `j·NR..` of `W` into `panel` (`k·NR` floats).
    ///
    /// # Safety
    /// The kernel's CPU features are present; `gemm_nt_on` checked the bounds.
    unsafe fn pack_w_panel(p: &Problem<'_>, j: usize, panel: &mut [f32]);

    /// Rows `rows` by panels `panels` of `y`, all of `k`.
    ///
    /// # Safety
    /// As [`Self::pack_w_panel`]; `pw` holds every packed panel; no other thread writes this
    /// tile of `y`.
    unsafe fn block(
        p: &Problem<'_>,
        pw: &[f32],
        rows: Range<usize>,
        panels: Range<usize>,
        out: SharedOut,
        ldy: usize,
    );
}

/// `y = epilogue(x·wᵀ + b)` with kernel `K`: `W` packed once (in parallel for large products),
/// then tasks of row blocks by column panels, split along N too when there are few row blocks.
///
/// # Safety
/// `K`'s CPU features are present; `k > 0`; `gemm_nt_on` checked the bounds.
pub(super) unsafe fn gemm_nt<K: PackedKernel>(p: &Problem<'_>, y: &mut [f32], ldy: usize) {
    let (m, n, k) = (p.x.rows, p.n, p.k);
    let panels = n.div_ceil(K::NR);
    let threads = rayon::current_num_threads();
    let parallel = threads > 1 && m * n * k >= PARALLEL_WORK;
    let out = SharedOut(y.as_mut_ptr());
    with_buf(&W_BUF, panels * k * K::NR, |pw| {
        let pack = |(j, panel): (usize, &mut [f32])| {
            // SAFETY: forwarded from the caller; `panel` holds k·NR floats.
            unsafe { K::pack_w_panel(p, j, panel) }
        };
        if parallel {
            pw.par_chunks_mut(k * K::NR).enumerate().for_each(pack);
        } else {
            pw.chunks_mut(k * K::NR).enumerate().for_each(pack);
        }
        let pw = &*pw;
        let mblocks = m.div_ceil(K::MC);
        let nsplit = if parallel {
            (TASKS_PER_THREAD * threads)
                .div_ceil(mblocks)
                .clamp(1, panels.div_ceil(4))
        } else {
            1
        };
        let per = panels.div_ceil(nsplit);
        let ntiles = panels.div_ceil(per);
        let task = |t: usize| {
            let (mb, nt) = (t / ntiles, t % ntiles);
            let rows = mb * K::MC..m.min((mb + 1) * K::MC);
            let cols = nt * per..panels.min((nt + 1) * per);
            // SAFETY: as above; tasks cover disjoint (rows, panels) tiles of y.
            unsafe { K::block(p, pw, rows, cols, out, ldy) }
        };
        if parallel {
            (0..mblocks * ntiles).into_par_iter().for_each(task);
        } else {
            (0..mblocks * ntiles).for_each(task);
        }
    });
}
