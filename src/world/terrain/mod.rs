//! Terrain: the elevation grid ([`map`]) and where grids come from: files ([`load`]), seeded
//! rock testbeds ([`rocks`]) and slope fields ([`slopes`]), the benchmark's families ([`families`]), Verti-Bench's benchmark worlds ([`verti_bench`]) and its training
//! maps, compiled in ([`training_maps`]).

pub mod families;
pub mod load;
pub mod map;
pub mod rocks;
pub mod slopes;
pub mod spec;
pub mod training_maps;
pub mod verti_bench;

pub use families::{Family, FamilyTerrain};
pub use load::{MapOptions, load_map, save_safetensors};
pub use map::{ElevationMap, Fill, MAX_COORDINATE, MAX_HEIGHT};
pub use rocks::RockTestbed;
pub use slopes::SlopeField;
pub use spec::{DEFAULT_ROCK_HEIGHT, PAIR_MARGIN, Terrain, TerrainOptions, TerrainSpec};
pub use verti_bench::{DEFAULT_SCALE, DEFAULT_WORLD, Difficulty, World};
