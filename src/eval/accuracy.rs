//! Open-loop accuracy on held-out driving data (`vertiformer accuracy`): the paper's FKD error
//! rate, IKD action error and BC errors, for the model and for two baselines that learn
//! nothing (constant velocity and the unicycle model).
//!
//! The paper's error rate (its FKD table: VertiFormer 0.495, TAL 0.528), as the reference
//! computes it: for each axis X, Y, Z and each predicted step, the mean over the samples of
//! |predicted − true| pose delta divided by the mean over the same samples of |true| pose
//! delta; averaged over the `P` steps, then over the three axes. It is scale-free per axis
//! and so the same in model units and in metres.

use serde::Serialize;

use crate::collect::{Dataset, Window};
use crate::engine::Engine;
use crate::error::{Error, Result};
use crate::model::{Futures, History, Sampling};
use crate::planner::Normaliser;
use crate::world::{DeltaFrame, MODEL_STEP, Pose};

/// Samples per model forward.
const BATCH: usize = 256;

/// Who predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Predictor {
    /// The checkpoint.
    Model,
    /// Repeat the newest pose delta (FKD) and the newest action (IKD).
    ConstantVelocity,
    /// The unicycle model: future actions integrated (FKD, height and attitude unchanged), or
    /// desired deltas inverted into speed and turn rate (IKD). No BC.
    Kinematic,
}

impl Predictor {
    /// `model`, `constant-velocity` or `kinematic`.
    pub fn name(self) -> &'static str {
        match self {
            Predictor::Model => "model",
            Predictor::ConstantVelocity => "constant-velocity",
            Predictor::Kinematic => "kinematic",
        }
    }
}

/// One predictor's row.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Accuracy {
    /// The predictor's name.
    pub predictor: &'static str,
    /// Windows scored.
    pub samples: usize,
    /// The paper's FKD error rate (mean of the three axes).
    pub fkd_error_rate: f32,
    /// Its X, Y, Z parts.
    pub fkd_error_rate_xyz: [f32; 3],
    /// The same relative error of the roll, pitch and yaw deltas (not part of the paper's
    /// figure; 1.0 is what predicting no change scores). The planner's roll and pitch cost
    /// terms are only as informative as the first two.
    pub fkd_error_rate_rpy: [f32; 3],
    /// Mean |predicted − true| X, Y, Z delta over the axes and steps (m).
    pub fkd_xyz_error: f32,
    /// Mean distance between the predicted and true position after the `P` steps (m).
    pub fkd_final_position_error: f32,
    /// Mean |predicted − true| action of IKD: linear (m/s), angular (rad/s).
    pub ikd_action_error: Option<[f32; 2]>,
    /// The error rate of BC's poses (no futures given).
    pub bc_error_rate: Option<f32>,
    /// Mean |predicted − true| action of BC: linear, angular.
    pub bc_action_error: Option<[f32; 2]>,
}

/// Accumulates the error rate's sums and the action errors.
#[derive(Debug, Clone)]
struct Tally {
    p: usize,
    /// Per step and component (x, y, z, roll, pitch, yaw): Σ|error|, Σ|true|.
    err: Vec<[f64; 6]>,
    truth: Vec<[f64; 6]>,
    /// Σ final position error.
    final_err: f64,
    /// Σ |action error| per component, and the number of actions.
    action: [f64; 2],
    actions: usize,
    samples: usize,
}

impl Tally {
    fn new(p: usize) -> Tally {
        Tally {
            p,
            err: vec![[0.0; 6]; p],
            truth: vec![[0.0; 6]; p],
            final_err: 0.0,
            action: [0.0; 2],
            actions: 0,
            samples: 0,
        }
    }

