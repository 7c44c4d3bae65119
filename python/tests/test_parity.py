"""The Python API computes what the trainer and the CLI compute.

Trainer parity: `weights/train.py export-parity` wrote a tiny seeded checkpoint and its own
PyTorch model's float64 outputs for every task (tests/trainer_parity.rs reads the same files).
Tolerance, as there: an f32 evaluation differs from float64 by rounding alone (about 1e-6
relative through four layers of width 32), so 1e-5 relative L2 and 1e-4 max abs leave an order
of magnitude, while a wrong name, transpose, norm or mask moves outputs by order 1e-1.

CLI parity: the same engine code behind the same arguments, so `infer`'s written floats and
`Engine.forward`'s are the same bits (compared as bytes, not within a tolerance).
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

import vertiformer as vf
from conftest import FIXTURES, cli_binary, gpu_engine, in_ci, read_safetensors, write_safetensors

REL, ABS = 1e-5, 1e-4
TASKS = ("fkd", "ikd", "bc", "all")


def rel_l2(got: np.ndarray, want: np.ndarray) -> float:
    return float(np.linalg.norm(got.astype(np.float64) - want) / np.linalg.norm(want))


def check_trainer(engine: vf.Engine) -> None:
    g, _ = read_safetensors(FIXTURES / "trainer_tiny_golden.safetensors")
    inputs = [np.ascontiguousarray(g[n], dtype=np.float32) for n in ("patches", "actions", "poses")]
    fa = np.ascontiguousarray(g["future_actions"], dtype=np.float32)
    fp = np.ascontiguousarray(g["future_poses"], dtype=np.float32)
    for task in TASKS:
        poses, actions = engine.forward(*inputs, future_actions=fa, future_poses=fp, task=task)
        for name, got in (("pred_poses", poses), ("pred_actions", actions)):
            want = g[f"{task}.{name}"]
            assert got.dtype == np.float32 and got.shape == want.shape, (task, name, got.shape)
            err, worst = rel_l2(got, want), float(np.abs(got - want).max())
            assert err <= REL and worst <= ABS, f"{engine.backend} {task} {name}: rel L2 {err:.2e}, max abs {worst:.2e}"


def test_the_cpu_engine_reproduces_the_trainers_float64_outputs() -> None:
    engine = vf.Engine.load(FIXTURES / "trainer_tiny.safetensors", backend="cpu")
    c = engine.config
    assert (c["d_model"], c["nhead"], c["history_len"], c["pred_len"], c["patch_size"]) == (32, 4, 6, 3, 8)
    assert engine.stats["action_std"] == pytest.approx([0.3, 0.5])
    check_trainer(engine)


def test_the_gpu_engine_reproduces_the_trainers_float64_outputs() -> None:
    engine = gpu_engine(FIXTURES / "trainer_tiny.safetensors")
    assert engine.backend == "gpu"
    check_trainer(engine)


def test_encode_then_decode_is_forward(bundled: vf.Engine) -> None:
    rng = np.random.default_rng(3)
    c = bundled.config
    T, P, S = c["history_len"], c["pred_len"], c["patch_size"]
    h = [rng.normal(size=s).astype(np.float32) * 0.1 for s in ((1, T, S, S), (1, T, 2), (1, T, 6))]
    fa = rng.normal(size=(5, P, 2)).astype(np.float32)
    ctx = bundled.encode(*h)
    assert ctx.batch == 1
    shared, _ = bundled.decode(ctx, future_actions=fa)
    for k in range(5):
        one, _ = bundled.forward(*h, future_actions=fa[k : k + 1])
        np.testing.assert_allclose(shared[k], one[0], rtol=1e-5, atol=1e-6)


def test_forward_matches_the_cli_infer_byte_for_byte(tmp_path, bundled: vf.Engine) -> None:
    exe = cli_binary()
    if exe is None:
        if in_ci():
            pytest.fail("no vertiformer binary (set VERTIFORMER_BIN): CI builds it with cargo test")
        pytest.skip("no vertiformer binary: build it (cargo build --release) or set VERTIFORMER_BIN")
    rng = np.random.default_rng(11)
    c = bundled.config
    T, P, S = c["history_len"], c["pred_len"], c["patch_size"]
    inputs = {
        "patches": rng.uniform(-1, 1, (4, T, S, S)).astype(np.float32),
        "actions": rng.normal(0, 0.5, (4, T, 2)).astype(np.float32),
        "poses": rng.normal(0, 0.05, (4, T, 6)).astype(np.float32),
        "future_actions": rng.normal(0, 0.5, (4, P, 2)).astype(np.float32),
    }
    write_safetensors(tmp_path / "in.safetensors", inputs)
    out = tmp_path / "out.safetensors"
    subprocess.run(
        [str(exe), "infer", "--inputs", str(tmp_path / "in.safetensors"), "--output", str(out), "--backend", "cpu"],
        check=True,
        capture_output=True,
    )
    cli, meta = read_safetensors(out)
    assert meta["vertiformer.task"] == "fkd"
    poses, actions = bundled.forward(**inputs)
    assert poses.tobytes() == cli["pred_poses"].tobytes()
    assert actions.tobytes() == cli["pred_actions"].tobytes()


def test_errors_carry_the_clis_messages(tmp_path, bundled: vf.Engine) -> None:
    exe = cli_binary()
    if exe is None:
        if in_ci():
            pytest.fail("no vertiformer binary (set VERTIFORMER_BIN)")
        pytest.skip("no vertiformer binary: build it (cargo build --release) or set VERTIFORMER_BIN")
    c = bundled.config
    T, S = c["history_len"], c["patch_size"]
    inputs = {
        "patches": np.zeros((2, T, S, S), np.float32),
        "actions": np.zeros((2, T, 2), np.float32),
        "poses": np.zeros((2, T, 6), np.float32),
    }
    inputs["poses"][1, 3, 4] = np.nan
    write_safetensors(tmp_path / "in.safetensors", inputs)
    missing = tmp_path / "missing.safetensors"

    def cli_error(*args: str) -> str:
        r = subprocess.run([str(exe), "infer", "--inputs", str(tmp_path / "in.safetensors"), "--output",
                            str(tmp_path / "out.safetensors"), "--backend", "cpu", *args], capture_output=True, text=True)
        assert r.returncode == 1
        return r.stderr.strip().splitlines()[-1]

    with pytest.raises(ValueError) as nan:
        bundled.forward(**inputs)
    assert cli_error() == f"error: {nan.value}"
    with pytest.raises(vf.VertiformerError) as gone:
        vf.Engine.load(missing, backend="cpu")
    assert cli_error("--weights", str(missing)) == f"error: {gone.value}"
