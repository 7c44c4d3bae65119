//! The benchmark's terrain families (issue 20), built in so that `eval --terrain` can name them:
//! terrains on which the learned kinodynamics, not the map alone, should decide the outcome.
//!
//! Every family is a 6 m × 3 m map at 0.02 m whose start and goal lie on level landings at
//! `x = ∓2.5` (so that a vehicle can stand at both), with the test section between `x = −1.5`
//! and `x = 1.5` and smooth blends over the half metre on each side:
//!
//! - `cross-slope:DEG` (family A): a traverse across a slope of DEG degrees rising to +y, with a
//!   0.25 m drop on its downhill side from `y = −0.45`: a vehicle that slides or turns downhill
//!   falls off it.
//! - `ramp:DEG` (family B): a direct ramp of DEG degrees up to a plateau 0.6 m high, so the
//!   ramp is `0.6 / tan(DEG)` long, starting at `x = −1.2`.
//! - `tip:DEG` (family C): a cross-slope of DEG (near the rollover angle) with a one-sided
//!   ledge of 0.08 m under the uphill wheels along the middle metre of the traverse.
//! - `slope-turn:DEG` (family D): a 25° slope rising to +y over the whole map and a 0.4 m wall
//!   up it along `y = 0` from the left edge to `x = 0`; the start lies below the wall, the goal
//!   above it at DEG degrees (90 to 180) round the wall's end, so the vehicle turns by about DEG
//!   on the slope to get there. Its pairs are on the slope, not on landings.
//! - `boulders:H` (family E): a field of rounded boulders up to H metres high (0.1 to 0.25 m in
//!   the benchmark; at most 0.5) across the test section, their places, radii (0.1 to 0.2 m)
//!   and heights (H/2 to H) drawn from the seed: rocks a climbing vehicle crosses under one side
//!   and tips on, or high-centres on between its wheels.
//! - `flat` (family F): level ground, the control.
//!
//! A seed (`cross-slope:30:7`) draws low swells (up to 0.01 m, 1.5–3 m long) over the whole map and the
//! lateral offsets of the ten start/goal pairs (within ±0.2 m of the centre line); the same
//! seed always gives the same terrain.

use std::f32::consts::TAU;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::world::terrain::map::{ElevationMap, Fill};

/// Map extent along the traverse (m).
const LENGTH: f32 = 6.0;
/// Map extent across it (m).
const WIDTH: f32 = 3.0;
/// Metres per cell.
const RESOLUTION: f32 = 0.02;
/// Where the full test section ends (|x|, m); it blends to level over the next half metre.
const SECTION: f32 = 1.5;
/// The blend's length (m).
const BLEND: f32 = 0.5;
/// Start and goal distance from the centre (m), on the landings.
const LANDING: f32 = 2.5;
/// Start/goal pairs per terrain.
const PAIRS: usize = 10;
/// Largest lateral offset of a pair from the centre line (m).
const PAIR_SPREAD: f32 = 0.2;
/// Largest amplitude of one of the seeded swells (m; wavelengths 1.5 to 3 m).
const SWELL: f32 = 0.01;
/// The cross-slope's downhill drop: where it starts (y, m) and how deep it is (m).
const DROP: (f32, f32) = (-0.45, 0.25);
/// The tip family's ledge: its height (m), across (y from, to) and along (|x| up to).
const LEDGE: (f32, [f32; 2], f32) = (0.08, [0.1, 0.5], 0.5);
/// The ramp's plateau height (m) and where the ramp starts (x, m).
const RAMP: (f32, f32) = (0.6, -1.2);
/// The turn family's slope (degrees), its wall's height (m) and half thickness (m).
const TURN: (f32, f32, f32) = (25.0, 0.4, 0.05);
/// The boulder field: how many boulders, their radii (m), and the tallest a field may ask for.
const BOULDERS: (usize, [f32; 2], f32) = (14, [0.1, 0.2], 0.5);

/// Start/goal pairs, `(x, y)` each (m).
pub type Pairs = Vec<([f32; 2], [f32; 2])>;

