//! The bundled trained model (`weights/vertiformer-small.safetensors`) on driving it has never
//! seen: rock testbeds drawn with a seed of this test (collection draws its testbeds' seeds from
//! its own seed, so these are not the training set's). It must beat the constant-velocity
//! baseline on the paper's FKD error rate and on the IKD action error.
#![cfg(feature = "sim")]

use std::path::Path;

use vertiformer::collect::{CollectOptions, TerrainSource, collect};
use vertiformer::eval::{Predictor, accuracy};
use vertiformer::{Backend, Engine, LoadOptions};

#[test]
fn the_bundled_model_beats_constant_velocity_on_held_out_driving() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/vertiformer-small.safetensors");
    let engine = Engine::load(&path, LoadOptions::default(), Backend::Cpu).unwrap();
    let opts = CollectOptions {
        sources: vec![TerrainSource::RandomRocks],
        seconds: 120.0,
        seed: 0x7e57,
        patch_size: engine.config().patch_size,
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
