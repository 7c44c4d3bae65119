//! Terrains as a command line names them (`rocks[:SEED]`, a built-in Verti-Bench world, a
//! `worldN.json`, a heightmap file), loaded with their start/goal pairs: one parser for `plan`,
//! `eval` and `collect`.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::world::terrain::{
    ElevationMap, Family, FamilyTerrain, MapOptions, RockTestbed, World, load_map,
};

/// How far inside the map `plan` and `eval` move a terrain's own start and goal (m):
/// Verti-Bench's lie 0.14 m from the edge at scale 1/32, where the simulated crawler's wheels
/// (0.25 m ahead of and 0.19 m beside its centre, radius 0.06 m) would hang off the map.
pub const PAIR_MARGIN: f32 = 0.35;

/// One terrain of a `--terrain` argument.
#[derive(Debug, Clone, PartialEq)]
pub enum TerrainSpec {
    /// A generated rock testbed (`rocks` takes the caller's default seed).
    Rocks(Option<u64>),
    /// A compiled-in Verti-Bench world (`world7`, `7`).
    Builtin(String),
    /// A Verti-Bench `worldN.json` with its heightmap.
    World(PathBuf),
    /// A heightmap file (`.npy`, `.safetensors`, `.png`, `.bmp`) without start/goal pairs.
    Heightmap(PathBuf),
    /// A benchmark family (`cross-slope:30`, `ramp:25:SEED`, `tip:38`, `boulders:0.2`, `flat`; without a seed
    /// the caller's default).
    Family(Family, Option<u64>),
    /// A Verti-Bench world (built in or a `worldN.json`) at its own scale instead of the
    /// caller's: `world44@0.1`, `world7@1/16`.
    Scaled(Box<TerrainSpec>, f32),
}

/// How to scale and read what a spec names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TerrainOptions {
    /// Verti-Bench scale factor (every length and height).
    pub scale: f32,
    /// Metres per cell of a heightmap file.
    pub resolution: f32,
    /// The seed of `rocks` without its own.
    pub seed: u64,
    /// Tallest rock of a `rocks` testbed (m; [`RockTestbed::with_top`]).
    pub rock_height: f32,
}

/// The default tallest rock of `rocks` testbeds in `plan` and `eval` (m), calibrated to the
/// simulated crawler so that pure pursuit along the A* path fails a sizeable share of them
/// (README, "Closed loop").
pub const DEFAULT_ROCK_HEIGHT: f32 = 0.2;

/// A loaded terrain: its map, its start/goal pairs (`(x, y)` in metres) and the files it was
/// read from (so that an output can be checked not to overwrite them).
#[derive(Debug, Clone)]
pub struct Terrain {
    /// In words, for logs and tables.
    pub name: String,
    /// A short identifier (`world7`, `rocks:3`, the file name).
    pub id: String,
    /// The elevation map.
    pub map: ElevationMap,
    /// Start and goal pairs, as the terrain defines them.
    pub pairs: Vec<([f32; 2], [f32; 2])>,
    /// Files read.
    pub files: Vec<PathBuf>,
}

/// The seed `v` of the `--terrain` entry `entry`, or an error naming both.
fn seed_of(v: &str, entry: &str) -> Result<u64> {
    v.parse()
        .map_err(|_| Error::input("terrain", format!("`{v}` in `{entry}` is not a seed")))
}

