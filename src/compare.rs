//! The float comparison every parity test uses (relative L2 and max abs error against a
//! float64 reference): one file, compiled into the crate's unit tests and, through `#[path]`,
//! into `tests/common`.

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
