//! Short-sequence multi-head attention on the GPU (`shaders/attention.wgsl`): scores, optional
//! causal mask, softmax and weighted values fused; in the shared style one workgroup per
//! (candidate, head) with its keys and values in workgroup memory (the softmax over subgroup
//! shuffles where the device has subgroups, `attention_subgroup`), in the direct style (and
//! for shapes past that kernel's workgroup memory) one invocation per (candidate, head, query).
//! Operands are located like the CPU path's `Rows` (`cpu/ops.rs`), so keys and values can come
//! from a context shared by all candidates (`rows_per_candidate = 0`).

use bytemuck::{Pod, Zeroable};

/// Shape of one batched attention dispatch.
#[derive(Debug, Clone, Copy)]
pub struct AttnShape {
    /// Query tokens per candidate.
    pub queries: usize,
    /// Key/value tokens per candidate.
    pub keys: usize,
    /// Model width (all heads).
    pub d_model: usize,
    /// Number of heads.
    pub heads: usize,
    /// Query `i` sees keys `j ≤ i` only.
    pub causal: bool,
}
use crate::error::Result;
use crate::gpu::context::{Gpu, backend_error};
use crate::gpu::kernel::{Kernel, Recorder, Style, grid, groups_for, u32_of, values};
use crate::gpu::rows::RowLayout;

/// The WGSL source.
pub const SOURCE: &str = include_str!("../../shaders/attention.wgsl");

/// `attention_subgroup` (`shaders/attention_subgroup.wgsl`), appended to [`SOURCE`].
pub const SUBGROUP_SOURCE: &str = include_str!("../../shaders/attention_subgroup.wgsl");

/// [`SOURCE`] with `attention_subgroup` appended (naga takes subgroup operations without an
/// `enable` where the device has `wgpu::Features::SUBGROUP`).
pub fn source_subgroup() -> String {
    format!("{SOURCE}\n{SUBGROUP_SOURCE}")
}

/// Longest key sequence the kernel holds scores for (`MAX_KEYS` in the shader).
pub const MAX_KEYS: usize = 64;

/// The buffers of one attention: queries, keys and values may share one buffer.
#[derive(Debug, Clone, Copy)]
pub struct AttnOperands<'a> {
    /// Queries.
    pub q: &'a wgpu::Buffer,
    /// Keys.
    pub k: &'a wgpu::Buffer,
    /// Values.
    pub v: &'a wgpu::Buffer,
    /// Output, `queries` rows of `d_model` per candidate.
    pub out: &'a wgpu::Buffer,
}

