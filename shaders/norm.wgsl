// Row normalisations of SPEC §2: LayerNorm (mean and biased variance, eps 1e-5, weight and
// bias) and RMSNorm (mean of squares, eps = f32 epsilon, weight only).
//
// `norm`: one workgroup per row; its invocations read the row once into registers (16 values
// each at most) and combine their partial sums through workgroup memory, two barriers per sum
// (for GPUs).
// `norm_rows`: one invocation per row, summing sequentially without barriers (for CPU adapters
// such as lavapipe, where a barrier costs more than the row's arithmetic).
// Rows are read from `x` at `x_off + row·ldx` and written to `y` at `y_off + row·ldy`, so a
// norm can read or write a column slice. Workgroups are laid out on a 2D grid `grid_x` wide (a
// row count past the 65535-per-dimension limit still fits).

struct Params {
    rows: u32,
    width: u32,
    ldx: u32,
    x_off: u32,
    ldy: u32,
    y_off: u32,
    // 0: LayerNorm, 1: RMSNorm.
    mode: u32,
    has_bias: u32,
    eps: f32,
    grid_x: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> gamma: array<f32>;
@group(0) @binding(3) var<storage, read> beta: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

const WG: u32 = 64u;
const MODE_RMS: u32 = 1u;

// Values of a row one invocation of `norm` holds: rows up to WG·PER_LANE = 1024 wide (the host
// takes `norm_rows` past that).
const PER_LANE: u32 = 16u;

var<workgroup> partial: array<f32, WG>;

// Sum of `v` over the workgroup (every invocation gets the total): each invocation adds the 64
// partials itself (the same address for all: a broadcast read), so two barriers suffice.
fn workgroup_sum(v: f32, lid: u32) -> f32 {
    partial[lid] = v;
    workgroupBarrier();
    var total = 0.0;
    for (var i = 0u; i < WG; i++) {
        total += partial[i];
    }
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(64)
fn norm(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let row = wg.y * p.grid_x + wg.x;
    if row >= p.rows {
        return;
    }
    let src = p.x_off + row * p.ldx;
    let dst = p.y_off + row * p.ldy;
    let n = f32(p.width);
    // The row is read once, into registers: values lid, lid + 64, ... of it.
    var vals: array<f32, PER_LANE>;
    var sum = 0.0;
    for (var r = 0u; r < PER_LANE; r++) {
        let i = lid + r * WG;
        if i < p.width {
            vals[r] = x[src + i];
            sum += vals[r];
        }
    }
    var mean = 0.0;
    if p.mode != MODE_RMS {
        mean = workgroup_sum(sum, lid) / n;
    }
    var dev = 0.0;
    for (var r = 0u; r < PER_LANE; r++) {
        if lid + r * WG < p.width {
            let d = vals[r] - mean;
            dev += d * d;
        }
    }
    let inv = 1.0 / sqrt(workgroup_sum(dev, lid) / n + p.eps);
    for (var r = 0u; r < PER_LANE; r++) {
        let i = lid + r * WG;
        if i < p.width {
            var v = (vals[r] - mean) * inv * gamma[i];
            if p.has_bias != 0u {
                v += beta[i];
            }
            y[dst + i] = v;
        }
    }
}

// Writes row `row` normalised, given its mean (0 for RMSNorm) and `spread`, the sum of squared
// deviations from that mean.
fn write_row(row: u32, mean: f32, spread: f32) {
    let src = p.x_off + row * p.ldx;
    let dst = p.y_off + row * p.ldy;
    let inv = 1.0 / sqrt(spread / f32(p.width) + p.eps);
    for (var i = 0u; i < p.width; i++) {
        var v = (x[src + i] - mean) * inv * gamma[i];
        if p.has_bias != 0u {
            v += beta[i];
        }
        y[dst + i] = v;
    }
}

@compute @workgroup_size(64)
fn norm_rows(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let row = (wg.y * p.grid_x + wg.x) * WG + lid;
    if row >= p.rows {
        return;
    }
    let src = p.x_off + row * p.ldx;
    if p.mode == MODE_RMS {
        var sq = 0.0;
        for (var i = 0u; i < p.width; i++) {
            let v = x[src + i];
            sq += v * v;
        }
        write_row(row, 0.0, sq);
        return;
    }
    var sum = 0.0;
    for (var i = 0u; i < p.width; i++) {
        sum += x[src + i];
    }
    let mean = sum / f32(p.width);
    var dev = 0.0;
    for (var i = 0u; i < p.width; i++) {
        let d = x[src + i] - mean;
        dev += d * d;
    }
    write_row(row, mean, dev);
}
