"""Shared helpers of the pytest suite: the checkout's paths, a NumPy-only safetensors reader
and writer (no torch, no safetensors package), the GPU gate (skip where no adapter opens,
fail instead with CI=true, as the Rust suite does) and the CLI binary the parity test runs."""

from __future__ import annotations

import json
import os
import shutil
import struct
from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np
import pytest

import vertiformer as vf

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "weights" / "fixtures"

_DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16, "I64": np.int64}


def read_safetensors(path: Path) -> Tuple[Dict[str, np.ndarray], Dict[str, str]]:
    """Every tensor of a safetensors file as a NumPy array, and its metadata."""
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    meta = header.pop("__metadata__", {})
    data = raw[8 + n :]
    out = {}
    for name, t in header.items():
        lo, hi = t["data_offsets"]
        out[name] = np.frombuffer(data[lo:hi], dtype=_DTYPES[t["dtype"]]).reshape(t["shape"])
    return out, meta


def write_safetensors(path: Path, tensors: Dict[str, np.ndarray]) -> None:
    """Float32 tensors as a safetensors file."""
    header, blobs, offset = {}, [], 0
    for name, a in tensors.items():
        b = np.ascontiguousarray(a, dtype=np.float32).tobytes()
        header[name] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    h = json.dumps(header).encode()
    h += b" " * (-len(h) % 8)
    path.write_bytes(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def skip_or_fail(reason: str) -> None:
    """Skips the test with `reason`, or fails it under CI=true (CI has lavapipe)."""
    if in_ci():
        pytest.fail(f"{reason} (CI=true: the GPU path must run)")
    pytest.skip(reason)


def gpu_engine(path: Optional[Path] = None) -> vf.Engine:
    """An engine on the GPU backend (lavapipe in CI), or the skip/failure saying why not."""
    if not vf.GPU_FEATURE:
        skip_or_fail("this vertiformer package was built without the `gpu` feature")
    try:
        return vf.Engine.load(path, backend="gpu") if path else vf.Engine.bundled(backend="gpu")
    except vf.BackendError as e:
        skip_or_fail(f"no GPU adapter: {e}")
        raise


def cli_binary() -> Optional[Path]:
    """The `vertiformer` CLI: $VERTIFORMER_BIN, the checkout's target/{release,debug}, or PATH."""
    env = os.environ.get("VERTIFORMER_BIN")
    if env:
        return Path(env)
    for profile in ("release", "debug"):
        p = ROOT / "target" / profile / "vertiformer"
        if p.is_file():
            return p
    found = shutil.which("vertiformer")
    return Path(found) if found else None


@pytest.fixture(scope="session")
def bundled() -> vf.Engine:
    return vf.Engine.bundled(backend="cpu")


@pytest.fixture(scope="session")
def world7() -> vf.ElevationMap:
    return vf.ElevationMap.terrain("world7")
