"""VertiFormer from Python: the Rust engine, the MPPI planner and the rapier3d simulator of the
vertiformer library, NumPy arrays in and out.

Arrays are float32 and C-contiguous, in the shapes the docstrings give (``B`` candidates,
``T`` history steps, ``P`` predicted steps, ``S`` patch side, ``K`` MPPI candidates, ``N``
horizon steps); anything else is an error naming the argument. The model, the planner and the
simulator run with the GIL released.

>>> import numpy as np, vertiformer as vf
>>> engine = vf.Engine.bundled(backend="cpu")
>>> c = engine.config
>>> T, P, S = c["history_len"], c["pred_len"], c["patch_size"]
>>> poses, actions = engine.forward(
...     np.zeros((1, T, S, S), np.float32), np.zeros((1, T, 2), np.float32),
...     np.zeros((1, T, 6), np.float32), future_actions=np.full((1, P, 2), 0.5, np.float32))
>>> poses.shape
(1, 3, 6)
"""

from ._native import (
    GPU_FEATURE,
    BackendError,
    CheckpointError,
    Context,
    ElevationMap,
    Engine,
    Kinematic,
    Plan,
    Planner,
    PlanningError,
    RobotState,
    Simulator,
    VertiformerError,
    __version__,
    collect,
    eval,
    merge,
)

__all__ = [
    "GPU_FEATURE",
    "BackendError",
    "CheckpointError",
    "Context",
    "ElevationMap",
    "Engine",
    "Kinematic",
    "Plan",
    "Planner",
    "PlanningError",
    "RobotState",
    "Simulator",
    "VertiformerError",
    "__version__",
    "collect",
    "eval",
    "merge",
]
