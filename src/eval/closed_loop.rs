//! The robot in the simulator under a controller's commands, as a planner sees it: the
//! simulator, the events it is watched for, the robot's state (its history window: patches cut
//! at the simulated poses, the executed actions, the simulated pose deltas) and the poses it
//! drove. `eval`'s trials ([`crate::eval::run_trial`]) and `vertiformer plan --dynamics sim`
//! both drive through it, one model step per command, logged as the checkpoint's steps were
//! ([`TickLog`]: `stride` samples per step, averaged as in training).

use std::sync::Arc;

use crate::error::Result;
use crate::model::Sampling;
use crate::planner::{HistoryWindow, RobotState, TickLog};
use crate::sim::{Event, EventMonitor, EventRules, Simulator};
use crate::world::{DeltaFrame, ElevationMap, PatchSpec, Pose, cut_patch};

/// A simulated robot, its event monitor and its planning state.
#[derive(Debug)]
pub struct ClosedLoop {
    sim: Simulator,
    monitor: EventMonitor,
    map: Arc<ElevationMap>,
    spec: PatchSpec,
    state: RobotState,
    log: TickLog,
    driven: Vec<Pose>,
}

impl ClosedLoop {
    /// The robot of `sim` at rest, watched for the events of `rules`; its state holds
    /// `history_len` steps with patches cut as `spec` says, each step taken from the log as
    /// `sampling` says (its stride must divide the simulator's step: [`Simulator::tick`]).
    pub fn new(
        sim: Simulator,
        rules: EventRules,
        history_len: usize,
        spec: PatchSpec,
        sampling: Sampling,
    ) -> Result<ClosedLoop> {
        let map = sim.map().clone();
        let monitor = EventMonitor::new(rules, &map)?;
        let first = sim.state().pose;
        let state = RobotState {
            pose: first,
            history: HistoryWindow::at_rest(history_len, &cut_patch(&map, &first, &spec)?),
        };
        Ok(ClosedLoop {
            sim,
            monitor,
            map,
            spec,
            state,
            log: TickLog::at_rest(sampling, DeltaFrame::Body, first),
            driven: vec![first],
        })
    }

    /// What a controller plans from: the simulated pose and the history window.
    pub fn state(&self) -> &RobotState {
        &self.state
    }

    /// The simulated poses so far, the start first.
    pub fn driven(&self) -> &[Pose] {
        &self.driven
    }

    /// Simulated seconds so far.
    pub fn time(&self) -> f32 {
        self.sim.state().time
    }

    /// Runs `control` for one model step, updates the state from the simulated pose, and
    /// returns the event that ends the run there, if any.
    pub fn step(&mut self, control: [f32; 2]) -> Result<Option<Event>> {
        let stride = self.log.stride();
        let mut s = self.sim.state();
        for _ in 0..stride {
            s = self.sim.tick(control, stride as u32)?;
            self.log.sample(control, s.pose);
        }
        let (action, delta) = self.log.step()?;
        let patch = cut_patch(&self.map, &s.pose, &self.spec)?;
        self.state.history.push_step(&patch, action, delta, control);
        self.state.pose = s.pose;
        self.driven.push(s.pose);
        Ok(self.monitor.check(&s))
    }

    /// The poses driven, given up when the run is over.
    pub fn into_driven(self) -> Vec<Pose> {
        self.driven
    }
}
