//! How hard a cell is to cross: slope and step height under the robot's footprint, combined into
//! a cost (1 on flat ground, ∞ beyond the limits), with the defaults of a 1/10-scale rock crawler.

use super::grid::TraversabilityGrid;
use super::window::height_range;
use crate::error::{Error, Result};
use crate::world::terrain::ElevationMap;

/// What an unknown (NaN) cell of the elevation map costs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Unknown {
    /// The planner never enters it.
    #[default]
    Untraversable,
    /// It costs this much per metre (≥ 1, as flat ground costs 1).
    Cost(f32),
}

/// The traversability model: footprint, limits and weights.
///
/// Per cell, with `R = footprint_radius`:
/// - **slope** (rad): `atan(|∇h|)`, the height gradient by differences over `±R` (at least one
///   cell) around the cell, one-sided at the map's edge or where a sample is unknown. The body
///   spans the footprint, so it tilts with the ground at that scale, not with a rock face one
///   cell wide; rock faces count in the step term.
/// - **step** (m): highest minus lowest known height in the square of half-side `R` centred on
///   the cell (a conservative stand-in for the robot's disc of radius `R` under any heading).
///   It includes the ground's own rise across the footprint.
///
/// A cell with `slope > max_slope` or `step > max_step` is untraversable (cost ∞); otherwise it
/// costs `1 + slope_weight · slope / max_slope + step_weight · step / max_step` per metre, so
/// flat ground costs exactly 1 and a cell at both limits `1 + slope_weight + step_weight`.
///
/// The defaults fit the paper's small robot, a 1/10-scale rock crawler about 0.4 m long with
/// tyres about 0.12 m across:
/// - `footprint_radius` 0.2 m, half its length;
/// - `max_slope` 0.6 rad (≈ 34°), about where such a crawler starts to slip or tip on rock;
/// - `max_step` 0.35 m: the highest rock a crawler climbs with its body clearance and wheel
///   base (the paper's testbed has rocks up to 0.6 m, and crossing it is the point). With
///   the stricter 0.4 rad and 0.2 m of a road vehicle, no generated rock testbed (seeds 1 to 3)
///   had a path from one end to the other;
/// - `slope_weight` and `step_weight` 2: a cell at both limits costs 5 times flat ground, so a
///   path detours up to that factor to stay on easy ground;
/// - unknown cells untraversable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Traversability {
    /// Half-side of the square footprint (m), ≥ 0.
    pub footprint_radius: f32,
    /// Steepest traversable slope (rad), in (0, π/2).
    pub max_slope: f32,
    /// Highest traversable step under the footprint (m), > 0.
    pub max_step: f32,
    /// Extra cost per metre at the slope limit, ≥ 0.
    pub slope_weight: f32,
    /// Extra cost per metre at the step limit, ≥ 0.
    pub step_weight: f32,
    /// What unknown cells cost.
    pub unknown: Unknown,
}

impl Default for Traversability {
    fn default() -> Self {
        Traversability {
            footprint_radius: 0.2,
            max_slope: 0.6,
            max_step: 0.35,
            slope_weight: 2.0,
            step_weight: 2.0,
            unknown: Unknown::Untraversable,
        }
    }
}

impl Traversability {
    /// The cost grid of `map`. Errors name the configuration field out of range.
    pub fn grid(&self, map: &ElevationMap) -> Result<TraversabilityGrid> {
        self.validate()?;
        let slopes = self.slopes(map);
        let steps = self.steps(map);
        let costs = slopes
            .iter()
            .zip(&steps)
            .map(|(&slope, &step)| self.cost(slope, step))
            .collect();
        Ok(TraversabilityGrid::new(
            map,
            costs,
            self.footprint_radius.max(map.resolution()),
        ))
    }

