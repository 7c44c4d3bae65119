//! VertiFormer as MPPI's dynamics model (SPEC §7's rollout): the model chained `N/P` times per
//! candidate through the [`Engine`] (either backend), chunk 0 encoded once for all candidates,
//! predicted pose deltas de-normalised and integrated, terrain patches cut at the new poses,
//! and the history window slid forward by `P` steps.

use std::sync::Arc;
use std::time::Instant;

use crate::engine::Engine;
use crate::error::{Error, Result};
use crate::model::config::Stats;
use crate::model::io::{Futures, History};
use crate::planner::rollout::{RolloutModel, RolloutTiming};
use crate::planner::state::{HistoryWindow, RobotState};
use crate::world::patch::{PatchSpec, cut_patches};
use crate::world::pose::{DeltaFrame, Pose};
use crate::world::terrain::ElevationMap;

/// Physical units ↔ model units (SPEC §6), from the checkpoint's `vertiformer.stats`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normaliser {
    /// Pose delta scale (model delta × this = metres and radians).
    pub pose_scale: [f32; 6],
    /// Action mean.
    pub action_mean: [f32; 2],
    /// Action standard deviation.
    pub action_std: [f32; 2],
    /// Patch mean (after the clip to `[-1, 1]`).
    pub patch_mean: f32,
    /// Patch standard deviation.
    pub patch_std: f32,
}

impl Normaliser {
    /// From the statistics; absent fields are the identity. Zero or non-finite scales are
    /// errors naming the field.
    pub fn new(stats: &Stats) -> Result<Normaliser> {
        let n = Normaliser {
            pose_scale: stats.pose_diff_max.unwrap_or([1.0; 6]),
            action_mean: stats.action_mean.unwrap_or([0.0; 2]),
            action_std: stats.action_std.unwrap_or([1.0; 2]),
            patch_mean: stats.patch_mean.unwrap_or(0.0),
            patch_std: stats.patch_std.unwrap_or(1.0),
        };
        let scale_ok = |v: &f32| v.is_finite() && *v != 0.0;
        let bad = if !n.pose_scale.iter().all(scale_ok) {
            Some(("pose_diff_max", format!("{:?}", n.pose_scale)))
        } else if !n.action_std.iter().all(scale_ok) {
            Some(("action_std", format!("{:?}", n.action_std)))
        } else if !scale_ok(&n.patch_std) {
            Some(("patch_std", format!("{}", n.patch_std)))
        } else if !(n.action_mean.iter().all(|v| v.is_finite()) && n.patch_mean.is_finite()) {
            Some(("action_mean/patch_mean", "not finite".to_string()))
        } else {
            None
        };
        match bad {
            Some((field, v)) => Err(Error::config(
                format!("vertiformer.stats.{field}"),
                format!("{v}: scales must be finite and non-zero"),
            )),
            None => Ok(n),
        }
    }

    /// An action in model units (the resident `futures` kernel's twin).
    pub(crate) fn action(&self, u: [f32; 2]) -> [f32; 2] {
        [
            (u[0] - self.action_mean[0]) / self.action_std[0],
            (u[1] - self.action_mean[1]) / self.action_std[1],
        ]
    }

    /// A model action back in physical units.
    pub(crate) fn action_out(&self, u: &[f32]) -> [f32; 2] {
        [
            u[0] * self.action_std[0] + self.action_mean[0],
            u[1] * self.action_std[1] + self.action_mean[1],
        ]
    }

    /// A pose delta in model units, into `out` (6 values).
    pub(crate) fn delta_in(&self, d: &[f32; 6], out: &mut [f32]) {
        for i in 0..6 {
            out[i] = d[i] / self.pose_scale[i];
        }
    }

    /// A model pose delta back in metres and radians.
    pub(crate) fn delta_out(&self, d: &[f32]) -> [f32; 6] {
        std::array::from_fn(|i| d[i] * self.pose_scale[i])
    }

    /// A patch value in model units (the twin of the resident patch cut's `model_units`).
    pub(crate) fn patch(&self, p: f32) -> f32 {
        (p - self.patch_mean) / self.patch_std
    }
}

