#!/usr/bin/env bash
# The GPU check on a borrowed GPU machine: no build, no network. Runs what prepare.sh put in
# .gpu-check/ (the release binary, the GPU test executables, the Vulkan loader), each step under
# its own timeout and none aborting the rest, in at most 8 minutes on an H100: the adapter
# report, GEMMs at (9000, 512, 512 | 1536), (9000, 1536, 512) and (3000, 512, 512) with 20 per
# submission, batch-1 and batch-1000 forwards with the per-kernel breakdown, the same GEMMs, the
# paper-size forward and cycle in f16 on cooperative matrices where the adapter has them, the GPU parity
# tests (the paper size in both kernel styles, the resident cycle), 20 resident planning cycles
# at paper size and with the bundled model, and the trainer's PyTorch model on the same GPU side
# by side (torch_gpu.py). Ends with a table. OUTPUT_DIR receives three files (a GPU machine
# sends back few): results.json (every result), summary.md (the table) and logs.tar.gz (each
# step's stdout and stderr, the plan pictures).
#
# Usage: benches/gpu-check/run.sh OUTPUT_DIR [--rehearse]
# --rehearse: small sizes, for a software adapter (lavapipe) on the machine that prepared it.
set -uo pipefail
cd "$(dirname "$0")/../.."
out=${1:?usage: benches/gpu-check/run.sh OUTPUT_DIR [--rehearse]}
rehearse=${2:-}
mkdir -p "$out"
work=$(mktemp -d)
bundle=$PWD/.gpu-check
bin=$bundle/bin/vertiformer
[[ -x $bin ]] || { echo "run.sh: no $bin: run benches/gpu-check/prepare.sh first" >&2; exit 1; }
start=$(date +%s)

# The Vulkan loader, where the image lacks it, and the NVIDIA driver's manifest where the
# loader would not find it.
if ! ldconfig -p | grep -q 'libvulkan\.so\.1'; then
    for f in "$bundle"/debs/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
nv_icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [[ -z ${VK_DRIVER_FILES:-} && -f $nv_icd ]] && ! ls /usr/share/vulkan/icd.d/nvidia* >/dev/null 2>&1; then
    export VK_DRIVER_FILES=$nv_icd
fi
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
chmod 700 "$XDG_RUNTIME_DIR"
# The test executables read the fixtures from this checkout, not from where they were built.
export VERTIFORMER_REPO=$PWD CI=true

if [[ $rehearse == --rehearse ]]; then
    batch=64 cycles=2 samples=64 gemms="900,512,512 300,512,512" per_submit=4 paper_batch=
else
    batch=1000 cycles=20 samples=1000 per_submit=20 paper_batch=1
    gemms="9000,512,512 9000,1536,512 9000,512,1536 3000,512,512"
fi
paper=$(mktemp -d)/paper.safetensors
: >"$work/steps.tsv"

# step NAME SECONDS COMMAND...: runs COMMAND under a timeout, its stdout into NAME.out and its
# stderr into NAME.err of the work folder; one line of NAME, exit status and seconds into
# steps.tsv.
# Every step's timeout is cut to what is left of the 8 minutes (less 20 s for the summary); a
# step with under 5 s left is skipped (exit status `skipped`).
deadline=$((start + 460))
step() {
    local name=$1 limit=$2 t0=$SECONDS
    shift 2
    local left=$((deadline - $(date +%s)))
    if ((left < 5)); then
        printf '%s\tskipped\t0\n' "$name" >>"$work/steps.tsv"
        echo "== $name: skipped, the 8 minutes are up" >&2
        return
    fi
    ((limit > left)) && limit=$left
    echo "== $name (timeout ${limit}s): $*" >&2
    timeout "$limit" "$@" >"$work/$name.out" 2>"$work/$name.err"
    local rc=$?
    printf '%s\t%s\t%s\n' "$name" "$rc" "$((SECONDS - t0))" >>"$work/steps.tsv"
    if ((rc != 0)); then
        echo "   $name: exit $rc; the end of its stderr:" >&2
        tail -3 "$work/$name.err" >&2
    fi
}

command -v nvidia-smi >/dev/null && step nvidia-smi 20 nvidia-smi
step adapter 30 "$bin" info --backend gpu
if [[ $rehearse != --rehearse ]] && grep -q ', Cpu)' "$work/adapter.out"; then
    echo "run.sh: WARNING: the adapter is a software one; is the GPU's Vulkan driver missing?" |
        tee "$work/warning.txt" >&2
fi
step init-paper 60 "$bin" init --preset paper --seed 1 --output "$paper"
i=0
for s in $gemms; do
    step "gemm-$i" 40 "$bin" bench --backend gpu --gemm "$s" --per-submit "$per_submit" --iters 10 --json
    i=$((i + 1))
done
for size in bundled paper; do
    w=(); [[ $size == paper ]] && w=(--weights "$paper")
    for b in 1 "$batch"; do
        [[ $size == paper && $b != 1 && -z $paper_batch ]] && continue
        step "forward-$size-$b" 90 "$bin" bench "${w[@]}" --backend gpu --batch "$b" --json
    done
