//! Seeded random checkpoints and inputs, for benchmarks and tests at any size. The numbers are
//! not a trained model: a checkpoint made here predicts nothing meaningful.

use std::collections::HashMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::model::config::{CONFIG_KEY, ConfigMetadata, ModelConfig, PosEncoding};
use crate::model::io::InputSet;
use crate::model::tensors::{self, Tensor, TensorFile};
use crate::model::weights::{LoadOptions, TIED_PAIR, Weights, sinusoidal_pe};

/// A checkpoint's tensors under the reference `state_dict` names (inference tensors only; both
/// names of the tied pair, equal), plus its `__metadata__`.
pub struct Checkpoint {
    /// Named tensors.
    pub tensors: Vec<(String, Tensor)>,
    /// Metadata (`vertiformer.config` and a note that the weights are random).
    pub metadata: HashMap<String, String>,
}

struct Gen {
    rng: ChaCha8Rng,
    out: Vec<(String, Tensor)>,
}

impl Gen {
    fn uniform(&mut self, name: String, shape: Vec<usize>, bound: f32) {
        let n = shape.iter().product();
        let data = (0..n)
            .map(|_| self.rng.random_range(-bound..=bound))
            .collect();
        self.out.push((name, Tensor::new(shape, data)));
    }

    fn normal(&mut self, name: String, shape: Vec<usize>, std: f32) {
        let n = shape.iter().product();
        let data = (0..n)
            .map(|_| std * Distribution::<f32>::sample(&StandardNormal, &mut self.rng))
            .collect::<Vec<f32>>();
        self.out.push((name, Tensor::new(shape, data)));
    }

    fn constant(&mut self, name: String, shape: Vec<usize>, v: f32) {
        let n = shape.iter().product();
        self.out.push((name, Tensor::new(shape, vec![v; n])));
    }

    /// PyTorch's default `Linear` init: U(±1/√in) for weight and bias.
    fn linear(&mut self, prefix: &str, out: usize, inp: usize, bias: bool) {
        let b = 1.0 / (inp as f32).sqrt();
        self.uniform(format!("{prefix}.weight"), vec![out, inp], b);
        if bias {
            self.uniform(format!("{prefix}.bias"), vec![out], b);
        }
    }

    /// Norm scales near 1 (and small shifts for LayerNorm), so a wrong norm shows in a test.
    fn norm(&mut self, prefix: &str, d: usize, bias: bool) {
        let n = d;
        let w = (0..n)
            .map(|_| 1.0 + self.rng.random_range(-0.2..=0.2))
            .collect();
        self.out
            .push((format!("{prefix}.weight"), Tensor::new(vec![d], w)));
        if bias {
            self.uniform(format!("{prefix}.bias"), vec![d], 0.1);
        }
    }

    fn attention(&mut self, prefix: &str, d: usize) {
        let b = (6.0 / (4.0 * d as f32)).sqrt();
        self.uniform(format!("{prefix}.in_proj_weight"), vec![3 * d, d], b);
        self.uniform(format!("{prefix}.in_proj_bias"), vec![3 * d], 0.1);
        self.linear(&format!("{prefix}.out_proj"), d, d, true);
    }

    fn ff_and_norms(&mut self, prefix: &str, d: usize, f: usize, norms: usize) {
        self.linear(&format!("{prefix}.linear1"), f, d, true);
        self.linear(&format!("{prefix}.linear2"), d, f, true);
        for i in 1..=norms {
            self.norm(&format!("{prefix}.norm{i}"), d, true);
        }
    }
}

