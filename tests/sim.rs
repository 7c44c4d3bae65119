//! The rigid-body simulator (`vertiformer::sim`): determinism, the turning radius against the
//! bicycle model, step climbing, side slopes, the map/rapier frame conversion, every event and
//! the errors on bad input. Small maps and a few simulated seconds each.
#![cfg(feature = "sim")]

use std::f32::consts::{FRAC_PI_2, PI};
use std::sync::Arc;

use vertiformer::Error;
use vertiformer::sim::{
    Event, EventMonitor, EventRules, SimOptions, SimState, Simulator, VehicleParams,
};
use vertiformer::world::{ElevationMap, Fill, terrain::RockTestbed};

/// A map of `length × width` metres from the origin at `res` m/cell with heights `h(x, y)`.
fn map(length: f32, width: f32, res: f32, h: impl Fn(f32, f32) -> f32) -> Arc<ElevationMap> {
    let cols = (length / res).round() as usize + 1;
    let rows = (width / res).round() as usize + 1;
    let heights = (0..rows * cols)
        .map(|i| h((i % cols) as f32 * res, (i / cols) as f32 * res))
        .collect();
    Arc::new(ElevationMap::new(res, [0.0, 0.0], rows, cols, heights, Fill::Min).unwrap())
}

fn drive(sim: &mut Simulator, action: [f32; 2], steps: usize) -> Vec<SimState> {
    (0..steps).map(|_| sim.step(action).unwrap()).collect()
}

/// Steps `action` until the monitor fires (at most `max_steps`).
fn run_until_event(
    sim: &mut Simulator,
    monitor: &mut EventMonitor,
    action: [f32; 2],
    max_steps: usize,
) -> Option<(Event, SimState)> {
    (0..max_steps).find_map(|_| {
        let s = sim.step(action).unwrap();
        monitor.check(&s).map(|e| (e, s))
    })
}

fn sloped_start() -> SimOptions {
    SimOptions {
        max_start_slope: FRAC_PI_2,
        ..SimOptions::default()
    }
}

#[test]
fn same_inputs_give_the_same_trajectory_bit_for_bit() {
    let bed = RockTestbed {
        length: 2.4,
        width: 1.2,
        resolution: 0.03,
        rocks: 12,
        rock_height: [0.02, 0.12],
        planks: 1,
        clear_margin: 0.6,
        max_height: 0.15,
        seed: 3,
        ..RockTestbed::default()
    };
    let m = Arc::new(bed.generate().unwrap());
    let ([sx, sy, _], _) = bed.start_goal();
    let run = || {
        let mut sim = Simulator::new(m.clone(), VehicleParams::default(), [sx, sy, 0.0]).unwrap();
        (0..12)
            .map(|k| {
                let s = sim.step([0.9, 0.8 * (k as f32 * 0.7).sin()]).unwrap();
                s.pose.to_array().map(f32::to_bits)
            })
            .collect::<Vec<_>>()
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    // It went somewhere (over rocks), so the comparison means something.
    let last = a.last().unwrap().map(f32::from_bits);
    assert!(last[0] - sx > 1.0, "{last:?}");
}

#[test]
fn full_steering_circles_on_the_bicycle_model_radius() {
    let params = VehicleParams::default();
    let m = map(4.0, 4.0, 0.05, |_, _| 0.0);
    let mut sim = Simulator::new(m, params.clone(), [2.0, 1.0, 0.0]).unwrap();
    let states = drive(&mut sim, [0.5, 10.0], 21);
    // The rear axle's centre moves on the bicycle model's circle.
    let pts: Vec<[f64; 2]> = states[3..]
        .iter()
        .map(|s| {
            let (sin, cos) = s.pose.yaw.sin_cos();
            let back = params.wheelbase / 2.0;
            [
                f64::from(s.pose.x - back * cos),
                f64::from(s.pose.y - back * sin),
            ]
        })
        .collect();
    let (cx, cy, radius) = fit_circle(&pts);
    let want = params.min_turn_radius();
    let err = (radius as f32 - want).abs() / want;
    eprintln!(
        "full-steering circle: radius {radius:.3} m, bicycle model {want:.3} m ({:.1} %), \
         centre ({cx:.3}, {cy:.3})",
        err * 100.0
    );
    assert!(err < 0.10, "radius {radius} vs {want}");
    // A positive angular velocity turns left: the centre lies on the +y side.
    assert!(cy > 1.4 && (cx - 2.0).abs() < 0.2, "centre ({cx}, {cy})");
    assert!(states.iter().all(|s| s.wheel_contacts == [true; 4]));
}

/// Least-squares circle through `pts` (Kåsa's fit): `(cx, cy, r)`.
fn fit_circle(pts: &[[f64; 2]]) -> (f64, f64, f64) {
    // x² + y² = 2·cx·x + 2·cy·y + c, solved by the normal equations.
    let mut a = [[0.0f64; 3]; 3];
    let mut b = [0.0f64; 3];
    for &[x, y] in pts {
        let row = [2.0 * x, 2.0 * y, 1.0];
        let rhs = x * x + y * y;
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += row[i] * row[j];
            }
            b[i] += row[i] * rhs;
        }
    }
    // Cramer's rule on the 3×3 system.
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    let solve = |k: usize| {
        let mut m = a;
        for i in 0..3 {
            m[i][k] = b[i];
        }
        det(m) / d
    };
    let (cx, cy, c) = (solve(0), solve(1), solve(2));
    (cx, cy, (c + cx * cx + cy * cy).sqrt())
}

