//! A robot's own planning loop around the library: VertiFormer as MPPI's dynamics model, a
//! cost of the robot's own (the built-in goal/roll/pitch terms plus a penalty on turning hard
//! near rocks), and a loop that executes the first control, observes where the robot went and
//! plans again.
//!
//! ```text
//! cargo run --release --example embed_planner [-- WEIGHTS.safetensors]
//! ```
//!
//! Without an argument it uses the small fixture checkpoint, whose parameters are untrained:
//! the plan is only as good as the model.

use std::path::PathBuf;
use std::sync::Arc;

use vertiformer::planner::{
    Cost, CostContext, CostWeights, EngineRollout, MppiParams, Planner, Problem, TrajectoryCost,
};
use vertiformer::world::terrain::RockTestbed;
use vertiformer::world::{DeltaFrame, Pose};
use vertiformer::{Backend, Engine, LoadOptions, Result};

/// The built-in terms plus `turn · |ω|` wherever the terrain under the robot is above `rock`.
struct CarefulNearRocks {
    base: CostWeights,
    turn: f32,
    rock: f32,
}

impl TrajectoryCost for CarefulNearRocks {
    fn cost(&self, ctx: &CostContext<'_>, poses: &[Pose], controls: &[[f32; 2]]) -> f32 {
        let mut c = self.base.cost(ctx, poses, controls);
        for (p, u) in poses.iter().zip(controls) {
            if ctx.map.height_at(p.x, p.y, p.z) > self.rock {
                c += self.turn * u[1].abs();
            }
        }
        c
    }
}

fn main() -> Result<()> {
    let weights = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("weights/fixtures/official_small_weights.safetensors")
        });
    let engine = Arc::new(Engine::load(
        &weights,
        LoadOptions::default(),
        Backend::Auto,
    )?);
    if let Some(note) = engine.note() {
        eprintln!("note: {note}");
    }
    let bed = RockTestbed::with_seed(3);
    let map = Arc::new(bed.generate()?);
    let (start, goal) = bed.start_goal();

    let mut model = EngineRollout::new(engine.clone(), DeltaFrame::Body)?;
    if engine.weights().stats.pose_diff_max.is_none() {
        // No training statistics in the checkpoint: give the per-step delta scale of your
        // robot's data here (these are a 1/10-scale crawler's at 3 Hz).
        model = model.with_pose_scale([0.15, 0.05, 0.03, 0.05, 0.05, 0.25]);
    }
    let mut state = model.state_at_rest(&map, Pose::planar(start[0], start[1], start[2], 0.0))?;
    let cost = CarefulNearRocks {
        base: CostWeights::default(),
        turn: 2.0,
        rock: 0.1,
    };
    let params = MppiParams {
        samples: 256,
        seed: 42,
        ..MppiParams::default()
    };
    let mut planner = Planner::new(
        model,
        Problem {
            map: map.clone(),
            goal: [goal[0], goal[1]],
            params,
            cost: Cost::Custom(Arc::new(cost)),
        },
    )?;

    for cycle in 0..10 {
        let plan = planner.plan(&state)?;
        // A real robot sends `plan.control` to its motor controller here and reads its new pose
        // from odometry; this example asks the model where the control leads instead.
        let expected = planner.predict(&state, &plan.nominal)?;
        let next = expected[0];
        println!(
            "cycle {cycle}: control ({:+.2}, {:+.2}), best cost {:.2}, {:.0} ms, robot at ({:.2}, {:.2})",
            plan.control[0], plan.control[1], plan.best_cost, plan.timing.total_ms, next.x, next.y
        );
        if !map.contains(next.x, next.y) {
            println!("the model drove off the map (untrained weights?): stopping");
            break;
        }
        state = planner.model().advance(&map, &state, plan.control, next)?;
    }
    Ok(())
}