/// Which family, with its angle in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Family {
    /// A: a cross-slope traverse with a drop downhill.
    CrossSlope(f32),
    /// B: a direct ramp up to a plateau.
    Ramp(f32),
    /// C: a cross-slope with a one-sided ledge under the uphill wheels.
    Tip(f32),
    /// D: a turn of this many degrees round a wall's end on a 25° slope.
    SlopeTurn(f32),
    /// E: a boulder field, the tallest boulders this many metres high.
    Boulders(f32),
    /// F: level ground.
    Flat,
}

/// One family's terrain: the family and the seed of its swells and pairs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FamilyTerrain {
    /// Which family.
    pub family: Family,
    /// Seed of every random draw.
    pub seed: u64,
}

impl Family {
    /// `cross-slope:DEG`, `ramp:DEG`, `tip:DEG`, `slope-turn:DEG`, `boulders:H` or `flat`,
    /// without a seed; `None` for a name of no family. A bad angle or height is an error naming
    /// `terrain`.
    pub fn parse(name: &str, angle: Option<&str>) -> Option<Result<Family>> {
        if name == "boulders" {
            let max = BOULDERS.2;
            return Some(match angle.map(str::parse::<f32>) {
                Some(Ok(h)) if h.is_finite() && h > 0.0 && h <= max => Ok(Family::Boulders(h)),
                _ => Err(Error::input(
                    "terrain",
                    format!("`boulders` needs a height in (0, {max}] m: `boulders:H[:SEED]`"),
                )),
            });
        }
        let make: fn(f32) -> Family = match name {
            "cross-slope" => Family::CrossSlope,
            "ramp" => Family::Ramp,
            "tip" => Family::Tip,
            "slope-turn" => Family::SlopeTurn,
            "flat" => {
                return Some(match angle {
                    None => Ok(Family::Flat),
                    Some(a) => Err(Error::input(
                        "terrain",
                        format!("`flat` takes no angle, got `{a}`"),
                    )),
                });
            }
            _ => return None,
        };
        let Some(a) = angle else {
            return Some(Err(Error::input(
                "terrain",
                format!("`{name}` needs an angle in degrees: `{name}:DEG[:SEED]`"),
            )));
        };
        Some(match a.parse::<f32>() {
            Ok(deg) if deg.is_finite() && deg > 0.0 && deg <= max_angle(name) => Ok(make(deg)),
            _ => Err(Error::input(
                "terrain",
                format!(
                    "`{a}` in `{name}:{a}` is not an angle in (0, {}] degrees",
                    max_angle(name)
                ),
            )),
        })
    }

    /// The identifier `eval` reports (`cross-slope:30`).
    pub fn id(&self) -> String {
        match *self {
            Family::CrossSlope(a) => format!("cross-slope:{a}"),
            Family::Ramp(a) => format!("ramp:{a}"),
            Family::Tip(a) => format!("tip:{a}"),
            Family::SlopeTurn(a) => format!("slope-turn:{a}"),
            Family::Boulders(h) => format!("boulders:{h}"),
            Family::Flat => "flat".into(),
        }
    }

    /// The height of the family's shape at `(x, y)` (before the swells; the boulders are
    /// added apart, [`Boulder::height`]).
    fn height(&self, x: f32, y: f32) -> f32 {
        let cross = |deg: f32| blend(x) * deg.to_radians().tan() * y;
        match *self {
            Family::CrossSlope(deg) => {
                let (from, depth) = DROP;
                cross(deg) - blend(x) * depth * smoothstep((from - y) / 0.1)
            }
            Family::Tip(deg) => {
                let (h, [y0, y1], half) = LEDGE;
                let across = smoothstep((y - y0) / 0.05) * smoothstep((y1 - y) / 0.05);
                let along = smoothstep((half - x.abs()) / 0.1);
                cross(deg) + h * across * along
            }
            Family::Ramp(deg) => {
                let (top, from) = RAMP;
                let run = top / deg.to_radians().tan();
                // A rounded ramp: the grade reached within 0.1 m of each end.
                let t = (x - from) / run;
                top * smooth_ramp(t, 0.1 / run)
            }
            Family::SlopeTurn(_) => {
                let (grade, wall, half) = TURN;
                let along = smoothstep(-x / 0.05);
                let across = smoothstep((half - y.abs()) / 0.03);
                grade.to_radians().tan() * y + wall * along * across
            }
            Family::Boulders(_) | Family::Flat => 0.0,
        }
    }

