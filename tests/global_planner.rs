//! The global planner end to end: traversability grids from elevation maps built inline, A*
//! against an independent Dijkstra, the shortcut pass, errors, and the desired poses for IKD.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::f32::consts::FRAC_PI_2;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vertiformer::Error;
use vertiformer::planner::{GlobalPath, Traversability, TraversabilityGrid};
use vertiformer::world::{ElevationMap, Fill, Pose};

/// A 3 m × 2 m map at 0.05 m/cell with a 0.5 m wall along column 30, open on rows `gap`.
fn walled(gap: std::ops::Range<usize>) -> ElevationMap {
    let (rows, cols) = (40, 60);
    let heights = (0..rows * cols)
        .map(|i| {
            let (r, c) = (i / cols, i % cols);
            if c == 30 && !gap.contains(&r) {
                0.5
            } else {
                0.0
            }
        })
        .collect();
    ElevationMap::new(0.05, [0.0, 0.0], rows, cols, heights, Fill::Min).unwrap()
}

/// Rolling terrain with rocks: a sum of seeded Gaussian bumps and 1% unknown cells.
fn bumps(seed: u64, rows: usize, cols: usize, res: f32) -> ElevationMap {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (w, h) = (cols as f32 * res, rows as f32 * res);
    let rocks: Vec<[f32; 4]> = (0..14)
        .map(|_| {
            [
                rng.random_range(0.0..w),
                rng.random_range(0.0..h),
                rng.random_range(0.05..0.25),
                rng.random_range(-0.1..0.5),
            ]
        })
        .collect();
    let heights = (0..rows * cols)
        .map(|i| {
            if rng.random::<f32>() < 0.01 {
                return f32::NAN;
            }
            let (x, y) = ((i % cols) as f32 * res, (i / cols) as f32 * res);
            rocks
                .iter()
                .map(|&[cx, cy, s, a]| {
                    a * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * s * s)).exp()
                })
                .sum()
        })
        .collect();
    ElevationMap::new(res, [0.0, 0.0], rows, cols, heights, Fill::Min).unwrap()
}

/// The planner's move rules, searched without a heuristic: 8-connected, a move costs its
/// length times the mean of its two cells' costs, diagonals need both side cells traversable.
fn dijkstra(grid: &TraversabilityGrid, s: (usize, usize), t: (usize, usize)) -> Option<f64> {
    let (rows, cols) = (grid.rows(), grid.cols());
    let ok = |r: isize, c: isize| r >= 0 && c >= 0 && grid.cost(r as usize, c as usize).is_finite();
    let mut dist = vec![f64::INFINITY; rows * cols];
    let mut heap = BinaryHeap::new();
    dist[s.0 * cols + s.1] = 0.0;
    // Non-negative f64s order like their bit patterns.
    heap.push(Reverse((0f64.to_bits(), s.0 * cols + s.1)));
    while let Some(Reverse((d, i))) = heap.pop() {
        let d = f64::from_bits(d);
        if d > dist[i] {
            continue;
        }
        if i == t.0 * cols + t.1 {
            return Some(d);
        }
        let (r, c) = ((i / cols) as isize, (i % cols) as isize);
        for dr in -1..=1 {
            for dc in -1..=1 {
                let diagonal = dr != 0 && dc != 0;
                if (dr, dc) == (0, 0)
                    || !ok(r + dr, c + dc)
                    || (diagonal && !(ok(r + dr, c) && ok(r, c + dc)))
                {
                    continue;
                }
                let j = (r + dr) as usize * cols + (c + dc) as usize;
                let len = if diagonal { 2f64.sqrt() } else { 1.0 };
                let (ci, cj) = (grid.costs()[i] as f64, grid.costs()[j] as f64);
                let nd = d + grid.resolution() as f64 * len * (ci + cj) / 2.0;
                if nd < dist[j] {
                    dist[j] = nd;
                    heap.push(Reverse((nd.to_bits(), j)));
                }
            }
        }
    }
    None
}

