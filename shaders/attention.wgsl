// Multi-head scaled dot-product attention for short sequences (encoder: P+T = 9 tokens;
// decoder: P = 3 queries over 3 keys), fused: scores, optional causal mask, softmax and the
// weighted sum of values in one pass.
//
// Two kernels: `attention` has one invocation per (candidate b, head h, query i), with no
// workgroup memory (for CPU adapters); `attention_shared` (below) one workgroup per (b, h).
// Operand rows live anywhere in their
// buffers: token t of candidate b is row `b·rows + t` of its operand, starting at
// `row·stride + off`; `rows = 0` makes every candidate read candidate 0's rows (a context
// shared by all candidates, SPEC §7). Head h uses columns `h·head_dim .. (h+1)·head_dim` of
// each operand row. Invocations are laid out on a 2D grid of workgroups `grid_x` wide.

struct Operand {
    stride: u32,
    off: u32,
    rows: u32,
    _pad: u32,
}

struct Params {
    batch: u32,
    queries: u32,
    keys: u32,
    heads: u32,
    head_dim: u32,
    causal: u32,
    scale: f32,
    grid_x: u32,
    // Lanes per query row in `attention_subgroup`'s softmax (unused by the others).
    segment: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    q: Operand,
    k: Operand,
    v: Operand,
    o: Operand,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> k: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read_write> o: array<f32>;

const WG: u32 = 64u;
// Longest key sequence one invocation holds scores for (the host checks it).
const MAX_KEYS: u32 = 64u;

fn row_start(op: Operand, b: u32, t: u32, h: u32) -> u32 {
    return (b * op.rows + t) * op.stride + op.off + h * p.head_dim;
}

@compute @workgroup_size(64)
fn attention(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = (wg.y * p.grid_x + wg.x) * WG + lid;
    if id >= p.batch * p.heads * p.queries {
        return;
    }
    let i = id % p.queries;
    let h = (id / p.queries) % p.heads;
    let b = id / (p.queries * p.heads);
    var nk = p.keys;
    if p.causal != 0u {
        nk = min(i + 1u, p.keys);
    }

    let qi = row_start(p.q, b, i, h);
    var scores: array<f32, MAX_KEYS>;
    var top = -3.4028234663852886e38;
    for (var j = 0u; j < nk; j++) {
        let kj = row_start(p.k, b, j, h);
        var s = 0.0;
        for (var d = 0u; d < p.head_dim; d++) {
            s += q[qi + d] * k[kj + d];
        }
        s *= p.scale;
        scores[j] = s;
        top = max(top, s);
    }
    var total = 0.0;
    for (var j = 0u; j < nk; j++) {
        let e = exp(scores[j] - top);
        scores[j] = e;
        total += e;
    }
    for (var j = 0u; j < nk; j++) {
        scores[j] /= total;
    }

    let oi = row_start(p.o, b, i, h);
    for (var d = 0u; d < p.head_dim; d++) {
        var acc = 0.0;
        for (var j = 0u; j < nk; j++) {
            acc += scores[j] * v[row_start(p.v, b, j, h) + d];
        }
        o[oi + d] = acc;
    }
}

// ---- attention_shared (for GPUs): one workgroup per (candidate b, head h) ----
//
// The head's keys and values are staged once in workgroup memory (keys padded to a row of
// head_dim + 1 floats, so that invocations reading different keys at one depth hit different
// banks), then the scores of every (query, key) pair, the softmax of every query row and the
// weighted sums of every (query, depth) output are shared out over the 64 invocations, with a
// barrier between the steps. The per-query kernel above re-reads each key and value row once
// per query from global memory; here each is read once per head. The host takes this kernel
// where keys·(head_dim + 1) ≤ 1536 and queries·keys ≤ 1024 (16 KiB of workgroup memory).
// `attention_subgroup` (shaders/attention_subgroup.wgsl, where the adapter has subgroups) is
// the same but for the softmax, which it shares over a segment of lanes per query row.

const SHARED_KV: u32 = 1536u;
const SHARED_SCORES: u32 = 1024u;
var<workgroup> ks: array<f32, SHARED_KV>;
var<workgroup> vs: array<f32, SHARED_KV>;
var<workgroup> ss: array<f32, SHARED_SCORES>;

// The (candidate, head) of a workgroup; `batch · heads` or past for a spare workgroup.
fn pair_of(wg: vec3<u32>) -> u32 {
    return wg.y * p.grid_x + wg.x;
}

// Keys query `i` sees.
fn keys_of(i: u32) -> u32 {
    if p.causal != 0u {
        return min(i + 1u, p.keys);
    }
    return p.keys;
}

// Stages the keys and values of `pair`, then scores every (query, key) pair into `ss`.
fn stage_and_score(pair: u32, lid: u32) {
    let h = pair % p.heads;
    let b = pair / p.heads;
    let hd = p.head_dim;
    let kld = hd + 1u;
    for (var e = lid; e < p.keys * hd; e += WG) {
        let j = e / hd;
        let d = e % hd;
        ks[j * kld + d] = k[row_start(p.k, b, j, h) + d];
        vs[e] = v[row_start(p.v, b, j, h) + d];
    }
    workgroupBarrier();
    for (var e = lid; e < p.queries * p.keys; e += WG) {
        let i = e / p.keys;
        let j = e % p.keys;
        let qi = row_start(p.q, b, i, h);
        var s = 0.0;
        for (var d = 0u; d < hd; d++) {
            s += q[qi + d] * ks[j * kld + d];
        }
        ss[e] = s * p.scale;
    }
    workgroupBarrier();
}

// After the softmax: every (query, depth) output of `pair` as the weighted sum of values.
fn weigh_values(pair: u32, lid: u32) {
    let h = pair % p.heads;
    let b = pair / p.heads;
    let hd = p.head_dim;
    for (var e = lid; e < p.queries * hd; e += WG) {
        let i = e / hd;
        let d = e % hd;
        var acc = 0.0;
        for (var j = 0u; j < p.keys; j++) {
            acc += ss[i * p.keys + j] * vs[j * hd + d];
        }
        o[row_start(p.o, b, i, h) + d] = acc;
    }
}

@compute @workgroup_size(64)
fn attention_shared(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let pair = pair_of(wg);
    if pair >= p.batch * p.heads {
        return;
    }
    stage_and_score(pair, lid);
    // One invocation per query row.
    for (var i = lid; i < p.queries; i += WG) {
        let nk = keys_of(i);
        let row = i * p.keys;
        var top = -3.4028234663852886e38;
        for (var j = 0u; j < nk; j++) {
            top = max(top, ss[row + j]);
        }
        var total = 0.0;
        for (var j = 0u; j < nk; j++) {
            let e = exp(ss[row + j] - top);
            ss[row + j] = e;
            total += e;
        }
        for (var j = 0u; j < p.keys; j++) {
            ss[row + j] = select(0.0, ss[row + j] / total, j < nk);
        }
    }
    workgroupBarrier();
    weigh_values(pair, lid);
}
