//! Seeded procedural rock testbeds like the VertiFormer paper's (4 m × 2.5 m, rocks up to 0.6 m,
//! planks, flat patches): [`RockTestbed`] configures one, [`RockTestbed::generate`] builds its
//! [`ElevationMap`]. The same configuration (seed included) always gives the same map.

use std::f32::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::world::terrain::map::{ElevationMap, Fill};

/// Most cells a testbed may have (a guard against a mistyped size or resolution).
const MAX_CELLS: usize = 1 << 24;
/// Placement attempts per rock or plank before it is left out.
const TRIES: usize = 32;

/// A rock and plank testbed centred on the world origin: x in `[−length/2, length/2]` (the
/// driving direction, start on the left, goal on the right), y in `[−width/2, width/2]`, flat
/// ground at height 0.
///
/// Rocks are boulders: superquadric domes (exponent 2 to 3.5, from round to boxy) of random
/// footprint (aspect ratio up to 2), orientation and height, sunk into the ground by up to 40% of their vertical axis so
/// that their sides rise steeply. Planks are rectangles of `plank_thickness` lying on the ground at
/// one end and raised at the other. Both keep out of the `clear_margin` at each x end (start and
/// goal areas) and of `flat_patches` round flat areas inside. Where shapes overlap the higher
/// wins; heights stay in `[0, max_height]`.
#[derive(Debug, Clone, PartialEq)]
pub struct RockTestbed {
    /// Extent along x in metres (default 4).
    pub length: f32,
    /// Extent along y in metres (default 2.5).
    pub width: f32,
    /// Metres per cell (default 0.02).
    pub resolution: f32,
    /// Number of rocks (default 40).
    pub rocks: usize,
    /// Range of a rock's top height in metres (default 0.05 to 0.6), drawn as
    /// `lo + (hi − lo)·u²` so that low rocks are common and tall boulders few.
    pub rock_height: [f32; 2],
    /// Range of a rock's footprint semi-axes in metres (default 0.08 to 0.35).
    pub rock_radius: [f32; 2],
    /// Number of planks (default 3).
    pub planks: usize,
    /// Range of plank lengths in metres (default 0.6 to 1.0).
    pub plank_length: [f32; 2],
    /// Range of plank widths in metres (default 0.2 to 0.3).
    pub plank_width: [f32; 2],
    /// Range of the height of a plank's raised end above the ground, in metres (default 0.1 to
    /// 0.3).
    pub plank_rise: [f32; 2],
    /// Plank thickness in metres (default 0.04).
    pub plank_thickness: f32,
    /// Number of round flat patches among the rocks (default 2).
    pub flat_patches: usize,
    /// Radius of a flat patch in metres (default 0.3).
    pub flat_patch_radius: f32,
    /// Flat strip at each x end, in metres (default 0.5): start and goal areas.
    pub clear_margin: f32,
    /// Highest height of the map in metres (default 0.6).
    pub max_height: f32,
    /// Seed of every random draw (default 0).
    pub seed: u64,
}

impl Default for RockTestbed {
    fn default() -> Self {
        RockTestbed {
            length: 4.0,
            width: 2.5,
            resolution: 0.02,
            rocks: 40,
            rock_height: [0.05, 0.6],
            rock_radius: [0.08, 0.35],
            planks: 3,
            plank_length: [0.6, 1.0],
            plank_width: [0.2, 0.3],
            plank_rise: [0.1, 0.3],
            plank_thickness: 0.04,
            flat_patches: 2,
            flat_patch_radius: 0.3,
            clear_margin: 0.5,
            max_height: 0.6,
            seed: 0,
        }
    }
}

impl RockTestbed {
    /// The default testbed with another seed.
    pub fn with_seed(seed: u64) -> Self {
        RockTestbed {
            seed,
            ..RockTestbed::default()
        }
    }

    /// The same testbed with every height (rocks, planks' rise, the map's top) scaled so that
    /// the tallest rock may reach `top` metres: the default's 0.6 m boulders are for a robot
    /// that climbs them; the simulated crawler climbs about 0.07 m.
    pub fn with_top(self, top: f32) -> Self {
        let f = top / self.rock_height[1];
        RockTestbed {
            rock_height: self.rock_height.map(|h| h * f),
            plank_rise: self.plank_rise.map(|h| h * f),
            max_height: self.max_height * f,
            ..self
        }
    }

    /// Start and goal `[x, y, z]`: the middle of the left and right flat strips, on the ground.
    pub fn start_goal(&self) -> ([f32; 3], [f32; 3]) {
        let x = self.length / 2.0 - self.clear_margin / 2.0;
        ([-x, 0.0, 0.0], [x, 0.0, 0.0])
    }

