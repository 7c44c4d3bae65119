// The input-embedding glue around the GEMMs: moving rows between buffers with a row mapping.
// One kernel serves every case of the forward:
//
// - the encoder sequence: the context tokens broadcast to every candidate (`src.group = 0`);
// - mask-token substitution for a missing future (the mask rows broadcast into a column slice);
// - gathering the context rows of every candidate's sequence.
//
// Row r (of `rows`) is split into a group g = r / per and a position i = r % per. It reads
// source row `g·src.group + src.first + i` and writes destination row
// `g·dst.group + dst.first + i`.
// Within a row, `width` values from column `off`; row starts are `stride` apart.
// One invocation per value, on a 2D grid of workgroups `grid_x` wide.

struct Rows {
    stride: u32,
    off: u32,
    group: u32,
    first: u32,
}

struct Params {
    rows: u32,
    width: u32,
    per: u32,
    grid_x: u32,
    src: Rows,
    dst: Rows,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const WG: u32 = 64u;

fn at(r: Rows, g: u32, i: u32, c: u32) -> u32 {
    return (g * r.group + r.first + i) * r.stride + r.off + c;
}

@compute @workgroup_size(64)
fn copy_rows(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let id = (wg.y * p.grid_x + wg.x) * WG + lid;
    if id >= p.rows * p.width {
        return;
    }
    let r = id / p.width;
    let c = id % p.width;
    let g = r / p.per;
    let i = r % p.per;
    dst[at(p.dst, g, i, c)] = src[at(p.src, g, i, c)];
}
