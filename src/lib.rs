//! # vertiformer
//!
//! Inference for the VertiFormer kinodynamic transformer (forward and inverse kinodynamics and
//! behaviour cloning for wheeled robots on vertically challenging terrain), fast enough to sit
//! inside a sampling-based planner.
//!
//! One forward flows through the modules like this:
//!
//! 1. [`model::weights`] reads a PyTorch checkpoint exported to safetensors (reference
//!    `state_dict` names) into [`Weights`], inferring the [`ModelConfig`] from the shapes.
//! 2. [`Engine`] (module [`engine`]) picks a backend and owns the model.
//! 3. [`Engine::encode`] turns a batch of histories (terrain patches, actions, pose deltas) into
//!    a context; [`Engine::decode`] turns a context and whatever futures are known into
//!    predicted poses and actions. A planner encodes once (batch 1) and decodes its 1000
//!    candidates against the broadcast context.
//! 4. The CPU backend ([`cpu`]) runs every Linear of all candidates as one GEMM
//!    ([`cpu::gemm`]) and the short attentions per candidate ([`cpu::ops`]).

pub mod cpu;
pub mod engine;
pub mod error;
pub mod gpu;
pub mod model;

pub use engine::{Backend, Engine};
pub use error::{Error, Result};
pub use model::{Futures, History, ModelConfig, Prediction, Task, Weights};