impl TerrainSpec {
    /// Parses one entry: `rocks`, `rocks:SEED`, a family (`NAME[:DEG][:SEED]`,
    /// [`mod@crate::world::terrain::families`]), a path ending in `.json`, an existing file, or
    /// the name of a built-in world.
    pub fn parse(s: &str) -> Result<TerrainSpec> {
        // `NAME@SCALE`, unless the whole entry names a file (a path may hold an `@`).
        if let Some((world, scale)) = s.rsplit_once('@')
            && !Path::new(s).exists()
        {
            let bad = || {
                Error::input(
                    "terrain",
                    format!(
                        "`{scale}` in `{s}` is not a scale (a number or a fraction: 0.1, 1/16)"
                    ),
                )
            };
            let value = match scale.split_once('/') {
                Some((n, d)) => {
                    n.parse::<f32>().map_err(|_| bad())? / d.parse::<f32>().map_err(|_| bad())?
                }
                None => scale.parse::<f32>().map_err(|_| bad())?,
            };
            if !(value.is_finite() && value > 0.0) {
                return Err(bad());
            }
            return match TerrainSpec::parse(world)? {
                w @ (TerrainSpec::Builtin(_) | TerrainSpec::World(_)) => {
                    Ok(TerrainSpec::Scaled(Box::new(w), value))
                }
                _ => Err(Error::input(
                    "terrain",
                    format!("`{s}`: only a Verti-Bench world takes a scale (`world7@1/16`)"),
                )),
            };
        }
        let mut parts = s.split(':');
        let name = parts.next().unwrap_or_default();
        let rest: Vec<&str> = parts.collect();
        // `flat[:SEED]` takes no angle; the others `NAME:DEG[:SEED]`.
        let (angle, seed) = match (name, rest.as_slice()) {
            ("flat", [seed]) => (None, Some(*seed)),
            (_, [angle, seed]) => (Some(*angle), Some(*seed)),
            (_, [angle]) => (Some(*angle), None),
            _ => (None, None),
        };
        if let Some(family) = Family::parse(name, angle) {
            if rest.len() > 2 {
                return Err(Error::input(
                    "terrain",
                    format!("`{s}`: use {name}:DEG[:SEED]"),
                ));
            }
            let seed = seed.map(|v| seed_of(v, s)).transpose()?;
            return Ok(TerrainSpec::Family(family?, seed));
        }
        if let Some(rest) = s.strip_prefix("rocks") {
            return match rest.strip_prefix(':') {
                Some(seed) => Ok(TerrainSpec::Rocks(Some(seed_of(seed, s)?))),
                None if rest.is_empty() => Ok(TerrainSpec::Rocks(None)),
                None => Err(Error::input("terrain", format!("`{s}`: use rocks[:SEED]"))),
            };
        }
        let path = PathBuf::from(s);
        if s.ends_with(".json") {
            return Ok(TerrainSpec::World(path));
        }
        if path.exists() {
            return Ok(TerrainSpec::Heightmap(path));
        }
        Ok(TerrainSpec::Builtin(s.to_string()))
    }

    /// What a [`TerrainSpec::Scaled`] scales, or the spec itself.
    pub fn base(&self) -> &TerrainSpec {
        match self {
            TerrainSpec::Scaled(inner, _) => inner,
            other => other,
        }
    }

    /// Loads the terrain.
    pub fn load(&self, o: &TerrainOptions) -> Result<Terrain> {
        if let TerrainSpec::Scaled(inner, scale) = self {
            let mut t = inner.load(&TerrainOptions {
                scale: *scale,
                ..*o
            })?;
            t.id = format!("{}@{scale}", t.id);
            return Ok(t);
        }
        let world = |w: World, files: Vec<PathBuf>| Terrain {
            name: format!(
                "Verti-Bench {} ({}, scale {})",
                w.name,
                w.difficulty.name(),
                o.scale
            ),
            id: w.name.clone(),
            pairs: w
                .pairs
                .iter()
                .map(|(s, g)| ([s[0], s[1]], [g[0], g[1]]))
                .collect(),
            map: w.map,
            files,
        };
        Ok(match self {
            TerrainSpec::Rocks(seed) => {
                let seed = seed.unwrap_or(o.seed);
                let bed = RockTestbed::with_seed(seed).with_top(o.rock_height);
                let (s, g) = bed.start_goal();
                Terrain {
                    name: format!("rock testbed, seed {seed}, rocks up to {} m", o.rock_height),
                    id: format!("rocks:{seed}"),
                    map: bed.generate()?,
                    pairs: vec![([s[0], s[1]], [g[0], g[1]])],
                    files: Vec::new(),
                }
            }
            TerrainSpec::Family(family, seed) => {
                let t = FamilyTerrain {
                    family: *family,
                    seed: seed.unwrap_or(o.seed),
                };
                let (map, pairs) = t.generate()?;
                Terrain {
                    name: t.describe(),
                    id: format!("{}:{}", family.id(), t.seed),
                    map,
                    pairs,
                    files: Vec::new(),
                }
            }
            TerrainSpec::Builtin(name) => world(World::builtin(name, o.scale)?, Vec::new()),
            TerrainSpec::Scaled(inner, scale) => {
                let mut t = inner.load(&TerrainOptions {
                    scale: *scale,
                    ..*o
                })?;
                t.id = format!("{}@{scale}", t.id);
                t
            }
            TerrainSpec::World(path) => {
                let files = vec![World::heightmap_path(path)?, path.clone()];
                world(World::load(path, o.scale)?, files)
            }
            TerrainSpec::Heightmap(path) => {
                let opts = MapOptions {
                    resolution: o.resolution,
                    ..MapOptions::default()
                };
                Terrain {
                    name: path.display().to_string(),
                    id: path.file_name().map_or_else(
                        || path.display().to_string(),
                        |f| f.to_string_lossy().into(),
                    ),
                    map: load_map(path, &opts)?,
                    pairs: Vec::new(),
                    files: vec![path.clone()],
                }
            }
        })
    }
}

