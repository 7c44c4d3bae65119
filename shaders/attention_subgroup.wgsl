// attention_subgroup: `attention_shared` (shaders/attention.wgsl, to which this file is appended
// where the device has subgroups) with the softmax shared out: each query row goes to a segment of
// `p.segment` consecutive lanes (a power of two no larger than the adapter's smallest subgroup,
// so a segment never straddles two subgroups of the 1-D workgroup), each lane takes keys
// lane, lane + segment, .. and the row's maximum and sum meet by butterfly shuffles within the
// segment. Rows past the last query run with no keys, so every shuffle has all its lanes.

@compute @workgroup_size(64)
fn attention_subgroup(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let pair = pair_of(wg);
    if pair >= p.batch * p.heads {
        return;
    }
    stage_and_score(pair, lid);
    let seg = p.segment;
    let lane = lid % seg;
    for (var base = 0u; base < p.queries; base += WG / seg) {
        let i = base + lid / seg;
        let live = i < p.queries;
        let nk = select(0u, keys_of(i), live);
        let row = i * p.keys;
        var top = -3.4028234663852886e38;
        for (var j = lane; j < nk; j += seg) {
            top = max(top, ss[row + j]);
        }
        for (var m = seg / 2u; m > 0u; m /= 2u) {
            top = max(top, subgroupShuffleXor(top, m));
        }
        var total = 0.0;
        for (var j = lane; j < nk; j += seg) {
            let e = exp(ss[row + j] - top);
            ss[row + j] = e;
            total += e;
        }
        for (var m = seg / 2u; m > 0u; m /= 2u) {
            total += subgroupShuffleXor(total, m);
        }
        if live {
            for (var j = lane; j < p.keys; j += seg) {
                ss[row + j] = select(0.0, ss[row + j] / total, j < nk);
            }
        }
    }
    workgroupBarrier();
    weigh_values(pair, lid);
}