/// Drives at 1 m/s for 3 s towards a step of `height` at x = 1.5 m; the final state.
fn try_step(height: f32) -> SimState {
    let m = map(4.0, 1.0, 0.01, |x, _| if x >= 1.5 { height } else { 0.0 });
    let mut sim = Simulator::new(m, VehicleParams::default(), [0.9, 0.5, 0.0]).unwrap();
    *drive(&mut sim, [1.0, 0.0], 9).last().unwrap()
}

#[test]
fn a_step_of_one_wheel_radius_is_climbed_and_two_stall() {
    let r = VehicleParams::default().wheel_radius;
    let low = try_step(r);
    eprintln!("step {r} m: final x {:.3}, z {:.3}", low.pose.x, low.pose.z);
    // The rear wheels (0.17 m behind the centre) are over the step, the chassis raised.
    assert!(low.pose.x > 1.5 + 0.17 + r, "{low:?}");
    assert!(low.pose.z > r + 0.1, "{low:?}");
    let high = try_step(2.0 * r);
    eprintln!("step {} m: final x {:.3}", 2.0 * r, high.pose.x);
    // The front wheels stay against the face.
    assert!(high.pose.x < 1.5 - 0.17, "{high:?}");
}

/// Drives `params` at `speed` for `steps` model steps from x = 0.9 m over `m`; the final state
/// and the largest |roll| on the way.
fn drive_over(
    params: VehicleParams,
    m: Arc<ElevationMap>,
    speed: f32,
    steps: usize,
) -> (SimState, f32) {
    let mut sim = Simulator::new(m, params, [0.9, 0.5, 0.0]).unwrap();
    let states = drive(&mut sim, [speed, 0.0], steps);
    let roll = states.iter().map(|s| s.pose.roll.abs()).fold(0.0, f32::max);
    (*states.last().unwrap(), roll)
}

/// A rounded rock `height` high and 0.2 m in radius centred at (1.7, `y`): a raised cosine.
fn rock(height: f32, y: f32) -> Arc<ElevationMap> {
    map(4.5, 1.0, 0.01, move |px, py| {
        let d = (px - 1.7).hypot(py - y) / 0.2;
        if d < 1.0 {
            height * (0.5 + 0.5 * (std::f32::consts::PI * d).cos())
        } else {
            0.0
        }
    })
}

