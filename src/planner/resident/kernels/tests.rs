//! Each MPPI kernel, recorded alone on small seeded inputs, against its CPU twin (the function
//! the host loop runs: `Normaliser::action`, `integrate_chunk`, `slide_windows`,
//! `Cost::evaluate`, `importance_weights` and `effective_samples`,
//! `weighted_update`). Outputs are poisoned with NaN first, so a value a kernel fails to
//! write, or writes where it should not, fails the comparison.
//!
//! Tolerances, from the arithmetic (`ε = 2^-23`): copies and single correctly rounded adds
//! are bit-exact (slide, and the best index, its cost and the finite count of the weights). A
//! division may be off by 2.5 ulp in WGSL (exact on lavapipe), so the normalisations allow 3
//! ulp. Multiply-adds may be fused by the GPU compiler (Vulkan allows it) where the CPU rounds
//! twice, and WGSL's `exp` and `sqrt` are less exact than Rust's (`exp`: 3 + 2|x| ulp), so
//! integrate, cost, weights and update get bounds derived at each test.

use super::*;
use crate::gpu::rows::RowLayout;
use crate::gpu::testing::{EPS, assert_ulps, assert_within, gpu_or_skip, random, run};
use crate::planner::engine_rollout::{
    Chunk, Normaliser, Slide, Windows, integrate_chunk, slide_windows,
};
use crate::planner::mppi::{effective_samples, importance_weights, weighted_update};
use crate::planner::resident::layout::Incoming;
use crate::planner::{Cost, CostContext, MppiParams};
use crate::world::clearance::protrusion;
use crate::world::{ElevationMap, Fill};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn kernels(gpu: &Gpu) -> MppiKernels {
    MppiKernels::new(gpu).unwrap()
}

fn nans(len: usize) -> Vec<f32> {
    vec![f32::NAN; len]
}

/// A normaliser with non-trivial statistics (the paper's pose scale).
fn normaliser() -> Normaliser {
    Normaliser {
        pose_scale: [0.15, 0.05, 0.03, 0.05, 0.05, 0.25],
        action_mean: [0.4, -0.1],
        action_std: [0.3, 0.7],
        patch_mean: 0.1,
        patch_std: 0.4,
    }
}

#[test]
fn futures_match_the_normalised_actions() {
    let Some(gpu) = gpu_or_skip("futures_match_the_normalised_actions") else {
        return;
    };
    let d = CycleDims {
        k: 37,
        n: 9,
        t: 4,
        p: 3,
    };
    let norm = normaliser();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let controls = random(&mut rng, 2 * d.k * d.n);
    let cb = gpu.upload("controls", &controls).unwrap();
    let fb = gpu.upload("future", &nans(4 * d.k * d.p)).unwrap();
    let past = [[0.3, -0.2], [0.8, 0.1], [-0.4, 0.5], [0.6, 0.9]];
    // Snapshots, the reference's two-step blend, and three steps reaching past the plan.
    let blends = [
        [1.0, 0.0, 0.0, 0.0],
        [0.5, 0.5, 0.0, 0.0],
        [0.4, 0.35, 0.25, 0.0],
    ];
    for (taps, chunk) in blends
        .iter()
        .flat_map(|t| (0..d.n / d.p).map(move |c| (*t, c)))
    {
        run(&gpu, |rec| {
            let shape = FuturesShape {
                chunk,
                mean: norm.action_mean,
                deviation: norm.action_std,
                taps,
                past,
            };
            let ops = FuturesOperands {
                controls: &cb,
                future: &fb,
            };
            kernels(&gpu).futures(rec, d, &shape, ops).unwrap()
        });
        // The decoder's `[K·P, 4]` future rows: the actions in columns 0-1, 2-3 untouched.
        let mut want = nans(4 * d.k * d.p);
        let mut scale = vec![0f64; want.len()];
        for (row, w) in want.chunks_mut(4).enumerate() {
            let (k, j) = (row / d.p, row % d.p);
            let g = chunk * d.p + j;
            let (mut u, mut size) = ([0f32; 2], [0f64; 2]);
            for (t, tap) in taps.iter().enumerate() {
                let c = if t <= g {
                    let at = 2 * (k * d.n + g - t);
                    [controls[at], controls[at + 1]]
                } else {
                    past[t - g - 1]
                };
                u = [u[0] + tap * c[0], u[1] + tap * c[1]];
                size = [0, 1].map(|i| size[i] + f64::from((tap * c[i]).abs()));
            }
            w[..2].copy_from_slice(&norm.action(u));
            for i in 0..2 {
                scale[row * 4 + i] = size[i] / f64::from(norm.action_std[i]);
            }
        }
        let got = gpu.read(&fb, want.len()).unwrap();
        // Four products summed (each step rounds by at most half an ulp of the running sum,
        // which the sum of |terms| bounds; a fused multiply-add rounds less), then a
        // subtraction and a division (up to 2.5 ulp in WGSL). The snapshot taps multiply by
        // 1 and add 0: exact, and the bound is the plain 3 ulp.
        let eps = f64::from(f32::EPSILON);
        assert_within(
            &format!("futures, taps {taps:?}, chunk {chunk}"),
            &got,
            &want,
            |i| eps * (4.0 * scale[i] + 3.0 * f64::from(want[i].abs())),
        );
    }
}