/// Every point of every segment of `path`, sampled each 1/8 cell, lies on a traversable cell.
fn assert_traversable(grid: &TraversabilityGrid, path: &GlobalPath) {
    let step = grid.resolution() / 8.0;
    for w in path.waypoints().windows(2) {
        let len = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        let n = (len / step).ceil() as usize;
        for i in 0..=n {
            let t = i as f32 / n as f32;
            let (x, y) = (
                w[0][0] + t * (w[1][0] - w[0][0]),
                w[0][1] + t * (w[1][1] - w[0][1]),
            );
            let (r, c) = grid.cell_of(x, y).expect("path point on the map");
            assert!(grid.cost(r, c).is_finite(), "({x}, {y}) is untraversable");
        }
    }
}

fn octile(a: [f32; 2], b: [f32; 2]) -> f32 {
    let (dx, dy) = ((b[0] - a[0]).abs(), (b[1] - a[1]).abs());
    dx.max(dy) - dx.min(dy) + 2f32.sqrt() * dx.min(dy)
}

#[test]
fn flat_ground_gives_a_straight_path() {
    let map = ElevationMap::flat(0.02, [0.0, 0.0], 125, 200, 0.0).unwrap();
    let grid = Traversability::default().grid(&map).unwrap();
    assert!(grid.costs().iter().all(|&c| c == 1.0));
    let (start, goal) = ([0.205, 0.193], [3.8, 2.3]);
    let raw = grid.astar(start, goal).unwrap();
    let (a, b) = (raw.waypoints()[0], *raw.waypoints().last().unwrap());
    // Endpoints snapped to cell centres (within half a cell).
    assert!(
        (a[0] - 0.2).abs() < 1e-5 && (a[1] - 0.2).abs() < 1e-5,
        "{a:?}"
    );
    assert!(
        (b[0] - 3.8).abs() < 1e-5 && (b[1] - 2.3).abs() < 1e-5,
        "{b:?}"
    );
    // On a grid of unit costs the cheapest 8-connected path is exactly octile long, at most
    // 1.0824 (= the octile/Euclidean bound at 22.5°) times the straight line; its cost is its
    // length (cost 1 per metre). 1e-4 relative: f32 sums of a few hundred steps.
    let euclid = (b[0] - a[0]).hypot(b[1] - a[1]);
    let oct = octile(a, b);
    assert!(
        (raw.length() - oct).abs() < 1e-4 * oct,
        "{} vs {oct}",
        raw.length()
    );
    assert!(raw.length() <= 1.0824 * euclid);
    assert!((raw.cost().unwrap() as f32 - raw.length()).abs() < 1e-4 * oct);
    // The shortcut pass leaves the straight segment.
    let path = grid.plan(start, goal).unwrap();
    assert_eq!(path.waypoints(), &[a, b]);
    assert!((path.length() - euclid).abs() < 1e-5 * euclid);
    assert!((path.cost().unwrap() as f32 - euclid).abs() < 1e-5 * euclid);
}

#[test]
fn a_wall_is_crossed_through_its_gap() {
    let map = walled(18..34);
    let grid = Traversability::default().grid(&map).unwrap();
    for r in (0..18).chain(34..40) {
        assert_eq!(grid.cost(r, 30), f32::INFINITY, "wall cell ({r}, 30)");
    }
    let (start, goal) = ([0.5, 0.3], [2.5, 0.3]);
    let raw = grid.astar(start, goal).unwrap();
    for &[x, y] in raw.waypoints() {
        let (r, c) = grid.cell_of(x, y).unwrap();
        assert!(grid.cost(r, c).is_finite(), "({x}, {y}) untraversable");
    }
    // Consecutive waypoints of the raw path are neighbouring cells.
    for w in raw.waypoints().windows(2) {
        let d = (w[1][0] - w[0][0]).abs().max((w[1][1] - w[0][1]).abs());
        assert!((d - 0.05).abs() < 1e-5, "{w:?}");
    }
    let crossing: Vec<f32> = raw
        .waypoints()
        .iter()
        .filter(|p| (p[0] - 1.5).abs() < 1e-4)
        .map(|p| p[1])
        .collect();
    assert!(!crossing.is_empty());
    for y in crossing {
        assert!((0.9..=1.65).contains(&y), "crosses the wall at y = {y}");
    }
    // The detour is far longer than the 2 m straight line.
    assert!(raw.length() > 2.5, "{}", raw.length());
    let path = grid.plan(start, goal).unwrap();
    assert_traversable(&grid, &path);
    assert!(path.waypoints().len() < raw.waypoints().len());
    assert!(path.cost().unwrap() <= raw.cost().unwrap() * (1.0 + 1e-9));
    assert!(path.length() <= raw.length());
}

