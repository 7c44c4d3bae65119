//! Verti-Bench worlds: a `worldN.json` (half-extents, height range, difficulty, start/goal pairs
//! and, in its `heightmap` field, the 8-bit BMP heightmap `N.bmp` beside it), scaled by one
//! factor (default 1/32, the paper's testbed scale). Four worlds from `terrain/verti_bench/` are compiled in ([`BUILTIN_WORLDS`]), so the
//! CLI finds them from any directory; [`World::load`] reads any other.
//!
//! Convention (Verti-Bench's, x forward, y left): a point `(x, y)` of a world with half-extents
//! `length × width` lies in image column `(x + length)·cols/(2·length)` and image row
//! `(−y + width)·rows/(2·width)`; image row 0 is the +y edge. The map puts each pixel at its
//! centre: cell spacing `2·length/cols` (which must equal `2·width/rows`), map row 0 = image row
//! `rows − 1`, cell `(0, 0)` at `(−length + spacing/2, −width + spacing/2)`, all times the scale.

use std::path::{Component, Path, PathBuf};

use image::ImageFormat;
use serde::Deserialize;

use crate::error::{Error, Result};
use crate::files::read_regular;
use crate::world::terrain::load::{MAX_MAP_FILE_BYTES, MapOptions, build_map, decode_gray};
use crate::world::terrain::map::{ElevationMap, Fill, MAX_COORDINATE, MAX_HEIGHT};

/// The scale that brings the full-size worlds (129 m across, up to 16 m high) to the paper's
/// testbed (about 4 m, up to 0.5 m).
pub const DEFAULT_SCALE: f32 = 1.0 / 32.0;

/// The default terrain of `vertiformer plan`: a mid-difficulty rigid world whose first
/// start/goal pair (x = +60 m to −60 m along y = 0 before scaling, ±1.875 m at 1/32) crosses
/// 1.7 m of relief with steps up to 0.56 m per cell (5 cm and 1.8 cm at 1/32), about twice what
/// the other mid world, `world66`, has on that line.
pub const DEFAULT_WORLD: &str = "world7";

/// A world's files as compiled in.
struct Builtin {
    name: &'static str,
    json: &'static [u8],
    bmp: &'static [u8],
}

macro_rules! builtin {
    ($n:literal) => {
        Builtin {
            name: concat!("world", $n),
            json: include_bytes!(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/terrain/verti_bench/world",
                $n,
                ".json"
            )),
            bmp: include_bytes!(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/terrain/verti_bench/",
                $n,
                ".bmp"
            )),
        }
    };
}

/// The largest scale a world is drawn at: 1000 (Verti-Bench's own is 1, the testbed's 1/32).
pub const MAX_SCALE: f32 = 1e3;
/// The smallest: 1e-4 (a world's 32 m then spans 3 mm).
pub const MIN_SCALE: f32 = 1e-4;

/// The compiled-in world `name` (`world7` or `7`).
fn find_builtin(name: &str) -> Option<&'static Builtin> {
    BUILTIN
        .iter()
        .find(|b| b.name == name || b.name.strip_prefix("world") == Some(name))
}

/// Whether `name` names a compiled-in world (`world7` or `7`).
pub fn is_builtin(name: &str) -> bool {
    find_builtin(name).is_some()
}

/// The name of the compiled-in test world whose heightmap image `bytes` are (byte for byte),
/// if any: how `collect` recognises a test world that comes as a plain image or inside a
/// folder of maps, whatever its file is called.
pub fn test_world_of(bytes: &[u8]) -> Option<&'static str> {
    BUILTIN.iter().find(|b| b.bmp == bytes).map(|b| b.name)
}

/// The compiled-in worlds, from low to high difficulty.
const BUILTIN: [Builtin; 4] = [
    builtin!("13"),
    builtin!("7"),
    builtin!("66"),
    builtin!("44"),
];

/// Names of the compiled-in worlds (`world13` low, `world7` and `world66` mid, `world44` high).
pub const BUILTIN_WORLDS: [&str; 4] = [
    BUILTIN[0].name,
    BUILTIN[1].name,
    BUILTIN[2].name,
    BUILTIN[3].name,
];

/// Verti-Bench's difficulty class of a world.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Difficulty {
    /// Heights up to 4.8 m (0.15 m at 1/32).
    Low,
    /// Heights up to 9.6 m (0.3 m at 1/32).
    Mid,
    /// Heights up to 16 m (0.5 m at 1/32).
    High,
}

