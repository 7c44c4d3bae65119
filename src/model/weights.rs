//! Checkpoint loading: the reference `state_dict` names (SPEC §5), prefix stripping, the tied
//! `patch_encoder`/`patch_decoder` pair, dtype conversion, configuration inferred from shapes.
//! Both backends consume the [`Weights`] built here; nothing else parses a checkpoint.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use crate::error::{Error, Result, SAFETENSORS};
use crate::model::config::{
    CONFIG_KEY, ConfigMetadata, DEFAULT_HEADS, ModelConfig, PosEncoding, STATS_KEY, Stats,
};
use crate::model::patch::{PATCH_KEY, PatchSpec};
use crate::model::sampling::{SAMPLING_KEY, Sampling};
use crate::model::tensors::TensorFile;

/// Prefixes a real checkpoint may carry: `torch.compile` and `DataParallel`.
const STRIPPED_PREFIXES: [&str; 2] = ["_orig_mod.", "module."];

/// The tied top-level pair (one tensor in the reference model).
pub const TIED_PAIR: [&str; 2] = ["patch_encoder.weight", "patch_decoder.weight"];

/// A `Linear` layer in PyTorch layout: `y = x·Wᵀ + b`, `W: [out, in]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Linear {
    /// Row-major `[out_features, in_features]`.
    pub weight: Vec<f32>,
    /// `[out_features]`, absent for bias-free layers.
    pub bias: Option<Vec<f32>>,
    /// Output width.
    pub out_features: usize,
    /// Input width.
    pub in_features: usize,
}

/// A LayerNorm (with bias) or RMSNorm (without) scale.
#[derive(Debug, Clone, PartialEq)]
pub struct Norm {
    /// Per-feature scale.
    pub weight: Vec<f32>,
    /// Per-feature shift (LayerNorm only).
    pub bias: Option<Vec<f32>>,
}

/// `nn.MultiheadAttention` parameters: stacked Q, K, V projection and the output projection.
#[derive(Debug, Clone, PartialEq)]
pub struct Attention {
    /// `in_proj_weight [3D, D]` and `in_proj_bias [3D]` (rows: Q, then K, then V).
    pub in_proj: Linear,
    /// `out_proj [D, D]` with bias.
    pub out_proj: Linear,
}

/// One pre-norm encoder layer.
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderLayer {
    /// Self-attention.
    pub self_attn: Attention,
    /// Feed-forward up projection `[F, D]`.
    pub linear1: Linear,
    /// Feed-forward down projection `[D, F]`.
    pub linear2: Linear,
    /// LayerNorm before self-attention.
    pub norm1: Norm,
    /// LayerNorm before the feed-forward.
    pub norm2: Norm,
}

/// One pre-norm decoder layer.
#[derive(Debug, Clone, PartialEq)]
pub struct DecoderLayer {
    /// Causal self-attention over the query tokens.
    pub self_attn: Attention,
    /// Causal cross-attention to the memory (`multihead_attn`).
    pub cross_attn: Attention,
    /// Feed-forward up projection.
    pub linear1: Linear,
    /// Feed-forward down projection.
    pub linear2: Linear,
    /// LayerNorm before self-attention.
    pub norm1: Norm,
    /// LayerNorm before cross-attention.
    pub norm2: Norm,
    /// LayerNorm before the feed-forward.
    pub norm3: Norm,
}

/// The VertiEncoder (`encoder.*`), which turns a history into `P` context tokens.
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderWeights {
    /// Learned context tokens `[P, D]`.
    pub ctx_token: Vec<f32>,
    /// Patch projection `S² → D/2`.
    pub img_encoder: Linear,
    /// Action projection `2 → D/4`, no bias.
    pub action_encoder: Linear,
    /// Pose projection `6 → D/4`, no bias.
    pub pose_encoder: Linear,
    /// RMSNorm over `D` before `patch_encoder`.
    pub pre_norm: Norm,
    /// `D → D`.
    pub patch_encoder: Linear,
    /// Positional encoding `[P+T, D]` (stored or computed sinusoidal).
    pub pos: Vec<f32>,
    /// RMSNorm after the positional encoding.
    pub mid_norm: Norm,
    /// The transformer layers.
    pub layers: Vec<EncoderLayer>,
    /// RMSNorm after the layers.
    pub post_norm: Norm,
    /// `D → D` after `post_norm`.
    pub patch_decoder: Linear,
}