#[test]
fn the_climber_climbs_a_wheel_diameter_and_crosses_rocks_under_one_side() {
    let climber = VehicleParams::climber;
    let r = climber().wheel_radius;
    let rear = climber().wheelbase / 2.0;
    let step = |h: f32| map(4.5, 1.0, 0.01, move |x, _| if x >= 1.5 { h } else { 0.0 });
    // At 0.5 m/s for 14 steps (4.7 s): a step of one wheel diameter is climbed, the rear
    // wheels over it and the chassis raised by it ...
    let (up, _) = drive_over(climber(), step(2.0 * r), 0.5, 14);
    eprintln!(
        "climber, step {} m: x {:.3}, z {:.3}",
        2.0 * r,
        up.pose.x,
        up.pose.z
    );
    assert!(
        up.pose.x > 1.5 + rear + r && up.pose.z > 2.0 * r + 0.1,
        "{up:?}"
    );
    // ... where the default crawler stalls against it ...
    let (stalled, _) = drive_over(VehicleParams::default(), step(2.0 * r), 0.5, 14);
    assert!(stalled.pose.x < 1.5, "{stalled:?}");
    // ... and 0.15 m stops the climber with its rear wheels below.
    let (high, _) = drive_over(climber(), step(0.15), 0.5, 14);
    eprintln!("climber, step 0.15 m: x {:.3}", high.pose.x);
    assert!(high.pose.x < 1.5 + rear, "{high:?}");
    // Rounded rocks of 0.10 and 0.15 m under the left wheels (0.19 m left of the centre line)
    // are crossed upright, the chassis rolling over them.
    for h in [0.10, 0.15] {
        let (past, roll) = drive_over(climber(), rock(h, 0.5 + climber().track / 2.0), 0.5, 14);
        eprintln!(
            "climber, rock {h} m under the left wheels: x {:.3}, max roll {roll:.3}",
            past.pose.x
        );
        assert!(past.pose.x > 1.7 + 0.2 + rear + r, "{h}: {past:?}");
        assert!((0.1..0.6).contains(&roll), "{h}: max roll {roll}");
    }
    // A 0.10 m rock between the wheels meets the chassis floor: high-centred.
    let (centred, _) = drive_over(climber(), rock(0.10, 0.5), 0.5, 14);
    assert!(centred.pose.x < 1.7 + 0.2, "{centred:?}");
}

/// The vehicle parked (braked) across a side slope of `degrees` rising towards +y, after 2/3 s.
fn on_side_slope(degrees: f32, friction: f32) -> (SimState, SimState, Option<Event>) {
    let t = degrees.to_radians().tan();
    let m = map(1.2, 2.0, 0.02, |_, y| y * t);
    let params = VehicleParams {
        friction,
        ..VehicleParams::default()
    };
    let mut sim =
        Simulator::with_options(m.clone(), params, [0.6, 1.4, 0.0], sloped_start()).unwrap();
    let start = sim.state();
    let mut monitor = EventMonitor::new(EventRules::new([0.6, 0.2]), &m).unwrap();
    let mut event = None;
    let mut last = start;
    for _ in 0..2 {
        last = sim.step([0.0, 0.0]).unwrap();
        event = event.or(monitor.check(&last));
    }
    (start, last, event)
}

#[test]
fn side_slopes_hold_slide_and_roll_as_friction_and_tipping_predict() {
    // Friction 0.9 holds up to atan(0.9) = 42°.
    let (a, b, _) = on_side_slope(30.0, 0.9);
    eprintln!(
        "30° μ 0.9: slid {:.3} m, roll {:.1}°",
        a.pose.y - b.pose.y,
        b.pose.roll.to_degrees()
    );
    assert!((a.pose.y - b.pose.y).abs() < 0.02, "{a:?} → {b:?}");
    assert!((b.pose.roll.to_degrees() - 30.0).abs() < 3.0, "{b:?}");
    // ... and slides on 50°, without rolling (tipping needs about 60°).
    let (a, b, e) = on_side_slope(50.0, 0.9);
    eprintln!(
        "50° μ 0.9: slid {:.3} m, roll {:.1}°",
        a.pose.y - b.pose.y,
        b.pose.roll.to_degrees()
    );
    assert!(a.pose.y - b.pose.y > 0.1, "{a:?} → {b:?}");
    assert_eq!(e, None);
    // With grip above the tipping angle (friction 3, atan 72°; the centre of mass 0.10 m up
    // and half the track 0.19 m out tip it at about 62°) 55° holds and 68° rolls it over.
    let (a, b, e) = on_side_slope(55.0, 3.0);
    eprintln!(
        "55° μ 3: slid {:.3} m, roll {:.1}°",
        a.pose.y - b.pose.y,
        b.pose.roll.to_degrees()
    );
    assert!(
        (a.pose.y - b.pose.y).abs() < 0.02 && e.is_none(),
        "{a:?} → {b:?}"
    );
    let (_, b, e) = on_side_slope(68.0, 3.0);
    eprintln!(
        "68° μ 3: roll {:.1}°, event {e:?}",
        b.pose.roll.to_degrees()
    );
    assert_eq!(e, Some(Event::Rollover), "{b:?}");
}