#[test]
fn integrate_matches_integrate_chunk_with_dead_candidates() {
    let Some(gpu) = gpu_or_skip("integrate_matches_integrate_chunk_with_dead_candidates") else {
        return;
    };
    // K = 70: two workgroups; two chunks, the second starting from the kernel's own state.
    let d = CycleDims {
        k: 70,
        n: 6,
        t: 4,
        p: 3,
    };
    let norm = normaliser();
    // Heading close to π, so yaws wrap.
    let start = Pose {
        x: 1.5,
        y: -0.5,
        z: 0.2,
        roll: 0.05,
        pitch: -0.02,
        yaw: 3.05,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let chunks = d.n / d.p;
    let mut predicted: Vec<Vec<f32>> = (0..chunks)
        .map(|_| random(&mut rng, 6 * d.k * d.p))
        .collect();
    // Dead candidates: a NaN z at chunk 0 step 1, an infinite x at chunk 1 step 0, a NaN
    // yaw at the last step of all.
    predicted[0][(3 * d.p + 1) * 6 + 2] = f32::NAN;
    predicted[1][(5 * d.p) * 6] = f32::INFINITY;
    predicted[1][(8 * d.p + d.p - 1) * 6 + 5] = f32::NAN;
    for frame in [DeltaFrame::Body, DeltaFrame::World] {
        let mut current = vec![start; d.k];
        let mut dead = vec![false; d.k];
        let mut out = vec![Pose::default(); d.k * d.n];
        let mut cut = vec![Pose::default(); d.k * d.p];
        let kn = kernels(&gpu);
        // Rows of the decoder's output width, NaN between the deltas: the stride is honoured.
        let ld = crate::gpu::scratch::OUTPUT_LD;
        let pb = gpu.zeroed("predicted", ld * d.k * d.p).unwrap();
        let sb = gpu.upload("state", &nans(STATE_VALUES * d.k)).unwrap();
        let tb = gpu.upload("trajectories", &nans(6 * d.k * d.n)).unwrap();
        let cb = gpu.upload("cut at", &nans(6 * d.k * d.p)).unwrap();
        for (c, pred) in predicted.iter().enumerate() {
            let at = Chunk {
                p: d.p,
                horizon: d.n,
                chunk: c,
                start,
            };
            let cpu = (
                (&mut current[..], &mut dead[..]),
                (&mut out[..], &mut cut[..]),
            );
            integrate_chunk(&norm, frame, at, pred, cpu.0, cpu.1);
            let rows: Vec<f32> = pred
                .chunks_exact(6)
                .flat_map(|r| r.iter().copied().chain([f32::NAN; 2]))
                .collect();
            gpu.queue.write_buffer(&pb, 0, bytemuck::cast_slice(&rows));
            run(&gpu, |rec| {
                let shape = IntegrateShape {
                    chunk: c,
                    scale: norm.pose_scale,
                    frame,
                    start,
                    predicted_ld: ld,
                };
                let ops = IntegrateOperands {
                    predicted: &pb,
                    state: &sb,
                    trajectories: &tb,
                    cut_at: &cb,
                };
                kn.integrate(rec, d, &shape, ops).unwrap()
            });
            // Per step, contraction may skip up to three roundings of values ≤ 0.25 (the
            // scaled delta, the two rotated products: 0.4 ulp of 1, 5e-8), the portable
            // sincos may differ by 2 ulp of 1 times a delta ≤ 0.15 (4e-8), a yaw half an ulp
            // of π apart turns a delta ≤ 0.15 by 2e-8, and the sum of inputs that differ may
            // round 1 ulp of the pose (|x| < 3: 2.4e-7) apart: under 4e-7 a step, and the
            // differences add up over the chunks' steps (4e-7 per step of the horizon).
            let tol = 4e-7 * ((c + 1) * d.p) as f64;
            let what = format!("integrate {frame:?}, chunk {c}");
            let got = gpu.read(&cb, 6 * d.k * d.p).unwrap();
            assert_within(
                &format!("{what}: cut poses"),
                &got,
                bytemuck::cast_slice(&cut),
                |_| tol,
            );
            let got = gpu.read(&sb, STATE_VALUES * d.k).unwrap();
            let want: Vec<f32> = current
                .iter()
                .zip(&dead)
                .flat_map(|(p, &dead)| {
                    let mut v = p.to_array().to_vec();
                    v.extend([f32::from(u8::from(dead)), f32::NAN]);
                    v
                })
                .collect();
            // The flag and the unused value: exact (NaN stays NaN, nothing writes it).
            assert_within(&format!("{what}: state"), &got, &want, |i| {
                if i % STATE_VALUES < 6 { tol } else { 0.0 }
            });
        }
        assert!(dead[3] && dead[5] && dead[8] && dead.iter().filter(|d| **d).count() == 3);
        let got = gpu.read(&tb, 6 * d.k * d.n).unwrap();
        let tol = 4e-7 * d.n as f64;
        let want: &[f32] = bytemuck::cast_slice(&out);
        assert_within(
            &format!("integrate {frame:?}: trajectories"),
            &got,
            want,
            |_| tol,
        );
    }
}

/// `values` in rows of `width` laid out `ld` apart, the padding NaN.
fn pad(values: &[f32], width: usize, ld: usize) -> Vec<f32> {
    let mut out = nans(values.len() / width * ld);
    for (o, v) in out.chunks_mut(ld).zip(values.chunks(width)) {
        o[..width].copy_from_slice(v);
    }
    out
}

#[test]
fn slide_matches_slide_windows_from_shared_and_in_place() {
    let Some(gpu) = gpu_or_skip("slide_matches_slide_windows_from_shared_and_in_place") else {
        return;
    };
    let kn = kernels(&gpu);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    // T > P (slots kept) and T < P (only the chunk's last T steps kept); 3×3 patches in rows
    // of 12 as the scratch pads them.
    for (t, p) in [(4, 3), (2, 3)] {
        let d = CycleDims { k: 70, n: p, t, p };
        let (ss, ld_patch) = (9, 12);
        let widths = [(ss, ld_patch), (2, 4), (6, 8)];
        let shared = Windows {
            patches: random(&mut rng, t * ss),
            actions: random(&mut rng, t * 2),
            deltas: random(&mut rng, t * 6),
        };
        let (patches, actions, deltas) = (
            random(&mut rng, d.k * p * ss),
            random(&mut rng, d.k * p * 2),
            random(&mut rng, d.k * p * 6),
        );
        let dead: Vec<bool> = (0..d.k).map(|k| k % 7 == 2).collect();
        let mut state = nans(STATE_VALUES * d.k);
        for (s, &dead) in state.chunks_mut(STATE_VALUES).zip(&dead) {
            s[6] = f32::from(u8::from(dead));
        }
        let state = gpu.upload("state", &state).unwrap();
        // The shared batch-1 window as the resident cycle uploads it.
        let mut window = pad(&shared.patches, ss, ld_patch);
        window.extend(pad(&shared.actions, 2, 4));
        window.extend(pad(&shared.deltas, 6, 8));
        let window = gpu.upload("window", &window).unwrap();
        // The incoming rows: the future-action rows `[K·P, 4]`, the decoder's `[K·P, 6]`.
        let future = gpu.upload("future", &pad(&actions, 2, 4)).unwrap();
        let predicted = gpu.upload("predicted", &deltas).unwrap();
        let new = Slide {
            k: d.k,
            shared: true,
            patches: &patches,
            deltas: &deltas,
            actions: &actions,
            dead: &dead,
        };
        let mut first = Windows::default();
        slide_windows((t, p, ss), &shared, &mut first, &new);
        let mut second = Windows::default();
        slide_windows(
            (t, p, ss),
            &first,
            &mut second,
            &Slide {
                shared: false,
                ..new
            },
        );
        for (from_shared, old, want) in [(true, &shared, &first), (false, &first, &second)] {
            // In place, the window starts as the CPU's (its fresh patches included).
            let start = |v: &[f32], (w, ld): (usize, usize)| {
                if from_shared {
                    nans(d.k * t * ld)
                } else {
                    pad(v, w, ld)
                }
            };
            let bufs = [
                gpu.upload("patches", &start(&old.patches, widths[0]))
                    .unwrap(),
                gpu.upload("actions", &start(&old.actions, widths[1]))
                    .unwrap(),
                gpu.upload("deltas", &start(&old.deltas, widths[2]))
                    .unwrap(),
            ];
            let incoming = [
                None,
                Some(Incoming {
                    rows: &future,
                    stride: 4,
                }),
                Some(Incoming {
                    rows: &predicted,
                    stride: 6,
                }),
            ];
            let offsets = [0, t * ld_patch, t * (ld_patch + 4)];
            run(&gpu, |rec| {
                for i in 0..3 {
                    let part = WindowPart {
                        window: &bufs[i],
                        shared: RowLayout::new(widths[i].1, offsets[i]),
                        width: widths[i].0,
                        incoming: incoming[i],
                        zero_dead: i == 2,
                    };
                    let from = if from_shared {
                        SlideFrom::Shared
                    } else {
                        SlideFrom::InPlace
                    };
                    let ops = SlideOperands {
                        shared: &window,
                        state: &state,
                    };
                    kn.slide(rec, d, &part, from, ops).unwrap();
                }
            });
            let mut want_patches = pad(&want.patches, ss, ld_patch);
            if from_shared {
                // The patches' fresh slots are left for the patch kernel.
                for row in want_patches.chunks_mut(ld_patch * t) {
                    row[d.keep() * ld_patch..].fill(f32::NAN);
                }
            }
            let wants = [
                want_patches,
                pad(&want.actions, 2, 4),
                pad(&want.deltas, 6, 8),
            ];
            for (i, (b, w)) in bufs.iter().zip(&wants).enumerate() {
                let got = gpu.read(b, w.len()).unwrap();
                let what = format!("slide T={t} P={p} shared={from_shared}, part {i}");
                // Copies and zeros: bit-exact, the row padding untouched.
                assert_ulps(&what, &got, w, 0);
            }
        }
    }
}

#[test]
fn cost_matches_the_builtin_cost() {
    let Some(gpu) = gpu_or_skip("cost_matches_the_builtin_cost") else {
        return;
    };
    let d = CycleDims {
        k: 70,
        n: 6,
        t: 4,
        p: 3,
    };
    // Cell centres over x ∈ [-1, 2], y ∈ [-1, 1], a 0.15 m rock at (0.5, 0) that rises
    // into some poses' chassis.
    let heights = (0..21 * 31)
        .map(|i| {
            let (x, y) = (-1.0 + 0.1 * (i % 31) as f32, -1.0 + 0.1 * (i / 31) as f32);
            0.15 * (-((x - 0.5).powi(2) + y * y) / 0.01).exp()
        })
        .collect();
    let map = ElevationMap::new(0.1, [-1.0, -1.0], 21, 31, heights, Fill::Min).unwrap();
    let w = CostWeights::default();
    let goal = [1.5, 0.3];
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut poses: Vec<Pose> = (0..d.k * d.n)
        .map(|_| Pose {
            x: rng.random_range(-1.5..2.5),
            y: rng.random_range(-1.5..1.5),
            z: rng.random_range(-0.2..0.2),
            roll: rng.random_range(-0.3..0.3),
            pitch: rng.random_range(-0.3..0.3),
            yaw: rng.random_range(-3.0..3.0),
        })
        .collect();
    // Every third pose near the rock.
    for p in poses.iter_mut().step_by(3) {
        (p.x, p.y) = (rng.random_range(0.3..0.7), rng.random_range(-0.2..0.2));
    }
    // On the map's edges (inside), dead from step 2 on (NaN poses, as integrate writes),
    // an infinite x, a NaN height alone, and a distance whose square overflows.
    (poses[0].x, poses[1].y) = (2.0, -1.0);
    poses[d.n + 2..2 * d.n].fill(Pose::from_array([f32::NAN; 6]));
    poses[2 * d.n + 4].x = f32::INFINITY;
    poses[3 * d.n + 1].z = f32::NAN;
    poses[4 * d.n + 5].x = 1e20;
    let ctx = CostContext {
        map: &map,
        goal,
        start: poses[0],
    };
    let controls = vec![[0.0; 2]; d.k * d.n];
    let mut want = vec![0.0; d.k];
    Cost::Builtin(w).evaluate(&ctx, &poses, &controls, d.n, &mut want);
    let tb = gpu
        .upload("trajectories", bytemuck::cast_slice(&poses))
        .unwrap();
    // The clearance kernel has its own test (resident::patch): here its CPU twin's values.
    let rise: Vec<f32> = poses.iter().map(|p| protrusion(&map, p, &w.body)).collect();
    assert!(rise.iter().filter(|&&r| r > w.free_height).count() > 5);
    let rb = gpu.upload("protrusion", &rise).unwrap();
    let out_off = 3;
    let ob = gpu.upload("costs", &nans(out_off + d.k + 1)).unwrap();
    run(&gpu, |rec| {
        let shape = CostShape {
            weights: &w,
            goal,
            bounds: map.bounds(),
            out_off,
        };
        let ops = CostOperands {
            trajectories: &tb,
            protrusion: &rb,
            out: &ob,
        };
        kernels(&gpu).cost(rec, d, &shape, ops).unwrap()
    });
    let got = gpu.read(&ob, out_off + d.k + 1).unwrap();
    assert!(
        got[..out_off]
            .iter()
            .chain(&got[out_off + d.k..])
            .all(|v| v.is_nan())
    );
    let got = &got[out_off..out_off + d.k];
    // A trajectory with a non-finite pose component, or a cost that overflows, is dead
    // (NaN) on both backends, the same candidates.
    assert!(want[0].is_finite() && want[1..5].iter().all(|c| c.is_nan()));
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert_eq!(g.is_nan(), w.is_nan(), "candidate {i}: gpu {g}, cpu {w}");
    }
    let finite = |v: &[f32]| -> Vec<f32> {
        v.iter()
            .zip(&want)
            .map(|(g, w)| if w.is_finite() { *g } else { f32::NAN })
            .collect()
    };
    // Every term is non-negative, so the cost S bounds every partial sum and term. Both
    // sides compute `sqrt(dx² + dy²)` (WGSL's sqrt within 1 ulp of the correctly rounded
    // one Rust's is) and the same correctly rounded `protrusion − free_height`, and up to
    // 8 roundings (the products and sums, which may be fused) may differ, each by at most
    // ε·S: 10ε·S per step, N + 1 terms.
    let tol = |i: usize| 10.0 * (d.n + 1) as f64 * EPS * f64::from(want[i]).abs();
    assert_within("cost", &finite(got), &finite(&want), tol);
}

