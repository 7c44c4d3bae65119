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
    static X_BUF: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// Runs `f` on a 64-byte aligned slice of `len` floats from the thread-local `buf`.
fn with_buf<R>(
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
    /// The finish of the pass over depth steps `k0..k0 + kc` of the `depth` of `p`.
    pub fn of(p: &Problem<'a>, depth: usize, k0: usize, kc: usize) -> Finish<'a> {
        Finish {
            bias: p.bias.filter(|_| k0 == 0),
            load_y: k0 > 0 || p.epilogue == Epilogue::Accumulate,
            gelu: k0 + kc == depth && p.epilogue == Epilogue::Gelu,
        }
    }
}

/// A packed GEMM kernel: its tile and blocking sizes, how it packs panels, and its tile.
pub(super) trait PackedKernel {
    /// Rows of the register tile.
    const MR: usize;
    /// Floats per depth step in a packed `X` panel (`MR`, or more for alignment).
    const XP: usize;
    /// Columns of a packed `W` panel (the register tile's width).
    const NR: usize;
    /// Depth of one pass.
    const KC: usize;
    /// Rows of `y` per task.
    const MC: usize;
    /// `W` panels swept per row panel before the next row panel.
    const NCP: usize;

    /// Depth steps of a product over `k` (one per `k`, or per pair of `k` for pairwise dot
    /// products).
    fn depth(k: usize) -> usize {
        k
    }

    /// Packs columns `j·NR..` of `W` into `panel` (`depth·NR` floats).
    ///
    /// # Safety
    /// The kernel's CPU features are present; `gemm_nt_on` checked the bounds.
    unsafe fn pack_w_panel(p: &Problem<'_>, j: usize, panel: &mut [f32]);

    /// Packs rows `r0..r0 + mr` (zero up to `MR`), depth steps `k0..k0 + kc` of `X` into `dst`
    /// (`kc·XP` floats).
    ///
    /// # Safety
    /// As [`Self::pack_w_panel`].
    unsafe fn pack_x_panel(
        p: &Problem<'_>,
        r0: usize,
        mr: usize,
        k0: usize,
        kc: usize,
        dst: &mut [f32],
    );

    /// One tile: `c[i][j] (+)= Σ_kk a[kk][i] · b[kk][j]`, finished by `fin`, for `i < rows`,
    /// `j < cols`.
    ///
    /// # Safety
    /// As [`Self::pack_w_panel`]; `a` holds `kc·XP` and `b` (64-byte aligned) `kc·NR` floats;
    /// `rows × cols` outputs `ldy` apart from `c` are writable.
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile(
        kc: usize,
        a: *const f32,
        b: *const f32,
        c: *mut f32,
        ldy: usize,
        rows: usize,
        cols: usize,
        fin: Finish<'_>,
    );
}

/// Rows `rows` (at most `K::MC`) by panels `panels` of `y`, all of `k`: per depth pass, the
/// rows packed into panels, then `W` panels `NCP` at a time (their slices stay in L2), each
/// row panel (in L1) meeting every one of them.
///
/// # Safety
/// `K`'s CPU features are present; bounds as checked by `gemm_nt_on`; `pw` holds every packed
/// panel; no other thread writes this tile of `y`.
unsafe fn block<K: PackedKernel>(
    p: &Problem<'_>,
    pw: &[f32],
    rows: Range<usize>,
    panels: Range<usize>,
    out: SharedOut,
    ldy: usize,
) {
    let (n, k) = (p.n, K::depth(p.k));
    let (mr, nr, kcap, xp) = (K::MR, K::NR, K::KC, K::XP);
    let mpanels = rows.len().div_ceil(mr);
    with_buf(&X_BUF, mpanels * kcap * xp, |px| {
        for k0 in (0..k).step_by(kcap) {
            let kc = kcap.min(k - k0);
            let fin = Finish::of(p, k, k0, kc);
            for (ip, dst) in px.chunks_mut(kcap * xp).take(mpanels).enumerate() {
                let r0 = rows.start + ip * mr;
                // SAFETY: rows r0..r0+mr of x hold depths k0..k0+kc; dst holds kc·XP.
                unsafe { K::pack_x_panel(p, r0, mr.min(rows.end - r0), k0, kc, dst) };
            }
            for nb in panels.clone().step_by(K::NCP) {
                for ip in 0..mpanels {
                    let r0 = rows.start + ip * mr;
                    let a = px[ip * kcap * xp..].as_ptr();
                    for jp in nb..panels.end.min(nb + K::NCP) {
                        let b = pw[jp * k * nr + k0 * nr..].as_ptr();
                        let cols = nr.min(n - jp * nr);
                        let fin = Finish {
                            bias: fin.bias.map(|b| &b[jp * nr..]),
                            ..fin
                        };
                        // SAFETY: a and b hold kc packed steps; the tile (r0.., jp·NR..) of
                        // mr × cols outputs lies in y and belongs to this task.
                        unsafe {
                            let c = out.0.add(r0 * ldy + jp * nr);
                            K::tile(kc, a, b, c, ldy, mr.min(rows.end - r0), cols, fin);
                        }
                    }
                }
            }
        }
    });
}

/// `y = epilogue(x·wᵀ + b)` with kernel `K`: `W` packed once (in parallel for large products),
/// then [`gemm_nt_packed`].
///
/// # Safety
/// `K`'s CPU features are present; `k > 0`; `gemm_nt_on` checked the bounds.
pub(super) unsafe fn gemm_nt<K: PackedKernel>(p: &Problem<'_>, y: &mut [f32], ldy: usize) {
    let (m, n, k) = (p.x.rows, p.n, K::depth(p.k));
    let panels = n.div_ceil(K::NR);
    let parallel = crate::cpu::threads() > 1 && m * n * p.k >= PARALLEL_WORK;
    with_buf(&W_BUF, panels * k * K::NR, |pw| {
        let pack = |(j, panel): (usize, &mut [f32])| {
            // SAFETY: forwarded from the caller; `panel` holds depth·NR floats.
            unsafe { K::pack_w_panel(p, j, panel) }
        };
        if parallel {
            pw.par_chunks_mut(k * K::NR).enumerate().for_each(pack);
        } else {
            pw.chunks_mut(k * K::NR).enumerate().for_each(pack);
        }
        // SAFETY: forwarded; `pw` holds every panel.
        unsafe { gemm_nt_packed::<K>(p, pw, y, ldy) }
    });
}

/// Packs all of `W` (`n` rows of `k`) for kernel `K`, once, into a buffer whose panels start
/// 64-byte aligned; [`gemm_nt_packed`] reads it.
///
/// # Safety
/// `K`'s CPU features are present; `w` holds `n·k` values; `k > 0`.
pub(super) unsafe fn pack_all<K: PackedKernel>(p: &Problem<'_>) -> Aligned {
    let len = p.n.div_ceil(K::NR) * K::depth(p.k) * K::NR;
    let mut buf = Aligned::zeroed(len);
    for (j, panel) in buf.as_mut().chunks_mut(K::depth(p.k) * K::NR).enumerate() {
        // SAFETY: forwarded; `panel` holds depth·NR floats.
        unsafe { K::pack_w_panel(p, j, panel) };
    }
    buf
}

/// Floats whose start is 64-byte aligned (packed panels, read with aligned loads).
#[derive(Debug, Clone)]
pub(crate) struct Aligned {
    data: Vec<f32>,
    off: usize,
    len: usize,
}

impl Aligned {
    fn zeroed(len: usize) -> Aligned {
        let data = vec![0f32; len + 16];
        let off = data.as_ptr().align_offset(64);
        Aligned { data, off, len }
    }

    /// The floats.
    pub(super) fn as_slice(&self) -> &[f32] {
        &self.data[self.off..self.off + self.len]
    }

    fn as_mut(&mut self) -> &mut [f32] {
        &mut self.data[self.off..self.off + self.len]
    }
}

/// `y = epilogue(x·wᵀ + b)` with kernel `K` over `W` packed in `pw` (every panel, 64-byte
/// aligned): tasks of row blocks by column panels, split along N too when there are few row
/// blocks.
///
/// # Safety
/// `K`'s CPU features are present; `k > 0`; `gemm_nt_on` checked the bounds; `pw` holds
/// `K`'s packing of all of `W`.
pub(super) unsafe fn gemm_nt_packed<K: PackedKernel>(
    p: &Problem<'_>,
    pw: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    let (m, n) = (p.x.rows, p.n);
    let panels = n.div_ceil(K::NR);
    assert!(
        pw.len() >= panels * K::depth(p.k) * K::NR,
        "packed W too short"
    );
    let threads = crate::cpu::threads();
    let parallel = threads > 1 && m * n * p.k >= PARALLEL_WORK;
    let out = SharedOut(y.as_mut_ptr());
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
        unsafe { block::<K>(p, pw, rows, cols, out, ldy) }
    };
    if parallel {
        (0..mblocks * ntiles).into_par_iter().for_each(task);
    } else {
        (0..mblocks * ntiles).for_each(task);
    }
}
