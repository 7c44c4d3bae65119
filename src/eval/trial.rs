//! One closed-loop trial in the simulator, and why a start/goal pair cannot be driven.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::engine::Engine;
use crate::error::{Error, Result};
use crate::eval::closed_loop::ClosedLoop;
use crate::eval::controller::{Controller, ControllerKind, ControllerSettings};
use crate::model::Sampling;
use crate::sim::{Event, EventRules, SimOptions, Simulator};
use crate::world::{ElevationMap, MODEL_HZ, PatchSpec, Pose, wrap_angle};

/// History steps and patch side of the baselines' state (the paper's `T` and `S`); the model
/// controllers take their checkpoint's.
const BASELINE_WINDOW: (usize, usize) = (6, 16);

/// What one trial gave (one line of `eval --json`, read back by `eval --merge`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrialResult {
    /// The terrain's identifier (`world7`, `rocks:3`, ...).
    pub terrain: String,
    /// Which start/goal pair of the terrain.
    pub pair: usize,
    /// The controller.
    pub controller: ControllerKind,
    /// What ended the run.
    pub event: Event,
    /// The goal reached within the time limit without rollover or stuck.
    pub success: bool,
    /// Simulated seconds until the event.
    pub time: f32,
    /// Mean |roll| over the run's steps (rad).
    pub roll_mean: f32,
    /// Mean |pitch| (rad).
    pub pitch_mean: f32,
    /// Largest |roll| (rad).
    pub roll_max: f32,
    /// Largest |pitch| (rad).
    pub pitch_max: f32,
    /// Model steps driven.
    pub steps: usize,
    /// How far, a second ahead, the poses the controller expected at each step were from the
    /// driven ones (`None` for a controller that predicts none, or a run under a second).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prediction_error: Option<PredictionError>,
    /// Why the trial could not start or plan ([`Event::InvalidStart`], [`Event::NoPath`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The simulated poses, start first (for pictures; not serialised, empty when read back).
    #[serde(skip)]
    pub driven: Vec<Pose>,
}

/// The mean absolute error of a controller's one-second predictions over a run: at each step
/// the pose it expected `ahead` steps on against the pose driven there, lateral in the frame of
/// the pose it predicted from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PredictionError {
    /// Lateral (body `y`, m).
    pub y: f32,
    /// Roll (rad).
    pub roll: f32,
    /// Pitch (rad).
    pub pitch: f32,
    /// Steps averaged.
    pub steps: usize,
}

impl PredictionError {
    /// From each step's expected pose `ahead` steps on (`None` where the controller gave
    /// none) and the driven poses, start first; `None` without a step to compare.
    pub fn of(expected: &[Option<Pose>], driven: &[Pose], ahead: usize) -> Option<Self> {
        let mut sum = [0.0f64; 3];
        let mut n = 0;
        for (t, want) in expected.iter().enumerate() {
            let (Some(want), Some(got), Some(from)) = (want, driven.get(t + ahead), driven.get(t))
            else {
                continue;
            };
            let (s, c) = from.yaw.sin_cos();
            let lateral = -s * (want.x - got.x) + c * (want.y - got.y);
            for (acc, e) in sum.iter_mut().zip([
                lateral,
                wrap_angle(want.roll - got.roll),
                wrap_angle(want.pitch - got.pitch),
            ]) {
                *acc += f64::from(e.abs());
            }
            n += 1;
        }
        (n > 0).then(|| {
            let mean = |v: f64| (v / n as f64) as f32;
            PredictionError {
                y: mean(sum[0]),
                roll: mean(sum[1]),
                pitch: mean(sum[2]),
                steps: n,
            }
        })
    }
}

