"""Type stubs of the extension module `vertiformer._native` (re-exported by `vertiformer`)."""

from __future__ import annotations

import os
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, TypedDict, Union, final

import numpy as np
import numpy.typing as npt

_F32 = npt.NDArray[np.float32]
_PathLike = Union[str, "os.PathLike[str]"]
_PoseLike = Union[Sequence[float], npt.NDArray[Any]]

__all__ = [
    "VertiformerError", "CheckpointError", "BackendError", "PlanningError", "Engine", "Context",
    "ElevationMap", "RobotState", "Planner", "Plan", "Kinematic", "Simulator", "eval", "merge",
    "collect", "__version__", "GPU_FEATURE",
]

__version__: str
GPU_FEATURE: bool
"""Whether this build has the GPU backend (`backend="gpu"`, the resident planner)."""

class VertiformerError(Exception):
    """An error of the library that is not a bad argument (bad arguments are ValueError)."""

class CheckpointError(VertiformerError):
    """A file that is not a usable checkpoint or input file."""

class BackendError(VertiformerError):
    """The requested backend cannot run here."""

class PlanningError(VertiformerError):
    """Non-finite model outputs, no finite candidate cost, or no path."""

class _ModelConfig(TypedDict):
    d_model: int
    nhead: int
    dim_feedforward: int
    encoder_layers: int
    decoder_layers: int
    history_len: int
    pred_len: int
    patch_size: int

class _Stats(TypedDict):
    pose_diff_max: Optional[List[float]]
    action_mean: Optional[List[float]]
    action_std: Optional[List[float]]
    patch_mean: Optional[float]
    patch_std: Optional[float]

@final
class Context:
    """A batch of histories encoded by an engine (on the device for the GPU)."""

    @property
    def batch(self) -> int: ...

@final
class Engine:
    """A VertiFormer checkpoint on a backend (`cpu`, `gpu`, `auto`)."""

    @staticmethod
    def load(path: _PathLike, backend: str = "auto", heads: Optional[int] = None) -> Engine:
        """Loads a safetensors checkpoint (the reference's tensor names)."""
    @staticmethod
    def bundled(backend: str = "auto") -> Engine:
        """The bundled small model trained in simulation (weights/MODEL_CARD.md)."""
    @property
    def config(self) -> _ModelConfig: ...
    @property
    def stats(self) -> _Stats: ...
    @property
    def backend(self) -> str:
        """`cpu` or `gpu` (never `auto`)."""
    @property
    def adapter(self) -> str: ...
    @property
    def note(self) -> Optional[str]:
        """Why the backend differs from the one asked for."""
    def encode(self, patches: _F32, actions: _F32, poses: _F32) -> Context:
        """`patches [B, T, S, S]`, `actions [B, T, 2]`, `poses [B, T, 6]` (model units)."""
    def decode(
        self,
        ctx: Context,
        future_actions: Optional[_F32] = None,
        future_poses: Optional[_F32] = None,
        batch: Optional[int] = None,
    ) -> Tuple[_F32, _F32]:
        """`(pred_poses [B, P, 6], pred_actions [B, P, 2])`; the task follows from the futures."""
    def forward(
        self,
        patches: _F32,
        actions: _F32,
        poses: _F32,
        future_actions: Optional[_F32] = None,
        future_poses: Optional[_F32] = None,
        task: Optional[str] = None,
    ) -> Tuple[_F32, _F32]:
        """Encode and decode as `vertiformer infer`; `task` in `fkd`, `ikd`, `bc`, `all`."""

