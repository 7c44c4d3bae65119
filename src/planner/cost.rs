//! What a candidate trajectory costs: the built-in terms (goal distance, roll, pitch, the
//! chassis' clearance over the terrain, leaving the map) with configurable weights, which every backend evaluates, and the trait a user's
//! own cost implements (evaluated on the CPU over the trajectories).

use std::sync::Arc;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::world::clearance::{Body, protrusion};
use crate::world::pose::Pose;
use crate::world::terrain::ElevationMap;

/// What a cost sees beside a candidate's trajectory.
#[derive(Debug, Clone, Copy)]
pub struct CostContext<'a> {
    /// The terrain.
    pub map: &'a ElevationMap,
    /// The goal position `(x, y)`.
    pub goal: [f32; 2],
    /// The pose the rollouts start from.
    pub start: Pose,
}

/// The built-in cost: `Σ_j (goal·d_j + roll·|roll_j| + pitch·|pitch_j| + clearance·max(0, c_j −
/// free_height) + off_map·[off map]_j) + terminal·d_N`, with `d_j` the planar distance of pose
/// `j` to the goal and `c_j` how far the terrain rises into the chassis there
/// ([`protrusion`] of `body`; metres, radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostWeights {
    /// Per step, per metre of distance to the goal (running term).
    pub goal: f32,
    /// Per metre of the last pose's distance to the goal (terminal term).
    pub terminal: f32,
    /// Per step, per radian of |roll|.
    pub roll: f32,
    /// Per step, per radian of |pitch|.
    pub pitch: f32,
    /// Per step, per metre the terrain rises above `free_height` into the chassis (0: off).
    pub clearance: f32,
    /// Protrusion of the terrain into the chassis that costs nothing (m).
    pub free_height: f32,
    /// The chassis the clearance term checks.
    pub body: Body,
    /// Per step spent off the map.
    pub off_map: f32,
}

impl Default for CostWeights {
    /// Goal 1/step/m, terminal 10/m, roll and pitch 5/step/rad, clearance 500/step/m above
    /// 0.05 m (the simulator's crawler clears 0.07 m on its suspension: a 0.1 m rock under it
    /// costs 25 per step, a detour of half a metre about 10), off-map 1000/step.
    fn default() -> Self {
        CostWeights {
            goal: 1.0,
            terminal: 10.0,
            roll: 5.0,
            pitch: 5.0,
            clearance: 500.0,
            free_height: 0.05,
            body: Body::default(),
            off_map: 1000.0,
        }
    }
}

impl CostWeights {
    /// Checks the clearance term's settings (the other weights may be anything, an infinite
    /// one making every candidate dead): a finite `clearance` and `free_height` and a body
    /// of finite, positive dimensions. Errors name the field (`cost.<field>`).
    pub fn validate(&self) -> Result<()> {
        if !self.clearance.is_finite() {
            return Err(Error::input(
                "cost.clearance",
                format!("{} is not finite", self.clearance),
            ));
        }
        if !self.free_height.is_finite() {
            return Err(Error::input(
                "cost.free_height",
                format!("{} m is not finite", self.free_height),
            ));
        }
        if !self.body.is_valid() {
            return Err(Error::input(
                "cost.body",
                format!(
                    "{:?}: every dimension must be finite and positive",
                    self.body
                ),
            ));
        }
        Ok(())
    }
}