/// All inference weights of a VertiFormer, in f32, with the configuration they imply.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    /// Sizes.
    pub config: ModelConfig,
    /// Normalisation statistics from `vertiformer.stats` (identity when absent).
    pub stats: Stats,
    /// The patch geometry from `vertiformer.patch` (the reference's crop when absent).
    pub patch: PatchSpec,
    /// How its steps were taken from the log, from `vertiformer.sampling` (snapshots when
    /// absent).
    pub sampling: Sampling,
    /// The encoder.
    pub encoder: EncoderWeights,
    /// Future-action projection `2 → D/2`, no bias.
    pub action_encoder: Linear,
    /// Future-pose projection `6 → D/2`, no bias.
    pub pose_encoder: Linear,
    /// RMSNorm over `D/2`, shared by both query halves.
    pub pre_norm: Norm,
    /// `D → D`, applied to the memory and to the queries (weight tied with `patch_decoder`).
    pub patch_encoder: Linear,
    /// `D → D` after `mid_norm`.
    pub patch_decoder: Linear,
    /// RMSNorm after the decoder stack.
    pub mid_norm: Norm,
    /// RMSNorm before the heads.
    pub post_norm: Norm,
    /// Mask token for missing future actions `[P, D/2]`.
    pub input_mask_actions: Vec<f32>,
    /// Mask token for missing future poses `[P, D/2]`.
    pub input_mask_poses: Vec<f32>,
    /// The decoder layers.
    pub decoder_layers: Vec<DecoderLayer>,
    /// `D → 6`, no bias.
    pub pose_decoder: Linear,
    /// `D → 2`, no bias.
    pub action_decoder: Linear,
}

/// Options for [`Weights::load`].
#[derive(Debug, Clone, Copy, Default)]
pub struct LoadOptions {
    /// Head count; overrides the metadata. `None`: metadata, else [`DEFAULT_HEADS`].
    pub heads: Option<usize>,
}

/// Where the head count came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeadsSource {
    /// The caller's override.
    Override,
    /// `vertiformer.config` metadata.
    Metadata,
    /// Neither: the paper's default of 8.
    Default,
}

/// What the loader did with each tensor of the file (for `vertiformer info` and warnings).
#[derive(Debug, Clone, Default)]
pub struct LoadReport {
    /// Tensors read into the model (names as in the file).
    pub used: Vec<String>,
    /// Training-only or unused tensors skipped on purpose.
    pub ignored: Vec<String>,
    /// Tensors the engine does not know: listed in a warning, not an error.
    pub unknown: Vec<String>,
    /// Tensors the model needs that were absent and derived instead (the tied pair's missing
    /// name, a computed sinusoidal `encoder.pos.pe`).
    pub derived: Vec<String>,
    /// Where the head count came from.
    pub heads_source: Option<HeadsSource>,
    /// Positions of the encoder's positional table (`P + T`).
    pub pos_positions: usize,
}

impl LoadReport {
    /// Warnings for the user: tensors the engine does not know, and a positional table computed
    /// because the file has none.
    pub fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        if !self.unknown.is_empty() {
            w.push(format!(
                "ignoring {} tensor(s) the engine does not know: {}",
                self.unknown.len(),
                self.unknown.join(", ")
            ));
        }
        if self.derived.iter().any(|d| d.starts_with(POS)) {
            w.push(format!(
                "the checkpoint has no `{POS}`: using the sinusoidal table of SPEC §2 computed \
                 for {} positions (a checkpoint trained with a learned table must store it; \
                 set \"pos_encoding\": \"learned\" in {CONFIG_KEY} to make its absence an error)",
                self.pos_positions
            ));
        }
        w
    }
}

/// Is this (prefix-stripped) name a training-only or forward-unused tensor?
fn is_ignored(name: &str) -> bool {
    const EXACT: [&str; 7] = [
        "encoder.action_decoder.weight",
        "encoder.pose_decoder.weight",
        "encoder.mask_patch",
        "encoder.mask_vw",
        "encoder.mask_pose",
        "mask",
        "pos.pe",
    ];
    EXACT.contains(&name)
        || name.starts_with("encoder.img_decoder.")
        || name.starts_with("encoder.order_head.")
}

fn strip(mut name: &str) -> &str {
    loop {
        match STRIPPED_PREFIXES.iter().find_map(|p| name.strip_prefix(p)) {
            Some(rest) => name = rest,
            None => return name,
        }
    }
}