impl Difficulty {
    /// Lower-case name as in the JSON files.
    pub fn name(self) -> &'static str {
        match self {
            Difficulty::Low => "low",
            Difficulty::Mid => "mid",
            Difficulty::High => "high",
        }
    }
}

/// A Verti-Bench world, scaled.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    /// `worldN`.
    pub name: String,
    /// Difficulty class.
    pub difficulty: Difficulty,
    /// Heightmap in metres after scaling (fill policy [`Fill::Min`]).
    pub map: ElevationMap,
    /// Start and goal `[x, y, z]` pairs in metres after scaling (ten in Verti-Bench's files).
    pub pairs: Vec<([f32; 3], [f32; 3])>,
}

/// The largest world JSON read: Verti-Bench's hold ten start/goal pairs in 2 KB.
const MAX_WORLD_JSON_BYTES: u64 = 16 << 20;

/// The parts of `worldN.json` used here (other fields are ignored).
#[derive(Deserialize)]
struct WorldJson {
    world: Option<u32>,
    difficulty: Difficulty,
    terrain: TerrainJson,
    positions: Vec<PairJson>,
    /// The heightmap image, relative to the JSON's folder (`"7.bmp"` in Verti-Bench's files).
    heightmap: Option<String>,
}

#[derive(Deserialize)]
struct TerrainJson {
    length: f64,
    width: f64,
    min_height: f64,
    max_height: f64,
}

#[derive(Deserialize)]
struct PairJson {
    start: [f64; 3],
    goal: [f64; 3],
}

impl World {
    /// Reads `worldN.json` and its heightmap, and scales every length and height by `scale`.
    /// The heightmap is the JSON's `heightmap` field, a `.bmp` or `.png` path relative to the
    /// JSON's folder (an absolute path or one that leaves the folder through `..` is refused);
    /// without the field, the `N.bmp` beside the JSON (`N` from the file name `worldN.json`, or
    /// else the JSON's `world` field). A missing, unreadable or corrupt heightmap is an error
    /// naming the JSON and the field. Only regular files are read.
    pub fn load(json_path: &Path, scale: f32) -> Result<World> {
        let what = json_path.display().to_string();
        let json = read_regular(json_path, MAX_WORLD_JSON_BYTES)?;
        let parsed = parse_json(&json, &what)?;
        let stem = json_path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default();
        let (path, format, field) = heightmap(json_path, &parsed, &what)?;
        let (bytes, bmp_what) = match field {
            Some(f) => {
                let bytes = read_regular(&path, MAX_MAP_FILE_BYTES)
                    .map_err(|e| Error::input(&what, format!("field `heightmap` = `{f}`: {e}")))?;
                (
                    bytes,
                    format!("{} (field `heightmap` of {what})", path.display()),
                )
            }
            None => (
                read_regular(&path, MAX_MAP_FILE_BYTES)?,
                path.display().to_string(),
            ),
        };
        build(stem, parsed, (&bytes, format, &bmp_what), &what, scale)
    }

    /// The heightmap file [`World::load`] would read for the world file `json_path` (reading
    /// only the JSON), for instance to check that an output does not overwrite it.
    pub fn heightmap_path(json_path: &Path) -> Result<PathBuf> {
        let what = json_path.display().to_string();
        let parsed = parse_json(&read_regular(json_path, MAX_WORLD_JSON_BYTES)?, &what)?;
        Ok(heightmap(json_path, &parsed, &what)?.0)
    }

    /// A compiled-in world by name (`world7` or `7`; see [`BUILTIN_WORLDS`]), scaled by `scale`.
    pub fn builtin(name: &str, scale: f32) -> Result<World> {
        let b = find_builtin(name).ok_or_else(|| {
            Error::input(
                "world",
                format!(
                    "`{name}` is not a built-in world (built in: {})",
                    BUILTIN_WORLDS.join(", ")
                ),
            )
        })?;
        let json_what = format!("built-in {}.json", b.name);
        let parsed = parse_json(b.json, &json_what)?;
        let bmp_what = format!("built-in {}.bmp", b.name);
        build(
            b.name,
            parsed,
            (b.bmp, ImageFormat::Bmp, &bmp_what),
            &json_what,
            scale,
        )
    }
}