#[test]
fn bad_endpoints_are_errors_naming_them() {
    let closed = Traversability::default().grid(&walled(0..0)).unwrap();
    let e = closed.astar([0.5, 0.3], [2.5, 0.3]).unwrap_err();
    assert!(
        matches!(
            e,
            Error::Unreachable {
                start: [0.5, 0.3],
                goal: [2.5, 0.3]
            }
        ),
        "{e}"
    );
    let m = e.to_string();
    assert!(m.contains("goal") && m.contains("cannot be reached"), "{m}");
    let e = closed.plan([0.5, 0.3], [1.5, 0.3]).unwrap_err();
    assert!(
        matches!(&e, Error::Untraversable { what, x: 1.5, y: 0.3, col: 30, .. } if what == "goal"),
        "{e}"
    );
    let m = e.to_string();
    assert!(m.contains("goal") && m.contains("untraversable"), "{m}");
    let e = closed.astar([1.5, 1.0], [0.5, 0.3]).unwrap_err();
    assert!(
        matches!(&e, Error::Untraversable { what, row: 20, col: 30, .. } if what == "start"),
        "{e}"
    );
    let m = e.to_string();
    assert!(m.contains("start") && m.contains("untraversable"), "{m}");
    let e = closed.astar([-0.1, 0.3], [0.5, 0.3]).unwrap_err();
    assert!(
        matches!(&e, Error::OffMap { what, x: -0.1, y: 0.3, .. } if what == "start"),
        "{e}"
    );
    let m = e.to_string();
    assert!(m.contains("start") && m.contains("off the map"), "{m}");
    let e = closed.astar([0.5, 0.3], [0.5, 2.1]).unwrap_err();
    assert!(
        matches!(&e, Error::OffMap { what, x: 0.5, y: 2.1, .. } if what == "goal"),
        "{e}"
    );
    let m = e.to_string();
    assert!(m.contains("goal") && m.contains("off the map"), "{m}");
    let e = closed.astar([f32::NAN, 0.3], [0.5, 0.3]).unwrap_err();
    assert!(
        matches!(&e, Error::OffMap { what, x, .. } if what == "start" && x.is_nan()),
        "{e}"
    );
}

#[test]
fn astar_finds_the_cost_dijkstra_finds() {
    let (mut reached, mut unreachable) = (0, 0);
    for seed in 0..12 {
        let map = bumps(seed, 50, 70, 0.04);
        let grid = Traversability::default().grid(&map).unwrap();
        let costs = grid.costs();
        assert!(
            costs.iter().any(|&c| c.is_finite() && c > 1.5),
            "seed {seed}: varied costs"
        );
        assert!(
            costs.iter().any(|c| c.is_infinite()),
            "seed {seed}: obstacles"
        );
        let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
        let mut pick = || loop {
            let (r, c) = (rng.random_range(0..50), rng.random_range(0..70));
            if grid.cost(r, c).is_finite() {
                return (r, c);
            }
        };
        for _ in 0..4 {
            let (s, t) = (pick(), pick());
            let found = grid.astar(grid.centre(s.0, s.1), grid.centre(t.0, t.1));
            match dijkstra(&grid, s, t) {
                Some(best) => {
                    reached += 1;
                    let path = found.unwrap();
                    let cost = path.cost().unwrap();
                    // Optimal up to rounding: 1e-9 relative covers f64 sums of a few hundred
                    // moves taken in another order; a worse path differs by far more.
                    assert!(
                        (cost - best).abs() <= 1e-9 * best.max(1.0),
                        "seed {seed}: A* {cost} vs Dijkstra {best}"
                    );
                    // The reported cost is that of the cells visited.
                    let mut again = 0.0;
                    for w in path.waypoints().windows(2) {
                        let (a, b) = (
                            grid.cell_of(w[0][0], w[0][1]),
                            grid.cell_of(w[1][0], w[1][1]),
                        );
                        let (a, b) = (a.unwrap(), b.unwrap());
                        let diagonal = a.0 != b.0 && a.1 != b.1;
                        let len = if diagonal { 2f64.sqrt() } else { 1.0 };
                        let (ca, cb) = (grid.cost(a.0, a.1) as f64, grid.cost(b.0, b.1) as f64);
                        again += grid.resolution() as f64 * len * (ca + cb) / 2.0;
                    }
                    assert!((again - cost).abs() <= 1e-9 * cost.max(1.0));
                    let short = grid
                        .plan(grid.centre(s.0, s.1), grid.centre(t.0, t.1))
                        .unwrap();
                    assert_traversable(&grid, &short);
                    assert!(short.cost().unwrap() <= cost * (1.0 + 1e-9));
                }
                None => {
                    unreachable += 1;
                    let e = found.unwrap_err();
                    assert!(matches!(e, Error::Unreachable { .. }), "{e}");
                    assert!(e.to_string().contains("goal"), "{e}");
                }
            }
        }
    }
    // The maps exercise both outcomes, mostly paths.
    assert!(
        reached >= 30 && unreachable >= 1,
        "{reached} reached, {unreachable} not"
    );
}

