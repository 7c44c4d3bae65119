//! Model predictive path integral control (SPEC §7): seeded Gaussian sampling around a
//! warm-started nominal control sequence, rollouts through any [`RolloutModel`], costs,
//! importance weights with the minimum-cost shift, and the weighted update.

use std::sync::Arc;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::error::{Error, Result};
use crate::planner::cost::{Cost, CostContext};
use crate::planner::problem::Problem;
use crate::planner::residency::Residency;
use crate::planner::rollout::{RolloutModel, RolloutTiming};
use crate::planner::state::RobotState;
use crate::world::pose::Pose;
use crate::world::terrain::ElevationMap;

/// The longest horizon [`MppiParams::validate`] accepts, in model steps: 180, a minute at the
/// model's 3 Hz and ten times the paper's 6 s. VertiFormer is chained `N/P` times per candidate,
/// each chain fed its own predictions, so the error compounds and a minute ahead the rollout
/// says nothing; and a cycle's time and memory grow linearly with `N` (`--horizon 999999`
/// would run for hours on one cycle).
pub const MAX_HORIZON: usize = 180;

/// MPPI's parameters; the defaults are the paper's cycle (SPEC §7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MppiParams {
    /// Candidates per cycle `K`.
    pub samples: usize,
    /// Steps per candidate `N` (a multiple of the model's chunk `P`).
    pub horizon: usize,
    /// Temperature `λ` of the importance weights, relative to the candidates' median excess
    /// cost ([`importance_weights`]); 0 takes the best candidate.
    pub lambda: f32,
    /// Standard deviation of the sampling noise per control `(linear m/s, angular rad/s)`.
    pub sigma: [f32; 2],
    /// Lower control limits.
    pub u_min: [f32; 2],
    /// Upper control limits.
    pub u_max: [f32; 2],
    /// Seed of the sampling noise; cycle `c` draws from stream `c` of this seed.
    pub seed: u64,
    /// Whether [`Plan::candidates`] is filled (on the GPU this costs a readback).
    pub keep_trajectories: bool,
}

impl Default for MppiParams {
    /// K = 1000, N = 18 (6 s at 3 Hz), λ = 0.1 (relative: tuned on `plan`'s default world
    /// with the bundled model, an effective sample size of about 10 to 70 of the 1000), σ =
    /// (0.3 m/s, 0.6 rad/s), v ∈ [−0.5, 1] m/s (reversing allowed: a car-like robot that
    /// arrives beside its goal at the wrong heading backs up and turns instead of circling at
    /// the goal's edge), ω ∈ [−1, 1] rad/s, seed 0.
    fn default() -> Self {
        MppiParams {
            samples: 1000,
            horizon: 18,
            lambda: 0.1,
            sigma: [0.3, 0.6],
            u_min: [-0.5, -1.0],
            u_max: [1.0, 1.0],
            seed: 0,
            keep_trajectories: false,
        }
    }
}