/// The model's inputs for `k` candidates' windows, in model units.
#[derive(Debug, Default)]
pub(crate) struct Windows {
    pub(crate) patches: Vec<f32>,
    pub(crate) actions: Vec<f32>,
    pub(crate) deltas: Vec<f32>,
}

impl Windows {
    /// The normalised window of one state (batch 1).
    pub(crate) fn of(w: &HistoryWindow, n: &Normaliser) -> Windows {
        let mut deltas = vec![0.0; w.len * 6];
        for (d, out) in w.deltas.iter().zip(deltas.chunks_mut(6)) {
            n.delta_in(d, out);
        }
        Windows {
            patches: w.patches.iter().map(|&p| n.patch(p)).collect(),
            actions: w.actions.iter().flat_map(|&u| n.action(u)).collect(),
            deltas,
        }
    }

    fn history(&self, batch: usize) -> History<'_> {
        History {
            batch,
            patches: &self.patches,
            actions: &self.actions,
            poses: &self.deltas,
        }
    }
}

/// VertiFormer behind the [`RolloutModel`] trait.
#[derive(Debug)]
pub struct EngineRollout {
    engine: Arc<Engine>,
    spec: PatchSpec,
    frame: DeltaFrame,
    norm: Normaliser,
    /// Whether the predicted roll and pitch changes move the integrated poses (`false`: the
    /// attitude ablation, [`EngineRollout::without_predicted_attitude`]).
    predicted_attitude: bool,
    /// Two `[K]`-candidate windows the chunks slide between, kept across cycles (6 MB each at
    /// K = 1000: allocating and faulting them in every chunk cost more than the slide).
    spares: [Windows; 2],
    /// The weight of the command `j` steps back in the model's action leaving a step
    /// ([`Sampling::action_taps`]: `[1]` for a snapshot checkpoint).
    taps: Vec<f32>,
}

impl EngineRollout {
    /// A rollout over `engine`, cutting patches as its checkpoint says (`vertiformer.patch`,
    /// [`Weights::patch`](crate::model::Weights::patch)), integrating deltas in `frame`.
    ///
    /// A checkpoint that averages its steps over several log samples (`vertiformer.sampling`,
    /// [`Sampling`]) is given, for each planned step, its commands blended with the ones before
    /// as its training windows blend them ([`Sampling::action_taps`]); its history must come from
    /// a [`TickLog`](crate::planner::TickLog) of the same sampling.
    pub fn new(engine: Arc<Engine>, frame: DeltaFrame) -> Result<Self> {
        let spec = engine.weights().patch;
        let norm = Normaliser::new(&engine.weights().stats)?;
        let sampling = engine.weights().sampling;
        let taps = sampling.action_taps();
        let t = engine.config().history_len;
        if taps.len() > t + 1 {
            return Err(Error::config(
                crate::model::sampling::SAMPLING_KEY,
                format!(
                    "{} averages over {} steps of commands, more than the {t} of history it keeps",
                    sampling.to_metadata(),
                    taps.len() - 1
                ),
            ));
        }
        Ok(EngineRollout {
            engine,
            spec,
            frame,
            norm,
            predicted_attitude: true,
            spares: Default::default(),
            taps,
        })
    }

    /// The weight of the command `j` steps back in the model's action leaving a step.
    pub fn taps(&self) -> &[f32] {
        &self.taps
    }

    /// The model's action (physical units) leaving planned step `g`, given the candidate's
    /// planned commands (`plan[0]` leaves the newest pose) and the executed ones in `history`.
    pub fn action_of(&self, history: &HistoryWindow, plan: &[[f32; 2]], g: usize) -> [f32; 2] {
        let mut u = [0.0f32; 2];
        for (j, w) in self.taps.iter().enumerate() {
            let c = if j <= g {
                plan[g - j]
            } else {
                history.commands[history.len + g - j]
            };
            u = [u[0] + w * c[0], u[1] + w * c[1]];
        }
        u
    }