/// Where each operand's rows are: token `t` of candidate `b` is row `t` of group `b` (a
/// layout's `group` is its rows per candidate; 0: every candidate reads candidate 0's rows).
#[derive(Debug, Clone, Copy)]
pub struct AttnPlaces {
    /// Queries.
    pub q: RowLayout,
    /// Keys.
    pub k: RowLayout,
    /// Values.
    pub v: RowLayout,
    /// Output.
    pub out: RowLayout,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Operand {
    stride: u32,
    off: u32,
    rows: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Params {
    batch: u32,
    queries: u32,
    keys: u32,
    heads: u32,
    head_dim: u32,
    causal: u32,
    scale: f32,
    grid_x: u32,
    segment: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    q: Operand,
    k: Operand,
    v: Operand,
    o: Operand,
}

/// `attention_shared` holds this many key (padded to head_dim + 1) and value floats...
const SHARED_KV: usize = 1536;
/// ... and this many scores (`SHARED_KV`, `SHARED_SCORES` in the shader).
const SHARED_SCORES: usize = 1024;

/// The attention pipelines.
#[derive(Debug)]
pub struct Attention {
    /// `attention`: one invocation per (candidate, head, query).
    kernel: Kernel,
    /// `attention_shared`: one workgroup per (candidate, head), in the shared style.
    shared: Option<Kernel>,
    /// `attention_subgroup` and the adapter's smallest subgroup, in the shared style where
    /// the device has subgroups ([`Gpu::subgroup_lanes`]).
    subgroup: Option<(Kernel, u32)>,
}

impl Attention {
    /// Compiles the kernel.
    pub fn new(gpu: &Gpu) -> Result<Attention> {
        Attention::with_variant(gpu, gpu.style())
    }

    /// The kernels of a chosen style.
    pub fn with_variant(gpu: &Gpu, style: Style) -> Result<Attention> {
        let compile =
            |entry| Kernel::three_in_one_out::<Params>(gpu, "attention.wgsl", SOURCE, entry);
        let subgroup = match (style, gpu.subgroup_lanes()) {
            (Style::Shared, Some(lanes)) if lanes >= 2 => {
                let src = source_subgroup();
                let k = Kernel::three_in_one_out::<Params>(
                    gpu,
                    "attention_subgroup.wgsl",
                    &src,
                    "attention_subgroup",
                )?;
                Some((k, lanes))
            }
            _ => None,
        };
        Ok(Attention {
            kernel: compile("attention")?,
            shared: match style {
                Style::Shared => Some(compile("attention_shared")?),
                Style::Direct => None,
            },
            subgroup,
        })
    }

    /// Tests: the shared style's serial softmax (`attention_shared`) though the device has
    /// subgroups.
    #[cfg(test)]
    fn without_subgroups(mut self) -> Attention {
        self.subgroup = None;
        self
    }

    /// Whether the softmax runs on subgroups (`attention_subgroup`).
    #[cfg(test)]
    fn uses_subgroups(&self) -> bool {
        self.subgroup.is_some()
    }

    /// Records attention for `batch` candidates after checking the shape and buffer sizes.
    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        s: AttnShape,
        batch: usize,
        ops: AttnOperands<'_>,
        at: &AttnPlaces,
    ) -> Result<()> {
        if batch == 0 || s.queries == 0 {
            return Ok(());
        }
        if s.keys == 0 || s.keys > MAX_KEYS || s.heads == 0 || !s.d_model.is_multiple_of(s.heads) {
            return Err(backend_error(format!(
                "attention: unsupported shape {s:?} (1 to {MAX_KEYS} keys, heads dividing the width)"
            )));
        }
        let fits = |b: &wgpu::Buffer, p: &RowLayout, tokens: usize| {
            values(b) >= p.end((batch - 1, tokens - 1), s.d_model)
        };
        if !fits(ops.q, &at.q, s.queries)
            || !fits(ops.k, &at.k, s.keys)
            || !fits(ops.v, &at.v, s.keys)
            || !fits(ops.out, &at.out, s.queries)
        {
            return Err(backend_error(format!(
                "attention: a buffer is too small for {s:?}, batch {batch}, {at:?}"
            )));
        }
        // The shader reads row `b·rows + t` (no first row): move `first` into the offset.
        let op = |p: &RowLayout| -> Result<Operand> {
            Ok(Operand {
                stride: u32_of("attention", p.stride)?,
                off: u32_of("attention", p.start(0, 0))?,
                rows: u32_of("attention", p.group)?,
                _pad: 0,
            })
        };
        let hd = s.d_model / s.heads;
        let fits_shared = s.keys * (hd + 1) <= SHARED_KV && s.queries * s.keys <= SHARED_SCORES;
        // The subgroup softmax's segment: the keys' power of two, at most the smallest
        // subgroup (and 32: the workgroup keeps two rows a pass).
        let segment = |lanes: u32| (s.keys as u32).next_power_of_two().min(lanes).min(32);
        let (kernel, groups, segment) = match (&self.subgroup, &self.shared) {
            (Some((sub, lanes)), _) if fits_shared => (
                sub,
                grid(u32_of("attention", batch * s.heads)?),
                segment(*lanes),
            ),
            (_, Some(shared)) if fits_shared => {
                (shared, grid(u32_of("attention", batch * s.heads)?), 1)
            }
            _ => (
                &self.kernel,
                groups_for("attention", batch * s.heads * s.queries)?,
                1,
            ),
        };
        let params = Params {
            batch: batch as u32,
            queries: s.queries as u32,
            keys: s.keys as u32,
            heads: s.heads as u32,
            head_dim: hd as u32,
            causal: s.causal.into(),
            scale: 1.0 / (hd as f32).sqrt(),
            grid_x: groups[0],
            segment,
            _pad0: 0,
            _pad1: 0,
            _pad2: 0,
            q: op(&at.q)?,
            k: op(&at.k)?,
            v: op(&at.v)?,
            o: op(&at.out)?,
        };
        rec.dispatch(
            kernel,
            bytemuck::bytes_of(&params),
            &[ops.q, ops.k, ops.v, ops.out],
            groups,
        )
    }
}

#[cfg(test)]
mod tests {
    //! The uniform layouts against the WGSL, and the kernel against the CPU's `attention`.
    //!
    //! Twin tests with NaN-poisoned outputs and the summation-order tolerances of
    //! `gpu::testing` (`1e-6·sqrt(K)` times the terms' magnitude).

