//! The global planner that feeds the IKD and BC modes: a cost grid derived from the elevation
//! map by a [`Traversability`] model (slope and step height under the footprint), A* over that
//! [`TraversabilityGrid`] with a shortcut pass, and the [`GlobalPath`] with the desired poses
//! along it. Private files: `traversability.rs` (the model), `window.rs` (height range under the
//! footprint by sliding windows), `grid.rs` (the grid and exact segment costs), `astar.rs`
//! (search and shortcuts), `path.rs` (the path and its poses).
//!
//! ```
//! use vertiformer::world::{ElevationMap, Pose};
//! use vertiformer::planner::global::Traversability;
//!
//! let map = ElevationMap::flat(0.02, [0.0, 0.0], 125, 200, 0.0)?;
//! let grid = Traversability::default().grid(&map)?;
//! let path = grid.plan([0.2, 0.2], [3.8, 2.3])?;
//! let robot = Pose::planar(0.2, 0.2, 0.0, 0.0);
//! // Six desired poses 0.1 m apart (0.3 m/s at 3 Hz) for the model's IKD mode.
//! let poses = path.poses_ahead(&map, &robot, 0.1, 6)?;
//! assert_eq!(poses.len(), 6);
//! # Ok::<(), vertiformer::Error>(())
//! ```

mod astar;
mod grid;
mod path;
mod traversability;
mod window;

pub use grid::TraversabilityGrid;
pub use path::GlobalPath;
pub use traversability::{Traversability, Unknown};