impl MppiParams {
    /// Checks every field; `chunk` is the model's steps per call. The horizon must be at most
    /// [`MAX_HORIZON`], and the planner's `[K, N]` buffers ([`MppiParams::memory_bytes`]) must
    /// fit the memory budget ([`crate::budget`]).
    pub fn validate(&self, chunk: usize) -> Result<()> {
        if self.samples == 0 {
            return Err(Error::input("samples", "must be at least 1"));
        }
        if self.horizon == 0 || !self.horizon.is_multiple_of(chunk.max(1)) {
            return Err(Error::input(
                "horizon",
                format!(
                    "{} steps is not a positive multiple of the model's {chunk} steps per call",
                    self.horizon
                ),
            ));
        }
        if self.horizon > MAX_HORIZON {
            return Err(Error::input(
                "horizon",
                format!(
                    "{} steps is more than {MAX_HORIZON} ({} s at 3 Hz): the model would be \
                     chained {} times per candidate on its own predictions, far past where they \
                     mean anything, and every cycle would take that much longer",
                    self.horizon,
                    MAX_HORIZON / 3,
                    self.horizon / chunk.max(1)
                ),
            ));
        }
        crate::budget::check(
            "samples",
            &format!(
                "the planner's buffers for K = {} candidates of N = {} steps",
                self.samples, self.horizon
            ),
            self.memory_bytes(),
        )?;
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return Err(Error::input(
                "lambda",
                format!("{} is not ≥ 0", self.lambda),
            ));
        }
        for i in 0..2 {
            if !(self.sigma[i].is_finite() && self.sigma[i] >= 0.0) {
                return Err(Error::input(
                    "sigma",
                    format!("{:?} is not ≥ 0", self.sigma),
                ));
            }
            if !(self.u_min[i].is_finite()
                && self.u_max[i].is_finite()
                && self.u_min[i] <= self.u_max[i])
            {
                return Err(Error::input(
                    "u_min/u_max",
                    format!("{:?}..{:?} is not a range", self.u_min, self.u_max),
                ));
            }
        }
        Ok(())
    }

    /// An estimate of the bytes a planner's own buffers take per cycle: the `[K, N]` noise,
    /// candidate controls and poses (and their copies in [`Plan::candidates`] when
    /// [`MppiParams::keep_trajectories`] is set), and the `[K]` costs and weights. What the
    /// rollout model allocates comes on top ([`RolloutModel::memory_bytes`]).
    pub fn memory_bytes(&self) -> u64 {
        let control = std::mem::size_of::<[f32; 2]>();
        let pose = std::mem::size_of::<Pose>();
        let kept = if self.keep_trajectories {
            control + pose
        } else {
            0
        };
        let per_step = 2 * control + pose + kept;
        crate::budget::product(&[self.samples, self.horizon, per_step])
            .saturating_add(crate::budget::product(&[self.samples, 3, 4]))
    }

    /// `u` clamped to the limits.
    pub fn clamp(&self, u: [f32; 2]) -> [f32; 2] {
        [
            u[0].clamp(self.u_min[0], self.u_max[0]),
            u[1].clamp(self.u_min[1], self.u_max[1]),
        ]
    }
}

/// The `[K, N]` noise of cycle `cycle`: standard normals from stream `cycle` of `seed`, scaled
/// by `sigma`. Candidate 0 of a cycle with `K > 1` is the nominal sequence itself: its noise
/// is zero (drawn and discarded, so the other candidates' noise does not depend on it).
pub fn sample_noise(seed: u64, cycle: u64, k: usize, n: usize, sigma: [f32; 2]) -> Vec<[f32; 2]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(cycle);
    let mut draw = || -> f32 { StandardNormal.sample(&mut rng) };
    let mut noise: Vec<[f32; 2]> = (0..k * n)
        .map(|_| [draw() * sigma[0], draw() * sigma[1]])
        .collect();
    if k > 1 {
        noise[..n].fill([0.0; 2]);
    }
    noise
}

/// Candidates the spread of the costs is taken over: the first ones. Candidates are drawn
/// alike, so they are a sample of all, and a GPU finds their median by counting ranks in
/// `O(n²)`, which stays cheap for this many.
pub const SPREAD_SAMPLE: usize = 1024;

/// The temperature of [`importance_weights`]: `λ · (median S − min S)`, the median taken over
/// the finite costs among the first [`SPREAD_SAMPLE`] candidates (the lower median of an even
/// count), `min` the lowest finite cost of all. The median, not the mean, because the mean
/// follows the few candidates that run into a wall or off the map (costs many times the rest).
/// 0 when no sampled cost is finite.
pub fn temperature(costs: &[f32], lambda: f32, min: f32) -> f32 {
    let mut sample: Vec<f32> = costs
        .iter()
        .take(SPREAD_SAMPLE)
        .copied()
        .filter(|c| c.is_finite())
        .collect();
    if sample.is_empty() {
        return 0.0;
    }
    let m = (sample.len() - 1) / 2;
    let (_, median, _) = sample.select_nth_unstable_by(m, f32::total_cmp);
    lambda * (*median - min)
}

