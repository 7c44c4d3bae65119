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
    /// Parses the metadata JSON.
    pub fn parse(json: &str) -> Result<Self> {
        serde_json::from_str(json)
            .map_err(|e| Error::config(CONFIG_KEY, format!("not a valid JSON object: {e}")))
    }

    /// Checks that every field present agrees with the configuration derived from shapes.
    pub fn check_against(&self, cfg: &ModelConfig) -> Result<()> {
        let pairs = [
            ("d_model", self.d_model, cfg.d_model),
            ("dim_feedforward", self.dim_feedforward, cfg.dim_feedforward),
            ("encoder_layers", self.encoder_layers, cfg.encoder_layers),
            ("decoder_layers", self.decoder_layers, cfg.decoder_layers),
            ("history_len", self.history_len, cfg.history_len),
            ("pred_len", self.pred_len, cfg.pred_len),
            ("patch_size", self.patch_size, cfg.patch_size),
        ];
        for (field, meta, shape) in pairs {
            if let Some(m) = meta
                && m != shape
            {
                return Err(Error::config(
                    field,
                    format!("{CONFIG_KEY} says {m} but the tensor shapes give {shape}"),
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

impl Stats {
    /// Parses the metadata JSON.
    pub fn parse(json: &str) -> Result<Self> {
        serde_json::from_str(json)
            .map_err(|e| Error::config(STATS_KEY, format!("not a valid JSON object: {e}")))
    }
}
