//! One API over the three ways the model drives (SPEC §7): FKD inside MPPI, IKD towards the
//! poses a global path asks for, BC from the history alone. A [`Driver`] takes the robot's
//! state and returns a [`Step`]: the control to execute and the poses the model expects.

use std::time::Instant;

use crate::error::{Error, Result};
use crate::named::Named;
use crate::planner::cost::CostContext;
use crate::planner::cycle::{Cycle, Residency};
use crate::planner::engine_rollout::EngineRollout;
use crate::planner::global::{GlobalPath, Traversability};
use crate::planner::mppi::Plan;
use crate::planner::problem::Problem;
use crate::planner::rollout::RolloutModel;
use crate::planner::state::RobotState;
use crate::world::MODEL_STEP;
use crate::world::pose::Pose;

/// How the model chooses the control.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// Forward kinodynamics inside MPPI: `K` sampled control sequences rolled out and costed.
    #[default]
    Fkd,
    /// Inverse kinodynamics: the actions that reach the next `P` poses of a global path.
    Ikd,
    /// Behaviour cloning: actions (and poses) from the history alone, futures masked.
    Bc,
}

impl Named for Mode {
    const WHAT: &'static str = "mode";
    const ALL: &'static [Mode] = &[Mode::Fkd, Mode::Ikd, Mode::Bc];
    fn name(self) -> &'static str {
        match self {
            Mode::Fkd => "fkd",
            Mode::Ikd => "ikd",
            Mode::Bc => "bc",
        }
    }
}

crate::named!(Mode);

/// One decision.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The control to execute now, clamped to the limits.
    pub control: [f32; 2],
    /// The poses the model expects from here (FKD: the new nominal sequence rolled out; IKD:
    /// the model's FKD prediction for the IKD actions; BC: its own pose prediction).
    pub expected: Vec<Pose>,
    /// The cost of `expected` under the driver's cost (FKD: the best candidate's cost).
    pub best_cost: f32,
    /// The MPPI cycle (FKD only).
    pub plan: Option<Plan>,
    /// Wall time of the decision, milliseconds.
    pub ms: f64,
}

/// Arc length between IKD's desired poses by default: what the robot covers per model step at
/// 0.5 m/s.
pub const IKD_SPACING: f32 = 0.5 * MODEL_STEP;

/// How a [`Driver`] drives, beside the [`Problem`] it solves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverConfig {
    /// FKD, IKD or BC.
    pub mode: Mode,
    /// Where the robot starts (`x, y`): IKD and BC plan their global path from here.
    pub start: [f32; 2],
    /// The global planner's limits (IKD, BC).
    pub traversability: Traversability,
    /// Arc length between the desired poses IKD asks for (m; [`IKD_SPACING`] by default).
    pub spacing: f32,
    /// Where FKD's MPPI cycle runs ([`Residency::Auto`]: resident on the GPU when the engine
    /// is there).
    pub residency: Residency,
}

impl DriverConfig {
    /// `mode` from `start` with the default limits, spacing and residency.
    pub fn new(mode: Mode, start: [f32; 2]) -> DriverConfig {
        DriverConfig {
            mode,
            start,
            traversability: Traversability::default(),
            spacing: IKD_SPACING,
            residency: Residency::Auto,
        }
    }
}

/// A driver over VertiFormer in one of the three modes.
#[derive(Debug)]
pub struct Driver {
    mode: Mode,
    planner: Cycle,
    global: Option<GlobalPath>,
    spacing: f32,
}

impl Driver {
    /// A driver towards `problem.goal` as `config` says. IKD and BC plan a global path from
    /// `config.start` first (over the traversability grid of the map: [`Error::Unreachable`]
    /// or [`Error::Untraversable`] when the grid holds none, where an FKD driver, which needs
    /// no path, may still drive).
    pub fn new(rollout: EngineRollout, problem: Problem, config: &DriverConfig) -> Result<Driver> {
        let DriverConfig {
            mode,
            start,
            traversability,
            spacing,
            residency,
        } = *config;
        let global = match mode {
            Mode::Fkd => None,
            Mode::Ikd | Mode::Bc => Some(
                traversability
                    .grid(&problem.map)?
                    .plan(start, problem.goal)?,
            ),
        };
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(Error::input(
                "spacing",
                format!("{spacing} m is not positive"),
            ));
        }
        Ok(Driver {
            mode,
            planner: Cycle::new(rollout, problem, residency)?,
            global,
            spacing,
        })
    }

    /// The mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The global path (IKD and BC).
    pub fn global_path(&self) -> Option<&GlobalPath> {
        self.global.as_ref()
    }

    /// The MPPI cycle (its parameters, map, goal and rollout model).
    pub fn planner(&mut self) -> &mut Cycle {
        &mut self.planner
    }

    /// Decides the next control from `state`.
    pub fn step(&mut self, state: &RobotState) -> Result<Step> {
        let t0 = Instant::now();
        let params = *self.planner.params();
        let (control, expected, plan) = match self.mode {
            Mode::Fkd => {
                let plan = self.planner.plan(state)?;
                let expected = self.planner.predict(state, &plan.nominal)?;
                (plan.control, expected, Some(plan))
            }
            Mode::Ikd => {
                let p = self.planner.model().chunk();
                let path = self
                    .global
                    .as_ref()
                    .expect("IKD drivers hold a global path");
                let desired = path.poses_ahead(self.planner.map(), &state.pose, self.spacing, p)?;
                let model = self.planner.model();
                let ikd = model.ikd(state, &desired)?;
                let actions = model.commands_of(&state.history, &ikd.actions, |u| params.clamp(u));
                let expected = self.planner.predict(state, &actions)?;
                (actions[0], expected, None)
            }
            Mode::Bc => {
                let model = self.planner.model();
                let bc = model.bc(state)?;
                let commands = model.commands_of(&state.history, &bc.actions, |u| params.clamp(u));
                (commands[0], bc.poses, None)
            }
        };
        let best_cost = match &plan {
            Some(p) => p.best_cost,
            None => self.cost_of(state, &expected),
        };
        Ok(Step {
            control,
            expected,
            best_cost,
            plan,
            ms: t0.elapsed().as_secs_f64() * 1e3,
        })
    }

    fn cost_of(&self, state: &RobotState, poses: &[Pose]) -> f32 {
        let planner = &self.planner;
        let ctx = CostContext {
            map: planner.map(),
            goal: planner.goal(),
            start: state.pose,
        };
        let mut out = [0.0];
        let controls = vec![[0.0; 2]; poses.len()];
        planner
            .cost()
            .evaluate(&ctx, poses, &controls, poses.len().max(1), &mut out);
        out[0]
    }

    /// The state after executing `step` for one model step: the robot arrives at the first
    /// expected pose (closing the loop on the model's own prediction, as a simulator would
    /// otherwise do).
    pub fn advance(&mut self, state: &RobotState, step: &Step) -> Result<RobotState> {
        let next = *step
            .expected
            .first()
            .ok_or_else(|| Error::input("step", "expects no pose"))?;
        if !next.is_finite() {
            return Err(Error::input(
                "step",
                format!("the model's expected next pose {next:?} is not finite"),
            ));
        }
        let map = self.planner.map().clone();
        self.planner
            .model()
            .advance(&map, state, step.control, next)
    }
}
