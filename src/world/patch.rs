//! Terrain patches: the `S×S` height samples around a robot that the model reads (SPEC §6–7),
//! cut on the CPU here and on the GPU by `shaders/patch.wgsl` (`planner::resident::patch`) with
//! the same f32 formula.
//!
//! # Convention
//!
//! A patch covers a rectangle aligned with the robot's heading whose size, placement along the
//! heading and row/column layout a [`PatchSpec`] gives (the checkpoint's `vertiformer.patch`,
//! `model::patch`). Roll and pitch are ignored (the rectangle is projected vertically). Sample
//! `(i, j)` of an `S×S` patch, stored at `i·S + j`, lies at forward offset `a` and lateral offset
//! `b` (+ to the left of the body) as [`PatchSpec::sample_offsets`] says, at the world point
//! `x = px + a·cos(yaw) − b·sin(yaw)`, `y = py + a·sin(yaw) + b·cos(yaw)`.
//!
//! Its value is the bilinear height there ([`ElevationMap::height_at`], unknown and off-map
//! corners taking the map's fill for the robot's `z`), relative to the robot:
//! `clamp(h − z, −clip, clip) / clip` (`clip` 0.5 m in the reference), so always in `[−1, 1]`.
//!
//! `cos(yaw)` and `sin(yaw)` come from [`sincos`], a polynomial the WGSL kernel evaluates with
//! the same operations, so the two backends do not depend on the accuracy of a GPU's own
//! `sin`/`cos` (which Vulkan allows to be off by 2⁻¹¹).

use rayon::prelude::*;

use crate::error::{Error, Result};
pub use crate::model::patch::{PatchAxes, PatchSpec};
use crate::world::angle::sincos;
use crate::world::{ElevationMap, Pose};

/// Batches from this many poses on are cut in parallel.
const PARALLEL_FROM: usize = 16;

/// The `(forward, lateral)` offsets of every sample of a patch, row-major.
struct Offsets {
    samples: Vec<(f32, f32)>,
    size: usize,
}

impl Offsets {
    fn of(spec: &PatchSpec) -> Offsets {
        let s = spec.size;
        Offsets {
            samples: (0..s * s)
                .map(|k| spec.sample_offsets(k / s, k % s))
                .collect(),
            size: s,
        }
    }

    /// The four corner samples, where the sample points' extremes are.
    fn corners(&self) -> [(f32, f32); 4] {
        let s = self.size;
        [0, s - 1, s * (s - 1), s * s - 1].map(|k| self.samples[k])
    }
}

/// Cuts one patch into `out` (`S²` values).
fn cut_one(map: &ElevationMap, pose: &Pose, o: &Offsets, clip: f32, out: &mut [f32]) {
    let (s, c) = sincos(pose.yaw);
    let at = |a: f32, b: f32| (pose.x + a * c - b * s, pose.y + a * s + b * c);
    // The sample points are an affine image of the offsets, so their extremes are at the four
    // corner samples. When those lie inside the map by a margin far beyond rounding and no
    // cell is unknown, every sample's four cells exist and are known: the checks can go.
    let margin = 1e-3;
    let inside = !map.has_unknown()
        && o.corners().iter().all(|&(a, b)| {
            let (x, y) = at(a, b);
            let (fx, fy) = map.grid_coords(x, y);
            fx >= margin
                && fy >= margin
                && fx < (map.cols() - 1) as f32 - margin
                && fy < (map.rows() - 1) as f32 - margin
        });
    for (v, &(a, b)) in out.iter_mut().zip(&o.samples) {
        let (x, y) = at(a, b);
        let h = if inside {
            let (fx, fy) = map.grid_coords(x, y);
            map.interior_height(fx, fy)
        } else {
            map.height_at(x, y, pose.z)
        };
        *v = (h - pose.z).clamp(-clip, clip) / clip;
    }
}

