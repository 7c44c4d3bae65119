"""The examples run: `plan_loop.py` drives to the goal with its NumPy cost, `plot_run.py`
draws the run (or says matplotlib is missing), and the ROS 2 node's logic, wired to a fake node
(fake subscriptions, publisher and timer), turns odometry and a grid_map message into Twist
commands that drive the simulator to the goal."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import vertiformer as vf
from conftest import ROOT

EXAMPLES = ROOT / "examples" / "python"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_plan_loop_reaches_the_goal_and_the_run_is_drawn(tmp_path, capsys) -> None:
    plan_loop = load("plan_loop")
    run = tmp_path / "run.npz"
    assert plan_loop.main(["--samples", "200", "--backend", "cpu", "--out", str(run)]) == 0
    r = np.load(run)
    assert str(r["event"]) == "goal"
    assert np.hypot(*(r["driven"][-1, :2] - r["goal"])) < 0.2
    assert r["rollouts"].shape == (200, 18, 6)
    plot_run = load("plot_run")
    code = plot_run.main([str(run), "--out", str(tmp_path / "run.png")])
    if importlib.util.find_spec("matplotlib") is None:
        assert code == 1 and "needs matplotlib" in capsys.readouterr().err
    else:
        assert code == 0 and (tmp_path / "run.png").stat().st_size > 10_000


class FakeNode:
    """What `attach` uses of an rclpy node: subscriptions, a publisher, a timer."""

    def __init__(self) -> None:
        self.subs, self.published, self.timers = {}, [], []

    def create_publisher(self, kind, topic, qos):
        return SimpleNamespace(publish=self.published.append)

    def create_subscription(self, kind, topic, callback, qos):
        self.subs[topic] = callback

    def create_timer(self, period, callback):
        self.timers.append((period, callback))
        return self.timers[-1]


def twist():
    return SimpleNamespace(linear=SimpleNamespace(x=0.0), angular=SimpleNamespace(z=0.0))


def odometry(pose) -> SimpleNamespace:
    x, y, z, roll, pitch, yaw = (float(v) for v in pose)
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    q = SimpleNamespace(
        w=cr * cp * cy + sr * sp * sy, x=sr * cp * cy - cr * sp * sy,
        y=cr * sp * cy + sr * cp * sy, z=cr * cp * sy - sr * sp * cy,
    )
    return SimpleNamespace(pose=SimpleNamespace(pose=SimpleNamespace(position=SimpleNamespace(x=x, y=y, z=z), orientation=q)))


def grid_map(m: vf.ElevationMap) -> SimpleNamespace:
    """`m` as grid_map_msgs/GridMap stores it: (0, 0) at the largest x and y, column-major."""
    h = m.heights  # [ny, nx], row 0 the lowest y
    ny, nx = h.shape
    gm = h.T[::-1, ::-1]  # grid_map matrix: rows along -x, columns along -y
    data = np.asfortranarray(gm).ravel(order="F")
    res = m.resolution
    x0, y0 = m.origin
    layout = SimpleNamespace(dim=[SimpleNamespace(label="column_index", size=ny), SimpleNamespace(label="row_index", size=nx)])
    info = SimpleNamespace(
        resolution=res, length_x=nx * res, length_y=ny * res,
        pose=SimpleNamespace(position=SimpleNamespace(x=x0 - res / 2 + nx * res / 2, y=y0 - res / 2 + ny * res / 2)),
    )
    return SimpleNamespace(info=info, layers=["elevation"], data=[SimpleNamespace(layout=layout, data=data.tolist())])


def test_the_grid_map_conversion_and_the_quaternion_round_trip() -> None:
    ros2_node = load("ros2_node")
    x = np.arange(30, dtype=np.float32)
    h = (0.01 * x[None, :] + 0.1 * np.arange(20, dtype=np.float32)[:, None]).astype(np.float32)
    m = vf.ElevationMap.from_array(h, 0.05, origin=(-0.7, 0.3))
    heights, res, origin = ros2_node.grid_map_heights(grid_map(m))
    np.testing.assert_array_equal(heights, h)
    assert res == pytest.approx(0.05) and origin == pytest.approx((-0.7, 0.3))
    rpy = ros2_node.odometry_pose(odometry((1, 2, 3, 0.1, -0.2, 2.5)))
    assert rpy == pytest.approx((1, 2, 3, 0.1, -0.2, 2.5), abs=1e-9)


def test_the_ros2_node_logic_drives_the_simulator_to_the_goal(bundled: vf.Engine) -> None:
    ros2_node = load("ros2_node")
    assert "rclpy" not in sys.modules
    w = vf.ElevationMap.terrain("world7")
    (s, g) = w.pairs[0]
    node = FakeNode()
    controller = ros2_node.Controller(bundled, g, lambda v, w: None, {"samples": 200})
    (period, tick), = [ros2_node.attach(node, controller, SimpleNamespace(Odometry=None, GridMap=None, Twist=twist))]
    assert period == pytest.approx(1 / 3)
    assert tick() is None and node.published == []  # no map, no pose yet
    node.subs["elevation_map"](grid_map(w))
    sim = vf.Simulator(w, (s[0], s[1], math.atan2(g[1] - s[1], g[0] - s[0])), goal=g, goal_tolerance=0.15)
    event = None
    while event is None:
        node.subs["odom"](odometry(sim.pose))
        tick()
        cmd = node.published[-1]
        event = sim.step((cmd.linear.x, cmd.angular.z))
    assert event == "goal", (event, sim.pose)
    assert len(node.published) == sim.steps
