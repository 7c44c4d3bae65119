"""`eval`, `merge` and `collect` from Python: a sweep's shards merged are the whole sweep, the
trials are the CLI's (`eval --json`, line for line), a trial listed twice is refused, and
collected episodes come back as arrays."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import vertiformer as vf
from conftest import cli_binary, in_ci

SWEEP = dict(terrain="flat", controllers=["pursuit", "mppi-kinematic"], trials=2, time_limit=6.0,
             params={"samples": 32})


def key(t):
    return (t["terrain"], t["pair"], t["controller"])


@pytest.fixture(scope="module")
def whole():
    return vf.eval(**SWEEP)


def test_a_sweep_returns_trials_and_the_table(whole) -> None:
    assert len(whole["trials"]) == 4
    assert {t["controller"] for t in whole["trials"]} == {"pursuit", "mppi-kinematic"}
    rows = {r["controller"]: r for r in whole["summary"]}
    assert rows["pursuit"]["trials"] == 2
    for t in whole["trials"]:
        assert t["event"] in ("goal", "timeout", "stuck", "rollover", "off_map")
        assert t["success"] == (t["event"] == "goal")


def test_shards_merged_are_the_whole_sweep(whole) -> None:
    shards = [vf.eval(**SWEEP, shard=(i, 3)) for i in range(3)]
    assert sorted(len(s["trials"]) for s in shards) == [1, 1, 2]
    merged = vf.merge(shards)
    assert sorted(merged["trials"], key=key) == sorted(whole["trials"], key=key)
    assert merged["summary"] == whole["summary"]
    with pytest.raises(ValueError, match="listed twice"):
        vf.merge([shards[0], shards[0]["trials"]])
    with pytest.raises(ValueError, match="shard"):
        vf.eval(**SWEEP, shard=(3, 3))


def test_the_trials_are_the_clis(whole) -> None:
    exe = cli_binary()
    if exe is None:
        if in_ci():
            pytest.fail("no vertiformer binary (set VERTIFORMER_BIN)")
        pytest.skip("no vertiformer binary: build it (cargo build --release) or set VERTIFORMER_BIN")
    out = subprocess.run(
        [str(exe), "eval", "--terrain", "flat", "--controllers", "pursuit,mppi-kinematic", "--trials", "2",
         "--time-limit", "6", "--samples", "32", "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    lines = [json.loads(line) for line in out.splitlines() if line.strip()]
    trials = [x for x in lines if "summary" not in x]
    assert trials == whole["trials"]
    assert lines[-1]["summary"] == whole["summary"]


def test_collect_returns_episodes_as_arrays(tmp_path) -> None:
    r = vf.collect(terrain="rocks", minutes=0.25, seed=4, out=tmp_path / "data")
    assert r["report"]["episodes"] == len(r["episodes"]) >= 1
    e = r["episodes"][0]
    # Poses and commands at every log sample (4 per step by default), a patch per step.
    n, s = e["patches"].shape[0], e["stride"]
    m = s * (n - 1) + 1
    assert s == 4 and e["poses"].shape == (m, 6) and e["actions"].shape == (m, 2)
    assert e["patches"].shape == (n, 16, 16)
    snap = vf.collect(terrain="rocks", minutes=0.25, seed=4, log_stride=1)["episodes"][0]
    assert snap["poses"].tobytes() == e["poses"][::s].tobytes(), "the same steps, logged finer"
    assert np.isfinite(e["poses"]).all() and e["event"] in ("timeout", "stuck", "rollover", "off_map")
    assert (tmp_path / "data" / "stats.json").is_file()
    again = vf.collect(terrain="rocks", minutes=0.25, seed=4)
    assert again["episodes"][0]["poses"].tobytes() == e["poses"].tobytes()
    with pytest.raises(ValueError, match="minutes"):
        vf.collect(minutes=0.0)
