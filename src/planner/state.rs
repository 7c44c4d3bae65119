//! The robot's state as the planner sees it: its pose and the history window the model
//! encodes (the last `T` steps of terrain patch, action and pose delta), and the log a robot
//! keeps to build that window the way its checkpoint's steps were taken ([`TickLog`],
//! [`Sampling`]).

use std::collections::VecDeque;

use crate::error::{Error, Result};
use crate::model::Sampling;
use crate::world::pose::{DeltaFrame, Pose};

/// The last `T` steps, oldest first. Slot `t` holds the patch cut at pose `t`, the action that
/// drove pose `t − 1` to pose `t`, and the delta from pose `t − 1` to pose `t`; so the model's
/// future actions (the ones being planned) start with the action leaving the newest pose, as in
/// training (SPEC §6). Actions and deltas are in physical units (m/s, rad/s, m, rad), patches
/// as cut (SPEC §6's `[-1, 1]` scale); the rollout normalises them with the checkpoint's
/// statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct HistoryWindow {
    /// Steps `T`.
    pub len: usize,
    /// Patch side `S`.
    pub patch_size: usize,
    /// `[T, S, S]`.
    pub patches: Vec<f32>,
    /// `[T]` actions `(linear, angular)`.
    pub actions: Vec<[f32; 2]>,
    /// `[T]` pose deltas `(dx, dy, dz, droll, dpitch, dyaw)`.
    pub deltas: Vec<[f32; 6]>,
    /// `[T]` commands as executed, held over each step: slot `t`'s drove pose `t − 1` to pose
    /// `t`. For a snapshot checkpoint they are the actions; an averaging one blends the newest
    /// of them into the planned futures ([`Sampling::action_taps`]).
    pub commands: Vec<[f32; 2]>,
}

impl HistoryWindow {
    /// A window of `len` steps standing still on `patch` (zero actions and deltas).
    pub fn at_rest(len: usize, patch: &[f32]) -> HistoryWindow {
        let side = (patch.len() as f64).sqrt() as usize;
        HistoryWindow {
            len,
            patch_size: side,
            patches: patch.repeat(len),
            actions: vec![[0.0; 2]; len],
            deltas: vec![[0.0; 6]; len],
            commands: vec![[0.0; 2]; len],
        }
    }

    /// Drops the oldest step and appends one whose action is the command (snapshots).
    pub fn push(&mut self, patch: &[f32], action: [f32; 2], delta: [f32; 6]) {
        self.push_step(patch, action, delta, action);
    }

    /// Drops the oldest step and appends one: its patch, (averaged) action and delta, and the
    /// command executed over it.
    pub fn push_step(
        &mut self,
        patch: &[f32],
        action: [f32; 2],
        delta: [f32; 6],
        command: [f32; 2],
    ) {
        let ss = self.patch_size * self.patch_size;
        self.patches.copy_within(ss.., 0);
        let n = self.patches.len();
        self.patches[n - ss..].copy_from_slice(patch);
        self.actions.rotate_left(1);
        self.deltas.rotate_left(1);
        self.commands.rotate_left(1);
        self.actions[self.len - 1] = action;
        self.deltas[self.len - 1] = delta;
        self.commands[self.len - 1] = command;
    }

    /// Checks the sizes against each other and every value for finiteness.
    pub fn validate(&self) -> Result<()> {
        let ss = self.patch_size * self.patch_size;
        if self.len == 0 || self.patches.len() != self.len * ss {
            return Err(Error::input(
                "history.patches",
                format!(
                    "holds {} values, expected {} steps of {}×{}",
                    self.patches.len(),
                    self.len,
                    self.patch_size,
                    self.patch_size
                ),
            ));
        }
        if self.actions.len() != self.len
            || self.deltas.len() != self.len
            || self.commands.len() != self.len
        {
            return Err(Error::input(
                "history",
                format!(
                    "{} actions, {} deltas and {} commands for {} steps",
                    self.actions.len(),
                    self.deltas.len(),
                    self.commands.len(),
                    self.len
                ),
            ));
        }
        let flat_a: Vec<f32> = self.actions.iter().flatten().copied().collect();
        let flat_d: Vec<f32> = self.deltas.iter().flatten().copied().collect();
        let flat_c: Vec<f32> = self.commands.iter().flatten().copied().collect();
        crate::model::io::check_finite("history.patches", &self.patches, &[self.len, ss])?;
        crate::model::io::check_finite("history.actions", &flat_a, &[self.len, 2])?;
        crate::model::io::check_finite("history.deltas", &flat_d, &[self.len, 6])?;
        crate::model::io::check_finite("history.commands", &flat_c, &[self.len, 2])
    }
}

