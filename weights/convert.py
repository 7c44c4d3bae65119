#!/usr/bin/env python3
"""Convert a reference VertiFormer checkpoint (.tar from the official training code) to safetensors.

    python weights/convert.py checkpoint.tar model.safetensors [--nhead 8] [--stats stats.json]

The reference saves `torch.save({"model": model.state_dict(), ...}, path)`; keys may carry the
`_orig_mod.` prefix of torch.compile or `module.` of DataParallel (the engine strips both, so they
are kept as they are here). The output keeps every tensor under its reference name (the tied
`patch_encoder.weight` / `patch_decoder.weight` pair is cloned so that `save_file` accepts it) and
adds the `vertiformer.config` metadata the engine needs for the head count, which no tensor shape
gives. `--stats` adds the training statistics (`pose_diff_max`, ...) as `vertiformer.stats`.

Needs torch and safetensors (`pip install torch safetensors`); CI does not run it.
"""

import argparse
import json
import re

import torch
from safetensors.torch import save_file


def strip(name: str) -> str:
    for prefix in ("_orig_mod.", "module."):
        while name.startswith(prefix):
            name = name[len(prefix):]
    return name


def infer_config(sd: dict, nhead: int) -> dict:
    by = {strip(k): v for k, v in sd.items()}
    _, p, d = by["encoder.ctx_token"].shape
    s2 = by["encoder.img_encoder.weight"].shape[1]
    layers = lambda pre: len({m.group(1) for k in by for m in [re.match(pre + r"\.(\d+)\.", k)] if m})
    cfg = {
        "d_model": d,
        "nhead": nhead,
        "dim_feedforward": by["encoder.transformer_encoder.layers.0.linear1.weight"].shape[0],
        "encoder_layers": layers(r"encoder\.transformer_encoder\.layers"),
        "decoder_layers": layers(r"transformer_decoder\.layers"),
        "pred_len": p,
        "patch_size": int(round(s2 ** 0.5)),
    }
    if "encoder.pos.pe" in by:
        cfg["history_len"] = by["encoder.pos.pe"].shape[1] - p
    if d % nhead:
        raise SystemExit(f"--nhead {nhead} does not divide d_model {d}")
    return cfg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("output")
    ap.add_argument("--nhead", type=int, default=8, help="attention heads of the trained model (default 8)")
    ap.add_argument("--stats", help="JSON file with pose_diff_max, action_mean, ... (optional)")
    args = ap.parse_args()

    ck = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
    sd = ck["model"] if isinstance(ck, dict) and "model" in ck else ck
    tensors = {k: v.detach().contiguous().clone() for k, v in sd.items() if torch.is_tensor(v)}
    meta = {"vertiformer.config": json.dumps(infer_config(tensors, args.nhead), sort_keys=True)}
    if args.stats:
        with open(args.stats) as f:
            meta["vertiformer.stats"] = json.dumps(json.load(f))
    save_file(tensors, args.output, metadata=meta)
    print(f"wrote {args.output}: {len(tensors)} tensors, config {meta['vertiformer.config']}")


if __name__ == "__main__":
    main()
