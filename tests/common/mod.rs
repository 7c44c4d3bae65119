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

#[path = "../../src/compare.rs"]
mod compare;
#[allow(unused_imports)] // as `dead_code` above: not every test binary uses every helper
pub use compare::{assert_close, errors};

/// A safetensors file split into its header object and data section.
pub fn header_parts(bytes: &[u8]) -> (serde_json::Map<String, serde_json::Value>, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (
        serde_json::from_slice(&bytes[8..8 + n]).unwrap(),
        bytes[8 + n..].to_vec(),
    )
}

/// The file of a header object and a data section.
pub fn header_join(header: &serde_json::Map<String, serde_json::Value>, data: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap();
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend(h);
    out.extend(data);
    out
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
