"""Terrain and the simulator from Python: maps from arrays and files round-trip, the built-in
terrains carry their start/goal pairs, a history window slides as the library's does, and a
simulated run replays bit for bit after `reset`."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

import vertiformer as vf
from conftest import FIXTURES


def ramp() -> np.ndarray:
    """A 2 m × 1 m map rising 0.1 m per metre along x."""
    x = np.arange(101, dtype=np.float32) * 0.02
    return np.tile(0.1 * x, (51, 1)).astype(np.float32)


def test_a_map_from_an_array_keeps_its_heights_and_geometry(tmp_path) -> None:
    h = ramp()
    m = vf.ElevationMap.from_array(h, 0.02, origin=(-1.0, -0.5))
    assert m.shape == (51, 101) and m.resolution == pytest.approx(0.02)
    assert m.bounds == pytest.approx((-1.0, -0.5, 1.0, 0.5))
    np.testing.assert_array_equal(m.heights, h)
    # Row 0 is the lowest y, column c at origin + c·resolution: x = 0 is column 50.
    assert m.height_at(0.0, 0.0) == pytest.approx(0.1, abs=1e-6)
    assert m.contains(0.9, 0.4) and not m.contains(1.5, 0.0)
    m.save(tmp_path / "ramp.safetensors")
    back = vf.ElevationMap.load(tmp_path / "ramp.safetensors")
    np.testing.assert_array_equal(back.heights, h)
    assert back.origin == pytest.approx((-1.0, -0.5))
    np.save(tmp_path / "ramp.npy", h)
    npy = vf.ElevationMap.load(tmp_path / "ramp.npy", resolution=0.02, height_scale=2.0)
    np.testing.assert_allclose(npy.heights, 2.0 * h)


def test_built_in_terrains_carry_their_pairs() -> None:
    w = vf.ElevationMap.terrain("world7")
    assert "world7" in w.name and len(w.pairs) >= 1
    (s, g) = w.pairs[0]
    assert w.contains(*s) and w.contains(*g)
    r1, r1b, r2 = (vf.ElevationMap.terrain(f"rocks:{k}") for k in (1, 1, 2))
    assert r1.heights.tobytes() == r1b.heights.tobytes() != r2.heights.tobytes()
    with pytest.raises(ValueError, match="terrain"):
        vf.ElevationMap.terrain("rocks:x")


def test_a_state_slides_its_window_as_the_library_does() -> None:
    m = vf.ElevationMap.from_array(ramp(), 0.02, origin=(-1.0, -0.5))
    s0 = vf.RobotState.at_rest(m, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), history_len=4, patch_size=8)
    assert s0.patches.shape == (4, 8, 8) and not s0.actions.any() and not s0.deltas.any()
    s1 = s0.advanced(m, (0.1, 0.0, 0.01, 0.0, 0.0, 0.05), (0.3, 0.15))
    np.testing.assert_array_equal(s1.actions[-1], np.float32([0.3, 0.15]))
    np.testing.assert_allclose(s1.deltas[-1], [0.1, 0.0, 0.01, 0.0, 0.0, 0.05], atol=1e-6)
    np.testing.assert_array_equal(s1.patches[:-1], s0.patches[1:])
    again = vf.RobotState(s1.pose, s1.patches, s1.actions, s1.deltas)
    assert again.pose.tobytes() == s1.pose.tobytes()
    with pytest.raises(ValueError, match="`deltas`: shape"):
        vf.RobotState(s1.pose, s1.patches, s1.actions, np.zeros((3, 6), np.float32))


def test_states_cut_patches_as_the_engines_checkpoint_does(bundled) -> None:
    # The trainer fixture has no `vertiformer.patch`: the reference's crop behind the pose,
    # columns along the heading, 8 cells; the bundled model's are centred, 16 cells.
    tiny = vf.Engine.load(FIXTURES / "trainer_tiny.safetensors", backend="cpu")
    w = vf.ElevationMap.terrain("world7")
    (s, g) = w.pairs[0]
    pose = (s[0], s[1], math.atan2(g[1] - s[1], g[0] - s[0]))
    for engine, size in [(tiny, 8), (bundled, 16)]:
        state = vf.RobotState.at_rest(w, pose, engine=engine)
        planned = vf.Planner(engine, w, g, params={"samples": 8}).state_at_rest(pose)
        simulated = vf.Simulator(w, pose, engine=engine).state
        assert state.patches.shape == (6, size, size)
        assert state.patches.tobytes() == planned.patches.tobytes()
        # The simulator's pose is its chassis' (higher than a pose at rest on the ground, and
        # settled a little): its patches are the same terrain shifted by the height difference.
        assert simulated.patches.shape == state.patches.shape
        shape = lambda p: p - p.mean()  # noqa: E731
        np.testing.assert_allclose(shape(simulated.patches), shape(state.patches), atol=0.05)
    # A ramp rising along +x seen heading +x: the reference's crop lies behind the pose, so
    # all of it is below the robot; the centred patch has its front half above.
    m = vf.ElevationMap.from_array(ramp(), 0.02, origin=(-1.0, -0.5))
    at = (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)  # on the ramp, 0.1 m up
    assert (vf.RobotState.at_rest(m, at, engine=tiny).patches < 0).all()
    centred = vf.RobotState.at_rest(m, at, engine=bundled).patches
    assert (centred[:, :8] > 0).all() and (centred[:, 8:] < 0).all()
    # Without an engine: the bundled model's window; sizes that contradict an engine's fail.
    assert vf.RobotState.at_rest(m, at).patches.tobytes() == centred.tobytes()
    with pytest.raises(ValueError, match="`patch_size`.*contradicts"):
        vf.RobotState.at_rest(m, at, patch_size=16, engine=tiny)


def test_a_simulated_run_replays_bit_for_bit_after_reset() -> None:
    w = vf.ElevationMap.terrain("world7")
    (s, g) = w.pairs[0]
    sim = vf.Simulator(w, (s[0], s[1], math.atan2(g[1] - s[1], g[0] - s[0])), goal=g)
    controls = [(0.5, 0.1 * math.sin(i)) for i in range(12)]
    first = [sim.step(u) for u in controls]
    a = sim.driven
    assert a.shape == (13, 6) and sim.steps == 12 and sim.time == pytest.approx(4.0, abs=1e-3)
    assert np.hypot(*(a[-1, :2] - a[0, :2])) > 0.5
    sim.reset()
    assert sim.steps == 0 and sim.events == []
    second = [sim.step(u) for u in controls]
    assert first == second and sim.driven.tobytes() == a.tobytes()
    assert sim.state.pose.tobytes() == a[-1].tobytes()


def test_a_run_ends_with_its_event() -> None:
    flat = vf.ElevationMap.from_array(np.zeros((60, 60), np.float32), 0.02, origin=(-0.6, -0.6))
    sim = vf.Simulator(flat, (0.0, 0.0, 0.0), time_limit=1.0)
    events = [sim.step((0.0, 0.0)) for _ in range(3)]
    assert events[:2] == [None, None] and events[2] == "timeout" and sim.event == "timeout"


def test_an_averaging_checkpoint_builds_its_history_from_the_simulators_log(tmp_path) -> None:
    # The trainer fixture stamped `vertiformer.sampling` (4 samples a step, 8 averaged): a state
    # advanced one pose per step cannot build that history and says so; the simulator logs at
    # the checkpoint's rate, and its newest action blends the command with the one before.
    raw = (FIXTURES / "trainer_tiny.safetensors").read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    header.setdefault("__metadata__", {})["vertiformer.sampling"] = '{"stride": 4, "average": 8}'
    head = json.dumps(header).encode()
    head += b" " * (-len(head) % 8)
    path = tmp_path / "averaging.safetensors"
    path.write_bytes(struct.pack("<Q", len(head)) + head + raw[8 + n :])
    e = vf.Engine.load(path, backend="cpu")
    w = vf.ElevationMap.terrain("world7")
    (s, g) = w.pairs[0]
    pose = (s[0], s[1], math.atan2(g[1] - s[1], g[0] - s[0]))
    state = vf.RobotState.at_rest(w, pose, engine=e)
    with pytest.raises(ValueError, match="averages each step over 8"):
        state.advanced(w, (s[0] + 0.1, s[1], pose[2]), (0.3, 0.0))
    sim = vf.Simulator(w, pose, goal=g, engine=e)
    sim.step((0.6, 0.0))
    sim.step((0.6, 0.0))
    np.testing.assert_allclose(sim.state.actions[-2], [0.3, 0.0], atol=1e-6)
    np.testing.assert_allclose(sim.state.actions[-1], [0.6, 0.0], atol=1e-6)
