#!/usr/bin/env python3
"""Draws a run that `plan_loop.py --out RUN.npz` wrote: the terrain's heights, the last
cycle's candidates coloured by cost, the predicted nominal path, the driven path, start and
goal. Needs matplotlib (`pip install matplotlib`); without it, says so and exits 1.

    python examples/python/plot_run.py run.npz [--out run.png]
"""

from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence

import numpy as np


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="the .npz plan_loop.py --out wrote")
    ap.add_argument("--out", help="the picture (default: the run's name with .png)")
    a = ap.parse_args(argv)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("plot_run.py needs matplotlib: pip install matplotlib", file=sys.stderr)
        return 1
    r = np.load(a.run)
    h, res, (x0, y0) = r["heights"], float(r["resolution"]), r["origin"]
    rows, cols = h.shape
    extent = (x0 - res / 2, x0 + (cols - 0.5) * res, y0 - res / 2, y0 + (rows - 0.5) * res)
    fig, ax = plt.subplots(figsize=(7, 6))
    im = ax.imshow(h, origin="lower", extent=extent, cmap="terrain")
    fig.colorbar(im, ax=ax, label="height (m)")
    if "rollouts" in r.files and r["rollouts"].ndim == 3:
        costs = r["costs"]
        finite = np.isfinite(costs)
        order = np.argsort(np.where(finite, costs, np.inf))[::-1]
        lo, hi = np.nanpercentile(costs[finite], [1, 99]) if finite.any() else (0.0, 1.0)
        for k in order[-200:]:
            c = (min(max(costs[k], lo), hi) - lo) / max(hi - lo, 1e-9) if finite[k] else 1.0
            ax.plot(r["rollouts"][k, :, 0], r["rollouts"][k, :, 1], color=plt.cm.plasma(c), lw=0.4, alpha=0.5)
    d = r["driven"]
    ax.plot(d[:, 0], d[:, 1], "k-", lw=2, label="driven")
    if "nominal_poses" in r.files:
        ax.plot(r["nominal_poses"][:, 0], r["nominal_poses"][:, 1], "c--", lw=2, label="predicted")
    ax.plot(*d[0, :2], "go", label="start")
    ax.plot(*r["goal"], "r*", ms=14, label="goal")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=str(r["event"]), aspect="equal",
           xlim=extent[:2], ylim=extent[2:])
    ax.legend(loc="upper right")
    out = a.out or a.run.rsplit(".", 1)[0] + ".png"
    fig.savefig(out, dpi=120, bbox_inches="tight")
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
