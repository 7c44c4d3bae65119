//! The whole GPU forward against the CPU path (the oracle) and the reference goldens on the
//! small fixture checkpoint, all four tasks: batch 4 (the goldens' inputs), 1, 7 and 1000 (seeded
//! random inputs), the shared-context decode (a batch-1 context served to every candidate), and
//! batches split into slices of the model's maximum batch; at paper size in both kernel styles
//! (the shared style is what a discrete GPU runs, forced here on the CI's software adapter); and
//! the automatic backend's choice for each adapter class.
//!
//! Tolerance: relative L2 ≤ 1e-5 as for the CPU path against the goldens (tests/parity_reference.rs):
//! both sides are f32 evaluations of the same operations that differ only in summation order
//! (about 1e-7 relative per operation, compounded over some 30 layers of operations), while a
//! wrong operation gives errors of order 1e-1. Each task's inputs differ, so an output element
//! the GPU failed to write (left at zero or at an earlier run's value) differs from the CPU's.
#![cfg(feature = "gpu")]

mod common;

use std::sync::Arc;

use common::{assert_close, fixture, small_weights, wide};
use vertiformer::cpu::CpuModel;
use vertiformer::gpu::{AdapterClass, Gpu, GpuModel, GpuOptions, Style, test_support};
use vertiformer::model::{History, InputSet, Prediction, Preset, TensorFile, random};
use vertiformer::{Backend, Engine, Named, Precision, Task};

const REL: f64 = 1e-5;

/// Asserts the GPU prediction matches the CPU's (relative L2 ≤ 1e-5).
fn same(what: &str, gpu: &Prediction, cpu: &Prediction) {
    assert_eq!(gpu.batch, cpu.batch);
    assert_close(
        &format!("{what} poses"),
        &gpu.poses,
        &wide(&cpu.poses),
        REL,
        f64::INFINITY,
    );
    assert_close(
        &format!("{what} actions"),
        &gpu.actions,
        &wide(&cpu.actions),
        REL,
        f64::INFINITY,
    );
}

fn gpu_or_skip(test: &str) -> Option<Arc<Gpu>> {
    common::gpu_or_skip(test).map(Arc::new)
}

#[test]
fn gpu_forward_matches_goldens_and_cpu_for_all_tasks() {
    let Some(gpu) = gpu_or_skip("gpu_forward_matches_goldens_and_cpu_for_all_tasks") else {
        return;
    };
    let w = small_weights();
    let cpu = CpuModel::new(w.clone());
    let model = GpuModel::new(w.clone(), gpu, 8).unwrap();
    let g = TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap();
    let f64_of = |n: &str| g.f64(n).unwrap().1;
    let inputs = InputSet::take(&g).unwrap();
    let h = inputs.history();
    let ctx = model.encode(&h).unwrap();
    assert_close(
        "context",
        &test_support::read_memory(&model, &ctx).unwrap(),
        &f64_of("context"),
        REL,
        1e-4,
    );
    assert_close(
        "encoder.encode",
        &test_support::read_encoded(&model, &ctx).unwrap(),
        &f64_of("encoder.encode"),
        REL,
        1e-4,
    );
    for &task in Task::ALL {
        let f = inputs.futures(task).unwrap();
        let t = task.name();
        let forward = model.forward(&h, &f).unwrap();
        for (what, pred) in [
            ("forward", &forward),
            ("decode", &model.decode(&ctx, &f, 4).unwrap()),
        ] {
            let poses = f64_of(&format!("{t}.pred_poses"));
            let actions = f64_of(&format!("{t}.pred_actions"));
            assert_close(
                &format!("{t} {what} pred_poses"),
                &pred.poses,
                &poses,
                REL,
                1e-4,
            );
            assert_close(
                &format!("{t} {what} pred_actions"),
                &pred.actions,
                &actions,
                REL,
                1e-4,
            );
        }
        same(
            &format!("{t} batch 4"),
            &forward,
            &cpu.forward(&h, &f).unwrap(),
        );
    }
}

