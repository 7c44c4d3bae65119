//! The elevation grid every planner piece reads: resolution, origin, row-major heights with NaN
//! for unknown cells, a fill policy for unknown and off-map samples, and bilinear lookup.

use crate::error::{Error, Result};

/// What an unknown (NaN) cell or a sample off the map reads as.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Fill {
    /// The lowest known height of the map.
    Min,
    /// The highest known height of the map (unknown terrain treated as an obstacle).
    Max,
    /// A fixed height in metres.
    Value(f32),
    /// The height of the robot asking (its patch reads flat where nothing is known).
    #[default]
    RobotHeight,
}

impl std::str::FromStr for Fill {
    type Err = Error;
    fn from_str(s: &str) -> Result<Fill> {
        match s {
            "min" => Ok(Fill::Min),
            "max" => Ok(Fill::Max),
            "robot" => Ok(Fill::RobotHeight),
            v => v
                .parse::<f32>()
                .ok()
                .filter(|v| v.is_finite())
                .map(Fill::Value)
                .ok_or_else(|| {
                    Error::input("fill", format!("`{s}` is not min, max, robot or a height"))
                }),
        }
    }
}

/// The farthest a map reaches from the world origin (m): 100 km, where f32 still resolves a
/// centimetre; farther, poses and patches lose the precision a planner needs.
pub const MAX_COORDINATE: f32 = 1e5;
/// The largest |height| a map holds (m): 10 km, above any terrain a wheeled robot drives.
pub const MAX_HEIGHT: f32 = 1e4;
/// The coarsest cell (m): 1 km.
pub const MAX_RESOLUTION: f32 = 1e3;
/// The finest cell (m): 0.1 mm, a thousandth of the robot's wheel; finer, a map of at most
/// 16384 cells a side is smaller than the robot and its picture's scale overflows.
pub const MIN_RESOLUTION: f32 = 1e-4;

/// A regular elevation grid in the world frame (x forward/east, y left/north, z up; metres).
///
/// Cell `(r, c)` (row `r`, column `c`) holds `heights[r * cols + c]` and its centre lies at
/// `(origin[0] + c * resolution, origin[1] + r * resolution)`: columns run along +x, rows
/// along +y.
#[derive(Debug, Clone, PartialEq)]
pub struct ElevationMap {
    resolution: f32,
    origin: [f32; 2],
    rows: usize,
    cols: usize,
    heights: Vec<f32>,
    fill: Fill,
    min: f32,
    max: f32,
    unknown: bool,
}

