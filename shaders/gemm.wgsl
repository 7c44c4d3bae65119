// Y = epilogue(X·Wᵀ + b): the one matrix product of the GPU path.
//
// X is `m × k` (row `r` starts at vec4 `x_off + r·ldx`), W is PyTorch's `[out, in]` layout,
// `n × k` (row `c` starts at vec4 `w_off + c·ldw`), so both operands are contiguous along k
// and are read as vec4. Row strides and offsets are in vec4 units (the host pads rows to a
// multiple of 4); k itself may be anything: lanes past k are masked to zero. Y is scalar with
// its own row stride and column offset, so a product can write into a column slice.
//
// Epilogues: 0 store, 1 exact-erf GELU, 2 accumulate into Y (residual connection); the bias
// (optional) is added before the epilogue.
//
// Output rows through a map (`y_per` ≠ 0): product row r, in group g = r / y_per at position
// i = r % y_per, is written to row g·y_group + y_first + i of Y and takes bias row i (rows
// `bias_ld` apart: a per-position table such as a positional encoding folded into the bias),
// so that a product lands straight in its rows of a larger sequence without a copy.
//
// A norm folded in (all kernels but `gemm_direct`; `norm` 1 LayerNorm, 2 RMSNorm): Y =
// epilogue(norm(X)·Wᵀ + b) in one dispatch, the norm's scale folded into W and its shift into
// the bias on the host (`src/gpu/weights.rs`): with W' = W·diag(γ), c2 = b + W·β and
// c1 = W'·1 (at `c1_off` of the bias buffer), LayerNorm's product is
// rstd·((X − s)·W'ᵀ − (μ − s)·c1) + c2 and RMSNorm's rstd·(X·W'ᵀ) + c2. The row statistics
// come from the X values the workgroup stages anyway (each stager sums its share; the shares
// meet in workgroup memory after the depth loop), so the fold reads nothing twice. `s`, the
// row's first value, is taken off every staged LayerNorm input: with it neither the variance
// (E[(x − s)²] − (μ − s)²) nor the product carries the row's mean through a cancellation.
//
// Five kernels share this file: `gemm_large` (128×128 tiles, 8×8 outputs per invocation) and
// `gemm_tiled` (64×64, 4×4) stage tiles through workgroup memory (for GPUs: the large tile where
// its grid fills the device, the small one where it would not); `gemm_few_rows` (m ≤ 64) and
// `gemm_few_cols` (n ≤ 8) split the depth across invocations instead (for GPUs, products too
// narrow to tile); `gemm_direct` reads global memory without barriers (for CPU adapters such as
// lavapipe, where barriers are expensive). All but `gemm_direct` can take a folded norm.

