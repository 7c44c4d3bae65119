//! Model configuration: the sizes of SPEC §1, presets, and the `vertiformer.config` /
//! `vertiformer.stats` metadata that travels with a checkpoint.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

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

    /// Multiply-adds of one forward for one candidate: `(encoder, decoder)`, counting the GEMMs
    /// and attention products the CPU path performs (the last encoder layer only for the `P`
    /// context tokens; the context tokens' embedding is shared by all candidates and not counted).
    pub fn macs_per_candidate(&self) -> (u64, u64) {
        let (d, f, p, t) = (
            self.d_model as u64,
            self.dim_feedforward as u64,
            self.pred_len as u64,
            self.history_len as u64,
        );
        let n = p + t;
        let s2 = self.patch_len() as u64;
        let layer_full = |tok: u64| tok * (3 * d * d + d * d + 2 * d * f) + 2 * tok * n * d;
        let embed = t * (s2 * d / 2 + 2 * d / 4 + 6 * d / 4) + t * d * d;
        let le = self.encoder_layers as u64;
        let mut enc = embed + (le.saturating_sub(1)) * layer_full(n);
        if le > 0 {
            // last layer: K, V over all tokens; Q, out_proj, FF and attention for P tokens only.
            enc += n * 2 * d * d + p * (d * d + d * d + 2 * d * f) + 2 * p * n * d;
        }
        enc += p * d * d; // patch_decoder on the context tokens
        let dec_layer = p * (3 * d * d + d * d)
            + p * (d * d + d * d)
            + p * 2 * d * d
            + p * 2 * d * f
            + 4 * p * p * d;
        let dec = p * d * d /* memory patch_encoder */
            + p * (2 * d / 2 + 6 * d / 2) /* futures */
            + p * d * d /* query patch_encoder */
            + self.decoder_layers as u64 * dec_layer
            + p * d * d /* patch_decoder */
            + p * d * 8; /* heads */
        (enc, dec)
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
