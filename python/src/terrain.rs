//! `ElevationMap`: terrain from a NumPy array, a heightmap file or a built-in terrain (the
//! CLI's `--terrain` names: `world7`, `rocks:3`, `cross-slope:30`, ...), with the start/goal
//! pairs the terrain defines.

use std::path::PathBuf;
use std::sync::Arc;

use numpy::PyArrayDyn;
use pyo3::prelude::*;
use vertiformer::world::terrain::{
    DEFAULT_ROCK_HEIGHT, DEFAULT_SCALE, DEFAULT_WORLD, ElevationMap, Fill, MapOptions, PAIR_MARGIN,
    TerrainOptions, TerrainSpec, load_map, save_safetensors,
};

use crate::arrays::{Dim, array, len, slice, view};
use crate::errors::IntoPy;

/// A start `(x, y)` and goal `(x, y)` in metres.
type Pair = ([f32; 2], [f32; 2]);

/// A gridded elevation map: `heights[r, c]` (metres; NaN: unknown) is the height at
/// `x = origin[0] + c · resolution`, `y = origin[1] + r · resolution` (row 0 is the lowest y).
#[pyclass(name = "ElevationMap", module = "vertiformer", frozen)]
pub struct PyMap {
    /// Shared with the planners and simulators built on it.
    pub inner: Arc<ElevationMap>,
    name: String,
    pairs: Vec<Pair>,
}

impl PyMap {
    /// A map without start/goal pairs.
    fn plain(map: ElevationMap, name: String) -> PyMap {
        PyMap {
            inner: Arc::new(map),
            name,
            pairs: Vec::new(),
        }
    }
}

#[pymethods]
impl PyMap {
    /// A map from a float32 `[rows, cols]` array of heights (m, NaN for unknown cells), at
    /// `resolution` metres per cell with cell `(0, 0)` at `origin`. `fill` is what an unknown
    /// cell or a sample off the map reads as: `robot` (the robot's height), `min`, `max`, or a
    /// height in metres (`"0.0"`).
    #[staticmethod]
    #[pyo3(signature = (heights, resolution, origin = (0.0, 0.0), fill = "robot"))]
    fn from_array(
        heights: &Bound<'_, PyAny>,
        resolution: f32,
        origin: (f32, f32),
        fill: &str,
    ) -> PyResult<Self> {
        let v = view("heights", heights, &[Dim("rows", None), Dim("cols", None)])?;
        let (rows, cols) = (len(&v, 0), len(&v, 1));
        let fill: Fill = fill.parse().py()?;
        let values = slice("heights", &v)?.to_vec();
        let map =
            ElevationMap::new(resolution, [origin.0, origin.1], rows, cols, values, fill).py()?;
        Ok(PyMap::plain(map, "array".into()))
    }

    /// Loads a heightmap file by its extension: `.npy`, `.safetensors` (its own resolution and
    /// origin metadata win), `.png` or `.bmp` (8- or 16-bit gray, scaled to `[0, 1]` before
    /// `height_scale`). Heights are `height_offset + height_scale · value` metres.
    #[staticmethod]
    #[pyo3(signature = (path, resolution = 0.02, origin = (0.0, 0.0), height_scale = 1.0, height_offset = 0.0))]
    fn load(
        py: Python<'_>,
        path: PathBuf,
        resolution: f32,
        origin: (f32, f32),
        height_scale: f32,
        height_offset: f32,
    ) -> PyResult<Self> {
        let opts = MapOptions {
            resolution,
            origin: [origin.0, origin.1],
            height_scale,
            height_offset,
            ..MapOptions::default()
        };
        let map = py.detach(|| load_map(&path, &opts)).py()?;
        Ok(PyMap::plain(map, path.display().to_string()))
    }

    /// A terrain as the CLI's `--terrain` names it: a built-in Verti-Bench world (`world7`,
    /// scaled by `scale`; `world44@1/10` at its own), `rocks[:SEED]` (a rock testbed whose
    /// tallest rock is `rock_height`), a benchmark family (`cross-slope:DEG[:SEED]`,
    /// `ramp:DEG`, `tip:DEG`, `slope-turn:DEG`, `flat`), a `worldN.json` or a heightmap file
    /// (at `resolution`). Its start/goal pairs are in `pairs`.
    #[staticmethod]
    #[pyo3(signature = (spec = DEFAULT_WORLD, scale = DEFAULT_SCALE, seed = 0, rock_height = DEFAULT_ROCK_HEIGHT, resolution = 0.02))]
    fn terrain(
        py: Python<'_>,
        spec: &str,
        scale: f32,
        seed: u64,
        rock_height: f32,
        resolution: f32,
    ) -> PyResult<Self> {
        let opts = TerrainOptions {
            scale,
            resolution,
            seed,
            rock_height,
        };
        let t = py.detach(|| TerrainSpec::parse(spec)?.load(&opts)).py()?;
        Ok(PyMap {
            pairs: t.pairs_inside(PAIR_MARGIN),
            name: t.name,
            inner: Arc::new(t.map),
        })
    }

    /// Writes the map as safetensors (heights, resolution, origin), which `load` reads back.
    fn save(&self, path: PathBuf) -> PyResult<()> {
        save_safetensors(&self.inner, &path).py()
    }

    /// The terrain's name, in words.
    #[getter]
    fn name(&self) -> &str {
        &self.name
    }

    /// The terrain's start/goal pairs `((x, y), (x, y))`, moved 0.35 m inside the map as
    /// `plan` and `eval` use them (empty for an array or a heightmap file).
    #[getter]
    fn pairs(&self) -> Vec<((f32, f32), (f32, f32))> {
        self.pairs
            .iter()
            .map(|(s, g)| ((s[0], s[1]), (g[0], g[1])))
            .collect()
    }

    /// Metres per cell.
    #[getter]
    fn resolution(&self) -> f32 {
        self.inner.resolution()
    }

    /// World `(x, y)` of cell `(0, 0)`.
    #[getter]
    fn origin(&self) -> (f32, f32) {
        let o = self.inner.origin();
        (o[0], o[1])
    }

    /// `(rows, cols)`.
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.inner.rows(), self.inner.cols())
    }

    /// `(x_min, y_min, x_max, y_max)` in metres.
    #[getter]
    fn bounds(&self) -> (f32, f32, f32, f32) {
        let b = self.inner.bounds();
        (b[0], b[1], b[2], b[3])
    }

    /// A copy of the heights, `[rows, cols]` float32.
    #[getter]
    fn heights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let m = &self.inner;
        array(py, m.heights().to_vec(), &[m.rows(), m.cols()])
    }

    /// The bilinear height at `(x, y)`; unknown or off-map samples read as the fill policy
    /// says, `robot_z` for `robot`.
    #[pyo3(signature = (x, y, robot_z = 0.0))]
    fn height_at(&self, x: f32, y: f32, robot_z: f32) -> f32 {
        self.inner.height_at(x, y, robot_z)
    }

    /// Whether `(x, y)` lies on the map.
    fn contains(&self, x: f32, y: f32) -> bool {
        self.inner.contains(x, y)
    }

    fn __repr__(&self) -> String {
        let b = self.inner.bounds();
        format!(
            "ElevationMap({:?}, {}×{} cells at {} m, x {}..{}, y {}..{})",
            self.name,
            self.inner.cols(),
            self.inner.rows(),
            self.inner.resolution(),
            b[0],
            b[2],
            b[1],
            b[3]
        )
    }
}
