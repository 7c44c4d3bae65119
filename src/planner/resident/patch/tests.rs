//! The uniform layout against the WGSL, and the kernel against its CPU twin.
//!
//! The GPU patch kernel (`shaders/patch.wgsl`) against the CPU's `cut_patches` on a rough map
//! with unknown cells, for 1000 poses on, near, over and far off its edges, under every fill
//! policy; the strided layouts (poses inside a wider buffer, patches written into one time slot
//! of a `[B, T, S, S]` history); and the kernel's refusals.
//!
//! Output buffers are poisoned with NaN before each run, so an element the kernel fails to write
//! fails the comparison (NaN compares false against any bound).
//!
//! Tolerances: both sides evaluate the same f32 expressions in the same order, `sincos` included
//! (no vendor `sin`/`cos`), so they differ only where the GPU compiler fuses a multiply and an
//! add (Vulkan allows it). Every sample that reads a map cell lies within `|x| < 2`, `|y| < 1.3`
//! m here (ulp 1.2e-7 m), and fusing moves its coordinates by at most
//! `δ = 2·1.2e-7 + r·2.4e-7 + r·1.2e-7` m where the sample's offsets sum to at most `r` m (two
//! multiply-adds per coordinate; `cos` and `sin` off by 2 ulp of 1 times the offsets; the offsets
//! themselves by 1 ulp): 4.3e-7 m for the centred 0.8 × 0.32 m patch, 5.6e-7 m for the
//! reference's crop behind the pose, 6.3e-7 m for the look-ahead one. The value then moves by at
//! most `2·δ·g/clip` plus a few ulp of 1 from the last subtraction and division, with `g` the
//! steepest height step between neighbouring cells per metre (the fill cliffs at unknown cells
//! and edges included); the test measures `g` and takes this bound as the max-abs tolerance
//! (asserting that it stays under 2e-5). This assumes the adapter divides exactly, as
//! lavapipe does (WGSL allows 2.5 ulp, which would add about 2.5 ulp of the cell coordinate,
//! 1e-5 cells, on others). Values are of order 0.3 and most samples agree to the last bit, so a
//! relative L2 of 1e-6 (typical error 3e-7) is ample yet fails for any systematic mistake.

use super::*;
use crate::gpu::layout::assert_wgsl_layout;
use crate::gpu::testing::{assert_close, assert_ulps, gpu_or_skip};
use crate::world::clearance::protrusion;
use crate::world::cut_patches;
use crate::world::{ElevationMap, Fill};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The uniform `Params` of the patch-cutting kernel.
#[test]
fn params_match_the_wgsl_layout() {
    // The Rust side keeps the map origin as one `[f32; 2]`; the WGSL has two scalars.
    assert_wgsl_layout!(
        SOURCE,
        Params {
            count,
            size,
            rows,
            cols,
            pose_off,
            pose_stride,
            out_off,
            out_stride,
            origin_x: origin[0],
            origin_y: origin[1],
            resolution,
            fill_robot,
            fill,
            half_length,
            step_length,
            half_width,
            step_width,
            clip,
            grid_x,
            half_wheelbase,
            half_track,
            steps,
            pose_row,
            out_row,
            mean,
            deviation,
            columns_forward,
            _pad1: _pad,
        }
    );
}

const RES: f32 = 0.1;
const ROWS: usize = 25;
const COLS: usize = 39;
const ORIGIN: [f32; 2] = [-1.9, -1.2];

/// How far a sample coordinate may move between the backends (m) for samples whose offsets sum
/// to at most `reach` metres ([`reach`]): the `δ` of the module doc.
fn delta(reach: f32) -> f32 {
    2.4e-7 + 3.6e-7 * reach
}

/// The largest `|a| + |b|` of any sample of `spec` (m): what multiplies the rounding of `cos`
/// and `sin` in a sample's coordinates.
fn reach(spec: &PatchSpec) -> f32 {
    (0..spec.values())
        .map(|k| {
            let (a, b) = spec.sample_offsets(k / spec.size, k % spec.size);
            a.abs() + b.abs()
        })
        .fold(0.0, f32::max)
}

