//! A global path as world waypoints, and the desired poses along it that IKD asks the model to
//! reach: arc-length spacing, yaw along the path, z and attitude from the terrain.

use crate::error::{Error, Result};
use crate::world::Pose;
use crate::world::terrain::ElevationMap;

/// A polyline of world `(x, y)` waypoints from start to goal, with the baseline over which
/// [`poses_ahead`](Self::poses_ahead) reads the terrain's attitude.
#[derive(Debug, Clone, PartialEq)]
pub struct GlobalPath {
    waypoints: Vec<[f32; 2]>,
    /// Arc length at each waypoint; `along[0] = 0`.
    along: Vec<f32>,
    baseline: f32,
    cost: Option<f64>,
}

impl GlobalPath {
    /// A path through `waypoints` (repeated consecutive points are dropped). `baseline` (m) is
    /// the half-length of the robot: the terrain's slope under a pose is read between points
    /// that far ahead of and behind it (and left and right of it). Errors name `waypoints`
    /// (empty or not finite) or `baseline` (not positive).
    pub fn from_waypoints(waypoints: Vec<[f32; 2]>, baseline: f32) -> Result<GlobalPath> {
        if waypoints.is_empty() {
            return Err(Error::input("waypoints", "a path needs at least one point"));
        }
        if let Some(i) = waypoints
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(Error::NonFinite {
                name: "waypoints".into(),
                index: vec![i],
                value: waypoints[i]
                    .into_iter()
                    .find(|v| !v.is_finite())
                    .unwrap_or(0.0),
            });
        }
        if !(baseline.is_finite() && baseline > 0.0) {
            return Err(Error::input(
                "baseline",
                format!("{baseline} m is not positive"),
            ));
        }
        Ok(GlobalPath::new(waypoints, baseline, None))
    }

    /// A path through finite `waypoints` with a positive `baseline` and, when the search found
    /// it, its cost.
    pub(super) fn new(
        mut waypoints: Vec<[f32; 2]>,
        baseline: f32,
        cost: Option<f64>,
    ) -> GlobalPath {
        waypoints.dedup();
        let mut along = Vec::with_capacity(waypoints.len());
        let mut s = 0.0;
        along.push(s);
        for w in waypoints.windows(2) {
            s += distance(w[0], w[1]);
            along.push(s);
        }
        GlobalPath {
            waypoints,
            along,
            baseline,
            cost,
        }
    }

    /// The waypoints, start first.
    pub fn waypoints(&self) -> &[[f32; 2]] {
        &self.waypoints
    }

    /// The search's cost of the path (metres weighted by cell cost), `None` for a path made
    /// from waypoints.
    pub fn cost(&self) -> Option<f64> {
        self.cost
    }

    /// The baseline (m) of the terrain attitude.
    pub fn baseline(&self) -> f32 {
        self.baseline
    }

    /// Total length (m).
    pub fn length(&self) -> f32 {
        self.along[self.along.len() - 1]
    }

    /// Length (m) from the point of the path closest to `pose` to the goal. Errors name `pose`
    /// when its `x` or `y` is not finite.
    pub fn remaining_from(&self, pose: &Pose) -> Result<f32> {
        let s = self.closest(pose, "pose")?;
        Ok(self.length() - s)
    }

    /// The `n` desired poses ahead of the point of the path closest to `from`, spaced `spacing`
    /// metres of arc length apart (the distance the robot covers per model step) and stopping
    /// at the goal: poses past the end repeat the last one.
    ///
    /// Each pose lies on the path, heads along its segment (yaw = the tangent's direction; at
    /// the goal the last segment's; `from.yaw` on a one-point path) and rides the terrain at
    /// `from`'s height above it: `z` is `map.height_at(x, y, from.z)` plus `from.z` less the
    /// ground under `from`, and roll and pitch are the attitude of a body
    /// resting on the local ground plane, with gradients by differences at `±baseline` along
    /// the heading (`g_f`) and across it (`g_l`, positive rising to the left).
    ///
    /// Sign convention (right-handed ZYX Euler, z up, as ROS REP 103): **pitch is positive
    /// nose-down** (`pitch = −atan(g_f)`, so uphill is negative) and **roll is positive right
    /// side down** (`roll = atan(g_l · cos pitch)`, exact for a plane).
    ///
    /// Errors name `from` (not finite) or `spacing` (not positive).
    pub fn poses_ahead(
        &self,
        map: &ElevationMap,
        from: &Pose,
        spacing: f32,
        n: usize,
    ) -> Result<Vec<Pose>> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(Error::input(
                "spacing",
                format!("{spacing} m is not positive"),
            ));
        }
        if !from.is_finite() {
            return Err(Error::input("from", format!("{from:?} is not finite")));
        }
        let s0 = self.closest(from, "from")?;
        let length = self.length();
        Ok((1..=n)
            .map(|k| self.pose_at(map, (s0 + k as f32 * spacing).min(length), from))
            .collect())
    }

    /// The point at arc length `s` (clamped to the path), and the direction of the segment it
    /// lies on (`None` on a one-point path).
    pub fn point_at(&self, s: f32) -> ([f32; 2], Option<f32>) {
        let segments = self.waypoints.len() - 1;
        if segments == 0 {
            return (self.waypoints[0], None);
        }
        let s = s.clamp(0.0, self.length());
        let i = (self.along.partition_point(|&a| a <= s) - 1).min(segments - 1);
        let (a, b) = (self.waypoints[i], self.waypoints[i + 1]);
        let t = ((s - self.along[i]) / (self.along[i + 1] - self.along[i])).clamp(0.0, 1.0);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        ([a[0] + t * dx, a[1] + t * dy], Some(dy.atan2(dx)))
    }

    /// Arc length of the point of the path closest to `pose` (the first such on ties).
    fn closest(&self, pose: &Pose, name: &str) -> Result<f32> {
        if !(pose.x.is_finite() && pose.y.is_finite()) {
            return Err(Error::input(
                name,
                format!("position ({}, {}) is not finite", pose.x, pose.y),
            ));
        }
        let p = [pose.x, pose.y];
        let mut best = (distance(p, self.waypoints[0]), 0.0);
        for (i, w) in self.waypoints.windows(2).enumerate() {
            let ([ax, ay], [bx, by]) = (w[0], w[1]);
            let len = self.along[i + 1] - self.along[i];
            // Projection onto the segment, clamped to its ends.
            let t =
                (((p[0] - ax) * (bx - ax) + (p[1] - ay) * (by - ay)) / (len * len)).clamp(0.0, 1.0);
            let e = distance(p, [ax + t * (bx - ax), ay + t * (by - ay)]);
            if e < best.0 {
                best = (e, self.along[i] + t * len);
            }
        }
        Ok(best.1)
    }

    /// The pose at arc length `s` (0 ≤ s ≤ length).
    fn pose_at(&self, map: &ElevationMap, s: f32, from: &Pose) -> Pose {
        let ([x, y], heading) = self.point_at(s);
        let yaw = heading.unwrap_or(from.yaw);
        let h = |dx: f32, dy: f32| map.height_at(x + dx, y + dy, from.z);
        let (cos, sin) = (yaw.cos(), yaw.sin());
        let d = self.baseline;
        let forward = (h(d * cos, d * sin) - h(-d * cos, -d * sin)) / (2.0 * d);
        let left = (h(-d * sin, d * cos) - h(d * sin, -d * cos)) / (2.0 * d);
        let pitch = -forward.atan();
        // The robot keeps its ride height above the ground: a pose's z is its body's, not
        // the terrain's (IKD's desired deltas would otherwise start with a drop of the whole
        // ride height).
        let ride = from.z - map.height_at(from.x, from.y, from.z);
        Pose {
            x,
            y,
            z: h(0.0, 0.0) + ride,
            roll: (left * pitch.cos()).atan(),
            pitch,
            yaw,
        }
    }
}

fn distance(a: [f32; 2], b: [f32; 2]) -> f32 {
    (b[0] - a[0]).hypot(b[1] - a[1])
}