/// One trial: which controller drives from where to the goal of `rules` on which map.
#[derive(Debug, Clone, Copy)]
pub struct Trial<'a> {
    /// The terrain's identifier (`world7`, `rocks:3`, ...), copied into the result.
    pub terrain: &'a str,
    /// Which start/goal pair of the terrain, copied into the result.
    pub pair: usize,
    /// The terrain.
    pub map: &'a Arc<ElevationMap>,
    /// Where the robot starts (`x, y`), at rest facing the goal.
    pub start: [f32; 2],
    /// The controller.
    pub kind: ControllerKind,
    /// The goal, and what ends the run.
    pub rules: &'a EventRules,
}

/// Drives `trial.kind` from `trial.start` to the goal of `trial.rules` in the simulator until
/// an event of the rules ([`ClosedLoop`]): each step the controller plans from the simulated
/// state and its command runs for one model step. The model controllers need `engine`.
///
/// A start/goal pair the vehicle cannot use ([`pair_fault`]) gives an [`Event::InvalidStart`]
/// result with the reason instead of an error, the same for every controller, so a sweep goes
/// on and its pairs stay paired; a controller whose global planner finds no path gives an
/// [`Event::NoPath`] result (a failure of that controller) with the reason.
pub fn run_trial(
    trial: &Trial<'_>,
    engine: Option<&Arc<Engine>>,
    settings: &ControllerSettings,
) -> Result<TrialResult> {
    let Trial {
        terrain,
        pair,
        map,
        start,
        kind,
        rules,
    } = *trial;
    let goal = rules
        .goal
        .ok_or_else(|| Error::input("rules.goal", "a trial drives to a goal: none given"))?;
    let yaw = (goal[1] - start[1]).atan2(goal[0] - start[0]);
    let result = |event: Event, time: f32, driven: Vec<Pose>, reason: Option<String>| {
        let steps = driven.len().saturating_sub(1);
        let after = driven.get(1..).unwrap_or(&[]);
        let mean = |f: fn(&Pose) -> f32| {
            after.iter().map(|p| f(p).abs()).sum::<f32>() / steps.max(1) as f32
        };
        let max = |f: fn(&Pose) -> f32| after.iter().map(|p| f(p).abs()).fold(0.0, f32::max);
        TrialResult {
            terrain: terrain.to_string(),
            pair,
            controller: kind,
            event,
            success: event == Event::Goal,
            time,
            roll_mean: mean(|p| p.roll),
            pitch_mean: mean(|p| p.pitch),
            roll_max: max(|p| p.roll),
            pitch_max: max(|p| p.pitch),
            steps,
            prediction_error: None,
            reason,
            driven,
        }
    };
    if let Some(why) = pair_fault(map, start, goal, settings)? {
        return Ok(result(Event::InvalidStart, 0.0, Vec::new(), Some(why)));
    }
    let sim = Simulator::new(
        map.clone(),
        settings.vehicle.clone(),
        [start[0], start[1], yaw],
    )?;
    let mut controller = match Controller::new(kind, engine, map, start, goal, settings) {
        Ok(c) => c,
        Err(e @ Error::Unreachable { .. }) => {
            return Ok(result(Event::NoPath, 0.0, Vec::new(), Some(e.to_string())));
        }
        Err(e) => return Err(e),
    };
    let (t, spec, sampling) = match (kind.uses_model(), engine) {
        (true, Some(e)) => (
            e.config().history_len,
            e.weights().patch,
            e.weights().sampling,
        ),
        _ => (
            BASELINE_WINDOW.0,
            PatchSpec::reference(BASELINE_WINDOW.1),
            Sampling::SNAPSHOT,
        ),
    };
    let mut run = ClosedLoop::new(sim, rules.clone(), t, spec, sampling)?;
    // The pose each step expects a second ahead.
    let ahead = MODEL_HZ as usize;
    let mut expected: Vec<Option<Pose>> = Vec::new();
    let event = loop {
        let decision = controller.decide(run.state())?;
        expected.push(decision.expected.get(ahead - 1).copied());
        if let Some(e) = run.step(decision.control)? {
            break e;
        }
    };
    let time = run.time();
    let mut r = result(event, time, run.into_driven(), None);
    r.prediction_error = PredictionError::of(&expected, &r.driven, ahead);
    Ok(r)
}

