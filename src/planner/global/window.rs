//! Height range under a square footprint for every cell: a sliding-window maximum and minimum
//! along the rows, then along the columns (van Herk / Gil–Werman), so the cost per cell stays
//! constant whatever the footprint's size.

use crate::world::terrain::ElevationMap;

/// Reusable buffers for one 1-D sliding window of half-width `k`.
struct Window {
    k: usize,
    padded: Vec<f32>,
    prefix: Vec<f32>,
    suffix: Vec<f32>,
}

impl Window {
    fn new(k: usize) -> Window {
        Window {
            k,
            padded: Vec::new(),
            prefix: Vec::new(),
            suffix: Vec::new(),
        }
    }

    /// `out[i] = pick` over `line[i-k ..= i+k]` clipped to the line; `identity` is the value
    /// `pick` ignores (−∞ for a maximum, +∞ for a minimum).
    fn run(&mut self, line: &[f32], identity: f32, pick: fn(f32, f32) -> f32, out: &mut [f32]) {
        let (k, n) = (self.k, line.len());
        let w = 2 * k + 1;
        self.padded.clear();
        self.padded.resize(k, identity);
        self.padded.extend_from_slice(line);
        self.padded.resize(n + 2 * k, identity);
        let m = self.padded.len();
        self.prefix.resize(m, identity);
        self.suffix.resize(m, identity);
        // Blocks of `w` samples: the window starting at `i` spans the tail of `i`'s block
        // (suffix) and the head of the next one up to `i + 2k` (prefix).
        for i in 0..m {
            let v = self.padded[i];
            self.prefix[i] = if i % w == 0 {
                v
            } else {
                pick(self.prefix[i - 1], v)
            };
        }
        for i in (0..m).rev() {
            let v = self.padded[i];
            self.suffix[i] = if i + 1 == m || (i + 1) % w == 0 {
                v
            } else {
                pick(self.suffix[i + 1], v)
            };
        }
        for (i, o) in out.iter_mut().enumerate() {
            *o = pick(self.suffix[i], self.prefix[i + 2 * k]);
        }
    }
}

/// Highest minus lowest known height in the `(2k+1) × (2k+1)` cells centred on each cell
/// (clipped to the map, unknown cells ignored), row-major; NaN where the cell itself is unknown.
pub(super) fn height_range(map: &ElevationMap, k: usize) -> Vec<f32> {
    let (rows, cols) = (map.rows(), map.cols());
    let heights = map.heights();
    let mut hi = vec![0.0; rows * cols];
    let mut lo = vec![0.0; rows * cols];
    let mut window = Window::new(k);
    let mut line = Vec::with_capacity(rows.max(cols));
    let (neg, pos) = (f32::NEG_INFINITY, f32::INFINITY);
    for r in 0..rows {
        let row = &heights[r * cols..(r + 1) * cols];
        line.clear();
        line.extend(row.iter().map(|&h| if h.is_nan() { neg } else { h }));
        window.run(&line, neg, f32::max, &mut hi[r * cols..(r + 1) * cols]);
        line.clear();
        line.extend(row.iter().map(|&h| if h.is_nan() { pos } else { h }));
        window.run(&line, pos, f32::min, &mut lo[r * cols..(r + 1) * cols]);
    }
    let mut out = vec![0.0; rows];
    for c in 0..cols {
        line.clear();
        line.extend((0..rows).map(|r| hi[r * cols + c]));
        window.run(&line, neg, f32::max, &mut out);
        for (r, &v) in out.iter().enumerate() {
            hi[r * cols + c] = v;
        }
        line.clear();
        line.extend((0..rows).map(|r| lo[r * cols + c]));
        window.run(&line, pos, f32::min, &mut out);
        for (r, &v) in out.iter().enumerate() {
            lo[r * cols + c] = v;
        }
    }
    hi.iter()
        .zip(&lo)
        .zip(heights)
        .map(|((&h, &l), &z)| if z.is_nan() { f32::NAN } else { h - l })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::terrain::Fill;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The footprint scanned cell by cell: what the sliding windows must reproduce exactly
    /// (max and min pick existing values, so there is no rounding to tolerate).
    fn naive(map: &ElevationMap, k: usize) -> Vec<f32> {
        let (rows, cols) = (map.rows() as isize, map.cols() as isize);
        let k = k as isize;
        let mut out = Vec::new();
        for r in 0..rows {
            for c in 0..cols {
                let z = map.heights()[(r * cols + c) as usize];
                let (mut hi, mut lo) = (f32::NEG_INFINITY, f32::INFINITY);
                for rr in (r - k).max(0)..=(r + k).min(rows - 1) {
                    for cc in (c - k).max(0)..=(c + k).min(cols - 1) {
                        let h = map.heights()[(rr * cols + cc) as usize];
                        if !h.is_nan() {
                            hi = hi.max(h);
                            lo = lo.min(h);
                        }
                    }
                }
                out.push(if z.is_nan() { f32::NAN } else { hi - lo });
            }
        }
        out
    }

    #[test]
    fn sliding_windows_match_the_naive_scan() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for &(rows, cols) in &[(2, 2), (13, 29), (40, 7)] {
            let heights: Vec<f32> = (0..rows * cols)
                .map(|_| {
                    if rng.random::<f32>() < 0.1 {
                        f32::NAN
                    } else {
                        rng.random::<f32>()
                    }
                })
                .collect();
            let mut heights = heights;
            heights[0] = 0.5; // at least one known cell
            let map = ElevationMap::new(0.1, [0.0; 2], rows, cols, heights, Fill::Min).unwrap();
            for k in [0, 1, 2, 5, 50] {
                let (got, want) = (height_range(&map, k), naive(&map, k));
                for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        g == w || (g.is_nan() && w.is_nan()),
                        "{rows}×{cols}, k {k}, cell {i}: {g} vs {w}"
                    );
                }
            }
        }
    }
}