    /// Builds the map (fill policy [`Fill::Min`]: off the testbed reads as flat ground). Errors
    /// name the field at fault: non-positive sizes, empty or inverted ranges, a margin that
    /// leaves no room, a grid over 16 M cells.
    pub fn generate(&self) -> Result<ElevationMap> {
        self.validate()?;
        let res = self.resolution;
        let cols = (self.length / res).round() as usize + 1;
        let rows = (self.width / res).round() as usize + 1;
        let mut grid = Grid {
            origin: [-self.length / 2.0, -self.width / 2.0],
            res,
            rows,
            cols,
            heights: vec![0.0; rows * cols],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let x_free = self.length / 2.0 - self.clear_margin;
        let (hx, hy) = (self.length / 2.0, self.width / 2.0);

        let pr = self.flat_patch_radius;
        let patches: Vec<[f32; 2]> = (0..self.flat_patches)
            .map(|_| {
                [
                    rng.random_range(-x_free..=x_free),
                    rng.random_range(-hy..=hy),
                ]
            })
            .collect();
        // A shape of bounding radius `r` at `c` must keep out of the end strips and the patches.
        let fits = |c: [f32; 2], r: f32| {
            c[0].abs() + r <= x_free
                && patches
                    .iter()
                    .all(|p| (c[0] - p[0]).hypot(c[1] - p[1]) >= r + pr)
        };
        let place = |rng: &mut ChaCha8Rng, r: f32| {
            (0..TRIES)
                .map(|_| [rng.random_range(-hx..=hx), rng.random_range(-hy..=hy)])
                .find(|&c| fits(c, r))
        };

        for _ in 0..self.rocks {
            let rock = Rock::draw(&mut rng, self);
            // The boxiest footprint reaches 2^(-1/3.5)·hypot(a, b) < hypot(a, b) at its corners.
            let r = rock.a.hypot(rock.b);
            if let Some(c) = place(&mut rng, r) {
                grid.stamp(c, r, rock.yaw, |u, v| rock.height(u, v));
            }
        }
        for _ in 0..self.planks {
            let plank = Plank::draw(&mut rng, self);
            let r = plank.length.hypot(plank.width) / 2.0;
            if let Some(c) = place(&mut rng, r) {
                grid.stamp(c, r, plank.yaw, |u, v| plank.height(u, v));
            }
        }
        for h in &mut grid.heights {
            *h = h.clamp(0.0, self.max_height);
        }
        ElevationMap::new(res, grid.origin, rows, cols, grid.heights, Fill::Min)
    }

    fn validate(&self) -> Result<()> {
        let positive = [
            ("length", self.length),
            ("width", self.width),
            ("resolution", self.resolution),
            ("plank_thickness", self.plank_thickness),
            ("max_height", self.max_height),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::input(name, format!("{v} is not positive")));
            }
        }
        let ranges = [
            ("rock_height", self.rock_height),
            ("rock_radius", self.rock_radius),
            ("plank_length", self.plank_length),
            ("plank_width", self.plank_width),
            ("plank_rise", self.plank_rise),
        ];
        for (name, [lo, hi]) in ranges {
            if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi) {
                return Err(Error::input(
                    name,
                    format!("[{lo}, {hi}] is not a range 0 < lo <= hi"),
                ));
            }
        }
        if !(self.flat_patch_radius.is_finite() && self.flat_patch_radius >= 0.0) {
            return Err(Error::input(
                "flat_patch_radius",
                format!("{} is negative", self.flat_patch_radius),
            ));
        }
        if !(self.clear_margin >= 0.0 && 2.0 * self.clear_margin < self.length) {
            return Err(Error::input(
                "clear_margin",
                format!(
                    "{} m at each end leaves no room on a {} m testbed",
                    self.clear_margin, self.length
                ),
            ));
        }
        let cells = (self.length / self.resolution + 1.0) * (self.width / self.resolution + 1.0);
        if cells > MAX_CELLS as f32 {
            return Err(Error::input(
                "resolution",
                format!(
                    "{} m/cell over {}×{} m is {cells:.0} cells, more than {MAX_CELLS}",
                    self.resolution, self.length, self.width
                ),
            ));
        }
        Ok(())
    }
}

/// The heights being built.
struct Grid {
    origin: [f32; 2],
    res: f32,
    rows: usize,
    cols: usize,
    heights: Vec<f32>,
}

