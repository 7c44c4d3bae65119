//! Terrain: the elevation grid ([`map`]) and where grids come from.

pub mod map;

pub use map::{ElevationMap, Fill};
