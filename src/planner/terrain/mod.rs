//! Terrain: the elevation grid ([`map`]) and where grids come from: files ([`load`]) and seeded
//! rock testbeds ([`rocks`]).

pub mod load;
pub mod map;
pub mod rocks;

pub use load::{MapOptions, load_map, save_safetensors};
pub use map::{ElevationMap, Fill};
pub use rocks::RockTestbed;