/// A 3.8 m × 2.4 m testbed at 10 cm/cell: rocks (smooth bumps up to 0.3 m) over centimetre
/// noise, about 5% unknown cells scattered and a 4×4 unknown block.
fn rough_map(rng: &mut ChaCha8Rng, fill: Fill) -> ElevationMap {
    let rocks: Vec<[f32; 4]> = (0..25)
        .map(|_| {
            [
                rng.random_range(-1.9..1.9),
                rng.random_range(-1.2..1.2),
                rng.random_range(0.15..0.4),
                rng.random_range(0.05..0.3),
            ]
        })
        .collect();
    let mut heights = Vec::with_capacity(ROWS * COLS);
    for r in 0..ROWS {
        for c in 0..COLS {
            let (x, y) = (ORIGIN[0] + c as f32 * RES, ORIGIN[1] + r as f32 * RES);
            let mut h = rng.random_range(-0.01..0.01);
            for &[rx, ry, radius, height] in &rocks {
                let d2 = ((x - rx).powi(2) + (y - ry).powi(2)) / (radius * radius);
                h += height * (-d2).exp();
            }
            let block = (10..14).contains(&r) && (20..24).contains(&c);
            heights.push(if block || rng.random_bool(0.05) {
                f32::NAN
            } else {
                h
            });
        }
    }
    ElevationMap::new(RES, ORIGIN, ROWS, COLS, heights, fill).unwrap()
}

/// Steepest height step between 4-neighbouring cells, in metres per metre, with unknown cells
/// and a ring of off-map cells reading `fill`.
fn steepest(map: &ElevationMap, fill: f32) -> f32 {
    let h = |r: isize, c: isize| map.cell(r, c, fill);
    let mut g = 0f32;
    for r in -1..=ROWS as isize {
        for c in -1..=COLS as isize {
            g = g.max((h(r, c + 1) - h(r, c)).abs());
            g = g.max((h(r + 1, c) - h(r, c)).abs());
        }
    }
    g / RES
}

/// 1000 poses: most on the map, some within half a metre of an edge either side, some far off.
fn poses(rng: &mut ChaCha8Rng) -> Vec<Pose> {
    (0..1000)
        .map(|k| {
            let (x, y) = match k % 10 {
                0..=6 => (rng.random_range(-1.8..1.8), rng.random_range(-1.1..1.1)),
                7 => (rng.random_range(1.4..2.4), rng.random_range(-1.7..1.7)),
                8 => (rng.random_range(-2.4..2.4), rng.random_range(-1.7..-0.7)),
                _ => (
                    rng.random_range(-50.0..50.0),
                    1e6 * rng.random_range(-1.0..1.0),
                ),
            };
            let yaw = rng.random_range(-7.0..7.0) + if k % 17 == 0 { 60.0 } else { 0.0 };
            Pose {
                x,
                y,
                z: rng.random_range(-0.1..0.3),
                roll: rng.random_range(-0.3..0.3),
                pitch: rng.random_range(-0.3..0.3),
                yaw,
            }
        })
        .collect()
}

fn cpu(map: &ElevationMap, poses: &[Pose], spec: &PatchSpec) -> Vec<f32> {
    let mut out = vec![0.0; poses.len() * spec.values()];
    cut_patches(map, poses, spec, &mut out).unwrap();
    out
}

/// Records one cut into a fresh recorder and waits for it.
fn run_cut(gpu: &Gpu, kernel: &Patches, ops: PatchOperands<'_>, shape: &PatchShape) {
    let mut cache = BindCache::default();
    let mut uniforms = Uniforms::new(gpu, 4).unwrap();
    let mut rec = Recorder::new(gpu, &mut cache, &mut uniforms);
    kernel.record(&mut rec, ops, shape).unwrap();
    rec.submit_and_wait().unwrap();
}