struct Params {
    m: u32,
    n: u32,
    k: u32,
    ldx: u32,
    x_off: u32,
    ldw: u32,
    w_off: u32,
    ldy: u32,
    y_off: u32,
    b_off: u32,
    epilogue: u32,
    has_bias: u32,
    norm: u32,
    eps: f32,
    c1_off: u32,
    y_per: u32,
    y_group: u32,
    y_first: u32,
    bias_ld: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

const EPILOGUE_GELU: u32 = 1u;
const EPILOGUE_ACCUMULATE: u32 = 2u;
const NORM_LAYER: u32 = 1u;
const NORM_RMS: u32 = 2u;

// erf(a) for a = |v| < 3.92: a degree-7 polynomial in t = a − ERF_CENTRE[i] on the interval
// [i/2, (i + 1)/2) that holds a (the last ends at 3.92); ERF_COEF[8k + i] is the coefficient of
// tᵏ on interval i. The table of `erf` in src/cpu/gelu.rs (the CPU path), so that both paths
// compute one function: polynomials only, no division, no exponential.
const ERF_CENTRE = array<f32, 8>(0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.25, 3.71);
const ERF_COEF = array<f32, 64>(
    0.2763264, 0.71115565, 0.92290014, 0.9866717, 0.9985373, 0.9998994, 0.9999957, 0.9999998,
    1.0600141, 0.64293104, 0.23652112, 0.052774996, 0.0071423193, 0.0005862773, 2.9189012e-5, 1.1879054e-6,
    -0.26500285, -0.48220068, -0.2956532, -0.09235813, -0.016072553, -0.0016134542, -9.630745e-5, -5.481247e-8,
    -0.30917057, 0.02679096, 0.16753562, 0.090157375, 0.0217245, 0.0027603807, 0.00019581261, 1.0504673e-5,
    0.12693122, 0.15075648, -0.006085709, -0.048043896, -0.019011604, -0.0032197344, -0.0002401497, -0.00021538061,
    0.08003863, -0.05328867, -0.047179084, 0.0066188257, 0.010660414, 0.0027562797, 0.00031362948, 2.3559165e-5,
    -0.039310906, -0.027322728, 0.020174518, 0.008485948, -0.00348033, -0.002015056, -0.00069451035, 0.0025322202,
    -0.015824044, 0.018479401, 0.0036831382, -0.0059361206, -0.00072449347, 0.00063590583, 0.00017359096, 2.0962223e-5,
);
// Past this, 1 − erf(a) < 3.4e-8: erf rounds to ±1 within the error budget.
const ERF_ONE: f32 = 3.92;

// erf with an absolute error below 6e-8 over all f32 (checked against f64 in src/gpu/gemm.rs),
// Horner steps in fma.
fn erf(v: f32) -> f32 {
    let a = abs(v);
    if !(a < ERF_ONE) {
        return sign(v);
    }
    let i = min(u32(a + a), 7u);
    let t = a - ERF_CENTRE[i];
    var p = ERF_COEF[56u + i];
    for (var k = 6i; k >= 0i; k--) {
        p = fma(p, t, ERF_COEF[u32(k) * 8u + i]);
    }
    return sign(v) * abs(p);
}

// Exact GELU: 0.5·v·(1 + erf(v/√2)), as the CPU path computes it.
fn gelu(v: f32) -> f32 {
    return 0.5 * v * (1.0 + erf(v * 0.70710678118654752));
}

// Applies bias and epilogue to one output and stores it; outputs outside m × n are dropped.
fn store(row: u32, col: u32, acc: f32) {
    if row >= p.m || col >= p.n {
        return;
    }
    var out_row = row;
    var bias_row = 0u;
    if p.y_per != 0u {
        bias_row = row % p.y_per;
        out_row = (row / p.y_per) * p.y_group + p.y_first + bias_row;
    }
    var v = acc;
    if p.has_bias != 0u {
        v += bias[p.b_off + bias_row * p.bias_ld + col];
    }
    let i = p.y_off + out_row * p.ldy + col;
    if p.epilogue == EPILOGUE_GELU {
        y[i] = gelu(v);
    } else if p.epilogue == EPILOGUE_ACCUMULATE {
        y[i] = y[i] + v;
    } else {
        y[i] = v;
    }
}

// Zeroes the lanes of vec4 number `kv` of a row that lie at or past k.
fn mask_k(v: vec4<f32>, kv: u32) -> vec4<f32> {
    let lane = vec4<u32>(kv * 4u) + vec4<u32>(0u, 1u, 2u, 3u);
    return select(vec4<f32>(0.0), v, lane < vec4<u32>(p.k));
}

// Row reads are clamped to the last row (the result is dropped by `store`), so the inner loops
// need no bounds checks; only the k tail is masked.
fn x_at(row: u32, kv: u32) -> vec4<f32> {
    return x[p.x_off + min(row, p.m - 1u) * p.ldx + kv];
}

fn w_at(col: u32, kv: u32) -> vec4<f32> {
    return w[p.w_off + min(col, p.n - 1u) * p.ldw + kv];
}

// Depths 4·kv.. of X row `row` (less `shift`) and of W row `col` for a tiled kernel's
// staging: zero past k.
struct Stage {
    x: vec4<f32>,
    w: vec4<f32>,
}

fn stage_at(row: u32, col: u32, kv: u32, shift: f32) -> Stage {
    if kv >= (p.k + 3u) / 4u {
        return Stage(vec4<f32>(0.0), vec4<f32>(0.0));
    }
    return Stage(mask_k(x_at(row, kv) - vec4<f32>(shift), kv), mask_k(w_at(col, kv), kv));
}

// ---- A folded norm's row statistics (see the top of the file) ----

// What a LayerNorm input row is staged less of: its first value (0 for the other modes).
fn shift_of(row: u32) -> f32 {
    if p.norm == NORM_LAYER {
        return x_at(row, 0u).x;
    }
    return 0.0;
}

// Sum and sum of squares of four staged values.
fn moments(v: vec4<f32>) -> vec2<f32> {
    return vec2<f32>(dot(v, vec4<f32>(1.0)), dot(v, v));
}

// Each stager's moments of its share of a tile row, at [share·rows + row]; then per tile row
// (mean of the shifted values, 1/sqrt(var + eps)), or (0, 1/sqrt(mean square + eps)).
var<workgroup> norm_parts: array<vec2<f32>, 512>;
var<workgroup> norm_rows: array<vec2<f32>, 128>;

// Merges the `shares` moments of each of the tile's `rows` rows into `norm_rows`. Called by
// every invocation (the barriers) after it stored its moments, only where `p.norm` is set.
fn settle_norm(li: u32, rows: u32, shares: u32) {
    workgroupBarrier();
    if li < rows {
        var m = vec2<f32>(0.0);
        for (var j = 0u; j < shares; j++) {
            m += norm_parts[j * rows + li];
        }
        let n = f32(p.k);
        let mean = m.x / n;
        if p.norm == NORM_RMS {
            norm_rows[li] = vec2<f32>(0.0, 1.0 / sqrt(m.y / n + p.eps));
        } else {
            let var_ = max(m.y / n - mean * mean, 0.0);
            norm_rows[li] = vec2<f32>(mean, 1.0 / sqrt(var_ + p.eps));
        }
    }
    workgroupBarrier();
}

// The product of tile row `r` and column `col` with the folded norm applied (as is without).
fn normed(acc: f32, r: u32, col: u32) -> f32 {
    if p.norm == 0u {
        return acc;
    }
    let s = norm_rows[r];
    if p.norm == NORM_RMS {
        return s.y * acc;
    }
    return s.y * (acc - s.x * bias[p.c1_off + min(col, p.n - 1u)]);
}

// ---- The tiled kernels (for GPUs): 16×16 invocations over a square output tile ----
//
// Each stage stages a depth slice of the tile's X rows and W rows in workgroup memory k-major
// (`[depth][row]`, rows packed four to a vec4), so the inner loop reads one vec4 of X rows and
// one of W columns per depth and invocation: the X read is the same for the 16 invocations of a
// row of the workgroup (a broadcast), the W read 16 consecutive vec4s (no bank conflicts), and
// every multiply-add is an `fma` of a broadcast X value by a W vec4. Staging writes scalars
// transposed at consecutive addresses (again conflict-free). Two buffers per operand: the next
// stage is read from global memory into registers while this one is computed, so one barrier
// per stage suffices.

// gemm_tiled: a 64×64 tile, 4×4 outputs per invocation (rows 4·ty.., columns 4·tx..), depth
// staged 16 at a time (one vec4 of each operand per invocation per stage).
const T64_KV: u32 = 4u; // vec4s of depth per stage
var<workgroup> xs: array<array<vec4<f32>, 16>, 32>; // [buffer·16 + depth][row / 4]
var<workgroup> ws: array<array<vec4<f32>, 16>, 32>;

// Stores a staged pair of vec4s (depths 4·kv.. of tile row `row`) at depth slots d0.. .
fn stage64(d0: u32, row: u32, st: Stage) {
    for (var j = 0u; j < 4u; j++) {
        xs[d0 + j][row / 4u][row % 4u] = st.x[j];
        ws[d0 + j][row / 4u][row % 4u] = st.w[j];
    }
}

@compute @workgroup_size(16, 16)
fn gemm_tiled(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let row0 = wg.y * 64u;
    let col0 = wg.x * 64u;
    let kvecs = (p.k + 3u) / 4u;
    let stages = (kvecs + T64_KV - 1u) / T64_KV;
    // This invocation stages tile row li % 64, depth vec4 li / 64 of each stage.
    let srow = li % 64u;
    let skv = li / 64u;
    let shift = shift_of(row0 + srow);
    var st = stage_at(row0 + srow, col0 + srow, skv, shift);
    var mom = moments(st.x);
    stage64(4u * skv, srow, st);
    workgroupBarrier();
    var acc: array<vec4<f32>, 4>;
    for (var t = 0u; t < stages; t++) {
        let cur = (t % 2u) * 16u;
        let next = t + 1u < stages;
        if next {
            st = stage_at(row0 + srow, col0 + srow, (t + 1u) * T64_KV + skv, shift);
            mom += moments(st.x);
        }
        for (var d = 0u; d < 16u; d++) {
            let a = xs[cur + d][lid.y];
            let b = ws[cur + d][lid.x];
            for (var i = 0u; i < 4u; i++) {
                acc[i] = fma(vec4<f32>(a[i]), b, acc[i]);
            }
        }
        if next {
            stage64(16u - cur + 4u * skv, srow, st);
        }
        workgroupBarrier();
    }
    if p.norm != 0u {
        norm_parts[li] = mom;
        settle_norm(li, 64u, 4u);
    }
    for (var i = 0u; i < 4u; i++) {
        let r = 4u * lid.y + i;
        for (var c = 0u; c < 4u; c++) {
            let col = col0 + 4u * lid.x + c;
            store(row0 + r, col, normed(acc[i][c], r, col));
        }
    }
}

// gemm_large: a 128×128 tile, 8×8 outputs per invocation (rows 4·ty.. and 64 + 4·ty..,
// columns 4·tx.. and 64 + 4·tx..), depth staged 8 at a time (one vec4 of each operand per
// invocation per stage): 64 fma per 4 workgroup-memory reads. For products whose grid of
// 128×128 tiles fills the device.
var<workgroup> xl: array<array<vec4<f32>, 32>, 16>; // [buffer·8 + depth][row / 4]
var<workgroup> wl: array<array<vec4<f32>, 32>, 16>;

fn stage128(d0: u32, row: u32, st: Stage) {
    for (var j = 0u; j < 4u; j++) {
        xl[d0 + j][row / 4u][row % 4u] = st.x[j];
        wl[d0 + j][row / 4u][row % 4u] = st.w[j];
    }
}

@compute @workgroup_size(16, 16)
fn gemm_large(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let row0 = wg.y * 128u;
    let col0 = wg.x * 128u;
    let kvecs = (p.k + 3u) / 4u;
    let stages = (kvecs + 1u) / 2u;
    // This invocation stages tile row li % 128, depth vec4 li / 128 of each stage.
    let srow = li % 128u;
    let skv = li / 128u;
    let shift = shift_of(row0 + srow);
    var st = stage_at(row0 + srow, col0 + srow, skv, shift);
    var mom = moments(st.x);
    stage128(4u * skv, srow, st);
    workgroupBarrier();
    var acc: array<vec4<f32>, 16>; // [2·row + half]
    for (var t = 0u; t < stages; t++) {
        let cur = (t % 2u) * 8u;
        let next = t + 1u < stages;
        if next {
            st = stage_at(row0 + srow, col0 + srow, (t + 1u) * 2u + skv, shift);
            mom += moments(st.x);
        }
        for (var d = 0u; d < 8u; d++) {
            let a0 = xl[cur + d][lid.y];
            let a1 = xl[cur + d][16u + lid.y];
            let b0 = wl[cur + d][lid.x];
            let b1 = wl[cur + d][16u + lid.x];
            for (var i = 0u; i < 4u; i++) {
                acc[2u * i] = fma(vec4<f32>(a0[i]), b0, acc[2u * i]);
                acc[2u * i + 1u] = fma(vec4<f32>(a0[i]), b1, acc[2u * i + 1u]);
                acc[8u + 2u * i] = fma(vec4<f32>(a1[i]), b0, acc[8u + 2u * i]);
                acc[9u + 2u * i] = fma(vec4<f32>(a1[i]), b1, acc[9u + 2u * i]);
            }
        }
        if next {
            stage128(8u - cur + 4u * skv, srow, st);
        }
        workgroupBarrier();
    }
    if p.norm != 0u {
        norm_parts[li] = mom;
        settle_norm(li, 128u, 2u);
    }
    for (var i = 0u; i < 8u; i++) {
        let r = 4u * lid.y + (i % 4u) + 64u * (i / 4u);
        for (var h = 0u; h < 2u; h++) {
            for (var c = 0u; c < 4u; c++) {
                let col = col0 + 4u * lid.x + 64u * h + c;
                store(row0 + r, col, normed(acc[2u * i + h][c], r, col));
            }
        }
    }
}

// ---- The narrow kernels (for GPUs): products with few rows or few columns ----
//
// A batch-1 encode (m ≤ 64) or the output heads (n ≤ 8) would leave a tiled kernel's workgroups
// mostly idle and its depth loop latency-bound. Here 256 invocations are 32 lanes × 8 depth
// slices: each lane owns one line of one operand (a row of X in `gemm_few_cols`, a column of W
// in `gemm_few_rows`) and meets 8 lines of the other held in registers; slice s reads depth
// vec4s s, s + 8, .. so the 8 slices of a lane read 128 consecutive bytes. The slices' sums meet
// in workgroup memory, one output per invocation. No barrier in the depth loop.
const NARROW_SLICES: u32 = 8u;
const NARROW_LANES: u32 = 32u;
var<workgroup> narrow_part: array<array<f32, 8>, 256>; // [lane·8 + slice][register line]

// `lanes_are_rows`: the tile is 32 rows × 8 columns (lanes over X's rows), else 8 rows × 32
// columns (lanes over W's rows).
fn narrow(wg: vec3<u32>, li: u32, lanes_are_rows: bool) {
    let lane = li / NARROW_SLICES;
    let slice = li % NARROW_SLICES;
    var row0 = wg.y * 8u;
    var col0 = wg.x * NARROW_LANES;
    if lanes_are_rows {
        row0 = wg.y * NARROW_LANES;
        col0 = wg.x * 8u;
    }
    // LayerNorm's shift of each X row this invocation reads (see the top of the file).
    var shifts: array<f32, 8>;
    if lanes_are_rows {
        shifts[0] = shift_of(row0 + lane);
    } else {
        for (var j = 0u; j < 8u; j++) {
            shifts[j] = shift_of(row0 + j);
        }
    }
    var acc: array<f32, 8>;
    var mom: array<vec2<f32>, 8>; // moments of the X rows read: [0] the lane's, or [j]
    let kvecs = (p.k + 3u) / 4u;
    for (var kv = slice; kv < kvecs; kv += NARROW_SLICES) {
        if lanes_are_rows {
            let a = mask_k(x_at(row0 + lane, kv) - vec4<f32>(shifts[0]), kv);
            mom[0] += moments(a);
            for (var j = 0u; j < 8u; j++) {
                acc[j] += dot(a, mask_k(w_at(col0 + j, kv), kv));
            }
        } else {
            let b = mask_k(w_at(col0 + lane, kv), kv);
            for (var j = 0u; j < 8u; j++) {
                let a = mask_k(x_at(row0 + j, kv) - vec4<f32>(shifts[j]), kv);
                mom[j] += moments(a);
                acc[j] += dot(a, b);
            }
        }
    }
    for (var j = 0u; j < 8u; j++) {
        narrow_part[li][j] = acc[j];
    }
    if p.norm != 0u {
        if lanes_are_rows {
            norm_parts[slice * NARROW_LANES + lane] = mom[0];
        } else if lane == 0u {
            for (var j = 0u; j < 8u; j++) {
                norm_parts[slice * 8u + j] = mom[j];
            }
        }
        settle_norm(li, select(8u, NARROW_LANES, lanes_are_rows), NARROW_SLICES);
    } else {
        workgroupBarrier();
    }
    // Output (lane ol, register line oj), summed over the slices.
    let ol = li / 8u;
    let oj = li % 8u;
    var v = 0.0;
    for (var t = 0u; t < NARROW_SLICES; t++) {
        v += narrow_part[ol * NARROW_SLICES + t][oj];
    }
    if lanes_are_rows {
        store(row0 + ol, col0 + oj, normed(v, ol, col0 + oj));
    } else {
        store(row0 + oj, col0 + ol, normed(v, oj, col0 + ol));
    }
}

// n ≤ 8 (the output heads): 32 rows × 8 columns per workgroup.
@compute @workgroup_size(256)
fn gemm_few_cols(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    narrow(wg, li, true);
}

// m ≤ 64 (a batch-1 encode): 8 rows × 32 columns per workgroup.
@compute @workgroup_size(256)
fn gemm_few_rows(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    narrow(wg, li, false);
}

// ---- gemm_direct: 8×8 invocations, a 32×32 output tile, operands straight from memory ----

const DIRECT_TILE: u32 = 32u;

@compute @workgroup_size(8, 8)
fn gemm_direct(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
) {
    let row0 = wg.y * DIRECT_TILE + lid.y;
    let col0 = wg.x * DIRECT_TILE + lid.x;
    let full = p.k / 4u;
    var acc: array<vec4<f32>, 4>;
    for (var kv = 0u; kv < full; kv++) {
        let w0 = w_at(col0, kv);
        let w1 = w_at(col0 + 8u, kv);
        let w2 = w_at(col0 + 16u, kv);
        let w3 = w_at(col0 + 24u, kv);
        for (var r = 0u; r < 4u; r++) {
            let xr = x_at(row0 + 8u * r, kv);
            acc[r] += vec4<f32>(dot(xr, w0), dot(xr, w1), dot(xr, w2), dot(xr, w3));
        }
    }
    if full * 4u < p.k {
        let w0 = mask_k(w_at(col0, full), full);
        let w1 = mask_k(w_at(col0 + 8u, full), full);
        let w2 = mask_k(w_at(col0 + 16u, full), full);
        let w3 = mask_k(w_at(col0 + 24u, full), full);
        for (var r = 0u; r < 4u; r++) {
            let xr = mask_k(x_at(row0 + 8u * r, full), full);
            acc[r] += vec4<f32>(dot(xr, w0), dot(xr, w1), dot(xr, w2), dot(xr, w3));
        }
    }
    for (var r = 0u; r < 4u; r++) {
        for (var c = 0u; c < 4u; c++) {
            store(row0 + 8u * r, col0 + 8u * c, acc[r][c]);
        }
    }
}