/// Importance weights `w_k = exp(−(S_k − min S) / T) / Σ`, into `w`, with the temperature
/// `T = λ · (median S − min S)` ([`temperature`]): `λ` is relative to how much the candidates
/// differ, so the same `λ` keeps a similar spread of weight whether costs are in the tens or
/// the thousands (with an absolute `λ` = 1 against costs in the hundreds, every cycle put all
/// weight on one candidate). At `λ` = 1 the median candidate weighs `1/e` of the best.
/// Candidates with a NaN or infinite cost get weight 0; `λ = 0`, or a temperature of 0 (at
/// least half the sampled candidates tie with the best), put all weight on the best (the lowest
/// index among equals). Returns the best candidate; [`Error::NoFiniteCost`] when no cost is
/// finite.
pub fn importance_weights(costs: &[f32], lambda: f32, w: &mut Vec<f32>) -> Result<usize> {
    let best = costs
        .iter()
        .enumerate()
        .filter(|(_, c)| c.is_finite())
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
        .ok_or(Error::NoFiniteCost {
            candidates: costs.len(),
        })?;
    let min = costs[best];
    let temperature = temperature(costs, lambda, min);
    w.clear();
    // λ = 0, or the median ties the best.
    if temperature.is_nan() || temperature <= 0.0 {
        w.resize(costs.len(), 0.0);
        w[best] = 1.0;
        return Ok(best);
    }
    w.extend(costs.iter().map(|&c| {
        if c.is_finite() {
            (-(c - min) / temperature).exp()
        } else {
            0.0
        }
    }));
    // The best term is exp(0) = 1, so the sum is at least 1.
    let sum: f32 = w.iter().sum();
    w.iter_mut().for_each(|x| *x /= sum);
    Ok(best)
}

/// The kernel classes of a GPU profile, in [`CycleTiming::gpu_kernels`] order (the names
/// `gpu::kernel_class` gives).
pub const KERNEL_CLASSES: [&str; 7] = [
    "gemm",
    "attention",
    "norm",
    "copy",
    "patch",
    "mppi",
    "other",
];

/// Where one cycle's time went (milliseconds).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CycleTiming {
    /// Noise and candidate controls.
    pub sample_ms: f64,
    /// The rollouts, split by the model.
    pub rollout: RolloutTiming,
    /// Costs of all candidates.
    pub cost_ms: f64,
    /// Weights and update.
    pub update_ms: f64,
    /// The whole cycle.
    pub total_ms: f64,
    /// How the phases were measured.
    pub source: TimingSource,
    /// GPU-resident cycles: dispatches in the cycle (0 elsewhere).
    pub dispatches: usize,
    /// GPU-resident cycles profiled with timestamp queries: device milliseconds by kernel
    /// class, in [`KERNEL_CLASSES`] order (zeros elsewhere).
    pub gpu_kernels: [f64; 7],
}

/// How a [`CycleTiming`]'s phases were measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum TimingSource {
    /// Host clocks around each phase (the host loop; a GPU engine's encode may land in the
    /// next decode, since the engine does not wait for it).
    #[default]
    Host,
    /// The GPU-resident chain without profiling: one submission, its device time all in
    /// `rollout.other_ms`.
    Device,
    /// Profiled with timestamp queries written around each step inside the one submission
    /// that runs: the cycle that is measured is the cycle that runs.
    DeviceTimestamps,
    /// Profiled by submitting and waiting for each step on its own (the adapter has no
    /// timestamp queries): approximate, since it adds a submission per step and loses the
    /// overlap between steps.
    DeviceSubmissions,
}

