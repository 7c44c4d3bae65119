"""Bad input is refused with an error that names the argument, never a panic and never a
silent NaN: arrays of another dtype, shape or layout, non-finite values, unknown names and
keys, points off the map, and a Python cost that fails or answers in the wrong shape."""

from __future__ import annotations

import numpy as np
import pytest

import vertiformer as vf


def history(engine: vf.Engine, b: int = 2):
    c = engine.config
    T, S = c["history_len"], c["patch_size"]
    return (
        np.zeros((b, T, S, S), np.float32),
        np.zeros((b, T, 2), np.float32),
        np.zeros((b, T, 6), np.float32),
    )


@pytest.mark.parametrize("arg", ["patches", "actions", "poses"])
def test_a_float64_array_is_refused_naming_it(bundled: vf.Engine, arg: str) -> None:
    h = dict(zip(("patches", "actions", "poses"), history(bundled)))
    h[arg] = h[arg].astype(np.float64)
    with pytest.raises(ValueError, match=f"`{arg}`: dtype float64, expected float32"):
        bundled.forward(**h)


def test_a_wrong_shape_is_refused_naming_it_and_the_expected_shape(bundled: vf.Engine) -> None:
    p, a, d = history(bundled)
    with pytest.raises(ValueError, match=r"`actions`: shape \[2, 6, 3\], expected \(B, T=6, 2=2\)"):
        bundled.forward(p, np.zeros((2, 6, 3), np.float32), d)
    with pytest.raises(ValueError, match=r"`patches`: shape \[2, 6, 8, 8\]"):
        bundled.forward(np.zeros((2, 6, 8, 8), np.float32), a, d)


def test_batches_that_disagree_are_refused(bundled: vf.Engine) -> None:
    p, a, d = history(bundled)
    with pytest.raises(ValueError, match="`poses`: batch 3, but `patches` has batch 2"):
        bundled.forward(p, a, np.zeros((3, 6, 6), np.float32))
    with pytest.raises(ValueError, match="future_actions"):
        bundled.forward(p, a, d, future_actions=np.zeros((5, 3, 2), np.float32))


def test_a_non_contiguous_view_is_refused_naming_it(bundled: vf.Engine) -> None:
    p, a, d = history(bundled)
    strided = np.zeros((2, 6, 12), np.float32)[:, :, ::2]
    with pytest.raises(ValueError, match=r"`poses`: is not C-contiguous.*np.ascontiguousarray\(poses\)"):
        bundled.forward(p, a, strided)


def test_not_an_array_is_a_type_error_naming_it(bundled: vf.Engine) -> None:
    p, a, d = history(bundled)
    with pytest.raises(TypeError, match="`actions`: expected a numpy float32 array .* got list"):
        bundled.forward(p, a.tolist(), d)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_input_is_refused_naming_it_and_its_index(bundled: vf.Engine, bad: float) -> None:
    p, a, d = history(bundled)
    d[1, 4, 2] = bad
    with pytest.raises(ValueError, match=r"input `poses` holds a non-finite value .* at index \[1, 4, 2\]"):
        bundled.forward(p, a, d)
    fa = np.zeros((2, 3, 2), np.float32)
    fa[0, 2, 1] = bad
    with pytest.raises(ValueError, match=r"`future_actions` holds a non-finite value .* \[0, 2, 1\]"):
        bundled.forward(p, a, np.zeros_like(d), future_actions=fa)


def test_a_task_without_its_future_is_a_checkpoint_style_error_as_in_infer(bundled: vf.Engine) -> None:
    with pytest.raises(vf.CheckpointError, match="future_poses \\(needed by task ikd\\)"):
        bundled.forward(*history(bundled), task="ikd")
    with pytest.raises(ValueError, match="task"):
        bundled.forward(*history(bundled), task="fly")


def test_bad_names_are_value_errors_naming_the_argument() -> None:
    with pytest.raises(ValueError, match="backend"):
        vf.Engine.bundled(backend="tpu")
    with pytest.raises(ValueError, match="vehicle"):
        vf.Kinematic(vehicle="tank")


def test_a_missing_checkpoint_is_a_vertiformer_error_naming_the_file(tmp_path) -> None:
    with pytest.raises(vf.VertiformerError, match="nope.safetensors"):
        vf.Engine.load(tmp_path / "nope.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x05\x00\x00\x00\x00\x00\x00\x00{oops")
    with pytest.raises(vf.CheckpointError, match="not a valid safetensors file"):
        vf.Engine.load(bad)


def test_map_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="`heights`: dtype float64"):
        vf.ElevationMap.from_array(np.zeros((4, 4)), 0.1)
    with pytest.raises(ValueError, match="resolution"):
        vf.ElevationMap.from_array(np.zeros((4, 4), np.float32), -1.0)
    inf = np.zeros((4, 4), np.float32)
    inf[1, 1] = np.inf
    with pytest.raises(ValueError):
        vf.ElevationMap.from_array(inf, 0.1)