#[test]
fn poses_ahead_on_a_straight_path() {
    let map = ElevationMap::flat(0.05, [-1.0, -1.0], 41, 81, 0.3).unwrap();
    let path = GlobalPath::from_waypoints(vec![[0.0, 0.0], [2.0, 0.0]], 0.2).unwrap();
    assert_eq!(path.length(), 2.0);
    // The robot's body rides 0.12 m above the ground at 0.3 m; its desired poses do too.
    let from = Pose::planar(0.05, 0.02, 0.42, 0.4);
    let poses = path.poses_ahead(&map, &from, 0.1, 6).unwrap();
    assert_eq!(poses.len(), 6);
    for (k, p) in poses.iter().enumerate() {
        // 1e-5: f32 arc lengths below 1 m.
        let s = 0.05 + 0.1 * (k + 1) as f32;
        assert!((p.x - s).abs() < 1e-5 && p.y == 0.0, "{p:?}");
        assert_eq!((p.yaw, p.roll, p.pitch), (0.0, 0.0, 0.0));
        assert!((p.z - 0.42).abs() < 1e-6, "{p:?}");
    }
    assert!((path.remaining_from(&from).unwrap() - 1.95).abs() < 1e-5);
    // Near the goal the poses stop there and repeat.
    let end = path
        .poses_ahead(&map, &Pose::planar(1.93, -0.1, 0.3, 0.0), 0.1, 4)
        .unwrap();
    assert!((end[0].x - 2.0).abs() < 1e-6);
    assert!(end.iter().all(|p| *p == end[0]));
    assert_eq!(
        path.remaining_from(&Pose::planar(2.5, 0.0, 0.0, 0.0))
            .unwrap(),
        0.0
    );
}

#[test]
fn poses_ahead_turn_the_corner_of_an_l() {
    let map = ElevationMap::flat(0.05, [-1.0, -1.0], 61, 61, 0.0).unwrap();
    let path = GlobalPath::from_waypoints(vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], 0.2).unwrap();
    assert_eq!(path.length(), 2.0);
    let from = Pose::planar(0.52, -0.1, 0.0, 0.0);
    assert!((path.remaining_from(&from).unwrap() - 1.48).abs() < 1e-5);
    let poses = path.poses_ahead(&map, &from, 0.1, 16).unwrap();
    for (k, p) in poses.iter().enumerate() {
        let s = (0.52 + 0.1 * (k + 1) as f32).min(2.0);
        let (x, y, yaw) = if s < 1.0 {
            (s, 0.0, 0.0)
        } else {
            (1.0, s - 1.0, FRAC_PI_2)
        };
        assert!(
            (p.x - x).abs() < 1e-5 && (p.y - y).abs() < 1e-5,
            "pose {k}: {p:?}"
        );
        assert!((p.yaw - yaw).abs() < 1e-6, "pose {k}: {p:?}");
    }
    // Spaced by 0.1 m of arc: straight-line gaps are 0.1 except across the corner.
    for w in poses[..14].windows(2) {
        let d = (w[1].x - w[0].x).hypot(w[1].y - w[0].y);
        assert!((0.07..=0.1 + 1e-5).contains(&d), "{d}");
    }
    assert!(poses[14..].iter().all(|p| p.y == 1.0));
}