/// The heightmap of the world file `json_path` (parsed: `json`, named `what` in errors), its
/// image format and the `heightmap` field it came from (`None`: the `N.bmp` beside the JSON).
fn heightmap<'j>(
    json_path: &Path,
    json: &'j WorldJson,
    what: &str,
) -> Result<(PathBuf, ImageFormat, Option<&'j str>)> {
    let folder = match json_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let Some(field) = json.heightmap.as_deref() else {
        let stem = json_path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default();
        let number = stem
            .strip_prefix("world")
            .filter(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
            .map(str::to_string)
            .or(json.world.map(|n| n.to_string()))
            .ok_or_else(|| {
                Error::input(
                    what,
                    "cannot tell the world's heightmap (no `heightmap` field, no `worldN.json` \
                     name, no `world` field to find its N.bmp)",
                )
            })?;
        let path = folder.join(format!("{number}.bmp"));
        inside(folder, &path).map_err(|why| Error::input(what, why))?;
        return Ok((path, ImageFormat::Bmp, None));
    };
    let bad = |why: &str| Error::input(what, format!("field `heightmap` = `{field}`: {why}"));
    let rel = Path::new(field);
    // Depth below the JSON's folder, component by component: `..` may not climb out of it.
    let mut depth = 0usize;
    for c in rel.components() {
        match c {
            Component::Normal(_) => depth += 1,
            Component::CurDir => {}
            Component::ParentDir => {
                depth = depth.checked_sub(1).ok_or_else(|| {
                    bad("leaves the JSON's folder through `..`: the heightmap must lie in it")
                })?;
            }
            Component::RootDir | Component::Prefix(_) => {
                return Err(bad(
                    "is an absolute path: give the heightmap relative to the JSON's folder",
                ));
            }
        }
    }
    if depth == 0 {
        return Err(bad("names no file"));
    }
    let ext = rel
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let format = match ext.as_deref() {
        Some("bmp") => ImageFormat::Bmp,
        Some("png") => ImageFormat::Png,
        _ => return Err(bad("is not a .bmp or .png image")),
    };
    let path = folder.join(rel);
    inside(folder, &path).map_err(|why| bad(&why))?;
    Ok((path, format, Some(field)))
}

/// Errors when `path`, resolved through its links, lies outside the resolved `folder`: a lexical
/// check of the name is not enough, a link inside the folder may point anywhere. A path that
/// does not resolve (a missing file) passes here and fails where it is read.
fn inside(folder: &Path, path: &Path) -> std::result::Result<(), String> {
    match (std::fs::canonicalize(path), std::fs::canonicalize(folder)) {
        (Ok(real), Ok(real_folder)) if !real.starts_with(&real_folder) => Err(format!(
            "{} resolves to {} through a link, outside the JSON's folder {}: the heightmap \
             must lie in it",
            path.display(),
            real.display(),
            real_folder.display()
        )),
        _ => Ok(()),
    }
}

fn parse_json(bytes: &[u8], what: &str) -> Result<WorldJson> {
    serde_json::from_slice(bytes)
        .map_err(|e| Error::format("Verti-Bench world", what, e.to_string()))
}

/// The scaled world from its parsed JSON and heightmap bytes; errors name the file and field at
/// fault.
fn build(
    name: &str,
    json: WorldJson,
    (bmp, format, bmp_what): (&[u8], ImageFormat, &str),
    what: &str,
    scale: f32,
) -> Result<World> {
    if !(MIN_SCALE..=MAX_SCALE).contains(&scale) {
        return Err(Error::input(
            "scale",
            format!("{scale} is not a scale in [{MIN_SCALE}, {MAX_SCALE}]"),
        ));
    }
    let t = &json.terrain;
    for (field, v) in [("terrain.length", t.length), ("terrain.width", t.width)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::input(
                what,
                format!("`{field}` = {v} is not positive"),
            ));
        }
    }
    if !(t.min_height.is_finite() && t.max_height.is_finite() && t.min_height <= t.max_height) {
        return Err(Error::input(
            what,
            format!(
                "`terrain.min_height` = {} and `terrain.max_height` = {} are not a range",
                t.min_height, t.max_height
            ),
        ));
    }
    if json.positions.is_empty() {
        return Err(Error::input(what, "`positions` holds no start/goal pair"));
    }
    // Scaled, every length and height must stay within what a map holds.
    let s = f64::from(scale);
    let limits = [
        ("terrain.length", t.length, MAX_COORDINATE),
        ("terrain.width", t.width, MAX_COORDINATE),
        ("terrain.min_height", t.min_height, MAX_HEIGHT),
        ("terrain.max_height", t.max_height, MAX_HEIGHT),
    ];
    for (field, v, limit) in limits {
        if (v * s).abs() > f64::from(limit) {
            return Err(Error::input(
                what,
                format!(
                    "`{field}` = {v} is {} m at scale {scale}: beyond ±{limit} m",
                    v * s
                ),
            ));
        }
    }
    for (i, p) in json.positions.iter().enumerate() {
        for (end, v) in [("start", p.start), ("goal", p.goal)] {
            let (x, y) = (v[0] * s, v[1] * s);
            if !(x.abs() <= t.length * s && y.abs() <= t.width * s) {
                return Err(Error::input(
                    what,
                    format!(
                        "`positions[{i}].{end}` = ({}, {}) lies off the terrain (±{} × ±{})",
                        v[0], v[1], t.length, t.width
                    ),
                ));
            }
        }
    }
    let ([rows, cols], gray) = decode_gray(bmp, format, bmp_what)?;
    let (dx, dy) = (2.0 * t.length / cols as f64, 2.0 * t.width / rows as f64);
    if (dx - dy).abs() > 1e-6 * dx {
        return Err(Error::input(
            what,
            format!(
                "cells are {dx} m × {dy} m (`terrain.length`, `terrain.width` over the \
                 {cols}×{rows} {bmp_what}): the map needs square cells"
            ),
        ));
    }
    let res = dx * s;
    let opts = MapOptions {
        resolution: res as f32,
        origin: [
            (-t.length * s + res / 2.0) as f32,
            (-t.width * s + res / 2.0) as f32,
        ],
        fill: Fill::Min,
        height_scale: ((t.max_height - t.min_height) * s) as f32,
        height_offset: (t.min_height * s) as f32,
    };
    let map = build_map(bmp_what, [rows, cols], gray, &opts)?;
    let scaled = |p: [f64; 3]| p.map(|v| (v * s) as f32);
    let pairs = json
        .positions
        .iter()
        .map(|p| (scaled(p.start), scaled(p.goal)))
        .collect();
    Ok(World {
        name: name.to_string(),
        difficulty: json.difficulty,
        map,
        pairs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_world_loads_at_testbed_scale() {
        for name in BUILTIN_WORLDS {
            let w = World::builtin(name, DEFAULT_SCALE).unwrap();
            assert_eq!((w.map.rows(), w.map.cols()), (129, 129), "{name}");
            // 129 m across at 1/32: 1/32 m per cell, centres from −2 m to +2 m.
            assert!((w.map.resolution() - 1.0 / 32.0).abs() < 1e-7);
            let [x0, y0, x1, y1] = w.map.bounds();
            for (got, want) in [(x0, -2.0), (y0, -2.0), (x1, 2.0), (y1, 2.0)] {
                assert!(
                    (got - want).abs() < 1e-5,
                    "{name}: bounds {:?}",
                    w.map.bounds()
                );
            }
            let (_, hi) = w.map.height_range();
            assert!(hi > 0.0 && hi <= 0.5 + 1e-6, "{name}: top {hi}");
            assert_eq!(w.pairs.len(), 10, "{name}");
        }
        let w = World::builtin("7", DEFAULT_SCALE).unwrap();
        assert_eq!(
            (w.name.as_str(), w.difficulty),
            (DEFAULT_WORLD, Difficulty::Mid)
        );
        assert!(BUILTIN_WORLDS.contains(&DEFAULT_WORLD));
    }

    #[test]
    fn builtin_worlds_name_the_heightmap_compiled_in() {
        for b in &BUILTIN {
            let json = parse_json(b.json, b.name).unwrap();
            let n = b.name.strip_prefix("world").unwrap();
            assert_eq!(json.heightmap, Some(format!("{n}.bmp")), "{}", b.name);
        }
    }

    #[test]
    fn bad_names_and_scales_are_errors() {
        let e = World::builtin("world2", DEFAULT_SCALE).unwrap_err();
        assert!(e.to_string().contains("world7"), "{e}");
        let e = World::builtin(DEFAULT_WORLD, 0.0).unwrap_err();
        assert!(e.to_string().contains("scale"), "{e}");
    }
}