/// Tracks names (prefix-stripped → as in the file) and which were read.
struct Reader<'a> {
    file: &'a TensorFile,
    names: BTreeMap<String, String>,
    used: BTreeSet<String>,
}

impl<'a> Reader<'a> {
    fn new(file: &'a TensorFile) -> Result<Self> {
        let mut names = BTreeMap::new();
        for original in file.names() {
            let key = strip(original).to_string();
            if let Some(prev) = names.insert(key.clone(), original.to_string()) {
                return Err(Error::format(
                    SAFETENSORS,
                    file.what(),
                    format!(
                        "tensors `{prev}` and `{original}` both name `{key}` once prefixes are stripped"
                    ),
                ));
            }
        }
        Ok(Reader {
            file,
            names,
            used: BTreeSet::new(),
        })
    }

    fn has(&self, name: &str) -> bool {
        self.names.contains_key(name)
    }

    fn shape(&self, name: &str) -> Option<&[usize]> {
        self.names.get(name).and_then(|o| self.file.shape(o))
    }

    /// Reads a tensor, checking its shape.
    fn take(&mut self, name: &str, expected: &[usize]) -> Result<Vec<f32>> {
        let original = self.names.get(name).ok_or_else(|| Error::MissingTensor {
            name: name.to_string(),
        })?;
        let dtype = self.file.dtype(original).unwrap_or_default();
        if !matches!(dtype.as_str(), "F32" | "F16" | "BF16") {
            return Err(Error::Dtype {
                name: name.to_string(),
                dtype,
                allowed: "F32, F16 or BF16",
            });
        }
        let t = self.file.f32(original)?;
        if let Some((index, value)) = crate::model::io::first_non_finite(&t.data, &t.shape) {
            return Err(Error::NonFiniteWeight {
                name: original.clone(),
                index,
                value,
            });
        }
        if t.shape != expected {
            return Err(Error::Shape {
                name: name.to_string(),
                expected: expected.to_vec(),
                found: t.shape,
            });
        }
        self.used.insert(name.to_string());
        Ok(t.data)
    }

    fn linear(&mut self, prefix: &str, out: usize, inp: usize, bias: bool) -> Result<Linear> {
        let weight = self.take(&format!("{prefix}.weight"), &[out, inp])?;
        let bias = if bias {
            Some(self.take(&format!("{prefix}.bias"), &[out])?)
        } else {
            None
        };
        Ok(Linear {
            weight,
            bias,
            out_features: out,
            in_features: inp,
        })
    }

    fn norm(&mut self, prefix: &str, d: usize, bias: bool) -> Result<Norm> {
        let weight = self.take(&format!("{prefix}.weight"), &[d])?;
        let bias = if bias {
            Some(self.take(&format!("{prefix}.bias"), &[d])?)
        } else {
            None
        };
        Ok(Norm { weight, bias })
    }

    fn attention(&mut self, prefix: &str, d: usize) -> Result<Attention> {
        let in_proj = Linear {
            weight: self.take(&format!("{prefix}.in_proj_weight"), &[3 * d, d])?,
            bias: Some(self.take(&format!("{prefix}.in_proj_bias"), &[3 * d])?),
            out_features: 3 * d,
            in_features: d,
        };
        let out_proj = self.linear(&format!("{prefix}.out_proj"), d, d, true)?;
        Ok(Attention { in_proj, out_proj })
    }

    /// The number of layers under `prefix` (`….layers`), counted from every index any tensor
    /// name carries: a layer index with no tensors below the highest one is an error naming the
    /// tensor that is missing, and so is a model with no layers at all (an incomplete layer is
    /// caught when its tensors are read).
    fn layer_count(&self, prefix: &str, field: &str) -> Result<usize> {
        let indices: BTreeSet<usize> = self
            .names
            .keys()
            .filter_map(|n| n.strip_prefix(prefix)?.strip_prefix('.'))
            .filter_map(|rest| rest.split_once('.'))
            .filter_map(|(i, _)| i.parse().ok())
            .collect();
        let Some(&last) = indices.last() else {
            return Err(Error::config(
                field,
                format!(
                    "the checkpoint has no `{prefix}.N.*` tensors; a VertiFormer has at least \
                     one layer there"
                ),
            ));
        };
        if let Some(gap) = (0..last).find(|i| !indices.contains(i)) {
            return Err(Error::MissingTensor {
                name: format!(
                    "{prefix}.{gap}.linear1.weight (layer {gap} has no tensors at all, but the \
                     file holds tensors of layer {last})"
                ),
            });
        }
        Ok(last + 1)
    }
}
/// Shape check for the tensors the configuration is inferred from.
fn dims<const N: usize>(r: &Reader<'_>, name: &str, what: &str) -> Result<[usize; N]> {
    let shape = r.shape(name).ok_or_else(|| Error::MissingTensor {
        name: name.to_string(),
    })?;
    shape.try_into().map_err(|_| {
        Error::config(
            name,
            format!("expected a rank-{N} tensor {what}, found shape {shape:?}"),
        )
    })
}

