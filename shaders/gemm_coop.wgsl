// gemm_coop: Y = epilogue(X·Wᵀ + b) on cooperative matrices (the tensor cores of an NVIDIA GPU):
// 16×16×16 products of f16 operands into f32 accumulators.
//
// Not a shader on its own: `src/gpu/gemm.rs` appends it to the f16-weight form of gemm.wgsl
// (whose `Params`, bindings, `x_at`, `w_at`, `mask_k` and `store` it uses) with the
// `wgpu_cooperative_matrix` extension enabled. The host takes it only where the adapter
// reports a subgroup-scope 16×16×16 f16 × f16 → f32 configuration, runs 32-wide subgroups
// (8 per workgroup here) and the caller asked for it; never by default.
//
// A workgroup computes a 64 × 128 output tile: subgroup s owns rows 32·(s / 4).. and columns
// 32·(s % 4).., four 16×16 accumulators. Depth is staged 32 at a time in workgroup memory as
// f16 (X rounded from f32 there, W already f16), row-major along depth with rows COOP_LD
// values apart, two buffers per operand so that one barrier per stage suffices (the next
// stage is read into registers while this one is multiplied). A tile's accumulators leave
// through a 16×16 f32 patch of workgroup memory per subgroup, to `store` (bias, epilogue,
// bounds), one accumulator at a time. A folded norm (gemm.wgsl) is applied there too: its
// moments come from the f32 values before their rounding to f16.

// Staged row length in f16: 32 depths and 8 of padding (rows 80 bytes apart: 16-byte aligned
// for the matrix loads, and consecutive rows start in different banks).
const COOP_LD: u32 = 40u;
const COOP_ROWS: u32 = 64u;
const COOP_COLS: u32 = 128u;
var<workgroup> coop_x: array<f16, 5120>; // [buffer][COOP_ROWS][COOP_LD]
var<workgroup> coop_w: array<f16, 10240>; // [buffer][COOP_COLS][COOP_LD]
var<workgroup> coop_out: array<f32, 2048>; // [subgroup][16][16]

// Depths 4·kv.. of X row `row` less `shift` (in f32, for the folded norm's moments) or of W
// row `col` in f16, zero past k.
fn coop_x_at(row: u32, kv: u32, shift: f32) -> vec4<f32> {
    if kv >= (p.k + 3u) / 4u {
        return vec4<f32>(0.0);
    }
    return mask_k(x_at(row, kv) - vec4<f32>(shift), kv);
}

fn coop_w_at(col: u32, kv: u32) -> vec4<f16> {
    if kv >= (p.k + 3u) / 4u {
        return vec4<f16>(0.0h);
    }
    return vec4<f16>(mask_k(w_at(col, kv), kv));
}

// One stage's share of an invocation: vec4 number `li + 256·j` of the X tile (64 rows × 8) and
// of the W tile (128 rows × 8), row `e / 8`, depth vec4 `e % 8`; and the moments of its two X
// vec4s (rows li / 8 and 32 + li / 8) for a folded norm.
struct CoopStage {
    x: array<vec4<f16>, 2>,
    w: array<vec4<f16>, 4>,
    m: array<vec2<f32>, 2>,
}

fn coop_read(row0: u32, col0: u32, stage: u32, li: u32, shift: array<f32, 2>) -> CoopStage {
    var s: CoopStage;
    for (var j = 0u; j < 2u; j++) {
        let e = li + 256u * j;
        let v = coop_x_at(row0 + e / 8u, stage * 8u + e % 8u, shift[j]);
        s.x[j] = vec4<f16>(v);
        s.m[j] = moments(v);
    }
    for (var j = 0u; j < 4u; j++) {
        let e = li + 256u * j;
        s.w[j] = coop_w_at(col0 + e / 8u, stage * 8u + e % 8u);
    }
    return s;
}