#[test]
fn gpu_patches_match_the_cpu_on_a_rough_map() {
    let Some(gpu) = gpu_or_skip("gpu_patches_match_the_cpu_on_a_rough_map") else {
        return;
    };
    let kernel = Patches::new(&gpu).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let poses = poses(&mut rng);
    // The centred layout, the reference's crop (columns forward, behind the pose) and one
    // reaching ahead, each under every fill.
    let ahead = PatchSpec {
        length: 1.2,
        width: 0.5,
        offset: 0.3,
        ..PatchSpec::centred(12)
    };
    let specs = [PatchSpec::centred(16), PatchSpec::reference(16), ahead];
    let fills = [Fill::RobotHeight, Fill::Min, Fill::Max, Fill::Value(0.1)];
    for (spec, fill) in specs.iter().flat_map(|&s| fills.map(|f| (s, f))) {
        let n = spec.values();
        let map = rough_map(&mut rng, fill);
        let (lo, hi) = map.height_range();
        // The fill cliffs are steepest for the extreme robot heights.
        let g = [-0.1f32, 0.3, lo, hi]
            .map(|z| steepest(&map, map.fill_value(z)))
            .into_iter()
            .fold(0.0, f32::max);
        let bound = 2.0 * delta(reach(&spec)) * g / spec.clip + 3.0 * f32::EPSILON;
        println!(
            "{:?} {fill:?}: steepest step {g:.2} m/m, error bound {bound:.2e}",
            spec.axes
        );
        // The bound is the max-abs tolerance; a map so steep that it passes 2e-5 would make
        // the comparison too loose to catch a sample read one cell off.
        assert!(
            bound < 2e-5,
            "{fill:?}: steepest {g} m/m bounds the error by {bound:e}"
        );
        let want = cpu(&map, &poses, &spec);
        let gmap = GpuMap::new(&gpu, &map).unwrap();
        let pose_buf = gpu.upload("poses", bytemuck::cast_slice(&poses)).unwrap();
        let out = gpu
            .upload("patches", &vec![f32::NAN; poses.len() * n])
            .unwrap();
        let ops = PatchOperands {
            map: &gmap,
            poses: &pose_buf,
            out: &out,
        };
        run_cut(&gpu, &kernel, ops, &PatchShape::packed(poses.len(), spec));
        let got = gpu.read(&out, poses.len() * n).unwrap();
        let want64: Vec<f64> = want.iter().map(|&v| v as f64).collect();
        let what = format!("patches, {:?}, {fill:?}", spec.axes);
        assert_close(&what, &got, &want64, 1e-6, bound as f64);
        // The one-shot form runs the same dispatch.
        let once = kernel.cut(&gpu, &gmap, &poses, &spec).unwrap();
        assert_eq!(once, got, "{what}: one-shot cut");
    }
}

/// The clearance kernel against `protrusion`. Each value is a terrain height minus the
/// wheels' plane, a bilinear combination of four heights whose weights sum in absolute value
/// to at most 1.5 (the chassis reaches 0.25 m ahead of the 0.17 m axles); every height moves
/// by at most `δ·g` (module doc), so the value by `2.5·δ·g` plus a few ulp of the heights.
#[test]
fn gpu_clearance_matches_the_cpu_on_a_rough_map() {
    let Some(gpu) = gpu_or_skip("gpu_clearance_matches_the_cpu_on_a_rough_map") else {
        return;
    };
    let kernel = Patches::new(&gpu).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let poses = poses(&mut rng);
    let body = Body::default();
    for fill in [Fill::RobotHeight, Fill::Min, Fill::Value(0.1)] {
        let map = rough_map(&mut rng, fill);
        let (lo, hi) = map.height_range();
        let g = [-0.1f32, 0.3, lo, hi]
            .map(|z| steepest(&map, map.fill_value(z)))
            .into_iter()
            .fold(0.0, f32::max);
        let bound = 2.5 * delta(0.4) * g + 4.0 * f32::EPSILON * hi.abs().max(lo.abs());
        assert!(
            bound < 1e-5,
            "{fill:?}: steepest {g} m/m bounds the error by {bound:e}"
        );
        let want: Vec<f64> = poses
            .iter()
            .map(|p| f64::from(protrusion(&map, p, &body)))
            .collect();
        let gmap = GpuMap::new(&gpu, &map).unwrap();
        let pose_buf = gpu.upload("poses", bytemuck::cast_slice(&poses)).unwrap();
        // Every other slot of the output, the others left as they were.
        let out = gpu
            .upload("clearance", &vec![f32::NAN; 2 * poses.len() + 1])
            .unwrap();
        let ops = PatchOperands {
            map: &gmap,
            poses: &pose_buf,
            out: &out,
        };
        let mut cache = BindCache::default();
        let mut uniforms = Uniforms::new(&gpu, 1).unwrap();
        let mut rec = Recorder::new(&gpu, &mut cache, &mut uniforms);
        let shape = ClearanceShape {
            batch: poses.len(),
            body: &body,
            poses: RowLayout::packed(POSE_DIM),
            out: RowLayout::new(2, 1),
        };
        kernel.record_clearance(&mut rec, ops, &shape).unwrap();
        rec.submit_and_wait().unwrap();
        let all = gpu.read(&out, 2 * poses.len() + 1).unwrap();
        assert!(
            all.iter().step_by(2).all(|v| v.is_nan()),
            "{fill:?}: wrote between"
        );
        let got: Vec<f32> = all[1..].iter().step_by(2).copied().collect();
        assert_close(&format!("clearance, {fill:?}"), &got, &want, 1e-6, 1e-5);
        // The map holds rocks up to 0.3 m: some poses have one under the chassis.
        assert!(
            want.iter().any(|&v| v > 0.05),
            "{fill:?}: no rock under any pose"
        );
    }
    let bad = Body {
        track: 0.0,
        ..Body::default()
    };
    let map = rough_map(&mut rng, Fill::Min);
    let gmap = GpuMap::new(&gpu, &map).unwrap();
    let pose_buf = gpu.upload("poses", bytemuck::cast_slice(&poses)).unwrap();
    let out = gpu.zeroed("clearance", 4).unwrap();
    let ops = PatchOperands {
        map: &gmap,
        poses: &pose_buf,
        out: &out,
    };
    let mut cache = BindCache::default();
    let mut uniforms = Uniforms::new(&gpu, 1).unwrap();
    let mut rec = Recorder::new(&gpu, &mut cache, &mut uniforms);
    let packed = |batch, body| ClearanceShape {
        batch,
        body,
        poses: RowLayout::packed(POSE_DIM),
        out: RowLayout::packed(1),
    };
    let e = kernel
        .record_clearance(&mut rec, ops, &packed(2, &bad))
        .unwrap_err();
    assert!(e.to_string().contains("body"), "{e}");
    // Five outputs do not fit a buffer of four.
    let e = kernel
        .record_clearance(&mut rec, ops, &packed(5, &Body::default()))
        .unwrap_err();
    assert!(e.to_string().contains("do not fit"), "{e}");
}