/// A cost over one candidate: its poses `[N]` and controls `[N]`. Non-finite costs mark a
/// candidate as unusable (it gets no weight). Runs on the CPU, in parallel over candidates.
pub trait TrajectoryCost: Send + Sync {
    /// The cost of one candidate.
    fn cost(&self, ctx: &CostContext<'_>, poses: &[Pose], controls: &[[f32; 2]]) -> f32;

    /// The costs of all `out.len()` candidates of a cycle at once (`poses` and `controls` are
    /// `[K, n]`, candidate-major) into `out`. The default calls [`TrajectoryCost::cost`] per
    /// candidate, in parallel. A cost that is cheaper over the whole batch overrides it: one
    /// call per cycle into another runtime (a Python or NumPy cost holds an interpreter lock
    /// per call) instead of `K`.
    fn costs(
        &self,
        ctx: &CostContext<'_>,
        poses: &[Pose],
        controls: &[[f32; 2]],
        n: usize,
        out: &mut [f32],
    ) {
        per_candidate(self, ctx, poses, controls, n, out);
    }
}

/// `f`'s [`TrajectoryCost::cost`] of each of the `out.len()` candidates of `[K, n]` `poses` and
/// `controls`, in parallel over candidates.
fn per_candidate<C: TrajectoryCost + ?Sized>(
    f: &C,
    ctx: &CostContext<'_>,
    poses: &[Pose],
    controls: &[[f32; 2]],
    n: usize,
    out: &mut [f32],
) {
    out.par_iter_mut()
        .zip(poses.par_chunks(n).zip(controls.par_chunks(n)))
        .with_min_len(16)
        .for_each(|(o, (p, u))| *o = f.cost(ctx, p, u));
}

impl TrajectoryCost for CostWeights {
    /// A trajectory with a non-finite pose component, or whose cost overflows, costs NaN
    /// (weight 0: a dead candidate), as the GPU's cost kernel has it; the distance is
    /// `sqrt(dx² + dy²)` as there, so both backends agree on which candidates are dead.
    fn cost(&self, ctx: &CostContext<'_>, poses: &[Pose], _controls: &[[f32; 2]]) -> f32 {
        let dist = |p: &Pose| {
            let (dx, dy) = (p.x - ctx.goal[0], p.y - ctx.goal[1]);
            (dx * dx + dy * dy).sqrt()
        };
        let mut s = 0.0;
        let mut finite = true;
        for p in poses {
            finite &= p.is_finite();
            s += self.goal * dist(p) + self.roll * p.roll.abs() + self.pitch * p.pitch.abs();
            if self.clearance != 0.0 {
                let rise = protrusion(ctx.map, p, &self.body) - self.free_height;
                s += self.clearance * rise.max(0.0);
            }
            if !ctx.map.contains(p.x, p.y) {
                s += self.off_map;
            }
        }
        let s = s + poses.last().map_or(0.0, |p| self.terminal * dist(p));
        if finite && s.is_finite() { s } else { f32::NAN }
    }
}

impl<F> TrajectoryCost for F
where
    F: Fn(&CostContext<'_>, &[Pose], &[[f32; 2]]) -> f32 + Send + Sync,
{
    fn cost(&self, ctx: &CostContext<'_>, poses: &[Pose], controls: &[[f32; 2]]) -> f32 {
        self(ctx, poses, controls)
    }
}

/// The planner's cost: built-in terms (every backend, on the GPU without reading trajectories
/// back) or a user's own (on the CPU, after the `[K, N]` poses are read back: 1000 × 18 × 24 B
/// = 432 KB per cycle).
#[derive(Clone)]
pub enum Cost {
    /// The built-in terms.
    Builtin(CostWeights),
    /// A user's cost.
    Custom(Arc<dyn TrajectoryCost>),
}

impl Default for Cost {
    fn default() -> Self {
        Cost::Builtin(CostWeights::default())
    }
}

impl std::fmt::Debug for Cost {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Cost::Builtin(w) => f.debug_tuple("Builtin").field(w).finish(),
            Cost::Custom(_) => f.write_str("Custom(..)"),
        }
    }
}

impl Cost {
    /// The built-in terms with the clearance term checking `body` (a vehicle's chassis).
    pub fn for_body(body: Body) -> Cost {
        Cost::Builtin(CostWeights {
            body,
            ..CostWeights::default()
        })
    }