    /// The commands whose blend is `actions` (what IKD and BC predict) after the executed
    /// ones in `history`: the inverse of [`Self::action_of`], each clamped by `clamp` before
    /// the next is solved for. A snapshot checkpoint's actions are its commands.
    pub fn commands_of(
        &self,
        history: &HistoryWindow,
        actions: &[[f32; 2]],
        clamp: impl Fn([f32; 2]) -> [f32; 2],
    ) -> Vec<[f32; 2]> {
        let mut plan: Vec<[f32; 2]> = Vec::with_capacity(actions.len());
        for (g, a) in actions.iter().enumerate() {
            plan.push([0.0; 2]);
            let rest = self.action_of(history, &plan, g);
            let w = self.taps[0];
            plan[g] = clamp([(a[0] - rest[0]) / w, (a[1] - rest[1]) / w]);
        }
        plan
    }

    /// The same rollout with the model's predicted roll and pitch changes dropped when its
    /// deltas are integrated: every candidate keeps the attitude it starts from, so the cost's
    /// roll and pitch terms see the current attitude carried forward (the ablation that shows
    /// what the predicted attitude is worth; the model's inputs are unchanged).
    pub fn without_predicted_attitude(mut self) -> Self {
        self.predicted_attitude = false;
        self
    }

    /// What turns a predicted delta into metres and radians: the normaliser's pose scale, with
    /// roll and pitch zeroed where [`EngineRollout::without_predicted_attitude`] dropped them
    /// (the CPU integration and the resident `integrate` kernel both take it).
    pub fn prediction_scale(&self) -> [f32; 6] {
        let mut scale = self.norm.pose_scale;
        if !self.predicted_attitude {
            scale[3] = 0.0;
            scale[4] = 0.0;
        }
        scale
    }

    /// The same rollout with other normalisation statistics than the checkpoint's.
    pub fn with_normaliser(mut self, norm: Normaliser) -> Self {
        self.norm = norm;
        self
    }

    /// The same rollout with the pose-delta scale replaced (for a checkpoint without
    /// `pose_diff_max`, or a robot whose per-step deltas differ from the training data's).
    pub fn with_pose_scale(self, pose_scale: [f32; 6]) -> Self {
        let norm = Normaliser {
            pose_scale,
            ..self.norm
        };
        self.with_normaliser(norm)
    }

    /// The normalisation in use.
    pub fn normaliser(&self) -> &Normaliser {
        &self.norm
    }

    /// The engine.
    pub fn engine(&self) -> &Arc<Engine> {
        &self.engine
    }

    /// The patch geometry.
    pub fn spec(&self) -> &PatchSpec {
        &self.spec
    }

    /// The frame the predicted deltas are integrated in.
    pub fn frame(&self) -> DeltaFrame {
        self.frame
    }

    /// Errors unless `state`'s history window has the model's `T` steps of `S×S` patches.
    pub(crate) fn check_window(&self, state: &RobotState) -> Result<()> {
        let cfg = self.engine.config();
        let (t, s) = (cfg.history_len, cfg.patch_size);
        if state.history.len != t || state.history.patch_size != s {
            return Err(Error::input(
                "state.history",
                format!(
                    "{} steps of {}×{} patches, the model takes {t} of {s}×{s}",
                    state.history.len, state.history.patch_size, state.history.patch_size
                ),
            ));
        }
        Ok(())
    }

    /// A robot standing still at `pose` for the model's whole history (the state a planner
    /// starts from when nothing earlier is known).
    pub fn state_at_rest(&self, map: &ElevationMap, pose: Pose) -> Result<RobotState> {
        let mut patch = vec![0.0; self.spec.size * self.spec.size];
        cut_patches(map, &[pose], &self.spec, &mut patch)?;
        Ok(RobotState {
            pose,
            history: HistoryWindow::at_rest(self.engine.config().history_len, &patch),
        })
    }