#[test]
fn gpu_forward_matches_cpu_at_batch_1_7_and_1000() {
    let Some(gpu) = gpu_or_skip("gpu_forward_matches_cpu_at_batch_1_7_and_1000") else {
        return;
    };
    let w = small_weights();
    let cpu = CpuModel::new(w.clone());
    let model = GpuModel::new(w.clone(), gpu, 1000).unwrap();
    for batch in [1, 7, 1000] {
        let inputs = random::inputs(&w.config, batch, batch as u64);
        let h = inputs.history();
        let start = std::time::Instant::now();
        let ctx = model.encode(&h).unwrap();
        let mut gpu_time = start.elapsed();
        let cpu_ctx = cpu.encode(&h).unwrap();
        for &task in Task::ALL {
            let f = inputs.futures(task).unwrap();
            let want = cpu.decode(&cpu_ctx, &f, batch).unwrap();
            let start = std::time::Instant::now();
            let got = model.decode(&ctx, &f, batch).unwrap();
            gpu_time += start.elapsed();
            same(&format!("{} batch {batch}", task.name()), &got, &want);
        }
        let fkd = inputs.futures(Task::Fkd).unwrap();
        let start = std::time::Instant::now();
        let got = model.forward(&h, &fkd).unwrap();
        let forward_time = start.elapsed();
        same(
            &format!("fkd forward batch {batch}"),
            &got,
            &cpu.forward(&h, &fkd).unwrap(),
        );
        println!(
            "batch {batch}: GPU encode + 4 decodes {gpu_time:?}, FKD forward {forward_time:?}"
        );
    }
}

#[test]
fn shared_context_decode_equals_broadcast_decode() {
    let Some(gpu) = gpu_or_skip("shared_context_decode_equals_broadcast_decode") else {
        return;
    };
    let w = small_weights();
    let cpu = CpuModel::new(w.clone());
    let model = GpuModel::new(w.clone(), gpu, 16).unwrap();
    let batch = 7;
    let one = random::inputs(&w.config, 1, 3);
    let many = random::inputs(&w.config, batch, 4);
    // The same history repeated for every candidate: a per-candidate context of batch 7.
    let rep = |v: &[f32]| v.repeat(batch);
    let (patches, actions, poses) = (
        rep(&one.patches.data),
        rep(&one.actions.data),
        rep(&one.poses.data),
    );
    let repeated = History {
        batch,
        patches: &patches,
        actions: &actions,
        poses: &poses,
    };
    let shared = model.encode(&one.history()).unwrap();
    let broadcast = model.encode(&repeated).unwrap();
    let cpu_shared = cpu.encode(&one.history()).unwrap();
    for &task in Task::ALL {
        let f = many.futures(task).unwrap();
        let a = model.decode(&shared, &f, batch).unwrap();
        let b = model.decode(&broadcast, &f, batch).unwrap();
        let t = task.name();
        // Same operations on the same numbers in the same order: equal to the bit.
        assert_eq!(
            a, b,
            "{t}: shared-context decode differs from the broadcast one"
        );
        same(
            &format!("{t} shared"),
            &a,
            &cpu.decode(&cpu_shared, &f, batch).unwrap(),
        );
    }
}

#[test]
fn batches_larger_than_the_maximum_run_in_slices() {
    let Some(gpu) = gpu_or_skip("batches_larger_than_the_maximum_run_in_slices") else {
        return;
    };
    let w = small_weights();
    let cpu = CpuModel::new(w.clone());
    let model = GpuModel::new(w.clone(), gpu, 3).unwrap();
    let batch = 8;
    let inputs = random::inputs(&w.config, batch, 5);
    let h = inputs.history();
    let f = inputs.futures(Task::All).unwrap();
    let want = cpu.forward(&h, &f).unwrap();
    same("sliced forward", &model.forward(&h, &f).unwrap(), &want);
    let ctx = model.encode(&h).unwrap();
    same(
        "sliced decode",
        &model.decode(&ctx, &f, batch).unwrap(),
        &want,
    );
    let shared = model
        .encode(&random::inputs(&w.config, 1, 6).history())
        .unwrap();
    let cpu_shared = cpu
        .encode(&random::inputs(&w.config, 1, 6).history())
        .unwrap();
    same(
        "sliced shared decode",
        &model.decode(&shared, &f, batch).unwrap(),
        &cpu.decode(&cpu_shared, &f, batch).unwrap(),
    );
    assert!(
        model.decode(&ctx, &f, 5).is_err(),
        "a context of 8 cannot serve 5"
    );
}

#[test]
fn gpu_forward_matches_cpu_at_paper_size() {
    let Some(gpu) = gpu_or_skip("gpu_forward_matches_cpu_at_paper_size") else {
        return;
    };
    paper_size_parity(gpu);
}

#[test]
fn gpu_forward_matches_cpu_at_paper_size_in_both_styles() {
    // Whatever style the adapter's class gets by default, the other one runs here too: on
    // lavapipe this is the shared style of a discrete GPU, end to end.
    for style in [Style::Shared, Style::Direct] {
        let name = format!("gpu_forward_matches_cpu_at_paper_size_in_both_styles ({style})");
        let Some(gpu) = common::gpu_with_or_skip(&name, &common::in_style(style)) else {
            return;
        };
        assert_eq!(gpu.style(), style);
        paper_size_parity(Arc::new(gpu));
    }
}