@final
class ElevationMap:
    """A gridded elevation map; `heights[r, c]` is at `origin + (c, r) * resolution`."""

    @staticmethod
    def from_array(
        heights: _F32,
        resolution: float,
        origin: Tuple[float, float] = ...,
        fill: str = "robot",
    ) -> ElevationMap: ...
    @staticmethod
    def load(
        path: _PathLike,
        resolution: float = 0.02,
        origin: Tuple[float, float] = ...,
        height_scale: float = 1.0,
        height_offset: float = 0.0,
    ) -> ElevationMap:
        """`.npy`, `.safetensors`, `.png` or `.bmp`."""
    @staticmethod
    def terrain(
        spec: str = ...,
        scale: float = ...,
        seed: int = 0,
        rock_height: float = ...,
        resolution: float = 0.02,
    ) -> ElevationMap:
        """A terrain as the CLI's `--terrain` names it (`world7`, `rocks:3`, `ramp:25`, ...);
        defaults: `spec="world7"`, `scale=1/32`, `rock_height=0.2` m."""
    def save(self, path: _PathLike) -> None: ...
    @property
    def name(self) -> str: ...
    @property
    def pairs(self) -> List[Tuple[Tuple[float, float], Tuple[float, float]]]:
        """Start/goal pairs `((x, y), (x, y))` of a built-in terrain."""
    @property
    def resolution(self) -> float: ...
    @property
    def origin(self) -> Tuple[float, float]: ...
    @property
    def shape(self) -> Tuple[int, int]:
        """`(rows, cols)`."""
    @property
    def bounds(self) -> Tuple[float, float, float, float]:
        """`(x_min, y_min, x_max, y_max)`."""
    @property
    def heights(self) -> _F32: ...
    def height_at(self, x: float, y: float, robot_z: float = 0.0) -> float: ...
    def contains(self, x: float, y: float) -> bool: ...

@final
class RobotState:
    """The pose and the last `T` steps (patches, actions, body-frame deltas), oldest first."""

    def __new__(
        cls,
        pose: _PoseLike,
        patches: _F32,
        actions: _F32,
        deltas: _F32,
        engine: Optional[Engine] = None,
    ) -> RobotState: ...
    @staticmethod
    def at_rest(
        map: ElevationMap,
        pose: _PoseLike,
        history_len: Optional[int] = None,
        patch_size: Optional[int] = None,
        engine: Optional[Engine] = None,
    ) -> RobotState:
        """Standing still at `pose` (6 numbers, or `(x, y, yaw)` on the ground), with `engine`'s
        history window (its T, S and patch geometry), else 6 steps of 16 x 16 centred patches."""
    def advanced(
        self, map: ElevationMap, pose: _PoseLike, action: Tuple[float, float]
    ) -> RobotState:
        """The window slid by one step: `action` drove the robot to `pose`."""
    @property
    def pose(self) -> _F32: ...
    @property
    def patches(self) -> _F32: ...
    @property
    def actions(self) -> _F32: ...
    @property
    def deltas(self) -> _F32: ...

@final
class Kinematic:
    """The analytic unicycle, level or with the terrain's attitude under the wheels."""

    def __new__(
        cls, dt: float = ..., terrain_attitude: bool = False, vehicle: str = "crawler"
    ) -> Kinematic:
        """`dt` defaults to the model's step, 1/3 s."""

class _CostWeights(TypedDict, total=False):
    goal: float
    terminal: float
    roll: float
    pitch: float
    clearance: float
    free_height: float
    off_map: float

_CostFn = Callable[[_F32, _F32], Union[npt.NDArray[np.floating[Any]], Sequence[float]]]
"""`cost(poses [K, N, 6], controls [K, N, 2]) -> costs [K]`, once per cycle."""

@final
class Plan:
    """One MPPI cycle's result."""

    @property
    def control(self) -> Tuple[float, float]: ...
    @property
    def nominal(self) -> _F32: ...
    @property
    def best(self) -> int: ...
    @property
    def best_cost(self) -> float: ...
    @property
    def costs(self) -> _F32: ...
    @property
    def effective_samples(self) -> float: ...
    @property
    def controls(self) -> Optional[_F32]:
        """`[K, N, 2]` with `keep_trajectories`."""
    @property
    def rollouts(self) -> Optional[_F32]:
        """`[K, N, 6]` with `keep_trajectories`."""
    @property
    def timing(self) -> Dict[str, float]: ...

