//! Where an MPPI cycle runs: [`Residency`], what `Cycle::new` is asked for and what an
//! `Executor` reports.

use crate::named::Named;

/// Where an MPPI cycle runs: which executor `Cycle::new` builds, and what an executor says it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Residency {
    /// Resident when the rollout's engine runs on the GPU and holds all `K` candidates in one
    /// submission, else on the host (always, without the `gpu` feature).
    #[default]
    Auto,
    /// On the host around the engine (either backend).
    Host,
    /// Resident on the GPU (an error if the engine is not on the GPU, or if the crate was built
    /// without the `gpu` feature).
    Resident,
}

impl Named for Residency {
    const WHAT: &'static str = "residency";
    const ALL: &'static [Residency] = &[Residency::Auto, Residency::Host, Residency::Resident];
    fn name(self) -> &'static str {
        match self {
            Residency::Auto => "auto",
            Residency::Host => "host",
            Residency::Resident => "resident",
        }
    }
}

crate::named!(Residency);