/// One cycle's result.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The control to execute now (`nominal[0]`).
    pub control: [f32; 2],
    /// The updated nominal sequence `[N]` (before the warm-start shift the planner keeps).
    pub nominal: Vec<[f32; 2]>,
    /// Cost of every candidate `[K]`.
    pub costs: Vec<f32>,
    /// The cheapest candidate.
    pub best: usize,
    /// Its cost.
    pub best_cost: f32,
    /// Effective sample size `1 / Σ w²` (1: one candidate decided; K: all alike).
    pub effective_samples: f32,
    /// The candidates' controls `[K, N]` and poses `[K, N]`, when
    /// [`MppiParams::keep_trajectories`] is set.
    pub candidates: Option<(Vec<[f32; 2]>, Vec<Pose>)>,
    /// Where the time went.
    pub timing: CycleTiming,
}

impl Plan {
    /// Poses of candidate `k` when kept.
    pub fn trajectory(&self, k: usize, horizon: usize) -> Option<&[Pose]> {
        let (_, poses) = self.candidates.as_ref()?;
        poses.get(k * horizon..(k + 1) * horizon)
    }
}

/// One cycle's work for an [`Executor`]: everything the skeleton has decided before the
/// rollout (the problem, the state, the noise and the candidates' controls).
#[derive(Debug)]
pub struct Job<'a> {
    /// The map.
    pub map: &'a Arc<ElevationMap>,
    /// The goal.
    pub goal: [f32; 2],
    /// Where the robot is, with its history window.
    pub state: &'a RobotState,
    /// The parameters.
    pub params: &'a MppiParams,
    /// The cost (an executor may evaluate [`Cost::Builtin`] itself).
    pub cost: &'a Cost,
    /// The nominal sequence `[N]` sampled around.
    pub nominal: &'a [[f32; 2]],
    /// This cycle's noise `[K, N]` ([`sample_noise`]).
    pub noise: &'a [[f32; 2]],
    /// The candidates' controls `[K, N]`: the nominal plus the noise, clamped to the limits.
    pub controls: &'a [[f32; 2]],
}

/// What an [`Executor`] hands back to the skeleton.
#[derive(Debug)]
pub enum Rolled {
    /// The `[K, N]` trajectories are in the skeleton's buffer: it costs, weighs and updates on
    /// the host. The timing is the executor's part (its cost and update fields are the
    /// skeleton's to fill).
    Trajectories(CycleTiming),
    /// The executor costed, weighed and updated itself (the GPU-resident chain with the
    /// built-in cost); the trajectories are in the buffer only when
    /// [`MppiParams::keep_trajectories`] is set.
    Updated {
        /// Cost of every candidate `[K]`.
        costs: Vec<f32>,
        /// The cheapest candidate.
        best: usize,
        /// The weighted update `[N]`, clamped.
        nominal: Vec<[f32; 2]>,
        /// `1 / Σ w²`.
        effective_samples: f32,
        /// Where the executor's time went (its `sample_ms` is added to the skeleton's).
        timing: CycleTiming,
    },
}

/// Where an MPPI cycle's rollouts run. The skeleton ([`Mppi`]) validates, samples, warm-starts
/// and assembles the [`Plan`]; an executor rolls the candidates out, on the host around a
/// [`RolloutModel`] ([`HostLoop`]) or resident on the GPU (the chain of
/// `planner::resident::GpuPlanner`, feature `gpu`).
pub trait Executor {
    /// The model the executor rolls out with (also used for one-sequence predictions).
    type Model: RolloutModel;

    /// The model.
    fn model(&mut self) -> &mut Self::Model;

    /// Where it runs: [`Residency::Host`] or [`Residency::Resident`].
    fn kind(&self) -> Residency;

    /// Checks the executor needs beyond the skeleton's (a history window of the model's size).
    fn check(&self, state: &RobotState) -> Result<()> {
        let _ = state;
        Ok(())
    }

