//! Model configuration: the sizes of SPEC §1, presets, and the `vertiformer.config` /
//! `vertiformer.stats` metadata that travels with a checkpoint.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::named::Named;

/// Metadata key holding the configuration JSON.
pub const CONFIG_KEY: &str = "vertiformer.config";
/// Metadata key holding the normalisation statistics JSON.
pub const STATS_KEY: &str = "vertiformer.stats";
/// Head count used when neither the metadata nor the caller names one (the paper's value).
pub const DEFAULT_HEADS: usize = 8;

/// Sizes of one VertiFormer model (SPEC §1). Read from a checkpoint, never hard-coded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Model width `D`.
    pub d_model: usize,
    /// Attention heads `H` (head dim `D/H`).
    pub nhead: usize,
    /// Feed-forward width `F`.
    pub dim_feedforward: usize,
    /// Encoder layers `Le`.
    pub encoder_layers: usize,
    /// Decoder layers `Ld`.
    pub decoder_layers: usize,
    /// History length `T`.
    pub history_len: usize,
    /// Prediction length `P` (= number of context tokens).
    pub pred_len: usize,
    /// Terrain patch side `S`.
    pub patch_size: usize,
}

/// Named configurations for `vertiformer init`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// The paper's model: D = 512, 8 heads, F = 512, 6 + 4 layers, T = 6, P = 3, S = 16.
    Paper,
    /// The fixtures' model: D = 64, 4 heads, F = 128, 2 + 2 layers, T = 6, P = 3, S = 16.
    Small,
}

impl Named for Preset {
    const WHAT: &'static str = "preset";
    const ALL: &'static [Preset] = &[Preset::Paper, Preset::Small];
    fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Small => "small",
        }
    }
}

crate::named!(Preset);

impl Preset {
    /// The configuration of this preset.
    pub fn config(self) -> ModelConfig {
        match self {
            Preset::Paper => ModelConfig {
                d_model: 512,
                nhead: 8,
                dim_feedforward: 512,
                encoder_layers: 6,
                decoder_layers: 4,
                history_len: 6,
                pred_len: 3,
                patch_size: 16,
            },
            Preset::Small => ModelConfig {
                d_model: 64,
                nhead: 4,
                dim_feedforward: 128,
                encoder_layers: 2,
                decoder_layers: 2,
                history_len: 6,
                pred_len: 3,
                patch_size: 16,
            },
        }
    }
}

impl ModelConfig {
    /// Head width `D/H`.
    pub fn head_dim(&self) -> usize {
        self.d_model / self.nhead
    }

    /// Encoder sequence length `P + T`.
    pub fn enc_tokens(&self) -> usize {
        self.pred_len + self.history_len
    }

    /// Flattened patch size `S²`.
    pub fn patch_len(&self) -> usize {
        self.patch_size * self.patch_size
    }

    /// Checks the internal consistency that the forward relies on.
    pub fn validate(&self) -> Result<()> {
        let d = self.d_model;
        if d == 0 || !d.is_multiple_of(4) {
            return Err(Error::config(
                "d_model",
                format!("{d} must be a positive multiple of 4"),
            ));
        }
        if self.nhead == 0 || !d.is_multiple_of(self.nhead) {
            return Err(Error::config(
                "nhead",
                format!("{} heads do not divide d_model = {d}", self.nhead),
            ));
        }
        for (field, v) in [
            ("dim_feedforward", self.dim_feedforward),
            ("history_len", self.history_len),
            ("pred_len", self.pred_len),
            ("patch_size", self.patch_size),
        ] {
            if v == 0 {
                return Err(Error::config(field, "must be positive"));
            }
        }
        Ok(())
    }

