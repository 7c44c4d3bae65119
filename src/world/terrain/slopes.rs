//! Seeded procedural slopes (issue 20's training terrain with terrain-driven attitude):
//! [`SlopeField`] configures one, [`SlopeField::generate`] builds its [`ElevationMap`]. A
//! tilted plane (a ramp or a cross-slope depending on the heading driven across it), low
//! rolling swells on it, and ridges and ledges of climbable height across it. The same
//! configuration (seed included) always gives the same map.

use std::f32::consts::{PI, TAU};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::world::terrain::map::{ElevationMap, Fill};

/// Most cells a field may have (a guard against a mistyped size or resolution).
const MAX_CELLS: usize = 1 << 24;

/// A slope field centred on the world origin, x in `[−length/2, length/2]`, y in
/// `[−width/2, width/2]`.
///
/// Heights are the sum of: a plane of `grade` (drawn) rising along a random direction; three
/// swells `a·cos(k·x + φ)` of wavelengths 1 to 3 m in random directions, amplitudes up to
/// `swell` each; and `ridges` straight ridges or ledges across the field (random direction,
/// height up to `ridge_height`, width 0.1 to 0.4 m): half of them ridges (a raised cosine
/// across), half ledges (a smooth rise that stays up on one side). Heights are shifted so that
/// the lowest is 0.
#[derive(Debug, Clone, PartialEq)]
pub struct SlopeField {
    /// Extent along x in metres (default 5).
    pub length: f32,
    /// Extent along y in metres (default 4).
    pub width: f32,
    /// Metres per cell (default 0.02).
    pub resolution: f32,
    /// Range of the plane's grade in degrees (default 5 to 30).
    pub grade: [f32; 2],
    /// Largest amplitude of one swell in metres (default 0.08).
    pub swell: f32,
    /// Number of ridges and ledges (default 4).
    pub ridges: usize,
    /// Largest ridge or ledge height in metres (default 0.12: one climber wheel diameter).
    pub ridge_height: f32,
    /// Seed of every random draw (default 0).
    pub seed: u64,
}

impl Default for SlopeField {
    fn default() -> Self {
        SlopeField {
            length: 5.0,
            width: 4.0,
            resolution: 0.02,
            grade: [5.0, 30.0],
            swell: 0.08,
            ridges: 4,
            ridge_height: 0.12,
            seed: 0,
        }
    }
}

/// One ridge or ledge: distance `d` of a cell from its centre line along `normal`.
struct Ridge {
    normal: [f32; 2],
    offset: f32,
    half_width: f32,
    height: f32,
    ledge: bool,
}

impl Ridge {
    fn at(&self, x: f32, y: f32) -> f32 {
        let d = (self.normal[0] * x + self.normal[1] * y - self.offset) / self.half_width;
        if self.ledge {
            // A smooth rise over the width, staying up beyond it.
            self.height * (0.5 + 0.5 * (PI / 2.0 * d.clamp(-1.0, 1.0)).sin())
        } else if d.abs() < 1.0 {
            self.height * (0.5 + 0.5 * (PI * d).cos())
        } else {
            0.0
        }
    }
}

impl SlopeField {
    /// The default field with another seed.
    pub fn with_seed(seed: u64) -> Self {
        SlopeField {
            seed,
            ..SlopeField::default()
        }
    }

