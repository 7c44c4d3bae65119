//! The whole GPU forward against the CPU path (the oracle) and the reference goldens on the
//! small fixture checkpoint, all four tasks: batch 4 (the goldens' inputs), 7 and 1000 (seeded
//! random inputs), the shared-context decode (a batch-1 context served to every candidate), and
//! batches split into slices of the model's maximum batch.
//!
//! Tolerance: relative L2 ≤ 1e-5 as for the CPU path against the goldens (tests/parity_reference.rs):
//! both sides are f32 evaluations of the same operations that differ only in summation order
//! (about 1e-7 relative per operation, compounded over some 30 layers of operations), while a
//! wrong operation gives errors of order 1e-1. Each task's inputs differ, so an output element
//! the GPU failed to write (left at zero or at an earlier run's value) differs from the CPU's.

mod common;

use std::sync::Arc;

use common::{assert_close, fixture};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vertiformer::Task;
use vertiformer::cpu::CpuModel;
use vertiformer::gpu::{Gpu, GpuModel};
use vertiformer::model::weights::LoadOptions;
use vertiformer::model::{Futures, History, Prediction, TensorFile, Weights};

const REL: f64 = 1e-5;

fn load() -> Arc<Weights> {
    let path = fixture("official_small_weights.safetensors");
    Arc::new(Weights::load(&path, LoadOptions::default()).unwrap().0)
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Asserts the GPU prediction matches the CPU's (relative L2 ≤ 1e-5).
fn same(what: &str, gpu: &Prediction, cpu: &Prediction) {
    assert_eq!(gpu.batch, cpu.batch);
    assert_close(
        &format!("{what} poses"),
        &gpu.poses,
        &f64s(&cpu.poses),
        REL,
        f64::INFINITY,
    );
    assert_close(
        &format!("{what} actions"),
        &gpu.actions,
        &f64s(&cpu.actions),
        REL,
        f64::INFINITY,
    );
}

/// Seeded inputs in the model's units: patches in [-1, 1], actions and poses of order 1.
struct Inputs {
    batch: usize,
    patches: Vec<f32>,
    actions: Vec<f32>,
    poses: Vec<f32>,
    future_actions: Vec<f32>,
    future_poses: Vec<f32>,
}

impl Inputs {
    fn random(w: &Weights, batch: usize, seed: u64) -> Inputs {
        let c = w.config;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut v =
            |len: usize| -> Vec<f32> { (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect() };
        let (t, p) = (c.history_len, c.pred_len);
        Inputs {
            batch,
            patches: v(batch * t * c.patch_len()),
            actions: v(batch * t * 2),
            poses: v(batch * t * 6),
            future_actions: v(batch * p * 2),
            future_poses: v(batch * p * 6),
        }
    }

    fn history(&self) -> History<'_> {
        History {
            batch: self.batch,
            patches: &self.patches,
            actions: &self.actions,
            poses: &self.poses,
        }
    }

    fn futures(&self, task: Task) -> Futures<'_> {
        Futures {
            actions: task.uses_actions().then_some(&self.future_actions[..]),
            poses: task.uses_poses().then_some(&self.future_poses[..]),
        }
    }
}

fn gpu_or_skip(test: &str) -> Option<Arc<Gpu>> {
    common::gpu_or_skip(test).map(Arc::new)
}