    /// Multiply-adds per candidate of what the CPU path computes (GEMMs and attention
    /// products; norms and activations are not counted). FKD futures.
    pub fn macs_per_candidate(&self) -> MacCount {
        let (d, f, p, t) = (
            self.d_model as u64,
            self.dim_feedforward as u64,
            self.pred_len as u64,
            self.history_len as u64,
        );
        let n = p + t;
        let s2 = self.patch_len() as u64;
        let (le, ld) = (self.encoder_layers as u64, self.decoder_layers as u64);
        // History tokens only: the context tokens' embedding is the same for every candidate.
        let embed = t * (s2 * d / 2 + 2 * d / 4 + 6 * d / 4 + d * d);
        let full_layer = n * (4 * d * d + 2 * d * f) + 2 * n * n * d;
        // Last layer: keys and values over all tokens, the rest for the P context tokens.
        let last_layer = n * 2 * d * d + p * (2 * d * d + 2 * d * f) + 2 * p * n * d;
        let layers = if le == 0 {
            0
        } else {
            (le - 1) * full_layer + last_layer
        };
        // patch_decoder, the memory's patch_encoder, and the cross-attention K/V per layer.
        let context = 2 * p * d * d + ld * p * 2 * d * d;
        let encode = embed + layers + context;
        let causal_pairs = p * (p + 1) / 2;
        let later = p.saturating_sub(1);
        let common = p * 2 * d / 2 /* future actions */ + p * d * d /* query patch_encoder */
            + p * d * d /* patch_decoder */ + p * 8 * d /* heads */;
        let layer = |cross_out_rows: u64| {
            p * 2 * d * d + later * d * d + p * d * d + 2 * causal_pairs * d /* self-attention */
                + later * d * d + cross_out_rows * d * d + 2 * causal_pairs * d /* cross */
                + p * 2 * d * f /* feed-forward */
        };
        MacCount {
            encode,
            decode: common + ld * layer(p),
            decode_shared: common + ld * layer(later),
        }
    }
}

/// Multiply-adds per candidate of each part of the forward ([`ModelConfig::macs_per_candidate`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MacCount {
    /// Encoder, including the context's memory and cross-attention keys and values.
    pub encode: u64,
    /// Decoder against a per-candidate context.
    pub decode: u64,
    /// Decoder against one context shared by all candidates (token 0's cross-attention output
    /// is then the same for every candidate).
    pub decode_shared: u64,
}

impl MacCount {
    /// GFLOP (2 per multiply-add) of a full forward (encode + decode) for `batch` candidates.
    pub fn forward_gflop(&self, batch: usize) -> f64 {
        2.0 * (self.encode + self.decode) as f64 * batch as f64 / 1e9
    }

    /// GFLOP of a decode for `batch` candidates against a shared context.
    pub fn shared_decode_gflop(&self, batch: usize) -> f64 {
        2.0 * self.decode_shared as f64 * batch as f64 / 1e9
    }
}

/// The `vertiformer.config` metadata object: any subset of the configuration fields.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ConfigMetadata {
    /// `D`.
    pub d_model: Option<usize>,
    /// `H`.
    pub nhead: Option<usize>,
    /// `F`.
    pub dim_feedforward: Option<usize>,
    /// `Le`.
    pub encoder_layers: Option<usize>,
    /// `Ld`.
    pub decoder_layers: Option<usize>,
    /// `T`.
    pub history_len: Option<usize>,
    /// `P`.
    pub pred_len: Option<usize>,
    /// `S`.
    pub patch_size: Option<usize>,
    /// How `encoder.pos.pe` was made; with `learned`, a checkpoint without it is an error.
    pub pos_encoding: Option<PosEncoding>,
}

/// The encoder's positional encoding (metadata field `pos_encoding`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PosEncoding {
    /// The fixed table of SPEC §2 (a buffer; it can be recomputed).
    Sinusoidal,
    /// A trained parameter (it cannot).
    Learned,
}

