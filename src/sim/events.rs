//! How a simulated run ends: [`Event`] (goal, rollover, stuck, off the map, timeout; or that it
//! could not start) and the [`EventMonitor`] that checks the rules ([`EventRules`]) after every
//! model step.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::sim::SimState;
use crate::world::terrain::map::ElevationMap;

/// What ended a run. Serialises as its [`name`](Event::name) (the `event` field of every JSON
/// output).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Event {
    /// The chassis centre came within the goal tolerance (planar distance).
    Goal,
    /// The vehicle tipped: on its side or roof, or roll or pitch past the threshold.
    Rollover,
    /// Too little progress over the stuck window.
    Stuck,
    /// The chassis centre left the map.
    OffMap,
    /// The time limit passed.
    Timeout,
    /// The run could not start: its start or goal is unusable on this terrain (inside a rock
    /// face, too steep to stand on, on an untraversable cell, or with no traversable path
    /// between them). Never raised by the [`EventMonitor`]: `eval` records it for such a
    /// start/goal pair and leaves the trial out of its rates.
    InvalidStart,
    /// The controller could not plan a first move: its global planner (IKD, BC, pure pursuit)
    /// found no path over traversable cells from the start to the goal. Never raised by the
    /// [`EventMonitor`]: `eval` records it as a failed trial of that controller.
    NoPath,
}

impl Event {
    /// `goal`, `rollover`, `stuck`, `off_map`, `timeout`, `invalid_start` or `no_path`.
    pub fn name(self) -> &'static str {
        match self {
            Event::Goal => "goal",
            Event::Rollover => "rollover",
            Event::Stuck => "stuck",
            Event::OffMap => "off_map",
            Event::Timeout => "timeout",
            Event::InvalidStart => "invalid_start",
            Event::NoPath => "no_path",
        }
    }
}

impl std::fmt::Display for Event {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The rules of [`EventMonitor`].
#[derive(Debug, Clone, PartialEq)]
pub struct EventRules {
    /// Goal `(x, y)` in the map frame (m); `None` for a run without one (collecting data), which
    /// no [`Event::Goal`] ends.
    pub goal: Option<[f32; 2]>,
    /// Planar distance from the goal that counts as reached (default 0.2 m).
    pub goal_tolerance: f32,
    /// Largest |roll| and |pitch| before a rollover (default 1.2 rad, 69°: past the default
    /// vehicle's static tipping angle of about 58°, so a crawler leaning hard on a rock is not
    /// counted). The chassis up axis pointing below the horizon (on its side or roof) is a
    /// rollover whatever the angles.
    pub rollover_angle: f32,
    /// Model steps (of 1/3 s) in the stuck window (default 15, 5 s).
    pub stuck_window: usize,
    /// Least mean progress per model step over the window (default 0.01 m).
    pub stuck_progress: f32,
    /// Simulated time limit (default 60 s).
    pub time_limit: f32,
}

impl EventRules {
    /// The default rules of a run without a goal.
    pub fn without_goal() -> EventRules {
        EventRules {
            goal: None,
            ..EventRules::new([0.0, 0.0])
        }
    }

