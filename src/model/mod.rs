//! The model description shared by every backend: configuration, checkpoint loading, input and
//! output tensors, and the arithmetic facts both backends implement ([`ops`]).

pub mod config;
mod header;
pub mod io;
pub mod ops;
pub mod patch;
pub mod precision;
pub mod random;
pub mod sampling;
pub mod tensors;
pub mod weights;

pub use config::{MacCount, ModelConfig, Preset, Stats};
pub use io::{Futures, History, InputSet, Prediction, Task};
pub use patch::{PatchAxes, PatchSpec};
pub use precision::Precision;
pub use sampling::Sampling;
pub use tensors::{Tensor, TensorFile};
pub use weights::{LoadOptions, LoadReport, Weights};
