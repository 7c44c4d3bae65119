//! The bundled trained model (`weights/vertiformer-small.safetensors`) on driving it has never
//! seen: rock testbeds drawn with a seed of this test (collection draws its testbeds' seeds from
//! its own seed, so these are not the training set's). It must beat the constant-velocity
//! baseline on the paper's FKD error rate and on the IKD action error, and its forward
//! predictions must follow the size of the commanded speed, not only its direction.
#![cfg(feature = "sim")]

mod common;

use vertiformer::collect::{CollectOptions, TerrainSource, collect};
use vertiformer::eval::{Predictor, accuracy};
use vertiformer::planner::Normaliser;
use vertiformer::{Backend, Engine, Futures, History, LoadOptions, Precision};

fn bundled() -> Engine {
    let path = common::repo("weights/vertiformer-small.safetensors");
    Engine::load(&path, LoadOptions::default(), Backend::Cpu).unwrap()
}

/// Predicted advance (m) over the `P` steps after a history of driving straight at 0.6 m/s on
/// flat ground, commanding `v` m/s. The turn rate is the statistics' mean, so two commands
/// differ in size only; the flat patch sits at the data's mean.
fn advance(engine: &Engine, v: f32) -> f32 {
    let c = *engine.config();
    let n = Normaliser::new(&engine.weights().stats).unwrap();
    let (t, p, s2) = (c.history_len, c.pred_len, c.patch_size * c.patch_size);
    let action = |v: f32| [(v - n.action_mean[0]) / n.action_std[0], 0.0];
    // A step of 0.6 m/s for 1/3 s straight ahead.
    let delta = [0.2 / n.pose_scale[0], 0.0, 0.0, 0.0, 0.0, 0.0];
    let patches = vec![0.0; t * s2];
    let actions: Vec<f32> = (0..t).flat_map(|_| action(0.6)).collect();
    let poses: Vec<f32> = (0..t).flat_map(|_| delta).collect();
    let h = History {
        batch: 1,
        patches: &patches,
        actions: &actions,
        poses: &poses,
    };
    let fa: Vec<f32> = (0..p).flat_map(|_| action(v)).collect();
    let f = Futures {
        actions: Some(&fa),
        poses: None,
    };
    let pred = engine.forward(&h, &f).unwrap();
    pred.poses
        .chunks(6)
        .map(|d| d[0] * n.pose_scale[0])
        .sum::<f32>()
}

/// Commanding 1.0 m/s must be predicted to go further than holding 0.6 m/s. On level ground
/// the simulated crawler advances 0.85 m over one second per m/s commanded (least squares over
/// the sixteen hours of training data), so 0.4 m/s more is 0.34 m more; asking for under half
/// of that leaves room for the model's error.
fn assert_speed_sensitive(engine: &Engine, what: &str) {
    let (hold, faster) = (advance(engine, 0.6), advance(engine, 1.0));
    assert!(
        faster > hold + 0.15,
        "{what}: predicted advance over one second: {faster} m at 1.0 m/s, {hold} m at 0.6 m/s"
    );
}

/// The decoder's action query is a bias-free Linear then an RMSNorm (SPEC §4): trained in the
/// reference's range it sees only the direction of a normalised action, so two speeds on one
/// heading give one prediction. The bundled model is trained where the norm keeps the size
/// (weights/vertiformer_torch.py, `QUERY_SCALE`).
#[test]
fn the_bundled_model_predicts_further_at_a_higher_commanded_speed() {
    assert_speed_sensitive(&bundled(), "CPU f32");
}

/// The sized queries rely on RMSNorm's eps being float32's with its sum of squares in f32: the
/// reduced-precision paths keep both (f16 or bf16 operands, f32 norms and accumulation), so the
/// bundled model stays speed-sensitive through them. The GPU's f16 weights run on every adapter
/// with `shader-f16` (CI's lavapipe has it); the CPU's bf16 products where the CPU has
/// AVX512-BF16 (said and skipped elsewhere).
#[test]
fn the_sized_queries_survive_the_reduced_precision_paths() {
    let weights = bundled().weights().clone();
    if common::gpu_or_skip("the_sized_queries_survive_the_reduced_precision_paths (f16)").is_some()
    {
        let e = Engine::with_precision(weights.clone(), Backend::Gpu, Precision::F16).unwrap();
        assert_speed_sensitive(&e, "GPU f16 weights");
    }
    if vertiformer::cpu::Isa::has_bf16() {
        let e = Engine::with_precision(weights, Backend::Cpu, Precision::Bf16).unwrap();
        assert_speed_sensitive(&e, "CPU bf16");
    } else {
        println!("bf16: this CPU has no AVX512-BF16, the bf16 products are not run here");
    }
}

#[test]
fn the_bundled_model_beats_constant_velocity_on_held_out_driving() {
    let engine = bundled();
    let opts = CollectOptions {
        sources: vec![TerrainSource::RandomRocks],
        seconds: 120.0,
        seed: 0x7e57,
        patch: engine.weights().patch,
        ..CollectOptions::default()
    };
    let data = collect(&opts, &|_| {}).unwrap();
    let rows = accuracy(
        &data,
        Some(&engine),
        &[Predictor::Model, Predictor::ConstantVelocity],
    )
    .unwrap();
    let (model, cv) = (&rows[0], &rows[1]);
    assert!(model.samples > 200, "{model:?}");
    assert!(
        model.fkd_error_rate < cv.fkd_error_rate,
        "FKD error rate: model {} vs constant velocity {}",
        model.fkd_error_rate,
        cv.fkd_error_rate
    );
    let (m, c) = (
        model.ikd_action_error.unwrap(),
        cv.ikd_action_error.unwrap(),
    );
    assert!(
        m[0] < c[0] && m[1] < c[1],
        "IKD action error: model {m:?} vs {c:?}"
    );
}