    /// Per-cell slope (rad), row-major, NaN where the cell is unknown (see the type's docs).
    pub fn slopes(&self, map: &ElevationMap) -> Vec<f32> {
        let (rows, cols) = (map.rows(), map.cols());
        let k = self.cells(map).max(1);
        let h = map.heights();
        let mut out = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            for c in 0..cols {
                if h[r * cols + c].is_nan() {
                    out.push(f32::NAN);
                    continue;
                }
                let gx = difference(c, cols, k, |i| h[r * cols + i]);
                let gy = difference(r, rows, k, |i| h[i * cols + c]);
                out.push((gx.hypot(gy) / map.resolution()).atan());
            }
        }
        out
    }

    /// Per-cell step height (m), row-major, NaN where the cell is unknown (see the type's docs).
    pub fn steps(&self, map: &ElevationMap) -> Vec<f32> {
        height_range(map, self.cells(map))
    }

    /// The footprint's half-side in whole cells, at most the map's larger side (a window beyond
    /// that covers the whole map anyway).
    fn cells(&self, map: &ElevationMap) -> usize {
        let k = (self.footprint_radius / map.resolution()).round();
        (k as usize).min(map.rows().max(map.cols()))
    }

    fn cost(&self, slope: f32, step: f32) -> f32 {
        if slope.is_nan() || step.is_nan() {
            return match self.unknown {
                Unknown::Untraversable => f32::INFINITY,
                Unknown::Cost(c) => c,
            };
        }
        if slope > self.max_slope || step > self.max_step {
            return f32::INFINITY;
        }
        1.0 + self.slope_weight * slope / self.max_slope + self.step_weight * step / self.max_step
    }

    fn validate(&self) -> Result<()> {
        let check = |name: &str, v: f32, ok: bool, what: &str| {
            if v.is_finite() && ok {
                Ok(())
            } else {
                Err(Error::input(name, format!("{v} is not {what}")))
            }
        };
        let r = self.footprint_radius;
        check("footprint_radius", r, r >= 0.0, "a radius ≥ 0 m")?;
        let s = self.max_slope;
        let right = std::f32::consts::FRAC_PI_2;
        check(
            "max_slope",
            s,
            s > 0.0 && s < right,
            "an angle in (0, π/2) rad",
        )?;
        check(
            "max_step",
            self.max_step,
            self.max_step > 0.0,
            "a height > 0 m",
        )?;
        let w = self.slope_weight;
        check("slope_weight", w, w >= 0.0, "a weight ≥ 0")?;
        let w = self.step_weight;
        check("step_weight", w, w >= 0.0, "a weight ≥ 0")?;
        if let Unknown::Cost(c) = self.unknown {
            check("unknown", c, c >= 1.0, "a cost ≥ 1 (flat ground costs 1)")?;
        }
        Ok(())
    }
}

/// Height difference per cell along one axis at index `i` of `n`: over `±k` cells, clipped to
/// the line, falling back to the centre where a sample is unknown; 0 with nothing to compare.
fn difference(i: usize, n: usize, k: usize, h: impl Fn(usize) -> f32) -> f32 {
    let pick = |j: usize| if h(j).is_nan() { i } else { j };
    let (hi, lo) = (pick((i + k).min(n - 1)), pick(i.saturating_sub(k)));
    if hi == lo {
        0.0
    } else {
        (h(hi) - h(lo)) / (hi - lo) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::terrain::Fill;

    /// h = 0.3·x on a 0.05 m grid: slope atan(0.3) everywhere (the differences are exact on a
    /// plane up to f32 rounding of heights ≈ 1 m, hence 1e-5), and a step equal to the rise
    /// across the footprint, less at the edges where the footprint is clipped.
    #[test]
    fn a_plane_has_its_slope_and_rise() {
        let (rows, cols, res) = (10, 30, 0.05);
        let heights = (0..rows * cols)
            .map(|i| 0.3 * res * (i % cols) as f32)
            .collect();
        let map = ElevationMap::new(res, [0.0; 2], rows, cols, heights, Fill::Min).unwrap();
        let t = Traversability::default();
        for s in t.slopes(&map) {
            assert!((s - 0.3f32.atan()).abs() < 1e-5, "{s}");
        }
        let steps = t.steps(&map);
        assert!((steps[5 * cols + 15] - 0.3 * 0.4).abs() < 1e-5);
        assert!((steps[5 * cols] - 0.3 * 0.2).abs() < 1e-5);
    }

    #[test]
    fn flat_ground_costs_one_and_limits_are_untraversable() {
        let t = Traversability::default();
        assert_eq!(t.cost(0.0, 0.0), 1.0);
        assert_eq!(t.cost(t.max_slope, t.max_step), 5.0);
        assert_eq!(t.cost(t.max_slope + 0.01, 0.0), f32::INFINITY);
        assert_eq!(t.cost(0.0, t.max_step + 0.01), f32::INFINITY);
        assert_eq!(t.cost(f32::NAN, f32::NAN), f32::INFINITY);
        let t = Traversability {
            unknown: Unknown::Cost(3.0),
            ..t
        };
        assert_eq!(t.cost(f32::NAN, f32::NAN), 3.0);
    }

    #[test]
    fn bad_configs_name_the_field() {
        let map = ElevationMap::flat(0.1, [0.0; 2], 3, 3, 0.0).unwrap();
        let bad = [
            (
                Traversability {
                    footprint_radius: -1.0,
                    ..Default::default()
                },
                "footprint_radius",
            ),
            (
                Traversability {
                    max_slope: 2.0,
                    ..Default::default()
                },
                "max_slope",
            ),
            (
                Traversability {
                    max_step: f32::NAN,
                    ..Default::default()
                },
                "max_step",
            ),
            (
                Traversability {
                    step_weight: -0.5,
                    ..Default::default()
                },
                "step_weight",
            ),
            (
                Traversability {
                    unknown: Unknown::Cost(0.5),
                    ..Default::default()
                },
                "unknown",
            ),
        ];
        for (t, field) in bad {
            let e = t.grid(&map).unwrap_err();
            assert!(e.to_string().contains(field), "{e}");
        }
    }
}
