//! What the kernels' twin tests share (test builds only): the device, one-submission
//! recording, random inputs and the error measures.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::gpu::context::Gpu;
use crate::gpu::kernel::{BindCache, Recorder, Uniforms};

/// The GPU for test `name` ([`Gpu::for_test`]).
pub(crate) fn test_gpu(name: &str) -> Option<Gpu> {
    Gpu::for_test(name)
}

/// Records what `f` asks for into one submission and waits for it.
pub(crate) fn run(gpu: &Gpu, f: impl FnOnce(&mut Recorder<'_>)) {
    let mut cache = BindCache::default();
    let mut uniforms = Uniforms::new(gpu, 16).unwrap();
    let mut rec = Recorder::new(gpu, &mut cache, &mut uniforms);
    f(&mut rec);
    rec.submit_and_wait().unwrap();
}

/// `len` values uniform in `[-1, 1)`.
pub(crate) fn random(rng: &mut ChaCha8Rng, len: usize) -> Vec<f32> {
    (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// Relative L2 error `‖got − want‖ / ‖want‖` and max abs error.
pub(crate) fn errors(got: &[f32], want: &[f64]) -> (f64, f64) {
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
pub(crate) fn assert_close(what: &str, got: &[f32], want: &[f64], rel: f64, abs: f64) {
    let (r, m) = errors(got, want);
    println!("{what}: rel L2 {r:.3e}, max abs {m:.3e}");
    assert!(
        r <= rel && m <= abs,
        "{what}: rel L2 {r:.3e} (≤ {rel:e}), max abs {m:.3e} (≤ {abs:e})"
    );
}

/// `rows × k` values in rows `ld` apart starting at `off`, the rest NaN.
pub(crate) fn strided(values: &[f32], rows: usize, k: usize, ld: usize, off: usize) -> Vec<f32> {
    let mut out = vec![f32::NAN; off + rows * ld];
    for r in 0..rows {
        out[off + r * ld..off + r * ld + k].copy_from_slice(&values[r * k..(r + 1) * k]);
    }
    out
}
