// Terrain patches for a batch of poses, the twin of `cut_patches` in src/world/patch.rs (see
// its module doc for the convention): sample (i, j) of pose b is the bilinear height at
// x = px + a·cos(yaw) − b·sin(yaw), y = py + a·sin(yaw) + b·cos(yaw) with a = hl − (f + 0.5)·sl,
// b = hw − (l + 0.5)·sw, stored as clamp(h − z, −clip, clip) / clip; the forward index f is the
// row i and the lateral l the column j, or the other way round when `columns_forward` is 1 (the
// host folds the offset along the heading into hl and the lateral direction into hw and sw).
//
// Layouts: `steps` poses per group; pose j of group b is read as six values from `pose_off +
// b·pose_stride + j·pose_row` (x, y, z, roll, pitch, yaw), its patch written as S·S values from
// `out_off + b·out_stride + j·out_row`, so the patches of several steps can go straight into
// consecutive slots of a [B, T, ld] history; in the model's units `(v − mean)/deviation` (mean
// 0 and deviation 1 leave them as cut). The heights are row-major with unknown cells uploaded as
// UNKNOWN_SENTINEL (no NaN on the device). An unknown or off-map corner reads the fill: the
// robot's z when `fill_robot` is 1, else `fill`.
//
// `clearance` is the twin of `protrusion` in src/world/clearance.rs: for pose b, the highest
// height above the plane through the terrain under the four wheels, over the ALONG × ACROSS
// points u = half_length − i·step_length, v = half_width − j·step_width under the chassis,
// written to `out_off + b·out_stride`; one invocation per pose.
//
// One invocation per sample, on a 2D grid of workgroups `grid_x` wide. `sincos` comes from
// shaders/sincos.wgsl, which the Rust side puts in front of this file.

struct Params {
    count: u32,
    size: u32,
    rows: u32,
    cols: u32,
    pose_off: u32,
    pose_stride: u32,
    out_off: u32,
    out_stride: u32,
    origin_x: f32,
    origin_y: f32,
    resolution: f32,
    fill_robot: u32,
    fill: f32,
    half_length: f32,
    step_length: f32,
    half_width: f32,
    step_width: f32,
    clip: f32,
    grid_x: u32,
    // `clearance` only: the wheels' contact points ±half_wheelbase along, ±half_track across.
    half_wheelbase: f32,
    half_track: f32,
    // `cut_patches` only: poses per group, the row strides within a group, the model's units.
    steps: u32,
    pose_row: u32,
    out_row: u32,
    mean: f32,
    deviation: f32,
    columns_forward: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> heights: array<f32>;
@group(0) @binding(2) var<storage, read> poses: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

const WG: u32 = 64u;

// Unknown cells are uploaded as -3e38; anything below this threshold is unknown.
const UNKNOWN_BELOW: f32 = -1e30;

// Height of cell (r, c), the fill where unknown or off the map.
fn cell(r: i32, c: i32, fill: f32) -> f32 {
    if r < 0 || c < 0 || r >= i32(p.rows) || c >= i32(p.cols) {
        return fill;
    }
    let h = heights[u32(r) * p.cols + u32(c)];
    return select(h, fill, h < UNKNOWN_BELOW);
}

// Bilinear height at (x, y), as `ElevationMap::height_at`; more than two cells off the map every
// corner is off it, and the fill is returned before any integer conversion.
fn height_at(x: f32, y: f32, fill: f32) -> f32 {
    let fx = (x - p.origin_x) / p.resolution;
    let fy = (y - p.origin_y) / p.resolution;
    let near = fx >= -2.0 && fx <= f32(p.cols) + 1.0 && fy >= -2.0 && fy <= f32(p.rows) + 1.0;
    if !near {
        return fill;
    }
    let c0 = floor(fx);
    let r0 = floor(fy);
    let tx = fx - c0;
    let ty = fy - r0;
    let c = i32(c0);
    let r = i32(r0);
    let h00 = cell(r, c, fill);
    let h01 = cell(r, c + 1, fill);
    let h10 = cell(r + 1, c, fill);
    let h11 = cell(r + 1, c + 1, fill);
    let bottom = h00 + (h01 - h00) * tx;
    let top = h10 + (h11 - h10) * tx;
    return bottom + (top - bottom) * ty;
}

@compute @workgroup_size(64)
fn cut_patches(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = (wg.y * p.grid_x + wg.x) * WG + lid;
    let per = p.size * p.size;
    if id >= p.count * p.steps * per {
        return;
    }
    let b = id / (per * p.steps);
    let step = (id / per) % p.steps;
    let k = id % per;
    let i = k / p.size;
    let j = k % p.size;
    let at = p.pose_off + b * p.pose_stride + step * p.pose_row;
    let px = poses[at];
    let py = poses[at + 1u];
    let pz = poses[at + 2u];
    let sc = sincos(poses[at + 5u]);
    let transposed = p.columns_forward != 0u;
    let a = p.half_length - (f32(select(i, j, transposed)) + 0.5) * p.step_length;
    let l = p.half_width - (f32(select(j, i, transposed)) + 0.5) * p.step_width;
    let x = px + a * sc.y - l * sc.x;
    let y = py + a * sc.x + l * sc.y;
    let fill = select(p.fill, pz, p.fill_robot != 0u);
    let h = height_at(x, y, fill);
    let v = clamp(h - pz, -p.clip, p.clip) / p.clip;
    out[p.out_off + b * p.out_stride + step * p.out_row + k] = (v - p.mean) / p.deviation;
}

const ALONG: u32 = 7u;
const ACROSS: u32 = 5u;

// Height at body point (u, v) of a pose at (px, py) with yaw sine and cosine `sc`.
fn body_height(px: f32, py: f32, sc: vec2<f32>, u: f32, v: f32, fill: f32) -> f32 {
    let x = px + u * sc.y - v * sc.x;
    let y = py + u * sc.x + v * sc.y;
    return height_at(x, y, fill);
}

@compute @workgroup_size(64)
fn clearance(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let b = (wg.y * p.grid_x + wg.x) * WG + lid;
    if b >= p.count {
        return;
    }
    let at = p.pose_off + b * p.pose_stride;
    let px = poses[at];
    let py = poses[at + 1u];
    let fill = select(p.fill, poses[at + 2u], p.fill_robot != 0u);
    let sc = sincos(poses[at + 5u]);
    let a = p.half_wheelbase;
    let w = p.half_track;
    let fl = body_height(px, py, sc, a, w, fill);
    let fr = body_height(px, py, sc, a, -w, fill);
    let rl = body_height(px, py, sc, -a, w, fill);
    let rr = body_height(px, py, sc, -a, -w, fill);
    var highest = -3.0e38;
    for (var i = 0u; i < ALONG; i++) {
        let u = p.half_length - f32(i) * p.step_length;
        let tu = (u + a) / (2.0 * a);
        let left = rl + (fl - rl) * tu;
        let right = rr + (fr - rr) * tu;
        for (var j = 0u; j < ACROSS; j++) {
            let v = p.half_width - f32(j) * p.step_width;
            let tv = (v + w) / (2.0 * w);
            let plane = right + (left - right) * tv;
            highest = max(highest, body_height(px, py, sc, u, v, fill) - plane);
        }
    }
    out[p.out_off + b * p.out_stride] = highest;
}