impl ConfigMetadata {
    /// The fields `vertiformer.config` may hold.
    pub const FIELDS: &'static [&'static str] = &[
        "d_model",
        "nhead",
        "dim_feedforward",
        "encoder_layers",
        "decoder_layers",
        "history_len",
        "pred_len",
        "patch_size",
        "pos_encoding",
    ];

    /// Parses the metadata JSON strictly: a field not in [`Self::FIELDS`] is an error naming
    /// it and the closest known field (a misspelt `nheads` must not silently run 8 heads).
    pub fn parse(json: &str) -> Result<Self> {
        strict(CONFIG_KEY, json, Self::FIELDS)
    }

    /// Checks that every field present agrees with the configuration derived from shapes.
    pub fn check_against(&self, cfg: &ModelConfig) -> Result<()> {
        // Each field, the metadata's value, the shapes' value and the tensor that gives it.
        let pairs = [
            (
                "d_model",
                self.d_model,
                cfg.d_model,
                "encoder.ctx_token [1, P, D]",
            ),
            (
                "dim_feedforward",
                self.dim_feedforward,
                cfg.dim_feedforward,
                "encoder.transformer_encoder.layers.0.linear1.weight [F, D]",
            ),
            (
                "encoder_layers",
                self.encoder_layers,
                cfg.encoder_layers,
                "the encoder.transformer_encoder.layers.N tensors",
            ),
            (
                "decoder_layers",
                self.decoder_layers,
                cfg.decoder_layers,
                "the transformer_decoder.layers.N tensors",
            ),
            (
                "history_len",
                self.history_len,
                cfg.history_len,
                "encoder.pos.pe [1, P+T, D]",
            ),
            (
                "pred_len",
                self.pred_len,
                cfg.pred_len,
                "encoder.ctx_token [1, P, D]",
            ),
            (
                "patch_size",
                self.patch_size,
                cfg.patch_size,
                "encoder.img_encoder.weight [D/2, S²]",
            ),
        ];
        for (field, meta, shape, tensor) in pairs {
            if let Some(m) = meta
                && m != shape
            {
                return Err(Error::config(
                    field,
                    format!("{CONFIG_KEY} says {m} but {tensor} gives {shape}"),
                ));
            }
        }
        Ok(())
    }

    /// The full metadata object of a configuration.
    pub fn of(cfg: &ModelConfig) -> Self {
        ConfigMetadata {
            d_model: Some(cfg.d_model),
            nhead: Some(cfg.nhead),
            dim_feedforward: Some(cfg.dim_feedforward),
            encoder_layers: Some(cfg.encoder_layers),
            decoder_layers: Some(cfg.decoder_layers),
            history_len: Some(cfg.history_len),
            pred_len: Some(cfg.pred_len),
            patch_size: Some(cfg.patch_size),
            pos_encoding: None,
        }
    }
}

/// Normalisation statistics of the training data (SPEC §6), metadata key `vertiformer.stats`.
/// Every field is optional; absent ones mean the identity.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Per-component scale of pose deltas `(dx, dy, dz, droll, dpitch, dyaw)`.
    pub pose_diff_max: Option<[f32; 6]>,
    /// Mean of the actions.
    pub action_mean: Option<[f32; 2]>,
    /// Standard deviation of the actions.
    pub action_std: Option<[f32; 2]>,
    /// Mean of the patches.
    pub patch_mean: Option<f32>,
    /// Standard deviation of the patches.
    pub patch_std: Option<f32>,
}

/// The largest magnitude a statistic may have, and the smallest a scale may have: normalised
/// values `(x - mean) / scale` of robot-sized data stay far inside f32's range (and a delta
/// scaled back up stays finite) only between these.
pub const STATS_LIMIT: f32 = 1e6;
const MIN_SCALE: f32 = 1.0 / STATS_LIMIT;