#[test]
fn gpu_forward_matches_goldens_and_cpu_for_all_tasks() {
    let Some(gpu) = gpu_or_skip("gpu_forward_matches_goldens_and_cpu_for_all_tasks") else {
        return;
    };
    let w = load();
    let cpu = CpuModel::new(w.clone());
    let model = GpuModel::new(w.clone(), gpu, 8).unwrap();
    let g = TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap();
    let f32_of = |n: &str| g.f32(n).unwrap().data;
    let f64_of = |n: &str| g.f64(n).unwrap().1;
    let inputs = Inputs {
        batch: 4,
        patches: f32_of("patches"),
        actions: f32_of("actions"),
        poses: f32_of("poses"),
        future_actions: f32_of("future_actions"),
        future_poses: f32_of("future_poses"),
    };
    let h = inputs.history();
    let ctx = model.encode(&h).unwrap();
    assert_close(
        "context",
        &model.read_memory(&ctx).unwrap(),
        &f64_of("context"),
        REL,
        1e-4,
    );
    assert_close(
        "encoder.encode",
        &model.read_encoded(&ctx).unwrap(),
        &f64_of("encoder.encode"),
        REL,
        1e-4,
    );
    for task in Task::ALL {
        let f = inputs.futures(task);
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
fn gpu_forward_matches_cpu_at_batch_7_and_1000() {
    let Some(gpu) = gpu_or_skip("gpu_forward_matches_cpu_at_batch_7_and_1000") else {
        return;
    };
    let w = load();
    let cpu = CpuModel::new(w.clone());
    let model = GpuModel::new(w.clone(), gpu, 1000).unwrap();
    for batch in [7, 1000] {
        let inputs = Inputs::random(&w, batch, batch as u64);
        let h = inputs.history();
        let start = std::time::Instant::now();
        let ctx = model.encode(&h).unwrap();
        let mut gpu_time = start.elapsed();
        let cpu_ctx = cpu.encode(&h).unwrap();
        for task in Task::ALL {
            let f = inputs.futures(task);
            let want = cpu.decode(&cpu_ctx, &f, batch).unwrap();
            let start = std::time::Instant::now();
            let got = model.decode(&ctx, &f, batch).unwrap();
            gpu_time += start.elapsed();
            same(&format!("{} batch {batch}", task.name()), &got, &want);
        }
        let fkd = inputs.futures(Task::Fkd);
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
    let w = load();
    let cpu = CpuModel::new(w.clone());
    let model = GpuModel::new(w.clone(), gpu, 16).unwrap();
    let batch = 7;
    let one = Inputs::random(&w, 1, 3);
    let many = Inputs::random(&w, batch, 4);
    // The same history repeated for every candidate: a per-candidate context of batch 7.
    let rep = |v: &[f32]| v.repeat(batch);
    let (patches, actions, poses) = (rep(&one.patches), rep(&one.actions), rep(&one.poses));
    let repeated = History {
        batch,
        patches: &patches,
        actions: &actions,
        poses: &poses,
    };
    let shared = model.encode(&one.history()).unwrap();
    let broadcast = model.encode(&repeated).unwrap();
    let cpu_shared = cpu.encode(&one.history()).unwrap();
    for task in Task::ALL {
        let f = many.futures(task);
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
    let w = load();
    let cpu = CpuModel::new(w.clone());
    let model = GpuModel::new(w.clone(), gpu, 3).unwrap();
    let batch = 8;
    let inputs = Inputs::random(&w, batch, 5);
    let h = inputs.history();
    let f = inputs.futures(Task::All);
    let want = cpu.forward(&h, &f).unwrap();
    same("sliced forward", &model.forward(&h, &f).unwrap(), &want);
    let ctx = model.encode(&h).unwrap();
    same(
        "sliced decode",
        &model.decode(&ctx, &f, batch).unwrap(),
        &want,
    );
    let shared = model.encode(&Inputs::random(&w, 1, 6).history()).unwrap();
    let cpu_shared = cpu.encode(&Inputs::random(&w, 1, 6).history()).unwrap();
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

/// Paper-size weights (SPEC §1: D = 512, 8 heads, F = 512, 6 + 4 layers) with PyTorch's default
/// initialisation scale (uniform in ±1/sqrt(in)) and norms near 1, so activations stay of order 1.
fn paper_weights(seed: u64) -> Weights {
    use vertiformer::model::Preset;
    use vertiformer::model::weights::{
        Attention, DecoderLayer, EncoderLayer, EncoderWeights, Linear, Norm, sinusoidal_pe,
    };
    let c = Preset::Paper.config();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = |len: usize, scale: f32, centre: f32| -> Vec<f32> {
        (0..len)
            .map(|_| centre + scale * rng.random_range(-1.0f32..1.0))
            .collect()
    };
    let mut lin = |out: usize, inp: usize, bias: bool| {
        let s = 1.0 / (inp as f32).sqrt();
        Linear {
            weight: v(out * inp, s, 0.0),
            bias: bias.then(|| v(out, s, 0.0)),
            out_features: out,
            in_features: inp,
        }
    };
    let (d, f, p, t) = (c.d_model, c.dim_feedforward, c.pred_len, c.history_len);
    let mut rng2 = ChaCha8Rng::seed_from_u64(seed + 1);
    let mut norm = |width: usize, bias: bool| Norm {
        weight: (0..width)
            .map(|_| 1.0 + 0.1 * rng2.random_range(-1.0f32..1.0))
            .collect(),
        bias: bias.then(|| {
            (0..width)
                .map(|_| 0.1 * rng2.random_range(-1.0f32..1.0))
                .collect()
        }),
    };
    let attn = |lin: &mut dyn FnMut(usize, usize, bool) -> Linear| Attention {
        in_proj: lin(3 * d, d, true),
        out_proj: lin(d, d, true),
    };
    let enc_layers = (0..c.encoder_layers)
        .map(|_| EncoderLayer {
            self_attn: attn(&mut lin),
            linear1: lin(f, d, true),
            linear2: lin(d, f, true),
            norm1: norm(d, true),
            norm2: norm(d, true),
        })
        .collect();
    let dec_layers = (0..c.decoder_layers)
        .map(|_| DecoderLayer {
            self_attn: attn(&mut lin),
            cross_attn: attn(&mut lin),
            linear1: lin(f, d, true),
            linear2: lin(d, f, true),
            norm1: norm(d, true),
            norm2: norm(d, true),
            norm3: norm(d, true),
        })
        .collect();
    let tied = lin(d, d, true);
    let mut patch_decoder = lin(d, d, true);
    patch_decoder.weight = tied.weight.clone();
    let mut rng3 = ChaCha8Rng::seed_from_u64(seed + 2);
    let mut tokens =
        |len: usize| -> Vec<f32> { (0..len).map(|_| rng3.random_range(-1.0f32..1.0)).collect() };
    Weights {
        config: c,
        stats: Default::default(),
        encoder: EncoderWeights {
            ctx_token: tokens(p * d),
            img_encoder: lin(d / 2, c.patch_len(), true),
            action_encoder: lin(d / 4, 2, false),
            pose_encoder: lin(d / 4, 6, false),
            pre_norm: norm(d, false),
            patch_encoder: lin(d, d, true),
            pos: sinusoidal_pe(p + t, d),
            mid_norm: norm(d, false),
            layers: enc_layers,
            post_norm: norm(d, false),
            patch_decoder: lin(d, d, true),
        },
        action_encoder: lin(d / 2, 2, false),
        pose_encoder: lin(d / 2, 6, false),
        pre_norm: norm(d / 2, false),
        patch_encoder: tied,
        patch_decoder,
        mid_norm: norm(d, false),
        post_norm: norm(d, false),
        input_mask_actions: tokens(p * d / 2),
        input_mask_poses: tokens(p * d / 2),
        decoder_layers: dec_layers,
        pose_decoder: lin(6, d, false),
        action_decoder: lin(2, d, false),
    }
}

#[test]
fn gpu_forward_matches_cpu_at_paper_size() {
    let Some(gpu) = gpu_or_skip("gpu_forward_matches_cpu_at_paper_size") else {
        return;
    };
    let w = Arc::new(paper_weights(21));
    let cpu = CpuModel::new(w.clone());
    let model = GpuModel::new(w.clone(), gpu, 2).unwrap();
    let inputs = Inputs::random(&w, 2, 22);
    let h = inputs.history();
    let ctx = model.encode(&h).unwrap();
    let cpu_ctx = cpu.encode(&h).unwrap();
    assert_close(
        "paper context",
        &model.read_memory(&ctx).unwrap(),
        &f64s(cpu_ctx.memory()),
        REL,
        f64::INFINITY,
    );
    for task in Task::ALL {
        let f = inputs.futures(task);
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
