//! Which implementation runs the forward: [`Backend`], below the engine so that errors can name
//! it too.

use crate::named::Named;

/// Which implementation runs the forward.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// A hardware GPU adapter when one exists, otherwise the CPU path (saying why). A software
    /// adapter such as lavapipe is not taken: the CPU path is faster than emulated Vulkan.
    /// Without the `gpu` feature: the CPU path, saying so.
    #[default]
    Auto,
    /// The CPU path.
    Cpu,
    /// The WGSL kernels through wgpu, on the adapter `VERTIFORMER_ADAPTER` names or the most
    /// capable one (software adapters included). Without the `gpu` feature the variant exists
    /// (code that names it compiles either way) and asking for it is an
    /// [`Error::Backend`](crate::Error::Backend).
    Gpu,
}

impl Named for Backend {
    const WHAT: &'static str = "backend";
    const ALL: &'static [Backend] = &[Backend::Auto, Backend::Cpu, Backend::Gpu];
    fn name(self) -> &'static str {
        match self {
            Backend::Auto => "auto",
            Backend::Cpu => "cpu",
            Backend::Gpu => "gpu",
        }
    }
}

crate::named!(Backend);