    /// Rolls the job's candidates out into `poses` (`[K, N]`), or does the whole cycle.
    fn run(&mut self, job: &Job<'_>, poses: &mut Vec<Pose>) -> Result<Rolled>;
}

impl<E: Executor + ?Sized> Executor for Box<E> {
    type Model = E::Model;
    fn model(&mut self) -> &mut E::Model {
        (**self).model()
    }
    fn kind(&self) -> Residency {
        (**self).kind()
    }
    fn check(&self, state: &RobotState) -> Result<()> {
        (**self).check(state)
    }
    fn run(&mut self, job: &Job<'_>, poses: &mut Vec<Pose>) -> Result<Rolled> {
        (**self).run(job, poses)
    }
}

/// The host executor: the rollout model called on all candidates at once.
#[derive(Debug)]
pub struct HostLoop<M> {
    model: M,
}

impl<M: RolloutModel> Executor for HostLoop<M> {
    type Model = M;
    fn model(&mut self) -> &mut M {
        &mut self.model
    }
    fn kind(&self) -> Residency {
        Residency::Host
    }
    fn run(&mut self, job: &Job<'_>, poses: &mut Vec<Pose>) -> Result<Rolled> {
        let (k, n) = (job.params.samples, job.params.horizon);
        let timing = self
            .model
            .rollout(job.map, job.state, job.controls, k, n, poses)?;
        Ok(Rolled::Trajectories(CycleTiming {
            rollout: timing,
            ..CycleTiming::default()
        }))
    }
}

/// An MPPI planner: the problem (map, goal, cost, parameters), the warm start (the nominal
/// sequence and the cycle count that picks the noise stream) and an [`Executor`]. Validation,
/// noise, candidate controls, weighting, the update, the warm-start shift and the [`Plan`] are
/// written once here, for every executor.
pub struct Mppi<E: ?Sized> {
    map: Arc<ElevationMap>,
    goal: [f32; 2],
    params: MppiParams,
    cost: Cost,
    nominal: Vec<[f32; 2]>,
    cycle: u64,
    controls: Vec<[f32; 2]>,
    poses: Vec<Pose>,
    costs: Vec<f32>,
    weights: Vec<f32>,
    exec: E,
}

impl<E: Executor + ?Sized> std::fmt::Debug for Mppi<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mppi")
            .field("executor", &self.exec.kind())
            .field("params", &self.params)
            .field("goal", &self.goal)
            .field("cycle", &self.cycle)
            .field("nominal", &self.nominal)
            .finish_non_exhaustive()
    }
}

/// MPPI over any rollout model on the host.
pub type Planner<M> = Mppi<HostLoop<M>>;

/// Errors unless `state` has a finite pose on `map` and a valid history window.
pub(crate) fn check_state(map: &ElevationMap, state: &RobotState) -> Result<()> {
    if !state.pose.is_finite() {
        return Err(Error::input(
            "state.pose",
            format!("{:?} is not finite", state.pose),
        ));
    }
    map.check_contains("state.pose", state.pose.x, state.pose.y)?;
    state.history.validate()
}

/// The candidates' controls `u[k, j] = clamp(nominal[j] + noise[k, j])`, `[K, N]`.
pub(crate) fn candidate_controls(
    nominal: &[[f32; 2]],
    noise: &[[f32; 2]],
    params: &MppiParams,
    out: &mut Vec<[f32; 2]>,
) {
    let n = nominal.len();
    out.clear();
    out.extend(noise.iter().enumerate().map(|(i, e)| {
        let u = nominal[i % n];
        params.clamp([u[0] + e[0], u[1] + e[1]])
    }));
}