/// Checks that every pose is finite; the error names `poses` and `[pose, component]`.
pub(crate) fn check_poses(poses: &[Pose]) -> Result<()> {
    for (b, p) in poses.iter().enumerate() {
        if let Some((k, &v)) = p
            .to_array()
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite())
        {
            return Err(Error::NonFinite {
                name: "poses".into(),
                index: vec![b, k],
                value: v,
            });
        }
    }
    Ok(())
}

/// Cuts the patch of every pose into `out`, `[B, S, S]` row-major (`B = poses.len()`), in
/// parallel for larger batches. Errors: an invalid `spec`, an `out` of the wrong length, a
/// non-finite pose (naming its index).
pub fn cut_patches(
    map: &ElevationMap,
    poses: &[Pose],
    spec: &PatchSpec,
    out: &mut [f32],
) -> Result<()> {
    spec.validate()?;
    let n = spec.values();
    if out.len() != poses.len() * n {
        return Err(Error::input(
            "out",
            format!(
                "holds {} values, expected {} poses × {n}",
                out.len(),
                poses.len()
            ),
        ));
    }
    check_poses(poses)?;
    let o = Offsets::of(spec);
    let clip = spec.clip;
    if poses.len() >= PARALLEL_FROM {
        out.par_chunks_exact_mut(n)
            .zip(poses.par_iter())
            .for_each(|(patch, pose)| cut_one(map, pose, &o, clip, patch));
    } else {
        for (patch, pose) in out.chunks_exact_mut(n).zip(poses) {
            cut_one(map, pose, &o, clip, patch);
        }
    }
    Ok(())
}

