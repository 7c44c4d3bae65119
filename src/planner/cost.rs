//! What a candidate trajectory costs: the built-in terms (goal distance, roll, pitch, leaving
//! the map) with configurable weights, which every backend evaluates, and the trait a user's
//! own cost implements (evaluated on the CPU over the trajectories).

use std::sync::Arc;

use rayon::prelude::*;

use crate::planner::pose::Pose;
use crate::planner::terrain::ElevationMap;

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

/// The built-in cost: `Σ_j (goal·d_j + roll·|roll_j| + pitch·|pitch_j| + off_map·[off map]_j)
/// + terminal·d_N`, with `d_j` the planar distance of pose `j` to the goal (metres, radians).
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
    /// Per step spent off the map.
    pub off_map: f32,
}

impl Default for CostWeights {
    /// Goal 1/step/m, terminal 10/m, roll and pitch 5/step/rad, off-map 1000/step.
    fn default() -> Self {
        CostWeights {
            goal: 1.0,
            terminal: 10.0,
            roll: 5.0,
            pitch: 5.0,
            off_map: 1000.0,
        }
    }
}

/// A cost over one candidate: its poses `[N]` and controls `[N]`. Non-finite costs mark a
/// candidate as unusable (it gets no weight). Runs on the CPU, in parallel over candidates.
pub trait TrajectoryCost: Send + Sync {
    /// The cost of one candidate.
    fn cost(&self, ctx: &CostContext<'_>, poses: &[Pose], controls: &[[f32; 2]]) -> f32;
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
        let f: &dyn TrajectoryCost = match self {
            Cost::Builtin(w) => w,
            Cost::Custom(c) => c.as_ref(),
        };
        out.par_iter_mut()
            .zip(poses.par_chunks(n).zip(controls.par_chunks(n)))
            .with_min_len(16)
            .for_each(|(o, (p, u))| *o = f.cost(ctx, p, u));
    }
}