/// The weighted update `clamp(Σ_k w_k u_k[j])` of `[K, N]` controls (candidates of weight 0
/// skipped, the sum in candidate order).
pub(crate) fn weighted_update(
    weights: &[f32],
    controls: &[[f32; 2]],
    n: usize,
    params: &MppiParams,
) -> Vec<[f32; 2]> {
    let mut nominal = vec![[0.0f32; 2]; n];
    for (w, seq) in weights.iter().zip(controls.chunks(n)) {
        if *w == 0.0 {
            continue;
        }
        for (acc, u) in nominal.iter_mut().zip(seq) {
            acc[0] += w * u[0];
            acc[1] += w * u[1];
        }
    }
    nominal.into_iter().map(|u| params.clamp(u)).collect()
}

/// The effective sample size `1 / Σ w²` of normalised weights.
pub(crate) fn effective_samples(weights: &[f32]) -> f32 {
    1.0 / weights.iter().map(|w| w * w).sum::<f32>()
}

/// The warm start: `kept` becomes `new` shifted one step earlier, its last control repeated.
pub(crate) fn warm_start(kept: &mut [[f32; 2]], new: &[[f32; 2]]) {
    let n = kept.len();
    kept.copy_from_slice(new);
    kept.rotate_left(1);
    kept[n - 1] = new[n - 1];
}

impl<M: RolloutModel> Mppi<HostLoop<M>> {
    /// A planner whose nominal sequence starts at rest (the lower linear limit clamped
    /// to 0, no turning).
    pub fn new(model: M, problem: Problem) -> Result<Self> {
        Mppi::with_executor(HostLoop { model }, problem)
    }
}

impl<E: Executor> Mppi<E> {
    /// A planner over `exec`: the parameters are checked against the model's chunk, the
    /// planner's and the model's buffers against the memory budget ([`crate::budget`]) and the
    /// goal against the map; the nominal sequence starts at rest (the lower linear limit clamped
    /// to 0, no turning).
    pub fn with_executor(mut exec: E, problem: Problem) -> Result<Self> {
        let Problem {
            map,
            goal,
            params,
            cost,
        } = problem;
        let model = exec.model();
        params.validate(model.chunk())?;
        if let Cost::Builtin(w) = &cost {
            w.validate()?;
        }
        let (k, n) = (params.samples, params.horizon);
        crate::budget::check(
            "samples",
            &format!(
                "planning K = {k} candidates of N = {n} steps with {}",
                model.describe()
            ),
            params
                .memory_bytes()
                .saturating_add(model.memory_bytes(k, n)),
        )?;
        map.check_contains("goal", goal[0], goal[1])?;
        Ok(Mppi {
            nominal: vec![params.clamp([0.0, 0.0]); params.horizon],
            map,
            goal,
            params,
            cost,
            cycle: 0,
            controls: Vec::new(),
            poses: Vec::new(),
            costs: Vec::new(),
            weights: Vec::new(),
            exec,
        })
    }

    /// The same planner behind a boxed executor (for [`crate::planner::Cycle`]).
    pub fn boxed<'a>(self) -> Mppi<Box<dyn Executor<Model = E::Model> + 'a>>
    where
        E: 'a,
    {
        Mppi {
            map: self.map,
            goal: self.goal,
            params: self.params,
            cost: self.cost,
            nominal: self.nominal,
            cycle: self.cycle,
            controls: self.controls,
            poses: self.poses,
            costs: self.costs,
            weights: self.weights,
            exec: Box::new(self.exec),
        }
    }
}

impl<E: Executor + ?Sized> Mppi<E> {
    /// The parameters.
    pub fn params(&self) -> &MppiParams {
        &self.params
    }

    /// The map.
    pub fn map(&self) -> &Arc<ElevationMap> {
        &self.map
    }

    /// The goal.
    pub fn goal(&self) -> [f32; 2] {
        self.goal
    }

    /// Moves the goal (the nominal sequence is kept).
    pub fn set_goal(&mut self, goal: [f32; 2]) -> Result<()> {
        self.map.check_contains("goal", goal[0], goal[1])?;
        self.goal = goal;
        Ok(())
    }

    /// The warm-started nominal sequence the next cycle samples around.
    pub fn nominal(&self) -> &[[f32; 2]] {
        &self.nominal
    }

