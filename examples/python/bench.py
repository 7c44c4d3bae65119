#!/usr/bin/env python3
"""What the Python door costs, side by side with Rust, on the bundled model:

1. `Planner.plan` at K candidates: a Python loop of cycles, each timed around the call
   (`wall`) against the time the library measured inside the same call (`Plan.timing
   ["total_ms"]`, Rust's clock around `Mppi::plan`): their difference is the binding's
   overhead (argument checks, releasing and taking the GIL, the result's arrays). With
   `--cli`, also `vertiformer plan --dynamics model` over the same K and horizon, its cycles'
   `mppi_ms` (another process: the robot moves, so the cycles differ a little).
2. `Engine.forward` at batch 1 (FKD), each call timed, against `vertiformer bench --batch 1
   --task fkd` (`--cli`): the median per call, the best of `--rounds` alternating rounds.

    python examples/python/bench.py --samples 1000 --cycles 20 --cli target/release/vertiformer
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time
from typing import Optional, Sequence

import numpy as np

import vertiformer as vf


def bench_plan(engine: vf.Engine, samples: int, cycles: int) -> dict:
    m = vf.ElevationMap.terrain("world7")
    (s, g) = m.pairs[0]
    p = vf.Planner(engine, m, g, params={"samples": samples})
    state = p.state_at_rest((s[0], s[1], math.atan2(g[1] - s[1], g[0] - s[0])))
    for _ in range(2):
        p.plan(state)
    wall, rust = [], []
    for _ in range(cycles):
        t = time.perf_counter()
        r = p.plan(state)
        wall.append((time.perf_counter() - t) * 1e3)
        rust.append(r.timing["total_ms"])
    over = [w - r for w, r in zip(wall, rust)]
    return {
        "samples": samples,
        "cycles": cycles,
        "python_wall_ms_median": statistics.median(wall),
        "rust_total_ms_median": statistics.median(rust),
        "overhead_ms_median": statistics.median(over),
        "overhead_ms_max": max(over),
        "overhead_percent": 100 * sum(over) / sum(rust),
    }


def bench_forward(engine: vf.Engine, iters: int) -> dict:
    c = engine.config
    T, P, S = c["history_len"], c["pred_len"], c["patch_size"]
    rng = np.random.default_rng(0)
    h = (
        rng.uniform(-1, 1, (1, T, S, S)).astype(np.float32),
        rng.normal(0, 1, (1, T, 2)).astype(np.float32),
        rng.normal(0, 1, (1, T, 6)).astype(np.float32),
    )
    fa = rng.normal(0, 1, (1, P, 2)).astype(np.float32)
    for _ in range(20):
        engine.forward(*h, future_actions=fa)
    times = []
    for _ in range(iters):
        t = time.perf_counter()
        engine.forward(*h, future_actions=fa)
        times.append((time.perf_counter() - t) * 1e3)
    return {"iters": iters, "python_median_ms": statistics.median(times), "python_min_ms": min(times)}


def cli_plan(exe: str, samples: int, cycles: int, backend: str) -> dict:
    out = subprocess.run(
        [exe, "plan", "--dynamics", "model", "--samples", str(samples), "--cycles", str(cycles + 2),
         "--backend", backend, "--json", "--out", "/tmp/vertiformer-bench-plan.png"],
        check=True, capture_output=True, text=True,
    ).stdout
    ms = [json.loads(line)["mppi_ms"] for line in out.splitlines() if line.strip()][2:]
    return {"cli_mppi_ms_median": statistics.median(ms), "cli_cycles": len(ms)}


def cli_forward(exe: str, iters: int, backend: str) -> dict:
    out = subprocess.run(
        [exe, "bench", "--batch", "1", "--task", "fkd", "--iters", str(iters), "--warmup", "20",
         "--backend", backend, "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    r = json.loads(out.strip().splitlines()[-1])
    return {"cli_median_ms": r["median_ms"], "cli_min_ms": r["min_ms"]}


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--cycles", type=int, default=20)
    ap.add_argument("--iters", type=int, default=2000, help="batch-1 forwards")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds of the forward comparison")
    ap.add_argument("--backend", default="cpu", choices=["cpu", "gpu", "auto"])
    ap.add_argument("--cli", help="the vertiformer binary, for the CLI's side")
    a = ap.parse_args(argv)
    engine = vf.Engine.bundled(backend=a.backend)
    plan = bench_plan(engine, a.samples, a.cycles)
    if a.cli:
        plan.update(cli_plan(a.cli, a.samples, a.cycles, a.backend))
    # Rounds alternate between the two sides, so that a neighbour's load lands on both; each
    # side keeps its best round's median.
    rounds = []
    for _ in range(a.rounds):
        r = bench_forward(engine, a.iters)
        if a.cli:
            r.update(cli_forward(a.cli, a.iters, a.backend))
        rounds.append(r)
    fwd = {"iters": a.iters, "rounds": a.rounds}
    for key in rounds[0]:
        if key != "iters":
            fwd[key] = min(r[key] for r in rounds)
    if a.cli:
        fwd["overhead_us_median"] = 1e3 * (fwd["python_median_ms"] - fwd["cli_median_ms"])
    print(json.dumps({"backend": engine.backend, "adapter": engine.adapter, "plan": plan, "forward": fwd}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
