//! One full MPPI planning cycle (K = 1000, N = 18: six chunks of VertiFormer per candidate,
//! chunk 0 shared) at small and paper size, side by side: the CPU planner, the engine-based GPU
//! planner (`Planner<EngineRollout>` on the GPU backend: a host round trip per chunk) and the
//! GPU-resident cycle (`GpuPlanner`: one submission, one readback). Before each size, one
//! cycle's breakdown per case is printed (the resident one from a profiling cycle, each step
//! submitted on its own) with the mean of three plain cycles. The terrain is a generated rock
//! testbed.
//!
//! Without a GPU adapter the GPU cases are skipped (the bench says why). On a software adapter
//! (lavapipe) the paper-size cycle takes minutes: `VERTIFORMER_BENCH_QUICK=1` skips it.

use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use vertiformer::gpu::Gpu;
use vertiformer::model::{Preset, random};
use vertiformer::planner::resident::GpuPlanner;
use vertiformer::planner::{
    CycleTiming, EngineRollout, KERNEL_CLASSES, MppiParams, Planner, Problem,
};
use vertiformer::world::terrain::RockTestbed;
use vertiformer::world::{DeltaFrame, Pose};
use vertiformer::{Backend, Engine};

fn quick() -> bool {
    std::env::var("VERTIFORMER_BENCH_QUICK").as_deref() == Ok("1")
}

fn breakdown(name: &str, t: &CycleTiming, mean_ms: f64) {
    let r = t.rollout;
    println!(
        "planner {name}: {mean_ms:.1} ms per cycle (mean of 3); one cycle {:.1} ms = encode {:.1} \
         + decode {:.1} + patches {:.1} + other rollout {:.1} + cost {:.2} + sample/update {:.2} \
         ms (outside the model: {:.1} %)",
        t.total_ms,
        r.encode_ms,
        r.decode_ms,
        r.patches_ms,
        r.other_ms,
        t.cost_ms,
        t.sample_ms + t.update_ms,
        100.0 * (t.total_ms - r.encode_ms - r.decode_ms) / t.total_ms
    );
    if t.dispatches > 0 {
        let by: Vec<String> = KERNEL_CLASSES
            .iter()
            .zip(t.gpu_kernels)
            .filter(|(_, ms)| *ms > 0.0)
            .map(|(c, ms)| format!("{c} {ms:.2}"))
            .collect();
        println!(
            "planner {name}: {} dispatches; device ms by kernel class: {}",
            t.dispatches,
            if by.is_empty() {
                "not timed".into()
            } else {
                by.join(", ")
            }
        );
    }
}

fn cycle(c: &mut Criterion) {
    let gpu = match Gpu::new() {
        Ok(g) => {
            println!("planner: GPU adapter {}", g.describe());
            Some(g.is_cpu())
        }
        Err(e) => {
            println!("planner: skipping the GPU cases: no usable adapter ({e})");
            None
        }
    };
    let bed = RockTestbed::with_seed(1);
    let map = Arc::new(bed.generate().unwrap());
    let (s, g) = bed.start_goal();
    let (start, goal) = (Pose::planar(s[0], s[1], s[2], 0.0), [g[0], g[1]]);
    let params = MppiParams::default();
    for (size, preset) in [("small", Preset::Small), ("paper", Preset::Paper)] {
        let w = Arc::new(random::weights(&preset.config(), 1).unwrap());
        let mut cases = vec!["cpu"];
        match gpu {
            Some(software) if !(software && quick() && size == "paper") => {
                cases.extend(["gpu", "resident"])
            }
            Some(_) => println!("planner: {size} GPU cycles skipped (VERTIFORMER_BENCH_QUICK=1)"),
            None => {}
        }
        for name in cases {
            let backend = if name == "cpu" {
                Backend::Cpu
            } else {
                Backend::Gpu
            };
            let engine = Arc::new(Engine::with_max_batch(w.clone(), backend, 1000).unwrap());
            let model = EngineRollout::new(engine, DeltaFrame::Body).unwrap();
            let state = model.state_at_rest(&map, start).unwrap();
            let problem = Problem {
                params,
                ..Problem::new(map.clone(), goal)
            };
            let mut case = if name == "resident" {
                let mut p = GpuPlanner::new(model, problem).unwrap();
                p.set_profiling(true);
                let profiled = p.plan(&state).unwrap().timing;
                p.set_profiling(false);
                let t = Instant::now();
                (0..3).for_each(|_| drop(p.plan(&state).unwrap()));
                let mean = t.elapsed().as_secs_f64() * 1e3 / 3.0;
                breakdown(&format!("{name} {size} (profiled cycle)"), &profiled, mean);
                p.boxed()
            } else {
                let mut p = Planner::new(model, problem).unwrap();
                let one = p.plan(&state).unwrap().timing;
                let t = Instant::now();
                (0..3).for_each(|_| drop(p.plan(&state).unwrap()));
                let mean = t.elapsed().as_secs_f64() * 1e3 / 3.0;
                breakdown(&format!("{name} {size}"), &one, mean);
                p.boxed()
            };
            let mut group = c.benchmark_group(format!("planner_cycle_{size}"));
            group.sample_size(10);
            group.warm_up_time(Duration::from_millis(100));
            group.measurement_time(Duration::from_secs(if size == "paper" { 30 } else { 5 }));
            group.bench_function(name, |b| b.iter(|| case.plan(&state).unwrap()));
            group.finish();
        }
    }
}

criterion_group!(benches, cycle);
criterion_main!(benches);
