//! The traversability cost grid: per-cell costs on the elevation map's cells, world ↔ cell
//! conversion, and the exact cost of a straight segment between two cell centres.

use std::cmp::Ordering;

use crate::error::{Error, Result};
use crate::world::terrain::ElevationMap;

/// Cost per metre of every cell of an elevation map (≥ 1, `f32::INFINITY` where untraversable),
/// built by [`Traversability::grid`](super::Traversability::grid). Cells are the map's: `(r, c)`
/// is centred at `(origin[0] + c·resolution, origin[1] + r·resolution)` and owns the square of
/// one resolution around it.
#[derive(Debug, Clone, PartialEq)]
pub struct TraversabilityGrid {
    resolution: f32,
    origin: [f32; 2],
    rows: usize,
    cols: usize,
    costs: Vec<f32>,
    min_cost: f32,
    footprint_radius: f32,
}

impl TraversabilityGrid {
    /// The grid over `map`'s cells; `costs` are valid (≥ 1 or ∞), `footprint_radius` > 0.
    pub(super) fn new(
        map: &ElevationMap,
        costs: Vec<f32>,
        footprint_radius: f32,
    ) -> TraversabilityGrid {
        let min_cost = costs
            .iter()
            .copied()
            .filter(|c| c.is_finite())
            .fold(f32::INFINITY, f32::min);
        TraversabilityGrid {
            resolution: map.resolution(),
            origin: map.origin(),
            rows: map.rows(),
            cols: map.cols(),
            costs,
            min_cost: if min_cost.is_finite() { min_cost } else { 1.0 },
            footprint_radius,
        }
    }

    /// Metres per cell.
    pub fn resolution(&self) -> f32 {
        self.resolution
    }

    /// Number of rows (along y).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns (along x).
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Row-major cost per metre, `f32::INFINITY` where untraversable.
    pub fn costs(&self) -> &[f32] {
        &self.costs
    }

    /// Cost per metre of cell `(r, c)`; ∞ for cells off the grid.
    pub fn cost(&self, r: usize, c: usize) -> f32 {
        if r < self.rows && c < self.cols {
            self.costs[r * self.cols + c]
        } else {
            f32::INFINITY
        }
    }

    /// The lowest finite cost (1 when no cell is traversable): the factor that keeps the
    /// distance heuristic admissible.
    pub fn min_cost(&self) -> f32 {
        self.min_cost
    }

    /// The robot's footprint half-side (m) the grid was built for, at least one cell; paths
    /// found on it use it as the baseline of their terrain attitude.
    pub fn footprint_radius(&self) -> f32 {
        self.footprint_radius
    }

    /// The cell `(r, c)` whose square holds world `(x, y)`, if any.
    pub fn cell_of(&self, x: f32, y: f32) -> Option<(usize, usize)> {
        let c = ((x - self.origin[0]) / self.resolution).round();
        let r = ((y - self.origin[1]) / self.resolution).round();
        let inside = |v: f32, n: usize| v >= 0.0 && v < n as f32;
        (inside(c, self.cols) && inside(r, self.rows)).then_some((r as usize, c as usize))
    }

    /// World `(x, y)` of the centre of cell `(r, c)`.
    pub fn centre(&self, r: usize, c: usize) -> [f32; 2] {
        [
            self.origin[0] + c as f32 * self.resolution,
            self.origin[1] + r as f32 * self.resolution,
        ]
    }

    /// The traversable cell holding `p`, or an error naming `what` (`start` or `goal`):
    /// [`Error::OffMap`] (the grid's extent, cell edges included) or [`Error::Untraversable`].
    pub fn endpoint(&self, what: &str, p: [f32; 2]) -> Result<(usize, usize)> {
        let [x, y] = p;
        let h = self.resolution / 2.0;
        let (x0, y0) = (self.origin[0] - h, self.origin[1] - h);
        let [x1, y1] = self.centre(self.rows - 1, self.cols - 1).map(|v| v + h);
        let (row, col) = self.cell_of(x, y).ok_or_else(|| Error::OffMap {
            what: what.into(),
            x,
            y,
            bounds: [x0, y0, x1, y1],
        })?;
        if !self.cost(row, col).is_finite() {
            return Err(Error::Untraversable {
                what: what.into(),
                x,
                y,
                row,
                col,
            });
        }
        Ok((row, col))
    }

