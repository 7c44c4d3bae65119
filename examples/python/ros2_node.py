#!/usr/bin/env python3
"""A ROS 2 node that plans with VertiFormer: it subscribes to odometry (`nav_msgs/Odometry`)
and an elevation map (`grid_map_msgs/GridMap`, layer `elevation`, as elevation_mapping
publishes it), and publishes `geometry_msgs/Twist` at the model's 3 Hz, each the first control
of an MPPI cycle planned from the robot's pose and the history window of its last six ticks.

    ros2 run ... or: python examples/python/ros2_node.py --ros-args -p goal_x:=1.5 -p goal_y:=0.0

`rclpy` and the message packages are imported only when the node runs (`main`): the logic
(`Controller`, `attach`, the message conversions) runs and is tested without ROS, against a
fake node (python/tests/test_examples.py).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Optional, Tuple

import numpy as np

import vertiformer as vf

HZ = 3.0
"""The model's step: one plan and one Twist per 1/3 s."""


def quaternion_to_rpy(x: float, y: float, z: float, w: float) -> Tuple[float, float, float]:
    """Roll, pitch, yaw (REP 103, ZYX) of a unit quaternion."""
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def odometry_pose(msg: Any) -> Tuple[float, float, float, float, float, float]:
    """`(x, y, z, roll, pitch, yaw)` of a nav_msgs/Odometry."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return (p.x, p.y, p.z, *quaternion_to_rpy(q.x, q.y, q.z, q.w))


def grid_map_heights(msg: Any, layer: str = "elevation") -> Tuple[np.ndarray, float, Tuple[float, float]]:
    """A grid_map_msgs/GridMap layer as `(heights [rows, cols], resolution, origin)` in the
    ElevationMap convention (row 0 the lowest y, column 0 the lowest x, origin the centre of
    cell (0, 0)). grid_map stores the layer column-major with index (0, 0) at the corner of
    largest x and y, its rows running along -x and its columns along -y."""
    info = msg.info
    res = float(info.resolution)
    k = list(msg.layers).index(layer)
    arr = msg.data[k]
    dims = {d.label: d.size for d in arr.layout.dim}
    nx, ny = dims["row_index"], dims["column_index"]
    # Column-major: element (r, c) of the grid_map matrix is data[c * nx + r].
    m = np.asarray(arr.data, dtype=np.float32).reshape(ny, nx).T
    # grid_map's circular buffer: the matrix's first row and column as stored.
    m = np.roll(m, (-getattr(msg, "outer_start_index", 0), -getattr(msg, "inner_start_index", 0)), axis=(0, 1))
    heights = np.ascontiguousarray(m[::-1, ::-1].T)
    cx, cy = info.pose.position.x, info.pose.position.y
    origin = (cx - info.length_x / 2 + res / 2, cy - info.length_y / 2 + res / 2)
    return heights, res, origin


class Controller:
    """The node's logic, without ROS: the latest odometry pose, the map, and at each 3 Hz tick
    one MPPI cycle from the state the ticks built (the window slides by the pose reached and
    the control sent), its first control handed to `publish(v, w)`."""

    def __init__(
        self,
        engine: vf.Engine,
        goal: Tuple[float, float],
        publish: Callable[[float, float], None],
        params: Optional[dict] = None,
    ) -> None:
        self.engine, self.goal, self.publish = engine, goal, publish
        self.params = {"samples": 1000, **(params or {})}
        self.map: Optional[vf.ElevationMap] = None
        self.planner: Optional[vf.Planner] = None
        self.pose: Optional[Tuple[float, ...]] = None
        self.state: Optional[vf.RobotState] = None
        self.last = (0.0, 0.0)

    def on_map(self, heights: np.ndarray, resolution: float, origin: Tuple[float, float]) -> None:
        """A new elevation map: the planner is rebuilt on it (its warm start restarts)."""
        self.map = vf.ElevationMap.from_array(heights, resolution, origin)
        self.planner = vf.Planner(self.engine, self.map, self.goal, params=self.params)
        self.state = None

    def on_pose(self, pose: Tuple[float, ...]) -> None:
        """The latest odometry pose `(x, y, z, roll, pitch, yaw)`."""
        self.pose = pose

    def tick(self) -> Optional[Tuple[float, float]]:
        """One cycle; the control published, or None while the map or a pose is missing (or
        the robot is off the map: it is stopped)."""
        if self.planner is None or self.map is None or self.pose is None:
            return None
        if not self.map.contains(self.pose[0], self.pose[1]):
            self.publish(0.0, 0.0)
            return None
        if self.state is None:
            self.state = self.planner.state_at_rest(self.pose)
        else:
            self.state = self.state.advanced(self.map, self.pose, self.last)
        plan = self.planner.plan(self.state)
        self.last = plan.control
        self.publish(*plan.control)
        return plan.control


def attach(node: Any, controller: Controller, msgs: Any, topics=("odom", "elevation_map", "cmd_vel")) -> Any:
    """Wires `controller` to a ROS 2 node: `msgs` holds the message classes (`Odometry`,
    `GridMap`, `Twist`). Returns the timer."""
    odom, grid, cmd = topics
    pub = node.create_publisher(msgs.Twist, cmd, 10)

    def publish(v: float, w: float) -> None:
        t = msgs.Twist()
        t.linear.x, t.angular.z = float(v), float(w)
        pub.publish(t)

    controller.publish = publish
    node.create_subscription(msgs.Odometry, odom, lambda m: controller.on_pose(odometry_pose(m)), 10)
    node.create_subscription(msgs.GridMap, grid, lambda m: controller.on_map(*grid_map_heights(m)), 1)
    return node.create_timer(1.0 / HZ, controller.tick)


def main() -> None:
    import types

    import rclpy
    from geometry_msgs.msg import Twist
    from grid_map_msgs.msg import GridMap
    from nav_msgs.msg import Odometry

    rclpy.init()
    node = rclpy.create_node("vertiformer_planner")
    for name, default in (("goal_x", 1.5), ("goal_y", 0.0), ("samples", 1000), ("backend", "auto")):
        node.declare_parameter(name, default)
    get = lambda n: node.get_parameter(n).value  # noqa: E731
    engine = vf.Engine.bundled(backend=get("backend"))
    controller = Controller(engine, (get("goal_x"), get("goal_y")), lambda v, w: None, {"samples": get("samples")})
    attach(node, controller, types.SimpleNamespace(Odometry=Odometry, GridMap=GridMap, Twist=Twist))
    try:
        rclpy.spin(node)
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
