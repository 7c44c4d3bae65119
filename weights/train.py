#!/usr/bin/env python3
"""Train VertiFormer on data from `vertiformer collect`, and keep the trainer and the engine in step.

    python weights/train.py check-reference          # our PyTorch model reproduces the official goldens
    python weights/train.py export-parity            # tiny checkpoint + its float64 outputs (committed)
    python weights/train.py train --data DIR --out weights/vertiformer-small.safetensors [...]
    python weights/train.py ridge --data DIR --heldout DIR   # a linear baseline for the card

Runs in a virtual environment with `pip install -r weights/requirements.txt`, never in CI. The model
is `weights/vertiformer_torch.py` (reference `state_dict` names, docs/SPEC.md §1–5).

Data (`collect --out DIR`): safetensors shards `DIR/*.safetensors`, each holding episodes of N model
steps logged at s samples per step (metadata `vertiformer.sampling` `{"stride": s, ...}`; absent: 1)
as `<episode>.poses [s(N−1)+1, 6]` (absolute x, y, z, roll, pitch, yaw at every log sample, REP
103), `<episode>.actions [s(N−1)+1, 2]` (the command applied from sample i to sample i + 1: linear
m/s, angular rad/s) and `<episode>.patches [N, S, S]` (cut at step k, log sample s·k, with the
planner's PatchSpec, relative height clipped to ±0.5 m and divided by 0.5), with metadata
`vertiformer.episodes` (a JSON list of objects with `name` and `terrain`) and `vertiformer.patch`
(the patches' geometry, the same in every shard; the checkpoint carries it so that the planner cuts
what the model saw), and `DIR/stats.json` (the `vertiformer.stats` object over the whole set).

Steps (`--average a`, src/model/sampling.rs, docs/SPEC.md §6): the delta into step k is the mean of
the a one-step deltas ending at log samples s·k, s·k − 1, …; the action leaving step k the mean of
the commands at samples s·k + s − 1, s·k + s − 2, … (a = 1: snapshots; a = 8 at s = 4: the
reference's 7-sample smoothing of its 10 Hz log, at our 1/3 s step). Before the log's start the
robot is at rest. The checkpoint records `vertiformer.sampling` `{"stride": s, "average": a}` so
that the planner builds its history the same way.

Training sample with newest history step i (the planner's convention, src/planner/state.rs):
history slot j = i−T+1..i holds (patch at step j, action into step j, delta into step j); the
future actions are those leaving steps i..i+P−1 and the future pose deltas those into steps
i+1..i+P. Deltas are body-frame as `Pose::delta_to` (yaw wrapped). With `--objective masked` (the default) each sample
draws its task (FKD: future poses masked; IKD: future actions masked; BC: both), and the loss is
the MSE of what was masked, in model units (SPEC §6), temporal mean then batch mean. With
`--objective reference` (the official recipe, ../shared/TRAINING_NOTES.md) one coin per batch picks
FKD or IKD for all its samples, both MSEs count in every batch, BC is never trained (zero-shot) and
the dropout is the reference's 0.3 (0.4 on the positional encoding). The validation loss is the
masked one in both, so the two variants' numbers compare.

Sized queries (`--sized-queries`, the default): the decoder's future actions and poses pass a
bias-free Linear and an RMSNorm, which in the usual range keep only their direction (a 2-vector
action then says its turn-to-speed ratio, not its speed). Training feeds them at
`vertiformer_torch.QUERY_SCALE` = sqrt(float32 eps), where the RMSNorm's eps keeps their size, and
the export folds that scale into the weights and the statistics: the file is a plain reference
model (`check_export` verifies it after writing).
"""

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import torch
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from vertiformer_torch import (  # noqa: E402
    CONFIG_KEY, QUERY_SCALE, VertiFormer, fold_query_scale, load_reference, metadata,
    state_for_export,
)

HERE = os.path.dirname(os.path.abspath(__file__))
FIXTURES = os.path.join(HERE, "fixtures")


# ---------------------------------------------------------------------------------------------
# Parity with the reference and with the Rust engine