def test_planner_arguments_are_checked(world7: vf.ElevationMap) -> None:
    k = vf.Kinematic()
    with pytest.raises(ValueError, match=r"input `goal`: \(9, 9\) is off the map"):
        vf.Planner(k, world7, (9.0, 9.0))
    with pytest.raises(ValueError, match="unknown key `sample`"):
        vf.Planner(k, world7, (0.0, 0.0), params={"sample": 10})
    with pytest.raises(ValueError, match="params.samples"):
        vf.Planner(k, world7, (0.0, 0.0), params={"samples": "many"})
    with pytest.raises(ValueError, match="samples"):
        vf.Planner(k, world7, (0.0, 0.0), params={"samples": 0})
    with pytest.raises(ValueError, match="unknown key `speed`"):
        vf.Planner(k, world7, (0.0, 0.0), cost={"speed": 1.0})
    with pytest.raises(TypeError, match="`cost`"):
        vf.Planner(k, world7, (0.0, 0.0), cost=3)
    with pytest.raises(TypeError, match="`model`"):
        vf.Planner("kinematic", world7, (0.0, 0.0))
    p = vf.Planner(k, world7, (0.0, 0.0), params={"samples": 8})
    with pytest.raises(ValueError, match="pose"):
        p.state_at_rest((0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="state.pose"):
        p.plan(vf.RobotState.at_rest(world7, (0.0, 0.0, 0.0)).advanced(world7, (5.0, 0.0, 0.0, 0, 0, 0), (0.1, 0.0)))


def test_a_python_cost_that_raises_or_answers_badly_is_raised_by_plan(world7: vf.ElevationMap) -> None:
    def boom(poses, controls):
        raise RuntimeError("the cost broke")

    k = vf.Kinematic()
    p = vf.Planner(k, world7, (0.0, 0.0), params={"samples": 8}, cost=boom)
    s = p.state_at_rest((1.0, 0.0, 3.1))
    with pytest.raises(RuntimeError, match="the cost broke"):
        p.plan(s)
    wrong = vf.Planner(k, world7, (0.0, 0.0), params={"samples": 8}, cost=lambda poses, u: np.zeros(3))
    with pytest.raises(TypeError, match=r"input `cost`: the callable returned shape \[3\], expected .*\(8,\)"):
        wrong.plan(s)
    nan = vf.Planner(k, world7, (0.0, 0.0), params={"samples": 8}, cost=lambda poses, u: np.full(8, np.nan))
    with pytest.raises(vf.PlanningError, match="all 8 candidate costs are NaN"):
        nan.plan(s)


def test_a_simulator_refuses_a_non_finite_control(world7: vf.ElevationMap) -> None:
    (s, g) = world7.pairs[0]
    sim = vf.Simulator(world7, (s[0], s[1], 3.14), goal=g)
    with pytest.raises(ValueError, match="action"):
        sim.step((np.nan, 0.0))
    with pytest.raises(ValueError, match="start"):
        vf.Simulator(world7, (50.0, 0.0, 0.0))


def test_degenerate_sizes_are_errors_not_panics(world7: vf.ElevationMap) -> None:
    with pytest.raises(ValueError):
        vf.RobotState.at_rest(world7, (0.0, 0.0, 0.0), patch_size=0)
    with pytest.raises(ValueError, match="history_len"):
        vf.RobotState.at_rest(world7, (0.0, 0.0, 0.0), history_len=0)
    with pytest.raises(ValueError):
        vf.Simulator(world7, (1.6, 0.0, 3.1), patch_size=0)
    k = vf.Kinematic()
    with pytest.raises(ValueError, match="horizon"):
        vf.Planner(k, world7, (0.0, 0.0), params={"horizon": 0})
    with pytest.raises(ValueError, match="horizon"):
        vf.Planner(k, world7, (0.0, 0.0), params={"horizon": 100000})
    with pytest.raises(ValueError, match="samples"):
        vf.Planner(k, world7, (0.0, 0.0), params={"samples": 10**12})
    with pytest.raises(ValueError, match="controls"):
        vf.Planner(k, world7, (0.0, 0.0)).predict(
            vf.RobotState.at_rest(world7, (0.0, 0.0, 0.0)), np.zeros((0, 2), np.float32))
    with pytest.raises(ValueError, match="dt"):
        vf.Kinematic(dt=0.0)
    with pytest.raises(ValueError, match="trials"):
        vf.eval(terrain="flat", controllers="pursuit", trials=0)
    with pytest.raises(ValueError, match="listed twice"):
        vf.eval(terrain="flat,flat", controllers="pursuit")