    /// Costs of `k` candidates of `n` steps each (`poses` and `controls` are `[k, n]`) into
    /// `out[..k]`.
    pub fn evaluate(
        &self,
        ctx: &CostContext<'_>,
        poses: &[Pose],
        controls: &[[f32; 2]],
        n: usize,
        out: &mut [f32],
    ) {
        match self {
            Cost::Builtin(w) => per_candidate(w, ctx, poses, controls, n, out),
            Cost::Custom(c) => c.costs(ctx, poses, controls, n, out),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Fill;

    fn pose(x: f32) -> Pose {
        Pose {
            x,
            y: 0.0,
            z: 0.1,
            roll: 0.0,
            pitch: 0.0,
            yaw: 0.0,
        }
    }

    #[test]
    fn the_cost_for_a_body_checks_that_body_and_keeps_the_other_terms() {
        let body = Body {
            length: 0.42,
            ..Body::default()
        };
        match Cost::for_body(body) {
            Cost::Builtin(w) => assert_eq!(
                w,
                CostWeights {
                    body,
                    ..CostWeights::default()
                }
            ),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_rock_under_the_chassis_costs_its_rise_above_the_free_height() {
        // A 0.12 m block at x ∈ [0.9, 1.1] on a 3 m strip at 0.02 m.
        let (res, cols, rows) = (0.02, 151, 31);
        let heights = (0..rows * cols)
            .map(|i| {
                let x = (i % cols) as f32 * res;
                if (0.9..=1.1).contains(&x) { 0.12 } else { 0.0 }
            })
            .collect();
        let map = ElevationMap::new(res, [0.0, -0.3], rows, cols, heights, Fill::Min).unwrap();
        let ctx = CostContext {
            map: &map,
            goal: [2.5, 0.0],
            start: pose(0.5),
        };
        let on = CostWeights::default();
        let off = CostWeights {
            clearance: 0.0,
            ..on
        };
        let clear = [pose(0.5), pose(0.6)];
        assert_eq!(
            on.cost(&ctx, &clear, &[[0.0; 2]; 2]),
            off.cost(&ctx, &clear, &[[0.0; 2]; 2])
        );
        // Centred on the block, 0.07 m above the free height.
        let over = [pose(0.5), pose(1.0)];
        let extra = on.cost(&ctx, &over, &[[0.0; 2]; 2]) - off.cost(&ctx, &over, &[[0.0; 2]; 2]);
        let want = on.clearance * (0.12 - on.free_height);
        assert!((extra - want).abs() < 1e-3, "{extra} vs {want}");
    }

    #[test]
    fn bad_clearance_settings_are_named() {
        CostWeights::default().validate().unwrap();
        for (w, field) in [
            (
                CostWeights {
                    clearance: f32::NAN,
                    ..CostWeights::default()
                },
                "cost.clearance",
            ),
            (
                CostWeights {
                    free_height: f32::INFINITY,
                    ..CostWeights::default()
                },
                "cost.free_height",
            ),
            (
                CostWeights {
                    body: Body {
                        wheelbase: 0.0,
                        ..Body::default()
                    },
                    ..CostWeights::default()
                },
                "cost.body",
            ),
        ] {
            let e = w.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
    }

    /// Counts its calls: `costs` once per evaluation with the whole batch, `cost` never.
    #[derive(Default)]
    struct Batched {
        batches: std::sync::atomic::AtomicUsize,
        singles: std::sync::atomic::AtomicUsize,
    }

    impl TrajectoryCost for Batched {
        fn cost(&self, _: &CostContext<'_>, _: &[Pose], _: &[[f32; 2]]) -> f32 {
            self.singles
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            0.0
        }
        fn costs(
            &self,
            _: &CostContext<'_>,
            poses: &[Pose],
            _: &[[f32; 2]],
            n: usize,
            out: &mut [f32],
        ) {
            self.batches
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            for (o, p) in out.iter_mut().zip(poses.chunks(n)) {
                *o = p[n - 1].x;
            }
        }
    }

    #[test]
    fn a_custom_cost_over_the_whole_batch_is_called_once_per_evaluation() {
        let map = ElevationMap::flat(0.1, [0.0, 0.0], 10, 10, 0.0).unwrap();
        let ctx = CostContext {
            map: &map,
            goal: [0.5, 0.5],
            start: pose(0.0),
        };
        let (k, n) = (40, 3);
        let poses: Vec<Pose> = (0..k * n).map(|i| pose(i as f32)).collect();
        let counter = Arc::new(Batched::default());
        let cost = Cost::Custom(counter.clone());
        let controls = vec![[0.0; 2]; k * n];
        let mut out = vec![0.0; k];
        cost.evaluate(&ctx, &poses, &controls, n, &mut out);
        let calls =
            |c: &std::sync::atomic::AtomicUsize| c.load(std::sync::atomic::Ordering::Relaxed);
        assert_eq!((calls(&counter.batches), calls(&counter.singles)), (1, 0));
        assert_eq!(out[7], (7 * n + n - 1) as f32);
        // A cost without its own `costs` keeps the per-candidate default.
        let per = Cost::Custom(Arc::new(
            |_: &CostContext<'_>, p: &[Pose], _: &[[f32; 2]]| p[0].x,
        ));
        per.evaluate(&ctx, &poses, &controls, n, &mut out);
        assert_eq!(out[7], (7 * n) as f32);
    }
}
