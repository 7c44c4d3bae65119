//! Terrain patch extraction for 1000 poses at the paper's patch size, on the CPU
//! (`planner::cut_patches`, threads over the poses) and on the GPU (the crate-private patch
//! kernel through `bench_support::PatchBench`: one dispatch into a resident output buffer, and
//! the one-shot cut with its pose upload and readback). Without a GPU adapter the GPU cases are skipped and the bench says why.

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vertiformer::bench_support::PatchBench;
use vertiformer::gpu::Gpu;
use vertiformer::model::Preset;
use vertiformer::world::{ElevationMap, Fill, PatchSpec, Pose, cut_patches};

/// Poses per batch (the planner's K).
const POSES: usize = 1000;

/// A 4 m × 2.5 m map at 2 cm/cell with random heights and a few unknown cells.
fn map(rng: &mut ChaCha8Rng) -> ElevationMap {
    let (rows, cols) = (126, 201);
    let heights = (0..rows * cols)
        .map(|_| {
            if rng.random_bool(0.02) {
                f32::NAN
            } else {
                rng.random_range(0.0..0.3)
            }
        })
        .collect();
    ElevationMap::new(0.02, [0.0, 0.0], rows, cols, heights, Fill::RobotHeight).unwrap()
}

fn poses(rng: &mut ChaCha8Rng) -> Vec<Pose> {
    (0..POSES)
        .map(|_| {
            Pose::planar(
                rng.random_range(0.0..4.0),
                rng.random_range(0.0..2.5),
                rng.random_range(0.0..0.3),
                rng.random_range(-3.2..3.2),
            )
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let map = map(&mut rng);
    let poses = poses(&mut rng);
    let spec = PatchSpec::reference(Preset::Paper.config().patch_size);
    let mut g = c.benchmark_group("patches");
    g.sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .throughput(Throughput::Elements(POSES as u64));
    let mut out = vec![0.0; POSES * spec.values()];
    g.bench_function("cpu", |b| {
        b.iter(|| cut_patches(&map, &poses, &spec, &mut out).unwrap())
    });
    match Gpu::new() {
        Ok(gpu) => {
            println!("patches: GPU adapter {}", gpu.describe());
            let mut kernel = PatchBench::new(&gpu, &map, &poses, spec).unwrap();
            g.bench_function("gpu_dispatch", |b| b.iter(|| kernel.dispatch().unwrap()));
            g.bench_function("gpu_one_shot", |b| b.iter(|| kernel.one_shot().unwrap()));
        }
        Err(e) => println!("patches: skipping the GPU cases: no usable adapter ({e})"),
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