#[test]
fn weights_match_importance_weights() {
    let Some(gpu) = gpu_or_skip("weights_match_importance_weights") else {
        return;
    };
    let kn = kernels(&gpu);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut costs: Vec<f32> = (0..300).map(|_| rng.random_range(0.0..20.0)).collect();
    // Unusable candidates, a far outlier (its weight underflows), and the minimum twice, in
    // different lanes of the 256-wide reduction (the lower index wins).
    for (i, c) in [(5, f32::NAN), (77, f32::INFINITY), (150, f32::NEG_INFINITY)] {
        costs[i] = c;
    }
    costs[200] = 5e4;
    (costs[10], costs[260]) = (-1.0, -1.0);
    // Beyond the median's sample of 1024, with ties (whole costs), a NaN inside the sample.
    let mut wide: Vec<f32> = (0..1500).map(|_| rng.random_range(0..40) as f32).collect();
    wide[3] = f32::NAN;
    let cases: Vec<(&str, Vec<f32>, f32)> = vec![
        ("K=300 λ=1", costs.clone(), 1.0),
        ("K=300 λ=0.05", costs.clone(), 0.05),
        ("K=300 λ=0", costs.clone(), 0.0),
        ("K=7 λ=2", costs[..7].to_vec(), 2.0),
        ("K=1500 ties λ=0.3", wide, 0.3),
        // The median ties with the best: a temperature of 0, all weight on the best.
        ("half tie", vec![3.0, 1.0, 1.0, 1.0, 1.0, 2.0, 4.0], 1.0),
        ("all NaN", vec![f32::NAN; 5], 1.0),
    ];
    for (what, costs, lambda) in cases {
        let d = CycleDims {
            k: costs.len(),
            n: 3,
            t: 1,
            p: 3,
        };
        let costs_off = SUMMARY_HEADER + 2 * d.n;
        let mut summary = nans(costs_off);
        summary.extend(&costs);
        let sb = gpu.upload("summary", &summary).unwrap();
        let wb = gpu.upload("weights", &nans(d.k)).unwrap();
        run(&gpu, |rec| {
            let shape = WeightsShape { lambda, costs_off };
            let ops = WeightsOperands {
                summary: &sb,
                weights: &wb,
            };
            kn.weights(rec, d, &shape, ops).unwrap()
        });
        let header = gpu.read(&sb, SUMMARY_HEADER).unwrap();
        let got = gpu.read(&wb, d.k).unwrap();
        let finite = costs.iter().filter(|c| c.is_finite()).count();
        assert_eq!(header[3].to_bits() as usize, finite, "{what}: finite count");
        let mut want = Vec::new();
        let Ok(best) = importance_weights(&costs, lambda, &mut want) else {
            assert_eq!(finite, 0, "{what}");
            assert_eq!(header[0].to_bits(), u32::MAX, "{what}: no best");
            assert!(header[1].is_nan() && header[2] == 0.0, "{what}: {header:?}");
            assert!(got.iter().all(|w| w.is_nan()), "{what}: weights written");
            continue;
        };
        // A comparison and copies: exact.
        assert_eq!(header[0].to_bits() as usize, best, "{what}: best");
        assert_eq!(
            header[1].to_bits(),
            costs[best].to_bits(),
            "{what}: its cost"
        );
        // w_k = e_k / Σ e with e_k = exp(x_k), x_k = −(S_k − min)/T, T = λ·(median − min):
        // T is exact on both (a comparison, a subtraction and a product in f32). Relative to
        // w_k: the GPU's division in x_k (2.5 ulp, so 3.5|x_k|ε in e_k), its exp (3 + 2|x_k|
        // ulp; Rust's is within 1), the sums in different orders (the CPU's in sequence
        // within (K − 1)ε, the GPU's strided then tree within (K/256 + 8)ε) and the final
        // division (2.5 + 0.5 ulp). Plus f32::MIN_POSITIVE absolute: a GPU may flush the
        // subnormal weights of far candidates to 0.
        let k = d.k as f64;
        let t = f64::from(crate::planner::mppi::temperature(
            &costs,
            lambda,
            costs[best],
        ));
        let x = |i: usize| {
            let c = f64::from(costs[i]);
            if c.is_finite() && t > 0.0 {
                (c - f64::from(costs[best])) / t
            } else {
                0.0
            }
        };
        let rel = |i: usize| EPS * (3.0 + 1.0 + 5.5 * x(i) + (k - 1.0) + k / 256.0 + 8.0 + 3.0);
        let tol = |i: usize| rel(i) * f64::from(want[i]) + f64::from(f32::MIN_POSITIVE);
        if t == 0.0 {
            // One-hot: exact.
            assert_ulps(&format!("weights {what}"), &got, &want, 0);
        } else {
            assert_within(&format!("weights {what}"), &got, &want, tol);
        }
        // 1/Σw²: twice the weights' relative error, and a sum of K squares.
        let ess = effective_samples(&want);
        let worst = (0..d.k).map(rel).fold(0.0, f64::max);
        let ess_tol = (2.0 * worst + 2.0 * k * EPS) * f64::from(ess);
        assert_within(&format!("ess {what}"), &header[2..3], &[ess], |_| ess_tol);
    }
}