#[test]
fn poses_sit_on_the_terrain_with_the_documented_signs() {
    // h = 0.2·x: uphill along +x.
    let (rows, cols, res) = (41, 61, 0.05);
    let heights = (0..rows * cols)
        .map(|i| 0.2 * res * (i % cols) as f32)
        .collect();
    let map = ElevationMap::new(res, [0.0, 0.0], rows, cols, heights, Fill::Min).unwrap();
    let east = GlobalPath::from_waypoints(vec![[0.5, 1.0], [2.5, 1.0]], 0.2).unwrap();
    let p = east
        .poses_ahead(&map, &Pose::planar(0.5, 1.0, 0.1, 0.0), 0.5, 1)
        .unwrap()[0];
    // From a robot on the ground (0.1 m at x = 0.5), heading uphill: nose up, pitch negative. 1e-5: bilinear on a plane, heights < 1 m.
    assert!((p.pitch + 0.2f32.atan()).abs() < 1e-5, "{p:?}");
    assert!(p.roll.abs() < 1e-5 && (p.z - 0.2).abs() < 1e-5, "{p:?}");
    let north = GlobalPath::from_waypoints(vec![[1.5, 0.2], [1.5, 1.8]], 0.2).unwrap();
    let p = north
        .poses_ahead(&map, &Pose::planar(1.5, 0.2, 0.0, 0.0), 0.5, 1)
        .unwrap()[0];
    // Heading +y the ground rises to the right (+x): right side up, roll negative.
    assert!((p.roll + 0.2f32.atan()).abs() < 1e-5, "{p:?}");
    assert!(
        p.pitch.abs() < 1e-5 && (p.yaw - FRAC_PI_2).abs() < 1e-6,
        "{p:?}"
    );
}

#[test]
fn bad_path_inputs_are_errors_naming_them() {
    let map = ElevationMap::flat(0.05, [0.0, 0.0], 10, 10, 0.0).unwrap();
    let e = GlobalPath::from_waypoints(vec![], 0.2)
        .unwrap_err()
        .to_string();
    assert!(e.contains("waypoints"), "{e}");
    let e = GlobalPath::from_waypoints(vec![[0.0, f32::NAN]], 0.2)
        .unwrap_err()
        .to_string();
    assert!(e.contains("waypoints"), "{e}");
    let e = GlobalPath::from_waypoints(vec![[0.0, 0.0]], 0.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("baseline"), "{e}");
    let path = GlobalPath::from_waypoints(vec![[0.0, 0.0], [0.4, 0.0]], 0.2).unwrap();
    let here = Pose::planar(0.0, 0.0, 0.0, 0.0);
    let e = path
        .poses_ahead(&map, &here, 0.0, 3)
        .unwrap_err()
        .to_string();
    assert!(e.contains("spacing"), "{e}");
    let nan = Pose::planar(0.0, f32::NAN, 0.0, 0.0);
    let e = path
        .poses_ahead(&map, &nan, 0.1, 3)
        .unwrap_err()
        .to_string();
    assert!(e.contains("from"), "{e}");
    let e = path.remaining_from(&nan).unwrap_err().to_string();
    assert!(e.contains("pose"), "{e}");
    // A one-point path keeps the robot's heading.
    let point = GlobalPath::from_waypoints(vec![[0.2, 0.2], [0.2, 0.2]], 0.2).unwrap();
    assert_eq!(point.waypoints().len(), 1);
    let p = point
        .poses_ahead(&map, &Pose::planar(0.0, 0.0, 0.0, 1.0), 0.1, 2)
        .unwrap();
    assert_eq!(p[1], Pose::planar(0.2, 0.2, 0.0, 1.0));
}

#[test]
fn planning_is_deterministic() {
    // Seed 0 has a path corner to corner through its rocks (asserted below).
    let map = bumps(0, 125, 200, 0.02);
    let run = || {
        let grid = Traversability::default().grid(&map).unwrap();
        let path = grid.plan([0.3, 0.3], [3.7, 2.2]).unwrap();
        let from = Pose::planar(0.3, 0.3, 0.0, 0.0);
        let poses = path.poses_ahead(&map, &from, 0.1, 6).unwrap();
        (grid, path, poses)
    };
    let (a, b) = (run(), run());
    assert!(a.1.waypoints().len() > 2, "a path around rocks");
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, b.1);
    assert_eq!(a.2, b.2);
}
