"""VertiFormer in PyTorch under the reference `state_dict` names (docs/SPEC.md §1–5).

Our own definition of the reference architecture, for training (`weights/train.py`) and for the
trainer–engine parity fixture. `check_reference()` loads the official goldens' checkpoint into it
and reproduces the official outputs, so this definition and the reference agree; the Rust engine
is then checked against what this module exports (tests/trainer_parity.rs).

Names: every tensor the Rust loader reads (SPEC §5) is a parameter or buffer here under the same
name; training-only heads of the reference (`encoder.img_decoder.*`, ...) are not built.
"""

import json
import math

import torch
from torch import nn

CONFIG_KEY = "vertiformer.config"
STATS_KEY = "vertiformer.stats"


def sinusoidal(n: int, d: int) -> torch.Tensor:
    """The table of SPEC §2 for `n` positions of width `d`, `[1, n, d]`."""
    pos = torch.arange(n, dtype=torch.float64)[:, None]
    rate = torch.exp(-torch.arange(0, d, 2, dtype=torch.float64) * math.log(10000.0) / d)
    pe = torch.zeros(n, d, dtype=torch.float64)
    pe[:, 0::2] = torch.sin(pos * rate)
    pe[:, 1::2] = torch.cos(pos * rate)
    return pe[None].float()


class PositionalEncoding(nn.Module):
    """`pe [1, n, D]`: a buffer (sinusoidal) or a parameter (learned), with dropout after it."""

    def __init__(self, n: int, d: int, learned: bool, dropout: float):
        super().__init__()
        table = sinusoidal(n, d)
        if learned:
            self.pe = nn.Parameter(table)
        else:
            self.register_buffer("pe", table)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout(x + self.pe[:, : x.shape[1]])