def check_reference(args) -> None:
    """Loads the official checkpoint into our definition and compares with the official goldens
    (float64 both sides): any difference is a bug in vertiformer_torch.py."""
    from safetensors.torch import load_file

    model = load_reference(os.path.join(FIXTURES, "official_small_weights.safetensors")).double()
    g = load_file(os.path.join(FIXTURES, "official_small_golden.safetensors"))
    inputs = [g[k].double() for k in ("patches", "actions", "poses")]
    worst = 0.0
    with torch.no_grad():
        for task, fa, fp in tasks(g["future_actions"].double(), g["future_poses"].double()):
            poses, actions = model(*inputs, fa, fp)
            for name, got in (("pred_poses", poses), ("pred_actions", actions)):
                want = g[f"{task}.{name}"]
                err = (got - want).abs().max().item()
                rel = ((got - want).norm() / want.norm()).item()
                worst = max(worst, rel)
                print(f"{task:3} {name:12} max abs {err:.2e}, rel L2 {rel:.2e}")
    # Both sides are float64 evaluations of the same function: agreement to rounding.
    if worst > 1e-10:
        raise SystemExit(f"our PyTorch model differs from the reference: rel L2 {worst:.2e}")
    print("our PyTorch definition reproduces the official goldens")


def tasks(fa, fp):
    return [("fkd", fa, None), ("ikd", None, fp), ("bc", None, None), ("all", fa, fp)]


TINY = {
    "d_model": 32, "nhead": 4, "dim_feedforward": 48, "encoder_layers": 2, "decoder_layers": 2,
    "history_len": 6, "pred_len": 3, "patch_size": 8, "pos_encoding": "sinusoidal",
}


def export_parity(args) -> None:
    """A tiny seeded checkpoint with non-trivial parameters and its float64 outputs on fixed
    inputs: `fixtures/trainer_tiny.safetensors` and `fixtures/trainer_tiny_golden.safetensors`,
    which tests/trainer_parity.rs checks the engine against (CI has no torch)."""
    from safetensors.torch import save_file

    torch.manual_seed(args.seed)
    model = VertiFormer(TINY)
    with torch.no_grad():
        # Default inits leave norms at 1 and biases near 0: perturb every tensor so a wrong
        # name, transpose or missing term changes the outputs.
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    model.eval()
    stats = {"pose_diff_max": [0.2, 0.05, 0.03, 0.05, 0.05, 0.3], "action_mean": [0.4, 0.0],
             "action_std": [0.3, 0.5], "patch_mean": 0.01, "patch_std": 0.3}
    save_file(state_for_export(model), os.path.join(FIXTURES, "trainer_tiny.safetensors"),
              metadata=metadata(model, stats))
    b, t, p, s = 3, TINY["history_len"], TINY["pred_len"], TINY["patch_size"]
    gen = torch.Generator().manual_seed(args.seed + 1)
    inputs = {
        "patches": torch.randn(b, t, s, s, generator=gen),
        "actions": torch.randn(b, t, 2, generator=gen),
        "poses": torch.randn(b, t, 6, generator=gen),
        "future_actions": torch.randn(b, p, 2, generator=gen),
        "future_poses": torch.randn(b, p, 6, generator=gen),
    }
    out = dict(inputs)
    double = model.double()
    with torch.no_grad():
        for task, fa, fp in tasks(inputs["future_actions"], inputs["future_poses"]):
            poses, actions = double(
                *(inputs[k].double() for k in ("patches", "actions", "poses")),
                None if fa is None else fa.double(), None if fp is None else fp.double())
            out[f"{task}.pred_poses"] = poses
            out[f"{task}.pred_actions"] = actions
    save_file(out, os.path.join(FIXTURES, "trainer_tiny_golden.safetensors"),
              metadata={"note": "inputs float32; outputs float64 from weights/train.py export-parity"})
    print("wrote fixtures/trainer_tiny.safetensors and fixtures/trainer_tiny_golden.safetensors")