    /// Cost of the straight segment between the centres of cells `a` and `b`: each cell's cost
    /// times the length of the segment inside it, `None` if it touches an untraversable cell
    /// (where it passes exactly through a corner, both cells beside the corner count). Exact
    /// cell traversal in integers: the centres sit on integer cell coordinates, so every
    /// boundary crossing is a rational `t` along the segment.
    pub(super) fn segment_cost(&self, a: (usize, usize), b: (usize, usize)) -> Option<f64> {
        let cost = |r: isize, c: isize| {
            let v = self.cost(r as usize, c as usize);
            v.is_finite().then_some(v as f64)
        };
        let (dr, dc) = (b.0 as isize - a.0 as isize, b.1 as isize - a.1 as isize);
        let (ar, ac) = (dr.unsigned_abs(), dc.unsigned_abs());
        let (sr, sc) = (dr.signum(), dc.signum());
        let (mut r, mut c) = (a.0 as isize, a.1 as isize);
        let (mut ir, mut ic) = (0usize, 0usize);
        let (mut t_prev, mut total) = (0.0f64, 0.0f64);
        let mut here = cost(r, c)?;
        while ir < ar || ic < ac {
            // The next column boundary lies at t = (2ic + 1) / 2ac, the next row boundary at
            // (2ir + 1) / 2ar: compare them cross-multiplied.
            let order = if ic == ac {
                Ordering::Greater
            } else if ir == ar {
                Ordering::Less
            } else {
                ((2 * ic + 1) * ar).cmp(&((2 * ir + 1) * ac))
            };
            let t = match order {
                Ordering::Greater => (2 * ir + 1) as f64 / (2 * ar) as f64,
                _ => (2 * ic + 1) as f64 / (2 * ac) as f64,
            };
            total += here * (t - t_prev);
            t_prev = t;
            match order {
                Ordering::Less => {
                    c += sc;
                    ic += 1;
                }
                Ordering::Greater => {
                    r += sr;
                    ir += 1;
                }
                Ordering::Equal => {
                    cost(r, c + sc)?;
                    cost(r + sr, c)?;
                    c += sc;
                    r += sr;
                    ic += 1;
                    ir += 1;
                }
            }
            here = cost(r, c)?;
        }
        total += here * (1.0 - t_prev);
        let length = (dr as f64).hypot(dc as f64) * self.resolution as f64;
        Some(total * length)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::global::Traversability;

    fn grid(rows: usize, cols: usize) -> TraversabilityGrid {
        let map = ElevationMap::flat(0.5, [1.0, 2.0], rows, cols, 0.0).unwrap();
        Traversability::default().grid(&map).unwrap()
    }

    #[test]
    fn cells_and_centres_agree() {
        let g = grid(4, 6);
        assert_eq!(g.cell_of(1.0, 2.0), Some((0, 0)));
        assert_eq!(g.cell_of(3.6, 3.1), Some((2, 5)));
        assert_eq!(g.cell_of(0.74, 2.0), None);
        assert_eq!(g.cell_of(1.0, 3.76), None);
        assert_eq!(g.centre(2, 5), [3.5, 3.0]);
    }

    #[test]
    fn segments_cost_their_length_per_cell() {
        let mut g = grid(6, 6);
        // Flat: cost = length (exact up to f64 rounding).
        let c = g.segment_cost((0, 0), (3, 5)).unwrap();
        assert!((c - 0.5 * 34f64.sqrt()).abs() < 1e-12, "{c}");
        // An orthogonal step of one cell pays half of each cell.
        g.costs[1] = 3.0;
        let c = g.segment_cost((0, 0), (0, 1)).unwrap();
        assert!((c - 0.5 * 2.0).abs() < 1e-12, "{c}");
        // A diagonal through a corner: both side cells must be traversable.
        g.costs[1] = f32::INFINITY;
        assert_eq!(g.segment_cost((0, 0), (1, 1)), None);
        assert_eq!(g.segment_cost((0, 0), (2, 2)), None);
        // (0,0)→(1,4) runs through (0,1) too; (1,0)→(1,4) does not.
        assert_eq!(g.segment_cost((0, 0), (1, 4)), None);
        assert!(g.segment_cost((1, 0), (1, 4)).is_some());
    }
}
