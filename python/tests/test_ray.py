"""`examples/python/ray_sweep.py` on a local Ray cluster (two CPUs): one task per shard, the
merged result the same trials and table as the sweep run in one process."""

from __future__ import annotations

import importlib.util
import sys

import pytest

import vertiformer as vf
from conftest import ROOT

ray = pytest.importorskip("ray", reason="ray is not installed (pip install ray to run the Ray sweep test)")

SWEEP = dict(terrain="flat", controllers="pursuit", trials=3, time_limit=6.0)


def test_the_shards_as_ray_tasks_merge_into_the_whole_sweep() -> None:
    spec = importlib.util.spec_from_file_location("ray_sweep", ROOT / "examples" / "python" / "ray_sweep.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["ray_sweep"] = mod
    spec.loader.exec_module(mod)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        merged = mod.ray_sweep(3, SWEEP)
    finally:
        ray.shutdown()
    whole = vf.eval(**SWEEP)
    key = lambda t: (t["terrain"], t["pair"], t["controller"])  # noqa: E731
    assert sorted(merged["trials"], key=key) == sorted(whole["trials"], key=key)
    assert merged["summary"] == whole["summary"]
