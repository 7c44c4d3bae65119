#!/usr/bin/env python3
"""The README's planning loop in Python: MPPI over the bundled VertiFormer model drives the
simulated rock crawler from a terrain's start to its goal, with the candidates scored by a
cost written in NumPy (called once per cycle with all K candidates' poses).

    pip install ./python
    python examples/python/plan_loop.py                  # world7, K = 1000, until an event
    python examples/python/plan_loop.py --samples 200 --out run.npz
    python examples/python/plot_run.py run.npz           # the picture (matplotlib)

Each cycle plans from the simulated state (pose and history window), the first control runs
for one 1/3 s step in the simulator, and the run ends at the first event (`goal`, `rollover`,
`stuck`, `off_map`, `timeout`).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Optional, Sequence

import numpy as np

import vertiformer as vf


def numpy_cost(m: vf.ElevationMap, goal, clearance_body: float = 0.05):
    """A cost like the built-in one, in NumPy: distance to the goal per step and ten times at
    the end, |roll| and |pitch| at 5 per radian, terrain rising above `clearance_body` metres
    under the chassis centre at 500 per metre, 1000 per step off the map."""
    heights = m.heights
    x0, y0 = m.origin
    res = m.resolution
    rows, cols = m.shape

    def cost(poses: np.ndarray, controls: np.ndarray) -> np.ndarray:
        x, y, z = poses[..., 0], poses[..., 1], poses[..., 2]
        d = np.hypot(x - goal[0], y - goal[1])
        c = np.clip(np.rint((x - x0) / res).astype(np.int64), 0, cols - 1)
        r = np.clip(np.rint((y - y0) / res).astype(np.int64), 0, rows - 1)
        ground = np.nan_to_num(heights[r, c], nan=0.0)
        # The chassis centre sits about 0.1 m above the ground under it.
        rise = np.maximum(ground - (z - 0.1) - clearance_body, 0.0)
        off = (x < x0) | (y < y0) | (x > x0 + (cols - 1) * res) | (y > y0 + (rows - 1) * res)
        per_step = d + 5.0 * (np.abs(poses[..., 3]) + np.abs(poses[..., 4])) + 500.0 * rise + 1000.0 * off
        return (per_step.sum(axis=1) + 10.0 * d[:, -1]).astype(np.float32)

    return cost


def run(
    terrain: str = "world7",
    samples: int = 1000,
    backend: str = "auto",
    cycles: int = 180,
    seed: int = 0,
    builtin_cost: bool = False,
    out: Optional[str] = None,
    quiet: bool = False,
) -> str:
    """Drives one run; returns its event."""
    engine = vf.Engine.bundled(backend=backend)
    m = vf.ElevationMap.terrain(terrain, seed=seed)
    (sx, sy), goal = m.pairs[0]
    yaw = math.atan2(goal[1] - sy, goal[0] - sx)
    # The simulator keeps the history window the model reads (its T, S and patch geometry).
    sim = vf.Simulator(m, (sx, sy, yaw), goal=goal, time_limit=cycles / 3.0 - 1e-3,
                       engine=engine, goal_tolerance=0.15)
    planner = vf.Planner(
        engine, m, goal,
        params={"samples": samples, "seed": seed, "keep_trajectories": out is not None},
        cost=None if builtin_cost else numpy_cost(m, goal),
    )
    if not quiet:
        print(f"planning on {m.name}: K = {samples}, {engine.backend} on {engine.adapter}, "
              f"from ({sx:.2f}, {sy:.2f}) to ({goal[0]:.2f}, {goal[1]:.2f})", file=sys.stderr)
    event, plan = None, None
    while event is None:
        t = time.perf_counter()
        plan = planner.plan(sim.state)
        ms = (time.perf_counter() - t) * 1e3
        event = sim.step(plan.control)
        x, y = sim.pose[:2]
        if not quiet:
            print(f"cycle {sim.steps - 1:3}: control ({plan.control[0]:+.3f} m/s, {plan.control[1]:+.3f} rad/s), "
                  f"best cost {plan.best_cost:9.3f}, {ms:7.1f} ms, at ({x:+.2f}, {y:+.2f}), "
                  f"{math.hypot(x - goal[0], y - goal[1]):.2f} m to go")
    if not quiet:
        print(f"{event} after {sim.steps} cycles ({sim.time:.1f} s simulated)", file=sys.stderr)
    if out is not None and plan is not None and plan.rollouts is not None:
        np.savez_compressed(
            out, heights=m.heights, resolution=m.resolution, origin=np.array(m.origin),
            driven=sim.driven, goal=np.array(goal), rollouts=plan.rollouts, costs=plan.costs,
            nominal_poses=planner.predict(sim.state, plan.nominal), event=event,
        )
        if not quiet:
            print(f"wrote {out}", file=sys.stderr)
    return event


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--terrain", default="world7", help="a --terrain name: world7, rocks:3, ramp:20, ...")
    ap.add_argument("--samples", type=int, default=1000, help="MPPI candidates K")
    ap.add_argument("--backend", default="auto", choices=["auto", "cpu", "gpu"])
    ap.add_argument("--cycles", type=int, default=180, help="planning cycles before a timeout")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--builtin-cost", action="store_true", help="the library's cost instead of the NumPy one")
    ap.add_argument("--out", help="write the run (map, driven poses, last candidates) to this .npz")
    a = ap.parse_args(argv)
    event = run(a.terrain, a.samples, a.backend, a.cycles, a.seed, a.builtin_cost, a.out)
    return 0 if event == "goal" else 1


if __name__ == "__main__":
    sys.exit(main())