impl ElevationMap {
    /// A map from row-major heights; NaN marks an unknown cell. Errors name the field at fault:
    /// a resolution that is not positive, fewer than 2×2 cells, a length that disagrees with
    /// `rows × cols`, an infinite height or no known height at all.
    pub fn new(
        resolution: f32,
        origin: [f32; 2],
        rows: usize,
        cols: usize,
        heights: Vec<f32>,
        fill: Fill,
    ) -> Result<ElevationMap> {
        if !(resolution.is_finite() && resolution > 0.0) {
            return Err(Error::input(
                "resolution",
                format!("{resolution} m/cell is not positive"),
            ));
        }
        if !(MIN_RESOLUTION..=MAX_RESOLUTION).contains(&resolution) {
            return Err(Error::input(
                "resolution",
                format!("{resolution} m/cell is not between {MIN_RESOLUTION} and {MAX_RESOLUTION}"),
            ));
        }
        if !origin
            .iter()
            .all(|v| v.is_finite() && v.abs() <= MAX_COORDINATE)
        {
            return Err(Error::input(
                "origin",
                format!("{origin:?} is not within ±{MAX_COORDINATE} m"),
            ));
        }
        if rows < 2 || cols < 2 {
            return Err(Error::input(
                "heights",
                format!("{rows}×{cols} cells: a map needs at least 2×2"),
            ));
        }
        if heights.len() != rows * cols {
            return Err(Error::input(
                "heights",
                format!("holds {} values, expected {rows}×{cols}", heights.len()),
            ));
        }
        if let Some(i) = heights.iter().position(|h| h.is_infinite()) {
            return Err(Error::NonFinite {
                name: "heights".into(),
                index: vec![i / cols, i % cols],
                value: heights[i],
            });
        }
        if let Some(i) = heights.iter().position(|h| h.abs() > MAX_HEIGHT) {
            return Err(Error::input(
                "heights",
                format!(
                    "cell ({}, {}) is {} m high: more than the ±{MAX_HEIGHT} m a map holds",
                    i / cols,
                    i % cols,
                    heights[i]
                ),
            ));
        }
        let far = [
            origin[0] + resolution * (cols - 1) as f32,
            origin[1] + resolution * (rows - 1) as f32,
        ];
        if !far.iter().all(|v| v.abs() <= MAX_COORDINATE) {
            return Err(Error::input(
                "resolution",
                format!(
                    "{rows}×{cols} cells of {resolution} m from {origin:?} reach {far:?}: beyond \
                     ±{MAX_COORDINATE} m"
                ),
            ));
        }
        if let Fill::Value(v) = fill
            && !(v.is_finite() && v.abs() <= MAX_HEIGHT)
        {
            return Err(Error::input("fill", format!("height {v} is not finite")));
        }
        let known = heights.iter().copied().filter(|h| !h.is_nan());
        let (min, max) = known.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), h| {
            (lo.min(h), hi.max(h))
        });
        if min > max {
            return Err(Error::input("heights", "every cell is unknown (NaN)"));
        }
        let unknown = heights.iter().any(|h| h.is_nan());
        Ok(ElevationMap {
            resolution,
            origin,
            rows,
            cols,
            heights,
            fill,
            min,
            max,
            unknown,
        })
    }

    /// A flat map of `rows × cols` cells at height `z`.
    pub fn flat(
        resolution: f32,
        origin: [f32; 2],
        rows: usize,
        cols: usize,
        z: f32,
    ) -> Result<Self> {
        ElevationMap::new(
            resolution,
            origin,
            rows,
            cols,
            vec![z; rows * cols],
            Fill::default(),
        )
    }

    /// Metres per cell.
    pub fn resolution(&self) -> f32 {
        self.resolution
    }

    /// World `(x, y)` of the centre of cell `(0, 0)`.
    pub fn origin(&self) -> [f32; 2] {
        self.origin
    }

    /// Number of rows (along y).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns (along x).
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Row-major heights, NaN where unknown.
    pub fn heights(&self) -> &[f32] {
        &self.heights
    }

    /// The fill policy.
    pub fn fill(&self) -> Fill {
        self.fill
    }

    /// The same map with another fill policy.
    pub fn with_fill(mut self, fill: Fill) -> Self {
        self.fill = fill;
        self
    }

    /// Lowest and highest known height.
    pub fn height_range(&self) -> (f32, f32) {
        (self.min, self.max)
    }

    /// World `[x_min, y_min, x_max, y_max]` spanned by the cell centres.
    pub fn bounds(&self) -> [f32; 4] {
        let [ox, oy] = self.origin;
        let r = self.resolution;
        [
            ox,
            oy,
            ox + (self.cols - 1) as f32 * r,
            oy + (self.rows - 1) as f32 * r,
        ]
    }

    /// Whether `(x, y)` lies within the cell centres (where bilinear lookup needs no fill).
    pub fn contains(&self, x: f32, y: f32) -> bool {
        let [x0, y0, x1, y1] = self.bounds();
        (x0..=x1).contains(&x) && (y0..=y1).contains(&y)
    }

    /// [`Error::OffMap`] naming `what` (the argument or field holding the point) unless
    /// [`contains`](Self::contains) holds for `(x, y)` (a NaN coordinate is off the map).
    pub fn check_contains(&self, what: &str, x: f32, y: f32) -> Result<()> {
        if self.contains(x, y) {
            return Ok(());
        }
        Err(Error::OffMap {
            what: what.into(),
            x,
            y,
            bounds: self.bounds(),
        })
    }

    /// The height an unknown or off-map sample takes for a robot at height `robot_z`.
    pub fn fill_value(&self, robot_z: f32) -> f32 {
        match self.fill {
            Fill::Min => self.min,
            Fill::Max => self.max,
            Fill::Value(v) => v,
            Fill::RobotHeight => robot_z,
        }
    }

    /// Height of cell `(r, c)` with unknown and out-of-range cells filled.
    #[inline]
    pub fn cell(&self, r: isize, c: isize, fill: f32) -> f32 {
        if r < 0 || c < 0 || r as usize >= self.rows || c as usize >= self.cols {
            return fill;
        }
        let h = self.heights[r as usize * self.cols + c as usize];
        if h.is_nan() { fill } else { h }
    }

    /// Whether some cell is unknown (NaN).
    pub fn has_unknown(&self) -> bool {
        self.unknown
    }

    /// Grid coordinates `(column, row)` of world `(x, y)`, as [`ElevationMap::height_at`]
    /// computes them.
    #[inline]
    pub fn grid_coords(&self, x: f32, y: f32) -> (f32, f32) {
        (
            (x - self.origin[0]) / self.resolution,
            (y - self.origin[1]) / self.resolution,
        )
    }

    /// Bilinear height at grid coordinates `(fx, fy)` known to lie in `[0, cols − 1) ×
    /// [0, rows − 1)` on a map without unknown cells: the arithmetic of
    /// [`ElevationMap::height_at`] without its checks (same result, bit for bit).
    #[inline]
    pub fn interior_height(&self, fx: f32, fy: f32) -> f32 {
        // Truncation is the floor for these non-negative coordinates, and exact (they are far
        // below 2²⁴), so `fx − c0` is what `height_at` computes; `floor` itself is a libm call
        // on baseline x86-64.
        let (c0, r0) = (fx as usize, fy as usize);
        let (tx, ty) = (fx - c0 as f32, fy - r0 as f32);
        let i = r0 * self.cols + c0;
        let (h00, h01) = (self.heights[i], self.heights[i + 1]);
        let (h10, h11) = (self.heights[i + self.cols], self.heights[i + self.cols + 1]);
        let bottom = h00 + (h01 - h00) * tx;
        let top = h10 + (h11 - h10) * tx;
        bottom + (top - bottom) * ty
    }

    /// Bilinear height at world `(x, y)`; corners that are unknown or off the map take
    /// `fill_value(robot_z)`.
    #[inline]
    pub fn height_at(&self, x: f32, y: f32, robot_z: f32) -> f32 {
        let fill = self.fill_value(robot_z);
        let (fx, fy) = self.grid_coords(x, y);
        // Beyond one cell off the map every corner is off it too (and far-off or NaN
        // coordinates must not reach the integer conversion below).
        let inside = |f: f32, n: usize| f > -1.0 && f < n as f32;
        if !(inside(fx, self.cols) && inside(fy, self.rows)) {
            return fill;
        }
        let (c0, r0) = (fx.floor(), fy.floor());
        let (tx, ty) = (fx - c0, fy - r0);
        let (c0, r0) = (c0 as isize, r0 as isize);
        let h00 = self.cell(r0, c0, fill);
        let h01 = self.cell(r0, c0 + 1, fill);
        let h10 = self.cell(r0 + 1, c0, fill);
        let h11 = self.cell(r0 + 1, c0 + 1, fill);
        let bottom = h00 + (h01 - h00) * tx;
        let top = h10 + (h11 - h10) * tx;
        bottom + (top - bottom) * ty
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp() -> ElevationMap {
        // h = 0.1·c + 0.01·r on a 4×5 grid at 0.5 m/cell, origin (1, -1).
        let heights = (0..4)
            .flat_map(|r| (0..5).map(move |c| 0.1 * c as f32 + 0.01 * r as f32))
            .collect();
        ElevationMap::new(0.5, [1.0, -1.0], 4, 5, heights, Fill::Value(-2.0)).unwrap()
    }

    #[test]
    fn bilinear_is_exact_on_a_plane() {
        let m = ramp();
        for &(x, y) in &[(1.0, -1.0), (1.3, -0.2), (2.99, 0.49), (1.75, 0.0)] {
            let (c, r) = ((x - 1.0) / 0.5, (y + 1.0) / 0.5);
            let want = 0.1 * c + 0.01 * r;
            assert!((m.height_at(x, y, 0.0) - want).abs() < 1e-6, "({x}, {y})");
        }
    }

    #[test]
    fn off_map_and_unknown_take_the_fill() {
        let m = ramp();
        assert_eq!(m.height_at(-5.0, 0.0, 0.3), -2.0);
        assert_eq!(
            m.with_fill(Fill::RobotHeight).height_at(-5.0, 0.0, 0.3),
            0.3
        );
        let mut h = vec![1.0; 9];
        h[4] = f32::NAN;
        let m = ElevationMap::new(1.0, [0.0, 0.0], 3, 3, h, Fill::Min).unwrap();
        assert_eq!(m.height_at(1.0, 1.0, 5.0), 1.0);
        let m = m.with_fill(Fill::Value(3.0));
        assert_eq!(m.height_at(1.0, 1.0, 5.0), 3.0);
        assert!((m.height_at(0.5, 1.0, 5.0) - 2.0).abs() < 1e-6);
    }

    #[test]
    fn bad_maps_are_errors_naming_the_field() {
        let e = ElevationMap::new(0.0, [0.0; 2], 2, 2, vec![0.0; 4], Fill::Min).unwrap_err();
        assert!(e.to_string().contains("resolution"), "{e}");
        let e = ElevationMap::new(1.0, [0.0; 2], 2, 2, vec![0.0; 3], Fill::Min).unwrap_err();
        assert!(e.to_string().contains("heights"), "{e}");
        let e = ElevationMap::new(1.0, [0.0; 2], 2, 2, vec![f32::NAN; 4], Fill::Min).unwrap_err();
        assert!(e.to_string().contains("unknown"), "{e}");
        let mut h = vec![0.0; 4];
        h[3] = f32::INFINITY;
        let e = ElevationMap::new(1.0, [0.0; 2], 2, 2, h, Fill::Min).unwrap_err();
        assert!(e.to_string().contains("[1, 1]"), "{e}");
    }
}