    /// The default rules for a goal at `goal`.
    pub fn new(goal: [f32; 2]) -> EventRules {
        EventRules {
            goal: Some(goal),
            goal_tolerance: 0.2,
            rollover_angle: 1.2,
            stuck_window: 15,
            stuck_progress: 0.01,
            time_limit: 60.0,
        }
    }
}

/// Checks [`EventRules`] after each model step and says which event fired first.
///
/// The stuck rule (Verti-Bench's: under 1 cm of progress per step, accumulated over a
/// window): once `stuck_window` steps have passed, the run is stuck when the planar distance
/// between the chassis centre now and `stuck_window` steps ago is under `stuck_window ×
/// stuck_progress` (net displacement, so rocking back and forth on a rock makes no progress).
///
/// When several events hold after the same step, the first in this order is returned:
/// `off_map`, `rollover`, `goal`, `stuck`, `timeout` (a vehicle that tips over or leaves the
/// map on reaching the goal has failed).
#[derive(Debug, Clone)]
pub struct EventMonitor {
    rules: EventRules,
    bounds: [f32; 4],
    /// Chassis `(x, y)` after each of the last `stuck_window + 1` steps.
    trail: VecDeque<[f32; 2]>,
}

impl EventMonitor {
    /// A monitor for runs on `map`. Errors name the field: a goal off the map, a tolerance,
    /// angle, progress or time limit that is not positive and finite, a zero window.
    pub fn new(rules: EventRules, map: &ElevationMap) -> Result<EventMonitor> {
        if let Some([x, y]) = rules.goal {
            map.check_contains("rules.goal", x, y)?;
        }
        for (name, v) in [
            ("goal_tolerance", rules.goal_tolerance),
            ("rollover_angle", rules.rollover_angle),
            ("stuck_progress", rules.stuck_progress),
            ("time_limit", rules.time_limit),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::input(
                    format!("rules.{name}"),
                    format!("{v} is not a positive finite number"),
                ));
            }
        }
        if rules.stuck_window == 0 {
            return Err(Error::input(
                "rules.stuck_window",
                "0 steps: the window is empty",
            ));
        }
        let trail = VecDeque::with_capacity(rules.stuck_window + 1);
        Ok(EventMonitor {
            rules,
            bounds: map.bounds(),
            trail,
        })
    }

    /// The rules.
    pub fn rules(&self) -> &EventRules {
        &self.rules
    }

    /// Records the state after a model step and returns the event that fired, if any (see the
    /// type's documentation for the order).
    pub fn check(&mut self, state: &SimState) -> Option<Event> {
        let r = &self.rules;
        let p = state.pose;
        if self.trail.len() > r.stuck_window {
            self.trail.pop_front();
        }
        self.trail.push_back([p.x, p.y]);

        let [x0, y0, x1, y1] = self.bounds;
        if !((x0..=x1).contains(&p.x) && (y0..=y1).contains(&p.y)) {
            return Some(Event::OffMap);
        }
        // The up axis' z is cos(roll)·cos(pitch): at or below zero on the side or roof.
        if p.roll.cos() * p.pitch.cos() <= 0.0
            || p.roll.abs() > r.rollover_angle
            || p.pitch.abs() > r.rollover_angle
        {
            return Some(Event::Rollover);
        }
        if let Some([gx, gy]) = r.goal
            && (p.x - gx).hypot(p.y - gy) <= r.goal_tolerance
        {
            return Some(Event::Goal);
        }
        if self.trail.len() > r.stuck_window {
            let [ax, ay] = self.trail[0];
            let moved = (p.x - ax).hypot(p.y - ay);
            if moved < r.stuck_window as f32 * r.stuck_progress {
                return Some(Event::Stuck);
            }
        }
        if state.time >= r.time_limit {
            return Some(Event::Timeout);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_serde_agree() {
        for e in [
            Event::Goal,
            Event::Rollover,
            Event::Stuck,
            Event::OffMap,
            Event::Timeout,
        ] {
            let json = serde_json::to_string(&e).unwrap();
            assert_eq!(json, format!("\"{}\"", e.name()));
            assert_eq!(serde_json::from_str::<Event>(&json).unwrap(), e);
        }
    }

    #[test]
    fn bad_rules_name_the_field() {
        let map = ElevationMap::flat(0.1, [0.0, 0.0], 11, 11, 0.0).unwrap();
        let e = EventMonitor::new(EventRules::new([5.0, 0.5]), &map).unwrap_err();
        assert!(e.to_string().contains("rules.goal"), "{e}");
        let rules = EventRules {
            time_limit: 0.0,
            ..EventRules::new([0.5, 0.5])
        };
        let e = EventMonitor::new(rules, &map).unwrap_err();
        assert!(e.to_string().contains("rules.time_limit"), "{e}");
        let rules = EventRules {
            stuck_window: 0,
            ..EventRules::new([0.5, 0.5])
        };
        let e = EventMonitor::new(rules, &map).unwrap_err();
        assert!(e.to_string().contains("rules.stuck_window"), "{e}");
    }

    #[test]
    fn a_run_without_a_goal_ends_by_the_other_rules_only() {
        let map = ElevationMap::flat(0.1, [0.0, 0.0], 11, 11, 0.0).unwrap();
        let mut rules = EventRules::without_goal();
        rules.stuck_window = 3;
        let mut m = EventMonitor::new(rules, &map).unwrap();
        let at = |x: f32, time: f32| SimState {
            pose: crate::world::Pose::planar(x, 0.5, 0.1, 0.0),
            linvel: [0.0; 3],
            angvel: [0.0; 3],
            wheel_contacts: [true; 4],
            chassis_contact: false,
            time,
        };
        // Driving across the map: nothing fires, wherever a goal might have been.
        for k in 0..5 {
            assert_eq!(
                m.check(&at(0.1 + 0.2 * k as f32, k as f32 / crate::world::MODEL_HZ)),
                None
            );
        }
        // Standing still: stuck, as with a goal.
        let events: Vec<_> = (0..4).map(|k| m.check(&at(0.9, 2.0 + k as f32))).collect();
        assert_eq!(events.last(), Some(&Some(Event::Stuck)), "{events:?}");
    }
}