    /// The cost.
    pub fn cost(&self) -> &Cost {
        &self.cost
    }

    /// Where the rollouts run: [`Residency::Host`] or [`Residency::Resident`].
    pub fn kind(&self) -> Residency {
        self.exec.kind()
    }

    /// The executor.
    pub fn executor(&mut self) -> &mut E {
        &mut self.exec
    }

    /// The rollout model.
    pub fn model(&mut self) -> &mut E::Model {
        self.exec.model()
    }

    /// Rolls one control sequence out through the model (for instance the plan's nominal, to
    /// draw it or to advance a simulated robot).
    pub fn predict(&mut self, state: &RobotState, controls: &[[f32; 2]]) -> Result<Vec<Pose>> {
        check_state(&self.map, state)?;
        let mut out = Vec::new();
        self.exec
            .model()
            .rollout(&self.map, state, controls, 1, controls.len(), &mut out)?;
        Ok(out)
    }

    /// One MPPI cycle from `state`: sample, roll out, cost, weigh, update. On success the
    /// planner keeps the new nominal sequence shifted by one step for the next cycle; on an
    /// error (a bad state, a model or device failure, no finite cost) the nominal sequence is
    /// kept as it was.
    pub fn plan(&mut self, state: &RobotState) -> Result<Plan> {
        let t0 = Instant::now();
        check_state(&self.map, state)?;
        self.exec.check(state)?;
        let MppiParams {
            samples: k,
            horizon: n,
            ..
        } = self.params;
        let noise = sample_noise(self.params.seed, self.cycle, k, n, self.params.sigma);
        candidate_controls(&self.nominal, &noise, &self.params, &mut self.controls);
        let sample_ms = ms_since(t0);
        let job = Job {
            map: &self.map,
            goal: self.goal,
            state,
            params: &self.params,
            cost: &self.cost,
            nominal: &self.nominal,
            noise: &noise,
            controls: &self.controls,
        };
        let rolled = self.exec.run(&job, &mut self.poses)?;
        let (best, nominal, effective_samples, mut timing) = match rolled {
            Rolled::Trajectories(executor) => {
                if self.poses.len() != k * n {
                    return Err(Error::input(
                        "rollout",
                        format!("returned {} poses, expected {k}×{n}", self.poses.len()),
                    ));
                }
                let t2 = Instant::now();
                self.costs.resize(k, 0.0);
                let ctx = CostContext {
                    map: &self.map,
                    goal: self.goal,
                    start: state.pose,
                };
                self.cost
                    .evaluate(&ctx, &self.poses, &self.controls, n, &mut self.costs);
                let cost_ms = ms_since(t2);
                let t3 = Instant::now();
                let best = importance_weights(&self.costs, self.params.lambda, &mut self.weights)?;
                let nominal = weighted_update(&self.weights, &self.controls, n, &self.params);
                let ess = effective_samples(&self.weights);
                let timing = CycleTiming {
                    cost_ms: executor.cost_ms + cost_ms,
                    update_ms: executor.update_ms + ms_since(t3),
                    ..executor
                };
                (best, nominal, ess, timing)
            }
            Rolled::Updated {
                costs,
                best,
                nominal,
                effective_samples,
                timing,
            } => {
                self.costs = costs;
                (best, nominal, effective_samples, timing)
            }
        };
        warm_start(&mut self.nominal, &nominal);
        self.cycle += 1;
        timing.sample_ms += sample_ms;
        timing.total_ms = ms_since(t0);
        let keep = self.params.keep_trajectories;
        Ok(Plan {
            control: nominal[0],
            best,
            best_cost: self.costs[best],
            costs: self.costs.clone(),
            effective_samples,
            candidates: keep.then(|| (self.controls.clone(), self.poses.clone())),
            nominal,
            timing,
        })
    }
}

/// Milliseconds since `t`.
pub(crate) fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}