impl Grid {
    /// Raises every cell within `radius` of `centre` to `shape(u, v)`, where `(u, v)` are the
    /// cell's coordinates in the shape's frame (rotated by `yaw`); `shape` returns `None` outside.
    fn stamp(
        &mut self,
        centre: [f32; 2],
        radius: f32,
        yaw: f32,
        shape: impl Fn(f32, f32) -> Option<f32>,
    ) {
        let (sin, cos) = yaw.sin_cos();
        let index = |v: f32, o: f32, n: usize| ((v - o) / self.res).clamp(0.0, (n - 1) as f32);
        let c0 = index(centre[0] - radius, self.origin[0], self.cols).floor() as usize;
        let c1 = index(centre[0] + radius, self.origin[0], self.cols).ceil() as usize;
        let r0 = index(centre[1] - radius, self.origin[1], self.rows).floor() as usize;
        let r1 = index(centre[1] + radius, self.origin[1], self.rows).ceil() as usize;
        for r in r0..=r1 {
            let dy = self.origin[1] + r as f32 * self.res - centre[1];
            for c in c0..=c1 {
                let dx = self.origin[0] + c as f32 * self.res - centre[0];
                let (u, v) = (cos * dx + sin * dy, -sin * dx + cos * dy);
                if let Some(z) = shape(u, v) {
                    let h = &mut self.heights[r * self.cols + c];
                    *h = h.max(z);
                }
            }
        }
    }
}

/// A sunk superquadric dome.
struct Rock {
    /// Footprint semi-axes (at the dome's widest, below ground when sunk).
    a: f32,
    b: f32,
    yaw: f32,
    /// Top height above the ground.
    top: f32,
    /// Vertical semi-axis (`top` plus the sunk part).
    c: f32,
    /// Superquadric exponent of the footprint (2: ellipse, larger: boxier).
    e: f32,
}

impl Rock {
    fn draw(rng: &mut ChaCha8Rng, t: &RockTestbed) -> Rock {
        let [rlo, rhi] = t.rock_radius;
        let [hlo, hhi] = t.rock_height;
        let u: f32 = rng.random();
        let top = hlo + (hhi - hlo) * u * u;
        let sink: f32 = rng.random_range(0.0..=0.4);
        let a = rng.random_range(rlo..=rhi);
        // Boulders, not slabs: the short semi-axis is at least half the long one.
        let b = (a * rng.random_range(0.5..=1.0)).max(rlo);
        Rock {
            a,
            b,
            yaw: rng.random_range(0.0..PI),
            top,
            c: top / (1.0 - sink),
            e: rng.random_range(2.0..=3.5),
        }
    }

    fn height(&self, u: f32, v: f32) -> Option<f32> {
        let d =
            ((u / self.a).abs().powf(self.e) + (v / self.b).abs().powf(self.e)).powf(1.0 / self.e);
        (d < 1.0).then(|| self.c * (1.0 - d * d).sqrt() - (self.c - self.top))
    }
}

/// A tilted plank: on the ground at `u = −length/2`, raised by `rise` at `u = +length/2`.
struct Plank {
    length: f32,
    width: f32,
    yaw: f32,
    rise: f32,
    thickness: f32,
}

impl Plank {
    fn draw(rng: &mut ChaCha8Rng, t: &RockTestbed) -> Plank {
        let range = |rng: &mut ChaCha8Rng, [lo, hi]: [f32; 2]| rng.random_range(lo..=hi);
        Plank {
            length: range(rng, t.plank_length),
            width: range(rng, t.plank_width),
            yaw: rng.random_range(-PI..PI),
            rise: range(rng, t.plank_rise),
            thickness: t.plank_thickness,
        }
    }

    fn height(&self, u: f32, v: f32) -> Option<f32> {
        (u.abs() <= self.length / 2.0 && v.abs() <= self.width / 2.0)
            .then(|| self.thickness + self.rise * (u / self.length + 0.5))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rock_profile_is_a_dome_with_its_top_at_the_centre() {
        let rock = Rock {
            a: 0.2,
            b: 0.1,
            yaw: 0.0,
            top: 0.3,
            c: 0.4,
            e: 2.0,
        };
        assert!((rock.height(0.0, 0.0).unwrap() - 0.3).abs() < 1e-6);
        assert!(rock.height(0.1, 0.0).unwrap() < 0.3);
        assert_eq!(rock.height(0.0, 0.11), None);
        // Sunk by 0.1 of 0.4: the ground is met at d = sqrt(1 - 0.25²).
        let d0 = (1.0f32 - 0.25 * 0.25).sqrt();
        assert!(rock.height(0.2 * d0, 0.0).unwrap().abs() < 1e-5);
    }

    #[test]
    fn plank_rises_linearly_from_the_ground() {
        let p = Plank {
            length: 1.0,
            width: 0.2,
            yaw: 0.0,
            rise: 0.2,
            thickness: 0.04,
        };
        assert!((p.height(-0.5, 0.0).unwrap() - 0.04).abs() < 1e-6);
        assert!((p.height(0.0, 0.05).unwrap() - 0.14).abs() < 1e-6);
        assert!((p.height(0.5, 0.0).unwrap() - 0.24).abs() < 1e-6);
        assert_eq!(p.height(0.0, 0.2), None);
    }
}
