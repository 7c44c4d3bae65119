// The MPPI cycle's own kernels around the model's forward (src/planner/resident/kernels records
// them, src/planner/resident/steps.rs chains them with the encoder, decoder and patch dispatches
// into one submission). Each is the twin of a CPU step of `Planner<EngineRollout>` (src/planner/mppi.rs,
// src/planner/engine_rollout.rs, src/planner/cost.rs) with the same f32 operations in the same
// order where the order is not a reduction:
//
// - `futures`: chunk c's normalised actions (u − mean) / std into the decoder's future rows (the
//   candidates' controls are the host's, uploaded each cycle);
// - `integrate`: de-normalised deltas integrated into absolute poses as `Pose::integrate` does
//   (body-frame dx, dy rotated by the portable `sincos`, yaw wrapped to (−π, π]), the poses
//   written into the [K, N, 6] trajectories, dead candidates (a non-finite pose) NaN from there
//   on while the poses their patches are cut at stay the start pose;
// - `slide`: a candidate's history window slid by P in place (or from the shared batch-1 window
//   with candidate stride 0), the new actions or deltas appended, a dead candidate's deltas
//   zeroed; one invocation per candidate column, slots in ascending order, so in place is safe;
// - `cost`: the built-in cost of each candidate (`CostWeights::cost`);
// - `weights`: importance weights over K in one workgroup: min (ties to the lower index),
//   exp(−(S − min)/λ), sum, normalise; λ = 0 is one-hot on the best; non-finite costs weigh 0;
// - `update`: U_new[j] = clamp(Σ_k w_k u_k[j]), summed over k in order.
//
// Non-finiteness is tested on the bits (WGSL may assume there is no NaN or infinity), and NaN is
// written as a bit pattern. `sincos` comes from shaders/sincos.wgsl, which the Rust side puts in
// front of this file. Bindings are per entry point (variables of different entry points share
// binding numbers); simple kernels run one invocation per item on a 2D grid `grid_x` wide.

const WG: u32 = 64u;
const NAN_BITS: u32 = 0x7fc00000u;
const NONE: u32 = 0xffffffffu;
// std::f32::consts::PI and TAU, rounded to f32 as Rust rounds them.
const PI: f32 = 3.1415927;
const TAU: f32 = 6.2831855;

fn finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

fn nan() -> f32 {
    return bitcast<f32>(NAN_BITS);
}

fn flat_id(wg: vec3<u32>, lid: u32, grid_x: u32) -> u32 {
    return (wg.y * grid_x + wg.x) * WG + lid;
}

// ---------------------------------------------------------------------------------------------
// futures

struct FutureParams {
    k: u32,
    n: u32,
    p: u32,
    chunk: u32,
    grid_x: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    mean: vec2<f32>,
    deviation: vec2<f32>,
    // The weight of the command j steps back in a step's action (the checkpoint's sampling:
    // (1, 0, 0, 0) for snapshots), and the executed commands 1-4 steps back (v, w pairs).
    taps: vec4<f32>,
    past_a: vec4<f32>,
    past_b: vec4<f32>,
}

@group(0) @binding(0) var<uniform> pf: FutureParams;
@group(0) @binding(1) var<storage, read> controls_in: array<f32>;
@group(0) @binding(2) var<storage, read_write> future: array<f32>;

@compute @workgroup_size(64)
fn futures(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let id = flat_id(wg, lid, pf.grid_x);
    if id >= pf.k * pf.p * 2u {
        return;
    }
    let i = id % 2u;
    let row = id / 2u;
    let k = row / pf.p;
    let j = row % pf.p;
    let g = pf.chunk * pf.p + j;
    var u = 0.0;
    for (var t = 0u; t < 4u; t++) {
        var c: f32;
        if t <= g {
            c = controls_in[(k * pf.n + g - t) * 2u + i];
        } else {
            let b = (t - g - 1u) * 2u + i;
            if b < 4u {
                c = pf.past_a[b];
            } else {
                c = pf.past_b[b - 4u];
            }
        }
        u += pf.taps[t] * c;
    }
    future[row * 4u + i] = (u - pf.mean[i]) / pf.deviation[i];
}

