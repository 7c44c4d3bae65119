//! The buffers a candidate block reuses across its layers, one set per thread and kept between
//! calls, so that a forward neither allocates nor page-faults in its hot loop.

use std::cell::Cell;

use crate::model::config::ModelConfig;

thread_local! {
    /// The calling thread's [`Scratch`], kept between blocks and calls (its buffers grow to the
    /// largest block the thread has run; blocks are bounded by `batch::BLOCK_FLOATS`).
    static SCRATCH: Cell<Scratch> = Cell::new(Scratch::default());
}

/// Runs `f` with this thread's scratch buffers.
pub(super) fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    let mut s = SCRATCH.take();
    let r = f(&mut s);
    SCRATCH.set(s);
    r
}

/// Buffers a block reuses across its layers, sized by [`Scratch::size`] for its rows.
#[derive(Default)]
pub(super) struct Scratch {
    /// `[rows, D]`: the residual stream.
    pub(super) stream: Vec<f32>,
    /// `[rows, D]`: the layer norm of the residual stream (a sublayer's input).
    pub(super) norm: Vec<f32>,
    /// `[rows, k·D]`: projections (`[q | k | v]` in the encoder, `[k | v]` in the decoder).
    pub(super) proj: Vec<f32>,
    /// `[rows, D]`: the decoder's queries.
    pub(super) q: Vec<f32>,
    /// `[rows, D]`: attention outputs before `out_proj`.
    pub(super) att: Vec<f32>,
    /// `[rows, F]`: the feed-forward's hidden layer.
    pub(super) ff: Vec<f32>,
    /// `[B·P, D]`: the encoder's context rows from its last layer on.
    pub(super) context_rows: Vec<f32>,
    /// `[B·P, D]`: rows gathered for the last encoder layer's queries.
    pub(super) gather: Vec<f32>,
}

impl Scratch {
    /// Floats per row of a stack whose projections are `proj_width`·D wide.
    pub(super) fn floats_per_row(proj_width: usize, cfg: &ModelConfig) -> usize {
        (4 + proj_width) * cfg.d_model + cfg.dim_feedforward
    }

    /// Grows the buffers to hold `rows` rows of a stack with `proj_width`·D wide projections.
    /// They never shrink (a shorter block, such as a decode's after an encode's, would have
    /// them zeroed again on the next longer one): callers take the rows they use.
    pub(super) fn size(&mut self, rows: usize, proj_width: usize, cfg: &ModelConfig) {
        let d = cfg.d_model;
        let fit = |v: &mut Vec<f32>, n: usize| {
            if v.len() < n {
                v.resize(n, 0.0);
            }
        };
        fit(&mut self.stream, rows * d);
        fit(&mut self.norm, rows * d);
        fit(&mut self.proj, rows * proj_width * d);
        fit(&mut self.q, rows * d);
        fit(&mut self.att, rows * d);
        fit(&mut self.ff, rows * cfg.dim_feedforward);
    }
}
