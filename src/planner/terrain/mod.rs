//! Terrain: the elevation grid ([`map`]) and where grids come from: files ([`load`]).

pub mod load;
pub mod map;

pub use load::{MapOptions, load_map, save_safetensors};
pub use map::{ElevationMap, Fill};