    fn poses(&mut self, pred: &[[f32; 6]], truth: &[[f32; 6]]) {
        let integrate = |ds: &[[f32; 6]]| {
            ds.iter().fold(Pose::planar(0.0, 0.0, 0.0, 0.0), |p, d| {
                p.integrate(*d, DeltaFrame::Body)
            })
        };
        for k in 0..self.p {
            for a in 0..6 {
                self.err[k][a] += f64::from((pred[k][a] - truth[k][a]).abs());
                self.truth[k][a] += f64::from(truth[k][a].abs());
            }
        }
        let (a, b) = (integrate(pred), integrate(truth));
        self.final_err += f64::from((a.x - b.x).hypot(a.y - b.y).hypot(a.z - b.z));
        self.samples += 1;
    }

    fn actions(&mut self, pred: &[[f32; 2]], truth: &[[f32; 2]]) {
        for (u, v) in pred.iter().zip(truth) {
            for c in 0..2 {
                self.action[c] += f64::from((u[c] - v[c]).abs());
            }
            self.actions += 1;
        }
    }

    /// Component `a`'s error rate: per step Σ|error| / Σ|true| (0 / 0 counts as 0), averaged
    /// over the steps.
    fn rate_of(&self, a: usize) -> f32 {
        let per_step: f64 = (0..self.p)
            .map(|k| self.err[k][a] / self.truth[k][a].max(1e-12))
            .sum();
        (per_step / self.p as f64) as f32
    }

    fn rate_xyz(&self) -> [f32; 3] {
        std::array::from_fn(|a| self.rate_of(a))
    }

    fn rate_rpy(&self) -> [f32; 3] {
        std::array::from_fn(|a| self.rate_of(3 + a))
    }

    fn rate(&self) -> f32 {
        self.rate_xyz().iter().sum::<f32>() / 3.0
    }

    fn xyz_error(&self) -> f32 {
        let sum: f64 = self.err.iter().flat_map(|e| &e[..3]).sum();
        (sum / (3 * self.p * self.samples.max(1)) as f64) as f32
    }

    fn action_error(&self) -> [f32; 2] {
        self.action.map(|s| (s / self.actions.max(1) as f64) as f32)
    }
}

/// The accuracy of each of `predictors` on every window of `data` (history `T` and horizon `P`
/// of `engine`'s configuration, or 6 and 3 without one), every predictor on the same windows,
/// each step averaged as `engine` was trained ([`Sampling`]; snapshots without one).
/// [`Predictor::Model`] needs `engine`, whose patches must be cut as the data's were (the same
/// [`PatchSpec`]).
pub fn accuracy(
    data: &Dataset,
    engine: Option<&Engine>,
    predictors: &[Predictor],
) -> Result<Vec<Accuracy>> {
    let (t, p) = engine.map_or((6, 3), |e| (e.config().history_len, e.config().pred_len));
    if let Some(e) = engine
        && e.weights().patch != data.patch
    {
        return Err(Error::input(
            "--data",
            format!(
                "patches cut as {:?}, the model was trained on {:?} (its vertiformer.patch): \
                 its accuracy on them would not be its own",
                data.patch,
                e.weights().patch
            ),
        ));
    }
    let sampling = engine.map_or(Sampling::SNAPSHOT, |e| e.weights().sampling);
    let mut windows: Vec<Window> = Vec::new();
    for e in &data.episodes {
        windows.extend(data.windows(e, t, p, sampling)?);
    }
    if windows.is_empty() {
        return Err(Error::input(
            "--data",
            format!("no episode is long enough for a window of {t} past and {p} future steps"),
        ));
    }
    predictors
        .iter()
        .map(|&who| {
            let (fkd, ikd, bc) = match who {
                Predictor::Model => {
                    let engine = engine.ok_or_else(|| {
                        Error::input("--weights", "the model predictor needs a checkpoint")
                    })?;
                    model_tallies(engine, &windows, p)?
                }
                Predictor::ConstantVelocity => constant_velocity(&windows, p),
                Predictor::Kinematic => kinematic(&windows, p),
            };
            Ok(Accuracy {
                predictor: who.name(),
                samples: fkd.samples,
                fkd_error_rate: fkd.rate(),
                fkd_error_rate_xyz: fkd.rate_xyz(),
                fkd_error_rate_rpy: fkd.rate_rpy(),
                fkd_xyz_error: fkd.xyz_error(),
                fkd_final_position_error: (fkd.final_err / fkd.samples.max(1) as f64) as f32,
                ikd_action_error: ikd.map(|t| t.action_error()),
                bc_error_rate: bc.as_ref().map(Tally::rate),
                bc_action_error: bc.as_ref().map(Tally::action_error),
            })
        })
        .collect()
}

