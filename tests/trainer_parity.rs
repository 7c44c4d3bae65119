//! The trainer and the engine cannot drift apart: `weights/train.py export-parity` writes a tiny
//! seeded checkpoint (D = 32, 4 heads, F = 48, 2 + 2 layers, S = 8, every parameter perturbed so
//! no term is a no-op) with the trainer's `vertiformer.config` and `vertiformer.stats` metadata,
//! and its own PyTorch model's float64 outputs on fixed inputs for every task. The engine must
//! load it as the trainer wrote it and reproduce those outputs on both backends.
//!
//! Tolerance: the golden is the same function in float64; an f32 evaluation differs by rounding
//! alone (about 1e-6 relative through four layers of width 32), so 1e-5 relative L2 and 1e-4
//! max abs leave an order of magnitude, while a wrong name, transpose, norm or mask moves the
//! outputs by order 1e-1 (the same bound and reasoning as tests/parity_reference.rs).

mod common;

use std::sync::Arc;

use common::{assert_close, fixture};
use vertiformer::model::weights::LoadOptions;
use vertiformer::model::{Futures, History, InputSet, TensorFile, Weights};
use vertiformer::{Backend, Engine, Named, Task};

const REL: f64 = 1e-5;
const ABS: f64 = 1e-4;

fn load() -> Arc<Weights> {
    let (w, report) = Weights::load(&fixture("trainer_tiny.safetensors"), LoadOptions::default())
        .expect("the trainer's export loads");
    assert!(report.unknown.is_empty(), "unknown: {:?}", report.unknown);
    assert!(report.warnings().is_empty(), "{:?}", report.warnings());
    let c = w.config;
    assert_eq!(
        (
            c.d_model,
            c.nhead,
            c.dim_feedforward,
            c.encoder_layers,
            c.decoder_layers
        ),
        (32, 4, 48, 2, 2)
    );
    assert_eq!((c.history_len, c.pred_len, c.patch_size), (6, 3, 8));
    // The statistics the trainer wrote travel with the weights.
    assert_eq!(
        w.stats.pose_diff_max,
        Some([0.2, 0.05, 0.03, 0.05, 0.05, 0.3])
    );
    assert_eq!(w.stats.action_std, Some([0.3, 0.5]));
    Arc::new(w)
}

fn check(engine: &Engine) {
    let g = TensorFile::read(&fixture("trainer_tiny_golden.safetensors")).unwrap();
    let set = InputSet::take(&g).unwrap();
    let batch = set.validate(engine.config()).unwrap();
    let h: History<'_> = set.history();
    let (fa, fp) = (
        &set.future_actions.as_ref().unwrap().data,
        &set.future_poses.as_ref().unwrap().data,
    );
    for &task in Task::ALL {
        let f = Futures {
            actions: task.uses_actions().then_some(&fa[..]),
            poses: task.uses_poses().then_some(&fp[..]),
        };
        let pred = engine.forward(&h, &f).unwrap();
        assert_eq!(pred.batch, batch);
        for (name, got) in [("pred_poses", &pred.poses), ("pred_actions", &pred.actions)] {
            let (_, want) = g.f64(&format!("{}.{name}", task.name())).unwrap();
            assert_close(
                &format!("{} {} {name}", engine.backend(), task.name()),
                got,
                &want,
                REL,
                ABS,
            );
        }
    }
}

#[test]
fn the_cpu_engine_reproduces_the_trainers_outputs() {
    check(&Engine::new(load(), Backend::Cpu).unwrap());
}

#[cfg(feature = "gpu")]
#[test]
fn the_gpu_engine_reproduces_the_trainers_outputs() {
    if common::gpu_or_skip("the_gpu_engine_reproduces_the_trainers_outputs").is_none() {
        return;
    }
    check(&Engine::new(load(), Backend::Gpu).unwrap());
}
