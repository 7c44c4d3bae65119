//! Closed-loop evaluation in the simulator (the paper's robot table): controllers that drive the
//! simulated crawler from its simulated state (MPPI over VertiFormer, IKD and BC through the
//! model, and two baselines without a learned model: MPPI over the kinematic model and pure
//! pursuit), one trial per (terrain, start/goal pair, controller), and the per-trial and
//! per-controller metrics: success, traversal time, mean and max |roll| and |pitch|, the event.
//! And the open-loop counterpart on held-out driving data ([`mod@accuracy`]): the paper's FKD error
//! rate and the IKD and BC errors, for the model and baselines. A sweep's trial list, seeds and
//! shards ([`sweep`]) are what the CLI and the Python package both run.

pub mod accuracy;
pub mod closed_loop;
pub mod controller;
pub mod summary;
pub mod sweep;
pub mod trial;

pub use accuracy::{Accuracy, Predictor, accuracy};
pub use closed_loop::ClosedLoop;
pub use controller::{Controller, ControllerKind, ControllerSettings};
pub use summary::{Summary, summarise};
pub use sweep::{Job, SweepRun, SweepTerrain, jobs, load_terrains, run_jobs};
pub use trial::{Trial, TrialResult, pair_fault, run_trial};