type Tallies = (Tally, Option<Tally>, Option<Tally>);

fn constant_velocity(windows: &[Window], p: usize) -> Tallies {
    let (mut fkd, mut ikd) = (Tally::new(p), Tally::new(p));
    for w in windows {
        let last = *w.deltas.last().expect("T ≥ 1");
        let u = *w.actions.last().expect("T ≥ 1");
        fkd.poses(&vec![last; p], &w.future_deltas);
        ikd.actions(&vec![u; p], &w.future_actions);
    }
    let mut bc = fkd.clone();
    bc.action = ikd.action;
    bc.actions = ikd.actions;
    (fkd, Some(ikd), Some(bc))
}

fn kinematic(windows: &[Window], p: usize) -> Tallies {
    let (mut fkd, mut ikd) = (Tally::new(p), Tally::new(p));
    for w in windows {
        let pred: Vec<[f32; 6]> = w
            .future_actions
            .iter()
            .map(|u| {
                let (s, c) = (0.5 * u[1] * MODEL_STEP).sin_cos();
                [
                    u[0] * MODEL_STEP * c,
                    u[0] * MODEL_STEP * s,
                    0.0,
                    0.0,
                    0.0,
                    u[1] * MODEL_STEP,
                ]
            })
            .collect();
        fkd.poses(&pred, &w.future_deltas);
        let inverse: Vec<[f32; 2]> = w
            .future_deltas
            .iter()
            .map(|d| {
                [
                    d[0].hypot(d[1]).copysign(d[0]) / MODEL_STEP,
                    d[5] / MODEL_STEP,
                ]
            })
            .collect();
        ikd.actions(&inverse, &w.future_actions);
    }
    (fkd, Some(ikd), None)
}

