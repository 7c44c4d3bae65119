//! A* over the traversability grid (8-connected, octile heuristic scaled by the cheapest cell)
//! and the shortcut pass that straightens its staircase where that costs no more.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::grid::TraversabilityGrid;
use super::path::GlobalPath;
use crate::error::{Error, Result};

/// The eight moves `(dr, dc)`, orthogonal first.
const MOVES: [(isize, isize); 8] = [
    (0, 1),
    (1, 0),
    (0, -1),
    (-1, 0),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
];

/// An open-list entry: ordered so that the heap's top has the lowest `f`, then the highest `g`
/// (deepest first, fewer expansions on ties), then the lowest cell index (deterministic).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Open {
    f: f64,
    g: f64,
    cell: usize,
}

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .f
            .total_cmp(&self.f)
            .then(self.g.total_cmp(&other.g))
            .then(other.cell.cmp(&self.cell))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl TraversabilityGrid {
    /// The cheapest 8-connected path of cell centres from the cell holding `start` to the cell
    /// holding `goal` (world `(x, y)`), with its cost in [`GlobalPath::cost`].
    ///
    /// A move between neighbouring cells costs its length (one or √2 cells) times the mean
    /// cost of the two cells; a diagonal move needs both cells beside it traversable (no
    /// cutting past an obstacle's corner). The heuristic is the octile distance times
    /// [`min_cost`](Self::min_cost), never more than the true cost, so the path is optimal.
    ///
    /// Errors: [`Error::OffMap`] or [`Error::Untraversable`] naming `start` or `goal`, and
    /// [`Error::Unreachable`] when no path over traversable cells joins them.
    pub fn astar(&self, start: [f32; 2], goal: [f32; 2]) -> Result<GlobalPath> {
        let (cells, cost) = self.search(start, goal)?;
        Ok(self.path(&cells, cost))
    }

    /// [`astar`](Self::astar), then shortcuts: each waypoint is joined straight to the farthest
    /// later one whose segment touches only traversable cells and costs no more than the
    /// stretch of path it replaces. The cost is that of the segments kept.
    pub fn plan(&self, start: [f32; 2], goal: [f32; 2]) -> Result<GlobalPath> {
        let (cells, _) = self.search(start, goal)?;
        let (kept, cost) = self.shortcut(&cells);
        Ok(self.path(&kept, cost))
    }

    fn path(&self, cells: &[(usize, usize)], cost: f64) -> GlobalPath {
        let waypoints = cells.iter().map(|&(r, c)| self.centre(r, c)).collect();
        GlobalPath::new(waypoints, self.footprint_radius(), Some(cost))
    }

    /// Cost of the move between neighbouring cells `a` and `b` (flat indices).
    fn step(&self, a: usize, b: usize, diagonal: bool) -> f64 {
        let length = if diagonal {
            std::f64::consts::SQRT_2
        } else {
            1.0
        };
        let (ca, cb) = (self.costs()[a] as f64, self.costs()[b] as f64);
        self.resolution() as f64 * length * (ca + cb) / 2.0
    }

    /// The cells of the cheapest path and its cost.
    fn search(&self, start: [f32; 2], goal: [f32; 2]) -> Result<(Vec<(usize, usize)>, f64)> {
        let s = self.endpoint("start", start)?;
        let t = self.endpoint("goal", goal)?;
        let (rows, cols) = (self.rows(), self.cols());
        let index = |(r, c): (usize, usize)| r * cols + c;
        let scale = self.resolution() as f64 * self.min_cost() as f64;
        let heuristic = |i: usize| {
            let (dr, dc) = ((i / cols).abs_diff(t.0), (i % cols).abs_diff(t.1));
            let (lo, hi) = (dr.min(dc) as f64, dr.max(dc) as f64);
            scale * (hi - lo + std::f64::consts::SQRT_2 * lo)
        };
        let (s, t) = (index(s), index(t));
        let mut g = vec![f64::INFINITY; rows * cols];
        let mut parent = vec![usize::MAX; rows * cols];
        let mut closed = vec![false; rows * cols];
        let mut open = BinaryHeap::new();
        g[s] = 0.0;
        open.push(Open {
            f: heuristic(s),
            g: 0.0,
            cell: s,
        });
        let traversable =
            |r: isize, c: isize| r >= 0 && c >= 0 && self.cost(r as usize, c as usize).is_finite();
        while let Some(Open { cell, .. }) = open.pop() {
            if closed[cell] {
                continue;
            }
            if cell == t {
                let mut cells = vec![(t / cols, t % cols)];
                let mut at = t;
                while at != s {
                    at = parent[at];
                    cells.push((at / cols, at % cols));
                }
                cells.reverse();
                return Ok((cells, g[t]));
            }
            closed[cell] = true;
            let (r, c) = ((cell / cols) as isize, (cell % cols) as isize);
            for &(dr, dc) in &MOVES {
                let (nr, nc) = (r + dr, c + dc);
                let diagonal = dr != 0 && dc != 0;
                if !traversable(nr, nc)
                    || (diagonal && !(traversable(r + dr, c) && traversable(r, c + dc)))
                {
                    continue;
                }
                let next = nr as usize * cols + nc as usize;
                let cost = g[cell] + self.step(cell, next, diagonal);
                if !closed[next] && cost < g[next] {
                    g[next] = cost;
                    parent[next] = cell;
                    open.push(Open {
                        f: cost + heuristic(next),
                        g: cost,
                        cell: next,
                    });
                }
            }
        }
        Err(Error::Unreachable { start, goal })
    }

    /// The shortcut pass over a path of neighbouring cells: the cells kept and the cost of the
    /// segments between them.
    fn shortcut(&self, cells: &[(usize, usize)]) -> (Vec<(usize, usize)>, f64) {
        // Cost of the path up to each cell, by the same integral as the segments.
        let mut along = vec![0.0f64; cells.len()];
        for i in 1..cells.len() {
            let step = self
                .segment_cost(cells[i - 1], cells[i])
                .unwrap_or(f64::INFINITY);
            along[i] = along[i - 1] + step;
        }
        let mut kept = vec![cells[0]];
        let (mut anchor, mut total) = (0, 0.0);
        while anchor + 1 < cells.len() {
            let mut best = (anchor + 1, along[anchor + 1] - along[anchor]);
            for j in anchor + 2..cells.len() {
                let stretch = along[j] - along[anchor];
                match self.segment_cost(cells[anchor], cells[j]) {
                    // A relative 1e-12 lets a straight run of equal cells replace itself
                    // despite rounding in the two sums.
                    Some(c) if c <= stretch * (1.0 + 1e-12) => best = (j, c),
                    _ => break,
                }
            }
            kept.push(cells[best.0]);
            total += best.1;
            anchor = best.0;
        }
        (kept, total)
    }
}
