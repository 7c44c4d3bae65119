//! The integration tests' toolkit, one place for what every test file needs: the binary
//! ([`bin`]), paths in the checkout ([`repo`], [`fixture`]), scratch folders with one cleaning
//! policy ([`TempDir`]), the shared loaders ([`small_weights`], [`small_engine`]) and the float
//! comparisons ([`errors`], [`assert_close`], [`assert_close_f32`], [`wide`]).
//!
//! Each test binary compiles this module (`mod common;`) and uses a subset of it, so the unused
//! rest would warn in every binary: `dead_code` is allowed for the whole module, once, here.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The `vertiformer` binary Cargo built for these tests.
#[cfg(feature = "cli")]
pub const BIN: &str = env!("CARGO_BIN_EXE_vertiformer");

/// Runs `cmd`, which must fail within 20 s (a refusal, not work); returns its stderr.
#[cfg(feature = "cli")]
pub fn fails(cmd: &mut std::process::Command) -> String {
    let t0 = std::time::Instant::now();
    let out = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        !out.status.success(),
        "succeeded: {}\n{stderr}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(
        t0.elapsed().as_secs() < 20,
        "took {:?} to fail: {stderr}",
        t0.elapsed()
    );
    stderr
}

/// A command running the `vertiformer` binary.
#[cfg(feature = "cli")]
pub fn bin() -> std::process::Command {
    std::process::Command::new(BIN)
}

/// A path in the checkout (`terrain/verti_bench`, `shaders`, `weights/...`): the one the test
/// was built in, or `VERTIFORMER_REPO` where a prepared test executable runs in a copy of the
/// checkout elsewhere (`benches/gpu-check/run.sh` on a borrowed GPU machine).
pub fn repo(rel: &str) -> PathBuf {
    match std::env::var_os("VERTIFORMER_REPO") {
        Some(root) => PathBuf::from(root).join(rel),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join(rel),
    }
}

/// A file under `weights/fixtures/`.
pub fn fixture(name: &str) -> PathBuf {
    repo("weights/fixtures").join(name)
}

/// A fresh, empty scratch folder for one test under the system temp dir, unique per test
/// (its `label`), process and call; removed with its contents on drop, except when the test
/// is failing (a panic is unwinding) or `KEEP_TEST_DIRS` is set: then it is kept and its path
/// printed, to look at.
pub struct TempDir(PathBuf);

impl TempDir {
    /// A new empty folder named after `label` (say `cli_plan-default`).
    pub fn new(label: &str) -> TempDir {
        static COUNT: AtomicUsize = AtomicUsize::new(0);
        let n = COUNT.fetch_add(1, Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!(
            "vertiformer-test-{label}-{}-{n}",
            std::process::id()
        ));
        // A folder of an earlier process with the same id: start empty all the same.
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).unwrap();
        TempDir(path)
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.0
    }

    /// A path inside the folder.
    pub fn join(&self, rel: impl AsRef<Path>) -> PathBuf {
        self.0.join(rel)
    }
}

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for TempDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() || std::env::var_os("KEEP_TEST_DIRS").is_some() {
            eprintln!("kept {}", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// The small fixture checkpoint's weights (the reference architecture, re-initialised
/// parameters).
pub fn small_weights() -> Arc<vertiformer::model::Weights> {
    let path = fixture("official_small_weights.safetensors");
    let opts = vertiformer::model::weights::LoadOptions::default();
    Arc::new(vertiformer::model::Weights::load(&path, opts).unwrap().0)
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

/// `v` widened to f64, the reference side of [`assert_close`].
pub fn wide(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

/// [`assert_close`] against an f32 reference (widened exactly).
pub fn assert_close_f32(what: &str, got: &[f32], want: &[f32], rel: f64, abs: f64) {
    assert_close(what, got, &wide(want), rel, abs);
}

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

#[cfg(feature = "gpu")]
#[allow(unused_imports)] // as `dead_code` above: not every test binary uses every helper
pub use vertiformer::gpu::test_support::{gpu_or_skip, gpu_with_or_skip};

/// The GPU options of the environment (the adapter) with the kernels' style forced to
/// `style`.
#[cfg(feature = "gpu")]
pub fn in_style(style: vertiformer::gpu::Style) -> vertiformer::gpu::GpuOptions {
    vertiformer::gpu::GpuOptions {
        style: Some(style),
        ..vertiformer::gpu::GpuOptions::from_env().unwrap()
    }
}

/// The small fixture checkpoint on an opened device, shared as planners take it.
#[cfg(feature = "gpu")]
pub fn small_engine_on(
    gpu: vertiformer::gpu::Gpu,
) -> vertiformer::Result<std::sync::Arc<vertiformer::Engine>> {
    Ok(std::sync::Arc::new(vertiformer::Engine::on_gpu(
        small_weights(),
        std::sync::Arc::new(gpu),
        vertiformer::engine::DEFAULT_MAX_BATCH,
    )?))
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