    use super::*;
    use crate::cpu::attention::{self as cpu_attention, Rows};
    use crate::gpu::layout::assert_wgsl_layout;
    use crate::gpu::testing::{gpu_or_skip, random, run};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// `Operand`, nested in `Params`, matches the WGSL `Operand`.
    #[test]
    fn operand_matches_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            Operand {
                stride,
                off,
                rows,
                _pad
            }
        );
    }

    /// The uniform `Params` matches the WGSL `Params`.
    #[test]
    fn params_match_the_wgsl_layout() {
        assert_wgsl_layout!(
            SOURCE,
            Params {
                batch,
                queries,
                keys,
                heads,
                head_dim,
                causal,
                scale,
                grid_x,
                segment,
                _pad0,
                _pad1,
                _pad2,
                q,
                k,
                v,
                o
            }
        );
    }

    #[test]
    fn the_subgroup_source_validates() {
        let src = source_subgroup();
        let module = naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| {
            panic!(
                "{}",
                e.emit_to_string_with_path(&src, "attention (subgroup)")
            )
        });
        let mut v = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::SUBGROUP,
        );
        v.subgroup_stages(naga::valid::ShaderStages::COMPUTE)
            .subgroup_operations(naga::valid::SubgroupOperationSet::all());
        v.validate(&module).unwrap_or_else(|e| {
            panic!(
                "{}",
                e.emit_to_string_with_path(&src, "attention (subgroup)")
            )
        });
        assert!(
            module
                .entry_points
                .iter()
                .any(|e| e.name == "attention_subgroup")
        );
    }

    #[test]
    fn attention_matches_cpu_including_shared_context() {
        let Some(gpu) = gpu_or_skip("attention_matches_cpu_including_shared_context") else {
            return;
        };
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        // lavapipe has subgroups: CI runs the subgroup softmax, not only its fallback.
        if std::env::var_os("CI").is_some() {
            assert!(
                gpu.subgroup_lanes().is_some(),
                "{}: no subgroups",
                gpu.describe()
            );
        }
        for style in [Style::Shared, Style::Direct] {
            let attn = Attention::with_variant(&gpu, style).unwrap();
            assert_eq!(
                attn.uses_subgroups(),
                style == Style::Shared && gpu.subgroup_lanes().is_some()
            );
            if attn.uses_subgroups() {
                check_attention(&gpu, &attn, style, &mut rng);
            }
            check_attention(&gpu, &attn.without_subgroups(), style, &mut rng);
        }
    }

    /// [`attention_matches_cpu_including_shared_context`] for one style's kernels.
    fn check_attention(gpu: &Gpu, attn: &Attention, style: Style, rng: &mut ChaCha8Rng) {
        // (queries, keys, d_model, heads, causal, batch, shared keys/values)
        let cases = [
            (9, 9, 64, 4, false, 1, false),
            (9, 9, 64, 4, false, 1000, false),
            (3, 9, 48, 3, false, 7, false),
            (3, 3, 64, 4, true, 7, false),
            (3, 3, 64, 4, true, 7, true),
            (5, 5, 512, 8, true, 3, false),
            (1, 1, 4, 1, false, 2, true),
            // Several keys a lane and several rows a pass in the subgroup softmax.
            (17, 17, 32, 2, true, 3, false),
            (33, 20, 64, 2, false, 2, false),
            // Past the shared kernel's workgroup memory: the per-query kernel in either style.
            (40, 40, 256, 2, true, 2, false),
        ];
        for &(nq, nk, d, heads, causal, batch, shared) in &cases {
            let shape = AttnShape {
                queries: nq,
                keys: nk,
                d_model: d,
                heads,
                causal,
            };
            let cpu_shape = cpu_attention::AttnShape {
                keys: nk,
                d_model: d,
                heads,
                causal,
            };
            // Queries in their own buffer (row stride d + 2, offset 1); keys and values side by
            // side in one buffer with stride 2d + 1 (as the cross-attention's K/V).
            let kv_cands = if shared { 1 } else { batch };
            let q = random(rng, batch * nq * (d + 2) + 1);
            let kv = random(rng, kv_cands * nk * (2 * d + 1));
            let per_kv = if shared { 0 } else { nk };
            let rows = |data, stride, offset, per| Rows::candidate_major(data, stride, offset, per);
            let mut want = vec![0f32; batch * nq * d];
            cpu_attention::attention(
                cpu_shape,
                cpu_attention::Layout::CandidateMajor { per: nq },
                0,
                rows(&q, d + 2, 1, nq),
                rows(&kv, 2 * d + 1, 0, per_kv),
                rows(&kv, 2 * d + 1, d, per_kv),
                &mut want,
            );
            let qb = gpu.upload("q", &q).unwrap();
            let kvb = gpu.upload("kv", &kv).unwrap();
            let ob = gpu.upload("out", &vec![f32::NAN; batch * nq * d]).unwrap();
            let place = RowLayout::grouped;
            run(gpu, |rec| {
                let ops = AttnOperands {
                    q: &qb,
                    k: &kvb,
                    v: &kvb,
                    out: &ob,
                };
                let at = AttnPlaces {
                    q: place(d + 2, 1, nq),
                    k: place(2 * d + 1, 0, per_kv),
                    v: place(2 * d + 1, d, per_kv),
                    out: place(d, 0, nq),
                };
                attn.record(rec, shape, batch, ops, &at).unwrap();
            });
            let got = gpu.read(&ob, want.len()).unwrap();
            // Scores are sums of head_dim products (|terms| ≤ 1), the output a convex mix of
            // values in [-1, 1]: absolute error ≈ ε·sqrt(head_dim) of magnitude-1 quantities.
            let tol = 1e-6 * ((d / heads) as f64).sqrt();
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                let err = (*g as f64 - *w as f64).abs();
                assert!(
                    err <= tol,
                    "{style:?} {shape:?} batch {batch} shared {shared}: [{i}] gpu {g} cpu {w} err {err:e}"
                );
            }
        }
    }
}