#[test]
fn strided_poses_and_a_history_slot() {
    let Some(gpu) = gpu_or_skip("strided_poses_and_a_history_slot") else {
        return;
    };
    let kernel = Patches::new(&gpu).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let map = rough_map(&mut rng, Fill::RobotHeight);
    let gmap = GpuMap::new(&gpu, &map).unwrap();
    let poses: Vec<Pose> = poses(&mut rng).into_iter().take(37).collect();
    // A patch size that is not a power of two, and a history row padded to a multiple of 4.
    let spec = PatchSpec {
        length: 0.6,
        ..PatchSpec::centred(9)
    };
    let (n, ld, slots, t) = (spec.values(), 84, 5, 3);
    let b = poses.len();
    // Poses at stride 8 after 3 leading values, the padding NaN.
    let mut padded = vec![f32::NAN; 3 + b * 8];
    for (k, p) in poses.iter().enumerate() {
        padded[3 + 8 * k..3 + 8 * k + 6].copy_from_slice(&p.to_array());
    }
    let pose_buf = gpu.upload("poses", &padded).unwrap();
    // The history: the other slots and the row padding hold their own values, slot t NaN.
    let mut history: Vec<f32> = (0..b * slots * ld).map(|i| i as f32).collect();
    for k in 0..b {
        let at = (k * slots + t) * ld;
        history[at..at + n].fill(f32::NAN);
    }
    let out = gpu.upload("history", &history).unwrap();
    let shape = PatchShape {
        batch: b,
        spec,
        poses: RowLayout::new(8, 3),
        out: RowLayout::slot(t, slots, ld),
        ..PatchShape::packed(b, spec)
    };
    let ops = PatchOperands {
        map: &gmap,
        poses: &pose_buf,
        out: &out,
    };
    run_cut(&gpu, &kernel, ops, &shape);
    let got = gpu.read(&out, history.len()).unwrap();
    let want = cpu(&map, &poses, &spec);
    let mut slot = Vec::with_capacity(b * n);
    for k in 0..b {
        let at = (k * slots + t) * ld;
        slot.extend_from_slice(&got[at..at + n]);
        history[at..at + n].copy_from_slice(&got[at..at + n]);
    }
    let want64: Vec<f64> = want.iter().map(|&v| v as f64).collect();
    assert_close("history slot", &slot, &want64, 1e-6, 1e-5);
    // Everything outside slot t's patches is as it was.
    assert_eq!(got, history, "values outside slot {t} changed");
}

