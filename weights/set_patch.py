#!/usr/bin/env python3
"""Stamp a checkpoint with the geometry of the patches it was trained on (`vertiformer.patch`).

    python weights/set_patch.py model.safetensors centred
    python weights/set_patch.py model.safetensors '{"length": 1.2, "width": 0.5, "offset": 0.3}'

A checkpoint without `vertiformer.patch` is read as trained on the reference deployment's crop
(0.8 m x 0.32 m behind the pose, columns along the heading; SPEC section 6). One trained on other
patches, such as this project's first bundled model (`centred`: 0.8 m x 0.32 m on the pose, rows
along the heading), must say so, or the planner cuts patches it never saw. The tensors are kept
byte for byte; only the header's metadata changes, and the file is replaced atomically.
Standard library only.
"""

import argparse
import json
import os
import struct
import tempfile

PRESETS = {
    "centred": {"length": 0.8, "width": 0.32, "offset": 0.0, "clip": 0.5, "axes": "rows_forward"},
    "look-ahead": {"length": 1.2, "width": 0.5, "offset": 0.3, "clip": 0.5, "axes": "rows_forward"},
    "reference": {"length": 0.8, "width": 0.32, "offset": -0.4, "clip": 0.5, "axes": "columns_forward"},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("patch", help=f"a preset ({', '.join(PRESETS)}) or a vertiformer.patch JSON object")
    args = ap.parse_args()
    patch = PRESETS.get(args.patch) or json.loads(args.patch)
    if not isinstance(patch, dict):
        raise SystemExit(f"patch: {args.patch!r} is neither a preset nor a JSON object")
    with open(args.checkpoint, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        data = f.read()
    meta = header.setdefault("__metadata__", {})
    meta["vertiformer.patch"] = json.dumps(patch, sort_keys=True)
    raw = json.dumps(header, separators=(",", ":")).encode()
    raw += b" " * (-len(raw) % 8)  # the data stays 8-byte aligned, as safetensors writes it
    folder = os.path.dirname(os.path.abspath(args.checkpoint))
    with tempfile.NamedTemporaryFile(dir=folder, delete=False) as out:
        out.write(struct.pack("<Q", len(raw)) + raw + data)
    os.chmod(out.name, os.stat(args.checkpoint).st_mode)
    os.replace(out.name, args.checkpoint)
    print(f"{args.checkpoint}: vertiformer.patch = {meta['vertiformer.patch']}")


if __name__ == "__main__":
    main()