fn coop_put(buffer: u32, li: u32, s: CoopStage) {
    for (var j = 0u; j < 2u; j++) {
        let e = li + 256u * j;
        let at = (buffer * COOP_ROWS + e / 8u) * COOP_LD + 4u * (e % 8u);
        for (var i = 0u; i < 4u; i++) {
            coop_x[at + i] = s.x[j][i];
        }
    }
    for (var j = 0u; j < 4u; j++) {
        let e = li + 256u * j;
        let at = (buffer * COOP_COLS + e / 8u) * COOP_LD + 4u * (e % 8u);
        for (var i = 0u; i < 4u; i++) {
            coop_w[at + i] = s.w[j][i];
        }
    }
}

// Hands accumulator `c` (tile rows r.. from row0, columns c0.. of the output) to `store`
// through subgroup `sg`'s patch of workgroup memory. Every invocation of the workgroup calls
// it (the barriers).
fn coop_emit(c: coop_mat16x16<f32, C>, sg: u32, lane: u32, row0: u32, r: u32, c0: u32) {
    coopStoreT(c, &coop_out[sg * 256u], 16u);
    workgroupBarrier();
    for (var e = lane; e < 256u; e += 32u) {
        let tr = r + e / 16u;
        let col = c0 + e % 16u;
        store(row0 + tr, col, normed(coop_out[sg * 256u + e], tr, col));
    }
    workgroupBarrier();
}

@compute @workgroup_size(256)
fn gemm_coop(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
    @builtin(subgroup_id) sg: u32,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let row0 = wg.y * COOP_ROWS;
    let col0 = wg.x * COOP_COLS;
    let stages = ((p.k + 3u) / 4u + 7u) / 8u;
    let wr = (sg / 4u) * 32u;
    let wc = (sg % 4u) * 32u;
    var c00 = coop_mat16x16<f32, C>();
    var c01 = coop_mat16x16<f32, C>();
    var c10 = coop_mat16x16<f32, C>();
    var c11 = coop_mat16x16<f32, C>();
    let shift = array<f32, 2>(shift_of(row0 + li / 8u), shift_of(row0 + 32u + li / 8u));
    var st = coop_read(row0, col0, 0u, li, shift);
    var mom = st.m;
    coop_put(0u, li, st);
    workgroupBarrier();
    for (var t = 0u; t < stages; t++) {
        let cur = t % 2u;
        let next = t + 1u < stages;
        if next {
            st = coop_read(row0, col0, t + 1u, li, shift);
            mom[0] += st.m[0];
            mom[1] += st.m[1];
        }
        let xa = cur * COOP_ROWS * COOP_LD;
        let wb = cur * COOP_COLS * COOP_LD;
        for (var kk = 0u; kk < 32u; kk += 16u) {
            let a0 = coopLoadT<coop_mat16x16<f16, A>>(&coop_x[xa + wr * COOP_LD + kk], COOP_LD);
            let a1 = coopLoadT<coop_mat16x16<f16, A>>(&coop_x[xa + (wr + 16u) * COOP_LD + kk], COOP_LD);
            let b0 = coopLoad<coop_mat16x16<f16, B>>(&coop_w[wb + wc * COOP_LD + kk], COOP_LD);
            let b1 = coopLoad<coop_mat16x16<f16, B>>(&coop_w[wb + (wc + 16u) * COOP_LD + kk], COOP_LD);
            c00 = coopMultiplyAdd(a0, b0, c00);
            c01 = coopMultiplyAdd(a0, b1, c01);
            c10 = coopMultiplyAdd(a1, b0, c10);
            c11 = coopMultiplyAdd(a1, b1, c11);
        }
        if next {
            coop_put(1u - cur, li, st);
        }
        workgroupBarrier();
    }
    if p.norm != 0u {
        // Share li % 8 of rows li / 8 and 32 + li / 8.
        norm_parts[(li % 8u) * 64u + li / 8u] = mom[0];
        norm_parts[(li % 8u) * 64u + 32u + li / 8u] = mom[1];
        settle_norm(li, 64u, 8u);
    }
    coop_emit(c00, sg, lane, row0, wr, col0 + wc);
    coop_emit(c01, sg, lane, row0, wr, col0 + wc + 16u);
    coop_emit(c10, sg, lane, row0, wr + 16u, col0 + wc);
    coop_emit(c11, sg, lane, row0, wr + 16u, col0 + wc + 16u);
}
