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
//!    (`cpu::gemm`) and the short attentions per candidate (`cpu::ops`).
//! 5. The GPU backend (`gpu`, feature `gpu`) records the same steps as WGSL compute
//!    dispatches (`shaders/`) into one command encoder per forward, with weights uploaded once
//!    and activation buffers planned for a maximum batch; the context stays on the device.
//!
//! Around the model: [`world`] (terrain, poses, patches, clearance) sits below both the
//! [`planner`] (MPPI, the global planner, the three driving modes) and the simulator (`sim`),
//! and [`render`] draws their pictures.
//!
//! Cargo features: `gpu` (the GPU backend and the GPU-resident MPPI cycle, through wgpu), `sim`
//! (the rapier3d crawler, data collection and closed-loop evaluation) and `cli` (the `vertiformer`
//! binary), all three on by default. A planner that links the library
//! alone depends on it with `default-features = false` (and `features = ["gpu"]` for the GPU).
//!
//! ```
//! use std::path::Path;
//! use vertiformer::{Backend, Engine, Futures, History, LoadOptions};
//!
//! let path = Path::new(env!("CARGO_MANIFEST_DIR"))
//!     .join("weights/fixtures/official_small_weights.safetensors");
//! let engine = Engine::load(&path, LoadOptions::default(), Backend::Cpu)?;
//! let cfg = *engine.config();
//! let (t, p, s) = (cfg.history_len, cfg.pred_len, cfg.patch_size);
//!
//! // The robot's recent past: T terrain patches, actions and pose deltas (model units) ...
//! let (patches, actions, poses) = (vec![0.0; t * s * s], vec![0.5; t * 2], vec![0.0; t * 6]);
//! let history = History { batch: 1, patches: &patches, actions: &actions, poses: &poses };
//! let ctx = engine.encode(&history)?;
//!
//! // ... encoded once, then 1000 candidate action sequences decoded against it (FKD).
//! let k = 1000;
//! let candidates: Vec<f32> = (0..k * p * 2).map(|i| (i % 7) as f32 * 0.1).collect();
//! let pred = engine.decode(&ctx, &Futures { actions: Some(&candidates), poses: None }, k)?;
//! assert_eq!(pred.poses.len(), k * p * 6); // [K, P, 6] predicted pose deltas
//! # Ok::<(), vertiformer::Error>(())
//! ```

pub mod backend;
#[doc(hidden)]
pub mod bench_support;
pub mod budget;
#[cfg(feature = "sim")]
pub mod collect;
#[cfg(all(test, feature = "gpu"))]
mod compare;
pub mod cpu;
pub mod engine;
pub mod error;
#[cfg(feature = "sim")]
pub mod eval;
pub mod files;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod model;
pub mod named;
pub mod planner;
pub mod render;
#[cfg(feature = "sim")]
pub mod sim;
pub mod world;

pub use engine::{Backend, Engine};
pub use error::{Error, Result};
pub use model::{Futures, History, LoadOptions, ModelConfig, Precision, Prediction, Task, Weights};
pub use named::Named;
