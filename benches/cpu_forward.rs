//! CPU forward throughput at paper size (a checkpoint as `vertiformer init --preset paper`
//! writes it): FKD batch 1, batch 1000, and encode-once (batch 1) + decode for 1000 candidates.

use std::sync::Arc;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use vertiformer::cpu::CpuModel;
use vertiformer::model::{Futures, Preset, random};

fn model(preset: Preset) -> CpuModel {
    CpuModel::new(Arc::new(random::weights(&preset.config(), 1).unwrap()))
}

fn bench(c: &mut Criterion) {
    for (name, preset) in [("paper", Preset::Paper), ("small", Preset::Small)] {
        let m = model(preset);
        let cfg = m.weights().config;
        let macs = cfg.macs_per_candidate();
        let mut g = c.benchmark_group(format!("cpu_fkd_{name}"));
        g.sample_size(10).warm_up_time(Duration::from_secs(2));
        for batch in [1usize, 1000] {
            let set = random::inputs(&cfg, batch, 7);
            let f = set.futures(vertiformer::Task::Fkd).unwrap();
            g.throughput(Throughput::Elements(
                2 * (macs.encode + macs.decode) * batch as u64,
            ));
            g.measurement_time(Duration::from_secs(if batch == 1 { 5 } else { 20 }));
            g.bench_with_input(BenchmarkId::new("forward", batch), &batch, |b, _| {
                b.iter(|| m.forward(&set.history(), &f).unwrap())
            });
        }
        let one = random::inputs(&cfg, 1, 7);
        let ctx = m.encode(&one.history()).unwrap();
        let set = random::inputs(&cfg, 1000, 7);
        let fa = Futures {
            actions: set.future_actions.as_ref().map(|t| &t.data[..]),
            poses: None,
        };
        g.throughput(Throughput::Elements(2 * macs.decode_shared * 1000));
        g.bench_function(BenchmarkId::new("decode_shared_context", 1000), |b| {
            b.iter(|| m.decode(&ctx, &fa, 1000).unwrap())
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