// ---------------------------------------------------------------------------------------------
// integrate

struct IntegrateParams {
    k: u32,
    n: u32,
    p: u32,
    chunk: u32,
    body: u32,
    grid_x: u32,
    // Values from one prediction's row to the next in `predicted`.
    predicted_ld: u32,
    _pad: u32,
    // pose_diff_max: components 0-3, then 4-5.
    scale_a: vec4<f32>,
    scale_b: vec4<f32>,
    // The start pose: x, y, z, roll, then pitch, yaw.
    start_a: vec4<f32>,
    start_b: vec4<f32>,
}

@group(0) @binding(0) var<uniform> pi: IntegrateParams;
// The decoder's output: K·P rows of `predicted_ld` values, the pose deltas (model units) first.
@group(0) @binding(1) var<storage, read> predicted: array<f32>;
// Per candidate 8 values: the current pose (6), dead (1 or 0), unused.
@group(0) @binding(2) var<storage, read_write> state: array<f32>;
@group(0) @binding(3) var<storage, read_write> trajectories: array<f32>;
// [K·P, 6]: the poses the next patches are cut at.
@group(0) @binding(4) var<storage, read_write> cut_at: array<f32>;

fn scale(i: u32) -> f32 {
    if i < 4u {
        return pi.scale_a[i];
    }
    return pi.scale_b[i - 4u];
}

fn start(i: u32) -> f32 {
    if i < 4u {
        return pi.start_a[i];
    }
    return pi.start_b[i - 4u];
}

// `wrap_angle` of src/world/angle.rs: (a + π).rem_euclid(τ) − π, then −π moved to π. The
// remainder x − τ·trunc(x/τ) is the exact fmod of Rust's rem_euclid for |x| < 2τ, where yaws
// plus one step's turn lie.
fn wrap_angle(a: f32) -> f32 {
    let x = a + PI;
    var r = x - TAU * trunc(x / TAU);
    if r < 0.0 {
        r = r + TAU;
    }
    let w = r - PI;
    return select(w, w + TAU, w <= -PI);
}

@compute @workgroup_size(64)
fn integrate(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let k = flat_id(wg, lid, pi.grid_x);
    if k >= pi.k {
        return;
    }
    var pose: array<f32, 6>;
    var dead = false;
    for (var i = 0u; i < 6u; i++) {
        pose[i] = select(state[k * 8u + i], start(i), pi.chunk == 0u);
    }
    if pi.chunk != 0u {
        dead = state[k * 8u + 6u] != 0.0;
    }
    for (var j = 0u; j < pi.p; j++) {
        let row = (k * pi.p + j) * pi.predicted_ld;
        let cut = (k * pi.p + j) * 6u;
        var d: array<f32, 6>;
        for (var i = 0u; i < 6u; i++) {
            d[i] = predicted[row + i] * scale(i);
        }
        var wx = d[0];
        var wy = d[1];
        if pi.body != 0u {
            let sc = sincos(pose[5]);
            wx = sc.y * d[0] - sc.x * d[1];
            wy = sc.x * d[0] + sc.y * d[1];
        }
        var next: array<f32, 6>;
        next[0] = pose[0] + wx;
        next[1] = pose[1] + wy;
        next[2] = pose[2] + d[2];
        next[3] = pose[3] + d[3];
        next[4] = pose[4] + d[4];
        next[5] = wrap_angle(pose[5] + d[5]);
        for (var i = 0u; i < 6u; i++) {
            dead = dead || !finite(next[i]);
        }
        let at = (k * pi.n + pi.chunk * pi.p + j) * 6u;
        for (var i = 0u; i < 6u; i++) {
            pose[i] = select(next[i], nan(), dead);
            trajectories[at + i] = pose[i];
            cut_at[cut + i] = select(pose[i], start(i), dead);
        }
    }
    for (var i = 0u; i < 6u; i++) {
        state[k * 8u + i] = pose[i];
    }
    state[k * 8u + 6u] = select(0.0, 1.0, dead);
}

// ---------------------------------------------------------------------------------------------
// slide

