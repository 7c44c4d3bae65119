"""Side by side on one GPU: ours (`vertiformer bench --backend gpu --json`) against the trainer's
PyTorch model (`weights/vertiformer_torch.py`) on CUDA: f32 eager, bf16 autocast and, where it
compiles, `torch.compile` (f32). Same sizes, batches and planning-cycle model work (one decode
of K candidates against a batch-1 context and N/P - 1 forwards at K), FKD, interleaved round by
round. One JSON object a line on stdout (`engine`, `size`, `what`, `median_ms`), a table on
stderr. Without CUDA (a rehearsal on a machine without a GPU) torch runs on the CPU and says so.

Usage: python3 torch_gpu.py --bin VERTIFORMER --paper PAPER.safetensors [--batch 1000]
       [--rounds 2] [--skip-paper-batch]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(ROOT, "benches", "reference"))
# The CPU side-by-side's helpers: the trainer's model, seeded inputs, timing, a cycle's work.
from run import cycle_work, inputs, load_reference  # noqa: E402
from run import median_ms as median_ms_sync  # noqa: E402


def median_ms(f, iters: int, warmup: int, device) -> float:
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    return median_ms_sync(f, iters, warmup, sync)


def ours(bin_path: str, weights: str, batch: int, iters: int, shared: bool = False) -> float:
    cmd = [bin_path, "bench", "--backend", "gpu", "--weights", weights, "--batch", str(batch),
           "--iters", str(iters), "--json"]
    if shared:
        cmd.append("--shared-context")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])["median_ms"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", required=True, help="the vertiformer binary")
    ap.add_argument("--paper", required=True, help="a paper-size checkpoint (vertiformer init)")
    ap.add_argument("--batch", type=int, default=1000, help="the large batch, and K of the cycle")
    ap.add_argument("--horizon", type=int, default=18, help="N of the planning cycle")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--skip-paper-batch", action="store_true",
                    help="paper size at batch 1 only (a rehearsal on a software adapter)")
    a = ap.parse_args()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    where = torch.cuda.get_device_name() if device.type == "cuda" else "CPU (no CUDA: rehearsal)"
    print(f"torch {torch.__version__} on {where}", file=sys.stderr)
    sizes = {"bundled": os.path.join(ROOT, "weights", "vertiformer-small.safetensors"),
             "paper": a.paper}
    models, compiled = {}, {}
    for name, path in sizes.items():
        m = load_reference(path).to(device).eval()
        models[name] = m
        try:
            compiled[name] = torch.compile(m)
        except Exception as e:  # noqa: BLE001 - report and go on without it
            print(f"torch.compile unavailable for {name}: {e}", file=sys.stderr)
    rows = {}

    def record(size, what, engine, ms):
        rows.setdefault((size, what), {}).setdefault(engine, []).append(ms)
        print(json.dumps({"engine": engine, "size": size, "what": what, "median_ms": ms}),
              flush=True)

    for _ in range(a.rounds):
        for size, path in sizes.items():
            model, cfg = models[size], models[size].cfg
            for batch in (1, a.batch):
                if size == "paper" and batch > 1 and a.skip_paper_batch:
                    continue
                iters, warm = (50, 5) if batch == 1 else (10, 3)
                what = f"batch {batch}"
                record(size, what, "ours", ours(a.bin, path, batch, iters))
                x = inputs(cfg, batch, device=device)
                with torch.inference_mode():
                    record(size, what, "torch f32",
                           median_ms(lambda: model(*x), iters, warm, device))
                    with torch.autocast(device.type, dtype=torch.bfloat16):
                        record(size, what, "torch bf16",
                               median_ms(lambda: model(*x), iters, warm, device))
                    if size in compiled:
                        try:
                            record(size, what, "torch compile",
                                   median_ms(lambda: compiled[size](*x), iters, warm, device))
                        except Exception as e:  # noqa: BLE001
                            print(f"torch.compile failed ({size}, {what}): {e}",
                                  file=sys.stderr)
                            del compiled[size]
            if size == "paper" and a.skip_paper_batch:
                continue
            k, chunks = a.batch, a.horizon // cfg["pred_len"]
            dec = ours(a.bin, path, k, 5, shared=True)
            fwd = ours(a.bin, path, k, 5)
            record(size, "cycle model work", "ours", dec + (chunks - 1) * fwd)
            x1, xk = inputs(cfg, 1, device=device), inputs(cfg, k, device=device)
            with torch.inference_mode():
                def cycle():
                    cycle_work(model, x1, xk, k, chunks)
                record(size, "cycle model work", "torch f32", median_ms(cycle, 3, 1, device))
                with torch.autocast(device.type, dtype=torch.bfloat16):
                    record(size, "cycle model work", "torch bf16",
                           median_ms(cycle, 3, 1, device))

    engines = ["ours", "torch f32", "torch bf16", "torch compile"]
    print(f"\n{a.rounds} interleaved rounds, medians; torch on {where}", file=sys.stderr)
    print("| size | what | " + " | ".join(engines) + " | ours vs torch f32 | ours vs bf16 |",
          file=sys.stderr)
    print("|---|---|" + "---|" * (len(engines) + 2), file=sys.stderr)
    for (size, what), by in rows.items():
        med = {e: statistics.median(v) for e, v in by.items()}
        cells = [f"{med[e]:.3f} ms" if e in med else "—" for e in engines]

        def vs(peer):
            return f"{med[peer] / med['ours']:.2f}×" if peer in med else "—"
        print(f"| {size} | {what} | " + " | ".join(cells) +
              f" | {vs('torch f32')} | {vs('torch bf16')} |", file=sys.stderr)


if __name__ == "__main__":
    main()