done
# f16 weights and activations on cooperative matrices (tensor cores), where the adapter has
# them: the GEMMs, the paper-size forward and, further down, the paper-size cycle. The parity
# step below includes its golden test (cooperative_matrix_f16_stays_within_1e_2_of_the_goldens).
i=0
for s in $gemms; do
    VERTIFORMER_GPU_COOP=1 step "gemm-coop-$i" 40 "$bin" bench --backend gpu --gemm "$s" \
        --precision f16 --per-submit "$per_submit" --iters 10 --json
    i=$((i + 1))
done
[[ -n $paper_batch ]] && VERTIFORMER_GPU_COOP=1 step "forward-coop-paper-$batch" 90 "$bin" bench \
    --weights "$paper" --backend gpu --batch "$batch" --precision f16 --json
step parity-forward 120 "$bundle/bin/gpu_forward" --test-threads 1
step parity-planner 120 "$bundle/bin/gpu_planner" --test-threads 1
scale=0.15,0.05,0.03,0.05,0.05,0.25
step cycles-bundled 90 "$bin" plan --backend gpu --cycles "$cycles" --samples "$samples" --json \
    --out "$work/plan-bundled.png"
[[ -n $paper_batch ]] && step cycles-paper 120 "$bin" plan --weights "$paper" --pose-scale "$scale" \
    --backend gpu --cycles "$cycles" --samples "$samples" --json --out "$work/plan-paper.png"
[[ -n $paper_batch ]] && VERTIFORMER_GPU_COOP=1 step cycles-paper-coop 120 "$bin" plan \
    --weights "$paper" --pose-scale "$scale" --backend gpu --precision f16 --cycles "$cycles" \
    --samples "$samples" --json --out "$work/plan-paper-coop.png"
if python3 -c 'import torch' 2>/dev/null; then
    extra=(); [[ -z $paper_batch ]] && extra=(--skip-paper-batch --rounds 1)
    step torch 240 python3 benches/gpu-check/torch_gpu.py --bin "$bin" --paper "$paper" \
        --batch "$batch" "${extra[@]}"
else
    echo "== torch: no PyTorch here, the side-by-side step is left out" >&2
fi

# One JSON document of every step's results, and the table.
python3 - "$work" "$out" "$(($(date +%s) - start))" <<'PY' | tee "$out/summary.md"
import json, os, sys
work, dest, took = sys.argv[1], sys.argv[2], int(sys.argv[3])
out = work
def lines(name):
    try:
        return [json.loads(l) for l in open(os.path.join(out, name + ".out")) if l.startswith("{")]
    except (OSError, ValueError):
        return []
steps = [dict(zip(("step", "exit", "seconds"), l.split("\t"))) for l in open(os.path.join(out, "steps.tsv")).read().splitlines()]
res = {"seconds": took, "steps": steps,
       "adapter": open(os.path.join(out, "adapter.out")).read() if os.path.exists(os.path.join(out, "adapter.out")) else None,
       "gemm": [j for s in steps if s["step"].startswith("gemm") for j in lines(s["step"])],
       "forward": [j for s in steps if s["step"].startswith("forward") for j in lines(s["step"])],
       "cycles": {s["step"]: lines(s["step"]) for s in steps if s["step"].startswith("cycles")},
       "torch": lines("torch")}
json.dump(res, open(os.path.join(dest, "results.json"), "w"), indent=1)
print(f"\n== GPU check, {took} s; results in {dest}/results.json")
if os.path.exists(os.path.join(work, "warning.txt")):
    print(open(os.path.join(work, "warning.txt")).read().strip())
report = (res["adapter"] or "(no adapter report)").split("\nconfiguration")[0]
print(report.strip())
print("\n| step | exit | s |\n|---|---|---|")
for s in steps:
    print(f"| {s['step']} | {s['exit']} | {s['seconds']} |")
print("\n| GEMM M,N,K | kernel | weights | per submit | ms per product | GFLOP/s |\n|---|---|---|---|---|---|")
for g in res["gemm"]:
    print(f"| {g['m']},{g['n']},{g['k']} | {g.get('gemm_kernel')} | {g.get('precision')} | {g['per_submit']} | {g['median_ms']:.3f} | {g['gflop_per_s']:.0f} |")
print("\n| forward | precision | batch | median ms | GFLOP/s | dispatches | device ms by kernel class |\n|---|---|---|---|---|---|---|")
for f in res["forward"]:
    by = ", ".join(f"{k} {v:.2f}" for k, v in (f.get("breakdown") or {}).items())
    print(f"| {f['gflop_per_forward']:.2f} GFLOP | {f['precision']} | {f['batch']} | {f['median_ms']:.3f} | {f['gflop_per_s']:.0f} | {f.get('dispatches')} | {by} |")
for name, cyc in res["cycles"].items():
    ms = sorted(c["mppi_ms"] for c in cyc[1:]) or [float("nan")]
    print(f"\n{name}: {len(cyc)} cycles, median MPPI cycle {ms[len(ms) // 2]:.2f} ms after the first ({1e3 / ms[len(ms) // 2]:.1f} Hz)")
if res["torch"]:
    print("\n(torch side by side: the table at the end of torch.err)")
PY
[[ -f $work/torch.err ]] && sed -n '/interleaved rounds/,$p' "$work/torch.err" | tee -a "$out/summary.md"
tar -czf "$out/logs.tar.gz" -C "$work" .
exit 0