    /// Builds the map (fill policy [`Fill::Min`]). Errors name the field at fault:
    /// non-positive sizes, an empty, inverted or vertical grade range, negative heights, a
    /// grid over 16 M cells.
    pub fn generate(&self) -> Result<ElevationMap> {
        self.validate()?;
        let res = self.resolution;
        let cols = (self.length / res).round() as usize + 1;
        let rows = (self.width / res).round() as usize + 1;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let direction = |rng: &mut ChaCha8Rng| {
            let a: f32 = rng.random_range(0.0..TAU);
            [a.cos(), a.sin()]
        };
        let grade = rng
            .random_range(self.grade[0]..=self.grade[1])
            .to_radians()
            .tan();
        let up = direction(&mut rng);
        let swells: Vec<([f32; 2], f32, f32, f32)> = (0..3)
            .map(|_| {
                let k = TAU / rng.random_range(1.0f32..3.0);
                let amplitude = rng.random_range(0.0..=self.swell);
                (
                    direction(&mut rng),
                    k,
                    rng.random_range(0.0..TAU),
                    amplitude,
                )
            })
            .collect();
        let (hx, hy) = (self.length / 2.0, self.width / 2.0);
        let ridges: Vec<Ridge> = (0..self.ridges)
            .map(|i| {
                let normal = direction(&mut rng);
                Ridge {
                    normal,
                    offset: rng.random_range(-0.8..=0.8) * hx.min(hy),
                    half_width: rng.random_range(0.05..0.2),
                    height: rng.random_range(0.3..=1.0) * self.ridge_height,
                    ledge: i % 2 == 1,
                }
            })
            .collect();
        let mut heights = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            let y = -hy + r as f32 * res;
            for c in 0..cols {
                let x = -hx + c as f32 * res;
                let mut h = grade * (up[0] * x + up[1] * y);
                for &(d, k, phase, a) in &swells {
                    h += a * (k * (d[0] * x + d[1] * y) + phase).cos();
                }
                h += ridges.iter().map(|g| g.at(x, y)).sum::<f32>();
                heights.push(h);
            }
        }
        let low = heights.iter().copied().fold(f32::INFINITY, f32::min);
        for h in &mut heights {
            *h -= low;
        }
        ElevationMap::new(res, [-hx, -hy], rows, cols, heights, Fill::Min)
    }

    fn validate(&self) -> Result<()> {
        let bad = |field: &str, why: String| Err(Error::input(format!("slopes.{field}"), why));
        for (name, v) in [
            ("length", self.length),
            ("width", self.width),
            ("resolution", self.resolution),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, format!("{v} is not a positive finite number"));
            }
        }
        let [lo, hi] = self.grade;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi < 80.0) {
            return bad("grade", format!("{lo}..{hi}° is not a range within 0..80°"));
        }
        for (name, v) in [("swell", self.swell), ("ridge_height", self.ridge_height)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, format!("{v} is not a finite height ≥ 0"));
            }
        }
        let cells = (self.length / self.resolution + 1.0) * (self.width / self.resolution + 1.0);
        if cells > MAX_CELLS as f32 {
            return bad(
                "resolution",
                format!("{cells:.0} cells, over the {MAX_CELLS} a field may have"),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_field_and_grades_stay_in_range() {
        let a = SlopeField::with_seed(5).generate().unwrap();
        assert_eq!(a, SlopeField::with_seed(5).generate().unwrap());
        assert_ne!(a, SlopeField::with_seed(6).generate().unwrap());
        // Without swells and ridges the map is the plane: its steepest grade is the drawn one,
        // within the range.
        for seed in 0..20 {
            let f = SlopeField {
                swell: 0.0,
                ridges: 0,
                grade: [10.0, 20.0],
                seed,
                ..SlopeField::default()
            };
            let m = f.generate().unwrap();
            let (r, c) = (m.rows() / 2, m.cols() / 2);
            let h = |r: usize, c: usize| m.heights()[r * m.cols() + c];
            let gx = (h(r, c + 1) - h(r, c - 1)) / (2.0 * f.resolution);
            let gy = (h(r + 1, c) - h(r - 1, c)) / (2.0 * f.resolution);
            let deg = gx.hypot(gy).atan().to_degrees();
            assert!((9.9..20.1).contains(&deg), "seed {seed}: {deg}°");
            assert_eq!(m.height_range().0, 0.0);
        }
    }

    #[test]
    fn bad_fields_name_the_field() {
        let e = SlopeField {
            grade: [30.0, 10.0],
            ..SlopeField::default()
        }
        .generate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("slopes.grade"), "{e}");
        let e = SlopeField {
            resolution: 1e-5,
            ..SlopeField::default()
        }
        .generate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("slopes.resolution"), "{e}");
    }
}
