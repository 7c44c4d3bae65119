//! Helpers shared by the integration tests: fixture paths and float comparisons.
#![allow(dead_code)]

use std::path::PathBuf;

/// A file under `weights/fixtures/`.
pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("weights/fixtures")
        .join(name)
}

/// Writes the golden file's five input tensors alone to `path` (the golden also holds the
/// reference's outputs, which `infer` refuses as unknown inputs).
pub fn write_golden_inputs(path: &std::path::Path) {
    use vertiformer::model::{InputSet, TensorFile, tensors};
    let golden = TensorFile::read(&fixture("official_small_golden.safetensors")).unwrap();
    let named: Vec<(String, tensors::Tensor)> = InputSet::NAMES
        .iter()
        .map(|n| (n.to_string(), golden.f32(n).unwrap()))
        .collect();
    tensors::write(path, &named, None).unwrap();
}

/// Relative L2 error `‖got − want‖ / ‖want‖` and max abs error.
pub fn errors(got: &[f32], want: &[f64]) -> (f64, f64) {
    assert_eq!(got.len(), want.len(), "length mismatch");
    let (mut num, mut den, mut max) = (0f64, 0f64, 0f64);
    for (g, w) in got.iter().zip(want) {
        let e = *g as f64 - w;
        num += e * e;
        den += w * w;
        max = max.max(e.abs());
    }
    ((num / den.max(f64::MIN_POSITIVE)).sqrt(), max)
}

/// Asserts relative L2 ≤ `rel` and max abs ≤ `abs`, printing both.
pub fn assert_close(what: &str, got: &[f32], want: &[f64], rel: f64, abs: f64) {
    let (r, m) = errors(got, want);
    println!("{what}: rel L2 {r:.3e}, max abs {m:.3e}");
    assert!(
        r <= rel && m <= abs,
        "{what}: rel L2 {r:.3e} (≤ {rel:e}), max abs {m:.3e} (≤ {abs:e})"
    );
}

/// The GPU for a test, or `None` (skipped) without an adapter; with `CI=true` a missing
/// adapter fails the test ([`vertiformer::gpu::Gpu::for_test`]).
#[cfg(feature = "gpu")]
pub fn gpu_or_skip(test: &str) -> Option<vertiformer::gpu::Gpu> {
    vertiformer::gpu::Gpu::for_test(test)
}

/// The small fixture checkpoint (the reference architecture, re-initialised parameters) on
/// `backend`, shared as planners take it.
pub fn small_engine(
    backend: vertiformer::Backend,
) -> vertiformer::Result<std::sync::Arc<vertiformer::Engine>> {
    let path = fixture("official_small_weights.safetensors");
    let opts = vertiformer::LoadOptions::default();
    Ok(std::sync::Arc::new(vertiformer::Engine::load(
        &path, opts, backend,
    )?))
}
