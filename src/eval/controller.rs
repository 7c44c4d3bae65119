//! The controllers a trial can drive with, behind one `decide(state)` call: the command and
//! the poses the controller expects from it.

use std::sync::Arc;

use crate::engine::Engine;
use crate::error::{Error, Result};
use crate::named::Named;
use crate::planner::{
    Cost, Driver, DriverConfig, EngineRollout, Kinematic, Mode, MppiParams, Planner, Problem,
    PurePursuit, PursuitParams, RobotState, Traversability,
};
use crate::sim::VehicleParams;
use crate::world::{DeltaFrame, ElevationMap, MODEL_HZ, Pose};

/// Which controller (serialised by its [`name`](ControllerKind::name)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// MPPI over VertiFormer (forward kinodynamics).
    Fkd,
    /// The same with the model's predicted roll and pitch changes dropped (each candidate
    /// keeps its starting attitude): the ablation of what the predicted attitude is worth.
    FkdNoAttitude,
    /// Inverse kinodynamics along the global A* path.
    Ikd,
    /// Behaviour cloning from the history alone (along the A* path's goal).
    Bc,
    /// The same MPPI over the analytic unicycle model (no learned model), level.
    MppiKinematic,
    /// The same MPPI over the unicycle with the roll and pitch of the wheels' plane read from
    /// the map under each pose (the geometry-only baseline: no learned model).
    MppiGeometric,
    /// Pure pursuit along the A* path at a constant speed (no learned model).
    Pursuit,
}

impl ControllerKind {
    /// Whether it needs the learned model.
    pub fn uses_model(self) -> bool {
        matches!(
            self,
            ControllerKind::Fkd
                | ControllerKind::FkdNoAttitude
                | ControllerKind::Ikd
                | ControllerKind::Bc
        )
    }
}

impl Named for ControllerKind {
    const WHAT: &'static str = "controllers";
    /// All seven, in the table's order.
    const ALL: &'static [ControllerKind] = &[
        ControllerKind::Fkd,
        ControllerKind::FkdNoAttitude,
        ControllerKind::Ikd,
        ControllerKind::Bc,
        ControllerKind::MppiKinematic,
        ControllerKind::MppiGeometric,
        ControllerKind::Pursuit,
    ];
    /// `fkd`, `fkd-no-attitude`, `ikd`, `bc`, `mppi-kinematic`, `mppi-geometric` or `pursuit`.
    fn name(self) -> &'static str {
        match self {
            ControllerKind::Fkd => "fkd",
            ControllerKind::FkdNoAttitude => "fkd-no-attitude",
            ControllerKind::Ikd => "ikd",
            ControllerKind::Bc => "bc",
            ControllerKind::MppiKinematic => "mppi-kinematic",
            ControllerKind::MppiGeometric => "mppi-geometric",
            ControllerKind::Pursuit => "pursuit",
        }
    }
}

crate::named!(ControllerKind);

/// What the controllers share (the defaults of each part).
#[derive(Debug, Clone, Default)]
pub struct ControllerSettings {
    /// MPPI's parameters (FKD and the kinematic baseline; their seed is the trial's).
    pub mppi: MppiParams,
    /// The global planner's limits (IKD, BC, pursuit).
    pub traversability: Traversability,
    /// How pure pursuit drives.
    pub pursuit: PursuitParams,
    /// The pose-delta scale when the checkpoint has no statistics (the untrained bundled one).
    pub pose_scale: Option<[f32; 6]>,
    /// The simulated vehicle, whose chassis the MPPI controllers' clearance term checks.
    pub vehicle: VehicleParams,
}

/// What a controller decided at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The command to execute now.
    pub control: [f32; 2],
    /// The poses it expects at the next steps (empty where it predicts none).
    pub expected: Vec<Pose>,
}

/// A controller of one trial, with what it plans with.
#[derive(Debug)]
pub enum Controller {
    /// FKD, IKD or BC through the model.
    Model(Box<Driver>),
    /// MPPI over the kinematic model.
    Kinematic(Box<Planner<Kinematic>>),
    /// Pure pursuit.
    Pursuit(PurePursuit),
}

impl Controller {
    /// The controller `kind` for a trial from `start` (`x, y`) to `goal` on `map`; the model
    /// kinds need `engine`.
    pub fn new(
        kind: ControllerKind,
        engine: Option<&Arc<Engine>>,
        map: &Arc<ElevationMap>,
        start: [f32; 2],
        goal: [f32; 2],
        s: &ControllerSettings,
    ) -> Result<Controller> {
        Ok(match kind {
            ControllerKind::Fkd
            | ControllerKind::FkdNoAttitude
            | ControllerKind::Ikd
            | ControllerKind::Bc => {
                let engine = engine.ok_or_else(|| {
                    Error::input("controllers", format!("`{}` needs a model", kind.name()))
                })?;
                let mut rollout = EngineRollout::new(engine.clone(), DeltaFrame::Body)?;
                if let Some(scale) = s.pose_scale {
                    rollout = rollout.with_pose_scale(scale);
                }
                if kind == ControllerKind::FkdNoAttitude {
                    rollout = rollout.without_predicted_attitude();
                }
                let mode = match kind {
                    ControllerKind::Fkd | ControllerKind::FkdNoAttitude => Mode::Fkd,
                    ControllerKind::Ikd => Mode::Ikd,
                    _ => Mode::Bc,
                };
                let problem = Problem {
                    params: s.mppi,
                    cost: Cost::for_body(s.vehicle.body()),
                    ..Problem::new(map.clone(), goal)
                };
                let config = DriverConfig {
                    traversability: s.traversability,
                    ..DriverConfig::new(mode, start)
                };
                Controller::Model(Box::new(Driver::new(rollout, problem, &config)?))
            }
            ControllerKind::MppiKinematic | ControllerKind::MppiGeometric => {
                let model = Kinematic {
                    terrain_attitude: (kind == ControllerKind::MppiGeometric)
                        .then(|| s.vehicle.body()),
                    ..Kinematic::default()
                };
                Controller::Kinematic(Box::new(Planner::new(
                    model,
                    Problem {
                        map: map.clone(),
                        goal,
                        params: s.mppi,
                        cost: Cost::for_body(s.vehicle.body()),
                    },
                )?))
            }
            ControllerKind::Pursuit => {
                let path = s.traversability.grid(map)?.plan(start, goal)?;
                Controller::Pursuit(PurePursuit::new(path, s.pursuit)?)
            }
        })
    }

    /// The command for the next step from `state`, and the poses the controller expects from
    /// it: the model's (FKD, IKD, BC: `Driver`'s expected poses) or the unicycle's over the
    /// first second of its new nominal sequence; none for pure pursuit.
    pub fn decide(&mut self, state: &RobotState) -> Result<Decision> {
        Ok(match self {
            Controller::Model(d) => {
                let step = d.step(state)?;
                Decision {
                    control: step.control,
                    expected: step.expected,
                }
            }
            Controller::Kinematic(p) => {
                let plan = p.plan(state)?;
                let second = plan.nominal.len().min(MODEL_HZ as usize);
                Decision {
                    control: plan.control,
                    expected: p.predict(state, &plan.nominal[..second])?,
                }
            }
            Controller::Pursuit(p) => Decision {
                control: p.control(&state.pose)?,
                expected: Vec::new(),
            },
        })
    }
}
