#!/usr/bin/env bash
# Side-by-side reference timing (issue 19): builds the release binary, makes a virtual
# environment outside the repository (torch, onnx, onnxruntime; never in CI) and runs
# benches/reference/run.py with it. VENV overrides where the environment lives.
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV="${VENV:-${TMPDIR:-/tmp}/vertiformer-reference-venv}"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q torch onnx onnxscript onnxruntime numpy safetensors
fi
cargo build --release --bin vertiformer
exec "$VENV/bin/python" benches/reference/run.py --bin target/release/vertiformer "$@"