/// The patch of one pose, `S²` values row-major.
pub fn cut_patch(map: &ElevationMap, pose: &Pose, spec: &PatchSpec) -> Result<Vec<f32>> {
    spec.validate()?;
    let mut out = vec![0.0; spec.values()];
    cut_patches(map, std::slice::from_ref(pose), spec, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Fill;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `h = α·x + β·y` on a 10 m × 10 m grid at 0.1 m/cell around the origin.
    fn plane(alpha: f32, beta: f32) -> ElevationMap {
        let (n, res, o) = (101, 0.1, -5.0);
        let heights = (0..n)
            .flat_map(|r| {
                (0..n).map(move |c| alpha * (o + c as f32 * res) + beta * (o + r as f32 * res))
            })
            .collect();
        ElevationMap::new(res, [o, o], n, n, heights, Fill::RobotHeight).unwrap()
    }

    fn patch(map: &ElevationMap, pose: Pose, spec: &PatchSpec) -> Vec<f32> {
        cut_patch(map, &pose, spec).unwrap()
    }

    #[test]
    fn a_flat_map_gives_zeros_at_the_robots_height() {
        let map = ElevationMap::flat(0.05, [0.0, 0.0], 40, 60, 0.3).unwrap();
        let poses: Vec<Pose> = (0..40)
            .map(|k| Pose::planar(0.1 * k as f32, 0.05 * k as f32, 0.3, 0.4 * k as f32))
            .collect();
        let spec = PatchSpec::centred(16);
        let mut out = vec![f32::NAN; poses.len() * spec.values()];
        cut_patches(&map, &poses, &spec, &mut out).unwrap();
        // Bilinear of equal corners is exact, and off the map the fill is the robot's height.
        assert!(out.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn a_plane_gives_the_analytic_values() {
        let (alpha, beta) = (0.3f32, -0.2f32);
        let map = plane(alpha, beta);
        let spec = PatchSpec::centred(16);
        for (k, &yaw) in [0.0f32, 0.7, 2.5, -1.9, 7.0].iter().enumerate() {
            let pose = Pose::planar(0.4 * k as f32 - 1.0, 0.9 - 0.3 * k as f32, 0.1, yaw);
            let got = patch(&map, pose, &spec);
            let (s, c) = (yaw as f64).sin_cos();
            for i in 0..16 {
                let a = 0.4 - (i as f64 + 0.5) * 0.05;
                for j in 0..16 {
                    let b = 0.16 - (j as f64 + 0.5) * 0.02;
                    let x = pose.x as f64 + a * c - b * s;
                    let y = pose.y as f64 + a * s + b * c;
                    let want = ((alpha as f64 * x + beta as f64 * y - 0.1) / 0.5).clamp(-1.0, 1.0);
                    // f32 rounding of positions (≈ 3e-7 m) and heights (≈ 1e-7 m) over 0.5 m.
                    let e = (got[i * 16 + j] as f64 - want).abs();
                    assert!(
                        e < 2e-6,
                        "yaw {yaw}, ({i}, {j}): {} vs {want}",
                        got[i * 16 + j]
                    );
                }
            }
        }
    }

    #[test]
    fn rows_run_front_to_back_and_columns_left_to_right() {
        let spec = PatchSpec::centred(8);
        let up_x = plane(0.2, 0.0);
        let up_y = plane(0.0, 0.2);
        let at = |yaw| Pose::planar(0.5, -0.5, 0.0, yaw);
        let increasing = |v: &[f32]| v.windows(2).all(|w| w[0] < w[1]);
        let decreasing = |v: &[f32]| v.windows(2).all(|w| w[0] > w[1]);
        let column = |p: &[f32], j: usize| (0..8).map(|i| p[i * 8 + j]).collect::<Vec<_>>();
        let row = |p: &[f32], i: usize| p[i * 8..(i + 1) * 8].to_vec();
        // Heading +x: the front (row 0) is up the +x slope, the left (column 0) up the +y one.
        assert!(decreasing(&column(&patch(&up_x, at(0.0), &spec), 3)));
        assert!(decreasing(&row(&patch(&up_y, at(0.0), &spec), 3)));
        // Heading +y (yaw 90°): the front looks up +y, the left down −x.
        let quarter = std::f32::consts::FRAC_PI_2;
        assert!(decreasing(&column(&patch(&up_y, at(quarter), &spec), 3)));
        assert!(increasing(&row(&patch(&up_x, at(quarter), &spec), 3)));
    }

    #[test]
    fn a_quarter_turn_of_a_square_patch_transposes_and_flips_it() {
        // On any map, with L = W sample (i, j) at yaw 90° lies where sample (S−1−j, i) lies at
        // yaw 0 (forward offsets become lateral ones, left becomes back).
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let heights = (0..60 * 60).map(|_| rng.random_range(-0.2..0.2)).collect();
        let map = ElevationMap::new(0.05, [-1.5, -1.5], 60, 60, heights, Fill::Min).unwrap();
        let spec = PatchSpec {
            width: 0.8,
            ..PatchSpec::centred(12)
        };
        let p0 = patch(&map, Pose::planar(0.1, 0.2, 0.05, 0.0), &spec);
        let q = std::f32::consts::FRAC_PI_2;
        let p90 = patch(&map, Pose::planar(0.1, 0.2, 0.05, q), &spec);
        for i in 0..12 {
            for j in 0..12 {
                // The points agree to f32 rounding (cos(π/2 in f32) ≈ −4e-8): a few 1e-7 m
                // times slopes of at most 8 m/m, over 0.5 m.
                let (a, b) = (p90[i * 12 + j], p0[(11 - j) * 12 + i]);
                assert!((a - b).abs() < 1e-5, "({i}, {j}): {a} vs {b}");
            }
        }
    }

    #[test]
    fn heights_beyond_the_clip_saturate() {
        let map = ElevationMap::flat(0.1, [0.0, 0.0], 10, 10, 0.0).unwrap();
        let spec = PatchSpec::centred(4);
        let at = |z| patch(&map, Pose::planar(0.5, 0.5, z, 0.3), &spec);
        assert!(at(0.2).iter().all(|&v| (v + 0.4).abs() < 1e-7));
        assert!(at(3.0).iter().all(|&v| v == -1.0));
        assert!(at(-0.5).iter().all(|&v| v == 1.0));
        let wide = PatchSpec { clip: 4.0, ..spec };
        let v = patch(&map, Pose::planar(0.5, 0.5, 3.0, 0.3), &wide);
        assert!(v.iter().all(|&v| v == -0.75));
    }

    #[test]
    fn unknown_and_off_map_samples_follow_the_fill() {
        // 1.0 everywhere but an unknown 6×6 block in the middle of a 20×20 map.
        let mut h = vec![1.0f32; 400];
        for r in 7..13 {
            for c in 7..13 {
                h[r * 20 + c] = f32::NAN;
            }
        }
        h[0] = -1.0;
        h[399] = 2.0;
        let base = ElevationMap::new(0.1, [0.0, 0.0], 20, 20, h, Fill::Min).unwrap();
        // A small patch inside the unknown block, one far off the map, one very far off.
        let spec = PatchSpec {
            length: 0.2,
            width: 0.2,
            ..PatchSpec::centred(4)
        };
        let poses = [
            Pose::planar(0.95, 0.95, 0.5, 0.2),
            Pose::planar(-30.0, 4.0, 0.5, 1.0),
            Pose::planar(1e30, -1e30, 0.5, 0.0),
        ];
        for (fill, h) in [
            (Fill::Min, -1.0),
            (Fill::Max, 2.0),
            (Fill::Value(0.7), 0.7),
            (Fill::RobotHeight, 0.5),
        ] {
            let map = base.clone().with_fill(fill);
            let mut out = vec![f32::NAN; 3 * 16];
            cut_patches(&map, &poses, &spec, &mut out).unwrap();
            let want = ((h - 0.5f32) / 0.5).clamp(-1.0, 1.0);
            assert!(
                out.iter().all(|&v| (v - want).abs() < 1e-6),
                "{fill:?}: {out:?}"
            );
        }
    }

    #[test]
    fn the_unchecked_interior_path_reads_what_the_bilinear_lookup_reads() {
        // A fully known map, so patches well inside take the unchecked path and those at the
        // edges the checked one; both must equal `height_at` sample for sample, bit for bit.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let heights = (0..30 * 40).map(|_| rng.random_range(0.0..0.4)).collect();
        let map = ElevationMap::new(0.1, [0.3, -0.2], 30, 40, heights, Fill::Min).unwrap();
        let spec = PatchSpec::centred(16);
        for _ in 0..200 {
            let p = Pose::planar(
                rng.random_range(-0.2..4.6),
                rng.random_range(-0.6..3.2),
                rng.random_range(0.0..0.3),
                rng.random_range(-4.0..4.0),
            );
            let got = patch(&map, p, &spec);
            let (s, c) = sincos(p.yaw);
            for i in 0..16 {
                for j in 0..16 {
                    let (a, b) = spec.sample_offsets(i, j);
                    let (x, y) = (p.x + a * c - b * s, p.y + a * s + b * c);
                    let h = map.height_at(x, y, p.z);
                    assert_eq!(got[i * 16 + j], (h - p.z).clamp(-0.5, 0.5) / 0.5, "{p:?}");
                }
            }
        }
    }

    #[test]
    fn a_batch_is_its_poses_cut_one_by_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let heights = (0..30 * 40)
            .map(|_| {
                if rng.random_bool(0.1) {
                    f32::NAN
                } else {
                    rng.random_range(0.0..0.4)
                }
            })
            .collect();
        let map = ElevationMap::new(0.1, [0.0, 0.0], 30, 40, heights, Fill::Max).unwrap();
        let poses: Vec<Pose> = (0..50)
            .map(|_| {
                let x = rng.random_range(-0.5..4.5);
                let y = rng.random_range(-0.5..3.5);
                Pose::planar(
                    x,
                    y,
                    rng.random_range(0.0..0.3),
                    rng.random_range(-4.0..4.0),
                )
            })
            .collect();
        let spec = PatchSpec::centred(6);
        let mut out = vec![f32::NAN; poses.len() * 36];
        cut_patches(&map, &poses, &spec, &mut out).unwrap();
        for (p, chunk) in poses.iter().zip(out.chunks(36)) {
            assert_eq!(chunk, &patch(&map, *p, &spec)[..]);
            assert!(chunk.iter().all(|v| (-1.0..=1.0).contains(v)));
        }
        // And the shortcut far off the map reads what the bilinear lookup reads.
        for p in &poses {
            let (s, c) = sincos(p.yaw);
            let got = patch(&map, *p, &spec);
            for i in 0..6 {
                for j in 0..6 {
                    let (a, b) = spec.sample_offsets(i, j);
                    let (x, y) = (p.x + a * c - b * s, p.y + a * s + b * c);
                    let h = map.height_at(x, y, p.z);
                    assert_eq!(got[i * 6 + j], (h - p.z).clamp(-0.5, 0.5) / 0.5);
                }
            }
        }
    }

    #[test]
    fn bad_inputs_are_errors_naming_the_field() {
        let map = ElevationMap::flat(0.1, [0.0, 0.0], 10, 10, 0.0).unwrap();
        let spec = PatchSpec::centred(4);
        let pose = Pose::default();
        let e = cut_patch(&map, &pose, &PatchSpec { clip: 0.0, ..spec }).unwrap_err();
        assert!(e.to_string().contains("patch.clip"), "{e}");
        let e = cut_patches(&map, &[pose; 2], &spec, &mut [0.0; 31]).unwrap_err();
        assert!(e.to_string().contains("`out`"), "{e}");
        let mut poses = vec![pose; 5];
        poses[3].yaw = f32::INFINITY;
        let e = cut_patches(&map, &poses, &spec, &mut [0.0; 80]).unwrap_err();
        assert!(
            matches!(&e, Error::NonFinite { name, index, .. } if name == "poses" && index == &[3, 5]),
            "{e}"
        );
    }

    #[test]
    fn the_reference_crop_is_the_centred_one_moved_back_transposed_and_flipped() {
        // Sample (i, j) of the reference crop (columns forward, row 0 on the right, 0.4 m
        // behind) lies where sample (j, S−1−i) of the centred patch of a pose 0.4 m back lies.
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let heights = (0..60 * 60).map(|_| rng.random_range(-0.2..0.2)).collect();
        let map = ElevationMap::new(0.05, [-1.5, -1.5], 60, 60, heights, Fill::Min).unwrap();
        let (r, c) = (PatchSpec::reference(8), PatchSpec::centred(8));
        for yaw in [0.0f32, 0.9, -2.4] {
            let pose = Pose::planar(0.2, -0.1, 0.05, yaw);
            let (s, co) = sincos(yaw);
            let back = Pose::planar(pose.x - 0.4 * co, pose.y - 0.4 * s, 0.05, yaw);
            let (got, want) = (patch(&map, pose, &r), patch(&map, back, &c));
            for i in 0..8 {
                for j in 0..8 {
                    // Offsets equal to f32 rounding (≈ 1e-7 m) times slopes of at most 8 m/m.
                    let (a, b) = (got[i * 8 + j], want[j * 8 + 7 - i]);
                    assert!((a - b).abs() < 1e-5, "yaw {yaw} ({i}, {j}): {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn an_offset_patch_reads_the_terrain_ahead() {
        // A step up 0.5 m ahead of the robot: a patch from 0.3 m behind to 0.9 m ahead sees
        // it in its front rows, the centred 0.8 m one does not.
        let n = 100;
        let heights = (0..n * n)
            .map(|k| {
                if (k % n) as f32 * 0.02 > 1.5 {
                    0.1
                } else {
                    0.0
                }
            })
            .collect();
        let map = ElevationMap::new(0.02, [0.0, 0.0], n, n, heights, Fill::Min).unwrap();
        let pose = Pose::planar(1.0, 1.0, 0.0, 0.0);
        let ahead = PatchSpec {
            length: 1.2,
            width: 0.5,
            offset: 0.3,
            ..PatchSpec::centred(12)
        };
        let p = patch(&map, pose, &ahead);
        assert!(
            p[..12].iter().all(|&v| (v - 0.2).abs() < 1e-6),
            "{:?}",
            &p[..12]
        );
        assert!(p[11 * 12..].iter().all(|&v| v == 0.0));
        assert!(
            patch(&map, pose, &PatchSpec::centred(12))
                .iter()
                .all(|&v| v == 0.0)
        );
    }
}