/// Why the vehicle of `settings` cannot drive from `start` to `goal` on `map`, if it cannot:
/// it cannot stand at the start or at the goal facing along the pair (off the map, too steep,
/// inside a rock face: [`Simulator::with_options`]'s checks), or the global planner under
/// `settings.traversability` finds either on an untraversable cell. What it checks does not
/// depend on the controller (that no path joins them fails only the controllers that follow
/// one: [`Event::NoPath`]). Any other failure is an error.
pub fn pair_fault(
    map: &Arc<ElevationMap>,
    start: [f32; 2],
    goal: [f32; 2],
    settings: &ControllerSettings,
) -> Result<Option<String>> {
    let yaw = (goal[1] - start[1]).atan2(goal[0] - start[0]);
    // Placement only: no settling.
    let options = SimOptions {
        settle_time: 0.0,
        ..SimOptions::default()
    };
    for (what, [x, y]) in [("start", start), ("goal", goal)] {
        match Simulator::with_options(map.clone(), settings.vehicle.clone(), [x, y, yaw], options) {
            Ok(_) => {}
            Err(Error::Input { name, reason }) if name == "start" => {
                return Ok(Some(format!("{what}: {reason}")));
            }
            Err(e @ Error::OffMap { .. }) => return Ok(Some(format!("{what}: {e}"))),
            Err(e) => return Err(e),
        }
    }
    // The two cells only: whether a path joins them is the path followers' question.
    let grid = settings.traversability.grid(map)?;
    for (what, p) in [("start", start), ("goal", goal)] {
        match grid.endpoint(what, p) {
            Ok(_) => {}
            Err(e @ (Error::Untraversable { .. } | Error::OffMap { .. })) => {
                return Ok(Some(e.to_string()));
            }
            Err(e) => return Err(e),
        }
    }
    Ok(None)
}

/// The longest trial a result may report (s): a day of simulated driving, far past any time
/// limit; a larger time is not a trial of ours.
const MAX_TRIAL_SECONDS: f32 = 86_400.0;