# ---------------------------------------------------------------------------------------------
# Data


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def body_delta(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Body-frame deltas from poses `a` to poses `b` (`[..., 6]` each, as `Pose::delta_to`)."""
    d = b - a
    c, s = np.cos(a[..., 5]), np.sin(a[..., 5])
    out = d.copy()
    out[..., 0] = c * d[..., 0] + s * d[..., 1]
    out[..., 1] = -s * d[..., 0] + c * d[..., 1]
    out[..., 5] = wrap(d[..., 5])
    return out


def step_series(e, average: int):
    """Episode `e`'s steps as src/model/sampling.rs averages them: `D[k]` the delta into step k
    (zero at step 0) and `A[k + 1]` the action leaving step k (`A[0]`, into step 0: at rest)."""
    s, poses, cmds = e["stride"], e["poses"], e["actions"]
    m = len(poses)
    n = (m - 1) // s + 1
    back = np.arange(average)[None, :]
    ends = s * np.arange(n)[:, None] - back
    at = lambda i: poses[np.clip(i, 0, m - 1)]  # noqa: E731
    d = body_delta(at(ends - s), at(ends)).mean(1)
    last = s * np.arange(-1, n)[:, None] + s - 1 - back
    u = np.where((last < 0)[..., None], 0.0, cmds[np.clip(last, 0, m - 1)])
    return d, u.mean(1).astype(np.float32)


def check_average(args, stride: int) -> None:
    """Refuses to average a log of one sample per step (data collected before `--log-stride`):
    `--average 8` would then average eight steps, not one step's samples."""
    if args.average < 1:
        raise SystemExit(f"--average {args.average}: at least 1")
    if args.average > 1 and stride == 1:
        raise SystemExit(f"{args.data}: logged one sample per step (no vertiformer.sampling): "
                         f"--average {args.average} would average {args.average} steps; train "
                         "with --average 1 or collect again (collect logs 4 samples a step)")


def averaged_stats(eps, stats, average: int):
    """`stats` with `pose_diff_max` and the action moments taken over the averaged steps (as
    `Dataset::stats` takes them over snapshots: the 99.9th percentile of each |delta|)."""
    if average == 1:
        return stats
    ds, us = zip(*(step_series(e, average) for e in eps))
    d = np.abs(np.concatenate([x[1:] for x in ds]))
    u = np.concatenate([x[1:] for x in us]).astype(np.float64)
    out = dict(stats)
    out["pose_diff_max"] = [max(float(np.quantile(d[:, c], 0.999, method="nearest")), 1e-4)
                            for c in range(6)]
    out["action_mean"] = u.mean(0).tolist()
    out["action_std"] = np.maximum(u.std(0), 1e-4).tolist()
    return out


# What `collect` cut before shards carried `vertiformer.patch` (src/collect/dataset.rs).
CENTRED_PATCH = json.dumps({"length": 0.8, "width": 0.32, "offset": 0.0, "clip": 0.5,
                            "axes": "rows_forward"})


def load_episodes(folder: str):
    """The episodes, the statistics and the `vertiformer.patch` JSON of a `collect` folder."""
    from safetensors import safe_open

    eps, patch, stride = [], None, None
    shards = sorted(f for f in os.listdir(folder) if f.endswith(".safetensors"))
    if not shards:
        raise SystemExit(f"{folder}: no .safetensors shards")
    for shard in shards:
        path = os.path.join(folder, shard)
        with safe_open(path, "np") as f:
            listed = json.loads(f.metadata().get("vertiformer.episodes", "[]"))
            geometry = f.metadata().get("vertiformer.patch", CENTRED_PATCH)
            if patch is not None and json.loads(geometry) != json.loads(patch):
                raise SystemExit(f"{path}: vertiformer.patch {geometry} differs from the first "
                                 f"shard's {patch}: patches of two geometries cannot train one model")
            patch = geometry
            s = json.loads(f.metadata().get("vertiformer.sampling", '{"stride": 1}'))["stride"]
            if stride is not None and s != stride:
                raise SystemExit(f"{path}: logged at {s} samples per step, the first shard at "
                                 f"{stride}: one dataset holds one log rate")
            stride = s
            for e in listed:
                name = e["name"]
                eps.append({
                    "name": f"{shard}/{name}",
                    "terrain": e.get("terrain", name),
                    "stride": s,
                    "poses": f.get_tensor(f"{name}.poses").astype(np.float64),
                    "actions": f.get_tensor(f"{name}.actions").astype(np.float32),
                    "patches": f.get_tensor(f"{name}.patches").astype(np.float32),
                })
    with open(os.path.join(folder, "stats.json")) as fh:
        stats = json.load(fh)
    return eps, stats, patch, stride


def windows(eps, t: int, p: int, rest_starts: bool = False, average: int = 1):
    """Every training sample of every episode: history, futures, targets (physical units).

    With `rest_starts`, also the `t` windows whose newest pose is one of the first `t` poses,
    the steps before pose 0 filled as the planner's `HistoryWindow::at_rest` fills them (the
    patch at pose 0, no action, no motion): an episode starts at rest, as a trial does, and
    without them the model never sees a history at rest followed by driving off."""
    cols = {k: [] for k in ("patches", "actions", "poses", "fa", "fp")}
    for e in eps:
        d, a = step_series(e, average)  # d[k] into step k, a[k + 1] leaving step k
        n = len(d)
        first = 0 if rest_starts else t
        for i in range(first, n - p):
            hist = range(i - t + 1, i + 1)
            cols["patches"].append(e["patches"][[max(j, 0) for j in hist]])
            cols["actions"].append(np.stack([
                a[j] if j >= 0 else np.zeros(2, np.float32) for j in hist]))
            cols["poses"].append(np.stack([d[j] if j >= 0 else np.zeros(6) for j in hist]))
            cols["fa"].append(a[i + 1:i + 1 + p])
            cols["fp"].append(d[i + 1:i + 1 + p])
    return {k: np.stack(v).astype(np.float32) for k, v in cols.items()}


def normalise(w, stats):
    pdm = np.asarray(stats["pose_diff_max"], np.float32)
    am, asd = np.asarray(stats["action_mean"], np.float32), np.asarray(stats["action_std"], np.float32)
    pm, ps = np.float32(stats["patch_mean"]), np.float32(stats["patch_std"])
    return {
        "patches": (w["patches"] - pm) / ps,
        "actions": (w["actions"] - am) / asd,
        "poses": w["poses"] / pdm,
        "fa": (w["fa"] - am) / asd,
        "fp": w["fp"] / pdm,
    }


def split(eps, val_share: float, seed: int):
    """Validation = whole terrains (and so whole episodes) the training never sees."""
    terrains = sorted({e["terrain"] for e in eps})
    rng = np.random.default_rng(seed)
    rng.shuffle(terrains)
    n_val = max(1, int(round(val_share * len(terrains))))
    val = set(terrains[:n_val])
    return [e for e in eps if e["terrain"] not in val], [e for e in eps if e["terrain"] in val]


# ---------------------------------------------------------------------------------------------
# Training


def masked_forward(model: VertiFormer, b: dict, mask_a: torch.Tensor, mask_p: torch.Tensor):
    """The forward with a per-sample choice of masked futures (the batched form of SPEC §4)."""
    n = b["patches"].shape[0]
    memory = model.patch_encoder(model.encoder(b["patches"], b["actions"], b["poses"]))
    qa = torch.where(mask_a[:, None, None], model.input_mask_actions.expand(n, -1, -1),
                     model.action_query(b["fa"]))
    qp = torch.where(mask_p[:, None, None], model.input_mask_poses.expand(n, -1, -1),
                     model.pose_query(b["fp"]))
    return model.decode(memory, qa, qp)


def task_masks(n: int, probs, gen: torch.Generator):
    """Per sample: 0 FKD (poses masked), 1 IKD (actions masked), 2 BC (both)."""
    task = torch.multinomial(torch.tensor(probs), n, replacement=True, generator=gen)
    return task != 0, task != 1  # mask_actions, mask_poses


def reference_masks(n: int, gen: torch.Generator):
    """The reference's objective: one coin per batch, FKD (poses masked) or IKD (actions
    masked) for every sample of it; BC is never trained (zero-shot)."""
    fkd = bool(torch.randint(0, 2, (1,), generator=gen).item() == 0)
    full = torch.ones(n, dtype=torch.bool)
    return (~full, full) if fkd else (full, ~full)  # mask_actions, mask_poses


def loss_of(model, b, mask_a, mask_p, both_terms: bool = False, pose_weight: float = 1.0):
    """(loss, pose term, action term). Per-sample masking: only what was masked is a target,
    each term the batch mean over the samples that had it. `both_terms` (the reference): both
    MSEs over every sample, whatever was masked. The loss weighs the pose term by
    `pose_weight` (the returned terms are unweighted)."""
    pred_p, pred_a = masked_forward(model, b, mask_a, mask_p)
    lp = ((pred_p - b["fp"]) ** 2).mean(dim=(1, 2))  # temporal (and component) mean
    la = ((pred_a - b["fa"]) ** 2).mean(dim=(1, 2))
    if both_terms:
        return pose_weight * lp.mean() + la.mean(), lp.mean(), la.mean()
    term = lambda l, m: (l * m).sum() / m.sum().clamp(min=1)  # noqa: E731
    tp, ta = term(lp, mask_p.float()), term(la, mask_a.float())
    return pose_weight * tp + ta, tp, ta


def batches(data: dict, size: int, gen: torch.Generator | None):
    n = data["patches"].shape[0]
    order = torch.randperm(n, generator=gen) if gen is not None else torch.arange(n)
    for s in range(0, n, size):
        idx = order[s:s + size]
        yield {k: v[idx] for k, v in data.items()}


def train(args) -> None:
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    eps, stats, patch, stride = load_episodes(args.data)
    check_average(args, stride)
    stats = averaged_stats(eps, stats, args.average)
    tr_eps, va_eps = split(eps, args.val_share, args.seed)
    cfg = {"d_model": args.d_model, "nhead": args.nhead, "dim_feedforward": args.ff,
           "encoder_layers": args.encoder_layers, "decoder_layers": args.decoder_layers,
           "history_len": 6, "pred_len": 3, "patch_size": args.patch_size,
           "pos_encoding": "sinusoidal"}
    t, p = cfg["history_len"], cfg["pred_len"]
    to_t = lambda w: {k: torch.from_numpy(v) for k, v in normalise(w, stats).items()}  # noqa: E731
    rest = args.rest_starts
    tr = to_t(windows(tr_eps, t, p, rest, args.average))
    va = to_t(windows(va_eps, t, p, rest, args.average))
    print(f"{len(tr_eps)} training episodes ({tr['patches'].shape[0]} samples), "
          f"{len(va_eps)} validation episodes ({va['patches'].shape[0]} samples) on unseen terrain")
    reference = args.objective == "reference"
    if reference:  # the reference's dropout unless given
        args.dropout = 0.3 if args.dropout is None else args.dropout
        args.pos_dropout = 0.4 if args.pos_dropout is None else args.pos_dropout
    else:
        args.dropout = 0.1 if args.dropout is None else args.dropout
        args.pos_dropout = 0.1 if args.pos_dropout is None else args.pos_dropout
    model = VertiFormer(cfg, dropout=args.dropout, pos_dropout=args.pos_dropout,
                        query_scale=QUERY_SCALE if args.sized_queries else 1.0)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, betas=(0.9, 0.95), eps=1e-6,
                            weight_decay=args.weight_decay)
    steps = args.epochs * math.ceil(tr["patches"].shape[0] / args.batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    gen = torch.Generator().manual_seed(args.seed)
    val_gen = torch.Generator().manual_seed(args.seed + 7)
    va_masks = task_masks(va["patches"].shape[0], args.task_probs, val_gen)
    log = {"step": [], "train": [], "val": [], "val_fkd": [], "val_ikd": [], "epoch_s": []}
    start = time.time()
    step = 0
    for epoch in range(args.epochs):
        t0 = time.time()
        model.train()
        for b in batches(tr, args.batch, gen):
            n = b["patches"].shape[0]
            if reference:
                ma, mp = reference_masks(n, gen)
            else:
                ma, mp = task_masks(n, args.task_probs, gen)
            loss, _, _ = loss_of(model, b, ma, mp, both_terms=reference, pose_weight=args.pose_weight)
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            step += 1
            log["step"].append(step)
            log["train"].append(loss.item())
        model.eval()
        with torch.no_grad():
            vl, vp, vaa = [], [], []
            for s in range(0, va["patches"].shape[0], 2048):
                b = {k: v[s:s + 2048] for k, v in va.items()}
                m = (va_masks[0][s:s + 2048], va_masks[1][s:s + 2048])
                l, lp, la = loss_of(model, b, *m)
                vl.append(l.item()); vp.append(lp.item()); vaa.append(la.item())
        log["val"].append((step, float(np.mean(vl))))
        log["val_fkd"].append(float(np.mean(vp)))
        log["val_ikd"].append(float(np.mean(vaa)))
        log["epoch_s"].append(time.time() - t0)
        print(f"epoch {epoch + 1}/{args.epochs}: train {np.mean(log['train'][-50:]):.4f}, "
              f"val {log['val'][-1][1]:.4f} (poses {log['val_fkd'][-1]:.4f}, actions "
              f"{log['val_ikd'][-1]:.4f}), {time.time() - t0:.0f} s", flush=True)
        if time.time() - start > args.max_minutes * 60:
            print(f"stopping: {args.max_minutes} min wall-time budget")
            break
    model.eval()
    from safetensors.torch import save_file

    state, out_stats = fold_query_scale(model, stats)
    meta = metadata(model, out_stats)
    meta["vertiformer.patch"] = patch
    meta["vertiformer.sampling"] = json.dumps({"stride": stride, "average": args.average})
    meta["vertiformer.training"] = json.dumps({
        "steps": step, "epochs_run": len(log["epoch_s"]), "wall_s": time.time() - start,
        "seed": args.seed, "data": os.path.basename(os.path.normpath(args.data)),
        "train_episodes": len(tr_eps),
        "val_episodes": len(va_eps), "val_terrains": sorted({e["terrain"] for e in va_eps}),
        "objective": args.objective, "average": args.average, "pose_weight": args.pose_weight,
        "task_probs": args.task_probs if not reference else None,
        "dropout": args.dropout, "pos_dropout": args.pos_dropout, "lr": args.lr,
        "query_scale": model.query_scale,
    })
    save_file(state, args.out, metadata=meta)
    check_export(model, args.out, {k: v[:256] for k, v in va.items()})
    with open(args.out + ".log.json", "w") as fh:
        json.dump(log, fh)
    plot(log, args.out.replace(".safetensors", "-loss.png"))
    print(f"wrote {args.out} after {step} steps, {time.time() - start:.0f} s")


def check_export(model: VertiFormer, path: str, b: dict) -> None:
    """The written file, loaded as a reference model (scale 1) and fed inputs in its units (the
    training units times the query scale), gives the trained model's outputs times that scale."""
    c = model.query_scale
    ref = load_reference(path)
    with torch.no_grad():
        for task, fa, fp in tasks(b["fa"], b["fp"]):
            want = model(b["patches"], b["actions"], b["poses"], fa, fp)
            got = ref(b["patches"], b["actions"] * c, b["poses"] * c,
                      None if fa is None else fa * c, None if fp is None else fp * c)
            for name, w, g in zip(("poses", "actions"), want, got):
                rel = ((g - w * c).norm() / (w * c).norm()).item()
                # float32 both sides, the same function with the scale moved: rounding only.
                if not rel < 1e-4:
                    raise SystemExit(f"{path}: exported {task} {name} differ, rel L2 {rel:.2e}")
    print(f"checked {path}: the exported reference model matches the trained one")


def ridge(args) -> None:
    """A linear baseline: ridge regression from every normalised input (history patches, actions
    and deltas, future actions) to the future deltas, fitted on `--data` and scored on
    `--heldout` with `vertiformer accuracy`'s per-step error rate (Σ|error| / Σ|true| per axis
    and step, averaged over the steps)."""
    eps, stats, patch, stride = load_episodes(args.data)
    held, _, held_patch, held_stride = load_episodes(args.heldout)
    if json.loads(patch) != json.loads(held_patch):
        raise SystemExit(f"--heldout: patches cut as {held_patch}, --data as {patch}")
    check_average(args, stride)
    if args.average > 1 and held_stride != stride:
        raise SystemExit(f"--heldout: logged at {held_stride} samples per step, --data at {stride}")
    stats = averaged_stats(eps, stats, args.average)
    t, p = 6, 3

    def design(w):
        n = w["patches"].shape[0]
        cols = [np.ones((n, 1)), w["poses"].reshape(n, -1), w["actions"].reshape(n, -1),
                w["fa"].reshape(n, -1), w["patches"].reshape(n, -1)]
        return np.concatenate(cols, 1).astype(np.float64), w["fp"].reshape(n, -1)

    x, y = design(normalise(windows(eps, t, p, average=args.average), stats))
    coef = np.linalg.solve(x.T @ x + 1e-2 * np.eye(x.shape[1]), x.T @ y)
    xh, yh = design(normalise(windows(held, t, p, average=args.average), stats))
    pdm = np.asarray(stats["pose_diff_max"])
    pred, true = (xh @ coef).reshape(-1, p, 6) * pdm, yh.reshape(-1, p, 6) * pdm
    rate = (np.abs(pred - true).sum(0) / np.abs(true).sum(0)).mean(0)
    print(f"ridge on {xh.shape[0]} held-out windows: FKD error rate {rate[:3].mean():.3f} "
          f"(X, Y, Z {rate[0]:.3f}, {rate[1]:.3f}, {rate[2]:.3f}; roll, pitch, yaw "
          f"{rate[3]:.3f}, {rate[4]:.3f}, {rate[5]:.3f})")


def plot(log, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    w = 25
    tr = np.convolve(log["train"], np.ones(w) / w, mode="valid") if len(log["train"]) > w else log["train"]
    ax.plot(np.arange(len(tr)) + 1, tr, label="train (moving mean of 25 steps)")
    ax.plot([s for s, _ in log["val"]], [v for _, v in log["val"]], "o-", label="validation (unseen terrain)")
    ax.set_xlabel("step"); ax.set_ylabel("MSE of the masked modality (model units)")
    ax.set_yscale("log"); ax.legend(); ax.grid(alpha=0.3)
    fig.tight_layout(); fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("check-reference")
    e = sub.add_parser("export-parity")
    e.add_argument("--seed", type=int, default=11)
    t = sub.add_parser("train")
    t.add_argument("--data", required=True)
    t.add_argument("--out", default=os.path.join(HERE, "vertiformer-small.safetensors"))
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--d-model", type=int, default=128)
    t.add_argument("--nhead", type=int, default=4)
    t.add_argument("--ff", type=int, default=256)
    t.add_argument("--encoder-layers", type=int, default=4)
    t.add_argument("--decoder-layers", type=int, default=2)
    t.add_argument("--patch-size", type=int, default=16)
    t.add_argument("--epochs", type=int, default=20)
    t.add_argument("--batch", type=int, default=512)
    t.add_argument("--lr", type=float, default=5e-4)
    t.add_argument("--weight-decay", type=float, default=0.08)
    t.add_argument("--pose-weight", type=float, default=10.0,
                   help="weight of the pose MSE in the training loss (the validation loss stays "
                        "unweighted): in model units the pose term is an order of magnitude "
                        "below the action term; 10 (the default) gave the climber's model its "
                        "roll and pitch skill, the bundled model was trained at 1")
    t.add_argument("--objective", choices=["masked", "reference"], default="masked",
                   help="masked: a task drawn per sample (--task-probs), the loss on what was "
                        "masked; reference: the official recipe (one FKD/IKD coin per batch, both "
                        "losses in every batch, BC zero-shot, dropout 0.3 / 0.4)")
    t.add_argument("--dropout", type=float, default=None, help="default 0.1 (reference: 0.3)")
    t.add_argument("--pos-dropout", type=float, default=None, help="default 0.1 (reference: 0.4)")
    t.add_argument("--task-probs", type=float, nargs=3, default=[0.5, 0.25, 0.25],
                   metavar=("FKD", "IKD", "BC"), help="per-sample task shares (--objective masked)")
    t.add_argument("--val-share", type=float, default=0.15, help="share of terrains held out")
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--max-minutes", type=float, default=45.0)
    t.add_argument("--sized-queries", action=argparse.BooleanOptionalAction, default=True,
                   help="train the decoder's queries at sqrt(eps) scale, where their RMSNorm keeps "
                        "the size of the future actions and poses (vertiformer_torch.QUERY_SCALE)")
    t.add_argument("--rest-starts", action=argparse.BooleanOptionalAction, default=True,
                   help="also train on the windows of each episode's start, padded at rest")
    r = sub.add_parser("ridge")
    r.add_argument("--data", required=True)
    r.add_argument("--heldout", required=True)
    for sub in (t, r):
        sub.add_argument("--average", type=int, default=8,
                         help="log samples each step's delta and action average over (default 8 "
                              "with collect's 12 Hz log: the reference's smoothing, which drove "
                              "better, weights/MODEL_CARD.md; 1: snapshots, the bundled model's)")
    args = ap.parse_args()
    commands = {"check-reference": check_reference, "export-parity": export_parity, "train": train,
                "ridge": ridge}
    commands[args.cmd](args)


if __name__ == "__main__":
    main()