impl Terrain {
    /// The pairs with every point moved at least `margin` metres inside the map's bounds
    /// (clamped towards the interior): Verti-Bench's starts lie 0.14 m from the edge at scale
    /// 1/32, where a robot would hang off the map.
    pub fn pairs_inside(&self, margin: f32) -> Vec<([f32; 2], [f32; 2])> {
        let [x0, y0, x1, y1] = self.map.bounds();
        let inside = |p: [f32; 2]| {
            let clamp = |v: f32, lo: f32, hi: f32| {
                if lo <= hi {
                    v.clamp(lo, hi)
                } else {
                    0.5 * (lo + hi)
                }
            };
            [
                clamp(p[0], x0 + margin, x1 - margin),
                clamp(p[1], y0 + margin, y1 - margin),
            ]
        };
        self.pairs
            .iter()
            .map(|&(s, g)| (inside(s), inside(g)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_of_entry_parses() {
        assert_eq!(
            TerrainSpec::parse("rocks").unwrap(),
            TerrainSpec::Rocks(None)
        );
        assert_eq!(
            TerrainSpec::parse("rocks:7").unwrap(),
            TerrainSpec::Rocks(Some(7))
        );
        assert!(TerrainSpec::parse("rocks:x").is_err());
        assert!(TerrainSpec::parse("rocksy").is_err());
        assert_eq!(
            TerrainSpec::parse("a/world3.json").unwrap(),
            TerrainSpec::World("a/world3.json".into())
        );
        assert_eq!(
            TerrainSpec::parse("world7").unwrap(),
            TerrainSpec::Builtin("world7".into())
        );
        assert_eq!(
            TerrainSpec::parse("cross-slope:30").unwrap(),
            TerrainSpec::Family(Family::CrossSlope(30.0), None)
        );
        assert_eq!(
            TerrainSpec::parse("tip:38:4").unwrap(),
            TerrainSpec::Family(Family::Tip(38.0), Some(4))
        );
        assert_eq!(
            TerrainSpec::parse("flat:2").unwrap(),
            TerrainSpec::Family(Family::Flat, Some(2))
        );
        assert_eq!(
            TerrainSpec::parse("world44@1/16").unwrap(),
            TerrainSpec::Scaled(Box::new(TerrainSpec::Builtin("world44".into())), 0.0625)
        );
        // A file whose path holds an `@` is that file, not a scaled world.
        let at = std::env::temp_dir().join(format!("vf-spec@{}.npy", std::process::id()));
        std::fs::write(&at, b"").unwrap();
        let parsed = TerrainSpec::parse(at.to_str().unwrap());
        std::fs::remove_file(&at).unwrap();
        assert_eq!(parsed.unwrap(), TerrainSpec::Heightmap(at));
        let o = TerrainOptions {
            scale: crate::world::terrain::DEFAULT_SCALE,
            resolution: 0.02,
            seed: 0,
            rock_height: DEFAULT_ROCK_HEIGHT,
        };
        let (small, big) = (
            TerrainSpec::parse("world7").unwrap().load(&o).unwrap(),
            TerrainSpec::parse("world7@0.1").unwrap().load(&o).unwrap(),
        );
        assert_eq!(big.id, "world7@0.1");
        let extent = |t: &Terrain| t.map.bounds()[2] - t.map.bounds()[0];
        assert!((extent(&big) / extent(&small) - 3.2).abs() < 0.05);
        for bad in [
            "ramp",
            "ramp:x",
            "ramp:20:y",
            "ramp:20:1:2",
            "flat:1:2",
            "world7@x",
            "world7@0",
            "world7@1/0",
            "rocks:1@0.1",
        ] {
            let e = TerrainSpec::parse(bad).unwrap_err().to_string();
            assert!(e.contains("terrain"), "{bad}: {e}");
        }
    }

    #[test]
    fn pairs_move_inside_the_map_by_the_margin() {
        let o = TerrainOptions {
            scale: crate::world::terrain::DEFAULT_SCALE,
            resolution: 0.02,
            seed: 0,
            rock_height: DEFAULT_ROCK_HEIGHT,
        };
        let t = TerrainSpec::Builtin("world7".into()).load(&o).unwrap();
        let [x0, y0, x1, y1] = t.map.bounds();
        for (s, g) in t.pairs_inside(0.3) {
            for p in [s, g] {
                assert!(p[0] >= x0 + 0.3 - 1e-6 && p[0] <= x1 - 0.3 + 1e-6, "{p:?}");
                assert!(p[1] >= y0 + 0.3 - 1e-6 && p[1] <= y1 - 0.3 + 1e-6, "{p:?}");
            }
        }
        assert_eq!(t.pairs_inside(0.3).len(), t.pairs.len());
    }
}