    /// The state after executing `action` and arriving at `next` (the patch cut there). For a
    /// checkpoint that averages its steps, `next` is taken as the model's own (averaged)
    /// prediction, as `plan --dynamics model` closes the loop: a robot's real poses go through
    /// a [`TickLog`](crate::planner::TickLog) instead.
    pub fn advance(
        &self,
        map: &ElevationMap,
        state: &RobotState,
        action: [f32; 2],
        next: Pose,
    ) -> Result<RobotState> {
        let mut patch = vec![0.0; self.spec.size * self.spec.size];
        cut_patches(map, &[next], &self.spec, &mut patch)?;
        let mut history = state.history.clone();
        let blended = self.action_of(&state.history, &[action], 0);
        history.push_step(
            &patch,
            blended,
            state.pose.delta_to(&next, self.frame),
            action,
        );
        Ok(RobotState {
            pose: next,
            history,
        })
    }
}

impl RolloutModel for EngineRollout {
    fn rollout(
        &mut self,
        map: &ElevationMap,
        state: &RobotState,
        controls: &[[f32; 2]],
        k: usize,
        horizon: usize,
        out: &mut Vec<Pose>,
    ) -> Result<RolloutTiming> {
        let cfg = *self.engine.config();
        let (p, s) = (cfg.pred_len, cfg.patch_size);
        let ss = s * s;
        self.check_window(state)?;
        if controls.len() != k * horizon || k == 0 || !horizon.is_multiple_of(p) {
            return Err(Error::input(
                "controls",
                format!(
                    "{} steps for {k} candidates of {horizon} (a multiple of P = {p})",
                    controls.len()
                ),
            ));
        }
        let mut timing = RolloutTiming::default();
        let mut clock = Instant::now();
        let mut lap = |slot: &mut f64| {
            let now = Instant::now();
            *slot += (now - clock).as_secs_f64() * 1e3;
            clock = now;
        };
        out.clear();
        out.resize(k * horizon, Pose::default());
        let mut current = vec![state.pose; k];
        let mut dead = vec![false; k];
        let shared = Windows::of(&state.history, &self.norm);
        let mut bufs = std::mem::take(&mut self.spares);
        // Which window the next encode reads: `None` the shared one, else `bufs[i]`.
        let mut cur: Option<usize> = None;
        let mut futures = vec![0.0; k * p * 2];
        let mut new_poses = vec![Pose::default(); k * p];
        let mut new_patches = vec![0.0; k * p * ss];
        lap(&mut timing.other_ms);
        let mut ctx = self.engine.encode(&shared.history(1))?;
        lap(&mut timing.encode_ms);
        for c in 0..horizon / p {
            for (kk, f) in futures.chunks_mut(p * 2).enumerate() {
                let plan = &controls[kk * horizon..(kk + 1) * horizon];
                for j in 0..p {
                    let u = self
                        .norm
                        .action(self.action_of(&state.history, plan, c * p + j));
                    f[j * 2..j * 2 + 2].copy_from_slice(&u);
                }
            }
            lap(&mut timing.other_ms);
            let futs = Futures {
                actions: Some(&futures),
                poses: None,
            };
            let pred = self.engine.decode_lenient(&ctx, &futs, k)?;
            lap(&mut timing.decode_ms);
            let last = c + 1 == horizon / p;
            let at = Chunk {
                p,
                horizon,
                chunk: c,
                start: state.pose,
            };
            let predicted = Normaliser {
                pose_scale: self.prediction_scale(),
                ..self.norm
            };
            integrate_chunk(
                &predicted,
                self.frame,
                at,
                &pred.poses,
                (&mut current, &mut dead),
                (out, &mut new_poses),
            );
            if last {
                lap(&mut timing.other_ms);
                break;
            }
            lap(&mut timing.other_ms);
            cut_patches(map, &new_poses, &self.spec, &mut new_patches)?;
            lap(&mut timing.patches_ms);
            new_patches
                .iter_mut()
                .for_each(|v| *v = self.norm.patch(*v));
            let (first, second) = bufs.split_at_mut(1);
            let (src, dst, next) = match cur {
                None => (&shared, &mut first[0], 0),
                Some(0) => (&first[0], &mut second[0], 1),
                Some(_) => (&second[0], &mut first[0], 0),
            };
            let slid = Slide {
                k,
                shared: c == 0,
                patches: &new_patches,
                deltas: &pred.poses,
                actions: &futures,
                dead: &dead,
            };
            slide_windows((cfg.history_len, p, ss), src, dst, &slid);
            cur = Some(next);
            lap(&mut timing.other_ms);
            ctx = self.engine.encode(&bufs[next].history(k))?;
            lap(&mut timing.encode_ms);
        }
        self.spares = bufs;
        Ok(timing)
    }

