//! One full MPPI planning cycle (K = 1000, N = 18: six chunks of VertiFormer per candidate,
//! chunk 0 shared) at small and paper size, CPU and GPU, on a generated rock testbed; before
//! each group one cycle's breakdown (encode, decode, patches, other, cost, update) is printed.
//!
//! Without a GPU adapter the GPU cases are skipped (the bench says why). On a software adapter
//! (lavapipe) the paper-size cycle takes minutes: `VERTIFORMER_BENCH_QUICK=1` skips it.

use std::sync::Arc;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use vertiformer::gpu::Gpu;
use vertiformer::model::{Preset, random};
use vertiformer::planner::terrain::RockTestbed;
use vertiformer::planner::{
    Cost, DeltaFrame, EngineRollout, MppiParams, PatchSpec, Planner, Pose, RobotState,
};
use vertiformer::{Backend, Engine};

fn quick() -> bool {
    std::env::var("VERTIFORMER_BENCH_QUICK").as_deref() == Ok("1")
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
    for (name, preset) in [("small", Preset::Small), ("paper", Preset::Paper)] {
        let w = Arc::new(random::weights(&preset.config(), 1).unwrap());
        let mut backends = vec![("cpu", Backend::Cpu)];
        match gpu {
            Some(software) if !(software && quick() && name == "paper") => {
                backends.insert(0, ("gpu", Backend::Gpu))
            }
            Some(_) => println!("planner: {name} GPU cycle skipped (VERTIFORMER_BENCH_QUICK=1)"),
            None => {}
        }
        for (backend_name, backend) in backends {
            let engine = Arc::new(Engine::with_max_batch(w.clone(), backend, 1000).unwrap());
            let model = EngineRollout::new(engine, PatchSpec::new(16), DeltaFrame::Body).unwrap();
            let start = Pose::planar(s[0], s[1], s[2], 0.0);
            let state: RobotState = model.state_at_rest(&map, start).unwrap();
            let params = MppiParams::default();
            let mut planner =
                Planner::new(model, map.clone(), [g[0], g[1]], params, Cost::default()).unwrap();
            let t = planner.plan(&state).unwrap().timing;
            let r = t.rollout;
            println!(
                "planner {backend_name} {name}: one cycle {:.1} ms = encode {:.1} + decode {:.1} + \
                 patches {:.1} + other rollout {:.1} + cost {:.2} + sample/update {:.2} ms \
                 (outside the model: {:.1} %)",
                t.total_ms,
                r.encode_ms,
                r.decode_ms,
                r.patches_ms,
                r.other_ms,
                t.cost_ms,
                t.sample_ms + t.update_ms,
                100.0 * (t.total_ms - r.encode_ms - r.decode_ms) / t.total_ms
            );
            let mut group = c.benchmark_group(format!("planner_cycle_{name}"));
            group.sample_size(10);
            group.warm_up_time(Duration::from_millis(100));
            group.measurement_time(Duration::from_secs(if name == "paper" { 30 } else { 5 }));
            group.bench_function(backend_name, |b| b.iter(|| planner.plan(&state).unwrap()));
            group.finish();
        }
    }
}

criterion_group!(benches, cycle);
criterion_main!(benches);