    /// The family's start and goal before the seed's jitter.
    fn pair(&self) -> ([f32; 2], [f32; 2]) {
        match *self {
            Family::SlopeTurn(deg) => {
                let a = deg.to_radians();
                ([-1.5, -0.6], [0.3 + a.cos(), 0.4 + a.sin()])
            }
            _ => ([-LANDING, 0.0], [LANDING, 0.0]),
        }
    }
}

/// One rounded boulder: a dome `h·cos²(π/2·d/r)` within `r` of its centre.
#[derive(Debug, Clone, Copy)]
struct Boulder {
    centre: [f32; 2],
    radius: f32,
    height: f32,
}

impl Boulder {
    /// The boulders of a field up to `tallest` metres, drawn from `rng` inside the test
    /// section (and clear of the map's long edges by their radius).
    fn field(tallest: f32, rng: &mut ChaCha8Rng) -> Vec<Boulder> {
        let (n, [r0, r1], _) = BOULDERS;
        (0..n)
            .map(|_| {
                let radius = rng.random_range(r0..=r1);
                Boulder {
                    centre: [
                        rng.random_range(-SECTION..=SECTION),
                        rng.random_range(-(WIDTH / 2.0 - 0.3)..=WIDTH / 2.0 - 0.3),
                    ],
                    radius,
                    height: rng.random_range(0.5 * tallest..=tallest),
                }
            })
            .collect()
    }

    /// Its height at `(x, y)`.
    fn height(&self, x: f32, y: f32) -> f32 {
        let d = (x - self.centre[0]).hypot(y - self.centre[1]);
        if d >= self.radius {
            return 0.0;
        }
        let c = (0.5 * std::f32::consts::PI * d / self.radius).cos();
        self.height * c * c
    }
}

/// The largest angle a family takes (degrees): a turn up to half a turn, a slope below 60°.
fn max_angle(name: &str) -> f32 {
    if name == "slope-turn" { 180.0 } else { 59.9 }
}

/// 1 over the test section, 0 on the landings, a smooth step between.
fn blend(x: f32) -> f32 {
    smoothstep((SECTION + BLEND - x.abs()) / BLEND)
}

/// 0 below 0, 1 above 1, a cubic between.
fn smoothstep(t: f32) -> f32 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// 0 before 0, `t` in between and 1 after 1, with the corners rounded over `r` (a fraction of
/// the run): the integral of a smoothed unit step, so the grade rises to its full value.
fn smooth_ramp(t: f32, r: f32) -> f32 {
    let soft = |u: f32| {
        // ∫ smoothstep over [−r, u]: a C¹ corner.
        if u <= -r {
            0.0
        } else if u >= r {
            u
        } else {
            let s = (u + r) / (2.0 * r);
            2.0 * r * (s * s * s - 0.5 * s * s * s * s)
        }
    };
    (soft(t) - soft(t - 1.0)).clamp(0.0, 1.0)
}