fn model_tallies(engine: &Engine, windows: &[Window], p: usize) -> Result<Tallies> {
    let n = Normaliser::new(&engine.weights().stats)?;
    let (mut fkd, mut ikd, mut bc) = (Tally::new(p), Tally::new(p), Tally::new(p));
    let actions_in = |us: &[[f32; 2]], out: &mut Vec<f32>| {
        out.extend(us.iter().flat_map(|&u| n.action(u)));
    };
    let deltas_in = |ds: &[[f32; 6]], out: &mut Vec<f32>| {
        for d in ds {
            let at = out.len();
            out.resize(at + 6, 0.0);
            n.delta_in(d, &mut out[at..]);
        }
    };
    for chunk in windows.chunks(BATCH) {
        let b = chunk.len();
        let (mut patches, mut actions, mut deltas, mut fa, mut fp) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for w in chunk {
            patches.extend(w.patches.iter().map(|&v| n.patch(v)));
            actions_in(&w.actions, &mut actions);
            deltas_in(&w.deltas, &mut deltas);
            actions_in(&w.future_actions, &mut fa);
            deltas_in(&w.future_deltas, &mut fp);
        }
        let history = History {
            batch: b,
            patches: &patches,
            actions: &actions,
            poses: &deltas,
        };
        let ctx = engine.encode(&history)?;
        let decode = |actions: Option<&[f32]>, poses: Option<&[f32]>| {
            engine.decode(&ctx, &Futures { actions, poses }, b)
        };
        let poses_out =
            |v: &[f32]| -> Vec<[f32; 6]> { v.chunks(6).map(|d| n.delta_out(d)).collect() };
        let actions_out =
            |v: &[f32]| -> Vec<[f32; 2]> { v.chunks(2).map(|u| n.action_out(u)).collect() };
        let f = decode(Some(&fa), None)?;
        let i = decode(None, Some(&fp))?;
        let c = decode(None, None)?;
        for (k, w) in chunk.iter().enumerate() {
            let (poses, acts) = (k * p * 6..(k + 1) * p * 6, k * p * 2..(k + 1) * p * 2);
            fkd.poses(&poses_out(&f.poses[poses.clone()]), &w.future_deltas);
            ikd.actions(&actions_out(&i.actions[acts.clone()]), &w.future_actions);
            bc.poses(&poses_out(&c.poses[poses]), &w.future_deltas);
            bc.actions(&actions_out(&c.actions[acts]), &w.future_actions);
        }
    }
    Ok((fkd, Some(ikd), Some(bc)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::collect::{Episode, EpisodeInfo};
    use crate::sim::Event;
    use crate::world::PatchSpec;

    /// A robot driving a circle at constant speed and turn rate.
    fn circle(n: usize) -> Dataset {
        let (v, w) = (0.6f32, 0.5f32);
        let mut pose = Pose::planar(0.0, 0.0, 0.0, 0.0);
        let mut poses = vec![pose];
        for _ in 1..n {
            let mid = pose.yaw + 0.5 * w * MODEL_STEP;
            pose = Pose::planar(
                pose.x + v * MODEL_STEP * mid.cos(),
                pose.y + v * MODEL_STEP * mid.sin(),
                0.0,
                pose.yaw + w * MODEL_STEP,
            );
            poses.push(pose);
        }
        Dataset {
            patch: PatchSpec::centred(2),
            episodes: vec![Episode {
                info: EpisodeInfo {
                    name: "c".into(),
                    terrain: "flat".into(),
                    seed: 0,
                    extent: 4.0,
                    relief: 0.0,
                    event: Event::Timeout,
                },
                stride: 1,
                poses,
                actions: vec![[v, w]; n],
                patches: vec![0.0; n * 4],
            }],
        }
    }

    #[test]
    fn baselines_are_exact_on_a_constant_turn_and_the_rate_is_relative() {
        let rows = accuracy(
            &circle(40),
            None,
            &[Predictor::ConstantVelocity, Predictor::Kinematic],
        )
        .unwrap();
        for r in &rows {
            assert_eq!(r.samples, 40 - 6 - 3);
            // x and y exact to rounding; z never moves (0 / 0 counts as 0).
            assert!(r.fkd_error_rate < 1e-4, "{r:?}");
            assert!(r.fkd_final_position_error < 1e-4, "{r:?}");
            let [dv, dw] = r.ikd_action_error.unwrap();
            assert!(dv < 1e-4 && dw < 1e-4, "{r:?}");
        }
        assert_eq!(rows[1].bc_error_rate, None);
    }

    #[test]
    fn the_error_rate_follows_its_definition() {
        let mut t = Tally::new(1);
        // Truth x deltas 1 and 3, predictions 2 and 2: Σ|err| = 2, Σ|true| = 4 → 0.5. Pitch:
        // truth 0.1 and -0.1, predicted 0 (no change) → 1.0. Roll never moves (0 / 0 → 0).
        t.poses(
            &[[2.0, 1.0, 1.0, 0.0, 0.0, 0.5]],
            &[[1.0, 1.0, 1.0, 0.0, 0.1, 0.5]],
        );
        t.poses(
            &[[2.0, 1.0, 1.0, 0.0, 0.0, 0.5]],
            &[[3.0, 1.0, 1.0, 0.0, -0.1, 0.25]],
        );
        assert_eq!(t.rate_xyz(), [0.5, 0.0, 0.0]);
        // Yaw: Σ|err| = 0.25, Σ|true| = 0.75.
        let [roll, pitch, yaw] = t.rate_rpy();
        assert_eq!((roll, pitch), (0.0, 1.0));
        assert!((yaw - 1.0 / 3.0).abs() < 1e-7, "{yaw}");
        assert!((t.rate() - 0.5 / 3.0).abs() < 1e-7);
        assert!((t.xyz_error() - 2.0 / 6.0).abs() < 1e-7);
    }
}