/// Where the robot is and what it has just done.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    /// Current pose in the world frame.
    pub pose: Pose,
    /// The last `T` steps leading here.
    pub history: HistoryWindow,
}

impl RobotState {
    /// The state after executing `action` for one step, arriving at `next` whose terrain patch
    /// is `patch`; the delta is computed in `frame`.
    pub fn advanced(&self, next: Pose, action: [f32; 2], patch: &[f32], frame: DeltaFrame) -> Self {
        let mut history = self.history.clone();
        history.push(patch, action, self.pose.delta_to(&next, frame));
        RobotState {
            pose: next,
            history,
        }
    }
}

/// The recent log of a robot whose checkpoint averages its steps ([`Sampling`]): the poses at
/// its last log samples and the commands over them, from which each completed step's averaged
/// action and delta follow exactly as `collect`'s windows compute them. With
/// [`Sampling::SNAPSHOT`] a step is one sample and the log gives the plain delta.
#[derive(Debug, Clone, PartialEq)]
pub struct TickLog {
    sampling: Sampling,
    frame: DeltaFrame,
    /// The last `average + stride` poses, newest last.
    poses: VecDeque<Pose>,
    /// The last `average` commands, newest last (command `i` drove pose `i` to `i + 1`).
    commands: VecDeque<[f32; 2]>,
    /// Samples since the last completed step.
    since_step: usize,
}

impl TickLog {
    /// A robot at rest at `pose` since forever (what [`HistoryWindow::at_rest`] assumes),
    /// deltas in `frame`.
    pub fn at_rest(sampling: Sampling, frame: DeltaFrame, pose: Pose) -> TickLog {
        TickLog {
            sampling,
            frame,
            poses: std::iter::repeat_n(pose, sampling.average + sampling.stride).collect(),
            commands: std::iter::repeat_n([0.0; 2], sampling.average).collect(),
            since_step: 0,
        }
    }

    /// Log samples per model step.
    pub fn stride(&self) -> usize {
        self.sampling.stride
    }

    /// Records one log sample: `command` drove the robot to `pose`.
    pub fn sample(&mut self, command: [f32; 2], pose: Pose) {
        self.poses.pop_front();
        self.poses.push_back(pose);
        self.commands.pop_front();
        self.commands.push_back(command);
        self.since_step += 1;
    }

    /// At a step's end (after `stride` samples since the last): the averaged action into it
    /// and the averaged delta into it; errors elsewhere.
    pub fn step(&mut self) -> Result<([f32; 2], [f32; 6])> {
        if self.since_step != self.sampling.stride {
            return Err(Error::input(
                "log",
                format!(
                    "{} samples since the last step, a step is {}",
                    self.since_step, self.sampling.stride
                ),
            ));
        }
        self.since_step = 0;
        // Sample indices relative to this step's end, 0 the newest.
        let (np, nc) = (self.poses.len() as isize, self.commands.len() as isize);
        let pose = |i: isize| &self.poses[(np - 1 + i) as usize];
        let s = self.sampling.stride as isize;
        let delta = |i: isize, j: isize| pose(i - s).delta_to(pose(j - s), self.frame);
        // `delta_into(1)` ends at sample `stride`: shift so that it ends here.
        let d = self.sampling.delta_into(1, delta);
        let a = self
            .sampling
            .action_leaving(0, |i| self.commands[(nc - s + i) as usize]);
        Ok((a, d))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_slides_the_window() {
        let mut w = HistoryWindow::at_rest(3, &[0.0; 4]);
        w.push(&[1.0; 4], [1.0, 0.0], [1.0; 6]);
        w.push(&[2.0; 4], [2.0, 0.0], [2.0; 6]);
        assert_eq!(&w.patches[..4], &[0.0; 4]);
        assert_eq!(&w.patches[4..8], &[1.0; 4]);
        assert_eq!(&w.patches[8..], &[2.0; 4]);
        assert_eq!(w.actions, vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]);
        assert_eq!(w.deltas[2], [2.0; 6]);
        w.validate().unwrap();
        w.deltas[1][3] = f32::NAN;
        let e = w.validate().unwrap_err().to_string();
        assert!(e.contains("history.deltas") && e.contains("[1, 3]"), "{e}");
    }
}