@final
class Planner:
    """MPPI over an `Engine` (FKD) or a `Kinematic` model."""

    def __new__(
        cls,
        model: Union[Engine, Kinematic],
        map: ElevationMap,
        goal: Tuple[float, float],
        params: Optional[Dict[str, Any]] = None,
        cost: Union[None, _CostWeights, _CostFn] = None,
        residency: str = "auto",
        vehicle: str = "crawler",
        pose_scale: Optional[Sequence[float]] = None,
    ) -> Planner:
        """`params` keys: samples, horizon, lambda, sigma, u_min, u_max, seed, keep_trajectories."""
    def plan(self, state: RobotState) -> Plan: ...
    def predict(self, state: RobotState, controls: _F32) -> _F32:
        """Poses `[N, 6]` from `state` under `controls [N, 2]`."""
    def state_at_rest(self, pose: _PoseLike) -> RobotState: ...
    goal: Tuple[float, float]
    @property
    def nominal(self) -> _F32: ...
    @property
    def params(self) -> Dict[str, Any]: ...
    @property
    def residency(self) -> str: ...
    @property
    def window(self) -> Tuple[int, int]: ...

@final
class Simulator:
    """The rapier3d crawler, one model step (1/3 s) per `step`."""

    def __new__(
        cls,
        map: ElevationMap,
        start: Tuple[float, float, float],
        goal: Optional[Tuple[float, float]] = None,
        vehicle: str = "crawler",
        goal_tolerance: float = 0.2,
        time_limit: float = 60.0,
        history_len: Optional[int] = None,
        patch_size: Optional[int] = None,
        engine: Optional[Engine] = None,
    ) -> Simulator: ...
    def reset(self) -> RobotState: ...
    def step(self, control: Tuple[float, float]) -> Optional[str]:
        """The event after the step (`goal`, `rollover`, `stuck`, `off_map`, `timeout`) or None."""
    @property
    def state(self) -> RobotState: ...
    @property
    def pose(self) -> _F32: ...
    @property
    def driven(self) -> _F32: ...
    @property
    def time(self) -> float: ...
    @property
    def steps(self) -> int: ...
    @property
    def events(self) -> List[Tuple[int, float, str]]: ...
    @property
    def event(self) -> Optional[str]: ...

_ListArg = Union[str, Sequence[str]]

def eval(
    terrain: Optional[_ListArg] = None,
    controllers: Optional[_ListArg] = None,
    trials: int = 10,
    seed: int = 0,
    params: Optional[Dict[str, Any]] = None,
    engine: Optional[Engine] = None,
    vehicle: str = "crawler",
    time_limit: float = 60.0,
    scale: float = ...,
    rock_height: float = ...,
    shard: Optional[Tuple[int, int]] = None,
) -> Dict[str, List[Dict[str, Any]]]:
    """Closed-loop trials as `vertiformer eval --json`: `{"trials": [...], "summary": [...]}`
    (defaults: `scale=1/32`, `rock_height=0.2` m)."""

def merge(parts: Sequence[Union[Dict[str, Any], List[Dict[str, Any]]]]) -> Dict[str, List[Dict[str, Any]]]:
    """Shards of a sweep merged as `eval --merge`."""

def collect(
    terrain: Optional[_ListArg] = None,
    minutes: float = 1.0,
    seed: int = 0,
    patch_size: int = 16,
    patch: str = "look-ahead",
    vehicle: str = "crawler",
    cruise: Tuple[float, float] = ...,
    allow_test_worlds: bool = False,
    out: Optional[_PathLike] = None,
    log_stride: int = 4,
) -> Dict[str, Any]:
    """Training data as `vertiformer collect`: `{"report": {...}, "episodes": [...]}`
    (default `cruise=(0.5, 1.0)` m/s; poses and actions at `log_stride` samples per step)."""