    /// The engine's forward for `k` candidates ([`crate::budget::forward_bytes`]) plus what the
    /// rollout keeps per candidate: two history windows to slide between, the new patches,
    /// futures and poses of a chunk, and the current pose.
    fn memory_bytes(&self, k: usize, _horizon: usize) -> u64 {
        let cfg = self.engine.config();
        let (t, p, ss) = (
            cfg.history_len,
            cfg.pred_len,
            cfg.patch_size * cfg.patch_size,
        );
        let window = t * ss + 8 * t;
        let per_candidate = 2 * window + p * ss + 2 * p + 6 * p + 6;
        crate::budget::forward_bytes(cfg, k).saturating_add(crate::budget::product(&[
            k,
            per_candidate,
            4,
        ]))
    }

    fn chunk(&self) -> usize {
        self.engine.config().pred_len
    }

    fn describe(&self) -> String {
        format!(
            "VertiFormer on {} ({})",
            self.engine.backend(),
            self.engine.adapter()
        )
    }
}

/// Where one chunk's poses go: `P` steps per chunk, `N` per candidate, this chunk's index and
/// the pose the rollouts start from.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Chunk {
    pub(crate) p: usize,
    pub(crate) horizon: usize,
    pub(crate) chunk: usize,
    pub(crate) start: Pose,
}

/// One chunk's predicted deltas (`[K·P, 6]`, model units) de-normalised and integrated from each
/// candidate's `current` pose into its `[N]` trajectory in `out` (the CPU twin of the resident
/// `integrate` kernel). A candidate whose pose goes non-finite is `dead` from there on: its
/// poses are NaN, so its cost is, and the poses its next patches are cut at (`cut_at`, `[K·P]`)
/// are the start pose, so the other candidates' inputs stay finite.
pub(crate) fn integrate_chunk(
    norm: &Normaliser,
    frame: DeltaFrame,
    at: Chunk,
    deltas: &[f32],
    (current, dead): (&mut [Pose], &mut [bool]),
    (out, cut_at): (&mut [Pose], &mut [Pose]),
) {
    let Chunk {
        p,
        horizon,
        chunk: c,
        start,
    } = at;
    for (kk, (pose, dead)) in current.iter_mut().zip(dead.iter_mut()).enumerate() {
        for j in 0..p {
            let row = &deltas[(kk * p + j) * 6..(kk * p + j + 1) * 6];
            let next = pose.integrate(norm.delta_out(row), frame);
            *dead |= !next.is_finite();
            *pose = if *dead {
                Pose::from_array([f32::NAN; 6])
            } else {
                next
            };
            out[kk * horizon + c * p + j] = *pose;
            cut_at[kk * p + j] = if *dead { start } else { *pose };
        }
    }
}

/// Writes into `w` the windows after one chunk (`T` slots, chunk `P`, `S²` values per patch):
/// each candidate's last `T − P` steps of `old` (the shared window's when `shared`), then the
/// `P` new steps: patch cut at the new pose, the action that led there, the predicted delta (all
/// in model units); a dead candidate's deltas are zeroed. The CPU twin of the resident `slide`
/// kernel.
pub(crate) fn slide_windows(
    (t, p, ss): (usize, usize, usize),
    old: &Windows,
    w: &mut Windows,
    new: &Slide<'_>,
) {
    let k = new.k;
    let keep = t.saturating_sub(p);
    let fresh = t - keep;
    // Every value is overwritten below: resizing only allocates on first use.
    w.patches.resize(k * t * ss, 0.0);
    w.actions.resize(k * t * 2, 0.0);
    w.deltas.resize(k * t * 6, 0.0);
    // One candidate's window of one input: its last `keep` steps, then the fresh ones.
    let slide = |dst: &mut [f32], prev: &[f32], add: &[f32], kk: usize, width: usize| {
        let o = if new.shared { 0 } else { kk };
        let dst = &mut dst[kk * t * width..(kk + 1) * t * width];
        let prev = &prev[o * t * width..(o + 1) * t * width];
        dst[..keep * width].copy_from_slice(&prev[(t - keep) * width..]);
        let add = &add[kk * p * width..(kk + 1) * p * width];
        dst[keep * width..].copy_from_slice(&add[(p - fresh) * width..]);
    };
    for (kk, &dead) in new.dead.iter().enumerate().take(k) {
        slide(&mut w.patches, &old.patches, new.patches, kk, ss);
        slide(&mut w.actions, &old.actions, new.actions, kk, 2);
        slide(&mut w.deltas, &old.deltas, new.deltas, kk, 6);
        if dead {
            w.deltas[kk * t * 6..(kk + 1) * t * 6].fill(0.0);
        }
    }
}