class VertiEncoder(nn.Module):
    """`encoder.*`: a history of `T` (patch, action, pose delta) steps into `P` context tokens."""

    def __init__(self, cfg: dict, dropout: float, pos_dropout: float):
        super().__init__()
        d, p, t, s = cfg["d_model"], cfg["pred_len"], cfg["history_len"], cfg["patch_size"]
        self.ctx_token = nn.Parameter(torch.randn(1, p, d) * 0.02)
        self.img_encoder = nn.Linear(s * s, d // 2)
        self.action_encoder = nn.Linear(2, d // 4, bias=False)
        self.pose_encoder = nn.Linear(6, d // 4, bias=False)
        self.pre_norm = nn.RMSNorm(d)
        self.patch_encoder = nn.Linear(d, d)
        self.pos = PositionalEncoding(p + t, d, cfg.get("pos_encoding") == "learned", pos_dropout)
        self.mid_norm = nn.RMSNorm(d)
        layer = nn.TransformerEncoderLayer(
            d, cfg["nhead"], cfg["dim_feedforward"], dropout, activation="gelu",
            batch_first=True, norm_first=True,
        )
        self.transformer_encoder = nn.TransformerEncoder(
            layer, cfg["encoder_layers"], enable_nested_tensor=False
        )
        self.post_norm = nn.RMSNorm(d)
        self.patch_decoder = nn.Linear(d, d)
        self.p = p

    def forward(self, patches, actions, poses):
        b, t = patches.shape[:2]
        tok = torch.cat(
            [
                self.img_encoder(patches.reshape(b, t, -1)),
                self.action_encoder(actions),
                self.pose_encoder(poses),
            ],
            dim=-1,
        )
        x = torch.cat([self.ctx_token.expand(b, -1, -1), tok], dim=1)
        x = self.patch_encoder(self.pre_norm(x))
        x = self.mid_norm(self.pos(x))
        x = self.transformer_encoder(x)
        x = self.patch_decoder(self.post_norm(x))
        return x[:, : self.p]


class VertiFormer(nn.Module):
    """The multi-task model of SPEC §4: FKD, IKD and BC with learnable mask tokens."""

    def __init__(self, cfg: dict, dropout: float = 0.0, pos_dropout: float = 0.0,
                 query_scale: float = 1.0):
        super().__init__()
        d, p = cfg["d_model"], cfg["pred_len"]
        self.cfg = dict(cfg)
        # Training-only reparametrisation (see `fold_query_scale`): the decoder's query halves
        # see their inputs times this. 1.0 is the reference forward.
        self.query_scale = query_scale
        self.encoder = VertiEncoder(cfg, dropout, pos_dropout)
        self.action_encoder = nn.Linear(2, d // 2, bias=False)
        self.pose_encoder = nn.Linear(6, d // 2, bias=False)
        self.pre_norm = nn.RMSNorm(d // 2)
        self.patch_encoder = nn.Linear(d, d)
        self.patch_decoder = nn.Linear(d, d)
        self.patch_decoder.weight = self.patch_encoder.weight  # tied (SPEC §4)
        self.mid_norm = nn.RMSNorm(d)
        self.post_norm = nn.RMSNorm(d)
        self.input_mask_actions = nn.Parameter(torch.randn(1, p, d // 2) * 0.02)
        self.input_mask_poses = nn.Parameter(torch.randn(1, p, d // 2) * 0.02)
        layer = nn.TransformerDecoderLayer(
            d, cfg["nhead"], cfg["dim_feedforward"], dropout, activation="gelu",
            batch_first=True, norm_first=True,
        )
        self.transformer_decoder = nn.TransformerDecoder(layer, cfg["decoder_layers"])
        self.pose_decoder = nn.Linear(d, 6, bias=False)
        self.action_decoder = nn.Linear(d, 2, bias=False)
        causal = torch.triu(torch.full((p, p), float("-inf")), diagonal=1)
        self.register_buffer("causal", causal, persistent=False)

    def forward(self, patches, actions, poses, future_actions=None, future_poses=None):
        """Model units in and out (SPEC §6); a missing future takes its mask token."""
        b = patches.shape[0]
        memory = self.patch_encoder(self.encoder(patches, actions, poses))
        if future_actions is None:
            qa = self.input_mask_actions.expand(b, -1, -1)
        else:
            qa = self.action_query(future_actions)
        if future_poses is None:
            qp = self.input_mask_poses.expand(b, -1, -1)
        else:
            qp = self.pose_query(future_poses)
        return self.decode(memory, qa, qp)

    def action_query(self, future_actions):
        """The actions half of the queries when the future actions are given (SPEC §4 step 2)."""
        return self.pre_norm(self.action_encoder(future_actions * self.query_scale))

    def pose_query(self, future_poses):
        """The poses half of the queries when the future poses are given."""
        return self.pre_norm(self.pose_encoder(future_poses * self.query_scale))

    def decode(self, memory, qa, qp):
        """SPEC §4 steps 3–6: the two query halves and the memory into predicted poses, actions."""
        q = self.patch_encoder(torch.cat([qa, qp], dim=-1))
        mask = self.causal.to(q.dtype)
        z = self.transformer_decoder(q, memory, tgt_mask=mask, memory_mask=mask)
        z = self.post_norm(self.patch_decoder(self.mid_norm(z)))
        return self.pose_decoder(z), self.action_decoder(z)


def state_for_export(model: VertiFormer) -> dict:
    """The `state_dict` as the Rust loader reads it: both names of the tied pair (cloned, so
    safetensors accepts them), contiguous f32 tensors."""
    sd = {k: v.detach().float().contiguous().clone() for k, v in model.state_dict().items()}
    sd["patch_decoder.weight"] = sd["patch_encoder.weight"].clone()
    return sd


# The decoder's queries are `pre_norm(action_encoder(a))` and `pre_norm(pose_encoder(p))`: a
# bias-free Linear then an RMSNorm, so in the reference's working range (|Wa|² ≫ eps) they keep only
# the direction of `a` and lose its size: `a` and `2a`, a fast and a slow candidate on one heading
# ratio, give one query. RMSNorm's eps (float32 machine epsilon, SPEC §2) makes the map
# `u / sqrt(mean(u²) + eps)` keep the size where `mean(u²)` is of order eps. Training with
# `query_scale = sqrt(eps)` puts the queries there (`u / sqrt(mean(u²) + 1)` in training units);
# exporting folds the scale into the statistics and weights, so the file is a reference model in
# units `c` times smaller.
QUERY_SCALE = math.sqrt(torch.finfo(torch.float32).eps)


def fold_query_scale(model: VertiFormer, stats: dict) -> tuple[dict, dict]:
    """The exported `state_dict` and `vertiformer.stats` of a model trained with `query_scale`
    `c`: a reference model (scale 1) whose action and pose units are `c` times the training
    units. Inputs `c·x` reach the encoder's action and pose Linears, so those divide by `c`; the
    queries' Linears take `c·x` as trained; the outputs come out `c` times smaller, so the two
    decoders multiply by `c`; and the statistics that map physical to model units divide by `c`."""
    c = model.query_scale
    sd = state_for_export(model)
    for k in ("encoder.action_encoder.weight", "encoder.pose_encoder.weight"):
        sd[k] = (sd[k].double() / c).float()
    for k in ("pose_decoder.weight", "action_decoder.weight"):
        sd[k] = (sd[k].double() * c).float()
    out = dict(stats)
    out["pose_diff_max"] = [float(v) / c for v in stats["pose_diff_max"]]
    out["action_std"] = [float(v) / c for v in stats["action_std"]]
    return sd, out


def metadata(model: VertiFormer, stats: dict | None) -> dict:
    """`vertiformer.config` (with `pos_encoding`) and, when given, `vertiformer.stats`."""
    cfg = {k: model.cfg[k] for k in (
        "d_model", "nhead", "dim_feedforward", "encoder_layers", "decoder_layers",
        "history_len", "pred_len", "patch_size")}
    cfg["pos_encoding"] = model.cfg.get("pos_encoding", "sinusoidal")
    meta = {CONFIG_KEY: json.dumps(cfg)}
    if stats is not None:
        meta[STATS_KEY] = json.dumps(stats)
    return meta


def load_reference(path: str) -> VertiFormer:
    """A model from a checkpoint the Rust loader reads (reference names, `vertiformer.config`)."""
    from safetensors import safe_open

    with safe_open(path, "pt") as f:
        cfg = json.loads(f.metadata()[CONFIG_KEY])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    model = VertiFormer(cfg)
    own = model.state_dict()
    missing = [k for k in own if k not in tensors]
    if missing:
        raise SystemExit(f"{path}: missing tensors {missing}")
    model.load_state_dict({k: tensors[k] for k in own})
    return model.eval()