/// The paper-size forward, decode and context on `gpu` against the CPU path, every task.
fn paper_size_parity(gpu: Arc<Gpu>) {
    // A checkpoint as `vertiformer init --preset paper --seed 21` writes it.
    let w = Arc::new(random::weights(&Preset::Paper.config(), 21).unwrap());
    let cpu = CpuModel::new(w.clone());
    let model = GpuModel::new(w.clone(), gpu, 2).unwrap();
    let inputs = random::inputs(&w.config, 2, 22);
    let h = inputs.history();
    let ctx = model.encode(&h).unwrap();
    let cpu_ctx = cpu.encode(&h).unwrap();
    assert_close(
        "paper context",
        &test_support::read_memory(&model, &ctx).unwrap(),
        &wide(cpu_ctx.memory()),
        REL,
        f64::INFINITY,
    );
    for &task in Task::ALL {
        let f = inputs.futures(task).unwrap();
        let t = task.name();
        same(
            &format!("paper {t} forward"),
            &model.forward(&h, &f).unwrap(),
            &cpu.forward(&h, &f).unwrap(),
        );
        same(
            &format!("paper {t} decode"),
            &model.decode(&ctx, &f, 2).unwrap(),
            &cpu.decode(&cpu_ctx, &f, 2).unwrap(),
        );
    }
}

#[test]
fn the_automatic_backend_takes_a_hardware_adapter_and_leaves_a_software_one() {
    let Some(real) = common::gpu_or_skip("the_automatic_backend_takes_a_hardware_adapter") else {
        return;
    };
    let w = small_weights();
    let cpu = CpuModel::new(w.clone());
    let inputs = random::inputs(&w.config, 3, 5);
    let (h, f) = (inputs.history(), inputs.futures(Task::Fkd).unwrap());
    let want = cpu.forward(&h, &f).unwrap();
    // Taken for a discrete GPU, the CI's adapter gets what one gets: the GPU backend, the
    // shared style, no note; and the forward it runs matches the CPU's.
    let opts = GpuOptions {
        class: Some(AdapterClass::DiscreteGpu),
        ..GpuOptions::from_env().unwrap()
    };
    let engine = Engine::auto_with(w.clone(), Gpu::open(&opts), 8);
    assert_eq!(engine.backend(), Backend::Gpu, "{:?}", engine.note());
    assert_eq!(engine.gpu_style(), Some(Style::Shared));
    assert!(engine.note().is_none());
    assert!(
        engine.adapter().contains("taken for DiscreteGpu"),
        "{}",
        engine.adapter()
    );
    same(
        "auto on a discrete GPU",
        &engine.forward(&h, &f).unwrap(),
        &want,
    );
    // An integrated GPU too.
    let opts = GpuOptions {
        class: Some(AdapterClass::IntegratedGpu),
        ..GpuOptions::from_env().unwrap()
    };
    let engine = Engine::auto_with(w.clone(), Gpu::open(&opts), 8);
    assert_eq!(engine.backend(), Backend::Gpu);
    // A software adapter leaves the forward to the CPU, saying why.
    let opts = GpuOptions {
        class: Some(AdapterClass::Cpu),
        ..GpuOptions::from_env().unwrap()
    };
    let engine = Engine::auto_with(w.clone(), Gpu::open(&opts), 8);
    assert_eq!(engine.backend(), Backend::Cpu);
    let note = engine.note().unwrap();
    assert!(
        note.contains("software") && note.contains("--backend gpu"),
        "{note}"
    );
    assert_eq!(engine.gpu_style(), None);
    // As does a device that fails to open, with the reason.
    let none = GpuOptions {
        adapter: Some("no-such-adapter-anywhere".into()),
        ..GpuOptions::default()
    };
    let engine = Engine::auto_with(w.clone(), Gpu::open(&none), 8);
    assert_eq!(engine.backend(), Backend::Cpu);
    assert!(engine.note().unwrap().contains("no-such-adapter-anywhere"));
    // And the class it really reports decides `Backend::Auto` itself.
    let auto = Engine::with_max_batch(w, Backend::Auto, 8).unwrap();
    let want_backend = if real.is_cpu() {
        Backend::Cpu
    } else {
        Backend::Gpu
    };
    assert_eq!(auto.backend(), want_backend);
}