#[test]
fn update_matches_weighted_update() {
    let Some(gpu) = gpu_or_skip("update_matches_weighted_update") else {
        return;
    };
    let kn = kernels(&gpu);
    // 2N = 80 outputs: two workgroups.
    let d = CycleDims {
        k: 300,
        n: 40,
        t: 1,
        p: 40,
    };
    let params = MppiParams {
        samples: d.k,
        horizon: d.n,
        ..MppiParams::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    // Controls past the limits, so the clamp of the sum matters.
    let mut controls: Vec<f32> = (0..2 * d.k * d.n)
        .map(|_| rng.random_range(-1.5..1.5))
        .collect();
    let mut costs: Vec<f32> = (0..d.k).map(|_| rng.random_range(0.0..3.0)).collect();
    // A dead candidate: NaN cost, weight 0, and NaN controls that must be skipped.
    costs[9] = f32::NAN;
    controls[2 * 9 * d.n..2 * 10 * d.n].fill(f32::NAN);
    let cb = gpu.upload("controls", &controls).unwrap();
    let u: &[[f32; 2]] = bytemuck::cast_slice(&controls);
    for lambda in [0.5, 0.0] {
        let mut w = Vec::new();
        importance_weights(&costs, lambda, &mut w).unwrap();
        let want = weighted_update(&w, u, d.n, &params);
        let wb = gpu.upload("weights", &w).unwrap();
        let out_off = 4;
        let ob = gpu.upload("nominal", &nans(out_off + 2 * d.n + 1)).unwrap();
        run(&gpu, |rec| {
            let shape = UpdateShape {
                u_min: params.u_min,
                u_max: params.u_max,
                out_off,
            };
            let ops = UpdateOperands {
                controls: &cb,
                weights: &wb,
                out: &ob,
            };
            kn.update(rec, d, &shape, ops).unwrap()
        });
        let got = gpu.read(&ob, out_off + 2 * d.n + 1).unwrap();
        assert!(got[..out_off].iter().all(|v| v.is_nan()) && got[out_off + 2 * d.n].is_nan());
        // The same sum in the same order; the GPU may fuse each `acc + w·u`, skipping the
        // product's rounding (ε/2 of |w·u|) and so moving every later partial sum by up to
        // one rounding (ε of the sum, ≤ max |u| as Σw = 1): within 2Kε·max|u|. λ = 0 sums one
        // product 1·u: exact.
        let tol = if lambda == 0.0 {
            0.0
        } else {
            2.0 * d.k as f64 * EPS * 1.5
        };
        let what = format!("update λ={lambda}");
        assert_within(
            &what,
            &got[out_off..out_off + 2 * d.n],
            bytemuck::cast_slice(&want),
            |_| tol,
        );
    }
}