#[test]
fn frames_follow_rep_103() {
    // The simulated terrain is the map's: an asymmetric plane reads back where it should.
    let m = map(2.0, 1.0, 0.05, |x, y| 0.1 * x + 0.3 * y);
    let sim = Simulator::new(m.clone(), VehicleParams::default(), [1.0, 0.5, 0.0]).unwrap();
    for &(x, y) in &[(0.3, 0.2), (1.7, 0.8), (1.02, 0.11)] {
        let h = sim.terrain_height(x, y).unwrap();
        assert!((h - m.height_at(x, y, 0.0)).abs() < 1e-4, "({x}, {y}): {h}");
    }
    assert_eq!(sim.terrain_height(2.5, 0.5), None);

    // Up a 15° ramp along +x: nose up, which is negative pitch in REP 103.
    let t = 15f32.to_radians().tan();
    let m = map(3.0, 1.0, 0.02, |x, _| x * t);
    let mut sim = Simulator::new(m, VehicleParams::default(), [0.6, 0.5, 0.0]).unwrap();
    let s = *drive(&mut sim, [0.8, 0.0], 3).last().unwrap();
    eprintln!(
        "15° ramp: pitch {:.2}°, roll {:.2}°",
        s.pose.pitch.to_degrees(),
        s.pose.roll.to_degrees()
    );
    assert!((s.pose.pitch.to_degrees() + 15.0).abs() < 1.5, "{s:?}");
    assert!(
        s.pose.roll.abs() < 0.02 && s.linvel[0] > 0.5 && s.linvel[2] > 0.1,
        "{s:?}"
    );
    // Facing −x the same ramp slopes down: positive pitch.
    let m = map(3.0, 1.0, 0.02, |x, _| x * t);
    let sim = Simulator::new(m, VehicleParams::default(), [2.0, 0.5, PI]).unwrap();
    assert!(
        (sim.state().pose.pitch.to_degrees() - 15.0).abs() < 1.5,
        "{:?}",
        sim.state()
    );

    // Across a 15° slope rising towards +y (left): the left side up, positive roll.
    let m = map(2.0, 1.5, 0.02, |_, y| y * t);
    let sim = Simulator::new(m, VehicleParams::default(), [1.0, 0.75, 0.0]).unwrap();
    let s = sim.state();
    assert!((s.pose.roll.to_degrees() - 15.0).abs() < 1.5, "{s:?}");
    assert!(s.pose.pitch.abs() < 0.02, "{s:?}");

    // Heading +y (yaw π/2), forward is +y.
    let m = map(2.0, 2.0, 0.05, |_, _| 0.0);
    let mut sim = Simulator::new(m, VehicleParams::default(), [1.0, 0.5, FRAC_PI_2]).unwrap();
    let s = *drive(&mut sim, [1.0, 0.0], 2).last().unwrap();
    assert!(s.pose.y > 1.0 && (s.pose.x - 1.0).abs() < 0.02, "{s:?}");
    assert!(
        (s.pose.yaw - FRAC_PI_2).abs() < 0.02 && s.linvel[1] > 0.8,
        "{s:?}"
    );
}