#[test]
fn a_profiled_forward_counts_and_times_every_dispatch() {
    let Some(gpu) = gpu_or_skip("a_profiled_forward_counts_and_times_every_dispatch") else {
        return;
    };
    let timestamps = gpu.has_timestamps();
    let w = small_weights();
    let model = GpuModel::new(w.clone(), gpu, 4).unwrap();
    let profile = |batch: usize| {
        let inputs = random::inputs(&w.config, batch, 9);
        let f = inputs.futures(Task::Fkd).unwrap();
        model.profile_forward(&inputs.history(), &f).unwrap()
    };
    // Batch 8 runs as two slices of the maximum batch 4, each the dispatches of one.
    let (one, two) = (profile(4), profile(8));
    assert!(one.dispatches > 10, "{one:?}");
    assert_eq!(two.dispatches, 2 * one.dispatches);
    match (&one.by_class, timestamps) {
        (Some(by), true) => {
            let classes: Vec<&str> = by.iter().map(|(c, _)| *c).collect();
            for class in ["gemm", "attention", "norm", "copy"] {
                assert!(classes.contains(&class), "{by:?}");
            }
            assert!(
                by.iter().all(|(c, ms)| *c != "other" && *ms >= 0.0),
                "{by:?}"
            );
            assert!(by.iter().map(|(_, ms)| ms).sum::<f64>() > 0.0, "{by:?}");
        }
        (None, false) => {}
        other => panic!("timestamps {timestamps} but {other:?}"),
    }
}

#[test]
fn f16_weights_stay_within_1e_2_of_the_goldens_in_both_styles() {
    // f16 keeps 11 significant bits (relative rounding 2^-12 on average, 2^-11 at most) of each
    // weight, with activations and sums in f32: the bound for f16 against the float64
    // goldens is 1e-2 relative L2. Rounding errors of independent weights add in quadrature
    // across a product's k terms, so the expected error is near 1e-3; a wrong conversion
    // (weights misread, a value off by one index) gives errors of order 1.
    for style in [Style::Shared, Style::Direct] {
        let name = format!("f16_weights_stay_within_1e_2_of_the_goldens ({style})");
        let Some(gpu) = common::gpu_with_or_skip(&name, &common::in_style(style)) else {
            return;
        };
        if !gpu.has_f16() {
            // CI's lavapipe has shader-f16; an adapter without it refuses the precision.
            let err = GpuModel::with_precision(small_weights(), Arc::new(gpu), 8, Precision::F16)
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("--precision") && err.contains("shader-f16"),
                "{err}"
            );
            return;
        }
        f16_goldens(gpu, &format!("f16 {style}"));
    }
}

#[test]
fn cooperative_matrix_f16_stays_within_1e_2_of_the_goldens() {
    // The cooperative-matrix GEMM also rounds the activations to f16 at the products' inputs
    // (another 2^-12 relative on average per value, in quadrature with the weights'), so the
    // same 1e-2 bound holds with room. Runs on an adapter with cooperative matrices (the GPU
    // check); elsewhere asking for them must be refused naming the variable.
    let name = "cooperative_matrix_f16_stays_within_1e_2_of_the_goldens";
    if let Some(gpu) = vertiformer::gpu::test_support::coop_gpu_or_refused(name) {
        f16_goldens(gpu, "f16 on cooperative matrices");
    }
}

/// The small fixture's f16 forward on `gpu` within 1e-2 relative L2 of the float64 goldens for
/// every task, and measurably not the f32 path.
fn f16_goldens(gpu: Gpu, what: &str) {
    let w = small_weights();
    let model = GpuModel::with_precision(w.clone(), Arc::new(gpu), 8, Precision::F16).unwrap();
    assert_eq!(model.precision(), Precision::F16);
    let g = TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap();
    let inputs = InputSet::take(&g).unwrap();
    let h = inputs.history();
    for &task in Task::ALL {
        let f = inputs.futures(task).unwrap();
        let t = task.name();
        let pred = model.forward(&h, &f).unwrap();
        for (out, got) in [("pred_poses", &pred.poses), ("pred_actions", &pred.actions)] {
            let want = g.f64(&format!("{t}.{out}")).unwrap().1;
            let (rel, _) = common::errors(got, &want);
            assert_close(
                &format!("{what} {t} {out}"),
                got,
                &want,
                1e-2,
                f64::INFINITY,
            );
            // Not the f32 path in disguise: f16 weights do move the outputs.
            assert!(rel > 1e-6, "{what} {t} {out}: {rel:e} is f32-close");
        }
    }
}

#[test]
fn bf16_is_refused_on_the_gpu_naming_the_flag() {
    let Some(gpu) = gpu_or_skip("bf16_is_refused_on_the_gpu_naming_the_flag") else {
        return;
    };
    let err = GpuModel::with_precision(small_weights(), gpu, 8, Precision::Bf16)
        .unwrap_err()
        .to_string();
    assert!(err.contains("--precision") && err.contains("CPU"), "{err}");
}