impl Weights {
    /// Loads a checkpoint file.
    pub fn load(path: &Path, opts: LoadOptions) -> Result<(Weights, LoadReport)> {
        Self::from_file(&TensorFile::read(path)?, opts)
    }

    /// Builds the weights from a parsed safetensors file.
    pub fn from_file(file: &TensorFile, opts: LoadOptions) -> Result<(Weights, LoadReport)> {
        let mut r = Reader::new(file)?;
        let mut report = LoadReport::default();
        crate::model::config::check_namespace(file.metadata().keys().map(String::as_str))?;
        let meta = match file.metadata().get(CONFIG_KEY) {
            Some(json) => ConfigMetadata::parse(json)?,
            None => ConfigMetadata::default(),
        };
        let stats = match file.metadata().get(STATS_KEY) {
            Some(json) => Stats::parse(json)?,
            None => Stats::default(),
        };
        let config = infer_config(&r, &meta, opts, &mut report)?;
        let patch = match file.metadata().get(PATCH_KEY) {
            Some(json) => PatchSpec::from_metadata(json, config.patch_size)?,
            None => PatchSpec::reference(config.patch_size),
        };
        let sampling = match file.metadata().get(SAMPLING_KEY) {
            Some(json) => Sampling::from_metadata(json)?,
            None => Sampling::SNAPSHOT,
        };
        let (d, f, p, t) = (
            config.d_model,
            config.dim_feedforward,
            config.pred_len,
            config.history_len,
        );

        report.pos_positions = p + t;
        let pos = if r.has(POS) {
            r.take(POS, &[1, p + t, d])?
        } else {
            missing_pos(&meta)?;
            report.derived.push(format!("{POS} (sinusoidal, computed)"));
            sinusoidal_pe(p + t, d)
        };
        let enc_layers = (0..config.encoder_layers)
            .map(|i| {
                let pre = format!("encoder.transformer_encoder.layers.{i}");
                Ok(EncoderLayer {
                    self_attn: r.attention(&format!("{pre}.self_attn"), d)?,
                    linear1: r.linear(&format!("{pre}.linear1"), f, d, true)?,
                    linear2: r.linear(&format!("{pre}.linear2"), d, f, true)?,
                    norm1: r.norm(&format!("{pre}.norm1"), d, true)?,
                    norm2: r.norm(&format!("{pre}.norm2"), d, true)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let encoder = EncoderWeights {
            ctx_token: r.take("encoder.ctx_token", &[1, p, d])?,
            img_encoder: r.linear("encoder.img_encoder", d / 2, config.patch_len(), true)?,
            action_encoder: r.linear("encoder.action_encoder", d / 4, 2, false)?,
            pose_encoder: r.linear("encoder.pose_encoder", d / 4, 6, false)?,
            pre_norm: r.norm("encoder.pre_norm", d, false)?,
            patch_encoder: r.linear("encoder.patch_encoder", d, d, true)?,
            pos,
            mid_norm: r.norm("encoder.mid_norm", d, false)?,
            layers: enc_layers,
            post_norm: r.norm("encoder.post_norm", d, false)?,
            patch_decoder: r.linear("encoder.patch_decoder", d, d, true)?,
        };

        let tied = read_tied(&mut r, d, &mut report)?;
        let decoder_layers = (0..config.decoder_layers)
            .map(|i| {
                let pre = format!("transformer_decoder.layers.{i}");
                Ok(DecoderLayer {
                    self_attn: r.attention(&format!("{pre}.self_attn"), d)?,
                    cross_attn: r.attention(&format!("{pre}.multihead_attn"), d)?,
                    linear1: r.linear(&format!("{pre}.linear1"), f, d, true)?,
                    linear2: r.linear(&format!("{pre}.linear2"), d, f, true)?,
                    norm1: r.norm(&format!("{pre}.norm1"), d, true)?,
                    norm2: r.norm(&format!("{pre}.norm2"), d, true)?,
                    norm3: r.norm(&format!("{pre}.norm3"), d, true)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let weights = Weights {
            config,
            stats,
            patch,
            sampling,
            encoder,
            action_encoder: r.linear("action_encoder", d / 2, 2, false)?,
            pose_encoder: r.linear("pose_encoder", d / 2, 6, false)?,
            pre_norm: r.norm("pre_norm", d / 2, false)?,
            patch_encoder: Linear {
                weight: tied.clone(),
                bias: Some(r.take("patch_encoder.bias", &[d])?),
                out_features: d,
                in_features: d,
            },
            patch_decoder: Linear {
                weight: tied,
                bias: Some(r.take("patch_decoder.bias", &[d])?),
                out_features: d,
                in_features: d,
            },
            mid_norm: r.norm("mid_norm", d, false)?,
            post_norm: r.norm("post_norm", d, false)?,
            input_mask_actions: r.take("input_mask_actions", &[1, p, d / 2])?,
            input_mask_poses: r.take("input_mask_poses", &[1, p, d / 2])?,
            decoder_layers,
            pose_decoder: r.linear("pose_decoder", 6, d, false)?,
            action_decoder: r.linear("action_decoder", 2, d, false)?,
        };

        for (stripped, original) in &r.names {
            if r.used.contains(stripped) {
                report.used.push(original.clone());
            } else if is_ignored(stripped) {
                report.ignored.push(original.clone());
            } else {
                report.unknown.push(original.clone());
            }
        }
        // A table computed in place of an absent one is only safe when no tensor the engine
        // does not know could be that table under another name (one flipped header byte).
        if !r.has(POS) {
            let shape = [1, p + t, d];
            if let Some(name) = report
                .unknown
                .iter()
                .find(|n| file.shape(n) == Some(&shape[..]))
            {
                return Err(Error::MissingTensor {
                    name: format!(
                        "{POS} (tensor `{name}`, which the engine does not know, has its shape \
                         {shape:?}: renamed?)"
                    ),
                });
            }
        }
        Ok((weights, report))
    }

    /// Number of parameters the forward uses (the tied pair counted once).
    pub fn parameter_count(&self) -> usize {
        let lin = |l: &Linear| l.weight.len() + l.bias.as_ref().map_or(0, Vec::len);
        let norm = |n: &Norm| n.weight.len() + n.bias.as_ref().map_or(0, Vec::len);
        let attn = |a: &Attention| lin(&a.in_proj) + lin(&a.out_proj);
        let e = &self.encoder;
        let enc: usize = e.ctx_token.len()
            + lin(&e.img_encoder)
            + lin(&e.action_encoder)
            + lin(&e.pose_encoder)
            + norm(&e.pre_norm)
            + lin(&e.patch_encoder)
            + e.pos.len()
            + norm(&e.mid_norm)
            + norm(&e.post_norm)
            + lin(&e.patch_decoder)
            + e.layers
                .iter()
                .map(|l| {
                    attn(&l.self_attn)
                        + lin(&l.linear1)
                        + lin(&l.linear2)
                        + norm(&l.norm1)
                        + norm(&l.norm2)
                })
                .sum::<usize>();
        let dec: usize = self
            .decoder_layers
            .iter()
            .map(|l| {
                attn(&l.self_attn)
                    + attn(&l.cross_attn)
                    + lin(&l.linear1)
                    + lin(&l.linear2)
                    + norm(&l.norm1)
                    + norm(&l.norm2)
                    + norm(&l.norm3)
            })
            .sum();
        let d = self.config.d_model;
        enc + dec
            + lin(&self.action_encoder)
            + lin(&self.pose_encoder)
            + norm(&self.pre_norm)
            + lin(&self.patch_encoder)
            + d /* patch_decoder.bias; its weight is the tied one */
            + norm(&self.mid_norm)
            + norm(&self.post_norm)
            + self.input_mask_actions.len()
            + self.input_mask_poses.len()
            + lin(&self.pose_decoder)
            + lin(&self.action_decoder)
    }
}

/// The encoder's positional table.
const POS: &str = "encoder.pos.pe";

/// May the absent positional table be computed? Not when the metadata says it was learned.
fn missing_pos(meta: &ConfigMetadata) -> Result<()> {
    if meta.pos_encoding == Some(PosEncoding::Learned) {
        return Err(Error::MissingTensor {
            name: format!(
                "{POS} ({CONFIG_KEY} says the positional encoding was learned, so it cannot be \
                 computed)"
            ),
        });
    }
    Ok(())
}

/// Reads the tied top-level pair under whichever name(s) the file has.
fn read_tied(r: &mut Reader<'_>, d: usize, report: &mut LoadReport) -> Result<Vec<f32>> {
    let [a, b] = TIED_PAIR;
    match (r.has(a), r.has(b)) {
        (true, true) => {
            let wa = r.take(a, &[d, d])?;
            let wb = r.take(b, &[d, d])?;
            if let Some(index) = wa
                .iter()
                .zip(&wb)
                .position(|(x, y)| x.to_bits() != y.to_bits())
            {
                return Err(Error::TiedMismatch {
                    a: a.into(),
                    b: b.into(),
                    index,
                    va: wa[index],
                    vb: wb[index],
                });
            }
            Ok(wa)
        }
        (true, false) => {
            report.derived.push(format!("{b} (tied: taken from {a})"));
            r.take(a, &[d, d])
        }
        (false, true) => {
            report.derived.push(format!("{a} (tied: taken from {b})"));
            r.take(b, &[d, d])
        }
        (false, false) => Err(Error::MissingTensor {
            name: format!("{a} (or its tied twin {b})"),
        }),
    }
}

fn infer_config(
    r: &Reader<'_>,
    meta: &ConfigMetadata,
    opts: LoadOptions,
    report: &mut LoadReport,
) -> Result<ModelConfig> {
    let [one, p, d] = dims::<3>(r, "encoder.ctx_token", "[1, P, D]")?;
    if one != 1 {
        return Err(Error::config(
            "encoder.ctx_token",
            format!("expected shape [1, P, D], found [{one}, {p}, {d}]"),
        ));
    }
    let [_, s2] = dims::<2>(r, "encoder.img_encoder.weight", "[D/2, S²]")?;
    let s = (s2 as f64).sqrt().round() as usize;
    if s * s != s2 {
        return Err(Error::config(
            "patch_size",
            format!("encoder.img_encoder.weight takes {s2} inputs, not a square S×S patch"),
        ));
    }
    let encoder_layers = r.layer_count("encoder.transformer_encoder.layers", "encoder_layers")?;
    let decoder_layers = r.layer_count("transformer_decoder.layers", "decoder_layers")?;
    let dim_feedforward = dims::<2>(
        r,
        "encoder.transformer_encoder.layers.0.linear1.weight",
        "[F, D]",
    )?[0];
    let history_len = if r.has("encoder.pos.pe") {
        let [_, n, _] = dims::<3>(r, "encoder.pos.pe", "[1, P+T, D]")?;
        n.checked_sub(p).filter(|&t| t > 0).ok_or_else(|| {
            Error::config(
                "history_len",
                format!("encoder.pos.pe has {n} positions, not more than the {p} context tokens"),
            )
        })?
    } else {
        meta.history_len.ok_or_else(|| {
            Error::config(
                "history_len",
                format!("not given by the shapes (no encoder.pos.pe) nor by {CONFIG_KEY}"),
            )
        })?
    };
    let (nhead, source) = match (opts.heads, meta.nhead) {
        (Some(h), _) => (h, HeadsSource::Override),
        (None, Some(h)) => (h, HeadsSource::Metadata),
        (None, None) => (DEFAULT_HEADS, HeadsSource::Default),
    };
    report.heads_source = Some(source);
    let config = ModelConfig {
        d_model: d,
        nhead,
        dim_feedforward,
        encoder_layers,
        decoder_layers,
        history_len,
        pred_len: p,
        patch_size: s,
    };
    meta.check_against(&config)?;
    config.validate()?;
    Ok(config)
}

/// The sinusoidal table of SPEC §2 for `n` positions of width `d`, row-major `[n, d]`.
pub fn sinusoidal_pe(n: usize, d: usize) -> Vec<f32> {
    let mut pe = vec![0f32; n * d];
    for t in 0..n {
        for i in 0..d / 2 {
            let angle = t as f64 * (-((2 * i) as f64) * 10000f64.ln() / d as f64).exp();
            pe[t * d + 2 * i] = angle.sin() as f32;
            pe[t * d + 2 * i + 1] = angle.cos() as f32;
        }
    }
    pe
}