#[test]
fn several_steps_per_candidate_go_to_consecutive_slots_in_model_units() {
    // The resident cycle's cut: steps 1 and 2 of each candidate's three poses into slots 2
    // and 3 of its five, in the model's units, in one dispatch. Against the same kernel's
    // one-step cuts as cut, normalised on the host: a subtraction and a division (WGSL's
    // division may be 2.5 ulp off), the rest bit for bit; the other slots untouched.
    let name = "several_steps_per_candidate_go_to_consecutive_slots_in_model_units";
    let Some(gpu) = gpu_or_skip(name) else {
        return;
    };
    let kernel = Patches::new(&gpu).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let map = rough_map(&mut rng, Fill::RobotHeight);
    let gmap = GpuMap::new(&gpu, &map).unwrap();
    let poses: Vec<Pose> = poses(&mut rng).into_iter().take(3 * 11).collect();
    let spec = PatchSpec::centred(7);
    let (n, ld, slots, (mean, std)) = (spec.values(), 52, 5, (-0.23f32, 0.056f32));
    let b = poses.len() / 3;
    let pose_buf = gpu.upload("poses", bytemuck::cast_slice(&poses)).unwrap();
    let history: Vec<f32> = (0..b * slots * ld).map(|i| i as f32).collect();
    let out = gpu.upload("history", &history).unwrap();
    let shape = PatchShape {
        poses: RowLayout {
            first: 1,
            ..RowLayout::grouped(POSE_DIM, 0, 3)
        },
        out: RowLayout {
            first: 2,
            ..RowLayout::grouped(ld, 0, slots)
        },
        steps: 2,
        model_units: Some((mean, std)),
        ..PatchShape::packed(b, spec)
    };
    let ops = PatchOperands {
        map: &gmap,
        poses: &pose_buf,
        out: &out,
    };
    run_cut(&gpu, &kernel, ops, &shape);
    let got = gpu.read(&out, history.len()).unwrap();
    let raw = kernel.cut(&gpu, &gmap, &poses, &spec).unwrap();
    let mut want = history.clone();
    for k in 0..b {
        for step in 1..3 {
            let from = &raw[(3 * k + step) * n..][..n];
            let at = (k * slots + 1 + step) * ld;
            for (w, v) in want[at..at + n].iter_mut().zip(from) {
                *w = (v - mean) / std;
            }
        }
    }
    assert_ulps("two steps in model units", &got, &want, 3);
    let bad = PatchShape {
        model_units: Some((0.0, 0.0)),
        ..shape
    };
    let mut cache = BindCache::default();
    let mut uniforms = Uniforms::new(&gpu, 1).unwrap();
    let mut rec = Recorder::new(&gpu, &mut cache, &mut uniforms);
    let e = kernel.record(&mut rec, ops, &bad).unwrap_err();
    assert!(e.to_string().contains("std"), "{e}");
}

#[test]
fn bad_cuts_are_refused() {
    let Some(gpu) = gpu_or_skip("bad_cuts_are_refused") else {
        return;
    };
    let kernel = Patches::new(&gpu).unwrap();
    let map = ElevationMap::flat(0.1, [0.0, 0.0], 10, 10, 0.0).unwrap();
    let gmap = GpuMap::new(&gpu, &map).unwrap();
    let spec = PatchSpec::centred(4);
    let poses = gpu.zeroed("poses", 4 * 6).unwrap();
    let out = gpu.zeroed("out", 4 * 16).unwrap();
    let mut cache = BindCache::default();
    let mut uniforms = Uniforms::new(&gpu, 4).unwrap();
    let mut rec = Recorder::new(&gpu, &mut cache, &mut uniforms);
    let ops = PatchOperands {
        map: &gmap,
        poses: &poses,
        out: &out,
    };
    let fits = PatchShape::packed(4, spec);
    assert!(kernel.record(&mut rec, ops, &fits).is_ok());
    let refused = [
        PatchShape::packed(5, spec),
        PatchShape {
            out: RowLayout::slot(1, 2, 16),
            ..fits
        },
        PatchShape {
            poses: RowLayout::packed(5),
            ..fits
        },
        PatchShape {
            spec: PatchSpec { clip: -1.0, ..spec },
            ..fits
        },
        PatchShape { steps: 0, ..fits },
        // Two steps of four poses each need eight.
        PatchShape { steps: 2, ..fits },
    ];
    for shape in &refused {
        assert!(kernel.record(&mut rec, ops, shape).is_err(), "{shape:?}");
    }
    let aliased = PatchOperands { out: &poses, ..ops };
    assert!(kernel.record(&mut rec, aliased, &fits).is_err());
    let mut bad = vec![Pose::default(); 3];
    bad[2].x = f32::NAN;
    let e = kernel.cut(&gpu, &gmap, &bad, &spec).unwrap_err();
    assert!(e.to_string().contains("poses"), "{e}");
}