#[test]
fn every_event_fires() {
    let flat = map(3.0, 1.0, 0.05, |_, _| 0.0);
    let params = VehicleParams::default;
    // Goal: straight ahead.
    let mut sim = Simulator::new(flat.clone(), params(), [0.5, 0.5, 0.0]).unwrap();
    let mut mon = EventMonitor::new(EventRules::new([2.0, 0.5]), &flat).unwrap();
    let (e, s) = run_until_event(&mut sim, &mut mon, [1.0, 0.0], 20).unwrap();
    assert_eq!(e, Event::Goal, "{s:?}");
    assert!((s.pose.x - 2.0).abs() <= 0.2 + 0.35, "{s:?}");
    // Off the map: the goal is behind.
    let mut sim = Simulator::new(flat.clone(), params(), [2.3, 0.5, 0.0]).unwrap();
    let mut mon = EventMonitor::new(EventRules::new([0.5, 0.5]), &flat).unwrap();
    let (e, s) = run_until_event(&mut sim, &mut mon, [1.5, 0.0], 20).unwrap();
    assert_eq!(e, Event::OffMap, "{s:?}");
    // Timeout: parked with a time limit shorter than the stuck window.
    let mut sim = Simulator::new(flat.clone(), params(), [0.5, 0.5, 0.0]).unwrap();
    let rules = EventRules {
        time_limit: 1.0,
        ..EventRules::new([2.5, 0.5])
    };
    let mut mon = EventMonitor::new(rules, &flat).unwrap();
    let (e, s) = run_until_event(&mut sim, &mut mon, [0.0, 0.0], 20).unwrap();
    assert_eq!((e, s.time), (Event::Timeout, 1.0));
    // Stuck: against a step of three wheel radii.
    let wall = map(3.0, 1.0, 0.02, |x, _| if x >= 1.2 { 0.18 } else { 0.0 });
    let mut sim = Simulator::new(wall.clone(), params(), [0.8, 0.5, 0.0]).unwrap();
    let rules = EventRules {
        stuck_window: 6,
        ..EventRules::new([2.5, 0.5])
    };
    let mut mon = EventMonitor::new(rules, &wall).unwrap();
    let (e, s) = run_until_event(&mut sim, &mut mon, [1.5, 0.0], 30).unwrap();
    assert_eq!(e, Event::Stuck, "{s:?}");
    assert!(s.pose.x < 1.2, "{s:?}");
    // Rollover: parked across a 68° slope with grip to spare.
    let (_, _, e) = on_side_slope(68.0, 3.0);
    assert_eq!(e, Some(Event::Rollover));
}

#[test]
fn bad_input_is_a_clear_error() {
    let flat = map(2.0, 1.0, 0.05, |_, _| 0.0);
    let p = VehicleParams::default;
    let err = |r: vertiformer::Result<Simulator>| r.unwrap_err().to_string();
    // Off the map, and a wheel hanging off it.
    let e = err(Simulator::new(flat.clone(), p(), [3.0, 0.5, 0.0]));
    assert!(e.contains("start") && e.contains("off the map"), "{e}");
    let e = err(Simulator::new(flat.clone(), p(), [0.1, 0.5, 0.0]));
    assert!(e.contains("wheel") && e.contains("off the map"), "{e}");
    let e = err(Simulator::new(flat.clone(), p(), [f32::NAN, 0.5, 0.0]));
    assert!(e.contains("start"), "{e}");
    // A rock between the wheels, through the chassis.
    let rock = map(2.0, 1.0, 0.02, |x, _| {
        if (x - 1.0).abs() < 0.05 { 0.2 } else { 0.0 }
    });
    let e = err(Simulator::new(rock, p(), [1.0, 0.5, 0.0]));
    assert!(e.contains("start") && e.contains("rock face"), "{e}");
    // Too steep to stand.
    let t = 40f32.to_radians().tan();
    let steep = map(2.0, 1.0, 0.02, |x, _| x * t);
    let e = err(Simulator::new(steep, p(), [1.0, 0.5, 0.0]));
    assert!(e.contains("start") && e.contains("too steep"), "{e}");
    // Zero, negative and non-finite parameters name the field.
    for (name, bad) in [
        (
            "params.wheel_radius",
            VehicleParams {
                wheel_radius: 0.0,
                ..p()
            },
        ),
        (
            "params.motor_torque",
            VehicleParams {
                motor_torque: -1.0,
                ..p()
            },
        ),
        (
            "params.chassis_mass",
            VehicleParams {
                chassis_mass: f32::INFINITY,
                ..p()
            },
        ),
    ] {
        let e = err(Simulator::new(flat.clone(), bad, [1.0, 0.5, 0.0]));
        assert!(e.contains(name), "{e}");
    }
    // A non-finite action.
    let mut sim = Simulator::new(flat.clone(), p(), [1.0, 0.5, 0.0]).unwrap();
    let e = sim.step([f32::NAN, 0.0]).unwrap_err();
    assert!(
        matches!(&e, Error::Input { name, .. } if name == "action"),
        "{e}"
    );
}
