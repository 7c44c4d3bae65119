//! The crate's one error type: every variant names the file, tensor, shape or field at fault.

use std::path::PathBuf;

use crate::backend::Backend;
use crate::named::UnknownName;

/// The name [`Error::Format`] gives the safetensors format.
pub(crate) const SAFETENSORS: &str = "safetensors";

/// Result alias used throughout the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong when loading weights, validating inputs or running a backend.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The bytes are not a valid file of their format: a safetensors file (truncated, corrupt
    /// or oversized header, offsets outside the data), a `.npy` array, an image, a Verti-Bench
    /// world.
    #[error("{what}: not a valid {format} file: {reason}")]
    Format {
        /// Which file or buffer.
        what: String,
        /// The format it should be in (`safetensors`, `NumPy .npy`, `PNG image`, ...).
        format: &'static str,
        /// What the parser found wrong.
        reason: String,
    },
    /// A tensor the model needs is not in the checkpoint or input file.
    #[error("missing tensor `{name}`")]
    MissingTensor {
        /// Reference (`state_dict`) name of the tensor.
        name: String,
    },
    /// A tensor has a shape other than the configuration implies.
    #[error("tensor `{name}` has shape {found:?}, expected {expected:?}")]
    Shape {
        /// Tensor name.
        name: String,
        /// The shape the configuration implies.
        expected: Vec<usize>,
        /// The shape in the file.
        found: Vec<usize>,
    },
    /// A tensor is stored in a dtype the engine cannot use (integers, f64 weights, ...).
    #[error("tensor `{name}` has dtype {dtype}, expected a float dtype ({allowed})")]
    Dtype {
        /// Tensor name.
        name: String,
        /// The dtype in the file.
        dtype: String,
        /// The dtypes accepted here.
        allowed: &'static str,
    },
    /// Both names of the tied `patch_encoder.weight` / `patch_decoder.weight` pair are present
    /// and hold different values.
    #[error(
        "tied tensors `{a}` and `{b}` differ (first difference at flat index {index}: {va} vs {vb}); \
         the reference model shares one tensor between them"
    )]
    TiedMismatch {
        /// First name of the pair.
        a: String,
        /// Second name of the pair.
        b: String,
        /// First flat index at which they differ.
        index: usize,
        /// Value under `a`.
        va: f32,
        /// Value under `b`.
        vb: f32,
    },
    /// The model configuration is inconsistent (metadata contradicting shapes, a head count that
    /// does not divide `d_model`, ...).
    #[error("configuration field `{field}`: {reason}")]
    Config {
        /// The configuration field at fault.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An input tensor holds NaN or an infinity.
    #[error("input `{name}` holds a non-finite value {value} at index {index:?}")]
    NonFinite {
        /// Input tensor name.
        name: String,
        /// Multi-index of the first bad element.
        index: Vec<usize>,
        /// The bad value.
        value: f32,
    },
    /// A checkpoint tensor holds NaN or an infinity (found at load, before any forward).
    #[error("weight tensor `{name}` holds a non-finite value {value} at index {index:?}")]
    NonFiniteWeight {
        /// Tensor name as in the file.
        name: String,
        /// Multi-index of the first bad element.
        index: Vec<usize>,
        /// The bad value.
        value: f32,
    },
    /// The forward produced NaN or an infinity from finite weights and inputs: the arithmetic
    /// overflowed (inputs far outside the model's units, SPEC §6).
    #[error("output `{name}` is non-finite ({value} at index {index:?}): {cause}")]
    NonFiniteOutput {
        /// Output tensor name (`pred_poses`, `pred_actions`).
        name: String,
        /// Multi-index of the first bad element.
        index: Vec<usize>,
        /// The bad value.
        value: f32,
        /// What the inputs looked like (their largest magnitude and where).
        cause: String,
    },
    /// Input tensors disagree with each other or with the model (batch, history or horizon sizes).
    #[error("input `{name}`: {reason}")]
    Input {
        /// Input tensor (or argument) name.
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// Every candidate of an MPPI cycle has a NaN or infinite cost, so no importance weights
    /// exist; the planner keeps its nominal sequence as it was.
    #[error(
        "all {candidates} candidate costs are NaN or infinite (a bad model output?); the nominal \
         sequence is kept"
    )]
    NoFiniteCost {
        /// Candidates in the cycle (`K`).
        candidates: usize,
    },
    /// A point (a start, a goal, a robot's pose) lies outside the map it must be on.
    #[error(
        "input `{what}`: ({x}, {y}) is off the map (x {}..{}, y {}..{})",
        .bounds[0], .bounds[2], .bounds[1], .bounds[3]
    )]
    OffMap {
        /// The argument or field holding the point (`goal`, `state.pose`, `--start`, ...).
        what: String,
        /// The point's `x` (m).
        x: f32,
        /// The point's `y` (m).
        y: f32,
        /// The map's extent `[x_min, y_min, x_max, y_max]` (m).
        bounds: [f32; 4],
    },
    /// A global path's start or goal lies on a cell the traversability grid marks as an
    /// obstacle.
    #[error("input `{what}`: ({x}, {y}) lies on an untraversable cell (row {row}, column {col})")]
    Untraversable {
        /// `start` or `goal`.
        what: String,
        /// The point's `x` (m).
        x: f32,
        /// The point's `y` (m).
        y: f32,
        /// The cell's row.
        row: usize,
        /// The cell's column.
        col: usize,
    },
    /// No path over traversable cells joins the global planner's start and goal (both on
    /// traversable cells of the map).
    #[error(
        "goal ({}, {}) cannot be reached from the start ({}, {}) over traversable cells",
        .goal[0], .goal[1], .start[0], .start[1]
    )]
    Unreachable {
        /// World `(x, y)` of the start.
        start: [f32; 2],
        /// World `(x, y)` of the goal.
        goal: [f32; 2],
    },
    /// The requested backend cannot run here (no adapter, device limits too small, ...).
    #[error("backend {backend}: {reason}")]
    Backend {
        /// Which backend.
        backend: Backend,
        /// Why it cannot run.
        reason: String,
    },
}

impl From<UnknownName> for Error {
    fn from(e: UnknownName) -> Self {
        Error::input(e.what, e.to_string())
    }
}

impl Error {
    /// Shorthand for [`Error::Input`].
    pub fn input(name: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Input {
            name: name.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`Error::Config`].
    pub fn config(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Config {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`Error::Format`]: `what` is not a valid `format` file.
    pub fn format(
        format: &'static str,
        what: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Error::Format {
            what: what.into(),
            format,
            reason: reason.into(),
        }
    }
}
