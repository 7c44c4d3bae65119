//! What the kernels' twin tests share (test builds only): the device, one-submission
//! recording, random inputs and the error measures.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

pub(crate) use crate::compare::{assert_close, errors};
use crate::gpu::context::Gpu;
use crate::gpu::kernel::{BindCache, Recorder, Uniforms};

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

/// `rows × k` values in rows `ld` apart starting at `off`, the rest NaN.
pub(crate) fn strided(values: &[f32], rows: usize, k: usize, ld: usize, off: usize) -> Vec<f32> {
    let mut out = vec![f32::NAN; off + rows * ld];
    for r in 0..rows {
        out[off + r * ld..off + r * ld + k].copy_from_slice(&values[r * k..(r + 1) * k]);
    }
    out
}