impl FamilyTerrain {
    /// The map (fill [`Fill::Min`]) and its ten start/goal pairs.
    pub fn generate(&self) -> Result<(ElevationMap, Pairs)> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let swells: Vec<([f32; 2], f32, f32, f32)> = (0..3)
            .map(|_| {
                let a: f32 = rng.random_range(0.0..TAU);
                let k = TAU / rng.random_range(1.5f32..3.0);
                (
                    [a.cos(), a.sin()],
                    k,
                    rng.random_range(0.0..TAU),
                    rng.random_range(0.0..=SWELL),
                )
            })
            .collect();
        let boulders = match self.family {
            Family::Boulders(h) => Boulder::field(h, &mut rng),
            _ => Vec::new(),
        };
        let (hx, hy) = (LENGTH / 2.0, WIDTH / 2.0);
        let cols = (LENGTH / RESOLUTION).round() as usize + 1;
        let rows = (WIDTH / RESOLUTION).round() as usize + 1;
        let mut heights = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            let y = -hy + r as f32 * RESOLUTION;
            for c in 0..cols {
                let x = -hx + c as f32 * RESOLUTION;
                let swell: f32 = swells
                    .iter()
                    .map(|&(d, k, phase, a)| a * (k * (d[0] * x + d[1] * y) + phase).cos())
                    .sum();
                // Where boulders overlap the taller one stands.
                let rock = boulders.iter().map(|b| b.height(x, y)).fold(0.0, f32::max);
                heights.push(self.family.height(x, y) + rock + swell);
            }
        }
        let low = heights.iter().copied().fold(f32::INFINITY, f32::min);
        heights.iter_mut().for_each(|h| *h -= low);
        let map = ElevationMap::new(RESOLUTION, [-hx, -hy], rows, cols, heights, Fill::Min)?;
        let (start, goal) = self.family.pair();
        let pairs = (0..PAIRS)
            .map(|_| {
                let y = rng.random_range(-PAIR_SPREAD..=PAIR_SPREAD);
                let dy = rng.random_range(-0.05f32..=0.05);
                ([start[0], start[1] + y], [goal[0], goal[1] + y + dy])
            })
            .collect();
        Ok((map, pairs))
    }

    /// In words, for logs.
    pub fn describe(&self) -> String {
        let what = match self.family {
            Family::CrossSlope(a) => format!("cross-slope traverse at {a}° with a drop downhill"),
            Family::Ramp(a) => format!("direct ramp of {a}° to a 0.6 m plateau"),
            Family::Tip(a) => format!("cross-slope at {a}° with a ledge under the uphill wheels"),
            Family::SlopeTurn(a) => format!("a {a}° turn round a wall's end on a 25° slope"),
            Family::Boulders(h) => format!("a field of boulders up to {h} m"),
            Family::Flat => "level ground".into(),
        };
        format!("{what}, seed {}", self.seed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn slope_at(map: &ElevationMap, x: f32, y: f32) -> (f32, f32) {
        let h = |x, y| map.height_at(x, y, 0.0);
        let e = 0.1;
        (
            (h(x + e, y) - h(x - e, y)) / (2.0 * e),
            (h(x, y + e) - h(x, y - e)) / (2.0 * e),
        )
    }

    #[test]
    fn each_family_has_its_grade_where_it_says_and_level_landings() {
        for (family, along, across) in [
            (Family::CrossSlope(30.0), 0.0, 30.0),
            (Family::Tip(38.0), 0.0, 38.0),
            (Family::Ramp(25.0), 25.0, 0.0),
            (Family::Flat, 0.0, 0.0),
        ] {
            let (map, pairs) = FamilyTerrain { family, seed: 3 }.generate().unwrap();
            // The middle of the section (the ramp: its middle), on the centre line.
            let x = match family {
                Family::Ramp(a) => RAMP.1 + 0.5 * RAMP.0 / a.to_radians().tan(),
                _ => -1.0,
            };
            let (sx, sy) = slope_at(&map, x, 0.0);
            // The swells tilt the ground by at most 3 × 0.01 × 2π/1.5 = 0.126 (7.2°).
            for (got, want, what) in [(sx, along, "along"), (sy, across, "across")] {
                let deg = got.atan().to_degrees();
                assert!(
                    (deg - want).abs() < 7.5,
                    "{family:?} {what}: {deg}° for {want}°"
                );
            }
            assert_eq!(pairs.len(), PAIRS);
            for (s, g) in &pairs {
                for p in [s, g] {
                    let (sx, sy) = slope_at(&map, p[0], p[1]);
                    let tilt = (sx * sx + sy * sy).sqrt().atan().to_degrees();
                    assert!(tilt < 7.5, "{family:?}: landing at {p:?} tilts {tilt}°");
                }
            }
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_terrain_and_another_seed_another() {
        let t = |seed| {
            FamilyTerrain {
                family: Family::CrossSlope(20.0),
                seed,
            }
            .generate()
            .unwrap()
        };
        let (a, pa) = t(1);
        let (b, pb) = t(1);
        let (c, pc) = t(2);
        assert_eq!(a.heights(), b.heights());
        assert_eq!(pa, pb);
        assert_ne!(a.heights(), c.heights());
        assert_ne!(pa, pc);
    }

    #[test]
    fn the_drop_and_the_ledge_are_where_the_family_puts_them() {
        let map = |family| FamilyTerrain { family, seed: 0 }.generate().unwrap().0;
        let level = map(Family::CrossSlope(20.0));
        let h = |m: &ElevationMap, x, y| m.height_at(x, y, 0.0);
        // 0.25 m below the slope's own line past the drop.
        let slope = 20f32.to_radians().tan();
        let below = h(&level, 0.0, -0.7) - (h(&level, 0.0, -0.3) - 0.4 * slope);
        assert!((below + DROP.1).abs() < 0.05, "{below}");
        let tip = map(Family::Tip(20.0));
        let cross = map(Family::CrossSlope(20.0));
        // The ledge: 0.08 m over the plain cross-slope under the uphill wheels, mid-section,
        // nothing on the centre line or past its end.
        // (Each map is shifted to its own lowest point: compare against a point of neither.)
        let (hl, _, _) = LEDGE;
        let offset = h(&tip, -1.0, 0.0) - h(&cross, -1.0, 0.0);
        let diff = |x, y| h(&tip, x, y) - h(&cross, x, y) - offset;
        assert!((diff(0.0, 0.3) - hl).abs() < 0.01, "{}", diff(0.0, 0.3));
        assert!(diff(0.0, -0.1).abs() < 0.01 && diff(1.0, 0.3).abs() < 0.01);
    }

    #[test]
    fn the_turn_family_walls_the_goal_off_round_a_bend_on_its_slope() {
        for deg in [90.0f32, 135.0, 180.0] {
            let t = FamilyTerrain {
                family: Family::SlopeTurn(deg),
                seed: 1,
            };
            let (map, pairs) = t.generate().unwrap();
            let h = |x, y| map.height_at(x, y, 0.0);
            let grade = TURN.0.to_radians().tan();
            // The wall stands 0.4 m over the slope left of x = 0 and not right of it.
            assert!((h(-1.0, 0.0) - h(-1.0, -0.2) - 0.2 * grade - TURN.1).abs() < 0.03);
            assert!((h(0.5, 0.0) - h(0.5, -0.2) - 0.2 * grade).abs() < 0.03);
            for (s, g) in &pairs {
                // Start below the wall, goal above it, about DEG round its end from the start.
                assert!(s[1] < -0.3 && g[1] > 0.15, "{deg}: {s:?} {g:?}");
                let bearing = (g[1] - 0.4).atan2(g[0] - 0.3).to_degrees();
                let off = (bearing - deg + 540.0).rem_euclid(360.0) - 180.0;
                assert!(off.abs() < 20.0, "{deg}: {bearing}");
            }
        }
    }

    #[test]
    fn a_boulder_field_stands_on_the_section_up_to_its_height_and_leaves_the_landings_level() {
        let (map, pairs) = FamilyTerrain {
            family: Family::Boulders(0.2),
            seed: 5,
        }
        .generate()
        .unwrap();
        let h = |x: f32, y: f32| map.height_at(x, y, 0.0);
        // The swells add at most 3 × 0.01 m around a ground shifted to start at 0.
        let ground = h(-2.5, 0.0);
        let mut top = 0.0f32;
        for i in 0..=150 {
            for j in 0..=60 {
                let (x, y) = (-1.5 + 0.02 * i as f32, -1.2 + 0.04 * j as f32);
                top = top.max(h(x, y) - ground);
            }
        }
        assert!((0.1..=0.2 + 0.06).contains(&top), "tallest boulder {top} m");
        for (s, g) in &pairs {
            for p in [s, g] {
                assert!((h(p[0], p[1]) - ground).abs() < 0.06, "pair point {p:?}");
            }
        }
        // Another seed puts them elsewhere.
        let (other, _) = FamilyTerrain {
            family: Family::Boulders(0.2),
            seed: 6,
        }
        .generate()
        .unwrap();
        assert_ne!(other.heights(), map.heights());
    }

    #[test]
    fn names_parse_and_bad_angles_are_named() {
        assert_eq!(
            Family::parse("ramp", Some("25")).unwrap().unwrap(),
            Family::Ramp(25.0)
        );
        assert_eq!(Family::parse("flat", None).unwrap().unwrap(), Family::Flat);
        assert_eq!(
            Family::parse("boulders", Some("0.15")).unwrap().unwrap(),
            Family::Boulders(0.15)
        );
        assert!(Family::parse("rocks", None).is_none());
        for (name, angle) in [
            ("tip", None),
            ("tip", Some("x")),
            ("ramp", Some("70")),
            ("flat", Some("3")),
            ("boulders", None),
            ("boulders", Some("0.9")),
        ] {
            let e = Family::parse(name, angle).unwrap().unwrap_err().to_string();
            assert!(e.contains("terrain"), "{e}");
        }
    }
}
