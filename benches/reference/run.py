"""Side-by-side timing of the CPU path against the trainer's PyTorch model and ONNX Runtime.

One run, interleaved round by round so that the machine's drift hits every engine alike: ours
(`vertiformer bench --backend cpu --json`, f32 and, where the CPU has AVX512-BF16, bf16),
PyTorch f32 eager, PyTorch bf16 autocast and ONNX Runtime (CPU provider, all graph optimisations, no spinning threads), at batch 1 and 1000, the
bundled and the paper size, FKD (future actions given), plus the model work of one planning
cycle (one decode of K candidates against a batch-1 context and N/P - 1 forwards at batch K).
Prints the medians, the ratios, the CPU and the kernel family ours ran.

Run by `benches/reference/run.sh`, which makes the virtual environment (outside the
repository; never in CI). Usage: python run.py --bin target/release/vertiformer [--rounds 2]
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(ROOT, "weights"))
from vertiformer_torch import load_reference  # noqa: E402


def cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def inputs(cfg: dict, batch: int, seed: int = 0, device="cpu"):
    """Seeded FKD inputs in [-1, 1): patches, actions, poses, future actions."""
    g = torch.Generator().manual_seed(seed)
    t, p, s = cfg["history_len"], cfg["pred_len"], cfg["patch_size"]
    r = lambda *shape: (torch.rand(*shape, generator=g) * 2 - 1).to(device)  # noqa: E731
    return r(batch, t, s, s), r(batch, t, 2), r(batch, t, 6), r(batch, p, 2)


def cpu_times() -> tuple:
    """(steal, total) jiffies of all CPUs from /proc/stat, or None off Linux."""
    try:
        fields = [int(v) for v in open("/proc/stat").readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return fields[7], sum(fields)


def median_ms(f, iters: int, warmup: int, sync=lambda: None) -> float:
    """Median milliseconds of `f` after `warmup` calls; `sync` waits for the device."""
    for _ in range(warmup):
        f()
    sync()
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        f()
        sync()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def cycle_work(model, x1, xk, k: int, chunks: int):
    """The model work of one planning cycle: a decode of K candidates against the context of
    one history (`x1`), then N/P - 1 forwards at K (`xk`)."""
    mem = model.patch_encoder(model.encoder(*x1[:3]))
    qa = model.action_query(xk[3])
    qp = model.input_mask_poses.expand(k, -1, -1)
    model.decode(mem.expand(k, -1, -1), qa, qp)
    for _ in range(chunks - 1):
        model(*xk)


def ours(bin_path: str, weights: str, batch: int, iters: int, shared: bool = False,
         precision: str = "f32") -> dict:
    cmd = [bin_path, "bench", "--backend", "cpu", "--weights", weights, "--batch", str(batch),
           "--iters", str(iters), "--precision", precision, "--json"]
    if shared:
        cmd.append("--shared-context")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def export_onnx(model, cfg: dict, path: str, batch: int):
    """The FKD graph at a fixed batch. The decoder's masks are declared causal for the export
    (`tgt_is_causal`, `memory_is_causal`: they are, by construction), or `torch.export` stops at
    PyTorch's data-dependent check of whether they are."""
    names = ["patches", "actions", "poses", "future_actions"]
    dec = model.transformer_decoder
    plain = dec.forward
    dec.forward = lambda *args, **kw: plain(*args, **kw, tgt_is_causal=True,
                                            memory_is_causal=True)
    try:
        torch.onnx.export(model, inputs(cfg, batch), path, dynamo=True, opset_version=23,
                          input_names=names)
    finally:
        dec.forward = plain


