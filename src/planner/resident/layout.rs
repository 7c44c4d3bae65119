//! The resident cycle's layouts: its sizes ([`CycleDims`]), the per-candidate integration
//! state ([`STATE_VALUES`]), the summary every cycle reads back ([`SummaryLayout`], parsed into a
//! [`Summary`]), and one part of the history window as the slide kernel sees it
//! ([`WindowPart`]).

use crate::gpu::rows::RowLayout;

/// Values per candidate in the integration state buffer: the pose, the dead flag, padding.
pub const STATE_VALUES: usize = 8;

/// Values before the nominal sequence in the summary buffer: best index (u32 bits), its cost,
/// effective samples, number of finite costs (u32 bits).
pub const SUMMARY_HEADER: usize = 4;

/// The sizes of one cycle: `K` candidates of `N` steps, the model's window `T` and chunk `P`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleDims {
    /// Candidates `K`.
    pub k: usize,
    /// Steps per candidate `N`.
    pub n: usize,
    /// History slots `T`.
    pub t: usize,
    /// Steps per model call `P`.
    pub p: usize,
}

impl CycleDims {
    /// The layout of this cycle's summary readback.
    pub fn summary(&self) -> SummaryLayout {
        SummaryLayout {
            k: self.k,
            n: self.n,
        }
    }

    /// Window slots kept from the old window by a slide (`T − P`, at least 0).
    pub fn keep(&self) -> usize {
        self.t.saturating_sub(self.p)
    }

    /// Window slots a slide fills with new steps (`T − keep`).
    pub fn fresh(&self) -> usize {
        self.t - self.keep()
    }

    /// Chunks of `P` steps in the horizon (`N / P`).
    pub fn chunks(&self) -> usize {
        self.n / self.p
    }
}

/// The one definition of the summary buffer each cycle reads back: [`SUMMARY_HEADER`] values
/// (the best candidate as u32 bits, its cost, the effective samples, the number of finite
/// costs as u32 bits), the new nominal sequence `[N, 2]`, then the costs `[K]`. The cost,
/// weights and update kernels write it, [`SummaryLayout::read`] parses it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SummaryLayout {
    /// Candidates `K`.
    pub k: usize,
    /// Steps `N`.
    pub n: usize,
}

/// A parsed summary readback.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// The cheapest candidate.
    pub best: usize,
    /// Its cost.
    pub best_cost: f32,
    /// `1 / Σ w²`.
    pub effective_samples: f32,
    /// How many costs were finite (0: the cycle has no update).
    pub finite: u32,
    /// The weighted update `[N]`.
    pub nominal: Vec<[f32; 2]>,
    /// The costs `[K]`.
    pub costs: Vec<f32>,
}

impl SummaryLayout {
    /// Where the nominal sequence starts.
    pub fn nominal_off(&self) -> usize {
        SUMMARY_HEADER
    }

    /// Where the costs start.
    pub fn costs_off(&self) -> usize {
        SUMMARY_HEADER + 2 * self.n
    }

    /// Values in the summary.
    pub fn values(&self) -> usize {
        self.costs_off() + self.k
    }

    /// Parses the first [`SummaryLayout::values`] values of a readback.
    pub fn read(&self, values: &[f32]) -> Summary {
        debug_assert!(values.len() >= self.values(), "a short summary readback");
        Summary {
            best: values[0].to_bits() as usize,
            best_cost: values[1],
            effective_samples: values[2],
            finite: values[3].to_bits(),
            nominal: bytemuck::cast_slice(&values[self.nominal_off()..self.costs_off()]).to_vec(),
            costs: values[self.costs_off()..self.values()].to_vec(),
        }
    }
}

/// One part of the history window (patches, actions or deltas) as the scratch lays it out:
/// `[K, T]` rows `shared.stride` apart from the start of `window`, `width` values used per row.
#[derive(Debug, Clone, Copy)]
pub struct WindowPart<'a> {
    /// The scratch buffer (`[K·T, ld]`).
    pub window: &'a wgpu::Buffer,
    /// This part's rows in the shared batch-1 window buffer: slot 0 at `offset`, rows
    /// `stride` apart (the row stride `ld` of the scratch's rows too).
    pub shared: RowLayout,
    /// Values used per row.
    pub width: usize,
    /// Rows appended into the fresh slots (`None`: the patches, which are cut into the fresh
    /// slots afterwards).
    pub incoming: Option<Incoming<'a>>,
    /// Whether a dead candidate's whole part is zeroed (the deltas).
    pub zero_dead: bool,
}

/// The `[K·P]` rows a slide appends: the chunk's future actions or predicted deltas.
#[derive(Debug, Clone, Copy)]
pub struct Incoming<'a> {
    /// The buffer, its rows from its start.
    pub rows: &'a wgpu::Buffer,
    /// Distance between row starts.
    pub stride: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_summary_layout_reads_back_what_the_kernels_write_where() {
        let layout = SummaryLayout { k: 3, n: 2 };
        let mut values = vec![
            f32::from_bits(2), // best
            0.5,               // its cost
            1.7,               // effective samples
            f32::from_bits(3), // finite costs
        ];
        values.extend([0.1, 0.2, 0.3, 0.4]); // nominal [N, 2]
        values.extend([2.0, 1.0, 0.5]); // costs [K]
        values.extend([9.0; 6]); // trajectories follow
        assert_eq!(layout.values(), 11);
        let s = layout.read(&values);
        assert_eq!(
            (s.best, s.best_cost, s.effective_samples, s.finite),
            (2, 0.5, 1.7, 3)
        );
        assert_eq!(s.nominal, vec![[0.1, 0.2], [0.3, 0.4]]);
        assert_eq!(s.costs, vec![2.0, 1.0, 0.5]);
    }
}