/// One chunk's new steps for [`slide_windows`] (model units).
pub(crate) struct Slide<'a> {
    /// Candidates.
    pub(crate) k: usize,
    /// Whether the old window is the shared batch-1 one.
    pub(crate) shared: bool,
    /// `[K, P, S, S]` patches cut at the new poses.
    pub(crate) patches: &'a [f32],
    /// `[K, P, 6]` predicted deltas.
    pub(crate) deltas: &'a [f32],
    /// `[K, P, 2]` the actions that led there.
    pub(crate) actions: &'a [f32],
    /// Candidates whose prediction went non-finite.
    pub(crate) dead: &'a [bool],
}

/// What the model says when asked directly for actions (IKD, BC) for one robot.
#[derive(Debug, Clone, PartialEq)]
pub struct DirectStep {
    /// The `P` predicted actions in physical units, clamped by the caller's limits later.
    pub actions: Vec<[f32; 2]>,
    /// The `P` poses the model expects: the desired ones for IKD, its own prediction for BC.
    pub poses: Vec<Pose>,
}

impl EngineRollout {
    /// Inverse kinodynamics: the `P` actions that take the robot from `state` through the
    /// `P` desired poses (absolute, world frame; deltas are formed between consecutive ones).
    pub fn ikd(&self, state: &RobotState, desired: &[Pose]) -> Result<DirectStep> {
        let p = self.engine.config().pred_len;
        if desired.len() != p {
            return Err(Error::input(
                "desired poses",
                format!("{} given, the model takes P = {p}", desired.len()),
            ));
        }
        if let Some(i) = desired.iter().position(|d| !d.is_finite()) {
            return Err(Error::input(
                "desired poses",
                format!("pose {i} is not finite"),
            ));
        }
        let mut deltas = vec![0.0; p * 6];
        let mut prev = state.pose;
        for (d, out) in desired.iter().zip(deltas.chunks_mut(6)) {
            self.norm.delta_in(&prev.delta_to(d, self.frame), out);
            prev = *d;
        }
        let pred = self.direct(state, Some(&deltas))?;
        Ok(DirectStep {
            actions: self.actions_out(&pred.actions),
            poses: desired.to_vec(),
        })
    }

    /// Behaviour cloning: the model predicts both the next `P` actions and poses from the
    /// history alone.
    pub fn bc(&self, state: &RobotState) -> Result<DirectStep> {
        let pred = self.direct(state, None)?;
        let mut pose = state.pose;
        let poses = pred
            .poses
            .chunks(6)
            .map(|d| {
                pose = pose.integrate(self.norm.delta_out(d), self.frame);
                pose
            })
            .collect();
        Ok(DirectStep {
            actions: self.actions_out(&pred.actions),
            poses,
        })
    }

    fn direct(
        &self,
        state: &RobotState,
        poses: Option<&[f32]>,
    ) -> Result<crate::model::io::Prediction> {
        state.history.validate()?;
        let windows = Windows::of(&state.history, &self.norm);
        let futures = Futures {
            actions: None,
            poses,
        };
        self.engine.forward(&windows.history(1), &futures)
    }

    fn actions_out(&self, a: &[f32]) -> Vec<[f32; 2]> {
        a.chunks(2).map(|u| self.norm.action_out(u)).collect()
    }
}