def onnx_session(path: str, threads: int):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Spinning worker threads would keep cores busy into the engine timed after this one.
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", required=True, help="the vertiformer binary")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--samples", type=int, default=1000, help="K of the planning cycle")
    ap.add_argument("--horizon", type=int, default=18, help="N of the planning cycle")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    os.environ["RAYON_NUM_THREADS"] = str(a.threads)
    tmp = tempfile.mkdtemp(prefix="vertiformer-reference-")
    paper = os.path.join(tmp, "paper.safetensors")
    subprocess.run([a.bin, "init", "--preset", "paper", "--output", paper], check=True,
                   capture_output=True)
    sizes = {"bundled": os.path.join(ROOT, "weights", "vertiformer-small.safetensors"),
             "paper": paper}
    models, sessions = {}, {}
    for name, path in sizes.items():
        m = load_reference(path)
        models[name] = m
        for batch in (1, 1000):
            onnx_path = os.path.join(tmp, f"{name}-{batch}.onnx")
            export_onnx(m, m.cfg, onnx_path, batch)
            sessions[name, batch] = onnx_session(onnx_path, a.threads)
    info = subprocess.run([a.bin, "info"], capture_output=True, text=True).stdout
    kernels = next((l for l in info.splitlines() if l.startswith("CPU kernels")), "?")
    # Our bf16 products need AVX512-BF16; elsewhere the column stays empty.
    probe = subprocess.run([a.bin, "bench", "--backend", "cpu", "--batch", "1", "--iters", "1",
                            "--precision", "bf16", "--json"], capture_output=True, text=True)
    precisions = ["f32", "bf16"] if probe.returncode == 0 else ["f32"]
    label = {"f32": "ours", "bf16": "ours bf16"}

    rows = {}  # (size, what) -> engine -> [ms per round]
    before = cpu_times()
    def record(size, what, engine, ms):
        rows.setdefault((size, what), {}).setdefault(engine, []).append(ms)

    for rnd in range(a.rounds):
        for size, path in sizes.items():
            model = models[size]
            cfg = model.cfg
            for batch in (1, 1000):
                sess = sessions[size, batch]
                # Batch 1 takes milliseconds: 200 of them span a few seconds, so that a burst
                # of the VM's noise (single forwards here range over 5x) moves the median less.
                iters, warm = (200, 10) if batch == 1 else (5, 2)
                what = f"batch {batch}"
                for pr in precisions:
                    record(size, what, label[pr],
                           ours(a.bin, path, batch, iters, precision=pr)["median_ms"])
                x = inputs(cfg, batch)
                with torch.inference_mode():
                    record(size, what, "torch f32", median_ms(lambda: model(*x), iters, warm))
                    with torch.autocast("cpu", dtype=torch.bfloat16):
                        record(size, what, "torch bf16",
                               median_ms(lambda: model(*x), iters, warm))
                feed = {k: v.numpy() for k, v in
                        zip(["patches", "actions", "poses", "future_actions"], x)}
                record(size, what, "onnxruntime",
                       median_ms(lambda: sess.run(None, feed), iters, warm))
            # The model work of one planning cycle: one shared-context decode at K and
            # N/P - 1 forwards at K.
            k, chunks = a.samples, a.horizon // cfg["pred_len"]
            for pr in precisions:
                dec = ours(a.bin, path, k, 3, shared=True, precision=pr)["median_ms"]
                fwd = ours(a.bin, path, k, 3, precision=pr)["median_ms"]
                record(size, "cycle model work", label[pr], dec + (chunks - 1) * fwd)
            x1, xk = inputs(cfg, 1), inputs(cfg, k)
            with torch.inference_mode():
                def cycle():
                    cycle_work(model, x1, xk, k, chunks)
                record(size, "cycle model work", "torch f32", median_ms(cycle, 2, 1))
                with torch.autocast("cpu", dtype=torch.bfloat16):
                    record(size, "cycle model work", "torch bf16", median_ms(cycle, 2, 1))

    print(f"CPU: {cpu_name()}, {a.threads} threads; ours: {kernels}")
    after = cpu_times()
    if before and after and after[1] > before[1]:
        # A virtual machine's hypervisor running other guests on these cores: every engine's
        # times are then noisier than the interleaving can cancel.
        steal = (after[0] - before[0]) / (after[1] - before[1])
        print(f"steal time during the run: {100 * steal:.1f} % of the CPUs' time")
    print(f"torch {torch.__version__}, onnxruntime "
          f"{__import__('onnxruntime').__version__}; {a.rounds} interleaved rounds, medians\n")
    engines = ["ours", "ours bf16", "torch f32", "torch bf16", "onnxruntime"]
    print("| size | what | " + " | ".join(engines) +
          " | ours vs torch f32 | ours vs ORT | ours bf16 vs torch bf16 |")
    print("|---|---|" + "---|" * (len(engines) + 3))
    for (size, what), by in rows.items():
        med = {e: statistics.median(v) for e, v in by.items()}
        cells = [f"{med[e]:.2f} ms" if e in med else "—" for e in engines]

        def vs(peer, mine="ours"):
            return f"{med[peer] / med[mine]:.2f}×" if peer in med and mine in med else "—"
        print(f"| {size} | {what} | " + " | ".join(cells) + f" | {vs('torch f32')} | "
              f"{vs('onnxruntime')} | {vs('torch bf16', 'ours bf16')} |")


if __name__ == "__main__":
    main()