struct SlideParams {
    k: u32,
    // Slots T, kept slots T − P (saturating), chunk P, fresh slots T − keep.
    t: u32,
    keep: u32,
    p: u32,
    fresh: u32,
    // Row stride of the window and values used per row.
    ld: u32,
    width: u32,
    // 1: read the old window from `shared_window` at `shared_off` (candidate stride 0).
    from_shared: u32,
    shared_off: u32,
    // 1: append rows of `incoming` ([K·P] rows `incoming_ld` apart); 0: leave the fresh slots.
    append: u32,
    incoming_ld: u32,
    // 1: a dead candidate's whole window is zeroed (the deltas).
    zero_dead: u32,
    grid_x: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> ps: SlideParams;
@group(0) @binding(1) var<storage, read> shared_window: array<f32>;
@group(0) @binding(2) var<storage, read> incoming: array<f32>;
@group(0) @binding(3) var<storage, read> state_in: array<f32>;
@group(0) @binding(4) var<storage, read_write> window: array<f32>;

@compute @workgroup_size(64)
fn slide(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let id = flat_id(wg, lid, ps.grid_x);
    if id >= ps.k * ps.width {
        return;
    }
    let k = id / ps.width;
    let col = id % ps.width;
    let base = k * ps.t * ps.ld + col;
    let shift = ps.t - ps.keep;
    for (var s = 0u; s < ps.keep; s++) {
        var v: f32;
        if ps.from_shared != 0u {
            v = shared_window[ps.shared_off + (s + shift) * ps.ld + col];
        } else {
            v = window[base + (s + shift) * ps.ld];
        }
        window[base + s * ps.ld] = v;
    }
    if ps.append != 0u {
        for (var s = ps.keep; s < ps.t; s++) {
            let j = s - ps.keep + (ps.p - ps.fresh);
            window[base + s * ps.ld] = incoming[(k * ps.p + j) * ps.incoming_ld + col];
        }
    }
    if ps.zero_dead != 0u && state_in[k * 8u + 6u] != 0.0 {
        for (var s = 0u; s < ps.t; s++) {
            window[base + s * ps.ld] = 0.0;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// cost

struct CostParams {
    k: u32,
    n: u32,
    // Where cost k goes in `cost_out`.
    out_off: u32,
    grid_x: u32,
    // goal, terminal, roll, pitch weights.
    w: vec4<f32>,
    off_map: f32,
    goal_x: f32,
    goal_y: f32,
    // Per step, per metre of protrusion above `free_height` (0: the term is off).
    clearance: f32,
    // The map's cell-centre bounds x0, y0, x1, y1.
    bounds: vec4<f32>,
    free_height: f32,
    _pad0: f32,
    _pad1: f32,
    _pad2: f32,
}

@group(0) @binding(0) var<uniform> pk: CostParams;
@group(0) @binding(1) var<storage, read> poses: array<f32>;
@group(0) @binding(2) var<storage, read_write> cost_out: array<f32>;
// The terrain's protrusion into the chassis at each pose, [K, N] (patch.wgsl's `clearance`).
@group(0) @binding(3) var<storage, read> protrusion: array<f32>;

fn goal_distance(x: f32, y: f32) -> f32 {
    let dx = x - pk.goal_x;
    let dy = y - pk.goal_y;
    return sqrt(dx * dx + dy * dy);
}

@compute @workgroup_size(64)
fn cost(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let k = flat_id(wg, lid, pk.grid_x);
    if k >= pk.k {
        return;
    }
    var s = 0.0;
    var ok = true;
    var last = 0.0;
    for (var j = 0u; j < pk.n; j++) {
        let at = (k * pk.n + j) * 6u;
        let x = poses[at];
        let y = poses[at + 1u];
        let roll = poses[at + 3u];
        let pitch = poses[at + 4u];
        for (var i = 0u; i < 6u; i++) {
            ok = ok && finite(poses[at + i]);
        }
        last = goal_distance(x, y);
        s += pk.w.x * last + pk.w.z * abs(roll) + pk.w.w * abs(pitch);
        if pk.clearance != 0.0 {
            s += pk.clearance * max(protrusion[k * pk.n + j] - pk.free_height, 0.0);
        }
        let b = pk.bounds;
        if !(x >= b.x && x <= b.z && y >= b.y && y <= b.w) {
            s += pk.off_map;
        }
    }
    s = s + pk.w.y * last;
    cost_out[pk.out_off + k] = select(nan(), s, ok && finite(s));
}

// ---------------------------------------------------------------------------------------------
// weights

struct WeightParams {
    k: u32,
    // Where the costs start in `summary`; the header (best, its cost, effective samples,
    // finite count) is summary[0..4].
    costs_off: u32,
    lambda: f32,
    _pad: u32,
}

const WG_REDUCE: u32 = 256u;
// Candidates the costs' spread is taken over (`planner::mppi::SPREAD_SAMPLE`).
const SPREAD_SAMPLE: u32 = 1024u;

@group(0) @binding(0) var<uniform> pw: WeightParams;
@group(0) @binding(1) var<storage, read_write> summary: array<f32>;
@group(0) @binding(2) var<storage, read_write> weights_out: array<f32>;

var<workgroup> red_cost: array<f32, WG_REDUCE>;
var<workgroup> red_index: array<u32, WG_REDUCE>;
var<workgroup> red_count: array<u32, WG_REDUCE>;
var<workgroup> red_sum: array<f32, WG_REDUCE>;
var<workgroup> median_cost: f32;
// The sampled costs, staged once: each rank count reads them from workgroup memory (every lane
// the same value at a time, a broadcast) instead of K times from global memory.
var<workgroup> sample_cost: array<f32, SPREAD_SAMPLE>;

// Whether candidate (cb, ib) beats (ca, ia): a lower cost, or the same at a lower index.
fn better(ca: f32, ia: u32, cb: f32, ib: u32) -> bool {
    if ib == NONE {
        return false;
    }
    if ia == NONE {
        return true;
    }
    return cb < ca || (cb == ca && ib < ia);
}

fn sum_reduce(lid: u32) {
    for (var half = WG_REDUCE / 2u; half > 0u; half /= 2u) {
        workgroupBarrier();
        if lid < half {
            red_sum[lid] += red_sum[lid + half];
        }
    }
    workgroupBarrier();
}

@compute @workgroup_size(256)
fn weights(@builtin(local_invocation_index) lid: u32) {
    var best_cost = 0.0;
    var best = NONE;
    var count = 0u;
    for (var k = lid; k < pw.k; k += WG_REDUCE) {
        let c = summary[pw.costs_off + k];
        if finite(c) {
            count += 1u;
            if better(best_cost, best, c, k) {
                best_cost = c;
                best = k;
            }
        }
    }
    red_cost[lid] = best_cost;
    red_index[lid] = best;
    red_count[lid] = count;
    for (var half = WG_REDUCE / 2u; half > 0u; half /= 2u) {
        workgroupBarrier();
        if lid < half {
            let o = lid + half;
            if better(red_cost[lid], red_index[lid], red_cost[o], red_index[o]) {
                red_cost[lid] = red_cost[o];
                red_index[lid] = red_index[o];
            }
            red_count[lid] += red_count[o];
        }
    }
    // A uniform load (with its barrier): the early returns below are taken by the whole
    // workgroup, so the later barriers stay in uniform control flow.
    let finite_count = workgroupUniformLoad(&red_count[0]);
    let min_cost = red_cost[0];
    let best_k = red_index[0];
    if finite_count == 0u {
        if lid == 0u {
            summary[0] = bitcast<f32>(NONE);
            summary[1] = nan();
            summary[2] = 0.0;
            summary[3] = bitcast<f32>(0u);
        }
        return;
    }
    // The temperature: λ times the median excess cost of the finite costs among the first
    // SPREAD_SAMPLE candidates (`planner::mppi::temperature`). The median by rank counting:
    // the candidate with `m` finite sampled costs before it (lower, or equal at a lower index).
    let n_s = min(pw.k, SPREAD_SAMPLE);
    var in_sample = 0u;
    for (var k = lid; k < n_s; k += WG_REDUCE) {
        let c = summary[pw.costs_off + k];
        sample_cost[k] = c;
        in_sample += select(0u, 1u, finite(c));
    }
    red_count[lid] = in_sample;
    for (var half = WG_REDUCE / 2u; half > 0u; half /= 2u) {
        workgroupBarrier();
        if lid < half {
            red_count[lid] += red_count[lid + half];
        }
    }
    let sampled = workgroupUniformLoad(&red_count[0]);
    if lid == 0u {
        median_cost = min_cost;
    }
    workgroupBarrier();
    let m = (max(sampled, 1u) - 1u) / 2u;
    for (var k = lid; k < n_s; k += WG_REDUCE) {
        let c = sample_cost[k];
        if finite(c) {
            var rank = 0u;
            for (var j = 0u; j < n_s; j += 1u) {
                let cj = sample_cost[j];
                rank += select(0u, 1u, finite(cj) && (cj < c || (cj == c && j < k)));
            }
            if rank == m {
                median_cost = c;
            }
        }
    }
    let temperature = pw.lambda * (workgroupUniformLoad(&median_cost) - min_cost);
    if !(temperature > 0.0) {
        for (var k = lid; k < pw.k; k += WG_REDUCE) {
            weights_out[k] = select(0.0, 1.0, k == best_k);
        }
        if lid == 0u {
            summary[0] = bitcast<f32>(best_k);
            summary[1] = min_cost;
            summary[2] = 1.0;
            summary[3] = bitcast<f32>(finite_count);
        }
        return;
    }
    var partial = 0.0;
    for (var k = lid; k < pw.k; k += WG_REDUCE) {
        let c = summary[pw.costs_off + k];
        var w = 0.0;
        if finite(c) {
            w = exp(-(c - min_cost) / temperature);
        }
        weights_out[k] = w;
        partial += w;
    }
    red_sum[lid] = partial;
    sum_reduce(lid);
    // The best term is exp(0) = 1, so the sum is at least 1.
    let total = red_sum[0];
    workgroupBarrier();
    var squares = 0.0;
    for (var k = lid; k < pw.k; k += WG_REDUCE) {
        let w = weights_out[k] / total;
        weights_out[k] = w;
        squares += w * w;
    }
    red_sum[lid] = squares;
    sum_reduce(lid);
    if lid == 0u {
        summary[0] = bitcast<f32>(best_k);
        summary[1] = min_cost;
        summary[2] = 1.0 / red_sum[0];
        summary[3] = bitcast<f32>(finite_count);
    }
}

// ---------------------------------------------------------------------------------------------
// update

struct UpdateParams {
    k: u32,
    n: u32,
    // Where U_new goes in `nominal_out`.
    out_off: u32,
    grid_x: u32,
    u_min: vec2<f32>,
    u_max: vec2<f32>,
}

@group(0) @binding(0) var<uniform> pu: UpdateParams;
@group(0) @binding(1) var<storage, read> candidates: array<f32>;
@group(0) @binding(2) var<storage, read> weights_in: array<f32>;
@group(0) @binding(3) var<storage, read_write> nominal_out: array<f32>;

// One workgroup per output value (step, control): its 64 invocations sum strided shares of
// the K weighted controls, then the first adds the 64 partials in order.
var<workgroup> update_part: array<f32, 64>;

@compute @workgroup_size(64)
fn update(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let id = wg.y * pu.grid_x + wg.x;
    if id >= pu.n * 2u {
        return;
    }
    let i = id % 2u;
    var acc = 0.0;
    for (var k = lid; k < pu.k; k += 64u) {
        let w = weights_in[k];
        if w != 0.0 {
            acc += w * candidates[(k * pu.n) * 2u + id];
        }
    }
    update_part[lid] = acc;
    workgroupBarrier();
    if lid == 0u {
        var total = 0.0;
        for (var j = 0u; j < 64u; j++) {
            total += update_part[j];
        }
        nominal_out[pu.out_off + id] = clamp(total, pu.u_min[i], pu.u_max[i]);
    }
}
