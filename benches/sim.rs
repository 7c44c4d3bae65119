//! Simulator speed on one core: driving at 1 m/s from the first start of a shipped Verti-Bench
//! world at 1/32 to its goal (about 3.3 simulated seconds, 10 model steps of 1/3 s, 400 physics
//! steps), stopping at the first event. Before criterion's timing of `world7`, one run per
//! world is timed by hand and printed as simulated seconds per wall second (rapier runs
//! single-threaded, so this is one core; pin it with `taskset -c 0` on a loaded machine).

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use vertiformer::sim::{EventMonitor, EventRules, Simulator, VehicleParams};
use vertiformer::world::terrain::{DEFAULT_SCALE, World};

/// Most model steps per run (10 s).
const MAX_STEPS: usize = 30;

/// A simulator at the world's first start and a monitor for its goal, both moved 0.35 m inwards
/// along the line between them (Verti-Bench's points lie 0.14 m from the edge at 1/32, where
/// the vehicle hangs off the map), facing the goal.
fn setup(world: &World) -> (Simulator, EventMonitor) {
    let (s, g) = world.pairs[0];
    let (dx, dy) = (g[0] - s[0], g[1] - s[1]);
    let d = dx.hypot(dy);
    let (ux, uy) = (0.35 * dx / d, 0.35 * dy / d);
    let start = [s[0] + ux, s[1] + uy, dy.atan2(dx)];
    let map = Arc::new(world.map.clone());
    let monitor = EventMonitor::new(EventRules::new([g[0] - ux, g[1] - uy]), &map).unwrap();
    let sim = Simulator::new(map, VehicleParams::default(), start).unwrap();
    (sim, monitor)
}

/// Drives straight at 1 m/s until the first event; the model steps run and the event.
fn run((sim, monitor): &mut (Simulator, EventMonitor)) -> (usize, Option<&'static str>) {
    for k in 1..=MAX_STEPS {
        let state = black_box(sim.step([1.0, 0.0]).unwrap());
        if let Some(e) = monitor.check(&state) {
            return (k, Some(e.name()));
        }
    }
    (MAX_STEPS, None)
}

fn speed(c: &mut Criterion) {
    for name in ["world7", "world44"] {
        let world = World::builtin(name, DEFAULT_SCALE).unwrap();
        let mut run_state = setup(&world);
        let t = Instant::now();
        let (steps, event) = run(&mut run_state);
        let wall = t.elapsed().as_secs_f64();
        let simulated = steps as f64 / 3.0;
        println!(
            "sim {name}: {simulated:.1} s simulated in {:.1} ms: {:.0} simulated s per wall s \
             (one core); event {event:?} at {:?}",
            wall * 1e3,
            simulated / wall,
            run_state.0.state().pose
        );
    }
    let world = World::builtin("world7", DEFAULT_SCALE).unwrap();
    let mut group = c.benchmark_group("sim");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(5));
    group.bench_function("world7_to_goal", |b| {
        b.iter_batched(
            || setup(&world),
            |mut s| run(&mut s).0,
            BatchSize::LargeInput,
        )
    });
    group.finish();
}

criterion_group!(benches, speed);
criterion_main!(benches);