impl Stats {
    /// The fields `vertiformer.stats` may hold.
    pub const FIELDS: &'static [&'static str] = &[
        "pose_diff_max",
        "action_mean",
        "action_std",
        "patch_mean",
        "patch_std",
    ];

    /// Parses the metadata JSON strictly (an unknown field is an error naming it and the
    /// closest known one) and checks the values ([`Stats::validate`]).
    pub fn parse(json: &str) -> Result<Self> {
        let stats: Stats = strict(STATS_KEY, json, Self::FIELDS)?;
        stats.validate()?;
        Ok(stats)
    }

    /// Every statistic finite; the scales (`pose_diff_max`, `action_std`, `patch_std`, which
    /// divide) in `[1e-6, 1e6]`, the means within ±1e6 ([`STATS_LIMIT`]). Errors name the
    /// field and component.
    pub fn validate(&self) -> Result<()> {
        let scales = [
            ("pose_diff_max", self.pose_diff_max.as_ref().map(|v| &v[..])),
            ("action_std", self.action_std.as_ref().map(|v| &v[..])),
            (
                "patch_std",
                self.patch_std.as_ref().map(std::slice::from_ref),
            ),
        ];
        let means = [
            ("action_mean", self.action_mean.as_ref().map(|v| &v[..])),
            (
                "patch_mean",
                self.patch_mean.as_ref().map(std::slice::from_ref),
            ),
        ];
        let bad = |name: &str, i: usize, v: f32, want: &str| {
            Error::config(
                format!("{STATS_KEY}.{name}[{i}]"),
                format!("{v} is not {want}"),
            )
        };
        for (name, values) in scales {
            for (i, &v) in values.unwrap_or_default().iter().enumerate() {
                if !(MIN_SCALE..=STATS_LIMIT).contains(&v) {
                    return Err(bad(name, i, v, "a scale in [1e-6, 1e6]"));
                }
            }
        }
        for (name, values) in means {
            for (i, &v) in values.unwrap_or_default().iter().enumerate() {
                if !(-STATS_LIMIT..=STATS_LIMIT).contains(&v) {
                    return Err(bad(name, i, v, "a finite mean within ±1e6"));
                }
            }
        }
        Ok(())
    }
}

/// The `vertiformer.*` metadata keys a checkpoint may carry: the configuration, the
/// statistics, the patch geometry, how it was trained, and a note.
pub const CHECKPOINT_KEYS: &[&str] = &[
    CONFIG_KEY,
    STATS_KEY,
    crate::model::patch::PATCH_KEY,
    crate::model::sampling::SAMPLING_KEY,
    "vertiformer.training",
    "vertiformer.note",
];

/// Errors on a metadata key in our namespace (`vertiformer.`) that a checkpoint does not carry
/// ([`CHECKPOINT_KEYS`]), naming it and the closest known key: a misspelt
/// `vertiformer.confg` must not load as a checkpoint without a configuration. Keys of other
/// namespaces are the writer's own and pass.
pub fn check_namespace<'a>(keys: impl IntoIterator<Item = &'a str>) -> Result<()> {
    match keys
        .into_iter()
        .find(|k| k.starts_with("vertiformer.") && !CHECKPOINT_KEYS.contains(k))
    {
        Some(k) => Err(Error::config(
            k,
            format!(
                "unknown metadata key of a checkpoint (did you mean `{}`? the keys are {})",
                closest(k, CHECKPOINT_KEYS),
                CHECKPOINT_KEYS.join(", ")
            ),
        )),
        None => Ok(()),
    }
}

/// Parses the metadata object `key` into `T`, refusing a field not in `fields` with an error
/// naming it and the closest of `fields`.
pub(crate) fn strict<T: serde::de::DeserializeOwned>(
    key: &str,
    json: &str,
    fields: &[&str],
) -> Result<T> {
    let value: serde_json::Value = serde_json::from_str(json)
        .map_err(|e| Error::config(key, format!("not valid JSON: {e}")))?;
    let serde_json::Value::Object(map) = &value else {
        return Err(Error::config(key, "not a JSON object"));
    };
    if let Some(unknown) = map.keys().find(|k| !fields.contains(&k.as_str())) {
        return Err(Error::config(
            format!("{key}.{unknown}"),
            format!(
                "unknown field (did you mean `{}`? the fields are {})",
                closest(unknown, fields),
                fields.join(", ")
            ),
        ));
    }
    serde_json::from_value(value).map_err(|e| Error::config(key, format!("{e}")))
}

/// The entry of `known` fewest single-character edits away from `name` (the first of a tie).
fn closest<'a>(name: &str, known: &[&'a str]) -> &'a str {
    let distance = |a: &str, b: &str| {
        let b: Vec<char> = b.chars().collect();
        let mut row: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut diagonal = row[0];
            row[0] = i + 1;
            for (j, &cb) in b.iter().enumerate() {
                let next = (diagonal + usize::from(ca != cb))
                    .min(row[j] + 1)
                    .min(row[j + 1] + 1);
                diagonal = row[j + 1];
                row[j + 1] = next;
            }
        }
        row[b.len()]
    };
    known
        .iter()
        .copied()
        .min_by_key(|k| distance(name, k))
        .unwrap_or_default()
}
