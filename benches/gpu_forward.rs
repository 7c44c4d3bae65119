//! GPU against CPU forward (FKD) through the engine at small and paper size, batch 1 and
//! batch 1000, and the GPU GEMM alone at `M = 9000, K = 512, N ∈ {512, 1536}` with its GFLOP/s.
//!
//! Without a GPU adapter the GPU groups are skipped (the bench says why) and the CPU forward
//! still runs. On a software adapter (lavapipe) the paper-size batch-1000 GPU forward takes tens
//! of seconds per call: `VERTIFORMER_BENCH_QUICK=1` skips that one case.

use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use vertiformer::bench_support::GemmBench;
use vertiformer::gpu::Gpu;
use vertiformer::model::{Preset, Weights, random};
use vertiformer::{Backend, Engine};

/// Set to `1` to skip the paper-size batch-1000 GPU forward (minutes on a software adapter).
const QUICK_ENV: &str = "VERTIFORMER_BENCH_QUICK";

/// Candidates per GPU submission, as a planner sizes the engine.
const MAX_BATCH: usize = 1000;

fn weights(preset: Preset) -> Arc<Weights> {
    Arc::new(random::weights(&preset.config(), 1).unwrap())
}

/// The device, or `None` after printing why the GPU groups are skipped.
fn gpu_or_skip() -> Option<Gpu> {
    match Gpu::new() {
        Ok(gpu) => {
            println!("gpu_forward: GPU adapter {}", gpu.describe());
            Some(gpu)
        }
        Err(e) => {
            println!("gpu_forward: skipping the GPU groups: no usable adapter ({e})");
            None
        }
    }
}

fn quick() -> bool {
    std::env::var(QUICK_ENV).as_deref() == Ok("1")
}

/// FKD forward of `batch` candidates on each backend, small and paper size.
fn forward(c: &mut Criterion, gpu: bool) {
    let backends: &[(&str, Backend)] = if gpu {
        &[("gpu", Backend::Gpu), ("cpu", Backend::Cpu)]
    } else {
        &[("cpu", Backend::Cpu)]
    };
    for (name, preset) in [("small", Preset::Small), ("paper", Preset::Paper)] {
        let w = weights(preset);
        let cfg = w.config;
        let macs = cfg.macs_per_candidate();
        for &(backend_name, backend) in backends {
            let engine = Engine::with_max_batch(w.clone(), backend, MAX_BATCH).unwrap();
            let mut g = c.benchmark_group(format!("{backend_name}_fkd_{name}"));
            g.sample_size(10).warm_up_time(Duration::from_secs(1));
            for batch in [1usize, 1000] {
                if backend == Backend::Gpu && preset == Preset::Paper && batch > 1 && quick() {
                    println!("{backend_name}_fkd_{name}/forward/{batch}: skipped ({QUICK_ENV}=1)");
                    continue;
                }
                let set = random::inputs(&cfg, batch, 7);
                let f = set.futures(vertiformer::Task::Fkd).unwrap();
                g.throughput(Throughput::Elements(
                    2 * (macs.encode + macs.decode) * batch as u64,
                ));
                g.measurement_time(Duration::from_secs(if batch == 1 { 3 } else { 10 }));
                g.bench_with_input(BenchmarkId::new("forward", batch), &batch, |b, _| {
                    b.iter(|| engine.forward(&set.history(), &f).unwrap())
                });
            }
            g.finish();
        }
    }
}

/// `Y = X·Wᵀ + b` alone, one submission (and wait) per iteration.
fn gemm(c: &mut Criterion, gpu: &Gpu) {
    const M: usize = 9000;
    const K: usize = 512;
    let mut g = c.benchmark_group("gpu_gemm");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5));
    for n in [512usize, 1536] {
        let mut kernel = GemmBench::new(gpu, (M, n, K), 3, vertiformer::Precision::F32).unwrap();
        let variant = kernel.variant();
        let mut once = || kernel.run(1).unwrap();
        let flop = 2 * (M * n * K) as u64;
        g.throughput(Throughput::Elements(flop));
        // Every timed run, warm-up included, for one GFLOP/s figure per size.
        let (mut runs, mut took) = (0u64, Duration::ZERO);
        g.bench_function(BenchmarkId::new(variant.as_str(), n), |bch| {
            bch.iter_custom(|iters| {
                let start = Instant::now();
                (0..iters).for_each(|_| once());
                let t = start.elapsed();
                (runs, took) = (runs + iters, took + t);
                t
            })
        });
        let gflops = flop as f64 * runs as f64 / took.as_secs_f64() / 1e9;
        println!("gpu_gemm M={M} N={n} K={K}: {gflops:.1} GFLOP/s (mean of {runs} runs)");
    }
    g.finish();
}

fn bench(c: &mut Criterion) {
    let gpu = gpu_or_skip();
    if let Some(gpu) = &gpu {
        gemm(c, gpu);
    }
    forward(c, gpu.is_some());
}

criterion_group!(benches, bench);
criterion_main!(benches);