impl TrialResult {
    /// Whether the numbers can be those of a trial (as `eval --merge` reads them back): a time
    /// in `[0, MAX_TRIAL_SECONDS]`, angles finite in `[0, π]` with each mean at most its max,
    /// `success` exactly when the event is the goal, a terrain name. The error names the field.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.terrain.is_empty() {
            return Err("field `terrain` is empty".into());
        }
        if !(0.0..=MAX_TRIAL_SECONDS).contains(&self.time) {
            return Err(format!(
                "field `time` = {} is not a trial's time (0 to {MAX_TRIAL_SECONDS} s)",
                self.time
            ));
        }
        let pi = std::f32::consts::PI;
        for (name, v) in [
            ("roll_mean", self.roll_mean),
            ("pitch_mean", self.pitch_mean),
            ("roll_max", self.roll_max),
            ("pitch_max", self.pitch_max),
        ] {
            if !(0.0..=pi).contains(&v) {
                return Err(format!("field `{name}` = {v} is not an |angle| in [0, π]"));
            }
        }
        if self.roll_mean > self.roll_max || self.pitch_mean > self.pitch_max {
            return Err("a mean |roll| or |pitch| exceeds its max".into());
        }
        if let Some(e) = &self.prediction_error
            && !([e.y, e.roll, e.pitch]
                .iter()
                .all(|v| v.is_finite() && *v >= 0.0)
                && e.steps > 0)
        {
            return Err(format!(
                "field `prediction_error` = {e:?} is not a mean of absolute errors"
            ));
        }
        let says_why = matches!(self.event, Event::InvalidStart | Event::NoPath);
        if says_why != self.reason.is_some() {
            return Err(format!(
                "field `reason` {} with event `{}`: a trial that could not start or plan says \
                 why, no other does",
                if self.reason.is_some() {
                    "given"
                } else {
                    "missing"
                },
                self.event.name()
            ));
        }
        if self.success != (self.event == Event::Goal) {
            return Err(format!(
                "field `success` = {} with event `{}`: a trial succeeds exactly when it reaches the goal",
                self.success,
                self.event.name()
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::summary::summarise;
    use crate::sim::VehicleParams;

    /// Pure pursuit from (−0.8, −0.6) on a flat 3 m map under `rules`.
    fn pursuit_on_flat(rules: &EventRules) -> Result<TrialResult> {
        pursuit_on_flat_with(rules, &ControllerSettings::default())
    }

    fn pursuit_on_flat_with(rules: &EventRules, s: &ControllerSettings) -> Result<TrialResult> {
        let map = Arc::new(ElevationMap::flat(0.05, [-1.5, -1.5], 60, 60, 0.0).unwrap());
        let trial = Trial {
            terrain: "flat",
            pair: 0,
            map: &map,
            start: [-0.8, -0.6],
            kind: ControllerKind::Pursuit,
            rules,
        };
        run_trial(&trial, None, s)
    }

    #[test]
    fn the_trial_drives_the_settings_vehicle() {
        let rules = EventRules {
            time_limit: 20.0,
            ..EventRules::new([0.8, 0.6])
        };
        let climber = ControllerSettings {
            vehicle: VehicleParams::climber(),
            ..ControllerSettings::default()
        };
        let (a, b) = (
            pursuit_on_flat(&rules).unwrap(),
            pursuit_on_flat_with(&rules, &climber).unwrap(),
        );
        // The climber's chassis is mounted 2 cm higher: on flat ground it rides 2 cm higher.
        let rise = b.driven[0].z - a.driven[0].z;
        assert!((rise - 0.02).abs() < 0.005, "{rise}");
    }

    #[test]
    fn pure_pursuit_reaches_a_goal_on_flat_ground_in_the_simulator() {
        let rules = EventRules {
            time_limit: 20.0,
            ..EventRules::new([0.8, 0.6])
        };
        let r = pursuit_on_flat(&rules).unwrap();
        assert_eq!(r.event, Event::Goal, "{r:?}");
        assert!(r.success && r.time > 2.0 && r.time < 10.0, "{r:?}");
        assert!(r.roll_max < 0.05 && r.pitch_max < 0.05, "{r:?}");
        assert_eq!(r.driven.len(), r.steps + 1);
    }

    #[test]
    fn a_pair_that_cannot_start_is_a_trial_of_its_own_for_every_controller() {
        // A 0.3 m pillar, 0.2 m square, around (-0.8, -0.6) on a flat 3 m map.
        let mut heights = vec![0.0; 60 * 60];
        for r in 16..20 {
            for c in 12..16 {
                heights[r * 60 + c] = 0.3;
            }
        }
        let map = ElevationMap::new(0.05, [-1.5, -1.5], 60, 60, heights, Default::default());
        let map = Arc::new(map.unwrap());
        let settings = ControllerSettings {
            mppi: crate::planner::MppiParams {
                samples: 16,
                ..crate::planner::MppiParams::default()
            },
            ..ControllerSettings::default()
        };
        let run = |start: [f32; 2], goal: [f32; 2], kind| {
            let rules = EventRules {
                time_limit: 5.0,
                ..EventRules::new(goal)
            };
            let trial = Trial {
                terrain: "pillar",
                pair: 0,
                map: &map,
                start,
                kind,
                rules: &rules,
            };
            run_trial(&trial, None, &settings).unwrap()
        };
        let mut results = Vec::new();
        for kind in [ControllerKind::Pursuit, ControllerKind::MppiKinematic] {
            for (start, goal, end) in [
                ([-0.8, -0.6], [0.8, 0.6], "start"),
                ([0.8, 0.6], [-0.8, -0.6], "goal"),
            ] {
                let r = run(start, goal, kind);
                assert_eq!(r.event, Event::InvalidStart, "{kind:?} {end}: {r:?}");
                let why = r.reason.clone().unwrap();
                assert!(why.starts_with(end), "{kind:?}: {why}");
                assert_eq!((r.success, r.steps, r.time), (false, 0, 0.0));
                r.check().unwrap();
                results.push(r);
            }
            // Clear of the pillar, the same controller drives.
            let r = run([0.8, -0.6], [0.8, 0.6], kind);
            assert!(r.reason.is_none() && r.steps > 0, "{kind:?}: {r:?}");
            results.push(r);
        }
        let rows = summarise(&results);
        for row in &rows {
            assert_eq!((row.trials, row.invalid), (1, 2), "{row:?}");
        }
        // A result read back must say why it could not start, and only then.
        let mut bad = results[0].clone();
        bad.reason = None;
        assert!(bad.check().unwrap_err().contains("reason"));
    }

    #[test]
    fn a_controller_with_no_path_to_follow_fails_with_the_reason_and_the_others_drive() {
        // A 0.5 m wall across the whole map at x = 0 cuts the goal off from the start.
        let (n, res) = (60, 0.05);
        let heights = (0..n * n)
            .map(|i| {
                if (29..31).contains(&(i % n)) {
                    0.5
                } else {
                    0.0
                }
            })
            .collect();
        let map = ElevationMap::new(res, [-1.5, -1.5], n, n, heights, Default::default());
        let map = Arc::new(map.unwrap());
        let rules = EventRules {
            time_limit: 2.0,
            ..EventRules::new([0.8, 0.0])
        };
        let settings = ControllerSettings {
            mppi: crate::planner::MppiParams {
                samples: 16,
                ..crate::planner::MppiParams::default()
            },
            ..ControllerSettings::default()
        };
        let run = |kind| {
            let trial = Trial {
                terrain: "wall",
                pair: 0,
                map: &map,
                start: [-0.8, 0.0],
                kind,
                rules: &rules,
            };
            run_trial(&trial, None, &settings).unwrap()
        };
        let pursuit = run(ControllerKind::Pursuit);
        assert_eq!(pursuit.event, Event::NoPath, "{pursuit:?}");
        assert!(
            pursuit
                .reason
                .as_deref()
                .unwrap()
                .contains("cannot be reached")
        );
        assert!(!pursuit.success && pursuit.steps == 0);
        pursuit.check().unwrap();
        let mppi = run(ControllerKind::MppiKinematic);
        assert!(mppi.reason.is_none() && mppi.steps > 0, "{mppi:?}");
        let rows = summarise(&[pursuit, mppi]);
        assert_eq!(
            (rows[0].trials, rows[0].no_path, rows[0].invalid),
            (1, 1, 0)
        );
    }

    #[test]
    fn the_one_second_prediction_error_compares_each_expectation_with_the_pose_driven_there() {
        // Driving along +y (yaw π/2): a prediction 0.1 m to the right of where the robot got
        // is a lateral error of 0.1 m; roll and pitch errors wrap.
        let at = |t: f32| Pose {
            x: 0.0,
            y: t,
            z: 0.0,
            roll: 0.0,
            pitch: 3.1,
            yaw: std::f32::consts::FRAC_PI_2,
        };
        let driven: Vec<Pose> = (0..6).map(|t| at(t as f32)).collect();
        let expect = |t: usize| Pose {
            x: 0.1,
            roll: 0.2,
            pitch: -3.1,
            ..at(t as f32 + 3.0)
        };
        let expected = vec![Some(expect(0)), None, Some(expect(2)), Some(expect(3))];
        let e = PredictionError::of(&expected, &driven, 3).unwrap();
        // Steps 0 and 2 have a pose 3 on; step 1 predicted nothing; step 3 ran out of poses.
        assert_eq!(e.steps, 2);
        assert!(
            (e.y - 0.1).abs() < 1e-6 && (e.roll - 0.2).abs() < 1e-6,
            "{e:?}"
        );
        assert!(
            (e.pitch - (2.0 * std::f32::consts::PI - 6.2)).abs() < 1e-5,
            "{e:?}"
        );
        assert_eq!(PredictionError::of(&[None], &driven, 3), None);
    }

    #[test]
    fn a_trial_without_a_goal_is_an_error() {
        let e = pursuit_on_flat(&EventRules::without_goal()).unwrap_err();
        assert!(e.to_string().contains("rules.goal"), "{e}");
    }

    #[test]
    fn mppi_over_the_kinematic_model_reaches_a_goal_on_flat_ground() {
        let map = Arc::new(ElevationMap::flat(0.05, [-1.5, -1.5], 60, 60, 0.0).unwrap());
        let rules = EventRules {
            time_limit: 20.0,
            ..EventRules::new([0.8, 0.0])
        };
        let settings = ControllerSettings {
            mppi: crate::planner::MppiParams {
                samples: 128,
                seed: 3,
                ..crate::planner::MppiParams::default()
            },
            ..ControllerSettings::default()
        };
        let trial = Trial {
            terrain: "flat",
            pair: 0,
            map: &map,
            start: [-0.8, 0.0],
            kind: ControllerKind::MppiKinematic,
            rules: &rules,
        };
        let r = run_trial(&trial, None, &settings).unwrap();
        assert_eq!(r.event, Event::Goal, "{r:?}");
    }

    #[test]
    fn the_model_controllers_drive_until_an_event() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("weights/fixtures/official_small_weights.safetensors");
        let engine =
            Arc::new(Engine::load(&path, Default::default(), crate::engine::Backend::Cpu).unwrap());
        let map = Arc::new(ElevationMap::flat(0.05, [-1.5, -1.5], 60, 60, 0.0).unwrap());
        let rules = EventRules {
            time_limit: 1.0,
            ..EventRules::new([0.8, 0.0])
        };
        let settings = ControllerSettings {
            mppi: crate::planner::MppiParams {
                samples: 16,
                ..crate::planner::MppiParams::default()
            },
            // The fixture is untrained and has no statistics: a robot-sized delta scale.
            pose_scale: Some([0.15, 0.05, 0.03, 0.05, 0.05, 0.25]),
            ..ControllerSettings::default()
        };
        for kind in [ControllerKind::Fkd, ControllerKind::Ikd, ControllerKind::Bc] {
            let trial = Trial {
                terrain: "flat",
                pair: 0,
                map: &map,
                start: [-0.8, 0.0],
                kind,
                rules: &rules,
            };
            let r = run_trial(&trial, Some(&engine), &settings).unwrap();
            // An untrained model: the run ends, by the 1 s limit at the latest.
            assert!(r.steps >= 1 && r.steps <= 3, "{kind:?}: {r:?}");
            assert_eq!(r.controller, kind);
        }
        let e = Controller::new(
            ControllerKind::Fkd,
            None,
            &map,
            [0.0, 0.0],
            [1.0, 0.0],
            &settings,
        )
        .unwrap_err();
        assert!(e.to_string().contains("needs a model"), "{e}");
    }

    #[test]
    fn controller_names_round_trip_and_unknown_ones_are_named() {
        use crate::named::Named;
        for &k in ControllerKind::ALL {
            assert_eq!(k.name().parse::<ControllerKind>().unwrap(), k);
            assert_eq!(
                serde_json::to_string(&k).unwrap(),
                format!("\"{}\"", k.name())
            );
        }
        let e = "mppi".parse::<ControllerKind>().unwrap_err();
        assert!(e.to_string().contains("pursuit"), "{e}");
    }
}
