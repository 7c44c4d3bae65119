#!/usr/bin/env python3
"""An `eval` sweep that outgrows one machine, as Ray tasks: one task per shard `i/n` (trial
`j` of the sweep belongs to shard `j mod n`, as `vertiformer eval --shard i/n` splits it), the
shards' trials merged into the whole sweep's table as `eval --merge` does.

    python examples/python/ray_sweep.py --shards 8 --trials 10 --out sweep.json
    python examples/python/ray_sweep.py --address auto ...      # an existing Ray cluster
    RAY_ADDRESS=ray://head:10001 python examples/python/ray_sweep.py ...

Without Ray the same shards run anywhere one at a time (a Slurm array task, a Kubernetes
indexed Job's pod) and are merged afterwards:

    python examples/python/ray_sweep.py --shard $SLURM_ARRAY_TASK_ID/8 --out shard-$SLURM_ARRAY_TASK_ID.json
    python examples/python/ray_sweep.py --merge shard-0.json shard-1.json ... --out sweep.json
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Dict, List, Optional, Sequence

import vertiformer as vf


def run_shard(i: int, n: int, sweep: Dict[str, Any]) -> Dict[str, Any]:
    """Shard `i` of `n` of the sweep `sweep` (`vertiformer.eval`'s keyword arguments)."""
    return vf.eval(**sweep, shard=(i, n))


def ray_sweep(n: int, sweep: Dict[str, Any], cpus_per_task: float = 1.0) -> Dict[str, Any]:
    """The sweep as `n` Ray tasks on the cluster `ray.init` joined; the merged result."""
    import ray

    # A nested function travels to the workers by value; `vertiformer` is imported there.
    def shard(i: int) -> Dict[str, Any]:
        return vf.eval(**sweep, shard=(i, n))

    task = ray.remote(num_cpus=cpus_per_task)(shard)
    shards: List[Dict[str, Any]] = ray.get([task.remote(i) for i in range(n)])
    return vf.merge(shards)


def table(result: Dict[str, Any]) -> str:
    lines = ["controller        success  trials  rollover  stuck  timeout"]
    for r in result["summary"]:
        lines.append(f"{r['controller']:<16} {r['success']:>8} {r['trials']:>7} {r['rollover']:>9} "
                     f"{r['stuck']:>6} {r['timeout']:>8}")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--terrain", default="flat,rocks:1", help="eval's --terrain list")
    ap.add_argument("--controllers", default="pursuit,mppi-kinematic", help="eval's --controllers list")
    ap.add_argument("--trials", type=int, default=2, help="start/goal pairs per terrain")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--samples", type=int, default=1000, help="MPPI candidates K")
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--shards", type=int, default=4, help="Ray tasks")
    ap.add_argument("--address", help="Ray cluster address (default: RAY_ADDRESS, else a local cluster)")
    ap.add_argument("--num-cpus", type=int, help="CPUs of a local Ray cluster")
    ap.add_argument("--shard", help="run only shard i/n here, without Ray (Slurm array, k8s indexed Job)")
    ap.add_argument("--merge", nargs="+", help="merge shards' JSON files instead of running")
    ap.add_argument("--out", help="write the result as JSON")
    a = ap.parse_args(argv)
    sweep = dict(terrain=a.terrain, controllers=a.controllers, trials=a.trials, seed=a.seed,
                 params={"samples": a.samples}, time_limit=a.time_limit)
    if a.merge:
        result = vf.merge([json.load(open(f)) for f in a.merge])
    elif a.shard:
        i, n = (int(v) for v in a.shard.split("/"))
        result = run_shard(i, n, sweep)
    else:
        import ray

        ray.init(address=a.address, num_cpus=a.num_cpus)
        result = ray_sweep(a.shards, sweep)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(result, f)
    print(table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