/// A randomly initialised checkpoint of `cfg` from `seed`.
pub fn checkpoint(cfg: &ModelConfig, seed: u64) -> Checkpoint {
    let (d, f, p, t) = (
        cfg.d_model,
        cfg.dim_feedforward,
        cfg.pred_len,
        cfg.history_len,
    );
    let mut g = Gen {
        rng: ChaCha8Rng::seed_from_u64(seed),
        out: Vec::new(),
    };
    g.normal("encoder.ctx_token".into(), vec![1, p, d], 1.0);
    g.linear("encoder.img_encoder", d / 2, cfg.patch_len(), true);
    g.linear("encoder.action_encoder", d / 4, 2, false);
    g.linear("encoder.pose_encoder", d / 4, 6, false);
    g.norm("encoder.pre_norm", d, false);
    g.linear("encoder.patch_encoder", d, d, true);
    g.out.push((
        "encoder.pos.pe".into(),
        Tensor::new(vec![1, p + t, d], sinusoidal_pe(p + t, d)),
    ));
    g.norm("encoder.mid_norm", d, false);
    for i in 0..cfg.encoder_layers {
        let pre = format!("encoder.transformer_encoder.layers.{i}");
        g.attention(&format!("{pre}.self_attn"), d);
        g.ff_and_norms(&pre, d, f, 2);
    }
    g.norm("encoder.post_norm", d, false);
    g.linear("encoder.patch_decoder", d, d, true);

    g.linear("action_encoder", d / 2, 2, false);
    g.linear("pose_encoder", d / 2, 6, false);
    g.norm("pre_norm", d / 2, false);
    g.linear("patch_encoder", d, d, true);
    g.uniform(
        "patch_decoder.bias".into(),
        vec![d],
        1.0 / (d as f32).sqrt(),
    );
    g.norm("mid_norm", d, false);
    g.norm("post_norm", d, false);
    g.normal("input_mask_actions".into(), vec![1, p, d / 2], 1.0);
    g.normal("input_mask_poses".into(), vec![1, p, d / 2], 1.0);
    for i in 0..cfg.decoder_layers {
        let pre = format!("transformer_decoder.layers.{i}");
        g.attention(&format!("{pre}.self_attn"), d);
        g.attention(&format!("{pre}.multihead_attn"), d);
        g.ff_and_norms(&pre, d, f, 3);
    }
    g.linear("pose_decoder", 6, d, false);
    g.linear("action_decoder", 2, d, false);
    g.constant("mask".into(), vec![1, p, p], 0.0);

    let mut tensors = g.out;
    let tied = tensors
        .iter()
        .find(|(n, _)| n == TIED_PAIR[0])
        .map(|(_, t)| t.clone())
        .expect("patch_encoder.weight generated above");
    tensors.push((TIED_PAIR[1].to_string(), tied));
    let metadata = HashMap::from([
        (
            CONFIG_KEY.to_string(),
            serde_json::to_string(&ConfigMetadata {
                pos_encoding: Some(PosEncoding::Sinusoidal),
                ..ConfigMetadata::of(cfg)
            })
            .expect("config serialises"),
        ),
        (
            "vertiformer.note".to_string(),
            format!(
                "randomly initialised (seed {seed}) by `vertiformer init`: not a trained model"
            ),
        ),
    ]);
    Checkpoint { tensors, metadata }
}

/// The weights of [`checkpoint`]`(cfg, seed)`, read back through the checkpoint loader exactly
/// as `vertiformer init` followed by `Weights::load` would give them.
pub fn weights(cfg: &ModelConfig, seed: u64) -> crate::Result<Weights> {
    let ck = checkpoint(cfg, seed);
    let bytes = tensors::to_bytes(&ck.tensors, Some(ck.metadata))?;
    let file = TensorFile::from_bytes(bytes, format!("random checkpoint (seed {seed})"))?;
    Weights::from_file(&file, LoadOptions::default()).map(|(w, _)| w)
}

/// Random model inputs for `batch` candidates: N(0, 1) actions, poses and futures, patches in
/// `[-1, 1]` as SPEC §6 normalises them.
pub fn inputs(cfg: &ModelConfig, batch: usize, seed: u64) -> InputSet {
    let (t, p, s) = (cfg.history_len, cfg.pred_len, cfg.patch_size);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut normal = |shape: Vec<usize>| {
        let n = shape.iter().product();
        let data = (0..n)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect::<Vec<f32>>();
        Tensor::new(shape, data)
    };
    let actions = normal(vec![batch, t, 2]);
    let poses = normal(vec![batch, t, 6]);
    let future_actions = normal(vec![batch, p, 2]);
    let future_poses = normal(vec![batch, p, 6]);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    let n = batch * t * s * s;
    let patches = Tensor::new(
        vec![batch, t, s, s],
        (0..n).map(|_| rng.random_range(-1.0..=1.0)).collect(),
    );
    InputSet {
        patches,
        actions,
        poses,
        future_actions: Some(future_actions),
        future_poses: Some(future_poses),
    }
}
