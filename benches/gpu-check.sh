#!/usr/bin/env bash
# GPU check in one go, for a machine with a real GPU (about 5 minutes; every step has a timeout,
# 10 minutes in all at most): the adapter, a release build, the GPU parity tests (paper size
# included), `vertiformer bench` GPU against CPU at paper size, the criterion GPU bench, and a
# table of the results at the end.
#
# Usage: benches/gpu-check.sh [OUTPUT_DIR]   (default: a fresh temporary directory)
# VERTIFORMER_ADAPTER names an adapter; VERTIFORMER_BENCH_QUICK=1 shortens the criterion bench.
set -euo pipefail

cd "$(dirname "$0")/.."
out=${1:-$(mktemp -d -t vertiformer-gpu-check.XXXXXX)}
mkdir -p "$out"
# Vulkan loaders warn when this is unset; a private directory silences them.
if [[ -z ${XDG_RUNTIME_DIR:-} ]]; then
    export XDG_RUNTIME_DIR="$out/xdg"
    mkdir -p -m 700 "$XDG_RUNTIME_DIR"
fi
bin=target/release/vertiformer
weights="$out/paper.safetensors"
results="$out/bench.jsonl"
: >"$results"

# step SECONDS COMMAND...: names the step (on stderr, out of the JSON), runs it under a timeout.
step() {
    local limit=$1
    shift
    echo "== $* (timeout ${limit}s)" >&2
    timeout "$limit" "$@"
}

if command -v nvidia-smi >/dev/null; then
    step 30 nvidia-smi
fi
step 300 cargo build --release --bins
step 60 "$bin" info --backend gpu
step 60 "$bin" init --preset paper --seed 1 --output "$weights"
step 240 cargo test --release --lib --test gpu_forward --test cli \
    --test gpu_planner --test planner_engine

# Closed-loop planning at paper size, K = 1000, N = 18: the GPU-resident cycle, then the CPU.
scale=0.15,0.05,0.03,0.05,0.05,0.25
step 150 "$bin" plan --weights "$weights" --pose-scale "$scale" --terrain rocks:1 --backend gpu \
    --cycles 8 --json --out "$out/plan-gpu.png" | tee "$out/plan.jsonl"
step 150 "$bin" plan --weights "$weights" --pose-scale "$scale" --terrain rocks:1 --backend cpu \
    --cycles 2 --json --out "$out/plan-cpu.png" | tee -a "$out/plan.jsonl"

for backend in gpu cpu; do
    for batch in 1 1000; do
        step 120 "$bin" bench --weights "$weights" --backend "$backend" --batch "$batch" --json |
            tee -a "$results"
    done
    step 120 "$bin" bench --weights "$weights" --backend "$backend" --batch 1000 \
        --shared-context --json | tee -a "$results"
done

step 300 cargo bench --bench gpu_forward 2>&1 | tee "$out/criterion.log"

# One JSON object a line (keys as serde_json writes them): field(k) pulls out field k by name.
field='
    function field(k) {
        if (!match($0, "\"" k "\":(\"[^\"]*\"|[^,}]*)")) return "?"
        v = substr($0, RSTART + length(k) + 3, RLENGTH - length(k) - 3)
        gsub(/^"|"$/, "", v)
        return v
    }
'

echo
echo "== vertiformer bench, paper size (FKD), results in $out"
awk "$field"'
    BEGIN { printf "%-7s  %-48s  %-24s  %5s  %10s  %9s\n", "backend", "adapter", "what", "batch", "median ms", "GFLOP/s" }
    /^\{/ {
        printf "%-7s  %-48s  %-24s  %5s  %10.3f  %9.1f\n", field("backend"), field("adapter"),
            field("what"), field("batch"), field("median_ms"), field("gflop_per_s")
    }
' "$results"
echo
echo "== plan, paper size, K = 1000, N = 18 (mppi_ms: the MPPI cycle; cycle_ms adds the chosen rollout)"
awk "$field"'
    /^\{/ { printf "%-4s cycle %2s  mppi %9.1f ms  cycle %9.1f ms\n", field("backend"), field("cycle"), field("mppi_ms"), field("cycle_ms") }
' "$out/plan.jsonl"
echo
echo "== GPU GEMM alone (criterion bench)"
grep '^gpu_gemm M=' "$out/criterion.log" || echo "(no GEMM lines: the bench found no adapter)"
